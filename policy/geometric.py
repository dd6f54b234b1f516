"""``geometric``: antipodal grasps sampled on the observed (partial) point cloud only.

The classical baseline the learned ZeroGrasp policy must beat. It reads ONLY the observation
(depth, intrinsics, cam_to_world, segmentation, robot_qpos), never simulator state. This
module holds the policy loop, the scoring, the collision filter and the reachability choice;
its other stages live in :mod:`policy.perception` (geometry of the observation),
:mod:`policy.geometric_candidates` (sampling and slab measurement), :mod:`policy.memory`
(repeat penalty) and :mod:`policy.geometric_config` (parameters).

Algorithm (all frames world unless noted; gripper frame = GraspNet: x approach, y closing,
origin at the TCP = centre between the finger pads):

0. Divide the depth map by its global scale error, measured on the table of known height
   (``table_depth_scale``, :func:`policy.support_plane.depth_scale_from_table`).
1. Unproject the depth map to an organised (H, W, 3) point image; normals from the cross
   product of neighbouring pixels (same label, no depth jump), 3x3-smoothed and oriented
   towards the camera. Per segmentation label: voxel-downsampled points + normals. Obstacles
   for the collision check = every object point plus non-table points (z > 1 cm); the table
   is the plane z = 0.
2. Per object: ``num_samples_per_object`` seed points; per seed a few approach directions
   (top-down, along the negated seed normal, one tilted direction) x ``num_inplane_angles``
   closing directions.
3. Per frame, in the gripper frame centred on the seed: object points in the finger slab
   (|z| <= finger height / 2) are binned along y; the seed's connected run of occupied bins
   (a gap must fit a finger) is the part to grasp. Its top (smallest x) sets the depth: the
   TCP goes ``depth_offsets_m`` below it, pulled back so that no hand box corner dips under
   the table and the TCP stays ``min_tcp_height_m`` above it.
4. Width = y extent of that part between the fingertips and the palm; if the space just
   beyond one extreme is hidden from the camera (the far side of a ball or a can), that side
   gets ``hidden_side_margin_m`` extra. The grasp is re-centred on the extent. Too wide ->
   ``too_wide``; no points between the fingers -> ``empty``.
5. Score = antipodal quality of the two pad contacts (observed normals within the friction
   cone of mu, bounded by the slope of the part's silhouette across the finger slab, which is
   seen even where a side face is not), vertical-ness, centredness on the object's centroid,
   pad depth (full when the TCP is halfway down the part's observed extent), width clearance
   and visibility of the closing extremes; repeats of an earlier attempt of the episode are
   penalised (:class:`policy.memory.RepeatMemory`). Grasp-NMS per object.
6. Best first: a depth-map free-space test of the finger volumes (a finger sample just behind
   an observed surface is probably inside a hidden part) and
   :func:`zerograsp_env.hand.check_grasps` against all observed obstacle points and the table
   -> ``collision``; then the executor's plan
   (:meth:`zerograsp_env.reachability.ReachabilityChecker.first_reachable`: IK of the pre-grasp
   seeded with ``robot_qpos``, the straight approach line and the lift line, for either of the
   two 180-degree-symmetric hand orientations) -> ``ik_unreachable``. The first plannable one
   wins.
7. Nothing valid: :func:`zerograsp_env.policies.fallback_grasp` (top-down, fully open, at the
   centroid of the largest mask, closing across its narrow side); with no object visible at
   all the grasp is None (the evaluation then logs a failed attempt, and the episode goes on).

Deterministic given (obs, seed) and the episode's earlier attempts: the sampling RNG is seeded
from the seed and a hash of the depth map and segmentation. Every returned grasp is
remembered for the repeat penalty; ``reset`` forgets them.

``rank_grasps(obs)`` returns the candidates that pass the collision checks of step 6 (before
IK), best first, as world-frame GraspNet rows whose column 16 is the object's segmentation
label (what ``zerograsp-grasp-ap`` and ``zerograsp-ranking`` evaluate); it remembers nothing.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass

import numpy as np

from zerograsp_env.grasp import Grasp, graspnet_array_from_grasps
from zerograsp_env.hand import HandGeometry, check_grasps
from zerograsp_env.policies import PolicyOutput, fallback_grasp
from zerograsp_env.reachability import ReachabilityChecker

from .geometric_candidates import measure_frames, sample_frames
from .geometric_config import GeometricConfig
from .grasp_nms import grasp_nms
from .memory import RepeatMemory
from .perception import DepthView, depth_view, free_space_state, voxel_downsample
from .support_plane import table_corrected_depth

__all__ = ["GeometricConfig", "GeometricPolicy"]

_HAND = HandGeometry()


@dataclass
class _Ranking:
    """What :meth:`GeometricPolicy._rank` found: the collision-free candidates and the rest
    :meth:`GeometricPolicy.act` reports (``t0``: perf_counter at the start [s]; ``depth_m``: the
    (H, W) depth [m] it read, after the table depth-scale correction)."""

    t0: float
    survivors: list[tuple[Grasp, int]]
    obstacles: np.ndarray
    rejected: dict[str, list[Grasp]]
    counts: dict
    timings: dict[str, float]
    object_labels: list[int]
    seg: np.ndarray
    qpos: np.ndarray
    depth_m: np.ndarray


class GeometricPolicy:
    """Antipodal sampling on the observed point cloud; see the module docstring.

    Args:
        config: Sampling and scoring parameters.
        seed: Seed of the sampling (act() is deterministic given the observation, the seed and
            the episode's earlier attempts).
    """

    name = "geometric"

    def __init__(self, config: GeometricConfig = GeometricConfig(), seed: int = 0):
        self.config = config
        self._reach = ReachabilityChecker()
        self._memory = RepeatMemory(config.repeat)
        self._seed = int(seed)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """New episode: forget earlier attempts; reseed if ``seed`` is given."""
        if seed is not None:
            self._seed = int(seed)
        self._memory.reset()

    # ------------------------------------------------------------------ act
    def act(self, obs: dict) -> PolicyOutput:
        """Choose a grasp from an observation of ``ZeroGraspPick-v0`` (see the module docstring).

        Args:
            obs: The observation dict; reads ``depth`` (H, W) [m], ``segmentation`` (H, W),
                ``intrinsics`` (3, 3), ``cam_to_world`` (4, 4) and ``robot_qpos`` (9,) only.

        Returns:
            The chosen grasp (the fallback grasp if nothing valid was found, see
            ``debug["fallback"]``; None only when no object is visible), the best
            collision-free candidates, a sample of rejected grasps with their reasons, the
            obstacle cloud (N, 3) [m] and debug timings/counts.

        Raises:
            ValueError: Arrays of the wrong shape (the message gives expected vs found).
        """
        cfg = self.config
        ranked = self._rank(obs)
        survivors, obstacles, rejected, counts, timings = (
            ranked.survivors, ranked.obstacles, ranked.rejected, ranked.counts, ranked.timings)

        # ---- IK, best first
        t3 = time.perf_counter()
        index, chosen, unreachable = self._reach.first_reachable(
            [g for g, _ in survivors], ranked.qpos[:7], cfg.max_ik_checks, cfg.max_line_checks,
            twin_free=lambda g: self._hand_free(g, obstacles), robot=obs.get("robot", "panda"))
        chosen_label = None if index is None else survivors[index][1]
        rejected["ik_unreachable"] += unreachable[: cfg.num_rejected_out]
        if unreachable:
            counts["ik_unreachable"] = len(unreachable)
        timings["ik_s"] = time.perf_counter() - t3

        fallback = chosen is None
        if fallback:
            chosen = fallback_grasp({**obs, "depth": ranked.depth_m}, ranked.seg)  # the corrected depth
        if chosen is not None:
            self._memory.remember(chosen)
        timings["total_s"] = time.perf_counter() - ranked.t0
        return PolicyOutput(
            grasp=chosen,
            candidates=[g for g, _ in survivors[: cfg.num_candidates_out]],
            rejected=[(g, r) for r, gs in rejected.items() for g in gs],
            points_world_m=obstacles,
            debug={
                "timings": timings,
                "counts": counts,
                "target_label": chosen_label,
                "object_labels": ranked.object_labels,
                "fallback": fallback,
                "attempts_remembered": len(self._memory) - (chosen is not None),
            },
        )

    def rank_grasps(self, obs: dict) -> np.ndarray:
        """The collision-free candidates of :meth:`act` as GraspNet rows, best first, without
        the reachability (IK) stage and without remembering anything.

        Args:
            obs: The observation dict, as for :meth:`act` (``robot_qpos`` is checked, not used).

        Returns:
            (G, 17) float64 rows in the world frame, by decreasing score: col 0 score (in
            [0, ~1], repeats of this episode's earlier :meth:`act` choices penalised), 1 width
            [m], 2 height 0.02 m, 3 depth 0.02 m, 4:13 gripper rotation in the world (row-major;
            columns approach, closing, normal), 13:16 grasp point ``t`` [m] (the TCP is
            ``t + (depth - PAD_HALF_LENGTH_M) * approach``), col 16 the segmentation label of
            the object the grasp is on. (0, 17) when there is none.

        Raises:
            ValueError: Arrays of the wrong shape (as :meth:`act`).
        """
        survivors = self._rank(obs).survivors
        return graspnet_array_from_grasps([g for g, _ in survivors], object_ids=[lab for _, lab in survivors])

    def _rank(self, obs: dict) -> _Ranking:
        """Steps 1-6 of the module docstring up to (not including) IK: the collision-free
        candidates [(Grasp, label)], best first, with what :meth:`act` reports about them."""
        cfg = self.config
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        depth = np.asarray(obs["depth"], dtype=np.float32)
        seg = np.asarray(obs["segmentation"]).astype(np.int32)
        K = np.asarray(obs["intrinsics"], dtype=np.float64)
        cam_to_world = np.asarray(obs["cam_to_world"], dtype=np.float64)
        qpos = np.asarray(obs["robot_qpos"], dtype=np.float64).reshape(-1)
        if depth.ndim != 2 or seg.shape != depth.shape:
            raise ValueError(f"depth/segmentation: expected equal (H, W) shapes, found {depth.shape}, {seg.shape}")
        if K.shape != (3, 3) or cam_to_world.shape != (4, 4):
            raise ValueError(f"intrinsics/cam_to_world: expected (3, 3)/(4, 4), found {K.shape}/{cam_to_world.shape}")
        if len(qpos) < 7:
            raise ValueError(f"robot_qpos: expected shape (9,), found {qpos.shape}")
        if cfg.table_depth_scale:
            depth = table_corrected_depth(depth, K, cam_to_world, 0.0, seg == 0)
        key = zlib.crc32(depth.tobytes()) ^ zlib.crc32(seg.tobytes())
        rng = np.random.default_rng([self._seed, key])

        # ---- geometry
        view = depth_view(depth, K, cam_to_world, seg)
        P = view.points
        valid = depth > 0
        obstacle_mask = valid & ((seg > 0) | (P[..., 2] > 0.01))
        obstacles, _ = voxel_downsample(P[obstacle_mask], cfg.collision_voxel_size_m)
        timings["pointcloud_s"] = time.perf_counter() - t0

        min_px = max(10, int(cfg.min_object_pixels * (depth.shape[1] / 640.0) ** 2))
        objects = []
        for lab in sorted(set(np.unique(seg).tolist()) - {0}):
            m = valid & (seg == lab)
            if m.sum() < min_px:
                continue
            pts, nrm = voxel_downsample(P[m], cfg.voxel_size_m, view.normals[m])
            if len(pts) > cfg.max_object_points:  # coarser voxels keep the extent, unlike subsampling
                coarse = cfg.voxel_size_m * np.sqrt(len(pts) / cfg.max_object_points)
                pts, nrm = voxel_downsample(P[m], coarse, view.normals[m])
            if len(pts) > cfg.max_object_points:
                keep = np.sort(rng.choice(len(pts), cfg.max_object_points, replace=False))
                pts, nrm = pts[keep], nrm[keep]
            objects.append((lab, pts, nrm))

        # ---- sample and score candidates per object
        t1 = time.perf_counter()
        rejected: dict[str, list[Grasp]] = {"too_wide": [], "empty": [], "collision": [], "ik_unreachable": []}
        counts = {"objects": len(objects), "frames": 0, "candidates": 0}
        pool = []  # per object: dict of arrays
        for lab, pts, nrm in objects:
            cand = self._object_candidates(lab, pts, nrm, view, rng, rejected, counts)
            if cand is not None:
                pool.append(cand)
        timings["sampling_s"] = time.perf_counter() - t1

        # ---- collision check, best first
        t2 = time.perf_counter()
        survivors = self._collision_filter(pool, obstacles, view, rejected, counts)
        timings["collision_s"] = time.perf_counter() - t2
        return _Ranking(t0, survivors, obstacles, rejected, counts, timings, [o[0] for o in objects], seg, qpos, depth)

    # -------------------------------------------------------------- candidates
    def _object_candidates(self, lab, pts, nrm, view: DepthView, rng, rejected, counts) -> dict | None:
        """Sample, measure and score the grasp candidates of one object (dict of arrays) or None."""
        cfg = self.config
        seed_idx, R = sample_frames(nrm, view.cam_pos, cfg, rng)
        counts["frames"] += len(R)
        out = measure_frames(pts, nrm, pts[seed_idx], R, view, cfg)
        if out is None:
            return None
        # out: per (frame, depth) arrays, flattened
        status = out["status"]
        for reason in ("too_wide", "empty"):
            idx = np.flatnonzero(status == reason)
            if len(idx) and len(rejected[reason]) < cfg.num_rejected_out:
                take = rng.choice(idx, min(len(idx), cfg.num_rejected_out - len(rejected[reason])), replace=False)
                for i in take:
                    rejected[reason].append(Grasp(out["pos"][i], out["R"][i], float(out["width"][i]), 0.0))
            counts[reason] = counts.get(reason, 0) + len(idx)
        ok = status == "ok"
        counts["candidates"] += int(ok.sum())
        if not ok.any():
            return None
        cand = {k: v[ok] for k, v in out.items() if k != "status"}
        cand["score"] = self._score(cand, pts.mean(axis=0))
        keep = self._nms(cand["pos"], cand["R"], cand["score"])
        cand = {k: v[keep] for k, v in cand.items()}
        cand["label"] = np.full(len(keep), lab)
        return cand

    def _score(self, c: dict, centroid: np.ndarray) -> np.ndarray:
        """(C,) score in [0, ~1] of measured candidates (step 5), repeats penalised.

        Args:
            c: The ``ok`` entries of :func:`policy.geometric_candidates.measure_frames`.
            centroid: (3,) centroid of the object's points [m].
        """
        cfg = self.config
        phi = np.arctan(cfg.friction_coefficient)
        hi_cos, lo_cos = np.cos(phi), np.cos(2 * phi)

        def side(q, n, q_sil):
            # Observed normals where there are some; the silhouette slope bounds them (and
            # stands in, slightly discounted, where the contact face is not seen).
            has_n = (n >= 2) & np.isfinite(q)
            has_s = np.isfinite(q_sil)
            cos = np.where(has_n & has_s, np.minimum(q, q_sil),
                           np.where(has_n, q, np.where(has_s, 0.97 * q_sil, np.nan)))
            s = np.clip((cos - lo_cos) / (hi_cos - lo_cos), 0.0, 1.0)
            return np.where(np.isfinite(cos), s, cfg.unknown_contact_score)

        s_lo = side(c["q_lo"], c["n_lo"], c["s_lo"])
        s_hi = side(c["q_hi"], c["n_hi"], c["s_hi"])
        antipodal = 0.5 * (np.minimum(s_lo, s_hi) + 0.5 * (s_lo + s_hi))
        a = c["R"][:, :, 0]
        vertical = np.clip((-a[:, 2] - 0.5) / 0.5, 0.0, 1.0)
        d = centroid - c["pos"]
        d_perp = np.linalg.norm(d - np.sum(d * a, axis=1, keepdims=True) * a, axis=1)
        centred = np.clip(1.0 - d_perp / 0.04, 0.0, 1.0)
        # Peaks when the TCP is at the ideal depth; deeper slides the pads off the part's end.
        rel = c["tcp_depth"] / c["ideal_depth"]
        depth = np.clip(np.where(rel <= 1.0, rel, 2.0 - rel), 0.0, 1.0)
        clearance = np.clip((cfg.max_object_width_m - c["width_obj"]) / 0.02, 0.0, 1.0)
        visible = 1.0 - 0.5 * (c["hid_lo"].astype(float) + c["hid_hi"].astype(float))
        score = (0.35 * antipodal + 0.15 * vertical + 0.15 * centred + 0.15 * depth
                 + 0.1 * clearance + 0.1 * visible)
        # Repeats of earlier attempts of the episode (policy.memory).
        score, _ = self._memory.penalise(score, c["pos"], c["R"])
        return score

    def _nms(self, pos, R, score):
        """Indices of the grasps kept by greedy grasp-NMS among the best candidates, best first."""
        cfg = self.config
        order = np.argsort(-score, kind="stable")[: 3 * cfg.max_collision_checks]
        keep = grasp_nms(pos[order], R[order], score[order], translation_m=cfg.nms_distance_m,
                         rotation_deg=cfg.nms_angle_deg, max_keep=cfg.max_collision_checks)
        return order[keep]

    # --------------------------------------------------------------- collision
    def _hand_free(self, grasp: Grasp, obstacles: np.ndarray) -> bool:
        """The hand-vs-points + table test of :meth:`_collision_filter` for one grasp (used for
        finger-swapped twins: the finger free-space test is symmetric, the hand boxes are not)."""
        cfg = self.config
        near = obstacles[np.linalg.norm(obstacles[:, :2] - grasp.position_world_m[:2], axis=1) < 0.3]
        opening = min(grasp.width_m + self._reach.execution.open_margin_m, cfg.max_width_m)
        r = check_grasps(grasp.position_world_m[None], grasp.rotation_world[None], [opening], near,
                         table_height_m=0.0, table_clearance_m=cfg.table_clearance_m,
                         max_points_in_collision=cfg.max_points_in_collision,
                         min_points_between_fingers=cfg.min_points_between_fingers)
        return not r.collides[0]

    def _collision_filter(self, pool, obstacles, view, rejected, counts):
        """Collision-free candidates [(Grasp, label)], best first (step 6, before IK).

        Args:
            pool: Per object the scored, NMS-filtered candidate arrays (``pos``, ``R``,
                ``width``, ``score``, ``label``).
            obstacles: (N, 3) observed obstacle points [m].
            view: The depth observation (finger free-space test).
            rejected, counts: Display lists and counters, updated in place.
        """
        cfg = self.config
        if not pool:
            return []
        allc = {k: np.concatenate([p[k] for p in pool]) for k in ("pos", "R", "width", "score", "label")}
        order = np.argsort(-allc["score"], kind="stable")[: cfg.max_collision_checks]
        pos, R, width = allc["pos"][order], allc["R"][order], allc["width"][order]
        score, label = allc["score"][order], allc["label"][order]
        opening = np.minimum(width + self._reach.execution.open_margin_m, cfg.max_width_m)

        # Depth-map free-space test of the finger volumes.
        tip = _HAND.fingertip_m
        xs = tip - np.array([0.0, 0.015, 0.03, 0.045])
        zs = np.array([-0.008, 0.0, 0.008])
        samples = []
        for sgn in (-1.0, 1.0):
            for inner in (0.002, _HAND.pad_thickness_m - 0.002):  # inside the pad's thickness
                for xv in xs:
                    for zv in zs:
                        samples.append((xv, sgn, inner, zv))
        smp = np.array(samples)  # (Ns, 4)
        local = np.zeros((len(order), len(smp), 3))
        local[:, :, 0] = smp[None, :, 0]
        local[:, :, 1] = smp[None, :, 1] * (opening[:, None] / 2 + smp[None, :, 2])
        local[:, :, 2] = smp[None, :, 3]
        world = np.einsum("gij,gsj->gsi", R, local) + pos[:, None, :]
        st = free_space_state(view, world, cfg.occlusion_tolerance_m, cfg.occlusion_thickness_m)
        blocked = (st == 1).sum(axis=1) > cfg.max_blocked_samples

        # Model-free hand-vs-points + table check, on obstacles near the object.
        coll = np.zeros(len(order), dtype=bool)
        empty = np.zeros(len(order), dtype=bool)
        for lab in np.unique(label):
            sel = np.flatnonzero((label == lab) & ~blocked)
            if len(sel) == 0:
                continue
            centre = pos[sel].mean(axis=0)
            near = obstacles[np.linalg.norm(obstacles[:, :2] - centre[:2], axis=1) < 0.3]
            r = check_grasps(
                pos[sel], R[sel], opening[sel], near,
                table_height_m=0.0, table_clearance_m=cfg.table_clearance_m,
                max_points_in_collision=cfg.max_points_in_collision,
                min_points_between_fingers=cfg.min_points_between_fingers,
            )
            coll[sel] = r.collides
            empty[sel] = r.empty & ~r.collides
        bad_coll = blocked | coll
        counts["collision"] = counts.get("collision", 0) + int(bad_coll.sum())
        counts["empty"] = counts.get("empty", 0) + int(empty.sum())
        out = []
        for i in range(len(order)):
            g = Grasp(pos[i].copy(), R[i].copy(), float(width[i]), float(score[i]))
            if bad_coll[i]:
                if len(rejected["collision"]) < cfg.num_rejected_out:
                    rejected["collision"].append(g)
            elif empty[i]:
                if len(rejected["empty"]) < cfg.num_rejected_out:
                    rejected["empty"].append(g)
            else:
                out.append((g, int(label[i])))
        return out
