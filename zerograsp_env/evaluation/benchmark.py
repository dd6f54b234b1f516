"""Speed figures of the pick cell and of the policies on this machine (stage: timing; medians
over repeats), ``zerograsp-benchmark``.

Example::

    zerograsp-benchmark --json runs/benchmark.json

Prints: render frames/s (RGB, depth, segmentation at 640x480), physics steps/s on a 4-object
scene (robot holding still), wall time per grasp attempt (oracle grasps, full pick sequence),
time per IK solve and per trajectory (joint motion and 10 cm Cartesian line), the network's
inference time on one scene and the time of one whole ``zerograsp`` decision (with the env's
masks and with masks from depth, and of ``zerograsp-large`` with the env's masks) with its stages.
Policies are found through the registry.

Soak (``zerograsp-benchmark --soak 200``): instead of the figures, ``--soak`` episodes of each env
(``ZeroGraspPick-v0``, ``ZeroGraspClutterRemoval-v0``), one env each, reset with seeds ``seed``,
``seed + 1``, ...; every attempt is the fallback grasp (a cheap policy: the soak tests the envs,
not a policy). Every ``soak_every`` episodes it prints the episodes per minute and the resident
memory; the JSON has those rows and, per env, the memory growth after the first report.

Cold folder (``zerograsp-benchmark --cold-folder DIR``): instead of the figures, how long a folder
of new meshes takes to be ready. Up to ``--cold-objects`` visual mesh files of DIR (evenly spread
over its sorted files; no URDF, no ``*_collision`` / ``*_vhacd`` file, so every object needs a
convex decomposition) are copied into a temporary folder and, on a fresh temporary cache (the
robot's meshes converted into it first, as any cache has them): the cold
:meth:`~zerograsp_env.object_pool.ObjectPool.prepare` with ``--cold-workers`` processes and how its
time splits (probe, worker start-up, per-object stages summed over the objects: mesh load /
repair / mass properties, one-hull checks, CoACD, the rest of the decomposition); then a warm
pool, probe and load of every object (no process is started); then, unless
``--no-cold-first-scene``, the time to make a ``ZeroGraspPick-v0`` env on the folder and to reset
it once.

Training step (``zerograsp-benchmark --train-step DATA``): instead of the figures, the median
seconds per stage of a ZeroGrasp training step on DATA's train split
(:func:`policy.train.profile_training_step`: load, build, encode, decode, loss, backward,
optimizer), ``--train-steps`` steps of ``--train-batch`` samples with ``--train-config``.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .output import write_json

__all__ = ["BenchmarkConfig", "SOAK_ENVS", "attempt_figures", "cold_folder", "cpu_matmul_gflops", "decision_time", "main", "median_rate",
           "median_time", "resident_memory_mb", "run_benchmark", "soak", "visual_mesh_files"]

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
        cold_folder: Folder whose visual meshes a cold-folder run copies (none: no such run).
        cold_objects: Visual meshes a cold-folder run copies (at most).
        cold_workers: Processes of the cold-folder run's prepare.
        cold_first_scene: Also time a ZeroGraspPick-v0 env's construction and first reset on
            the folder.
        train_step: Dataset directory of a training-step profile (none: no such run).
        train_config: Model preset of the training-step profile.
        train_steps: Steps profiled (the first is left out).
        train_batch: (scene, view) samples per profiled step.
    """

    repeats: int = 20
    attempts: int = 6
    seed: int = 0
    soak: int = 0
    soak_every: int = 10
    cold_folder: str | None = None
    cold_objects: int = 16
    cold_workers: int = 2
    cold_first_scene: bool = True
    train_step: str | None = None
    train_config: str = "zerograsp"
    train_steps: int = 8
    train_batch: int = 2

    def __post_init__(self) -> None:
        if self.repeats < 1 or self.attempts < 1:
            raise ZeroGraspError(f"repeats and attempts must be >= 1, got {self.repeats} and {self.attempts}")
        if self.soak < 0 or self.soak_every < 1:
            raise ZeroGraspError(f"soak must be >= 0 and soak_every >= 1, got {self.soak} and {self.soak_every}")
        if self.cold_objects < 1 or self.cold_workers < 1:
            raise ZeroGraspError(f"cold_objects and cold_workers must be >= 1, got {self.cold_objects} and "
                                 f"{self.cold_workers}")
        if self.cold_folder is not None and not Path(self.cold_folder).is_dir():
            raise ZeroGraspError(f"cold_folder {self.cold_folder!r} is not a folder")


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


