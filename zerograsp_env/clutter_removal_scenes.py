"""Building blocks of the VGN / GIGA clutter-removal benchmark in this cell: scenes and camera.

The benchmark (Breyer et al., VGN, CoRL 2020; Jiang et al., GIGA, RSS 2021; the facts are in
``../shared/REFERENCE.md``, "Clutter-removal benchmark") works in a 0.30 m workspace cube standing
on the table. This module provides, as plain functions:

* :class:`ClutterRemovalWorkspace`: where that cube sits in the cell, and world <-> workspace
  conversions (the workspace frame has the world's axes; only its origin differs).
* :func:`generate_pile` and :func:`generate_packed`: the two scene types, simulated in the real
  cell model (:func:`~zerograsp_env.scene.build_cell_spec`: table, robot at ``home``, objects)
  plus, for the pile, an open box of four walls on a mocap body that is parked 5 m below the
  table (contacts off) once the objects have settled. Each returns a :class:`ClutterScene`: the
  scaled assets that stay in the scene, their resting poses in the world frame and what was
  removed. :func:`place_clutter_scene` puts such a scene into a
  :class:`~zerograsp_env.simulation.CellSimulation` built from ``scene.assets``.
* :func:`scale_object_asset`: a scaled copy of an :class:`~zerograsp_env.objects.ObjectAsset`
  (vertices and hulls x f, mass x f^3, inertia x f^5), as PyBullet's ``globalScaling``.
* :func:`giga_side_camera`: GIGA's single side view as a :class:`~zerograsp_env.camera.CameraConfig`
  (the "dex" depth noise is :func:`~zerograsp_env.camera.apply_dex_noise`).

Everything is deterministic per ``rng`` seed: all random draws happen first, in a fixed order,
and the MuJoCo simulation itself is deterministic.

Differences from the PyBullet originals (kept small on purpose):

* Objects are placed by their centre of mass (the object frame of an ``ObjectAsset``), not by
  the URDF link origin; "upright" means the object frame's z axis (the mesh's own z) is vertical.
* The packed scene lowers an object until its lowest hull vertex is 2 mm above the table (the
  original uses half the world AABB height above the table, plus 2 mm, for the link origin).
* "Touching" is MuJoCo contacts (penetration >= 0) with another object right after placement.
* Rest = every object in the scene below 0.01 m/s linear speed (as VGN's ``tol``) and below
  0.5 rad/s angular speed; timeouts as in the protocol (1 s per pile drop, 1 s per packed
  placement; 2 s for the final wait, repeated while objects are being removed).
* Candidates are drawn from the caller's object list (the pile draws ``num_objects`` with
  replacement, the packed scene one per try), so every try of the packed scene is pre-drawn and
  exists in the generation model as a parked body.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from .camera import CameraConfig
from .errors import PhysicsError, ZeroGraspError
from .objects import ObjectAsset, _frozen
from .robot import ROBOT_COLLISION_GROUP
from .scene import CellLayout, build_cell_spec, object_body_name
from .simulation import CellSimulation

__all__ = [
    "ClutterRemovalWorkspace",
    "PileConfig",
    "PackedConfig",
    "RemovedObject",
    "ClutterScene",
    "ClutterGenerationSim",
    "scale_object_asset",
    "generate_pile",
    "generate_packed",
    "place_clutter_scene",
    "giga_side_camera",
    "GIGA_SIDE_AZIMUTH_RAD",
]

#: Name of the pile's box body (mocap) in the generation model.
BOX_BODY = "clutter_box"
#: Where the box goes once the pile has settled: far below the table (contacts also switched off).
BOX_PARK_POSITION_M = np.array([0.0, 0.0, -5.0])
_PARK_M = np.array([20.0, 5.0, 5.0])  # parked (inactive) objects, x offset by the body index


@dataclass(frozen=True)
class ClutterRemovalWorkspace:
    """The benchmark's workspace cube in the cell.

    Attributes:
        origin_world_m: (x, y, z) of the cube's lower corner in the world frame [m]. Default
            (0.37, -0.15, -0.05): the cube spans x 0.37..0.67, y -0.15..0.15 (centred on the
            pick area at (0.52, 0)) and z -0.05..0.25, so the table top (world z = 0) lies one
            finger depth (0.05 m) above the cube's floor, as in VGN / GIGA (their table plane
            is at z = finger depth of the workspace; GIGA's camera target, 0.10 m up the cube,
            is then 5 cm above the table). Its axes are the world's.
        size_m: Edge length of the cube [m] (6 x the Panda finger depth of 0.05 m).
    """

    origin_world_m: tuple[float, float, float] = (0.37, -0.15, -0.05)
    size_m: float = 0.30

    @property
    def origin(self) -> np.ndarray:
        """(3,) ``origin_world_m`` as an array [m]."""
        return np.asarray(self.origin_world_m, dtype=float)

    @property
    def table_height_m(self) -> float:
        """Height of the table top in the workspace frame [m] (0.05 by default)."""
        return 0.0 - float(self.origin_world_m[2])

    @property
    def T_world_workspace(self) -> np.ndarray:
        """(4, 4) pose of the workspace frame in the world (identity rotation)."""
        T = np.eye(4)
        T[:3, 3] = self.origin
        return T

    def to_world(self, points_workspace_m: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the workspace frame -> world frame [m]."""
        return np.asarray(points_workspace_m, dtype=float) + self.origin

    def to_workspace(self, points_world_m: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the world frame -> workspace frame [m]."""
        return np.asarray(points_world_m, dtype=float) - self.origin

    def pose_to_workspace(self, T_world_x: np.ndarray) -> np.ndarray:
        """(4, 4) pose in the world -> the same pose in the workspace frame."""
        T = np.array(T_world_x, dtype=float, copy=True)
        T[:3, 3] -= self.origin
        return T

    def contains(self, point_world_m: np.ndarray, margin_m: float = 0.0) -> bool:
        """Whether a world point lies in the cube (grown by ``margin_m`` on every side)."""
        p = self.to_workspace(point_world_m)
        return bool(np.all(p >= -margin_m) and np.all(p <= self.size_m + margin_m))


@dataclass(frozen=True)
class PileConfig:
    """The pile scene (VGN / GIGA ``generate_pile_scene``).

    Attributes:
        num_objects: Objects dropped.
        drop_height_m: Height of each object's centre of mass above the table at release [m].
        xy_range_fraction: Drop x, y uniform in this fraction of the workspace size (1/3, 2/3).
        scale_range: Each object's scale factor, uniform in this range.
        box_inner_side_m: Inner side of the square box the objects are dropped into [m]: VGN's
            0.2 m box at scale 1.3 (placed at (0.02, 0.02) of the workspace, i.e. centred).
        box_wall_height_m: Height of the box walls [m].
        box_wall_thickness_m: Thickness of the box walls [m].
        settle_timeout_s: Each drop settles until rest or this simulated time [s].
        final_timeout_s: After the box is removed, settle this long at most, per removal round [s].
    """

    num_objects: int = 5
    drop_height_m: float = 0.2
    xy_range_fraction: tuple[float, float] = (1.0 / 3.0, 2.0 / 3.0)
    scale_range: tuple[float, float] = (0.8, 1.0)
    box_inner_side_m: float = 0.26
    box_wall_height_m: float = 0.13
    box_wall_thickness_m: float = 0.01
    settle_timeout_s: float = 1.0
    final_timeout_s: float = 2.0


@dataclass(frozen=True)
class PackedConfig:
    """The packed scene (VGN / GIGA ``generate_packed_scene``).

    Attributes:
        num_objects: Objects wanted; a scene may end with fewer (``max_tries``).
        max_tries: Placement tries at most.
        xy_range_m: Placement x, y uniform in this range of the workspace frame [m].
        scale_range: Each object's scale factor, uniform in this range.
        clearance_m: Gap between the object's lowest point and the table at placement [m].
        settle_timeout_s: Each placement settles until rest or this simulated time [s].
    """

    num_objects: int = 5
    max_tries: int = 12
    xy_range_m: tuple[float, float] = (0.08, 0.22)
    scale_range: tuple[float, float] = (0.7, 0.9)
    clearance_m: float = 0.002
    settle_timeout_s: float = 1.0


@dataclass(frozen=True)
class RemovedObject:
    """An object taken out during generation.

    Attributes:
        name: Asset name (with its ``#k`` suffix if drawn more than once).
        scale: Its scale factor.
        reason: ``"outside_workspace"`` (its centre of mass left the cube) or ``"touching"``
            (packed: it touched another object when placed).
    """

    name: str
    scale: float
    reason: str


@dataclass(frozen=True, eq=False)
class ClutterScene:
    """A generated scene: what stays on the table, at rest.

    Attributes:
        kind: ``"pile"`` or ``"packed"``.
        assets: The scaled assets in the scene, in placement order (build the env's
            :class:`~zerograsp_env.simulation.CellSimulation` from them).
        scales: Scale factor of each asset.
        poses_world: (4, 4) ``T_world_object`` of each asset at rest (object frame = centre of mass).
        removed: Objects taken out, in the order they were removed.
        tries: Objects dropped / placement tries used.
        generation_sim: The generation model in its final state (box parked, removed objects
            parked), for inspection; not needed to use the scene.
    """

    kind: str
    assets: tuple[ObjectAsset, ...]
    scales: tuple[float, ...]
    poses_world: tuple[np.ndarray, ...]
    removed: tuple[RemovedObject, ...]
    tries: int
    generation_sim: ClutterGenerationSim | None = field(default=None, repr=False)

    @property
    def num_objects(self) -> int:
        return len(self.assets)

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.assets]


# --------------------------------------------------------------------------------------------
# Assets


def scale_object_asset(asset: ObjectAsset, factor: float) -> ObjectAsset:
    """A copy of ``asset`` uniformly scaled by ``factor`` about its centre of mass.

    Vertices and convex hulls are scaled by ``factor``; the density stays, so the mass scales
    by ``factor**3`` and the inertia by ``factor**5``. Name, colour, source and friction are kept.
    """
    f = float(factor)
    if not f > 0.0:
        raise ZeroGraspError(f"scale factor must be positive, got {factor!r}")
    return dataclasses.replace(
        asset,
        vertices_m=_frozen(asset.vertices_m * f, np.float64),
        hulls_m=tuple(_frozen(h * f, np.float64) for h in asset.hulls_m),
        mass_kg=float(asset.mass_kg) * f**3,
        inertia_kg_m2=_frozen(asset.inertia_kg_m2 * f**5, np.float64),
    )


def _unique_names(assets: list[ObjectAsset]) -> list[ObjectAsset]:
    seen: dict[str, int] = {}
    out = []
    for a in assets:
        k = seen.get(a.name, 0) + 1
        seen[a.name] = k
        out.append(a if k == 1 else dataclasses.replace(a, name=f"{a.name}#{k}"))
    return out


def _lowest_point(asset: ObjectAsset, rotation: np.ndarray) -> float:
    """Lowest z [m] of the asset's collision hulls rotated by ``rotation`` (about its COM)."""
    return float(min((h @ rotation.T)[:, 2].min() for h in asset.hulls_m))


# --------------------------------------------------------------------------------------------
# Generation model


class ClutterGenerationSim:
    """The cell (table, robot at ``home``, objects) plus the pile's box, for scene generation.

    Objects start inactive: parked far away, without contacts or gravity. :meth:`activate`
    puts one into the scene, :meth:`deactivate` takes it out again.

    Args:
        layout: Cell geometry.
        assets: All objects that may be placed (already scaled).
        workspace: The workspace cube (the box is centred on it).
        box: Pile box walls (inner side, wall height, thickness) [m], or None for no box.
    """

    def __init__(
        self,
        layout: CellLayout,
        assets: Sequence[ObjectAsset],
        workspace: ClutterRemovalWorkspace,
        box: tuple[float, float, float] | None = None,
    ):
        self.layout = layout
        self.assets = list(assets)
        self.workspace = workspace
        spec = build_cell_spec(layout, self.assets)
        if box is not None:
            _add_box(spec, workspace, *box)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        key = m.key("home")
        mujoco.mj_resetDataKeyframe(m, self.data, key.id)
        self.data.ctrl[:] = key.ctrl
        self.body_ids, self.qpos_adr, self.qvel_adr, self.geom_ids = [], [], [], []
        self.geom_to_object = np.full(m.ngeom, -1, dtype=np.int32)
        for i in range(len(self.assets)):
            name = object_body_name(i)
            body = m.body(name).id
            jnt = m.joint(f"{name}_joint").id
            geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_contype[g] != 0])
            self.body_ids.append(body)
            self.qpos_adr.append(int(m.jnt_qposadr[jnt]))
            self.qvel_adr.append(int(m.jnt_dofadr[jnt]))
            self.geom_ids.append(geoms)
            self.geom_to_object[geoms] = i
        self._contype = m.geom_contype.copy()
        self._conaffinity = m.geom_conaffinity.copy()
        self.active: set[int] = set()
        self.box_body = m.body(BOX_BODY).id if box is not None else -1
        self.box_geoms = np.flatnonzero(m.geom_bodyid == self.box_body) if box is not None else np.zeros(0, int)
        for i in range(len(self.assets)):
            self.deactivate(i)

    # ---------------------------------------------------------------- objects
    def set_pose(self, i: int, position_m: np.ndarray, rotation: np.ndarray) -> None:
        """Teleport object ``i`` (COM at ``position_m``, orientation matrix ``rotation``), at rest."""
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.asarray(rotation, float).reshape(-1))
        a = self.qpos_adr[i]
        self.data.qpos[a : a + 3] = position_m
        self.data.qpos[a + 3 : a + 7] = q
        self.data.qvel[self.qvel_adr[i] : self.qvel_adr[i] + 6] = 0.0

    def pose(self, i: int) -> np.ndarray:
        """(4, 4) ``T_world_object`` of object ``i``."""
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self.body_ids[i]].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self.body_ids[i]]
        return T

    def activate(self, i: int, position_m: np.ndarray, rotation: np.ndarray) -> None:
        """Put object ``i`` into the scene at a pose (contacts and gravity on)."""
        g = self.geom_ids[i]
        self.model.geom_contype[g] = self._contype[g]
        self.model.geom_conaffinity[g] = self._conaffinity[g]
        self.model.body_gravcomp[self.body_ids[i]] = 0.0
        self.set_pose(i, position_m, rotation)
        self.active.add(i)
        mujoco.mj_forward(self.model, self.data)

    def deactivate(self, i: int) -> None:
        """Take object ``i`` out: parked far away, no contacts, no gravity."""
        g = self.geom_ids[i]
        self.model.geom_contype[g] = 0
        self.model.geom_conaffinity[g] = 0
        self.model.body_gravcomp[self.body_ids[i]] = 1.0
        self.set_pose(i, _PARK_M + [i, 0.0, 0.0], np.eye(3))
        self.active.discard(i)
        mujoco.mj_forward(self.model, self.data)

    def touching_objects(self, i: int) -> set[int]:
        """Other objects in contact with object ``i`` now."""
        out = set()
        for c in self.data.contact[: self.data.ncon]:
            a, b = self.geom_to_object[c.geom1], self.geom_to_object[c.geom2]
            if a == i and b >= 0 and b != i:
                out.add(int(b))
            elif b == i and a >= 0 and a != i:
                out.add(int(a))
        return out

    def box_contacts(self) -> int:
        """Number of current contacts involving a box wall."""
        box = set(self.box_geoms.tolist())
        return sum(1 for c in self.data.contact[: self.data.ncon] if c.geom1 in box or c.geom2 in box)

    def park_box(self) -> None:
        """Remove the box: its walls lose their contacts and the body goes 5 m below the table."""
        if self.box_body < 0:
            return
        self.model.geom_contype[self.box_geoms] = 0
        self.model.geom_conaffinity[self.box_geoms] = 0
        self.data.mocap_pos[self.model.body_mocapid[self.box_body]] = BOX_PARK_POSITION_M
        mujoco.mj_forward(self.model, self.data)

    # ---------------------------------------------------------------- physics
    def at_rest(self, linear_m_s: float = 0.01, angular_rad_s: float = 0.5) -> bool:
        """Whether every active object moves slower than both thresholds."""
        for i in self.active:
            v = self.data.qvel[self.qvel_adr[i] : self.qvel_adr[i] + 6]
            if np.linalg.norm(v[:3]) >= linear_m_s or np.linalg.norm(v[3:]) >= angular_rad_s:
                return False
        return True

    def settle(self, timeout_s: float, check_every: int = 10) -> float:
        """Step until every active object is at rest, or ``timeout_s``; returns the time taken [s]."""
        dt = self.model.opt.timestep
        steps = int(round(timeout_s / dt))
        done = 0
        while done < steps:
            n = min(check_every, steps - done)
            mujoco.mj_step(self.model, self.data, n)
            done += n
            if not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
                raise PhysicsError(f"scene generation diverged at t={self.data.time:.3f} s")
            if self.at_rest():
                break
        return done * dt

    def remove_outside_workspace(self) -> list[int]:
        """Deactivate the active objects whose centre of mass left the workspace cube."""
        out = [i for i in sorted(self.active) if not self.workspace.contains(self.data.xpos[self.body_ids[i]])]
        for i in out:
            self.deactivate(i)
        return out


