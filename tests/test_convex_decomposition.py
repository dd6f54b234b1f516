"""Tests for zerograsp_env.convex_decomposition: CoACD, its content-hash cache, split bodies."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from zerograsp_env import objects
from zerograsp_env.builtin_objects import builtin_object_asset
from zerograsp_env.cache import atomic_write_bytes
from zerograsp_env.convex_decomposition import MAX_HULL_VERTICES, convex_decomposition
from zerograsp_env.objects import ObjectAsset, load_object_asset

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def builtins(private_cache) -> dict[str, ObjectAsset]:
    return {name: builtin_object_asset(name) for name in ("u_block", "l_block")}


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("ZEROGRASP_CACHE", str(root))
    return root


def test_object_assets_take_their_hulls_from_the_decomposition_cache(fresh_cache, builtins, monkeypatch):
    """An asset's collision hulls are the content-hash cache entry of its mesh: loading the same
    mesh from a file reuses it (CoACD does not run again) and gives the same hulls."""
    from zerograsp_env import convex_decomposition as cd

    mesh = builtins["u_block"].trimesh()
    first = objects.make_object_asset(mesh, name="u", source="test")
    assert len(list((fresh_cache / "coacd").glob("*.npz"))) == 1 and len(first.hulls_m) >= 2
    assert all(len(h) <= MAX_HULL_VERTICES for h in first.hulls_m)

    def no_coacd(*args, **kwargs):
        raise AssertionError("CoACD ran although the decomposition is cached")

    monkeypatch.setattr(cd, "_run_coacd", no_coacd)
    second = objects.make_object_asset(mesh.copy(), name="u again", source="test")
    assert len(second.hulls_m) == len(first.hulls_m)
    for a, b in zip(first.hulls_m, second.hulls_m):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_coacd_is_imported_only_when_it_runs():
    """CoACD loaded before Pinocchio breaks its URDF parser, so importing objects must not load it."""
    code = (
        "import sys, zerograsp_env.objects, zerograsp_env.builtin_objects, "
        "zerograsp_env.convex_decomposition; assert 'coacd' not in sys.modules, 'coacd imported'"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr



def test_convex_decomposition_is_cached_by_content(fresh_cache, builtins, monkeypatch):
    from zerograsp_env import convex_decomposition as cd

    mesh = builtins["u_block"].trimesh()
    first = convex_decomposition(mesh)
    files = list((fresh_cache / "coacd").glob("*.npz"))
    assert len(files) == 1 and len(files[0].stem) == 24
    assert not list((fresh_cache / "coacd").glob("*.tmp"))  # written atomically

    # The second call is a cache hit: it reads the entry and never runs CoACD.
    runs = []
    with monkeypatch.context() as m:
        m.setattr(cd, "_run_coacd", lambda *a, **k: runs.append(a) or [])
        second = convex_decomposition(mesh)
    assert runs == []
    assert len(second) == len(first) >= 2
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)

    # Scale and position do not change the cache key: same entry, hulls scaled back.
    moved = mesh.copy()
    moved.apply_scale(3.0)
    moved.apply_translation([1.0, -2.0, 0.5])
    third = convex_decomposition(moved)
    assert len(list((fresh_cache / "coacd").glob("*.npz"))) == 1
    for a, b in zip(first, third):
        np.testing.assert_allclose(a * 3.0 + [1.0, -2.0, 0.5], b, atol=1e-7)

    # Other settings are another entry.
    convex_decomposition(mesh, threshold=0.1)
    assert len(list((fresh_cache / "coacd").glob("*.npz"))) == 2


def test_convex_mesh_skips_coacd(fresh_cache):
    hulls = convex_decomposition(trimesh.creation.icosphere(2, radius=0.03))
    assert len(hulls) == 1 and len(hulls[0]) == 162
    assert not (fresh_cache / "coacd").exists() or not any((fresh_cache / "coacd").iterdir())


def test_corrupt_cache_entry_is_recomputed(fresh_cache, builtins):
    mesh = builtins["l_block"].trimesh()
    first = convex_decomposition(mesh)
    (entry,) = (fresh_cache / "coacd").glob("*.npz")
    entry.write_bytes(b"not an npz")
    again = convex_decomposition(mesh)
    assert len(again) == len(first)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)


def test_separate_bodies_are_decomposed_separately(tmp_path, fresh_cache):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((0.04, 0.04, 0.04)))
    scene.add_geometry(
        trimesh.creation.box((0.02, 0.02, 0.06)), transform=trimesh.transformations.translation_matrix([0.08, 0, 0])
    )
    path = tmp_path / "two_boxes.glb"
    scene.export(path)
    asset = load_object_asset(path)
    assert len(asset.hulls_m) == 2  # each box is its own hull, the gap between stays free
    assert asset.extents_m == pytest.approx([0.11, 0.04, 0.06])
    assert asset.mass_kg == pytest.approx(400.0 * (0.04**3 + 0.02 * 0.02 * 0.06))


def _phantom_depth_m(mesh: trimesh.Trimesh, hulls, n: int = 40000) -> float:
    """Largest distance to the surface of a point inside some hull but outside the mesh [m]."""
    from scipy.spatial import Delaunay

    points = np.random.default_rng(0).uniform(mesh.bounds[0], mesh.bounds[1], (n, 3))
    in_hulls = np.zeros(n, dtype=bool)
    for hull in hulls:
        in_hulls |= Delaunay(hull).find_simplex(points) >= 0
    phantom = points[in_hulls & ~mesh.contains(points)]
    return float(np.max(np.abs(trimesh.proximity.signed_distance(mesh, phantom)))) if len(phantom) else 0.0


def test_max_concavity_bounds_the_phantom_wall_of_a_large_bowl(fresh_cache):
    """A 17 cm thin-walled bowl: at the relative threshold alone (0.05 of its size: 8.5 mm) its
    hulls may bridge part of the cavity; the absolute concavity bound (3 mm) takes a finer
    threshold and a larger hull budget, and keeps the hulls within a few mm of the wall (a rim
    grasp fits). Measured on 2026-12-24: without the bound 15 hulls reaching 10.3 mm into the
    cavity, with it 42 hulls and 4.2 mm. Only the bounded run is repeated here (CoACD takes
    20-40 s per run on this bowl)."""
    angles = np.linspace(0.0, np.pi / 2, 9)
    outer = np.c_[0.085 * np.sin(angles), 0.05 * (1.0 - np.cos(angles))]
    inner = np.c_[0.081 * np.sin(angles), 0.004 + 0.046 * (1.0 - np.cos(angles))][::-1]
    profile = np.vstack([[0.0, 0.0], outer[1:], inner[:-1], [0.0, 0.004]])
    bowl = trimesh.creation.revolve(profile, sections=24)
    assert bowl.is_watertight and bowl.volume > 0
    fine = convex_decomposition(bowl, threshold=0.05, max_convex_hulls=16, max_concavity=0.003)
    assert 16 < len(fine) <= 64  # only the bound's finer pass may exceed the 16-hull budget
    assert _phantom_depth_m(bowl, fine) < 0.0055


def test_atomic_write_keeps_the_old_file_on_failure_and_uses_unique_temp_names(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "entry.npz"
    assert atomic_write_bytes(path, b"old") == path and path.read_bytes() == b"old"  # parents made
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # fails while writing the temporary file
    assert path.read_bytes() == b"old" and sorted(p.name for p in path.parent.iterdir()) == ["entry.npz"]

    import os

    sources = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda src, dst: sources.append(src) or real_replace(src, dst))
    atomic_write_bytes(str(path), b"new 1")
    atomic_write_bytes(path, b"new 2")
    assert path.read_bytes() == b"new 2"
    assert len(set(sources)) == 2 and all(Path(s).parent == path.parent for s in sources)  # no fixed .tmp name
