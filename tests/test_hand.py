"""The hand's box model is the simulated hand, and its collision check.

The model-based tests compile the robot of :func:`zerograsp_env.robot.build_robot_spec`, put the
fingers at an opening and read every collision vertex of the hand (mesh vertices, box corners)
in the gripper frame at the TCP: each lies inside its body's boxes, and each face of each box
touches the geometry it bounds within 2 mm.
"""

import mujoco
import numpy as np
import pytest

from zerograsp_env.grasp import R_GRIPPER_TCP
from zerograsp_env.hand import (
    HAND_BOX_NAMES,
    HAND_BOX_SIDES,
    MAX_OPENING_M,
    PAD_CENTRE_M,
    PAD_HALF_LENGTH_M,
    HandGeometry,
    check_grasps,
    pad_overlap_m,
)
from zerograsp_env.robot import ROBOT_COLLISION_GROUP, build_robot_spec
from zerograsp_env.robot_description import FINGER_JOINT_NAMES, HAND_FRAME, TCP_FRAME

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
OPENINGS_M = (0.02, 0.05, 0.08)
#: Boxes of :meth:`HandGeometry.boxes` holding each body's collision geometry: a finger's pad
#: geom is its pad box, its other geoms (screw mount, sledge, diagonal bar) its finger body box.
#: ``panda_link7`` and ``panda_link8`` are welded to the hand (joint 7 turns ``panda_link7``
#: against ``panda_link6``).
BOXES_OF_BODY = {
    "panda_leftfinger": (0, 2), "panda_rightfinger": (1, 3), HAND_FRAME: (4,), "panda_link7": (5,),
    "panda_link8": (5,),
}
BOX_NAMES = HAND_BOX_NAMES
INSIDE_TOL_M = 1e-4
TIGHT_TOL_M = 2e-3


@pytest.fixture(scope="module")
def robot():
    model = build_robot_spec().compile()
    return model, mujoco.MjData(model)


def _geom_vertices(model, g):
    """(N, 3) collision vertices of geom g in its own frame (mesh vertices or box corners)."""
    kind = model.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        first, count = model.mesh_vertadr[model.geom_dataid[g]], model.mesh_vertnum[model.geom_dataid[g]]
        return model.mesh_vert[first : first + count].astype(float)
    assert kind == mujoco.mjtGeom.mjGEOM_BOX, f"geom {g} ({model.geom(g).name!r}): type {kind} not handled"
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    return signs * model.geom_size[g]


def _subtree(model, root: str) -> set[int]:
    ids = {model.body(root).id}
    for b in range(model.nbody):  # bodies are numbered parents first
        if model.body_parentid[b] in ids:
            ids.add(b)
    return ids


def _gripper_vertices(model, data, g):
    """(N, 3) collision vertices of geom g in the gripper frame at the TCP (after kinematics)."""
    world = _geom_vertices(model, g) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
    tcp = data.body(TCP_FRAME)
    return (world - tcp.xpos) @ tcp.xmat.reshape(3, 3) @ R_GRIPPER_TCP.T


def _box_of_geom(model, g) -> int:
    """Index of the box of :meth:`HandGeometry.boxes` that bounds hand geom g."""
    name = model.body(model.geom_bodyid[g]).name
    assert name in BOXES_OF_BODY, f"collision geom on {name!r}, which no hand box models"
    boxes = BOXES_OF_BODY[name]
    if len(boxes) == 1:
        return boxes[0]
    pad, body = boxes
    return pad if model.geom(g).name == f"{name}_pad" else body


def hand_vertices(model, data, opening_m, arm_qpos=None):
    """Collision vertices of the hand at ``opening_m``, per box index, in the gripper frame [m]."""
    if arm_qpos is None:
        mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    else:
        data.qpos[:7] = arm_qpos
    for name in FINGER_JOINT_NAMES:
        data.qpos[model.joint(name).qposadr[0]] = opening_m / 2
    mujoco.mj_kinematics(model, data)
    hand_bodies = _subtree(model, "panda_link7")
    out = {k: [] for k in range(len(HAND_BOX_NAMES))}
    for g in range(model.ngeom):
        if model.geom_group[g] != ROBOT_COLLISION_GROUP or model.geom_bodyid[g] not in hand_bodies:
            continue
        out[_box_of_geom(model, g)].append(_gripper_vertices(model, data, g))
    assert all(out.values()), f"boxes bounding no geometry: {[BOX_NAMES[k] for k, v in out.items() if not v]}"
    return {k: np.vstack(v) for k, v in out.items()}