def _add_box(spec: mujoco.MjSpec, ws: ClutterRemovalWorkspace, inner: float, height: float, t: float) -> None:
    c = ws.to_world([ws.size_m / 2, ws.size_m / 2, ws.table_height_m])
    body = spec.worldbody.add_body(name=BOX_BODY, pos=list(c), mocap=True)
    box = mujoco.mjtGeom.mjGEOM_BOX
    half, rgba = inner / 2 + t / 2, [0.6, 0.6, 0.65, 0.3]
    for k, (sx, sy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
        size = [t / 2, half + t / 2, height / 2] if sx else [half + t / 2, t / 2, height / 2]
        body.add_geom(
            name=f"{BOX_BODY}_wall_{k}", type=box, size=size, pos=[sx * half, sy * half, height / 2],
            rgba=rgba, group=ROBOT_COLLISION_GROUP,
        )


def _scene_from(kind: str, sim: ClutterGenerationSim, order: list[int], scales: list[float],
                removed: list[RemovedObject], tries: int) -> ClutterScene:
    kept = [i for i in order if i in sim.active]
    return ClutterScene(
        kind=kind,
        assets=tuple(sim.assets[i] for i in kept),
        scales=tuple(scales[i] for i in kept),
        poses_world=tuple(sim.pose(i) for i in kept),
        removed=tuple(removed),
        tries=tries,
        generation_sim=sim,
    )


def _final_settle(sim: ClutterGenerationSim, timeout_s: float, scales: list[float],
                  removed: list[RemovedObject]) -> None:
    """Settle, remove objects outside the workspace, repeat while something was removed."""
    for _ in range(len(sim.assets) + 1):
        sim.settle(timeout_s)
        out = sim.remove_outside_workspace()
        removed += [RemovedObject(sim.assets[i].name, scales[i], "outside_workspace") for i in out]
        if not out:
            return


def _check_candidates(candidates: Sequence[ObjectAsset]) -> None:
    if len(candidates) == 0:
        raise ZeroGraspError("scene generation needs at least one candidate object")


# --------------------------------------------------------------------------------------------
# Scenes


def generate_pile(
    candidates: Sequence[ObjectAsset],
    rng: np.random.Generator,
    workspace: ClutterRemovalWorkspace = ClutterRemovalWorkspace(),
    layout: CellLayout = CellLayout(),
    config: PileConfig = PileConfig(),
) -> ClutterScene:
    """A pile scene: objects dropped one by one into a box, which is then removed.

    Draws, in this order: ``num_objects`` candidates (with replacement), then per object a
    random rotation (uniform on SO(3)), a drop x, y (uniform in ``xy_range_fraction`` x size of
    the workspace) and a scale. Each object is released with its centre of mass
    ``drop_height_m`` above the table and simulated until everything rests (at most
    ``settle_timeout_s``); then the box is parked below the table, the objects settle again and
    those whose centre of mass is outside the workspace cube are removed.
    """
    _check_candidates(candidates)
    n = config.num_objects
    picks = rng.choice(len(candidates), size=n)
    draws = []
    for _ in range(n):
        rot = Rotation.random(random_state=rng).as_matrix()
        xy = rng.uniform(*config.xy_range_fraction, size=2) * workspace.size_m
        scale = float(rng.uniform(*config.scale_range))
        draws.append((rot, xy, scale))
    scales = [d[2] for d in draws]
    assets = _unique_names([scale_object_asset(candidates[int(k)], s) for k, s in zip(picks, scales)])
    box = (config.box_inner_side_m, config.box_wall_height_m, config.box_wall_thickness_m)
    sim = ClutterGenerationSim(layout, assets, workspace, box=box)
    for i, (rot, xy, _) in enumerate(draws):
        p = workspace.to_world([xy[0], xy[1], workspace.table_height_m + config.drop_height_m])
        sim.activate(i, p, rot)
        sim.settle(config.settle_timeout_s)
    sim.park_box()
    removed: list[RemovedObject] = []
    _final_settle(sim, config.final_timeout_s, scales, removed)
    return _scene_from("pile", sim, list(range(n)), scales, removed, tries=n)


def generate_packed(
    candidates: Sequence[ObjectAsset],
    rng: np.random.Generator,
    workspace: ClutterRemovalWorkspace = ClutterRemovalWorkspace(),
    layout: CellLayout = CellLayout(),
    config: PackedConfig = PackedConfig(),
) -> ClutterScene:
    """A packed scene: upright objects placed side by side; one that touches another is removed.

    Draws, per try (``max_tries`` of them, all drawn up front): a candidate, x, y (uniform in
    ``xy_range_m`` of the workspace), a yaw (uniform in [0, 2 pi)) and a scale. Each try puts
    the object upright (object z axis = world z) with its lowest hull point ``clearance_m``
    above the table; if it then touches another object it is taken out again, else the scene
    settles (at most ``settle_timeout_s``) and objects outside the workspace are removed. Tries
    stop when ``num_objects`` objects are in the scene, so a scene may hold fewer.
    """
    _check_candidates(candidates)
    draws = []
    for _ in range(config.max_tries):
        k = int(rng.choice(len(candidates)))
        xy = rng.uniform(*config.xy_range_m, size=2)
        yaw = float(rng.uniform(0.0, 2.0 * np.pi))
        scale = float(rng.uniform(*config.scale_range))
        draws.append((k, xy, yaw, scale))
    scales = [d[3] for d in draws]
    assets = _unique_names([scale_object_asset(candidates[k], s) for k, _, _, s in draws])
    sim = ClutterGenerationSim(layout, assets, workspace, box=None)
    removed: list[RemovedObject] = []
    tries = 0
    for i, (_, xy, yaw, _) in enumerate(draws):
        if len(sim.active) >= config.num_objects:
            break
        tries += 1
        rot = Rotation.from_rotvec([0.0, 0.0, yaw]).as_matrix()
        z = workspace.table_height_m + config.clearance_m - _lowest_point(assets[i], rot)
        sim.activate(i, workspace.to_world([xy[0], xy[1], z]), rot)
        if sim.touching_objects(i):
            sim.deactivate(i)
            removed.append(RemovedObject(assets[i].name, scales[i], "touching"))
            continue
        _final_settle(sim, config.settle_timeout_s, scales, removed)
    return _scene_from("packed", sim, list(range(len(draws))), scales, removed, tries=tries)


def place_clutter_scene(sim: CellSimulation, scene: ClutterScene) -> None:
    """Put a generated scene into a :class:`~zerograsp_env.simulation.CellSimulation`.

    ``sim`` must have been built from ``scene.assets`` (object ``i`` = ``scene.assets[i]``);
    every object is set to its resting pose with zero velocity.
    """
    if sim.num_objects != scene.num_objects:
        raise ZeroGraspError(
            f"the simulation holds {sim.num_objects} objects, the scene {scene.num_objects}; build it "
            "from scene.assets"
        )
    for i, T in enumerate(scene.poses_world):
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.asarray(T[:3, :3], float).reshape(-1))
        sim.set_object_pose(i, T[:3, 3], q)
    mujoco.mj_forward(sim.model, sim.data)


