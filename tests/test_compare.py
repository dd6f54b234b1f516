"""The policy comparison CLI: files, table = JSON, reuse, unknown policies, cached library export."""

import json
import re
import shutil

import pytest

import policy.compare as compare_mod
from zerograsp_env.evaluation.compare import (
    CompareConfig,
    compare,
    library_key,
    main,
    prepare_library_split,
)
from policy.data.library import LibraryConfig, ObjectLibrary
from zerograsp_env.errors import ZeroGraspError

POLICIES = ("geometric", "oracle")
FAST = ["--objects", "builtin", "--scenes", "1", "--workers", "1", "--objects-per-scene", "2",
        "--width", "320", "--height", "240", "--quiet"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One real comparison of two policies on one built-in scene."""
    out = tmp_path_factory.mktemp("compare")
    assert main(["--policies", ",".join(POLICIES), "--out", str(out), *FAST]) == 0
    return out


def _table(md: str) -> list[list[str]]:
    lines = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert lines[0].startswith("| policy | objects | success %")
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[1:]]


def test_files_written_and_table_equals_json(run):
    for name in ("comparison.json", "comparison.md", "comparison.png", "geometric.json", "oracle.json"):
        assert (run / name).is_file() and (run / name).stat().st_size > 0, name
    assert (run / "comparison.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = json.loads((run / "comparison.json").read_text())
    md = (run / "comparison.md").read_text()
    assert "python -m policy.compare --policies geometric,oracle" in md and '"scenes": 1' in md
    rows = _table(md)
    assert [r[0] for r in rows] == [f"`{p}`" for p in POLICIES]
    for cells, row in zip(rows, result["rows"]):
        summary = json.loads((run / f"{row['policy']}.json").read_text())["summary"]
        assert summary == result["summaries"][row["policy"]]
        assert int(cells[1]) == row["objects"] == summary["num_objects"] == 2
        assert float(cells[2]) == row["success_pct"] == round(100 * summary["success_rate"], 1)
        assert float(cells[3]) == row["first_attempt_pct"] == round(100 * summary["first_attempt_success_rate"], 1)
        assert float(cells[4]) == row["mean_attempts"] == round(summary["mean_attempts"], 2)
        median, mean = (float(v) for v in cells[5].split("/"))
        assert median == row["policy_s_median"] == round(summary["policy_time_per_attempt_s"], 3)
        assert mean == row["policy_s_mean"] == round(summary["policy_time_per_attempt_mean_s"], 3)
        assert cells[6] == row["top_failures"]
        counts = summary["failure_reason_counts"]
        if counts:
            assert all(re.fullmatch(r"[a-z_]+ \d+", part) for part in cells[6].split(", "))
            assert {part.rsplit(" ", 1)[0] for part in cells[6].split(", ")} <= set(counts)
        else:
            assert cells[6] == "-"
    assert result["reused"] == {p: False for p in POLICIES}


def test_same_config_reuses_policy_json_and_force_reruns(run, tmp_path, monkeypatch):
    out = tmp_path / "copy"
    shutil.copytree(run, out)
    calls = []

    def fake_evaluate(cfg, workers=1, progress=True):
        calls.append(cfg.policy)
        return json.loads((run / f"{cfg.policy}.json").read_text())["summary"]

    monkeypatch.setattr(compare_mod, "evaluate", fake_evaluate)
    cfg = CompareConfig(policies=POLICIES, scenes=1, objects="builtin", workers=1, out=str(out),
                        objects_per_scene=(2, 2), width=320, height=240)
    assert compare(cfg, progress=False)["reused"] == {p: True for p in POLICIES}
    assert calls == []
    result = compare(CompareConfig(**{**cfg.__dict__, "seed": 5}), progress=False)  # another config
    assert calls == list(POLICIES) and result["reused"] == {p: False for p in POLICIES}
    compare(CompareConfig(**{**cfg.__dict__, "seed": 5, "force": True}), progress=False)
    assert calls == list(POLICIES) * 2


def test_unknown_policy_fails_before_any_work_with_the_names(tmp_path, monkeypatch, capsys):
    def must_not_run(*args, **kwargs):
        raise AssertionError("work started before the policy names were checked")

    monkeypatch.setattr(compare_mod, "evaluate", must_not_run)
    monkeypatch.setattr(compare_mod, "prepare_library_split", must_not_run)
    out = tmp_path / "out"
    cfg = CompareConfig(policies=("geometric", "no-such-policy"), objects="test", out=str(out))
    with pytest.raises(ZeroGraspError, match="no-such-policy") as info:
        compare(cfg)
    assert "available" in str(info.value) and "'geometric'" in str(info.value) and "'oracle'" in str(info.value)
    assert main(["--policies", "geometric,no-such-policy", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unknown policy 'no-such-policy'" in err and "oracle" in err
    assert not out.exists()


def test_bad_objects_argument_is_rejected(tmp_path):
    with pytest.raises(ZeroGraspError, match="--objects"):
        compare(CompareConfig(policies=("geometric",), objects=str(tmp_path / "missing"), out=str(tmp_path)))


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


def _summary(objects):
    return {"num_objects": len(objects), "success_rate": 0.0, "first_attempt_success_rate": 0.0, "mean_attempts": 1.0,
            "objects": objects}


def test_known_graspable_columns_count_label_graspable_or_picked_objects():
    from zerograsp_env.evaluation.compare import format_markdown_table, known_graspable, table_rows

    grasp = {"scenes": [{"scene": 0, "objects": [{"name": "a", "graspable": True}, {"name": "b", "graspable": False},
                                                 {"name": "c", "graspable": False}]}]}
    summaries = {
        "p": _summary([{"scene": 0, "name": "a", "success": True, "attempts": 1},
                       {"scene": 0, "name": "b", "success": False, "attempts": 3},
                       {"scene": 0, "name": "c", "success": False, "attempts": 3}]),
        "q": _summary([{"scene": 0, "name": "a", "success": True, "attempts": 2},
                       {"scene": 0, "name": "b", "success": True, "attempts": 1},
                       {"scene": 0, "name": "c", "success": False, "attempts": 3}]),
    }
    known = known_graspable(grasp, summaries)
    assert known == {(0, "a"): True, (0, "b"): True, (0, "c"): False}  # b: not by the labels, but q picked it
    rows = {r["policy"]: r for r in table_rows(summaries, known)}
    assert rows["p"]["graspable_objects"] == 2
    assert rows["p"]["graspable_success_pct"] == 50.0 and rows["p"]["graspable_first_attempt_pct"] == 50.0
    assert rows["q"]["graspable_success_pct"] == 100.0 and rows["q"]["graspable_first_attempt_pct"] == 50.0
    md = format_markdown_table(list(rows.values()))
    assert "known graspable" in md.splitlines()[0] and "| 2 / 50.0 / 50.0 |" in md
    assert "graspable_objects" not in table_rows(summaries)[0]  # no labels: no columns


def test_labels_folder_without_records_is_rejected_before_any_work(tmp_path):
    with pytest.raises(ZeroGraspError, match="objects/"):
        compare(CompareConfig(policies=("geometric",), objects="builtin", labels=str(tmp_path), out=str(tmp_path)))
