"""``ZeroGraspPick-v0``: pick every object of a cluttered table with a Franka Panda."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import trimesh
from gymnasium import spaces

from .allocator import release_freed_memory
from .camera import CameraConfig, CameraRenderer, DepthNoiseConfig, apply_depth_noise, cam_to_world_opencv
from .clutter import ClutterConfig, drop_and_settle
from .errors import PhysicsError, ZeroGraspError
from .executor import ExecutionConfig, ExecutionResult, GraspExecutor
from .hand_execution import FloatingHandConfig, FloatingHandExecutor, FloatingHandSimulation
from .grasp import ACTION_SIZE, Grasp, invalid_action_reason
from .hand import MAX_OPENING_M
from .ik import PandaIK
from .object_pool import ObjectPool
from .objects import ObjectAsset, ObjectLoadConfig
from .protocol import PickProtocol
from .scene import CAMERA_NAME, CellLayout
from .simulation import CellSimulation

__all__ = ["CellEnv", "PrivilegedObject", "ZeroGraspPickEnv", "cell_action_space", "cell_observation_space", "observe_cell"]


@dataclass(frozen=True)
class PrivilegedObject:
    """Simulator ground truth of one remaining object (for the oracle only).

    Attributes:
        label: Segmentation label (1..N).
        name: Object name.
        asset: Its mesh (object frame, origin at the centre of mass).
        T_world_object: (4, 4) pose in the world frame [m].
    """

    label: int
    name: str
    asset: ObjectAsset
    T_world_object: np.ndarray


def cell_observation_space(height: int, width: int, max_objects: int) -> spaces.Dict:
    """The observation space of the cell's envs (see :class:`ZeroGraspPickEnv`)."""
    H, W = height, width
    return spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, (H, W, 3), np.uint8),
            "depth": spaces.Box(0.0, np.inf, (H, W), np.float32),
            "segmentation": spaces.Box(0, max_objects, (H, W), np.int32),
            "intrinsics": spaces.Box(-np.inf, np.inf, (3, 3), np.float64),
            "cam_to_world": spaces.Box(-np.inf, np.inf, (4, 4), np.float64),
            "robot_qpos": spaces.Box(-np.inf, np.inf, (9,), np.float64),
            "robot": spaces.Text(8),
        }
    )


def cell_action_space() -> spaces.Box:
    """The action space of the cell's envs: one grasp (:mod:`zerograsp_env.grasp`)."""
    low = np.array([-1.5, -1.5, -0.5, -1, -1, -1, -1, 0.0], dtype=np.float32)
    high = np.array([1.5, 1.5, 1.5, 1, 1, 1, 1, MAX_OPENING_M], dtype=np.float32)
    return spaces.Box(low, high, (ACTION_SIZE,), np.float32)


def observe_cell(sim, renderer: CameraRenderer, robot: str, depth_noise=None) -> dict:
    """One observation of the cell's camera (see :class:`ZeroGraspPickEnv`).

    Args:
        sim: The :class:`~zerograsp_env.simulation.CellSimulation` (``robot="panda"``) or
            :class:`~zerograsp_env.hand_execution.FloatingHandSimulation` (``"hand"``).
        renderer: The camera's renderer on ``sim.model``.
        robot: ``"panda"`` or ``"hand"`` (what ``robot_qpos`` holds).
        depth_noise: ``(H, W) depth [m] -> noisy depth``, or None for clean depth.
    """
    rgb = renderer.render_rgb(sim.data)
    depth = renderer.render_depth(sim.data)
    labels = sim.geom_to_object[renderer.render_geom_ids(sim.data)] + 1  # background geom -1 -> 0
    if depth_noise is not None:
        depth = depth_noise(depth)
    fingers = sim.data.qpos[sim.finger_qpos_adr]
    qpos = (np.concatenate([sim.arm_qpos_rad, fingers]) if robot == "panda"
            else np.concatenate([sim.drive_qpos, [0.0], fingers]))
    return {
        "rgb": rgb,
        "depth": depth.astype(np.float32),
        "segmentation": labels.astype(np.int32),
        "intrinsics": renderer.config.intrinsics(),
        "cam_to_world": cam_to_world_opencv(sim.model, sim.data, CAMERA_NAME),
        "robot_qpos": qpos.astype(np.float64),
        "robot": robot,
    }


