"""zerograsp-ranking: a policy's own score against executed outcomes (precision@k, AUC, pairs)."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest

from zerograsp_env.evaluation.ranking import (
    RankingConfig,
    main,
    measure_ranking,
    paired_comparison,
    reliability,
    summarize_policy,
)


@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    """The tiny dataset (conftest): its val split has 2 scenes, cameras cell (320 x 240) and side."""
    return tiny_dataset[0]


#: Labelled tries per object the fake policies offer (the first ones; 6 are stored).
TRIES = 5


def _key(depth) -> int:
    return zlib.crc32(np.asarray(depth, dtype=np.float32).tobytes())


class _OutcomePolicy:
    """A fake ranking policy offering the first ``TRIES`` labelled tries of every placed object of the val
    scenes, scored by its outcome (executed here with a freshly built hand scene per try, as
    ``zerograsp-label-quality`` does): ``oracle`` scores successes ~1 and failures ~0, the
    anti-oracle the reverse (a small tie-break keeps the scores distinct)."""

    def __init__(self, root, outcomes: dict, oracle: bool, camera: str = "cell"):
        from policy.data.dataset import SceneIndex

        self.name = "oracle" if oracle else "anti-oracle"
        self.calls = 0
        self.expected = {}  # (scene, object, score) -> success
        self.rows = {}
        index = SceneIndex(root, "val")
        for s in range(len(index)):
            scene = index.load_scene(s)
            view = next(v for v in scene["views"] if str(v["camera"]) == camera)
            rows = []
            for k in range(len(scene["object_ids"])):
                if not scene["placed"][k]:
                    continue
                r = _try_rows(index, scene, k)
                ok = np.array(outcomes[s, k], dtype=float)
                r[:, 0] = (ok if oracle else 1.0 - ok) + 0.001 * np.arange(len(r))[::-1] / len(r)
                self.expected.update({(s, k, float(sc)): bool(o) for sc, o in zip(r[:, 0], ok)})
                rows.append(r)  # in try order: the scores, not the row order, are the ranking
            self.rows[_key(view["depth_noisy"])] = np.concatenate(rows)

    def reset(self, seed=None):
        pass

    def act(self, obs):
        raise AssertionError("the ranking evaluation must use rank_grasps, not act")

    def rank_grasps(self, obs):
        self.calls += 1
        return self.rows[_key(obs["depth"])]


def _try_rows(index, scene: dict, k: int) -> np.ndarray:
    """(TRIES, 17) world-frame rows of the first labelled tries of object k (label k + 1)."""
    from policy.data.scenes import grasp_set_from_record

    tries = grasp_set_from_record(index.object_record(scene["object_ids"][k]))
    return tries.subset(np.arange(TRIES)).transformed(scene["poses"][k]).to_graspnet_rows(object_id=k + 1)


def _fresh_outcomes(root) -> dict:
    """{(scene, object): [success of each labelled try]} for the placed objects of the val
    scenes, each try in a newly built scene (not the evaluation's restored state)."""
    from policy.data.dataset import SceneIndex
    from zerograsp_env.evaluation.label_quality import hand_outcome, hand_simulation, scene_asset_loader
    from zerograsp_env.grasp import Grasp, actions_from_graspnet_array
    from zerograsp_env.hand_execution import FloatingHandExecutor

    index = SceneIndex(root, "val")
    assets_of, executor = scene_asset_loader(index), FloatingHandExecutor()
    out = {}
    for s in range(len(index)):
        scene = index.load_scene(s)
        for k in range(len(scene["object_ids"])):
            if scene["placed"][k]:
                rows = _try_rows(index, scene, k)
                grasps = [Grasp.from_action(a) for a in actions_from_graspnet_array(rows)]
                out[s, k] = [hand_outcome(executor, hand_simulation(assets_of(scene), scene), k, g)[1] for g in grasps]
    return out


class _ActOnly:
    name = "act-only"

    def reset(self, seed=None):
        pass

    def act(self, obs):
        raise AssertionError("not called")


# ---------------------------------------------------------------------- figures (no physics)
def _rows(spec):
    """[(scene, object, rank, score, success)] -> row dicts."""
    return [{"scene": s, "object": o, "rank": r, "score": sc, "success": ok, "outcome": "success" if ok else "empty"}
            for s, o, r, sc, ok in spec]


SCENES = [{"scene": 0, "objects": [0, 1]}, {"scene": 1, "objects": []}, {"scene": 2, "objects": [0, 2]}]


def test_precision_auc_and_reliability_from_rows():
    rows = _rows([
        (0, 0, 1, 0.9, True), (0, 0, 2, 0.8, False), (0, 0, 3, 0.7, True),
        (0, 1, 1, 0.6, False), (0, 1, 2, 0.5, True),
        (2, 0, 1, 0.4, True),
        # scene 2, object 2: no grasp (a failure for both precisions)
    ])
    s = summarize_policy(rows, SCENES, top_k=2, seed=0)
    assert (s["objects"], s["objects_with_grasps"], s["grasps_executed"]) == (4, 3, 6)
    assert s["precision_at_1"]["estimate"] == pytest.approx(2 / 4)  # objects (0,0) and (2,0)
    assert s["precision_at_1"]["clusters"] == 2  # the scene without objects is no cluster
    # top-2: (0,0) 1/2, (0,1) 1/2, (2,0) 1/1, (2,2) 0 -> mean 0.5
    assert s["precision_at_k"]["estimate"] == pytest.approx(0.5)
    # successes 0.9 0.7 0.5 0.4 vs failures 0.8 0.6: pairs won 1+1 + 0+1 + 0+0 + 0+0 = 3 of 8
    assert s["auc"] == pytest.approx(3 / 8)
    # within objects: (0,0) successes 0.9 0.7 vs failure 0.8 -> 1/2; (0,1) 0.5 vs 0.6 -> 0; (2,0) one class
    assert s["auc_within_object"] == pytest.approx(0.25) and s["objects_with_both_outcomes"] == 2
    assert s["outcomes"] == {"success": 4, "empty": 2}
    assert summarize_policy(_rows([(0, 0, 1, 0.5, True)]), SCENES, 2)["auc"] is None  # one class only

    rel = reliability([0.05, 0.07, 0.55, 1.0], [True, False, True, True], "raw")
    assert [(b["low"], b["count"], b["success_rate"]) for b in rel] == [(0.0, 2, 0.5), (0.5, 1, 1.0), (0.9, 1, 1.0)]
    rel = reliability([10.0, 20.0, 30.0, 40.0], [False, False, True, True], "percentile", bins=2)
    assert [(b["count"], b["success_rate"]) for b in rel] == [(2, 0.0), (2, 1.0)]


def test_paired_comparison_of_precision_at_1():
    good = _rows([(0, 0, 1, 1.0, True), (0, 1, 1, 1.0, True), (2, 0, 1, 1.0, True), (2, 2, 1, 1.0, False)])
    bad = _rows([(0, 0, 1, 1.0, False), (0, 1, 1, 1.0, True), (2, 0, 1, 1.0, False)])
    p = paired_comparison(good, bad, SCENES, seed=0)
    assert p["bootstrap"]["estimate"] == pytest.approx(3 / 4 - 1 / 4)
    assert (p["mcnemar"]["n"], p["mcnemar"]["b10"], p["mcnemar"]["b01"]) == (4, 2, 0)


# ---------------------------------------------------------------------- executed (physics)
def test_oracle_ordering_beats_the_anti_oracle_and_anti_scores_give_auc_below_half(dataset):
    outcomes = _fresh_outcomes(dataset)
    oracle, anti = _OutcomePolicy(dataset, outcomes, True), _OutcomePolicy(dataset, outcomes, False)
    cfg = RankingConfig(data=str(dataset), split="val", scenes=5, top_k=TRIES, camera="cell", seed=0)
    res = measure_ranking(cfg, {"oracle": oracle, "anti": anti}, progress=False)
    assert res["scenes"] == 2 and oracle.calls == anti.calls == 2
    objects = [(sc["scene"], k) for sc in res["scene_objects"] for k in sc["objects"]]
    tries = {o: outcomes[o] for o in objects}
    assert any(any(v) for v in tries.values()), "no labelled try holds its object: the test has no signal"
    o, a = res["policies"]["oracle"], res["policies"]["anti"]
    for policy, summary in ((oracle, o), (anti, a)):
        # Every try of every counted object ran, with the outcome of a freshly built scene.
        assert summary["grasps_executed"] == sum(len(v) for v in tries.values()) and summary["objects"] == len(objects)
        assert all(r["success"] == policy.expected[r["scene"], r["object"], r["score"]] for r in summary["rows"])
        assert all(r["rank"] == 1 for r in summary["rows"]
                   if r["score"] == max(x["score"] for x in summary["rows"] if x["object"] == r["object"]
                                        and x["scene"] == r["scene"]))
    assert o["precision_at_1"]["estimate"] == pytest.approx(sum(any(v) for v in tries.values()) / len(objects))
    assert a["precision_at_1"]["estimate"] == pytest.approx(sum(all(v) for v in tries.values()) / len(objects))
    assert o["precision_at_1"]["estimate"] > a["precision_at_1"]["estimate"]
    assert o["precision_at_k"]["estimate"] == pytest.approx(a["precision_at_k"]["estimate"])  # the same tries each
    assert o["auc"] == 1.0 and a["auc"] == 0.0
    assert o["auc_within_object"] in (None, 1.0) and a["auc_within_object"] in (None, 0.0)
    (pair,) = res["paired"]
    assert (pair["a"], pair["b"]) == ("oracle", "anti")
    diff = o["precision_at_1"]["estimate"] - a["precision_at_1"]["estimate"]
    assert pair["bootstrap"]["estimate"] == pytest.approx(diff)
    assert pair["mcnemar"]["b01"] == 0 and pair["mcnemar"]["b10"] == round(diff * len(objects))
    # Deterministic: the first scene again, top 2, gives the same rows.
    again = measure_ranking(RankingConfig(data=str(dataset), scenes=1, top_k=2, camera="cell"),
                            {"oracle": oracle}, progress=False)
    assert again["policies"]["oracle"]["rows"] == [r for r in o["rows"] if r["scene"] == 0 and r["rank"] <= 2]


def test_geometric_rank_grasps_are_the_act_candidates_with_their_object(dataset):
    from policy.data.dataset import SceneIndex
    from policy.geometric import GeometricPolicy
    from zerograsp_env.evaluation.grasp_ap import observation_from_item
    from zerograsp_env.grasp import actions_from_graspnet_array

    scene = SceneIndex(dataset, "val").load_scene(0)
    view = next(v for v in scene["views"] if str(v["camera"]) == "cell")
    obs = observation_from_item({**view, "depth": view["depth_noisy"]})
    policy = GeometricPolicy()
    rows = policy.rank_grasps(obs)
    out = policy.act(obs)
    assert rows.shape[1] == 17 and len(rows) >= len(out.candidates) > 0
    assert np.all(np.diff(rows[:, 0]) <= 0)  # best first
    assert set(np.unique(rows[:, 16]).astype(int)) <= set(out.debug["object_labels"])
    actions = actions_from_graspnet_array(rows[: len(out.candidates)])
    np.testing.assert_allclose(actions[:, :3], [g.position_world_m for g in out.candidates], atol=1e-6)
    np.testing.assert_allclose(rows[: len(out.candidates), 0], [g.score for g in out.candidates])


def test_command_writes_the_figures_rows_and_plot(dataset, tmp_path, capsys):
    from PIL import Image

    out_json, out_png = tmp_path / "ranking.json", tmp_path / "ranking.png"
    assert main(["--data", str(dataset), "--policies", "geometric", "--scenes", "1", "--top-k", "2",
                 "--camera", "cell", "--json", str(out_json), "--plot", str(out_png), "--quiet"]) == 0
    assert "| geometric |" in capsys.readouterr().out
    res = json.loads(out_json.read_text())
    g = res["policies"]["geometric"]
    assert (res["scenes"], res["top_k"], res["camera"], res["noisy_depth"]) == (1, 2, "cell", True)
    assert g["grasps_executed"] == len(g["rows"]) > 0 and sum(b["count"] for b in g["reliability"]) == len(g["rows"])
    assert {r["rank"] for r in g["rows"]} <= {1, 2}
    top1 = [r["success"] for r in g["rows"] if r["rank"] == 1]
    assert g["precision_at_1"]["estimate"] == pytest.approx(sum(top1) / g["objects"])
    assert set(g["rows"][0]) == {"scene", "object", "rank", "score", "success", "outcome"}
    with Image.open(out_png) as image:
        assert image.format == "PNG" and image.size[0] >= 600


@pytest.mark.parametrize("argv, message", [
    (["--policies", "nope"], "unknown policy 'nope'; available:"),
    (["--policies", "oracle"], "policy 'oracle' has no rank_grasps(obs)"),
    (["--split", "test"], "has no shards for split 'test'"),
    (["--camera", "top"], "--camera 'top' is not a camera of"),
    (["--top-k", "0"], "--top-k must be an integer >= 1, got 0"),
])
def test_bad_input_gives_one_line_and_status_2(dataset, argv, message, capsys):
    assert main(["--data", str(dataset), "--quiet", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_missing_data_and_policy_without_rank_grasps(tmp_path, capsys):
    assert main(["--data", str(tmp_path / "nowhere"), "--quiet"]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    from zerograsp_env.errors import ZeroGraspError

    with pytest.raises(ZeroGraspError, match="has no rank_grasps"):
        measure_ranking(RankingConfig(data=str(tmp_path)), {"act-only": _ActOnly()}, progress=False)
