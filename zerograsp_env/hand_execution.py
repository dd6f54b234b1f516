"""Execute one grasp with the free-floating Panda hand, following the clutter-removal protocol.

Protocol (VGN / GIGA, REFERENCE.md "Clutter-removal benchmark"), with the arm's fingers:

1. place the hand at the pre-grasp, ``pregrasp_distance_m`` (5 cm) back along the approach,
   fingers open to ``width + open_margin`` (one reset of the drive joints, as VGN does); any
   contact of the hand there is a ``collision`` failure;
2. move the TCP along the approach to the grasp in servo steps (the drive's servos track a
   straight line at ``approach_speed_m_s``); the first contact of the hand or fingers with
   anything stops the motion where it is (VGN's ``move_tcp_xyz(..., abort_on_contact=True)``).
   With ``allow_contact`` (default, as VGN's and GIGA's clutter-removal experiments call
   ``execute_grasp(grasp, allow_contact=True)``) the grasp goes on from there; without it
   (VGN's data generation) the attempt fails with ``collision``;
3. close at the arm's closing speed until a pad is blocked, then squeeze for the arm's
   squeeze time with the arm's 70 N force limit (:class:`~zerograsp_env.executor.ExecutionConfig`
   ``close_speed_m_s`` / ``squeeze_time_s``, the same finger actuator);
4. retreat ``retreat_distance_m`` (10 cm) back along the approach, or straight up when the
   approach is more than ``vertical_retreat_max_angle_deg`` (60 deg) from vertical, still
   squeezing;
5. optionally (``shake_angle_deg`` > 0, the labelling protocol of
   :mod:`policy.data.executed_labels`; off in the benchmark) shake: ``shake_swings`` swings of
   the hand about the gripper's z axis (normal to the fingers' plane) through the TCP, each
   ``0 -> +-shake_angle_deg -> 0`` in ``shake_time_s`` with a cosine profile, alternating sides;
6. success when a finger touches an object and the opening exceeds ``success_opening_fraction``
   (10 %) of the 0.08 m maximum; else ``slipped`` (something was held after closing) or
   ``empty_grasp``.

The hand is left where the attempt ended; :meth:`FloatingHandSimulation.park_hand` moves it out
of the way. Everything is deterministic (no random numbers; MuJoCo is deterministic).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from .errors import ZeroGraspError
from .executor import ExecutionConfig, close_fingers
from .grasp import Grasp
from .hand import MAX_OPENING_M
from .hand_robot import (
    DRIVE_EULER_SEQUENCE as _DRIVE_EULER,
    DRIVE_JOINT_NAMES,
    DRIVE_KP,
    DRIVE_KV,
    build_hand_scene_spec,
    drive_qpos_from_tcp_pose,
)
from .objects import ObjectAsset
from .scene import CellLayout
from .simulation import SimulationBase

__all__ = [
    "HAND_FAILURE_REASONS",
    "FloatingHandConfig",
    "FloatingHandExecutor",
    "FloatingHandResult",
    "FloatingHandSimulation",
]

#: Failure reasons of the floating hand.
HAND_FAILURE_REASONS = ("collision", "empty_grasp", "slipped")
_FINGER_BODIES = ("panda_leftfinger", "panda_rightfinger")
_PARK_TCP_M = np.array([0.0, 0.0, 2.0])


class FloatingHandSimulation(SimulationBase):
    """The cell around the floating hand (:func:`~zerograsp_env.hand_robot.build_hand_scene_spec`),
    compiled, + state. Objects, pads, stepping and snapshots are the arm cell's
    (:class:`~zerograsp_env.simulation.SimulationBase`).

    Args:
        objects: Assets (index i -> body ``object_i``).
        layout: Cell geometry and camera.
    """

    def __init__(self, objects: list[ObjectAsset], layout: CellLayout = CellLayout()):
        super().__init__(layout, objects, build_hand_scene_spec(list(objects), layout))
        m = self.model
        self.drive_qpos_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in DRIVE_JOINT_NAMES])
        self.drive_dof_adr = np.array([m.jnt_dofadr[m.joint(n).id] for n in DRIVE_JOINT_NAMES])
        self.drive_actuators = np.array([m.actuator(n).id for n in DRIVE_JOINT_NAMES])
        finger_bodies = {m.body(n).id for n in _FINGER_BODIES}
        self.hand_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] in self.robot_body_ids}
        self.finger_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] in finger_bodies}
        self._is_hand_geom = np.zeros(m.ngeom, dtype=bool)
        self._is_hand_geom[list(self.hand_geoms)] = True
        mujoco.mj_resetDataKeyframe(m, self.data, m.key("open").id)
        self.park_hand()

    # ------------------------------------------------------------------ hand
    def place_hand(self, T_world_tcp: np.ndarray, opening_m: float) -> None:
        """Reset the drive joints (at rest, servos on target) and the fingers; runs mj_forward."""
        q = drive_qpos_from_tcp_pose(T_world_tcp)
        d = self.data
        d.qpos[self.drive_qpos_adr] = q
        d.qvel[self.drive_dof_adr] = 0.0
        d.ctrl[self.drive_actuators] = q
        half = float(np.clip(opening_m, 0.0, MAX_OPENING_M)) / 2.0
        d.qpos[self.finger_qpos_adr] = half
        d.qvel[self.finger_dof_adr] = 0.0
        d.ctrl[self.finger_actuator] = half
        mujoco.mj_forward(self.model, d)

    def park_hand(self) -> None:
        """Put the hand 2 m above the table, pointing down, fingers open."""
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # TCP z (approach) down
        T[:3, 3] = _PARK_TCP_M
        self.place_hand(T, MAX_OPENING_M)

    def set_hand_target(self, q_drive: np.ndarray, qd_drive: np.ndarray | None = None) -> None:
        """Drive servo targets (6,) with optional velocity feed-forward (as the arm's servos)."""
        ctrl = np.asarray(q_drive, dtype=float)
        if qd_drive is not None:
            ctrl = ctrl + (DRIVE_KV / DRIVE_KP) * np.asarray(qd_drive, dtype=float)
        self.data.ctrl[self.drive_actuators] = ctrl

    @property
    def drive_qpos(self) -> np.ndarray:
        """(6,) current drive joints: TCP position [m] and ZXY Euler angles [rad]."""
        return self.data.qpos[self.drive_qpos_adr].copy()

    # --------------------------------------------------------------- contacts
    def hand_contacts(self) -> list[tuple[int, int]]:
        """(hand geom, other geom) of every current contact of the hand or fingers."""
        n = self.data.ncon
        if n == 0:
            return []
        geoms = self.data.contact.geom[:n]
        own = self._is_hand_geom[geoms]  # (n, 2)
        first, second = own[:, 0] & ~own[:, 1], own[:, 1] & ~own[:, 0]
        pairs = np.where(first[:, None], geoms, geoms[:, ::-1])[first | second]
        return [(int(a), int(b)) for a, b in pairs]

    def finger_object_contacts(self) -> dict[int, set[int]]:
        """Object index -> the finger geoms touching it."""
        touched: dict[int, set[int]] = {}
        for own, other in self.hand_contacts():
            obj = int(self.geom_to_object[other])
            if own in self.finger_geoms and obj >= 0:
                touched.setdefault(obj, set()).add(own)
        return touched

    def set_object_pose(self, index: int, position_m: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Teleport object ``index`` (free joint), zero its velocity; runs mj_forward."""
        super().set_object_pose(index, position_m, quat_wxyz)
        mujoco.mj_forward(self.model, self.data)


@dataclass(frozen=True)
class FloatingHandConfig:
    """Protocol and motion parameters (metres, seconds, degrees).

    The closing speed, squeeze time, finger margin and blocked-finger detection are the arm's
    (:class:`~zerograsp_env.executor.ExecutionConfig` defaults), the squeeze force is the
    arm's finger actuator limit.

    Attributes:
        pregrasp_distance_m: Pre-grasp offset back along the approach (protocol: 5 cm).
        retreat_distance_m: Retreat length (protocol: 10 cm).
        vertical_retreat_max_angle_deg: Approaches further than this from vertical (pointing
            down) retreat straight up instead of back along the approach (protocol: 60 deg).
        success_opening_fraction: Success needs an opening above this fraction of 0.08 m.
        approach_speed_m_s: TCP speed of the approach and the retreat.
        settle_time_s: Pause at the grasp pose before closing (still monitored for contacts)
            and after the retreat before the success check.
        open_margin_m: Fingers open this much wider than the grasp width (total), at most
            0.08 m.
        close_speed_m_s: Speed at which the opening shrinks until a pad is blocked.
        squeeze_time_s: Time the full grip force builds up once a pad is blocked.
        stop_time_s: After an aborted approach: time the hand is held where it stopped.
        allow_contact: A contact during the approach only stops the hand, which then closes
            where it stopped (the benchmark's rule); False: it is a ``collision`` failure
            (the rule of VGN's grasp labelling). A contact at the pre-grasp always fails.
        shake_angle_deg: Amplitude of the shake after the retreat [deg]; 0 = no shake (the
            benchmark's protocol).
        shake_swings: Swings of the shake (each out and back, alternating sides).
        shake_time_s: Duration of one swing [s].
        record_every_s: Interval of the recorded states (:attr:`FloatingHandResult.qpos`) [s].
    """

    pregrasp_distance_m: float = 0.05
    retreat_distance_m: float = 0.10
    vertical_retreat_max_angle_deg: float = 60.0
    success_opening_fraction: float = 0.1
    approach_speed_m_s: float = 0.1
    settle_time_s: float = 0.05
    open_margin_m: float = ExecutionConfig.open_margin_m
    close_speed_m_s: float = ExecutionConfig.close_speed_m_s
    squeeze_time_s: float = ExecutionConfig.squeeze_time_s
    stop_time_s: float = 0.05
    allow_contact: bool = True
    shake_angle_deg: float = 0.0
    shake_swings: int = 2
    shake_time_s: float = 0.25
    record_every_s: float = ExecutionConfig.record_every_s

    @property
    def success_opening_m(self) -> float:
        """The opening [m] the fingers must stay above for a success (8 mm by default)."""
        return self.success_opening_fraction * MAX_OPENING_M

    def __post_init__(self) -> None:
        if self.shake_angle_deg < 0.0 or self.shake_swings < 0 or not self.shake_time_s > 0.0:
            raise ZeroGraspError(
                f"shake_angle_deg and shake_swings must be >= 0 and shake_time_s > 0, got "
                f"{self.shake_angle_deg}, {self.shake_swings}, {self.shake_time_s}"
            )


@dataclass
class FloatingHandResult:
    """Outcome of one floating-hand grasp.

    Attributes:
        success: The protocol's success (fingers touch an object, opening > 10 % of 0.08 m).
        failure_reason: None on success, else one of :data:`HAND_FAILURE_REASONS`.
        grasped_object: Index of the object in the hand on success (the one both pads touch,
            else one a finger touches; lowest index first), else None.
        reached_grasp: Whether the TCP reached the grasp pose (False after a contact stopped it).
        collision_geoms: (hand geom name, other geom name) of the contact that stopped the hand
            (at the pre-grasp or on the approach), if any.
        held_after_close: Objects touched by a finger after closing (opening above the
            threshold).
        opening_m: Finger opening at the success check (or at the abort) [m].
        retreat_direction: (3,) unit world direction of the retreat (None when not reached).
        sim_steps: Physics steps taken.
        times_s: (T,) simulation times of the recorded states [s] (every
            ``FloatingHandConfig.record_every_s``), for replay in recordings.
        qpos: (T, nq) recorded full ``qpos`` (hand and objects).
    """

    success: bool = False
    failure_reason: str | None = None
    grasped_object: int | None = None
    reached_grasp: bool = False
    collision_geoms: tuple[str, str] | None = None
    held_after_close: list[int] = field(default_factory=list)
    opening_m: float = 0.0
    retreat_direction: np.ndarray | None = None
    sim_steps: int = 0
    times_s: list[float] = field(default_factory=list)
    qpos: list[np.ndarray] = field(default_factory=list)


class FloatingHandExecutor:
    """Runs the clutter-removal grasp protocol with the floating hand of a simulation."""

    def __init__(self, config: FloatingHandConfig = FloatingHandConfig()):
        self.config = config

    def retreat_direction(self, grasp: Grasp) -> np.ndarray:
        """(3,) unit retreat direction: back along the approach, or up if it is too tilted."""
        approach = grasp.approach_world / np.linalg.norm(grasp.approach_world)
        angle = np.degrees(np.arccos(np.clip(-approach[2], -1.0, 1.0)))  # from pointing down
        if angle > self.config.vertical_retreat_max_angle_deg:
            return np.array([0.0, 0.0, 1.0])
        return -approach

    def execute(self, sim: FloatingHandSimulation, grasp: Grasp) -> FloatingHandResult:
        """Attempt ``grasp``; raises PhysicsError if physics diverges."""
        try:
            return self._execute(sim, grasp)
        finally:  # keep no reference to the simulation: an env frees it (and trims the heap) at reset
            self._sim = self._res = None

    def _execute(self, sim: FloatingHandSimulation, grasp: Grasp) -> FloatingHandResult:
        cfg = self.config
        res = FloatingHandResult()
        self._sim, self._res = sim, res
        T_grasp = grasp.tcp_pose_matrix()
        q_grasp = drive_qpos_from_tcp_pose(T_grasp)
        approach = grasp.approach_world / np.linalg.norm(grasp.approach_world)
        q_pre = q_grasp.copy()
        q_pre[:3] -= cfg.pregrasp_distance_m * approach

        # ---- 1. pre-grasp (one reset of the drive), checked for contact
        T_pre = T_grasp.copy()
        T_pre[:3, 3] = q_pre[:3]
        sim.place_hand(T_pre, min(MAX_OPENING_M, grasp.width_m + cfg.open_margin_m))
        if self._check_collision():
            res.failure_reason = "collision"
            return res

        # ---- 2. approach in servo steps, stopping at the first contact
        dt = sim.model.opt.timestep
        stopped = self._move_line(q_pre, q_grasp, abort_on_contact=True)
        if not stopped:
            for _ in range(int(round(cfg.settle_time_s / dt))):
                self._step()
                if self._check_collision():
                    stopped = True
                    break
        if stopped and not cfg.allow_contact:
            res.failure_reason = "collision"
            return res
        res.reached_grasp = not stopped

        # ---- 3. close, squeeze
        self._close()
        threshold = cfg.success_opening_m
        if sim.finger_opening_m > threshold:
            res.held_after_close = sorted(sim.finger_object_contacts())

        # ---- 4. retreat (still squeezing)
        direction = self.retreat_direction(grasp)
        res.retreat_direction = direction
        q_from = sim.drive_qpos
        q_from[3:] = q_grasp[3:]  # where the hand is (stopped early or not), the grasp's orientation
        q_to = q_from.copy()
        q_to[:3] += cfg.retreat_distance_m * direction
        self._move_line(q_from, q_to, abort_on_contact=False)
        if cfg.shake_angle_deg > 0.0 and cfg.shake_swings > 0:
            self._shake(q_to, grasp.rotation_world[:, 2])
        self._hold(cfg.settle_time_s)

        # ---- 6. success check
        res.opening_m = sim.finger_opening_m
        touched = sim.finger_object_contacts()
        if touched and res.opening_m > threshold:
            both = sorted(i for i, g in touched.items() if sim.pad_geoms <= g)
            res.success = True
            res.grasped_object = both[0] if both else min(touched)
        else:
            res.failure_reason = "slipped" if res.held_after_close else "empty_grasp"
        return res

    # ---------------------------------------------------------------- helpers
    def _step(self) -> None:
        sim, res = self._sim, self._res
        sim.step()
        res.sim_steps += 1
        t = float(sim.data.time)
        if not res.times_s or t - res.times_s[-1] >= self.config.record_every_s - 1e-9:
            res.times_s.append(t)
            res.qpos.append(sim.data.qpos.copy())

    def _hold(self, duration_s: float) -> None:
        for _ in range(int(round(duration_s / self._sim.model.opt.timestep))):
            self._step()

    def _check_collision(self) -> bool:
        """On any hand contact: record it, stop the hand where it is, return True."""
        sim, res = self._sim, self._res
        pairs = sim.hand_contacts()
        if not pairs:
            return False
        own, other = pairs[0]
        res.collision_geoms = (_geom_label(sim.model, own), _geom_label(sim.model, other))
        res.opening_m = sim.finger_opening_m
        sim.set_hand_target(sim.drive_qpos)
        self._hold(self.config.stop_time_s)
        return True

    def _move_line(self, q_from: np.ndarray, q_to: np.ndarray, abort_on_contact: bool) -> bool:
        """Servo the TCP along the straight line q_from -> q_to (fixed orientation) at the
        approach speed; True if aborted by a contact."""
        sim, cfg = self._sim, self.config
        dt = sim.model.opt.timestep
        delta = q_to - q_from
        n = max(1, int(np.ceil(np.linalg.norm(delta[:3]) / (cfg.approach_speed_m_s * dt))))
        qd = delta / (n * dt)
        for k in range(1, n + 1):
            sim.set_hand_target(q_from + delta * (k / n), qd if k < n else None)
            self._step()
            if abort_on_contact and self._check_collision():
                return True
        return False

    def _shake(self, q_drive: np.ndarray, axis_world: np.ndarray) -> None:
        """Swing the hand about ``axis_world`` through the TCP (see the module docstring, 5)."""
        cfg, sim = self.config, self._sim
        R0 = Rotation.from_euler(_DRIVE_EULER, q_drive[3:]).as_matrix()
        n = max(1, int(round(cfg.shake_time_s / sim.model.opt.timestep)))
        amplitude = np.radians(cfg.shake_angle_deg)
        unit = np.asarray(axis_world, dtype=float) / np.linalg.norm(axis_world)
        swing = amplitude * 0.5 * (1.0 - np.cos(2.0 * np.pi * np.arange(1, n + 1) / n))
        angles = np.concatenate([swing if s % 2 == 0 else -swing for s in range(cfg.shake_swings)])
        # every step's target in one conversion (per-step scipy calls cost more than the physics)
        T = np.tile(np.eye(4), (len(angles), 1, 1))
        T[:, :3, :3] = Rotation.from_rotvec(angles[:, None] * unit).as_matrix() @ R0
        T[:, :3, 3] = q_drive[:3]
        for target in drive_qpos_from_tcp_pose(T):
            sim.set_hand_target(target)
            self._step()

    def _close(self) -> None:
        """The arm's closing and squeeze (:func:`zerograsp_env.executor.close_fingers`)."""
        close_fingers(self._sim, self._step, self.config.close_speed_m_s, self.config.squeeze_time_s)


def _geom_label(model: mujoco.MjModel, geom: int) -> str:
    name = model.geom(geom).name
    return name or f"{model.body(model.geom_bodyid[geom]).name}/geom{geom}"
