"""Instance masks from depth alone: analytic synthetic scenes (no MuJoCo) and one real env scene."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from policy.instance_segmentation import (
    DepthSegmentationConfig,
    fit_support_plane,
    instance_iou,
    segment_instances,
    segment_observation,
    workspace_from_layout,
)
from zerograsp_env.camera import intrinsics_matrix, look_at_xyaxes
from zerograsp_env.scene import CellLayout

# ----------------------------------------------------------------------------------------------
# An analytic ray caster: a tilted table plane, oriented boxes and upright cylinders.

W, H, F = 320, 240, 300.0
K = intrinsics_matrix(W, H, F)
TABLE_HEIGHT_M = 0.06  # table centre height in the world frame: deliberately not 0
TILT_DEG = 7.0


def _rot(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * Kx + (1 - math.cos(angle_rad)) * Kx @ Kx


def _camera_pose(position, target) -> np.ndarray:
    """(4, 4) cam-to-world, OpenCV axes (x right, y down, z forward)."""
    xy = look_at_xyaxes(np.asarray(position, float), np.asarray(target, float))
    right, up = xy[:3], xy[3:]
    forward = np.cross(up, right)  # MuJoCo's camera looks along -z = -(right x up)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, -up, forward])
    T[:3, 3] = position
    return T


CAM = _camera_pose((0.9, 0.05, 0.6), (0.5, 0.0, TABLE_HEIGHT_M))
TABLE_R = _rot([1.0, 1.0, 0.0], math.radians(TILT_DEG))  # table frame -> world
TABLE_ORIGIN = np.array([0.5, 0.0, TABLE_HEIGHT_M])


@dataclass
class Box:
    center_xy: tuple[float, float]  # table frame [m]
    size: tuple[float, float, float]  # full extents [m]
    yaw_deg: float = 0.0

    def pose(self):
        R = TABLE_R @ _rot([0, 0, 1], math.radians(self.yaw_deg))
        c = TABLE_ORIGIN + TABLE_R @ np.array([*self.center_xy, self.size[2] / 2])
        return R, c

    def intersect(self, o, d):
        R, c = self.pose()
        ol, dl = (o - c) @ R, d @ R  # local frame
        half = np.asarray(self.size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - ol) / dl, (half - ol) / dl
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


@dataclass
class Cylinder:
    center_xy: tuple[float, float]
    radius: float
    height: float

    def intersect(self, o, d):
        c = TABLE_ORIGIN + TABLE_R @ np.array([*self.center_xy, self.height / 2])
        ol, dl = (o - c) @ TABLE_R, d @ TABLE_R
        hz = self.height / 2
        a = dl[:, 0] ** 2 + dl[:, 1] ** 2
        b = 2 * (ol[:, 0] * dl[:, 0] + ol[:, 1] * dl[:, 1])
        cc = ol[:, 0] ** 2 + ol[:, 1] ** 2 - self.radius**2
        disc = b**2 - 4 * a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = (-b - np.sqrt(disc)) / (2 * a)
            z_side = ol[:, 2] + t_side * dl[:, 2]
            t_side = np.where((disc >= 0) & (np.abs(z_side) <= hz) & (t_side > 0), t_side, np.inf)
            t_cap = (hz - ol[:, 2]) / dl[:, 2]
            p = ol + t_cap[:, None] * dl
            t_cap = np.where((p[:, 0] ** 2 + p[:, 1] ** 2 <= self.radius**2) & (t_cap > 0), t_cap, np.inf)
        return np.minimum(t_side, t_cap)


def render(objects, cam=CAM):
    """Clean z-depth (H, W) [m] and true labels (H, W) (1..N in list order) of a scene."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_c = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u, float)], -1).reshape(-1, 3)
    d = rays_c @ cam[:3, :3].T  # world directions, camera z component 1 per unit t
    o = np.broadcast_to(cam[:3, 3], d.shape)
    n = TABLE_R[:, 2]
    with np.errstate(divide="ignore"):
        t_table = ((TABLE_ORIGIN - o) @ n) / (d @ n)
    t_table = np.where(t_table > 0, t_table, np.inf)
    ts = np.stack([t_table] + [obj.intersect(o, d) for obj in objects])
    label = ts.argmin(axis=0)
    t = ts.min(axis=0)
    depth = np.where(np.isfinite(t), t, 0.0)  # rays_c has z = 1, so t is the z-depth
    return depth.reshape(H, W).astype(np.float32), label.reshape(H, W).astype(np.int32)


