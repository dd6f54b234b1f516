"""ZeroGraspNet: a generative octree U-Net with the ZeroGrasp parts (paper Sec. 3.2).

::

    input octree (level D, "NLF" 9 ch [+ image features, use_image])
        --OctreeEncoder--> latent (level L, full grid, C ch)
        [+ 3D occlusion fields -> OcclusionEncoder, concat, Linear -> C]      use_occlusion
        [-> MultiObjectEncoder over every object of a scene (3-D RoPE)]        use_multi_object
        [+ z ~ posterior (training) / prior (inference), concat, Linear -> C]  use_cvae
    --OctreeDecoder--> at each level L..D: split logit per node ("occupancy"); levels > L
        upsample (OctreeDeconv) + skip connection from the encoder where the node exists in the
        input octree (added; zeros elsewhere), ResBlocks; at level D the attribute head.

During training the decoder follows the TARGET octree (teacher forcing); at inference it grows
its own octree from the predicted splits (p >= 0.5), as ``ocnn.models.OUNet``. All features are
kept on every node of a level (ocnn ``nempty=False``).

Attributes at the finest level (every node of the output octree), in the camera frame:
``sdf`` (voxel units; surface point = voxel centre - normal * sdf * voxel), ``normal`` (unit),
``graspness`` in [0, 1] (and its ``graspness_logit``), ``approach`` (unit), and the binned heads
(:mod:`policy.model.grasp_bins`) as ``<name>_logits`` plus their decoded values: ``quality``,
``depth`` and ``width`` in [0, 1] (softmax expectation; x ``depth_scale_m`` / ``width_scale_m``)
and ``closing`` (unit, orthogonal to the approach, at the most likely in-plane angle bin).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

import numpy as np
import ocnn
import torch
import torch.nn.functional as F
from ocnn.octree import Octree
from torch import nn

from zerograsp_env.errors import ZeroGraspError

from .config import ModelConfig
from .cvae import OctreeCVAE, kl_divergence, reparameterize
from .grasp_bins import bin_centers, closing_from_angle, expected_value
from .image_encoder import ImageEncoder, sample_image_features
from .multi_object import MultiObjectEncoder
from .occlusion import OcclusionEncoder, occlusion_fields
from .octree_conv import use_gather_convs
from .octree_input import (
    INPUT_CHANNELS,
    INPUT_FEATURE,
    OctreeBatch,
    build_batch,
    grow_octree,
    node_centers_m,
)

__all__ = ["PREDICTED_FIELDS", "Z_SOURCES", "OctreeDecoder", "OctreeEncoder", "ZeroGraspNet"]

#: Decoded per-node attributes of the finest level (see the module docstring).
PREDICTED_FIELDS = ("sdf", "normal", "graspness", "quality", "approach", "closing", "depth", "width")
#: Where z comes from: the posterior (needs targets), the prior mean or a prior sample.
Z_SOURCES = ("posterior", "prior_mean", "prior_sample")


def _resblocks(cin: int, cout: int, n: int) -> ocnn.modules.OctreeResBlocks:
    return ocnn.modules.OctreeResBlocks(cin, cout, n, bottleneck=1, resblk=ocnn.modules.OctreeResBlock2)


def _head(cin: int, hidden: int, cout: int) -> nn.Sequential:
    return nn.Sequential(ocnn.modules.Conv1x1BnRelu(cin, hidden), ocnn.modules.Conv1x1(hidden, cout, use_bias=True))


class OctreeEncoder(nn.Module):
    """Input features at the finest level -> features of every level down to the latent one."""

    def __init__(self, config: ModelConfig, in_channels: int):
        super().__init__()
        self.depth, self.latent_depth = config.depth, config.latent_depth
        c, levels = config.channel, range(config.depth, config.latent_depth - 1, -1)
        self.conv1 = ocnn.modules.OctreeConvBnRelu(in_channels, c(self.depth))
        self.blocks = nn.ModuleList([_resblocks(c(d), c(d), config.resblocks) for d in levels])
        self.down = nn.ModuleList([ocnn.modules.OctreeConvBnRelu(c(d), c(d - 1), kernel_size=[2], stride=2) for d in levels[:-1]])

    def forward(self, data: torch.Tensor, octree: Octree, depth: int) -> dict[int, torch.Tensor]:
        """data (nnum[depth], in) -> {level: (nnum[level], channel(level))} for levels depth..L."""
        convs = {depth: self.conv1(data, octree, depth)}
        for i, d in enumerate(range(depth, self.latent_depth - 1, -1)):
            convs[d] = self.blocks[i](convs[d], octree, d)
            if d > self.latent_depth:
                convs[d - 1] = self.down[i](convs[d], octree, d)
        return convs


class OctreeDecoder(nn.Module):
    """Latent features -> split logits at every level and the finest attributes."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.depth, self.latent_depth = config.depth, config.latent_depth
        c, levels = config.channel, range(config.latent_depth, config.depth + 1)
        self.up = nn.ModuleList([ocnn.modules.OctreeDeconvBnRelu(c(d - 1), c(d), kernel_size=[2], stride=2) for d in levels[1:]])
        self.blocks = nn.ModuleList([_resblocks(c(d), c(d), config.resblocks) for d in levels])
        self.split = nn.ModuleList([_head(c(d), config.head_hidden, 1) for d in levels])
        self.attributes = _head(c(self.depth), config.head_hidden, sum(n for _, n in config.attributes))

    def forward(self, data: torch.Tensor, skips: dict[int, torch.Tensor], octree_in: Octree, octree_out: Octree,
                update_octree: bool = False) -> dict:
        """Decode.

        Args:
            data: (nnum_out[L], C) latent features (the latent level is full in both octrees).
            skips: Encoder features {level: (nnum_in[level], channel(level))}.
            octree_in: The input octree (for the skip connections).
            octree_out: The target octree (teacher forcing) or a full octree down to L that is
                grown in place from the predicted splits (``update_octree``).

        Returns:
            ``logits`` {level: (nnum_out[level],)}, ``attributes`` (nnum_out[depth], A) raw
            (``config.attributes``),
            ``octree_out``.
        """
        logits = {}
        x = data
        for i, d in enumerate(range(self.latent_depth, self.depth + 1)):
            if d > self.latent_depth:
                x = self.up[i - 1](x, octree_out, d - 1)  # level d-1 -> d
                # output-guided skip connection (as ocnn's OUNet): added, zeros where the input
                # octree has no node (an addition rather than ocnn UNet's concatenation halves
                # the cost of the finest-level convolutions, the bulk of the run time on a CPU)
                x = x + ocnn.nn.octree_align(skips[d], octree_in, octree_out, d)
            x = self.blocks[i](x, octree_out, d)
            logits[d] = self.split[i](x)[:, 0]
            if update_octree:
                octree_out.octree_split((logits[d] >= 0).int(), d)  # p >= 0.5
                if d < self.depth:
                    grow_octree(octree_out, d + 1)
        return {"logits": logits, "attributes": self.attributes(x), "octree_out": octree_out}


