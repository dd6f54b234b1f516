"""Label quality: execute random labelled positives and negatives of held-out scenes, hand and arm.

Example (``zerograsp-label-quality``, or ``python -m zerograsp_env.evaluation.label_quality``)::

    zerograsp-label-quality --data data/zg --split val --grasps 100 --robots hand,panda --json FILE.json

A labelled try of a scene (:mod:`policy.data.scenes`) is a positive when it succeeded when the
object was labelled and its hand is clear of the table and the other objects in this scene; a
negative when it failed and is clear (a try blocked in the scene is a negative too, but a
trivial one, so it is not sampled). For each robot, ``grasps`` positives and ``grasps``
negatives are drawn (scene uniformly, then an object with a try of that class, then the try)
and executed in the scene rebuilt at its stored poses:

* ``hand``: the free-floating hand with the benchmark's protocol
  (:class:`~zerograsp_env.hand_execution.FloatingHandConfig` defaults: contacts on the approach
  stop the hand, no shake), success = the labelled object is in the hand after the retreat;
* ``panda``: the arm in the pick cell (:class:`~zerograsp_env.executor.GraspExecutor`: plan,
  approach, close, lift, carry, release), success = the labelled object ends in the bin. Tries
  the arm cannot reach (a label is for a free hand) are counted and replaced by another draw.

Reported per robot and class: the success rate with a 95 % bootstrap interval over scenes, the
outcomes, and for negatives the success rate per stored failure (collision, empty, slipped).
"""

from __future__ import annotations

import functools
import json
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from policy.data.dataset import SceneIndex
from policy.data.executed_labels import OUTCOMES
from policy.data.object_sets import ObjectSet, ObjectSetConfig
from policy.data.library import LibraryConfig
from policy.data.scenes import grasp_set_from_record

from ..cache import atomic_write_bytes
from ..clutter_removal_v0 import ROBOTS
from ..cli import command, config_from_args, config_parser
from ..errors import PhysicsError, ZeroGraspError
from .statistics import bootstrap_ci

__all__ = [
    "ROBOTS",
    "LabelQualityConfig",
    "build_parser",
    "hand_outcome",
    "hand_simulation",
    "main",
    "measure_label_quality",
    "place_scene",
    "scene_asset_loader",
]


@dataclass(frozen=True)
class LabelQualityConfig:
    """Which labelled tries ``zerograsp-label-quality`` executes.

    Attributes:
        data: Dataset directory (required; zerograsp-generate --out).
        split: Dataset split (held-out scenes: ``val``).
        grasps: Positives, and as many negatives, executed per robot.
        robots: Robots (:data:`ROBOTS`).
        seed: Seed of the draws.
    """

    data: str | None = None
    split: str = "val"
    grasps: int = 100
    robots: tuple[str, ...] = ROBOTS
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.data:
            raise ZeroGraspError("--data DIR is required (a generated dataset)")
        if self.grasps < 1:
            raise ZeroGraspError(f"--grasps must be >= 1, got {self.grasps}")
        if not self.robots or any(r not in ROBOTS for r in self.robots):
            raise ZeroGraspError(f"--robots must be a non-empty subset of {list(ROBOTS)}, got {list(self.robots)}")


def object_set_config(config: dict) -> ObjectSetConfig:
    """The :class:`ObjectSetConfig` stored in a dataset manifest (``config["object_set"]``)."""
    raw = dict(config["object_set"])
    lib = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.pop("library").items()}
    return ObjectSetConfig(library=LibraryConfig(**lib), **raw)


def place_scene(sim, scene: dict) -> None:
    """Put the objects of ``sim`` at a stored scene's poses and remove the unplaced ones.

    Args:
        sim: A :class:`~zerograsp_env.simulation.SimulationBase` built from the scene's assets
            (object ``j`` = ``scene["object_ids"][j]``).
        scene: :meth:`SceneIndex.load_scene` dict: ``poses`` (N, 4, 4) object-to-world [m],
            ``placed`` (N,) bool.
    """
    for j, T in enumerate(scene["poses"]):
        if scene["placed"][j]:
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, np.asarray(T[:3, :3], dtype=float).reshape(-1))
            sim.set_object_pose(j, T[:3, 3], q)
        else:
            sim.remove_object(j)
    mujoco.mj_forward(sim.model, sim.data)


def scene_asset_loader(index: SceneIndex):
    """``assets(scene) -> [ObjectAsset]``: the assets of a scene's objects, in its order, each
    object of the dataset's object set built once (cached)."""
    objects = ObjectSet(object_set_config(index.config))
    asset_of = functools.lru_cache(maxsize=None)(objects.asset)
    return lambda scene: [asset_of(i) for i in scene["object_ids"]]


def hand_simulation(assets, scene: dict):
    """A :class:`~zerograsp_env.hand_execution.FloatingHandSimulation` of the cell with the
    scene's objects at their stored poses (the hand parked 2 m above the table)."""
    from ..hand_execution import FloatingHandSimulation
    from ..scene import CellLayout

    sim = FloatingHandSimulation(assets, CellLayout())
    place_scene(sim, scene)
    return sim


def hand_outcome(executor, sim, k: int, grasp) -> tuple[str, bool]:
    """Execute ``grasp`` (world frame) with the free-floating hand in ``sim``; success = object
    ``k`` (scene index) is in the hand after the retreat.

    Args:
        executor: :class:`~zerograsp_env.hand_execution.FloatingHandExecutor`.
        sim: Its simulation, in the state to grasp from (see :func:`hand_simulation`).
        k: Index of the object the grasp is aimed at.
        grasp: :class:`~zerograsp_env.grasp.Grasp`.

    Returns:
        ``(outcome, success)``: outcome ``"success"``, a
        :data:`~zerograsp_env.hand_execution.HAND_FAILURE_REASONS` entry, or ``"other_object"``.

    Raises:
        PhysicsError: The simulation diverged.
    """
    res = executor.execute(sim, grasp)
    ok = bool(res.success and res.grasped_object == k)
    return ("success" if ok else (res.failure_reason or "other_object")), ok