def test_the_boxes_are_named_and_the_fingers_move_with_the_opening():
    hand = HandGeometry()
    assert hand.boxes(0.05).shape == (len(HAND_BOX_NAMES), 2, 3) == (len(HAND_BOX_SIDES), 2, 3)
    shift = hand.boxes(0.05) - hand.boxes(0.03)
    np.testing.assert_allclose(shift[..., 1], np.repeat(np.array(HAND_BOX_SIDES)[:, None] * 0.01, 2, 1), atol=1e-12)
    np.testing.assert_allclose(shift[..., [0, 2]], 0.0, atol=1e-12)
    boxes = hand.boxes(0.05)
    for k in (0, 2):  # each right-finger box mirrors the left one
        mirror = boxes[k].copy()
        mirror[:, 1] = -boxes[k, ::-1, 1]
        np.testing.assert_allclose(boxes[k + 1], mirror, atol=1e-12)
    assert boxes[0, 0, 1] == pytest.approx(0.025) and boxes[1, 1, 1] == pytest.approx(-0.025)  # pad faces
    np.testing.assert_allclose(hand.closing_region(0.05), [[hand.finger_base_m, -0.025, -0.011],
                                                           [hand.fingertip_m, 0.025, 0.011]], atol=1e-12)


@pytest.fixture(scope="module")
def vertices(robot):
    return {w: hand_vertices(*robot, w) for w in OPENINGS_M}


@pytest.mark.parametrize("opening_m", OPENINGS_M)
def test_every_collision_vertex_lies_inside_its_bodys_boxes(vertices, opening_m):
    boxes = HandGeometry().boxes(opening_m)
    for body, ks in BOXES_OF_BODY.items():
        if body == "panda_link8":  # no collision geometry; link 7's box
            continue
        v = np.vstack([vertices[opening_m][k] for k in ks])
        out = np.min([np.maximum(boxes[k, 0] - v, v - boxes[k, 1]).max(axis=1) for k in ks], axis=0)  # (N,)
        assert out.max() <= INSIDE_TOL_M, (
            f"{body}: a vertex lies {out.max() * 1e3:.2f} mm outside {[BOX_NAMES[k] for k in ks]}"
        )


@pytest.mark.parametrize("opening_m", OPENINGS_M)
def test_every_box_face_touches_its_body(vertices, opening_m):
    """No box is larger than the geometry it bounds by more than 2 mm along any axis, either way."""
    boxes = HandGeometry().boxes(opening_m)
    for k, v in vertices[opening_m].items():
        lo, hi = boxes[k]
        slack = np.concatenate([v.min(axis=0) - lo, hi - v.max(axis=0)])  # (6,) face gaps
        assert slack.max() <= TIGHT_TOL_M, f"{BOX_NAMES[k]}: face gaps {np.round(slack * 1e3, 2)} mm"


def test_defaults_are_the_measured_boxes_rounded_outwards_to_a_tenth_of_a_millimetre(vertices):
    for w, per_box in vertices.items():
        boxes = HandGeometry().boxes(w)
        measured = np.array([[v.min(axis=0), v.max(axis=0)] for _, v in sorted(per_box.items())])
        np.testing.assert_allclose(boxes, measured, atol=1.0e-4 + 1e-9)


def test_the_hand_is_rigid_with_the_tcp(robot, vertices):
    """Hand, fingers, link 7 and link 8 do not move against the TCP with the arm's joints."""
    model, data = robot
    q = np.random.default_rng(5).uniform(model.jnt_range[:7, 0], model.jnt_range[:7, 1])
    moved = hand_vertices(model, data, 0.05, arm_qpos=q)
    for k, v in vertices[0.05].items():
        np.testing.assert_allclose(moved[k], v, atol=1e-9)


