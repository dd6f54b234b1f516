"""``zerograsp``: the ZeroGrasp policy (paper Sec. 3.3) with the trained network, in the loop.

Pipeline of :meth:`ZeroGraspPolicy.predict` (RGB-D, intrinsics, extrinsics and optional masks
in; ranked grasps and per-object reconstructions out; nothing else is read):

1. **masks**: the given instance masks (``masks="sim"``: the env's segmentation, when the user
   allows it) or the policy's own from depth (``masks="depth"``: support-plane removal and
   clustering, :mod:`policy.instance_segmentation`);
2. **network**: per-object octrees -> :class:`policy.model.ZeroGraspNet` -> per object the
   reconstructed surface (points, normals) and one grasp per surface point, z = prior mean;
   with ``num_shape_samples`` also that many shapes with z sampled from the prior;
3. **decoding**: the best ``grasps_per_object`` grasps per object by graspness x quality
   (:mod:`policy.grasp_decoding`);
4. **contact refinement** of width and depth on the object's reconstruction, and the contacts'
   force-closure quality from the reconstructed normals, which multiplies the score (below
   ``refinement.min_quality``: rejected) (:mod:`policy.contact_refinement`; all off in
   ``zerograsp-no-refine``);
5. **collision detection** of the Panda hand's boxes (:mod:`policy.gripper_collision`)
   against the reconstruction of every object plus every ``observed_stride``-th observed
   point, and the table plane; fewer than 10 points between the fingers = empty
   (``collision="depth"``: observed points only, as GSNet; ``"none"``: no check);
6. **shape samples** (beyond the paper): each surviving grasp is checked again against every
   sampled shape; ``score *= 1 - w + w * stability`` with stability the fraction of samples in
   which it stays collision-free and non-empty;
7. **re-planning** (beyond the paper): grasps near an earlier attempt of this episode are
   penalised, so a failed grasp is not simply repeated from the new observation;
8. **grasp-NMS** (3 cm, 30 deg, per object), then in :meth:`ZeroGraspPolicy.act` the best
   grasp that IK and the executor's line plans can reach (:mod:`policy.reachability`).

Registered names: ``zerograsp``, ``zerograsp-depth-masks``, ``zerograsp-no-refine``,
``zerograsp-no-collision``, ``zerograsp-depth-collision`` and ``octree-unet`` (the octree U-Net
baseline weights, without refinement-free shortcuts: the same pipeline).
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from zerograsp_env.camera import depth_to_points_camera
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.executor import ExecutionConfig
from zerograsp_env.grasp import Grasp

from zerograsp_env.policies import PolicyOutput, fallback_grasp
from .contact_refinement import ContactRefinementConfig, refine_grasps
from .grasp_decoding import GraspCandidates, decode_grasps
from .grasp_nms import grasp_nms, rotation_angle_rad
from zerograsp_env.hand import deepest_free_backoff
from .observation import scene_from_arrays
from zerograsp_env.reachability import ReachabilityChecker

__all__ = ["COLLISION_MODES", "MASK_SOURCES", "ZeroGraspConfig", "ZeroGraspPolicy", "ZeroGraspPrediction"]

MASK_SOURCES = ("sim", "depth")
COLLISION_MODES = ("reconstruction", "depth", "none")
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


@dataclass(frozen=True)
class ZeroGraspConfig:
    """Parameters of :class:`ZeroGraspPolicy` (lengths [m], angles [deg]).

    Attributes:
        weights: Weights file (default ``policy/weights/zerograsp.safetensors``).
        masks: ``"sim"`` (masks given with the observation) or ``"depth"`` (own segmentation).
        refine: Contact-based refinement of width and depth.
        collision: ``"reconstruction"`` (+ subsampled observed points), ``"depth"`` (observed
            points only) or ``"none"``.
        num_shape_samples: Extra CVAE shape samples for the stability score (0: off; ignored
            by networks without a CVAE, and unless ``collision="reconstruction"``).
        stability_weight: ``w`` of the stability factor.
        max_points_per_object: Observed points per object fed to the network (subsampled).
        min_object_pixels: Smaller masks are ignored.
        grasps_per_object: Decoded surface points per object, best score first.
        extra_approaches_deg: Extra approaches per decoded point (see
            :func:`policy.grasp_decoding.decode_grasps`).
        min_score: Decoded grasps scoring below this are dropped.
        observed_stride: Every n-th observed point joins the reconstruction as obstacle.
        collision_backoffs_m: TCP offsets back along the approach tried, in order, for a
            colliding grasp; the first collision-free one with the object still between the
            pads is kept (table dips, palm on a tall neighbour) [m].
        backoff_penalty_per_m: Score factor ``1 - penalty * backoff`` (deeper is better).
        depth_voxel_m: Voxel size of the observed obstacle cloud with ``collision="depth"``.
        max_points_in_collision: Obstacle points tolerated inside the hand boxes.
        min_points_between_fingers: Fewer points between the fingers = empty grasp.
        table_height_m: Height of the table plane in the world frame (calibration).
        nms_translation_m, nms_rotation_deg: Grasp-NMS radii.
        max_ranked: Grasps kept after NMS.
        max_ik_checks: Ranked grasps tried with IK in :meth:`ZeroGraspPolicy.act`.
        max_line_checks: Of those, this many get full line plans (the rest spot checks).
        repeat_distance_m, repeat_angle_deg, repeat_penalty: A grasp within both radii of an
            earlier attempt of the episode has its score multiplied by the penalty.
        threads: torch CPU threads (None: torch's default).
        refinement: Gaps and limits of the contact refinement.
    """

    weights: str | None = None
    masks: str = "sim"
    refine: bool = True
    collision: str = "reconstruction"
    num_shape_samples: int = 2
    stability_weight: float = 0.5
    max_points_per_object: int = 2048
    min_object_pixels: int = 50
    grasps_per_object: int = 48
    extra_approaches_deg: tuple[float, ...] = (0.0, 35.0, -35.0)
    min_score: float = 0.0
    observed_stride: int = 5
    collision_backoffs_m: tuple[float, ...] = (0.0, 0.005, 0.01)
    backoff_penalty_per_m: float = 20.0
    depth_voxel_m: float = 0.004
    max_points_in_collision: int = 2
    min_points_between_fingers: int = 10
    table_height_m: float = 0.0
    nms_translation_m: float = 0.03
    nms_rotation_deg: float = 30.0
    max_ranked: int = 60
    max_ik_checks: int = 30
    max_line_checks: int = 6
    repeat_distance_m: float = 0.02
    repeat_angle_deg: float = 30.0
    repeat_penalty: float = 0.3
    threads: int | None = None
    refinement: ContactRefinementConfig = field(default_factory=ContactRefinementConfig)

    def __post_init__(self) -> None:
        if self.masks not in MASK_SOURCES:
            raise ZeroGraspError(f"masks must be one of {list(MASK_SOURCES)}, found {self.masks!r}")
        if self.collision not in COLLISION_MODES:
            raise ZeroGraspError(f"collision must be one of {list(COLLISION_MODES)}, found {self.collision!r}")
        if self.num_shape_samples < 0:
            raise ZeroGraspError(f"num_shape_samples must be >= 0, found {self.num_shape_samples}")


@dataclass
class ZeroGraspPrediction:
    """What :meth:`ZeroGraspPolicy.predict` returns (world frame, metres).

    Attributes:
        grasp_rows: (G, 17) GraspNet rows, best first (column 16 = mask label of the object).
        grasps: The same G grasps as :class:`zerograsp_env.grasp.Grasp` (TCP convention).
        labels: (G,) mask label of each grasp's object.
        reconstructions: Per object ``{"label", "points_world_m" (M, 3), "normals_world" (M, 3),
            "observed_world_m" (P, 3)}``.
        masks: (H, W) int32 instance labels used (0 = background).
        decoded: Grasps before refinement (for display), best first.
        refined: Grasps after refinement, before collision checks (for display).
        rejected: ``[(grasp, reason), ...]``: empty, too_wide, collision, unstable.
        timings: Seconds per stage.
        counts: Grasps per stage.
    """

    grasp_rows: np.ndarray
    grasps: list[Grasp]
    labels: np.ndarray
    reconstructions: list[dict]
    masks: np.ndarray
    decoded: list[Grasp] = field(default_factory=list)
    refined: list[Grasp] = field(default_factory=list)
    rejected: list[tuple[Grasp, str]] = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)


def _to_world(points_cam: np.ndarray, T: np.ndarray) -> np.ndarray:
    return np.asarray(points_cam, dtype=float) @ T[:3, :3].T + T[:3, 3]


def _voxel_down(points: np.ndarray, voxel: float) -> np.ndarray:
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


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
        self._exec = ExecutionConfig()
        self._reach = ReachabilityChecker(self._exec)
        self._seed = int(seed)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """New episode: forget earlier attempts; reseed if ``seed`` is given."""
        if seed is not None:
            self._seed = int(seed)
        self._attempts: list[tuple[np.ndarray, np.ndarray]] = []  # (TCP position, rotation)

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
        seg = self._masks(rgb, depth, K, T, masks)
        timings["masks_s"] = time.perf_counter() - t0
        key = zlib.crc32(depth.tobytes())
        rng = np.random.default_rng([self._seed, key])
        scene = scene_from_arrays(rgb, depth, seg, K, cfg.max_points_per_object, cfg.min_object_pixels, rng)
        counts["objects"] = len(scene["objects"])
        empty = ZeroGraspPrediction(np.zeros((0, 17)), [], np.zeros(0, np.int64), [], seg, timings=timings, counts=counts)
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
                "points_world_m": _to_world(p["points_m"], T),
                "normals_world": np.asarray(p["normals"], dtype=float) @ T[:3, :3].T,
                "observed_world_m": _to_world(o["partial_points"], T),
            })

        # ---- decode
        t2 = time.perf_counter()
        cand = GraspCandidates.concatenate([
            decode_grasps(p, T, k, cfg.grasps_per_object, cfg.min_score, extra_approaches_deg=cfg.extra_approaches_deg)
            for k, p in enumerate(preds)
        ])
        counts["decoded"] = len(cand)
        decoded_out = cand.subset(np.argsort(-cand.scores)[:50]).grasps()
        rejected: list[tuple[Grasp, str]] = []

        def reject(sel: np.ndarray, reason: str) -> None:
            for i in np.flatnonzero(sel)[:20]:
                rejected.append((cand.subset([i]).grasps()[0], reason))
            counts[reason] = counts.get(reason, 0) + int(np.sum(sel))

        # ---- contact refinement
        if cfg.refine and len(cand):
            ref = refine_grasps(cand.positions_m, cand.rotations, cand.widths_m,
                                [r["points_world_m"] for r in recons], cand.object_index, cfg.refinement,
                                object_normals=[r["normals_world"] for r in recons])
            cand.positions_m, cand.widths_m = ref.positions_m, ref.widths_m
            cand.scores = cand.scores * np.clip(np.nan_to_num(ref.quality, nan=0.0), 0.0, 1.0)
            for reason in ("empty", "too_wide", "not_antipodal"):
                reject(ref.reason == reason, reason)
            cand = cand.subset(ref.valid)
        cand.widths_m = np.minimum(cand.widths_m, 0.08)
        refined_out = cand.subset(np.argsort(-cand.scores)[:50]).grasps()
        timings["refine_s"] = time.perf_counter() - t2

        # ---- collision
        t3 = time.perf_counter()
        observed = _to_world(depth_to_points_camera(depth, K), T)  # row-major order of depth > 0
        obj_or_high = (seg[depth > 0] > 0) | (observed[:, 2] > cfg.table_height_m + 0.01)
        observed = observed[obj_or_high]

        def check(c: GraspCandidates, shapes: list[np.ndarray], backoffs_m=(0.0,)):
            """Hand boxes (opened by the executor's margin) against ``shapes`` + observed points."""
            if cfg.collision == "depth":
                obstacles = _voxel_down(observed, cfg.depth_voxel_m)
            else:
                obstacles = np.concatenate([*shapes, observed[:: cfg.observed_stride]])
            return deepest_free_backoff(
                c.positions_m, c.rotations, np.minimum(c.widths_m + self._exec.open_margin_m, 0.08), obstacles,
                backoffs_m, table_height_m=cfg.table_height_m, max_points_in_collision=cfg.max_points_in_collision,
                min_points_between_fingers=cfg.min_points_between_fingers)

        if cfg.collision != "none" and len(cand):
            # Deepest collision-free TCP per candidate: back off along the approach until the
            # hand clears the scene and the table, as long as the object stays between the pads.
            res = check(cand, [r["points_world_m"] for r in recons], cfg.collision_backoffs_m)
            reject(res.collides, "collision")
            reject(res.empty, "empty")
            cand.positions_m = cand.positions_m - res.backoff_m[:, None] * cand.rotations[:, :, 0]
            cand.scores = cand.scores * (1.0 - cfg.backoff_penalty_per_m * res.backoff_m)
            counts["backed_off"] = int(np.sum(res.free & (res.backoff_m > 0)))
            cand = cand.subset(res.free)
        timings["collision_s"] = time.perf_counter() - t3

        # ---- stability over shape samples
        t4 = time.perf_counter()
        if samples and len(cand) and cfg.collision == "reconstruction":
            order = np.argsort(-cand.scores, kind="stable")[: 3 * cfg.max_ranked]
            cand = cand.subset(order)
            ok = np.zeros(len(cand))
            for s in samples:
                res = check(cand, [_to_world(p["points_m"], T) for p in s])
                ok += res.free
            stability = ok / len(samples)
            cand.scores = cand.scores * (1.0 - cfg.stability_weight + cfg.stability_weight * stability)
            counts["unstable"] = int(np.sum(stability < 1.0))
        timings["samples_check_s"] = time.perf_counter() - t4

        # ---- re-planning memory, NMS
        if self._attempts and len(cand):
            for pos, R in self._attempts:
                near = (np.linalg.norm(cand.positions_m - pos, axis=1) < cfg.repeat_distance_m) & (
                    rotation_angle_rad(cand.rotations, np.broadcast_to(R, cand.rotations.shape)) < np.radians(cfg.repeat_angle_deg))
                cand.scores = np.where(near, cand.scores * cfg.repeat_penalty, cand.scores)
                counts["repeats_penalised"] = counts.get("repeats_penalised", 0) + int(near.sum())
        keep = grasp_nms(cand.positions_m, cand.rotations, cand.scores, cand.object_index,
                         cfg.nms_translation_m, cfg.nms_rotation_deg, max_keep=cfg.max_ranked)
        cand = cand.subset(keep)
        counts["ranked"] = len(cand)
        timings["total_s"] = time.perf_counter() - t0
        return ZeroGraspPrediction(
            grasp_rows=cand.graspnet_rows(labels), grasps=cand.grasps(), labels=labels[cand.object_index],
            reconstructions=recons, masks=seg, decoded=decoded_out, refined=refined_out, rejected=rejected,
            timings=timings, counts=counts,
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
        chosen, chosen_label, n_full, unreachable = None, None, 0, []
        for g, lab in list(zip(pred.grasps, pred.labels))[: cfg.max_ik_checks]:
            full = n_full < cfg.max_line_checks
            n_full += full
            ok = self._reach.reachable(g, qpos[:7], full)
            if ok is None:
                unreachable.append(g)
                continue
            chosen, chosen_label = ok, int(lab)
            break
        pred.timings["ik_s"] = time.perf_counter() - t0
        fallback = chosen is None
        if fallback:
            chosen = fallback_grasp({**obs, "segmentation": pred.masks})
        if chosen is not None:
            self._attempts.append((chosen.position_world_m.copy(), chosen.rotation_world.copy()))
        pred.counts["ik_unreachable"] = len(unreachable)
        pred.timings["total_s"] = pred.timings.get("total_s", 0.0) + pred.timings["ik_s"]
        rejected = pred.rejected + [(g, "ik_unreachable") for g in unreachable[:20]]
        obstacles = np.concatenate([r["points_world_m"] for r in pred.reconstructions]) if pred.reconstructions else None
        return PolicyOutput(
            grasp=chosen,
            candidates=pred.grasps,
            rejected=rejected,
            points_world_m=obstacles,
            debug={
                "timings": pred.timings, "counts": pred.counts, "target_label": chosen_label,
                "fallback": fallback, "attempts_remembered": len(self._attempts) - 1,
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


def zerograsp_depth_masks() -> ZeroGraspPolicy:
    """ZeroGrasp with its own instance masks from depth (:mod:`policy.instance_segmentation`)."""
    return _variant("zerograsp-depth-masks", masks="depth")


def zerograsp_no_refine() -> ZeroGraspPolicy:
    """Ablation: no contact-based refinement of width and depth."""
    return _variant("zerograsp-no-refine", refine=False)


def zerograsp_no_collision() -> ZeroGraspPolicy:
    """Ablation: no collision check."""
    return _variant("zerograsp-no-collision", collision="none")


def zerograsp_depth_collision() -> ZeroGraspPolicy:
    """Ablation: collision check on the observed points only (as GSNet)."""
    return _variant("zerograsp-depth-collision", collision="depth")


def octree_unet() -> ZeroGraspPolicy:
    """The same pipeline on the network trained without CVAE, multi-object encoder and occlusion fields."""
    return _variant("octree-unet", "octree_unet.safetensors", num_shape_samples=0)
