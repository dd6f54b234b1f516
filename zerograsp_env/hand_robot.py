"""Free-floating Franka Panda hand (no arm) of the clutter-removal protocol, as an MjSpec.

:func:`build_floating_hand_spec` loads the hand's links (``panda_hand``, ``panda_hand_tcp``,
``panda_leftfinger``, ``panda_rightfinger``) from the same URDF as the arm
(:func:`zerograsp_env.robot_description.mujoco_ready_urdf`, filtered by
:func:`hand_only_urdf`) and configures them with the arm's own
:func:`zerograsp_env.robot.configure_panda_hand`: the same pads, finger inertia, coupling,
finger tendon servo with its 70 N force limit, gravity compensation and ``tcp`` site.

**Drive.** Instead of the arm, the ``panda_hand`` body carries six joints, in this order:
slides ``hand_x``, ``hand_y``, ``hand_z`` along the world axes, then hinges ``hand_rz``,
``hand_rx``, ``hand_ry`` about the body's own z, x, y axes (MuJoCo composes the joints of one
body in order, so the orientation is ``Rz(rz) Rx(rx) Ry(ry)``: intrinsic ZXY Euler angles).
The hinges are anchored at the TCP and the body is offset so that at zero joints the TCP is at
the world origin: the slide coordinates *are* the TCP position. Each joint has a
force-limited position servo (:data:`DRIVE_KP`, :data:`DRIVE_KV`, :data:`DRIVE_FORCE_LIMIT`);
the hand is gravity compensated, so the servos only fight contacts and a held object.
The motion is simulated: the hand is blocked by contacts (a finite servo force pushes them)
instead of being teleported through them.

The Euler hinges are singular at ``rx = +-90 deg``, i.e. when the closing direction (the hand's
y axis) is vertical: a rare grasp on a table, and it only matters for rotating *during* a
motion (the joints still hold the hand there). The executor
(:mod:`zerograsp_env.hand_execution`) places the hand once per grasp by setting the joints (as
VGN resets its floating hand) and then only translates it.

:func:`build_hand_scene_spec` is the cell (table top at z = 0, bin, lights, camera, objects,
:func:`zerograsp_env.scene.build_cell_spec`) around the floating hand instead of the arm.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from .cache import atomic_write_bytes
from .hand import MAX_OPENING_M
from .objects import ObjectAsset
from .robot import configure_panda_hand, set_physics_options
from .robot_description import HAND_FRAME, TCP_FRAME, mujoco_ready_urdf
from .scene import CellLayout, build_cell_spec

__all__ = [
    "DRIVE_EULER_SEQUENCE",
    "DRIVE_JOINT_NAMES",
    "DRIVE_KP",
    "DRIVE_KV",
    "DRIVE_FORCE_LIMIT",
    "HAND_LINKS",
    "TCP_OFFSET_M",
    "build_floating_hand_spec",
    "build_hand_scene_spec",
    "drive_qpos_from_tcp_pose",
    "hand_only_urdf",
]

#: URDF links kept for the floating hand.
HAND_LINKS = (HAND_FRAME, TCP_FRAME, "panda_leftfinger", "panda_rightfinger")
#: The six drive joints of ``panda_hand``: 3 slides (world x, y, z of the TCP [m]) then
#: 3 hinges (intrinsic ZXY Euler angles of the hand [rad]).
DRIVE_JOINT_NAMES = ("hand_x", "hand_y", "hand_z", "hand_rz", "hand_rx", "hand_ry")
_HINGE_AXES = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
#: Euler sequence of the drive's three hinges (scipy: upper case = intrinsic, matching the hinge order).
DRIVE_EULER_SEQUENCE = "ZXY"
#: Position-servo stiffness [N/m] x3, [N m/rad] x3.
DRIVE_KP = np.array([5000.0, 5000.0, 5000.0, 500.0, 500.0, 500.0])
#: Servo damping [N s/m] x3, [N m s/rad] x3 (about critical with the hand's ~0.8 kg and the
#: hinge armature).
DRIVE_KV = np.array([150.0, 150.0, 150.0, 8.0, 8.0, 8.0])
#: Servo force limits [N] x3, [N m] x3: what the hand can push an obstacle with.
DRIVE_FORCE_LIMIT = np.array([100.0, 100.0, 100.0, 20.0, 20.0, 20.0])
_HINGE_ARMATURE = 0.02  # [kg m^2]: keeps the stiff rotation servo stable at 2 ms steps
#: Position of the TCP in the ``panda_hand`` frame [m] (read from the URDF at build time).
TCP_OFFSET_M = np.array([0.0, 0.0, 0.1034])


def hand_only_urdf() -> Path:
    """A cached copy of the arm's MuJoCo-ready URDF holding only :data:`HAND_LINKS`.

    ``panda_hand`` becomes the root link; the finger joints, their ``<mimic>`` coupling and
    the TCP frame are kept as they are, so the fingers are the arm's fingers.
    """
    src = mujoco_ready_urdf()
    out = src.with_name("panda_hand_only_mujoco_v1.urdf")
    if out.is_file() and out.stat().st_mtime >= src.stat().st_mtime:
        return out
    root = ET.fromstring(src.read_text())
    for child in list(root):
        if child.tag == "link" and child.get("name") not in HAND_LINKS:
            root.remove(child)
        elif child.tag == "joint":
            parent, link = child.find("parent"), child.find("child")
            if parent is None or link is None or not (
                parent.get("link") in HAND_LINKS and link.get("link") in HAND_LINKS
            ):
                root.remove(child)
    atomic_write_bytes(out, ET.tostring(root, encoding="utf-8", xml_declaration=True))
    return out


def build_floating_hand_spec() -> mujoco.MjSpec:
    """Build the free-floating, 6-DoF-driven Panda hand (see the module docstring).

    Returns:
        An uncompiled spec: ``panda_hand`` (with the drive joints) in the world body, the
        arm's finger actuator ``fingers`` first, then the six drive actuators (named like
        their joints), and an ``open`` keyframe (TCP 0.5 m above the origin pointing down, fingers fully
        open).
    """
    spec = mujoco.MjSpec.from_file(str(hand_only_urdf()))
    spec.modelname = "panda_floating_hand"
    set_physics_options(spec)
    configure_panda_hand(spec)

    hand = spec.body(HAND_FRAME)
    tcp_offset = np.asarray(spec.body(TCP_FRAME).pos, dtype=float)
    assert np.allclose(tcp_offset, TCP_OFFSET_M, atol=1e-9), tcp_offset
    assert np.allclose(spec.body(TCP_FRAME).quat, [1, 0, 0, 0])
    hand.pos = -tcp_offset  # zero joints: TCP at the world origin
    hand.quat = [1.0, 0.0, 0.0, 0.0]
    # Joints of one body are applied in order: add them before any the URDF gave it (none).
    assert not hand.joints
    for k, name in enumerate(DRIVE_JOINT_NAMES):
        if k < 3:
            joint = hand.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=np.eye(3)[k])
        else:
            joint = hand.add_joint(
                name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=_HINGE_AXES[k - 3], pos=tcp_offset
            )
            joint.armature = _HINGE_ARMATURE
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=DRIVE_KP[k], kv=DRIVE_KV[k])
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = np.array([-DRIVE_FORCE_LIMIT[k], DRIVE_FORCE_LIMIT[k]])

    half_open = MAX_OPENING_M / 2.0
    T_key = np.eye(4)
    T_key[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach (TCP z) pointing down
    T_key[:3, 3] = [0.0, 0.0, 0.5]
    q_key = drive_qpos_from_tcp_pose(T_key)
    spec.add_key(
        name="open",
        qpos=np.concatenate([q_key, [half_open, half_open]]),
        ctrl=np.concatenate([[half_open], q_key]),
    )
    return spec


def drive_qpos_from_tcp_pose(T_world_tcp: np.ndarray) -> np.ndarray:
    """Drive joint values placing the TCP at ``T_world_tcp``: (6,) for one (4, 4) pose, (N, 6)
    for (N, 4, 4) poses (one vectorised conversion: a trajectory's targets at once)."""
    T = np.asarray(T_world_tcp, dtype=float)
    with warnings.catch_warnings():
        # At the singularity scipy sets the last angle to 0; the rotation is still exact.
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        euler = Rotation.from_matrix(T[..., :3, :3]).as_euler(DRIVE_EULER_SEQUENCE)
    return np.concatenate([T[..., :3, 3], euler], axis=-1)


def build_hand_scene_spec(objects: list[ObjectAsset], layout: CellLayout = CellLayout()) -> mujoco.MjSpec:
    """The cell (:func:`zerograsp_env.scene.build_cell_spec`: table, bin, lights, camera,
    objects) around the floating hand instead of the arm.

    Args:
        objects: Assets added as free bodies ``object_0 .. object_{N-1}`` (the cell's
            builder), parked below the table far from it.
        layout: Cell geometry and camera (table top at z = 0).

    Returns:
        The uncompiled spec.
    """
    return build_cell_spec(layout, objects, robot_spec=build_floating_hand_spec())