def test_pads_set_the_tcp_the_fingertips_and_the_opening(robot):
    model, data = robot
    hand = HandGeometry()
    w = 0.05
    hand_vertices(model, data, w)
    assert 2 * model.joint(FINGER_JOINT_NAMES[0]).range[1] == pytest.approx(MAX_OPENING_M)
    for finger, side in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
        corners = _gripper_vertices(model, data, model.geom(f"{finger}_pad").id)
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        assert (hi[0] - lo[0]) / 2 == pytest.approx(PAD_HALF_LENGTH_M, abs=1e-9)
        assert (hi[0] + lo[0]) / 2 == pytest.approx(PAD_CENTRE_M, abs=1e-9)  # 0.25 mm ahead of the TCP
        assert hi[0] == pytest.approx(hand.fingertip_m, abs=1e-9)
        assert hi[2] - lo[2] == pytest.approx(hand.pad_height_m, abs=1e-9)
        assert hi[1] - lo[1] == pytest.approx(hand.pad_thickness_m, abs=1e-9)
        inner = lo[1] if side > 0 else -hi[1]
        assert inner == pytest.approx(w / 2, abs=INSIDE_TOL_M)  # the pads' inner faces bound the opening


# ------------------------------------------------------------------ the collision check
def _cube_points(center, size, n=2000, seed=0):
    return np.random.default_rng(seed).uniform(-size / 2, size / 2, (n, 3)) + center


def test_free_grasp_around_a_cube_passes():
    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    res = check_grasps(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.07]), cube)
    assert not res.collides[0] and not res.empty[0]
    assert res.points_between_fingers[0] > 100 and res.points_in_collision[0] == 0


def test_grasp_through_an_obstacle_is_flagged():
    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    obstacle = _cube_points(np.array([0.5, 0.05, 0.03]), 0.02, seed=1)  # where the left finger goes
    res = check_grasps(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.07]), np.vstack([cube, obstacle]))
    assert res.collides[0] and res.points_in_collision[0] > 50


def test_too_narrow_opening_collides_with_the_target():
    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    res = check_grasps(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.03]), cube)
    assert res.collides[0]


def test_table_plane_and_empty_grasps():
    hand = HandGeometry()
    low = np.array([[0.5, 0.0, hand.fingertip_m - 0.001]])  # fingertips 1 mm into the table
    res = check_grasps(low, TOP_DOWN[None], np.array([0.05]), np.zeros((0, 3)))
    assert res.collides[0] and res.empty[0]
    high = low + [0, 0, 0.02]
    res = check_grasps(high, TOP_DOWN[None], np.array([0.05]), np.zeros((0, 3)))
    assert not res.collides[0] and res.empty[0]


@pytest.mark.parametrize("opening_m", (0.0, 0.03, MAX_OPENING_M))
def test_at_the_pad_the_hand_is_no_thicker_or_higher_than_the_pad(opening_m):
    """Ahead of the finger body only the pad collides: 15.2 mm thick, 17.5 mm high (+ 0.1 mm).

    The points sit on both fingers, in the gripper frame (grasp at the origin, identity frame),
    from the fingertip back to 4.5 mm behind the TCP, i.e. over the front 14 mm of the pad (the
    real finger is the pad alone to 4.72 mm behind the TCP, where the diagonal bar begins).
    """
    hand = HandGeometry()
    xs = hand.fingertip_m - np.array([0.0, 0.0005, 0.005, 0.010, 0.014])
    assert xs.min() > hand.finger_body_front_m, "the finger body box reaches over the pad"

    def hits(y_out, z):  # per point: collides, with y_out measured outwards from the pad face
        pts = np.array([[x, side * (opening_m / 2 + y_out), z] for x in xs for side in (1, -1)])
        return [check_grasps(np.zeros((1, 3)), np.eye(3)[None], np.array([opening_m]), p[None],
                             table_height_m=None, min_points_between_fingers=0).collides[0] for p in pts]

    assert all(hits(0.0150, 0.0)) and all(hits(0.0150, 0.0085)) and all(hits(0.0150, -0.0085))
    assert not any(hits(0.0155, 0.0))  # 0.3 mm outside the pad's outer face
    assert all(hits(0.001, 0.0085)) and all(hits(0.001, -0.0085))
    assert not any(hits(0.001, 0.0090)) and not any(hits(0.001, -0.0090))  # 0.25 mm above / below the pad
    assert hand.pad_thickness_m <= 0.0152 + 1e-4 and hand.pad_height_m <= 0.0175 + 1e-4


def test_many_grasps_match_one_by_one():
    rng = np.random.default_rng(2)
    pts = _cube_points(np.array([0.5, 0.0, 0.03]), 0.06, n=500)
    P = rng.uniform([0.45, -0.05, 0.02], [0.55, 0.05, 0.08], (70, 3))
    R = np.repeat(TOP_DOWN[None], 70, axis=0)
    W = rng.uniform(0.02, 0.08, 70)
    batch = check_grasps(P, R, W, pts)
    for i in range(0, 70, 7):
        one = check_grasps(P[i : i + 1], R[i : i + 1], W[i : i + 1], pts)
        assert one.points_in_collision[0] == batch.points_in_collision[i]
        assert one.collides[0] == batch.collides[i]


