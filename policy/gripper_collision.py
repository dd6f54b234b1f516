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
from scipy.spatial import cKDTree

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
    """
    P = np.asarray(positions_world_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations_world, dtype=float).reshape(-1, 3, 3)
    W = np.broadcast_to(np.asarray(widths_m, dtype=float), (len(P),))
    pts = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
    if len(R) != len(P):
        raise ValueError(f"rotations: expected ({len(P)}, 3, 3), found {np.shape(rotations_world)}")
    collided_sets: dict[int, set[int]] = {}
    G = len(P)
    n_coll = np.zeros(G, dtype=np.int64)
    n_between = np.zeros(G, dtype=np.int64)
    below = np.zeros(G, dtype=bool)
    if G == 0:
        return CollisionResult(below.copy(), n_coll, n_between, below.copy())
    boxes = np.stack([hand.boxes(w) for w in W])  # (G, 4, 2, 3) [min, max] in the gripper frame
    region = boxes[:, 0].copy()  # closing region: the finger box moved between the fingers
    region[:, 0, 1], region[:, 1, 1] = -W / 2, W / 2
    all_boxes = np.concatenate([boxes, region[:, None]], axis=1)  # (G, 5, 2, 3)
    if len(pts):
        # Candidate points per box from a KD-tree ball around the box centre, then the exact
        # box test on those few points only: O(G log N) instead of O(G N).
        tree = cKDTree(pts)
        centers_local = all_boxes.mean(axis=2)  # (G, 5, 3)
        radii = 0.5 * np.linalg.norm(all_boxes[:, :, 1] - all_boxes[:, :, 0], axis=-1)  # (G, 5)
        centers_world = np.einsum("gij,gbj->gbi", R, centers_local) + P[:, None, :]
        for b in range(5):
            balls = tree.query_ball_point(centers_world[:, b], radii[:, b] + 1e-9)
            for g, idx in enumerate(balls):
                if not idx:
                    continue
                q = (pts[idx] - P[g]) @ R[g]  # (k, 3) in the gripper frame
                lo, hi = all_boxes[g, b]
                inside = np.all((q >= lo) & (q <= hi), axis=1)
                if b < 4:
                    if inside.any():
                        _mark(collided_sets, g, np.asarray(idx)[inside])
                else:
                    # strictly between the pads along the closing axis
                    n_between[g] = int((inside & (np.abs(q[:, 1]) < W[g] / 2)).sum())
        for g, hit in collided_sets.items():
            n_coll[g] = len(hit)
    if table_height_m is not None:
        corners = _box_corners(boxes)  # (G, 32, 3) in the gripper frame
        z = np.einsum("gk,gck->gc", R[:, 2, :], corners) + P[:, None, 2]
        below = np.min(z, axis=1) < table_height_m + table_clearance_m
    collides = (n_coll > max_points_in_collision) | below
    return CollisionResult(collides, n_coll, n_between, n_between < min_points_between_fingers)


def _mark(sets: dict[int, set[int]], g: int, idx: np.ndarray) -> None:
    """Add point indices to grasp ``g``'s set (a point inside two boxes counts once)."""
    sets.setdefault(g, set()).update(idx.tolist())


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(G, 4, 2, 3) box bounds -> (G, 32, 3) corners."""
    sel = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # (8, 3)
    x = boxes[:, :, sel[:, 0], 0]
    y = boxes[:, :, sel[:, 1], 1]
    z = boxes[:, :, sel[:, 2], 2]
    return np.stack([x, y, z], axis=-1).reshape(len(boxes), -1, 3)
