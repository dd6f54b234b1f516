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
        reference = _reference_segment(
            obs["depth"], obs["intrinsics"], obs["cam_to_world"], DepthSegmentationConfig(), rgb
        )
        np.testing.assert_array_equal(pred, reference)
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


@pytest.mark.parametrize("dv, du", [(0, 1), (1, 0), (1, 1), (1, -1), (3, -2), (0, 4)])
def test_pairs_are_neighbour_lookups(dv, du):
    from policy.instance_clustering import _pairs

    mask = np.random.default_rng(1).random((7, 9)) < 0.6
    expected = [v * 9 + u for v in range(7) for u in range(9)
                if 0 <= v + dv < 7 and 0 <= u + du < 9 and mask[v, u] and mask[v + dv, u + du]]
    np.testing.assert_array_equal(_pairs(mask, dv, du), expected)


def test_box_sum_and_dilate_match_scipy():
    from scipy import ndimage

    from policy.instance_clustering import _box_sum, _dilate
    rng = np.random.default_rng(2)
    x = rng.random((23, 31))
    for r in (1, 2):
        expected = ndimage.uniform_filter(x, 2 * r + 1, mode="constant") * (2 * r + 1) ** 2
        np.testing.assert_allclose(_box_sum(x, r), expected, rtol=1e-12, atol=1e-12)
    mask = rng.random((23, 31)) < 0.1
    for iterations in (1, 2):
        cross = ndimage.binary_dilation(mask, iterations=iterations)
        np.testing.assert_array_equal(_dilate(mask, iterations, square=False), cross)
        np.testing.assert_array_equal(_dilate(mask, iterations, square=True),
                                      ndimage.binary_dilation(mask, np.ones((3, 3), bool), iterations=iterations))


def test_grow_labels_matches_a_sweep_over_all_edges():
    from policy.instance_clustering import _grow_labels

    rng = np.random.default_rng(3)
    n, E = 400, 900
    ga, gb = rng.integers(0, n, E), rng.integers(0, n, E)
    flat = np.where(rng.random(n) < 0.05, rng.integers(1, 6, n), 0)
    expected = flat.copy()
    for _ in range(6):  # every step: all edges, ga -> gb first, the last write winning
        grow_b = (expected[ga] > 0) & (expected[gb] == 0)
        grow_a = (expected[gb] > 0) & (expected[ga] == 0)
        expected[gb[grow_b]] = expected[ga[grow_b]]
        expected[ga[grow_a]] = expected[gb[grow_a]]
    _grow_labels(flat, ga, gb, 6)
    np.testing.assert_array_equal(flat, expected)
    assert 0 < (expected > 0).sum() < n


# ----------------------------------------------------------------------------------------------
# The whole pipeline against a dense per-image reference (the straightforward formulation the
# fast path replaced: every test on whole shifted images, scipy.ndimage filters, COO graph).


def _sqdist(a, b):
    return np.einsum("...i,...i->...", a - b, a - b)


def _reference_edges(pw, fg, thr, chroma, dark, max_chroma):
    """Dense reference of the connected neighbour pairs: (h, w, 3) points, (h, w) masks."""
    h, w = fg.shape
    idx = np.arange(h * w).reshape(h, w)
    ea, eb = [], []
    for dv, du in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = (slice(0, h - dv), slice(max(0, -du), w - max(0, du)))
        b = (slice(dv, h), slice(max(0, du), w - max(0, -du)))
        keep = fg[a] & fg[b] & (_sqdist(pw[a], pw[b]) < np.minimum(thr[a], thr[b]) ** 2)
        if chroma is not None:
            keep &= ~((np.linalg.norm(chroma[a] - chroma[b], axis=-1) > max_chroma) & ~dark[a] & ~dark[b])
        ea.append(idx[a][keep])
        eb.append(idx[b][keep])
    return np.concatenate(ea), np.concatenate(eb)


def _reference_creases(pts, seed, thr, cam_pos, radius, ratio):
    """Dense reference of the concave-crease test on whole shifted images ((h, w, 3) points)."""
    from scipy import ndimage

    def shift(x, dv, du, fill):  # y[v, u] = x[v + dv, u + du]
        return ndimage.shift(x, (-dv, -du) + (0,) * (x.ndim - 2), order=0, mode="constant", cval=fill, prefilter=False)

    ray = pts - cam_pos
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True) + 1e-300
    crease = np.zeros(seed.shape, bool)
    for dv, du in ((0, 1), (1, 0), (1, 1), (1, -1)):
        sv, su = dv * radius, du * radius
        p_minus, p_plus = shift(pts, -sv, -su, np.nan), shift(pts, sv, su, np.nan)
        ok = seed & shift(seed, -sv, -su, False) & shift(seed, sv, su, False)
        with np.errstate(invalid="ignore"):
            reach2 = (1.5 * radius * thr) ** 2
            ok &= (_sqdist(p_plus, pts) < reach2) & (_sqdist(p_minus, pts) < reach2)
            behind = np.einsum("...i,...i->...", pts - 0.5 * (p_plus + p_minus), ray)
            crease |= ok & (behind > ratio * np.sqrt(_sqdist(p_plus, p_minus)))
    return crease


