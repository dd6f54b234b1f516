"""Tests of zerograsp_env.trajectory: ruckig joint motions and Cartesian lines."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.ik import IKResult, PandaIK
from zerograsp_env.robot_description import HOME_QPOS_RAD
from zerograsp_env.trajectory import (
    CartesianPathError,
    JointLimits,
    JointTrajectory,
    _path_profile,
    plan_cartesian_line,
    plan_joint_motion,
)

DT_S = 0.002
#: Top-down grasp pose in front of the robot: TCP z axis pointing down.
T_BASE_TCP_ABOVE = np.array(
    [[1.0, 0.0, 0.0, 0.5], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.3], [0.0, 0.0, 0.0, 1.0]]
)


@pytest.fixture(scope="module")
def ik() -> PandaIK:
    return PandaIK()


@pytest.fixture(scope="module")
def limits() -> JointLimits:
    return JointLimits.panda()


@pytest.fixture(scope="module")
def q_above(ik: PandaIK) -> np.ndarray:
    result = ik.solve(T_BASE_TCP_ABOVE)
    assert result.success
    return result.q_rad


def assert_uniform_grid(traj: JointTrajectory, dt_s: float) -> None:
    assert traj.times_s[0] == 0.0
    np.testing.assert_allclose(np.diff(traj.times_s), dt_s, rtol=1e-9)


# ---------------------------------------------------------------------------- JointLimits
def test_panda_limits_are_scaled_datasheet_values() -> None:
    lim = JointLimits.panda(scale_velocity=1.0, scale_acceleration=0.5, scale_jerk=0.1)
    np.testing.assert_allclose(lim.velocity, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(lim.acceleration, 0.5 * np.array([15, 7.5, 10, 12.5, 15, 20, 20]))
    np.testing.assert_allclose(lim.jerk, 0.1 * np.array([7500, 3750, 5000, 6250, 7500, 1e4, 1e4]))
    with pytest.raises(ValueError, match="scale_velocity"):
        JointLimits.panda(scale_velocity=1.5)
    with pytest.raises(ValueError, match=r"\(7,\)"):
        JointLimits(np.ones(6), np.ones(7), np.ones(7))
    with pytest.raises(ValueError, match="> 0"):
        JointLimits(np.ones(7), np.zeros(7), np.ones(7))


# ---------------------------------------------------------------------------- joint motion
def test_joint_motion_respects_limits(limits: JointLimits, q_above: np.ndarray) -> None:
    traj = plan_joint_motion(HOME_QPOS_RAD, q_above, limits, dt_s=DT_S)
    assert_uniform_grid(traj, DT_S)
    np.testing.assert_array_equal(traj.positions_rad[0], HOME_QPOS_RAD)
    np.testing.assert_array_equal(traj.positions_rad[-1], q_above)
    for end in (0, -1):
        np.testing.assert_array_equal(traj.velocities_rad_s[end], 0.0)
        np.testing.assert_array_equal(traj.accelerations_rad_s2[end], 0.0)

    rel = 1e-6
    assert np.all(np.abs(traj.velocities_rad_s) <= limits.velocity * (1 + rel))
    assert np.all(np.abs(traj.accelerations_rad_s2) <= limits.acceleration * (1 + rel))
    # Finite differences of the sampled positions are averages of the true derivatives.
    q = traj.positions_rad
    fd_vel = np.diff(q, axis=0) / DT_S
    fd_acc = np.diff(q, n=2, axis=0) / DT_S**2
    fd_jerk = np.diff(traj.accelerations_rad_s2, axis=0) / DT_S
    assert np.all(np.abs(fd_vel) <= limits.velocity * (1 + rel))
    assert np.all(np.abs(fd_acc) <= limits.acceleration * (1 + 1e-3))
    assert np.all(np.abs(fd_jerk) <= limits.jerk * 1.05)
    # Analytic velocities agree with the positions.
    np.testing.assert_allclose(
        fd_vel, 0.5 * (traj.velocities_rad_s[1:] + traj.velocities_rad_s[:-1]), atol=1e-3
    )
    # Time-optimal: some joint hits its velocity or acceleration limit.
    use = max(
        np.max(np.abs(traj.velocities_rad_s) / limits.velocity),
        np.max(np.abs(traj.accelerations_rad_s2) / limits.acceleration),
    )
    assert use > 0.99


def test_slower_limits_give_a_longer_motion(q_above: np.ndarray) -> None:
    fast = plan_joint_motion(HOME_QPOS_RAD, q_above, JointLimits.panda(0.5, 0.3, 0.3))
    slow = plan_joint_motion(HOME_QPOS_RAD, q_above, JointLimits.panda(0.1, 0.1, 0.1))
    assert slow.duration_s > 2 * fast.duration_s


def test_joint_motion_without_displacement(limits: JointLimits) -> None:
    traj = plan_joint_motion(HOME_QPOS_RAD, HOME_QPOS_RAD, limits)
    assert traj.times_s.shape == (1,) and traj.duration_s == 0.0
    np.testing.assert_array_equal(traj.positions_rad[0], HOME_QPOS_RAD)


def test_joint_motion_rejects_bad_goals(ik: PandaIK, limits: JointLimits) -> None:
    bounds = (ik.lower_limits_rad, ik.upper_limits_rad)
    goal = HOME_QPOS_RAD.copy()
    goal[3] = 0.2  # joint 4 upper limit is -0.0698
    with pytest.raises(ValueError, match=r"joints \[4\]"):
        plan_joint_motion(HOME_QPOS_RAD, goal, limits, position_limits_rad=bounds)
    with pytest.raises(ValueError, match="finite"):
        plan_joint_motion(HOME_QPOS_RAD, np.full(7, np.nan), limits)
    with pytest.raises(ValueError, match=r"\(7,\)"):
        plan_joint_motion(HOME_QPOS_RAD, np.zeros(9), limits)
    with pytest.raises(ValueError, match="dt_s"):
        plan_joint_motion(HOME_QPOS_RAD, HOME_QPOS_RAD + 0.1, limits, dt_s=0.0)


def test_concatenate(limits: JointLimits, q_above: np.ndarray) -> None:
    there = plan_joint_motion(HOME_QPOS_RAD, q_above, limits)
    back = plan_joint_motion(q_above, HOME_QPOS_RAD, limits)
    both = there.concatenate(back)
    assert_uniform_grid(both, DT_S)
    assert both.duration_s == pytest.approx(there.duration_s + back.duration_s)
    n = there.times_s.size
    np.testing.assert_array_equal(both.positions_rad[:n], there.positions_rad)
    np.testing.assert_array_equal(both.positions_rad[n:], back.positions_rad[1:])
    with pytest.raises(ValueError, match="rad away"):
        there.concatenate(there)
    coarse = plan_joint_motion(q_above, HOME_QPOS_RAD, limits, dt_s=0.004)
    with pytest.raises(ValueError, match="dt_s"):
        there.concatenate(coarse)


def test_trajectory_is_validated() -> None:
    q = np.zeros((3, 7))
    with pytest.raises(ValueError, match="uniformly"):
        JointTrajectory(np.array([0.0, 0.1, 0.3]), q, q, q)
    with pytest.raises(ValueError, match="start at 0"):
        JointTrajectory(np.array([0.1, 0.2, 0.3]), q, q, q)
    with pytest.raises(ValueError, match=r"\(3, 7\)"):
        JointTrajectory(np.array([0.0, 0.1, 0.2]), np.zeros((3, 6)), q, q)


# ---------------------------------------------------------------------------- Cartesian line
def distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances [m] of points p (N, 3) to the segment a-b."""
    ab = b - a
    s = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def check_line(ik: PandaIK, traj: JointTrajectory, q_start, T_goal, limits: JointLimits) -> None:
    assert_uniform_grid(traj, DT_S)
    np.testing.assert_array_equal(traj.positions_rad[0], q_start)
    T_start = ik.forward(q_start)
    tcp = np.array([ik.forward(q)[:3, 3] for q in traj.positions_rad])
    if np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]) > 1e-9:
        assert distance_to_segment(tcp, T_start[:3, 3], T_goal[:3, 3]).max() < 1e-3
    else:
        assert np.linalg.norm(tcp - T_start[:3, 3], axis=1).max() < 1e-3
    T_end = ik.forward(traj.positions_rad[-1])
    assert np.linalg.norm(T_end[:3, 3] - T_goal[:3, 3]) <= 1e-4
    assert np.linalg.norm(pin.log3(T_end[:3, :3].T @ T_goal[:3, :3])) <= 1e-3
    steps = np.abs(np.diff(traj.positions_rad, axis=0))
    assert np.all(steps <= limits.velocity * DT_S * 1.02)
    for end in (0, -1):
        np.testing.assert_array_equal(traj.velocities_rad_s[end], 0.0)
    q = traj.positions_rad
    if q.shape[0] >= 3:
        central = (q[2:] - q[:-2]) / (2 * DT_S)
        np.testing.assert_allclose(traj.velocities_rad_s[1:-1], central, atol=1e-9)
    assert np.all(np.abs(traj.velocities_rad_s) <= limits.velocity * 1.02)


