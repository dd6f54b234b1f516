"""zerograsp_env.evaluation.grasp_truth: the true surface between the pads of a grasp."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from zerograsp_env.evaluation.grasp_truth import (TrueSurfaces, column, contact_quality, contact_span_m, measure_grasp,
                                                  pad_overlap, points_between, success_by_band)
from zerograsp_env.grasp import Grasp

#: A 5 x 10 x 12 cm box standing on the table, its centre 6 cm up at (0.5, 0, 0.06) m.
BOX_EXTENTS_M = (0.05, 0.10, 0.12)
T_BOX = trimesh.transformations.translation_matrix([0.5, 0.0, 0.06])


@pytest.fixture(scope="module")
def box():
    mesh = trimesh.creation.box(BOX_EXTENTS_M)
    obj = SimpleNamespace(name="box", asset=SimpleNamespace(vertices_m=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces)),
                          T_world_object=T_BOX)
    return TrueSurfaces(samples=4000).world(obj)


def _top_down(yaw_deg: float, position=(0.5, 0.0, 0.10), width_m=0.07) -> Grasp:
    """Top-down grasp (approach -z) closing along the horizontal direction at ``yaw_deg`` from x."""
    a = np.radians(yaw_deg)
    x, y = np.array([0.0, 0.0, -1.0]), np.array([np.cos(a), np.sin(a), 0.0])
    return Grasp(np.array(position), np.column_stack([x, y, np.cross(x, y)]), width_m)


def test_the_surface_samples_follow_the_object_pose(box):
    pts, nrm = box
    assert pts.shape == nrm.shape == (4000, 3)
    assert np.allclose(pts.min(0), [0.475, -0.05, 0.0], atol=2e-3) and np.allclose(pts.max(0), [0.525, 0.05, 0.12], atol=2e-3)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    # outward: each normal points away from the box centre
    assert np.all(np.einsum("ij,ij->i", pts - [0.5, 0.0, 0.06], nrm) > 0)


def test_a_grasp_across_the_narrow_side_holds_opposite_faces(box):
    pts, nrm = box
    g = _top_down(0.0)  # closes along x, across the 5 cm side
    m = measure_grasp(g, pts, nrm)
    assert m["between"] > 50
    assert m["quality"] == pytest.approx(1.0, abs=1e-6)
    assert m["span_m"] == pytest.approx(0.05, abs=2e-3)
    # the TCP 2 cm below the top: the box fills the pads' length from the tips (the finger's 54 mm reach)
    assert 0.02 < m["overlap_m"] <= 0.0542


def test_a_grasp_across_a_vertical_edge_scores_below_the_friction_cone(box):
    pts, nrm = box
    # closing at 45 deg in the horizontal plane, centred on the box's +x/+y edge: the pads meet two
    # adjacent faces, each 45 deg off the closing axis
    g = _top_down(45.0, position=(0.525, 0.05, 0.10), width_m=0.08)
    q = contact_quality(g, pts, nrm)
    assert q is not None and q < 0.8
    square = contact_quality(_top_down(0.0), pts, nrm)
    assert q < square


def test_the_span_is_searched_over_the_full_opening(box):
    pts, _ = box
    # a 3 cm opening across the 5 cm side: the contacts beyond the grasp's own opening are found
    assert contact_span_m(_top_down(0.0, width_m=0.03), pts) == pytest.approx(0.05, abs=2e-3)
    # across the 10 cm side nothing lies within the hand's 8 cm opening
    assert np.isnan(contact_span_m(_top_down(90.0, width_m=0.03), pts))


def test_nothing_between_the_pads_far_from_the_object(box):
    pts, nrm = box
    g = _top_down(0.0, position=(0.9, 0.4, 0.10))
    assert points_between(g, pts) == 0 and pad_overlap(g, pts) == 0.0
    assert contact_quality(g, pts, nrm) is None
    m = measure_grasp(g, pts)
    assert m["quality"] is None and m["span_m"] is None


def test_true_surfaces_rejects_no_samples():
    with pytest.raises(ValueError, match="samples"):
        TrueSurfaces(samples=0)


def test_band_summaries():
    rows = [{"q": 0.2}, {"q": 0.5}, {"q": None}, {"q": 0.95}]
    q = column(rows, "q")
    assert np.isnan(q[2]) and q[3] == 0.95
    assert np.isnan(column([{}], "q")[0])
    lines = success_by_band(q, np.array([False, True, True, True]), ((0.0, 0.6), (0.6, 1.01)),
                            lambda lo, hi: f"{lo}-{hi}")
    assert lines == ["  0.0-0.6:    2 grasps, success 0.50", "  0.6-1.01:    1 grasps, success 1.00"]
    with pytest.raises(ValueError, match="same shape"):
        success_by_band(q, np.array([True]), ((0.0, 1.0),), str)