class CellEnv(gym.Env):
    """What the cell's envs share: rendering, closing, the privileged ground truth, and taking
    objects the bookkeeping has removed out of the simulation.

    Subclasses set ``sim``, ``_renderer``, ``_obs`` and ``render_mode`` and implement
    :meth:`_bookkeeping` (the protocol object with ``objects`` and ``remaining_labels``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def _bookkeeping(self):
        """The episode's protocol (``objects``, ``remaining_labels``), None before ``reset``."""
        raise NotImplementedError

    def render(self):
        if self.render_mode == "rgb_array":
            return None if self._obs is None else self._obs["rgb"].copy()
        return None

    def close(self):
        self._close_renderer()
        self.sim = None

    def privileged_objects(self) -> list[PrivilegedObject]:
        """PRIVILEGED simulator ground truth (true meshes and poses) of the remaining objects.

        Only the ``oracle`` baseline may use this; a real robot has no such access.
        """
        book = self._bookkeeping()
        if self.sim is None or book is None:
            raise ZeroGraspError("call reset() first")
        return [
            PrivilegedObject(lab, self.sim.objects[lab - 1].name, self.sim.objects[lab - 1], self.sim.object_pose(lab - 1))
            for lab in book.remaining_labels
        ]

    def _remove_finished_objects(self) -> None:
        """Objects the bookkeeping has removed leave the simulation."""
        for obj in self._bookkeeping().objects:
            if obj.removed and obj.label - 1 not in self.sim.removed:
                self.sim.remove_object(obj.label - 1)

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _drop_scene(self) -> None:
        """Before a new scene: close the renderer, drop the simulation and hand the freed heap
        back to the system (:func:`zerograsp_env.allocator.release_freed_memory`), so resident
        memory stays flat over thousands of episodes."""
        self._close_renderer()
        self.sim = None
        release_freed_memory()


