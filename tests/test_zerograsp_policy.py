"""The ZeroGrasp policy pipeline with a stub network of known output.

Scene (world frame, table z = 0), seen by a top-down camera:
* object 1: box A, 4 x 4 x 5 cm at (0.5, 0, 0.025);
* object 2: box B, 3 x 4 x 6 cm at x in [0.525, 0.555], next to A along +x.

The stub "reconstructs" both boxes exactly and proposes four grasps on A (top-down):
* g_good  (0.90): closing along y across A: free;
* g_coll  (0.95): closing along x: its +x finger lands on B -> collision;
* g_dup   (0.85): g_good moved 1 cm: a duplicate for grasp-NMS;
* g_empty (0.50): 15 cm above A: nothing between the fingers -> empty.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policy.memory import RepeatConfig
from policy.model import get_config
from policy.zerograsp import ZeroGraspConfig, ZeroGraspPolicy
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import Grasp, actions_from_graspnet_array
from zerograsp_env.hand import PAD_HALF_LENGTH_M

W, H, F = 160, 120, 150.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
# top-down camera 0.5 m above (0.5, 0, 0): camera x = -world y, y = -world x, z = -world z
T_CAM = np.eye(4)
T_CAM[:3, :3] = np.column_stack([[0, -1, 0], [-1, 0, 0], [0, 0, -1]])
T_CAM[:3, 3] = [0.5, 0.0, 0.5]
BOX_A = ([0.48, -0.02, 0.0], [0.52, 0.02, 0.05])
BOX_B = ([0.525, -0.02, 0.0], [0.555, 0.02, 0.06])
DOWN = np.array([0.0, 0.0, -1.0])


def _render():
    """Depth (H, W) [m] and labels of the two boxes' top faces on the table."""
    v, u = np.mgrid[0:H, 0:W]
    ray = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u, float)], -1)
    depth, seg = np.full((H, W), 0.5, np.float32), np.zeros((H, W), np.int32)
    for label, (lo, hi) in ((1, BOX_A), (2, BOX_B)):
        d = 0.5 - hi[2]
        p = (ray * d) @ T_CAM[:3, :3].T + T_CAM[:3, 3]
        inside = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0]) & (p[..., 1] >= lo[1]) & (p[..., 1] <= hi[1])
        closer = inside & (d < depth)
        depth[closer], seg[closer] = d, label
    return np.full((H, W, 3), 128, np.uint8), depth, seg


def _cam(points_world):
    Ti = np.linalg.inv(T_CAM)
    return points_world @ Ti[:3, :3].T + Ti[:3, 3]


#: GraspNet depth of every stub grasp [m]: its grasp point p lies (DEPTH - pad_half) before the TCP.
DEPTH_M = 0.02


def _grasp_point(tcp, approach, closing, width, score):
    """A stub grasp with TCP ``tcp`` (world): the network's point is p = TCP - (d - pad_half) x."""
    x = np.asarray(approach, float)
    return {"tcp": np.asarray(tcp, float), "p": np.asarray(tcp, float) - (DEPTH_M - PAD_HALF_LENGTH_M) * x, "x": x,
            "y": np.asarray(closing, float), "w": width, "s": score}


GRASPS = {
    "good": _grasp_point([0.5, 0.0, 0.03], DOWN, [0, 1, 0], 0.04, 0.90),
    "coll": _grasp_point([0.5, 0.0, 0.03], DOWN, [1, 0, 0], 0.04, 0.95),
    "dup": _grasp_point([0.51, 0.0, 0.03], DOWN, [0, 1, 0], 0.04, 0.85),
    "empty": _grasp_point([0.5, 0.0, 0.20], DOWN, [0, 1, 0], 0.04, 0.50),
}


