"""The ZeroGrasp network configuration (a frozen dataclass) and its named presets.

The authors' configuration (scene cube 1.28 m, finest level 9, channels up to 512) needs a GPU;
the presets here are sized for 2 CPU cores (see ``../shared/REFERENCE.md``):

* ``zerograsp``: the full model (CVAE + multi-object transformer + 3D occlusion fields),
  object-centric 0.32 m cube, finest level 6 (5 mm voxels), latent level 2 (80 mm nodes, 64
  per object). The transformer, the CVAE and the occlusion fields (10 mm blocks) work on the
  latent nodes; levels 3 to 6 are as wide as ``zerograsp-large``'s. About half the network
  time of ``zerograsp-large`` on a CPU (#15); the shipped weights started from
  ``zerograsp-large``'s level by level (``zerograsp-train --transfer-from``).
* ``zerograsp-large``: the same with latent level 3 (40 mm nodes, 512 per object), the
  default until 2026-12-24 (the field defaults of :class:`ModelConfig`).
* ``octree-unet``: the same octree U-Net with every ZeroGrasp part switched off (the
  baseline of the paper's real-robot comparison). The shipped ``octree_unet.safetensors``
  was trained on ``zerograsp-large``'s levels; its file stores that configuration.
* ``zerograsp-image``: ``zerograsp`` plus the image encoder (a small CNN trained end to end,
  its features unprojected into the input octree, :mod:`policy.model.image_encoder`).
* ``zerograsp-no-cvae`` / ``zerograsp-no-multi-object`` / ``zerograsp-no-occlusion``: the
  paper's network ablations, ``zerograsp`` with one part switched off.
* ``tiny``: every part on, much smaller (finest level 5, latent level 2): unit tests.

A checkpoint stores ``dataclasses.asdict(config)``; ``ModelConfig(**d)`` rebuilds it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from zerograsp_env.errors import ZeroGraspError

__all__ = ["CONFIGS", "ModelConfig", "config_names", "get_config"]


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of :class:`policy.model.network.ZeroGraspNet` and its loss.

    Attributes:
        cube_size_m: Edge of the object-centric cube [m], centred on the centre of the bounding
            box of the object's observed points; points are normalised to [-1, 1] and must lie
            strictly inside (points outside are dropped).
        depth: Finest octree level; voxel edge = cube_size_m / 2**depth (0.32 / 64 = 5 mm).
        latent_depth: Latent octree level, kept full (ocnn ``full_depth``): every object has
            8**latent_depth latent nodes (512 nodes of 40 mm at level 3).
        channels: Feature channels per level, from ``latent_depth`` to ``depth`` (in that order).
        resblocks: OctreeResBlock2 blocks per level in the encoder and in the decoder.
        head_hidden: Hidden width of the per-node prediction heads.
        normal_knn: Neighbours of the PCA normal estimate of the observed points.
        use_cvae: Condition the decoder on a latent code z (prior / posterior, KL loss).
        z_dim: Size of z (16 in the authors' release).
        use_multi_object: Transformer over the latent nodes of every object of a scene.
        num_transformer_blocks: K pre-norm transformer blocks.
        heads: Attention heads (head dim = channels[0] / heads; 3-D RoPE uses 2*(hd//6) per axis).
        mlp_ratio: Hidden width of the transformer MLP / width.
        rope_min_wavelength_m, rope_max_wavelength_m: Wavelength range of the 3-D rotary
            embedding [m] (node centres in the camera frame, metres).
        use_occlusion: 3D occlusion fields concatenated to the latent features.
        occlusion_blocks: B, blocks per axis of a latent node (B**3 blocks).
        occlusion_dim: Feature size of the occlusion encoder (3 stride-2 Conv3d layers).
        occlusion_channels: Channels of the first two Conv3d layers.
        occlusion_margin_m: A block is occluded if it lies deeper than the observed depth plus
            this margin [m] (one 5 mm block: tolerates depth noise on the visible surface).
        use_image: Image features: :class:`policy.model.image_encoder.ImageEncoder` on the RGB
            image, sampled at each input voxel's mean point and appended to its input feature.
        image_channels: Channels of the image encoder's three stride-2 convolutions.
        image_dim: Image feature size per input voxel (the paper's D).
        target_channels: Channels of the posterior's ground-truth octree encoder per level, from
            ``latent_depth`` to ``depth``.
        kl_weight: Weight of the KL term (0.5, paper), annealed linearly from 0 over
            ``kl_anneal_steps`` optimisation steps.
        kl_cycle_steps: Cyclical annealing (as the authors' release): the ramp restarts from 0
            every ``kl_cycle_steps`` steps (ramp, then the full weight for the rest of the
            cycle), which keeps the posterior from collapsing onto the prior; 0 = one ramp.
        kl_free_nats: Free bits: each z dimension's batch-mean KL below this [nat] costs nothing
            (the loss uses ``sum_d max(kl_free_nats, mean KL_d)``), so the posterior may carry
            that much information per dimension without pressure to collapse onto the prior.
        occ_weight ... depth_weight: Loss weights (paper appendix).
        width_scale_m, depth_scale_m: Width / 0.10 m and depth / 0.04 m lie in [0, 1] (clipped):
            predictions are in [0, 0.10] and [0, 0.04] m.
        quality_bins, angle_bins, width_bins, depth_bins: Classes of the binned heads
            (:mod:`policy.model.grasp_bins`): quality in [0, 1], in-plane angle in [0, pi) rad,
            width in [0, width_scale_m], depth in [0, depth_scale_m].
    """

    cube_size_m: float = 0.32
    depth: int = 6
    latent_depth: int = 3
    channels: tuple[int, ...] = (96, 64, 32, 24)
    resblocks: int = 1
    head_hidden: int = 32
    normal_knn: int = 16
    # CVAE
    use_cvae: bool = True
    z_dim: int = 16
    target_channels: tuple[int, ...] = (32, 16, 8, 8)
    # multi-object encoder
    use_multi_object: bool = True
    num_transformer_blocks: int = 2
    heads: int = 4
    mlp_ratio: int = 2
    rope_min_wavelength_m: float = 0.04
    rope_max_wavelength_m: float = 1.28
    # 3D occlusion fields
    use_occlusion: bool = True
    occlusion_blocks: int = 8
    occlusion_dim: int = 32
    occlusion_channels: tuple[int, ...] = (8, 16)
    occlusion_margin_m: float = 0.005
    # image features
    use_image: bool = False
    image_channels: tuple[int, ...] = (16, 32, 32)
    image_dim: int = 16
    # loss
    kl_weight: float = 0.5
    kl_anneal_steps: int = 500
    kl_cycle_steps: int = 1000
    kl_free_nats: float = 0.1
    occ_weight: float = 1.0
    normal_weight: float = 1.0
    sdf_weight: float = 1.0
    graspness_weight: float = 5.0
    quality_weight: float = 5.0
    angle_weight: float = 1.0
    width_weight: float = 2.5
    depth_weight: float = 2.5
    width_scale_m: float = 0.10
    depth_scale_m: float = 0.04
    quality_bins: int = 10
    angle_bins: int = 12
    width_bins: int = 16
    depth_bins: int = 8

    def __post_init__(self):
        levels = self.depth - self.latent_depth + 1
        if not 1 <= self.latent_depth < self.depth:
            raise ZeroGraspError(f"latent_depth must be in [1, depth={self.depth}), found {self.latent_depth}")
        # tuples survive a round trip through a checkpoint as lists: normalise
        for name in ("channels", "target_channels", "occlusion_channels", "image_channels"):
            object.__setattr__(self, name, tuple(int(c) for c in getattr(self, name)))
        if len(self.channels) != levels:
            raise ZeroGraspError(f"channels: expected {levels} values (levels {self.latent_depth}..{self.depth}), found {self.channels}")
        if len(self.target_channels) != levels:
            raise ZeroGraspError(f"target_channels: expected {levels} values, found {self.target_channels}")
        if len(self.occlusion_channels) != 2:
            raise ZeroGraspError(f"occlusion_channels: expected 2 values, found {self.occlusion_channels}")
        if len(self.image_channels) != 3 or self.image_dim < 1:
            raise ZeroGraspError(f"image_channels: expected 3 values and image_dim >= 1, found {self.image_channels}, {self.image_dim}")
        if self.kl_cycle_steps and self.kl_cycle_steps < self.kl_anneal_steps:
            raise ZeroGraspError(f"kl_cycle_steps ({self.kl_cycle_steps}) must be 0 or >= kl_anneal_steps ({self.kl_anneal_steps})")
        for name in ("quality_bins", "angle_bins", "width_bins", "depth_bins"):
            if getattr(self, name) < 2:
                raise ZeroGraspError(f"{name} must be >= 2, found {getattr(self, name)}")
        if self.channels[0] % self.heads:
            raise ZeroGraspError(f"channels[0]={self.channels[0]} is not divisible by heads={self.heads}")

    @property
    def attributes(self) -> tuple[tuple[str, int], ...]:
        """Per finest node: (name, channels) of the attribute head's raw outputs, in order."""
        return (("sdf", 1), ("normal", 3), ("graspness", 1), ("quality", self.quality_bins), ("approach", 3),
                ("angle", self.angle_bins), ("depth", self.depth_bins), ("width", self.width_bins))

    def channel(self, depth: int) -> int:
        """Feature channels at octree level ``depth``."""
        return self.channels[depth - self.latent_depth]

    def target_channel(self, depth: int) -> int:
        """Channels of the ground-truth encoder at level ``depth``."""
        return self.target_channels[depth - self.latent_depth]

    @property
    def half_size_m(self) -> float:
        """Half the cube edge [m]: normalised coordinate 1 is this far from the cube centre."""
        return 0.5 * self.cube_size_m

    def voxel_size_m(self, depth: int | None = None) -> float:
        """Edge of a node at level ``depth`` (default: the finest level) [m]."""
        return self.cube_size_m / 2 ** (self.depth if depth is None else depth)


