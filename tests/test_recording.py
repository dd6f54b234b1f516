"""Rerun recording of trials: file validity, entity layout, gripper glyphs, scratch kinematics."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import zerograsp_env  # noqa: F401  (registers the env; loads pinocchio first)
import gymnasium as gym

from zerograsp_env.drawing import gripper_line_strips
from zerograsp_env.executor import FAILURE_REASONS
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import HandGeometry
from zerograsp_env.policies import PolicyOutput
from zerograsp_env.recording import TrialRecorder

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], np.cross([0.0, 0.0, -1.0], [0.0, 1.0, 0.0])])


def _rerun(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", *args], capture_output=True, text=True, timeout=60
    )


# ------------------------------------------------------------------------ glyph geometry
def test_gripper_line_strips_top_down_finger_tips():
    hand = HandGeometry()
    g = Grasp(np.array([0.5, -0.1, 0.03]), TOP_DOWN, 0.08, score=1.0)
    strips = gripper_line_strips(g, hand)
    assert len(strips) == 4 and all(s.shape == (2, 3) for s in strips)
    tip_z = 0.03 - hand.pad_half_length_m  # the approach points down
    np.testing.assert_allclose(strips[0][1], [0.5, -0.06, tip_z], atol=1e-9)  # +closing finger tip
    np.testing.assert_allclose(strips[1][1], [0.5, -0.14, tip_z], atol=1e-9)  # -closing finger tip
    base_z = 0.03 - (hand.pad_half_length_m - hand.finger_length_m)
    np.testing.assert_allclose(strips[2], [[0.5, -0.14, base_z], [0.5, -0.06, base_z]], atol=1e-9)  # palm bar
    np.testing.assert_allclose(strips[3][1], [0.5, -0.1, base_z + hand.palm_depth_m], atol=1e-9)  # stem end


def test_gripper_line_strips_general_rotation():
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(Q) < 0:
        Q[:, 2] *= -1
    p = np.array([0.1, 0.2, 0.3])
    g = Grasp(p, Q, 0.05)
    tip = HandGeometry().pad_half_length_m
    s = gripper_line_strips(g)
    np.testing.assert_allclose(s[0][1], p + tip * Q[:, 0] + 0.025 * Q[:, 1], atol=1e-9)
    np.testing.assert_allclose(s[1][1], p + tip * Q[:, 0] - 0.025 * Q[:, 1], atol=1e-9)


# ------------------------------------------------------------------------ one real attempt
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    env = gym.make("ZeroGraspPick-v0", num_objects=1, width=160, height=120)
    obs, _ = env.reset(seed=0)
    sim = env.unwrapped.sim
    p = sim.object_position(0)
    chosen = Grasp(p.copy(), TOP_DOWN, 0.07, score=0.9)
    output = PolicyOutput(
        grasp=chosen,
        candidates=[chosen, Grasp(p + [0.01, 0.0, 0.0], TOP_DOWN, 0.06, score=0.3)],
        rejected=[(Grasp(p + [0.0, 0.02, 0.0], TOP_DOWN, 0.05), "collision")],
        masks=np.asarray(obs["segmentation"]),
        reconstructions=[{"label": 1, "points_world_m": p + 0.01 * np.random.default_rng(0).normal(size=(50, 3))}],
        refined=[Grasp(p + [0.0, 0.0, 0.005], TOP_DOWN, 0.065, score=0.8)],
    )
    path = tmp_path_factory.mktemp("rec") / "t.rrd"
    rec = TrialRecorder(path)
    rec.log_static_scene(sim)
    _, _, _, _, info = env.step(chosen.to_action())
    execution = env.unwrapped.last_execution
    rec.log_attempt(0, 1, obs, output, execution, info["attempt"])
    rec.close()
    yield path, env, info, execution, obs, output
    env.close()


def test_rrd_file_is_valid(recorded):
    path, _, _, execution, _, _ = recorded
    assert len(execution.times_s) > 10  # the attempt really moved the robot
    assert path.exists() and path.stat().st_size > 0
    res = _rerun("verify", str(path))
    assert res.returncode == 0, res.stdout + res.stderr


def test_rrd_contains_expected_entities(recorded):
    path, *_ = recorded
    res = _rerun("print", str(path))
    assert res.returncode == 0, res.stderr
    out = res.stdout
    for entity in (
        "/world/camera/rgb", "/world/camera/depth", "/world/camera/segmentation", "/world/points",
        "/world/grasps/chosen", "/world/grasps/candidates", "/world/grasps/rejected/collision", "/log",
        "/world/grasps/refined", "/world/reconstruction/1", "/world/camera/policy_masks",
        "/world/bodies/panda_hand", "/world/bodies/object_0", "/world/bodies/world/0",
    ):
        assert f" - {entity} " in out, entity
    assert "Mesh3D:vertex_positions" in out and "Pinhole:image_from_camera" in out


def test_the_logged_outcome_is_the_env_attempt_record(recorded):
    """What log_attempt got as the outcome: the step's record of the first attempt, on the
    scene's one object, with a success flag and a reason that agree."""
    _, env, info, *_ = recorded
    attempt = info["attempt"]
    assert attempt["attempt"] == 1 and attempt["object_attempt"] == 1
    assert attempt["object"] == info["objects"][0]["name"] and attempt["object_label"] == 1
    assert isinstance(attempt["success"], bool) and attempt["sim_time_s"] > 0
    if attempt["success"]:
        assert attempt["failure_reason"] is None
    else:
        assert attempt["failure_reason"] in FAILURE_REASONS
    assert info["attempt_log"] == [attempt]


