"""Support-plane stage of the depth segmentation: a deterministic RANSAC + total-least-squares
fit of the dominant near-horizontal plane (the table) to world-frame points [m].

The plane is estimated, never assumed: its height and tilt come from the points. Hypotheses
are 3-point planes within ``max_plane_tilt_deg`` of ``up_world``, scored by their inlier
count on a seeded subsample; the best one is refined by least squares on its inliers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .segmentation_config import DepthSegmentationConfig

__all__ = ["PlaneFit", "fit_support_plane"]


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
        pts = pts[np.sort(rng.choice(len(pts), config.ransac_refine_points, replace=False))]
    sample = pts
    if len(pts) > config.ransac_score_points:
        sample = pts[np.sort(rng.choice(len(pts), config.ransac_score_points, replace=False))]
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
    counts = (np.abs(sample @ normals.T + offsets) < thr).sum(axis=0)  # (I,)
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
