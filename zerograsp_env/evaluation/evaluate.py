"""Run the paper's robot protocol with a policy and report per-object results.

Example::

    python -m zerograsp_env.evaluate --policy oracle --scenes 10 --seed 0 --json runs/oracle.json

Scene ``i`` is reset with seed ``seed + i`` and the policy is reseeded with the same number, so
results do not depend on ``--workers`` (scenes run in separate processes).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["EvalConfig", "run_scene", "evaluate", "summarize", "main"]


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run.

    Attributes:
        policy: Policy name (see :func:`zerograsp_env.policies.policy_names`, or ``module:Class``).
        scenes: Number of scenes.
        seed: Seed of scene 0 (scene i uses seed + i).
        object_dir: Folder of mesh files, or None for the built-in objects.
        object_scale: "keep" or "normalize".
        objects_per_scene: (min, max) objects per scene, inclusive.
        max_attempts: Attempts per object.
        depth_noise: Stereo-like depth noise in the observations.
        width, height: Camera image size [px].
        threads: BLAS / torch threads of the process that runs a scene. Network policies give
            slightly different floating-point results with another thread count, and a tiny
            difference can change a grasp, so results are reproducible for a given value
            whatever ``workers`` is.
    """

    policy: str = "oracle"
    scenes: int = 10
    seed: int = 0
    object_dir: str | None = None
    object_scale: str = "keep"
    objects_per_scene: tuple[int, int] = (3, 4)
    max_attempts: int = 3
    depth_noise: bool = False
    width: int = 640
    height: int = 480
    threads: int = 1


def _make_env(cfg: EvalConfig):
    import gymnasium as gym

    import zerograsp_env  # noqa: F401

    return gym.make(
        "ZeroGraspPick-v0",
        num_objects=cfg.objects_per_scene,
        object_dir=cfg.object_dir,
        object_scale=cfg.object_scale,
        max_attempts_per_object=cfg.max_attempts,
        depth_noise=cfg.depth_noise,
        width=cfg.width,
        height=cfg.height,
    )


def run_scene(cfg: EvalConfig, scene: int, recorder=None, env=None) -> dict:
    """Run one scene to the end of the protocol.

    Args:
        cfg: The evaluation settings.
        scene: Scene index (the scene's seed is ``cfg.seed + scene``).
        recorder: Optional :class:`~zerograsp_env.recording.TrialRecorder` to log to.
        env: Optional env to reuse (else one is made and closed).

    Returns:
        ``{"objects": [...], "attempts": [...], "policy_time_s": [...], "execution_time_s": [...]}``
    """
    from zerograsp_env.policies import fallback_grasp, is_privileged, make_policy

    own_env = env is None
    env = _make_env(cfg) if own_env else env
    policy = make_policy(cfg.policy)
    privileged = is_privileged(policy)
    seed = cfg.seed + scene
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    if recorder:
        recorder.log_static_scene(env.unwrapped.sim)
    policy_times, exec_times = [], []
    done = False
    try:
        while not done:
            t0 = time.perf_counter()
            out = policy.act(obs, env.unwrapped.privileged_objects()) if privileged else policy.act(obs)
            policy_times.append(time.perf_counter() - t0)
            grasp = out.grasp if out.grasp is not None else fallback_grasp(obs)
            if grasp is None:  # nothing visible: the protocol still needs an attempt
                action = np.full(8, np.nan, dtype=np.float32)
            else:
                action = grasp.to_action()
            if out.grasp is None and grasp is not None:
                out.grasp = grasp
            prev_obs = obs
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            exec_times.append(time.perf_counter() - t0)
            if recorder:
                recorder.log_attempt(
                    scene, len(info["attempt_log"]), prev_obs, out, env.unwrapped.last_execution, info["attempt"]
                )
            done = terminated or truncated
    finally:
        if own_env:
            env.close()
    objects = [dict(o, scene=scene) for o in info["objects"]]
    return {
        "objects": objects,
        "attempts": [dict(a, scene=scene) for a in info["attempt_log"]],
        "policy_time_s": policy_times,
        "execution_time_s": exec_times,
    }


