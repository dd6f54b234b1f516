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
