"""A compiled cell with its state: stepping, blow-up detection, object poses, removal, snapshots."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .errors import PhysicsError
from .objects import ObjectAsset
from .robot import ARM_KP, ARM_KV, FINGER_ACTUATOR
from .robot_description import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from .scene import TABLE_GEOM, CellLayout, build_cell_spec, object_body_name

__all__ = ["CellSimulation", "PARK_POSITION_M", "SimulationBase"]

#: Where removed objects are parked, far from the cell (x offset by the object index).
PARK_POSITION_M = np.array([20.0, 0.0, 5.0])


@dataclass
class _ObjectHandles:
    body_id: int
    qpos_adr: int
    qvel_adr: int
    geom_ids: np.ndarray  # collision geoms
    visual_geom_id: int


class SimulationBase:
    """A compiled cell model with its state; what every robot's simulation shares.

    Holds the objects (index i -> body ``object_i``), the finger pads, the table and the
    ``tcp`` site of the Panda hand, whether on the arm (:class:`CellSimulation`) or free
    floating (:class:`zerograsp_env.hand_execution.FloatingHandSimulation`).

    Args:
        layout: Cell geometry.
        objects: Assets of the objects in this scene.
        spec: The uncompiled cell (:func:`zerograsp_env.scene.build_cell_spec`).
    """

    def __init__(self, layout: CellLayout, objects: list[ObjectAsset], spec: mujoco.MjSpec):
        self.layout = layout
        self.objects = list(objects)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.finger_qpos_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in FINGER_JOINT_NAMES])
        self.finger_dof_adr = np.array([m.jnt_dofadr[m.joint(n).id] for n in FINGER_JOINT_NAMES])
        self.finger_actuator = m.actuator(FINGER_ACTUATOR).id
        self.table_geom = m.geom(TABLE_GEOM).id
        self.pad_geoms = {m.geom("panda_leftfinger_pad").id, m.geom("panda_rightfinger_pad").id}
        self.robot_body_ids = {
            b for b in range(m.nbody) if m.body(b).name.startswith("panda_")
        }
        self._objects: list[_ObjectHandles] = []
        #: Indices of objects taken out of the cell with :meth:`remove_object`.
        self.removed: set[int] = set()
        for i in range(len(self.objects)):
            body = m.body(object_body_name(i))
            jnt = m.joint(f"{object_body_name(i)}_joint").id
            geoms = np.array(
                [g for g in range(m.ngeom) if m.geom_bodyid[g] == body.id and m.geom_contype[g] != 0]
            )
            self._objects.append(
                _ObjectHandles(
                    body.id,
                    int(m.jnt_qposadr[jnt]),
                    int(m.jnt_dofadr[jnt]),
                    geoms,
                    m.geom(f"{object_body_name(i)}_visual").id,
                )
            )
        # geom id -> object index (or -1), for segmentation and contacts; last entry = background.
        self.geom_to_object = np.full(m.ngeom + 1, -1, dtype=np.int32)
        for i, h in enumerate(self._objects):
            self.geom_to_object[h.geom_ids] = i
            self.geom_to_object[h.visual_geom_id] = i

    @property
    def finger_opening_m(self) -> float:
        """Current distance between the finger pads [m]."""
        return float(np.sum(self.data.qpos[self.finger_qpos_adr]))

    def set_finger_target(self, half_opening_m: float) -> None:
        """Set the finger servo target: half the pad distance [m]; negative squeezes at full force."""
        self.data.ctrl[self.finger_actuator] = half_opening_m

    def tcp_pose(self) -> np.ndarray:
        """(4, 4) current ``T_world_tcp``."""
        site = self.data.site("tcp")
        T = np.eye(4)
        T[:3, :3] = site.xmat.reshape(3, 3)
        T[:3, 3] = site.xpos
        return T

    # ---------------------------------------------------------------- objects
    @property
    def num_objects(self) -> int:
        return len(self._objects)

    def object_pose(self, index: int) -> np.ndarray:
        """(4, 4) ``T_world_object`` of object ``index`` (origin at its centre of mass)."""
        body = self._objects[index].body_id
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[body]
        return T

    def object_position(self, index: int) -> np.ndarray:
        """(3,) world position of the centre of mass of object ``index`` [m]."""
        return self.data.xpos[self._objects[index].body_id].copy()

    def set_object_pose(self, index: int, position_m: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Teleport object ``index`` (free joint) and zero its velocity."""
        h = self._objects[index]
        self.data.qpos[h.qpos_adr : h.qpos_adr + 3] = position_m
        self.data.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = quat_wxyz
        self.data.qvel[h.qvel_adr : h.qvel_adr + 6] = 0.0

    def object_speed(self, index: int) -> tuple[float, float]:
        """(linear [m/s], angular [rad/s]) speed of object ``index``."""
        h = self._objects[index]
        v = self.data.qvel[h.qvel_adr : h.qvel_adr + 6]
        return float(np.linalg.norm(v[:3])), float(np.linalg.norm(v[3:]))

    def remove_object(self, index: int) -> None:
        """Take object ``index`` out of the cell: parked far away, no contacts, no gravity."""
        h = self._objects[index]
        self.removed.add(index)
        self.model.geom_contype[h.geom_ids] = 0
        self.model.geom_conaffinity[h.geom_ids] = 0
        self.model.geom_rgba[h.visual_geom_id, 3] = 0.0
        self.model.body_gravcomp[h.body_id] = 1.0
        self.set_object_pose(index, PARK_POSITION_M + [index, 0.0, 0.0], np.array([1.0, 0, 0, 0]))
        mujoco.mj_forward(self.model, self.data)

    def object_contacts(self, index: int) -> set[int]:
        """Geom ids currently touching object ``index``."""
        h = set(self._objects[index].geom_ids.tolist())
        touching = set()
        for c in self.data.contact[: self.data.ncon]:
            if c.geom1 in h:
                touching.add(int(c.geom2))
            elif c.geom2 in h:
                touching.add(int(c.geom1))
        return touching

    def at_rest(self, indices, linear_m_s: float = 0.01, angular_rad_s: float = 0.5) -> bool:
        """Whether the objects ``indices`` all move slower than both thresholds."""
        for i in indices:
            v, w = self.object_speed(i)
            if v >= linear_m_s or w >= angular_rad_s:
                return False
        return True

    def settle(self, indices, timeout_s: float, check_every: int = 10) -> float:
        """Step until the objects ``indices`` are at rest (:meth:`at_rest`) or ``timeout_s``
        has passed; returns the simulated time taken [s]."""
        steps = int(round(timeout_s / self.model.opt.timestep))
        done = 0
        while done < steps and not self.at_rest(indices):
            n = min(check_every, steps - done)
            self.step(n)
            done += n
        return done * self.model.opt.timestep

    def held_objects(self) -> list[int]:
        """Objects touched by both finger pads."""
        held = []
        for i in range(self.num_objects):
            if self.pad_geoms <= self.object_contacts(i):
                held.append(i)
        return held

    # ---------------------------------------------------------------- physics
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps; raises PhysicsError on a non-finite or unstable state."""
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)
        self.check_state()

    def check_state(self) -> None:
        """Raise :class:`PhysicsError` if the state is NaN/Inf or MuJoCo flagged instability."""
        d = self.data
        bad = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        if bad or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise PhysicsError(
                f"simulation diverged at t={d.time:.3f} s (non-finite state or bad qacc)"
            )

    def robot_table_contact_force(self) -> float:
        """Largest normal force [N] of a contact between a robot geom and the table or bin."""
        m, d = self.model, self.data
        force = np.zeros(6)
        worst = 0.0
        for i, c in enumerate(d.contact[: d.ncon]):
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            robot = (b1 in self.robot_body_ids) != (b2 in self.robot_body_ids)
            other = c.geom2 if b1 in self.robot_body_ids else c.geom1
            if robot and self.geom_to_object[other] < 0:
                mujoco.mj_contactForce(m, d, i, force)
                worst = max(worst, abs(force[0]))
        return worst

    def get_state(self) -> np.ndarray:
        """Full physics state (for :meth:`set_state`)."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` and clear warnings."""
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 0
        mujoco.mj_forward(self.model, self.data)


