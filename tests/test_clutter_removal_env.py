"""ZeroGraspClutterRemoval-v0: scenes in the workspace, termination rule, GSR / DR bookkeeping,
both robots; the round bookkeeping on constructed inputs; ZeroGraspPick-v0 with the hand."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import zerograsp_env  # noqa: F401
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import Grasp
from zerograsp_env.protocol import ClutterRemovalRound

NO_GRASP = np.full(8, np.nan, dtype=np.float32)


def _top_down(position, closing_xy=(0.0, 1.0), width=0.08) -> Grasp:
    """A top-down grasp (approach -z) at ``position``, closing along ``closing_xy``."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([closing_xy[0], closing_xy[1], 0.0])
    y /= np.linalg.norm(y)
    return Grasp(np.asarray(position, dtype=float), np.column_stack([x, y, np.cross(x, y)]), width)


def _grasp_on(env, label: int) -> Grasp:
    """Top-down on object ``label``'s centre, 1.5 cm below its top, across a horizontal axis."""
    sim = env.unwrapped.sim
    T = sim.object_pose(label - 1)
    top = (sim.objects[label - 1].vertices_m @ T[:3, :3].T + T[:3, 3])[:, 2].max()
    axes = [T[:3, i] for i in range(3)]
    y = min(axes, key=lambda v: abs(v[2]))
    return _top_down([T[0, 3], T[1, 3], top - 0.015], y[:2])


@pytest.fixture(scope="module")
def cubes(box_dir):
    env = gym.make("ZeroGraspClutterRemoval-v0", scene="packed", object_dir=box_dir)
    yield env
    env.close()


def test_check_env_and_spaces_match_the_pick_env(box_dir):
    env = gym.make("ZeroGraspClutterRemoval-v0", scene="packed", object_dir=box_dir, num_objects=2)
    check_env(env.unwrapped, skip_render_check=True)
    pick = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir)
    assert set(env.observation_space.spaces) == set(pick.observation_space.spaces)
    assert env.action_space == pick.action_space
    env.close()
    pick.close()


def test_packed_scene_in_the_workspace_and_deterministic(cubes):
    obs, info = cubes.reset(seed=4)
    u = cubes.unwrapped
    poses = [u.sim.object_pose(i) for i in range(u.sim.num_objects)]
    assert 1 <= len(poses) <= 5 and info["round"]["objects_presented"] == len(poses)
    assert all(u.workspace.contains(T[:3, 3]) for T in poses)
    assert obs["robot"] == "hand" and obs["depth"].shape == (480, 640)
    assert set(np.unique(obs["segmentation"])) <= set(range(len(poses) + 1))
    obs2, _ = cubes.reset(seed=4)
    again = [u.sim.object_pose(i) for i in range(u.sim.num_objects)]
    assert all(np.allclose(a, b) for a, b in zip(poses, again))
    np.testing.assert_array_equal(obs["depth"], obs2["depth"])  # the dex noise draws from the seed too


def test_dex_noise_is_on_by_default_and_switchable(box_dir):
    noisy = gym.make("ZeroGraspClutterRemoval-v0", object_dir=box_dir, num_objects=1)
    clean = gym.make("ZeroGraspClutterRemoval-v0", object_dir=box_dir, num_objects=1, depth_noise=False)
    d_noisy, d_clean = noisy.reset(seed=0)[0]["depth"], clean.reset(seed=0)[0]["depth"]
    assert not np.allclose(d_noisy, d_clean)
    assert np.all((d_noisy > 0) == (d_clean > 0))


def test_success_removes_the_object_and_counts(cubes):
    obs, info = cubes.reset(seed=1)
    n = info["round"]["objects_presented"]
    obs, reward, terminated, truncated, info = cubes.step(_grasp_on(cubes, 1).to_action())
    assert info["attempt"]["success"] and reward == 1.0
    assert 1 not in info["remaining_labels"] and info["attempt"]["object"] == info["object_names"][0]
    assert 1 not in set(np.unique(obs["segmentation"]))  # gone from the view
    r = info["round"]
    assert (r["grasps"], r["successes"], r["objects_cleared"]) == (1, 1, 1)
    assert r["gsr"] == 1.0 and r["dr"] == pytest.approx(1 / n)
    assert terminated == (n == 1)


def test_second_failure_in_a_row_ends_the_round(cubes):
    cubes.reset(seed=1)
    empty = _top_down([0.40, 0.12, 0.05]).to_action()  # far from every cube
    assert not cubes.step(empty)[2]  # the released code of VGN / GIGA: 2 failures in a row
    _, reward, terminated, _, info = cubes.step(empty)
    assert terminated and reward == 0.0 and info["round"]["grasps"] == 2
    assert info["round"]["termination"] == "failures"
    assert info["attempt"]["failure_reason"] == "empty_grasp"
    assert info["round"]["gsr"] == 0.0 and info["round"]["dr"] == 0.0
    with pytest.raises(ZeroGraspError, match="round has ended"):
        cubes.step(empty)


