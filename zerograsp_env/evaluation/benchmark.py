"""Speed figures of the pick cell and of the policies on this machine (stage: timing; medians
over repeats), ``zerograsp-benchmark``.

Example::

    zerograsp-benchmark --json runs/benchmark.json

Prints: render frames/s (RGB, depth, segmentation at 640x480), physics steps/s on a 4-object
scene (robot holding still), wall time per grasp attempt (oracle grasps, full pick sequence),
time per IK solve and per trajectory (joint motion and 10 cm Cartesian line), the network's
inference time on one scene and the time of one whole ``zerograsp`` decision (with the env's
masks and with masks from depth) with its stages. Policies are found through the registry.

Soak (``zerograsp-benchmark --soak 200``): instead of the figures, ``--soak`` episodes of each env
(``ZeroGraspPick-v0``, ``ZeroGraspClutterRemoval-v0``), one env each, reset with seeds ``seed``,
``seed + 1``, ...; every attempt is the fallback grasp (a cheap policy: the soak tests the envs,
not a policy). Every ``soak_every`` episodes it prints the episodes per minute and the resident
memory; the JSON has those rows and, per env, the memory growth after the first report.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .output import write_json

__all__ = ["BenchmarkConfig", "SOAK_ENVS", "attempt_figures", "decision_time", "main", "median_rate", "median_time",
           "resident_memory_mb", "run_benchmark", "soak"]

#: The envs of the soak run.
SOAK_ENVS = ("ZeroGraspPick-v0", "ZeroGraspClutterRemoval-v0")


@dataclass(frozen=True)
class BenchmarkConfig:
    """One benchmark run.

    Attributes:
        repeats: Repeats of every timed call (some figures use a quarter of them, at least 3).
        attempts: Grasp attempts timed (oracle grasps).
        seed: Seed of the scene and of the IK targets (of the first soak episode).
        soak: Episodes per env of a soak run instead of the speed figures (0: the figures).
        soak_every: Episodes between two soak reports.
    """

    repeats: int = 20
    attempts: int = 6
    seed: int = 0
    soak: int = 0
    soak_every: int = 10

    def __post_init__(self) -> None:
        if self.repeats < 1 or self.attempts < 1:
            raise ZeroGraspError(f"repeats and attempts must be >= 1, got {self.repeats} and {self.attempts}")
        if self.soak < 0 or self.soak_every < 1:
            raise ZeroGraspError(f"soak must be >= 0 and soak_every >= 1, got {self.soak} and {self.soak_every}")


def median_time(fn: Callable[[], object], repeats: int, clock: Callable[[], float] = time.perf_counter) -> float:
    """Median duration of ``repeats`` calls of ``fn`` [s] (``clock`` in seconds)."""
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return float(np.median(times))


def median_rate(fn: Callable[[], object], repeats: int, per_call: int = 1,
                clock: Callable[[], float] = time.perf_counter) -> float:
    """``per_call`` units (frames, steps) per second at the median duration of a call."""
    return per_call / median_time(fn, repeats, clock)


def decision_time(policy, obs: dict, repeats: int, clock: Callable[[], float] = time.perf_counter
                  ) -> tuple[float, dict[str, float]]:
    """Median wall time of one decision (``reset`` + ``act``) after one warm-up decision, and
    the median of every stage the policy reports in ``debug["timings"]`` over the same calls."""
    stages: dict[str, list[float]] = {}

    def decide():
        policy.reset()
        for k, v in policy.act(obs).debug.get("timings", {}).items():
            stages.setdefault(k, []).append(v)

    decide()  # warm-up
    stages.clear()
    total = median_time(decide, repeats, clock)
    return total, {k: round(float(np.median(v)), 4) for k, v in stages.items()}


def attempt_figures(env, policy, attempts: int, seed: int = 0) -> dict:
    """Medians over ``attempts`` grasp attempts of the policy: ``attempt_wall_s`` (the whole
    pick sequence), ``attempt_sim_s`` (simulated time), ``attempt_planning_s`` (its planning
    share), and ``attempts_measured``; a finished scene is reset with the next seed."""
    from zerograsp_env.policies import is_privileged

    u = env.unwrapped
    walls, sims, plans = [], [], []
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    privileged = is_privileged(policy)
    for _ in range(attempts):
        out = policy.act(obs, u.privileged_objects()) if privileged else policy.act(obs)
        if out.grasp is None:
            break
        obs, _, terminated, truncated, info = env.step(out.grasp.to_action())
        walls.append(u.last_execution.wall_time_s)
        sims.append(info["attempt"]["sim_time_s"])
        plans.append(u.last_execution.planning_time_s)
        if terminated or truncated:
            obs, _ = env.reset(seed=seed + len(walls))
    return {
        "attempt_wall_s": float(np.median(walls)) if walls else None,
        "attempt_sim_s": float(np.median(sims)) if sims else None,
        "attempt_planning_s": float(np.median(plans)) if plans else None,
        "attempts_measured": len(walls),
    }


def run_benchmark(repeats: int = 20, attempts: int = 6, seed: int = 0) -> dict:
    """Measure and return the figures (see the module docstring)."""
    import gymnasium as gym

    import zerograsp_env  # noqa: F401
    from zerograsp_env.policies import make_policy
    from zerograsp_env.robot_description import HOME_QPOS_RAD
    from zerograsp_env.trajectory import JointLimits, plan_cartesian_line, plan_joint_motion

    oracle = make_policy("oracle")  # policies before the first frame (see the policy package's import order)
    env = gym.make("ZeroGraspPick-v0", num_objects=4)
    env.reset(seed=seed)
    u = env.unwrapped
    sim, renderer = u.sim, u._renderer
    out: dict = {"scene_objects": sim.num_objects}
    out["render_rgb_fps"] = median_rate(lambda: renderer.render_rgb(sim.data), repeats)
    out["render_depth_fps"] = median_rate(lambda: renderer.render_depth(sim.data), repeats)
    out["render_segmentation_fps"] = median_rate(lambda: renderer.render_geom_ids(sim.data), repeats)

    state = sim.get_state()
    out["physics_steps_per_s"] = median_rate(lambda: sim.step(500), max(3, repeats // 4), per_call=500)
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
    out["ik_solve_ms"] = 1e3 * median_time(lambda: ik.solve(next(it), q_seed_rad=HOME_QPOS_RAD), repeats)
    limits = JointLimits.panda()
    q_goal = np.clip(HOME_QPOS_RAD + 0.8, ik.lower_limits_rad + 0.05, ik.upper_limits_rad - 0.05)
    out["joint_trajectory_ms"] = 1e3 * median_time(lambda: plan_joint_motion(HOME_QPOS_RAD, q_goal, limits), repeats)
    T_goal = T_home.copy()
    T_goal[2, 3] -= 0.10
    out["cartesian_line_10cm_ms"] = 1e3 * median_time(
        lambda: plan_cartesian_line(ik, HOME_QPOS_RAD, T_goal), max(3, repeats // 4)
    )

    first_obs, _ = env.reset(seed=seed)  # all 4 objects visible: the network is timed on this one
    out.update(attempt_figures(env, oracle, attempts, seed))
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
        t = median_time(lambda: model.predict([scene]), repeats)
    out = {
        "network_inference_s": t,
        "network_objects": len(scene["objects"]),
        "network_weights": "shipped" if trained else "untrained (no shipped weights yet)",
        "torch_threads": torch.get_num_threads(),
    }
    if trained:
        out.update(_policy_time(obs, repeats))
    return out


def _policy_time(obs: dict, repeats: int) -> dict:
    """Median wall time of one full ``zerograsp`` policy decision (masks, network with shape
    samples, decoding, refinement, collision checks, NMS, IK), with the env's masks
    (``zerograsp``) and with masks from depth (``zerograsp-depth-masks``), and the per-stage
    medians of the former."""
    from zerograsp_env.policies import make_policy

    out = {}
    for key, name in (("policy_zerograsp_s", "zerograsp"), ("policy_zerograsp_depth_masks_s", "zerograsp-depth-masks")):
        out[key], stages = decision_time(make_policy(name), obs, repeats)
        if name == "zerograsp":
            out["policy_zerograsp_stages_s"] = stages
    return out


LABELS = {
    "render_rgb_fps": "render RGB 640x480 [frames/s]",
    "render_depth_fps": "render depth 640x480 [frames/s]",
    "render_segmentation_fps": "render segmentation 640x480 [frames/s]",
    "physics_steps_per_s": "physics, {scene_objects}-object scene [steps/s]",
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


def resident_memory_mb() -> float:
    """Resident memory of this process [MB] (``VmRSS`` of ``/proc/self/status``; the peak where
    that file does not exist)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def soak(episodes: int, seed: int = 0, every: int = 10, report: Callable[[str], object] = print) -> dict:
    """Run ``episodes`` episodes of each of :data:`SOAK_ENVS` (module docstring).

    Returns:
        ``rows`` (env, episodes, episodes_per_min, rss_mb per report), and per env
        ``rss_growth_mb`` (last report minus the first) and ``episodes``.
    """
    import gymnasium as gym

    import zerograsp_env  # noqa: F401
    from zerograsp_env.policies import fallback_grasp

    rows, per_env = [], {}
    for env_id in SOAK_ENVS:
        env = gym.make(env_id)
        t0 = time.perf_counter()
        first = None
        try:
            for e in range(episodes):
                obs, _ = env.reset(seed=seed + e)
                done = False
                while not done:
                    grasp = fallback_grasp(obs)
                    action = np.full(8, np.nan, np.float32) if grasp is None else grasp.to_action()
                    obs, _, terminated, truncated, _ = env.step(action)
                    done = terminated or truncated
                if (e + 1) % every == 0 or e + 1 == episodes:
                    row = {"env": env_id, "episodes": e + 1, "rss_mb": round(resident_memory_mb(), 1),
                           "episodes_per_min": round((e + 1) / max(time.perf_counter() - t0, 1e-9) * 60.0, 2)}
                    first = row if first is None else first
                    rows.append(row)
                    report(f"{env_id:<28} {row['episodes']:>5} episodes  {row['episodes_per_min']:>7.2f} / min  "
                           f"RSS {row['rss_mb']:.1f} MB")
        finally:
            env.close()
        per_env[env_id] = {"episodes": episodes, "rss_growth_mb": round(rows[-1]["rss_mb"] - first["rss_mb"], 1)
                           if first else None}
    return {"rows": rows, "envs": per_env}


