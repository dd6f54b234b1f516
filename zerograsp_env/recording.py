"""Record pick trials to Rerun ``.rrd`` files: scene meshes, robot motion, camera, grasps, outcomes.

One :class:`TrialRecorder` writes one ``.rrd`` file through its own ``rr.RecordingStream`` (no
global Rerun state is touched, several recorders can coexist). Open the file with
``rerun FILE.rrd``; check it with ``rerun rrd verify FILE.rrd``.

Entity layout (world frame = robot base, z up, metres)::

    world                              ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/bodies/<body>                Transform3D of the body (sim_time + attempt timelines)
    world/bodies/<body>/<geom index>   Mesh3D + the geom's pose in its body frame
    world/camera                       Transform3D (camera to world) + Pinhole (OpenCV / RDF axes)
    world/camera/rgb | depth | segmentation
    world/camera/policy_masks          SegmentationImage of the instance masks the policy used
    world/points                       Points3D (policy cloud, or the depth unprojected)
    world/reconstruction/<label>       Points3D of the policy's per-object reconstruction
    world/grasps/candidates | refined | chosen     LineStrips3D gripper glyphs (by score)
    world/grasps/rejected/<reason>     LineStrips3D of rejected grasps, one entity per reason
    log                                TextLog (outcomes, rejection counts)

Timelines:

* ``attempt`` (sequence): global attempt counter of this recorder, 1 for the first attempt.
  Everything logged for an attempt carries its number; a scene logged before attempt ``k``
  carries ``k``.
* ``sim_time`` (duration, seconds): simulation time. Every scene gets a new simulation whose
  clock restarts, so from the second scene on an offset keeps this timeline monotonic
  (``sim_time`` = offset + the simulation's own time; the offset is 0 for the first scene).

Scene meshes: the robot's (bodies ``panda_*``, a few MB of visual meshes) are logged
statically, once per file. Everything else (table, bin, objects) is logged at the scene start
on both timelines, so scrubbing back shows each scene's own objects. For a later scene only
the bodies whose drawing changed are re-logged, after a recursive ``rr.Clear`` of that body;
bodies absent from the new scene are cleared. Clearing ``world/bodies`` as a whole is not an
option: a temporal ``Clear`` shadows every static component below it (static data has the
smallest index in Rerun's latest-at queries), so the static robot would vanish; and static
data shadows temporal data of the same component, so the per-scene geometry cannot be static.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import trimesh

from zerograsp_env.policies import PolicyOutput
from zerograsp_env.hand import HandGeometry

from .camera import depth_to_points_world, project_points
from .grasp import Grasp

__all__ = ["TrialRecorder", "gripper_line_strips", "VISUAL_GROUPS", "MAX_POINTS", "MAX_GRASPS"]

#: Geom groups drawn (MuJoCo's viewer default: 0-2; the cell's collision geoms are group 3).
VISUAL_GROUPS = (0, 1, 2)
#: Point clouds are subsampled to at most this many points.
MAX_POINTS = 30_000
#: At most this many candidate (and rejected) grasps are drawn per attempt.
MAX_GRASPS = 50
#: Bodies farther than this from the origin are parked (removed objects) and hidden [m].
PARKED_DISTANCE_M = 10.0

_T_SIM = "sim_time"
_T_ATTEMPT = "attempt"
_SCENE_GAP_S = 1.0  # sim_time gap inserted between two scenes
_CHOSEN_RGB = (40, 220, 60)
_REJECTED_RGB = (150, 150, 150)
_PALETTE = np.array(
    [
        (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
        (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 190), (0, 128, 128), (170, 110, 40),
    ],
    dtype=np.uint8,
)


# ---------------------------------------------------------------------------- grasp glyphs
def gripper_line_strips(grasp: Grasp, hand: HandGeometry = HandGeometry()) -> list[np.ndarray]:
    """World-frame polylines of a GraspNet-style gripper glyph for ``grasp``.

    In the gripper frame (x approach, y closing, origin at the TCP), with ``w = grasp.width_m``,
    ``tip = hand.pad_half_length_m`` and ``base = tip - hand.finger_length_m``:

    0. finger +y: ``(base, +w/2, 0) -> (tip, +w/2, 0)`` (the Panda's left finger),
    1. finger -y: ``(base, -w/2, 0) -> (tip, -w/2, 0)``,
    2. palm bar: ``(base, -w/2, 0) -> (base, +w/2, 0)``,
    3. approach stem: ``(base, 0, 0) -> (base - hand.palm_depth_m, 0, 0)``.

    The fingers are drawn on their inner faces, so the glyph's opening equals the width.

    Returns:
        Four (2, 3) float64 arrays, world frame [m].
    """
    tip = hand.pad_half_length_m
    base = tip - hand.finger_length_m
    w = float(grasp.width_m) / 2
    stem = base - hand.palm_depth_m
    local = [
        np.array([[base, w, 0.0], [tip, w, 0.0]]),
        np.array([[base, -w, 0.0], [tip, -w, 0.0]]),
        np.array([[base, -w, 0.0], [base, w, 0.0]]),
        np.array([[base, 0.0, 0.0], [stem, 0.0, 0.0]]),
    ]
    R = np.asarray(grasp.rotation_world, dtype=float)
    p = np.asarray(grasp.position_world_m, dtype=float)
    return [pts @ R.T + p for pts in local]


def _score_colors(scores: np.ndarray) -> np.ndarray:
    """(G, 3) uint8 colours from blue (lowest score) to red (highest)."""
    s = np.asarray(scores, dtype=float)
    finite = np.isfinite(s)
    if not finite.any():
        t = np.full(len(s), 0.5)
    else:
        lo, hi = float(s[finite].min()), float(s[finite].max())
        t = np.where(finite, (s - lo) / (hi - lo), 0.0) if hi > lo else np.ones(len(s))
    t = np.clip(t, 0.0, 1.0)
    return np.stack([255 * t, 40 * np.ones_like(t), 255 * (1 - t)], axis=1).astype(np.uint8)


# ---------------------------------------------------------------------------- mesh helpers
def _quat_xyzw(quat_wxyz: np.ndarray) -> list[float]:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return [x, y, z, w]


def _mat_to_quat_xyzw(R: np.ndarray) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return _quat_xyzw(q)


def _geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    mat = int(model.geom_matid[g])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
    return np.clip(np.round(np.asarray(rgba) * 255), 0, 255).astype(np.uint8)


def _geom_trimesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The geom's surface in its own frame, or None for types that are not drawn."""
    t = int(model.geom_type[g])
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        # process=True welds the vertices MuJoCo duplicated per normal (5x fewer for the Panda).
        return trimesh.Trimesh(model.mesh_vert[va:va + vn], model.mesh_face[fa:fa + fn], process=True)
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if t == G.mjGEOM_ELLIPSOID:
        s = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        s.apply_scale(size)
        return s
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if t == G.mjGEOM_PLANE:
        ext = [2 * size[0] if size[0] > 0 else 4.0, 2 * size[1] if size[1] > 0 else 4.0, 1e-3]
        box = trimesh.creation.box(extents=ext)
        box.apply_translation([0, 0, -5e-4])
        return box
    return None  # hfield, sdf, ...


def _geom_signature(model: mujoco.MjModel, g: int) -> tuple:
    """Cheap identity of a geom's drawing (type, size, colour, local pose, mesh content)."""
    sig = (
        int(model.geom_type[g]),
        tuple(np.round(model.geom_size[g], 9)),
        tuple(_geom_rgba(model, g)),
        tuple(np.round(model.geom_pos[g], 9)),
        tuple(np.round(model.geom_quat[g], 9)),
    )
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        h = hashlib.blake2b(np.ascontiguousarray(model.mesh_vert[va:va + vn]).tobytes(), digest_size=16)
        h.update(np.ascontiguousarray(model.mesh_face[fa:fa + fn]).tobytes())
        sig += (h.hexdigest(),)
    return sig


def _body_name(model: mujoco.MjModel, b: int) -> str:
    name = model.body(b).name or f"body_{b}"
    return rr.escape_entity_path_part(name)


# ---------------------------------------------------------------------------- recorder
class TrialRecorder:
    """Writes one .rrd per run. Uses its own ``rr.RecordingStream`` (no global state).

    Typical use::

        rec = TrialRecorder("runs/trial.rrd")
        obs, info = env.reset(seed=0)
        rec.log_static_scene(env.unwrapped.sim)
        out = policy.act(obs)
        obs2, r, term, trunc, info = env.step(out.grasp.to_action())
        rec.log_attempt(0, 1, obs, out, env.unwrapped.last_execution, info["attempt"])
        rec.close()

    Args:
        path: Output ``.rrd`` file; parent folders are created.
        application_id: Rerun application id.
        jpeg_quality: If set (1-100), colour images are stored JPEG-compressed (about 10x
            smaller at 640x480); None stores them raw.
    """

    def __init__(self, path: str | Path, application_id: str = "zerograsp", jpeg_quality: int | None = None):
        self.path = Path(path)
        self.jpeg_quality = jpeg_quality
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id, make_default=False, make_thread_default=False)
        self.rec.save(str(self.path), default_blueprint=self._blueprint())
        self.rec.set_log_tick_enabled(False)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._closed = False
        self._attempts = 0  # attempts logged so far
        self._recon_labels: set[int] = set()  # reconstruction entities logged by the last attempt
        self._rejected_reasons: set[str] = set()  # rejection entities logged so far
        self._scenes = 0
        self._t_offset = 0.0  # added to the simulation time on the sim_time timeline
        self._t_max = -np.inf  # largest sim_time logged so far (offset included)
        self._model: mujoco.MjModel | None = None
        self._scratch: mujoco.MjData | None = None
        self._body_paths: list[str] = []
        #: entity path of a body -> signature of what is drawn there (None: cleared)
        self._drawn: dict[str, tuple | None] = {}
        self._parked: set[int] = set()
        self._static_paths: set[str] = set()  # bodies drawn with static meshes (never cleared)
        self._object_names: list[str] = []

    # ----------------------------------------------------------------- helpers
    @staticmethod
    def _blueprint() -> rrb.Blueprint:
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="cell"),
                rrb.Vertical(
                    rrb.Spatial2DView(origin="world/camera", name="camera"),
                    rrb.TextLogView(origin="log", name="log"),
                    row_shares=[3, 1],
                ),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline=_T_SIM),
        )

    def _set_time(self, sim_time_s: float, attempt: int | None = None) -> float:
        """Set both timelines; returns the sim_time timeline value [s]."""
        t = self._t_offset + float(sim_time_s)
        self._t_max = max(self._t_max, t)
        self.rec.set_time(_T_SIM, duration=t)
        self.rec.set_time(_T_ATTEMPT, sequence=self._attempts + 1 if attempt is None else attempt)
        return t

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"TrialRecorder for {self.path} is closed")

    def _body_entity(self, b: int) -> str:
        return f"world/bodies/{self._body_paths[b]}"

    # -------------------------------------------------------------------- scene
    def log_static_scene(self, sim) -> None:
        """Log the meshes of every visual geom (groups 0-2) of ``sim.model``, once per scene.

        Robot meshes are static (logged once per file); the other bodies are logged at the scene
        start, and in later scenes only if their drawing changed (after a recursive Clear of the
        body); bodies absent from the new scene are cleared. Also logs the bodies' current poses
        and the segmentation labels (object names).
        """
        self._check_open()
        model = sim.model
        if self._scenes > 0:
            # New simulation clock: keep sim_time monotonic.
            if self._t_max > -np.inf:
                self._t_offset = max(self._t_offset, self._t_max + _SCENE_GAP_S - float(sim.data.time))
        self._scenes += 1
        self._model = model
        self._scratch = mujoco.MjData(model)
        self._body_paths = [_body_name(model, b) for b in range(model.nbody)]
        self._parked = set()
        self._set_time(float(sim.data.time))

        geoms_by_body: dict[int, list[int]] = {}
        for g in range(model.ngeom):
            if int(model.geom_group[g]) in VISUAL_GROUPS and _geom_rgba(model, g)[3] > 0:
                geoms_by_body.setdefault(int(model.geom_bodyid[g]), []).append(g)

        robot = set(getattr(sim, "robot_body_ids", None) or
                    {b for b in range(model.nbody) if model.body(b).name.startswith("panda_")})
        new_paths = set()
        for b, geoms in geoms_by_body.items():
            path = self._body_entity(b)
            new_paths.add(path)
            sig = tuple((g, _geom_signature(model, g)) for g in geoms)
            if self._drawn.get(path) == sig:
                continue  # unchanged (the robot, usually the table and bin): keep what is drawn
            static = b in robot
            if not static and path in self._drawn:
                self.rec.log(path, rr.Clear(recursive=True))
            for g in geoms:
                self._log_geom(model, g, f"{path}/{g}", static=static)
            self._drawn[path] = sig
            if static:
                self._static_paths.add(path)
        for path in list(self._drawn):
            if path not in new_paths:
                if path not in self._static_paths:
                    self.rec.log(path, rr.Clear(recursive=True))
                del self._drawn[path]

        # Segmentation labels for this scene.
        objects = getattr(sim, "objects", [])
        self._object_names = [getattr(o, "name", f"object {i + 1}") for i, o in enumerate(objects)]
        self._log_annotations()
        self.log_body_poses(sim, sim.data.qpos, float(sim.data.time))

    def _log_geom(self, model: mujoco.MjModel, g: int, path: str, static: bool) -> None:
        mesh = _geom_trimesh(model, g)
        if mesh is None or len(mesh.faces) == 0:
            return
        self.rec.log(
            path,
            rr.Transform3D(translation=model.geom_pos[g], quaternion=rr.Quaternion(xyzw=_quat_xyzw(model.geom_quat[g]))),
            rr.Mesh3D(
                vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
                triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32),
                albedo_factor=_geom_rgba(model, g),
            ),
            static=static,
        )

    def _log_annotations(self) -> None:
        infos = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
        for i, name in enumerate(self._object_names):
            infos.append(rr.AnnotationInfo(id=i + 1, label=name, color=tuple(int(c) for c in _PALETTE[i % len(_PALETTE)])))
        self.rec.log("world/camera/segmentation", rr.AnnotationContext(infos))

    # -------------------------------------------------------------------- poses
    def log_body_poses(self, sim, qpos: np.ndarray, sim_time_s: float) -> None:
        """Log every body's world pose for ``qpos`` on the sim_time timeline [s].

        Uses a scratch MjData (``sim.data`` is not touched). Bodies parked far away (removed
        objects) are cleared instead, so they do not blow up the 3D view.
        """
        self._check_open()
        self._log_trajectory(sim, [float(sim_time_s)], [np.asarray(qpos)], attempt=None)

    def _log_trajectory(self, sim, times_s: list[float], qpos: list[np.ndarray], attempt: int | None) -> None:
        if not len(times_s):
            return
        model = sim.model
        if self._scratch is None or self._model is not model:
            self._model = model
            self._scratch = mujoco.MjData(model)
            self._body_paths = [_body_name(model, b) for b in range(model.nbody)]
        d = self._scratch
        T = len(times_s)
        nb = model.nbody
        pos = np.empty((T, nb, 3))
        quat = np.empty((T, nb, 4))
        for k, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(model, d)
            pos[k] = d.xpos
            quat[k] = d.xquat
        tl = np.array([self._t_offset + float(t) for t in times_s])
        self._t_max = max(self._t_max, float(tl.max()))
        att = self._attempts + 1 if attempt is None else attempt
        indexes = [rr.TimeColumn(_T_SIM, duration=tl), rr.TimeColumn(_T_ATTEMPT, sequence=np.full(T, att))]
        far = np.linalg.norm(pos, axis=2) > PARKED_DISTANCE_M  # (T, nb)
        for b in range(1, nb):
            path = self._body_entity(b)
            rows = np.arange(T)
            if b in self._parked:
                continue
            if path in self._static_paths:
                far[:, b] = False
            if far[:, b].any():
                first_far = int(np.argmax(far[:, b]))
                rows = rows[:first_far]
            if len(rows):
                self.rec.send_columns(
                    path,
                    indexes=[rr.TimeColumn(_T_SIM, duration=tl[rows]), rr.TimeColumn(_T_ATTEMPT, sequence=np.full(len(rows), att))]
                    if len(rows) < T
                    else indexes,
                    columns=rr.Transform3D.columns(
                        translation=pos[rows, b], quaternion=quat[rows, b][:, [1, 2, 3, 0]]
                    ),
                )
            if far[:, b].any():
                self.rec.set_time(_T_SIM, duration=float(tl[int(np.argmax(far[:, b]))]))
                self.rec.set_time(_T_ATTEMPT, sequence=att)
                self.rec.log(path, rr.Clear(recursive=True))
                self._parked.add(b)
                self._drawn[path] = None  # must be redrawn if it reappears in a later scene

    # ------------------------------------------------------------------ attempt
    def log_attempt(
        self,
        scene: int,
        attempt: int,
        obs: dict,
        output: PolicyOutput,
        execution,
        outcome: dict,
        sim=None,
    ) -> None:
        """Log one grasp attempt: what the camera saw, the grasps, the motion and the outcome.

        Args:
            scene: Scene (episode) index, only used in the log text.
            attempt: Attempt number within the scene, only used in the log text.
            obs: The observation the policy acted on (before the step).
            output: The policy's decision.
            execution: ``env.unwrapped.last_execution`` (``times_s``, ``qpos``), or None.
            outcome: ``info["attempt"]`` of the step (``object``, ``success``, ``failure_reason``).
            sim: The simulation, needed to replay the robot motion; defaults to the one given
                to the last :meth:`log_static_scene` (its model is used, its data untouched).
        """
        self._check_open()
        self._attempts += 1
        k = self._attempts
        times = list(getattr(execution, "times_s", []) or []) if execution is not None else []
        qposes = list(getattr(execution, "qpos", []) or []) if execution is not None else []
        if times:
            t0_timeline = self._t_offset + float(times[0])
        else:
            t0_timeline = max(self._t_max, 0.0) if np.isfinite(self._t_max) else 0.0
        self._set_time(t0_timeline - self._t_offset, attempt=k)

        self._log_camera(obs)
        self._log_points(obs, output)
        self._log_policy_state(output)
        self._log_grasps(output)

        # Robot (and object) motion.
        if times and qposes:
            model_sim = sim if sim is not None else _ModelOnly(self._model)
            if model_sim.model is not None:
                self._log_trajectory(model_sim, times, qposes, attempt=k)

        # Outcome, at the end of the attempt.
        t_end = (self._t_offset + float(times[-1])) if times else t0_timeline
        self._set_time(t_end - self._t_offset, attempt=k)
        outcome = outcome or {}
        success = bool(outcome.get("success", False))
        result = "success" if success else (outcome.get("failure_reason") or "failure")
        self.rec.log(
            "log",
            rr.TextLog(
                f"scene {scene} attempt {attempt}: {outcome.get('object', '?')} -> {result}",
                level=rr.TextLogLevel.INFO if success else rr.TextLogLevel.WARN,
            ),
        )

    def _log_camera(self, obs: dict) -> None:
        K = np.asarray(obs["intrinsics"], dtype=float)
        T = np.asarray(obs["cam_to_world"], dtype=float)
        rgb = np.asarray(obs["rgb"])
        H, W = rgb.shape[:2]
        self.rec.log(
            "world/camera",
            rr.Transform3D(translation=T[:3, 3], quaternion=rr.Quaternion(xyzw=_mat_to_quat_xyzw(T[:3, :3]))),
            rr.Pinhole(image_from_camera=K, resolution=[W, H], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1),
        )
        image = rr.Image(rgb)
        self.rec.log("world/camera/rgb", image if self.jpeg_quality is None else image.compress(int(self.jpeg_quality)))
        if "depth" in obs:
            self.rec.log("world/camera/depth", rr.DepthImage(np.asarray(obs["depth"], dtype=np.float32), meter=1.0))
        if "segmentation" in obs:
            seg = np.asarray(obs["segmentation"])
            self.rec.log("world/camera/segmentation", rr.SegmentationImage(seg.astype(np.uint16), opacity=0.5))

    def _log_points(self, obs: dict, output: PolicyOutput) -> None:
        K = np.asarray(obs["intrinsics"], dtype=float)
        T = np.asarray(obs["cam_to_world"], dtype=float)
        rgb = np.asarray(obs["rgb"])
        H, W = rgb.shape[:2]
        pts = None if output is None else output.points_world_m
        if pts is not None and len(np.asarray(pts)):
            pts = np.asarray(pts, dtype=float).reshape(-1, 3)
            uv, z = project_points(pts, K, T)
            uv = np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0)
            u = np.round(uv[:, 0]).astype(np.int64)
            v = np.round(uv[:, 1]).astype(np.int64)
            inside = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
            colors = np.full((len(pts), 3), 180, dtype=np.uint8)
            colors[inside] = rgb[v[inside], u[inside]]
        elif "depth" in obs:
            depth = np.asarray(obs["depth"])
            idx = np.flatnonzero(depth > 0)
            if len(idx) > MAX_POINTS:  # subsample the pixels before unprojecting
                idx = idx[np.linspace(0, len(idx) - 1, MAX_POINTS).astype(np.int64)]
            mask = np.zeros(depth.shape, dtype=bool)
            mask.flat[idx] = True
            pts = depth_to_points_world(depth, K, T, mask)
            vv, uu = np.nonzero(mask)  # same pixel order as depth_to_points_world
            colors = rgb[vv, uu]
        else:
            return
        if len(pts) > MAX_POINTS:
            idx = np.linspace(0, len(pts) - 1, MAX_POINTS).astype(np.int64)
            pts, colors = pts[idx], colors[idx]
        self.rec.log("world/points", rr.Points3D(pts.astype(np.float32), colors=colors, radii=0.002))

    def _log_policy_state(self, output: PolicyOutput) -> None:
        """The policy's instance masks and per-object reconstructions (cleared when absent)."""
        masks = getattr(output, "masks", None) if output is not None else None
        if masks is not None:
            self.rec.log("world/camera/policy_masks", rr.SegmentationImage(np.asarray(masks).astype(np.uint16), opacity=0.5))
        else:
            self.rec.log("world/camera/policy_masks", rr.Clear(recursive=False))
        recons = list(getattr(output, "reconstructions", []) or []) if output is not None else []
        labels = set()
        for r in recons:
            pts = np.asarray(r.get("points_world_m", np.zeros((0, 3))), dtype=np.float32).reshape(-1, 3)
            lab = int(r.get("label", len(labels)))
            labels.add(lab)
            if len(pts) > MAX_POINTS:
                pts = pts[np.linspace(0, len(pts) - 1, MAX_POINTS).astype(np.int64)]
            color = _PALETTE[lab % len(_PALETTE)]
            self.rec.log(f"world/reconstruction/{lab}", rr.Points3D(pts, colors=np.tile(color, (len(pts), 1)), radii=0.0015))
        for lab in self._recon_labels - labels:
            self.rec.log(f"world/reconstruction/{lab}", rr.Clear(recursive=False))
        self._recon_labels = labels

    def _log_strips(self, path: str, grasps: list[Grasp], colors: np.ndarray, radius: float) -> None:
        if not grasps:
            self.rec.log(path, rr.Clear(recursive=False))
            return
        strips = np.concatenate([np.stack(gripper_line_strips(g)) for g in grasps]).astype(np.float32)  # (4G, 2, 3)
        self.rec.log(path, rr.LineStrips3D(strips, colors=np.repeat(colors, 4, axis=0), radii=radius))

    def _log_grasps(self, output: PolicyOutput) -> None:
        cand = list(output.candidates[:MAX_GRASPS]) if output is not None else []
        self._log_strips(
            "world/grasps/candidates", cand, _score_colors(np.array([g.score for g in cand], dtype=float)), 0.0008
        )
        refined = list(getattr(output, "refined", []) or [])[:MAX_GRASPS] if output is not None else []
        self._log_strips(
            "world/grasps/refined", refined, _score_colors(np.array([g.score for g in refined], dtype=float)), 0.0008
        )
        rejected = list(output.rejected) if output is not None else []
        by_reason: dict[str, list[Grasp]] = {}
        for g, reason in rejected:
            by_reason.setdefault(str(reason), []).append(g)
        for reason in sorted(set(by_reason) | self._rejected_reasons):
            rej = by_reason.get(reason, [])[:MAX_GRASPS]
            self._log_strips(f"world/grasps/rejected/{reason}", rej,
                             np.tile(_REJECTED_RGB, (len(rej), 1)).astype(np.uint8), 0.0005)
        self._rejected_reasons |= set(by_reason)
        chosen = [output.grasp] if output is not None and output.grasp is not None else []
        self._log_strips("world/grasps/chosen", chosen, np.array([_CHOSEN_RGB] * len(chosen), dtype=np.uint8), 0.002)
        if rejected:
            counts: dict[str, int] = {}
            for _, reason in rejected:
                counts[str(reason)] = counts.get(str(reason), 0) + 1
            summary = ", ".join(f"{n} {r}" for r, n in sorted(counts.items(), key=lambda kv: -kv[1]))
            self.rec.log("log", rr.TextLog(f"rejected grasps: {summary}", level=rr.TextLogLevel.DEBUG))

    # -------------------------------------------------------------------- close
    def close(self) -> None:
        """Flush everything and finish the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> "TrialRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _ModelOnly:
    """Stand-in exposing ``.model`` when log_attempt gets no sim."""

    def __init__(self, model):
        self.model = model
