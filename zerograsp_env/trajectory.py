"""Jerk-limited joint and Cartesian trajectories for the Panda arm, on ruckig.

* :func:`plan_joint_motion`: time-optimal rest-to-rest motion in joint space (ruckig offline,
  all 7 joints synchronised), sampled every ``dt_s``.
* :func:`plan_cartesian_line`: the TCP follows a straight line; a 1-DoF ruckig profile on the
  normalised path parameter ``u`` in [0, 1] gives the timing, and IK
  (:meth:`PandaIK.solve_local`, seeded by the previous sample) gives the joints.

Trajectories are sampled on a uniform grid ``t_k = k dt`` that starts at 0; the last sample is
the first grid time at or after the profile's end, where the motion is already at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import ruckig

from .errors import ZeroGraspError
from .ik import PandaIK, validate_configuration, validate_transform

__all__ = [
    "JointLimits",
    "JointTrajectory",
    "CartesianPathError",
    "plan_joint_motion",
    "plan_cartesian_line",
]

_NUM_JOINTS = 7
# Franka Panda datasheet limits per joint
# (https://frankaemika.github.io/docs/control_parameters.html).
_PANDA_VELOCITY_RAD_S = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
_PANDA_ACCELERATION_RAD_S2 = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
_PANDA_JERK_RAD_S3 = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
#: Relative slack on the joint-step check of a Cartesian line (finite-difference rounding).
_STEP_MARGIN = 0.02
_RUCKIG_OK = (ruckig.Result.Working, ruckig.Result.Finished)


class CartesianPathError(ZeroGraspError):
    """A Cartesian path cannot be followed: IK fails at a sample or a joint would jump."""


def _frozen_array(value: np.ndarray, name: str, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, found {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class JointLimits:
    """Per-joint kinematic limits of the arm, each of shape (7,) and > 0.

    Attributes:
        velocity: Largest |joint velocity| in [rad/s].
        acceleration: Largest |joint acceleration| in [rad/s^2].
        jerk: Largest |joint jerk| in [rad/s^3].
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self) -> None:
        for name in ("velocity", "acceleration", "jerk"):
            arr = _frozen_array(getattr(self, name), f"JointLimits.{name}", (_NUM_JOINTS,))
            if not np.all(arr > 0.0):
                raise ValueError(f"JointLimits.{name} must be > 0, found {arr.tolist()}")
            object.__setattr__(self, name, arr)

    @staticmethod
    def panda(
        scale_velocity: float = 0.5, scale_acceleration: float = 0.3, scale_jerk: float = 0.3
    ) -> JointLimits:
        """Franka datasheet limits scaled down by the given factors (each in (0, 1]).

        Raises:
            ValueError: A scale outside (0, 1].
        """
        scales = {
            "scale_velocity": scale_velocity,
            "scale_acceleration": scale_acceleration,
            "scale_jerk": scale_jerk,
        }
        for name, value in scales.items():
            if not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must lie in (0, 1], found {value}")
        return JointLimits(
            velocity=scale_velocity * np.array(_PANDA_VELOCITY_RAD_S),
            acceleration=scale_acceleration * np.array(_PANDA_ACCELERATION_RAD_S2),
            jerk=scale_jerk * np.array(_PANDA_JERK_RAD_S3),
        )


