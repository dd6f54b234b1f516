"""Importing real meshes: a folder with bad files in it, and a fake local Objaverse download."""

import gzip
import json

import numpy as np
import pytest
import trimesh

from policy.data.mesh_import import ObjaverseLayout, find_objaverse, import_mesh_folder
from zerograsp_env.errors import AssetError, MeshLoadError
from zerograsp_env.objects import ObjectLoadConfig

UID_TALL, UID_CAN, UID_FIN, UID_BROKEN, UID_FLAT = "a" * 32, "b" * 32, "c" * 32, "d" * 32, "e" * 32


pytestmark = pytest.mark.usefixtures("private_cache")


def _box_with_fin() -> trimesh.Trimesh:
    """A cube with a triangle fin on one edge: that edge has 3 faces, which no repair fixes."""
    box = trimesh.creation.box([2.0, 2.0, 2.0])
    edge = box.edges_unique[0]
    a, b = box.vertices[edge]
    tip = 0.5 * (a + b) + 3.0 * (0.5 * (a + b)) / np.linalg.norm(0.5 * (a + b))
    vertices = np.vstack([box.vertices, tip])
    faces = np.vstack([box.faces, [edge[0], edge[1], len(box.vertices)]])
    return trimesh.Trimesh(vertices, faces, process=False)


@pytest.fixture(scope="module")
def objaverse_root(tmp_path_factory):
    """``<root>/hf-objaverse-v1`` with GLBs in two shard folders and the LVIS annotations."""
    root = tmp_path_factory.mktemp("home") / ".objaverse"
    shard_a = root / "hf-objaverse-v1" / "glbs" / "000-000"
    shard_b = root / "hf-objaverse-v1" / "glbs" / "000-001"
    shard_a.mkdir(parents=True)
    shard_b.mkdir(parents=True)
    tall = trimesh.creation.box([1.0, 4.0, 1.0])  # tall along glTF's up axis (y), in "units"
    tall.visual.face_colors = [200, 30, 30, 255]
    tall.export(shard_a / f"{UID_TALL}.glb")
    can = trimesh.creation.cylinder(radius=10.0, height=50.0, sections=24)  # axis along z ...
    can.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # ... now y
    can.export(shard_b / f"{UID_CAN}.glb")
    _box_with_fin().export(shard_b / f"{UID_FIN}.glb")
    (shard_b / f"{UID_BROKEN}.glb").write_bytes(b"glTF\x02\x00\x00\x00 this is not a real binary glTF")
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    flat.export(shard_b / f"{UID_FLAT}.glb")
    with gzip.open(root / "hf-objaverse-v1" / "lvis-annotations.json.gz", "wt") as f:
        json.dump({"box": [UID_TALL], "can_(soda)": [UID_CAN, "f" * 32]}, f)
    return root


# ------------------------------------------------------------------------------------- folder


def test_import_folder_reports_bad_files_without_raising(tmp_path):
    trimesh.creation.box([0.05, 0.05, 0.05]).export(tmp_path / "cube.obj")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "garbage.stl").write_bytes(b"\x00\x01 definitely not an STL")
    trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 1, 2]]).export(tmp_path / "flat.ply")
    results = import_mesh_folder(tmp_path, ObjectLoadConfig(scale="keep"))
    by_name = {r.path.name: r for r in results}
    assert sorted(by_name) == ["cube.obj", "flat.ply", "garbage.stl"]
    assert by_name["cube.obj"].ok and by_name["cube.obj"].error is None
    assert np.allclose(by_name["cube.obj"].asset.extents_m, 0.05)
    for bad in ("garbage.stl", "flat.ply"):
        result = by_name[bad]
        assert not result.ok and result.asset is None
        assert str(result.path) in result.error


def test_import_folder_normalizes_to_the_middle_of_the_size_range(tmp_path):
    trimesh.creation.box([10.0, 20.0, 40.0]).export(tmp_path / "big.stl")  # centimetres, say
    (result,) = import_mesh_folder(tmp_path, ObjectLoadConfig(scale="normalize", size_range_m=(0.06, 0.1)))
    assert np.isclose(result.asset.extents_m.max(), 0.08)


