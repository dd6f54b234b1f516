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

This module holds the recorder (the file, its timelines, the scene meshes and body poses);
:mod:`zerograsp_env.recording_attempt` logs an attempt's observation and policy output, and
:mod:`zerograsp_env.drawing` turns geoms and grasps into meshes and polylines.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .drawing import PALETTE, geom_rgba, geom_signature, geom_trimesh, quat_xyzw
from .policies import PolicyOutput
from .recording_attempt import log_camera, log_grasps, log_points, log_policy_state

__all__ = ["TrialRecorder", "VISUAL_GROUPS"]

#: Geom groups drawn (MuJoCo's viewer default: 0-2; the cell's collision geoms are group 3).
VISUAL_GROUPS = (0, 1, 2)
#: Bodies farther than this from the origin are parked (removed objects) and hidden [m].
PARKED_DISTANCE_M = 10.0

_T_SIM = "sim_time"
_T_ATTEMPT = "attempt"
_SCENE_GAP_S = 1.0  # sim_time gap inserted between two scenes


def _body_name(model: mujoco.MjModel, b: int) -> str:
    name = model.body(b).name or f"body_{b}"
    return rr.escape_entity_path_part(name)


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
            if int(model.geom_group[g]) in VISUAL_GROUPS and geom_rgba(model, g)[3] > 0:
                geoms_by_body.setdefault(int(model.geom_bodyid[g]), []).append(g)

        robot = set(getattr(sim, "robot_body_ids", None) or
                    {b for b in range(model.nbody) if model.body(b).name.startswith("panda_")})
        new_paths = set()
        for b, geoms in geoms_by_body.items():
            path = self._body_entity(b)
            new_paths.add(path)
            sig = tuple((g, geom_signature(model, g)) for g in geoms)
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
        mesh = geom_trimesh(model, g)
        if mesh is None or len(mesh.faces) == 0:
            return
        self.rec.log(
            path,
            rr.Transform3D(translation=model.geom_pos[g], quaternion=rr.Quaternion(xyzw=quat_xyzw(model.geom_quat[g]))),
            rr.Mesh3D(
                vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
                triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32),
                albedo_factor=geom_rgba(model, g),
            ),
            static=static,
        )

    def _log_annotations(self) -> None:
        infos = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
        for i, name in enumerate(self._object_names):
            infos.append(rr.AnnotationInfo(id=i + 1, label=name, color=tuple(int(c) for c in PALETTE[i % len(PALETTE)])))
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

    def log_workspace(self, lower_corner_world_m, size_m: float) -> None:
        """Draw a benchmark's workspace cube (static wireframe box, world frame [m])."""
        self._check_open()
        lo = np.asarray(lower_corner_world_m, dtype=float)
        half = size_m / 2.0
        self.rec.log("world/workspace", rr.Boxes3D(centers=[lo + half], half_sizes=[[half] * 3],
                                                   colors=[[255, 200, 0]]), static=True)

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

        log_camera(self.rec, obs, self.jpeg_quality)
        log_points(self.rec, obs, output)
        self._recon_labels = log_policy_state(self.rec, output, self._recon_labels)
        self._rejected_reasons = log_grasps(self.rec, output, self._rejected_reasons)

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
