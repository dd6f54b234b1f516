"""``geometric``: antipodal grasps sampled on the observed (partial) point cloud only.

The classical baseline the learned ZeroGrasp policy must beat. It reads ONLY the observation
(depth, intrinsics, cam_to_world, segmentation, robot_qpos), never simulator state.

Algorithm (all frames world unless noted; gripper frame = GraspNet: x approach, y closing,
origin at the TCP = centre between the finger pads):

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
   and visibility of the closing extremes; grasps near an earlier failed attempt on a
   still-present object are penalised. Grasp-NMS per object.
6. Best first: a depth-map free-space test of the finger volumes (a finger sample just behind
   an observed surface is probably inside a hidden part) and
   :func:`policy.gripper_collision.check_grasps` against all observed obstacle points and the
   table -> ``collision``; then the executor's plan: IK of the pre-grasp seeded with
   ``robot_qpos``, the straight approach line and the lift line (for either of the two
   180-degree-symmetric hand orientations) -> ``ik_unreachable``. The first plannable one wins.
7. Nothing valid: a top-down grasp at the centroid of the largest mask with width 0.08 m (no
   object visible at all: where the optical axis meets the table), so an episode always
   progresses.

Deterministic given (obs, seed): the sampling RNG is seeded from the seed and a hash of the
depth map and segmentation. Within an episode the policy remembers its attempts: when the
object it last tried is still in the next (changed) observation, grasps near that attempt are
penalised (``repeat_*``); ``reset`` forgets them.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass

import numpy as np

from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.grasp import Grasp

from zerograsp_env.policies import PolicyOutput
from .grasp_nms import grasp_nms
from zerograsp_env.hand import HandGeometry, check_grasps
from zerograsp_env.reachability import ReachabilityChecker

__all__ = ["GeometricConfig", "GeometricPolicy"]

_HAND = HandGeometry()
_DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class GeometricConfig:
    """Parameters of :class:`GeometricPolicy` (lengths in [m], angles in [deg]).

    Attributes:
        num_samples_per_object: Grasp seed points sampled per object.
        voxel_size_m: Voxel size of the per-object clouds.
        collision_voxel_size_m: Voxel size of the obstacle cloud.
        max_object_points: Larger per-object clouds get coarser voxels (then are subsampled)
            down to this many points.
        min_object_pixels: Masks smaller than this (at 640 px width, scaled by area) are skipped.
        num_inplane_angles: Closing directions per approach, over 180 deg.
        tilt_angles_deg: Tilts from vertical of the extra approach directions.
        num_tilt_azimuths: Azimuths of the tilted approach directions.
        max_normal_tilt_deg: The negated-normal approach is used only this close to vertical.
        depth_offsets_m: TCP depths below the top of the grasped part, along the approach.
        ideal_depth_range_m: The depth score peaks when the TCP reaches halfway down the
            part's observed extent along the approach (to its first gap), clipped to this range.
        min_pad_overlap_m: The pads must overlap this much of that extent (80 % of a shorter one).
        friction_coefficient: mu of the antipodal test (cone half angle atan(mu)).
        width_margin_m: Commanded width = object extent + this (the executor adds 1 cm).
        max_width_m: Largest commanded width.
        max_object_width_m: Largest object extent accepted (clearance to the 0.08 m opening).
        hidden_side_margin_m: Extra extent assumed on a closing side hidden from the camera.
        min_tcp_height_m: Lowest TCP height above the table.
        table_clearance_m: Hand box corners stay this far above the table.
        gap_bin_m: Bin size along the closing direction for the connected-part search.
        gap_bins: Empty bins that separate two parts (a finger must fit in the gap).
        contact_band_m: Points this close to an extreme count as its contact.
        silhouette_band_m: The closing extremes are also measured this far beyond the finger
            slab, on both sides: their slope is the contact's tilt about the approach.
        unknown_contact_score: Antipodal score of a contact side without observed normals.
        max_points_in_collision: Obstacle points tolerated inside the hand boxes (noise).
        min_points_between_fingers: Fewer obstacle points in the closing region = empty.
        occlusion_tolerance_m: Depth tolerance of the free-space test.
        occlusion_thickness_m: A finger sample less than this behind an observed surface is
            taken as inside a hidden part of it.
        max_blocked_samples: Finger samples tolerated in hidden parts.
        nms_distance_m: Grasp-NMS translation radius.
        nms_angle_deg: Grasp-NMS rotation radius.
        max_collision_checks: Candidates (best first, all objects) collision-checked.
        max_ik_checks: Collision-free candidates (best first) tried with IK.
        max_line_checks: Candidates whose approach and lift lines are planned in full (the
            executor's planner); later ones only get IK at a few poses of the lines.
        line_check_dt_s: Sample spacing of those line plans [s].
        repeat_distance_m: A candidate this close to a failed attempt is a repeat ...
        repeat_angle_deg: ... if its approach is also within this angle.
        repeat_penalty: Score factor per earlier failed attempt it repeats.
        num_candidates_out: Candidates returned for display.
        num_rejected_out: Rejected grasps returned per reason for display.
    """

    num_samples_per_object: int = 150
    voxel_size_m: float = 0.003
    collision_voxel_size_m: float = 0.004
    max_object_points: int = 400
    min_object_pixels: int = 40
    num_inplane_angles: int = 12
    tilt_angles_deg: tuple[float, ...] = (20.0, 40.0)
    num_tilt_azimuths: int = 8
    max_normal_tilt_deg: float = 60.0
    depth_offsets_m: tuple[float, ...] = (0.01, 0.02, 0.03)
    ideal_depth_range_m: tuple[float, float] = (0.008, 0.025)
    min_pad_overlap_m: float = 0.012
    friction_coefficient: float = 0.5
    width_margin_m: float = 0.01
    max_width_m: float = MAX_OPENING_M
    max_object_width_m: float = 0.074
    hidden_side_margin_m: float = 0.012
    min_tcp_height_m: float = 0.015
    table_clearance_m: float = 0.004
    gap_bin_m: float = 0.004
    gap_bins: int = 3
    contact_band_m: float = 0.004
    silhouette_band_m: float = 0.008
    unknown_contact_score: float = 0.5
    max_points_in_collision: int = 1
    min_points_between_fingers: int = 8
    occlusion_tolerance_m: float = 0.004
    occlusion_thickness_m: float = 0.012
    max_blocked_samples: int = 2
    nms_distance_m: float = 0.008
    nms_angle_deg: float = 15.0
    max_collision_checks: int = 120
    max_ik_checks: int = 40
    max_line_checks: int = 6
    line_check_dt_s: float = 0.01
    repeat_distance_m: float = 0.015
    repeat_angle_deg: float = 25.0
    repeat_penalty: float = 0.5
    num_candidates_out: int = 50
    num_rejected_out: int = 20


# ---------------------------------------------------------------------------- point cloud
@dataclass
class _View:
    """The observation turned into geometry (world frame, metres)."""

    depth: np.ndarray  # (H, W) float32 z-depth, 0 = no return
    K: np.ndarray  # (3, 3)
    T_cam_world: np.ndarray  # (4, 4) world -> camera (OpenCV)
    cam_pos: np.ndarray  # (3,)
    points: np.ndarray  # (H, W, 3) world points (garbage where depth == 0)
    normals: np.ndarray  # (H, W, 3) unit normals, NaN where unknown
    seg: np.ndarray  # (H, W) int32


def _organised_points(depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """(H, W, 3) world points of every pixel (its depth may be 0)."""
    H, W = depth.shape
    u = np.arange(W, dtype=np.float64)[None, :]
    v = np.arange(H, dtype=np.float64)[:, None]
    z = depth.astype(np.float64)
    pc = np.stack(
        [(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], np.broadcast_to(z, (H, W))], axis=-1
    )
    return pc @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def _image_normals(
    points: np.ndarray, depth: np.ndarray, seg: np.ndarray, cam_pos: np.ndarray, step: int
) -> np.ndarray:
    """(H, W, 3) normals from neighbouring pixels (same label, no depth jump), towards the camera."""
    H, W = depth.shape
    s = step
    n = np.full((H, W, 3), np.nan)
    P = points
    c = (slice(s, H - s), slice(s, W - s))
    du = P[s:H - s, 2 * s:] - P[s:H - s, : W - 2 * s]
    dv = P[2 * s:, s:W - s] - P[: H - 2 * s, s:W - s]
    cr = np.cross(du, dv)
    d0 = depth[c]
    ok = d0 > 0
    jump = 0.01 * s
    for sl in ((slice(s, H - s), slice(2 * s, W)), (slice(s, H - s), slice(0, W - 2 * s)),
               (slice(2 * s, H), slice(s, W - s)), (slice(0, H - 2 * s), slice(s, W - s))):
        dn = depth[sl]
        ok &= (dn > 0) & (np.abs(dn - d0) < jump) & (seg[sl] == seg[c])
    cr[~ok] = 0.0
    # 3x3 box filter of the unnormalised cross products (smooths the pixel quantisation).
    acc = np.zeros_like(cr)
    cnt = np.zeros(cr.shape[:2])
    okf = ok.astype(float)
    h, w = cr.shape[:2]
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            ys = slice(max(0, dy), h + min(0, dy))
            yd = slice(max(0, -dy), h + min(0, -dy))
            xs = slice(max(0, dx), w + min(0, dx))
            xd = slice(max(0, -dx), w + min(0, -dx))
            acc[yd, xd] += cr[ys, xs]
            cnt[yd, xd] += okf[ys, xs]
    norm = np.linalg.norm(acc, axis=-1)
    good = ok & (norm > 1e-12) & (cnt >= 3)
    out = np.where(good[..., None], acc / np.maximum(norm, 1e-12)[..., None], np.nan)
    flip = np.einsum("hwi,hwi->hw", out, cam_pos - P[c]) < 0
    out[flip] *= -1.0
    n[c] = out
    return n


def _voxel_mean(points: np.ndarray, voxel: float, normals: np.ndarray | None = None):
    """Voxel-grid downsampling: mean point (and renormalised mean normal) per voxel."""
    if len(points) == 0:
        return points, normals
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    uniq, inv = np.unique(flat, return_inverse=True)
    cnt = np.bincount(inv, minlength=len(uniq)).astype(float)
    pts = np.stack([np.bincount(inv, points[:, k], len(uniq)) for k in range(3)], axis=1) / cnt[:, None]
    if normals is None:
        return pts, None
    good = np.all(np.isfinite(normals), axis=1)
    nz = np.where(good[:, None], normals, 0.0)
    nrm = np.stack([np.bincount(inv, nz[:, k], len(uniq)) for k in range(3)], axis=1)
    ln = np.linalg.norm(nrm, axis=1)
    nrm = np.where((ln > 0.5 * np.bincount(inv, good.astype(float), len(uniq)))[:, None] & (ln > 1e-9)[:, None],
                   nrm / np.maximum(ln, 1e-12)[:, None], np.nan)
    return pts, nrm


def _classify_samples(view: _View, pts: np.ndarray, tol: float, thickness: float) -> np.ndarray:
    """Free-space state of world points (..., 3) in the depth map: 0 free, 1 blocked, 2 unknown.

    Free: the camera sees a surface at or beyond the point. Blocked: the point lies less than
    ``thickness`` behind an observed surface (probably inside a hidden part). Unknown: deeper
    behind a surface, outside the image, or no depth return.
    """
    shape = pts.shape[:-1]
    p = pts.reshape(-1, 3) @ view.T_cam_world[:3, :3].T + view.T_cam_world[:3, 3]
    z = p[:, 2]
    H, W = view.depth.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(view.K[0, 0] * p[:, 0] / z + view.K[0, 2])
        v = np.round(view.K[1, 1] * p[:, 1] / z + view.K[1, 2])
    inside = (z > 0.05) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    state = np.full(len(p), 2, dtype=np.int8)
    ui = np.where(inside, u, 0).astype(np.int64)
    vi = np.where(inside, v, 0).astype(np.int64)
    D = view.depth[vi, ui].astype(np.float64)
    seen = inside & (D > 0)
    state[seen & (D >= z - tol)] = 0
    behind = z - D
    state[seen & (D < z - tol) & (behind < thickness)] = 1
    return state.reshape(shape)


# ------------------------------------------------------------------------------- frames
def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (F, 3) spanning the plane perpendicular to each approach a (F, 3)."""
    ref = np.where(np.abs(a[:, 1:2]) < 0.9, np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = ref - np.sum(ref * a, axis=1, keepdims=True) * a
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(a, e1)
    return e1, e2


def _frames(approach: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Gripper rotations (F, 3, 3), columns [approach, closing, approach x closing]."""
    e1, e2 = _perp_basis(approach)
    y = np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2
    z = np.cross(approach, y)
    return np.stack([approach, y, z], axis=2)


def _box_corner_offsets(R: np.ndarray, opening_m: float) -> np.ndarray:
    """(F,) lowest world-z offset of any hand box corner from the TCP."""
    boxes = _HAND.boxes(opening_m)  # (4, 2, 3)
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    corners = np.concatenate([np.stack([b[idx[:, 0], 0], b[idx[:, 1], 1], b[idx[:, 2], 2]], axis=1) for b in boxes])
    return np.min(np.einsum("fj,cj->fc", R[:, 2, :], corners), axis=1)


# ------------------------------------------------------------------------------- policy
class GeometricPolicy:
    """Antipodal sampling on the observed point cloud; see the module docstring.

    Args:
        config: Sampling and scoring parameters.
        seed: Seed of the sampling (act() is deterministic given the observation and seed).
    """

    name = "geometric"

    def __init__(self, config: GeometricConfig = GeometricConfig(), seed: int = 0):
        self.config = config
        self._reach = ReachabilityChecker(line_check_dt_s=config.line_check_dt_s)
        self._seed = int(seed)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """New episode: forget earlier attempts; reseed if ``seed`` is given."""
        if seed is not None:
            self._seed = int(seed)
        self._failures: list[tuple[int, np.ndarray, np.ndarray]] = []  # (label, position, R)
        self._pending: tuple[int, np.ndarray, np.ndarray] | None = None
        self._last_key: int | None = None

    # ------------------------------------------------------------------ act
    def act(self, obs: dict) -> PolicyOutput:
        """Choose a grasp from an observation of ``ZeroGraspPick-v0`` (see the module docstring).

        Args:
            obs: The observation dict; reads ``depth`` (H, W) [m], ``segmentation`` (H, W),
                ``intrinsics`` (3, 3), ``cam_to_world`` (4, 4) and ``robot_qpos`` (9,) only.

        Returns:
            The chosen grasp (never None: a fallback grasp if nothing valid was found, see
            ``debug["fallback"]``), the best collision-free candidates, a sample of rejected
            grasps with their reasons, the obstacle cloud (N, 3) [m] and debug timings/counts.

        Raises:
            ValueError: Arrays of the wrong shape (the message gives expected vs found).
        """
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
        q_now = qpos[:7]

        key = zlib.crc32(depth.tobytes()) ^ zlib.crc32(seg.tobytes())
        labels_present = set(np.unique(seg).tolist()) - {0}
        if self._pending is not None and key != self._last_key:
            if self._pending[0] in labels_present:  # the attempted object is still there: it failed
                self._failures.append(self._pending)
            self._pending = None
        self._last_key = key
        rng = np.random.default_rng([self._seed, key])

        # ---- geometry
        T_cam_world = np.linalg.inv(cam_to_world)
        P = _organised_points(depth, K, cam_to_world)
        step = max(1, round(depth.shape[1] / 320))
        normals = np.full(P.shape, np.nan)
        rows, cols = np.nonzero(seg > 0)
        if len(rows):  # normals are only needed on objects: their bounding box
            pad = step + 2
            r0, r1 = max(0, rows.min() - pad), min(depth.shape[0], rows.max() + pad + 1)
            c0, c1 = max(0, cols.min() - pad), min(depth.shape[1], cols.max() + pad + 1)
            normals[r0:r1, c0:c1] = _image_normals(
                P[r0:r1, c0:c1], depth[r0:r1, c0:c1], seg[r0:r1, c0:c1], cam_to_world[:3, 3], step
            )
        view = _View(depth, K, T_cam_world, cam_to_world[:3, 3].copy(), P, normals, seg)
        valid = depth > 0
        obstacle_mask = valid & ((seg > 0) | (P[..., 2] > 0.01))
        obstacles, _ = _voxel_mean(P[obstacle_mask], cfg.collision_voxel_size_m)
        timings["pointcloud_s"] = time.perf_counter() - t0

        min_px = max(10, int(cfg.min_object_pixels * (depth.shape[1] / 640.0) ** 2))
        objects = []
        for lab in sorted(labels_present):
            m = valid & (seg == lab)
            if m.sum() < min_px:
                continue
            pts, nrm = _voxel_mean(P[m], cfg.voxel_size_m, view.normals[m])
            if len(pts) > cfg.max_object_points:  # coarser voxels keep the extent, unlike subsampling
                coarse = cfg.voxel_size_m * np.sqrt(len(pts) / cfg.max_object_points)
                pts, nrm = _voxel_mean(P[m], coarse, view.normals[m])
            if len(pts) > cfg.max_object_points:
                keep = np.sort(rng.choice(len(pts), cfg.max_object_points, replace=False))
                pts, nrm = pts[keep], nrm[keep]
            objects.append((lab, pts, nrm, int(m.sum())))

        # ---- sample and score candidates per object
        t1 = time.perf_counter()
        rejected: dict[str, list[Grasp]] = {"too_wide": [], "empty": [], "collision": [], "ik_unreachable": []}
        counts = {"objects": len(objects), "frames": 0, "candidates": 0}
        pool = []  # per object: dict of arrays
        for lab, pts, nrm, _ in objects:
            cand = self._object_candidates(lab, pts, nrm, view, rng, rejected, counts)
            if cand is not None:
                pool.append(cand)
        timings["sampling_s"] = time.perf_counter() - t1

        # ---- collision check, best first
        t2 = time.perf_counter()
        survivors = self._collision_filter(pool, obstacles, view, rejected, counts)
        timings["collision_s"] = time.perf_counter() - t2

        # ---- IK, best first
        t3 = time.perf_counter()
        chosen, chosen_label = None, None
        n_full = 0
        for g, lab in survivors[: cfg.max_ik_checks]:
            full = n_full < cfg.max_line_checks
            n_full += full
            ok_g = self._reach.reachable(g, q_now, full)
            if ok_g is None:
                if len(rejected["ik_unreachable"]) < cfg.num_rejected_out:
                    rejected["ik_unreachable"].append(g)
                counts["ik_unreachable"] = counts.get("ik_unreachable", 0) + 1
                continue
            chosen, chosen_label = ok_g, lab
            break
        timings["ik_s"] = time.perf_counter() - t3

        fallback = chosen is None
        if fallback:
            chosen, chosen_label = self._fallback(objects, view)
        candidates = [g for g, _ in survivors[: cfg.num_candidates_out]]
        if chosen is not None:
            self._pending = (chosen_label, chosen.position_world_m.copy(), chosen.rotation_world.copy())
        timings["total_s"] = time.perf_counter() - t0
        return PolicyOutput(
            grasp=chosen,
            candidates=candidates,
            rejected=[(g, r) for r, gs in rejected.items() for g in gs],
            points_world_m=obstacles,
            debug={
                "timings": timings,
                "counts": counts,
                "target_label": chosen_label,
                "object_labels": [o[0] for o in objects],
                "fallback": fallback,
                "failures_remembered": len(self._failures),
            },
        )

    # -------------------------------------------------------------- candidates
    def _approach_set(self, view: _View) -> np.ndarray:
        """(A, 3) tilted approach directions (the top-down one excluded)."""
        cfg = self.config
        dirs = []
        cam_h = view.cam_pos[:2] / max(np.linalg.norm(view.cam_pos[:2]), 1e-9)
        base_az = np.arctan2(cam_h[1], cam_h[0])
        for tilt in np.radians(cfg.tilt_angles_deg):
            for k in range(cfg.num_tilt_azimuths):
                az = base_az + 2 * np.pi * k / cfg.num_tilt_azimuths
                dirs.append([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
        return np.array(dirs).reshape(-1, 3)

    def _object_candidates(self, lab, pts, nrm, view, rng, rejected, counts):
        """Sample, measure and score the grasp candidates of one object (dict of arrays) or None."""
        cfg = self.config
        M = len(pts)
        S = cfg.num_samples_per_object
        seeds = rng.choice(M, S, replace=M < S)
        tilted = self._approach_set(view)
        # Approaches per seed: top-down, negated normal (if near vertical, else a tilted one), tilted.
        a_list = [np.tile(_DOWN, (S, 1))]
        n_seed = nrm[seeds]
        a_norm = -n_seed
        cos_max = np.cos(np.radians(cfg.max_normal_tilt_deg))
        ok_norm = np.all(np.isfinite(a_norm), axis=1) & (-a_norm[:, 2] >= cos_max)
        ok_norm &= -a_norm[:, 2] < np.cos(np.radians(8.0))  # not a duplicate of top-down
        pick = rng.integers(0, len(tilted), size=(S, 2))
        a_list.append(np.where(ok_norm[:, None], np.nan_to_num(a_norm), tilted[pick[:, 0]]))
        a_list.append(tilted[pick[:, 1]])
        A = len(a_list)
        Kang = cfg.num_inplane_angles
        approach = np.stack(a_list, axis=1)  # (S, A, 3)
        approach /= np.linalg.norm(approach, axis=2, keepdims=True)
        offsets = rng.uniform(0, np.pi / Kang, size=(S, A, 1))
        angles = offsets + np.arange(Kang)[None, None, :] * (np.pi / Kang)  # (S, A, K)
        a_f = np.repeat(approach.reshape(-1, 3), Kang, axis=0)
        R = _frames(a_f, angles.reshape(-1))  # (F, 3, 3)
        seed_f = np.repeat(seeds, A * Kang)
        F = len(R)
        counts["frames"] += F

        out = self._measure(pts, nrm, pts[seed_f], R, view)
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
        centroid = pts.mean(axis=0)
        cand["score"] = self._score(cand, centroid, lab)
        keep = self._nms(cand["pos"], cand["R"], cand["score"])
        cand = {k: v[keep] for k, v in cand.items()}
        cand["label"] = np.full(len(keep), lab)
        return cand

    def _measure(self, pts, nrm, seed_pos, R, view):
        """Width, depth, centring and contact quality of every (frame, depth offset)."""
        cfg = self.config
        ph = _HAND.pad_half_length_m
        hf = _HAND.finger_height_m / 2
        bw, g = cfg.gap_bin_m, cfg.gap_bins
        nb = int(np.ceil((cfg.max_object_width_m + 0.02) / bw))
        B = 2 * nb + 1
        depths = np.asarray(cfg.depth_offsets_m, dtype=np.float64)
        Dn = len(depths)
        F = len(R)
        normal_ok = np.all(np.isfinite(nrm), axis=1)
        nrm32 = np.where(normal_ok[:, None], nrm, 0.0).astype(np.float32)
        pts32 = pts.astype(np.float32)
        px, py, pz = pts32[:, 0], pts32[:, 1], pts32[:, 2]
        nx, nyy, nz = nrm32[:, 0], nrm32[:, 1], nrm32[:, 2]
        # Table limit on the TCP position along the approach (conservative: widest opening).
        o = _box_corner_offsets(R, cfg.max_width_m)
        a_z = R[:, 2, 0]
        lim_z = np.maximum(cfg.table_clearance_m - o, cfg.min_tcp_height_m)

        keys = ("pos", "R", "width", "tcp_depth", "ideal_depth", "q_lo", "q_hi", "n_lo", "n_hi",
                "s_lo", "s_hi", "hid_lo", "hid_hi", "width_obj", "status")
        res = {k: [] for k in keys}
        chunk = max(1, 1500000 // max(len(pts), 1))
        big = np.float32(1e3)
        hw = hf + cfg.silhouette_band_m
        sil_in = hf - 0.004  # silhouette bands: |z| in [hf - 4 mm, hf + band]
        sil_dz = sil_in + hw  # distance between the two band centres
        levels = np.array([-ph, 0.0, ph])
        for s in range(0, F, chunk):
            e = min(F, s + chunk)
            Rc, sp = R[s:e], seed_pos[s:e]
            f = e - s
            # Seed-centred gripper-frame coordinates R^T (p - s), by broadcasting (no BLAS:
            # tiny matrices, and BLAS threads thrash on a shared 2-core machine).
            Y, Z = Rc[:, :, 1].astype(np.float32), Rc[:, :, 2].astype(np.float32)
            sy = np.sum(sp * Rc[:, :, 1], axis=1).astype(np.float32)
            sz = np.sum(sp * Rc[:, :, 2], axis=1).astype(np.float32)
            zf = px[None] * Z[:, 0:1] + py[None] * Z[:, 1:2] + pz[None] * Z[:, 2:3] - sz[:, None]
            yf = px[None] * Y[:, 0:1] + py[None] * Y[:, 1:2] + pz[None] * Y[:, 2:3] - sy[:, None]
            # Wide slab: the finger slab |z| <= hf plus silhouette bands on both sides of it.
            slab = (np.abs(zf) <= hw) & (np.abs(yf) <= nb * bw)
            # From here on: flat (ragged) arrays over the slab entries, grouped by frame. Every
            # frame holds at least its seed (y = z = 0), so no group is empty.
            fi, mi = np.nonzero(slab)
            starts = np.searchsorted(fi, np.arange(f))
            ye = yf[fi, mi]
            ze = zf[fi, mi]
            ins = np.abs(ze) <= hf  # inside the finger slab
            band_a, band_b = ze <= -sil_in, ze >= sil_in
            A = Rc[:, :, 0].astype(np.float32)
            sx = np.sum(sp * Rc[:, :, 0], axis=1).astype(np.float32)
            xe = (px[None] * A[:, 0:1] + py[None] * A[:, 1:2] + pz[None] * A[:, 2:3] - sx[:, None])[fi, mi]
            nye = (nx[None] * Y[:, 0:1] + nyy[None] * Y[:, 1:2] + nz[None] * Y[:, 2:3])[fi, mi]
            noke = normal_ok[mi]
            be = np.clip(np.round(ye / bw).astype(np.int64) + nb, 0, B - 1)
            occ = np.zeros((f, B), dtype=bool)
            occ[fi[ins], be[ins]] = True
            occ[:, nb] = True  # the seed's own bin
            emp = np.concatenate([~occ, np.ones((f, g), dtype=bool)], axis=1).astype(np.int32)
            cs = np.concatenate([np.zeros((f, 1), np.int32), np.cumsum(emp, axis=1)], axis=1)
            run = (cs[:, g:g + B] - cs[:, :B]) == g  # run[j]: bins j..j+g-1 all empty
            r_idx = nb + np.argmax(run[:, nb:], axis=1)
            emp_l = np.concatenate([np.ones((f, g), dtype=bool), ~occ], axis=1).astype(np.int32)
            csl = np.concatenate([np.zeros((f, 1), np.int32), np.cumsum(emp_l, axis=1)], axis=1)
            run_l = (csl[:, g + 1:g + 1 + B] - csl[:, 1:1 + B]) == g  # bins j-g+1..j all empty
            l_idx = nb - np.argmax(run_l[:, nb::-1], axis=1)
            inseg_w = (be > l_idx[fi]) & (be < r_idx[fi])
            inseg = inseg_w & ins
            x_top = np.minimum.reduceat(np.where(inseg, xe, big), starts)
            has = x_top < big
            # The part's observed extent along the approach, down to its first gap (a U block's
            # prong seen from its tip: the pads must not slide past it into the gap).
            bx = np.floor((xe - np.where(has, x_top, 0)[fi]) / bw).astype(np.int64)
            Bx = int(np.ceil((depths[-1] + ph) / bw)) + g + 1
            occ_x = np.zeros((f, Bx), dtype=bool)
            okx = inseg & (bx >= 0) & (bx < Bx)
            occ_x[fi[okx], bx[okx]] = True
            emp_x = np.concatenate([~occ_x, np.ones((f, g), dtype=bool)], axis=1).astype(np.int32)
            csx = np.concatenate([np.zeros((f, 1), np.int32), np.cumsum(emp_x, axis=1)], axis=1)
            gap_at = np.argmax((csx[:, g:g + Bx] - csx[:, :Bx]) == g, axis=1)  # first empty run
            before_gap = inseg & (bx < gap_at[fi])
            x_bot = np.maximum.reduceat(np.where(before_gap, xe, -big), starts)
            x_bot = np.where(x_bot > -big / 2, x_bot, x_top)
            # Only a top face seen in the slab (the side faces are edge-on or hidden): the
            # part is taken to go down to the table (at most 5 cm).
            with np.errstate(divide="ignore", invalid="ignore"):
                to_table = np.where(a_z[s:e] < -1e-6, (sp[:, 2] + a_z[s:e] * x_top) / -a_z[s:e], 0.0)
            flat = (x_bot - x_top) < 0.008
            x_bot = np.where(flat, x_top + np.clip(to_table, x_bot - x_top, 0.05), x_bot)
            # Ideal TCP depth: halfway down the part's observed extent along the approach.
            ideal = np.clip(0.5 * (x_bot - x_top), cfg.ideal_depth_range_m[0], cfg.ideal_depth_range_m[1])
            # TCP z = seed z + a_z * tcp_x (+ closing z * centre, ignored: table re-checked later)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_max = np.where(a_z[s:e] < -1e-6, (lim_z[s:e] - sp[:, 2]) / a_z[s:e], np.inf)
            # Silhouette slope of each closing extreme across the finger slab: the contact
            # normal's tilt about the approach, seen even where the side face is not (measured
            # once down to the deepest pads, not per depth).
            fr_w = inseg_w & (xe <= (np.minimum(x_top + depths[-1], x_max) + ph).astype(np.float32)[fi])
            q_sil = []
            for red, fill in ((np.minimum, big), (np.maximum, -big)):
                ya = red.reduceat(np.where(fr_w & band_a, ye, fill), starts)
                yb = red.reduceat(np.where(fr_w & band_b, ye, fill), starts)
                okab = (np.abs(ya) < big / 2) & (np.abs(yb) < big / 2)
                slope = (yb - ya) / sil_dz
                q_sil.append(np.where(okab, 1.0 / np.sqrt(1.0 + slope**2), np.nan))
            band = cfg.contact_band_m
            for k in range(Dn):
                tcp_x = np.minimum(x_top + depths[k], x_max)
                # The pads must overlap the part's observed extent: min_pad_overlap_m of it, or
                # most of it when it is shorter (at least 4 mm: its hidden part goes deeper).
                extent = np.maximum(x_bot - x_top, 0.004)
                overlap = np.minimum(tcp_x + ph, x_top + extent) - np.maximum(tcp_x - ph, x_top)
                reach = overlap >= np.minimum(cfg.min_pad_overlap_m, 0.8 * extent) - 1e-9
                tx = tcp_x.astype(np.float32)[fi]
                fr = inseg & (xe <= tx + ph)
                nfr = np.add.reduceat(fr.astype(np.int32), starts)
                y_lo = np.minimum.reduceat(np.where(fr, ye, big), starts)
                y_hi = np.maximum.reduceat(np.where(fr, ye, -big), starts)
                pad = fr & (xe >= tx - ph) & noke
                c_hi = pad & (ye >= y_hi[fi] - band)
                c_lo = pad & (ye <= y_lo[fi] + band)
                n_hi = np.add.reduceat(c_hi.astype(np.int32), starts)
                n_lo = np.add.reduceat(c_lo.astype(np.int32), starts)
                # Mean normal component along the outward closing direction at each contact.
                q_hi = np.add.reduceat(np.where(c_hi, nye, 0), starts) / np.maximum(n_hi, 1)
                q_lo = np.add.reduceat(np.where(c_lo, -nye, 0), starts) / np.maximum(n_lo, 1)
                q_hi = np.where(n_hi > 0, q_hi, np.nan)
                q_lo = np.where(n_lo > 0, q_lo, np.nan)
                # Hidden closing sides: is the space just beyond each extreme seen as free?
                y_lo_s = np.where(nfr > 0, y_lo, 0.0)
                y_hi_s = np.where(nfr > 0, y_hi, 0.0)
                probe = np.zeros((f, 2, 3, 3))
                probe[:, :, :, 0] = tcp_x[:, None, None] + levels[None, None, :]
                probe[:, 0, :, 1] = (y_lo_s - 0.004)[:, None]
                probe[:, 1, :, 1] = (y_hi_s + 0.004)[:, None]
                pw = np.matmul(probe.reshape(f, 6, 3), np.transpose(Rc, (0, 2, 1))) + sp[:, None, :]
                st = _classify_samples(view, pw, cfg.occlusion_tolerance_m, 0.05).reshape(f, 2, 3)
                hidden = np.any(st != 0, axis=2)  # (f, 2)
                hm = cfg.hidden_side_margin_m
                lo_ext = y_lo_s - hm * hidden[:, 0]
                hi_ext = y_hi_s + hm * hidden[:, 1]
                width_obj = hi_ext - lo_ext
                centre = 0.5 * (hi_ext + lo_ext)
                status = np.full(f, "ok", dtype=object)
                status[width_obj > cfg.max_object_width_m] = "too_wide"
                status[(~has) | (~reach) | (nfr < 3)] = "empty"
                width_cmd = np.minimum(width_obj + cfg.width_margin_m, cfg.max_width_m)
                local_tcp = np.stack([tcp_x, centre, np.zeros(f)], axis=1)
                pos = np.einsum("fij,fj->fi", Rc, local_tcp) + sp
                res["pos"].append(pos)
                res["R"].append(Rc)
                res["width"].append(width_cmd)
                res["tcp_depth"].append(tcp_x - x_top)
                res["ideal_depth"].append(ideal)
                res["q_lo"].append(q_lo)
                res["q_hi"].append(q_hi)
                res["s_lo"].append(q_sil[0])
                res["s_hi"].append(q_sil[1])
                res["n_lo"].append(n_lo)
                res["n_hi"].append(n_hi)
                res["hid_lo"].append(hidden[:, 0])
                res["hid_hi"].append(hidden[:, 1])
                res["width_obj"].append(width_obj)
                res["status"].append(status)
        if not res["pos"]:
            return None
        return {k: np.concatenate(v) for k, v in res.items()}

    def _score(self, c, centroid, lab):
        """(C,) score in [0, ~1] of measured candidates."""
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
        # Repeats of failed attempts on this (still present) object.
        cos_rep = np.cos(np.radians(cfg.repeat_angle_deg))
        for flab, fpos, fR in self._failures:
            if flab != lab:
                continue
            near = (np.linalg.norm(c["pos"] - fpos, axis=1) < cfg.repeat_distance_m) & (a @ fR[:, 0] > cos_rep)
            score = np.where(near, score * cfg.repeat_penalty, score)
        return score

    def _nms(self, pos, R, score):
        """Indices of the grasps kept by greedy grasp-NMS among the best candidates, best first."""
        cfg = self.config
        order = np.argsort(-score, kind="stable")[: 3 * cfg.max_collision_checks]
        keep = grasp_nms(pos[order], R[order], score[order], translation_m=cfg.nms_distance_m,
                         rotation_deg=cfg.nms_angle_deg, max_keep=cfg.max_collision_checks)
        return order[keep]

    # --------------------------------------------------------------- collision
    def _collision_filter(self, pool, obstacles, view, rejected, counts):
        """Collision-free candidates [(Grasp, label)], best first."""
        cfg = self.config
        if not pool:
            return []
        allc = {k: np.concatenate([p[k] for p in pool]) for k in ("pos", "R", "width", "score", "label")}
        order = np.argsort(-allc["score"], kind="stable")[: cfg.max_collision_checks]
        pos, R, width = allc["pos"][order], allc["R"][order], allc["width"][order]
        score, label = allc["score"][order], allc["label"][order]
        opening = np.minimum(width + self._reach.execution.open_margin_m, cfg.max_width_m)

        # Depth-map free-space test of the finger volumes.
        tip = _HAND.pad_half_length_m
        xs = tip - np.array([0.0, 0.015, 0.03, 0.045])
        zs = np.array([-0.008, 0.0, 0.008])
        samples = []
        for sgn in (-1.0, 1.0):
            for inner in (0.002, _HAND.finger_thickness_m - 0.002):
                for xv in xs:
                    for zv in zs:
                        samples.append((xv, sgn, inner, zv))
        smp = np.array(samples)  # (Ns, 4)
        local = np.zeros((len(order), len(smp), 3))
        local[:, :, 0] = smp[None, :, 0]
        local[:, :, 1] = smp[None, :, 1] * (opening[:, None] / 2 + smp[None, :, 2])
        local[:, :, 2] = smp[None, :, 3]
        world = np.einsum("gij,gsj->gsi", R, local) + pos[:, None, :]
        st = _classify_samples(view, world, cfg.occlusion_tolerance_m, cfg.occlusion_thickness_m)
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

    def _fallback(self, objects, view: _View) -> tuple[Grasp, int | None]:
        """Top-down grasp at the centroid of the largest mask, fully open.

        Without any visible object (e.g. one knocked out of the camera's view) it aims where
        the optical axis meets the table, so that the episode still progresses.
        """
        lab = None
        if objects:
            lab, pts, _, _ = max(objects, key=lambda o: o[3])
        else:
            m = (view.seg > 0) & (view.depth > 0)
            pts = view.points[m]
        if len(pts):
            c = pts.mean(axis=0)
            top = float(pts[:, 2].max())
        else:
            axis = view.T_cam_world[2, :3]  # optical axis in the world (row 2 of R_cam_world)
            origin = view.cam_pos
            t = -origin[2] / axis[2] if abs(axis[2]) > 1e-6 else 0.5
            c = origin + t * axis if abs(axis[2]) > 1e-6 else origin.copy()
            top = 0.04
        c = np.array(c, dtype=float)
        c[2] = max(self.config.min_tcp_height_m + 0.005, top - 0.02)
        R = np.column_stack([_DOWN, [0.0, 1.0, 0.0], np.cross(_DOWN, [0.0, 1.0, 0.0])])
        return Grasp(c, R, float(self.config.max_width_m), 0.0), lab

