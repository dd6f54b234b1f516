"""The pick cell: table, pick area, drop bin, lights, RGB-D camera, robot and objects.

World frame: origin at the robot base (``panda_link0``), z up, table top at z = 0.
The cell is assembled with :class:`mujoco.MjSpec` around the robot-only model of
:mod:`zerograsp_env.robot`; objects are free bodies added programmatically, each with one
visual mesh (group 2, no contacts) and its convex hulls as collision geoms (group 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from .camera import CameraConfig, look_at_xyaxes
from .objects import ObjectAsset
from .robot import ROBOT_COLLISION_GROUP, VISUAL_GROUP, build_robot_spec

__all__ = ["CellLayout", "build_cell_spec", "object_body_name", "CAMERA_NAME", "TABLE_GEOM"]

CAMERA_NAME = "rgbd"
TABLE_GEOM = "table"


@dataclass(frozen=True)
class CellLayout:
    """Geometry of the cell [m], world frame.

    Attributes:
        pick_center_m: (x, y) centre of the pick area on the table.
        pick_half_size_m: (x, y) half extents of the pick area where objects are dropped.
        bin_center_m: (x, y) centre of the drop bin floor (outside the camera's pick area).
        bin_inner_half_size_m: (x, y) half extents of the bin's inner floor.
        bin_wall_height_m: Height of the bin walls above the table.
        table_half_size_m: (x, y) half extents of the table top.
        table_center_m: (x, y) centre of the table top.
        camera: The RGB-D camera.
    """

    pick_center_m: tuple[float, float] = (0.52, 0.0)
    pick_half_size_m: tuple[float, float] = (0.11, 0.14)
    bin_center_m: tuple[float, float] = (0.2, 0.52)
    bin_inner_half_size_m: tuple[float, float] = (0.12, 0.1)
    bin_wall_height_m: float = 0.08
    table_half_size_m: tuple[float, float] = (0.75, 0.8)
    table_center_m: tuple[float, float] = (0.35, 0.0)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def in_bin(self, position_world_m: np.ndarray) -> bool:
        """Whether a point lies inside the bin volume (inner floor rectangle, below the rim)."""
        p = np.asarray(position_world_m)
        d = np.abs(p[:2] - np.asarray(self.bin_center_m))
        return bool(np.all(d <= self.bin_inner_half_size_m) and -0.01 <= p[2] <= self.bin_wall_height_m + 0.05)

    def near_pick_area(self, position_world_m: np.ndarray, margin_m: float = 0.08) -> bool:
        """Whether a point lies over the pick area grown by ``margin_m`` (still in reach and view)."""
        p = np.asarray(position_world_m)
        d = np.abs(p[:2] - np.asarray(self.pick_center_m))
        return bool(np.all(d <= np.asarray(self.pick_half_size_m) + margin_m))

    def on_table(self, position_world_m: np.ndarray) -> bool:
        """Whether a point lies above the table top (not fallen off)."""
        p = np.asarray(position_world_m)
        d = np.abs(p[:2] - np.asarray(self.table_center_m))
        return bool(np.all(d <= self.table_half_size_m) and p[2] > -0.02)


def object_body_name(index: int) -> str:
    """Name of the MuJoCo body of object ``index`` (0-based)."""
    return f"object_{index}"


def build_cell_spec(
    layout: CellLayout, objects: list[ObjectAsset], robot_spec: mujoco.MjSpec | None = None
) -> mujoco.MjSpec:
    """Build the whole cell around the robot.

    Args:
        layout: Cell geometry.
        objects: Assets to add as free bodies ``object_0 .. object_{N-1}``, initially parked
            below the table (the env drops them into the pick area).
        robot_spec: The robot to build the cell around: default the arm
            (:func:`~zerograsp_env.robot.build_robot_spec`); the free-floating hand passes
            :func:`~zerograsp_env.hand_robot.build_floating_hand_spec`.

    Returns:
        The uncompiled spec.
    """
    spec = build_robot_spec() if robot_spec is None else robot_spec
    spec.modelname = "zerograsp_cell"
    spec.visual.global_.offwidth = max(layout.camera.width, 640)
    spec.visual.global_.offheight = max(layout.camera.height, 480)
    spec.visual.quality.shadowsize = 0  # shadows cost 5x in llvmpipe (REFERENCE.md)
    spec.visual.quality.offsamples = 0
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.stat.extent = 1.5
    spec.stat.center = [0.4, 0.0, 0.2]

    world = spec.worldbody
    world.add_light(name="top", pos=[0.5, 0.0, 1.5], dir=[0, 0, -1], diffuse=[0.45, 0.45, 0.45])
    world.add_light(name="side", pos=[1.2, -0.8, 1.0], dir=[-0.6, 0.6, -0.6], diffuse=[0.3, 0.3, 0.3])

    tx, ty = layout.table_center_m
    hx, hy = layout.table_half_size_m
    spec.add_material(name="table_mat", rgba=[0.55, 0.45, 0.35, 1.0])
    world.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, 0.025],
        pos=[tx, ty, -0.025],
        material="table_mat",
        condim=6,  # rolling friction stops spheres and cylinders
        friction=[1.0, 0.005, 0.0005],
    )
    px, py = layout.pick_center_m
    ax, ay = layout.pick_half_size_m
    world.add_geom(  # thin visual marker of the pick area
        name="pick_area",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[ax, ay, 0.0005],
        pos=[px, py, 0.0005],
        rgba=[0.62, 0.6, 0.56, 1.0],
        contype=0,
        conaffinity=0,
        group=VISUAL_GROUP,
    )
    _add_bin(spec, layout)
    if robot_spec is None:  # the arm's base stands on the table
        spec.add_exclude(bodyname1="world", bodyname2="panda_link0")

    cam = layout.camera
    xyaxes = look_at_xyaxes(np.array(cam.position_world_m), np.array(cam.target_world_m))
    rot = np.stack([xyaxes[:3], xyaxes[3:], np.cross(xyaxes[:3], xyaxes[3:])], axis=1)
    cam_quat = np.zeros(4)
    mujoco.mju_mat2Quat(cam_quat, rot.reshape(-1))
    world.add_camera(
        name=CAMERA_NAME,
        pos=list(cam.position_world_m),
        quat=cam_quat,
        fovy=cam.fovy_deg,
        resolution=[cam.width, cam.height],
    )

    for i, asset in enumerate(objects):
        _add_object(spec, i, asset)
    return spec


def _add_bin(spec: mujoco.MjSpec, layout: CellLayout) -> None:
    bx, by = layout.bin_center_m
    ix, iy = layout.bin_inner_half_size_m
    h, t = layout.bin_wall_height_m, 0.01
    body = spec.worldbody.add_body(name="bin", pos=[bx, by, 0.0])
    rgba = [0.25, 0.35, 0.6, 1.0]
    box = mujoco.mjtGeom.mjGEOM_BOX
    body.add_geom(name="bin_floor", type=box, size=[ix + t, iy + t, t / 2], pos=[0, 0, t / 2], rgba=rgba)
    for sx in (-1, 1):
        body.add_geom(type=box, size=[t / 2, iy + t, h / 2], pos=[sx * (ix + t / 2), 0, h / 2], rgba=rgba)
    for sy in (-1, 1):
        body.add_geom(type=box, size=[ix + t, t / 2, h / 2], pos=[0, sy * (iy + t / 2), h / 2], rgba=rgba)


def _add_object(spec: mujoco.MjSpec, index: int, asset: ObjectAsset) -> None:
    name = object_body_name(index)
    body = spec.worldbody.add_body(name=name, pos=[10.0 + index, 0.0, -1.0])
    body.add_freejoint(name=f"{name}_joint")
    # Inertia from the true (watertight) surface and density, not from overlapping hulls.
    eigvals, eigvecs = np.linalg.eigh(asset.inertia_kg_m2)
    if np.linalg.det(eigvecs) < 0:
        eigvecs[:, 0] *= -1
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, eigvecs.reshape(-1))
    body.explicitinertial = True
    body.mass = asset.mass_kg
    body.ipos = [0.0, 0.0, 0.0]
    body.iquat = quat
    body.inertia = np.maximum(eigvals, 1e-9)
    visual = spec.add_mesh(name=f"{name}_visual")
    visual.uservert = asset.vertices_m.astype(np.float32).reshape(-1)
    visual.userface = asset.faces.astype(np.int32).reshape(-1)
    body.add_geom(
        name=f"{name}_visual",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=f"{name}_visual",
        rgba=list(asset.rgba),
        contype=0,
        conaffinity=0,
        group=VISUAL_GROUP,
        density=0.0,
    )
    for k, hull in enumerate(asset.hulls_m):
        mesh = spec.add_mesh(name=f"{name}_hull_{k}")
        mesh.uservert = hull.astype(np.float32).reshape(-1)
        body.add_geom(
            name=f"{name}_hull_{k}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"{name}_hull_{k}",
            group=ROBOT_COLLISION_GROUP,
            rgba=[0.8, 0.3, 0.3, 0.5],
            friction=[asset.friction, 0.01, 0.0005],  # sliding from the asset (URDF; default 1.0)
            condim=4,
            density=0.0,
        )