def _run_scene_job(args) -> dict:
    from zerograsp_env.recording import TrialRecorder

    cfg, scene, record_path = args
    if record_path is None:
        return run_scene(cfg, scene)
    recorder = TrialRecorder(record_path)
    try:
        return run_scene(cfg, scene, recorder)
    finally:
        recorder.close()


def _limit_threads(threads: int) -> None:
    """``threads`` BLAS / torch threads in this process (also the worker initializer)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


def evaluate(cfg: EvalConfig, workers: int = 1, record: str | None = None, progress: bool = True) -> dict:
    """Run ``cfg.scenes`` scenes and summarise them (see :func:`summarize`).

    With ``record``, a serial run writes one recording with every scene on one timeline; with
    ``workers > 1`` each scene is recorded in its own process and the files are merged into
    ``record`` (one recording per scene inside the file). Every scene runs with ``cfg.threads``
    BLAS / torch threads (set in this process for a serial run, in each worker otherwise), so
    ``workers`` does not change the results.
    """
    from tqdm import tqdm

    from zerograsp_env.recording import TrialRecorder

    t0 = time.perf_counter()
    parallel = workers > 1
    tmp = tempfile.mkdtemp(prefix="zerograsp_rec_") if record and parallel else None
    jobs = [(cfg, i, os.path.join(tmp, f"scene_{i:04d}.rrd") if tmp else None) for i in range(cfg.scenes)]
    results: list[dict] = []
    bar = tqdm(total=cfg.scenes, desc=f"{cfg.policy}", unit="scene", disable=not progress)
    try:
        if not parallel:
            _limit_threads(cfg.threads)
            env = _make_env(cfg)
            recorder = TrialRecorder(record) if record else None
            try:
                for i in range(cfg.scenes):
                    results.append(run_scene(cfg, i, recorder, env=env))
                    bar.update()
                    bar.set_postfix(success=_rate(results))
            finally:
                env.close()
                if recorder:
                    recorder.close()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                     initializer=_limit_threads, initargs=(cfg.threads,)) as pool:
                for res in pool.map(_run_scene_job, jobs):
                    results.append(res)
                    bar.update()
                    bar.set_postfix(success=_rate(results))
        if tmp:
            _merge_recordings([j[2] for j in jobs], record)
    finally:
        bar.close()
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    summary = summarize(results, cfg)
    summary["wall_time_s"] = round(time.perf_counter() - t0, 3)
    return summary


def _rate(results: list[dict]) -> str:
    objs = [o for r in results for o in r["objects"]]
    return f"{sum(o['success'] for o in objs)}/{len(objs)}"


def _merge_recordings(paths: list[str], out: str) -> None:
    out_path = Path(out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if len(paths) == 1:
        shutil.copyfile(paths[0], out_path)
        return
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    subprocess.run([rerun, "rrd", "merge", *paths, "-o", str(out_path)], check=True, capture_output=True)


def summarize(results: list[dict], cfg: EvalConfig) -> dict:
    """Aggregate scene results into the report (JSON-serialisable).

    Keys: success_rate (objects picked / objects), first_attempt_success_rate, mean_attempts,
    objects (scene, name, attempts, success, failure_reasons), failure_reason_counts,
    policy_time_per_attempt_s / execution_time_per_attempt_s (medians),
    policy_time_per_attempt_mean_s (mean), policy, seed, scenes.
    """
    objects = [o for r in results for o in r["objects"]]
    n = max(len(objects), 1)
    reasons = Counter(reason for o in objects for reason in o["failure_reasons"])
    ptimes = [t for r in results for t in r["policy_time_s"]]
    etimes = [t for r in results for t in r["execution_time_s"]]
    return {
        "policy": cfg.policy,
        "seed": cfg.seed,
        "scenes": cfg.scenes,
        "object_dir": cfg.object_dir,
        "num_objects": len(objects),
        "success_rate": round(sum(o["success"] for o in objects) / n, 4),
        "first_attempt_success_rate": round(sum(o["success"] and o["attempts"] == 1 for o in objects) / n, 4),
        "mean_attempts": round(sum(o["attempts"] for o in objects) / n, 4),
        "failure_reason_counts": dict(sorted(reasons.items())),
        "objects": [
            {k: o[k] for k in ("scene", "name", "attempts", "success", "failure_reasons")} for o in objects
        ],
        "policy_time_per_attempt_s": round(float(np.median(ptimes)), 4) if ptimes else None,
        "policy_time_per_attempt_mean_s": round(float(np.mean(ptimes)), 4) if ptimes else None,
        "execution_time_per_attempt_s": round(float(np.median(etimes)), 4) if etimes else None,
    }


def format_table(summary: dict) -> str:
    """Per-object table and totals as plain text."""
    rows = [f"{'scene':>5}  {'object':<28} {'attempts':>8}  {'success':<7}  failure reasons"]
    for o in summary["objects"]:
        rows.append(
            f"{o['scene']:>5}  {o['name'][:28]:<28} {o['attempts']:>8}  {str(o['success']):<7}  {', '.join(o['failure_reasons'])}"
        )
    rows.append("")
    rows.append(
        f"policy {summary['policy']}: {summary['num_objects']} objects in {summary['scenes']} scenes | "
        f"success rate {100 * summary['success_rate']:.1f} % | first-attempt {100 * summary['first_attempt_success_rate']:.1f} % | "
        f"mean attempts {summary['mean_attempts']:.2f}"
    )
    if summary["failure_reason_counts"]:
        rows.append("failure reasons: " + ", ".join(f"{k} {v}" for k, v in summary["failure_reason_counts"].items()))
    if summary.get("policy_time_per_attempt_s") is not None:
        rows.append(
            f"median time per attempt: policy {summary['policy_time_per_attempt_s']:.3f} s, "
            f"execution {summary['execution_time_per_attempt_s']:.3f} s; wall time {summary.get('wall_time_s', 0):.1f} s"
        )
    return "\n".join(rows)


def _parse_range(text: str) -> tuple[int, int]:
    parts = text.split("-")
    try:
        lo, hi = (int(parts[0]), int(parts[-1]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}") from exc
    if len(parts) > 2 or lo < 1 or hi < lo:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX with 1 <= MIN <= MAX, got {text!r}")
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m zerograsp_env.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--policy", default="oracle", help="policy name (oracle, geometric, ...)")
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--object-dir", default=None, help="folder of mesh files (default: built-in objects)")
    p.add_argument("--object-scale", choices=["keep", "normalize"], default="keep")
    p.add_argument("--objects-per-scene", type=_parse_range, default=(3, 4), metavar="MIN-MAX")
    p.add_argument("--max-attempts", type=int, default=3)
    p.add_argument("--depth-noise", action="store_true", help="stereo-like depth noise")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--workers", type=int, default=1, help="parallel processes (same results)")
    p.add_argument("--threads", type=int, default=EvalConfig.threads,
                   help="BLAS / torch threads per scene process (network results depend on it)")
    p.add_argument("--record", default=None, metavar="FILE.rrd", help="write a rerun recording")
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from zerograsp_env.errors import ZeroGraspError
    from zerograsp_env.policies import check_policy_name

    try:
        check_policy_name(args.policy)
    except ZeroGraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.scenes < 1:
        print("error: --scenes must be >= 1", file=sys.stderr)
        return 2
    cfg = EvalConfig(
        policy=args.policy,
        scenes=args.scenes,
        seed=args.seed,
        object_dir=args.object_dir,
        object_scale=args.object_scale,
        objects_per_scene=args.objects_per_scene,
        max_attempts=args.max_attempts,
        depth_noise=args.depth_noise,
        width=args.width,
        height=args.height,
        threads=args.threads,
    )
    if args.threads < 1:
        print(f"error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
        return 2
    try:
        summary = evaluate(cfg, workers=args.workers, record=args.record, progress=not args.quiet)
    except ZeroGraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(summary))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2))
    if args.record:
        print(f"recording written to {args.record}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