def test_log_body_poses_leaves_sim_data_untouched(recorded, tmp_path):
    _, env, _, execution, _, _ = recorded
    sim = env.unwrapped.sim
    qpos0, xpos0 = sim.data.qpos.copy(), sim.data.xpos.copy()
    with TrialRecorder(tmp_path / "poses.rrd") as rec:
        rec.log_body_poses(sim, execution.qpos[len(execution.qpos) // 2], 1.0)
    np.testing.assert_array_equal(sim.data.qpos, qpos0)
    np.testing.assert_array_equal(sim.data.xpos, xpos0)
    assert (tmp_path / "poses.rrd").stat().st_size > 0


def test_second_scene_clears_changed_bodies_and_keeps_robot_static(tmp_path):
    env = gym.make("ZeroGraspPick-v0", num_objects=(1, 2), width=64, height=48)
    path = tmp_path / "two_scenes.rrd"
    names = []
    with TrialRecorder(path) as rec:
        for seed in (0, 1):
            _, info = env.reset(seed=seed)
            names.append(info["object_names"])
            rec.log_static_scene(env.unwrapped.sim)
    env.close()
    assert names[0] != names[1]  # the scenes differ
    assert _rerun("verify", str(path)).returncode == 0
    out = _rerun("print", str(path)).stdout
    # The robot meshes are logged once, the objects are cleared before being re-logged.
    assert out.count(" - /world/bodies/panda_link0/2 ") == 1
    cleared = [line for line in out.splitlines() if "data columns: [Clear:is_recursive]" in line]
    assert cleared and all(" - /world/bodies/object_" in line for line in cleared), cleared


def test_attempt_without_motion_and_jpeg_images(recorded, tmp_path):
    _, env, _, _, obs, output = recorded
    path = tmp_path / "jpeg.rrd"
    with TrialRecorder(path, jpeg_quality=80) as rec:  # no scene logged, no execution
        rec.log_attempt(3, 2, obs, PolicyOutput(grasp=None, points_world_m=np.zeros((5, 3))), None,
                        {"object": "cup", "success": False, "failure_reason": "ik_unreachable"})
    assert _rerun("verify", str(path)).returncode == 0
    out = _rerun("print", str(path)).stdout
    assert " - /world/camera/rgb - data columns: [EncodedImage:" in out
    assert " - /world/grasps/chosen - data columns: [Clear:is_recursive]" in out
