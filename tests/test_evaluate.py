"""The closed-loop evaluation: summary, JSON, recording, workers, threads, module:Class policies,
one-line errors for bad arguments."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import zerograsp_env.evaluation.evaluate as ev_mod
import zerograsp_env.parallel as parallel_mod
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation.evaluate import EvalConfig, derive_config, evaluate, main

SMALL = ["--width", "160", "--height", "120", "--quiet"]
KEYS = {"success_rate", "first_attempt_success_rate", "mean_attempts", "objects", "policy", "seed", "wall_time_s"}


def _strip_timing(summary):
    return {k: v for k, v in summary.items() if "time" not in k}


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def test_cli_writes_json_table_and_verified_recording(tmp_path, capsys):
    js, rrd = tmp_path / "new" / "r.json", tmp_path / "r.rrd"  # a folder that does not exist yet, as `make demo`'s runs/
    assert main(["--policy", "oracle", "--scenes", "1", "--objects-per-scene", "2", "--json", str(js), "--record", str(rrd), *SMALL]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out and "policy oracle" in out
    summary = json.loads(js.read_text())
    assert KEYS <= set(summary)
    assert len(summary["objects"]) == 2
    for o in summary["objects"]:
        assert set(o) == {"scene", "name", "attempts", "success", "failure_reasons"}
        assert 1 <= o["attempts"] <= 3 or o["success"]
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []
    rerun = Path(sys.executable).with_name("rerun")
    subprocess.run([str(rerun), "rrd", "verify", str(rrd)], check=True, capture_output=True)


def test_workers_give_the_same_results_as_a_serial_run():
    cfg = EvalConfig(policy="oracle", scenes=2, seed=3, objects_per_scene=(1, 2), width=160, height=120)
    serial = evaluate(cfg, progress=False)
    parallel = evaluate(derive_config(EvalConfig, cfg, workers=2), progress=False)
    assert [o["scene"] for o in serial["objects"]] == sorted(o["scene"] for o in serial["objects"])
    assert _strip_timing(serial) == _strip_timing(parallel)


def _fake_scene(scene):
    return {"objects": [{"scene": scene, "name": f"obj{scene}", "attempts": 1, "success": scene % 2 == 0,
                         "failure_reasons": [] if scene % 2 == 0 else ["slipped"]}],
            "attempts": [], "policy_time_s": [0.5], "execution_time_s": [2.0]}


@pytest.fixture()
def fake_pool(monkeypatch):
    """Replace the task pool: record what evaluate hands it, finish the scenes in reverse order."""
    calls = []

    def run_tasks(fn, args_list, **kwargs):
        calls.append({"fn": fn, "args": list(args_list), **kwargs})
        for i in reversed(range(len(args_list))):
            yield i, _fake_scene(args_list[i][1])

    monkeypatch.setattr(parallel_mod, "run_tasks", run_tasks)
    return calls


def test_parallel_scene_tasks_carry_the_config_seeds_and_thread_count(fake_pool):
    cfg = EvalConfig(policy="geometric", scenes=3, seed=7, threads=2, workers=3, depth_noise=True, width=200)
    summary = evaluate(cfg, progress=False)
    (call,) = fake_pool
    assert call["workers"] == 3
    assert call["fn"] is ev_mod._run_scene_job  # module-level: picklable for spawned workers
    assert call["args"] == [(cfg, 0, None), (cfg, 1, None), (cfg, 2, None)]
    assert call["initializer"] is ev_mod._limit_threads and call["initargs"] == (2,)
    # the scenes came back in reverse: the summary is still in scene order
    assert [o["scene"] for o in summary["objects"]] == [0, 1, 2]
    assert summary["num_objects"] == 3 and summary["success_rate"] == round(2 / 3, 4)
    assert summary["failure_reason_counts"] == {"slipped": 1}


def test_serial_run_goes_through_the_same_pool_with_the_thread_limit(fake_pool):
    cfg = EvalConfig(policy="oracle", scenes=2, threads=3, workers=4)
    evaluate(cfg, workers=1, progress=False)  # the argument overrides cfg.workers
    (call,) = fake_pool
    assert call["workers"] == 1 and isinstance(call["fn"], ev_mod._SerialScenes)
    assert call["args"] == [(cfg, 0), (cfg, 1)]
    assert call["initializer"] is ev_mod._limit_threads and call["initargs"] == (3,)


def test_parallel_recording_gives_each_scene_its_own_file(fake_pool, tmp_path, monkeypatch):
    merged = []
    monkeypatch.setattr(ev_mod, "_merge_recordings", lambda paths, out: merged.append((paths, out)))
    evaluate(EvalConfig(scenes=2, workers=2), record=str(tmp_path / "all.rrd"), progress=False)
    files = [a[2] for a in fake_pool[0]["args"]]
    assert len(set(files)) == 2 and all(f.endswith(".rrd") for f in files)
    assert merged == [(files, str(tmp_path / "all.rrd"))]


def test_limit_threads_sets_the_blas_and_torch_threads(monkeypatch):
    import torch

    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.setenv(var, "9")
    before = torch.get_num_threads()
    try:
        ev_mod._limit_threads(2)
        assert torch.get_num_threads() == 2
        assert os.environ["OMP_NUM_THREADS"] == os.environ["MKL_NUM_THREADS"] == os.environ["OPENBLAS_NUM_THREADS"] == "2"
    finally:
        torch.set_num_threads(before)


TINY_POLICY = '''
from zerograsp_env.policies import PolicyOutput


class TinyPolicy:
    """Never finds a grasp: the protocol's fallback grasp is executed."""

    name = "tiny"
    seeds = []
    observations = 0

    def reset(self, seed=None):
        TinyPolicy.seeds.append(seed)

    def act(self, obs):
        TinyPolicy.observations += 1
        assert obs["depth"].shape == (120, 160)
        return PolicyOutput(grasp=None)
