"""A generation killed mid-run (SIGKILL of the process) resumes to the same shards."""

import json
import pickle
import shutil
import sys

import numpy as np
import pytest

from policy.data.generate import generate
from policy.data.shards import read_npz

_SCRIPT = """
import pickle, sys
from policy.data.generate import generate
config = pickle.loads(bytes.fromhex(sys.argv[2]))
generate(sys.argv[1], 4, "train", config, workers=1, backend="local", progress=False)
"""


def test_a_killed_generation_resumes_to_identical_shards(tiny_dataset, tiny_data_config, tmp_path, run_and_kill):
    root, _ = tiny_dataset
    out = tmp_path / "killed"
    shutil.copytree(root / "objects", out / "objects")  # only the scene phase runs (fast)
    manifest = out / "manifest.json"

    def first_shard_recorded():
        return manifest.is_file() and "shard_00000.npz" in json.loads(manifest.read_text()).get("shards", {}).get(
            "train", {})

    run_and_kill([sys.executable, "-c", _SCRIPT, str(out), pickle.dumps(tiny_data_config).hex()], first_shard_recorded)
    done = json.loads(manifest.read_text())["shards"]["train"]
    assert list(done) == ["shard_00000.npz"]  # killed while shard 1 was being made
    stats = generate(out, 4, "train", tiny_data_config, workers=1, backend="local", progress=False)
    assert stats["shards_written_now"] == 1 and stats["objects_computed_now"] == 0
    assert not list((out / "train").glob("*.tmp"))
    for name in ("shard_00000.npz", "shard_00001.npz"):
        a, b = read_npz(root / "train" / name), read_npz(out / "train" / name)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_generations_of_two_splits_into_one_folder_keep_each_others_shards(tmp_path):
    """Two runs (processes) hold their own manifest in memory; recording a shard merges what the
    other wrote meanwhile instead of overwriting it."""
    from policy.data.shards import Manifest

    a, b = Manifest(tmp_path), Manifest(tmp_path)
    a.check_config({"seed": 0})
    b = Manifest(tmp_path)
    a.add_shard("train", "shard_00000.npz", {"scenes": [0]})
    b.add_shard("val", "shard_00000.npz", {"scenes": [0]})
    a.add_shard("train", "shard_00001.npz", {"scenes": [1]})
    disk = Manifest(tmp_path)
    assert sorted(disk.shards("train")) == ["shard_00000.npz", "shard_00001.npz"]
    assert list(disk.shards("val")) == ["shard_00000.npz"] and disk.data["config"] == {"seed": 0}


def test_a_scene_whose_simulation_fails_is_redrawn_and_the_run_goes_on(monkeypatch, tiny_data_config):
    from policy.data import generate as gen
    from policy.data.object_sets import ObjectSet
    from zerograsp_env.errors import PhysicsError, ZeroGraspError

    objects = ObjectSet(tiny_data_config.object_set)
    kind, planned = gen.scene_plan(tiny_data_config, objects, "train", 0)
    draws = []

    def flaky(assets, config, rng, kind):
        draws.append(rng.integers(1 << 62))
        if len(draws) == 1:
            raise PhysicsError("simulation diverged at t=0.1 s")
        return {"object_ids": [a.name for a in assets]}

    monkeypatch.setattr(gen, "render_scene", flaky)
    scene, retry = gen._render_with_retries(tiny_data_config, objects, "train", 0, kind, planned)
    assert retry == 1 and scene["object_ids"] == planned and draws[0] != draws[1]  # a new layout draw
    draws.clear()
    monkeypatch.setattr(gen, "render_scene", lambda *a: (_ for _ in ()).throw(PhysicsError("diverged")))
    with pytest.raises(ZeroGraspError, match=r"train scene 0 .* failed 3 times: diverged"):
        gen._render_with_retries(tiny_data_config, objects, "train", 0, kind, planned)
