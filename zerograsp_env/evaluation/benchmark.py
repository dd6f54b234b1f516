"""Speed figures of the pick cell on this machine (medians over repeats).

Example::

    python -m zerograsp_env.benchmark --json runs/benchmark.json

Prints: render frames/s (RGB, depth, segmentation at 640x480), physics steps/s on a 4-object
scene (robot holding still), wall time per grasp attempt (oracle grasps, full pick sequence),
time per IK solve and per trajectory (joint motion and 10 cm Cartesian line).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["run_benchmark", "main"]


def _median_rate(fn, repeats: int, per_call: int = 1) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return per_call / float(np.median(times))


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run_benchmark(repeats: int = 20, attempts: int = 6, seed: int = 0) -> dict:
    """Measure and return the figures (see the module docstring)."""
    import gymnasium as gym

    import zerograsp_env  # noqa: F401
    from policy.oracle import OraclePolicy

    from zerograsp_env.robot_description import HOME_QPOS_RAD
    from zerograsp_env.trajectory import JointLimits, plan_cartesian_line, plan_joint_motion

    env = gym.make("ZeroGraspPick-v0", num_objects=4)
    env.reset(seed=seed)
    u = env.unwrapped
    sim, renderer = u.sim, u._renderer
    out: dict = {"scene_objects": sim.num_objects}
    out["render_rgb_fps"] = _median_rate(lambda: renderer.render_rgb(sim.data), repeats)
    out["render_depth_fps"] = _median_rate(lambda: renderer.render_depth(sim.data), repeats)
    out["render_segmentation_fps"] = _median_rate(lambda: renderer.render_geom_ids(sim.data), repeats)

    state = sim.get_state()
    out["physics_steps_per_s"] = _median_rate(lambda: sim.step(500), max(3, repeats // 4), per_call=500)
    sim.set_state(state)

    ik = u.ik
    rng = np.random.default_rng(seed)
    T_home = ik.forward(HOME_QPOS_RAD)
    targets = []
    for _ in range(repeats):
        q = HOME_QPOS_RAD + rng.normal(0, 0.3, 7)
        q = np.clip(q, ik.lower_limits_rad + 0.05, ik.upper_limits_rad - 0.05)
        targets.append(ik.forward(q))
    it = iter(targets)
    out["ik_solve_ms"] = 1e3 * _median_time(lambda: ik.solve(next(it), q_seed_rad=HOME_QPOS_RAD), repeats)
    limits = JointLimits.panda()
    q_goal = np.clip(HOME_QPOS_RAD + 0.8, ik.lower_limits_rad + 0.05, ik.upper_limits_rad - 0.05)
    out["joint_trajectory_ms"] = 1e3 * _median_time(lambda: plan_joint_motion(HOME_QPOS_RAD, q_goal, limits), repeats)
    T_goal = T_home.copy()
    T_goal[2, 3] -= 0.10
    out["cartesian_line_10cm_ms"] = 1e3 * _median_time(
        lambda: plan_cartesian_line(ik, HOME_QPOS_RAD, T_goal), max(3, repeats // 4)
    )

    policy = OraclePolicy()
    walls, sims, plans = [], [], []
    obs, _ = env.reset(seed=seed)
    first_obs = obs  # all 4 objects visible: the network is timed on this one
    policy.reset(seed)
    for _ in range(attempts):
        grasp = policy.act(obs, u.privileged_objects()).grasp
        if grasp is None:
            break
        obs, _, terminated, truncated, info = env.step(grasp.to_action())
        walls.append(u.last_execution.wall_time_s)
        sims.append(info["attempt"]["sim_time_s"])
        plans.append(u.last_execution.planning_time_s)
        if terminated or truncated:
            obs, _ = env.reset(seed=seed + len(walls))
    out["attempt_wall_s"] = float(np.median(walls)) if walls else None
    out["attempt_sim_s"] = float(np.median(sims)) if sims else None
    out["attempt_planning_s"] = float(np.median(plans)) if plans else None
    out["attempts_measured"] = len(walls)
    out.update(_network_inference(first_obs, repeats=max(3, repeats // 4)))
    env.close()
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}


def _network_inference(obs: dict, repeats: int) -> dict:
    """Median time of the ZeroGrasp network on one observation (shipped weights if present)."""
    import torch

    from policy.model import ZeroGraspNet, get_config
    from policy.observation import scene_from_observation
    from policy.weights import DEFAULT_WEIGHTS, load_model

    trained = DEFAULT_WEIGHTS.is_file()
    model = load_model() if trained else ZeroGraspNet(get_config("zerograsp")).eval()
    scene = scene_from_observation(obs)
    if not scene["objects"]:
        return {"network_inference_s": None}
    with torch.no_grad():
        model.predict([scene])  # warm-up
        t = _median_time(lambda: model.predict([scene]), repeats)
    out = {
        "network_inference_s": t,
        "network_objects": len(scene["objects"]),
        "network_weights": "shipped" if trained else "untrained (no shipped weights yet)",
        "torch_threads": torch.get_num_threads(),
    }
    if trained:
        out.update(_policy_time(obs, model, repeats))
    return out


def _policy_time(obs: dict, model, repeats: int) -> dict:
    """Median wall time of one full ``zerograsp`` policy decision (masks, network with shape
    samples, decoding, refinement, collision checks, NMS, IK), with the env's masks and with
    masks from depth, and the per-stage medians of the former."""
    import dataclasses

    from policy.zerograsp import ZeroGraspConfig, ZeroGraspPolicy

    out = {}
    for key, masks in (("policy_zerograsp_s", "sim"), ("policy_zerograsp_depth_masks_s", "depth")):
        policy = ZeroGraspPolicy(dataclasses.replace(ZeroGraspConfig(), masks=masks), model=model)
        stages: dict[str, list[float]] = {}

        def decide():
            policy.reset()
            for k, v in policy.act(obs).debug["timings"].items():
                stages.setdefault(k, []).append(v)

        decide()  # warm-up
        stages.clear()
        out[key] = _median_time(decide, repeats)
        if masks == "sim":
            out["policy_zerograsp_stages_s"] = {k: round(float(np.median(v)), 4) for k, v in stages.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m zerograsp_env.benchmark", description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--attempts", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, metavar="FILE.json")
    args = p.parse_args(argv)
    res = run_benchmark(args.repeats, args.attempts, args.seed)
    labels = {
        "render_rgb_fps": "render RGB 640x480 [frames/s]",
        "render_depth_fps": "render depth 640x480 [frames/s]",
        "render_segmentation_fps": "render segmentation 640x480 [frames/s]",
        "physics_steps_per_s": f"physics, {res['scene_objects']}-object scene [steps/s]",
        "ik_solve_ms": "IK solve (multi-seed) [ms]",
        "joint_trajectory_ms": "ruckig joint trajectory [ms]",
        "cartesian_line_10cm_ms": "10 cm Cartesian line (IK per 2 ms sample) [ms]",
        "attempt_wall_s": "grasp attempt, wall time [s]",
        "attempt_sim_s": "grasp attempt, simulated time [s]",
        "attempt_planning_s": "grasp attempt, planning share [s]",
        "network_inference_s": "ZeroGrasp network, one scene [s]",
        "policy_zerograsp_s": "zerograsp policy, one decision (sim masks) [s]",
        "policy_zerograsp_depth_masks_s": "zerograsp policy, one decision (depth masks) [s]",
    }
    for key, label in labels.items():
        print(f"{label:<52} {res.get(key)}")
    if res.get("network_inference_s") is not None:
        print(f"  ({res['network_objects']} objects, {res['network_weights']}, {res['torch_threads']} torch threads)")
    if res.get("policy_zerograsp_stages_s"):
        print("  stages: " + ", ".join(f"{k} {v}" for k, v in res["policy_zerograsp_stages_s"].items()))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