@dataclass(frozen=True)
class JointTrajectory:
    """Arm trajectory sampled on a uniform time grid (arrays are read-only).

    Attributes:
        times_s: Sample times of shape (T,) in [s]; ``times_s[0] == 0``, constant spacing.
        positions_rad: Joint positions of shape (T, 7) in [rad].
        velocities_rad_s: Joint velocities of shape (T, 7) in [rad/s].
        accelerations_rad_s2: Joint accelerations of shape (T, 7) in [rad/s^2].
    """

    times_s: np.ndarray
    positions_rad: np.ndarray
    velocities_rad_s: np.ndarray
    accelerations_rad_s2: np.ndarray

    def __post_init__(self) -> None:
        times = np.array(self.times_s, dtype=np.float64)
        if times.ndim != 1 or times.size == 0:
            raise ValueError(f"times_s must have shape (T,) with T >= 1, found {times.shape}")
        n = times.size
        for name in ("positions_rad", "velocities_rad_s", "accelerations_rad_s2"):
            arr = _frozen_array(getattr(self, name), name, (n, _NUM_JOINTS))
            object.__setattr__(self, name, arr)
        if times[0] != 0.0:
            raise ValueError(f"times_s must start at 0, found {times[0]}")
        if n >= 2:
            steps = np.diff(times)
            if steps[0] <= 0.0 or not np.allclose(steps, steps[0], rtol=1e-6, atol=1e-12):
                raise ValueError(
                    f"times_s must be uniformly spaced, found steps {steps.min()}..{steps.max()} s"
                )
        object.__setattr__(self, "times_s", _frozen_array(times, "times_s", (n,)))

    @property
    def duration_s(self) -> float:
        """Time of the last sample in [s]."""
        return float(self.times_s[-1])

    @property
    def dt_s(self) -> float | None:
        """Sample spacing in [s], or None for a single-sample trajectory."""
        return float(self.times_s[1] - self.times_s[0]) if self.times_s.size >= 2 else None

    def concatenate(self, other: JointTrajectory, atol_rad: float = 1e-6) -> JointTrajectory:
        """Append ``other`` after this trajectory, shifting its times.

        ``other`` must start where this one ends (within ``atol_rad``); its first sample, which
        repeats that configuration, is dropped.

        Args:
            other: The trajectory to play next; same ``dt_s`` (unless either has one sample).
            atol_rad: Largest accepted gap between the two configurations in [rad].

        Raises:
            ValueError: The sample spacings differ or the configurations do not meet.
        """
        gap = float(np.abs(other.positions_rad[0] - self.positions_rad[-1]).max())
        if gap > atol_rad:
            raise ValueError(
                f"cannot concatenate: other starts {gap:.3g} rad away from where this ends "
                f"(at most {atol_rad} rad)"
            )
        if other.times_s.size == 1:
            return self
        if self.times_s.size == 1:
            return other
        dt, dt_other = self.dt_s, other.dt_s
        if not math.isclose(dt, dt_other, rel_tol=1e-6):
            raise ValueError(f"cannot concatenate: dt_s {dt} s vs {dt_other} s")
        n = self.times_s.size + other.times_s.size - 1
        return JointTrajectory(
            times_s=np.arange(n) * dt,
            positions_rad=np.vstack([self.positions_rad, other.positions_rad[1:]]),
            velocities_rad_s=np.vstack([self.velocities_rad_s, other.velocities_rad_s[1:]]),
            accelerations_rad_s2=np.vstack(
                [self.accelerations_rad_s2, other.accelerations_rad_s2[1:]]
            ),
        )


def _check_dt(dt_s: float) -> float:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a finite number > 0, found {dt_s}")
    return float(dt_s)


def _grid(duration_s: float, dt_s: float) -> np.ndarray:
    """Uniform times 0, dt, ... up to the first one at or after ``duration_s``."""
    n = max(0, math.ceil(duration_s / dt_s - 1e-9))
    return np.arange(n + 1) * dt_s


def plan_joint_motion(
    q_start_rad: np.ndarray,
    q_goal_rad: np.ndarray,
    limits: JointLimits,
    dt_s: float = 0.002,
    position_limits_rad: tuple[np.ndarray, np.ndarray] | None = None,
) -> JointTrajectory:
    """Time-optimal, jerk-limited rest-to-rest joint motion (all joints finish together).

    Args:
        q_start_rad: Start configuration of shape (7,) in [rad].
        q_goal_rad: Goal configuration of shape (7,) in [rad].
        limits: Velocity, acceleration and jerk limits.
        dt_s: Sample spacing in [s].
        position_limits_rad: Optional ``(lower, upper)`` joint limits, each (7,) in [rad] (e.g.
            ``(ik.lower_limits_rad, ik.upper_limits_rad)``); start and goal must lie within.

    Returns:
        The trajectory; first sample exactly ``q_start_rad``, last exactly ``q_goal_rad``, both at
        rest. Velocities and accelerations are ruckig's analytic values.

    Raises:
        ValueError: Bad shapes, non-finite values, or start / goal outside the position limits.
    """
    q_start = validate_configuration(q_start_rad, "q_start_rad")
    q_goal = validate_configuration(q_goal_rad, "q_goal_rad")
    dt_s = _check_dt(dt_s)
    if position_limits_rad is not None:
        lower = validate_configuration(position_limits_rad[0], "position_limits_rad[0]")
        upper = validate_configuration(position_limits_rad[1], "position_limits_rad[1]")
        for name, q in (("q_start_rad", q_start), ("q_goal_rad", q_goal)):
            outside = np.flatnonzero((q < lower) | (q > upper))
            if outside.size:
                raise ValueError(
                    f"{name} is outside the joint limits at joints {(outside + 1).tolist()}: "
                    f"{q[outside].tolist()} rad not in "
                    f"{list(zip(lower[outside].tolist(), upper[outside].tolist()))}"
                )

    otg = ruckig.Ruckig(_NUM_JOINTS)
    inp = ruckig.InputParameter(_NUM_JOINTS)
    inp.current_position = q_start.tolist()
    inp.current_velocity = [0.0] * _NUM_JOINTS
    inp.current_acceleration = [0.0] * _NUM_JOINTS
    inp.target_position = q_goal.tolist()
    inp.target_velocity = [0.0] * _NUM_JOINTS
    inp.target_acceleration = [0.0] * _NUM_JOINTS
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    traj = ruckig.Trajectory(_NUM_JOINTS)
    result = otg.calculate(inp, traj)
    if result not in _RUCKIG_OK:
        raise RuntimeError(
            f"ruckig failed with {result} for {q_start.tolist()} -> {q_goal.tolist()}"
        )

    duration = float(traj.duration)
    times = _grid(duration, dt_s)
    pos = np.empty((times.size, _NUM_JOINTS))
    vel = np.empty_like(pos)
    acc = np.empty_like(pos)
    for k, t in enumerate(times):
        p, v, a = traj.at_time(min(float(t), duration))
        pos[k], vel[k], acc[k] = p, v, a
    pos[0], vel[0], acc[0] = q_start, 0.0, 0.0
    pos[-1], vel[-1], acc[-1] = q_goal, 0.0, 0.0
    return JointTrajectory(times, pos, vel, acc)


