"""Tests of policy.geometric: antipodal grasps from the observed point cloud only."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from policy.geometric import GeometricConfig, GeometricPolicy
from policy.memory import RepeatConfig, RepeatMemory
from zerograsp_env.camera import depth_to_points_world
from zerograsp_env.grasp import invalid_action_reason
from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.policies import fallback_grasp, make_policy

OBS_KEYS = ("rgb", "depth", "segmentation", "intrinsics", "cam_to_world", "robot_qpos")


def frozen_obs(obs: dict) -> dict:
    """A plain dict of read-only copies of the observation arrays (nothing else reachable)."""
    out = {}
    for k in OBS_KEYS:
        a = np.array(obs[k], copy=True)
        a.setflags(write=False)
        out[k] = a
    return out


def observed_centroid(obs: dict, label: int) -> np.ndarray:
    mask = obs["segmentation"] == label
    return depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], mask).mean(axis=0)


@pytest.fixture(scope="module")
def scenes():
    """Observations of three 1-object scenes (built-in objects, 320x240), env closed after."""
    env = gym.make("ZeroGraspPick-v0", num_objects=1, width=320, height=240)
    out = []
    for seed in (0, 1, 2):
        obs, info = env.reset(seed=seed)
        out.append((frozen_obs(obs), info["object_names"][0]))
    env.close()  # the policy below sees only the observation dicts
    return out


@pytest.fixture(scope="module")
def policy():
    return GeometricPolicy()


def test_grasp_on_the_observed_object(scenes, policy):
    for obs, name in scenes:
        policy.reset(0)
        out = policy.act(obs)
        g = out.grasp
        assert g is not None and not out.debug["fallback"], name
        assert invalid_action_reason(g.to_action()) is None
        centroid = observed_centroid(obs, 1)
        assert np.linalg.norm(g.position_world_m - centroid) < 0.03, (name, g.position_world_m, centroid)
        assert 0.0 < g.width_m <= MAX_OPENING_M
        assert g.position_world_m[2] > 0.01, name  # TCP above the table
        assert g.approach_world[2] < 0.0, name  # approaches from above
        np.testing.assert_allclose(g.rotation_world.T @ g.rotation_world, np.eye(3), atol=1e-9)
        assert out.debug["target_label"] == 1
        # Display data: ranked candidates, reasons, the cloud, timings.
        assert out.candidates and all(a.score >= b.score for a, b in zip(out.candidates, out.candidates[1:]))
        assert {r for _, r in out.rejected} <= {"too_wide", "empty", "collision", "ik_unreachable"}
        assert out.points_world_m.ndim == 2 and out.points_world_m.shape[1] == 3
        assert out.debug["timings"]["total_s"] > 0


def test_act_reads_only_the_observation(scenes):
    obs, _ = scenes[0]
    before = {k: obs[k].copy() for k in OBS_KEYS}
    pol = GeometricPolicy()  # built without any env
    out = pol.act(obs)  # read-only arrays: any write would raise
    assert out.grasp is not None
    for k in OBS_KEYS:
        np.testing.assert_array_equal(obs[k], before[k])
    # rgb is not needed: the grasp is the same without it.
    no_rgb = {k: v for k, v in obs.items() if k != "rgb"}
    g2 = GeometricPolicy().act(no_rgb).grasp
    np.testing.assert_array_equal(g2.to_action(), out.grasp.to_action())


def test_deterministic_given_obs_seed_and_earlier_attempts(scenes):
    obs, _ = scenes[1]
    a = GeometricPolicy(seed=3).act(obs).grasp.to_action()
    b = GeometricPolicy(seed=3).act(obs).grasp.to_action()
    np.testing.assert_array_equal(a, b)
    pol = GeometricPolicy(seed=3)
    pol.act(obs)
    pol.reset(3)  # a new episode forgets the attempt
    np.testing.assert_array_equal(pol.act(obs).grasp.to_action(), a)


def test_a_second_attempt_does_not_repeat_the_first(scenes):
    obs, _ = scenes[0]
    pol = GeometricPolicy()
    first = pol.act(obs)
    second = pol.act(obs)  # e.g. the first attempt failed and nothing moved
    assert second.debug["attempts_remembered"] == 1
    memory = RepeatMemory(pol.config.repeat)
    memory.remember(first.grasp)
    assert not memory.repeats(second.grasp.position_world_m[None], second.grasp.rotation_world[None])[0, 0]


def test_repeat_settings_reach_the_memory():
    pol = GeometricPolicy(GeometricConfig(repeat_distance_m=0.05, repeat_angle_deg=12.0, repeat_penalty=0.7))
    assert pol._memory.config == RepeatConfig(0.05, 12.0, 0.7)
    assert GeometricConfig().repeat == RepeatConfig(0.015, 25.0, 0.5)  # the policy's own values


def test_fallback_is_the_shared_fallback_grasp(scenes):
    obs, _ = scenes[0]
    # Nothing fits a 1 mm opening: zerograsp_env.policies.fallback_grasp, exactly (on the
    # uncorrected depth; the corrected one: test_the_fallback_grasp_reads_the_corrected_depth).
    out = GeometricPolicy(GeometricConfig(max_object_width_m=0.001, table_depth_scale=False)).act(obs)
    assert out.debug["fallback"] and out.debug["target_label"] is None
    expected = fallback_grasp(obs)
    np.testing.assert_array_equal(out.grasp.to_action(), expected.to_action())
    assert out.grasp.width_m == MAX_OPENING_M
    np.testing.assert_allclose(out.grasp.approach_world, [0.0, 0.0, -1.0])
    assert np.linalg.norm(out.grasp.position_world_m[:2] - observed_centroid(obs, 1)[:2]) < 0.02
    assert any(r == "too_wide" for _, r in out.rejected)
    # No object in the segmentation: no grasp (the evaluation logs a failed attempt).
    empty = dict(obs, segmentation=np.zeros_like(obs["segmentation"]))
    out = GeometricPolicy().act(empty)
    assert out.debug["fallback"] and out.grasp is None


def test_bad_observation_shapes(scenes):
    obs, _ = scenes[0]
    with pytest.raises(ValueError, match="depth/segmentation"):
        GeometricPolicy().act(dict(obs, segmentation=obs["segmentation"][:-1]))


def test_picks_a_box_closed_loop(box_dir):
    env = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir, width=320, height=240)
    try:
        obs, _ = env.reset(seed=0)
        pol = make_policy("geometric")
        assert isinstance(pol, GeometricPolicy)
        out = pol.act(frozen_obs(obs))
        _, reward, terminated, _, info = env.step(out.grasp.to_action())
        assert info["attempt"]["success"], info["attempt"]
        assert reward == 1.0 and terminated
    finally:
        env.close()


@pytest.mark.parametrize("correct", [True, False])
def test_a_depth_scale_error_is_removed_on_the_table(scenes, argument_spy, correct):
    """The policy divides the depth by its global scale error, measured on the table (z = 0)."""
    import policy.geometric as geometric

    seen = argument_spy(geometric, "depth_view")
    obs = dict(scenes[0][0])
    obs["depth"] = (obs["depth"] * 0.97).astype(np.float32)
    GeometricPolicy(GeometricConfig(table_depth_scale=correct)).act(obs)
    valid = scenes[0][0]["depth"] > 0
    error_m = np.abs(seen[0] - scenes[0][0]["depth"])[valid].max()
    assert (error_m < 2e-3) if correct else (error_m > 0.01)


def test_the_fallback_grasp_reads_the_corrected_depth(scenes):
    # nothing fits a 1 mm opening: the fallback, placed on the scale-corrected depth map
    obs = dict(scenes[0][0])
    obs["depth"] = (obs["depth"] * 0.97).astype(np.float32)  # about 1.5 cm nearer the camera
    out = GeometricPolicy(GeometricConfig(max_object_width_m=0.001)).act(obs)
    assert out.debug["fallback"]
    on_true = fallback_grasp(scenes[0][0]).position_world_m
    on_scaled = fallback_grasp(obs).position_world_m
    assert np.linalg.norm(on_scaled - on_true) > 0.01
    assert np.linalg.norm(out.grasp.position_world_m - on_true) < 2e-3
