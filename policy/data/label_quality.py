"""Measure label quality: execute stored valid grasps with the real arm in the pick cell.

Example (``zerograsp-label-quality``, or ``python -m policy.data.label_quality``)::

    zerograsp-label-quality --data data/zg --split train --grasps 120 --seed 0 [--json FILE.json]

For a random sample of dataset scenes, the objects are put back at their stored (settled)
poses in the pick cell; a random stored valid grasp of a random object is executed with the
pick env's execution stack (pre-grasp, approach, close, lift, carry, release). Grasps the arm
cannot reach (a label is for a free hand, reachability is the arm's) are counted separately and
replaced by another sample. Success = the object ends in the drop bin, as in the env.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zerograsp_env.cache import atomic_write_bytes
from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

__all__ = ["LabelQualityConfig", "build_parser", "measure_label_quality", "main"]


@dataclass(frozen=True)
class LabelQualityConfig:
    """Which stored grasps ``zerograsp-label-quality`` executes.

    Attributes:
        data: Dataset directory (required; zerograsp-generate --out).
        split: Dataset split (train, val, test).
        grasps: Reachable grasps to execute.
        seed: Seed of the scene and grasp picks.
    """

    data: str | None = None
    split: str = "train"
    grasps: int = 120
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.data:
            raise ZeroGraspError("--data DIR is required (a generated dataset)")
        if self.grasps < 1:
            raise ZeroGraspError(f"--grasps must be >= 1, got {self.grasps}")


def measure_label_quality(data: str | Path, split: str, grasps: int, seed: int = 0, progress: bool = True) -> dict:
    """Execute ``grasps`` reachable stored grasps; returns success rate and failure reasons."""
    from tqdm import tqdm

    from zerograsp_env.errors import PhysicsError
    from zerograsp_env.executor import GraspExecutor
    from zerograsp_env.grasp import Grasp, actions_from_graspnet_array
    from zerograsp_env.ik import PandaIK
    from zerograsp_env.scene import CellLayout
    from zerograsp_env.simulation import CellSimulation

    from .dataset import SceneIndex
    from .library import ObjectLibrary
    from .shards import Manifest

    index = SceneIndex(data, split)  # checks the folder and the split (clear errors)
    manifest = Manifest(data)
    cfg = manifest.data["config"]
    library = ObjectLibrary(_library_config(cfg))
    rng = np.random.default_rng(seed)
    executor = GraspExecutor(PandaIK())
    outcomes, unreachable, tried = Counter(), 0, 0
    bar = tqdm(total=grasps, desc="label check", disable=not progress)
    while sum(outcomes.values()) < grasps and tried < 50 * grasps:
        tried += 1
        scene = index.load_scene(int(rng.integers(len(index))))
        rows = scene["grasp_rows"]
        if len(rows) == 0:
            continue
        row = rows[int(rng.integers(len(rows)))]
        k = int(row[16])
        ids = list(scene["object_ids"])
        assets = [library.asset(i) for i in ids]
        sim = CellSimulation(CellLayout(), assets)
        for j, T in enumerate(scene["poses"]):
            if scene["placed"][j]:
                q = np.zeros(4)
                import mujoco

                mujoco.mju_mat2Quat(q, T[:3, :3].reshape(-1))
                sim.set_object_pose(j, T[:3, 3], q)
            else:
                sim.remove_object(j)
        sim.step(100)
        grasp = Grasp.from_action(actions_from_graspnet_array(row[None])[0])
        if executor.plan_approach(sim.arm_qpos_rad, grasp) is None:
            unreachable += 1
            continue
        try:
            res = executor.execute(sim, grasp)
            reason = res.reason
        except PhysicsError:
            reason = "physics_error"
        success = sim.layout.in_bin(sim.object_position(k))
        outcomes["success" if success else (reason or "slipped")] += 1
        bar.update()
    bar.close()
    n = sum(outcomes.values())
    return {
        "executed": n,
        "success_rate": round(outcomes["success"] / max(n, 1), 4),
        "outcomes": dict(outcomes),
        "unreachable_skipped": unreachable,
        "reachable_fraction": round(n / max(n + unreachable, 1), 4),
    }


def _library_config(cfg: dict):
    from .library import LibraryConfig

    lib = dict(cfg["library"])
    return LibraryConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in lib.items()})


def build_parser():
    """The ``zerograsp-label-quality`` parser: :class:`LabelQualityConfig`, ``--json``, ``--quiet``."""
    p = config_parser(LabelQualityConfig, prog="zerograsp-label-quality", description=__doc__.split("\n")[0],
                      choices={"split": ("train", "val", "test")})
    p.add_argument("--json", default=None, metavar="FILE.json", help="also write the result here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-label-quality --data DIR [--split train] [--grasps 120] [--json FILE.json]``."""
    args = build_parser().parse_args(argv)
    cfg = config_from_args(LabelQualityConfig, args)
    res = measure_label_quality(cfg.data, cfg.split, cfg.grasps, cfg.seed, progress=not args.quiet)
    print(json.dumps(res, indent=2))
    if args.json:
        atomic_write_bytes(Path(args.json), json.dumps(res, indent=2).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