WORKSPACE = DepthSegmentationConfig(workspace_min_m=(0.25, -0.25, -0.05), workspace_max_m=(0.75, 0.25, 0.35))

SCENE = [
    Box((-0.12, -0.1), (0.05, 0.08, 0.04), yaw_deg=20),
    Box((-0.1, 0.1), (0.06, 0.06, 0.03), yaw_deg=-35),
    Cylinder((0.05, -0.12), 0.03, 0.07),
    # two boxes touching along a face, at different heights: the camera (at +x) sees the low
    # box's top meet the tall box's face in a concave crease, without any depth jump
    Box((0.02, 0.08), (0.05, 0.07, 0.09)),
    Box((0.07, 0.08), (0.05, 0.07, 0.035)),
]


def _best_ious(pred, truth):
    return instance_iou(pred, truth).max(axis=1, initial=0.0)


def test_synthetic_scene_touching_objects_are_separated():
    depth, truth = render(SCENE)
    assert all(np.any(truth == k) for k in range(1, len(SCENE) + 1))
    pred = segment_instances(depth, K, CAM, WORKSPACE)
    assert pred.dtype == np.int32 and pred.shape == (H, W)
    assert pred.max() == len(SCENE), np.unique(pred)
    ious = _best_ious(pred, truth)
    assert np.all(ious >= 0.9), ious
    # labels ordered by decreasing pixel count
    sizes = np.bincount(pred.ravel())[1:]
    assert np.all(np.diff(sizes) <= 0)
    np.testing.assert_array_equal(pred, segment_instances(depth, K, CAM, WORKSPACE))  # deterministic
    # without the concave-crease split the touching pair is one instance: depth is continuous
    no_crease = dataclasses.replace(WORKSPACE, crease_ratio=None)
    assert segment_instances(depth, K, CAM, no_crease).max() == len(SCENE) - 1


def test_segment_observation_reads_only_what_a_robot_has():
    depth, truth = render(SCENE)
    obs = {"depth": depth, "intrinsics": K, "cam_to_world": CAM, "rgb": _paint(truth, {})}  # black objects
    np.testing.assert_array_equal(segment_observation(obs, WORKSPACE), segment_instances(depth, K, CAM, WORKSPACE))
    with_rgb = segment_instances(depth, K, CAM, WORKSPACE, rgb=obs["rgb"])
    np.testing.assert_array_equal(segment_observation(obs, WORKSPACE, use_rgb=True), with_rgb)


def test_synthetic_scene_with_depth_noise():
    depth, truth = render(SCENE)
    rng = np.random.default_rng(0)
    noisy = depth + rng.normal(0.0, 0.0007, depth.shape).astype(np.float32)  # ~ D435 at 0.5 m
    noisy[rng.random(depth.shape) < 0.003] = 0.0  # dropouts
    pred = segment_instances(noisy, K, CAM, WORKSPACE)
    assert pred.max() == len(SCENE)
    assert np.all(_best_ious(pred, truth) >= 0.85)


def test_depth_jumps_alone_split_touching_objects_without_crease_test():
    """Seen from the other side the tall box occludes the low one: a depth jump splits them."""
    cam = _camera_pose((0.35, -0.05, 0.65), (0.5, 0.0, TABLE_HEIGHT_M))
    # (the low box is narrower: coplanar side faces would join them without any jump)
    scene = [Box((0.02, 0.0), (0.05, 0.05, 0.035)), Box((-0.03, 0.0), (0.05, 0.07, 0.09))]
    depth, truth = render(scene, cam)
    pred = segment_instances(depth, K, cam, dataclasses.replace(WORKSPACE, crease_ratio=None))
    assert pred.max() == 2 and np.all(_best_ious(pred, truth) >= 0.9)


def test_empty_table_has_no_instance():
    depth, truth = render([])
    assert truth.max() == 0 and np.all(depth > 0)
    assert segment_instances(depth, K, CAM, WORKSPACE).max() == 0
    assert segment_instances(np.zeros((H, W), np.float32), K, CAM, WORKSPACE).max() == 0  # no returns


def test_support_plane_is_estimated_not_assumed():
    depth, _ = render(SCENE)
    from zerograsp_env.camera import depth_to_points_world

    plane = fit_support_plane(depth_to_points_world(depth, K, CAM), WORKSPACE)
    assert plane is not None
    angle = math.degrees(math.acos(np.clip(plane.normal @ TABLE_R[:, 2], -1, 1)))
    assert angle < 0.2
    assert abs(plane.height(TABLE_ORIGIN)) < 5e-4


