"""Inverse kinematics of the Panda arm's tool centre point, on Pinocchio.

The model is the ``example-robot-data`` Panda URDF (see :mod:`.robot_description`), reduced to
the 7 arm joints: both finger joints are locked at 0 (closed). Pinocchio ignores the URDF
``<mimic>`` tag unless asked (``mimic=True``), so the full model has 9 independent joints; the
fingers do not move the TCP frame (it hangs off ``panda_hand``), so locking them changes nothing
for IK. Base frame = ``panda_link0`` (the URDF root, at the identity in Pinocchio's world).

The solver is damped least squares on the SE(3) log error expressed in the TCP frame
(``log6(T_base_tcp^-1 T_base_target)``, with ``Jlog6`` for the Jacobian), clipping the
configuration into the joint limits (minus a margin) after every step. A solution is reported as a
success only if a final forward-kinematics check puts the TCP within both tolerances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import ZeroGraspError
from .robot_description import (
    ARM_JOINT_NAMES,
    FINGER_JOINT_NAMES,
    HOME_QPOS_RAD,
    TCP_FRAME,
    panda_urdf_path,
)

__all__ = ["IKConfig", "IKResult", "PandaIK", "validate_configuration", "validate_transform"]

_NUM_ARM_JOINTS = len(ARM_JOINT_NAMES)
#: Metres of position error counted as equal to one radian of rotation error when attempts are
#: ranked (only used to choose the best failed attempt).
_RANK_M_PER_RAD = 0.1
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)
_EYE6 = np.eye(6)
_EYE6.setflags(write=False)
try:
    # The LAPACK gufunc that ``np.linalg.solve(A, b)`` calls for a (n, n) matrix and a (n,)
    # vector, without that function's Python wrapper (about three quarters of its time on a 6x6
    # system): the same kernel on the same arrays, so the same bits.
    from numpy.linalg._umath_linalg import solve1 as _lapack_solve1
except ImportError:  # pragma: no cover - a numpy without it: the public function
    _lapack_solve1 = None


@dataclass(frozen=True)
class IKConfig:
    """Settings of :class:`PandaIK`.

    Attributes:
        max_iterations: Most damped-least-squares steps per seed.
        position_tolerance_m: TCP position error accepted as reached, in [m].
        rotation_tolerance_rad: TCP rotation error (angle of ``R_cur^T R_target``) accepted as
            reached, in [rad].
        damping: Damping ``lambda`` of ``dq = J^T (J J^T + lambda I)^-1 e``.
        num_seeds: Random restarts tried by :meth:`PandaIK.solve` after the given seed fails.
        joint_limit_margin_rad: Solutions stay this far inside the URDF joint limits, in [rad].
        max_step_rad: Largest change of any joint in one step, in [rad] (the step is scaled down
            to it), which keeps the first steps from a far seed from overshooting.
        polish_iterations: Extra steps taken after the tolerances are met, so that solutions are
            accurate to about 1e-9 m (smooth when a Cartesian path is differentiated numerically).
        stall_iterations: A seed is abandoned when its error has not fallen by 1 % within this
            many steps (unreachable target or stuck at a joint limit).
        try_all_seeds: If False (default), a success from the given seed is returned at once (a
            local solve from the seed ends at a nearby solution, and restarts cost time); if
            True, the random seeds are always tried as well and the success closest to the given
            seed is returned.
    """

    max_iterations: int = 200
    position_tolerance_m: float = 1e-4
    rotation_tolerance_rad: float = 1e-3
    damping: float = 1e-4
    num_seeds: int = 8
    joint_limit_margin_rad: float = 0.005
    max_step_rad: float = 0.5
    polish_iterations: int = 2
    stall_iterations: int = 20
    try_all_seeds: bool = False

    def __post_init__(self) -> None:
        positive = {
            "max_iterations": self.max_iterations,
            "position_tolerance_m": self.position_tolerance_m,
            "rotation_tolerance_rad": self.rotation_tolerance_rad,
            "max_step_rad": self.max_step_rad,
            "stall_iterations": self.stall_iterations,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"IKConfig.{name} must be > 0, found {value}")
        non_negative = {
            "damping": self.damping,
            "num_seeds": self.num_seeds,
            "joint_limit_margin_rad": self.joint_limit_margin_rad,
            "polish_iterations": self.polish_iterations,
        }
        for name, value in non_negative.items():
            if not value >= 0:
                raise ValueError(f"IKConfig.{name} must be >= 0, found {value}")


@dataclass(frozen=True)
class IKResult:
    """Outcome of one IK query.

    Attributes:
        success: True only if ``q_rad`` puts the TCP within both tolerances of the target.
        q_rad: Arm configuration of shape (7,) in [rad] (on failure: the best attempt), within
            the joint limits minus the margin. Read-only.
        position_error_m: ``|p_tcp(q_rad) - p_target|`` in [m].
        rotation_error_rad: Angle of ``R_tcp(q_rad)^T R_target`` in [rad].
        iterations: Steps taken over all seeds tried.
    """

    success: bool
    q_rad: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int

    def __post_init__(self) -> None:
        q = np.array(self.q_rad, dtype=np.float64)
        q.setflags(write=False)
        object.__setattr__(self, "q_rad", q)


def validate_transform(T: np.ndarray, name: str = "transform", atol: float = 1e-5) -> np.ndarray:
    """Check that ``T`` is a finite rigid transform and return it with an exact rotation.

    Args:
        T: Homogeneous transform of shape (4, 4).
        name: Name used in error messages.
        atol: Tolerance on ``R^T R = I`` and on the last row ``[0, 0, 0, 1]``.

    Returns:
        A float64 copy of shape (4, 4) whose rotation block is projected onto SO(3).

    Raises:
        ValueError: Wrong shape, non-finite entries, or not a proper rigid transform.
    """
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), found {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, found {arr.tolist()}")
    r0, r1, r2, r3 = arr[3].tolist()
    if max(abs(r0), abs(r1), abs(r2), abs(r3 - 1.0)) > atol:
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], found {arr[3].tolist()}")
    R = arr[:3, :3]
    ortho_error = float(np.abs(R.T @ R - _EYE3).max())
    if ortho_error <= min(atol, 0.1):
        # |R^T R - I| <= 0.1 entrywise: the eigenvalues of R^T R are >= 0.7 (Gershgorin), so
        # |det R| >= 0.58 and the triple product (rounding ~1e-16) has the sign of
        # np.linalg.det(R), at a tenth of its cost.
        (a, b, c), (d, e, f), (g, h, i) = R.tolist()
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    else:
        det = float(np.linalg.det(R))
    if ortho_error > atol or det <= 0.0:
        raise ValueError(
            f"{name} rotation must be orthonormal with det +1, found max |R^T R - I| = "
            f"{ortho_error:.2e} and det {det:.6f}"
        )
    out = arr.copy()
    if ortho_error > 1e-12:
        u, _, vt = np.linalg.svd(R)
        out[:3, :3] = u @ vt
    out[3] = _LAST_ROW
    return out


def validate_configuration(q_rad: np.ndarray, name: str = "q_rad") -> np.ndarray:
    """Check that ``q_rad`` is a finite arm configuration of shape (7,) and return it as float64.

    Raises:
        ValueError: Wrong shape or non-finite entries (the message names ``name``).
    """
    q = np.asarray(q_rad, dtype=np.float64)
    if q.shape != (_NUM_ARM_JOINTS,):
        raise ValueError(f"{name} must have shape ({_NUM_ARM_JOINTS},), found {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError(f"{name} must be finite, found {q.tolist()}")
    return q


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(A, b)`` for one (n, n) float64 system and an (n,) right-hand side.

    Calls the LAPACK gufunc that ``np.linalg.solve`` wraps (same bits, a quarter of the time).
    A result that is not finite (a singular ``A`` gives NaN) is recomputed by
    ``np.linalg.solve`` itself, which raises its ``LinAlgError`` where it would.
    """
    if _lapack_solve1 is None:
        return np.linalg.solve(A, b)
    x = _lapack_solve1(A, b, signature="dd->d")
    if not math.isfinite(float(x @ x)):
        return np.linalg.solve(A, b)
    return x


