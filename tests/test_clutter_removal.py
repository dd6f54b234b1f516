"""``zerograsp-clutter-removal``: seeds, bookkeeping, statistics, reuse, backends, report."""

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation import clutter_removal as cr
from zerograsp_env.grasp import Grasp
from zerograsp_env.policies import PolicyOutput

_HERE = Path(__file__).resolve().parent


class TopDownPolicy:
    """A cheap test policy: a top-down grasp across the narrow side of one visible object,
    picked at random (by the seed of ``reset``) among the three largest segments."""

    name = "top-down-test"

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, obs):
        seg, depth = obs["segmentation"], obs["depth"]
        labels, counts = np.unique(seg[(seg > 0) & (depth > 0)], return_counts=True)
        labels = labels[counts >= 50]
        if labels.size == 0:
            return PolicyOutput(None)
        order = labels[np.argsort(-counts[counts >= 50], kind="stable")][:3]
        label = order[self.rng.integers(order.size)]
        v, u = np.nonzero((seg == label) & (depth > 0))
        K, T = obs["intrinsics"], obs["cam_to_world"]
        z = depth[v, u].astype(float)
        cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
        pts = cam @ T[:3, :3].T + T[:3, 3]
        top = float(np.percentile(pts[:, 2], 95))
        xy = pts[pts[:, 2] > top - 0.01, :2]  # the top face: seen whole from above
        mean = xy.mean(axis=0)
        _, vecs = np.linalg.eigh((xy - mean).T @ (xy - mean))
        local = (xy - mean) @ vecs  # footprint in its principal axes (minor first)
        centre = mean + vecs @ ((local.min(axis=0) + local.max(axis=0)) / 2)
        closing = np.array([vecs[0, 0], vecs[1, 0], 0.0])  # across the narrow side
        approach = np.array([0.0, 0.0, -1.0])
        R = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
        position = np.array([centre[0], centre[1], top - 0.015])
        return PolicyOutput(Grasp(position, R, 0.08))


_POLICY = "test_clutter_removal:TopDownPolicy"


def _strip_timing(records):
    return [{k: v for k, v in r.items() if k != "timing"} for r in records]


def _cfg(tmp_path, **kw):
    values = dict(policies=(_POLICY,), scene="packed", object_dir=None, rounds=2, seeds=(0,), robot="hand",
                  out=str(tmp_path))
    values.update(kw)
    return cr.ClutterRemovalConfig(**values)


# ---------------------------------------------------------------- pure functions
def test_seeds_and_round_seeds():
    assert cr.parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert cr.parse_seeds("3") == (3,)
    assert cr.parse_seeds("0,2,5") == (0, 2, 5)
    assert cr.parse_seeds("0-1, 7") == (0, 1, 7)
    for bad in ("", "a", "4-2", "-1", "1,1", "1-2-3", "0,,x"):
        with pytest.raises(ZeroGraspError, match="seeds"):
            cr.parse_seeds(bad)
    assert cr.round_seed(0, 0) == 0 and cr.round_seed(3, 17) == 3_000_017
    cfg = cr.ClutterRemovalConfig(policies=("oracle",), seeds="1,4", rounds=3)
    tasks = cr.round_tasks(cfg, "oracle")
    assert [(t[2], t[3]) for t in tasks] == [(1, 0), (1, 1), (1, 2), (4, 0), (4, 1), (4, 2)]
    assert [cr.round_seed(t[2], t[3]) for t in tasks] == [1_000_000, 1_000_001, 1_000_002, 4_000_000, 4_000_001,
                                                         4_000_002]


def _record(seed, rnd, presented, cleared, outcomes, termination="failures", names=None, cleared_flags=None):
    """A round record as run_round returns it; ``outcomes`` = failure reason or None per grasp."""
    names = names or [f"o{i}" for i in range(presented)]
    flags = cleared_flags or [i < cleared for i in range(presented)]
    reasons = {}
    for o in outcomes:
        if o is not None:
            reasons[o] = reasons.get(o, 0) + 1
    return {"seed": seed, "round": rnd, "round_seed": cr.round_seed(seed, rnd), "presented": presented,
            "cleared": cleared, "left_workspace": 0, "grasps": len(outcomes),
            "successes": sum(o is None for o in outcomes), "termination": termination, "failure_reasons": reasons,
            "objects": [{"name": n, "cleared": bool(f), "attempts": 1, "failure_reasons": []} for n, f in zip(names, flags)],
            "attempts": [{"object": None, "label": None, "success": o is None, "failure_reason": o} for o in outcomes],
            "timing": {"decisions_s": [0.5] * (len(outcomes) + 1), "round_s": 3.0}}


