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
    "pad_overlap_m",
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


def pad_overlap_m(
    positions_world_m: np.ndarray,
    rotations_world: np.ndarray,
    widths_m: np.ndarray,
    points_world_m: np.ndarray,
    hand: HandGeometry = HandGeometry(),
    max_pairs: int = 262_144,
) -> np.ndarray:
    """How far one object reaches between the fingers, from the fingertips back [m], per grasp.

    The object's points lying in a grasp's closing region (:meth:`HandGeometry.closing_region`
    at its width: ``finger_base <= x <= fingertip``, ``|z| <= finger_height / 2``, ``|y| < w/2``)
    give the overlap ``fingertip - min(x)``: how much of the pads' length along the approach
    the object fills (0 where no point lies between the fingers, at most ``finger_length``).
    A grasp with only the pads' tips on the object (a lid's rim, a flat object, a TCP backed off
    from the table) holds a few millimetres of it.

    Args:
        positions_world_m: (G, 3) TCP positions [m].
        rotations_world: (G, 3, 3) gripper frames (columns approach, closing, normal).
        widths_m: (G,) finger openings [m].
        points_world_m: (N, 3) points of the object [m], same frame.
        hand: Box model of the hand.
        max_pairs: Grasp-point pairs held in memory at once.

    Returns:
        (G,) float64 overlaps [m].
    """
    P = np.asarray(positions_world_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations_world, dtype=float).reshape(-1, 3, 3)
    W = np.broadcast_to(np.asarray(widths_m, dtype=float), (len(P),))
    pts = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
    if len(R) != len(P):
        raise ValueError(f"rotations: expected ({len(P)}, 3, 3), found {np.shape(rotations_world)}")
    out = np.zeros(len(P))
    if not len(P) or not len(pts):
        return out
    (base, _, h_lo), (tip, _, h_hi) = hand.closing_region(0.0)
    chunk = max(1, max_pairs // len(pts))
    for s in range(0, len(P), chunk):
        Rg, tcp = R[s : s + chunk], np.einsum("gk,gkj->gj", P[s : s + chunk], R[s : s + chunk])
        # (N, g) gripper coordinates per axis (einsum, not BLAS: a product over 3 is faster without it)
        x, y, z = (np.einsum("nk,gk->ng", pts, Rg[:, :, j]) - tcp[:, j] for j in range(3))
        inside = (x >= base) & (x <= tip) & (z >= h_lo) & (z <= h_hi) & (np.abs(y) < W[s : s + chunk] / 2)
        x_min = np.where(inside, x, np.inf).min(axis=0)
        out[s : s + chunk] = np.where(np.isfinite(x_min), tip - x_min, 0.0)
    return out


def _count_points_in_hand(
    P: np.ndarray, R: np.ndarray, W: np.ndarray, pts: np.ndarray, hand: HandGeometry,
    backoffs_m: np.ndarray = np.zeros(1), max_pairs: int = 131_072,
) -> tuple[np.ndarray, np.ndarray]:
    """Points inside the hand boxes (a point in two boxes counts once) and between the pads,
    with the TCP moved back along the approach by each of the S ``backoffs_m`` [m].

    The boxes are those of :meth:`HandGeometry.boxes`, with inclusive bounds (each right-finger
    box is the mirror image of a left-finger box across the approach axis, so one test on
    ``|y|`` covers both; palm and wrist need not be centred); the closing region is
    :meth:`HandGeometry.closing_region`, strictly inside ``|y| < w / 2``. A back-off of s adds s
    to a point's gripper x, so the box ``x0 <= x <= x1`` holds it at offset s when
    ``x0 - s <= x <= x1 - s``.

    Two phases, in chunks of at most ``max_pairs`` grasp-point pairs (numpy only, no BLAS):

    * broad phase, every pair: the points in each grasp's frame in float32, kept if inside the
      envelope of the finger boxes and the closing region or the envelope of palm and wrist,
      over all offsets (widened by far more than float32's rounding);
    * exact phase, the pairs kept: gripper coordinates in float64, ``(p - P) @ R``; the y / z
      tests (independent of the offset) give each pair a bit pattern (one bit per box, one for
      the closing region), its x a bin among the sorted thresholds ``x0 - s`` and
      ``nextafter(x1 - s, inf)`` of every box and offset (one ``searchsorted``); a table of
      (pattern, bin) then says at which offsets the pair is in a box / between the fingers,
      and the per-grasp counts are histograms of (pattern, bin) times that table.

    Returns:
        ``(points_in_collision, points_between_fingers)``, each (G, S) int64.
    """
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
    offsets = np.asarray(backoffs_m, dtype=float).reshape(-1)
    S, N = len(offsets), len(pts)
    n_coll = np.zeros((len(P), S), dtype=np.int64)
    n_between = np.zeros((len(P), S), dtype=np.int64)
    if not len(P) or not N or not S:
        return n_coll, n_between
    half_w = np.asarray(W, dtype=float) / 2

    # Exact x tests: bin i = #{thresholds <= x}; x >= t holds iff i > #{thresholds < t}.
    yz_boxes = np.concatenate([left, rigid])  # (B, 2, 3): the y / z tests, one bit each
    B = len(yz_boxes)
    x_ranges = np.concatenate([yz_boxes[:, :, 0], [[base, tip]]])  # (B + 1, 2), the closing region last
    lo_t = x_ranges[:, :1] - offsets  # (B + 1, S): in the box at offset k iff lo_t <= x < hi_t
    hi_t = np.nextafter(x_ranges[:, 1:] - offsets, np.inf)
    thresholds = np.unique(np.concatenate([lo_t.ravel(), hi_t.ravel()]))
    n_bins = len(thresholds) + 1
    bins = np.arange(n_bins)[:, None, None]
    in_x = (bins > np.searchsorted(thresholds, lo_t)) & (bins <= np.searchsorted(thresholds, hi_t))  # (bin, B + 1, S)
    patterns = (np.arange(2**B)[:, None] >> np.arange(B)) & 1  # (2^B, B)
    coll_table = np.einsum("pb,ibs->pis", patterns, in_x[:, :B].astype(np.int64)) > 0  # in any box of the pattern
    coll_table = coll_table.reshape(-1, S).astype(np.int64)  # row pattern * n_bins + bin
    between_table = np.concatenate([np.zeros((n_bins, S)), in_x[:, B]]).astype(np.int64)  # row slab * n_bins + bin

    # Broad phase: two envelopes in the gripper frame over all offsets (|y| up to the widest
    # opening's finger boxes), in coordinates centred on the grasps to keep float32 accurate.
    every_offset = np.array([offsets.max(), 0.0, 0.0]), np.array([offsets.min(), 0.0, 0.0])
    f_lo = np.minimum(left[:, 0].min(0), [base, 0.0, h_lo]) - every_offset[0]
    f_hi = np.maximum(left[:, 1].max(0), [tip, 0.0, h]) - every_offset[1]
    f_hi[1] = float(half_w.max()) + max(float(left[:, 1, 1].max()), 0.0)
    f_lo[1] = -f_hi[1]
    r_lo, r_hi = rigid[:, 0].min(0) - every_offset[0], rigid[:, 1].max(0) - every_offset[1]
    origin = P.mean(axis=0)
    reach = float(np.abs(P - origin).max()) + float(np.abs([f_lo, f_hi, r_lo, r_hi]).max())
    margin = 1e-6 + 32 * float(np.finfo(np.float32).eps) * reach  # [m] >> float32 rounding near the hand
    envelopes = ((f_lo - margin, f_hi + margin), (r_lo - margin, r_hi + margin))
    pts_t = np.ascontiguousarray(pts.T, dtype=float)  # (3, N)
    pts32_t = (pts_t - origin[:, None]).astype(np.float32)
    chunk = max(1, min(len(P), max_pairs // N))
    q_buf = np.empty(3 * chunk * N, dtype=np.float32)
    near_buf, env_buf = np.empty(chunk * N, dtype=bool), np.empty(chunk * N, dtype=bool)
    for s in range(0, len(P), chunk):
        Rg, Pg, hw = R[s : s + chunk], P[s : s + chunk], half_w[s : s + chunk]
        G = len(Rg)
        axes = np.ascontiguousarray(Rg.transpose(2, 0, 1).reshape(3 * G, 3), dtype=np.float32)  # row (j, g): R[g, :, j]
        q = np.einsum("ak,kn->an", axes, pts32_t, out=q_buf[: 3 * G * N].reshape(3 * G, N)).reshape(3, G, N)
        tcp = np.einsum("gk,gkj->jg", Pg - origin, Rg)  # (3, G) the TCPs in these coordinates
        near = near_buf[: G * N].reshape(G, N)
        for (lo, hi), out in zip(envelopes, (near, env_buf[: G * N].reshape(G, N))):
            lo = (tcp + lo[:, None]).astype(np.float32)[..., None]
            hi = (tcp + hi[:, None]).astype(np.float32)[..., None]
            np.greater_equal(q[0], lo[0], out=out)
            out &= q[0] <= hi[0]
            for j in (1, 2):
                out &= q[j] >= lo[j]
                out &= q[j] <= hi[j]
            if out is not near:
                near |= out
        pair = np.flatnonzero(near)  # grasp by grasp: g * N + n
        if not len(pair):
            continue
        per_grasp = np.diff(np.searchsorted(pair, np.arange(G + 1) * N))
        g = np.repeat(np.arange(G), per_grasp)

        # Exact phase on the pairs kept.
        d = np.take(pts_t, pair - g * N, axis=1) - np.repeat(Pg.T, per_grasp, axis=1)  # (3, M)
        Rm = np.repeat(Rg.reshape(G, 9).T, per_grasp, axis=1)  # (9, M): row 3 k + j = R[g, k, j]
        qx, qy, qz = (d[0] * Rm[j] + d[1] * Rm[3 + j] + d[2] * Rm[6 + j] for j in range(3))
        ay, hwm = np.abs(qy), np.repeat(hw, per_grasp)
        pattern = np.zeros(len(pair), dtype=np.uint8)
        for b, ((_, y0, z0), (_, y1, z1)) in enumerate(yz_boxes.tolist()):
            yz = (ay >= hwm + y0) & (ay <= hwm + y1) if b < len(left) else (qy >= y0) & (qy <= y1)
            yz &= qz >= z0
            yz &= qz <= z1
            pattern |= yz.view(np.uint8) << b
        slab = (qz >= h_lo) & (qz <= h) & (ay < hwm)
        x_bin = np.searchsorted(thresholds, qx, side="right")
        key = g * len(coll_table) + pattern.astype(np.intp) * n_bins + x_bin
        hist = np.bincount(key, minlength=G * len(coll_table))
        n_coll[s : s + G] = hist.reshape(G, -1) @ coll_table
        hist = np.bincount(g * len(between_table) + slab * n_bins + x_bin, minlength=G * len(between_table))
        n_between[s : s + G] = hist.reshape(G, -1) @ between_table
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
