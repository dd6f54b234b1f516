"""The perception stage (policy.perception): voxel downsampling, image normals, free space."""

from __future__ import annotations

import numpy as np
import pytest

from policy.perception import depth_view, free_space_state, image_normals, voxel_downsample
from zerograsp_env.camera import intrinsics_matrix

W, H, F = 80, 60, 70.0
K = intrinsics_matrix(W, H, F)
# camera 1 m above the world origin looking straight down (OpenCV: x = world x, y = -world y, z = -world z)
T_DOWN = np.eye(4)
T_DOWN[:3, :3] = np.diag([1.0, -1.0, -1.0])
T_DOWN[:3, 3] = [0.0, 0.0, 1.0]


def test_voxel_downsample_is_the_mean_of_every_voxel():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.05, 0.05, (2000, 3))
    normals = rng.normal(size=(2000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[::7] = np.nan
    out, out_n = voxel_downsample(pts, 0.02, normals)
    # brute force: group by voxel index
    groups: dict[tuple, list[int]] = {}
    for i, key in enumerate(map(tuple, np.floor(pts / 0.02).astype(int))):
        groups.setdefault(key, []).append(i)
    assert len(out) == len(groups)
    for key in sorted(groups):  # the output is in voxel order
        idx = groups[key]
        j = int(np.argmin(np.linalg.norm(out - pts[idx].mean(axis=0), axis=1)))
        np.testing.assert_allclose(out[j], pts[idx].mean(axis=0), atol=1e-15)
        known = [i for i in idx if np.all(np.isfinite(normals[i]))]
        s = normals[known].sum(axis=0) if known else np.zeros(3)
        if np.linalg.norm(s) > 0.5 * len(known) and np.linalg.norm(s) > 1e-9:
            np.testing.assert_allclose(out_n[j], s / np.linalg.norm(s), atol=1e-12)
        else:
            assert np.all(np.isnan(out_n[j]))  # the normals disagree: unknown
    keys = [tuple(k) for k in np.floor(out / 0.02).astype(int)]
    assert keys == sorted(keys)
    assert voxel_downsample(pts, 0.02)[1] is None
    empty, _ = voxel_downsample(np.zeros((0, 3)), 0.01)
    assert empty.shape == (0, 3)


def test_image_normals_of_a_tilted_plane_face_the_camera():
    # plane z = 0.2 x (world), seen from above: unit normal (-0.2, 0, 1) / |.|
    v, u = np.mgrid[0:H, 0:W].astype(float)
    ray = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], -1) @ T_DOWN[:3, :3].T
    t = 1.0 / (0.2 * ray[..., 0] - ray[..., 2])  # 1 + t ray_z = 0.2 t ray_x (camera at z = 1)
    pts = T_DOWN[:3, 3] + t[..., None] * ray
    depth = t.astype(np.float32)  # z-depth: the camera ray has unit z in the camera frame
    seg = np.ones((H, W), np.int32)
    seg[:, W // 2 + 10:] = 2  # a label boundary: no normals across it
    n = image_normals(pts, depth, seg, T_DOWN[:3, 3], step=1)
    expected = np.array([-0.2, 0.0, 1.0]) / np.linalg.norm([-0.2, 0.0, 1.0])
    inner = n[5:-5, 5:W // 2 + 5]
    np.testing.assert_allclose(inner.reshape(-1, 3), np.tile(expected, (inner[..., 0].size, 1)), atol=1e-6)
    assert np.all(np.isnan(n[:, W // 2 + 9 : W // 2 + 11]))  # at the boundary
    assert np.all(np.isnan(n[0])) and np.all(np.isnan(n[:, -1]))  # the step-pixel border


def test_depth_view_has_normals_only_near_the_masks():
    depth = np.full((H, W), 1.0, np.float32)  # the table z = 0
    seg = np.zeros((H, W), np.int32)
    seg[20:30, 30:40] = 1
    view = depth_view(depth, K, T_DOWN, seg)
    np.testing.assert_allclose(view.points[..., 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(view.cam_pos, [0.0, 0.0, 1.0])
    known = np.all(np.isfinite(view.normals), axis=-1)
    assert known[25, 35] and not known[5, 5]  # the masks' box (+ a margin) only
    np.testing.assert_allclose(view.normals[25, 35], [0.0, 0.0, 1.0], atol=1e-9)


@pytest.mark.parametrize(
    "point, state",
    [
        ([0.0, 0.0, 0.5], 0),  # in front of the table: free
        ([0.0, 0.0, 0.001], 0),  # on it, within the tolerance
        ([0.0, 0.0, -0.01], 1),  # just behind the observed surface
        ([0.0, 0.0, -0.1], 2),  # deep behind it: unknown
        ([5.0, 0.0, 0.0], 2),  # outside the image
    ],
)
def test_free_space_state(point, state):
    depth = np.full((H, W), 1.0, np.float32)
    view = depth_view(depth, K, T_DOWN, np.zeros((H, W), np.int32))
    assert free_space_state(view, np.array([point]), tol_m=0.004, thickness_m=0.05)[0] == state
    grid = np.tile(np.array(point, float), (2, 3, 1))  # any leading shape
    assert np.all(free_space_state(view, grid, tol_m=0.004, thickness_m=0.05) == state)
