"""The support-plane fit's fast path (block-wise scoring, mask-scan sort, ``np.take``) against a
plain one-shot reference: the plane must be bitwise the same."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policy import support_plane
from policy.segmentation_config import DepthSegmentationConfig
from policy.support_plane import fit_support_plane


def _reference_fit(pts: np.ndarray, config: DepthSegmentationConfig):
    """The plain implementation: (normal, offset, num_inliers) or None."""
    pts = np.asarray(pts, dtype=np.float64)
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
    tri = sample[rng.integers(0, len(sample), size=(config.ransac_iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
    cos_tilt = math.cos(math.radians(config.max_plane_tilt_deg))
    ok &= normals @ up >= cos_tilt
    if not ok.any():
        return None
    normals, anchors = normals[ok], tri[ok, 0]
    offsets = -np.einsum("ij,ij->i", normals, anchors)
    thr = config.ransac_inlier_threshold_m
    counts = (np.abs(sample @ normals.T + offsets) < thr).sum(axis=0)
    best = int(np.argmax(counts))
    n, d = normals[best], float(offsets[best])
    inliers = np.abs(pts @ n + d) < thr
    for _ in range(config.ransac_refine_iterations):
        if inliers.sum() < 3:
            break
        q = pts[inliers]
        centroid = q.mean(axis=0)
        centred = q - centroid
        n = np.linalg.eigh(centred.T @ centred)[1][:, 0]
        n = -n if n @ up < 0 else n
        d = float(-n @ centroid)
        inliers = np.abs(pts @ n + d) < thr
    if inliers.sum() < config.min_plane_inliers or n @ up < cos_tilt:
        return None
    return n, d, int(inliers.sum())


def _cloud(seed: int) -> np.ndarray:
    """(N, 3) points [m]: a tilted noisy plane at a random height plus boxes of clutter above it."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(30, 60000))
    xy = rng.uniform(-0.3, 0.3, (n, 2))
    z = rng.uniform(-0.1, 0.1) + xy @ rng.normal(scale=0.1, size=2) + rng.normal(scale=0.002, size=n)
    clutter = rng.uniform(size=n) < rng.uniform(0.0, 0.7)
    z[clutter] += rng.uniform(0.0, 0.15, clutter.sum())
    return np.column_stack([xy, z])


@pytest.mark.parametrize("seed", range(40))
def test_fit_matches_plain_reference_bitwise(seed):
    rng = np.random.default_rng(1000 + seed)
    config = DepthSegmentationConfig(
        ransac_iterations=int(rng.integers(1, 400)),
        ransac_score_points=int(rng.integers(3, 6000)),
        ransac_refine_points=int(rng.integers(3, 30000)),
        ransac_seed=seed,
    )
    if seed % 4 == 0:
        config = DepthSegmentationConfig(ransac_seed=seed)  # the defaults the segmentation uses
    pts = _cloud(seed)
    got, want = fit_support_plane(pts, config), _reference_fit(pts, config)
    assert (got is None) == (want is None)
    if got is not None:
        assert np.array_equal(got.normal, want[0]) and got.offset == want[1] and got.num_inliers == want[2]


@pytest.mark.parametrize("num_points,num_hyp", [(1, 1), (7, 200), (4000, 174), (4000, 1), (3, 5000)])
def test_blockwise_inlier_counts_match_one_shot(num_points, num_hyp):
    rng = np.random.default_rng(num_points + num_hyp)
    sample = rng.uniform(-0.3, 0.3, (num_points, 3)) * [1, 1, 0.02]
    normals = rng.normal(size=(num_hyp, 3)) * [0.1, 0.1, 1]
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    offsets = rng.normal(scale=0.003, size=num_hyp)
    want = (np.abs(sample @ normals.T + offsets) < 0.004).sum(axis=0)
    assert np.array_equal(support_plane._inlier_counts(sample, normals, offsets, 0.004), want)


def _table_view(camera_height_m: float = 0.45):
    """A tilted camera over the table (world z = 0) with a 5 cm box on it.

    Returns:
        (depth (H, W) [m], K (3, 3), cam_to_world (4, 4), box mask (H, W) bool).
    """
    H, W, f = 120, 160, 140.0
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    tilt = math.radians(35.0)  # optical axis 35 deg off straight down, looking along +x
    z_cam = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])
    x_cam = np.array([0.0, -1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_cam, np.cross(z_cam, x_cam), z_cam])
    T[:3, 3] = [0.2, 0.0, camera_height_m]
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones((H, W))], -1) @ T[:3, :3].T  # per unit z-depth
    depth = -T[2, 3] / rays[..., 2]  # on the table
    top = (0.05 - T[2, 3]) / rays[..., 2]  # on the box's top face, 5 cm up
    p = T[:3, 3] + top[..., None] * rays
    box = (np.abs(p[..., 0] - 0.5) < 0.04) & (np.abs(p[..., 1]) < 0.04)
    depth[box] = top[box]
    return depth, K, T, box


@pytest.mark.parametrize("scale", [0.95, 1.0, 1.04])
@pytest.mark.parametrize("use_mask", [True, False])
def test_depth_scale_is_measured_on_the_table(scale, use_mask):
    depth, K, T, box = _table_view()
    assert box.sum() > 200
    rng = np.random.default_rng(0)
    noisy = depth * scale + rng.normal(0.0, 0.001, depth.shape)  # 1 mm of pixel noise on top
    estimate = support_plane.depth_scale_from_table(noisy, K, T, 0.0, ~box if use_mask else None)
    assert abs(estimate - scale) < 1e-3
    # the corrected depth puts the table back at z = 0 (to the pixel noise)
    from zerograsp_env.camera import depth_to_points_organised

    z = depth_to_points_organised(noisy / estimate, K, T)[..., 2]
    assert abs(np.median(z[~box])) < 5e-4


def test_depth_scale_falls_back_to_one_without_a_table():
    depth, K, T, box = _table_view()
    assert support_plane.depth_scale_from_table(np.zeros_like(depth), K, T) == 1.0
    assert support_plane.depth_scale_from_table(depth, K, T, table_height_m=1.0) == 1.0  # camera below it
    assert support_plane.depth_scale_from_table(depth * 1.5, K, T) == 1.0  # beyond max_scale_error
    assert support_plane.depth_scale_from_table(depth, K, T, background=np.zeros_like(box)) == 1.0
    with pytest.raises(ValueError, match="background"):
        support_plane.depth_scale_from_table(depth, K, T, background=box[:10])
    with pytest.raises(ValueError, match="expected"):
        support_plane.depth_scale_from_table(depth[None], K, T)
