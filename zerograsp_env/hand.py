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

__all__ = [
    "MAX_OPENING_M",
    "PAD_HALF_LENGTH_M",
    "BackoffResult",
    "CollisionResult",
    "HandGeometry",
    "check_grasps",
    "deepest_free_backoff",
]

#: Widest finger opening of the Franka Hand [m] (the distance between the two pads).
MAX_OPENING_M = 0.08
#: Half the length of the Panda's rubber finger pads along the approach [m] (URDF: 18.5 mm
#: pads): the pad centre (the TCP) lies this far behind the fingertips.
PAD_HALF_LENGTH_M = 0.00925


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

    pad_half_length_m: float = PAD_HALF_LENGTH_M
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
    G = len(P)
    n_coll = np.zeros(G, dtype=np.int64)
    n_between = np.zeros(G, dtype=np.int64)
    below = np.zeros(G, dtype=bool)
    if G == 0:
        return CollisionResult(below.copy(), n_coll, n_between, below.copy())
    if len(pts):
        n_coll, n_between = _count_points_in_hand(P, R, W, pts, hand)
    if table_height_m is not None:
        corners = _box_corners(_hand_boxes(hand, W))  # (G, 32, 3) in the gripper frame
        z = np.einsum("gk,gck->gc", R[:, 2, :], corners) + P[:, None, 2]
        below = np.min(z, axis=1) < table_height_m + table_clearance_m
    collides = (n_coll > max_points_in_collision) | below
    return CollisionResult(collides, n_coll, n_between, n_between < min_points_between_fingers)


@dataclass(frozen=True)
class BackoffResult:
    """Outcome of :func:`deepest_free_backoff`, each of shape (G,).

    Attributes:
        free: A collision-free, non-empty TCP was found.
        backoff_m: The offset back along the approach of that TCP (0 where not free) [m].
        collides: At the last offset tried, the hand still collides.
        empty: At the last offset tried, the grasp is collision-free but empty.
    """

    free: np.ndarray
    backoff_m: np.ndarray
    collides: np.ndarray
    empty: np.ndarray


def deepest_free_backoff(
    positions_world_m: np.ndarray,
    rotations_world: np.ndarray,
    widths_m: np.ndarray,
    points_world_m: np.ndarray,
    backoffs_m: tuple[float, ...] = (0.0, 0.01, 0.02),
    **check_kwargs,
) -> BackoffResult:
    """For every grasp, the first offset in ``backoffs_m`` at which :func:`check_grasps` passes.

    The TCP moves back along the approach (the gripper x axis) by each offset in turn; a grasp
    is free at the first offset where the hand neither collides (points, table) nor closes on
    fewer than ``min_points_between_fingers`` points. This rescues grasps that dip into the
    table or touch a tall neighbour with the palm while the pads still hold the object.

    Args:
        positions_world_m, rotations_world, widths_m, points_world_m: As for
            :func:`check_grasps`.
        backoffs_m: Offsets tried in order, usually increasing from 0 [m].
        **check_kwargs: Passed on to :func:`check_grasps`.
    """
    P = np.asarray(positions_world_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations_world, dtype=float).reshape(-1, 3, 3)
    W = np.broadcast_to(np.asarray(widths_m, dtype=float), (len(P),))
    if not len(backoffs_m):
        raise ValueError("backoffs_m: expected at least one offset")
    free = np.zeros(len(P), dtype=bool)
    backoff = np.zeros(len(P))
    collides = np.zeros(len(P), dtype=bool)
    empty = np.zeros(len(P), dtype=bool)
    for s in backoffs_m:
        todo = np.flatnonzero(~free)
        if not len(todo):
            break
        res = check_grasps(P[todo] - s * R[todo, :, 0], R[todo], W[todo], points_world_m, **check_kwargs)
        ok = ~res.collides & ~res.empty
        free[todo[ok]] = True
        backoff[todo[ok]] = s
        collides[todo] = res.collides
        empty[todo] = ~res.collides & res.empty
    return BackoffResult(free, backoff, collides & ~free, empty & ~free)


def _count_points_in_hand(
    P: np.ndarray, R: np.ndarray, W: np.ndarray, pts: np.ndarray, hand: HandGeometry, max_pairs: int = 2_000_000
) -> tuple[np.ndarray, np.ndarray]:
    """Points inside the hand boxes (a point in two boxes counts once) and between the pads.

    Dense and vectorised: every point is moved into every grasp frame (torch, float32, in
    chunks of at most ``max_pairs`` grasp-point pairs), then tested against the boxes of
    :meth:`HandGeometry.boxes` with the same inclusive bounds; the closing region is the finger
    box moved between the fingers, strictly inside ``|y| < w / 2``.

    Returns:
        ``(points_in_collision, points_between_fingers)``, each (G,) int64.
    """
    import torch

    (finger_lo, finger_hi), _, (palm_lo, palm_hi), (wrist_lo, wrist_hi) = hand.boxes(0.0)
    base, tip, h, t = finger_lo[0], finger_hi[0], finger_hi[2], finger_hi[1]  # left finger at zero opening
    pts_t = torch.from_numpy(np.ascontiguousarray(pts, dtype=np.float32))
    n_coll = np.zeros(len(P), dtype=np.int64)
    n_between = np.zeros(len(P), dtype=np.int64)
    chunk = max(1, max_pairs // len(pts))
    with torch.no_grad():
        for s in range(0, len(P), chunk):
            Rg = torch.from_numpy(np.ascontiguousarray(R[s : s + chunk], dtype=np.float32))
            Pg = torch.from_numpy(np.ascontiguousarray(P[s : s + chunk], dtype=np.float32))
            half_w = torch.from_numpy(np.ascontiguousarray(W[s : s + chunk] / 2, dtype=np.float32))[:, None]
            q = torch.einsum("nk,gkj->gnj", pts_t, Rg) - torch.einsum("gk,gkj->gj", Pg, Rg)[:, None]
            qx, ay, az = q[..., 0], q[..., 1].abs(), q[..., 2].abs()
            finger_slab = (qx >= base) & (qx <= tip) & (az <= h)
            fingers = finger_slab & (ay >= half_w) & (ay <= half_w + t)
            palm = (qx >= palm_lo[0]) & (qx <= palm_hi[0]) & (ay <= palm_hi[1]) & (az <= palm_hi[2])
            wrist = (qx >= wrist_lo[0]) & (qx <= wrist_hi[0]) & (ay <= wrist_hi[1]) & (az <= wrist_hi[2])
            n_coll[s : s + chunk] = (fingers | palm | wrist).sum(dim=1).numpy()
            n_between[s : s + chunk] = (finger_slab & (ay < half_w)).sum(dim=1).numpy()
    return n_coll, n_between


def _hand_boxes(hand: HandGeometry, widths_m: np.ndarray) -> np.ndarray:
    """(G, 4, 2, 3) :meth:`HandGeometry.boxes` for every opening, without a loop over grasps.

    Only the two finger boxes depend on the opening: they move out by half of it along y.
    """
    boxes = np.repeat(hand.boxes(0.0)[None], len(widths_m), axis=0)
    half = np.asarray(widths_m, dtype=float)[:, None] / 2
    boxes[:, 0, :, 1] += half
    boxes[:, 1, :, 1] -= half
    return boxes


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(G, 4, 2, 3) box bounds -> (G, 32, 3) corners."""
    sel = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # (8, 3)
    x = boxes[:, :, sel[:, 0], 0]
    y = boxes[:, :, sel[:, 1], 1]
    z = boxes[:, :, sel[:, 2], 2]
    return np.stack([x, y, z], axis=-1).reshape(len(boxes), -1, 3)
