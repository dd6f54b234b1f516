"""Tests of zerograsp_env.ik: Pinocchio IK of the Panda TCP."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.ik import IKConfig, IKResult, PandaIK
from zerograsp_env.robot_description import HOME_QPOS_RAD, TCP_FRAME

POS_TOL_M = IKConfig().position_tolerance_m
ROT_TOL_RAD = IKConfig().rotation_tolerance_rad


@pytest.fixture(scope="module")
def ik() -> PandaIK:
    return PandaIK()


def pose_errors(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Position [m] and rotation [rad] distance between two (4, 4) poses."""
    pos = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    rot = float(np.linalg.norm(pin.log3(T_a[:3, :3].T @ T_b[:3, :3])))
    return pos, rot


def assert_within_limits(ik: PandaIK, q: np.ndarray) -> None:
    margin = ik.config.joint_limit_margin_rad
    assert np.all(q >= ik.lower_limits_rad + margin - 1e-12), q
    assert np.all(q <= ik.upper_limits_rad - margin + 1e-12), q


def random_configs(ik: PandaIK, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    inset = 0.05
    return rng.uniform(ik.lower_limits_rad + inset, ik.upper_limits_rad - inset, size=(n, 7))


def test_model_is_the_seven_joint_arm(ik: PandaIK) -> None:
    assert ik.model.nq == 7
    assert ik.lower_limits_rad.shape == ik.upper_limits_rad.shape == (7,)
    # Datasheet limits of joints 4 and 6 (the asymmetric ones).
    assert ik.upper_limits_rad[3] == pytest.approx(-0.0698)
    assert ik.lower_limits_rad[5] == pytest.approx(-0.0175)


def test_forward_frames(ik: PandaIK) -> None:
    T_base_tcp = ik.forward(HOME_QPOS_RAD)
    np.testing.assert_allclose(T_base_tcp, ik.forward_frame(HOME_QPOS_RAD, TCP_FRAME))
    T_base_hand = ik.forward_frame(HOME_QPOS_RAD, "panda_hand")
    T_hand_tcp = np.linalg.inv(T_base_hand) @ T_base_tcp
    np.testing.assert_allclose(T_hand_tcp[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T_hand_tcp[:3, 3], [0.0, 0.0, 0.1034], atol=1e-12)
    # panda_link0 is the base frame.
    np.testing.assert_allclose(ik.forward_frame(HOME_QPOS_RAD, "panda_link0"), np.eye(4))


def test_unknown_frame_lists_choices(ik: PandaIK) -> None:
    with pytest.raises(ZeroGraspError, match="panda_hand_tcp"):
        ik.forward_frame(HOME_QPOS_RAD, "panda_gripper")


def test_round_trip_at_random_configurations(ik: PandaIK) -> None:
    for q_true in random_configs(ik, 20, seed=7):
        T_target = ik.forward(q_true)
        result = ik.solve(T_target, q_seed_rad=HOME_QPOS_RAD)
        assert result.success, result
        pos, rot = pose_errors(ik.forward(result.q_rad), T_target)
        assert pos <= POS_TOL_M and rot <= ROT_TOL_RAD
        assert result.position_error_m == pytest.approx(pos, abs=1e-12)
        assert result.rotation_error_rad == pytest.approx(rot, abs=1e-9)
        assert_within_limits(ik, result.q_rad)


def test_solution_is_polished_far_below_tolerance(ik: PandaIK) -> None:
    q_true = HOME_QPOS_RAD + np.array([0.3, 0.2, -0.2, 0.3, 0.1, -0.2, 0.4])
    result = ik.solve_local(ik.forward(q_true), HOME_QPOS_RAD)
    assert result.success
    assert result.position_error_m < 1e-8 and result.rotation_error_rad < 1e-7


def test_seed_at_a_solution_is_kept(ik: PandaIK) -> None:
    q_true = random_configs(ik, 1, seed=3)[0]
    result = ik.solve(ik.forward(q_true), q_seed_rad=q_true)
    assert result.success and result.iterations == 0
    np.testing.assert_array_equal(result.q_rad, q_true)


def test_try_all_seeds_is_never_farther_from_the_seed(ik: PandaIK) -> None:
    exhaustive = PandaIK(IKConfig(try_all_seeds=True, num_seeds=4))
    for q_true in random_configs(ik, 3, seed=11):
        T_target = ik.forward(q_true)
        first = ik.solve(T_target)
        best = exhaustive.solve(T_target)
        assert best.success
        if first.success:
            d_first = np.linalg.norm(first.q_rad - HOME_QPOS_RAD)
            assert np.linalg.norm(best.q_rad - HOME_QPOS_RAD) <= d_first + 1e-9


def test_target_out_of_reach_fails(ik: PandaIK) -> None:
    T_target = ik.forward(HOME_QPOS_RAD)
    T_target[:3, 3] += [2.0, 0.0, 0.0]
    result = ik.solve(T_target, num_seeds=3)
    assert isinstance(result, IKResult)
    assert not result.success
    assert result.position_error_m > 1.0
    # The reported errors are those of the configuration returned.
    pos, _ = pose_errors(ik.forward(result.q_rad), T_target)
    assert result.position_error_m == pytest.approx(pos, abs=1e-12)
    assert_within_limits(ik, result.q_rad)


def test_success_is_never_claimed_for_a_missed_pose(ik: PandaIK) -> None:
    """Targets on both sides of the workspace boundary: a success must really reach the pose."""
    rng = np.random.default_rng(5)
    n_success = n_fail = 0
    for _ in range(16):
        R = pin.exp3(rng.normal(size=3) * 2.0)
        p = rng.normal(size=3)
        p *= rng.uniform(0.3, 1.2) / np.linalg.norm(p)
        T_target = np.eye(4)
        T_target[:3, :3], T_target[:3, 3] = R, p + [0.0, 0.0, 0.333]
        result = ik.solve(T_target, num_seeds=2)
        pos, rot = pose_errors(ik.forward(result.q_rad), T_target)
        assert result.success == (pos <= POS_TOL_M and rot <= ROT_TOL_RAD)
        assert_within_limits(ik, result.q_rad)
        n_success += result.success
        n_fail += not result.success
    assert n_success > 0 and n_fail > 0  # the sample really straddles the boundary


def test_solve_respects_joint_limits(ik: PandaIK) -> None:
    # A seed far outside the limits is clipped into them; so is every solution.
    q_seed = ik.upper_limits_rad + 1.0
    for q_true in random_configs(ik, 5, seed=21):
        result = ik.solve(ik.forward(q_true), q_seed_rad=q_seed)
        assert result.success
        assert_within_limits(ik, result.q_rad)
    # A target reached only with joint 4 beyond its upper limit: no solution may exceed it.
    q_bent = HOME_QPOS_RAD.copy()
    q_bent[3] = 0.5  # elbow over-straightened (limit -0.0698)
    result = ik.solve_local(ik.forward(q_bent), HOME_QPOS_RAD)
    assert_within_limits(ik, result.q_rad)


def test_solve_is_deterministic(ik: PandaIK) -> None:
    T_target = ik.forward(random_configs(ik, 1, seed=2)[0])
    seed = ik.upper_limits_rad - 0.1
    a = ik.solve(T_target, q_seed_rad=seed)
    b = ik.solve(T_target, q_seed_rad=seed)
    np.testing.assert_array_equal(a.q_rad, b.q_rad)
    assert a.iterations == b.iterations


def _bad_targets(ik: PandaIK) -> list[np.ndarray]:
    good = ik.forward(HOME_QPOS_RAD)
    nan = good.copy()
    nan[0, 3] = np.nan
    scaled = good.copy()
    scaled[:3, :3] *= 1.1
    mirrored = good.copy()
    mirrored[:3, 0] *= -1.0
    bad_row = good.copy()
    bad_row[3, 0] = 0.5
    return [good[:3, :], good[:3, :3], good.ravel(), nan, scaled, mirrored, bad_row]


@pytest.mark.parametrize("index", range(7))
def test_bad_target_raises(ik: PandaIK, index: int) -> None:
    target = _bad_targets(ik)[index]
    with pytest.raises(ValueError):
        ik.solve(target)
    with pytest.raises(ValueError):
        ik.solve_local(target, HOME_QPOS_RAD)


def test_bad_configuration_raises(ik: PandaIK) -> None:
    target = ik.forward(HOME_QPOS_RAD)
    with pytest.raises(ValueError, match=r"\(7,\)"):
        ik.forward(np.zeros(9))
    with pytest.raises(ValueError, match="finite"):
        ik.forward(np.full(7, np.nan))
    with pytest.raises(ValueError, match=r"\(7,\)"):
        ik.solve(target, q_seed_rad=np.zeros((1, 7)))
    with pytest.raises(ValueError, match=r"\(7,\)"):
        ik.solve_local(target, np.zeros(6))
    with pytest.raises(ValueError, match="num_seeds"):
        ik.solve(target, num_seeds=-1)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="max_iterations"):
        IKConfig(max_iterations=0)
    with pytest.raises(ValueError, match="damping"):
        IKConfig(damping=-1.0)
