"""Procedural shapes and the object library: ids, splits, determinism, geometry, assets, export.

Assets run CoACD on a cold cache (a temporary ``ZEROGRASP_CACHE``); to keep this file well under
a minute they use ``coacd_threshold=0.1`` (the default 0.05 takes ~12 s for a bowl; the CLI run
uses the default).
"""

import collections
import dataclasses
import json

import numpy as np
import pytest
import trimesh

from policy.data.library import SPLITS, LibraryConfig, ObjectLibrary, prepare_library
from policy.data.shapes import EXTENT_RANGE_M, FAMILIES, MAX_FACES, generate_shape, shape_rgba
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.objects import ObjectLoadConfig, find_mesh_files, load_object_asset


pytestmark = pytest.mark.usefixtures("private_cache")


#: The library the tests below share: 12 objects per family (the ids and meshes of the default
#: library's first 132 objects; the splits are drawn within these). The graspability filter of
#: all 330 default objects costs about 80 s on a cold cache (trimesh's stable poses).
_LIBRARY = LibraryConfig(num_objects=132)


@pytest.fixture(scope="module")
def library():
    return ObjectLibrary(_LIBRARY)


def _sample_ids(library, per_family=3):
    by_family = collections.defaultdict(list)
    for e in library.entries:
        by_family[e.family].append(e.object_id)
    return [oid for ids in by_family.values() for oid in ids[:: max(1, len(ids) // per_family)][:per_family]]


# ------------------------------------------------------------------------------------- shapes


def test_unknown_family_lists_valid_ones():
    with pytest.raises(ZeroGraspError, match="unknown shape family 'spoon'.*'mug'"):
        generate_shape("spoon", np.random.default_rng(0))


@pytest.mark.parametrize("family", FAMILIES)
def test_family_shapes_are_simulatable(family):
    for seed in range(4):
        mesh = generate_shape(family, np.random.default_rng(seed))
        assert mesh.is_watertight and mesh.volume > 0.0
        assert EXTENT_RANGE_M[0] <= mesh.extents.max() <= EXTENT_RANGE_M[1]
        assert len(mesh.faces) <= MAX_FACES
        lo, hi = mesh.bounds
        assert lo[2] == 0.0 and np.allclose(lo[:2], -hi[:2], atol=1e-5)  # base on z = 0, centred
        rgba = shape_rgba(mesh)
        assert rgba.shape == (4,) and np.all((0 <= rgba) & (rgba <= 1))


def test_families_have_colour_variety():
    colours = {tuple(shape_rgba(generate_shape("mug", np.random.default_rng(s)))) for s in range(10)}
    assert len(colours) >= 5


def test_thin_parts_are_thick_enough():
    """Plates never thinner than 8 mm, bowls' walls at least 4 mm (ray through the wall)."""
    for seed in range(6):
        plate = generate_shape("plate", np.random.default_rng(seed))
        assert plate.extents.min() >= 0.008 - 1e-6
        bowl = generate_shape("bowl", np.random.default_rng(seed))
        r_rim = 0.5 * bowl.extents[0]
        z = 0.8 * bowl.extents[2]
        hits, _, _ = bowl.ray.intersects_location([[-2 * r_rim, 1e-3, z]], [[1, 0, 0]])
        x = np.sort(hits[:, 0])
        assert len(x) == 4 and x[1] - x[0] >= 0.004 - 1e-4 and x[3] - x[2] >= 0.004 - 1e-4


# ------------------------------------------------------------------------------------ library


def test_ids_families_and_splits(library):
    default = LibraryConfig()
    assert default.num_objects >= 300 and len(default.families) >= 10  # the default: 30 per family
    assert default.num_objects // len(default.families) >= 20
    entries = library.entries
    ids = [e.object_id for e in entries]
    assert len(ids) == len(set(ids)) == 132
    counts = collections.Counter(e.family for e in entries)
    assert set(counts) == set(FAMILIES) and set(counts.values()) == {12}
    assert library.entry("bottle_0007").family == "bottle"
    assert library.entry("bottle_0007").index == 7
    # Splits are stratified over all objects; the graspability filter then removes the dropped
    # ones (most bowls, plates and tori), so a small split may lose a family.
    for s in SPLITS:
        assert {e.family for e in entries if e.split == s} == set(FAMILIES), s
    split_ids = {s: set(library.ids(s)) for s in SPLITS}
    kept = [e for e in entries if e.graspability != "dropped"]
    assert {library.entry(oid).family for oid in split_ids["train"]} == set(FAMILIES)
    assert sum(len(v) for v in split_ids.values()) == len(kept) == len(library.ids()) >= 0.7 * len(ids)
    assert all(split_ids[e.split] >= {e.object_id} for e in kept)
    assert not (split_ids["train"] & split_ids["val"] or split_ids["train"] & split_ids["test"]
                or split_ids["val"] & split_ids["test"])
    assert 0.75 <= len(split_ids["train"]) / len(kept) <= 0.85
    summary = library.graspability_summary()
    assert sum(c["kept"] + c["rescaled"] for c in summary.values()) == len(kept)
    assert sum(c["dropped"] for c in summary.values()) == len(ids) - len(kept)


def test_bad_ids_and_configs_are_explained(library):
    with pytest.raises(ZeroGraspError, match="unknown object id 'spoon_0001'"):
        library.entry("spoon_0001")
    with pytest.raises(ZeroGraspError, match="unknown split 'dev'.*'train', 'val', 'test'"):
        library.ids("dev")
    with pytest.raises(ZeroGraspError, match="split_fractions"):
        LibraryConfig(split_fractions=(0.5, 0.1, 0.1))
    with pytest.raises(ZeroGraspError, match="families"):
        LibraryConfig(families=("box", "spoon"))


def test_meshes_are_deterministic_per_id(library):
    again = ObjectLibrary(LibraryConfig(num_objects=50))  # a smaller library: same ids, same meshes
    other_seed = ObjectLibrary(LibraryConfig(seed=1))
    for oid in ["box_0000", "mug_0002", "blob_0003", "tool_0001"]:
        mesh, rgba = library.mesh(oid)
        mesh2, rgba2 = again.mesh(oid)
        assert np.array_equal(mesh.vertices, mesh2.vertices) and np.array_equal(rgba, rgba2)
        mesh3, _ = other_seed.mesh(oid)
        assert mesh3.vertices.shape != mesh.vertices.shape or not np.allclose(mesh3.vertices, mesh.vertices)
    assert ObjectLibrary(_LIBRARY).ids("test") == library.ids("test")
    assert ObjectLibrary(dataclasses.replace(_LIBRARY, seed=1)).ids("test") != library.ids("test")


def test_sampled_meshes_are_watertight_and_sized(library):
    ids = _sample_ids(library)
    assert len(ids) == 3 * len(FAMILIES)
    for oid in ids:
        mesh, _ = library.mesh(oid)
        assert mesh.is_watertight, oid
        assert mesh.volume > 0.0, oid
        assert 0.03 <= mesh.extents.max() <= 0.25, oid
    # 132 distinct shapes (fewer once dropped): no two share their volume (cheap proxy for "different mesh").
    volumes = {round(library.mesh(oid)[0].volume, 12) for oid in library.ids()}
    assert len(volumes) == len(library.ids())


def test_mesh_returns_a_copy(library):
    mesh, rgba = library.mesh("can_0001")
    mesh.apply_translation([1, 0, 0])
    rgba[:] = 0
    mesh2, rgba2 = library.mesh("can_0001")
    assert mesh2.bounds[0, 2] == 0.0 and abs(mesh2.bounds.mean(axis=0)[0]) < 1e-5 and rgba2.sum() > 1


def test_asset_one_per_family(library):
    config = ObjectLoadConfig(coacd_threshold=0.1, coacd_max_concavity_m=1.0)  # fast: no fine pass
    lo, hi = library.config.density_range_kg_m3
    for family in FAMILIES:
        oid = f"{family}_0001"  # index 1: CoACD takes 50 s on mug_0000, 5 s on mug_0001
        asset = library.asset(oid, config)
        assert asset.name == oid and asset.source == f"library:{oid}"
        mesh, rgba = library.mesh(oid)
        budget = len(mesh.metadata.get("convex_pieces", ())) or config.max_convex_hulls  # CoACD's budget
        assert 1 <= len(asset.hulls_m) <= budget
        density = asset.mass_kg / mesh.volume
        assert lo <= density <= hi and np.isclose(density, library.density_kg_m3(oid))
        assert np.allclose(asset.rgba, rgba)
        assert np.allclose(asset.extents_m, mesh.extents)
        if family in ("mug", "torus", "bowl"):
            assert len(asset.hulls_m) >= 3, f"{oid}: a hole or cavity needs several hulls"


def test_export_loads_as_object_folder(library, tmp_path):
    paths = library.export(tmp_path, split="val")
    assert len(paths) == len(library.ids("val"))
    assert find_mesh_files(tmp_path / "val") == sorted(paths)
    index = json.loads((tmp_path / "library.json").read_text())
    assert index["splits"]["val"] == library.ids("val")
    assert [o["object_id"] for o in index["objects"]] == [e.object_id for e in library.entries]  # dropped too
    dropped = [o for o in index["objects"] if o["graspability"] == "dropped"]
    assert dropped and all(o["file"] is None and o["object_id"] not in library.ids() for o in dropped)
    assert index["config"]["seed"] == 0
    by_family = {}
    for p in paths:
        by_family.setdefault(library.entry(p.stem).family, p)
    for family in ("box", "superquadric", "tool"):  # cheap ones; the hull cache is shared anyway
        path = by_family[family]
        mesh, rgba = library.mesh(path.stem)
        loaded = trimesh.load(str(path), force="mesh", process=False)
        assert np.array_equal(loaded.vertices, mesh.vertices)  # 6 decimals are exact
        asset = load_object_asset(path, ObjectLoadConfig(scale="keep"))
        assert asset.name == path.stem
        assert np.allclose(asset.rgba, rgba)  # colour from the MTL's Kd (8-bit levels)
        assert np.allclose(asset.extents_m, mesh.extents)


def test_prepare_library_small(tmp_path):
    config = LibraryConfig(num_objects=6, families=("box", "can", "composite"))
    stats = prepare_library(tmp_path, config, workers=1, progress=False)
    assert stats["objects_per_family"] == {"box": 2, "can": 2, "composite": 2}
    assert sum(stats["objects_per_split"].values()) == 6
    assert not stats["failures"] and len(stats["hulls_per_object"]) == 6
    assert stats["hulls_per_object"]["box_0000"] == 1
    assert (tmp_path / "prepare_stats.json").is_file()
    assert len(find_mesh_files(tmp_path)) == 6


def test_prepare_library_in_worker_processes_gives_the_same_stats(tmp_path):
    """Two spawned workers (the shared task pool) decompose the same objects as one inline."""
    config = LibraryConfig(num_objects=3, families=("box",))
    inline = prepare_library(tmp_path / "inline", config, workers=1, progress=False)
    pooled = prepare_library(tmp_path / "pooled", config, workers=2, progress=False)
    assert pooled["hulls_per_object"] == inline["hulls_per_object"] == {"box_0000": 1, "box_0001": 1, "box_0002": 1}
    assert pooled["failures"] == {} and list(pooled["seconds_per_object"]) == ["box_0000", "box_0001", "box_0002"]


def test_mug_handle_stays_between_base_and_rim():
    for seed in range(8):
        mug = generate_shape("mug", np.random.default_rng(seed))
        v = mug.vertices
        handle = v[v[:, 0] > v[:, 0].max() - 0.01]  # the outermost centimetre along +x
        assert handle[:, 2].max() < mug.bounds[1, 2] - 0.005 and handle[:, 2].min() > 0.005


def _inside_any(hulls, points):
    from scipy.spatial import Delaunay

    inside = np.zeros(len(points), bool)
    for h in hulls:
        inside |= Delaunay(h).find_simplex(points) >= 0
    return inside


@pytest.mark.parametrize("family", ["bottle", "composite"])
def test_bottles_and_composites_collide_as_their_exact_convex_pieces(library, family):
    """No CoACD run: a bottle's pieces are the runs of its profile along which it is convex, a
    composite's its boxes; together they are the solid (surface covered within 0.1 mm, no hull
    reaching more than 0.1 mm outside it, e.g. into a bottle's shoulder)."""
    from zerograsp_env.convex_decomposition import decomposition_tally

    ids = [i for i in library.ids() if i.startswith(family)][:4]
    assert len(ids) == 4
    for oid in ids:
        mesh, _ = library.mesh(oid)
        pieces = mesh.metadata["convex_pieces"]
        with decomposition_tally() as tally:
            asset = library.asset(oid)
        assert tally["coacd_runs"] == 0 and len(asset.hulls_m) == len(pieces) >= 2
        hulls = [h + mesh.center_mass for h in asset.hulls_m]
        hull_mesh = trimesh.util.concatenate([trimesh.convex.convex_hull(h) for h in hulls])
        uncovered = np.maximum(0.0, -trimesh.proximity.signed_distance(hull_mesh, mesh.sample(600, seed=1)))
        assert uncovered.max() < 1e-4, f"{oid}: surface {uncovered.max() * 1000:.2f} mm outside the hulls"
        probe = np.random.default_rng(0).uniform(mesh.bounds[0], mesh.bounds[1], (8000, 3))
        phantom = probe[_inside_any(hulls, probe) & ~mesh.contains(probe)]
        depth = np.abs(trimesh.proximity.signed_distance(mesh, phantom)).max() if len(phantom) else 0.0
        assert depth < 1e-4, f"{oid}: a hull reaches {depth * 1000:.2f} mm outside the solid"


def test_mugs_collide_as_the_convex_pieces_they_are_built_from(library, tmp_path):
    """No CoACD run (about a minute per mug before): the floor, the wall in sectors and the
    handle in runs, covering the surface within 1.5 mm and leaving the cup's cavity open; the
    exported folder carries them as ``<id>_collision.obj``, which loads into the same hulls."""
    from zerograsp_env.convex_decomposition import decomposition_tally

    for oid in [i for i in library.ids("val") if i.startswith("mug")][:3]:
        mesh, _ = library.mesh(oid)
        pieces = mesh.metadata["convex_pieces"]
        with decomposition_tally() as tally:
            asset = library.asset(oid)
        assert tally["coacd_runs"] == 0 and len(asset.hulls_m) == len(pieces) >= 10
        hulls = [h + mesh.center_mass for h in asset.hulls_m]  # object frame (origin at the centre of mass) -> mesh
        surface = mesh.sample(2000, seed=1)
        hull_mesh = trimesh.util.concatenate([trimesh.convex.convex_hull(h) for h in hulls])
        uncovered = np.maximum(0.0, -trimesh.proximity.signed_distance(hull_mesh, surface[:600]))
        assert uncovered.max() < 0.0015, f"{oid}: surface {uncovered.max() * 1000:.2f} mm outside the hulls"
        top = mesh.bounds[1, 2]
        cavity = np.array([[0.0, 0.0, 0.5 * top], [0.0, 0.0, 0.8 * top]])  # on the axis, inside the cup
        assert not _inside_any(hulls, cavity).any(), f"{oid}: the hulls fill the cup"
        assert not mesh.contains(cavity).any()
    paths = library.export(tmp_path, split="val")
    mug = next(p for p in paths if p.stem.startswith("mug"))
    assert (mug.parent / f"{mug.stem}_collision.obj").is_file()
    assert mug.parent / f"{mug.stem}_collision.obj" not in find_mesh_files(tmp_path / "val")
    with decomposition_tally() as tally:
        loaded = load_object_asset(mug, ObjectLoadConfig(scale="keep"))
    assert tally["coacd_runs"] == 0 and len(loaded.hulls_m) == len(library.mesh(mug.stem)[0].metadata["convex_pieces"])
