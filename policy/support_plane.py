"""Support-plane stage of the depth segmentation: a deterministic RANSAC + total-least-squares
fit of the dominant near-horizontal plane (the table) to world-frame points [m].

The plane is estimated, never assumed: its height and tilt come from the points. Hypotheses
are 3-point planes within ``max_plane_tilt_deg`` of ``up_world``, scored by their inlier
count on a seeded subsample; the best one is refined by least squares on its inliers.

:func:`depth_scale_from_table` compares that fit with the table's known height (a
calibration) to measure a depth map's global scale error; :func:`table_corrected_depth`
divides it out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .segmentation_config import DepthSegmentationConfig

__all__ = ["PlaneFit", "depth_scale_from_table", "fit_support_plane", "table_corrected_depth"]


@dataclass(frozen=True)
class PlaneFit:
    """A support plane ``normal . p + offset = 0`` (world frame).

    Attributes:
        normal: (3,) unit normal, pointing to the side of ``up_world`` [-].
        offset: Plane offset [m]; the signed height of a point is ``normal . p + offset``.
        num_inliers: Refinement points within the inlier threshold after refinement.
    """

    normal: np.ndarray
    offset: float
    num_inliers: int

    def height(self, points_m: np.ndarray) -> np.ndarray:
        """Signed height [m] of (..., 3) points above the plane (positive on the up side)."""
        return np.asarray(points_m) @ self.normal + self.offset


def _fit_plane_lstsq(points: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least-squares plane through (N, 3) points; normal oriented along ``up``."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, eigvecs = np.linalg.eigh(centred.T @ centred)  # ascending eigenvalues
    n = eigvecs[:, 0]
    if n @ up < 0:
        n = -n
    return n, float(-n @ centroid)


def _sorted_sample(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """``np.sort(rng.choice(n, k, replace=False))``: k distinct indices in [0, n), ascending.

    The draw is the same (same generator stream); the sort is a mask scan, which is cheaper
    than sorting k integers. The ascending order keeps the subsample in the input's order,
    which later steps depend on (which points the score sample picks, summation order).
    """
    mask = np.zeros(n, dtype=bool)
    mask[rng.choice(n, k, replace=False)] = True
    return np.flatnonzero(mask)


# Points per block of the hypothesis scoring: keeps the (block, I) distance matrix cache-sized
# and the matrix product small enough for BLAS to run it on one thread (threads cost more than
# they save on a product with inner dimension 3, above all on a loaded machine).
_SCORE_BLOCK_MACS = 1 << 18


def _inlier_counts(sample: np.ndarray, normals: np.ndarray, offsets: np.ndarray, thr: float) -> np.ndarray:
    """Inliers per hypothesis: ``(np.abs(sample @ normals.T + offsets) < thr).sum(axis=0)``.

    Args:
        sample: (S, 3) score points [m].
        normals: (I, 3) hypothesis unit normals.
        offsets: (I,) hypothesis offsets [m].
        thr: Inlier distance threshold [m].

    Returns:
        (I,) int64 inlier counts. Computed block-wise over the points with in-place buffers.
        Each entry of a block's product is the same 3-term dot product as in the one-shot
        expression (the BLAS kernel's per-entry order does not depend on the row count; not
        a BLAS guarantee, so tests/test_support_plane.py checks the counts and the fit
        bitwise against the one-shot reference).
    """
    num_hyp = len(normals)
    block = max(1, _SCORE_BLOCK_MACS // (3 * num_hyp))
    normals_t = normals.T
    dist = np.empty((min(block, len(sample)), num_hyp))
    close = np.empty(dist.shape, dtype=bool)
    counts = np.zeros(num_hyp, dtype=np.int64)
    for start in range(0, len(sample), block):
        rows = sample[start : start + block]
        d, c = dist[: len(rows)], close[: len(rows)]
        np.matmul(rows, normals_t, out=d)
        d += offsets
        np.abs(d, out=d)
        np.less(d, thr, out=c)
        counts += np.count_nonzero(c, axis=0)
    return counts


def fit_support_plane(points_m: np.ndarray, config: DepthSegmentationConfig = DepthSegmentationConfig()) -> PlaneFit | None:
    """Deterministic RANSAC + least-squares fit of the dominant near-horizontal plane.

    Args:
        points_m: (N, 3) points in the world frame [m] (the workspace points).
        config: RANSAC parameters (iterations, threshold, tilt limit, seed, ...).

    Returns:
        The plane, or None when no hypothesis within the tilt limit has at least
        ``config.min_plane_inliers`` inliers.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_m: expected shape (N, 3), found {pts.shape}")
    if len(pts) < max(3, config.min_plane_inliers):
        return None
    up = np.asarray(config.up_world, dtype=np.float64)
    up = up / np.linalg.norm(up)
    rng = np.random.default_rng(config.ransac_seed)
    if len(pts) > config.ransac_refine_points:
        pts = np.take(pts, _sorted_sample(rng, len(pts), config.ransac_refine_points), axis=0)
    sample = pts
    if len(pts) > config.ransac_score_points:
        sample = np.take(pts, _sorted_sample(rng, len(pts), config.ransac_score_points), axis=0)
    tri = sample[rng.integers(0, len(sample), size=(config.ransac_iterations, 3))]  # (I, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
    ok &= normals @ up >= math.cos(math.radians(config.max_plane_tilt_deg))
    if not ok.any():
        return None
    normals, anchors = normals[ok], tri[ok, 0]
    offsets = -np.einsum("ij,ij->i", normals, anchors)
    thr = config.ransac_inlier_threshold_m
    counts = _inlier_counts(sample, normals, offsets, thr)  # (I,)
    best = int(np.argmax(counts))  # first maximum: deterministic
    n, d = normals[best], float(offsets[best])
    inliers = np.abs(pts @ n + d) < thr
    for _ in range(config.ransac_refine_iterations):
        if inliers.sum() < 3:
            break
        n, d = _fit_plane_lstsq(pts[inliers], up)
        inliers = np.abs(pts @ n + d) < thr
    if inliers.sum() < config.min_plane_inliers or n @ up < math.cos(math.radians(config.max_plane_tilt_deg)):
        return None
    return PlaneFit(normal=n, offset=d, num_inliers=int(inliers.sum()))


