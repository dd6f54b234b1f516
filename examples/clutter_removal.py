"""Clutter removal (the VGN / GIGA benchmark) with a policy of your choice, one round at a time.

A round is one episode of ``ZeroGraspClutterRemoval-v0``: a pile or packed scene of 5 objects in
the 0.30 m workspace, seen by GIGA's side-view camera with its "dex" depth noise, cleared by the
free-floating Panda hand (``robot="hand"``) or the arm (``robot="panda"``) until the table is
clear, no grasp is proposed, or two grasps in a row fail. Run::

    python examples/clutter_removal.py --policy geometric --scene packed --rounds 3
    python examples/clutter_removal.py --policy oracle --object-dir DIR/clutter-objects/pile/test --scene pile

``zerograsp-clutter-removal`` runs the whole protocol for several policies on the same seeds,
with intervals, paired tests and the published figures beside ours.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import zerograsp_env  # noqa: F401  (registers the envs)
from zerograsp_env.policies import is_privileged, make_policy

NO_GRASP = np.full(8, np.nan, dtype=np.float32)  # "no grasp proposed": ends the round


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="geometric")
    parser.add_argument("--scene", default="packed", choices=["pile", "packed"])
    parser.add_argument("--object-dir", default=None, help="folder of URDF objects (default: built-in objects)")
    parser.add_argument("--robot", default="hand", choices=["hand", "panda"])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()

    env = gym.make("ZeroGraspClutterRemoval-v0", scene=args.scene, object_dir=args.object_dir, robot=args.robot)
    policy = make_policy(args.policy)
    for r in range(args.rounds):
        obs, info = env.reset(seed=r)
        policy.reset(r)
        done = False
        while not done:
            truth = (env.unwrapped.privileged_objects(),) if is_privileged(policy) else ()
            out = policy.act(obs, *truth)
            obs, reward, terminated, truncated, info = env.step(NO_GRASP if out.grasp is None else out.grasp.to_action())
            done = terminated or truncated
        s = info["round"]
        print(f"round {r}: {s['successes']}/{s['grasps']} grasps succeeded, {s['objects_cleared']}/"
              f"{s['objects_presented']} objects cleared, ended by {s['termination']}; failures {s['failure_reasons']}")
    env.close()


if __name__ == "__main__":
    main()