def test_objects_outside_the_workspace_are_ignored():
    depth, truth = render(SCENE)
    config = DepthSegmentationConfig(workspace_min_m=(0.25, -0.25, -0.05), workspace_max_m=(0.75, 0.0, 0.35))
    pred = segment_instances(depth, K, CAM, config)
    # only the objects on the y < 0 side remain (box 0 and the cylinder)
    ious = _best_ious(pred, truth)
    assert pred.max() == 2 and ious[0] >= 0.9 and ious[2] >= 0.9


def test_default_workspace_covers_the_pick_area_not_the_bin():
    layout = CellLayout()
    lo, hi = map(np.asarray, workspace_from_layout(layout))
    cfg = DepthSegmentationConfig()
    np.testing.assert_allclose(cfg.workspace_min_m, lo)
    np.testing.assert_allclose(cfg.workspace_max_m, hi)
    pick = np.array([*layout.pick_center_m, 0.0])
    assert np.all((pick >= lo) & (pick <= hi))
    bx, by = layout.bin_center_m
    ix, iy = layout.bin_inner_half_size_m
    corners = np.array([[bx + sx * ix, by + sy * iy, 0.02] for sx in (-1, 1) for sy in (-1, 1)])
    assert not np.any(np.all((corners >= lo) & (corners <= hi), axis=1))


def test_min_pixels_scales_with_image_size():
    depth, _ = render(SCENE)
    # min_pixels is given at 640x480: 4000 there is 1000 here, just above the smallest objects
    pred = segment_instances(depth, K, CAM, dataclasses.replace(WORKSPACE, min_pixels=4000))
    assert 0 < pred.max() < len(SCENE)
    assert np.bincount(pred.ravel())[1:].min() >= 1000


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros((H, W, 1)), K, CAM), r"depth_m: expected shape \(H, W\), found \(240, 320, 1\)"),
        ((np.zeros((H, W)), K[:2], CAM), r"intrinsics: expected shape \(3, 3\), found \(2, 3\)"),
        ((np.zeros((H, W)), K, CAM[:3]), r"cam_to_world: expected shape \(4, 4\), found \(3, 4\)"),
    ],
)
def test_bad_shapes_raise(args, match):
    with pytest.raises(ValueError, match=match):
        segment_instances(*args)


def test_bad_rgb_and_config_raise():
    with pytest.raises(ValueError, match=r"rgb: expected shape \(240, 320, 3\), found \(240, 320\)"):
        segment_instances(np.zeros((H, W)), K, CAM, rgb=np.zeros((H, W)))
    with pytest.raises(ValueError, match="expected shape \\(3,\\)"):
        DepthSegmentationConfig(workspace_min_m=(0.0, 0.0))
    with pytest.raises(ValueError, match="connectivity"):
        DepthSegmentationConfig(connectivity=6)
    with pytest.raises(ValueError):
        instance_iou(np.zeros((2, 2), int), np.zeros((2, 3), int))


def test_instance_iou():
    truth = np.array([[1, 1, 0], [2, 2, 0]])
    pred = np.array([[1, 0, 0], [2, 2, 2]])
    iou = instance_iou(pred, truth)
    np.testing.assert_allclose(iou, [[0.5, 0.0], [0.0, 2 / 3]])


def _paint(truth, colours):
    rgb = np.zeros((*truth.shape, 3), np.uint8)
    rgb[truth == 0] = (150, 120, 90)  # table
    for label, colour in colours.items():
        rgb[truth == label] = colour
    return rgb


def test_colour_cut_splits_flush_objects():
    """Two boxes of equal height pressed together: no depth cue at all, only colour."""
    scene = [Box((-0.03, 0.0), (0.06, 0.08, 0.04)), Box((0.03, 0.0), (0.06, 0.08, 0.04))]
    depth, truth = render(scene)
    rgb = _paint(truth, {1: (200, 40, 40), 2: (40, 60, 200)})
    assert segment_instances(depth, K, CAM, WORKSPACE).max() == 1  # depth alone cannot tell
    no_colour = dataclasses.replace(WORKSPACE, max_chroma_difference=None, merge_chroma_difference=None)
    assert segment_instances(depth, K, CAM, no_colour, rgb=rgb).max() == 1
    pred = segment_instances(depth, K, CAM, WORKSPACE, rgb=rgb)
    assert pred.max() == 2 and np.all(_best_ious(pred, truth) >= 0.9)