def _brute_force_counts(P, R, W, pts, hand):
    """Per grasp and point: inside any hand box (counted once), and in the closing region."""
    n_coll, n_between = [], []
    for p, r, w in zip(P, R, W):
        q = (pts - p) @ r
        boxes = hand.boxes(w)
        inside = np.zeros(len(q), dtype=bool)
        for lo, hi in boxes:
            inside |= np.all((q >= lo) & (q <= hi), axis=1)
        lo, hi = hand.closing_region(w)
        between = np.all((q >= lo) & (q <= hi), axis=1) & (np.abs(q[:, 1]) < w / 2)
        n_coll.append(int(inside.sum()))
        n_between.append(int(between.sum()))
    return np.array(n_coll), np.array(n_between)


def test_vectorised_counts_match_a_per_point_reference_for_random_poses():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    hand = HandGeometry()
    pts = rng.uniform([0.3, -0.2, 0.0], [0.7, 0.2, 0.2], (3000, 3))
    P = rng.uniform([0.4, -0.1, 0.03], [0.6, 0.1, 0.1], (40, 3))
    R = Rotation.random(40, random_state=4).as_matrix()
    W = rng.uniform(0.01, 0.08, 40)
    res = check_grasps(P, R, W, pts, hand=hand, table_height_m=None)
    n_coll, n_between = _brute_force_counts(P, R, W, pts, hand)
    assert np.array_equal(res.points_in_collision, n_coll)
    assert np.array_equal(res.points_between_fingers, n_between)
    assert n_coll.max() > 0 and n_between.max() > 0  # the case exercises both counts


def test_counts_at_every_backoff_match_the_reference_in_small_chunks():
    """The broad phase (the hand's envelope over all back-offs) drops no point that a box holds
    at any back-off: dense points around the grasps, many chunks of grasps."""
    from scipy.spatial.transform import Rotation

    from zerograsp_env.hand import _count_points_in_hand

    rng = np.random.default_rng(5)
    hand = HandGeometry()
    pts = rng.normal(0.0, 0.04, (4000, 3))
    P = rng.uniform(-0.05, 0.05, (30, 3))
    R = Rotation.random(30, random_state=6).as_matrix()
    W = rng.uniform(0.01, 0.08, 30)
    offsets = np.array([0.0, 0.01, 0.02])
    n_coll, n_between = _count_points_in_hand(P, R, W, pts, hand, offsets, max_pairs=300)
    for k, off in enumerate(offsets):
        ref_coll, ref_between = _brute_force_counts(P - off * R[:, :, 0], R, W, pts, hand)
        assert np.array_equal(n_coll[:, k], ref_coll)
        assert np.array_equal(n_between[:, k], ref_between)
    assert n_coll.min() < n_coll.max() and n_between.max() > 0  # grasps in and out of collision


def _face_points(hand, width_m, jitter_m=0.0):
    """(N, 3) points in the gripper frame on the faces, edges and corners of every hand box and
    of the closing region at opening ``width_m`` (``jitter_m`` = 0), or those points moved by
    ``jitter_m`` [m] off every face they lie on, in all eight directions (in and out)."""
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    shifts = jitter_m * signs if jitter_m else np.zeros((1, 3))
    out = []
    for lo, hi in [*hand.boxes(width_m), hand.closing_region(width_m)]:
        levels = np.stack([lo, (lo + hi) / 2, hi])  # (3, 3): min, middle, max per axis
        grid = np.stack(np.meshgrid(*levels.T, indexing="ij"), axis=-1).reshape(-1, 3)  # 27 points
        out.append((grid[:, None] + shifts).reshape(-1, 3))
    return np.unique(np.concatenate(out), axis=0)


