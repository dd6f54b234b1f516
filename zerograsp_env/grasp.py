"""Grasp conventions: the env action, the GraspNet gripper frame and the Panda TCP.

Frames (all right-handed):

* **gripper frame** (GraspNet-1Billion convention): x = approach direction (from the palm
  towards the object), y = closing direction (the line joining the two fingers), z = x × y.
* **TCP frame** of the Panda (``panda_hand_tcp``): z = approach, y = finger direction,
  x = y × z. Its origin is the centre between the two finger pads.

The env action places the **gripper frame at the TCP**: the grasp position is where the centre
between the finger pads must go, and the orientation is the gripper frame's. A GraspNet row
stores instead the grasp point ``t`` and a ``depth``: the fingertips reach ``t + depth * x``.
Since the centre of the Panda's pads lies :data:`PAD_HALF_LENGTH_M` behind the fingertips,
``TCP = t + (depth - PAD_HALF_LENGTH_M) * x``.

Action layout, shape (8,) float32: ``[x, y, z (m, world), qw, qx, qy, qz (gripper frame in
world), width (m, finger opening before closing)]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .hand import MAX_OPENING_M, PAD_HALF_LENGTH_M

__all__ = [
    "ACTION_SIZE",
    "GRASPNET_ROW_SIZE",
    "FINGER_SWAP",
    "R_GRIPPER_TCP",
    "Grasp",
    "action_from_pose",
    "actions_from_graspnet_array",
    "graspnet_array_from_grasps",
    "invalid_action_reason",
    "quat_wxyz_from_matrix",
    "matrix_from_quat_wxyz",
    "rotation_angle_rad",
]

ACTION_SIZE = 8
GRASPNET_ROW_SIZE = 17
#: Rotation taking vectors from the Panda TCP frame to the GraspNet gripper frame:
#: TCP z = gripper x (approach), TCP y = gripper y (closing), TCP x = -gripper z.
R_GRIPPER_TCP = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
_QUAT_TOLERANCE = 1e-3


#: Half turn about the approach (gripper x) axis: the same physical grasp with the fingers swapped.
FINGER_SWAP = np.diag([1.0, -1.0, -1.0])


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """Angle [rad] of the rotation between gripper frames (..., 3, 3) and (..., 3, 3).

    With ``symmetric`` the smaller of the angles to ``R_b`` and to its finger-swapped twin.
    """
    tr = np.einsum("...ij,...ij->...", R_a, R_b)
    if symmetric:
        tr = np.maximum(tr, np.einsum("...ij,...ij->...", R_a, R_b @ FINGER_SWAP))
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def quat_wxyz_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) [w, x, y, z] of a (3, 3) rotation matrix, with w >= 0."""
    q = Rotation.from_matrix(rotation).as_quat(scalar_first=True)
    return q if q[0] >= 0 else -q


