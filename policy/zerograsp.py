"""``zerograsp``: the ZeroGrasp policy (paper Sec. 3.3) with the trained network, in the loop.

Pipeline of :meth:`ZeroGraspPolicy.predict` (RGB-D, intrinsics, extrinsics and optional masks
in; ranked grasps and per-object reconstructions out; nothing else is read):

0. **depth scale**: the depth map is divided by its global scale error, measured on the table
   of known height (``table_depth_scale``, :func:`policy.support_plane.depth_scale_from_table`);
1. **masks**: the given instance masks (``masks="sim"``: the env's segmentation, when the user
   allows it) or the policy's own from depth (``masks="depth"``: support-plane removal and
   clustering, :mod:`policy.instance_segmentation`);
2. **network**: per-object octrees -> :class:`policy.model.ZeroGraspNet` -> per object the
   reconstructed surface (points, normals) and one grasp per surface point, z = prior mean;
   with ``num_shape_samples`` also that many shapes with z sampled from the prior;
3. **decoding**: the best ``grasps_per_object`` grasps per object by graspness x quality
   (:mod:`policy.grasp_decoding`);
4. **contact refinement** of width and depth on the object's reconstruction (first the
   closing axis turned, by at most 20 deg about the approach, onto the contacts' normals:
   ``refinement.max_align_rad``), then
   ``extra_depth_m`` deeper along the approach, and the contacts' force-closure quality from
   the reconstructed normals, whose fourth power (``contact_quality_power``) multiplies the
   score (below ``refinement.min_quality``: rejected) (:mod:`policy.contact_refinement`; all off
   in ``zerograsp-no-refine``);
5. **collision detection** of the Panda hand's boxes (:mod:`zerograsp_env.hand`)
   against the reconstruction of every object plus every ``observed_stride``-th observed
   point, and the table plane; fewer than 10 points between the fingers = empty
   (``collision="depth"``: observed points only, as GSNet; ``"none"``: no check);
   **pad overlap** (beyond the paper): at the checked TCP, ``score *= min(1, overlap /
   full_overlap_m)`` with ``overlap`` how far the target's reconstruction reaches between the
   fingers from their tips (:func:`zerograsp_env.hand.pad_overlap_m`), so that a grasp holding
   the object with the pads' tips only ranks below one that holds it with the whole pad;
6. **shape samples** (beyond the paper): each surviving grasp is checked again against every
   sampled shape; ``score *= 1 - w + w * stability`` with stability the fraction of samples in
   which it stays collision-free and non-empty;
7. **re-planning** (beyond the paper): grasps repeating an earlier attempt of this episode
   are penalised (:class:`policy.memory.RepeatMemory`), so a failed grasp is not simply
   repeated from the new observation;
8. **grasp-NMS** (3 cm, 30 deg, per object), then in :meth:`ZeroGraspPolicy.act` the best
   grasp that IK and the executor's line plans can reach
   (:meth:`zerograsp_env.reachability.ReachabilityChecker.first_reachable`).

Steps 5-8 run on demand (:class:`policy.grasp_nms.RankedGrasps`): candidates are checked best
score first, 32 at a time, only until the grasps asked for are settled. Every factor of
steps 5-7 is at most 1, so the ranking is the same as checking every candidate; a decision in
hand mode (the first grasp) checks about half of them.

This module holds the pipeline and the policy; its parameters are
:class:`policy.zerograsp_config.ZeroGraspConfig` (re-exported here).

Registered names: ``zerograsp``, ``zerograsp-network-only``, ``zerograsp-depth-masks``, ``zerograsp-no-refine``,
``zerograsp-no-collision``, ``zerograsp-depth-collision``, ``zerograsp-no-table-scale``, the network ablations
``zerograsp-no-cvae``, ``zerograsp-no-multi-object`` and ``zerograsp-no-occlusion`` (the same
pipeline on networks trained without that part) and ``octree-unet`` (the octree U-Net
baseline weights, without refinement-free shortcuts: the same pipeline).
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from zerograsp_env.allocator import keep_freed_memory
from zerograsp_env.camera import depth_to_points_organised, organised_points_at, transform_points
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.executor import ExecutionConfig
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M, deepest_free_backoff, pad_overlap_m
from zerograsp_env.policies import PolicyOutput, fallback_grasp
from zerograsp_env.reachability import ReachabilityChecker

from .contact_refinement import refine_grasps
from .grasp_decoding import GraspCandidates, decode_grasps
from .grasp_nms import RankedGrasps
from .memory import RepeatMemory
from .observation import scene_from_arrays
from .perception import voxel_downsample
from .support_plane import table_corrected_depth
from .zerograsp_config import COLLISION_MODES, MASK_SOURCES, ZeroGraspConfig

__all__ = [
    "COLLISION_MODES", "MASK_SOURCES", "ZeroGraspConfig", "ZeroGraspPolicy", "ZeroGraspPrediction",
    "observed_obstacle_points",
]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def observed_obstacle_points(depth_m: np.ndarray, masks: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray,
                             min_height_m: float, stride: int = 1) -> np.ndarray:
    """(P, 3) world points [m] of the measured pixels on an object mask or above ``min_height_m``.

    Row-major pixel order, every ``stride``-th kept (the points of
    :func:`~zerograsp_env.camera.depth_to_points_world` so filtered, to rounding). The fused
    organised unprojection gives every pixel's world height for the test, and only the kept
    points are gathered: several times faster than transforming every pixel.

    Args:
        depth_m: (H, W) z-depth [m], 0 = no measurement.
        masks: (H, W) int instance labels (0 = background).
        K: (3, 3) intrinsics.
        cam_to_world: (4, 4) camera (OpenCV axes) to world transform.
        min_height_m: Background pixels count above this world height [m].
        stride: Keep every ``stride``-th point (>= 1).
    """
    if stride < 1:
        raise ValueError(f"stride: expected >= 1, found {stride}")
    world = depth_to_points_organised(depth_m, K, cam_to_world)  # (H, W, 3)
    px = np.flatnonzero((depth_m > 0) & ((masks > 0) | (world[..., 2] > min_height_m)))[::stride]
    return organised_points_at(world, px)


@dataclass
class ZeroGraspPrediction:
    """What :meth:`ZeroGraspPolicy.predict` returns (world frame, metres).

    The ranking is computed on demand (:class:`policy.grasp_nms.RankedGrasps`): ``ranking[0]``
    collision-checks only the candidates needed to settle the best grasp, while ``grasps``,
    ``grasp_rows`` and ``labels`` settle the whole ranking (``max_ranked`` grasps).

    Attributes:
        ranking: The ranked grasps, best first (TCP convention), settled on demand.
        object_labels: (O,) mask label of each object (the policy's object order).
        reconstructions: Per object ``{"label", "points_world_m" (M, 3), "normals_world" (M, 3),
            "observed_world_m" (P, 3)}``.
        masks: (H, W) int32 instance labels used (0 = background).
        depth_m: (H, W) float32 depth [m] the policy read: the observed depth divided by its
            table-measured scale error (``table_depth_scale``), else as observed.
        decoded: Grasps before refinement (for display), best first.
        refined: Grasps after refinement, before collision checks (for display).
        rejected: ``[(grasp, reason), ...]``: empty, too_wide, collision, ... (of the candidates
            checked so far).
        timings: Seconds per stage (``collision_s`` grows as the ranking is settled).
        counts: Grasps per stage (``collision_checked``, ``collision``, ``ranked``: so far).
        twin_free: Collision test of a grasp's finger-swapped twin against the same obstacles
            (the hand model is not symmetric under the swap); None without a collision check.
    """

    ranking: RankedGrasps
    object_labels: np.ndarray
    reconstructions: list[dict]
    masks: np.ndarray
    depth_m: np.ndarray
    decoded: list[Grasp] = field(default_factory=list)
    refined: list[Grasp] = field(default_factory=list)
    rejected: list[tuple[Grasp, str]] = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    twin_free: Callable[[Grasp], bool] | None = None

    @property
    def grasps(self) -> list[Grasp]:
        """All ranked grasps, best first."""
        return self.ranking.all().grasps()

    @property
    def grasp_rows(self) -> np.ndarray:
        """(G, 17) GraspNet rows of all ranked grasps, best first (column 16 = mask label of the object)."""
        return self.ranking.all().graspnet_rows(self.object_labels)

    @property
    def labels(self) -> np.ndarray:
        """(G,) mask label of each ranked grasp's object."""
        return self.object_labels[self.ranking.all().object_index]


class ZeroGraspPolicy:
    """The ZeroGrasp grasp policy (see the module docstring).

    Usable outside the env: :meth:`predict` takes plain arrays. In the env loop :meth:`act`
    reads ``rgb``, ``depth``, ``intrinsics``, ``cam_to_world``, ``robot_qpos`` and, with
    ``masks="sim"``, ``segmentation``.

    Args:
        config: Pipeline parameters.
        seed: Seed of subsampling and shape samples (deterministic given observation and seed).
        name: Name reported in results.
        model: An already loaded network (default: load ``config.weights``).
    """

    def __init__(self, config: ZeroGraspConfig = ZeroGraspConfig(), seed: int = 0, name: str = "zerograsp", model=None):
        from .weights import DEFAULT_WEIGHTS, load_model

        self.config = config
        self.name = name
        if config.threads:
            import torch

            torch.set_num_threads(int(config.threads))
        self.model = model if model is not None else load_model(config.weights or DEFAULT_WEIGHTS)
        self.model.eval()
        keep_freed_memory()  # the network's big temporaries stay in the heap (zerograsp_env.allocator)
        self._exec = ExecutionConfig()
        self._reach = ReachabilityChecker(self._exec)
        self._memory = RepeatMemory(config.repeat)
        self._seed = int(seed)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """New episode: forget earlier attempts; reseed if ``seed`` is given."""
        if seed is not None:
            self._seed = int(seed)
        self._memory.reset()

    # ---------------------------------------------------------------- masks / input
    def _masks(self, rgb, depth, K, cam_to_world, masks) -> np.ndarray:
        if masks is not None:
            m = np.asarray(masks)
            if m.shape != depth.shape:
                raise ValueError(f"masks: expected shape {depth.shape}, found {m.shape}")
            return m.astype(np.int32)
        if self.config.masks == "sim":
            raise ZeroGraspError("masks='sim' needs instance masks (the env's segmentation); pass masks= or use masks='depth'")
        from .instance_segmentation import segment_instances

        return segment_instances(depth, K, cam_to_world, rgb=rgb)

    # ----------------------------------------------------------------- predict
    def predict(
        self,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        intrinsics: np.ndarray,
        cam_to_world: np.ndarray,
        masks: np.ndarray | None = None,
    ) -> ZeroGraspPrediction:
        """Reconstruct every object and rank grasps (world frame); see the module docstring.

        Args:
            rgb: (H, W, 3) uint8 image.
            depth_m: (H, W) z-depth [m], 0 = no measurement.
            intrinsics: (3, 3) pinhole intrinsics K [px].
            cam_to_world: (4, 4) camera (OpenCV axes) to world transform.
            masks: (H, W) int instance labels (0 = background); required with ``masks="sim"``,
                ignored (recomputed from depth) when None and ``masks="depth"``.

        Raises:
            ValueError: Arrays of the wrong shape (expected vs found in the message).
            ZeroGraspError: ``masks="sim"`` without masks.
        """
        import torch

        from policy.model import build_batch

        cfg = self.config
        t0 = time.perf_counter()
        depth = np.asarray(depth_m, dtype=np.float32)
        rgb = np.asarray(rgb)
        K = np.asarray(intrinsics, dtype=np.float64)
        T = np.asarray(cam_to_world, dtype=np.float64)
        if depth.ndim != 2:
            raise ValueError(f"depth: expected shape (H, W), found {depth.shape}")
        if rgb.shape[:2] != depth.shape or rgb.ndim != 3:
            raise ValueError(f"rgb: expected shape {depth.shape + (3,)}, found {rgb.shape}")
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise ValueError(f"intrinsics / cam_to_world: expected (3, 3) / (4, 4), found {K.shape} / {T.shape}")
        timings, counts = {}, {}
        if cfg.table_depth_scale:
            background = np.asarray(masks) == 0 if masks is not None and np.shape(masks) == depth.shape else None
            depth = table_corrected_depth(depth, K, T, cfg.table_height_m, background)
        t1 = time.perf_counter()
        timings["depth_scale_s"] = t1 - t0
        seg = self._masks(rgb, depth, K, T, masks)
        timings["masks_s"] = time.perf_counter() - t1
        key = zlib.crc32(depth.tobytes())
        rng = np.random.default_rng([self._seed, key])
        scene = scene_from_arrays(rgb, depth, seg, K, cfg.max_points_per_object, cfg.min_object_pixels, rng)
        counts["objects"] = len(scene["objects"])
        empty = ZeroGraspPrediction(RankedGrasps(GraspCandidates.concatenate([]), None, cfg.max_ranked),
                                    np.zeros(0, np.int64), [], seg, depth, timings=timings, counts=counts)
        if not scene["objects"]:
            timings["total_s"] = time.perf_counter() - t0
            return empty

        # ---- network
        t1 = time.perf_counter()
        batch = build_batch([scene], self.model.config, with_targets=False)
        n_samples = cfg.num_shape_samples if self.model.config.use_cvae else 0
        gen = torch.Generator().manual_seed(int(rng.integers(1 << 62)))
        outs = self.model.predict_samples(batch, n_samples, generator=gen, with_mean=True)
        preds, samples = outs[0][0], [o[0] for o in outs[1:]]
        timings["network_s"] = time.perf_counter() - t1
        labels = np.array([o["label"] for o in scene["objects"]], dtype=np.int64)
        recons = []
        for o, p in zip(scene["objects"], preds):
            recons.append({
                "label": int(o["label"]),
                "points_world_m": transform_points(p["points_m"], T),
                "normals_world": np.asarray(p["normals"], dtype=float) @ T[:3, :3].T,
                "observed_world_m": transform_points(o["partial_points"], T),
            })

        # ---- decode
        t2 = time.perf_counter()
        cand = GraspCandidates.concatenate([
            decode_grasps(p, T, k, cfg.grasps_per_object, cfg.min_score)
            for k, p in enumerate(preds)
        ])
        counts["decoded"] = len(cand)
        decoded_out = cand.subset(np.argsort(-cand.scores)[:50]).grasps()
        rejected: list[tuple[Grasp, str]] = []

        def reject(c: GraspCandidates, sel: np.ndarray, reason: str) -> None:
            for i in np.flatnonzero(sel)[:20]:
                rejected.append((c.subset([i]).grasps()[0], reason))
            counts[reason] = counts.get(reason, 0) + int(np.sum(sel))

        # ---- contact refinement
        if cfg.refine and len(cand):
            clouds, normals = [r["points_world_m"] for r in recons], [r["normals_world"] for r in recons]
            if cfg.refinement.max_align_rad > 0:  # closing axes onto the contacts' normals, then measure
                cand.rotations = refine_grasps(cand.positions_m, cand.rotations, cand.widths_m, clouds,
                                               cand.object_index, cfg.refinement, object_normals=normals).rotations
            ref = refine_grasps(cand.positions_m, cand.rotations, cand.widths_m, clouds, cand.object_index,
                                cfg.refinement, object_normals=normals if cfg.contact_quality else None)
            cand.positions_m, cand.widths_m = ref.positions_m, ref.widths_m
            if cfg.contact_quality:
                cand.scores = cand.scores * np.clip(np.nan_to_num(ref.quality, nan=0.0), 0.0, 1.0) ** cfg.contact_quality_power
            for reason in ("empty", "too_wide", "not_antipodal"):
                reject(cand, ref.reason == reason, reason)
            cand = cand.subset(ref.valid)
            # deeper than the contacts' mean depth: more of the pads on the object (the
            # collision back-offs take it back where the hand would meet the table or a neighbour)
            cand.positions_m = cand.positions_m + cfg.extra_depth_m * cand.rotations[:, :, 0]
        cand.widths_m = np.minimum(cand.widths_m, MAX_OPENING_M)
        refined_out = cand.subset(np.argsort(-cand.scores)[:50]).grasps()
        timings["refine_s"] = time.perf_counter() - t2

        # ---- collision, stability over shape samples, repeat penalty, NMS: on demand, best first
        # every observed_stride-th observed point joins the reconstruction; all of them alone
        observed = observed_obstacle_points(depth, seg, K, T, cfg.table_height_m + 0.01,
                                            1 if cfg.collision == "depth" else cfg.observed_stride)
        recon_points = [r["points_world_m"] for r in recons]
        if cfg.collision == "depth":
            obstacles = voxel_downsample(observed, cfg.depth_voxel_m)[0]
        else:
            obstacles = np.concatenate([*recon_points, observed])
        sample_obstacles = [] if cfg.collision != "reconstruction" or cfg.stability_weight <= 0 else [
            np.concatenate([*[transform_points(p["points_m"], T) for p in s], observed])
            for s in samples]

        def check_arrays(positions_m, rotations, widths_m, points_m: np.ndarray, backoffs_m=(0.0,)):
            """Hand boxes (opened by the executor's margin) against ``points_m`` and the table."""
            return deepest_free_backoff(
                positions_m, rotations, np.minimum(widths_m + self._exec.open_margin_m, MAX_OPENING_M), points_m,
                backoffs_m, table_height_m=cfg.table_height_m, max_points_in_collision=cfg.max_points_in_collision,
                min_points_between_fingers=cfg.min_points_between_fingers)

        def twin_free(g: Grasp) -> bool:
            res = check_arrays(g.position_world_m[None], g.rotation_world[None], np.array([g.width_m]), obstacles)
            return not res.collides[0]

        timings["collision_s"] = 0.0
        counts["collision_checked"] = 0
        memory = self._memory.snapshot()  # the attempts before this observation, however late the ranking settles

        def finish(c: GraspCandidates) -> tuple[np.ndarray, GraspCandidates]:
            """Collision check with back-offs, pad overlap, shape-sample stability and repeat penalty of a
            chunk of candidates; every factor is <= 1 (see :class:`policy.grasp_nms.RankedGrasps`)."""
            t_start = time.perf_counter()
            kept = np.ones(len(c), dtype=bool)
            if cfg.collision != "none":
                # Deepest collision-free TCP per candidate: back off along the approach until the
                # hand clears the scene and the table, as long as the object stays between the pads.
                res = check_arrays(c.positions_m, c.rotations, c.widths_m, obstacles, cfg.collision_backoffs_m)
                reject(c, res.collides, "collision")
                reject(c, res.empty, "empty")
                c.positions_m = c.positions_m - res.backoff_m[:, None] * c.rotations[:, :, 0]
                c.scores = c.scores * (1.0 - cfg.backoff_penalty_per_m * res.backoff_m)
                counts["backed_off"] = counts.get("backed_off", 0) + int(np.sum(res.free & (res.backoff_m > 0)))
                kept = res.free
                c = c.subset(kept)
            if cfg.full_overlap_m > 0 and len(c):  # only the pads' tips on the object: lower the score
                overlap = np.zeros(len(c))
                for k in np.unique(c.object_index):
                    sel = c.object_index == k
                    overlap[sel] = pad_overlap_m(c.positions_m[sel], c.rotations[sel], c.widths_m[sel], recon_points[k])
                c.scores = c.scores * np.clip(overlap / cfg.full_overlap_m, 0.0, 1.0)
                counts["shallow"] = counts.get("shallow", 0) + int(np.sum(overlap < cfg.full_overlap_m))
            if sample_obstacles and len(c):
                ok = np.zeros(len(c))
                for points_m in sample_obstacles:
                    ok += check_arrays(c.positions_m, c.rotations, c.widths_m, points_m).free
                stability = ok / len(sample_obstacles)
                c.scores = c.scores * (1.0 - cfg.stability_weight + cfg.stability_weight * stability)
                counts["unstable"] = counts.get("unstable", 0) + int(np.sum(stability < 1.0))
            if len(memory) and len(c):
                c.scores, repeats = memory.penalise(c.scores, c.positions_m, c.rotations)
                counts["repeats_penalised"] = counts.get("repeats_penalised", 0) + int(repeats.sum())
            counts["collision_checked"] += len(kept)
            timings["collision_s"] += time.perf_counter() - t_start
            return kept, c

        ranking = RankedGrasps(cand, finish, cfg.max_ranked, cfg.nms_translation_m, cfg.nms_rotation_deg)
        timings["total_s"] = time.perf_counter() - t0
        return ZeroGraspPrediction(
            ranking=ranking, object_labels=labels, reconstructions=recons, masks=seg, depth_m=depth, decoded=decoded_out,
            refined=refined_out, rejected=rejected, timings=timings, counts=counts,
            twin_free=None if cfg.collision == "none" else twin_free,
        )

    def _predict_obs(self, obs: dict) -> ZeroGraspPrediction:
        masks = obs.get("segmentation") if self.config.masks == "sim" else None
        if self.config.masks == "sim" and masks is None:
            raise ZeroGraspError("masks='sim' needs obs['segmentation']")
        return self.predict(obs["rgb"], obs["depth"], obs["intrinsics"], obs["cam_to_world"], masks)

    def rank_grasps(self, obs: dict) -> np.ndarray:
        """(G, 17) GraspNet rows (world frame) best first, without reachability checks."""
        return self._predict_obs(obs).grasp_rows

    # --------------------------------------------------------------------- act
    def act(self, obs: dict) -> PolicyOutput:
        """Choose a grasp for ``ZeroGraspPick-v0``: the best ranked grasp the robot can reach.

        Falls back to a top-down grasp on the largest mask when nothing is valid (never None
        while an object is visible; ``debug["fallback"]`` says so).
        """
        cfg = self.config
        pred = self._predict_obs(obs)
        t0 = time.perf_counter()
        qpos = np.asarray(obs["robot_qpos"], dtype=float).reshape(-1)
        if len(qpos) < 7:
            raise ValueError(f"robot_qpos: expected shape (9,), found {qpos.shape}")
        checking_s_before = pred.timings.setdefault("collision_s", 0.0)
        index, chosen, unreachable = self._reach.first_reachable(
            pred.ranking, qpos[:7], cfg.max_ik_checks, cfg.max_line_checks, twin_free=pred.twin_free,
            robot=obs.get("robot", "panda"))
        checking_s = pred.timings["collision_s"]
        ranked = pred.ranking.settled()
        pred.counts["ranked"] = len(ranked)
        chosen_label = None if index is None else int(pred.object_labels[ranked.object_index[index]])
        elapsed_s = time.perf_counter() - t0
        pred.timings["ik_s"] = elapsed_s - (checking_s - checking_s_before)
        fallback = chosen is None
        if fallback:
            chosen = fallback_grasp({**obs, "depth": pred.depth_m}, pred.masks)  # the corrected depth
        if chosen is not None:
            self._memory.remember(chosen)
        pred.counts["ik_unreachable"] = len(unreachable)
        pred.timings["total_s"] = pred.timings.get("total_s", 0.0) + elapsed_s
        rejected = pred.rejected + [(g, "ik_unreachable") for g in unreachable[:20]]
        obstacles = np.concatenate([r["points_world_m"] for r in pred.reconstructions]) if pred.reconstructions else None
        return PolicyOutput(
            grasp=chosen,
            candidates=ranked.grasps(),
            rejected=rejected,
            points_world_m=obstacles,
            debug={
                "timings": pred.timings, "counts": pred.counts, "target_label": chosen_label,
                "fallback": fallback, "attempts_remembered": len(self._memory) - (chosen is not None),
            },
            masks=pred.masks,
            reconstructions=pred.reconstructions,
            refined=pred.refined,
        )


# ----------------------------------------------------------------------- variants
def _variant(name: str, weights_file: str = "zerograsp.safetensors", **overrides) -> ZeroGraspPolicy:
    cfg = dataclasses.replace(ZeroGraspConfig(), weights=str(WEIGHTS_DIR / weights_file), **overrides)
    return ZeroGraspPolicy(cfg, name=name)


# The installed policy names (entry points of ``zerograsp_env.policies`` in pyproject.toml).
def zerograsp() -> ZeroGraspPolicy:
    """The full ZeroGrasp policy with the shipped weights and the env's instance masks."""
    return _variant("zerograsp")


def zerograsp_large() -> ZeroGraspPolicy:
    """ZeroGrasp on the ``zerograsp-large`` network (latent level 3: about twice the network's
    time on a CPU; the default until 2026-12-24), with the shipped ``zerograsp_large.safetensors``;
    everything else as ``zerograsp``."""
    return _variant("zerograsp-large", "zerograsp_large.safetensors")


def zerograsp_depth_masks() -> ZeroGraspPolicy:
    """ZeroGrasp with its own instance masks from depth (:mod:`policy.instance_segmentation`)."""
    return _variant("zerograsp-depth-masks", masks="depth")


def zerograsp_network_only() -> ZeroGraspPolicy:
    """ZeroGrasp ranked by the network's score alone (graspness x quality): the paper's contact
    refinement of width and depth and the collision check stay, the hand-made factors (contact
    quality from normals, back-off penalty, pad overlap, shape-sample stability) are off."""
    return _variant("zerograsp-network-only", contact_quality=False, backoff_penalty_per_m=0.0, stability_weight=0.0,
                    full_overlap_m=0.0)


def zerograsp_no_refine() -> ZeroGraspPolicy:
    """Ablation: no contact-based refinement of width and depth."""
    return _variant("zerograsp-no-refine", refine=False)


def zerograsp_no_collision() -> ZeroGraspPolicy:
    """Ablation: no collision check."""
    return _variant("zerograsp-no-collision", collision="none")


def zerograsp_depth_collision() -> ZeroGraspPolicy:
    """Ablation: collision check on the observed points only (as GSNet)."""
    return _variant("zerograsp-depth-collision", collision="depth")


def zerograsp_no_table_scale() -> ZeroGraspPolicy:
    """Ablation: the depth map as measured, without the depth-scale correction on the table
    (the policy until 2026-12-25)."""
    return _variant("zerograsp-no-table-scale", table_depth_scale=False)


def zerograsp_no_cvae() -> ZeroGraspPolicy:
    """Network ablation: the same pipeline on the network trained without the CVAE (no latent
    code), ``zerograsp_no_cvae.safetensors``."""
    return _variant("zerograsp-no-cvae", "zerograsp_no_cvae.safetensors")


def zerograsp_no_multi_object() -> ZeroGraspPolicy:
    """Network ablation: the network trained without the multi-object transformer (each object
    encoded alone), ``zerograsp_no_multi_object.safetensors``."""
    return _variant("zerograsp-no-multi-object", "zerograsp_no_multi_object.safetensors")


def zerograsp_no_occlusion() -> ZeroGraspPolicy:
    """Network ablation: the network trained without the 3D occlusion fields,
    ``zerograsp_no_occlusion.safetensors``."""
    return _variant("zerograsp-no-occlusion", "zerograsp_no_occlusion.safetensors")


def octree_unet() -> ZeroGraspPolicy:
    """The same pipeline on the network trained without CVAE, multi-object encoder and occlusion fields."""
    return _variant("octree-unet", "octree_unet.safetensors")
