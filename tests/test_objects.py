"""Tests for zerograsp_env.objects and zerograsp_env.builtin_objects.

The convex decomposition and its cache are tested in test_convex_decomposition.py, mesh repair
and mass properties in test_mesh_repair.py.

CoACD is slow, so the built-ins and the shipped metric meshes are loaded once per module with a
module-wide temporary cache; tests of the cache itself use their own empty cache directory.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, Delaunay

from zerograsp_env.builtin_objects import (
    builtin_object_asset,
    builtin_object_assets,
    builtin_object_names,
)
from zerograsp_env.errors import AssetError, MeshLoadError, ZeroGraspError
from zerograsp_env.objects import (
    MAX_HULL_VERTICES,
    ObjectAsset,
    ObjectLoadConfig,
    find_mesh_files,
    load_object_asset,
    make_object_asset,
    object_names_for_files,
)

NON_CONVEX_BUILTINS = ("l_block", "t_block", "u_block", "ring", "cup", "dumbbell")
PANDA_OPENING_M = 0.08


@pytest.fixture(scope="module")
def builtins() -> dict[str, ObjectAsset]:
    """The built-in objects through the user cache, which the env tests fill anyway: their
    decompositions are computed once per machine, not again for this module."""
    return {a.name: a for a in builtin_object_assets()}


@pytest.fixture(scope="module")
def metric_assets(metric_object_dir) -> dict[str, ObjectAsset]:
    """The shipped metric objects, loaded from their decompositions in the user cache (filled
    once per run by conftest's ``metric_object_dir``, shared with the evaluation tests that run on
    them, so CoACD runs once per machine)."""
    return {p.stem: load_object_asset(p) for p in find_mesh_files(metric_object_dir)}


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("ZEROGRASP_CACHE", str(root))
    return root


def _write_obj(path: Path, mesh: trimesh.Trimesh, mtl_kd: tuple[float, float, float] | None = None):
    lines = []
    if mtl_kd is not None:
        mtl = path.with_suffix(".mtl")
        mtl.write_text(f"newmtl paint\nKd {mtl_kd[0]} {mtl_kd[1]} {mtl_kd[2]}\n")
        lines += [f"mtllib {mtl.name}", "usemtl paint"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def _check_asset(asset: ObjectAsset, mass_range_kg: tuple[float, float]) -> None:
    """Invariants every object must satisfy, whatever its source."""
    assert asset.vertices_m.dtype == np.float64 and asset.vertices_m.shape[1] == 3
    assert asset.faces.dtype == np.int32 and asset.faces.shape[1] == 3
    mesh = asset.trimesh()
    assert mesh.is_watertight
    assert np.allclose(mesh.center_mass, 0.0, atol=1e-6)
    assert mass_range_kg[0] <= asset.mass_kg <= mass_range_kg[1]
    inertia = asset.inertia_kg_m2
    assert inertia.shape == (3, 3) and np.allclose(inertia, inertia.T)
    eig = np.linalg.eigvalsh(inertia)
    assert np.all(eig > 0)
    assert eig[2] <= eig[0] + eig[1] + 1e-12  # triangle inequality of principal moments
    assert asset.rgba.shape == (4,) and np.all((0 <= asset.rgba) & (asset.rgba <= 1))
    assert len(asset.hulls_m) >= 1
    lo, hi = asset.vertices_m.min(axis=0), asset.vertices_m.max(axis=0)
    tol = 0.01 * float(np.max(hi - lo)) + 1e-4
    for hull in asset.hulls_m:
        assert hull.dtype == np.float64 and hull.shape[1] == 3
        assert 4 <= len(hull) <= MAX_HULL_VERTICES
        assert ConvexHull(hull).volume > 0  # not coplanar
        assert np.all(hull >= lo - tol) and np.all(hull <= hi + tol)


# --------------------------------------------------------------------------------------------
# Built-ins


def test_builtin_names_are_unique_and_about_a_dozen():
    names = builtin_object_names()
    assert 10 <= len(names) <= 16
    assert len(set(names)) == len(names)


@pytest.mark.parametrize("name", builtin_object_names())
def test_builtin_object_is_valid_and_graspable(builtins, name):
    asset = builtins[name]
    assert asset.name == name and asset.source == f"builtin:{name}"
    _check_asset(asset, mass_range_kg=(0.045, 0.4))
    assert np.min(asset.extents_m) < PANDA_OPENING_M - 0.01
    with pytest.raises(dataclasses.FrozenInstanceError):
        asset.mass_kg = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        asset.vertices_m[0, 0] = 1.0


def test_builtin_colours_are_distinct(builtins):
    colours = np.array([a.rgba for a in builtins.values()])
    gaps = np.linalg.norm(colours[:, None] - colours[None], axis=-1)
    assert np.min(gaps[~np.eye(len(colours), dtype=bool)]) > 0.05


def test_non_convex_builtins_keep_their_holes_open(builtins):
    for name in NON_CONVEX_BUILTINS:
        assert len(builtins[name].hulls_m) >= 2, name

    def inside_any_hull(asset: ObjectAsset, point: np.ndarray) -> bool:
        return any(Delaunay(h).find_simplex(point) >= 0 for h in asset.hulls_m)

    cup = builtins["cup"]
    floor = cup.vertices_m[:, 2].min()
    assert not inside_any_hull(cup, np.array([0.0, 0.0, floor + 0.05]))  # inside the cup
    ring = builtins["ring"]
    assert not inside_any_hull(ring, np.zeros(3))  # the ring's hole (its centre of mass)


@pytest.mark.parametrize("name", NON_CONVEX_BUILTINS)
def test_non_convex_builtins_collide_as_the_pieces_they_are_built_from(name, fresh_cache):
    """No CoACD run, on an empty cache: boxes, sectors and convex runs of a profile, covering the
    surface within the pieces' 1.5 mm sagitta and reaching no further outside the solid."""
    from zerograsp_env import builtin_objects
    from zerograsp_env.convex_decomposition import decomposition_tally

    builtin_objects.builtin_object_asset.cache_clear()
    try:
        with decomposition_tally() as tally:
            asset = builtin_object_asset(name)
    finally:
        builtin_objects.builtin_object_asset.cache_clear()  # the other tests' assets come from the user cache
    assert tally["coacd_runs"] == 0 and not list(fresh_cache.rglob("*.npz"))
    spec = builtin_objects._SPECS[name]
    mesh, pieces = spec.make(), spec.pieces()
    assert len(asset.hulls_m) == len(pieces)
    hull_mesh = trimesh.util.concatenate([trimesh.convex.convex_hull(h + mesh.center_mass) for h in asset.hulls_m])
    uncovered = np.maximum(0.0, -trimesh.proximity.signed_distance(hull_mesh, mesh.sample(800, seed=1)))
    assert uncovered.max() < 0.0016, f"{name}: surface {uncovered.max() * 1000:.2f} mm outside the hulls"
    probe = np.random.default_rng(0).uniform(mesh.bounds[0], mesh.bounds[1], (8000, 3))
    inside = np.zeros(len(probe), bool)
    for h in asset.hulls_m:
        inside |= Delaunay(h + mesh.center_mass).find_simplex(probe) >= 0
    phantom = probe[inside & ~mesh.contains(probe)]
    depth = np.abs(trimesh.proximity.signed_distance(mesh, phantom)).max() if len(phantom) else 0.0
    assert depth < 0.0016, f"{name}: a hull reaches {depth * 1000:.2f} mm outside the solid"