def _prediction(box, grasps, seed, surface):
    """One object's network output: ``surface(lo, hi, n, seed)`` points of ``box`` + ``grasps``."""
    pts = surface(*box, n=3000, seed=seed)
    normals = np.zeros_like(pts)  # outward face normals of the box
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    for axis in range(3):
        normals[np.isclose(pts[:, axis], lo[axis]), axis] = -1
        normals[np.isclose(pts[:, axis], hi[axis]), axis] = 1
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    n = len(pts)
    approach, closing = np.tile(DOWN, (n, 1)), np.tile([0.0, 1.0, 0.0], (n, 1))
    width, score = np.full(n, 0.04), np.zeros(n)
    extra = []
    for g in grasps:
        extra.append(g["p"])
    if extra:
        pts = np.concatenate([pts, np.array(extra)])
        normals = np.concatenate([normals, -np.array([g["y"] for g in grasps])])
        approach = np.concatenate([approach, np.array([g["x"] for g in grasps])])
        closing = np.concatenate([closing, -np.array([g["y"] for g in grasps])])  # sign must not matter
        width = np.concatenate([width, [g["w"] for g in grasps]])
        score = np.concatenate([score, [g["s"] for g in grasps]])
    R = np.linalg.inv(T_CAM)[:3, :3]
    return {
        "points_m": _cam(pts).astype(np.float32), "normals": (normals @ R.T).astype(np.float32),
        "approach": (approach @ R.T).astype(np.float32), "closing": (closing @ R.T).astype(np.float32),
        "width_m": width.astype(np.float32), "depth_m": np.full(len(pts), DEPTH_M, np.float32),
        "score": score.astype(np.float32),
    }


class StubNet:
    """Stands in for ZeroGraspNet: fixed reconstructions; the second shape sample widens box A.

    Args:
        surface: The ``sample_box_surface`` fixture (tests/conftest.py).
    """

    def __init__(self, surface):
        self.config = get_config("tiny")
        self.surface = surface
        self.calls = 0

    def eval(self):
        return self

    def predict_samples(self, batch, num_samples, generator=None, with_mean=False):
        self.calls += 1
        f = self.surface
        mean = [_prediction(BOX_A, list(GRASPS.values()), 0, f), _prediction(BOX_B, [], 1, f)]
        wide_a = ([0.48, -0.03, 0.0], [0.52, 0.03, 0.05])  # the fingers of "good" / "dup" hit it
        samples = [mean, [_prediction(wide_a, [], 2, f), _prediction(BOX_B, [], 3, f)]][:num_samples]
        return [[mean]] + [[s] for s in samples]


@pytest.fixture()
def stub_policy(sample_box_surface):
    """``stub_policy(**config_overrides)``: a ZeroGraspPolicy on :class:`StubNet`."""

    def make(**overrides):
        overrides.setdefault("min_score", 0.01)  # only the four stub grasps (the other points score 0)
        overrides.setdefault("extra_depth_m", 0.0)  # the refined TCPs as they are (no back-off penalty)
        return ZeroGraspPolicy(dataclasses.replace(ZeroGraspConfig(), **overrides), model=StubNet(sample_box_surface))

    return make


def _obs():
    rgb, depth, seg = _render()
    from zerograsp_env.robot import HOME_QPOS_RAD

    return {"rgb": rgb, "depth": depth, "segmentation": seg, "intrinsics": K, "cam_to_world": T_CAM,
            "robot_qpos": np.concatenate([HOME_QPOS_RAD, [0.04, 0.04]])}


def _which(grasp):
    """Name of the stub grasp nearest to ``grasp`` (TCP distance, closing direction)."""
    def dist(k):
        g = GRASPS[k]
        return np.linalg.norm(g["tcp"] - grasp.position_world_m) + 0.1 * (1 - abs(grasp.closing_world @ g["y"]))

    return min(GRASPS, key=dist)