def test_a_success_resets_the_failure_count_and_the_rule_is_a_parameter(box_dir):
    env = gym.make("ZeroGraspClutterRemoval-v0", object_dir=box_dir)
    _, info = env.reset(seed=1)
    empty = _top_down([0.40, 0.12, 0.05]).to_action()
    assert not env.step(empty)[2]
    _, _, _, _, info = env.step(_grasp_on(env, info["remaining_labels"][0]).to_action())
    assert info["attempt"]["success"]
    assert not env.step(empty)[2]  # one failure since the success
    env.close()
    first = gym.make("ZeroGraspClutterRemoval-v0", object_dir=box_dir, max_consecutive_failures=1)
    first.reset(seed=1)
    _, _, terminated, _, info = first.step(empty)
    assert terminated and info["round"]["termination"] == "failures" and info["round"]["grasps"] == 1
    first.close()


def test_no_grasp_ends_the_round_without_a_grasp(cubes):
    cubes.reset(seed=2)
    _, reward, terminated, _, info = cubes.step(NO_GRASP)
    assert terminated and reward == 0.0 and info["attempt"] is None
    assert info["round"]["termination"] == "no_grasp" and info["round"]["grasps"] == 0
    assert info["round"]["gsr"] is None and info["round"]["dr"] == 0.0


def test_clearing_the_table_ends_the_round(box_dir):
    env = gym.make("ZeroGraspClutterRemoval-v0", object_dir=box_dir, num_objects=2)
    _, info = env.reset(seed=0)
    terminated = False
    while not terminated:
        label = info["remaining_labels"][0]
        _, _, terminated, _, info = env.step(_grasp_on(env, label).to_action())
        assert info["attempt"]["success"], info["attempt"]
    assert info["round"]["termination"] == "clear"
    assert info["round"]["dr"] == 1.0 and info["round"]["gsr"] == 1.0
    env.close()


def test_objects_leaving_the_workspace_are_removed_not_cleared(cubes):
    _, info = cubes.reset(seed=3)
    u = cubes.unwrapped
    u.sim.set_object_pose(0, np.array([0.9, 0.4, 0.025]), np.array([1.0, 0, 0, 0]))  # pushed off
    _, _, _, _, info = cubes.step(_top_down([0.40, 0.12, 0.05]).to_action())
    assert 1 not in info["remaining_labels"]
    assert info["objects"][0]["failure_reasons"] == ["left_workspace"] and not info["objects"][0]["success"]
    assert info["round"]["objects_left_workspace"] == 1 and info["round"]["objects_cleared"] == 0


def test_invalid_action_is_a_failed_grasp(cubes):
    cubes.reset(seed=1)
    bad = _top_down([0.5, 0.0, 0.05]).to_action()
    bad[3:7] *= 2.0  # not a unit quaternion
    _, _, terminated, _, info = cubes.step(bad)
    assert not terminated and info["attempt"]["failure_reason"] == "invalid_action" and info["round"]["grasps"] == 1


def test_bad_arguments_raise_clear_errors(box_dir):
    for kwargs, match in [(dict(scene="heap"), "unknown scene"), (dict(robot="ur5"), "unknown robot"),
                          (dict(num_objects=0), "num_objects"), (dict(max_consecutive_failures=0), "max_consecutive")]:
        with pytest.raises(ZeroGraspError, match=match):
            gym.make("ZeroGraspClutterRemoval-v0", object_dir=box_dir, **kwargs)


def test_pile_scene_with_the_arm(box_dir):
    env = gym.make("ZeroGraspClutterRemoval-v0", scene="pile", robot="panda", object_dir=box_dir, num_objects=2)
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    assert obs["robot"] == "panda" and env.observation_space.contains(obs)
    assert all(u.workspace.contains(u.sim.object_position(i)) for i in range(u.sim.num_objects))
    label = max(info["remaining_labels"], key=lambda lab: u.sim.object_position(lab - 1)[2])  # the top one
    _, _, _, _, info = env.step(_grasp_on(env, label).to_action())
    assert info["attempt"]["success"], info["attempt"]  # into the bin
    assert u.layout.in_bin(u.sim.object_position(label - 1)) or label - 1 in u.sim.removed
    env.close()


# ---------------------------------------------------------------- round bookkeeping
def test_round_bookkeeping_on_a_constructed_sequence():
    rnd = ClutterRemovalRound(["a", "b", "c", "d"], max_consecutive_failures=2)
    rnd.record(1, True, None)
    rnd.record(2, False, "slipped")
    assert rnd.update_termination() is None  # one failure in a row of 2 allowed
    rnd.record(2, True, None)
    rnd.remove(3, "left_workspace")
    rnd.record(4, False, "collision")
    rnd.record(None, False, "empty_grasp")
    assert rnd.update_termination() == "failures"
    s = rnd.summary()
    assert (s["grasps"], s["successes"], s["objects_cleared"], s["objects_presented"]) == (5, 2, 2, 4)
    assert s["gsr"] == pytest.approx(0.4) and s["dr"] == pytest.approx(0.5)
    assert s["failure_reasons"] == {"slipped": 1, "collision": 1, "empty_grasp": 1}
    assert s["objects_left_workspace"] == 1
    with pytest.raises(ValueError, match="round has ended"):
        rnd.record(4, True, None)