def cpu_matmul_gflops(repeats: int, n: int = 1024) -> float:
    """GFLOP/s of an (n x n) float32 matrix product with torch's threads at the median of
    ``repeats``: the machine's speed when the other figures were taken (shared machines vary
    by up to 2x between runs, so figures compare only beside it)."""
    import torch

    a = torch.rand(n, n)
    a @ a  # warm-up
    return 2.0 * n**3 / median_time(lambda: a @ a, repeats) / 1e9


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
    out: dict = {"scene_objects": sim.num_objects, "cpu_matmul_gflops": cpu_matmul_gflops(repeats)}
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
    (``zerograsp``) and with masks from depth (``zerograsp-depth-masks``), the same with the
    larger network (``zerograsp-large``, env masks), and the per-stage medians of ``zerograsp``."""
    from zerograsp_env.policies import make_policy

    out = {}
    for key, name in (("policy_zerograsp_s", "zerograsp"), ("policy_zerograsp_depth_masks_s", "zerograsp-depth-masks"),
                      ("policy_zerograsp_large_s", "zerograsp-large")):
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
    "policy_zerograsp_large_s": "zerograsp-large policy, one decision (sim masks) [s]",
    "cpu_matmul_gflops": "reference: float32 1024x1024 matrix product [GFLOP/s]",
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


def visual_mesh_files(src: str | Path, n: int) -> list[Path]:
    """Up to ``n`` visual mesh files below ``src``, evenly spread over its sorted mesh files:
    files with a mesh suffix whose stem does not end in a collision-file suffix (``_collision``,
    ``_vhacd``); no URDF."""
    from zerograsp_env.objects import COLLISION_FILE_SUFFIXES, MESH_SUFFIXES

    files = sorted(p for p in Path(src).rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
                   and not p.stem.lower().endswith(COLLISION_FILE_SUFFIXES))
    if not files:
        raise ZeroGraspError(f"no visual mesh file below {str(src)!r}")
    if len(files) <= n:
        return files
    return [files[int(i * len(files) / n)] for i in range(n)]


def cold_folder(src: str | Path, objects: int = 16, workers: int = 2, seed: int = 0, first_scene: bool = True,
                report: Callable[[str], object] = print, progress: bool = True) -> dict:
    """The cold-folder figures (module docstring): cold prepare and its split, warm ready time,
    time to the first scene. Everything happens in a temporary folder and cache, removed after.

    Returns:
        ``source``, ``objects`` (the copied file names), ``workers``, ``cold`` (the cold
        :attr:`~zerograsp_env.object_pool.ObjectPool.last_prepare`: ``wall_s``, ``probe_s``,
        ``startup_s``, ``object_s``, ``stages_s``, ``per_object``...), ``cold_wall_s``,
        ``per_object_s`` (median and mean), ``warm`` (``pool_s``, ``probe_s``, ``load_s``,
        ``total_s``, ``converted``: 0) and, with ``first_scene``, ``first_scene`` (``env_make_s``,
        ``first_reset_s``).
    """
    from zerograsp_env.cache import cache_root
    from zerograsp_env.object_pool import ObjectPool
    from zerograsp_env.robot_description import mujoco_ready_urdf

    files = visual_mesh_files(src, objects)
    out: dict = {"source": str(src), "objects": [p.name for p in files], "workers": workers}
    with tempfile.TemporaryDirectory(prefix="zerograsp_cold_") as tmp:
        folder = Path(tmp) / "objects"
        for p in files:
            dest = folder / p.relative_to(src)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(p, dest)
        with cache_root(Path(tmp) / "cache"):
            if first_scene:
                mujoco_ready_urdf()  # the robot's converted meshes: in every cache, not a folder's cost
            report(f"cold folder: {len(files)} visual meshes of {src}, {workers} workers, fresh cache")
            t0 = time.perf_counter()
            pool = ObjectPool(folder)
            converted = pool.prepare(workers=workers, progress=progress)
            out["cold_wall_s"] = round(time.perf_counter() - t0, 3)
            out["cold"] = dict(pool.last_prepare)
            times = [o["seconds"] for o in out["cold"]["per_object"]]
            out["per_object_s"] = {"median": round(float(np.median(times)), 3), "mean": round(float(np.mean(times)), 3),
                                   "max": round(float(np.max(times)), 3)}
            out["converted"] = converted

            t0 = time.perf_counter()
            warm_pool = ObjectPool(folder)
            t1 = time.perf_counter()
            again = warm_pool.prepare(workers=workers, progress=progress)
            t2 = time.perf_counter()
            for i in range(len(warm_pool)):
                warm_pool.get(i)
            t3 = time.perf_counter()
            out["warm"] = {"pool_s": round(t1 - t0, 4), "probe_s": round(t2 - t1, 4), "load_s": round(t3 - t2, 4),
                           "total_s": round(t3 - t0, 4), "converted": again}

            if first_scene:
                import gymnasium as gym

                import zerograsp_env  # noqa: F401

                t0 = time.perf_counter()
                env = gym.make("ZeroGraspPick-v0", object_dir=str(folder))
                t1 = time.perf_counter()
                try:
                    env.reset(seed=seed)
                    t2 = time.perf_counter()
                finally:
                    env.close()
                out["first_scene"] = {"env_make_s": round(t1 - t0, 3), "first_reset_s": round(t2 - t1, 3),
                                      "env_probe_s": env.unwrapped.pool.last_prepare["probe_s"]}
    report(format_cold_folder(out))
    return out


def format_cold_folder(res: dict) -> str:
    """The cold-folder figures as text lines."""
    c, w = res["cold"], res["warm"]
    st = c.get("stages_s", {})
    lines = [
        f"{'cold prepare, wall time [s]':<44} {res['cold_wall_s']}  ({c['converted']} objects converted, "
        f"{c['failed']} failed, {c['workers']} workers)",
        f"{'  probe [s]':<44} {c['probe_s']}",
        f"{'  worker start-up (spawn + imports) [s]':<44} {c.get('startup_s')}",
        f"{'  per-object work, summed [worker-s]':<44} {c.get('object_s')}  (CPU time {c.get('object_cpu_s')} s)",
        f"{'    mesh load / repair / mass':<44} {st.get('load_repair_mass')}",
        f"{'    one-hull checks':<44} {st.get('one_hull_checks')}",
        f"{'    CoACD':<44} {st.get('coacd')}  ({c.get('coacd_runs')} runs)",
        f"{'    rest of the decomposition':<44} {st.get('decomposition_other')}",
        f"{'  per object [s]':<44} median {res['per_object_s']['median']}, mean {res['per_object_s']['mean']}, "
        f"max {res['per_object_s']['max']}",
        f"{'warm: pool + probe + load every object [s]':<44} {w['total_s']}  (pool {w['pool_s']}, probe "
        f"{w['probe_s']}, load {w['load_s']}; {w['converted']} converted)",
    ]
    if "first_scene" in res:
        f = res["first_scene"]
        lines.append(f"{'first scene: env made, first reset [s]':<44} {f['env_make_s']}, {f['first_reset_s']}  "
                     f"(env's probe {f['env_probe_s']} s)")
    return "\n".join(lines)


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
    if cfg.train_step is not None:
        from policy.train import profile_training_step

        res = profile_training_step(cfg.train_step, cfg.train_config, cfg.train_steps, cfg.train_batch, cfg.seed)
        print("training step [s]: " + ", ".join(f"{k} {res[k]:.3f}" for k in (
            "load", "build", "encode", "decode", "loss", "backward", "optimizer", "step")))
        print(f"{res['objects_per_step']:.1f} objects per step, {res['threads']} torch threads, {res['steps']} steps")
    elif cfg.cold_folder is not None:
        res = cold_folder(cfg.cold_folder, cfg.cold_objects, cfg.cold_workers, cfg.seed, cfg.cold_first_scene)
    elif cfg.soak:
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