def matrix_from_quat_wxyz(quat_wxyz: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion [w, x, y, z] (normalised first)."""
    return Rotation.from_quat(np.asarray(quat_wxyz, dtype=float), scalar_first=True).as_matrix()


@dataclass(frozen=True)
class Grasp:
    """One parallel-jaw grasp in the world frame.

    Attributes:
        position_world_m: (3,) where the TCP (centre between the finger pads) goes [m].
        rotation_world: (3, 3) gripper frame in the world; columns = approach, closing, normal.
        width_m: finger opening used for the approach [m], in [0, 0.08].
        score: policy's confidence, higher is better (only used for ranking and display).
    """

    position_world_m: np.ndarray
    rotation_world: np.ndarray
    width_m: float
    score: float = 0.0

    @property
    def approach_world(self) -> np.ndarray:
        """(3,) unit approach direction (gripper x axis) in the world frame."""
        return self.rotation_world[:, 0]

    @property
    def closing_world(self) -> np.ndarray:
        """(3,) unit closing direction (gripper y axis) in the world frame."""
        return self.rotation_world[:, 1]

    def pose_matrix(self) -> np.ndarray:
        """(4, 4) ``T_world_gripper`` with the origin at the TCP."""
        T = np.eye(4)
        T[:3, :3] = self.rotation_world
        T[:3, 3] = self.position_world_m
        return T

    def tcp_pose_matrix(self) -> np.ndarray:
        """(4, 4) ``T_world_tcp``: the Panda TCP pose that realises this grasp."""
        T = self.pose_matrix()
        T[:3, :3] = self.rotation_world @ R_GRIPPER_TCP
        return T

    def to_action(self) -> np.ndarray:
        """The env action (8,) float32 for this grasp."""
        return action_from_pose(self.pose_matrix(), self.width_m)

    @staticmethod
    def from_action(action: np.ndarray) -> "Grasp":
        """Parse a valid action (see :func:`invalid_action_reason`); raises ValueError otherwise."""
        reason = invalid_action_reason(action)
        if reason is not None:
            raise ValueError(f"invalid grasp action {np.asarray(action).tolist()}: {reason}")
        a = np.asarray(action, dtype=float)
        return Grasp(a[:3].copy(), matrix_from_quat_wxyz(a[3:7]), float(a[7]))


def invalid_action_reason(action: np.ndarray) -> str | None:
    """Why ``action`` is not a valid grasp, or None if it is.

    Valid: shape (8,), all finite, quaternion norm within 1e-3 of 1, width in [0, 0.08] m.
    """
    a = np.asarray(action)
    if a.shape != (ACTION_SIZE,):
        return f"expected shape ({ACTION_SIZE},), found {a.shape}"
    if not np.issubdtype(a.dtype, np.number):
        return f"expected a numeric array, found dtype {a.dtype}"
    a = a.astype(float)
    if not np.all(np.isfinite(a)):
        return "contains NaN or Inf"
    norm = float(np.linalg.norm(a[3:7]))
    if abs(norm - 1.0) > _QUAT_TOLERANCE:
        return f"quaternion norm {norm:.6f} is not 1 (tolerance {_QUAT_TOLERANCE})"
    if not 0.0 <= a[7] <= MAX_OPENING_M:
        return f"width {a[7]:.4f} m outside [0, {MAX_OPENING_M}] m"
    return None


def action_from_pose(T_world_gripper: np.ndarray, width_m: float) -> np.ndarray:
    """Env action (8,) float32 from a (4, 4) gripper pose (origin at the TCP) and a width [m]."""
    T = np.asarray(T_world_gripper, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_gripper: expected shape (4, 4), found {T.shape}")
    q = quat_wxyz_from_matrix(T[:3, :3])
    return np.concatenate([T[:3, 3], q, [width_m]]).astype(np.float32)


def actions_from_graspnet_array(rows: np.ndarray) -> np.ndarray:
    """Env actions (N, 8) float32 from GraspNet rows (N, 17) in the world frame.

    Row layout: score, width, height, depth, rotation (9, row-major), translation (3), object id.
    The TCP goes to ``t + (depth - PAD_HALF_LENGTH_M) * approach``; width is clipped to 0.08 m.
    """
    g = np.atleast_2d(np.asarray(rows, dtype=float))
    if g.ndim != 2 or g.shape[1] != GRASPNET_ROW_SIZE:
        raise ValueError(f"GraspNet rows: expected shape (N, 17), found {np.shape(rows)}")
    rot = g[:, 4:13].reshape(-1, 3, 3)
    approach = rot[:, :, 0]
    tcp = g[:, 13:16] + (g[:, 3:4] - PAD_HALF_LENGTH_M) * approach
    quats = Rotation.from_matrix(rot).as_quat(scalar_first=True)
    quats[quats[:, 0] < 0] *= -1
    width = np.clip(g[:, 1:2], 0.0, MAX_OPENING_M)
    return np.concatenate([tcp, quats, width], axis=1).astype(np.float32)


def graspnet_array_from_grasps(
    grasps: list[Grasp], depth_m: float = 0.02, object_ids: list[int] | None = None
) -> np.ndarray:
    """GraspNet rows (N, 17) of grasps, the inverse of :func:`actions_from_graspnet_array`."""
    rows = np.zeros((len(grasps), GRASPNET_ROW_SIZE))
    for i, g in enumerate(grasps):
        rows[i, 0] = g.score
        rows[i, 1] = g.width_m
        rows[i, 2] = 0.02
        rows[i, 3] = depth_m
        rows[i, 4:13] = g.rotation_world.reshape(-1)
        rows[i, 13:16] = g.position_world_m - (depth_m - PAD_HALF_LENGTH_M) * g.approach_world
        rows[i, 16] = -1 if object_ids is None else object_ids[i]
    return rows
