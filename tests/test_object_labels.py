"""Per-object labels: surface, SDF and analytic grasp candidates (policy/data/object_labels.py)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from policy.data.object_labels import (
    GraspSet,
    ObjectLabelConfig,
    object_ground_truth,
    sample_grasp_candidates,
    signed_distance_m,
    surface_ground_truth,
)
from zerograsp_env.hand import HandGeometry, check_grasps
from zerograsp_env.builtin_objects import builtin_object_asset
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.hand import PAD_HALF_LENGTH_M
from zerograsp_env.grasp import actions_from_graspnet_array, matrix_from_quat_wxyz
from zerograsp_env.objects import make_object_asset

HALF = 0.025  # half size of the 5 cm test cube [m]


@pytest.fixture(scope="module")
def cube():
    return make_object_asset(trimesh.creation.box((2 * HALF,) * 3), name="cube", source="test")


@pytest.fixture(scope="module")
def cube_truth(cube):
    return object_ground_truth(cube, ObjectLabelConfig(), np.random.default_rng(0))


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


def test_cube_candidates_are_antipodal_face_to_face_grasps(cube_truth):
    g = cube_truth.grasps
    assert len(g) > 500
    np.testing.assert_allclose(g.widths_m, 2 * HALF, atol=1e-6)
    np.testing.assert_allclose(g.quality, 1.0, atol=1e-6)
    assert np.all(g.min_friction == 0.2)
    assert np.all(g.physics_ok == -1)
    # Right-handed gripper frames: z = x cross y.
    R = g.rotations
    np.testing.assert_allclose(np.einsum("gji,gjk->gik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.cross(R[:, :, 0], R[:, :, 1]), R[:, :, 2], atol=1e-9)
    # Contacts: the sampled point p and p + span * y, both on the cube, normals along -+y.
    p = cube_truth.points_m[g.point_index].astype(float)
    n = cube_truth.normals[g.point_index].astype(float)
    y = R[:, :, 1]
    np.testing.assert_allclose((n * y).sum(axis=1), -1.0, atol=1e-6)
    q = p + g.widths_m[:, None] * y
    np.testing.assert_allclose(np.abs(q).max(axis=1), HALF, atol=1e-5)
    # Both contacts lie on the pads: within the pad length around the TCP along the approach.
    tcp = g.tcp_positions()
    along = ((0.5 * (p + q) - tcp) * R[:, :, 0]).sum(axis=1)
    assert np.all(np.abs(along) <= PAD_HALF_LENGTH_M + 1e-9)
    assert np.all(np.abs(tcp) <= HALF + 2 * PAD_HALF_LENGTH_M)
    assert set(np.round(g.depths_m, 3)) <= {0.01, 0.02, 0.03, 0.04}


def test_cube_candidates_do_not_collide_with_the_dense_surface(cube_truth):
    g = cube_truth.grasps
    res = check_grasps(g.tcp_positions(), g.rotations, g.openings_m(), cube_truth.points_m, table_height_m=None)
    assert not res.collides.any()
    assert not res.empty.any()


def test_collision_filter_matches_check_grasps_on_a_cup():
    cup = builtin_object_asset("cup")
    rng = np.random.default_rng(0)
    surface = surface_ground_truth(cup, ObjectLabelConfig(), rng)[:2]
    counts = []
    tiny = 1e-6  # a hand of paper-thin boxes hardly collides
    ghost = HandGeometry(pad_thickness_m=tiny, finger_thickness_m=tiny, finger_body_inset_m=0.0, palm_depth_m=tiny,
                         palm_width_m=tiny, palm_height_m=tiny, wrist_length_m=tiny, wrist_half_width_m=tiny)
    for hand in (ghost, HandGeometry()):
        cfg = ObjectLabelConfig(grasp_points=128, hand=hand)
        g = sample_grasp_candidates(cup, cfg, np.random.default_rng(1), surface=surface)
        res = check_grasps(g.tcp_positions(), g.rotations, g.openings_m(), surface[0], hand=hand, table_height_m=None)
        assert not res.collides.any()
        counts.append(len(g))
    assert counts[1] < 0.9 * counts[0]  # the real hand does not fit everywhere


def test_sphere_widths_are_the_diameter():
    ball = builtin_object_asset("ball_r25mm")
    cfg = ObjectLabelConfig(grasp_points=64, angles=6)
    g = sample_grasp_candidates(ball, cfg, np.random.default_rng(1))
    assert len(g) > 50
    # An icosphere (2 subdivisions) is inscribed in the 25 mm sphere: spans a bit under 50 mm.
    assert np.all((g.widths_m > 0.047) & (g.widths_m <= 0.050 + 1e-9))
    assert np.all(g.quality > 0.95)


def test_cup_candidates_include_grasps_across_the_wall():
    cup = builtin_object_asset("cup")
    g = sample_grasp_candidates(cup, ObjectLabelConfig(grasp_points=128), np.random.default_rng(0))
    assert len(g) > 20
    assert np.any(g.widths_m < 0.01)  # 6 mm wall
    assert np.all(g.widths_m <= 0.07 + 1e-9)


def test_transformed_round_trip_and_frames(cube_truth):
    g = cube_truth.grasps.subset(np.arange(50))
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


def test_graspnet_rows_match_the_env_tcp_convention(cube_truth):
    g = cube_truth.grasps.subset(np.arange(40))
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
    with pytest.raises(ZeroGraspError, match="angles"):
        ObjectLabelConfig(angles=0)
    with pytest.raises(ZeroGraspError, match="depths_m"):
        ObjectLabelConfig(depths_m=(0.0, 0.02))
    with pytest.raises(ValueError, match="widths_m"):
        GraspSet(np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros(3), np.zeros(2), np.zeros(2),
                 np.zeros(2), np.zeros(2, int), np.zeros(2, np.int8))
    assert len(GraspSet.empty()) == 0


def test_labels_are_deterministic(cube):
    cfg = ObjectLabelConfig(surface_points=1024, sdf_samples=256, grasp_points=32, angles=4)
    a = object_ground_truth(cube, cfg, np.random.default_rng(3))
    b = object_ground_truth(cube, cfg, np.random.default_rng(3))
    np.testing.assert_array_equal(a.points_m, b.points_m)
    np.testing.assert_array_equal(a.sdf_m, b.sdf_m)
    np.testing.assert_array_equal(a.grasps.centers_m, b.grasps.centers_m)
    p, n, _, _ = surface_ground_truth(cube, cfg, np.random.default_rng(4))
    assert not np.array_equal(p, a.points_m)
