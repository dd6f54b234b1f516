"""The evaluation CLI: protocol summary, JSON, determinism, workers, recording, object folders."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from zerograsp_env.evaluation.evaluate import EvalConfig, evaluate, main

SMALL = ["--width", "160", "--height", "120", "--quiet"]
REPO = Path(__file__).resolve().parents[1]
KEYS = {"success_rate", "first_attempt_success_rate", "mean_attempts", "objects", "policy", "seed", "wall_time_s"}


def _strip_timing(summary):
    return {k: v for k, v in summary.items() if "time" not in k}


def test_cli_writes_json_table_and_verified_recording(tmp_path, capsys):
    js, rrd = tmp_path / "r.json", tmp_path / "r.rrd"
    assert main(["--policy", "oracle", "--scenes", "1", "--objects-per-scene", "2", "--json", str(js), "--record", str(rrd), *SMALL]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out and "policy oracle" in out
    summary = json.loads(js.read_text())
    assert KEYS <= set(summary)
    assert len(summary["objects"]) == 2
    for o in summary["objects"]:
        assert set(o) == {"scene", "name", "attempts", "success", "failure_reasons"}
        assert 1 <= o["attempts"] <= 3 or o["success"]
    rerun = Path(sys.executable).with_name("rerun")
    subprocess.run([str(rerun), "rrd", "verify", str(rrd)], check=True, capture_output=True)


def test_same_seed_same_results_and_workers_match_serial():
    cfg = EvalConfig(policy="oracle", scenes=2, seed=3, objects_per_scene=(2, 2), width=160, height=120)
    serial = evaluate(cfg, workers=1, progress=False)
    again = evaluate(cfg, workers=1, progress=False)
    parallel = evaluate(cfg, workers=2, progress=False)
    assert _strip_timing(serial) == _strip_timing(again) == _strip_timing(parallel)


def test_network_policy_gives_the_same_results_serial_and_with_workers():
    """Torch results depend on the thread count: every scene runs with ``cfg.threads`` threads."""
    cfg = EvalConfig(policy="zerograsp", scenes=2, seed=5, objects_per_scene=(2, 2), width=160, height=120)
    serial = evaluate(cfg, workers=1, progress=False)
    parallel = evaluate(cfg, workers=2, progress=False)
    assert _strip_timing(serial) == _strip_timing(parallel)


def test_evaluate_sets_the_thread_count_of_the_config():
    import torch

    before = torch.get_num_threads()
    try:
        for threads in (2, 1):
            cfg = EvalConfig(policy="oracle", scenes=1, objects_per_scene=(2, 2), width=160, height=120, threads=threads)
            evaluate(cfg, workers=1, progress=False)
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)


def test_metric_obj_folder_with_scale_keep(tmp_path):
    js = tmp_path / "m.json"
    obj_dir = REPO / "assets" / "metric_objects"
    argv = ["--policy", "oracle", "--scenes", "1", "--object-dir", str(obj_dir), "--object-scale", "keep", "--objects-per-scene", "2"]
    assert main([*argv, "--json", str(js), *SMALL]) == 0
    names = {o["name"] for o in json.loads(js.read_text())["objects"]}
    assert names <= {p.stem for p in obj_dir.glob("*.obj")}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--policy", "nope"], "unknown policy"),
        (["--scenes", "0"], "--scenes"),
        (["--threads", "0"], "--threads"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(argv, message, capsys):
    assert main([*argv, *SMALL]) == 2
    assert message in capsys.readouterr().err


def test_bad_range_is_rejected():
    with pytest.raises(SystemExit):
        main(["--objects-per-scene", "4-2"])
