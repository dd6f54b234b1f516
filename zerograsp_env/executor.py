"""Execute one grasp on the simulated Panda: plan with Pinocchio IK + ruckig, then track it.

Sequence: pre-grasp pose ``pregrasp_distance_m`` back along the approach (IK with several
seeds), reached through a hover pose above it at ``hover_height_m`` (jerk-limited joint motions,
so the hand does not sweep through the objects at pre-grasp height) while the fingers open to
``width + open_margin``, straight-line approach to the grasp, close at the hand's speed and
squeeze with the bounded grip force, straight-line lift of
``lift_height_m``, joint motion above the drop bin, release, return home.

Everything is planned before the arm moves: an unreachable pre-grasp or approach line gives
``ik_unreachable`` with the robot untouched.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .grasp import Grasp, R_GRIPPER_TCP
from .ik import PandaIK
from .hand import MAX_OPENING_M
from .robot_description import HOME_QPOS_RAD
from .simulation import CellSimulation
from .trajectory import CartesianPathError, JointLimits, JointTrajectory, plan_cartesian_line, plan_joint_motion

__all__ = ["FAILURE_REASONS", "ExecutionConfig", "ExecutionResult", "GraspExecutor", "close_fingers"]

#: Every failure reason an attempt can report.
FAILURE_REASONS = (
    "invalid_action",  # NaN, non-unit quaternion or width outside [0, 0.08] m
    "ik_unreachable",  # no IK solution for the pre-grasp, the approach line or the lift
    "collision",  # the hand or arm was blocked (tracking error) or pressed on the table/bin
    "empty_grasp",  # the fingers closed on nothing
    "slipped",  # an object was held after closing but not delivered to the bin
    "missed_target",  # something was delivered, but not the object the grasp was attributed to
    "physics_error",  # the simulation diverged; the state before the attempt is restored
)


#: A finger this far behind its closing target [m] is blocked by an object (the servo's own
#: tracking lag at the closing speed is about 0.05 mm).
_BLOCKED_LAG_M = 0.001


@dataclass(frozen=True)
class ExecutionConfig:
    """Motion and monitoring parameters (metres, seconds, newtons).

    Attributes:
        pregrasp_distance_m: Pre-grasp offset back along the approach.
        hover_height_m: The arm reaches a pre-grasp lower than this from directly above it, at
            this TCP height above the table (objects stand up to about 0.2 m tall).
        lift_height_m: Vertical lift after closing.
        approach_speed_m_s: Cartesian speed of the approach and retreat lines.
        lift_speed_m_s: Cartesian speed of the lift.
        open_margin_m: Fingers open this much wider than the grasp width (total).
        close_speed_m_s: Speed at which the opening shrinks until the pads meet resistance
            (the Franka Hand moves at up to 0.1 m/s of opening; MuJoCo's force-limited finger
            servo alone slams the fingers shut at about 6 m/s, which throws light objects).
        squeeze_time_s: Time for the grip force to build up once the pads meet resistance.
        release_time_s: Time given to the fingers to open over the bin.
        settle_time_s: Time for a released object to come to rest.
        bin_drop_height_m: TCP height above the bin rim when releasing.
        max_tracking_error_m: TCP deviation from the planned approach that counts as collision.
        max_table_force_n: Robot-table (or bin) contact force that counts as collision.
        empty_opening_m: Finger opening below which the gripper is considered empty.
        record_every_s: Period of the recorded robot/object states (for rerun).
        joint_limits: Limits for the joint motions (a fraction of the datasheet's).
        approach_plan_tries: Pre-grasp IK solutions tried for a feasible approach line.
    """

    pregrasp_distance_m: float = 0.10
    hover_height_m: float = 0.25
    lift_height_m: float = 0.20
    approach_speed_m_s: float = 0.15
    lift_speed_m_s: float = 0.2
    open_margin_m: float = 0.01
    close_speed_m_s: float = 0.05
    squeeze_time_s: float = 0.4
    release_time_s: float = 0.5
    settle_time_s: float = 0.5
    bin_drop_height_m: float = 0.12
    max_tracking_error_m: float = 0.02
    max_table_force_n: float = 40.0
    empty_opening_m: float = 0.002
    record_every_s: float = 0.04
    joint_limits: JointLimits = field(default_factory=JointLimits.panda)
    approach_plan_tries: int = 3

    def pregrasp_pose(self, grasp: Grasp) -> np.ndarray:
        """(4, 4) TCP pose ``pregrasp_distance_m`` back along the grasp's approach (world)."""
        T = grasp.tcp_pose_matrix()
        T[:3, 3] -= self.pregrasp_distance_m * grasp.approach_world
        return T

    def hover_pose(self, T_pregrasp: np.ndarray) -> np.ndarray | None:
        """(4, 4) pose directly above a pre-grasp lower than ``hover_height_m``, at that height
        and with its orientation; None when the pre-grasp is at or above it."""
        if T_pregrasp[2, 3] >= self.hover_height_m:
            return None
        T = np.array(T_pregrasp, dtype=float)
        T[2, 3] = self.hover_height_m
        return T


@dataclass
class ExecutionResult:
    """What happened during one execution.

    Attributes:
        reason: None if the motion ran to the end with an object in the hand after the lift,
            else one of :data:`FAILURE_REASONS` (the env decides success from the bin).
        held_after_lift: Object indices held by both pads after the lift.
        held_after_close: Object indices held by both pads right after closing.
        times_s: (T,) simulation times of the recorded states [s].
        qpos: (T, nq) recorded full ``qpos`` (robot and objects) for replay.
        planning_time_s: Wall time of trajectory planning, IK included [s].
        sim_steps: Physics steps taken.
        wall_time_s: Wall time of the whole attempt, set by the env [s].
    """

    reason: str | None = None
    held_after_lift: list[int] = field(default_factory=list)
    held_after_close: list[int] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)
    qpos: list[np.ndarray] = field(default_factory=list)
    planning_time_s: float = 0.0
    sim_steps: int = 0
    wall_time_s: float = 0.0



