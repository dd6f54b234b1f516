"""``ZeroGraspClutterRemoval-v0``: the VGN / GIGA clutter-removal benchmark in the cell."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from .camera import CameraRenderer, apply_dex_noise
from .clutter_removal_scenes import (
    ClutterRemovalWorkspace,
    ClutterScene,
    PackedConfig,
    PileConfig,
    generate_packed,
    generate_pile,
    giga_side_camera,
    place_clutter_scene,
)
from .errors import PhysicsError, ZeroGraspError
from .executor import ExecutionConfig, GraspExecutor
from .grasp import Grasp, invalid_action_reason
from .hand_execution import FloatingHandConfig, FloatingHandExecutor, FloatingHandSimulation
from .ik import PandaIK
from .object_pool import ObjectPool
from .objects import ObjectLoadConfig
from .pick_v0 import CellEnv, cell_action_space, cell_observation_space, observe_cell
from .protocol import ClutterRemovalRound
from .scene import CAMERA_NAME, CellLayout
from .simulation import CellSimulation

__all__ = ["ROBOTS", "SCENES", "ZeroGraspClutterRemovalEnv", "is_no_grasp"]

#: Scene types of the benchmark.
SCENES = ("pile", "packed")
#: Robots that execute the grasps: the protocol's free-floating hand, or the arm with IK.
ROBOTS = ("hand", "panda")
#: Objects settle at most this long after a grasp (per round of removals) before the next view [s].
_REST_TIMEOUT_S = 2.0


def is_no_grasp(action: np.ndarray) -> bool:
    """Whether ``action`` says "no grasp proposed": every entry NaN (ends the round)."""
    a = np.asarray(action, dtype=float).reshape(-1)
    return a.size > 0 and bool(np.all(np.isnan(a)))


class ZeroGraspClutterRemovalEnv(CellEnv):
    """Clear a pile or packed scene of household objects; one step = one grasp.

    ## Description
    The clutter-removal protocol of VGN (CoRL 2020) and GIGA (RSS 2021), in this project's
    cell: a 0.30 m workspace cube on the table (:class:`ClutterRemovalWorkspace`, table one
    finger depth above its floor), ``pile`` or ``packed`` scenes of ``num_objects`` objects
    (:func:`generate_pile` / :func:`generate_packed`, with their scale ranges), GIGA's single
    side-view camera (640 x 480, fx = fy = 540 px, :func:`giga_side_camera`) with its "dex"
    depth noise (:func:`zerograsp_env.camera.apply_dex_noise`, on by default). A *round* is
    one scene: grasps are executed until the round's termination rule fires.

    ``robot="hand"`` (default, as the published protocol): the free-floating Panda hand of
    :mod:`zerograsp_env.hand_execution` (the arm's fingers, pads, 70 N grip and closing speed,
    a 6-DoF servo drive; the approach is simulated and aborts on contact): pre-grasp 5 cm back,
    approach, close, retreat 10 cm; success = a finger touches an object and the fingers are
    open more than 10 % of 0.08 m; the grasped object is then removed. ``robot="panda"``: the
    arm with Pinocchio IK and ruckig (:class:`~zerograsp_env.executor.GraspExecutor`), success
    = an object ends in the drop bin.

    After every grasp the hand is parked (the arm goes home), the objects settle (at most 2 s)
    and objects whose centre of mass left the workspace cube are removed (they do not count as
    cleared).

    ## Action Space
    ``Box(8)`` float32: one grasp (:mod:`zerograsp_env.grasp`), as ``ZeroGraspPick-v0``. An
    action of 8 NaNs means "no grasp proposed" and ends the round (not counted as a grasp); any
    other invalid action is a failed grasp (``invalid_action``).

    ## Observation Space
    As ``ZeroGraspPick-v0``: ``rgb`` (480, 640, 3) uint8, ``depth`` (480, 640) float32 [m],
    ``segmentation`` (480, 640) int32 (0 background, 1..N objects, fixed for the round),
    ``intrinsics`` (3, 3), ``cam_to_world`` (4, 4) (OpenCV axes, world frame [m]) and
    ``robot_qpos`` (9,): the arm's 7 joints [rad] and 2 finger joints [m] with ``panda``; with
    ``hand``, the 6 drive joints (TCP x, y, z [m], ZXY Euler angles [rad]), 0, and the 2 finger
    joints [m]; ``robot`` (str): ``"hand"`` or ``"panda"`` (policies skip the arm's reachability
    checks for the hand).

    ## Rewards
    1 per successful grasp.

    ## Episode End
    Terminates when the table is clear, when no grasp is proposed, or after
    ``max_consecutive_failures`` failed grasps in a row (default 2, the released code of VGN and
    GIGA: ``MAX_CONSECUTIVE_FAILURES = 2``, its failure counter starts at 1 and is reset to 1
    after any grasp that is not a second failure in a row). Registration adds a ``TimeLimit`` of
    20 grasps.
    ``info["round"]`` holds the round's bookkeeping (:meth:`ClutterRemovalRound.summary`:
    ``grasps``, ``successes``, ``objects_presented``, ``objects_cleared``, ``gsr``, ``dr``,
    ``termination``), ``info["attempt"]`` the step's grasp, ``info["attempt_log"]`` all grasps.

    ## Arguments
    | argument | default | meaning |
    |----------|---------|---------|
    | scene | "packed" | "pile" or "packed" |
    | object_dir | None | folder of URDFs (or meshes) to draw objects from; None: built-in set |
    | robot | "hand" | "hand" (free-floating hand) or "panda" (the arm) |
    | num_objects | 5 | objects per scene (a packed scene may hold fewer) |
    | depth_noise | True | GIGA's "dex" depth noise |
    | max_consecutive_failures | 2 | the round's termination rule |
    | object_density_kg_m3 | 400 | density of objects whose file gives no mass |
    | render_mode | None | "rgb_array": ``render()`` returns the camera's colour image |

    ## Version History
    * v0: initial version.
    """

    def __init__(
        self,
        scene: str = "packed",
        object_dir: str | Path | None = None,
        robot: str = "hand",
        num_objects: int = 5,
        depth_noise: bool = True,
        max_consecutive_failures: int = 2,
        object_density_kg_m3: float = 400.0,
        render_mode: str | None = None,
    ):
        if scene not in SCENES:
            raise ZeroGraspError(f"unknown scene {scene!r}; valid: {list(SCENES)}")
        if robot not in ROBOTS:
            raise ZeroGraspError(f"unknown robot {robot!r}; valid: {list(ROBOTS)}")
        if not 1 <= int(num_objects) <= 12:
            raise ZeroGraspError(f"num_objects must be within 1..12, got {num_objects!r}")
        if int(max_consecutive_failures) < 1:
            raise ZeroGraspError(f"max_consecutive_failures must be >= 1, got {max_consecutive_failures!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ZeroGraspError(
                f"unknown render_mode {render_mode!r}; valid: {[None, *self.metadata['render_modes']]}"
            )
        self.scene_kind = scene
        self.robot = robot
        self.num_objects = int(num_objects)
        self.depth_noise = bool(depth_noise)
        self.max_consecutive_failures = int(max_consecutive_failures)
        self.render_mode = render_mode
        self.workspace = ClutterRemovalWorkspace()
        self.layout = CellLayout(camera=giga_side_camera(self.workspace))
        self.pool = ObjectPool(object_dir, ObjectLoadConfig(density_kg_m3=object_density_kg_m3))
        self.pool.prepare()  # a new folder is converted here, in parallel (a warm one costs ms)
        self.scene_config = (PileConfig(num_objects=self.num_objects) if scene == "pile"
                             else PackedConfig(num_objects=self.num_objects))
        self.hand_executor = FloatingHandExecutor(FloatingHandConfig())
        self.arm_executor = GraspExecutor(PandaIK(), ExecutionConfig()) if robot == "panda" else None

        cam = self.layout.camera
        self.observation_space = cell_observation_space(cam.height, cam.width, 12)
        self.action_space = cell_action_space()

        self.sim: CellSimulation | FloatingHandSimulation | None = None
        self.scene: ClutterScene | None = None
        self.round: ClutterRemovalRound | None = None
        #: Executor result of the last grasp (FloatingHandResult or ExecutionResult), for display.
        self.last_execution = None
        #: Wall-clock time of the last step [s].
        self.last_wall_time_s = 0.0
        self._renderer: CameraRenderer | None = None
        self._obs: dict | None = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        generate = generate_pile if self.scene_kind == "pile" else generate_packed
        for _ in range(10):  # a scene whose objects all left the workspace is drawn again
            scene = generate(self.pool, rng, self.workspace, self.layout, self.scene_config)
            if scene.num_objects:
                break
        else:
            raise ZeroGraspError(f"10 {self.scene_kind} scenes in a row came out empty; check the objects")
        # The env needs the scene's assets and poses only: its generation model (MjModel + MjData,
        # ~50 MB with the cell's meshes) goes now, with the previous round, before the freed heap
        # is handed back (else it is freed after the trim and stays resident for the round).
        scene = dataclasses.replace(scene, generation_sim=None)
        self._drop_scene()
        self.scene = scene
        assets = list(scene.assets)
        self.sim = FloatingHandSimulation(assets, self.layout) if self.robot == "hand" else CellSimulation(self.layout, assets)
        place_clutter_scene(self.sim, scene)
        self._renderer = CameraRenderer(self.sim.model, CAMERA_NAME, self.layout.camera)
        self.round = ClutterRemovalRound(scene.names, self.max_consecutive_failures)
        self.last_execution = None
        self._obs = self._observe()
        return self._obs, self._info(None)

    def step(self, action):
        if self.sim is None or self.round is None:
            raise ZeroGraspError("call reset() before step()")
        if self.round.done:
            raise ZeroGraspError(f"the round has ended ({self.round.termination}); call reset()")
        action = np.asarray(action)
        if is_no_grasp(action):
            self.round.update_termination(no_grasp=True)
            return self._obs, 0.0, True, False, self._info(None)
        t_wall, t_sim = time.perf_counter(), self.sim.data.time
        detail = invalid_action_reason(action)
        success, reason, label, cleared = False, "invalid_action", None, []
        if detail is None:
            grasp = Grasp.from_action(action)
            state = self.sim.get_state()
            try:
                success, reason, label, cleared = self._execute(grasp)
            except PhysicsError:
                self.sim.set_state(state)
                success, reason, label, cleared = False, "physics_error", self._nearest_object(grasp.position_world_m), []
        rec = self.round.record(label, success, reason, sim_time_s=float(self.sim.data.time - t_sim), detail=detail)
        for other in cleared:  # objects that went along into the bin (arm): cleared too
            obj = self.round.objects[other - 1]
            if not obj.removed:
                obj.success = obj.removed = True
        self._remove_finished_objects()
        try:
            self._settle_and_remove_outside()
        except PhysicsError:
            for lab in self.round.remaining_labels:
                self.round.remove(lab, "physics_error")
                self.sim.remove_object(lab - 1)
        self.round.update_termination()
        self.last_wall_time_s = time.perf_counter() - t_wall
        self._obs = self._observe()
        return self._obs, float(success), self.round.done, False, self._info(rec)

    # ------------------------------------------------------------------ helpers
    def _drop_scene(self) -> None:
        """Before a new round: drop the previous round's scene, bookkeeping, observation and
        execution result too, so that their memory is free when
        :meth:`CellEnv._drop_scene` hands the freed heap back to the system."""
        self.scene = self.round = self._obs = self.last_execution = None
        super()._drop_scene()

    def _bookkeeping(self) -> ClutterRemovalRound | None:
        return self.round

    def _execute(self, grasp: Grasp) -> tuple[bool, str | None, int | None, list[int]]:
        """Run the grasp; (success, failure reason, label it counts against, other cleared labels)."""
        sim = self.sim
        if self.robot == "hand":
            res = self.hand_executor.execute(sim, grasp)
            self.last_execution = res
            sim.park_hand()
            if res.success:
                return True, None, res.grasped_object + 1, []
            return False, res.failure_reason, self._nearest_object(grasp.position_world_m), []
        res = self.arm_executor.execute(sim, grasp)
        self.last_execution = res
        in_bin = [lab for lab in self.round.remaining_labels if self.layout.in_bin(sim.object_position(lab - 1))]
        if in_bin:
            target = self._nearest_object_of(grasp.position_world_m, in_bin)
            return True, None, target, [lab for lab in in_bin if lab != target]
        return False, res.reason or "slipped", self._nearest_object(grasp.position_world_m), []

    def _nearest_object(self, position_m: np.ndarray) -> int | None:
        return self._nearest_object_of(position_m, self.round.remaining_labels)

    def _nearest_object_of(self, position_m: np.ndarray, labels: list[int]) -> int | None:
        """The label among ``labels`` whose centre of mass is nearest to ``position_m``."""
        if not labels:
            return None
        p = np.asarray(position_m, dtype=float)
        return min(labels, key=lambda lab: float(np.linalg.norm(self.sim.object_position(lab - 1) - p)))

    def _settle_and_remove_outside(self) -> None:
        """Let the objects rest (at most 2 s per round of removals), remove those outside the cube."""
        for _ in range(len(self.round.objects) + 1):
            remaining = [lab - 1 for lab in self.round.remaining_labels]
            self.sim.settle(remaining, _REST_TIMEOUT_S)
            out = [i for i in remaining if not self.workspace.contains(self.sim.object_position(i))]
            for i in out:
                self.round.remove(i + 1, "left_workspace")
                self.sim.remove_object(i)
            if not out:
                return

    def _observe(self) -> dict:
        noise = (lambda depth: apply_dex_noise(depth, self.np_random)) if self.depth_noise else None
        return observe_cell(self.sim, self._renderer, self.robot, noise)

    def _info(self, rec: dict | None) -> dict:
        rnd = self.round
        return {
            "attempt": rec,
            "attempt_log": list(rnd.attempts),
            "objects": [o.as_dict() for o in rnd.objects],
            "object_names": [o.name for o in rnd.objects],
            "remaining_labels": list(rnd.remaining_labels),
            "round": rnd.summary(),
        }