# --------------------------------------------------------------------------------------------
# Camera

#: Default azimuth of GIGA's side view: -90 deg about the workspace's vertical axis (azimuth
#: measured from +x towards +y, as VGN's ``camera_on_sphere``), i.e. the camera stands on the
#: workspace's -y side, at (0.52, -0.52, 0.35) m in the world, looking along +y and down. The
#: robot (base at the world origin, hand at ``home`` near (0.14, -0.35, 0.43) m) stays outside
#: this view; the drop bin at (0.2, 0.52) m is in its upper left.
GIGA_SIDE_AZIMUTH_RAD = -math.pi / 2.0


def giga_side_camera(
    workspace: ClutterRemovalWorkspace = ClutterRemovalWorkspace(),
    azimuth_rad: float = GIGA_SIDE_AZIMUTH_RAD,
    polar_rad: float = math.pi / 3.0,
    radius_m: float | None = None,
    target_workspace_m: tuple[float, float, float] = (0.15, 0.15, 0.10),
) -> CameraConfig:
    """GIGA's single side-view camera as a :class:`~zerograsp_env.camera.CameraConfig`.

    On a sphere of radius ``radius_m`` (default 2 x the workspace size = 0.6 m) around
    ``target_workspace_m`` (workspace frame), at ``polar_rad`` from the vertical (60 deg) and
    ``azimuth_rad`` about it, looking at the target. 640 x 480 px, fx = fy = 540 px, far plane
    2.0 m. GIGA's principal point (320, 240) is the image centre in a pixel-corner convention;
    this project's intrinsics put pixel centres at integers, so the same centred camera has
    (319.5, 239.5) (:func:`~zerograsp_env.camera.intrinsics_matrix`). MuJoCo's near plane stays
    the cell's (0.015 m); nothing of the scene lies closer than GIGA's 0.1 m.
    """
    r = 2.0 * workspace.size_m if radius_m is None else float(radius_m)
    direction = np.array([
        math.sin(polar_rad) * math.cos(azimuth_rad),
        math.sin(polar_rad) * math.sin(azimuth_rad),
        math.cos(polar_rad),
    ])
    target = workspace.to_world(target_workspace_m)
    eye = target + r * direction
    return CameraConfig(
        width=640,
        height=480,
        focal_px=540.0,
        position_world_m=tuple(float(v) for v in eye),
        target_world_m=tuple(float(v) for v in target),
        far_m=2.0,
    )