def test_round_termination_order():
    rnd = ClutterRemovalRound(["a"])
    rnd.record(1, True, None)
    assert rnd.update_termination(no_grasp=True) == "clear"  # a clear table wins
    rnd = ClutterRemovalRound(["a", "b"], max_consecutive_failures=5)
    for _ in range(3):
        rnd.record(1, False, "slipped")
    assert rnd.update_termination(max_grasps=3) == "max_grasps"
    with pytest.raises(ValueError):
        ClutterRemovalRound(["a"], max_consecutive_failures=0)


# ---------------------------------------------------------------- the pick env with the hand
def test_pick_env_with_the_floating_hand(box_dir):
    env = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir, robot="hand", width=160, height=120)
    obs, info = env.reset(seed=0)
    assert obs["robot"] == "hand" and env.observation_space.contains(obs)
    _, reward, terminated, _, info = env.step(_grasp_on(env, 1).to_action())
    assert info["attempt"]["success"] and reward == 1.0 and terminated
    assert 0 in env.unwrapped.sim.removed
    with pytest.raises(ZeroGraspError, match="unknown robot"):
        gym.make("ZeroGraspPick-v0", robot="ur5")
    env.close()


# ---------------------------------------------------------------- the benchmark's own objects
SHARED = Path(__file__).resolve().parents[2] / "shared"
PACKED_TEST = SHARED / "benchmarks" / "clutter-objects" / "packed" / "test"
VGN_WEIGHTS = SHARED / "peers" / "vgn_conv.pth"


@pytest.mark.skipif(not (PACKED_TEST.is_dir() and VGN_WEIGHTS.is_file()),
                    reason="needs ../shared/benchmarks/clutter-objects and ../shared/peers/vgn_conv.pth")
def test_vgn_clears_packed_test_objects_with_the_hand(monkeypatch):
    from zerograsp_env.policies import make_policy

    monkeypatch.setenv("ZEROGRASP_VGN_WEIGHTS", str(VGN_WEIGHTS))
    env = gym.make("ZeroGraspClutterRemoval-v0", scene="packed", object_dir=PACKED_TEST, depth_noise=False)
    policy = make_policy("vgn")
    successes = grasps = 0
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        assert info["round"]["objects_presented"] >= 2
        done = False
        while not done:
            out = policy.act(obs)
            obs, _, terminated, truncated, info = env.step(NO_GRASP if out.grasp is None else out.grasp.to_action())
            done = terminated or truncated
        successes += info["round"]["successes"]
        grasps += info["round"]["grasps"]
    assert grasps >= 3 and successes >= 1  # measured: 70 % GSR over 100 clean rounds
    env.close()


def test_evaluate_runs_the_pick_protocol_with_the_hand(box_dir):
    from zerograsp_env.evaluation.evaluate import EvalConfig, evaluate

    with pytest.raises(ZeroGraspError, match="robot"):
        EvalConfig(robot="ur5")
    cfg = EvalConfig(policy="oracle", scenes=1, object_dir=str(box_dir), objects_per_scene=(1, 1), robot="hand",
                     width=160, height=120)
    summary = evaluate(cfg, progress=False)
    assert summary["success_rate"] == 1.0, summary


def test_reset_frees_the_previous_round_and_the_generation_model_before_the_heap_trim(cubes, monkeypatch):
    """#15 soak: whatever a reset lets go of must be gone when it hands the freed heap back
    (``release_freed_memory``), else it stays resident for the next round: the previous round's
    scene, simulation, renderer and bookkeeping, and the new scene's generation model (its
    MjModel and MjData, ~50 MB on the built-in set), which the env does not keep."""
    import weakref

    import zerograsp_env.clutter_removal_v0 as crv
    import zerograsp_env.pick_v0 as pick_v0

    u = cubes.unwrapped
    cubes.reset(seed=1)
    cubes.step(_top_down([0.40, 0.12, 0.05]).to_action())
    old = {name: weakref.ref(obj) for name, obj in
           [("scene", u.scene), ("sim", u.sim), ("renderer", u._renderer), ("round", u.round),
            ("execution", u.last_execution)]}
    generation = []

    def generate(*args, **kwargs):
        scene = crv.generate_packed.__wrapped__(*args, **kwargs)
        generation.append(weakref.ref(scene.generation_sim))
        return scene

    generate.__wrapped__ = crv.generate_packed
    alive_at_trim = []
    monkeypatch.setattr(crv, "generate_packed", generate)
    monkeypatch.setattr(pick_v0, "release_freed_memory",
                        lambda: alive_at_trim.append(sorted(k for k, r in [*old.items(), *(("generation", g) for g in generation)]
                                                            if r() is not None)))
    cubes.reset(seed=2)
    assert generation and alive_at_trim == [[]]  # one trim, nothing of the old round nor the generation model left
    assert u.scene.generation_sim is None and u.sim is not None and u.round is not None
