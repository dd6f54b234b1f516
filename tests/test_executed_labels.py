"""Executed grasp labels (policy/data/executed_labels.py) and the labels scenes make of them
(policy/data/scenes.py, policy/model/octree_input.py)."""

import numpy as np
import pytest
import trimesh

from policy.data.executed_labels import OUTCOMES, ExecutedLabelConfig, execute_object_trials
from policy.data.object_labels import GraspSet, sample_surface
from policy.data.scenes import POINT_LABEL_FIELDS, SceneConfig, point_labels_from_trials, scene_grasp_labels
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import PAD_HALF_LENGTH_M
from zerograsp_env.hand_execution import FloatingHandExecutor, FloatingHandSimulation
from zerograsp_env.objects import make_object_asset


@pytest.fixture(scope="module")
def box_trials():
    """A 4 x 6 x 3 cm box labelled in one rest pose with 16 tries."""
    asset = make_object_asset(trimesh.creation.box([0.04, 0.06, 0.03]), name="box", source="test")
    rng = np.random.default_rng(0)
    points, normals = sample_surface(asset, 2048, rng)
    config = ExecutedLabelConfig(rest_poses=1, candidates_per_pose=16)
    return asset, points, config, execute_object_trials(asset, points, normals, rng, config)


def test_tries_hold_positives_and_negatives_with_their_outcomes(box_trials):
    _, points, _, trials = box_trials
    g = trials.grasps
    assert len(g) == 16 and len(trials.outcome) == 16
    assert np.array_equal(g.physics_ok == 1, trials.outcome == OUTCOMES.index("success"))
    # the box fits the hand: many tries succeed, and the sampler's perturbations make others fail
    assert 0 < np.sum(trials.outcome == 0) < 16
    assert set(np.unique(trials.outcome)) <= set(range(len(OUTCOMES)))
    assert np.all(g.openings_m() <= 0.08 + 1e-9) and np.all(g.widths_m > 0)
    # the anchor is the surface point nearest the grasp point t, which lies on the surface
    d = np.linalg.norm(points[g.point_index] - g.centers_m, axis=1)
    assert np.median(d) < 0.005
    assert trials.rest_poses.shape == (1, 4, 4) and trials.rest_poses[0, 2, 3] > 0.0  # on the table


def test_a_stored_try_replays_to_its_outcome(box_trials):
    """Executing a stored try again from the stored rest pose gives the stored outcome: the
    stored TCP, orientation and opening are the executed ones."""
    asset, _, config, trials = box_trials
    T = trials.rest_poses[0]
    world = trials.grasps.transformed(T)
    tcp, R, opening = world.tcp_positions(), world.rotations, world.openings_m()
    sim = FloatingHandSimulation([asset])
    q = np.zeros(4)
    import mujoco

    mujoco.mju_mat2Quat(q, T[:3, :3].reshape(-1))
    executor = FloatingHandExecutor(config.hand)
    for i in (int(np.argmax(trials.outcome == 0)), int(np.argmax(trials.outcome != 0))):
        sim.park_hand()
        sim.set_object_pose(0, T[:3, 3], q)
        res = executor.execute(sim, Grasp(tcp[i], R[i], float(opening[i])))
        outcome = 0 if res.success else OUTCOMES.index(res.failure_reason)
        assert outcome == trials.outcome[i], i


def _tries(anchors, approaches, quality):
    n = len(anchors)
    x = np.asarray(approaches, float)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(x, [[0.0, 0.0, 1.0]])
    y[np.linalg.norm(y, axis=1) < 1e-6] = [0.0, 1.0, 0.0]
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    R = np.stack([x, y, np.cross(x, y)], axis=2)
    return GraspSet(np.asarray(anchors, float), R, np.full(n, 0.04), np.full(n, 0.02), np.asarray(quality, float),
                    np.full(n, 0.4), np.zeros(n, np.int64), np.zeros(n, np.int8))


def test_the_best_grasp_of_a_point_is_chosen_by_the_executed_outcome():
    """Two successful tries at one anchor with the same analytic quality. The old rule (best
    quality first, ties to the first generated) keeps try 0; its approach fails in all its
    neighbours, try 1's approach succeeds in its neighbours, so the executed outcome picks 1."""
    a, b = [1.0, 0.0, -1.0], [-1.0, 0.0, -1.0]
    anchors = [[0, 0, 0], [0, 0, 0], [0.003, 0, 0], [-0.003, 0, 0], [0.003, 0.002, 0], [0, -0.003, 0]]
    tries = _tries(anchors, [a, b, a, a, b, b], quality=[0.9, 0.9, 0.95, 0.95, 0.5, 0.5])
    success = np.array([True, True, False, False, True, True])
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.05, 0.0, 0.0]])
    labels = point_labels_from_trials(points, tries, success, SceneConfig())
    f = {name: i for i, name in enumerate(POINT_LABEL_FIELDS)}
    approach = labels[0, f["approach_x"]:f["approach_z"] + 1]
    np.testing.assert_allclose(approach, np.array(b) / np.linalg.norm(b), atol=1e-6)
    assert labels[0, f["best_score"]] > 0.9  # try 1's neighbourhood (tries 1, 4, 5) all succeed
    # graspness: the kernel-weighted success fraction of the six tries (4 of 6 succeed)
    assert 0.5 < labels[0, f["graspness"]] < 0.8 and labels[0, f["evidence"]] > 3.0
    # far from every try: no evidence, no grasp (unknown, not "bad")
    assert labels[1, f["evidence"]] == 0 and labels[1, f["graspness"]] == 0 and labels[1, f["best_score"]] == 0
    # near only failures: graspness 0 with evidence, no best grasp
    fails = point_labels_from_trials(points[:1], tries.subset([2, 3]), np.array([False, False]))
    assert fails[0, f["evidence"]] > 0 and fails[0, f["graspness"]] == 0 and fails[0, f["best_score"]] == 0