def _path_profile(
    limits_u: tuple[float, float, float], dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rest-to-rest ruckig profile of ``u`` from 0 to 1; returns (times (T,), u (T,))."""
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [1.0]
    inp.current_velocity, inp.target_velocity = [0.0], [0.0]
    inp.current_acceleration, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = ([x] for x in limits_u)
    traj = ruckig.Trajectory(1)
    result = otg.calculate(inp, traj)
    if result not in _RUCKIG_OK:
        raise RuntimeError(f"ruckig failed with {result} on the path parameter, limits {limits_u}")
    duration = float(traj.duration)
    times = _grid(duration, dt_s)
    u = np.array([traj.at_time(min(float(t), duration))[0][0] for t in times])
    u[0], u[-1] = 0.0, 1.0
    return times, np.clip(u, 0.0, 1.0)


def plan_cartesian_line(
    ik: PandaIK,
    q_start_rad: np.ndarray,
    T_base_tcp_goal: np.ndarray,
    dt_s: float = 0.002,
    max_speed_m_s: float = 0.1,
    max_acceleration_m_s2: float = 0.5,
    max_jerk_m_s3: float = 5.0,
    joint_limits: JointLimits | None = None,
    max_angular_speed_rad_s: float = 0.5,
    max_angular_acceleration_rad_s2: float = 2.5,
    max_angular_jerk_rad_s3: float = 25.0,
) -> JointTrajectory:
    """Move the TCP along a straight line, rest to rest, from ``ik.forward(q_start)`` to a goal.

    Position moves linearly and rotation is interpolated on the geodesic (slerp), both with the
    same normalised parameter ``u`` in [0, 1]; the profile of ``u`` is jerk-limited so that
    neither the linear limits nor the angular ones are exceeded.

    Args:
        ik: Kinematics of the arm.
        q_start_rad: Start configuration of shape (7,) in [rad].
        T_base_tcp_goal: Goal TCP pose in the base frame, shape (4, 4), [m].
        dt_s: Sample spacing in [s].
        max_speed_m_s: TCP speed limit in [m/s].
        max_acceleration_m_s2: TCP acceleration limit in [m/s^2].
        max_jerk_m_s3: TCP jerk limit in [m/s^3].
        joint_limits: No joint may move faster than ``velocity`` between two samples (2 %
            slack); default :meth:`JointLimits.panda`.
        max_angular_speed_rad_s: TCP angular speed limit in [rad/s].
        max_angular_acceleration_rad_s2: TCP angular acceleration limit in [rad/s^2].
        max_angular_jerk_rad_s3: TCP angular jerk limit in [rad/s^3].

    Returns:
        The trajectory; first sample exactly ``q_start_rad``. Velocities and accelerations are
        central finite differences of the positions (zero at both ends).

    Raises:
        ValueError: Bad shapes, non-finite values or non-positive limits.
        CartesianPathError: ``q_start_rad`` lies within the IK margin of a joint limit, IK
            fails at a sample, or a joint step exceeds the velocity limit (singularity or IK
            branch switch).
    """
    q_start = validate_configuration(q_start_rad, "q_start_rad")
    T_goal = validate_transform(T_base_tcp_goal, "T_base_tcp_goal")
    dt_s = _check_dt(dt_s)
    cart_limits = {
        "max_speed_m_s": max_speed_m_s,
        "max_acceleration_m_s2": max_acceleration_m_s2,
        "max_jerk_m_s3": max_jerk_m_s3,
        "max_angular_speed_rad_s": max_angular_speed_rad_s,
        "max_angular_acceleration_rad_s2": max_angular_acceleration_rad_s2,
        "max_angular_jerk_rad_s3": max_angular_jerk_rad_s3,
    }
    for name, value in cart_limits.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be a finite number > 0, found {value}")
    joint_limits = JointLimits.panda() if joint_limits is None else joint_limits

    margin = ik.config.joint_limit_margin_rad
    near = np.flatnonzero(
        (q_start < ik.lower_limits_rad + margin) | (q_start > ik.upper_limits_rad - margin)
    )
    if near.size:
        raise CartesianPathError(
            f"q_start_rad is within the IK margin ({margin} rad) of a joint limit at joints "
            f"{(near + 1).tolist()} ({q_start[near].tolist()} rad); IK would move them at once"
        )
    T_start = ik.forward(q_start)
    p_start, R_start = T_start[:3, 3], T_start[:3, :3]
    dp = T_goal[:3, 3] - p_start
    length_m = float(np.linalg.norm(dp))
    omega = pin.log3(R_start.T @ T_goal[:3, :3])  # rotation vector in the start TCP frame
    angle_rad = float(np.linalg.norm(omega))
    if length_m < 1e-9 and angle_rad < 1e-9:
        zeros = np.zeros((1, _NUM_JOINTS))
        return JointTrajectory(np.zeros(1), q_start[None], zeros, zeros)

    # Limits on u: the tighter of the linear and angular ones (u = s / L = phi / angle).
    limits_u = [math.inf, math.inf, math.inf]
    for extent, lims in (
        (length_m, (max_speed_m_s, max_acceleration_m_s2, max_jerk_m_s3)),
        (angle_rad, (max_angular_speed_rad_s, max_angular_acceleration_rad_s2,
                     max_angular_jerk_rad_s3)),
    ):
        if extent >= 1e-9:
            limits_u = [min(cur, lim / extent) for cur, lim in zip(limits_u, lims)]
    times, u = _path_profile(tuple(limits_u), dt_s)

    max_step = joint_limits.velocity * dt_s * (1.0 + _STEP_MARGIN)
    q = np.empty((times.size, _NUM_JOINTS))
    q[0] = q_start
    # Sample positions and rotation vectors for all k at once (elementwise, the same products
    # and sums as one sample at a time).
    positions = p_start + u[:, None] * dp
    rotvecs = u[:, None] * omega
    exp3 = pin.exp3
    T_k = np.eye(4)
    for k in range(1, times.size):
        T_k[:3, 3] = positions[k]
        T_k[:3, :3] = R_start @ exp3(rotvecs[k])
        result = ik.solve_local(T_k, q[k - 1])
        if not result.success:
            raise CartesianPathError(
                f"IK failed at sample {k}/{times.size - 1} (u = {u[k]:.3f}, TCP at "
                f"{T_k[:3, 3].round(4).tolist()} m): position error "
                f"{result.position_error_m:.2e} m, rotation error "
                f"{result.rotation_error_rad:.2e} rad"
            )
        step = abs(result.q_rad - q[k - 1])
        if (step > max_step).any():
            j = int(np.flatnonzero(step > max_step)[0])
            raise CartesianPathError(
                f"joint {j + 1} would jump {step[j]:.4f} rad in one {dt_s} s step at sample "
                f"{k} (u = {u[k]:.3f}); at most {max_step[j]:.4f} rad at "
                f"{joint_limits.velocity[j]:.3f} rad/s. The line passes near a singularity or a "
                "joint limit: slow it down (max_speed_m_s) or choose another start configuration."
            )
        q[k] = result.q_rad

    assert times.size >= 2  # the profile has a positive duration
    vel = np.gradient(q, dt_s, axis=0)
    vel[0] = vel[-1] = 0.0
    acc = np.gradient(vel, dt_s, axis=0)
    acc[0] = acc[-1] = 0.0
    return JointTrajectory(times, q, vel, acc)