def test_cartesian_line_down(ik: PandaIK, limits: JointLimits, q_above: np.ndarray) -> None:
    T_goal = T_BASE_TCP_ABOVE.copy()
    T_goal[2, 3] -= 0.10
    traj = plan_cartesian_line(ik, q_above, T_goal, dt_s=DT_S, max_speed_m_s=0.1)
    check_line(ik, traj, q_above, T_goal, limits)
    tcp = np.array([ik.forward(q) for q in traj.positions_rad])
    # Orientation held, progress monotone, speed within the limit.
    rot_dev = [np.linalg.norm(pin.log3(T[:3, :3].T @ T_goal[:3, :3])) for T in tcp]
    assert max(rot_dev) < 1e-6
    assert np.all(np.diff(tcp[:, 2, 3]) <= 1e-9)
    speed = np.linalg.norm(np.diff(tcp[:, :3, 3], axis=0), axis=1) / DT_S
    assert speed.max() <= 0.1 * (1 + 1e-3) and speed.max() > 0.09
    # Smooth joints: finite-difference accelerations stay small (no IK noise).
    assert np.abs(traj.accelerations_rad_s2).max() < 10.0


def test_cartesian_line_with_rotation(ik: PandaIK, limits: JointLimits, q_above) -> None:
    T_goal = T_BASE_TCP_ABOVE.copy()
    T_goal[:3, 3] += [0.05, 0.03, -0.02]
    T_goal[:3, :3] = T_goal[:3, :3] @ pin.exp3(np.array([0.0, 0.0, 0.35]))
    traj = plan_cartesian_line(ik, q_above, T_goal, dt_s=DT_S)
    check_line(ik, traj, q_above, T_goal, limits)
    angles = [
        np.linalg.norm(pin.log3(T_BASE_TCP_ABOVE[:3, :3].T @ ik.forward(q)[:3, :3]))
        for q in traj.positions_rad
    ]
    assert np.all(np.diff(angles) >= -1e-6)
    assert angles[-1] == pytest.approx(0.35, abs=1e-3)


