"""Tests for zerograsp_env.convex_decomposition: CoACD, its content-hash cache, split bodies."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from zerograsp_env import objects
from zerograsp_env.builtin_objects import builtin_object_asset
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


def test_objects_module_re_exports_the_decomposition():
    assert objects.convex_decomposition is convex_decomposition
    assert objects.MAX_HULL_VERTICES == MAX_HULL_VERTICES


def test_coacd_is_imported_only_when_it_runs():
    """CoACD loaded before Pinocchio breaks its URDF parser, so importing objects must not load it."""
    code = (
        "import sys, zerograsp_env.objects, zerograsp_env.builtin_objects, "
        "zerograsp_env.convex_decomposition; assert 'coacd' not in sys.modules, 'coacd imported'"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr



def test_convex_decomposition_is_cached_by_content(fresh_cache, builtins):
    mesh = builtins["u_block"].trimesh()
    t0 = time.perf_counter()
    first = convex_decomposition(mesh)
    t_first = time.perf_counter() - t0
    files = list((fresh_cache / "coacd").glob("*.npz"))
    assert len(files) == 1 and len(files[0].stem) == 24

    t0 = time.perf_counter()
    second = convex_decomposition(mesh)
    t_second = time.perf_counter() - t0
    assert len(second) == len(first) >= 2
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    assert t_second < 0.5 * t_first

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
    """A 17 cm thin-walled bowl: the relative threshold alone fills part of its cavity; the
    absolute concavity bound keeps the hulls within a few mm of the wall (a rim grasp fits)."""
    angles = np.linspace(0.0, np.pi / 2, 9)
    outer = np.c_[0.085 * np.sin(angles), 0.05 * (1.0 - np.cos(angles))]
    inner = np.c_[0.081 * np.sin(angles), 0.004 + 0.046 * (1.0 - np.cos(angles))][::-1]
    profile = np.vstack([[0.0, 0.0], outer[1:], inner[:-1], [0.0, 0.004]])
    bowl = trimesh.creation.revolve(profile, sections=24)
    assert bowl.is_watertight and bowl.volume > 0
    coarse = convex_decomposition(bowl, threshold=0.05, max_convex_hulls=16)
    fine = convex_decomposition(bowl, threshold=0.05, max_convex_hulls=16, max_concavity=0.003)
    assert len(coarse) <= 16 < len(fine) <= 64
    coarse_depth, fine_depth = _phantom_depth_m(bowl, coarse), _phantom_depth_m(bowl, fine)
    assert coarse_depth > 0.006, coarse_depth
    assert fine_depth < 0.5 * coarse_depth and fine_depth < 0.0055, (coarse_depth, fine_depth)
