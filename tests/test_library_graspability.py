"""The graspability filter of the object library: rest poses, caliper widths, rescale / drop."""

import json

import numpy as np
import pytest
import trimesh

import policy.data.library as library_module
from policy.data.library import GraspabilityConfig, LibraryConfig, ObjectLibrary, graspability
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.objects import ObjectLoadConfig

pytestmark = pytest.mark.usefixtures("private_cache")


def _on_table(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Base at z = 0, centred in x/y, micrometres (as the shape families make them)."""
    lo, hi = mesh.bounds
    mesh.apply_translation([-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), -lo[2]])
    mesh.vertices = np.round(mesh.vertices, 6) + 0.0
    mesh.metadata["rgba"] = np.array([0.5, 0.5, 0.5, 1.0])
    return mesh


def _box(*size_m: float) -> trimesh.Trimesh:
    return _on_table(trimesh.creation.box(size_m))


def _sphere(diameter_m: float) -> trimesh.Trimesh:
    return _on_table(trimesh.creation.icosphere(subdivisions=3, radius=diameter_m / 2))


def test_small_cube_is_kept():
    g = graspability(_box(0.05, 0.05, 0.05))
    assert g.status == "kept" and g.scale == 1.0
    assert g.min_width_m == pytest.approx(0.05, abs=1e-6)


def test_width_is_the_narrowest_footprint_in_any_orientation():
    """A 5 x 3 x 2 cm box, turned arbitrarily: some rest pose shows a 2 cm wide footprint."""
    box = trimesh.creation.box([0.05, 0.03, 0.02])
    box.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3)))
    g = graspability(box)
    assert g.status == "kept" and g.min_width_m == pytest.approx(0.02, abs=1e-6)
    assert graspability(box) == g  # deterministic


def test_wide_cube_is_rescaled_to_fit_the_hand():
    config = GraspabilityConfig(min_scale=0.5)
    g = graspability(_box(0.12, 0.12, 0.12), config)
    assert g.status == "rescaled" and g.min_width_m == pytest.approx(0.12, abs=1e-6)
    assert g.scale == pytest.approx(0.95 * 0.07 / 0.12) and g.scale * g.min_width_m <= config.max_grasp_width_m
    # with the default min_scale (0.6) the needed 0.554 is too much shrinking
    assert graspability(_box(0.12, 0.12, 0.12)).status == "dropped"


def test_sphere_of_9_cm_is_rescaled():
    g = graspability(_sphere(0.09))
    assert g.status == "rescaled" and 0.6 <= g.scale < 1.0
    assert g.scale * g.min_width_m == pytest.approx(0.95 * 0.07)


def test_flat_plates_are_dropped():
    wide = graspability(_box(0.30, 0.30, 0.005))  # too wide to shrink, and too low anyway
    assert wide.status == "dropped" and wide.scale == 1.0 and "min_scale" in wide.reason
    low = graspability(_box(0.06, 0.06, 0.005))  # narrow enough, but the pads have nothing to grip
    assert low.status == "dropped" and "too low" in low.reason


def test_bad_thresholds_are_explained():
    with pytest.raises(ZeroGraspError, match="min_scale"):
        GraspabilityConfig(min_scale=0.0)
    config = LibraryConfig(graspability={"max_grasp_width_m": 0.06})  # as read back from JSON
    assert config.graspability == GraspabilityConfig(max_grasp_width_m=0.06)


@pytest.fixture()
def fake_library(monkeypatch):
    """box_*: a 5 cm cube (kept), can_*: a 9 cm sphere (rescaled), plate_*: a flat 30 cm plate
    (dropped); 2 objects per family."""
    shapes = {"box": lambda: _box(0.05, 0.05, 0.05), "can": lambda: _sphere(0.09),
              "plate": lambda: _box(0.30, 0.30, 0.005)}
    monkeypatch.setattr(library_module, "generate_shape", lambda family, rng: shapes[family]())
    return ObjectLibrary(LibraryConfig(num_objects=6, families=("box", "can", "plate")))


def test_library_drops_and_rescales(fake_library, tmp_path, monkeypatch):
    lib = fake_library
    assert lib.ids() == ["box_0000", "can_0000", "box_0001", "can_0001"]
    assert lib.entry("plate_0000").graspability == "dropped" and lib.entry("box_0000").graspability == "kept"
    assert lib.graspability_summary() == {"box": {"kept": 2, "rescaled": 0, "dropped": 0},
                                          "can": {"kept": 0, "rescaled": 2, "dropped": 0},
                                          "plate": {"kept": 0, "rescaled": 0, "dropped": 2}}
    entry = lib.entry("can_0000")
    verdict = lib.graspability("can_0000")  # the icosphere's footprint is a bit under 9 cm wide
    assert entry.graspability == "rescaled" and entry.scale == verdict.scale
    assert verdict.scale == pytest.approx(0.95 * 0.07 / 0.09, rel=0.01)
    assert verdict.scale * verdict.min_width_m == pytest.approx(0.95 * 0.07)
    mesh, _ = lib.mesh("can_0000")
    lo, hi = mesh.bounds
    assert lo[2] == 0.0 and np.allclose(lo[:2], -hi[:2], atol=1e-6) and mesh.is_watertight
    assert np.allclose(mesh.extents, _sphere(0.09).extents * entry.scale, atol=2e-6)
    asset = lib.asset("can_0000", ObjectLoadConfig(coacd_threshold=0.1))  # convex: no CoACD run
    assert np.allclose(asset.extents_m, mesh.extents)

    paths = lib.export(tmp_path)
    assert sorted(p.stem for p in paths) == sorted(lib.ids())
    index = json.loads((tmp_path / "library.json").read_text())
    by_id = {o["object_id"]: o for o in index["objects"]}
    assert by_id["plate_0001"]["graspability"] == "dropped" and by_id["plate_0001"]["file"] is None
    assert by_id["can_0001"]["scale"] == entry.scale and index["config"]["graspability"]["min_scale"] == 0.6

    # A second library reads the verdicts from the disk cache (keyed by mesh and thresholds).
    def not_cached(*args):
        raise RuntimeError("not cached")

    monkeypatch.setattr(library_module, "graspability", not_cached)
    assert ObjectLibrary(lib.config).ids() == lib.ids()
    with pytest.raises(RuntimeError, match="not cached"):  # other thresholds: another key
        ObjectLibrary(LibraryConfig(num_objects=6, families=("box", "can", "plate"),
                                    graspability=GraspabilityConfig(min_scale=0.5))).ids()