def format_figures(res: dict) -> str:
    """The figures as aligned text lines (one per figure, then the network's and stages' notes)."""
    lines = [f"{label.format(scene_objects=res.get('scene_objects')):<52} {res.get(key)}"
             for key, label in LABELS.items()]
    if res.get("network_inference_s") is not None:
        lines.append(f"  ({res['network_objects']} objects, {res['network_weights']}, "
                     f"{res['torch_threads']} torch threads)")
    if res.get("policy_zerograsp_stages_s"):
        lines.append("  stages: " + ", ".join(f"{k} {v}" for k, v in res["policy_zerograsp_stages_s"].items()))
    return "\n".join(lines)


def build_parser():
    """The ``zerograsp-benchmark`` command line: every :class:`BenchmarkConfig` field and ``--json``."""
    p = config_parser(BenchmarkConfig, prog="zerograsp-benchmark",
                      description="Speed figures of the pick cell and the policies on this machine.")
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the figures as JSON")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = config_from_args(BenchmarkConfig, args)
    if cfg.soak:
        res = soak(cfg.soak, cfg.seed, cfg.soak_every)
        print("\n".join(f"{k}: RSS growth {v['rss_growth_mb']} MB over {v['episodes']} episodes"
                        for k, v in res["envs"].items()))
    else:
        res = run_benchmark(cfg.repeats, cfg.attempts, cfg.seed)
        print(format_figures(res))
    if args.json:
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
