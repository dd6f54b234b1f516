"""Measure label quality: execute stored valid grasps with the real arm in the pick cell.

Example::

    python -m policy.data.label_quality --data data/zg --split train --grasps 120 --seed 0

For a random sample of dataset scenes, the objects are put back at their stored (settled)
poses in the pick cell; a random stored valid grasp of a random object is executed with the
pick env's execution stack (pre-grasp, approach, close, lift, carry, release). Grasps the arm
cannot reach (a label is for a free hand, reachability is the arm's) are counted separately and
replaced by another sample. Success = the object ends in the drop bin, as in the env.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

__all__ = ["measure_label_quality", "main"]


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

    manifest = Manifest(data)
    cfg = manifest.data["config"]
    library = ObjectLibrary(_library_config(cfg))
    index = SceneIndex(data, split)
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m policy.data.label_quality", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--grasps", type=int, default=120)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    res = measure_label_quality(args.data, args.split, args.grasps, args.seed)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    import zerograsp_env  # noqa: F401

    sys.exit(main())
