"""Mesh folders: collision files provided beside a mesh are used instead of CoACD, and
ObjectPool.prepare converts a folder in parallel processes so that later loads hit the cache."""

import numpy as np
import pytest
import trimesh

import zerograsp_env.convex_decomposition as cd
import zerograsp_env.objects as objects_mod
from zerograsp_env.object_pool import ObjectPool
from zerograsp_env.objects import collision_file_for, find_mesh_files, load_object_asset


def _two_box_folder(d):
    """mug.obj (an L of two boxes) with mug_collision.obj (the two boxes as convex pieces),
    bracket.obj (the same L, no collision file: CoACD) and can.obj (convex: one hull)."""
    a = trimesh.creation.box([0.06, 0.02, 0.04])
    b = trimesh.creation.box([0.02, 0.06, 0.04])
    b.apply_translation([0.02, 0.02, 0.0])
    ell = trimesh.boolean.union([a, b])
    ell.export(d / "mug.obj")
    ell.export(d / "bracket.obj")
    trimesh.util.concatenate([a, b]).export(d / "mug_collision.obj")
    trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24).export(d / "can.obj")
    return d


def test_a_collision_file_is_paired_with_its_mesh_and_used_as_is(tmp_path, monkeypatch, private_cache):
    d = _two_box_folder(tmp_path)
    assert [p.name for p in find_mesh_files(d)] == ["bracket.obj", "can.obj", "mug.obj"]  # not an object of its own
    assert collision_file_for(d / "mug.obj") == d / "mug_collision.obj" and collision_file_for(d / "can.obj") is None
    monkeypatch.setattr(cd, "convex_decomposition", lambda *a, **k: pytest.fail("CoACD ran"))
    monkeypatch.setattr(objects_mod, "convex_decomposition", lambda *a, **k: pytest.fail("CoACD ran"))
    mug = load_object_asset(d / "mug.obj")
    assert len(mug.hulls_m) == 2  # the two convex pieces of the file, in the object frame
    lo = np.min([h.min(0) for h in mug.hulls_m], axis=0)
    hi = np.max([h.max(0) for h in mug.hulls_m], axis=0)
    np.testing.assert_allclose(hi - lo, mug.vertices_m.max(0) - mug.vertices_m.min(0), atol=1e-6)


def test_prepare_fills_the_cache_in_worker_processes(tmp_path, monkeypatch, private_cache, capsys):
    d = _two_box_folder(tmp_path)
    pool = ObjectPool(d)
    assert pool.prepare(workers=2, progress=False) == 3
    # afterwards CoACD is not needed any more: the bracket's hulls come from the disk cache
    monkeypatch.setattr(cd, "_run_coacd", lambda *a, **k: pytest.fail("CoACD ran after prepare"))
    fresh = ObjectPool(d)
    assets = {fresh.get(i).name: fresh.get(i) for i in range(len(fresh))}
    assert set(assets) == {"bracket", "can", "mug"} and len(assets["bracket"].hulls_m) >= 2
