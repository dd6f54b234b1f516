"""Model-free collision check of the Panda hand against points and the table plane.

Gripper frame (GraspNet convention, origin at the TCP = centre between the finger pads):
x = approach, y = closing direction, z = x × y. The hand is approximated by boxes:

* two fingers: ``x in [-finger_length + pad_half, pad_half]``, ``|y| in [w/2, w/2 + t]``,
  ``|z| <= finger_height / 2``;
* the palm behind the finger base, as wide as the hand;
* an approach slab for the wrist and flange behind the palm.

A grasp collides when more than ``max_points_in_collision`` points fall inside a box or any box
corner dips below the table plane. Points inside the closing region (between the fingers) are
counted separately: fewer than ``min_points_between_fingers`` means an empty grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HandGeometry", "CollisionResult", "check_grasps"]


@dataclass(frozen=True)
class HandGeometry:
    """Box approximation of the Franka Hand [m] (from the example-robot-data URDF).

    Attributes:
        pad_half_length_m: Pads reach this far beyond the TCP along the approach.
        finger_length_m: Finger length from its base (palm face) to its tip.
        finger_thickness_m: Finger thickness along the closing direction.
        finger_height_m: Finger size along the gripper z axis.
        palm_depth_m: Palm size along the approach (finger base to flange).
        palm_width_m: Palm size along the closing direction.
        palm_height_m: Palm size along the gripper z axis.
        wrist_length_m: Length of the approach slab behind the palm.
        wrist_half_width_m: Half size of the approach slab across the approach.
    """

    pad_half_length_m: float = 0.00925
    finger_length_m: float = 0.054
    finger_thickness_m: float = 0.012
    finger_height_m: float = 0.02
    palm_depth_m: float = 0.058
    palm_width_m: float = 0.21
    palm_height_m: float = 0.065
    wrist_length_m: float = 0.12
    wrist_half_width_m: float = 0.045

    def boxes(self, width_m: float) -> np.ndarray:
        """(4, 2, 3) [min, max] corners of finger L, finger R, palm, wrist in the gripper frame."""
        tip = self.pad_half_length_m
        base = tip - self.finger_length_m
        h = self.finger_height_m / 2
        w = width_m / 2
        t = self.finger_thickness_m
        palm_back = base - self.palm_depth_m
        return np.array(
            [
                [[base, w, -h], [tip, w + t, h]],
                [[base, -w - t, -h], [tip, -w, h]],
                [[palm_back, -self.palm_width_m / 2, -self.palm_height_m / 2], [base, self.palm_width_m / 2, self.palm_height_m / 2]],
                [[palm_back - self.wrist_length_m, -self.wrist_half_width_m, -self.wrist_half_width_m], [palm_back, self.wrist_half_width_m, self.wrist_half_width_m]],
            ]
        )


@dataclass(frozen=True)
class CollisionResult:
    """Per-grasp outcome, each of shape (G,).

    Attributes:
        collides: A hand box holds too many points or dips below the table.
        points_in_collision: Points inside the hand boxes.
        points_between_fingers: Points in the closing region.
        empty: Fewer points between the fingers than the minimum.
    """

    collides: np.ndarray
    points_in_collision: np.ndarray
    points_between_fingers: np.ndarray
    empty: np.ndarray


def check_grasps(
    positions_world_m: np.ndarray,
    rotations_world: np.ndarray,
    widths_m: np.ndarray,
    points_world_m: np.ndarray,
    hand: HandGeometry = HandGeometry(),
    table_height_m: float | None = 0.0,
    table_clearance_m: float = 0.003,
    max_points_in_collision: int = 0,
    min_points_between_fingers: int = 10,
    chunk: int = 64,
) -> CollisionResult:
    """Check G grasps against N points (and optionally the table plane z = table_height_m).

    Args:
        positions_world_m: (G, 3) TCP positions [m].
        rotations_world: (G, 3, 3) gripper frames (columns approach, closing, normal).
        widths_m: (G,) finger openings [m].
        points_world_m: (N, 3) obstacle points [m] (scene points, the target object included:
            its points between the fingers do not collide, they fill the grasp).
        hand: Box model of the hand.
        table_height_m: Height of the table plane [m]; None to skip the plane test.
        table_clearance_m: Box corners must stay this far above the plane [m].
        max_points_in_collision: Tolerated points inside the hand (noise).
        min_points_between_fingers: Fewer points in the closing region = empty grasp.
        chunk: Grasps processed at once (memory bound: chunk x N x 3 floats).
    """
    P = np.asarray(positions_world_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations_world, dtype=float).reshape(-1, 3, 3)
    W = np.broadcast_to(np.asarray(widths_m, dtype=float), (len(P),))
    pts = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
    if len(R) != len(P):
        raise ValueError(f"rotations: expected ({len(P)}, 3, 3), found {np.shape(rotations_world)}")
    G = len(P)
    n_coll = np.zeros(G, dtype=np.int64)
    n_between = np.zeros(G, dtype=np.int64)
    below = np.zeros(G, dtype=bool)
    if G == 0:
        return CollisionResult(below.copy(), n_coll, n_between, below.copy())
    boxes = np.stack([hand.boxes(w) for w in W])  # (G, 4, 2, 3)
    # Only points within reach of the hand matter: crop once by a bounding sphere.
    reach = float(np.max(np.linalg.norm(boxes.reshape(G, -1, 3), axis=-1)))
    for s in range(0, G, chunk):
        e = min(G, s + chunk)
        d = pts[None, :, :] - P[s:e, None, :]  # (g, N, 3)
        near = np.any(np.sum(d * d, axis=-1) <= reach * reach, axis=0)
        local = np.einsum("gji,gnj->gni", R[s:e], d[:, near])  # (g, n, 3) in the gripper frame
        b = boxes[s:e]  # (g, 4, 2, 3)
        inside = np.all(
            (local[:, None] >= b[:, :, None, 0]) & (local[:, None] <= b[:, :, None, 1]), axis=-1
        )  # (g, 4, n)
        n_coll[s:e] = np.any(inside, axis=1).sum(axis=1)
        f = b[:, 0]  # left finger box: its x and z extents bound the closing region
        between = (
            (local[..., 0] >= f[:, None, 0, 0]) & (local[..., 0] <= f[:, None, 1, 0])
            & (np.abs(local[..., 1]) < W[s:e, None] / 2)
            & (np.abs(local[..., 2]) <= f[:, None, 1, 2])
        )
        n_between[s:e] = between.sum(axis=1)
    if table_height_m is not None:
        corners = _box_corners(boxes)  # (G, 32, 3) in the gripper frame
        z = np.einsum("gk,gck->gc", R[:, 2, :], corners) + P[:, None, 2]
        below = np.min(z, axis=1) < table_height_m + table_clearance_m
    collides = (n_coll > max_points_in_collision) | below
    return CollisionResult(collides, n_coll, n_between, n_between < min_points_between_fingers)


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(G, 4, 2, 3) box bounds -> (G, 32, 3) corners."""
    sel = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # (8, 3)
    x = boxes[:, :, sel[:, 0], 0]
    y = boxes[:, :, sel[:, 1], 1]
    z = boxes[:, :, sel[:, 2], 2]
    return np.stack([x, y, z], axis=-1).reshape(len(boxes), -1, 3)