@contextlib.contextmanager
def _eval_mode(module: nn.Module):
    """Run in eval mode and restore the previous mode (no module walk when already in eval)."""
    if not module.training:
        yield
        return
    module.eval()
    try:
        yield
    finally:
        module.train(True)


class ZeroGraspNet(nn.Module):
    """ZeroGrasp: shape reconstruction and grasp attributes from per-object octrees.

    Args:
        config: :class:`ModelConfig`; ``use_cvae`` / ``use_multi_object`` / ``use_occlusion``
            all False is the octree U-Net baseline.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c = config.channel(config.latent_depth)
        self.encoder = OctreeEncoder(config, INPUT_CHANNELS + (config.image_dim if config.use_image else 0))
        if config.use_image:
            self.image = ImageEncoder(config.image_channels, config.image_dim)
        if config.use_occlusion:
            self.occlusion = OcclusionEncoder(config.occlusion_channels, config.occlusion_dim)
            self.occlusion_fuse = nn.Linear(c + config.occlusion_dim, c)
        if config.use_multi_object:
            self.multi_object = MultiObjectEncoder(c, config.num_transformer_blocks, config.heads, config.mlp_ratio,
                                                   config.rope_min_wavelength_m, config.rope_max_wavelength_m)
        if config.use_cvae:
            self.cvae = OctreeCVAE(c, config)
            self.z_fuse = nn.Linear(c + config.z_dim, c)
        self.decoder = OctreeDecoder(config)
        use_gather_convs(self)  # same weights and results, faster on a CPU (policy.model.octree_conv)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    #: Module lists with one entry per octree level: (prefix, counted from, offset). Entry i of
    #: a list counted from the finest level works at level ``depth - i``; of one counted from
    #: the latent level at ``latent_depth + offset + i`` (an upsampling layer: its output level).
    _LEVEL_LISTS = (("encoder.blocks.", "finest", 0), ("encoder.down.", "finest", 0),
                    ("cvae.target_encoder.down.", "finest", 0), ("decoder.blocks.", "latent", 0),
                    ("decoder.split.", "latent", 0), ("decoder.up.", "latent", 1))

    def level_key(self, name: str) -> str:
        """A state-dict name with its per-level list index replaced by the octree level it
        works at (``decoder.blocks.0.x`` -> ``decoder.blocks.L3.x`` with latent level 3), so the
        tensors of two configurations with different latent levels can be matched level by
        level; names outside the per-level lists are returned unchanged."""
        for prefix, start, offset in self._LEVEL_LISTS:
            if name.startswith(prefix):
                index, rest = name[len(prefix):].split(".", 1)
                level = self.config.depth - int(index) if start == "finest" else self.config.latent_depth + offset + int(index)
                return f"{prefix}L{level}.{rest}"
        return name

    @torch.no_grad()
    def occlusion_fields(self, batch: OctreeBatch, centers_m: torch.Tensor, obj: torch.Tensor) -> torch.Tensor:
        """(N_L, 2, B, B, B) fields of the latent nodes (centres (N_L, 3) [m], object (N_L,))."""
        cfg = self.config
        b = cfg.occlusion_blocks
        out = centers_m.new_zeros(centers_m.shape[0], 2, b, b, b)
        scene = batch.scene_index[obj]
        for s, im in enumerate(batch.images):
            sel = torch.nonzero(scene == s)[:, 0]
            out[sel] = occlusion_fields(centers_m[sel], cfg.voxel_size_m(cfg.latent_depth), batch.labels[obj[sel]], im.depth_m,
                                        im.segmentation, im.intrinsics, b, cfg.occlusion_margin_m)
        return out

    def image_features(self, batch: OctreeBatch) -> torch.Tensor:
        """(nnum[depth], image_dim) image features of every finest input node: the image
        encoder's map sampled at the projection of the node's mean observed point (zeros on
        empty nodes). Needs every scene's ``rgb``."""
        cfg, octree, d = self.config, batch.octree_in, self.config.depth
        if any(im.rgb is None for im in batch.images):
            raise ZeroGraspError("the model uses image features (use_image) but a scene of the batch has no rgb")
        # camera-frame mean point of every non-empty finest node (octree units [0, 2^d])
        b = octree.batch_id(d, nempty=True).long()
        points = batch.centers_m[b] + batch.half_size_m * (octree.points[d].to(batch.centers_m.dtype) * 2.0 ** (1 - d) - 1.0)
        scene = batch.scene_index[b]
        out = points.new_zeros(points.shape[0], cfg.image_dim)
        sizes = {tuple(im.rgb.shape) for im in batch.images}
        maps = self.image(torch.stack([im.rgb for im in batch.images])) if len(sizes) == 1 else None
        for s, im in enumerate(batch.images):
            sel = torch.nonzero(scene == s)[:, 0]
            fmap = maps[s] if maps is not None else self.image(im.rgb[None])[0]
            out = out.index_copy(0, sel, sample_image_features(fmap, points[sel], im.intrinsics, tuple(im.rgb.shape[1:])))
        return ocnn.nn.octree_pad(out, octree, d)

    def encode(self, batch: OctreeBatch) -> dict:
        """The z-independent part of :meth:`forward`: encoder, occlusion fields, multi-object
        encoder. Returns ``latent`` (N_L, C), ``convs`` (encoder features per level),
        ``object_of_node`` (N_L,) and, with occlusion, ``occlusion_fields``; pass it back as
        ``encoded`` to decode several z without re-encoding."""
        cfg = self.config
        lat, fin = cfg.latent_depth, cfg.depth
        octree_in = batch.octree_in
        feature = octree_in.get_input_feature(INPUT_FEATURE, nempty=False)
        if cfg.use_image:
            feature = torch.cat([feature, self.image_features(batch)], 1)
        convs = self.encoder(feature, octree_in, fin)
        x = convs[lat]  # (N_L, C), N_L = O * 8**L
        pos, obj = node_centers_m(octree_in, lat, batch.centers_m, batch.half_size_m)
        enc = {}
        if cfg.use_occlusion:
            fields = self.occlusion_fields(batch, pos, obj)
            x = self.occlusion_fuse(torch.cat([x, self.occlusion(fields)], 1))
            enc["occlusion_fields"] = fields
        if cfg.use_multi_object:
            x = self.multi_object(x, pos, batch.scene_index[obj])
        enc.update(latent=x, convs=convs, object_of_node=obj)
        return enc

    def forward(self, batch: OctreeBatch, z_source: str | None = None, generator: torch.Generator | None = None,
                grow: bool | None = None, encoded: dict | None = None) -> dict:
        """Run the network.

        Args:
            batch: From :func:`policy.model.octree_input.build_batch`.
            z_source: One of :data:`Z_SOURCES`; default "posterior" when decoding along the
                target octree, else "prior_mean". Ignored without the CVAE.
            generator: Random generator of the z samples.
            grow: Grow the output octree from the predicted splits (default: when the batch has
                no target octree); else decode along ``batch.octree_gt``.
            encoded: The output of :meth:`encode` for this batch (skips re-encoding).

        Returns:
            ``logits`` {level: (nnum_out[level],)} split logits, ``octree_out``, the finest
            attributes (every node of ``octree_out`` at the finest level, see the module
            docstring), and with the CVAE ``z`` (O, z_dim), ``prior_mu`` / ``prior_logvar`` and,
            from the posterior, ``kl`` (O,) and ``kl_per_dim`` (O, z_dim); with occlusion
            ``occlusion_fields``.
        """
        cfg = self.config
        lat, fin = cfg.latent_depth, cfg.depth
        grow = batch.octree_gt is None if grow is None else grow
        if not grow and batch.octree_gt is None:
            raise ZeroGraspError("decoding along the target octree (grow=False) needs a batch built with targets")
        enc = self.encode(batch) if encoded is None else encoded
        x, convs, obj = enc["latent"], enc["convs"], enc["object_of_node"]
        octree_in = batch.octree_in
        out = {}
        if "occlusion_fields" in enc:
            out["occlusion_fields"] = enc["occlusion_fields"]
        if cfg.use_cvae:
            z_source = z_source or ("prior_mean" if grow else "posterior")
            if z_source not in Z_SOURCES:
                raise ZeroGraspError(f"unknown z_source {z_source!r}. Available: {list(Z_SOURCES)}")
            mu_p, logvar_p = self.cvae.prior_dist(x, octree_in, lat)
            if z_source == "posterior":
                if batch.octree_gt is None:
                    raise ZeroGraspError("z_source='posterior' needs a batch built with targets")
                mu_q, logvar_q = self.cvae.posterior_dist(x, octree_in, lat, batch.octree_gt, batch.targets)
                z = reparameterize(mu_q, logvar_q, generator)
                out["kl_per_dim"] = kl_divergence(mu_q, logvar_q, mu_p, logvar_p)
                out["kl"] = out["kl_per_dim"].sum(1)
            else:
                z = mu_p if z_source == "prior_mean" else reparameterize(mu_p, logvar_p, generator)
            x = self.z_fuse(torch.cat([x, z[obj]], 1))
            out.update(z=z, prior_mu=mu_p, prior_logvar=logvar_p)
        if grow:
            octree_out = Octree.init_octree(fin, lat, batch.num_objects, x.device)
        else:
            octree_out = batch.octree_gt
        dec = self.decoder(x, convs, octree_in, octree_out, update_octree=grow)
        out.update(logits=dec["logits"], octree_out=dec["octree_out"])
        out.update(self.decode_attributes(dec["attributes"]))
        return out

    def decode_attributes(self, raw: torch.Tensor) -> dict:
        """Raw attribute head outputs (N, A) -> the fields of the module docstring."""
        cfg = self.config
        a = dict(zip([n for n, _ in cfg.attributes], raw.split([k for _, k in cfg.attributes], 1)))
        approach = F.normalize(a["approach"], dim=1)
        angle = bin_centers(cfg.angle_bins, raw.device)[a["angle"].argmax(1)] * np.pi
        return {
            "sdf": a["sdf"][:, 0], "normal": F.normalize(a["normal"], dim=1),
            "graspness_logit": a["graspness"][:, 0], "graspness": a["graspness"][:, 0].sigmoid(),
            "quality_logits": a["quality"], "quality": expected_value(a["quality"]),
            "approach": approach, "angle_logits": a["angle"], "closing": closing_from_angle(approach, angle),
            "depth_logits": a["depth"], "depth": expected_value(a["depth"]),
            "width_logits": a["width"], "width": expected_value(a["width"]),
        }

    @torch.inference_mode()
    def predict(self, scenes: Sequence[dict] | OctreeBatch, sample: bool = False, generator: torch.Generator | None = None,
                encoded: dict | None = None) -> list[list[dict]]:
        """Reconstruct every object and predict one grasp per reconstructed surface point.

        Runs in eval mode (restores the previous mode). z is the prior mean, or a prior sample
        with ``sample``.

        Args:
            scenes: Scene dicts (see :func:`build_batch`; targets are not needed) or a batch.
            sample: Sample z from the prior instead of taking its mean.
            generator: Random generator of the samples.
            encoded: :meth:`encode` of the same batch, to decode several z cheaply.

        Returns:
            Per scene, per object (in the order of ``scene["objects"]``) a dict of numpy arrays in
            the CAMERA frame, M = predicted occupied finest voxels: ``points_m`` (M, 3) float32
            surface points (voxel centre - normal * sdf), ``normals`` (M, 3),
            ``voxel_centers_m`` (M, 3), ``occupancy`` (M,) probability, ``graspness``,
            ``quality``, ``score`` (= graspness * quality) (M,), ``approach`` (M, 3) unit,
            ``closing`` (M, 3) unit and orthogonal to the approach, ``depth_m`` (M,) in
            [0, 0.04], ``width_m`` (M,) in [0, 0.10]; plus ``object_id`` and ``label``.
        """
        cfg = self.config
        batch = scenes if isinstance(scenes, OctreeBatch) else build_batch(scenes, cfg, with_targets=False)
        with _eval_mode(self):
            out = self(batch, z_source="prior_sample" if sample else "prior_mean", generator=generator, grow=True,
                       encoded=encoded)
        octree, fin = out["octree_out"], cfg.depth
        idx = octree.nempty_index(fin)
        prob = out["logits"][fin][idx].sigmoid()
        centers, obj = node_centers_m(octree, fin, batch.centers_m, batch.half_size_m, nempty=True)
        keep = prob >= 0.5  # octree_split keeps one node even when none is predicted
        rows = idx[keep]
        pick = {k: out[k][rows] for k in PREDICTED_FIELDS}
        centers, obj, prob = centers[keep], obj[keep], prob[keep]
        approach, closing = pick["approach"], pick["closing"]
        fields = {
            "points_m": centers - pick["normal"] * (pick["sdf"] * cfg.voxel_size_m())[:, None],
            "normals": pick["normal"], "voxel_centers_m": centers, "occupancy": prob,
            "graspness": pick["graspness"], "quality": pick["quality"], "score": pick["graspness"] * pick["quality"],
            "approach": approach, "closing": closing,
            "depth_m": pick["depth"] * cfg.depth_scale_m, "width_m": pick["width"] * cfg.width_scale_m,
        }
        fields = {k: v.float().cpu().numpy() for k, v in fields.items()}
        obj = obj.cpu().numpy()
        results: list[list[dict]] = [[] for _ in range(batch.num_scenes)]
        for o in range(batch.num_objects):
            sel = obj == o
            r = {k: np.ascontiguousarray(v[sel]) for k, v in fields.items()}
            r.update(object_id=batch.object_ids[o], label=int(batch.labels[o]))
            results[int(batch.scene_index[o])].append(r)
        return results

    @torch.inference_mode()
    def predict_samples(self, scenes: Sequence[dict] | OctreeBatch, num_samples: int, generator: torch.Generator | None = None,
                        with_mean: bool = False) -> list[list[list[dict]]]:
        """``num_samples`` outputs of :meth:`predict` with z sampled from the prior (the batch is
        encoded once; only the CVAE and the decoder run per sample). With ``with_mean`` the
        prior-mean prediction comes first (``num_samples + 1`` outputs)."""
        batch = scenes if isinstance(scenes, OctreeBatch) else build_batch(scenes, self.config, with_targets=False)
        with _eval_mode(self):
            encoded = self.encode(batch)
        outs = [self.predict(batch, encoded=encoded)] if with_mean else []
        return outs + [self.predict(batch, sample=True, generator=generator, encoded=encoded) for _ in range(num_samples)]