def depth_scale_from_table(
    depth_m: np.ndarray,
    intrinsics: np.ndarray,
    cam_to_world: np.ndarray,
    table_height_m: float = 0.0,
    background: np.ndarray | None = None,
    search_m: float = 0.1,
    max_points: int = 20000,
    max_scale_error: float = 0.2,
    config: DepthSegmentationConfig = DepthSegmentationConfig(),
) -> float:
    """The global depth-scale factor ``s`` of a depth map, measured on the table of known height.

    A depth sensor's scale error (GIGA's dex noise multiplies the whole image by one gamma
    draw of std 3 %) moves every point along its camera ray: ``measured = s * true``. At 0.7 m
    that is about 2 cm, which puts a grasp beside a small object. The table's height in the
    world frame is a calibration the robot has (:attr:`ZeroGraspConfig.table_height_m`), so the
    scale is recovered from the plane fitted to the measured table: a scale about the camera
    centre keeps the plane's orientation and multiplies its distance to the camera by ``s``.
    ``depth_m / s`` is the corrected depth.

    Args:
        depth_m: (H, W) z-depth [m], 0 = no measurement.
        intrinsics: (3, 3) pinhole intrinsics K [px].
        cam_to_world: (4, 4) camera (OpenCV axes) to world transform.
        table_height_m: World height of the table top [m] (the world's z axis is up).
        background: (H, W) bool, True where a pixel may be table (e.g. ``masks == 0``); None:
            every pixel.
        search_m: Only measured points within this height of the table join the fit [m]
            (3 % of 0.7 m is 2 cm; objects' tops farther away do not).
        max_points: The fit uses a seeded subsample of at most this many points.
        max_scale_error: A factor farther than this from 1 (no table in view, a wrong
            calibration) is not trusted: 1.0 is returned.
        config: RANSAC parameters of :func:`fit_support_plane`.

    Returns:
        ``s`` (1.0 when no table plane is found or the camera is not above it).

    Raises:
        ValueError: Arrays of the wrong shape.
    """
    from zerograsp_env.camera import depth_to_points_organised

    depth = np.asarray(depth_m, dtype=np.float64)
    K = np.asarray(intrinsics, dtype=np.float64)
    T = np.asarray(cam_to_world, dtype=np.float64)
    if depth.ndim != 2 or K.shape != (3, 3) or T.shape != (4, 4):
        raise ValueError(f"depth / intrinsics / cam_to_world: expected (H, W) / (3, 3) / (4, 4), "
                         f"found {depth.shape} / {K.shape} / {T.shape}")
    ok = np.isfinite(depth) & (depth > 0)
    if background is not None:
        background = np.asarray(background, dtype=bool)
        if background.shape != depth.shape:
            raise ValueError(f"background: expected shape {depth.shape}, found {background.shape}")
        ok &= background
    camera_height_m = float(T[2, 3]) - table_height_m
    if camera_height_m <= 0:
        return 1.0
    world = depth_to_points_organised(np.where(ok, depth, 0.0), K, T)
    ok &= np.abs(world[..., 2] - table_height_m) < search_m
    at = np.flatnonzero(ok)
    if len(at) > max_points:
        at = at[_sorted_sample(np.random.default_rng(config.ransac_seed), len(at), max_points)]
    pts = np.stack([world[..., i].reshape(-1)[at] for i in range(3)], axis=1)
    plane = fit_support_plane(pts, config)
    if plane is None:
        return 1.0
    scale = float(plane.height(T[:3, 3])) / camera_height_m
    return scale if abs(scale - 1.0) <= max_scale_error else 1.0


def table_corrected_depth(depth_m: np.ndarray, intrinsics: np.ndarray, cam_to_world: np.ndarray,
                          table_height_m: float = 0.0, background: np.ndarray | None = None) -> np.ndarray:
    """``depth_m`` (H, W) [m] divided by its :func:`depth_scale_from_table` factor (same dtype
    for float32 input); the arguments are those of that function."""
    scale = depth_scale_from_table(depth_m, intrinsics, cam_to_world, table_height_m, background)
    return depth_m / np.float32(scale)
