"""Physics validation of grasp labels with a free-floating Panda hand in MuJoCo.

ZeroGrasp-11B's last label filter (REFERENCE.md, "Dataset recipe"): close with 80 N, swing the
gripper orthogonally to the fingers by 60 degrees four times, keep the grasp if both fingers
still touch the object.

The model (:class:`HandValidator`, one :class:`mujoco.MjModel` per object) holds only:

* the Franka Hand, copied with its fingers, finger coupling, tendon actuator, pads (condim 6,
  pad friction, stiff solref, priority) and finger armature from
  :func:`zerograsp_env.robot.build_robot_spec`, so it grips exactly like the arm's hand; the
  actuator's force limit is raised to ``close_force_n`` per finger;
* a light free "root" body carrying the hand (the hand's pose inside it is written into the
  model per grasp), welded (stiff weld) to a mocap body that the validator moves: the hand has
  real velocities, so friction at the pads sees the true relative motion (a kinematic mocap
  hand would not drag the object along by friction). The root's origin starts at the object's
  centre of mass, which removes an integration drift of co-rotating free bodies (see
  ``_build_model``);
* the object as a free body with its convex hulls, exactly as the pick cell adds it
  (:func:`zerograsp_env.scene._add_object`); no table; gravity on except while the fingers close.

Per grasp (all in the object frame: the object rests at the origin, the grasp is applied as is):

1. Reset; the hand opens to ``min(span + open_margin_m, MAX_OPENING_M)`` at the grasp's TCP
   pose. A grasp whose hand already penetrates the object by more than ``max_penetration_m``
   (any hand geom, pads included) is rejected without simulating.
2. Close (gravity off, as if the object stood on a table that vanishes after closing): the
   finger target moves in at ``close_speed_m_s`` to just inside the contacts, then squeezes at
   the force limit for ``squeeze_time_s``.
3. Gravity on, settle for ``settle_time_s``.
4. Swing ``swings`` times about the gripper z axis (``z = approach x closing``, normal to the
   plane of the fingers: the fingers sweep sideways within their own plane, which loads the
   pads in shear and changes the direction of gravity relative to the grip; ``swing_axis="y"``
   turns about the contact line instead, loading the pads in torsion; both reject the same
   kind of grasps, e.g. a 1 kg 12 cm plate held near a corner). The axis passes
   through the hand flange (``panda_hand`` frame, 0.1034 m behind the TCP), as a wrist swing
   does, so the grip also carries the centripetal and tangential loads of the swing. Swing k
   goes ``0 -> (-1)^k swing_angle_rad -> 0`` in ``swing_time_s`` with a cosine profile.
5. Success iff both finger pads touch the object at the end AND the object's centre moved less
   than ``max_drift_m`` relative to the TCP since the grip settled (it did not slide away).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.grasp import R_GRIPPER_TCP
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.robot import FINGER_ACTUATOR, build_robot_spec
from zerograsp_env.robot_description import FINGER_JOINT_NAMES, HAND_FRAME, TCP_FRAME
from zerograsp_env.scene import _add_object, object_body_name

from .object_labels import GraspSet

__all__ = ["HandValidationConfig", "HandValidator", "OUTCOMES"]

#: Outcomes reported by :meth:`HandValidator.diagnose`; only "held" counts as a success.
OUTCOMES = ("held", "penetrates", "lost_contact", "slipped", "unstable")
#: Gripper-frame axes the swing may turn about (``x`` approach is accepted for experiments).
SWING_AXES = ("z", "y", "x")
_MOCAP = "hand_target"
_PREFIX = "hand/"  # names of the copied hand elements (MuJoCo warns about an empty prefix)
_ROOT = _PREFIX + "root"  # free body carrying the hand
_HAND_JOINT = _PREFIX + "free"


@dataclass(frozen=True)
class HandValidationConfig:
    """Physics validation parameters (units in brackets).

    Attributes:
        close_force_n: Squeeze force of each finger [N] (ZeroGrasp: 80 N).
        swing_angle_rad: Swing amplitude [rad] (60 deg).
        swings: Number of swings (each out and back; alternating sides).
        swing_time_s: Duration of one swing [s].
        squeeze_time_s: Time at full force after the fingers met the object, gravity off [s].
        settle_time_s: Time with gravity on before the swings [s].
        close_speed_m_s: Finger closing speed before contact [m/s] (per finger).
        open_margin_m: Initial opening beyond the contact span [m].
        max_penetration_m: Initial hand-object penetration that rejects a grasp [m].
        max_drift_m: Largest move of the object relative to the TCP during the swings [m].
        swing_pivot_behind_tcp_m: Distance of the swing axis behind the TCP along the approach
            [m]; None = the ``panda_hand`` frame (the flange side of the hand).
        timestep_s: Simulation step [s].
    """

    close_force_n: float = 80.0
    swing_angle_rad: float = math.radians(60.0)
    swings: int = 4
    swing_time_s: float = 0.25
    squeeze_time_s: float = 0.05
    settle_time_s: float = 0.1
    close_speed_m_s: float = 0.1
    open_margin_m: float = 0.01
    max_penetration_m: float = 0.002
    max_drift_m: float = 0.03
    swing_axis: str = "z"
    swing_pivot_behind_tcp_m: float | None = None
    timestep_s: float = 0.002

    def __post_init__(self) -> None:
        positive = ("close_force_n", "swing_time_s", "close_speed_m_s", "timestep_s", "max_drift_m")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ZeroGraspError(f"{name} must be positive, got {getattr(self, name)}")
        if self.swing_axis not in SWING_AXES:
            raise ZeroGraspError(f"unknown swing_axis {self.swing_axis!r}; valid: {list(SWING_AXES)}")
        if self.swings < 0 or self.squeeze_time_s < 0 or self.settle_time_s < 0:
            raise ZeroGraspError(
                f"swings, squeeze_time_s and settle_time_s must be >= 0, got {self.swings}, "
                f"{self.squeeze_time_s}, {self.settle_time_s}"
            )


class HandValidator:
    """Validates grasps of one object with a free Panda hand; see the module docstring.

    Args:
        asset: The object; grasps are given in its frame (origin at the centre of mass).
        config: Validation parameters.
    """

    def __init__(self, asset: ObjectAsset, config: HandValidationConfig = HandValidationConfig()):
        self.asset = asset
        self.config = config
        self.model = _build_model(asset, config)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._gravity = m.opt.gravity.copy()
        self._mocap = m.body(_MOCAP).mocapid[0]
        self._hand_qadr = m.jnt_qposadr[m.joint(_HAND_JOINT).id]
        self._finger_qadr = [m.jnt_qposadr[m.joint(_PREFIX + j).id] for j in FINGER_JOINT_NAMES]
        obj = m.body(object_body_name(0)).id
        self._obj_qadr = m.jnt_qposadr[m.body_jntadr[obj]]
        self._obj_body = obj
        self._tcp_body = m.body(_PREFIX + TCP_FRAME).id
        self._hand_body = m.body(_PREFIX + HAND_FRAME).id
        self._act = m.actuator(_PREFIX + FINGER_ACTUATOR).id
        self._ctrl_min = float(m.actuator_ctrlrange[self._act, 0])
        fingers = ("panda_leftfinger", "panda_rightfinger")
        hand_bodies = [m.body(_PREFIX + n).id for n in (HAND_FRAME, TCP_FRAME, *fingers)]
        self._is_hand_geom = np.isin(m.geom_bodyid, hand_bodies)
        self._is_obj_geom = m.geom_bodyid == obj
        self._pads = [m.geom(f"{_PREFIX}{f}_pad").id for f in fingers]
        #: TCP offset along the hand's z axis (panda_hand -> panda_hand_tcp) [m].
        self.tcp_offset_m = float(m.body_pos[self._tcp_body][2])

    # ----------------------------------------------------------------------------------------

    def validate(
        self, grasps: GraspSet, rng: np.random.Generator | None = None, progress: bool = False
    ) -> np.ndarray:
        """Simulate every grasp; (G,) bool, True = the object stayed in the hand.

        Args:
            grasps: Grasps in the object frame.
            rng: Unused (the simulation is deterministic); accepted for a uniform interface.
            progress: Show a progress bar.
        """
        return np.array([o == "held" for o in self.diagnose(grasps, progress)], dtype=bool)

    def diagnose(self, grasps: GraspSet, progress: bool = False) -> list[str]:
        """Outcome of every grasp, one of :data:`OUTCOMES`."""
        tcp = grasps.tcp_positions()
        items = range(len(grasps))
        if progress:
            from tqdm import tqdm

            items = tqdm(items, desc=f"validate {self.asset.name}", unit="grasp")
        return [self._simulate(tcp[i], grasps.rotations[i], float(grasps.widths_m[i])) for i in items]

    # ----------------------------------------------------------------------------------------

    def _simulate(self, tcp_m: np.ndarray, R_gripper: np.ndarray, span_m: float) -> str:
        m, d, cfg = self.model, self.data, self.config
        # The hand's pose in its root body = the grasp's hand pose in the object frame; the
        # root starts at the object's origin (its centre of mass), see _build_model.
        R_hand = R_gripper @ R_GRIPPER_TCP  # hand (= TCP) frame axes in the object frame
        mujoco.mju_mat2Quat(m.body_quat[self._hand_body], R_hand.reshape(-1))
        m.body_pos[self._hand_body] = np.asarray(tcp_m, dtype=float) - self.tcp_offset_m * R_hand[:, 2]
        mujoco.mj_setConst(m, d)  # invweight0 etc. (constraint scaling) for the new hand pose
        identity = np.array([1.0, 0.0, 0.0, 0.0])
        mujoco.mj_resetData(m, d)
        half_open = 0.5 * min(span_m + cfg.open_margin_m, MAX_OPENING_M)
        d.qpos[self._obj_qadr : self._obj_qadr + 7] = [0, 0, 0, *identity]
        d.qpos[self._hand_qadr : self._hand_qadr + 7] = [0, 0, 0, *identity]
        for a in self._finger_qadr:
            d.qpos[a] = half_open
        d.mocap_pos[self._mocap] = 0.0
        d.mocap_quat[self._mocap] = identity
        d.ctrl[self._act] = half_open
        m.opt.gravity[:] = 0.0
        mujoco.mj_forward(m, d)
        if self._max_penetration() > cfg.max_penetration_m:
            return "penetrates"

        dt = m.opt.timestep
        # Close: the target moves in at close_speed down to 3 mm inside the contacts, then squeezes.
        target_end = 0.5 * span_m - 0.003
        n_close = max(1, int(math.ceil((half_open - target_end) / (cfg.close_speed_m_s * dt))))
        for k in range(1, n_close + 1):
            d.ctrl[self._act] = half_open - (half_open - target_end) * k / n_close
            mujoco.mj_step(m, d)
        d.ctrl[self._act] = self._ctrl_min
        self._steps(cfg.squeeze_time_s)
        m.opt.gravity[:] = self._gravity
        self._steps(cfg.settle_time_s)
        if not np.all(np.isfinite(d.qpos)):
            return "unstable"
        rel_start = self._object_in_tcp()

        # Swings about the gripper z axis through the pivot.
        axis = R_gripper[:, "xyz".index(cfg.swing_axis)]
        behind = self.tcp_offset_m if cfg.swing_pivot_behind_tcp_m is None else cfg.swing_pivot_behind_tcp_m
        pivot = tcp_m - behind * R_gripper[:, 0]
        n_swing = max(1, int(round(cfg.swing_time_s / dt)))
        q_rot = np.zeros(4)
        R_rot = np.zeros(9)
        for s in range(cfg.swings):
            sign = 1.0 if s % 2 == 0 else -1.0
            for k in range(1, n_swing + 1):
                angle = sign * cfg.swing_angle_rad * 0.5 * (1.0 - math.cos(2.0 * math.pi * k / n_swing))
                mujoco.mju_axisAngle2Quat(q_rot, axis, angle)
                mujoco.mju_quat2Mat(R_rot, q_rot)
                d.mocap_pos[self._mocap] = pivot - R_rot.reshape(3, 3) @ pivot  # root starts at 0
                d.mocap_quat[self._mocap] = q_rot
                mujoco.mj_step(m, d)
        if not np.all(np.isfinite(d.qpos)):
            return "unstable"
        if not self._both_pads_touch():
            return "lost_contact"
        if np.linalg.norm(self._object_in_tcp() - rel_start) > cfg.max_drift_m:
            return "slipped"
        return "held"

    def _steps(self, seconds: float) -> None:
        n = int(round(seconds / self.model.opt.timestep))
        if n > 0:
            mujoco.mj_step(self.model, self.data, nstep=n)

    def _contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) geom pairs and (n,) distances of the active contacts."""
        c = self.data.contact
        n = self.data.ncon
        return np.asarray(c.geom[:n]).reshape(-1, 2), np.asarray(c.dist[:n])

    def _max_penetration(self) -> float:
        geoms, dist = self._contacts()
        if len(dist) == 0:
            return 0.0
        g1, g2 = geoms[:, 0], geoms[:, 1]
        hand, obj = self._is_hand_geom, self._is_obj_geom
        pair = (hand[g1] & obj[g2]) | (obj[g1] & hand[g2])
        return float(np.max(-dist[pair], initial=0.0))

    def _both_pads_touch(self) -> bool:
        geoms, _ = self._contacts()
        touch = []
        for pad in self._pads:
            other = np.where(geoms[:, 0] == pad, geoms[:, 1], np.where(geoms[:, 1] == pad, geoms[:, 0], -1))
            touch.append(bool(np.any(self._is_obj_geom[other[other >= 0]])))
        return all(touch)

    def _object_in_tcp(self) -> np.ndarray:
        """(3,) object centre in the TCP frame [m]."""
        d = self.data
        R = d.xmat[self._tcp_body].reshape(3, 3)
        return R.T @ (d.xpos[self._obj_body] - d.xpos[self._tcp_body])


