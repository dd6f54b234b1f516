"""Tests for zerograsp_env.urdf_objects: single-link URDF objects and URDF folders in the env.

Every URDF and mesh is written into tmp_path by the tests; one test uses the clutter-removal set
in ``../shared/benchmarks`` when that folder exists (it is never copied into the repository).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import shapely.geometry
import trimesh

import zerograsp_env.convex_decomposition as convex_decomposition_module
import zerograsp_env.urdf_objects as urdf_objects_module
from zerograsp_env.errors import AssetError, MeshLoadError
from zerograsp_env.object_pool import ObjectPool
from zerograsp_env.scene import object_body_name
from zerograsp_env.urdf_objects import is_convex_mesh, load_urdf_object_asset, parse_urdf

SHARED = Path(__file__).resolve().parents[2] / "shared"
PACKED_TEST = SHARED / "benchmarks" / "clutter-objects" / "packed" / "test"
SMALL = dict(width=160, height=120)


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("ZEROGRASP_CACHE", str(root))
    return root


@pytest.fixture
def coacd_calls(monkeypatch) -> list[int]:
    """Counts CoACD runs (each call appends its face count) while still running CoACD."""
    calls: list[int] = []
    real = convex_decomposition_module._run_coacd

    def counted(unit_vertices, faces, threshold, max_hulls):
        calls.append(len(faces))
        return real(unit_vertices, faces, threshold, max_hulls)

    monkeypatch.setattr(convex_decomposition_module, "_run_coacd", counted)
    return calls


def _write_obj(path: Path, mesh: trimesh.Trimesh) -> Path:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def _write_urdf(
    directory: Path,
    name: str,
    visual: str | None,
    collision: str | None = None,
    mass: float | None = 0.25,
    friction: str = '<contact><lateral_friction value="0.8"/></contact>',
    scale: str | None = None,
    material: str = "",
) -> Path:
    scale_attr = "" if scale is None else f' scale="{scale}"'
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">\n  <link name="base_link">', f"    {friction}"]
    if mass is not None:
        inertia = '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/>'  # placeholder, as in the sets
        parts.append(f'    <inertial><mass value="{mass}"/>{inertia}</inertial>')
    if visual is not None:
        parts.append(f'    <visual><geometry><mesh filename="{visual}"{scale_attr}/></geometry>{material}</visual>')
    if collision is not None:
        parts.append(f'    <collision><geometry><mesh filename="{collision}"{scale_attr}/></geometry></collision>')
    parts.append("  </link>\n</robot>\n")
    path = directory / f"{name}.urdf"
    path.write_text("\n".join(parts))
    return path


def _box_urdf(directory: Path, name: str = "box", **kwargs) -> Path:
    """A 8 x 6 x 4 cm box as visual and collision mesh (collision: the 8 corners only)."""
    box = trimesh.creation.box(extents=(0.08, 0.06, 0.04))
    _write_obj(directory / f"{name}_visual.obj", box.subdivide())
    _write_obj(directory / f"{name}_collision.obj", box)
    return _write_urdf(directory, name, f"{name}_visual.obj", f"{name}_collision.obj", **kwargs)


def _l_prism() -> trimesh.Trimesh:
    """An L-shaped prism (6 x 6 cm, arms 2 cm thick, 3 cm high): clearly not convex."""
    outline = [(0.0, 0.0), (0.06, 0.0), (0.06, 0.02), (0.02, 0.02), (0.02, 0.06), (0.0, 0.06)]
    return trimesh.creation.extrude_polygon(shapely.geometry.Polygon(outline), 0.03)


def _body_mass(env, index: int) -> float:
    model = env.unwrapped.sim.model
    return float(model.body_mass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, object_body_name(index))])


# --------------------------------------------------------------------------------------------
# Loading


def test_convex_collision_mesh_is_used_as_is_with_urdf_mass_friction_and_scale(
    tmp_path, fresh_cache, coacd_calls, monkeypatch
):
    decompositions = []
    real = urdf_objects_module.convex_decomposition
    monkeypatch.setattr(
        urdf_objects_module, "convex_decomposition", lambda *a, **k: decompositions.append(1) or real(*a, **k)
    )
    path = _box_urdf(
        tmp_path, mass=0.3, scale="0.5 0.5 0.5",
        material='<material name="red"><color rgba="0.9 0.1 0.1 1"/></material>',
    )
    asset = load_urdf_object_asset(path)

    assert coacd_calls == [] and decompositions == []
    assert asset.name == "box" and asset.source == str(path)
    assert asset.mass_kg == pytest.approx(0.3) and asset.friction == pytest.approx(0.8)
    np.testing.assert_allclose(asset.rgba, [0.9, 0.1, 0.1, 1.0])
    np.testing.assert_allclose(np.sort(asset.extents_m), [0.02, 0.03, 0.04], atol=1e-9)
    assert len(asset.hulls_m) == 1 and len(asset.hulls_m[0]) == 8
    hull = asset.hulls_m[0]
    np.testing.assert_allclose(hull.max(axis=0) - hull.min(axis=0), [0.04, 0.03, 0.02], atol=1e-9)
    np.testing.assert_allclose(hull.mean(axis=0), 0.0, atol=1e-9)  # same frame as the surface
    # Inertia of the (scaled) box at the URDF's mass, not the URDF's placeholder ixx = 1.
    a, b, c = 0.04, 0.03, 0.02
    expected = 0.3 / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(np.diag(asset.inertia_kg_m2), expected, rtol=1e-6)


def test_without_collision_the_visual_is_decomposed_and_contact_coefficients_give_friction(tmp_path, fresh_cache):
    _write_obj(tmp_path / "l.obj", _l_prism())
    path = _write_urdf(tmp_path, "l", "l.obj", None, mass=None, friction='<contact_coefficients mu="0.4"/>')
    asset = load_urdf_object_asset(path)
    assert asset.friction == pytest.approx(0.4)
    assert asset.mass_kg == pytest.approx(400.0 * _l_prism().volume)  # default density
    assert len(asset.hulls_m) >= 2


def test_non_convex_collision_mesh_is_decomposed_and_cached(tmp_path, fresh_cache, coacd_calls):
    _write_obj(tmp_path / "l_visual.obj", _l_prism().subdivide())
    _write_obj(tmp_path / "l_collision.obj", _l_prism())
    path = _write_urdf(tmp_path, "l", "l_visual.obj", "l_collision.obj", mass=0.1)
    assert not is_convex_mesh(_l_prism()) and is_convex_mesh(trimesh.creation.box())

    first = load_urdf_object_asset(path)
    assert len(coacd_calls) == 1 and len(first.hulls_m) >= 2
    union = sum(trimesh.convex.convex_hull(h).volume for h in first.hulls_m)
    assert union < 0.9 * trimesh.convex.convex_hull(first.vertices_m).volume  # the notch stays open

    second = load_urdf_object_asset(path)  # content-hash cache: no CoACD
    assert len(coacd_calls) == 1
    assert len(second.hulls_m) == len(first.hulls_m)
    for h1, h2 in zip(first.hulls_m, second.hulls_m):
        np.testing.assert_allclose(h1, h2, atol=1e-9)


def test_union_of_convex_pieces_keeps_every_piece_without_coacd(tmp_path, fresh_cache, coacd_calls):
    """V-HACD-style collision meshes (as in the clutter sets): disjoint convex pieces in one file."""
    blocks = [trimesh.creation.box(extents=(0.02, 0.02, 0.03)) for _ in range(20)]
    for k, block in enumerate(blocks):  # a ring of 20 touching blocks: more than max_convex_hulls
        angle = 2.0 * np.pi * k / len(blocks)
        block.apply_translation([0.05 * np.cos(angle), 0.05 * np.sin(angle), 0.0])
    _write_obj(tmp_path / "ring_visual.obj", _l_prism())
    _write_obj(tmp_path / "ring_collision.obj", trimesh.util.concatenate(blocks))
    path = _write_urdf(tmp_path, "ring", "ring_visual.obj", "ring_collision.obj")
    asset = load_urdf_object_asset(path)
    assert coacd_calls == []
    assert len(asset.hulls_m) == 20 and all(len(h) == 8 for h in asset.hulls_m)


@pytest.mark.parametrize(
    "text, message",
    [
        ('<?xml version="1.0"?>\n<robot name="x"><link name="a">', "not valid XML"),
        ('<robot name="x"></robot>', "no <link>"),
        ('<robot name="x"><link name="a"><inertial><mass value="1"/></inertial></link></robot>', "no <visual>"),
        ('<robot name="x"><link name="a"><visual><geometry/></visual></link></robot>', "no <geometry>"),
        ('<robot name="x"><link name="a"/><link name="b"/></robot>', "2 links"),
    ],
)
def test_broken_urdf_raises_naming_the_file(tmp_path, text, message):
    path = tmp_path / "broken.urdf"
    path.write_text(text)
    with pytest.raises(MeshLoadError, match=message) as info:
        load_urdf_object_asset(path)
    assert str(path) in str(info.value)


def test_missing_or_unreadable_mesh_raises_naming_the_files(tmp_path):
    path = _write_urdf(tmp_path, "ghost", "ghost_visual.obj")
    with pytest.raises(MeshLoadError, match="ghost_visual.obj") as info:
        load_urdf_object_asset(path)
    assert str(path) in str(info.value) and "does not exist" in str(info.value)

    (tmp_path / "junk.obj").write_text("this is not a mesh\n")
    path = _write_urdf(tmp_path, "junk", "junk.obj")
    with pytest.raises(MeshLoadError, match="junk.obj") as info:
        load_urdf_object_asset(path)
    assert str(path) in str(info.value)

    with pytest.raises(AssetError, match="nowhere.urdf"):
        parse_urdf(tmp_path / "nowhere.urdf")


def test_pool_takes_urdfs_as_objects_and_not_their_meshes(tmp_path, fresh_cache):
    _box_urdf(tmp_path, "a")
    (tmp_path / "sub").mkdir()
    _box_urdf(tmp_path / "sub", "b", mass=0.5)
    pool = ObjectPool(tmp_path)
    assert pool.names == ["a", "b"]
    objects = pool.sample(2, np.random.default_rng(0))
    assert sorted(o.mass_kg for o in objects) == pytest.approx([0.25, 0.5])


# --------------------------------------------------------------------------------------------
# Environment


def test_env_resets_with_the_urdf_mass_and_friction(tmp_path, fresh_cache):
    _box_urdf(tmp_path, mass=0.37)  # lateral_friction 0.8
    env = gym.make("ZeroGraspPick-v0", object_dir=tmp_path, num_objects=1, **SMALL)
    try:
        obs, info = env.reset(seed=0)
        assert info["object_names"] == ["box"]
        assert _body_mass(env, 0) == pytest.approx(0.37)
        model = env.unwrapped.sim.model
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, object_body_name(0))
        hulls = (model.geom_bodyid == body) & (model.geom_contype > 0)  # the collision hulls
        frictions = model.geom_friction[hulls, 0]
        assert len(frictions) and np.allclose(frictions, 0.8)
        assert set(np.unique(obs["segmentation"])) == {0, 1}
    finally:
        env.close()


@pytest.mark.skipif(
    not PACKED_TEST.is_dir(),
    reason=f"benchmark object set not present at {PACKED_TEST} (see ../shared/benchmarks/README.md)",
)
def test_env_resets_with_packed_test_objects(fresh_cache):
    env = gym.make("ZeroGraspPick-v0", object_dir=PACKED_TEST, num_objects=3, **SMALL)
    try:
        _, info = env.reset(seed=1)
        names = info["object_names"]
        assert len(names) == 3 and all((PACKED_TEST / f"{n}.urdf").is_file() for n in names)
        for i, n in enumerate(names):
            assert _body_mass(env, i) == pytest.approx(parse_urdf(PACKED_TEST / f"{n}.urdf").mass_kg)
    finally:
        env.close()
