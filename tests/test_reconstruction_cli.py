"""The ``zerograsp-reconstruction`` command line: weights specs, config, outputs, one-line errors
(the metrics themselves are exercised by tests/test_train.py on a trained model); the env mode
on clutter-removal scenes: every method scored, deterministic, and the ground truth in the
observation's camera frame (built-in objects; the benchmark's test objects when
../shared/benchmarks is there)."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial import cKDTree

import zerograsp_env.evaluation.reconstruction as recon
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation.clutter_removal import round_seed

SHARED = Path(__file__).resolve().parents[2] / "shared"
PACKED_TEST = SHARED / "benchmarks" / "clutter-objects" / "packed" / "test"

CANNED = {
    "split": "val", "items": 1, "weights": {},
    "methods": {"zerograsp": {"objects": 2, "chamfer_mm": 3.5, "f1": 90.0, "normal_consistency": 80.0},
                "observed_points_only": {"objects": 2, "chamfer_mm": 9.0, "f1": 40.0, "normal_consistency": 50.0}},
    "per_family": {"box": {"zerograsp": {"objects": 2, "chamfer_mm": 3.5, "f1": 90.0, "normal_consistency": 80.0},
                           "observed_points_only": {"objects": 2, "chamfer_mm": 9.0, "f1": 40.0,
                                                    "normal_consistency": 50.0}}},
}


def test_weights_specs_name_each_file():
    assert recon.parse_weights(()) is None
    assert recon.parse_weights(("a=x/one.safetensors", "y/two.safetensors")) == {
        "a": "x/one.safetensors", "two": "y/two.safetensors"}
    with pytest.raises(ZeroGraspError, match="two weights named 'm'"):
        recon.parse_weights(("m=a.safetensors", "b/m.safetensors"))


def test_cli_passes_its_config_and_writes_the_outputs(tmp_path, monkeypatch, capsys):
    seen = []

    def fake_evaluate(data, split, weights, max_items, progress=True):
        seen.append((data, split, weights, max_items, progress))
        return CANNED

    monkeypatch.setattr(recon, "evaluate_reconstruction", fake_evaluate)
    js, md = tmp_path / "r.json", tmp_path / "r.md"
    argv = ["--data", "/zg", "--split", "val", "--weights", "a=x.safetensors", "--weights", "y.safetensors,b=z.st",
            "--max-items", "4", "--json", str(js), "--markdown", str(md), "--quiet"]
    assert recon.main(argv) == 0
    assert seen == [("/zg", "val", {"a": "x.safetensors", "y": "y.safetensors", "b": "z.st"}, 4, False)]
    table = capsys.readouterr().out
    assert "| zerograsp | 2 | 3.50 | 90.00 | 80.00 |" in table
    assert md.read_text() == table.rstrip("\n") + "\n"
    assert json.loads(js.read_text()) == CANNED


def test_cli_env_mode_passes_its_config(tmp_path, monkeypatch, capsys):
    seen = []

    def fake_evaluate(scene, object_dir, rounds, seed, weights, depth_noise=True, table_depth_scale=True,
                      progress=True):
        seen.append((scene, object_dir, rounds, seed, weights, depth_noise, table_depth_scale, progress))
        return CANNED

    monkeypatch.setattr(recon, "evaluate_env_reconstruction", fake_evaluate)
    monkeypatch.setattr(recon, "evaluate_reconstruction", lambda *a, **k: pytest.fail("dataset mode started"))
    js = tmp_path / "r.json"
    argv = ["--scene", "pile", "--object-dir", str(tmp_path), "--rounds", "3", "--seed", "2", "--no-depth-noise",
            "--no-table-depth-scale", "--weights", "a=x.safetensors", "--json", str(js), "--quiet"]
    assert recon.main(argv) == 0
    assert seen == [("pile", str(tmp_path), 3, 2, {"a": "x.safetensors"}, False, False, False)]
    assert "| zerograsp | 2 | 3.50 | 90.00 | 80.00 |" in capsys.readouterr().out
    assert json.loads(js.read_text()) == CANNED
    assert recon.main(["--scene", "packed", "--quiet"]) == 0
    assert seen[-1] == ("packed", None, 50, 0, None, True, True, False)


def _ball(rng, n: int = 600, radius_m: float = 0.03):
    """(n, 3) points on a sphere [m] and their unit normals."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return (radius_m * v).astype(np.float32), v.astype(np.float32)


