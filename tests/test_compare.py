"""The policy comparison: same scenes for every policy, reuse, the settings reaching each
evaluation, the report on a canned summary, one-line errors, the cached library export."""

import dataclasses
import json
import shlex
import shutil

import pytest

import zerograsp_env.evaluation.compare as compare_mod
from policy.data.library import LibraryConfig, ObjectLibrary
from zerograsp_env.cli import config_from_args
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation.compare import CompareConfig, build_parser, command_for, compare, main
from zerograsp_env.evaluation.comparison_report import (
    format_markdown,
    format_markdown_table,
    format_pairwise_table,
    known_graspable,
    pairwise_tests,
    plot_comparison,
    statistics_settings,
    table_rows,
)
from zerograsp_env.evaluation.evaluate import EvalConfig
from zerograsp_env.evaluation.objects import library_key, prepare_library_split

POLICIES = ("geometric", "oracle")
FAST = ["--objects", "builtin", "--scenes", "1", "--workers", "1", "--objects-per-scene", "2",
        "--width", "160", "--height", "120", "--quiet"]


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One real comparison of two policies on one built-in scene."""
    out = tmp_path_factory.mktemp("compare")
    assert main(["--policies", ",".join(POLICIES), "--out", str(out), *FAST]) == 0
    return out


def test_every_policy_saw_the_same_scenes_and_objects(run):
    for name in ("comparison.json", "comparison.md", "comparison.png", "geometric.json", "oracle.json"):
        assert (run / name).is_file() and (run / name).stat().st_size > 0, name
    assert (run / "comparison.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in run.iterdir() if p.name.endswith(".tmp")] == []
    result = json.loads((run / "comparison.json").read_text())
    assert [r["policy"] for r in result["rows"]] == list(POLICIES)
    seen = {}
    for policy in POLICIES:
        summary = json.loads((run / f"{policy}.json").read_text())["summary"]
        assert summary == result["summaries"][policy]
        assert (summary["seed"], summary["scenes"]) == (0, 1)
        seen[policy] = sorted((o["scene"], o["name"]) for o in summary["objects"])
    assert len(seen["oracle"]) == 2 and seen["geometric"] == seen["oracle"]
    assert result["reused"] == {p: False for p in POLICIES}
    md = (run / "comparison.md").read_text()
    assert "zerograsp-compare --policies geometric,oracle" in md and "python -m" not in md
    (pair,) = result["pairwise"]  # geometric against the reference, the last policy
    assert (pair["policy"], pair["reference"], pair["objects"], pair["unmatched"]) == ("geometric", "oracle", 2, 0)
    assert result["statistics"]["reference"] == "oracle" and "Pairwise tests" in md


def test_same_config_reuses_policy_json_and_force_reruns(run, tmp_path, monkeypatch):
    out = tmp_path / "copy"
    shutil.copytree(run, out)
    calls, checkpoints = [], []

    def fake_evaluate(cfg, progress=True, checkpoint=None):
        calls.append(cfg.policy)
        checkpoints.append(checkpoint)
        checkpoint.write_text("")  # what a run leaves while it runs
        return json.loads((run / f"{cfg.policy}.json").read_text())["summary"]

    monkeypatch.setattr(compare_mod, "evaluate", fake_evaluate)
    cfg = CompareConfig(policies=POLICIES, scenes=1, objects="builtin", workers=1, out=str(out),
                        objects_per_scene=(2, 2), width=160, height=120)
    assert compare(cfg, progress=False)["reused"] == {p: True for p in POLICIES}
    assert compare(dataclasses.replace(cfg, workers=3), progress=False)["reused"] == {p: True for p in POLICIES}
    assert calls == []  # workers do not change results: still reused
    result = compare(dataclasses.replace(cfg, seed=5), progress=False)  # another config
    assert calls == list(POLICIES) and result["reused"] == {p: False for p in POLICIES}
    # each policy resumes from its own scenes file beside its JSON, removed once the JSON is written
    assert [c.name for c in checkpoints] == [f"{p}.partial.jsonl" for p in POLICIES]
    assert not any(c.exists() for c in checkpoints)
    compare(dataclasses.replace(cfg, seed=5, force=True), progress=False)
    assert calls == list(POLICIES) * 2
    compare(dataclasses.replace(cfg, seed=5, threads=2), progress=False)  # threads change network results
    assert calls == list(POLICIES) * 3


def _summary(policy, objects, reasons=None, times=(None, None)):
    n = len(objects)
    return {
        "policy": policy, "seed": 0, "scenes": 1, "num_objects": n,
        "success_rate": round(sum(o["success"] for o in objects) / n, 4),
        "first_attempt_success_rate": round(sum(o["success"] and o["attempts"] == 1 for o in objects) / n, 4),
        "mean_attempts": round(sum(o["attempts"] for o in objects) / n, 4),
        "failure_reason_counts": reasons or {},
        "objects": [dict(o, failure_reasons=[]) for o in objects],
        "policy_time_per_attempt_s": times[0], "policy_time_per_attempt_mean_s": times[1],
    }


#: A canned comparison of two policies on one scene of three objects.
SUMMARIES = {
    "p": _summary("p", [{"scene": 0, "name": "a", "success": True, "attempts": 1},
                        {"scene": 0, "name": "b", "success": False, "attempts": 3},
                        {"scene": 0, "name": "c", "success": False, "attempts": 3}],
                  reasons={"slipped": 2, "empty": 2, "collision": 1, "ik_unreachable": 4}, times=(0.12345, 0.2)),
    "q": _summary("q", [{"scene": 0, "name": "a", "success": True, "attempts": 2},
                        {"scene": 0, "name": "b", "success": True, "attempts": 1},
                        {"scene": 0, "name": "c", "success": False, "attempts": 3}]),
}


def test_table_rows_and_markdown_of_a_canned_summary():
    rows = table_rows(SUMMARIES)
    assert [r["policy"] for r in rows] == ["p", "q"]
    p, q = rows
    assert (p["objects"], p["success_pct"], p["first_attempt_pct"], p["mean_attempts"]) == (3, 33.3, 33.3, 2.33)
    assert (q["success_pct"], q["first_attempt_pct"]) == (66.7, 33.3)
    assert p["top_failures"] == "ik_unreachable 4, empty 2, slipped 2"  # by count, then name; 3 at most
    assert q["top_failures"] == "-"
    assert (p["policy_s_median"], p["policy_s_mean"]) == (0.123, 0.2)
    lines = format_markdown_table(rows).splitlines()
    assert lines[0].startswith("| policy | objects | success % | first-attempt % | mean attempts |")
    assert lines[0].endswith("| top failure reasons | success 95 % CI | first-attempt 95 % CI |")  # CIs last
    # One scene: no between-scene variation, so no CI.
    assert lines[2] == ("| `p` | 3 | 33.3 | 33.3 | 2.33 | 0.123 / 0.200 | ik_unreachable 4, empty 2, slipped 2 "
                        "| n/a | n/a |")
    assert lines[3] == "| `q` | 3 | 66.7 | 33.3 | 2.00 | n/a / n/a | - | n/a | n/a |"
    assert (p["scenes"], p["success_ci_pct"], p["first_attempt_ci_pct"]) == (1, None, None)


def _canned_result(**config):
    cfg = dataclasses.asdict(CompareConfig(policies=("p", "q"), scenes=1, objects="builtin", **config))
    return {"config": cfg, "objects": {"source": "builtin"}, "rows": table_rows(SUMMARIES),
            "command": "zerograsp-compare --policies p,q", "reused": {"p": True, "q": False}, "wall_time_s": 12.4}


def test_markdown_report_and_plot_of_a_canned_result(tmp_path):
    md = format_markdown(_canned_result(depth_noise=True))
    assert md.startswith("# Closed-loop policy comparison")
    assert "1 scenes per policy" in md and "3-4 objects per scene from the env's built-in objects" in md
    assert "depth noise on" in md and "Known graspable" not in md
    assert "```bash\nzerograsp-compare --policies p,q\n```" in md
    assert json.loads(md.split("```json\n")[1].split("```")[0])["depth_noise"] is True
    assert "Wall time 12 s (reused: p)." in md
    assert "Known graspable" in format_markdown(_canned_result(labels="/data/zg"))
    png = plot_comparison(_canned_result(), tmp_path / "sub" / "c.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _scenes(successes: dict[int, dict[str, int]]) -> list[dict]:
    """Objects x, y, z in every scene; ``successes[scene][name]`` = attempts of a picked object."""
    return [{"scene": scene, "name": name, "success": name in picked, "attempts": picked.get(name, 3)}
            for scene, picked in successes.items() for name in "xyz"]


#: A canned comparison on 4 scenes of 3 objects: `a` picks 6 objects more than the reference
#: `ref` (and loses none), `same` has the reference's outcomes.
_REF = _scenes({0: {"x": 1}, 1: {"x": 1}, 2: {"x": 1}, 3: {}})
MULTI = {
    "a": _summary("a", _scenes({0: {"x": 1, "y": 1, "z": 2}, 1: {"x": 1, "y": 1, "z": 1}, 2: {"x": 1, "y": 2},
                                3: {"x": 1}})),
    "same": _summary("same", _REF),
    "ref": _summary("ref", _REF),
}


def test_ci_columns_and_pairwise_tests_of_a_canned_multi_scene_summary():
    rows = {r["policy"]: r for r in table_rows(MULTI, resamples=2000)}
    a = rows["a"]
    assert (a["objects"], a["scenes"], a["success_pct"], a["first_attempt_pct"]) == (12, 4, 75.0, 58.3)
    assert a["success_ci_pct"][0] < 75.0 < a["success_ci_pct"][1] <= 100.0
    assert a["first_attempt_ci_pct"][0] < 58.3 < a["first_attempt_ci_pct"][1]
    assert rows["same"]["success_ci_pct"] == rows["ref"]["success_ci_pct"]  # same seed, same scenes resampled
    assert table_rows(MULTI, resamples=2000) == table_rows(MULTI, resamples=2000)  # deterministic

    tests = pairwise_tests(MULTI, resamples=2000)
    assert [(t["policy"], t["reference"]) for t in tests] == [("a", "ref"), ("same", "ref")]  # vs the last policy
    t = tests[0]
    assert (t["objects"], t["scenes"], t["unmatched"]) == (12, 4, 0)
    success, first = t["success"], t["first_attempt"]
    assert (success["b01"], success["b10"], success["mcnemar_p"]) == (0, 6, 0.0312)  # 2 * 0.5**6, 3 digits
    assert success["diff_pct"] == 50.0 and 0.0 < success["diff_ci_pct"][0] <= 50.0 <= success["diff_ci_pct"][1]
    assert success["bootstrap_p"] == float(f"{2 / 2001:.3g}")  # every scene gains: no resample at or below 0
    assert (first["b01"], first["b10"], first["mcnemar_p"], first["diff_pct"]) == (0, 4, 0.125, 33.3)
    identical = tests[1]["success"]
    assert (identical["diff_pct"], identical["diff_ci_pct"], identical["bootstrap_p"], identical["mcnemar_p"]) == (
        0.0, [0.0, 0.0], 1.0, 1.0)
    assert pairwise_tests(MULTI, [("a", "same")], resamples=2000)[0]["success"] == success  # any pair
    assert pairwise_tests({"ref": MULTI["ref"]}) == []  # one policy: nothing to test


def test_pairwise_tests_match_objects_by_scene_and_name():
    shuffled = dict(MULTI["a"], objects=list(reversed(MULTI["a"]["objects"])))
    assert pairwise_tests({"a": shuffled, "ref": MULTI["ref"]}, resamples=500) == pairwise_tests(
        {"a": MULTI["a"], "ref": MULTI["ref"]}, resamples=500)
    fewer = dict(MULTI["ref"], objects=MULTI["ref"]["objects"][1:])  # ref lost (scene 0, x), a success of both
    (t,) = pairwise_tests({"a": MULTI["a"], "ref": fewer}, resamples=500)
    assert (t["objects"], t["unmatched"], t["success"]["b10"], t["success"]["b01"]) == (11, 1, 6, 0)


def test_markdown_shows_the_pairwise_table(tmp_path):
    rows = table_rows(MULTI, resamples=2000)
    result = {
        "config": dataclasses.asdict(CompareConfig(policies=tuple(MULTI), scenes=4, objects="builtin")),
        "objects": {"source": "builtin"}, "rows": rows, "command": "zerograsp-compare --policies a,same,ref",
        "reused": {}, "wall_time_s": 1.0, "pairwise": pairwise_tests(MULTI, resamples=2000),
        "statistics": statistics_settings("ref", resamples=2000),
    }
    md = format_markdown(result)
    lines = md.splitlines()
    assert format_markdown_table(rows) in md  # the policy table, unchanged columns first
    start = lines.index(format_pairwise_table(result["pairwise"]).splitlines()[0])
    assert "reference `ref`" in lines[start - 2]
    assert lines[start] == (
        "| policy | reference | paired objects / scenes | success diff pp [95 % CI] | success p bootstrap / McNemar "
        "| success wins / losses | first-attempt diff pp [95 % CI] | first-attempt p bootstrap / McNemar "
        "| first-attempt wins / losses |")
    lo, hi = result["pairwise"][0]["success"]["diff_ci_pct"]
    assert lines[start + 2].startswith(
        f"| `a` | `ref` | 12 / 4 | +50.0 [{lo:.1f}, {hi:.1f}] | 0.001 / 0.0312 | 6 / 0 |")
    assert lines[start + 3] == ("| `same` | `ref` | 12 / 4 | +0.0 [0.0, 0.0] | 1 / 1 | 0 / 0 "
                                "| +0.0 [0.0, 0.0] | 1 / 1 | 0 / 0 |")
    assert "2000 resamples, seed 0" in md and "not corrected for multiple comparisons" in md
    assert "Pairwise tests" not in format_markdown(dict(result, pairwise=[]))  # one policy: no table
    png = plot_comparison(result, tmp_path / "c.png")  # CIs as error bars
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_shared_setting_reaches_each_evaluation(tmp_path, monkeypatch):
    seen = []

    def fake_evaluate(cfg, progress=True, checkpoint=None):
        seen.append(cfg)
        return SUMMARIES["p"]

    monkeypatch.setattr(compare_mod, "evaluate", fake_evaluate)
    cfg = CompareConfig(policies=("geometric", "oracle"), objects="builtin", scenes=2, seed=7, workers=2, threads=3,
                        objects_per_scene=(1, 2), max_attempts=2, depth_noise=True, width=200, height=100,
                        robot="hand", out=str(tmp_path))
    compare(cfg, progress=False)
    assert [c.policy for c in seen] == ["geometric", "oracle"]
    for ecfg in seen:
        assert ecfg.object_dir is None
        for f in dataclasses.fields(EvalConfig):
            if f.name not in ("policy", "object_dir"):
                assert getattr(ecfg, f.name) == getattr(cfg, f.name), f.name


def test_the_report_command_reproduces_the_config():
    cfg = CompareConfig(policies=("oracle", "geometric"), scenes=3, seed=4, objects="builtin", threads=2,
                        objects_per_scene=(2, 3), depth_noise=True, labels="/data/zg", out="runs/x")
    command = command_for(cfg)
    assert command.startswith("zerograsp-compare --policies oracle,geometric ")
    args = build_parser().parse_args(shlex.split(command)[1:])
    assert config_from_args(CompareConfig, args) == cfg


def test_policy_list_is_deduplicated_in_order():
    assert CompareConfig(policies=("oracle", " geometric", "oracle", "")).policies == ("oracle", "geometric")
    assert config_from_args(CompareConfig, build_parser().parse_args(["--policies", "a,b,a"])).policies == ("a", "b")


def test_unknown_policy_fails_before_any_work_with_the_names(tmp_path, monkeypatch, capsys):
    def must_not_run(*args, **kwargs):
        raise AssertionError("work started before the policy names were checked")

    monkeypatch.setattr(compare_mod, "evaluate", must_not_run)
    monkeypatch.setattr(compare_mod, "resolve_objects", must_not_run)
    out = tmp_path / "out"
    cfg = CompareConfig(policies=("geometric", "no-such-policy"), objects="test", out=str(out))
    with pytest.raises(ZeroGraspError, match="no-such-policy") as info:
        compare(cfg)
    assert "available" in str(info.value) and "geometric" in str(info.value) and "oracle" in str(info.value)
    assert main(["--policies", "geometric,no-such-policy", "--out", str(out)]) == 2
    err = _one_line_error(capsys.readouterr().err)
    assert "unknown policy 'no-such-policy'" in err and "oracle" in err
    assert not out.exists()


@pytest.mark.parametrize("argv, message", [
    (["--scenes", "0"], "scenes must be"),
    (["--scenes", "many"], "--scenes"),
    (["--threads", "0"], "threads must be"),
    (["--objects-per-scene", "0-2"], "--objects-per-scene"),
    (["--objects", "/no/such/folder"], "--objects must be one of"),
])
def test_bad_arguments_give_one_line_and_exit_2(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(compare_mod, "evaluate", lambda *a, **k: pytest.fail("an evaluation started"))
    assert main([*argv, "--policies", "oracle", "--out", str(tmp_path / "out")]) == 2
    assert message in _one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_labels_folder_without_records_is_rejected_before_any_work(tmp_path):
    with pytest.raises(ZeroGraspError, match="objects/"):
        compare(CompareConfig(policies=("geometric",), objects="builtin", labels=str(tmp_path), out=str(tmp_path)))


def test_known_graspable_columns_count_label_graspable_or_picked_objects():
    grasp = {"scenes": [{"scene": 0, "objects": [{"name": "a", "graspable": True}, {"name": "b", "graspable": False},
                                                 {"name": "c", "graspable": False}]}]}
    known = known_graspable(grasp, SUMMARIES)
    assert known == {(0, "a"): True, (0, "b"): True, (0, "c"): False}  # b: not by the labels, but q picked it
    rows = {r["policy"]: r for r in table_rows(SUMMARIES, known)}
    assert rows["p"]["graspable_objects"] == 2
    assert rows["p"]["graspable_success_pct"] == 50.0 and rows["p"]["graspable_first_attempt_pct"] == 50.0
    assert rows["q"]["graspable_success_pct"] == 100.0 and rows["q"]["graspable_first_attempt_pct"] == 50.0
    md = format_markdown_table(list(rows.values()))
    assert "known graspable" in md.splitlines()[0] and "| 2 / 50.0 / 50.0 |" in md
    assert "graspable_objects" not in table_rows(SUMMARIES)[0]  # no labels: no columns


def test_library_split_export_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("ZEROGRASP_CACHE", str(tmp_path / "cache"))
    tiny = LibraryConfig(num_objects=3, families=("can",))  # one convex test object: no CoACD run
    exports = []
    real_export = ObjectLibrary.export

    def counting_export(self, out_dir, split=None):
        exports.append(split)
        return real_export(self, out_dir, split=split)

    monkeypatch.setattr(ObjectLibrary, "export", counting_export)
    first = prepare_library_split("test", tiny, workers=1, progress=False)
    assert first == tmp_path / "cache" / "library" / library_key(tiny) / "test"
    assert [p.name for p in first.glob("*.obj")] == [f"{oid}.obj" for oid in ObjectLibrary(tiny).ids("test")]
    assert (first / "prepared.json").is_file() and (first.parent / "library.json").is_file()
    assert prepare_library_split("test", tiny, workers=1, progress=False) == first
    assert exports == ["test"]  # the second call found the export
    assert [p.name for p in first.parent.iterdir() if p.name.startswith(".tmp")] == []
    assert library_key(tiny) != library_key(LibraryConfig(num_objects=4, families=("can",)))
    assert library_key(tiny) == library_key(LibraryConfig(num_objects=3, families=("can",)))


def test_decompositions_run_in_the_task_pool_with_the_library_worker(tmp_path, monkeypatch):
    from policy.data import library
    from zerograsp_env.evaluation import objects

    calls = []

    def fake_map_tasks(fn, jobs, **kwargs):
        calls.append((fn, jobs, kwargs))
        return [(oid, 1, 0.0, "broken" if oid == "bad" else None) for _, oid, _ in jobs]

    monkeypatch.setattr(library, "map_tasks", fake_map_tasks)
    paths = [tmp_path / "a.obj", tmp_path / "bad.obj"]
    assert objects._decompose(paths, workers=3, progress=False) == {"bad": "broken"}
    ((fn, jobs, kwargs),) = calls
    assert fn is library._decompose_one  # module-level: picklable for spawned workers
    assert kwargs["workers"] == 3 and kwargs["initializer"] is library._init_worker
    assert [j[:2] for j in jobs] == [(str(p), p.stem) for p in paths]
    assert all(j[2].scale == "keep" for j in jobs)  # decomposed exactly as the env loads object_dir files


def test_objects_resolve_to_the_env_settings(tmp_path):
    from zerograsp_env.evaluation.objects import resolve_objects

    assert resolve_objects("builtin", "normalize") == (None, "normalize", {"source": "builtin"})
    folder = str(tmp_path.resolve())
    assert resolve_objects(str(tmp_path), "normalize") == (folder, "normalize", {"source": "folder", "dir": folder})
    with pytest.raises(ZeroGraspError, match="--objects must be one of"):
        resolve_objects(str(tmp_path / "missing"))
