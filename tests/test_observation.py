"""The network's per-object input from an RGB-D image and masks (policy.observation)."""

from __future__ import annotations

import numpy as np
import pytest

from policy.observation import scene_from_arrays
from zerograsp_env.camera import depth_to_points_camera, intrinsics_matrix


def _reference_scene(rgb, depth, seg, K, max_points, min_pixels, rng):
    """One full-image mask per label: the points of ``depth_to_points_camera(depth, K, mask)``."""
    objects = []
    for label in np.unique(seg[seg > 0]):
        mask = (seg == label) & (depth > 0)
        if mask.sum() < min_pixels:
            continue
        pts = depth_to_points_camera(depth, K, mask)
        cols = rgb[mask].astype(np.float32) / 255.0
        if len(pts) > max_points:
            sel = np.sort(rng.choice(len(pts), max_points, replace=False))
            pts, cols = pts[sel], cols[sel]
        objects.append({"label": int(label), "partial_points": pts.astype(np.float32), "partial_colors": cols})
    return objects


@pytest.mark.parametrize("min_pixels", [0, 50])
def test_scene_from_arrays_equals_a_mask_per_label(min_pixels):
    """Same objects, points, colours (bit for bit, in row-major pixel order) and subsampling
    draws as one mask per label: labels with many, few and no measured pixels, holes, and a
    label that is not contiguous."""
    rng = np.random.default_rng(2)
    h, w = 60, 80
    K = intrinsics_matrix(w, h, 70.0)
    seg = np.zeros((h, w), np.int32)
    seg[5:40, 3:30] = 3
    seg[20:55, 25:70] = 1
    seg[50:58, 2:6] = 7  # small: below min_pixels
    seg[0:4, 70:78] = 9  # no depth at all
    seg[45:48, 72:76] = 3  # label 3 again, elsewhere
    depth = rng.uniform(0.4, 0.8, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.15] = 0.0
    depth[0:4, 70:78] = 0.0
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    got_rng, ref_rng = np.random.default_rng(4), np.random.default_rng(4)
    got = scene_from_arrays(rgb, depth, seg, K, 300, min_pixels, got_rng)
    ref = _reference_scene(rgb, depth, seg, K, 300, min_pixels, ref_rng)
    assert got_rng.bit_generator.state == ref_rng.bit_generator.state  # the same draws
    assert [o["label"] for o in got["objects"]] == [o["label"] for o in ref] == ([1, 3, 7, 9] if min_pixels == 0 else [1, 3])
    for a, b in zip(got["objects"], ref):
        for key in ("partial_points", "partial_colors"):
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape
            np.testing.assert_array_equal(a[key], b[key])
    assert len(got["objects"][0]["partial_points"]) == 300  # subsampled
    assert got["depth"].dtype == np.float32 and got["intrinsics"].dtype == np.float64


def test_scene_from_arrays_rejects_mismatched_masks():
    with pytest.raises(ValueError, match="masks"):
        scene_from_arrays(np.zeros((4, 5, 3), np.uint8), np.ones((4, 5)), np.ones((5, 4), int), np.eye(3), 10, 1,
                          np.random.default_rng(0))