def test_paired_differences_resample_the_scenes():
    rng = np.random.default_rng(0)
    scores = recon._Scores(["exact", "shifted", "same"], knn=8)
    for scene in range(5):
        for _ in range(2):
            gt, normals = _ball(rng)
            exact = {"points_m": gt, "normals": normals}
            scores.add("ball", gt[gt[:, 2] < 0], gt, normals,
                       {"exact": exact, "shifted": {"points_m": gt + np.float32([0.015, 0, 0]), "normals": normals},
                        "same": exact}, scene=scene)
    res = scores.result()
    paired = res["paired"]
    assert paired["reference"] == "exact" and set(paired) == {"reference", "shifted", "same", "observed_points_only"}
    f1, cd = paired["shifted"]["f1"], paired["shifted"]["chamfer_mm"]
    assert (f1["clusters"], f1["count"]) == (5, 10)
    assert f1["estimate"] == pytest.approx(res["shifted"]["f1"] - res["exact"]["f1"], abs=0.01)
    assert f1["high"] < 0 < cd["low"] and f1["p_value"] < 0.05 and cd["p_value"] < 0.05
    assert paired["same"]["f1"]["estimate"] == 0 and paired["same"]["f1"]["p_value"] == 1
    table = recon.markdown_table(res)
    assert "| method | objects | CD [mm] | F1@1cm | NC | F1 - exact [95 % CI], p | CD - exact [mm] [95 % CI], p |" in table
    row = next(line for line in table.splitlines() if line.startswith("| shifted |"))
    assert row.count("[") == 2 and f"{f1['estimate']:+.2f} [{f1['low']:+.2f}, {f1['high']:+.2f}]" in row
    assert next(line for line in table.splitlines() if line.startswith("| exact |")).endswith("| - | - |")


@pytest.mark.parametrize("argv, message", [
    ([], "--data"),
    ([], "--scene"),
    (["--data", "/zg", "--max-items", "0"], "max_items"),
    (["--data", "/zg", "--max-items", "some"], "--max-items"),
    (["--data", "/zg", "--weights", "name="], "[NAME=]FILE"),
    (["--data", "/zg", "--scene", "packed"], "give only one"),
    (["--scene", "heap"], "unknown scene 'heap'; valid: pile, packed"),
    (["--scene", "pile", "--rounds", "0"], "rounds"),
    (["--scene", "pile", "--seed", "-1"], "seed"),
    (["--scene", "pile", "--object-dir", "/no/such/folder"], "is not a folder"),
    (["--data", "/zg", "--object-dir", "/tmp"], "needs --scene"),
    (["--scene", "pile", "--max-items", "3"], "--rounds"),
    (["--scene", "pile", "--figure", "f.png"], "--figure"),
])
def test_bad_arguments_give_one_line_and_exit_2(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(recon, "evaluate_reconstruction", lambda *a, **k: pytest.fail("evaluation started"))
    monkeypatch.setattr(recon, "evaluate_env_reconstruction", lambda *a, **k: pytest.fail("evaluation started"))
    assert recon.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]


# ------------------------------------------------------------------------- env scenes
def _observed_to_truth_mm(scene: str, object_dir, rounds: int) -> list[tuple[str, float]]:
    """(object name, mean distance [mm] of its observed points to its ground-truth samples) for
    every object of ``rounds`` noise-free rounds (seed 0)."""
    from policy.observation import scene_from_observation

    env = gym.make("ZeroGraspClutterRemoval-v0", scene=scene, object_dir=object_dir, depth_noise=False)
    out = []
    for r in range(rounds):
        obs, _ = env.reset(seed=round_seed(0, r))
        net_scene = scene_from_observation(obs)
        truth = recon.env_object_ground_truth(env, obs, net_scene, np.random.default_rng(r))
        assert [o["label"] for o in truth] == [o["label"] for o in net_scene["objects"]]
        for o in truth:
            assert o["surface_points"].shape == o["surface_normals"].shape == (16384, 3)
            np.testing.assert_allclose(np.linalg.norm(o["surface_normals"], axis=1), 1.0, atol=1e-4)
            assert o["partial_points"] is net_scene["objects"][o["index"]]["partial_points"]
            d, _ = cKDTree(o["surface_points"]).query(o["partial_points"])
            out.append((o["name"], 1000.0 * float(d.mean())))
    env.close()
    return out