class ZeroGraspPickEnv(CellEnv):
    """A Franka Panda picks objects from clutter into a bin; one step = one grasp attempt.

    ## Description
    A table with a pick area, a drop bin beside it, and one fixed RGB-D camera (RealSense
    D435-like, 640x480) looking at the pick area. ``reset`` drops ``num_objects`` objects into
    the pick area and lets them settle; each ``step`` executes one grasp with Pinocchio IK and
    ruckig trajectories on position-servoed joints: pre-grasp 10 cm back along the approach,
    straight-line approach, close (grip force <= 70 N), lift 20 cm, carry to the bin, release,
    return home. World frame: origin at the robot base, z up, table top at z = 0.

    ## Action Space
    ``Box(8)`` float32: one grasp, see :mod:`zerograsp_env.grasp`.

    | index | meaning | unit |
    |-------|---------|------|
    | 0-2 | grasp position = centre between the finger pads, world frame | m |
    | 3-6 | gripper orientation quaternion (w, x, y, z), GraspNet convention: x approach, y closing | - |
    | 7 | finger opening for the approach, in [0, 0.08] | m |

    Use :meth:`Grasp.to_action`, :func:`action_from_pose` or
    :func:`actions_from_graspnet_array` to build actions. An invalid action (NaN/Inf, quaternion
    norm off 1 by more than 1e-3, width outside [0, 0.08] m) does not raise: the attempt fails
    with ``invalid_action`` and nothing moves.

    ## Observation Space
    ``Dict``:

    | key | shape, dtype | unit / meaning |
    |-----|--------------|----------------|
    | rgb | (H, W, 3) uint8 | colour image |
    | depth | (H, W) float32 | z-depth in m, 0 = no return |
    | segmentation | (H, W) int32 | 0 background, 1..N objects (labels fixed per episode) |
    | intrinsics | (3, 3) float64 | pinhole K, px |
    | cam_to_world | (4, 4) float64 | camera pose, OpenCV axes (x right, y down, z forward), m |
    | robot_qpos | (9,) float64 | 7 arm joints (rad), 2 finger joints (m); hand: 6 drive joints (m, rad), 0, 2 finger joints |
    | robot | str | "panda" or "hand" |

    ## Rewards
    1 for every object that ends in the drop bin during the step.

    ## Episode End
    Terminates when no object is left: an object is removed once it is in the bin or after
    ``max_attempts_per_object`` failed attempts (3, as in the paper's robot protocol).
    Registration adds a ``TimeLimit`` of 40 steps.

    Every attempt is attributed to the remaining object whose true surface is nearest to the
    grasp position (the one containing it, if any) (to the one with the fewest attempts if the position is not finite). Success =
    that object ends in the drop bin (not merely held after the lift). ``info["attempt"]``
    describes the step's attempt (object, attempt number, success, failure reason from
    :data:`zerograsp_env.executor.FAILURE_REASONS`), ``info["attempt_log"]`` all attempts so
    far, ``info["objects"]`` the per-object records.

    ## Arguments
    | argument | default | meaning |
    |----------|---------|---------|
    | num_objects | (3, 4) | objects per scene, an int or an inclusive (min, max) range |
    | object_dir | None | folder of mesh files (OBJ/STL/PLY/GLB/GLTF) instead of the built-in set |
    | object_scale | "keep" | "keep" (metric meshes) or "normalize" (arbitrary units) |
    | object_size_range_m | (0.05, 0.15) | longest extent drawn per object with "normalize" |
    | object_density_kg_m3 | 400 | density for the mass and inertia |
    | max_attempts_per_object | 3 | attempts before an object is removed |
    | depth_noise | False | stereo-like depth noise (:class:`DepthNoiseConfig`) |
    | width, height | 640, 480 | image size (the focal length scales with the width) |
    | render_mode | None | "rgb_array": ``render()`` returns the camera's colour image |
    | robot | "panda" | "panda" (the arm; success = in the bin) or "hand" (the clutter-removal protocol's free-floating hand, :mod:`zerograsp_env.hand_execution`; success = held after the retreat, the object is then removed) |

    ## Version History
    * v0: initial version.
    """

    def __init__(
        self,
        num_objects: int | tuple[int, int] = (3, 4),
        object_dir: str | Path | None = None,
        object_scale: str = "keep",
        object_size_range_m: tuple[float, float] = (0.05, 0.15),
        object_density_kg_m3: float = 400.0,
        max_attempts_per_object: int = 3,
        depth_noise: bool = False,
        width: int = 640,
        height: int = 480,
        render_mode: str | None = None,
        robot: str = "panda",
    ):
        lo, hi = (num_objects, num_objects) if np.isscalar(num_objects) else tuple(num_objects)
        if not 1 <= int(lo) <= int(hi) <= 12:
            raise ZeroGraspError(f"num_objects must be an int or (min, max) within 1..12, got {num_objects!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ZeroGraspError(
                f"unknown render_mode {render_mode!r}; valid: {[None, *self.metadata['render_modes']]}"
            )
        if robot not in ("panda", "hand"):
            raise ZeroGraspError(f"unknown robot {robot!r}; valid: ['panda', 'hand']")
        self.robot = robot
        self.num_objects_range = (int(lo), int(hi))
        self.render_mode = render_mode
        self.max_attempts_per_object = int(max_attempts_per_object)
        self.depth_noise = DepthNoiseConfig() if depth_noise else None
        camera = CameraConfig(width=width, height=height, focal_px=615.0 * width / 640.0)
        self.layout = CellLayout(camera=camera)
        self.pool = ObjectPool(
            object_dir,
            ObjectLoadConfig(
                scale=object_scale, size_range_m=tuple(object_size_range_m), density_kg_m3=object_density_kg_m3
            ),
        )
        self.pool.prepare()  # a new folder is converted here, in parallel (a warm one costs ms)
        self.ik = PandaIK()
        self.executor = GraspExecutor(self.ik, ExecutionConfig())
        self.hand_executor = FloatingHandExecutor(FloatingHandConfig())
        self.clutter = ClutterConfig()

        self.observation_space = cell_observation_space(height, width, hi)
        self.action_space = cell_action_space()

        self.sim: CellSimulation | FloatingHandSimulation | None = None
        self._renderer: CameraRenderer | None = None
        self.protocol: PickProtocol | None = None
        self.last_execution: ExecutionResult | None = None
        self._obs: dict | None = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        lo, hi = self.num_objects_range
        n = int(rng.integers(lo, hi + 1))
        assets = self.pool.sample(n, rng)
        self._drop_scene()
        self.sim = (CellSimulation(self.layout, assets) if self.robot == "panda"
                    else FloatingHandSimulation(assets, self.layout))
        self._renderer = CameraRenderer(self.sim.model, CAMERA_NAME, self.layout.camera)
        self.protocol = PickProtocol([a.name for a in assets], self.max_attempts_per_object)
        unplaced = drop_and_settle(self.sim, rng, self.clutter)
        for i in unplaced:
            self.protocol.mark_removed(i + 1, success=False, reason="not_placed")
        self.last_execution = None
        self._obs = self._observe()
        return self._obs, self._info(None)

    def step(self, action):
        if self.sim is None or self.protocol is None:
            raise ZeroGraspError("call reset() before step()")
        if self.protocol.done:
            raise ZeroGraspError("the episode has terminated (no object left); call reset()")
        t_wall = time.perf_counter()
        t_sim = self.sim.data.time
        action = np.asarray(action)
        detail = invalid_action_reason(action)
        reason = None if detail is None else "invalid_action"
        label = self._attribute(action)
        result = ExecutionResult()
        picked: list[int] = []
        lost: list[int] = []
        if reason is None:
            grasp = Grasp.from_action(action)
            state = self.sim.get_state()
            try:
                if self.robot == "panda":
                    result = self.executor.execute(self.sim, grasp)
                    reason = result.reason
                else:
                    result, reason = self._execute_hand(grasp)
            except PhysicsError:
                self.sim.set_state(state)
                self._reset_robot()
                reason = "physics_error"
            picked, lost = self._bin_and_lost()
            if self.robot == "hand" and getattr(result, "success", False):
                picked.append(result.grasped_object + 1)
        success = label in picked
        if not success and reason is None:
            reason = "missed_target" if picked else "slipped"
        rec = self.protocol.record(
            label, success, reason, sim_time_s=float(self.sim.data.time - t_sim), detail=detail
        )
        result.wall_time_s = time.perf_counter() - t_wall
        for other in picked:
            if other != label:
                self.protocol.mark_removed(other, success=True)
        for other in lost:  # knocked off the table or out of the camera's pick area for good
            self.protocol.mark_removed(other, success=False, reason="left_pick_area")
        self._remove_finished_objects()  # e.g. objects that used up their attempts
        self.last_execution = result
        self._obs = self._observe()
        reward = float(len(picked))
        terminated = self.protocol.done
        return self._obs, reward, terminated, False, self._info(rec)

    # ------------------------------------------------------------------ helpers
    def _bookkeeping(self) -> PickProtocol | None:
        return self.protocol

    def _reset_robot(self) -> None:
        if self.robot == "panda":
            self.sim.reset_robot()
        else:
            self.sim.park_hand()

    def _execute_hand(self, grasp: Grasp):
        """The clutter-removal protocol's hand grasp; the grasped object leaves the cell."""
        result = self.hand_executor.execute(self.sim, grasp)
        self.sim.park_hand()
        if result.success:
            self.sim.remove_object(result.grasped_object)
        self.sim.settle([i for i in range(self.sim.num_objects) if i not in self.sim.removed], 2.0)
        return result, result.failure_reason

    def _observe(self) -> dict:
        cfg, focal = self.depth_noise, self.layout.camera.focal_px
        noise = None if cfg is None else (lambda depth: apply_depth_noise(depth, focal, self.np_random, cfg))
        return observe_cell(self.sim, self._renderer, self.robot, noise)

    def _attribute(self, action: np.ndarray) -> int:
        """Label of the remaining object an attempt counts against."""
        remaining = self.protocol.remaining_labels
        pos = np.asarray(action, dtype=float).reshape(-1)[:3] if np.size(action) >= 3 else np.full(3, np.nan)
        if not np.all(np.isfinite(pos)):
            return min(remaining, key=lambda lab: (self.protocol.objects[lab - 1].attempts, lab))

        def signed_distance(lab: int) -> float:
            """Distance from ``pos`` to the object's true surface, negative inside it [m]."""
            T = self.sim.object_pose(lab - 1)
            local = (pos - T[:3, 3]) @ T[:3, :3]  # grasp position in the object frame
            mesh = self.sim.objects[lab - 1].trimesh()
            return -float(trimesh.proximity.signed_distance(mesh, local[None])[0])

        return min(remaining, key=signed_distance)

    def _bin_and_lost(self) -> tuple[list[int], list[int]]:
        """Labels of remaining objects now in the bin, and of those that fell off the table."""
        picked, lost = [], []
        for lab in self.protocol.remaining_labels:
            p = self.sim.object_position(lab - 1)
            if self.layout.in_bin(p):
                picked.append(lab)
            elif not self.layout.on_table(p) or not self.layout.near_pick_area(p):
                lost.append(lab)
        return picked, lost

    def _info(self, rec) -> dict:
        proto = self.protocol
        return {
            "attempt": None if rec is None else rec.as_dict(),
            "attempt_log": [a.as_dict() for a in proto.attempts],
            "objects": [o.as_dict() for o in proto.objects],
            "object_names": [o.name for o in proto.objects],
            "remaining_labels": list(proto.remaining_labels),
        }