def test_counts_of_points_exactly_on_the_box_faces_match_the_reference():
    """Inclusive box bounds, the closing region strictly inside |y| < w / 2: grasps whose frames
    are signed axis permutations at the origin turn the points exactly (no rounding), so every
    point on a face is decided by the bound itself; the neighbours one float step off too."""
    from zerograsp_env.hand import _count_points_in_hand

    hand = HandGeometry()
    frames = [np.eye(3), TOP_DOWN, np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
              np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])]
    widths = (0.0, 0.03, MAX_OPENING_M)
    R = np.array([r for r in frames for _ in widths])
    W = np.array([w for _ in frames for w in widths])
    P = np.zeros((len(R), 3))
    local = np.concatenate([_face_points(hand, w) for w in widths])
    local = np.concatenate([local, np.nextafter(local, np.inf), np.nextafter(local, -np.inf)])
    pts = np.concatenate([local @ r.T for r in frames])  # the same points in every grasp frame
    n_coll, n_between = _count_points_in_hand(P, R, W, pts, hand)
    ref_coll, ref_between = _brute_force_counts(P, R, W, pts, hand)
    assert np.array_equal(n_coll[:, 0], ref_coll) and np.array_equal(n_between[:, 0], ref_between)
    assert ref_between.min() > 0 or W.min() == 0.0
    # a point on a pad face (|y| = w / 2) is in the pad and not between the fingers
    face = np.array([[0.0, 0.015, 0.0], [0.0, -0.015, 0.0]])
    n_coll, n_between = _count_points_in_hand(P[:1], R[:1], np.array([0.03]), face, hand)
    assert n_coll[0, 0] == 2 and n_between[0, 0] == 0


@pytest.mark.parametrize("max_pairs", (1, 5000, 10**7))
def test_counts_near_the_faces_at_every_backoff_match_the_reference(max_pairs):
    """Random poses and openings, points within 0.1 µm of every face of every box and of the
    closing region at each back-off (in and out), plus a cloud around the grasps; unsorted,
    repeated back-offs and every chunk size give the reference's counts."""
    from scipy.spatial.transform import Rotation

    from zerograsp_env.hand import _count_points_in_hand

    rng = np.random.default_rng(7)
    hand = HandGeometry()
    G = 12
    P = rng.uniform([0.4, -0.1, 0.02], [0.6, 0.1, 0.1], (G, 3))
    R = Rotation.random(G, random_state=8).as_matrix()
    W = np.concatenate([[0.0, MAX_OPENING_M], rng.uniform(0.0, MAX_OPENING_M, G - 2)])
    offsets = np.array([0.02, 0.0, 0.005, 0.005, 0.0125])
    pts = [rng.normal(P.mean(axis=0), 0.06, (3000, 3))]
    for p, r, w in zip(P, R, W):
        for off in offsets[[0, 2, 4]]:
            pts.append(_face_points(hand, w, jitter_m=1e-7) @ r.T + (p - off * r[:, 0]))
    pts = np.concatenate(pts)
    n_coll, n_between = _count_points_in_hand(P, R, W, pts, hand, offsets, max_pairs=max_pairs)
    for k, off in enumerate(offsets):
        ref_coll, ref_between = _brute_force_counts(P - off * R[:, :, 0], R, W, pts, hand)
        assert np.array_equal(n_coll[:, k], ref_coll), f"offset {off}"
        assert np.array_equal(n_between[:, k], ref_between), f"offset {off}"
    assert n_coll.min() > 0 and n_between[2:].min() > 0


def test_counts_without_points_grasps_or_offsets():
    from zerograsp_env.hand import _count_points_in_hand

    hand = HandGeometry()
    one = (np.zeros((1, 3)), np.eye(3)[None], np.array([0.05]))
    for counts in (_count_points_in_hand(*one, np.zeros((0, 3)), hand, np.zeros(2)),
                   _count_points_in_hand(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros((5, 3)), hand)):
        assert all(c.dtype == np.int64 and not c.any() for c in counts)
    assert _count_points_in_hand(*one, np.zeros((1, 3)), hand, np.zeros(0))[0].shape == (1, 0)


def test_backoff_lifts_a_grasp_out_of_the_table_and_keeps_the_object_between_the_pads():
    from zerograsp_env.hand import deepest_free_backoff

    small = _cube_points(np.array([0.5, 0.0, 0.01]), 0.02)  # 2 cm cube on the table
    P = np.array([[0.5, 0.0, 0.01]])  # TCP at the cube centre: fingertips 0.5 mm above the table
    assert check_grasps(P, TOP_DOWN[None], np.array([0.04]), small).collides[0]
    res = deepest_free_backoff(P, TOP_DOWN[None], np.array([0.04]), small, (0.0, 0.01, 0.02))
    assert res.free[0] and res.backoff_m[0] == 0.01
    assert not res.collides[0] and not res.empty[0]