@pytest.fixture(scope="module")
def env_result():
    return recon.evaluate_env_reconstruction("packed", None, rounds=1, depth_noise=False, progress=False)


def test_env_scenes_score_every_method_on_the_builtin_objects(env_result):
    names = [*recon.default_models(), "observed_points_only"]
    assert list(env_result["methods"]) == names
    assert (env_result["scene"], env_result["rounds"], env_result["seed"], env_result["depth_noise"]) == (
        "packed", 1, 0, False)
    objects = env_result["methods"]["zerograsp"]["objects"]
    assert objects > 0
    for name in names:
        m = env_result["methods"][name]
        assert env_result[name] == m and m["objects"] == objects
        assert np.isfinite(m["chamfer_mm"]) and 0 < m["chamfer_mm"] < 50
        assert 0 <= m["f1"] <= 100 and 0 <= m["normal_consistency"] <= 100
        assert sum(fam[name]["objects"] for fam in env_result["per_family"].values()) == objects
    assert "| observed_points_only |" in recon.markdown_table(env_result)
    paired = env_result["paired"]
    assert paired["reference"] == names[0] and set(paired) == {"reference", *names[1:]}
    assert paired[names[1]]["f1"]["count"] == objects and paired[names[1]]["f1"]["estimate"] == pytest.approx(
        env_result[names[1]]["f1"] - env_result[names[0]]["f1"], abs=0.01)


def test_env_scenes_are_deterministic(env_result):
    weights = {"zerograsp": recon.default_models()["zerograsp"]}
    again = recon.evaluate_env_reconstruction("packed", None, rounds=1, weights=weights, depth_noise=False,
                                              progress=False)
    assert list(again["methods"]) == ["zerograsp", "observed_points_only"]
    for name in again["methods"]:
        assert again[name] == env_result[name]
        assert {f: v[name] for f, v in again["per_family"].items()} == {
            f: v[name] for f, v in env_result["per_family"].items()}


def test_env_scenes_correct_the_depth_scale_on_the_table():
    # dex noise scales the whole depth map (std 3.2 %, about 2 cm here): with the table's
    # correction, as the zerograsp policy has it, the observed points lie closer to the truth
    weights = {"zerograsp": recon.default_models()["zerograsp"]}
    runs = {on: recon.evaluate_env_reconstruction("pile", None, rounds=3, weights=weights, depth_noise=True,
                                                  table_depth_scale=on, progress=False) for on in (True, False)}
    assert runs[True]["table_depth_scale"] is True and runs[False]["table_depth_scale"] is False
    observed = {on: r["observed_points_only"] for on, r in runs.items()}
    assert observed[True]["objects"] == observed[False]["objects"] > 0
    assert observed[True]["chamfer_mm"] < observed[False]["chamfer_mm"] - 1.0, observed
    assert observed[True]["f1"] > observed[False]["f1"], observed


def test_env_ground_truth_lies_under_the_observed_points():
    # a wrong frame (world instead of camera, cam_to_world instead of its inverse) puts them cm apart
    dists = _observed_to_truth_mm("pile", None, rounds=2)
    assert dists and all(d < 3.0 for _, d in dists), dists


@pytest.mark.skipif(not PACKED_TEST.is_dir(), reason="needs ../shared/benchmarks/clutter-objects/packed/test")
def test_env_ground_truth_of_the_benchmark_test_objects():
    dists = _observed_to_truth_mm("packed", str(PACKED_TEST), rounds=1)
    assert dists and all(d < 3.0 for _, d in dists), dists