_LARGE = ModelConfig()
_ZEROGRASP = dataclasses.replace(_LARGE, latent_depth=2, channels=(96, 96, 64, 32, 24),
                                 target_channels=(32, 32, 16, 8, 8), rope_min_wavelength_m=0.08)

CONFIGS: dict[str, ModelConfig] = {
    "zerograsp": _ZEROGRASP,
    "zerograsp-large": _LARGE,
    "octree-unet": dataclasses.replace(_ZEROGRASP, use_cvae=False, use_multi_object=False, use_occlusion=False),
    "zerograsp-image": dataclasses.replace(_ZEROGRASP, use_image=True),
    "zerograsp-no-cvae": dataclasses.replace(_ZEROGRASP, use_cvae=False),
    "zerograsp-no-multi-object": dataclasses.replace(_ZEROGRASP, use_multi_object=False),
    "zerograsp-no-occlusion": dataclasses.replace(_ZEROGRASP, use_occlusion=False),
    "tiny": ModelConfig(
        depth=5, latent_depth=2, channels=(32, 16, 8, 8), head_hidden=16, normal_knn=8,
        z_dim=4, target_channels=(8, 8, 4, 4), num_transformer_blocks=1, heads=2,
        rope_min_wavelength_m=0.08, occlusion_blocks=4, occlusion_dim=8, occlusion_channels=(4, 8),
        occlusion_margin_m=0.01, kl_anneal_steps=10, kl_cycle_steps=20, use_image=True, image_channels=(4, 8, 8),
        image_dim=4,
    ),
}


def config_names() -> list[str]:
    """Names of the presets."""
    return sorted(CONFIGS)


def get_config(name: str, **overrides) -> ModelConfig:
    """The preset ``name``, with fields replaced by ``overrides``.

    Raises:
        ZeroGraspError: Unknown preset or field (the message lists the valid ones).
    """
    if name not in CONFIGS:
        raise ZeroGraspError(f"unknown model config {name!r}. Available configs: {config_names()}")
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise ZeroGraspError(f"unknown ModelConfig field(s) {bad}. Available fields: {sorted(fields)}")
    return dataclasses.replace(CONFIGS[name], **overrides)
