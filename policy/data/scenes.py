"""One synthetic training scene: clutter in the pick cell, jittered RGB-D views, scene labels.

A scene reuses the pick cell of :mod:`zerograsp_env` (same table, robot at home, camera model,
clutter dropping and settling), draws 3-8 library objects, renders one or more views from
jittered camera poses, and turns the per-object ground truth (object frame, see
:mod:`policy.data.object_store`) into scene labels: which stored grasps stay valid among the
other objects and above the table, the per-point grasp labels the network regresses, and the
list of valid grasps as GraspNet rows in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from zerograsp_env.camera import (
    CameraConfig,
    CameraRenderer,
    DepthNoiseConfig,
    apply_depth_noise,
    cam_to_world_opencv,
    look_at_xyaxes,
    transform_points,
)
from zerograsp_env.clutter import ClutterConfig, drop_and_settle
from zerograsp_env.hand import check_grasps
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.scene import CAMERA_NAME, CellLayout
from zerograsp_env.simulation import CellSimulation

from .object_labels import GraspSet

__all__ = ["POINT_LABEL_FIELDS", "SceneConfig", "grasp_set_from_record", "render_scene", "scene_grasp_labels"]

#: Columns of the per-point grasp label (N, 11) float32 of every object.
POINT_LABEL_FIELDS = (
    "validity", "quality", "approach_x", "approach_y", "approach_z",
    "closing_x", "closing_y", "closing_z", "depth_m", "width_m", "min_friction",
)


@dataclass(frozen=True)
class SceneConfig:
    """How scenes are made.

    Attributes:
        objects_range: Inclusive (min, max) objects per scene.
        views: Camera views rendered per scene.
        camera_position_jitter_m: Std of the camera position jitter per axis [m].
        camera_target_jitter_m: Std of the look-at point jitter per axis [m].
        width, height: Image size [px].
        pick_half_size_m: Half extents of the drop area (larger than the env's for 8 objects).
        label_radius_m: A surface point is labelled with a valid grasp sampled within this
            distance (5 mm, as in the paper).
        depth_noise: Stereo-like noise model of the noisy depth channel.
    """

    objects_range: tuple[int, int] = (3, 8)
    views: int = 2
    camera_position_jitter_m: float = 0.04
    camera_target_jitter_m: float = 0.03
    width: int = 640
    height: int = 480
    pick_half_size_m: tuple[float, float] = (0.14, 0.17)
    label_radius_m: float = 0.005
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)


def render_scene(assets: list[ObjectAsset], config: SceneConfig, rng: np.random.Generator) -> dict:
    """Drop ``assets`` into the cell, let them settle and render ``config.views`` views.

    Returns:
        A dict with ``poses`` (n, 4, 4) ``T_world_object``, ``placed`` (n,) bool (False: the
        object could not be placed in the pick area and was removed), and per view ``v``:
        ``views[v]`` = {rgb (H, W, 3) uint8, depth (H, W) float32 m, depth_noisy, segmentation
        (H, W) uint8 labels 0..n, intrinsics (3, 3), cam_to_world (4, 4) OpenCV axes,
        visible_fraction (n,) visible / unoccluded mask pixels}.
    """
    camera = CameraConfig(width=config.width, height=config.height, focal_px=615.0 * config.width / 640.0)
    layout = CellLayout(pick_half_size_m=config.pick_half_size_m, camera=camera)
    sim = CellSimulation(layout, assets)
    removed = set(drop_and_settle(sim, rng, ClutterConfig()))
    m, d = sim.model, sim.data
    renderer = CameraRenderer(m, CAMERA_NAME, camera)
    cam_id = m.camera(CAMERA_NAME).id
    n = len(assets)
    visual_geoms = np.array([m.geom(f"object_{i}_visual").id for i in range(n)])
    views = []
    try:
        for _ in range(config.views):
            pos = np.asarray(camera.position_world_m) + rng.normal(0, config.camera_position_jitter_m, 3)
            target = np.asarray(camera.target_world_m) + rng.normal(0, config.camera_target_jitter_m, 3)
            xy = look_at_xyaxes(pos, target)
            rot = np.stack([xy[:3], xy[3:], np.cross(xy[:3], xy[3:])], axis=1)
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, rot.reshape(-1))
            m.cam_pos[cam_id], m.cam_quat[cam_id] = pos, quat
            mujoco.mj_forward(m, d)
            rgb = renderer.render_rgb(d)
            depth = renderer.render_depth(d)
            labels = (sim.geom_to_object[renderer.render_geom_ids(d)] + 1).astype(np.uint8)
            visible = np.bincount(labels.reshape(-1), minlength=n + 1)[1:]
            full = np.zeros(n)
            groups = m.geom_group[visual_geoms].copy()
            for i in range(n):  # unoccluded silhouette: only object i visible
                if i in removed:
                    continue
                m.geom_group[visual_geoms] = 5  # a group the renderer hides
                m.geom_group[visual_geoms[i]] = groups[i]
                alone = sim.geom_to_object[renderer.render_geom_ids(d)] == i
                full[i] = alone.sum()
            m.geom_group[visual_geoms] = groups
            views.append(
                {
                    "rgb": rgb,
                    "depth": depth,
                    "depth_noisy": apply_depth_noise(depth, camera.focal_px, rng, config.depth_noise),
                    "segmentation": labels,
                    "intrinsics": camera.intrinsics(),
                    "cam_to_world": cam_to_world_opencv(m, d, CAMERA_NAME),
                    "visible_fraction": np.where(full > 0, visible / np.maximum(full, 1), 0.0),
                }
            )
    finally:
        renderer.close()
    return {
        "poses": np.stack([sim.object_pose(i) for i in range(n)]),
        "placed": np.array([i not in removed for i in range(n)]),
        "views": views,
    }


def scene_grasp_labels(
    poses: np.ndarray,
    placed: np.ndarray,
    objects: list[dict],
    label_radius_m: float = 0.005,
) -> dict:
    """Scene-level grasp labels from per-object ground truth.

    Args:
        poses: (n, 4, 4) ``T_world_object``.
        placed: (n,) objects present in the scene.
        objects: Per object the ground truth dict of :mod:`policy.data.object_store`
            (``points_m``, ``normals``, grasp arrays with prefix ``grasp_``).
        label_radius_m: Radius of the per-point label assignment [m].

    Returns:
        ``valid_index[k]`` (Gk,) indices of object k's stored grasps that are physically valid
        (held in the hand test) and free of the other objects and the table in this scene;
        ``point_labels[k]`` (N, 11) float32 (:data:`POINT_LABEL_FIELDS`, object frame);
        ``grasp_rows`` (G, 17) GraspNet rows of every valid grasp in the world frame, the object
        index in the last column.
    """
    n = len(objects)
    # Obstacles for the collision test: every 4th surface point (~3 mm apart on a 10 cm
    # object, well below the 10 mm finger thickness) keeps the test 4x cheaper.
    world_pts = [transform_points(objects[k]["points_m"][::4], poses[k]) for k in range(n)]
    valid_index, point_labels, rows = [], [], []
    for k in range(n):
        gs = grasp_set_from_record(objects[k])
        ok = (gs.physics_ok == 1) & bool(placed[k])
        idx = np.nonzero(ok)[0]
        if len(idx):
            world = gs.subset(idx).transformed(poses[k])
            others = [world_pts[j] for j in range(n) if j != k and placed[j]]
            obstacles = np.concatenate(others) if others else np.zeros((0, 3))
            coll = check_grasps(
                world.tcp_positions(), world.rotations, world.openings_m(), obstacles,
                min_points_between_fingers=0,
            )
            idx = idx[~coll.collides]
            rows.append(gs.subset(idx).transformed(poses[k]).to_graspnet_rows(object_id=k))
        valid_index.append(idx.astype(np.int32))
        point_labels.append(_point_labels(objects[k]["points_m"], gs, idx, label_radius_m))
    return {
        "valid_index": valid_index,
        "point_labels": point_labels,
        "grasp_rows": np.concatenate(rows) if rows else np.zeros((0, 17)),
    }


def grasp_set_from_record(obj: dict) -> GraspSet:
    """The stored label grasps of an object record (``grasp_*`` arrays, object frame)."""
    return GraspSet(
        obj["grasp_centers_m"], obj["grasp_rotations"], obj["grasp_widths_m"], obj["grasp_depths_m"],
        obj["grasp_quality"], obj["grasp_min_friction"], obj["grasp_point_index"], obj["grasp_physics_ok"],
    )


def _point_labels(points: np.ndarray, gs: GraspSet, valid: np.ndarray, radius: float) -> np.ndarray:
    """(N, 11) label of each surface point: the best valid grasp sampled within ``radius``."""
    labels = np.zeros((len(points), len(POINT_LABEL_FIELDS)), dtype=np.float32)
    labels[:, -1] = np.inf
    if len(valid) == 0:
        return labels
    # best (highest quality) grasp per anchor point first, then assign anchors to nearby points
    order = valid[np.argsort(-gs.quality[valid], kind="stable")]
    anchor_of = {}
    for g in order:
        anchor_of.setdefault(int(gs.point_index[g]), g)
    anchor_pts = points[list(anchor_of)]
    best = np.array(list(anchor_of.values()))
    dist, near = cKDTree(anchor_pts).query(points, k=1, distance_upper_bound=radius)
    hit = np.isfinite(dist)
    g = best[near[hit]]
    labels[hit, 0] = 1.0
    labels[hit, 1] = gs.quality[g]
    labels[hit, 2:5] = gs.rotations[g][:, :, 0]
    labels[hit, 5:8] = gs.rotations[g][:, :, 1]
    labels[hit, 8] = gs.depths_m[g]
    labels[hit, 9] = gs.widths_m[g]
    labels[hit, 10] = gs.min_friction[g]
    return labels