def test_cartesian_pure_rotation_and_no_motion(ik: PandaIK, limits: JointLimits, q_above) -> None:
    T_goal = T_BASE_TCP_ABOVE @ np.block(
        [[pin.exp3(np.array([0.0, 0.0, -0.5])), np.zeros((3, 1))], [np.zeros((1, 3)), 1.0]]
    )
    traj = plan_cartesian_line(ik, q_above, T_goal)
    check_line(ik, traj, q_above, T_goal, limits)
    still = plan_cartesian_line(ik, q_above, ik.forward(q_above))
    assert still.times_s.shape == (1,)


def test_cartesian_line_out_of_reach(ik: PandaIK, q_above: np.ndarray) -> None:
    # Near full stretch the arm is singular: the joints would jump before IK fails outright.
    T_goal = T_BASE_TCP_ABOVE.copy()
    T_goal[0, 3] = 1.3
    with pytest.raises(CartesianPathError):
        plan_cartesian_line(ik, q_above, T_goal, max_speed_m_s=0.2)


class _IKFailingAfter(PandaIK):
    """PandaIK whose solve_local reports failure from the n-th call on."""

    def __init__(self, n_ok: int) -> None:
        super().__init__()
        self.calls, self.n_ok = 0, n_ok

    def solve_local(self, T_base_tcp_target, q_seed_rad):
        self.calls += 1
        result = super().solve_local(T_base_tcp_target, q_seed_rad)
        if self.calls <= self.n_ok:
            return result
        return IKResult(False, result.q_rad, 0.01, 0.0, result.iterations)