class PandaIK:
    """Forward and inverse kinematics of the Panda arm (7 joints, fingers locked closed).

    Args:
        config: Solver settings.

    Example:
        >>> ik = PandaIK()
        >>> T_base_tcp = ik.forward(HOME_QPOS_RAD)
        >>> result = ik.solve(T_base_tcp)
        >>> result.success
        True
    """

    def __init__(self, config: IKConfig = IKConfig()) -> None:
        self.config = config
        full = pin.buildModelFromUrdf(str(panda_urdf_path()))
        missing = [n for n in ARM_JOINT_NAMES + FINGER_JOINT_NAMES if not full.existJointName(n)]
        if missing:
            raise ZeroGraspError(f"Panda URDF lacks joints {missing}; found {list(full.names)}")
        lock_ids = [full.getJointId(n) for n in FINGER_JOINT_NAMES]
        self.model = pin.buildReducedModel(full, lock_ids, pin.neutral(full))
        assert self.model.nq == _NUM_ARM_JOINTS, self.model.nq
        assert tuple(self.model.names)[1:] == ARM_JOINT_NAMES, list(self.model.names)
        self.data = self.model.createData()
        self._tcp_id = self._frame_id(TCP_FRAME)
        self._lower = np.array(self.model.lowerPositionLimit, dtype=np.float64)
        self._upper = np.array(self.model.upperPositionLimit, dtype=np.float64)
        margin = config.joint_limit_margin_rad
        self._lower_safe = self._lower + margin
        self._upper_safe = self._upper - margin
        assert np.all(self._lower_safe < self._upper_safe)
        self._lower.setflags(write=False)
        self._upper.setflags(write=False)

    # ------------------------------------------------------------------ properties
    @property
    def lower_limits_rad(self) -> np.ndarray:
        """URDF lower joint limits, shape (7,), in [rad] (read-only)."""
        return self._lower

    @property
    def upper_limits_rad(self) -> np.ndarray:
        """URDF upper joint limits, shape (7,), in [rad] (read-only)."""
        return self._upper

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of the frames :meth:`forward_frame` accepts."""
        return tuple(f.name for f in self.model.frames)

    # ------------------------------------------------------------------ forward kinematics
    def forward(self, q_rad: np.ndarray) -> np.ndarray:
        """Pose of the TCP in the base frame.

        Args:
            q_rad: Arm configuration of shape (7,) in [rad].

        Returns:
            ``T_base_tcp`` of shape (4, 4), translation in [m].
        """
        return self.forward_frame(q_rad, TCP_FRAME)

    def forward_frame(self, q_rad: np.ndarray, frame_name: str) -> np.ndarray:
        """Pose of any model frame in the base frame (fingers closed).

        Args:
            q_rad: Arm configuration of shape (7,) in [rad].
            frame_name: A name of :attr:`frame_names`, e.g. ``"panda_hand"`` or ``"panda_link4"``.

        Returns:
            ``T_base_frame`` of shape (4, 4), translation in [m].

        Raises:
            ValueError: ``q_rad`` has the wrong shape or is not finite.
            ZeroGraspError: Unknown frame name.
        """
        q = validate_configuration(q_rad, "q_rad")
        fid = self._frame_id(frame_name)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[fid].homogeneous.copy()

    # ------------------------------------------------------------------ inverse kinematics
    def solve(
        self,
        T_base_tcp_target: np.ndarray,
        q_seed_rad: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        num_seeds: int | None = None,
    ) -> IKResult:
        """Find an arm configuration that puts the TCP at a target pose.

        The given seed is tried first; if it fails, ``num_seeds`` random configurations drawn
        uniformly within the limits follow, and the successful solution closest (Euclidean, in
        joint space) to the given seed is returned. With ``config.try_all_seeds`` the random
        seeds are tried even when the given seed succeeds.

        Args:
            T_base_tcp_target: Target TCP pose in the base frame, shape (4, 4), [m].
            q_seed_rad: First seed, shape (7,) in [rad]; default :data:`HOME_QPOS_RAD`. It is
                clipped into the limits.
            rng: Source of the random seeds; default ``np.random.default_rng(0)`` (deterministic).
            num_seeds: Random restarts; default ``config.num_seeds``.

        Returns:
            The chosen solution, or on failure (``success=False``) the attempt with the smallest
            error.

        Raises:
            ValueError: Target not a finite (4, 4) rigid transform, or bad seed shape.
        """
        T_target = validate_transform(T_base_tcp_target, "T_base_tcp_target")
        seed = HOME_QPOS_RAD if q_seed_rad is None else q_seed_rad
        seed = self._clip(validate_configuration(seed, "q_seed_rad"))
        n_random = self.config.num_seeds if num_seeds is None else int(num_seeds)
        if n_random < 0:
            raise ValueError(f"num_seeds must be >= 0, found {n_random}")
        rng = np.random.default_rng(0) if rng is None else rng
        target = pin.SE3(T_target)

        best = self._solve_from(target, seed)
        total_iterations = best.iterations
        if best.success and not self.config.try_all_seeds:
            return best
        successes = [best] if best.success else []
        for _ in range(n_random):
            q0 = rng.uniform(self._lower_safe, self._upper_safe)
            attempt = self._solve_from(target, q0)
            total_iterations += attempt.iterations
            if attempt.success:
                successes.append(attempt)
            elif not successes and self._rank(attempt) < self._rank(best):
                best = attempt
        if successes:
            best = min(successes, key=lambda r: float(np.linalg.norm(r.q_rad - seed)))
        return IKResult(
            success=best.success,
            q_rad=best.q_rad,
            position_error_m=best.position_error_m,
            rotation_error_rad=best.rotation_error_rad,
            iterations=total_iterations,
        )

    def solve_local(self, T_base_tcp_target: np.ndarray, q_seed_rad: np.ndarray) -> IKResult:
        """Single-seed IK, for following a Cartesian path from the previous configuration.

        Args:
            T_base_tcp_target: Target TCP pose in the base frame, shape (4, 4), [m].
            q_seed_rad: Seed of shape (7,) in [rad] (clipped into the limits).

        Returns:
            The result of damped least squares started at the seed.

        Raises:
            ValueError: Target not a finite (4, 4) rigid transform, or bad seed shape.
        """
        T_target = validate_transform(T_base_tcp_target, "T_base_tcp_target")
        seed = self._clip(validate_configuration(q_seed_rad, "q_seed_rad"))
        return self._solve_from(pin.SE3(T_target), seed)

    # ------------------------------------------------------------------ internals
    def _clip(self, q_rad: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(q_rad, self._lower_safe), self._upper_safe)  # = np.clip

    def _frame_id(self, frame_name: str) -> int:
        if not self.model.existFrame(frame_name):
            raise ZeroGraspError(
                f"unknown frame {frame_name!r}; available frames: {list(self.frame_names)}"
            )
        return self.model.getFrameId(frame_name)

    @staticmethod
    def _rank(result: IKResult) -> float:
        return result.position_error_m + _RANK_M_PER_RAD * result.rotation_error_rad

    def _solve_from(self, target: pin.SE3, q0: np.ndarray) -> IKResult:
        """Damped least squares from one seed; ``q0`` is already within the safe limits.

        Written for speed (Python overhead dominates a 7-joint step): locals instead of
        attribute look-ups, the target's arrays read once, forward kinematics of the TCP frame
        only, and the LAPACK kernel of ``np.linalg.solve`` called directly; every floating-point
        operation is the one of the plain formulation, so the results are the same bits
        (``tests/test_ik.py`` compares it with a reference copy).
        """
        cfg = self.config
        model, data, fid = self.model, self.data, self._tcp_id
        lower, upper = self._lower_safe, self._upper_safe
        pos_tol, rot_tol = cfg.position_tolerance_m, cfg.rotation_tolerance_rad
        max_iterations, stall_iterations = cfg.max_iterations, cfg.stall_iterations
        max_step, base_damping = cfg.max_step_rad, cfg.damping
        p_target, R_target = target.translation, target.rotation
        log3, log6, Jlog6, sqrt = pin.log3, pin.log6, pin.Jlog6, math.sqrt
        forward, frame_placement = pin.forwardKinematics, pin.updateFramePlacement
        frame_jacobian, LOCAL = pin.computeFrameJacobian, pin.ReferenceFrame.LOCAL
        minimum, maximum = np.minimum, np.maximum
        q = q0.copy()
        best_q, best_pos, best_rot = q, math.inf, math.inf
        best_rank = math.inf
        stall_ref, stall_count = math.inf, 0
        polish_left = cfg.polish_iterations
        iterations = 0
        while True:
            forward(model, data, q)
            oMf = frame_placement(model, data, fid)  # = framesForwardKinematics' data.oMf[fid]
            dp = oMf.translation - p_target
            rot_vec = log3(oMf.rotation.T @ R_target)
            pos_err, rot_err = sqrt(float(dp @ dp)), sqrt(float(rot_vec @ rot_vec))
            rank = pos_err + _RANK_M_PER_RAD * rot_err
            if rank < best_rank:  # q is never modified in place: no copy needed
                best_q, best_pos, best_rot, best_rank = q, pos_err, rot_err, rank
            if pos_err <= pos_tol and rot_err <= rot_tol:
                if polish_left == 0 or (pos_err < 1e-10 and rot_err < 1e-9):
                    break
                polish_left -= 1
            if iterations >= max_iterations:
                break
            # Stall detection: abandon a seed whose error stopped falling.
            if rank < 0.99 * stall_ref:
                stall_ref, stall_count = rank, 0
            else:
                stall_count += 1
                if stall_count >= stall_iterations:
                    break
            # Error twist in the TCP frame and its Jacobian w.r.t. q.
            tcpMtarget = oMf.actInv(target)
            err = log6(tcpMtarget).vector
            J = Jlog6(tcpMtarget.inverse()) @ frame_jacobian(model, data, q, fid, LOCAL)
            # Levenberg-Marquardt style: the damping shrinks with the error, so convergence is
            # quadratic near the solution yet steps stay tame far from it or near singularities.
            damping = base_damping * min(1.0, sqrt(float(err @ err))) + 1e-12
            dq = J.T @ _solve(J @ J.T + damping * _EYE6, err)
            # Active set: joints held at a limit that the step pushes further out are dropped
            # from the Jacobian, so the other joints take up the whole error instead of a clipped
            # remainder (keeps convergence quadratic when a solution lies on a limit). Only
            # looked at when some joint is at a limit (q is always clipped into them).
            at_lower, at_upper = q <= lower, q >= upper
            if (at_lower | at_upper).any():
                blocked = (at_lower & (dq < 0.0)) | (at_upper & (dq > 0.0))
                if blocked.any():
                    J[:, blocked] = 0.0
                    dq = J.T @ _solve(J @ J.T + damping * _EYE6, err)
            step = float(abs(dq).max())
            if step > max_step:
                dq *= max_step / step
            q = minimum(maximum(q + dq, lower), upper)  # = np.clip(q + dq, lower, upper)
            iterations += 1
        success = best_pos <= cfg.position_tolerance_m and best_rot <= cfg.rotation_tolerance_rad
        return IKResult(
            success=bool(success),
            q_rad=best_q,
            position_error_m=best_pos,
            rotation_error_rad=best_rot,
            iterations=iterations,
        )