def test_colour_merges_one_object_split_by_its_own_crease():
    """A step-shaped object (two boxes, one colour) has a concave crease like the touching pair
    of SCENE; with the colour image only the differently coloured pair stays split."""
    step = [Box((0.02, -0.08), (0.05, 0.07, 0.09)), Box((0.07, -0.08), (0.05, 0.07, 0.035))]
    scene = SCENE[3:] + step  # labels 1, 2: the touching pair; 3, 4: the step (one object)
    depth, truth = render(scene)
    truth_objects = np.minimum(truth, 3)
    depth_only = segment_instances(depth, K, CAM, WORKSPACE)
    assert _best_ious(depth_only, truth_objects)[2] < 0.6  # depth alone splits the step
    rgb = _paint(truth, {1: (40, 60, 200), 2: (200, 40, 40), 3: (40, 180, 60), 4: (40, 180, 60)})
    pred = segment_instances(depth, K, CAM, WORKSPACE, rgb=rgb)
    # (a face seen at a grazing angle may come off as a sliver of a few dozen pixels)
    assert (np.bincount(pred.ravel())[1:] >= 100).sum() == 3
    assert np.all(_best_ious(pred, truth_objects) >= 0.9)


# ----------------------------------------------------------------------------------------------
# The real env: masks from obs["depth"] against the simulator's segmentation.


def test_masks_from_env_depth_match_the_simulator_segmentation():
    import gymnasium as gym

    env = gym.make("ZeroGraspPick-v0")
    try:
        obs, _ = env.reset(seed=2)
    finally:
        env.close()
    truth = obs["segmentation"]
    visible = np.bincount(truth.ravel())[1:]
    assert (visible >= 500).sum() >= 3  # a meaningful scene (two of its objects touch)
    for rgb in (None, obs["rgb"]):  # depth alone, and with the colour cues
        pred = segment_instances(obs["depth"], obs["intrinsics"], obs["cam_to_world"], rgb=rgb)
        ious = _best_ious(pred, truth)
        for g in np.flatnonzero(visible >= 500):
            assert ious[g] >= 0.7, (rgb is not None, g + 1, ious)


# ----------------------------------------------------------------------------------------------
# Stage internals against per-pixel references.


def test_fill_dropouts_matches_a_per_pixel_vote():
    from policy.instance_clustering import fill_dropouts

    rng = np.random.default_rng(0)
    labels = rng.integers(0, 4, (40, 50)).astype(np.int32)
    labels[:, :25] = np.where(rng.random((40, 25)) < 0.8, 2, labels[:, :25])  # a region mostly of label 2
    valid = rng.random(labels.shape) > 0.3
    labels[~valid] = 0
    out = fill_dropouts(labels, valid)
    expected = labels.copy()
    for v in range(40):
        for u in range(50):
            if valid[v, u]:
                continue
            votes = np.zeros(4, int)  # index 0: valid background neighbours
            for dv in (-1, 0, 1):
                for du in (-1, 0, 1):
                    y, x = v + dv, u + du
                    if (dv or du) and 0 <= y < 40 and 0 <= x < 50 and valid[y, x]:
                        votes[labels[y, x]] += 1
            best = 1 + int(np.argmax(votes[1:]))
            if votes[best] > votes[0] and 2 * votes[best] > votes[1:].sum():
                expected[v, u] = best
    np.testing.assert_array_equal(out, expected)
    assert (out != labels).any()


@pytest.mark.parametrize("dv, du", [(0, 3), (3, 0), (2, -3), (-3, 2), (-1, -1)])
def test_shift_is_a_neighbour_lookup(dv, du):
    from policy.instance_clustering import _shift

    x = np.arange(7 * 9 * 2, dtype=float).reshape(7, 9, 2)
    y = _shift(x, dv, du, np.nan)
    for v in range(7):
        for u in range(9):
            if 0 <= v + dv < 7 and 0 <= u + du < 9:
                np.testing.assert_array_equal(y[v, u], x[v + dv, u + du])
            else:
                assert np.all(np.isnan(y[v, u]))
    b = _shift(x[..., 0] > 20, dv, du, False)
    assert b.dtype == bool and b.shape == (7, 9)
