"""Tests of zerograsp_env.ik: Pinocchio IK of the Panda TCP."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.ik import IKConfig, IKResult, PandaIK, validate_transform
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


# ---------------------------------------------------------------- the fast solver vs the plain one
def _reference_validate_transform(T: np.ndarray, atol: float = 1e-5) -> np.ndarray:
    """The plain checks of :func:`validate_transform` (np.all, np.linalg.det)."""
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise ValueError("shape or finite")
    if float(np.abs(arr[3] - [0.0, 0.0, 0.0, 1.0]).max()) > atol:
        raise ValueError("last row")
    R = arr[:3, :3]
    ortho_error = float(np.abs(R.T @ R - np.eye(3)).max())
    if ortho_error > atol or float(np.linalg.det(R)) <= 0.0:
        raise ValueError("rotation")
    out = arr.copy()
    if ortho_error > 1e-12:
        u, _, vt = np.linalg.svd(R)
        out[:3, :3] = u @ vt
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def _reference_solve_from(ik: PandaIK, target: pin.SE3, q0: np.ndarray) -> tuple[IKResult, int]:
    """Damped least squares written plainly (all frames' kinematics, np.linalg.solve, np.clip,
    the active set tested at every step): the formulation ``PandaIK._solve_from`` must match
    bit for bit. Also returns how many steps dropped a joint at a limit."""
    cfg = ik.config
    model, data, fid = ik.model, ik.data, ik._tcp_id
    lower, upper = ik._lower_safe, ik._upper_safe
    q = q0.copy()
    best_q, best_pos, best_rot, best_rank = q.copy(), np.inf, np.inf, np.inf
    stall_ref, stall_count, iterations, n_blocked = np.inf, 0, 0, 0
    polish_left = cfg.polish_iterations
    while True:
        pin.framesForwardKinematics(model, data, q)
        oMf = data.oMf[fid]
        dp = oMf.translation - target.translation
        rot_vec = pin.log3(oMf.rotation.T @ target.rotation)
        pos_err, rot_err = np.sqrt(float(dp @ dp)), np.sqrt(float(rot_vec @ rot_vec))
        rank = pos_err + 0.1 * rot_err
        if rank < best_rank:
            best_q, best_pos, best_rot, best_rank = q.copy(), pos_err, rot_err, rank
        if pos_err <= cfg.position_tolerance_m and rot_err <= cfg.rotation_tolerance_rad:
            if polish_left == 0 or (pos_err < 1e-10 and rot_err < 1e-9):
                break
            polish_left -= 1
        if iterations >= cfg.max_iterations:
            break
        if rank < 0.99 * stall_ref:
            stall_ref, stall_count = rank, 0
        else:
            stall_count += 1
            if stall_count >= cfg.stall_iterations:
                break
        tcpMtarget = oMf.actInv(target)
        err = pin.log6(tcpMtarget).vector
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        J = pin.Jlog6(tcpMtarget.inverse()) @ J
        damping = cfg.damping * min(1.0, np.sqrt(float(err @ err))) + 1e-12
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        blocked = ((q <= lower) & (dq < 0.0)) | ((q >= upper) & (dq > 0.0))
        if blocked.any():
            n_blocked += 1
            J[:, blocked] = 0.0
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = float(np.abs(dq).max())
        if step > cfg.max_step_rad:
            dq *= cfg.max_step_rad / step
        q = np.clip(q + dq, lower, upper)
        iterations += 1
    success = best_pos <= cfg.position_tolerance_m and best_rot <= cfg.rotation_tolerance_rad
    return IKResult(bool(success), best_q, best_pos, best_rot, iterations), n_blocked


def test_solver_matches_the_plain_formulation_bit_for_bit(ik: PandaIK) -> None:
    """The speed-ups of ``solve_local`` (TCP frame only, direct LAPACK call, active set looked at
    only at a limit, cheaper validation) must not change a single bit: random reachable targets
    from near and far seeds, seeds outside the limits (clipped onto them, which exercises the
    active set), targets out of reach (stall) and rotations that need re-orthonormalising."""
    rng = np.random.default_rng(1234)
    n_blocked = n_fail = n_projected = 0
    for i in range(90):
        q_true = rng.uniform(ik.lower_limits_rad, ik.upper_limits_rad)
        T = ik.forward(q_true)
        kind = i % 5
        if kind == 0:  # nearby seed: a line-following step
            seed = q_true + rng.normal(scale=0.02, size=7)
        elif kind == 1:  # far seed
            seed = rng.uniform(ik.lower_limits_rad, ik.upper_limits_rad)
        elif kind == 2:  # seed beyond the limits: clipped onto them
            seed = q_true + rng.choice([-1.0, 1.0], size=7) * rng.uniform(0.0, 3.0, size=7)
        elif kind == 3:  # out of reach
            T[:3, 3] *= rng.uniform(1.5, 2.5)
            seed = rng.uniform(ik.lower_limits_rad, ik.upper_limits_rad)
        else:  # rotation off SO(3) by ~1e-9: validate_transform projects it
            T[:3, :3] += rng.normal(scale=1e-9, size=(3, 3))
            seed = q_true + rng.normal(scale=0.3, size=7)
            n_projected += 1
        T_ref = _reference_validate_transform(T)
        np.testing.assert_array_equal(validate_transform(T), T_ref)
        q0 = np.clip(seed, ik._lower_safe, ik._upper_safe)
        ref, blocked = _reference_solve_from(ik, pin.SE3(T_ref), q0)
        got = ik.solve_local(T, seed)
        np.testing.assert_array_equal(got.q_rad, ref.q_rad)
        assert (got.success, got.position_error_m, got.rotation_error_rad, got.iterations) == (
            ref.success, ref.position_error_m, ref.rotation_error_rad, ref.iterations), i
        n_blocked += blocked > 0
        n_fail += not ref.success
    # The sample covers the active set, failures and re-orthonormalised targets.
    assert n_blocked >= 5 and n_fail >= 10 and n_projected > 0


def test_validate_transform_rejects_as_the_plain_checks(ik: PandaIK) -> None:
    rng = np.random.default_rng(8)
    for _ in range(200):
        T = ik.forward(rng.uniform(ik.lower_limits_rad, ik.upper_limits_rad))
        T += rng.normal(size=(4, 4)) * 10.0 ** rng.uniform(-8, -3) * (rng.random((4, 4)) < 0.3)
        if rng.random() < 0.2:
            T[:3, 0] *= -1.0  # a reflection
        try:
            expected = _reference_validate_transform(T)
        except ValueError:
            with pytest.raises(ValueError):
                validate_transform(T)
        else:
            np.testing.assert_array_equal(validate_transform(T), expected)
