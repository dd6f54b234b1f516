"""ZeroGraspPick-v0: API conformance, determinism, a full pick, bad input, bookkeeping."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from zerograsp_env.errors import MeshLoadError, PhysicsError, ZeroGraspError
from zerograsp_env.grasp import Grasp

SMALL = dict(width=160, height=120)
TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def _top_down_grasp(env, label=1, width=0.065):
    """A top-down grasp centred on object ``label``, closing along its most horizontal axis."""
    sim = env.unwrapped.sim
    T = sim.object_pose(label - 1)
    axes = [T[:3, i] for i in range(3)]
    y = min(axes, key=lambda v: abs(v[2])).copy()
    y[2] = 0.0
    y /= np.linalg.norm(y)
    x = np.array([0.0, 0.0, -1.0])
    p = T[:3, 3].copy()
    p[2] = max(p[2], 0.015)
    return Grasp(p, np.column_stack([x, y, np.cross(x, y)]), width)


@pytest.fixture(scope="module")
def cube_env(box_dir):
    env = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir, **SMALL)
    yield env
    env.close()


def test_check_env_passes():
    env = gym.make("ZeroGraspPick-v0", num_objects=(1, 2), **SMALL)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_observation_contents(cube_env):
    obs, info = cube_env.reset(seed=3)
    assert obs["rgb"].shape == (120, 160, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].dtype == np.float32 and obs["segmentation"].dtype == np.int32
    assert set(np.unique(obs["segmentation"])) == {0, 1}
    assert info["object_names"] == ["cube"]
    # the camera looks at the pick area: its optical axis (OpenCV z) points down and forward
    assert obs["cam_to_world"][2, 2] < -0.5
    assert cube_env.observation_space.contains(obs)


def test_reset_is_deterministic_by_seed():
    env = gym.make("ZeroGraspPick-v0", num_objects=(3, 4), **SMALL)
    a, ia = env.reset(seed=7)
    b, ib = env.reset(seed=7)
    c, _ = env.reset(seed=8)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert ia == ib
    assert not np.array_equal(a["depth"], c["depth"])
    env.close()


def test_full_pick_of_a_box_succeeds(cube_env):
    obs, _ = cube_env.reset(seed=0)
    q_home = obs["robot_qpos"].copy()
    obs, reward, terminated, truncated, info = cube_env.step(_top_down_grasp(cube_env).to_action())
    assert info["attempt"]["success"], info["attempt"]
    assert info["attempt"]["failure_reason"] is None
    assert reward == 1.0 and terminated and not truncated
    assert info["objects"][0]["success"] and info["objects"][0]["attempts"] == 1
    # back home, and the picked cube is no longer visible
    np.testing.assert_allclose(obs["robot_qpos"][:7], q_home[:7], atol=0.02)
    assert set(np.unique(obs["segmentation"])) == {0}


@pytest.mark.parametrize(
    "mutate",
    [
        lambda a: a.__setitem__(0, np.nan),
        lambda a: a.__setitem__(slice(3, 7), [0.5, 0.5, 0.0, 0.0]),  # norm 0.707
        lambda a: a.__setitem__(7, 0.09),  # wider than the hand
        lambda a: a.__setitem__(7, -0.01),
    ],
    ids=["nan", "non_unit_quaternion", "too_wide", "negative_width"],
)
def test_invalid_action_is_a_failed_attempt_and_nothing_moves(cube_env, mutate):
    obs, _ = cube_env.reset(seed=1)
    action = _top_down_grasp(cube_env).to_action()
    mutate(action)
    obs2, reward, terminated, _, info = cube_env.step(action)
    assert info["attempt"]["failure_reason"] == "invalid_action"
    assert not info["attempt"]["success"] and reward == 0.0 and not terminated
    np.testing.assert_array_equal(obs2["robot_qpos"], obs["robot_qpos"])
    np.testing.assert_array_equal(obs2["depth"], obs["depth"])


def test_wrong_action_shape_is_invalid(cube_env):
    cube_env.reset(seed=1)
    _, _, _, _, info = cube_env.step(np.zeros(5, dtype=np.float32))
    assert info["attempt"]["failure_reason"] == "invalid_action"


def test_unreachable_pose_reports_ik_unreachable(cube_env):
    cube_env.reset(seed=1)
    far = Grasp(np.array([1.4, 0.0, 0.1]), TOP_DOWN, 0.05)
    _, _, _, _, info = cube_env.step(far.to_action())
    assert info["attempt"]["failure_reason"] == "ik_unreachable"


def test_empty_grasp_is_reported(cube_env):
    cube_env.reset(seed=1)
    p = cube_env.unwrapped.sim.object_position(0) + np.array([0.0, 0.12, 0.0])
    p[2] = 0.03
    _, _, _, _, info = cube_env.step(Grasp(p, TOP_DOWN, 0.03).to_action())
    assert info["attempt"]["failure_reason"] == "empty_grasp"


def test_object_removed_after_three_failed_attempts(cube_env):
    cube_env.reset(seed=2)
    bad = np.full(8, np.nan, dtype=np.float32)
    for k in range(1, 4):
        _, _, terminated, _, info = cube_env.step(bad)
        assert info["attempt"]["object_attempt"] == k
        assert terminated == (k == 3)
    assert info["objects"][0]["failure_reasons"] == ["invalid_action"] * 3
    with pytest.raises(ZeroGraspError, match="reset"):
        cube_env.step(bad)


def test_attempt_is_attributed_to_nearest_object():
    env = gym.make("ZeroGraspPick-v0", num_objects=3, **SMALL)
    env.reset(seed=4)
    sim = env.unwrapped.sim
    for label in (1, 2, 3):
        p = sim.object_position(label - 1)
        assert env.unwrapped._attribute(np.concatenate([p, [1, 0, 0, 0, 0.05]])) == label
    env.close()


def test_physics_blow_up_is_reported_not_propagated(cube_env, monkeypatch):
    obs, _ = cube_env.reset(seed=0)
    executor = cube_env.unwrapped.executor

    def exploding(sim, grasp):
        sim.data.qvel[:] = np.nan
        sim.check_state()

    monkeypatch.setattr(executor, "execute", exploding)
    obs2, _, _, _, info = cube_env.step(_top_down_grasp(cube_env).to_action())
    assert info["attempt"]["failure_reason"] == "physics_error"
    assert np.all(np.isfinite(cube_env.unwrapped.sim.data.qvel))
    np.testing.assert_allclose(obs2["depth"], obs["depth"], atol=1e-4)


def test_check_state_detects_nan(cube_env):
    cube_env.reset(seed=0)
    sim = cube_env.unwrapped.sim
    sim.data.qpos[0] = np.inf
    with pytest.raises(PhysicsError):
        sim.check_state()


def test_corrupt_mesh_names_the_file(tmp_path):
    (tmp_path / "broken.obj").write_bytes(b"\x00\x01garbage\xff" * 10)
    with pytest.raises(MeshLoadError, match="broken.obj"):
        env = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=tmp_path, **SMALL)
        env.reset(seed=0)


def test_bad_arguments_raise_clear_errors(box_dir):
    with pytest.raises(ZeroGraspError, match="num_objects"):
        gym.make("ZeroGraspPick-v0", num_objects=(4, 2))
    from zerograsp_env.pick_v0 import ZeroGraspPickEnv

    with pytest.raises(ZeroGraspError, match="render_mode"):
        ZeroGraspPickEnv(render_mode="human")
    with pytest.raises(ZeroGraspError, match="scale"):
        gym.make("ZeroGraspPick-v0", object_dir=box_dir, object_scale="inches")


def test_depth_noise_option_changes_depth(box_dir):
    clean = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir, **SMALL)
    noisy = gym.make("ZeroGraspPick-v0", num_objects=1, object_dir=box_dir, depth_noise=True, **SMALL)
    a, _ = clean.reset(seed=0)
    b, _ = noisy.reset(seed=0)
    valid = (a["depth"] > 0) & (b["depth"] > 0)
    diff = np.abs(a["depth"] - b["depth"])[valid]
    assert 0 < np.median(diff) < 0.01
    assert (b["depth"] == 0).sum() > (a["depth"] == 0).sum()
