"""Per-object ground truth: surface, SDF and the GraspSet conventions (policy/data/object_labels.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from policy.data.object_labels import GraspSet, ObjectLabelConfig, signed_distance_m, surface_ground_truth
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import actions_from_graspnet_array, matrix_from_quat_wxyz
from zerograsp_env.objects import make_object_asset

HALF = 0.025  # half size of the 5 cm test cube [m]


@pytest.fixture(scope="module")
def cube():
    return make_object_asset(trimesh.creation.box((2 * HALF,) * 3), name="cube", source="test")


@pytest.fixture(scope="module")
def cube_truth(cube):
    points, normals, sdf_points, sdf = surface_ground_truth(cube, ObjectLabelConfig(), np.random.default_rng(0))
    return SimpleNamespace(points_m=points, normals=normals, sdf_points_m=sdf_points, sdf_m=sdf)


@pytest.fixture(scope="module")
def grasps():
    """50 top-down and side grasps of the cube (GraspNet convention, object frame)."""
    rng = np.random.default_rng(1)
    n = 50
    R = Rotation.random(n, random_state=rng).as_matrix()
    t = rng.uniform(-HALF, HALF, (n, 3))
    return GraspSet(t, R, rng.uniform(0.01, 0.06, n), rng.uniform(0.0, 0.04, n), rng.uniform(0, 1, n),
                    np.full(n, 0.4), np.arange(n), rng.integers(0, 2, n).astype(np.int8))


def test_surface_points_lie_on_the_cube_with_outward_unit_normals(cube_truth):
    p, n = cube_truth.points_m, cube_truth.normals
    assert p.shape == (ObjectLabelConfig().surface_points, 3) and p.dtype == np.float32 and n.shape == p.shape
    np.testing.assert_allclose(np.abs(p).max(axis=1), HALF, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose((p * n).sum(axis=1), HALF, atol=1e-6)  # outward face normals


def test_sdf_is_negative_inside_and_matches_the_cube(cube, cube_truth):
    d = signed_distance_m(cube, np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    np.testing.assert_allclose(d, [-HALF, 0.1 - HALF], atol=1e-6)
    assert np.abs(signed_distance_m(cube, cube_truth.points_m[:200])).max() < 1e-6
    q, sdf = cube_truth.sdf_points_m.astype(float), cube_truth.sdf_m
    assert q.shape == (4096, 3) and sdf.shape == (4096,) and sdf.dtype == np.float32
    inside = np.abs(q).max(axis=1) < HALF
    assert 0.2 < inside.mean() < 0.8  # samples on both sides of the surface
    # Inside a box the distance is the distance to the nearest face.
    np.testing.assert_allclose(sdf[inside], np.abs(q[inside]).max(axis=1) - HALF, atol=1e-5)
    assert np.all(sdf[~inside] >= -1e-6)
    assert np.abs(sdf).max() <= np.sqrt(3) * 0.02 + 1e-6  # within the band / expanded box


def test_transformed_round_trip_and_frames(grasps):
    g = grasps
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.7, 1.2]).as_matrix()
    T[:3, 3] = [0.5, -0.1, 0.2]
    h = g.transformed(T)
    np.testing.assert_allclose(h.tcp_positions(), g.tcp_positions() @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    back = h.transformed(np.linalg.inv(T))
    np.testing.assert_allclose(back.centers_m, g.centers_m, atol=1e-12)
    np.testing.assert_allclose(back.rotations, g.rotations, atol=1e-12)
    np.testing.assert_array_equal(back.widths_m, g.widths_m)
    np.testing.assert_array_equal(back.point_index, g.point_index)


def test_graspnet_rows_match_the_env_tcp_convention(grasps):
    g = grasps.subset(np.arange(40))
    rows = g.to_graspnet_rows(object_id=7)
    assert rows.shape == (40, 17)
    np.testing.assert_allclose(rows[:, 0], g.quality)
    np.testing.assert_allclose(rows[:, 1], g.widths_m + 0.01)  # opening
    np.testing.assert_allclose(rows[:, 3], g.depths_m)
    assert np.all(rows[:, 16] == 7) and np.all(rows[:, 2] == 0.02)
    actions = actions_from_graspnet_array(rows)
    np.testing.assert_allclose(actions[:, :3], g.tcp_positions(), atol=1e-6)
    for a, R in zip(actions, g.rotations):
        np.testing.assert_allclose(matrix_from_quat_wxyz(a[3:7]), R, atol=1e-5)
    np.testing.assert_allclose(actions[:, 7], g.widths_m + 0.01, atol=1e-6)
    with pytest.raises(ValueError, match="score"):
        g.to_graspnet_rows(0, score=np.ones(3))


def test_errors_name_the_bad_values():
    with pytest.raises(ZeroGraspError, match="surface_points"):
        ObjectLabelConfig(surface_points=0)
    with pytest.raises(ZeroGraspError, match="sdf_near_fraction"):
        ObjectLabelConfig(sdf_near_fraction=0.0)
    with pytest.raises(ValueError, match="widths_m"):
        GraspSet(np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros(3), np.zeros(2), np.zeros(2),
                 np.zeros(2), np.zeros(2, int), np.zeros(2, np.int8))
    assert len(GraspSet.empty()) == 0


def test_labels_are_deterministic(cube):
    cfg = ObjectLabelConfig(surface_points=1024, sdf_samples=256)
    a = surface_ground_truth(cube, cfg, np.random.default_rng(3))
    b = surface_ground_truth(cube, cfg, np.random.default_rng(3))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    p, _, _, _ = surface_ground_truth(cube, cfg, np.random.default_rng(4))
    assert not np.array_equal(p, a[0])