class CellSimulation(SimulationBase):
    """The MuJoCo model and data of one cell with the arm and a fixed set of objects.

    Args:
        layout: Cell geometry.
        objects: Assets of the objects in this scene (index i -> body ``object_i``).
    """

    def __init__(self, layout: CellLayout, objects: list[ObjectAsset]):
        super().__init__(layout, objects, build_cell_spec(layout, objects))
        m = self.model
        self.arm_qpos_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in ARM_JOINT_NAMES])
        self.arm_dof_adr = np.array([m.jnt_dofadr[m.joint(n).id] for n in ARM_JOINT_NAMES])
        self.arm_actuators = np.array([m.actuator(n).id for n in ARM_JOINT_NAMES])
        self.reset_robot()

    # ------------------------------------------------------------------ robot
    def reset_robot(self) -> None:
        """Put the robot at its ``home`` keyframe (arm and fingers), at rest."""
        key = self.model.key("home")
        self.data.qpos[self.arm_qpos_adr] = key.qpos[self.arm_qpos_adr]
        self.data.qpos[self.finger_qpos_adr] = key.qpos[self.finger_qpos_adr]
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = key.ctrl
        mujoco.mj_forward(self.model, self.data)

    @property
    def arm_qpos_rad(self) -> np.ndarray:
        """(7,) current arm joint angles [rad]."""
        return self.data.qpos[self.arm_qpos_adr].copy()

    def set_arm_target(self, q_rad: np.ndarray, qd_rad_s: np.ndarray | None = None) -> None:
        """Set the arm servo targets: positions (7,) [rad] and optional velocities (7,) [rad/s].

        MuJoCo's position servo applies ``kp (ctrl - q) - kv qdot``; shifting the target by
        ``(kv / kp) qd`` turns it into a PD law with velocity feed-forward,
        ``kp (q_des - q) + kv (qd_des - qdot)``, which removes the lag at constant speed.
        """
        ctrl = np.asarray(q_rad, dtype=float)
        if qd_rad_s is not None:
            ctrl = ctrl + (ARM_KV / ARM_KP) * np.asarray(qd_rad_s, dtype=float)
        self.data.ctrl[self.arm_actuators] = ctrl