def test_edges_and_creases_match_dense_references():
    """Pixel-level checks of the gathered tests (finer than the label images): every
    connected pair, colour cut and crease pixel, on noisy points with random masks and colours."""
    from policy.instance_clustering import _concave_creases, _grid_edges
    from zerograsp_env.camera import depth_to_points_organised

    depth, truth = render(SCENE)
    rng = np.random.default_rng(5)
    depth = depth.astype(np.float64) + rng.normal(0.0, 0.001, depth.shape)
    pw = depth_to_points_organised(depth, K, CAM)
    fg = rng.random(depth.shape) < 0.9
    thr = rng.uniform(0.5, 2.0, depth.shape) * depth / F  # about the pixel footprint: the reach tests bind
    chroma = rng.dirichlet((20, 20, 20), size=depth.shape)
    dark = rng.random(depth.shape) < 0.2
    planes = tuple(np.ascontiguousarray(pw[..., i]).reshape(-1) for i in range(3))
    flat_chroma = tuple(np.ascontiguousarray(chroma[..., i]).reshape(-1) for i in range(3))
    for c, dk in ((None, None), (flat_chroma, dark.reshape(-1))):
        ea, eb = _grid_edges(planes, fg, thr.reshape(-1), 8, c, dk, 0.1)
        ra, rb = _reference_edges(pw, fg, thr, None if c is None else chroma, dark, 0.1)
        np.testing.assert_array_equal(ea, ra)
        np.testing.assert_array_equal(eb, rb)
    assert 0 < len(ra) < len(_reference_edges(pw, fg, thr, None, None, 0.1)[0])  # some colour cuts
    seed = (truth > 0) & (rng.random(depth.shape) < 0.97)
    for radius in (1, 2, 3):
        crease = _concave_creases(planes, seed, thr.reshape(-1), CAM[:3, 3], radius, 0.25)
        np.testing.assert_array_equal(crease, _reference_creases(pw, seed, thr, CAM[:3, 3], radius, 0.25))
        assert crease.sum() > 20