def _build_model(asset: ObjectAsset, config: HandValidationConfig) -> mujoco.MjModel:
    robot = build_robot_spec()
    spec = mujoco.MjSpec()
    spec.modelname = f"hand_validation_{asset.name}"
    # The robot's solver options (elliptic cones, impratio 10, implicitfast), set before the
    # attach so that MuJoCo does not report a conflict.
    spec.option.integrator = robot.option.integrator
    spec.option.cone = robot.option.cone
    spec.option.impratio = robot.option.impratio
    spec.option.timestep = config.timestep_s
    mocap = spec.worldbody.add_body(name=_MOCAP, mocap=True)
    # The hand hangs from a light free root body that starts at the object's origin, its centre
    # of mass (the hand's pose inside the root is set per grasp). MuJoCo integrates a free body's
    # ORIGIN along straight steps, so two free bodies turning together at angular velocity w
    # drift apart by about w^2 r dt^2 / 2 per step, r the distance between their origins, and
    # friction (a velocity constraint) never undoes it: with the free joint on the flange
    # (r ~ 0.12 m) a held cube slid 2-3 mm out of the fingers per swing. With r ~ 0 it does not.
    root = spec.worldbody.add_body(name=_ROOT, mass=1e-3, inertia=[1e-7, 1e-7, 1e-7])
    root.explicitinertial = True
    root.add_freejoint(name=_HAND_JOINT)
    hand = root.add_frame().attach_body(robot.body(HAND_FRAME), _PREFIX, "")
    hand.quat = [1.0, 0.0, 0.0, 0.0]  # placeholder: the URDF put it on the flange
    weld = spec.add_equality(
        name="hand_weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=mocap.name, name2=root.name,
    )
    data = np.zeros(len(weld.data))
    data[6] = 1.0  # relpose quaternion: identity (the root coincides with the mocap frame)
    data[10] = 1.0  # torquescale
    weld.data = data
    weld.solref = np.array([2.0 * config.timestep_s, 1.0])  # as stiff as the step allows
    _add_object(spec, 0, asset)
    model = spec.compile()
    act = model.actuator(_PREFIX + FINGER_ACTUATOR).id
    # The tendon force f acts as 0.5 f on each finger (robot.py): limit f to 2x the finger force.
    model.actuator_forcerange[act] = [-2.0 * config.close_force_n, 2.0 * config.close_force_n]
    return model