def test_backoff_cannot_free_a_grasp_through_an_obstacle_or_above_the_object():
    from zerograsp_env.hand import deepest_free_backoff

    cube = _cube_points(np.array([0.5, 0.0, 0.025]), 0.05)
    wall = _cube_points(np.array([0.5, 0.05, 0.06]), 0.02, n=3000, seed=1) + [0, 0, 0]
    wall = np.vstack([wall, wall + [0, 0, 0.02], wall + [0, 0, 0.04]])  # tall, where the left finger goes
    res = deepest_free_backoff(np.array([[0.5, 0.0, 0.03]]), TOP_DOWN[None], np.array([0.07]),
                               np.vstack([cube, wall]), (0.0, 0.01, 0.02))
    assert not res.free[0] and res.collides[0] and res.backoff_m[0] == 0.0
    # far above a small object: free of collisions but nothing between the pads at any offset
    res = deepest_free_backoff(np.array([[0.5, 0.0, 0.09]]), TOP_DOWN[None], np.array([0.07]),
                               _cube_points(np.array([0.5, 0.0, 0.01]), 0.02), (0.0, 0.01))
    assert not res.free[0] and res.empty[0] and not res.collides[0]


def test_the_wrist_housing_on_the_left_finger_side_collides_and_not_its_mirror_image():
    """Link 7's cable housing bulges towards +y: the model is not finger-swap symmetric."""
    P = np.array([[0.5, 0.0, 0.3]])
    # top-down: gripper x = -world z, y = world y; the housing sits 10-16 cm behind the TCP
    bump = np.array([[0.5, 0.08, 0.3 + 0.13]])
    mirror = bump * [1, -1, 1]
    hits = [check_grasps(P, TOP_DOWN[None], np.array([0.05]), p, min_points_between_fingers=0).collides[0]
            for p in (bump, mirror)]
    assert hits == [True, False]


# ------------------------------------------------------------------ how much of the pads holds the object
def _box_grid(lo, hi, step=0.0025):
    """Points on a grid filling the box [lo, hi] (faces included) [m]."""
    axes = [np.arange(a, b + step / 2, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_pad_overlap_is_how_far_the_object_reaches_between_the_fingers_from_the_tips():
    hand = HandGeometry()
    cube = _box_grid([0.475, -0.025, 0.0], [0.525, 0.025, 0.05])  # top face at z = 5 cm
    post = _box_grid([0.49, 0.045, 0.0], [0.51, 0.05, 0.06])  # beside the left pad, taller than the cube
    tcp_z = np.array([0.0545, 0.03, 0.2, 0.0])  # fingertips 5 mm / 29.5 mm into the cube, above it, through it
    P = np.column_stack([np.full(4, 0.5), np.zeros(4), tcp_z])
    got = pad_overlap_m(P, np.repeat(TOP_DOWN[None], 4, 0), np.full(4, 0.07), np.vstack([cube, post]), hand)
    np.testing.assert_allclose(got[:3], [0.005, 0.0295, 0.0], atol=1e-9)
    assert hand.finger_length_m - 0.0025 < got[3] <= hand.finger_length_m  # the whole finger (on the 2.5 mm grid)
    # the same numbers one grasp at a time and in chunks of one grasp
    one = [pad_overlap_m(P[i:i + 1], TOP_DOWN[None], [0.07], cube, hand)[0] for i in range(4)]
    np.testing.assert_allclose(one, got, atol=1e-12)
    np.testing.assert_allclose(pad_overlap_m(P, np.repeat(TOP_DOWN[None], 4, 0), np.full(4, 0.07), cube, hand,
                                             max_pairs=1), got, atol=1e-12)
    # only points between the fingers count: the post alone, outside |y| < w/2, gives nothing
    assert pad_overlap_m(P[:1], TOP_DOWN[None], [0.07], post, hand)[0] == 0.0
    assert pad_overlap_m(P[:1], TOP_DOWN[None], [0.095], post, hand)[0] == pytest.approx(0.0095 - (0.0545 - 0.06))
    assert pad_overlap_m(np.zeros((0, 3)), np.zeros((0, 3, 3)), [], cube).shape == (0,)
    assert pad_overlap_m(P, np.repeat(TOP_DOWN[None], 4, 0), 0.07, np.zeros((0, 3))).tolist() == [0.0] * 4
    with pytest.raises(ValueError, match="rotations"):
        pad_overlap_m(P, TOP_DOWN[None], 0.07, cube)