def test_summary_bookkeeping():
    records = [
        _record(0, 0, 5, 4, [None] * 4 + ["empty_grasp"]),               # 4 / 5 grasps, 4 / 5 cleared
        _record(0, 1, 4, 1, [None, "collision"]),                         # 1 / 2, 1 / 4
        _record(1, 0, 5, 5, [None] * 5, termination="clear"),            # 5 / 5, 5 / 5
        _record(1, 1, 3, 0, [], termination="no_grasp"),                  # no grasp at all
    ]
    s = cr.summarize_rounds(records[::-1], seeds=(0, 1))
    assert (s["rounds"], s["grasps"], s["successes"], s["objects"], s["objects_cleared"]) == (4, 12, 10, 17, 10)
    assert s["grasp_success_rate"] == round(10 / 12, 4) and s["declutter_rate"] == round(10 / 17, 4)
    assert [p["grasp_success_rate"] for p in s["per_seed"]] == [round(5 / 7, 4), 1.0]
    assert [p["declutter_rate"] for p in s["per_seed"]] == [round(5 / 9, 4), round(5 / 8, 4)]
    g = s["grasp_success_rate_over_seeds"]
    assert g["mean"] == pytest.approx((5 / 7 + 1) / 2, abs=1e-4)
    assert g["std"] == pytest.approx(np.std([5 / 7, 1.0], ddof=1), abs=1e-4)
    assert s["failure_reason_counts"] == {"collision": 1, "empty_grasp": 1}
    assert s["termination_counts"] == {"clear": 1, "failures": 2, "no_grasp": 1}
    assert [(r["seed"], r["round"]) for r in s["records"]] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    # CIs over rounds: the GSR's leaves out the round without a grasp, the estimate is the pooled rate
    assert s["grasp_success_rate_ci"]["clusters"] == 3 and s["declutter_rate_ci"]["clusters"] == 4
    assert s["declutter_rate_ci"]["estimate"] == pytest.approx(10 / 17, abs=1e-4)
    assert s["declutter_rate_ci"]["low"] <= 10 / 17 <= s["declutter_rate_ci"]["high"]
    assert s["decision_time_s"] == {"median": 0.5, "mean": 0.5, "count": 16}
    assert s["round_time_s"]["total"] == 12.0
    assert s["objects_per_minute_per_core"] == pytest.approx(60 * 10 / 12.0)
    one = cr.summarize_rounds(records[:2])
    assert one["grasp_success_rate_over_seeds"]["std"] is None  # one seed: no spread


def test_pairwise_tests_on_constructed_rounds():
    a = [_record(0, r, 4, 4, [None] * 4, "clear") for r in range(6)]
    b = [_record(0, r, 4, 1, [None, "slipped"]) for r in range(6)]
    res = {"a": cr.summarize_rounds(a), "b": cr.summarize_rounds(b)}
    (e,) = cr.pairwise_tests(res)
    assert (e["policy"], e["reference"], e["rounds"], e["same_scenes"]) == ("a", "b", 6, 6)
    assert e["declutter_rate"]["diff_pct"] == 75.0 and e["declutter_rate"]["bootstrap_p"] < 0.01
    g = e["grasp_success_rate"]
    assert g["diff_pct"] == 50.0 and g["diff_ci_pct"] == [50.0, 50.0] and g["bootstrap_p"] < 0.01
    m = e["mcnemar_cleared"]
    assert (m["objects"], m["b10"], m["b01"]) == (24, 18, 0)
    # a round whose objects differ is not paired for DR / McNemar
    b[0]["objects"][0]["name"] = "other"
    (e,) = cr.pairwise_tests({"a": cr.summarize_rounds(a), "b": cr.summarize_rounds(b)})
    assert e["same_scenes"] == 5 and e["mcnemar_cleared"]["objects"] == 20


