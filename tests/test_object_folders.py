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
    d.mkdir(parents=True, exist_ok=True)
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


# --------------------------------------------------------------------------------------------
# The cache probe: a prepared folder costs file checks, no process


class _Called(Exception):
    """Raised by a patched call, to show that it was reached."""


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty cache for one test (prepared records are content-addressed: they hold across folders)."""
    monkeypatch.setenv("ZEROGRASP_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _no_pool(*args, **kwargs):
    raise _Called("the process pool was started")


def test_a_prepared_folder_is_found_by_the_probe_without_a_process(tmp_path, monkeypatch, fresh_cache):
    import zerograsp_env.parallel as parallel

    d = _two_box_folder(tmp_path / "objects")
    assert ObjectPool(d).prepare(workers=1, progress=False) == 3
    monkeypatch.setattr(parallel, "run_tasks", _no_pool)
    monkeypatch.setattr(objects_mod, "read_mesh_file", _no_pool)  # the probe loads no mesh
    warm = ObjectPool(d)
    assert warm.unprepared() == [] and warm.prepare(workers=2) == 0
    assert warm.last_prepare["converted"] == 0 and warm.last_prepare["probe_s"] < 1.0


def test_the_probe_sees_a_changed_file_and_a_lost_coacd_entry(tmp_path, fresh_cache):
    from zerograsp_env.cache import cache_dir

    d = _two_box_folder(tmp_path / "objects")
    pool = ObjectPool(d)  # bracket, can, mug
    pool.prepare(workers=1, progress=False)
    assert pool.last_prepare["coacd_runs"] >= 1 and pool.unprepared() == []
    bracket = pool.last_prepare["per_object"][0]
    assert bracket["name"] == "bracket" and bracket["coacd_runs"] >= 1
    trimesh.creation.cylinder(radius=0.03, height=0.09, sections=24).export(d / "can.obj")  # new content
    assert ObjectPool(d).unprepared() == [1]
    key = pool.prepared_key(0)
    import json

    record = json.loads((cache_dir("prepared") / f"{key}.json").read_text())
    assert record["coacd"], "the bracket's record names its CoACD cache entries"
    (cache_dir("coacd") / record["coacd"][0]).unlink()
    assert ObjectPool(d).unprepared() == [0, 1]


def test_prepare_converts_identical_files_once_and_names_broken_ones(tmp_path, fresh_cache):
    from zerograsp_env.errors import MeshLoadError

    d = tmp_path / "objects"
    d.mkdir()
    box = trimesh.creation.box([0.03, 0.04, 0.05])
    box.export(d / "a.obj")
    box.export(d / "b.obj")
    (d / "broken.obj").write_bytes(b"\x00\x01garbage\xff" * 10)
    pool = ObjectPool(d)
    with pytest.raises(MeshLoadError, match="broken.obj"):
        pool.prepare(workers=1, progress=False)
    assert pool.last_prepare["converted"] == 1 and pool.last_prepare["failed"] == 1  # a.obj stands for b.obj
    assert ObjectPool(d).unprepared() == [2]  # only the broken file is left


# --------------------------------------------------------------------------------------------
# Wiring: the envs and the evaluation commands prepare a folder before the first scene


def _prepare_called(*args, **kwargs):
    raise _Called("prepare")


@pytest.mark.parametrize("env_class", ["zerograsp_env.pick_v0:ZeroGraspPickEnv",
                                       "zerograsp_env.clutter_removal_v0:ZeroGraspClutterRemovalEnv"])
def test_the_envs_prepare_their_folder_on_construction(env_class, box_dir, monkeypatch):
    import importlib

    module, name = env_class.split(":")
    cls = getattr(importlib.import_module(module), name)
    monkeypatch.setattr(ObjectPool, "prepare", _prepare_called)
    with pytest.raises(_Called):
        cls(object_dir=box_dir)


def test_evaluate_prepares_the_folder_before_the_scene_processes(box_dir, monkeypatch):
    import zerograsp_env.object_pool as object_pool
    from zerograsp_env.evaluation.evaluate import EvalConfig, evaluate

    seen = []

    def fake(object_dir, config=None, workers=None, progress=True):
        seen.append((object_dir, config.scale))
        raise _Called("prepare_object_dir")

    monkeypatch.setattr(object_pool, "prepare_object_dir", fake)
    with pytest.raises(_Called):
        evaluate(EvalConfig(policy="oracle", scenes=2, object_dir=str(box_dir), object_scale="keep"), workers=2,
                 progress=False)
    assert seen == [(str(box_dir), "keep")]


def test_clutter_removal_prepares_the_folder_before_the_round_processes(box_dir, tmp_path, monkeypatch):
    import zerograsp_env.object_pool as object_pool
    from zerograsp_env.evaluation import clutter_removal as cr

    monkeypatch.setattr(object_pool, "prepare_object_dir", _prepare_called)
    cfg = cr.ClutterRemovalConfig(policies=("oracle",), scene="packed", object_dir=str(box_dir), rounds=1, seeds=(0,),
                                  robot="hand", out=str(tmp_path))
    with pytest.raises(_Called):
        cr.run_policy(cfg, "oracle", workers=2, progress=False)