def test_cartesian_line_reports_ik_failure(q_above: np.ndarray) -> None:
    T_goal = T_BASE_TCP_ABOVE.copy()
    T_goal[2, 3] -= 0.10
    with pytest.raises(CartesianPathError, match="IK failed at sample 6/"):
        plan_cartesian_line(_IKFailingAfter(n_ok=5), q_above, T_goal)


def test_cartesian_line_too_fast_for_the_joints(ik: PandaIK, q_above: np.ndarray) -> None:
    T_goal = T_BASE_TCP_ABOVE.copy()
    T_goal[2, 3] -= 0.10
    crawl = JointLimits(np.full(7, 0.05), np.full(7, 1.0), np.full(7, 10.0))
    with pytest.raises(CartesianPathError, match="would jump"):
        plan_cartesian_line(ik, q_above, T_goal, joint_limits=crawl)
    assert issubclass(CartesianPathError, ZeroGraspError)


def test_cartesian_line_rejects_bad_input(ik: PandaIK, q_above: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        plan_cartesian_line(ik, q_above, np.eye(3))
    with pytest.raises(ValueError, match="max_speed_m_s"):
        plan_cartesian_line(ik, q_above, T_BASE_TCP_ABOVE, max_speed_m_s=0.0)
    q_at_limit = q_above.copy()
    q_at_limit[0] = ik.upper_limits_rad[0]
    with pytest.raises(CartesianPathError, match="margin"):
        plan_cartesian_line(ik, q_at_limit, T_BASE_TCP_ABOVE)


class _RecordingIK(PandaIK):
    """PandaIK that records the targets given to solve_local."""

    def __init__(self) -> None:
        super().__init__()
        self.targets: list[np.ndarray] = []

    def solve_local(self, T_base_tcp_target, q_seed_rad):
        self.targets.append(np.array(T_base_tcp_target))
        return super().solve_local(T_base_tcp_target, q_seed_rad)


def test_cartesian_line_samples_are_the_plain_per_sample_poses(ik: PandaIK, q_above) -> None:
    """The line's targets (built for all samples at once) and joints are those of the plain
    sample-by-sample formulation, bit for bit."""
    T_goal = T_BASE_TCP_ABOVE.copy()
    T_goal[:3, 3] += [0.04, -0.03, -0.08]
    T_goal[:3, :3] = T_goal[:3, :3] @ pin.exp3(np.array([0.1, -0.2, 0.3]))
    recorder = _RecordingIK()
    traj = plan_cartesian_line(recorder, q_above, T_goal, dt_s=0.04, max_speed_m_s=0.05)
    T_start = ik.forward(q_above)
    p_start, R_start = T_start[:3, 3], T_start[:3, :3]
    dp = T_goal[:3, 3] - p_start
    omega = pin.log3(R_start.T @ T_goal[:3, :3])
    length, angle = float(np.linalg.norm(dp)), float(np.linalg.norm(omega))
    limits_u = tuple(min(a / length, b / angle) for a, b in zip((0.05, 0.5, 5.0), (0.5, 2.5, 25.0)))
    _, u = _path_profile(limits_u, 0.04)
    assert len(recorder.targets) == u.size - 1 == traj.times_s.size - 1
    q = q_above
    for k in range(1, u.size):
        T_k = np.eye(4)
        T_k[:3, 3] = p_start + u[k] * dp
        T_k[:3, :3] = R_start @ pin.exp3(u[k] * omega)
        np.testing.assert_array_equal(recorder.targets[k - 1], T_k)
        q = ik.solve_local(T_k, q).q_rad
        np.testing.assert_array_equal(traj.positions_rad[k], q)