def test_voxel_targets_take_the_best_point_instead_of_averaging():
    """Every surface point has a best grasp: half approach a (score 0.3), half approach b (score
    0.8). A voxel holding both kinds takes b exactly; an average would be neither."""
    from policy.model.config import ModelConfig
    from policy.model.octree_input import POINT_LABEL_COLUMNS, build_target_octree

    assert POINT_LABEL_COLUMNS == len(POINT_LABEL_FIELDS)
    rng = np.random.default_rng(7)  # not 0: trimesh's sampler below draws from default_rng(0)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    pts, face = trimesh.sample.sample_surface(sphere, 4000, seed=0)
    normals = sphere.face_normals[face]
    a, b = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    is_b = rng.random(len(pts)) < 0.5
    labels = np.zeros((len(pts), len(POINT_LABEL_FIELDS)), np.float32)
    labels[:, 0], labels[:, 1] = 0.5, 1.0
    labels[:, 2] = np.where(is_b, 0.8, 0.3)
    labels[:, 4:7] = np.where(is_b[:, None], b, a)
    labels[:, 7:10] = [0.0, 1.0, 0.0]
    labels[:, 10], labels[:, 11] = 0.02, np.where(is_b, 0.05, 0.03)
    _, t = build_target_octree(pts, normals, labels, np.zeros(3), ModelConfig())
    approach = t["approach"].numpy()
    is_a_voxel = np.all(np.isclose(approach, a, atol=1e-5), axis=1)
    is_b_voxel = np.all(np.isclose(approach, b, atol=1e-5), axis=1)
    assert np.all(is_a_voxel | is_b_voxel)  # never an average of the two
    assert is_b_voxel.mean() > 0.75  # every voxel with a b point (most) takes b
    width = t["width"].numpy() * ModelConfig().width_scale_m
    np.testing.assert_allclose(width[is_b_voxel], 0.05, atol=1e-6)
    assert bool(t["grasp_mask"].all())
    np.testing.assert_allclose(t["quality"].numpy()[is_b_voxel], 0.8, atol=1e-6)
    np.testing.assert_allclose(t["graspness"].numpy(), 0.5, atol=1e-6)


def _cube_record(tries: GraspSet, success) -> dict:
    cube = trimesh.creation.box([0.05, 0.05, 0.05])
    points, face = trimesh.sample.sample_surface(cube, 3000, seed=0)
    return {
        "points_m": points, "normals": cube.face_normals[face],
        "grasp_centers_m": tries.centers_m, "grasp_rotations": tries.rotations, "grasp_widths_m": tries.widths_m,
        "grasp_depths_m": tries.depths_m, "grasp_quality": tries.quality, "grasp_min_friction": tries.min_friction,
        "grasp_point_index": tries.point_index, "grasp_physics_ok": np.asarray(success, np.int8),
    }


def test_scene_labels_keep_negatives_and_drop_tries_blocked_by_a_neighbour():
    # two top-down tries on a 5 cm cube: 0 closes along y (succeeded), 1 along x (failed)
    x = np.array([0.0, 0.0, -1.0])
    R0 = np.stack([x, [0.0, 1.0, 0.0], np.cross(x, [0.0, 1.0, 0.0])], axis=1)
    R1 = np.stack([x, [1.0, 0.0, 0.0], np.cross(x, [1.0, 0.0, 0.0])], axis=1)
    n = 2
    tries = GraspSet(np.array([[0, 0, 0.025]] * n, float), np.stack([R0, R1]), np.full(n, 0.05), np.full(n, 0.03),
                     np.ones(n), np.full(n, 0.2), np.zeros(n, np.int64), np.array([1, 0], np.int8))
    rec = _cube_record(tries, [1, 0])
    pose0 = np.eye(4)
    pose0[:3, 3] = [0.5, 0.0, 0.025]
    pose1 = pose0.copy()
    pose1[1, 3] = 0.062  # 1.2 cm beside the cube, where try 0's +y finger goes
    labels = scene_grasp_labels(np.stack([pose0, pose1]), np.array([True, True]), [rec, rec])
    assert labels["clear"][0].tolist() == [False, True]  # try 0 blocked by the neighbour
    assert len(labels["valid_index"][0]) == 0 and len(labels["grasp_rows"]) == 0
    # the failed, clear try is kept as a negative: evidence without graspness at the top face
    f = {name: i for i, name in enumerate(POINT_LABEL_FIELDS)}
    top = np.argmin(np.linalg.norm(rec["points_m"] - [0, 0, 0.025], axis=1))
    assert labels["point_labels"][0][top, f["evidence"]] > 0 and labels["point_labels"][0][top, f["graspness"]] == 0
    pose1[1, 3] = 0.2  # the neighbour moved away: try 0 is a positive of the scene
    labels = scene_grasp_labels(np.stack([pose0, pose1]), np.array([True, True]), [rec, rec])
    assert labels["clear"][0].tolist() == [True, True]
    assert labels["valid_index"][0].tolist() == [0]
    row = labels["grasp_rows"][0]
    np.testing.assert_allclose(row[13:16], [0.5, 0.0, 0.05], atol=1e-9)  # grasp point t in the world
    assert row[16] == 0 and labels["point_labels"][0][top, f["graspness"]] > 0.3
    # a tcp check: t + (depth - pad half length) * approach
    np.testing.assert_allclose(tries.tcp_positions()[0], [0, 0, 0.025 - (0.03 - PAD_HALF_LENGTH_M)])
