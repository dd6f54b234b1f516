"""The model-free hand collision detector."""

import numpy as np

from zerograsp_env.hand import HandGeometry, check_grasps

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


def _brute_force_counts(P, R, W, pts, hand):
    """Per grasp and point: inside any hand box (counted once), and strictly between the pads."""
    n_coll, n_between = [], []
    for p, r, w in zip(P, R, W):
        q = (pts - p) @ r
        boxes = hand.boxes(w)
        inside = np.zeros(len(q), dtype=bool)
        for lo, hi in boxes:
            inside |= np.all((q >= lo) & (q <= hi), axis=1)
        lo, hi = boxes[0].copy()
        lo[1], hi[1] = -w / 2, w / 2
        between = np.all((q >= lo) & (q <= hi), axis=1) & (np.abs(q[:, 1]) < w / 2)
        n_coll.append(int(inside.sum()))
        n_between.append(int(between.sum()))
    return np.array(n_coll), np.array(n_between)


def test_vectorised_counts_match_a_per_point_reference_for_random_poses():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    hand = HandGeometry()
    pts = rng.uniform([0.3, -0.2, 0.0], [0.7, 0.2, 0.2], (3000, 3))
    P = rng.uniform([0.4, -0.1, 0.03], [0.6, 0.1, 0.1], (40, 3))
    R = Rotation.random(40, random_state=4).as_matrix()
    W = rng.uniform(0.01, 0.08, 40)
    res = check_grasps(P, R, W, pts, hand=hand, table_height_m=None)
    n_coll, n_between = _brute_force_counts(P, R, W, pts, hand)
    assert np.array_equal(res.points_in_collision, n_coll)
    assert np.array_equal(res.points_between_fingers, n_between)
    assert n_coll.max() > 0 and n_between.max() > 0  # the case exercises both counts


def test_backoff_lifts_a_grasp_out_of_the_table_and_keeps_the_object_between_the_pads():
    from zerograsp_env.hand import deepest_free_backoff

    small = _cube_points(np.array([0.5, 0.0, 0.01]), 0.02)  # 2 cm cube on the table
    P = np.array([[0.5, 0.0, 0.01]])  # TCP at the cube centre: fingertips 0.75 mm above the table
    assert check_grasps(P, TOP_DOWN[None], np.array([0.04]), small).collides[0]
    res = deepest_free_backoff(P, TOP_DOWN[None], np.array([0.04]), small, (0.0, 0.01, 0.02))
    assert res.free[0] and res.backoff_m[0] == 0.01
    assert not res.collides[0] and not res.empty[0]


def test_backoff_cannot_free_a_grasp_through_an_obstacle_or_above_the_object():
    from zerograsp_env.hand import deepest_free_backoff

    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    wall = _cube_points(np.array([0.5, 0.05, 0.06]), 0.02, n=3000, seed=1) + [0, 0, 0]
    wall = np.vstack([wall, wall + [0, 0, 0.02], wall + [0, 0, 0.04]])  # tall, where the left finger goes
    res = deepest_free_backoff(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.07]),
                               np.vstack([cube, wall]), (0.0, 0.01, 0.02))
    assert not res.free[0] and res.collides[0] and res.backoff_m[0] == 0.0
    # far above a small object: free of collisions but nothing between the pads at any offset
    res = deepest_free_backoff(np.array([[0.5, 0.0, 0.09]]), TOP_DOWN[None], np.array([0.07]),
                               _cube_points(np.array([0.5, 0.0, 0.01]), 0.02), (0.0, 0.01))
    assert not res.free[0] and res.empty[0] and not res.collides[0]