def test_import_folder_missing_dir(tmp_path):
    with pytest.raises(AssetError, match="does not exist"):
        import_mesh_folder(tmp_path / "nope", ObjectLoadConfig())


# ---------------------------------------------------------------------------------- objaverse


def test_find_objaverse(objaverse_root, tmp_path, monkeypatch):
    assert find_objaverse(objaverse_root).root == objaverse_root
    assert find_objaverse(objaverse_root / "hf-objaverse-v1").root == objaverse_root
    assert find_objaverse(tmp_path) is None
    monkeypatch.setenv("HOME", str(tmp_path))  # default ~/.objaverse: absent here
    assert find_objaverse() is None
    monkeypatch.setenv("HOME", str(objaverse_root.parent))
    assert find_objaverse().root == objaverse_root


def test_layout_lists_glbs_and_lvis(objaverse_root):
    layout = find_objaverse(objaverse_root)
    paths = layout.glb_paths()
    assert sorted(paths) == sorted([UID_TALL, UID_CAN, UID_FIN, UID_BROKEN, UID_FLAT])
    assert paths[UID_TALL].parent.name == "000-000"
    categories = layout.lvis_categories()
    assert categories[UID_TALL] == "box" and categories[UID_CAN] == "can_(soda)"
    assert categories["f" * 32] == "can_(soda)"  # annotated but not downloaded: still listed


def test_lvis_missing_or_corrupt(objaverse_root, tmp_path):
    layout = ObjaverseLayout(tmp_path)
    assert layout.glb_paths() == {} and layout.lvis_categories() == {}
    (tmp_path / "hf-objaverse-v1").mkdir()
    (tmp_path / "hf-objaverse-v1" / "lvis-annotations.json.gz").write_bytes(b"not gzip")
    with pytest.raises(AssetError, match="lvis-annotations.json.gz"):
        layout.lvis_categories()


def test_load_turns_y_up_into_z_up_and_normalizes(objaverse_root):
    layout = find_objaverse(objaverse_root)
    tall = layout.load(UID_TALL, target_size_m=0.12)
    assert tall.name == UID_TALL
    assert np.allclose(tall.extents_m, [0.03, 0.03, 0.12])  # tall in z now, longest = target
    assert np.allclose(tall.vertices_m.mean(axis=0), 0.0, atol=1e-9)  # object frame: at the COM
    assert np.allclose(np.concatenate(tall.hulls_m).max(axis=0), [0.015, 0.015, 0.06])
    assert np.allclose(np.diag(tall.inertia_kg_m2)[:2], np.diag(tall.inertia_kg_m2)[0])  # z symmetric
    assert tall.inertia_kg_m2[2, 2] < tall.inertia_kg_m2[0, 0]
    assert tall.rgba[0] > 0.7 and tall.rgba[1] < 0.2  # colour from the GLB
    can = layout.load(UID_CAN, target_size_m=0.1, config=ObjectLoadConfig(density_kg_m3=500.0))
    assert np.isclose(can.extents_m[2], 0.1) and np.allclose(can.extents_m[:2], 0.04, atol=1e-3)
    assert np.isclose(can.mass_kg, 500.0 * np.pi * 0.02**2 * 0.1, rtol=0.02)


def test_load_refuses_bad_glbs_naming_them(objaverse_root):
    layout = find_objaverse(objaverse_root)
    paths = layout.glb_paths()
    with pytest.raises(MeshLoadError) as broken:
        layout.load(UID_BROKEN, target_size_m=0.1)
    assert str(paths[UID_BROKEN]) in str(broken.value)
    with pytest.raises(MeshLoadError, match="zero volume") as flat:
        layout.load(UID_FLAT, target_size_m=0.1)
    assert str(paths[UID_FLAT]) in str(flat.value)
    with pytest.raises(MeshLoadError, match="not watertight after repair") as fin:
        layout.load(UID_FIN, target_size_m=0.1, require_watertight=True)
    assert str(paths[UID_FIN]) in str(fin.value)
    kept = layout.load(UID_FIN, target_size_m=0.1)  # by default open meshes keep hull mass
    assert kept.mass_kg > 0.0
    with pytest.raises(AssetError, match="is not in"):
        layout.load("0" * 32, target_size_m=0.1)
