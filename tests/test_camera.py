"""Rendering, intrinsics and unprojection agree with the simulated geometry."""

import gymnasium as gym
import numpy as np
import pytest

from zerograsp_env.camera import (
    DepthNoiseConfig,
    apply_depth_noise,
    depth_to_points_camera,
    depth_to_points_organised,
    depth_to_points_world,
    intrinsics_matrix,
    organised_points_at,
    project_points,
    transform_points,
)


@pytest.fixture(scope="module")
def cube_obs(box_dir):
    env = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir)
    obs, _ = env.reset(seed=5)
    T = env.unwrapped.sim.object_pose(0)
    yield obs, T
    env.close()


def test_depth_points_lie_on_the_cube_surface(cube_obs):
    obs, T = cube_obs
    pts = depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], obs["segmentation"] == 1)
    assert len(pts) > 500
    local = (pts - T[:3, 3]) @ T[:3, :3]  # cube frame
    # every point on the surface of the 5 cm cube: max |coordinate| = 2.5 cm
    np.testing.assert_allclose(np.abs(local).max(axis=1), 0.025, atol=0.002)


def test_table_depth_is_the_plane_z0(cube_obs):
    obs, _ = cube_obs
    seg = obs["segmentation"]
    table = np.zeros_like(seg, dtype=bool)
    table[seg.shape[0] - 60 :, 200:440] = True  # lower middle of the image: table
    pts = depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], table & (seg == 0))
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=0.0015)


def test_segmentation_matches_projected_object(cube_obs):
    obs, T = cube_obs
    uv, z = project_points(T[:3, 3][None], obs["intrinsics"], obs["cam_to_world"])
    u, v = np.round(uv[0]).astype(int)
    assert obs["segmentation"][v, u] == 1  # the cube centre projects into its own mask


def test_unprojection_inverts_projection():
    K = intrinsics_matrix(64, 48, 50.0)
    depth = np.full((48, 64), 0.7, dtype=np.float32)
    pts = depth_to_points_camera(depth, K)
    uv, z = project_points(pts, K, np.eye(4))
    v, u = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv, np.stack([u, v], axis=1), atol=1e-9)
    np.testing.assert_allclose(z, 0.7)
    with pytest.raises(ValueError, match="mask"):
        depth_to_points_camera(depth, K, mask=np.ones((2, 2), bool))


def _pose(rng):
    """A random rigid (4, 4) transform."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = rng.normal(size=3)
    return T


def test_the_one_unprojection_matches_a_per_pixel_reference():
    """Every form (organised camera / world, masked camera / world) against a per-pixel loop."""
    rng = np.random.default_rng(0)
    K = np.array([[55.0, 0.0, 20.3], [0.0, 57.0, 13.9], [0.0, 0.0, 1.0]])  # fx != fy, off-centre
    depth = rng.uniform(0.3, 1.2, (30, 40)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    mask = rng.random(depth.shape) < 0.6
    T = _pose(rng)
    ref_cam = np.zeros((30, 40, 3))
    for v in range(30):
        for u in range(40):
            z = float(depth[v, u])
            ref_cam[v, u] = [(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z]
    ref_world = ref_cam @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(depth_to_points_organised(depth, K), ref_cam, rtol=0, atol=1e-12)
    np.testing.assert_allclose(depth_to_points_organised(depth, K, T), ref_world, rtol=0, atol=1e-12)
    keep = (depth > 0) & mask  # row-major order, as np.nonzero
    np.testing.assert_allclose(depth_to_points_camera(depth, K, mask), ref_cam[keep], rtol=0, atol=1e-12)
    np.testing.assert_allclose(depth_to_points_world(depth, K, T, mask), ref_world[keep], rtol=0, atol=1e-12)
    np.testing.assert_allclose(depth_to_points_camera(depth, K), ref_cam[depth > 0], rtol=0, atol=1e-12)
    organised = depth_to_points_organised(depth, K, T)
    flat = np.flatnonzero(keep)[::3]
    np.testing.assert_array_equal(organised_points_at(organised, flat), organised.reshape(-1, 3)[flat])
    # projecting the points back gives their pixels and depths
    uv, z = project_points(ref_world, K, T)
    v, u = np.mgrid[0:30, 0:40]
    ok = depth > 0
    np.testing.assert_allclose(uv[ok], np.stack([u[ok], v[ok]], axis=-1), atol=1e-9)
    np.testing.assert_allclose(z[ok], depth[ok], atol=1e-9)


def test_transform_points_keeps_the_leading_shape():
    rng = np.random.default_rng(1)
    T = _pose(rng)
    pts = rng.normal(size=(4, 5, 3))
    out = transform_points(pts, T)
    assert out.shape == (4, 5, 3) and out.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(out, pts @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    assert transform_points(np.zeros((0, 3)), T).shape == (0, 3)


def test_depth_noise_grows_with_distance_and_drops_edges():
    rng = np.random.default_rng(0)
    cfg = DepthNoiseConfig(random_dropout_prob=0.0)
    near = np.full((100, 100), 0.4, dtype=np.float32)
    far = np.full((100, 100), 1.2, dtype=np.float32)
    err_near = np.std(apply_depth_noise(near, 615.0, rng, cfg) - near)
    err_far = np.std(apply_depth_noise(far, 615.0, rng, cfg) - far)
    assert err_far > 4 * err_near > 0
    step = near.copy()
    step[:, 50:] = 0.8  # a depth edge at column 50
    noisy = apply_depth_noise(step, 615.0, rng, cfg)
    assert (noisy[:, 49:51] == 0).mean() > 0.3 and (noisy[:, 10:40] == 0).mean() == 0
