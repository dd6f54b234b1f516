"""The model-free hand collision detector."""

import numpy as np

from policy.gripper_collision import HandGeometry, check_grasps

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def _cube_points(center, size, n=2000, seed=0):
    return np.random.default_rng(seed).uniform(-size / 2, size / 2, (n, 3)) + center


def test_free_grasp_around_a_cube_passes():
    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    res = check_grasps(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.07]), cube)
    assert not res.collides[0] and not res.empty[0]
    assert res.points_between_fingers[0] > 100 and res.points_in_collision[0] == 0


def test_grasp_through_an_obstacle_is_flagged():
    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    obstacle = _cube_points(np.array([0.5, 0.05, 0.03]), 0.02, seed=1)  # where the left finger goes
    res = check_grasps(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.07]), np.vstack([cube, obstacle]))
    assert res.collides[0] and res.points_in_collision[0] > 50


def test_too_narrow_opening_collides_with_the_target():
    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    res = check_grasps(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.03]), cube)
    assert res.collides[0]


def test_table_plane_and_empty_grasps():
    hand = HandGeometry()
    low = np.array([[0.5, 0.0, hand.pad_half_length_m - 0.001]])  # fingertips 1 mm into the table
    res = check_grasps(low, TOP_DOWN[None], np.array([0.05]), np.zeros((0, 3)))
    assert res.collides[0] and res.empty[0]
    high = low + [0, 0, 0.02]
    res = check_grasps(high, TOP_DOWN[None], np.array([0.05]), np.zeros((0, 3)))
    assert not res.collides[0] and res.empty[0]


def test_many_grasps_match_one_by_one():
    rng = np.random.default_rng(2)
    pts = _cube_points(np.array([0.5, 0.0, 0.03]), 0.06, n=500)
    P = rng.uniform([0.45, -0.05, 0.02], [0.55, 0.05, 0.08], (70, 3))
    R = np.repeat(TOP_DOWN[None], 70, axis=0)
    W = rng.uniform(0.02, 0.08, 70)
    batch = check_grasps(P, R, W, pts)
    for i in range(0, 70, 7):
        one = check_grasps(P[i : i + 1], R[i : i + 1], W[i : i + 1], pts)
        assert one.points_in_collision[0] == batch.points_in_collision[i]
        assert one.collides[0] == batch.collides[i]
