"""Contact refinement on an analytic case: a box between the fingers (``sample_box_surface``:
tests/conftest.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from policy.contact_refinement import ContactRefinementConfig, masked_row_median, refine_grasps
from zerograsp_env.hand import MAX_OPENING_M


# gripper frame: a rotated, translated frame, to check the frame handling too
R = Rotation.from_euler("xyz", [20, -35, 70], degrees=True).as_matrix()
P = np.array([0.4, -0.1, 0.2])


def _in_world(pts_gripper):
    return pts_gripper @ R.T + P


@pytest.mark.parametrize("predicted_width, expected_width", [(0.06, 0.06), (0.045, 0.045), (0.10, 0.06), (0.041, 0.045)])
def test_box_between_the_fingers(predicted_width, expected_width, sample_box_surface):
    # 4 cm along the closing axis, off-centre by +5 mm; 1 cm along the approach, from 0 to +1 cm
    box = _in_world(sample_box_surface([0.0, -0.015, -0.03], [0.01, 0.025, 0.03]))
    out = refine_grasps(P[None], R[None], [predicted_width], box)
    assert out.valid[0], out.reason
    # span 4 cm; gap (w - span) / 2 clamped to [2.5, 10] mm on each side
    assert out.contact_span_m[0] == pytest.approx(0.04, abs=1e-3)
    assert out.widths_m[0] == pytest.approx(expected_width, abs=1.5e-3)
    assert out.center_shift_m[0] == pytest.approx(0.005, abs=1e-3)
    assert out.depth_shift_m[0] == pytest.approx(0.005, abs=1e-3)  # contacts' mean approach coordinate
    expected_tcp = P + 0.005 * R[:, 1] + 0.005 * R[:, 0]
    np.testing.assert_allclose(out.positions_m[0], expected_tcp, atol=1.5e-3)


def test_depth_shift_is_capped(sample_box_surface):
    box = _in_world(sample_box_surface([0.015, -0.02, -0.03], [0.035, 0.02, 0.03]))  # contacts beyond the cap
    cfg = ContactRefinementConfig(max_depth_shift_m=0.01)
    out = refine_grasps(P[None], R[None], [0.05], box, config=cfg)
    assert out.valid[0]
    assert out.depth_shift_m[0] == pytest.approx(0.01)


def test_empty_and_too_wide(sample_box_surface):
    far = _in_world(sample_box_surface([0.2, -0.02, -0.02], [0.24, 0.02, 0.02]))  # nowhere near the fingers
    wide = _in_world(sample_box_surface([0.0, -0.039, -0.03], [0.01, 0.039, 0.03]))  # 7.8 cm > 7.4 cm span
    fits = _in_world(sample_box_surface([0.0, -0.036, -0.03], [0.01, 0.036, 0.03]))  # 7.2 cm: 4 mm a side
    out = refine_grasps(np.stack([P, P, P]), np.stack([R, R, R]), [0.05, MAX_OPENING_M, MAX_OPENING_M], [far, wide, fits], np.array([0, 1, 2]))
    assert out.reason.tolist() == ["empty", "too_wide", ""]
    assert out.valid.tolist() == [False, False, True]
    assert out.widths_m[2] == pytest.approx(0.072 + 2 * 0.004, abs=1e-3)  # span + 2 x 4 mm
    np.testing.assert_allclose(out.positions_m[0], P)  # empty grasps are left as they were


def test_bad_inputs():
    with pytest.raises(ValueError, match="rotations"):
        refine_grasps(np.zeros((2, 3)), np.zeros((1, 3, 3)), [0.05, 0.05], np.zeros((5, 3)))
    with pytest.raises(ValueError, match="object_index"):
        refine_grasps(np.zeros((1, 3)), np.eye(3)[None], [0.05], [np.zeros((5, 3))], np.array([3]))


def _box_normals(pts, lo, hi):
    n = np.zeros_like(pts)
    for axis in range(3):
        n[np.isclose(pts[:, axis], lo[axis]), axis] = -1.0
        n[np.isclose(pts[:, axis], hi[axis]), axis] = 1.0
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_contact_quality_from_normals(sample_box_surface):
    lo, hi = np.array([0.0, -0.02, -0.03]), np.array([0.01, 0.02, 0.03])
    local = sample_box_surface(lo, hi)
    pts, nrm = _in_world(local), _box_normals(local, lo, hi) @ R.T
    out = refine_grasps(P[None], R[None], [0.05], pts, object_normals=nrm)
    assert out.valid[0] and out.quality[0] == pytest.approx(1.0, abs=1e-6)  # facing parallel faces
    # a smaller box turned 50 deg about the approach: its faces meet the fingers at 50 / 40 deg
    lo, hi = np.array([0.0, -0.01, -0.015]), np.array([0.01, 0.01, 0.015])
    local = sample_box_surface(lo, hi)
    Rz = Rotation.from_euler("x", 50, degrees=True).as_matrix()
    turned = _in_world(local @ Rz.T)
    turned_normals = (_box_normals(local, lo, hi) @ Rz.T) @ R.T
    strict = ContactRefinementConfig(min_quality=0.7)
    out = refine_grasps(P[None], R[None], [0.07], turned, config=strict, object_normals=turned_normals)
    assert out.quality[0] == pytest.approx(np.cos(np.radians(50)), abs=0.02) and out.reason[0] == "not_antipodal"
    out = refine_grasps(P[None], R[None], [0.07], turned, object_normals=turned_normals)  # default 0.5
    assert out.valid[0]
    out = refine_grasps(P[None], R[None], [0.07], turned)  # without normals: no quality test
    assert np.isnan(out.quality[0])


@pytest.mark.parametrize("turn_deg, limit_deg", [(20, 35), (-15, 35), (30, 10)])
def test_alignment_turns_the_closing_axis_onto_the_faces(turn_deg, limit_deg, sample_box_surface):
    # a 3 cm thick box turned about the approach: the closing axis turns with it (up to the
    # limit), and a second refinement in the turned frame finds parallel faces and the true span
    lo, hi = np.array([0.0, -0.015, -0.02]), np.array([0.01, 0.015, 0.02])
    local = sample_box_surface(lo, hi)
    Rx = Rotation.from_euler("x", turn_deg, degrees=True).as_matrix()
    pts, nrm = _in_world(local @ Rx.T), (_box_normals(local, lo, hi) @ Rx.T) @ R.T
    cfg = ContactRefinementConfig(max_align_rad=np.radians(limit_deg))
    out = refine_grasps(P[None], R[None], [0.07], pts, config=cfg, object_normals=nrm)
    turned = out.rotations[0]
    np.testing.assert_allclose(turned.T @ turned, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(turned[:, 0], R[:, 0], atol=1e-9)  # the approach stays
    expected = np.clip(turn_deg, -limit_deg, limit_deg)
    got = np.degrees(np.arctan2(turned[:, 1] @ R[:, 2], turned[:, 1] @ R[:, 1]))
    assert got == pytest.approx(expected, abs=1.0)
    again = refine_grasps(out.positions_m, out.rotations, [0.07], pts, object_normals=nrm)
    if abs(turn_deg) <= limit_deg:
        assert again.quality[0] == pytest.approx(1.0, abs=0.01)
        assert again.contact_span_m[0] == pytest.approx(0.03, abs=1.5e-3)
    # off with max_align_rad = 0, and without normals
    for kwargs in ({"object_normals": nrm, "config": ContactRefinementConfig(max_align_rad=0.0)}, {"config": cfg}):
        np.testing.assert_array_equal(refine_grasps(P[None], R[None], [0.07], pts, **kwargs).rotations[0], R)


def test_side_shift_centres_the_pads_on_a_round_object(rng):
    """A cylinder of radius 3 cm whose axis runs along the approach, 20 mm off the TCP along the
    pads' normal z: without the side shift the fingers (22 mm high) close on a chord, on contacts
    17 deg or more off the closing axis; with it they move onto the axis and close on the
    diameter. Centred on the cylinder, the shift stays 0."""
    theta = rng.uniform(0, 2 * np.pi, 20000)
    x = rng.uniform(-0.03, 0.03, theta.size)
    axis_z = 0.02
    cylinder = _in_world(np.c_[x, 0.03 * np.cos(theta), axis_z + 0.03 * np.sin(theta)])
    plain = refine_grasps(P[None], R[None], [0.07], cylinder, config=ContactRefinementConfig(max_side_shift_m=0.0))
    shifted = refine_grasps(P[None], R[None], [0.07], cylinder)  # the default: up to 20 mm
    assert plain.valid[0] and shifted.valid[0]
    assert plain.contact_span_m[0] < 0.058  # a chord 9 mm or more off the axis
    assert shifted.contact_span_m[0] == pytest.approx(0.06, abs=1.5e-3)  # the diameter
    tcp_z = (shifted.positions_m[0] - P) @ R[:, 2]
    assert tcp_z == pytest.approx(axis_z, abs=2e-3)
    capped = refine_grasps(P[None], R[None], [0.07], cylinder, config=ContactRefinementConfig(max_side_shift_m=0.005))
    assert (capped.positions_m[0] - P) @ R[:, 2] == pytest.approx(0.005, abs=1e-9)
    on_axis = _in_world(np.c_[x, 0.03 * np.cos(theta), 0.03 * np.sin(theta)])
    centred = refine_grasps(P[None], R[None], [0.07], on_axis)
    assert abs((centred.positions_m[0] - P) @ R[:, 2]) < 1e-3


def test_masked_row_median_equals_numpy_ma_median(rng):
    """The sort-based median of the selected entries of each row gives the values of
    ``np.ma.median`` bit for bit: odd and even counts, ties, zeros of both signs, infinities,
    selected and unselected nans, rows without a selected entry and rows of no columns."""
    import warnings

    for _ in range(400):
        rows, cols = rng.integers(0, 9), rng.integers(0, 14)
        v = rng.normal(size=(rows, cols))
        if rng.random() < 0.3:
            v = np.round(v, 1)  # ties, +0.0 and -0.0
        for special in (np.nan, np.inf, -np.inf, -0.0):
            if rng.random() < 0.2:
                v[rng.random(v.shape) < 0.1] = special
        mask = rng.random(v.shape) < rng.random()
        mask[: rows // 3] = False  # some rows without entries
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy warns on the all-masked rows
            ref = np.asarray(np.ma.median(np.ma.masked_array(v, ~mask), axis=1).filled(np.nan), float).reshape(-1)
        got = masked_row_median(v, mask)
        assert got.shape == (rows,)
        np.testing.assert_array_equal(got, ref)
        assert np.array_equal(np.signbit(got), np.signbit(ref))
    with pytest.raises(ValueError, match="same"):
        masked_row_median(np.zeros((2, 3)), np.zeros((3, 2), bool))
