"""Action / pose / GraspNet-row conversions and action validation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from zerograsp_env.grasp import (
    PAD_HALF_LENGTH_M,
    R_GRIPPER_TCP,
    Grasp,
    action_from_pose,
    actions_from_graspnet_array,
    graspnet_array_from_grasps,
    invalid_action_reason,
)


def _random_grasp(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    return Grasp(rng.uniform(-0.5, 0.5, 3), R, float(rng.uniform(0, 0.08)), float(rng.uniform()))


def test_action_round_trip():
    for seed in range(10):
        g = _random_grasp(seed)
        back = Grasp.from_action(g.to_action())
        np.testing.assert_allclose(back.position_world_m, g.position_world_m, atol=1e-6)
        np.testing.assert_allclose(back.rotation_world, g.rotation_world, atol=1e-6)
        assert back.width_m == pytest.approx(g.width_m, abs=1e-7)


def test_action_from_pose_matches_grasp():
    g = _random_grasp(3)
    np.testing.assert_allclose(action_from_pose(g.pose_matrix(), g.width_m), g.to_action())
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        action_from_pose(np.eye(3), 0.05)


def test_graspnet_rows_round_trip_and_depth_convention():
    grasps = [_random_grasp(s) for s in range(5)]
    rows = graspnet_array_from_grasps(grasps, depth_m=0.03)
    assert rows.shape == (5, 17)
    np.testing.assert_allclose(actions_from_graspnet_array(rows), np.stack([g.to_action() for g in grasps]), atol=1e-6)
    # fingertips = t + depth * approach; the TCP (pad centre) sits half a pad behind them
    g = grasps[0]
    tips = rows[0, 13:16] + 0.03 * g.approach_world
    np.testing.assert_allclose(tips - PAD_HALF_LENGTH_M * g.approach_world, g.position_world_m, atol=1e-9)
    with pytest.raises(ValueError, match="17"):
        actions_from_graspnet_array(np.zeros((2, 16)))


def test_tcp_frame_maps_approach_to_tcp_z():
    g = _random_grasp(1)
    T = g.tcp_pose_matrix()
    np.testing.assert_allclose(T[:3, 2], g.approach_world, atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], g.closing_world, atol=1e-12)
    assert np.linalg.det(R_GRIPPER_TCP) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "action, fragment",
    [
        (np.array([0, 0, 0, 1, 0, 0, 0, 0.05, 1.0]), "shape"),
        (np.array([np.nan, 0, 0, 1, 0, 0, 0, 0.05]), "NaN"),
        (np.array([0, 0, 0, 2, 0, 0, 0, 0.05]), "norm"),
        (np.array([0, 0, 0, 1, 0, 0, 0, 0.081]), "width"),
    ],
)
def test_invalid_action_reasons(action, fragment):
    assert fragment in invalid_action_reason(action)
    with pytest.raises(ValueError):
        Grasp.from_action(action)


def test_valid_action_has_no_reason():
    assert invalid_action_reason(np.array([0.5, 0, 0.1, 1, 0, 0, 0, 0.08])) is None
