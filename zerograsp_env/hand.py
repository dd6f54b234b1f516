"""Box model of the simulated Panda hand, and its collision check against points and the table.

Gripper frame (GraspNet convention, origin at the TCP ``panda_hand_tcp``, the centre between
the finger pads): x = approach, y = closing direction (towards the left finger
``panda_leftfinger``), z = x × y. The hand is six axis-aligned boxes in that frame (named in
:data:`HAND_BOX_NAMES`, in the order of :meth:`HandGeometry.boxes`), each the bounding box
(rounded outwards to 0.1 mm) of part of the MuJoCo collision geometry of the robot built by
:func:`zerograsp_env.robot.build_robot_spec` (``tests/test_hand.py`` measures the compiled model
and checks that every collision vertex lies inside its body's boxes and every box face touches
the geometry it bounds within 2 mm):

* per finger (``panda_leftfinger`` / ``panda_rightfinger``, four URDF boxes each) two boxes, both
  moving with the opening ``w`` (the pads' inner faces lie at ``|y| = w/2``):

  - the pad (the rubber fingertip box, exact): ``x in [pad_centre - pad_half_length,
    fingertip]``, ``|y| in [w/2, w/2 + pad_thickness]`` (15.2 mm), ``|z| <= pad_height / 2``;
  - the finger body (bounding box of the screw mount, carriage sledge and diagonal bar):
    ``x in [finger_base, finger_body_front]``, ``|y| in [w/2 + finger_body_inset,
    w/2 + finger_thickness]`` (2.4 to 26 mm), ``|z| <= finger_height / 2``. The diagonal bar
    runs from the screw mount (outer, back) to the pad (inner, front), so this box is still up
    to 11 mm larger than the finger in its front outer corner, behind the pad;

  the fingertips (the pads' front faces) are at ``fingertip`` = 9.5 mm, the front 14.2 mm of
  the finger (to ``finger_body_front``) is the pad alone;
* the palm: the ``panda_hand`` collision mesh (its back part surrounds the flange, its front
  face lies ahead of the finger base: the finger sledges run inside it);
* the wrist: the ``panda_link7`` collision mesh (joint-7 housing and flange; ``panda_link8`` has
  no geometry), rigid with the hand. Its cable housing bulges towards +y (the left finger), so
  the box is not centred on the approach axis. ``panda_link6`` and the links before it turn
  about the approach axis with joint 7 and are not part of the hand model.

Neither the palm nor the wrist is symmetric under the finger swap ``diag(1, -1, -1)``: a grasp
and its finger-swapped twin are different hand poses for this model.

A grasp collides when more than ``max_points_in_collision`` points fall inside a box or any box
corner dips below the table plane. Points inside the closing region
(:meth:`HandGeometry.closing_region`: the slab between the fingers, ``x`` over the finger length,
``|z| <= finger_height / 2``, strictly inside ``|y| < w/2``) are counted separately: fewer than
``min_points_between_fingers`` means an empty grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "HAND_BOX_NAMES",
    "HAND_BOX_SIDES",
    "MAX_OPENING_M",
    "PAD_HALF_LENGTH_M",
    "PAD_CENTRE_M",
    "BackoffResult",
    "CollisionResult",
    "HandGeometry",
    "check_grasps",
    "deepest_free_backoff",
]

#: Widest finger opening of the Franka Hand [m] (the distance between the two pads; the finger
#: joints travel 0 to 0.04 m each).
MAX_OPENING_M = 0.08
#: Half the length of the Panda's rubber finger pads along the approach [m] (URDF pad box:
#: 18.5 mm long): the pad centre lies this far behind the fingertips. The GraspNet conversions
#: (:mod:`zerograsp_env.grasp`) take the TCP as the pad centre, i.e. the fingertips at
#: ``TCP + PAD_HALF_LENGTH_M * approach``; the simulated pads sit :data:`PAD_CENTRE_M` further.
PAD_HALF_LENGTH_M = 0.00925
#: Approach coordinate of the pad centre in the gripper frame [m]. The URDF puts the pad centre
#: 0.25 mm ahead of ``panda_hand_tcp`` (pad centre at 0.0584 + 0.04525 = 0.10365 m on the hand's
#: z axis, TCP at 0.1034 m), so the simulated fingertips reach
#: ``PAD_CENTRE_M + PAD_HALF_LENGTH_M`` = 9.5 mm beyond the TCP.
PAD_CENTRE_M = 0.00025
#: Names of the boxes of :meth:`HandGeometry.boxes`, in its order (L = the left finger, +y).
HAND_BOX_NAMES = ("pad L", "pad R", "finger body L", "finger body R", "palm", "wrist")
#: Per box of :meth:`HandGeometry.boxes`, the side whose finger carries it: ``+1`` (left finger:
#: moves by ``+w/2`` along y with the opening ``w``), ``-1`` (right finger: ``-w/2``) or ``0``
#: (rigid with the hand). Each right-finger box is the mirror image (``y -> -y``) of the
#: left-finger box before it.
HAND_BOX_SIDES = (1, -1, 1, -1, 0, 0)


@dataclass(frozen=True)
class HandGeometry:
    """Box model of the simulated Franka Hand [m], in the gripper frame at the TCP.

    The defaults are the measured bounding boxes of the MuJoCo collision geometry (see the
    module docstring); a different hand (or a test's "ghost" hand) overrides them.

    Attributes:
        pad_half_length_m: Half the pad length along the approach (9.25 mm).
        pad_centre_m: Approach coordinate of the pad centre (0.25 mm: the URDF's pads sit that
            far ahead of the TCP); the fingertips are at :attr:`fingertip_m` =
            ``pad_centre_m + pad_half_length_m`` (9.5 mm).
        pad_height_m: Pad box size along the gripper z axis, centred (17.5 mm; the contact
            surface).
        pad_thickness_m: Pad box size along the closing direction, from the pad face at
            ``|y| = w/2`` outwards (15.2 mm).
        finger_length_m: Finger length along the approach, fingertip to the bottom of the
            carriage sledge (54.2 mm; the finger base, the finger body box's back face, is at
            :attr:`finger_base_m`): the pad and finger body boxes together span it, and so does
            the closing region.
        finger_thickness_m: Finger size along the closing direction, pad face to the outer face
            of the screw mount (26 mm): the finger body box's outer face lies at
            ``|y| = w/2 + finger_thickness_m``. The pad box is only ``pad_thickness_m`` thick.
        finger_height_m: Finger body box size along the gripper z axis, centred (22 mm: the
            screw mount and sledge; the pad is ``pad_height_m``), and the height of the closing
            region.
        finger_body_front_m: Approach coordinate of the finger body box's front face (-4.7 mm:
            the front end of the diagonal bar; ahead of it the finger is the pad alone).
        finger_body_inset_m: Distance of the finger body box's inner face from the pad face,
            outwards (2.4 mm: the carriage sledge's inner face), i.e. that face lies at
            ``|y| = w/2 + finger_body_inset_m``.
        palm_front_m: Approach coordinate of the palm box's front face (-37.4 mm: 7.3 mm ahead
            of the finger base).
        palm_depth_m: Palm box size along the approach (92 mm, reaching 26 mm behind the
            flange, around the wrist).
        palm_width_m: Palm box size along the closing direction (204.5 mm).
        palm_centre_y_m: Closing coordinate of the palm box's centre (-1.75 mm).
        palm_height_m: Palm box size along the gripper z axis, centred (63.4 mm).
        wrist_front_m: Approach coordinate of the wrist box's front face (the flange, -103.5 mm).
        wrist_length_m: Wrist box size along the approach (55 mm).
        wrist_half_width_m: Half the wrist box size along the closing direction (70.95 mm).
        wrist_centre_y_m: Closing coordinate of the wrist box's centre (+17.05 mm: the cable
            housing of link 7 bulges towards the left finger).
        wrist_half_height_m: Half the wrist box size along the gripper z axis, centred (43.9 mm).
    """

    pad_half_length_m: float = PAD_HALF_LENGTH_M
    pad_centre_m: float = PAD_CENTRE_M
    pad_height_m: float = 0.0175
    pad_thickness_m: float = 0.0152
    finger_length_m: float = 0.0542
    finger_thickness_m: float = 0.026
    finger_height_m: float = 0.022
    finger_body_front_m: float = -0.0047
    finger_body_inset_m: float = 0.0024
    palm_front_m: float = -0.0374
    palm_depth_m: float = 0.092
    palm_width_m: float = 0.2045
    palm_centre_y_m: float = -0.00175
    palm_height_m: float = 0.0634
    wrist_front_m: float = -0.1035
    wrist_length_m: float = 0.055
    wrist_half_width_m: float = 0.07095
    wrist_centre_y_m: float = 0.01705
    wrist_half_height_m: float = 0.0439

    @property
    def fingertip_m(self) -> float:
        """Approach coordinate of the fingertips (the pads' front faces) [m]."""
        return self.pad_centre_m + self.pad_half_length_m

    @property
    def finger_base_m(self) -> float:
        """Approach coordinate of the finger's back end (the finger body box's back face) [m]."""
        return self.fingertip_m - self.finger_length_m

    def boxes(self, width_m: float) -> np.ndarray:
        """(6, 2, 3) [min, max] corners of the hand's boxes in the gripper frame at opening ``width_m``.

        In the order of :data:`HAND_BOX_NAMES`: pad L (+y), pad R, finger body L, finger body R,
        palm, wrist; :data:`HAND_BOX_SIDES` says which finger carries each box.
        """
        w = width_m / 2
        pad_x = (self.pad_centre_m - self.pad_half_length_m, self.fingertip_m)
        pad_y = (w, w + self.pad_thickness_m)
        pad_z = self.pad_height_m / 2
        body_x = (self.finger_base_m, self.finger_body_front_m)
        body_y = (w + self.finger_body_inset_m, w + self.finger_thickness_m)
        body_z = self.finger_height_m / 2
        py, pw, ph = self.palm_centre_y_m, self.palm_width_m / 2, self.palm_height_m / 2
        wy, ww, wh = self.wrist_centre_y_m, self.wrist_half_width_m, self.wrist_half_height_m
        return np.array(
            [
                [[pad_x[0], pad_y[0], -pad_z], [pad_x[1], pad_y[1], pad_z]],
                [[pad_x[0], -pad_y[1], -pad_z], [pad_x[1], -pad_y[0], pad_z]],
                [[body_x[0], body_y[0], -body_z], [body_x[1], body_y[1], body_z]],
                [[body_x[0], -body_y[1], -body_z], [body_x[1], -body_y[0], body_z]],
                [[self.palm_front_m - self.palm_depth_m, py - pw, -ph], [self.palm_front_m, py + pw, ph]],
                [[self.wrist_front_m - self.wrist_length_m, wy - ww, -wh], [self.wrist_front_m, wy + ww, wh]],
            ]
        )

    def closing_region(self, width_m: float) -> np.ndarray:
        """(2, 3) [min, max] corners of the closing region at opening ``width_m``.

        The slab between the fingers: ``x`` over the finger length (:attr:`finger_base_m` to
        :attr:`fingertip_m`), ``|z| <= finger_height_m / 2``, ``|y| <= w/2``; a point lies in
        the region only strictly inside ``|y| < w/2`` (not on the pad faces).
        """
        w, h = width_m / 2, self.finger_height_m / 2
        return np.array([[self.finger_base_m, -w, -h], [self.fingertip_m, w, h]])


@dataclass(frozen=True)
class CollisionResult:
    """Per-grasp outcome, each of shape (G,).

    Attributes:
        collides: The hand boxes hold too many points or one dips below the table.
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
    res = _check_offsets(positions_world_m, rotations_world, widths_m, points_world_m, (0.0,), hand, table_height_m,
                         table_clearance_m, max_points_in_collision, min_points_between_fingers)
    return CollisionResult(*(x[:, 0] for x in res))


def _check_offsets(positions_world_m, rotations_world, widths_m, points_world_m, backoffs_m, hand=HandGeometry(),
                   table_height_m=0.0, table_clearance_m=0.003, max_points_in_collision=0, min_points_between_fingers=10
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`check_grasps` with every TCP moved back along its approach by each of the S
    ``backoffs_m`` [m]: ``(collides, points_in_collision, points_between_fingers, empty)``,
    each (G, S)."""
    P = np.asarray(positions_world_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations_world, dtype=float).reshape(-1, 3, 3)
    W = np.broadcast_to(np.asarray(widths_m, dtype=float), (len(P),))
    pts = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
    offsets = np.asarray(backoffs_m, dtype=float).reshape(-1)
    if len(R) != len(P):
        raise ValueError(f"rotations: expected ({len(P)}, 3, 3), found {np.shape(rotations_world)}")
    shape = (len(P), len(offsets))
    n_coll = np.zeros(shape, dtype=np.int64)
    n_between = np.zeros(shape, dtype=np.int64)
    below = np.zeros(shape, dtype=bool)
    if len(P) and len(pts):
        n_coll, n_between = _count_points_in_hand(P, R, W, pts, hand, offsets)
    if len(P) and table_height_m is not None:
        corners = _box_corners(_hand_boxes(hand, W))  # (G, 8 B, 3) in the gripper frame
        z = np.einsum("gk,gck->gc", R[:, 2, :], corners) + P[:, None, 2]  # (G, 8 B) at offset 0
        below = np.min(z, axis=1)[:, None] - offsets[None] * R[:, 2, 0][:, None] < table_height_m + table_clearance_m
    collides = (n_coll > max_points_in_collision) | below
    return collides, n_coll, n_between, n_between < min_points_between_fingers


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
    collides_s, _, _, empty_s = _check_offsets(P, R, W, points_world_m, backoffs_m, **check_kwargs)  # (G, S)
    ok = ~collides_s & ~empty_s
    free = ok.any(axis=1)
    first = np.argmax(ok, axis=1)  # the first free offset (0 where none)
    backoff = np.where(free, np.asarray(backoffs_m, dtype=float)[first], 0.0)
    collides, empty = collides_s[:, -1], ~collides_s[:, -1] & empty_s[:, -1]  # at the last offset tried
    return BackoffResult(free, backoff, collides & ~free, empty & ~free)


def _count_points_in_hand(
    P: np.ndarray, R: np.ndarray, W: np.ndarray, pts: np.ndarray, hand: HandGeometry,
    backoffs_m: np.ndarray = np.zeros(1), max_pairs: int = 500_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Points inside the hand boxes (a point in two boxes counts once) and between the pads,
    with the TCP moved back along the approach by each of the S ``backoffs_m`` [m].

    Dense and vectorised: every point is moved into every grasp frame (torch, float32, in
    chunks of at most ``max_pairs`` grasp-point pairs), then tested against the boxes of
    :meth:`HandGeometry.boxes` with the same inclusive bounds (each right-finger box is the
    mirror image of a left-finger box across the approach axis, so one test on ``|y|`` covers
    both; palm and wrist need not be centred); the closing region is
    :meth:`HandGeometry.closing_region`, strictly inside ``|y| < w / 2``.

    A broad phase first keeps the grasp-point pairs inside the envelope of every box and the
    closing region over all offsets; only those get the exact tests. Every point is moved into
    a grasp frame once for all offsets (a back-off of s adds s to its x).

    Returns:
        ``(points_in_collision, points_between_fingers)``, each (G, S) int64.
    """
    import torch

    boxes = hand.boxes(0.0)
    sides = np.asarray(HAND_BOX_SIDES)
    if len(boxes) != len(sides):
        raise ValueError(f"hand.boxes: expected {len(sides)} boxes, found {len(boxes)}")
    left, right, rigid = boxes[sides > 0], boxes[sides < 0], boxes[sides == 0]
    mirror = left.copy()
    mirror[:, :, 1] = -left[:, ::-1, 1]  # y -> -y swaps the min and max faces
    if not np.array_equal(right, mirror):
        raise ValueError("hand.boxes: the right-finger boxes are not the mirror images of the left ones")
    (base, _, h_lo), (tip, _, h) = hand.closing_region(0.0)
    # Broad phase: the envelope of every box and the closing region in the gripper frame (|y|
    # up to the widest opening's finger boxes); only points inside it get the exact tests.
    every = np.concatenate([boxes, [[[base, 0.0, h_lo], [tip, 0.0, h]]]])
    (x_lo, _, z_lo), (x_hi, _, z_hi) = every[:, 0].min(0), every[:, 1].max(0)
    y_hi = max(float(np.max(W)) / 2 + float(left[:, 1, 1].max()), float(np.abs(rigid[:, :, 1]).max()), float(np.max(W)) / 2)
    offsets = np.asarray(backoffs_m, dtype=np.float32).reshape(-1)
    x_lo, x_hi = x_lo - float(offsets.max()), x_hi - float(offsets.min())
    pts_t = torch.from_numpy(np.ascontiguousarray(pts, dtype=np.float32))
    n_coll = np.zeros((len(P), len(offsets)), dtype=np.int64)
    n_between = np.zeros((len(P), len(offsets)), dtype=np.int64)
    chunk = max(1, max_pairs // len(pts))
    with torch.no_grad():
        for s in range(0, len(P), chunk):
            Rg = torch.from_numpy(np.ascontiguousarray(R[s : s + chunk], dtype=np.float32))
            Pg = torch.from_numpy(np.ascontiguousarray(P[s : s + chunk], dtype=np.float32))
            half_w_g = torch.from_numpy(np.ascontiguousarray(W[s : s + chunk] / 2, dtype=np.float32))
            q = torch.einsum("nk,gkj->gnj", pts_t, Rg) - torch.einsum("gk,gkj->gj", Pg, Rg)[:, None]
            near = ((q[..., 0] >= x_lo) & (q[..., 0] <= x_hi) & (q[..., 2] >= z_lo) & (q[..., 2] <= z_hi)
                    & (q[..., 1].abs() <= y_hi))
            g, n = near.nonzero(as_tuple=True)
            qn, half_w = q[g, n], half_w_g[g]  # (M, 3), (M,)
            qy, qz, ay = qn[:, 1], qn[:, 2], qn[:, 1].abs()
            # the y / z part of every box test does not depend on the back-off: once per chunk
            boxes_yz = [((x0, x1), (qz >= z0) & (qz <= z1) & (ay >= half_w + y0) & (ay <= half_w + y1))
                        for (x0, y0, z0), (x1, y1, z1) in left.tolist()]  # each with its mirror image
            boxes_yz += [((x0, x1), (qy >= y0) & (qy <= y1) & (qz >= z0) & (qz <= z1))
                         for (x0, y0, z0), (x1, y1, z1) in rigid.tolist()]
            slab_yz = (qz >= h_lo) & (qz <= h) & (ay < half_w)
            for k, off in enumerate(offsets.tolist()):
                qx = qn[:, 0] + off
                inside = torch.zeros(qx.shape, dtype=torch.bool)
                for (x0, x1), yz in boxes_yz:
                    inside |= yz & (qx >= x0) & (qx <= x1)
                slab = slab_yz & (qx >= base) & (qx <= tip)
                n_coll[s : s + chunk, k] = torch.bincount(g[inside], minlength=len(Rg)).numpy()
                n_between[s : s + chunk, k] = torch.bincount(g[slab], minlength=len(Rg)).numpy()
    return n_coll, n_between


def _hand_boxes(hand: HandGeometry, widths_m: np.ndarray) -> np.ndarray:
    """(G, B, 2, 3) :meth:`HandGeometry.boxes` for every opening, without a loop over grasps.

    Only the finger boxes depend on the opening: each moves out by half of it along y, on the
    side of :data:`HAND_BOX_SIDES`.
    """
    boxes = np.repeat(hand.boxes(0.0)[None], len(widths_m), axis=0)
    half = np.asarray(widths_m, dtype=float) / 2
    boxes[..., 1] += np.asarray(HAND_BOX_SIDES, dtype=float)[None, :, None] * half[:, None, None]
    return boxes


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(G, B, 2, 3) box bounds -> (G, 8 B, 3) corners."""
    sel = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # (8, 3)
    x = boxes[:, :, sel[:, 0], 0]
    y = boxes[:, :, sel[:, 1], 1]
    z = boxes[:, :, sel[:, 2], 2]
    return np.stack([x, y, z], axis=-1).reshape(len(boxes), -1, 3)
