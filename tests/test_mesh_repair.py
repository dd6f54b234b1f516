"""Tests for zerograsp_env.mesh_repair: repair, watertightness and mass properties."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from zerograsp_env.errors import MeshLoadError
from zerograsp_env.mesh_repair import convex_hull_or_none, mass_properties, repair_mesh

BOX = (0.06, 0.04, 0.05)


def _raw(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.array(vertices, float), np.array(faces), process=False)


def test_random_flips_and_inversion_are_fixed():
    box = trimesh.creation.box(BOX)
    flipped = box.faces.copy()
    flip = np.random.default_rng(0).random(len(flipped)) < 0.5
    flipped[flip] = flipped[flip][:, ::-1]
    for faces in (flipped, box.faces[:, ::-1]):
        mesh = repair_mesh(_raw(box.vertices, faces))
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume == pytest.approx(np.prod(BOX))


def test_each_body_is_turned_outward():
    a = trimesh.creation.box(BOX)
    b = trimesh.creation.box(BOX)
    b.apply_translation([0.2, 0.0, 0.0])
    faces = np.vstack([a.faces, b.faces[:, ::-1] + len(a.vertices)])  # b inside out
    mesh = repair_mesh(_raw(np.vstack([a.vertices, b.vertices]), faces))
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(2 * np.prod(BOX))
    assert all(body.volume > 0 for body in mesh.split(only_watertight=False))


def test_seams_are_merged_and_bad_faces_dropped():
    box = trimesh.creation.box(BOX)
    unshared = box.vertices[box.faces].reshape(-1, 3)  # every face has its own vertices (seams)
    faces = np.arange(len(unshared)).reshape(-1, 3)
    faces = np.vstack([faces, faces[:3], [[0, 0, 1]]])  # duplicates and a degenerate face
    mesh = repair_mesh(_raw(unshared, faces))
    assert len(mesh.vertices) == 8 and len(mesh.faces) == 12
    assert mesh.is_watertight


def test_polygonal_hole_is_closed_with_a_fan():
    """A 24-gon hole (the cylinder's top cap), not just triangles and quads, is filled."""
    cylinder = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24)
    keep = cylinder.face_normals[:, 2] < 0.99
    mesh = repair_mesh(_raw(cylinder.vertices, cylinder.faces[keep]))
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(cylinder.volume)


def test_all_degenerate_faces_leave_nothing():
    mesh = repair_mesh(_raw([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2], [0, 0, 1]]))
    assert len(mesh.faces) == 0


def test_mass_properties_of_a_closed_box():
    box = trimesh.creation.box(BOX)
    box.apply_translation([0.1, -0.2, 0.3])
    props = mass_properties(box, 1000.0, "builtin:box")
    mass = 1000.0 * np.prod(BOX)
    assert not props.from_convex_hull
    assert props.mass_kg == pytest.approx(mass)
    np.testing.assert_allclose(props.center_of_mass_m, [0.1, -0.2, 0.3], atol=1e-12)
    x, y, z = BOX
    expected = mass / 12 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
    np.testing.assert_allclose(props.inertia_kg_m2, np.diag(expected), atol=1e-15)


def test_open_mesh_mass_comes_from_its_hull():
    box = trimesh.creation.box(BOX)
    open_box = _raw(box.vertices, box.faces[2:])
    props = mass_properties(open_box, 400.0, "open.obj")
    assert props.from_convex_hull
    assert props.mass_kg == pytest.approx(400.0 * np.prod(BOX))


def test_flat_mesh_is_rejected_naming_its_source():
    flat = _raw([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], [[0, 1, 2], [1, 3, 2]])
    with pytest.raises(MeshLoadError, match=r"flat\.obj.*zero volume"):
        mass_properties(flat, 400.0, "flat.obj")


def test_convex_hull_or_none():
    assert convex_hull_or_none(np.zeros((5, 3))) is None
    assert convex_hull_or_none([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]) is None  # flat
    hull = convex_hull_or_none(np.random.default_rng(1).random((50, 3)))
    assert hull is not None and hull.is_watertight and hull.volume > 0