def test_pipeline_refines_rejects_and_suppresses(stub_policy):
    obs = _obs()
    pred = stub_policy(num_shape_samples=0).predict(obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    names = [_which(g) for g in pred.grasps]
    assert names == ["good"]  # coll: collision, dup: NMS, empty: empty
    reasons = {r for _, r in pred.rejected}
    assert {"collision", "empty"} <= reasons
    g = pred.grasps[0]
    # refined: centred between the contacts (y = 0), width = 4 cm span + 2 x 2.5 mm
    assert g.width_m == pytest.approx(0.045, abs=1.5e-3)
    assert abs(g.position_world_m[1]) < 1.5e-3
    assert g.approach_world @ DOWN == pytest.approx(1.0)
    # GraspNet rows agree with the grasps
    assert pred.grasp_rows.shape == (1, 17) and pred.grasp_rows[0, 16] == 1
    np.testing.assert_allclose(actions_from_graspnet_array(pred.grasp_rows)[0, :3], g.position_world_m, atol=1e-6)
    assert [r["label"] for r in pred.reconstructions] == [1, 2]


def test_ablations_change_the_pipeline(stub_policy):
    obs = _obs()
    args = (obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    no_coll = stub_policy(num_shape_samples=0, collision="none").predict(*args)
    assert _which(no_coll.grasps[0]) == "coll"
    depth_coll = stub_policy(num_shape_samples=0, collision="depth").predict(*args)
    assert "coll" not in [_which(g) for g in depth_coll.grasps]  # B's top face is observed
    no_refine = stub_policy(num_shape_samples=0, refine=False).predict(*args)
    assert no_refine.grasps[0].width_m == pytest.approx(0.04)  # the predicted span, unrefined


@pytest.mark.parametrize("align", [False, True])
def test_alignment_turns_the_closing_axis_onto_the_box_faces(stub_policy, monkeypatch, align):
    from policy.contact_refinement import ContactRefinementConfig

    turned = [np.sin(np.radians(15)), np.cos(np.radians(15)), 0.0]  # 15 deg off box A's faces
    monkeypatch.setitem(GRASPS, "good", _grasp_point([0.5, 0.0, 0.03], DOWN, turned, 0.04, 0.90))
    obs = _obs()
    cfg = ContactRefinementConfig(max_align_rad=np.radians(20) if align else 0.0)
    # power 1: with the default fourth power the unturned grasp's 0.90 x 0.966^4 falls below "dup"'s 0.85
    pred = stub_policy(num_shape_samples=0, refinement=cfg, contact_quality_power=1.0).predict(
        obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    g = pred.grasps[0]
    assert _which(g) == "good" and g.approach_world @ DOWN == pytest.approx(1.0)
    off_deg = np.degrees(np.arccos(min(1.0, abs(g.closing_world @ [0.0, 1.0, 0.0]))))
    assert off_deg == (pytest.approx(0.0, abs=1.0) if align else pytest.approx(15.0, abs=1.0))


def test_shape_samples_lower_the_score_of_unstable_grasps(stub_policy):
    obs = _obs()
    pred = stub_policy(num_shape_samples=2, stability_weight=0.5).predict(obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    # "good" collides with the widened box A in 1 of 2 samples: 0.9 x (1 - 0.5 + 0.5 x 0.5)
    assert _which(pred.grasps[0]) == "good"
    assert pred.grasps[0].score == pytest.approx(0.9 * 0.75, abs=1e-6)


def test_act_replans_away_from_an_earlier_attempt(stub_policy):
    obs = _obs()
    policy = stub_policy(num_shape_samples=0)
    first = policy.act(obs)
    assert isinstance(first.grasp, Grasp) and not first.debug["fallback"]
    assert first.grasp.score == pytest.approx(0.9)
    assert len(first.reconstructions) == 2 and first.masks.shape == (H, W)
    second = policy.act(obs)  # same view again: the earlier attempt is penalised (policy.memory)
    assert second.debug["counts"]["repeats_penalised"] >= 1 and second.debug["attempts_remembered"] == 1
    assert second.grasp.score == pytest.approx(0.9 * policy.config.repeat_penalty)
    third = policy.act(obs)  # it repeats both earlier attempts now: the penalty once per attempt
    assert third.grasp.score == pytest.approx(0.9 * policy.config.repeat_penalty**2)
    policy.reset()
    assert policy.act(obs).grasp.score == pytest.approx(0.9)
    # a prediction settled after a later attempt still ranks with the attempts before it
    policy.reset()
    pred = policy.predict(obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    policy.act(obs)  # remembers an attempt while pred's ranking is not settled yet
    assert pred.grasps[0].score == pytest.approx(0.9)


def test_repeat_settings_reach_the_memory(stub_policy):
    policy = stub_policy(repeat_distance_m=0.05, repeat_angle_deg=12.0, repeat_penalty=0.7)
    assert policy._memory.config == RepeatConfig(0.05, 12.0, 0.7)
    assert ZeroGraspConfig().repeat == RepeatConfig(0.02, 30.0, 0.3)  # the policy's own values


def test_errors_and_depth_masks(stub_policy):
    obs = _obs()
    with pytest.raises(ZeroGraspError, match="masks"):
        stub_policy().predict(obs["rgb"], obs["depth"], K, T_CAM)
    with pytest.raises(ValueError, match="rgb"):
        stub_policy().predict(obs["rgb"][:10], obs["depth"], K, T_CAM, obs["segmentation"])
    with pytest.raises(ZeroGraspError, match="collision"):
        ZeroGraspConfig(collision="mesh")
    with pytest.raises(ZeroGraspError, match="full_overlap_m"):
        ZeroGraspConfig(full_overlap_m=-0.01)
    pred = stub_policy(masks="depth", num_shape_samples=0).predict(obs["rgb"], obs["depth"], K, T_CAM)
    assert len(np.unique(pred.masks[pred.masks > 0])) == 2  # the two boxes, found from depth alone


@pytest.mark.parametrize("name", ["zerograsp", "zerograsp-large", "octree-unet"])
def test_shipped_weights_drive_the_policy_in_the_env(name):
    """The registered policies load the weights in policy/weights/ and reconstruct what they see."""
    import gymnasium as gym

    import zerograsp_env  # noqa: F401
    from zerograsp_env.policies import make_policy

    env = gym.make("ZeroGraspPick-v0", num_objects=2, width=320, height=240)
    obs, _ = env.reset(seed=4)  # seed 1 left octree-unet one collision-free grasp, out of reach
    policy = make_policy(name)
    out = policy.act(obs)
    assert out.grasp is not None and not out.debug["fallback"]
    labels = set(np.unique(obs["segmentation"][obs["segmentation"] > 0]).tolist())
    assert {r["label"] for r in out.reconstructions} <= labels and len(out.reconstructions) >= 1
    for r in out.reconstructions:  # the reconstruction lies where the object was observed
        assert len(r["points_world_m"]) > 50
        gap = np.linalg.norm(r["points_world_m"].mean(0) - r["observed_world_m"].mean(0))
        assert gap < 0.05
    _, _, _, _, info = env.step(out.grasp.to_action())
    assert info["attempt"]["failure_reason"] != "invalid_action"
    env.close()


def test_decoding_takes_approach_closing_width_and_depth_from_the_heads(sample_box_surface):
    """TCP = p + (d - pad_half) x with the predicted approach, closing, width and depth, nothing
    replaced by the normals; the GraspNet row gives back the same TCP."""
    from policy.grasp_decoding import decode_grasps

    tilted = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])
    g = _grasp_point([0.5, 0.0, 0.03], tilted, [0, 1, 0], 0.035, 0.9)
    pred = _prediction(BOX_A, [g], 0, sample_box_surface)
    R_cam_world = np.linalg.inv(T_CAM)[:3, :3]
    pred["closing"][-1] = R_cam_world @ np.array([0.2, 1.0, 0.0])  # not orthogonal: made so
    pred["depth_m"][-1] = 0.03
    c = decode_grasps(pred, T_CAM, 3, max_grasps=1)
    assert len(c) == 1 and c.object_index[0] == 3 and c.scores[0] == pytest.approx(0.9)
    R = c.rotations[0]
    np.testing.assert_allclose(R[:, 0], tilted, atol=1e-6)
    assert R[:, 0] @ R[:, 1] == pytest.approx(0.0, abs=1e-6) and np.linalg.det(R) == pytest.approx(1.0)
    assert R[:, 1] @ np.array([0.2, 1.0, 0.0]) / np.linalg.norm([0.2, 1.0, 0.0]) > 0.95  # the head's closing
    np.testing.assert_allclose(c.positions_m[0], g["p"] + (0.03 - PAD_HALF_LENGTH_M) * tilted, atol=1e-6)
    assert c.widths_m[0] == pytest.approx(0.035) and c.depths_m[0] == pytest.approx(0.03)
    back = actions_from_graspnet_array(c.graspnet_rows())[0]  # action: TCP (3), quaternion (4), width
    np.testing.assert_allclose(back[:3], c.positions_m[0], atol=1e-5)


def test_network_only_ranks_by_the_network_score(stub_policy):
    """No contact-quality factor, back-off penalty or stability: the ranked scores are the
    network's graspness x quality of the surviving grasps."""
    from zerograsp_env.policies import make_policy

    obs = _obs()
    args = (obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    plain = stub_policy(num_shape_samples=0, contact_quality=False, backoff_penalty_per_m=0.0, stability_weight=0.0,
                        full_overlap_m=0.0)
    pred = plain.predict(*args)
    assert [_which(g) for g in pred.grasps] == ["good"]
    assert pred.grasps[0].score == pytest.approx(GRASPS["good"]["s"], abs=1e-6)
    cfg = make_policy("zerograsp-network-only").config  # the registered variant, shipped weights
    assert (cfg.contact_quality, cfg.backoff_penalty_per_m, cfg.stability_weight, cfg.full_overlap_m) == (False, 0.0, 0.0, 0.0)


def test_no_collision_ablation_skips_every_collision_test_including_the_shape_samples(stub_policy):
    obs = _obs()
    pred = stub_policy(num_shape_samples=2, collision="none").predict(obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    # "coll" collides with B in every shape: unpenalised here, it must stay first with its own score
    assert _which(pred.grasps[0]) == "coll"
    assert pred.grasps[0].score == pytest.approx(0.95, abs=1e-6)
    assert "unstable" not in pred.counts and "collision" not in pred.counts


class _LowGraspNet(StubNet):
    """Box A with one top-down grasp whose fingertips reach 0.25 mm above the table (TCP 9.5 mm)."""

    def predict_samples(self, batch, num_samples, generator=None, with_mean=False):
        low = _grasp_point([0.5, 0.0, 0.0095], DOWN, [0, 1, 0], 0.04, 0.9)
        return [[[_prediction(BOX_A, [low], 0, self.surface), _prediction(BOX_B, [], 1, self.surface)]]]


def test_a_grasp_into_the_table_is_backed_off_along_the_approach(sample_box_surface):
    """The TCP backs off to the first collision-free offset of ``collision_backoffs_m`` (which
    one depends on the hand model: the palm must also clear B's 6 cm top face)."""
    obs = _obs()
    args = (obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    offsets = tuple(0.005 * k for k in range(7))  # 0 .. 3 cm
    cfg = dataclasses.replace(ZeroGraspConfig(), min_score=0.01, refine=False,
                              num_shape_samples=0, collision_backoffs_m=offsets)
    pred = ZeroGraspPolicy(cfg, model=_LowGraspNet(sample_box_surface)).predict(*args)
    assert len(pred.grasps) == 1 and pred.counts["backed_off"] == 1
    g = pred.grasps[0]
    backoff = g.position_world_m[2] - 0.0095  # the approach is straight down
    k = int(np.argmin(np.abs(np.array(offsets) - backoff)))
    assert k > 0 and backoff == pytest.approx(offsets[k], abs=1e-6)
    assert g.score == pytest.approx(0.9 * (1 - cfg.backoff_penalty_per_m * offsets[k]), abs=1e-6)
    # every smaller offset collides (with the table or with B): none of them alone gives a grasp
    strict = dataclasses.replace(cfg, collision_backoffs_m=offsets[:k])
    assert len(ZeroGraspPolicy(strict, model=_LowGraspNet(sample_box_surface)).predict(*args).grasps) == 0


class _ShallowGraspNet(StubNet):
    """Box A with "good" and a higher-scored grasp whose fingertips reach 4 mm below A's top
    (its grasp point on A's top face: GraspNet depth 3.75 mm)."""

    def predict_samples(self, batch, num_samples, generator=None, with_mean=False):
        depth_m = 0.00375
        shallow = _grasp_point([0.5, 0.0, 0.05 + 0.0095 - 0.004], DOWN, [0, 1, 0], 0.04, 0.95)
        shallow["p"] = shallow["tcp"] - (depth_m - PAD_HALF_LENGTH_M) * DOWN
        a = _prediction(BOX_A, [GRASPS["good"], shallow], 0, self.surface)
        a["depth_m"][-1] = depth_m
        return [[[a, _prediction(BOX_B, [], 1, self.surface)]]]


@pytest.mark.parametrize("full_overlap_m", [0.0, ZeroGraspConfig().full_overlap_m])
def test_grasps_with_only_the_fingertips_on_the_object_score_lower(sample_box_surface, full_overlap_m):
    """``score *= min(1, overlap / full_overlap_m)``: 4 mm of A between the pads gives a quarter
    of the score with the default 16 mm, so "good" (TCP 2 cm below A's top: 29.5 mm of A
    between the pads) wins."""
    assert ZeroGraspConfig().full_overlap_m > 0.004, "the default must lower the shallow grasp"
    obs = _obs()
    cfg = dataclasses.replace(ZeroGraspConfig(), min_score=0.01, refine=False, collision="none",
                              num_shape_samples=0, nms_translation_m=0.001, full_overlap_m=full_overlap_m)
    pred = ZeroGraspPolicy(cfg, model=_ShallowGraspNet(sample_box_surface)).predict(
        obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    ranked = pred.grasps
    assert len(ranked) == 2
    good, shallow = sorted(ranked, key=lambda g: g.position_world_m[2])
    assert good.score == pytest.approx(0.90, abs=1e-6)
    if full_overlap_m:
        assert shallow.score == pytest.approx(0.95 * 0.004 / full_overlap_m, abs=1e-6)
        assert ranked[0].position_world_m[2] == good.position_world_m[2] and pred.counts["shallow"] == 1
    else:
        assert shallow.score == pytest.approx(0.95, abs=1e-6)
        assert ranked[0].position_world_m[2] == shallow.position_world_m[2] and "shallow" not in pred.counts


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 90.0])
def test_fallback_grasp_closes_across_the_narrow_side_of_the_largest_mask(yaw_deg):
    """A flat 12 x 4 cm rectangle seen top-down, turned by ``yaw_deg`` (a smaller mask beside it):
    the last-resort grasp goes down at its centre and closes along its 4 cm side."""
    from zerograsp_env.policies import fallback_grasp

    yaw = np.radians(yaw_deg)
    long_axis, short_axis = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    depth = np.full((H, W), 0.5)  # the table, 0.5 m below the camera
    x, y = 0.5 - (v - H / 2) * 0.5 / F, -(u - W / 2) * 0.5 / F  # world x, y of each pixel on the table
    rel = np.stack([x - 0.5, y], axis=-1)
    seg = np.zeros((H, W), np.int32)
    seg[(np.abs(rel @ long_axis) < 0.06) & (np.abs(rel @ short_axis) < 0.02)] = 1
    seg[(np.abs(x - 0.42) < 0.01) & (np.abs(y - 0.12) < 0.01)] = 2
    depth[seg == 1] = 0.48  # 2 cm tall
    g = fallback_grasp({"segmentation": seg, "depth": depth, "intrinsics": K, "cam_to_world": T_CAM})
    np.testing.assert_allclose(g.approach_world, [0.0, 0.0, -1.0])
    assert abs(g.rotation_world[:2, 1] @ short_axis) > 0.99
    np.testing.assert_allclose(g.position_world_m[:2], [0.5, 0.0], atol=0.005)


def test_extra_depth_moves_the_refined_tcp_along_the_approach(stub_policy):
    obs = _obs()
    args = (obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
    flat = stub_policy(num_shape_samples=0, collision="none", extra_depth_m=0.0).predict(*args)
    deep = stub_policy(num_shape_samples=0, collision="none", extra_depth_m=0.012).predict(*args)
    assert len(flat.grasps) == len(deep.grasps) > 0
    for a, b in zip(flat.grasps, deep.grasps):
        np.testing.assert_allclose(b.position_world_m - a.position_world_m, 0.012 * a.approach_world, atol=1e-9)
        assert b.width_m == pytest.approx(a.width_m)
    # without refinement the network's TCP stays where it was
    raw = stub_policy(num_shape_samples=0, collision="none", refine=False, extra_depth_m=0.0).predict(*args)
    raw_deep = stub_policy(num_shape_samples=0, collision="none", refine=False, extra_depth_m=0.012).predict(*args)
    np.testing.assert_allclose(raw.grasp_rows, raw_deep.grasp_rows)


def test_a_decision_collision_checks_only_what_its_grasp_needs():
    """In hand mode the first grasp of the ranking is settled from part of the candidates, and it is
    the grasp that checking every candidate ranks first (policy.grasp_nms.RankedGrasps)."""
    import gymnasium as gym

    import zerograsp_env  # noqa: F401
    from zerograsp_env.grasp import actions_from_graspnet_array
    from zerograsp_env.policies import make_policy

    env = gym.make("ZeroGraspPick-v0", num_objects=4)
    obs, _ = env.reset(seed=4)
    env.close()
    policy = make_policy("zerograsp")
    out = policy.act({**obs, "robot": "hand"})
    lazy = out.debug["counts"]
    policy.reset()
    pred = policy.predict(obs["rgb"], obs["depth"], obs["intrinsics"], obs["cam_to_world"], obs["segmentation"])
    rows = pred.grasp_rows  # the whole ranking: every candidate needed is checked
    assert lazy["collision_checked"] < pred.counts["collision_checked"]
    np.testing.assert_allclose(actions_from_graspnet_array(rows)[0, :3], out.grasp.position_world_m, atol=1e-9)
    assert out.grasp.score == pytest.approx(rows[0, 0])
    assert len(out.candidates) <= len(rows)


@pytest.mark.parametrize("stride", [1, 3])
def test_observed_obstacles_are_the_object_and_raised_pixels_of_the_depth_map(stride):
    from policy.zerograsp import observed_obstacle_points
    from zerograsp_env.camera import depth_to_points_world

    _, depth, labels = _render()
    depth = depth.copy()
    depth[5:9, 5:9] = 0.0  # no return
    labels = labels.copy()
    labels[labels == 2] = 0  # box B unlabelled: kept because it stands above the table
    got = observed_obstacle_points(depth, labels, K, T_CAM, 0.01, stride)
    every = depth_to_points_world(depth, K, T_CAM)  # (N, 3) row-major over depth > 0
    keep = (labels[depth > 0] > 0) | (every[:, 2] > 0.01)
    want = every[keep][::stride]
    assert got.shape == want.shape and len(got) > 50
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert not np.any(got[:, 2] < 0.01)  # the table (z = 0) and the unmeasured pixels are out
    with pytest.raises(ValueError, match="stride"):
        observed_obstacle_points(depth, labels, K, T_CAM, 0.01, 0)


def test_the_fallback_grasp_reads_the_corrected_depth(stub_policy):
    from zerograsp_env.policies import fallback_grasp

    obs = _obs()
    scaled = dict(obs, depth=(obs["depth"] * 1.03).astype(np.float32))  # about 1.5 cm farther
    out = stub_policy(min_score=2.0).act(scaled)  # no grasp scores 2: the fallback
    assert out.debug["fallback"]
    on_true, on_scaled = fallback_grasp(obs).position_world_m, fallback_grasp(scaled).position_world_m
    assert np.linalg.norm(on_scaled - on_true) > 0.01
    assert np.linalg.norm(out.grasp.position_world_m - on_true) < 2e-3


@pytest.mark.parametrize("correct", [True, False])
def test_a_depth_scale_error_is_removed_on_the_table_before_the_network(stub_policy, argument_spy, correct):
    """GIGA's dex noise scales the whole depth map; the policy measures the factor on the table."""
    import policy.zerograsp as zg

    seen = argument_spy(zg, "scene_from_arrays", position=1)  # (rgb, depth, ...)
    obs = _obs()
    scaled = (obs["depth"] * 1.03).astype(np.float32)
    stub_policy(table_depth_scale=correct).predict(obs["rgb"], scaled, K, T_CAM, obs["segmentation"])
    error_m = np.abs(seen[0] - obs["depth"]).max()
    if correct:
        assert error_m < 1e-3
    else:
        assert error_m > 0.01  # 3 % of 0.45-0.5 m


class _TiltedGraspNet(StubNet):
    """Box A with one top-down grasp whose closing axis is turned 25 deg about the approach: its
    pads sit near two vertical edges, so the contacts' quality is below 1."""

    def predict_samples(self, batch, num_samples, generator=None, with_mean=False):
        turn = np.radians(25.0)
        tilted = _grasp_point([0.5, 0.0, 0.03], DOWN, [np.sin(turn), np.cos(turn), 0.0], 0.04, 0.9)
        return [[[_prediction(BOX_A, [tilted], 0, self.surface), _prediction(BOX_B, [], 1, self.surface)]]]


def test_the_contact_quality_multiplies_the_score_to_its_power(sample_box_surface):
    """score x q ** k: the same grasp scores b, b q and b q^2 with k = 0, 1, 2 (q < 1 measured on
    the reconstruction's normals); the default is k = 4; a negative power raises."""
    assert ZeroGraspConfig().contact_quality_power == 4.0
    obs = _obs()
    scores = []
    for k in (0.0, 1.0, 2.0):
        cfg = dataclasses.replace(ZeroGraspConfig(), min_score=0.01, extra_depth_m=0.0, collision="none",
                                  num_shape_samples=0, contact_quality_power=k,
                                  refinement=dataclasses.replace(ZeroGraspConfig().refinement, max_align_rad=0.0))
        pred = ZeroGraspPolicy(cfg, model=_TiltedGraspNet(sample_box_surface)).predict(
            obs["rgb"], obs["depth"], K, T_CAM, obs["segmentation"])
        assert len(pred.grasps) == 1
        scores.append(pred.grasps[0].score)
    b, bq, bq2 = scores
    q = bq / b
    assert 0.5 < q < 0.97, "the tilted pads should measure a quality below 1"
    assert bq2 == pytest.approx(b * q * q, rel=1e-6)
    with pytest.raises(ZeroGraspError, match="contact_quality_power"):
        ZeroGraspConfig(contact_quality_power=-1.0)