def _reference_segment(depth_m, K_, T, config, rgb=None):
    from scipy import ndimage, sparse
    from scipy.sparse.csgraph import connected_components

    from policy.segmentation_config import REFERENCE_PIXELS
    from zerograsp_env.camera import depth_to_points_organised

    depth = np.asarray(depth_m, dtype=np.float64)
    H, W = depth.shape
    labels = np.zeros((H, W), np.int32)
    valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0.0)
    world = depth_to_points_organised(z, K_, T)
    inside = valid & np.all((world >= config.workspace_min_m) & (world <= config.workspace_max_m), axis=-1)
    if inside.sum() < 3 or (plane := fit_support_plane(world[inside], config)) is None:
        return labels
    height = np.full((H, W), -np.inf)
    height[inside] = plane.height(world[inside])
    seed = height > config.min_height_above_plane_m
    if not seed.any():
        return labels
    fringe = (height > config.fringe_height_m) & ~seed
    radius = max(1, round(config.crease_radius_px * W / 640))
    grow = 2 * radius + 2 + round(config.fringe_grow_px * W / 640)
    rows, cols = np.flatnonzero(seed.any(axis=1)), np.flatnonzero(seed.any(axis=0))
    crop = (slice(max(0, rows[0] - grow - 1), min(H, rows[-1] + grow + 2)),
            slice(max(0, cols[0] - grow - 1), min(W, cols[-1] + grow + 2)))
    pw, zc, seed, fringe = world[crop], z[crop], seed[crop], fringe[crop]
    h, w = seed.shape
    fg = seed | fringe
    thr = np.maximum(config.connect_distance_m, config.connect_pixel_factor * zc / (0.5 * (K_[0, 0] + K_[1, 1])))
    chroma = None
    if rgb is not None:
        c = np.asarray(rgb, np.float64)[crop]
        chroma, dark = c / np.maximum(c.sum(-1), 1e-9)[..., None], c.sum(-1) / 3 < config.chroma_min_intensity
    ea, eb = _reference_edges(pw, fg, thr, chroma, None if chroma is None else dark, config.max_chroma_difference)
    pts, size = pw, 2 * round(config.crease_smooth_px * W / 640) + 1
    if size > 1:  # box filter normalised over the seed pixels
        wsum = ndimage.uniform_filter(seed.astype(float), size, mode="constant")
        pts = np.stack(
            [ndimage.uniform_filter(np.where(seed, pw[..., i], 0.0), size, mode="constant") for i in range(3)], -1
        )
        pts /= np.maximum(wsum, 1e-9)[..., None]
    crease = _reference_creases(pts, seed, thr, T[:3, 3], radius, config.crease_ratio)
    n_nb = ndimage.correlate(crease.astype(int), np.ones((3, 3), int), mode="constant") - crease
    crease &= n_nb >= config.crease_min_neighbors
    crease = (seed & ndimage.binary_dilation(crease, iterations=config.crease_dilate_px)) | fringe
    flat_crease = crease.reshape(-1)
    seed_edge = ~flat_crease[ea] & ~flat_crease[eb]
    seeds = np.flatnonzero(fg & ~crease)
    compact = np.full(h * w, -1)
    compact[seeds] = np.arange(len(seeds))
    rc = (compact[ea[seed_edge]], compact[eb[seed_edge]])
    graph = sparse.coo_matrix((np.ones(seed_edge.sum()), rc), (len(seeds),) * 2)
    flat = np.zeros(h * w, np.int64)
    flat[seeds] = connected_components(graph, directed=False)[1] + 1
    for _ in range(grow):
        grow_b, grow_a = (flat[ea] > 0) & (flat[eb] == 0), (flat[eb] > 0) & (flat[ea] == 0)
        flat[eb[grow_b]] = flat[ea[grow_b]]
        flat[ea[grow_a]] = flat[eb[grow_a]]
    if chroma is not None:  # merge touching components of one mean colour
        la, lb = flat[ea], flat[eb]
        t = (la > 0) & (lb > 0) & (la != lb)
        n = int(flat.max()) + 1
        lit = (flat > 0) & ~dark.reshape(-1)
        counts = np.bincount(flat[lit], minlength=n)
        mean = np.stack([np.bincount(flat[lit], chroma.reshape(-1, 3)[lit, i], n) for i in range(3)], 1)
        mean /= np.maximum(counts, 1)[:, None]
        pairs, contact = np.unique(np.minimum(la[t], lb[t]) * n + np.maximum(la[t], lb[t]), return_counts=True)
        a, b = pairs // n, pairs % n
        ok = (contact >= config.merge_min_contact_px) & (counts[a] > 0) & (counts[b] > 0)
        ok &= np.linalg.norm(mean[a] - mean[b], axis=1) < config.merge_chroma_difference
        merged = sparse.coo_matrix((np.ones(ok.sum()), (a[ok], b[ok])), (n, n))
        root = connected_components(merged, directed=False)[1] + 1
        root[0] = 0
        flat = root[flat]
    nodes = np.flatnonzero(flat)
    ids, first, sizes = np.unique(flat[nodes], return_index=True, return_counts=True)
    kept = np.flatnonzero(sizes >= max(1, round(config.min_pixels * H * W / REFERENCE_PIXELS)))
    order = kept[np.lexsort((first[kept], -sizes[kept]))]
    new_label = np.zeros(int(ids.max(initial=0)) + 1, np.int32)
    new_label[ids[order]] = np.arange(1, len(order) + 1)
    out = new_label[flat].reshape(h, w)
    holes = ~valid[crop]  # no-return pixels won by one object's majority of valid neighbours
    ring = np.ones((3, 3), int)
    ring[1, 1] = 0
    votes = np.stack([ndimage.correlate(((out == k) & ~holes).astype(int), ring, mode="constant")
                      for k in range(out.max() + 1)])
    if len(votes) > 1:
        best = votes[1:].argmax(0) + 1
        bv = np.take_along_axis(votes, best[None], 0)[0]
        win = holes & (bv > votes[0]) & (2 * bv > votes[1:].sum(0))
        out[win] = best[win]
    labels[crop] = out
    return labels


def _reference_scenes():
    depth, truth = render(SCENE)
    rng = np.random.default_rng(4)
    noisy = depth + rng.normal(0.0, 0.0007, depth.shape).astype(np.float32)
    noisy[rng.random(depth.shape) < 0.003] = 0.0
    rgb = _paint(truth, {1: (200, 40, 40), 2: (40, 60, 200), 3: (40, 180, 60), 4: (40, 60, 200), 5: (40, 60, 200)})
    yield depth, None
    yield noisy, None
    yield noisy, rgb
    step = [Box((0.02, -0.08), (0.05, 0.07, 0.09)), Box((0.07, -0.08), (0.05, 0.07, 0.035))]
    depth, truth = render(SCENE[3:] + step)
    yield depth, _paint(truth, {1: (40, 60, 200), 2: (200, 40, 40), 3: (40, 180, 60), 4: (40, 180, 60)})


def test_fast_path_matches_the_dense_reference():
    """Same label image as the dense reference (the default config's parameters at this
    resolution): foreground, fringe, creases, colour cuts and merges, dropouts."""
    cfg = WORKSPACE
    assert cfg.crease_dilate_px == 1 and cfg.fringe_height_m is not None  # what the reference assumes
    n_objects = 0
    for depth, rgb in _reference_scenes():
        pred = segment_instances(depth, K, CAM, cfg, rgb=rgb)
        np.testing.assert_array_equal(pred, _reference_segment(depth, K, CAM, cfg, rgb))
        n_objects += pred.max()
    assert n_objects >= 15