# ------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("args, message", [
    (["--policies", "no-such-policy"], "unknown policy"),
    (["--seeds", "4-2"], "seeds"),
    (["--seeds", "x"], "seeds"),
    (["--scene", "heap"], "scene"),
    (["--robot", "ur5"], "robot"),
    (["--rounds", "0"], "rounds"),
    (["--object-dir", "/no/such/folder"], "object_dir"),
    (["--backend", "dask"], "backend"),
    (["--address", "ray://head:10001"], "needs backend ray"),
    (["--policies", ","], "no policy given"),
])
def test_bad_command_lines_fail_cleanly(args, message, tmp_path, capsys):
    assert cr.main(["--policies", "oracle", "--out", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and message in err and "Traceback" not in err
    assert not (tmp_path / "clutter_removal.json").exists()


def test_missing_vgn_weights_names_both_ways(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(cr.VGN_WEIGHTS_ENV_VAR, raising=False)
    assert cr.main(["--policies", "vgn", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--vgn-weights" in err and "ZEROGRASP_VGN_WEIGHTS" in err
    missing = tmp_path / "missing.pth"
    assert cr.main(["--policies", "vgn", "--vgn-weights", str(missing), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--vgn-weights" in err and "ZEROGRASP_VGN_WEIGHTS" in err and "missing.pth" in err
    assert os.environ[cr.VGN_WEIGHTS_ENV_VAR] == str(missing)  # set for the workers


# ------------------------------------------------------------------ real rounds
@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """Two rounds of the test policy, serial, through the command line (with --json)."""
    out = tmp_path_factory.mktemp("cr_serial")
    argv = ["--policies", _POLICY, "--scene", "packed", "--robot", "hand", "--rounds", "2", "--seeds", "0",
            "--workers", "1", "--out", str(out), "--json", str(out / "one.json"), "--quiet"]
    assert cr.main(argv) == 0
    return out, json.loads((out / "clutter_removal.json").read_text())


def test_serial_run_writes_the_report(serial_run, capsys):
    out, result = serial_run
    r = result["results"][_POLICY]
    assert r["rounds"] == 2 and [(x["seed"], x["round"]) for x in r["records"]] == [(0, 0), (0, 1)]
    assert r["grasps"] == sum(x["grasps"] for x in r["records"]) >= 1
    assert r["objects"] == sum(x["presented"] for x in r["records"])
    for rec in r["records"]:
        assert len(rec["attempts"]) == rec["grasps"] and len(rec["objects"]) == rec["presented"]
        assert len(rec["timing"]["decisions_s"]) >= rec["grasps"]
    one = json.loads((out / "one.json").read_text())
    assert one == json.loads((out / f"{cr._policy_file_stem(_POLICY)}.json").read_text()) == r
    assert (out / "clutter_removal.png").stat().st_size > 1000
    assert not list(out.glob("*.partial.json"))


def test_attempts_record_the_executed_actions(serial_run):
    """Every attempt carries the env action it executed: the test policy's grasps are top-down
    with an 80 mm opening, and round 0's first one is what the policy proposes on its reset."""
    import gymnasium as gym
    from scipy.spatial.transform import Rotation

    _, result = serial_run
    records = result["results"][_POLICY]["records"]
    actions = np.array([a["action"] for rec in records for a in rec["attempts"]])
    assert actions.shape == (sum(rec["grasps"] for rec in records), 8)
    approach = Rotation.from_quat(actions[:, [4, 5, 6, 3]]).as_matrix()[:, :, 0]  # the gripper's x
    np.testing.assert_allclose(approach, np.tile([0.0, 0.0, -1.0], (len(actions), 1)), atol=1e-4)
    np.testing.assert_allclose(actions[:, 7], 0.08, atol=1e-6)

    cfg = cr.ClutterRemovalConfig(policies=(_POLICY,), scene="packed", robot="hand")
    env = gym.make("ZeroGraspClutterRemoval-v0", scene=cfg.scene, robot=cfg.robot, num_objects=cfg.num_objects,
                   depth_noise=cfg.depth_noise, max_consecutive_failures=cfg.max_consecutive_failures)
    try:
        obs, _ = env.reset(seed=cr.round_seed(0, 0))
        policy = TopDownPolicy()
        policy.reset(cr.round_seed(0, 0))
        first = policy.act(obs).grasp.to_action()
    finally:
        env.close()
    np.testing.assert_allclose(records[0]["attempts"][0]["action"], first, atol=2e-5)


def test_markdown_has_the_published_rows_labelled(serial_run):
    out, result = serial_run
    md = (out / "clutter_removal.md").read_text()
    assert "measured here (MuJoCo)" in md and "published (PyBullet, GIGA RSS 2021 Table I)" in md
    for method, (gsr, dr) in cr.PUBLISHED_GIGA_TABLE_I["packed"].items():
        assert f"| {method} | {gsr:.1f} | {dr:.1f} | published (PyBullet, GIGA RSS 2021 Table I) |" in md
    assert "| VGN | 60.7 |" not in md  # the pile figures belong to a pile run
    assert result["command"].startswith("zerograsp-clutter-removal ") and result["command"] in md


def test_existing_result_is_reused(serial_run, monkeypatch):
    out, result = serial_run
    cfg = _cfg(out)

    def no_run(*a, **k):
        raise AssertionError("a matching result must be reused, not run again")

    monkeypatch.setattr(cr, "run_policy", no_run)
    again = cr.clutter_removal(cfg, progress=False)
    assert again["reused"] == {_POLICY: True} and again["results"] == result["results"]
    # another config (more rounds) does not match the saved file
    key = cr._run_key(_cfg(out, rounds=3), _POLICY, None)
    assert cr._load_matching(out / f"{cr._policy_file_stem(_POLICY)}.json", key) is None
    with pytest.raises(AssertionError, match="reused"):
        cr.clutter_removal(_cfg(out, rounds=3), progress=False)
    # nor does the same policy with other settings or weights
    import zerograsp_env.policies as policies

    monkeypatch.setattr(policies, "policy_fingerprint", lambda name: "other-settings")
    with pytest.raises(AssertionError, match="reused"):
        cr.clutter_removal(cfg, progress=False)
    monkeypatch.undo()
    monkeypatch.setattr(cr, "run_policy", no_run)
    # nor the same policy in a cell with other physics (the pads' impedance changed once)
    import zerograsp_env.physics_fingerprint as physics

    monkeypatch.setattr(physics, "physics_fingerprint", lambda robot: "other-physics")
    with pytest.raises(AssertionError, match="reused"):
        cr.clutter_removal(cfg, progress=False)


def test_interrupted_run_resumes_from_the_checkpoint(serial_run, tmp_path, monkeypatch):
    out, result = serial_run
    records = result["results"][_POLICY]["records"]
    cfg = _cfg(tmp_path)
    key = cr._run_key(cfg, _POLICY, None)
    cr.write_json(tmp_path / f"{cr._policy_file_stem(_POLICY)}.partial.json", {"config": key, "records": records})
    monkeypatch.setattr(cr, "run_round", lambda *a: (_ for _ in ()).throw(AssertionError("ran a saved round")))
    again = cr.clutter_removal(cfg, progress=False)
    assert again["results"][_POLICY]["records"] == records
    assert not list(tmp_path.glob("*.partial.json"))


def test_two_workers_give_the_serial_results(serial_run, tmp_path):
    _, result = serial_run
    serial = _strip_timing(result["results"][_POLICY]["records"])
    records = cr.run_policy(_cfg(tmp_path, workers=2), _POLICY, progress=False)
    assert _strip_timing(records) == serial
    # round 1 on a fresh env and policy = round 1 after round 0 on the same ones (the serial run)
    cr._close_worker_cache()
    assert _strip_timing([cr.run_round(_cfg(tmp_path), _POLICY, 0, 1)]) == serial[1:]
    cr._close_worker_cache()


def test_record_writes_one_verified_recording_per_round(serial_run, tmp_path):
    import shutil
    import subprocess

    _, result = serial_run
    cfg = _cfg(tmp_path, rounds=1, record=str(tmp_path / "rec"))
    (rec,) = cr.run_policy(cfg, _POLICY, progress=False)
    assert _strip_timing([rec]) == _strip_timing(result["results"][_POLICY]["records"][:1])  # same round
    path = tmp_path / "rec" / cr._policy_file_stem(_POLICY) / "seed0_round0000.rrd"
    assert path.is_file() and path.stat().st_size > 10_000
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    subprocess.run([rerun, "rrd", "verify", str(path)], check=True, capture_output=True)
