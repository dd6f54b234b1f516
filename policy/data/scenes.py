"""One synthetic training scene: clutter on the cell's table, RGB-D views from two cameras, labels.

Scene kinds (:data:`SCENE_KINDS`), all in the pick cell of :mod:`zerograsp_env` (same table,
camera model and physics):

* ``cell``: the pick env's layout, objects dropped together over the pick area
  (:func:`zerograsp_env.clutter.drop_and_settle`);
* ``pile`` / ``packed``: the clutter-removal benchmark's scenes in its workspace cube
  (:func:`zerograsp_env.clutter_removal_scenes.generate_pile` / ``generate_packed``, objects at
  the scale they were labelled at).

One view per camera (:data:`CAMERAS`): ``cell`` (the pick env's camera) and ``side`` (GIGA's side
view, :func:`~zerograsp_env.clutter_removal_scenes.giga_side_camera`), each pose jittered; every
view stores clean depth and noisy depth (the stereo model for ``cell``, GIGA's dex noise for
``side``).

Labels (:func:`scene_grasp_labels`) reuse each object's executed tries
(:mod:`policy.data.executed_labels`): a try keeps its outcome where its hand, at the grasp and
at the pre-grasp, is clear of the table and of the other objects (``clear``), and fails in this
scene where it is not. From the clear tries, per surface point of every object (object frame,
:data:`POINT_LABEL_FIELDS`; a blocked try says nothing about its point, only about its approach,
which came from a rest pose the object is not in):

* ``graspness``: the kernel-weighted fraction of successful clear tries anchored near the point
  (Gaussian of ``graspness_sigma_m``), ``evidence`` the sum of the kernel weights (0 = no clear
  try near: unknown, not "bad");
* the best grasp near the point (anchors within ``best_radius_m``), chosen by the EXECUTED
  outcome: among the successful tries, the one whose neighbourhood (anchors within the kernel,
  approaches within ``best_approach_deg``) succeeds most often, the analytic quality breaking
  ties; ``best_score`` is that neighbourhood success rate (0 = no successful try near), and its
  quality, approach, closing, depth, width and friction fill the other columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from zerograsp_env.camera import (
    CameraConfig,
    CameraRenderer,
    DepthNoiseConfig,
    apply_depth_noise,
    apply_dex_noise,
    cam_to_world_opencv,
    look_at_xyaxes,
    transform_points,
)
from zerograsp_env.clutter import ClutterConfig, drop_and_settle
from zerograsp_env.clutter_removal_scenes import (
    ClutterRemovalWorkspace,
    PackedConfig,
    PileConfig,
    generate_packed,
    generate_pile,
    giga_side_camera,
    place_clutter_scene,
)
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.hand import check_grasps
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.scene import CAMERA_NAME, CellLayout
from zerograsp_env.simulation import CellSimulation

from .object_labels import GraspSet

__all__ = [
    "CAMERAS",
    "POINT_LABEL_FIELDS",
    "SCENE_KINDS",
    "SceneConfig",
    "grasp_set_from_record",
    "point_labels_from_trials",
    "render_scene",
    "scene_grasp_labels",
]

#: Columns of the per-point grasp label (N, 13) float32 of every object (module docstring).
POINT_LABEL_FIELDS = (
    "graspness", "evidence", "best_score", "quality", "approach_x", "approach_y", "approach_z",
    "closing_x", "closing_y", "closing_z", "depth_m", "width_m", "min_friction",
)
#: Scene kinds; scene ``i`` of a split has kind ``kinds[i % len(kinds)]``.
SCENE_KINDS = ("cell", "pile", "packed")
#: Cameras; one view each.
CAMERAS = ("cell", "side")
#: Distance of the pre-grasp behind the grasp along the approach [m] (the hand's protocol).
_PREGRASP_M = 0.05


@dataclass(frozen=True)
class SceneConfig:
    """How scenes are made and labelled.

    Attributes:
        kinds: Scene kinds (:data:`SCENE_KINDS`), used round-robin over the scene index.
        objects_range: Inclusive (min, max) objects drawn per scene (the pile draws with
            replacement from them, the packed scene places at most that many).
        cameras: Cameras (:data:`CAMERAS`), one view each.
        camera_position_jitter_m: Std of the camera position jitter per axis [m].
        camera_target_jitter_m: Std of the look-at point jitter per axis [m].
        width, height: Image size of the cell camera [px] (the side camera is GIGA's 640 x 480).
        pick_half_size_m: Half extents of the cell scenes' drop area (larger than the env's).
        graspness_sigma_m: Std of the Gaussian kernel of graspness and of a try's neighbourhood [m].
        best_radius_m: A point's best grasp is anchored within this distance [m].
        best_approach_deg: Tries with approaches within this angle count as one neighbourhood.
        depth_noise: Stereo-like noise of the cell camera's noisy depth.
    """

    kinds: tuple[str, ...] = SCENE_KINDS
    objects_range: tuple[int, int] = (3, 7)
    cameras: tuple[str, ...] = CAMERAS
    camera_position_jitter_m: float = 0.04
    camera_target_jitter_m: float = 0.03
    width: int = 640
    height: int = 480
    pick_half_size_m: tuple[float, float] = (0.14, 0.17)
    graspness_sigma_m: float = 0.01
    best_radius_m: float = 0.015
    best_approach_deg: float = 45.0
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)

    def __post_init__(self) -> None:
        for name, valid in (("kinds", SCENE_KINDS), ("cameras", CAMERAS)):
            values = getattr(self, name)
            if not values or any(v not in valid for v in values):
                raise ZeroGraspError(f"{name} must be a non-empty subset of {list(valid)}, got {list(values)}")
        lo, hi = self.objects_range
        if not 1 <= lo <= hi:
            raise ZeroGraspError(f"objects_range must satisfy 1 <= min <= max, got {(lo, hi)}")

    @property
    def views(self) -> int:
        """Views per scene (one per camera)."""
        return len(self.cameras)


def render_scene(assets: list[ObjectAsset], config: SceneConfig, rng: np.random.Generator, kind: str = "cell") -> dict:
    """Build a scene of ``kind`` from ``assets``, let it settle and render one view per camera.

    Returns:
        A dict with ``object_ids`` (n,) names of the objects in the scene (a pile may hold an
        asset twice, ``name#2``; its id is the name before ``#``), ``poses`` (n, 4, 4)
        ``T_world_object``, ``placed`` (n,) bool (False: removed, not in the scene), and per view
        ``views[v]`` = {camera (name), rgb (H, W, 3) uint8, depth (H, W) float32 m, depth_noisy,
        segmentation (H, W) uint8 labels 0..n, intrinsics (3, 3), cam_to_world (4, 4) OpenCV
        axes, visible_fraction (n,) visible / unoccluded mask pixels}.
    """
    if kind not in SCENE_KINDS:
        raise ZeroGraspError(f"unknown scene kind {kind!r}; valid: {list(SCENE_KINDS)}")
    cell_camera = CameraConfig(width=config.width, height=config.height, focal_px=615.0 * config.width / 640.0)
    layout = CellLayout(pick_half_size_m=config.pick_half_size_m, camera=cell_camera)
    workspace = ClutterRemovalWorkspace()
    if kind == "cell":
        sim = CellSimulation(layout, assets)
        removed = set(drop_and_settle(sim, rng, ClutterConfig()))
    else:
        n = len(assets)
        if kind == "pile":
            scene = generate_pile(assets, rng, workspace, layout, PileConfig(num_objects=n, scale_range=(1.0, 1.0)))
        else:
            scene = generate_packed(assets, rng, workspace, layout, PackedConfig(num_objects=n, scale_range=(1.0, 1.0)))
        if scene.num_objects == 0:
            raise ZeroGraspError(f"the {kind} scene kept none of its {n} objects")
        sim = CellSimulation(layout, list(scene.assets))
        place_clutter_scene(sim, scene)
        removed = set()
    cameras = {"cell": cell_camera, "side": giga_side_camera(workspace)}
    views = _render_views(sim, removed, [cameras[c] for c in config.cameras], config, rng)
    for view, name in zip(views, config.cameras):
        view["camera"] = np.array(name)
        view["depth_noisy"] = (
            apply_depth_noise(view["depth"], cameras[name].focal_px, rng, config.depth_noise)
            if name == "cell" else apply_dex_noise(view["depth"], rng)
        )
    n = sim.num_objects
    return {
        "object_ids": [a.name.split("#")[0] for a in sim.objects],
        "poses": np.stack([sim.object_pose(i) for i in range(n)]),
        "placed": np.array([i not in removed for i in range(n)]),
        "views": views,
    }


def _render_views(sim: CellSimulation, removed: set[int], cameras: list[CameraConfig], config: SceneConfig,
                  rng: np.random.Generator) -> list[dict]:
    """One jittered view per camera config (the model's camera is moved and its fovy set)."""
    m, d = sim.model, sim.data
    cam_id = m.camera(CAMERA_NAME).id
    n = sim.num_objects
    visual_geoms = np.array([m.geom(f"object_{i}_visual").id for i in range(n)])
    views = []
    renderers: dict[tuple[int, int], CameraRenderer] = {}  # one OpenGL context per image size
    try:
        for camera in cameras:
            size = (camera.width, camera.height)
            if size not in renderers:
                renderers[size] = CameraRenderer(m, CAMERA_NAME, camera)
            renderer = renderers[size]
            pos = np.asarray(camera.position_world_m) + rng.normal(0, config.camera_position_jitter_m, 3)
            target = np.asarray(camera.target_world_m) + rng.normal(0, config.camera_target_jitter_m, 3)
            xy = look_at_xyaxes(pos, target)
            rot = np.stack([xy[:3], xy[3:], np.cross(xy[:3], xy[3:])], axis=1)
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, rot.reshape(-1))
            m.cam_pos[cam_id], m.cam_quat[cam_id] = pos, quat
            m.cam_fovy[cam_id] = math.degrees(2.0 * math.atan(0.5 * camera.height / camera.focal_px))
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
                full[i] = (sim.geom_to_object[renderer.render_geom_ids(d)] == i).sum()
            m.geom_group[visual_geoms] = groups
            views.append({
                "rgb": rgb,
                "depth": depth,
                "segmentation": labels,
                "intrinsics": camera.intrinsics(),
                "cam_to_world": cam_to_world_opencv(m, d, CAMERA_NAME),
                "visible_fraction": np.where(full > 0, visible / np.maximum(full, 1), 0.0),
            })
    finally:
        for r in renderers.values():
            r.close()
    return views


def scene_grasp_labels(poses: np.ndarray, placed: np.ndarray, objects: list[dict], config: SceneConfig = SceneConfig()) -> dict:
    """Scene-level grasp labels from each object's executed tries.

    Args:
        poses: (n, 4, 4) ``T_world_object``.
        placed: (n,) objects present in the scene.
        objects: Per object its record (:mod:`policy.data.object_store`: ``points_m``,
            ``normals``, ``grasp_*`` arrays of the tries, object frame).
        config: Kernel and neighbourhood sizes.

    Returns:
        ``clear[k]`` (Gk,) bool: try k's hand is clear of the table and the other objects at the
        grasp and the pre-grasp; ``valid_index[k]`` indices of the tries that succeeded AND are
        clear (the scene's positives); ``point_labels[k]`` (N, 13) float32
        (:data:`POINT_LABEL_FIELDS`, object frame); ``grasp_rows`` (G, 17) GraspNet rows of every
        positive in the world frame, the object index in the last column.
    """
    n = len(objects)
    # Obstacles: every 4th surface point (~3 mm apart on a 10 cm object, below the 10 mm
    # finger thickness) keeps the test 4x cheaper.
    world_pts = [transform_points(objects[k]["points_m"][::4], poses[k]) for k in range(n)]
    clear_all, valid_index, point_labels, rows = [], [], [], []
    for k in range(n):
        gs = grasp_set_from_record(objects[k])
        clear = np.zeros(len(gs), dtype=bool)
        if placed[k] and len(gs):
            world = gs.transformed(poses[k])
            others = [world_pts[j] for j in range(n) if j != k and placed[j]]
            obstacles = np.concatenate(others) if others else np.zeros((0, 3))
            tcp, R, opening = world.tcp_positions(), world.rotations, world.openings_m()
            clear = np.ones(len(gs), dtype=bool)
            for back in (0.0, _PREGRASP_M):
                clear &= ~check_grasps(tcp - back * R[:, :, 0], R, opening, obstacles,
                                       min_points_between_fingers=0).collides
        idx = np.nonzero(clear & (gs.physics_ok == 1))[0].astype(np.int32)
        if len(idx):
            rows.append(gs.subset(idx).transformed(poses[k]).to_graspnet_rows(object_id=k))
        clear_all.append(clear)
        valid_index.append(idx)
        # graspness counts the clear tries only: a try blocked here says nothing about its point
        # (its approach came from a rest pose the object is not in), only about that approach
        point_labels.append(point_labels_from_trials(objects[k]["points_m"], gs.subset(clear), gs.physics_ok[clear] == 1,
                                                     config))
    return {
        "clear": clear_all,
        "valid_index": valid_index,
        "point_labels": point_labels,
        "grasp_rows": np.concatenate(rows) if rows else np.zeros((0, 17)),
    }


def grasp_set_from_record(obj: dict) -> GraspSet:
    """The executed tries of an object record (``grasp_*`` arrays, object frame)."""
    return GraspSet(
        obj["grasp_centers_m"], obj["grasp_rotations"], obj["grasp_widths_m"], obj["grasp_depths_m"],
        obj["grasp_quality"], obj["grasp_min_friction"], obj["grasp_point_index"], obj["grasp_physics_ok"],
    )


def point_labels_from_trials(points_m: np.ndarray, tries: GraspSet, success: np.ndarray,
                             config: SceneConfig = SceneConfig()) -> np.ndarray:
    """(N, 13) float32 per-point labels (:data:`POINT_LABEL_FIELDS`) from executed tries.

    Args:
        points_m: (N, 3) surface points [m] (the tries' frame).
        tries: The G tries; their grasp points ``centers_m`` are the anchors.
        success: (G,) bool outcome of each try in this scene.
        config: ``graspness_sigma_m``, ``best_radius_m``, ``best_approach_deg``.
    """
    points = np.asarray(points_m, dtype=np.float64)
    labels = np.zeros((len(points), len(POINT_LABEL_FIELDS)), dtype=np.float32)
    labels[:, -1] = np.inf
    if len(tries) == 0:
        return labels
    s = np.asarray(success, dtype=np.float64)
    anchors = tries.centers_m
    inv = 1.0 / (2.0 * config.graspness_sigma_m**2)
    cutoff = 3.0 * config.graspness_sigma_m
    d2 = np.sum((points[:, None, :] - anchors[None, :, :]) ** 2, axis=2)  # (N, G)
    w = np.where(d2 <= cutoff**2, np.exp(-d2 * inv), 0.0)
    evidence = w.sum(1)
    labels[:, 0] = np.where(evidence > 0, (w @ s) / np.maximum(evidence, 1e-12), 0.0)
    labels[:, 1] = evidence
    # each try's neighbourhood success rate: nearby anchors with similar approaches
    x = tries.rotations[:, :, 0]
    a2 = np.sum((anchors[:, None, :] - anchors[None, :, :]) ** 2, axis=2)
    similar = (x @ x.T) >= math.cos(math.radians(config.best_approach_deg))
    wn = np.where((a2 <= cutoff**2) & similar, np.exp(-a2 * inv), 0.0)
    robustness = (wn @ s) / wn.sum(1)  # the try itself is always in its neighbourhood
    score = np.where(s > 0, robustness + 1e-3 * tries.quality, -np.inf)  # (G,)
    near = d2 <= config.best_radius_m**2
    cand = np.where(near, score[None, :], -np.inf)
    best = np.argmax(cand, axis=1)
    has = np.isfinite(cand[np.arange(len(points)), best])
    g = best[has]
    labels[has, 2] = robustness[g]
    labels[has, 3] = tries.quality[g]
    labels[has, 4:7] = tries.rotations[g][:, :, 0]
    labels[has, 7:10] = tries.rotations[g][:, :, 1]
    labels[has, 10] = tries.depths_m[g]
    labels[has, 11] = tries.widths_m[g]
    labels[has, 12] = tries.min_friction[g]
    return labels