'''


def test_module_class_policy_runs_on_a_metric_object_folder(tmp_path, monkeypatch, capsys, metric_object_dir):
    (tmp_path / "tiny_policy_for_eval.py").write_text(textwrap.dedent(TINY_POLICY))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "tiny_policy_for_eval", raising=False)
    js = tmp_path / "tiny.json"
    obj_dir = metric_object_dir
    argv = ["--policy", "tiny_policy_for_eval:TinyPolicy", "--scenes", "1", "--seed", "4", "--objects-per-scene", "1",
            "--max-attempts", "1", "--object-dir", str(obj_dir), "--object-scale", "keep", "--json", str(js), *SMALL]
    assert main(argv) == 0, capsys.readouterr().err
    summary = json.loads(js.read_text())
    assert summary["policy"] == "tiny_policy_for_eval:TinyPolicy" and summary["num_objects"] == 1
    assert {o["name"] for o in summary["objects"]} <= {p.stem for p in obj_dir.glob("*.obj")}
    tiny = sys.modules["tiny_policy_for_eval"].TinyPolicy
    assert tiny.seeds == [4] and tiny.observations >= 1


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--policy", "nope"], "unknown policy 'nope'"),
        (["--policy", "no_such_module_xyz:Policy"], "cannot import"),
        (["--scenes", "0"], "scenes must be"),
        (["--scenes", "ten"], "--scenes"),
        (["--threads", "0"], "threads must be"),
        (["--workers", "0"], "workers must be"),
        (["--objects-per-scene", "4-2"], "--objects-per-scene"),
        (["--object-scale", "huge"], "--object-scale"),
        (["--no-such-option"], "unrecognized"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2_before_any_work(argv, message, capsys, monkeypatch):
    def must_not_run(*args, **kwargs):
        raise AssertionError("the evaluation started")

    monkeypatch.setattr(ev_mod, "evaluate", must_not_run)
    assert main([*argv, *SMALL]) == 2
    captured = capsys.readouterr()
    assert message in _one_line_error(captured.err) and captured.out == ""


@pytest.mark.parametrize("field, value", [("scenes", 0), ("threads", 0), ("workers", -1), ("max_attempts", 0),
                                          ("objects_per_scene", (3, 2)), ("object_scale", "big"), ("width", 0)])
def test_config_validation(field, value):
    with pytest.raises(ZeroGraspError, match=field):
        EvalConfig(**{field: value})


def test_derive_config_copies_every_shared_field():
    src = EvalConfig(policy="geometric", scenes=4, seed=9, threads=2, workers=3, depth_noise=True)
    assert derive_config(EvalConfig, src) == src
    assert derive_config(EvalConfig, src, policy="oracle") == EvalConfig(**{**src.__dict__, "policy": "oracle"})
