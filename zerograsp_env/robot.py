"""Robot-only MuJoCo model of the Franka Panda, compiled from the same URDF Pinocchio loads.

:func:`build_robot_spec` returns an :class:`mujoco.MjSpec` holding only the robot: its base
``panda_link0`` sits at the world origin, so the robot base frame *is* the world frame of the
cell. What the URDF lacks is added here:

* position servos on the 7 arm joints (gains of MuJoCo Menagerie's Panda, see REFERENCE.md),
* armature 0.1 and damping 1 on the arm joints (Menagerie), gravity compensation on the links
  (the real Panda's controller compensates gravity too),
* coupled fingers: an equality constraint ``finger2 = finger1`` and one position actuator on a
  fixed tendon ``0.5 * (q1 + q2)`` whose force is clipped so each finger pushes with at most
  :data:`MAX_FINGER_FORCE_N` (the Panda's continuous grasp force, about 70 N),
* high-friction, elliptic-cone finger pads (``condim`` 6) so grasped objects do not creep,
* a ``tcp`` site at the ``panda_hand_tcp`` frame (centre between the finger pads),
* collision geoms in group 3 (hidden in renders), visual geoms in group 2.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .hand import MAX_OPENING_M
from .robot_description import (
    ARM_JOINT_NAMES,
    FINGER_JOINT_NAMES,
    HOME_QPOS_RAD,
    TCP_FRAME,
    mujoco_ready_urdf,
)

__all__ = [
    "ARM_KP",
    "ARM_KV",
    "ARM_FORCE_LIMIT_NM",
    "MAX_FINGER_FORCE_N",
    "FINGER_ACTUATOR",
    "ROBOT_COLLISION_GROUP",
    "VISUAL_GROUP",
    "build_robot_spec",
    "configure_panda_hand",
    "set_physics_options",
]

# MuJoCo Menagerie's Panda position-servo gains, per joint 1..7.
ARM_KP = np.array([4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0])
ARM_KV = np.array([450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0])
ARM_FORCE_LIMIT_NM = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Continuous grasp force of the Franka Hand [N] (per finger, i.e. the squeeze force).
MAX_FINGER_FORCE_N = 70.0
FINGER_ACTUATOR = "fingers"
ROBOT_COLLISION_GROUP = 3
VISUAL_GROUP = 2
# Finger tendon servo: stiff enough to saturate the force limit 1.4 mm (per finger) past contact.
_FINGER_KP = 100_000.0
_FINGER_KV = 200.0
_PAD_FRICTION = (1.2, 0.005, 0.0001)  # sliding, torsional [m], rolling [m]: rubber pads


def build_robot_spec() -> mujoco.MjSpec:
    """Build the robot-only Panda model (arm + hand, actuated, with a ``home`` keyframe).

    Returns:
        An uncompiled spec; its ``worldbody`` holds ``panda_link0`` at the origin.
    """
    spec = mujoco.MjSpec.from_file(str(mujoco_ready_urdf()))
    spec.modelname = "panda"
    set_physics_options(spec)

    for name in ARM_JOINT_NAMES:
        joint = spec.joint(name)
        joint.armature = 0.1
        joint.damping = np.array([1.0, 0.0, 0.0]) if np.ndim(joint.damping) else 1.0
    for i, name in enumerate(ARM_JOINT_NAMES):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=ARM_KP[i], kv=ARM_KV[i])
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = np.array([-ARM_FORCE_LIMIT_NM[i], ARM_FORCE_LIMIT_NM[i]])
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = spec.joint(name).range

    configure_panda_hand(spec)

    half_open = MAX_OPENING_M / 2.0
    spec.add_key(
        name="home",
        qpos=np.concatenate([HOME_QPOS_RAD, [half_open, half_open]]),
        ctrl=np.concatenate([HOME_QPOS_RAD, [half_open]]),
    )
    return spec


def set_physics_options(spec: mujoco.MjSpec) -> None:
    """Timestep, integrator and friction cone of every model holding the Panda hand."""
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Elliptic cones + impratio 10 keep grasped objects from creeping out (REFERENCE.md).
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0


def configure_panda_hand(spec: mujoco.MjSpec) -> None:
    """Turn the URDF's Franka Hand in ``spec`` into the simulated hand (shared by the arm of
    :func:`build_robot_spec` and the free-floating hand of :mod:`zerograsp_env.hand_robot`).

    Expects the URDF bodies ``panda_hand``, ``panda_hand_tcp``, ``panda_leftfinger`` and
    ``panda_rightfinger`` with the finger joints and their mimic coupling. Sets gravity
    compensation on every ``panda_*`` body, the collision / visual groups, the rubber pads,
    the finger inertia, the coupling, the force-limited finger actuator (added after any
    actuator already in ``spec``) and the ``tcp`` site.
    """
    for body in spec.bodies:
        if body.name.startswith("panda_"):
            body.gravcomp = 1.0
    for geom in spec.geoms:
        if geom.contype == 0 and geom.conaffinity == 0:
            geom.group = VISUAL_GROUP
        else:
            geom.group = ROBOT_COLLISION_GROUP
    for finger in ("panda_leftfinger", "panda_rightfinger"):
        body = spec.body(finger)
        pad = _pad_geom(body)
        pad.condim = 6
        pad.friction = _PAD_FRICTION
        pad.priority = 1  # pad friction wins over the object's
        pad.solref = np.array([0.004, 1.0])  # stiff rubber: little penetration at 70 N
        # impedance 0.99 (MuJoCo's default 0.9-0.95): at 70 N the pads sank about 3 mm into light
        # objects on each side, so a 14 mm box was held at 7.8 mm, under the protocol's 8 mm
        # success opening; with 0.99 they sink about 0.6 mm
        pad.solimp = np.array([0.99, 0.99, 0.001, 0.5, 2.0])
        pad.name = f"{finger}_pad"

    j1, j2 = FINGER_JOINT_NAMES
    for name in FINGER_JOINT_NAMES:
        # MuJoCo's soft constraints scale with the effective mass: a bare 15 g finger lets the
        # 70 N grip force push it through its joint limit and into objects by centimetres.
        # 0.5 kg of reflected motor inertia (the real hand is geared) keeps that to ~1 mm.
        joint = spec.joint(name)
        joint.armature = 0.5
        joint.solref_limit = np.array([0.004, 1.0])
    # MuJoCo turns the URDF's <mimic> into the joint equality finger2 = finger1; stiffen it.
    couplings = [e for e in spec.equalities if e.type == mujoco.mjtEq.mjEQ_JOINT]
    assert len(couplings) == 1 and {couplings[0].name1, couplings[0].name2} == {j1, j2}
    couplings[0].name = "finger_coupling"
    couplings[0].solref = np.array([0.005, 1.0])
    tendon = spec.add_tendon(name="finger_split")
    tendon.wrap_joint(j1, 0.5)
    tendon.wrap_joint(j2, 0.5)
    act = spec.add_actuator(
        name=FINGER_ACTUATOR, target="finger_split", trntype=mujoco.mjtTrn.mjTRN_TENDON
    )
    act.set_to_position(kp=_FINGER_KP, kv=_FINGER_KV)
    # The tendon force f acts as 0.5 f on each finger joint: limit f to 2x the finger force.
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = np.array([-2.0 * MAX_FINGER_FORCE_N, 2.0 * MAX_FINGER_FORCE_N])
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    # ctrl = target half-opening [m]; negative targets squeeze with the force limit.
    act.ctrlrange = np.array([-0.01, MAX_OPENING_M / 2.0])

    tcp_body = spec.body(TCP_FRAME)
    tcp_body.add_site(name="tcp", size=[0.004, 0.0, 0.0], rgba=[1, 0, 0, 0.0], group=4)


def _pad_geom(body: mujoco.MjsBody) -> mujoco.MjsGeom:
    """The rubber fingertip box of a finger body (the collision box furthest along z)."""
    boxes = [g for g in body.geoms if g.type == mujoco.mjtGeom.mjGEOM_BOX]
    assert boxes, f"finger {body.name} has no collision boxes"
    return max(boxes, key=lambda g: g.pos[2])