def test_unknown_builtin_lists_valid_names():
    with pytest.raises(ZeroGraspError, match="cube_5cm"):
        builtin_object_asset("no_such_object")


def test_builtins_simulate_in_mujoco(builtins):
    """All hulls compile as MuJoCo meshes and each object comes to rest on a plane."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1])
    for k, asset in enumerate(builtins.values()):
        body = spec.worldbody.add_body(name=asset.name, pos=[0.2 * (k % 5), 0.2 * (k // 5), 0.1])
        body.add_freejoint()
        body.mass = asset.mass_kg
        principal, axes = np.linalg.eigh(asset.inertia_kg_m2)
        if np.linalg.det(axes) < 0:
            axes[:, 0] *= -1
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, axes.flatten())
        body.ipos, body.iquat, body.inertia = [0, 0, 0], quat, principal
        body.explicitinertial = True
        for i, hull in enumerate(asset.hulls_m):
            spec.add_mesh(name=f"{asset.name}_{i}", uservert=hull.flatten())
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{asset.name}_{i}")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=1500)  # 3 s at the default 2 ms step
    assert np.all(np.isfinite(data.qpos))
    for asset in builtins.values():
        assert model.body(asset.name).mass[0] == pytest.approx(asset.mass_kg)
        z = data.body(asset.name).xpos[2]
        assert 0.0 < z < 0.08, asset.name  # resting on the plane, not fallen through
        assert np.linalg.norm(data.body(asset.name).cvel[3:]) < 0.05, asset.name


# --------------------------------------------------------------------------------------------
# Loading files


def test_obj_material_colour_is_read(tmp_path, fresh_cache):
    path = _write_obj(tmp_path / "red_box.obj", trimesh.creation.box((0.05, 0.04, 0.03)), (0.8, 0.2, 0.1))
    asset = load_object_asset(path)
    np.testing.assert_allclose(asset.rgba, [0.8, 0.2, 0.1, 1.0], atol=1 / 255)
    assert asset.name == "red_box" and asset.source == str(path)


def test_obj_texture_colour_is_read(tmp_path, fresh_cache):
    from PIL import Image

    mesh = trimesh.creation.box((0.05, 0.05, 0.05))
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (8, 8), (40, 200, 90)))
    path = tmp_path / "textured.obj"
    mesh.export(path)  # writes textured.obj, material.mtl and a PNG beside it
    asset = load_object_asset(path)
    np.testing.assert_allclose(asset.rgba, [40 / 255, 200 / 255, 90 / 255, 1.0], atol=1 / 255)
    assert asset.trimesh().is_watertight  # UV seams do not split the solid
    assert asset.mass_kg == pytest.approx(400.0 * 0.05**3)


def test_ply_vertex_colours_are_read(tmp_path, fresh_cache):
    mesh = trimesh.creation.box((0.05, 0.05, 0.05))
    mesh.visual.vertex_colors = np.tile([[0, 128, 255, 255]], (len(mesh.vertices), 1))
    path = tmp_path / "blue.ply"
    mesh.export(path)
    asset = load_object_asset(path)
    np.testing.assert_allclose(asset.rgba, [0, 128 / 255, 1, 1], atol=1 / 255)


def test_default_colour_is_deterministic_per_name(tmp_path, fresh_cache):
    path = tmp_path / "plain.stl"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(path)
    a = load_object_asset(path, name="one")
    b = load_object_asset(path, name="one")
    c = load_object_asset(path, name="two")
    np.testing.assert_array_equal(a.rgba, b.rgba)
    assert not np.array_equal(a.rgba, c.rgba)


@pytest.mark.parametrize("name", ["mug", "can", "box", "blob"])
def test_shipped_metric_objects_load_with_keep(metric_assets, metric_object_dir, name):
    asset = metric_assets[name]
    _check_asset(asset, mass_range_kg=(0.03, 0.5))
    raw = trimesh.load(metric_object_dir / f"{name}.obj", force="mesh")
    np.testing.assert_allclose(asset.extents_m, raw.extents, atol=1e-9)  # "keep": metres kept
    kd_line = next(l for l in (metric_object_dir / f"{name}.mtl").read_text().splitlines() if l.startswith("Kd"))
    kd = [float(x) for x in kd_line.split()[1:]]
    np.testing.assert_allclose(asset.rgba[:3], kd, atol=1 / 255)
    assert (metric_object_dir / f"{name}.obj").stat().st_size < 200_000


def test_normalize_scales_longest_extent(tmp_path, fresh_cache):
    path = tmp_path / "box_in_mm.stl"
    trimesh.creation.box((50.0, 30.0, 20.0)).export(path)  # millimetres
    config = ObjectLoadConfig(scale="normalize")
    asset = load_object_asset(path, config, target_size_m=0.1)
    np.testing.assert_allclose(asset.extents_m, [0.1, 0.06, 0.04], atol=1e-9)
    assert asset.mass_kg == pytest.approx(400.0 * 0.1 * 0.06 * 0.04)
    with pytest.raises(ValueError, match="target_size_m"):
        load_object_asset(path, config)
    with pytest.raises(ValueError, match="target_size_m"):
        load_object_asset(path, config, target_size_m=-1.0)


def test_keep_refuses_non_metric_sizes(tmp_path, fresh_cache):
    path = tmp_path / "box_in_mm.stl"
    trimesh.creation.box((50.0, 30.0, 20.0)).export(path)
    with pytest.raises(MeshLoadError, match="box_in_mm.stl.*normalize"):
        load_object_asset(path)
    small = tmp_path / "speck.stl"
    trimesh.creation.box((0.001, 0.001, 0.001)).export(small)
    with pytest.raises(MeshLoadError, match="speck.stl"):
        load_object_asset(small)


def test_keep_keeps_size_and_recentres(tmp_path, fresh_cache):
    mesh = trimesh.creation.box((0.05, 0.04, 0.03))
    mesh.apply_translation([0.3, -0.2, 1.0])
    path = tmp_path / "offset_box.stl"
    mesh.export(path)
    asset = load_object_asset(path, ObjectLoadConfig(density_kg_m3=1000.0), target_size_m=0.5)
    np.testing.assert_allclose(asset.extents_m, [0.05, 0.04, 0.03], atol=1e-6)  # STL: float32
    np.testing.assert_allclose(asset.vertices_m.mean(axis=0), 0.0, atol=1e-6)
    assert asset.mass_kg == pytest.approx(1000.0 * 0.05 * 0.04 * 0.03, rel=1e-5)
    expected_ixx = asset.mass_kg * (0.04**2 + 0.03**2) / 12
    assert asset.inertia_kg_m2[0, 0] == pytest.approx(expected_ixx, rel=1e-5)


def test_open_and_inside_out_meshes_are_repaired(tmp_path, fresh_cache):
    rng = np.random.default_rng(0)
    box = trimesh.creation.box((0.06, 0.04, 0.05))
    expected = 400.0 * 0.06 * 0.04 * 0.05
    flipped = box.faces.copy()
    flip = rng.random(len(flipped)) < 0.5
    flipped[flip] = flipped[flip][:, ::-1]
    messy = _write_obj(tmp_path / "messy.obj", trimesh.Trimesh(box.vertices, flipped, process=False))
    open_box = _write_obj(tmp_path / "open.obj", trimesh.Trimesh(box.vertices, box.faces[2:], process=False))
    inverted = _write_obj(tmp_path / "inverted.obj", trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False))
    for path in (messy, open_box, inverted):
        asset = load_object_asset(path)
        assert asset.trimesh().is_watertight, path.name
        assert asset.mass_kg == pytest.approx(expected), path.name


def test_unrepairable_open_mesh_uses_convex_hull_mass(tmp_path, fresh_cache, monkeypatch):
    monkeypatch.setattr(trimesh.repair, "fill_holes", lambda mesh, **kwargs: False)
    box = trimesh.creation.box((0.06, 0.04, 0.05))
    path = _write_obj(tmp_path / "open.obj", trimesh.Trimesh(box.vertices, box.faces[2:], process=False))
    asset = load_object_asset(path)
    assert not asset.trimesh().is_watertight
    assert asset.mass_kg == pytest.approx(400.0 * 0.06 * 0.04 * 0.05)
    assert np.all(np.linalg.eigvalsh(asset.inertia_kg_m2) > 0)


@pytest.mark.parametrize(
    "filename, content",
    [
        ("garbage.obj", bytes(range(256)) * 40),
        ("garbage.stl", b"\x00\xff\x13" * 300),
        ("garbage.glb", b"glTF" + b"\x07" * 100),
        ("empty.obj", b""),
        ("points_only.obj", b"v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\n"),
        ("nan.obj", b"v 0 0 0\nv nan 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n"),
        ("flat.obj", b"v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0.1 0.1 0\nf 1 2 3\nf 2 4 3\n"),
    ],
)
def test_bad_files_raise_mesh_load_error_naming_the_file(tmp_path, fresh_cache, filename, content):
    path = tmp_path / filename
    path.write_bytes(content)
    with pytest.raises(MeshLoadError, match=filename.replace(".", r"\.")):
        load_object_asset(path)


def test_missing_file_raises_mesh_load_error(tmp_path):
    with pytest.raises(MeshLoadError, match="missing_mug.obj"):
        load_object_asset(tmp_path / "missing_mug.obj")


def test_make_object_asset_rejects_faceless_mesh():
    with pytest.raises(MeshLoadError, match="builtin:nothing"):
        make_object_asset(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int)), "nothing", "builtin:nothing")


def test_config_rejects_unknown_scale_mode():
    with pytest.raises(ZeroGraspError, match="normalize"):
        ObjectLoadConfig(scale="meters")


# --------------------------------------------------------------------------------------------
# Finding files


def test_find_mesh_files_is_recursive_sorted_and_case_insensitive(tmp_path):
    for rel in ["b/mug.obj", "a/deep/er/can.STL", "c.ply", "d/e.glb", "f.gltf", "a/notes.txt", "b/mug.mtl"]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    found = find_mesh_files(tmp_path)
    rel = [p.relative_to(tmp_path).as_posix() for p in found]
    assert rel == ["a/deep/er/can.STL", "b/mug.obj", "c.ply", "d/e.glb", "f.gltf"]


def test_find_mesh_files_errors_name_the_directory(tmp_path):
    with pytest.raises(AssetError, match="nowhere"):
        find_mesh_files(tmp_path / "nowhere")
    (tmp_path / "only_text").mkdir()
    (tmp_path / "only_text" / "readme.txt").write_text("hi")
    with pytest.raises(AssetError, match="only_text"):
        find_mesh_files(tmp_path / "only_text")


def test_object_names_are_unique():
    names = object_names_for_files(
        ["ycb/003_cracker/textured.obj", "ycb/004_sugar/textured.obj", "other/mug.obj"]
    )
    assert names == ["003_cracker/textured", "004_sugar/textured", "mug"]
    assert object_names_for_files(["x/a.obj", "x/a.obj"]) == ["x/a", "x/a#2"]