class _Executor:
    """Rebuilds a scene for one robot and executes one grasp there."""

    def __init__(self, robot: str):
        from ..executor import GraspExecutor
        from ..hand_execution import FloatingHandExecutor
        from ..ik import PandaIK

        self.robot = robot
        self.arm = GraspExecutor(PandaIK()) if robot == "panda" else None
        self.hand = FloatingHandExecutor() if robot == "hand" else None

    def run(self, assets, scene: dict, k: int, grasp) -> tuple[str | None, bool]:
        """(outcome or None if unreachable, success)."""
        from ..scene import CellLayout
        from ..simulation import CellSimulation

        if self.robot == "hand":
            return hand_outcome(self.hand, hand_simulation(assets, scene), k, grasp)
        sim = CellSimulation(CellLayout(), assets)
        place_scene(sim, scene)
        if self.arm.plan_approach(sim.arm_qpos_rad, grasp) is None:
            return None, False
        res = self.arm.execute(sim, grasp)
        ok = bool(sim.layout.in_bin(sim.object_position(k)))
        return ("success" if ok else (res.reason or "dropped")), ok


def measure_label_quality(data: str | Path, split: str = "val", grasps: int = 100, robots=ROBOTS, seed: int = 0,
                          progress: bool = True) -> dict:
    """Execute ``grasps`` positives and ``grasps`` negatives per robot; see the module docstring.

    Returns:
        Per robot: ``positives`` / ``negatives`` with ``executed``, ``success_rate``, ``ci95``,
        ``outcomes``, (negatives) ``success_rate_by_label``; ``unreachable_skipped`` (arm).
    """
    from tqdm import tqdm

    from ..grasp import Grasp, actions_from_graspnet_array

    index = SceneIndex(data, split)  # checks the folder and the split (clear errors)
    assets_of = scene_asset_loader(index)  # each object loaded once
    out: dict = {"data": str(data), "split": split, "scenes": len(index), "seed": seed}
    for robot in robots:
        rng = np.random.default_rng([seed, ROBOTS.index(robot)])
        executor = _Executor(robot)
        result = {}
        unreachable = 0
        for positive in (True, False):
            per_scene: dict[int, list[float]] = defaultdict(list)
            outcomes, by_label = Counter(), defaultdict(list)
            tried = 0
            bar = tqdm(total=grasps, desc=f"{robot} {'positives' if positive else 'negatives'}", disable=not progress)
            while sum(outcomes.values()) < grasps and tried < 50 * grasps:
                tried += 1
                s = int(rng.integers(len(index)))
                scene = index.load_scene(s)
                pools = []
                for k, oid in enumerate(scene["object_ids"]):
                    rec = index.object_record(oid)
                    ok = rec["grasp_physics_ok"] == 1
                    pool = np.nonzero(scene["objects"][k]["clear"] & (ok if positive else ~ok))[0]
                    if len(pool):
                        pools.append((k, pool))
                if not pools:
                    continue
                k, pool = pools[int(rng.integers(len(pools)))]
                g = int(pool[int(rng.integers(len(pool)))])
                rec = index.object_record(scene["object_ids"][k])
                tries = grasp_set_from_record(rec).subset([g]).transformed(scene["poses"][k])
                grasp = Grasp.from_action(actions_from_graspnet_array(tries.to_graspnet_rows(object_id=k))[0])
                assets = assets_of(scene)
                try:
                    outcome, ok = executor.run(assets, scene, k, grasp)
                except PhysicsError:
                    outcome, ok = "physics_error", False
                if outcome is None:
                    unreachable += 1
                    continue
                outcomes[outcome] += 1
                per_scene[s].append(float(ok))
                by_label[OUTCOMES[int(rec["grasp_outcome"][g])]].append(ok)
                bar.update()
            bar.close()
            n = sum(outcomes.values())
            ci = bootstrap_ci(list(per_scene.values()), seed=seed) if n else None
            entry = {
                "executed": n,
                "success_rate": round(outcomes["success"] / max(n, 1), 4),
                "ci95": [round(ci.low, 4), round(ci.high, 4)] if ci else None,
                "outcomes": dict(outcomes),
            }
            if not positive:
                entry["success_rate_by_label"] = {k: {"executed": len(v), "success_rate": round(float(np.mean(v)), 4)}
                                                  for k, v in sorted(by_label.items())}
            result["positives" if positive else "negatives"] = entry
        if robot == "panda":
            result["unreachable_skipped"] = unreachable
        out[robot] = result
    return out


def build_parser():
    """The ``zerograsp-label-quality`` parser: :class:`LabelQualityConfig`, ``--json``, ``--quiet``."""
    p = config_parser(LabelQualityConfig, prog="zerograsp-label-quality", description=__doc__.split("\n")[0],
                      choices={"split": ("train", "val", "test")})
    p.add_argument("--json", default=None, metavar="FILE.json", help="also write the result here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-label-quality --data DIR [--split val] [--grasps 100] [--robots hand,panda] [--json FILE]``."""
    args = build_parser().parse_args(argv)
    cfg = config_from_args(LabelQualityConfig, args)
    res = measure_label_quality(cfg.data, cfg.split, cfg.grasps, cfg.robots, cfg.seed, progress=not args.quiet)
    print(json.dumps(res, indent=2))
    if args.json:
        atomic_write_bytes(Path(args.json), json.dumps(res, indent=2).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