def close_fingers(sim, step: Callable[[], None], close_speed_m_s: float, squeeze_time_s: float) -> None:
    """The Franka Hand's closing, for every robot that carries it (arm or free-floating hand).

    Shrinks the opening at ``close_speed_m_s`` until a finger lags its target by more than
    1 mm (a pad is blocked by an object) or the target reaches 0, then squeezes with the force
    limit for ``squeeze_time_s``.

    Args:
        sim: Has ``finger_opening_m`` [m], ``set_finger_target(half_opening_m)`` and ``model``.
        step: Advances the simulation by one physics step (and records, if the caller does).
        close_speed_m_s: Closing speed of the opening [m/s].
        squeeze_time_s: Squeeze duration [s].
    """
    target = sim.finger_opening_m / 2.0
    per_step = 0.5 * close_speed_m_s * sim.model.opt.timestep  # per finger
    while target > 0.0:
        target -= per_step
        sim.set_finger_target(target)
        step()
        if sim.finger_opening_m / 2.0 - target > _BLOCKED_LAG_M:
            break
    sim.set_finger_target(-0.01)
    for _ in range(int(round(squeeze_time_s / sim.model.opt.timestep))):
        step()

class GraspExecutor:
    """Turns a :class:`Grasp` into robot motion in a :class:`CellSimulation`.

    Args:
        ik: Shared Pinocchio kinematics (its base frame is the world frame of the cell).
        config: Motion parameters.
    """

    def __init__(self, ik: PandaIK, config: ExecutionConfig = ExecutionConfig()):
        self.ik = ik
        self.config = config
        self._q_bin: dict[tuple, np.ndarray] = {}

    # ----------------------------------------------------------------- public
    def execute(self, sim: CellSimulation, grasp: Grasp) -> ExecutionResult:
        """Run the full pick sequence for ``grasp``; raises PhysicsError if physics diverges.

        Deterministic: IK restarts draw from a fixed stream, so the same state and grasp give
        the same motion.
        """
        try:
            return self._execute(sim, grasp)
        finally:  # keep no reference to the simulation: an env frees it (and trims the heap) at reset
            self._sim = self._res = None

    def _execute(self, sim: CellSimulation, grasp: Grasp) -> ExecutionResult:
        cfg = self.config
        res = ExecutionResult()
        self._sim, self._res = sim, res
        dt = sim.model.opt.timestep
        q_now = sim.arm_qpos_rad

        # ---- plan everything up to the grasp before moving
        t0 = time.perf_counter()
        plan = self.plan_approach(q_now, grasp, dt_s=dt)
        res.planning_time_s += time.perf_counter() - t0
        if plan is None:
            res.reason = "ik_unreachable"
            return res
        *transit, approach = plan

        # ---- move: hover and pre-grasp with fingers opening, then the straight approach
        self._record(force=True)
        sim.set_finger_target(min(MAX_OPENING_M, grasp.width_m + cfg.open_margin_m) / 2.0)
        if any(self._track(t, monitor_table=True) for t in transit) or self._track(
            approach, monitor_table=True, planned_tcp=self._line_positions(approach)
        ):
            res.reason = "collision"
            self._retreat_and_home()
            return res

        # ---- close
        self._close()
        res.held_after_close = sim.held_objects()
        if sim.finger_opening_m < cfg.empty_opening_m:
            res.reason = "empty_grasp"
            self._open_and_home()
            return res

        # ---- lift
        T_lift = sim.tcp_pose()
        T_lift[2, 3] += cfg.lift_height_m
        try:
            lift = self._plan_line(sim.arm_qpos_rad, T_lift, cfg.lift_speed_m_s)
        except CartesianPathError:
            # Not straight from this configuration: lift in joint space instead.
            sol = self.ik.solve(T_lift, q_seed_rad=sim.arm_qpos_rad, rng=np.random.default_rng(0))
            if not sol.success:
                res.reason = "ik_unreachable"
                self._open_and_home()
                return res
            lift = self._plan_joint(sim.arm_qpos_rad, sol.q_rad)
        self._track(lift)
        self._hold(0.2)
        res.held_after_lift = sim.held_objects()
        if not res.held_after_lift:
            res.reason = "slipped" if res.held_after_close else "empty_grasp"
            self._open_and_home()
            return res

        # ---- carry to the bin, release, home
        q_bin = self._bin_configuration(sim)
        if q_bin is None:
            res.reason = "ik_unreachable"
            self._open_and_home()
            return res
        self._track(self._plan_joint(sim.arm_qpos_rad, q_bin))
        self._hold(0.1)
        self._open_and_home()
        return res

    def plan_approach(
        self, q_start_rad: np.ndarray, grasp: Grasp, dt_s: float = 0.002
    ) -> tuple[JointTrajectory, ...] | None:
        """Plan the motion to the pre-grasp and the straight approach, or None if unreachable.

        Policies may call this to test reachability exactly as the executor will (a real robot
        knows its own kinematics).

        Args:
            q_start_rad: (7,) current arm configuration [rad].
            grasp: The grasp (world = robot base frame).
            dt_s: Sample period of the trajectories [s].

        Returns:
            ``(to_hover, to_pregrasp, approach)`` joint trajectories (``(to_pregrasp,
            approach)`` when the pre-grasp is at or above ``hover_height_m``), or None.
        """
        cfg = self.config
        T_grasp = grasp.tcp_pose_matrix()
        T_pre = cfg.pregrasp_pose(grasp)
        T_hover = cfg.hover_pose(T_pre)
        # IK restarts from a fixed stream: the same grasp gets the same plan whoever asks.
        ik_rng = np.random.default_rng(0)
        seed = q_start_rad
        for _ in range(cfg.approach_plan_tries):
            pre = self.ik.solve(T_pre, q_seed_rad=seed, rng=ik_rng)
            seed = ik_rng.uniform(self.ik.lower_limits_rad, self.ik.upper_limits_rad)
            if not pre.success:
                continue
            try:
                approach = plan_cartesian_line(
                    self.ik, pre.q_rad, T_grasp, dt_s=dt_s, max_speed_m_s=cfg.approach_speed_m_s,
                    joint_limits=cfg.joint_limits,
                )
            except CartesianPathError:
                continue  # e.g. the line crosses a singularity from this IK branch: try another
            if T_hover is None:
                return plan_joint_motion(q_start_rad, pre.q_rad, cfg.joint_limits, dt_s=dt_s), approach
            hover = self.ik.solve_local(T_hover, pre.q_rad)  # on the pre-grasp's IK branch
            if not hover.success:
                continue
            return (
                plan_joint_motion(q_start_rad, hover.q_rad, cfg.joint_limits, dt_s=dt_s),
                plan_joint_motion(hover.q_rad, pre.q_rad, cfg.joint_limits, dt_s=dt_s),
                approach,
            )
        return None

    # ---------------------------------------------------------------- helpers
    def _plan_joint(self, q_from: np.ndarray, q_to: np.ndarray) -> JointTrajectory:
        t0 = time.perf_counter()
        traj = plan_joint_motion(q_from, q_to, self.config.joint_limits, dt_s=self._sim.model.opt.timestep)
        self._res.planning_time_s += time.perf_counter() - t0
        return traj

    def _plan_line(self, q_from: np.ndarray, T_goal: np.ndarray, speed: float) -> JointTrajectory:
        t0 = time.perf_counter()
        try:
            return plan_cartesian_line(
                self.ik, q_from, T_goal, dt_s=self._sim.model.opt.timestep, max_speed_m_s=speed,
                joint_limits=self.config.joint_limits,
            )
        finally:
            self._res.planning_time_s += time.perf_counter() - t0

    def _line_positions(self, traj: JointTrajectory) -> np.ndarray:
        return np.array([self.ik.forward(q)[:3, 3] for q in traj.positions_rad])

    def _record(self, force: bool = False) -> None:
        sim, res = self._sim, self._res
        t = float(sim.data.time)
        if force or not res.times_s or t - res.times_s[-1] >= self.config.record_every_s - 1e-9:
            res.times_s.append(t)
            res.qpos.append(sim.data.qpos.copy())

    def _step(self) -> None:
        self._sim.step()
        self._res.sim_steps += 1
        self._record()

    def _track(
        self,
        traj: JointTrajectory,
        monitor_table: bool = False,
        planned_tcp: np.ndarray | None = None,
    ) -> bool:
        """Follow ``traj`` step by step; True if it was aborted by a collision."""
        cfg, sim = self.config, self._sim
        for k, (q, qd) in enumerate(zip(traj.positions_rad, traj.velocities_rad_s)):
            sim.set_arm_target(q, qd)
            self._step()
            if monitor_table and k % 5 == 0:
                if sim.robot_table_contact_force() > cfg.max_table_force_n:
                    return True
                if planned_tcp is not None:
                    err = np.linalg.norm(sim.tcp_pose()[:3, 3] - planned_tcp[k])
                    if err > cfg.max_tracking_error_m:
                        return True
        return False

    def _close(self) -> None:
        close_fingers(self._sim, self._step, self.config.close_speed_m_s, self.config.squeeze_time_s)

    def _hold(self, duration_s: float) -> None:
        for _ in range(int(round(duration_s / self._sim.model.opt.timestep))):
            self._step()

    def _go_home(self) -> None:
        self._track(self._plan_joint(self._sim.arm_qpos_rad, HOME_QPOS_RAD))
        self._hold(self.config.settle_time_s)

    def _open_and_home(self) -> None:
        cfg, sim = self.config, self._sim
        sim.set_finger_target(MAX_OPENING_M / 2.0)
        self._hold(cfg.release_time_s)
        T_up = sim.tcp_pose()
        T_up[2, 3] = max(T_up[2, 3], 0.0) + 0.08
        try:
            self._track(self._plan_line(sim.arm_qpos_rad, T_up, cfg.lift_speed_m_s))
        except CartesianPathError:
            pass
        self._go_home()

    def _retreat_and_home(self) -> None:
        """After a collision: stop where the arm is, open, move 8 cm up, go home."""
        sim = self._sim
        sim.set_arm_target(sim.arm_qpos_rad)
        self._open_and_home()

    def _bin_configuration(self, sim: CellSimulation) -> np.ndarray | None:
        """Arm configuration with the TCP above the bin centre, pointing down."""
        layout = sim.layout
        key = (layout.bin_center_m, layout.bin_wall_height_m)
        if key not in self._q_bin:
            T = np.eye(4)
            # gripper: approach -z (down), closing along world y
            R_world_gripper = np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]])
            T[:3, :3] = R_world_gripper @ R_GRIPPER_TCP
            T[:3, 3] = [*layout.bin_center_m, layout.bin_wall_height_m + self.config.bin_drop_height_m]
            sol = self.ik.solve(T, q_seed_rad=HOME_QPOS_RAD, rng=np.random.default_rng(0))
            self._q_bin[key] = sol.q_rad if sol.success else None
        return self._q_bin[key]
