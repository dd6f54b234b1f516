"""The closed-loop protocol (stage: running one policy over scenes), ``zerograsp-evaluate``.

Runs the paper's robot protocol with a policy found by name through the registry
(:mod:`zerograsp_env.policies`) and reports per-object results. Example::

    zerograsp-evaluate --policy oracle --scenes 10 --seed 0 --json runs/oracle.json

(also ``python -m zerograsp_env.evaluate``). Scene ``i`` is reset with seed ``seed + i`` and
the policy is reseeded with the same number, and every scene runs with ``threads`` BLAS / torch
threads, so results do not depend on ``--workers`` (scenes run in separate processes, through
:func:`zerograsp_env.parallel.run_tasks`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import numbers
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

from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .objects import OBJECT_SCALES
from .output import write_json

__all__ = ["EvalConfig", "build_parser", "check_run_fields", "derive_config", "evaluate", "format_table", "main",
           "make_env", "run_scene", "scene_tasks", "summarize"]


def check_run_fields(cfg) -> None:
    """Validate the protocol fields a run config has (``scenes``, ``threads``, ``workers``, ...).

    Called by the ``__post_init__`` of :class:`EvalConfig` and of the configs derived from it
    (:class:`~zerograsp_env.evaluation.compare.CompareConfig`); fields a config lacks are skipped.

    Raises:
        ZeroGraspError: The first bad field, with its value.
    """
    for name in ("scenes", "threads", "workers", "max_attempts", "width", "height"):
        value = getattr(cfg, name, 1)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ZeroGraspError(f"{name} must be an integer >= 1, got {value!r}")
    scale = getattr(cfg, "object_scale", "keep")
    if scale not in OBJECT_SCALES:
        raise ZeroGraspError(f"object_scale must be one of {list(OBJECT_SCALES)}, got {scale!r}")
    robot = getattr(cfg, "robot", "panda")
    if robot not in ("panda", "hand"):
        raise ZeroGraspError(f"robot must be 'panda' or 'hand', got {robot!r}")
    lo, hi = getattr(cfg, "objects_per_scene", (1, 1))
    if not 1 <= lo <= hi:
        raise ZeroGraspError(f"objects_per_scene must be (MIN, MAX) with 1 <= MIN <= MAX, got ({lo}, {hi})")


def derive_config(cls, source, **overrides):
    """``cls`` with every field it shares with the dataclass ``source`` copied, then ``overrides``.

    The one way a run config is built from another (a field added to both is never dropped).
    """
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    values = {f.name: getattr(source, f.name) for f in dataclasses.fields(source) if f.name in names}
    values.update(overrides)
    return cls(**values)


@dataclass(frozen=True)
class EvalConfig:
    """One closed-loop evaluation run.

    Attributes:
        policy: Policy name (see zerograsp_env.policies.policy_names) or module:Class.
        scenes: Number of scenes.
        seed: Seed of scene 0 (scene i uses seed + i).
        object_dir: Folder of mesh files, or none for the built-in objects.
        object_scale: How mesh files are scaled: keep (metric) or normalize.
        objects_per_scene: Objects per scene, MIN-MAX inclusive.
        max_attempts: Attempts per object.
        depth_noise: Stereo-like depth noise in the observations.
        width, height: Camera image size [px].
        threads: BLAS / torch threads of the process that runs a scene. Network policies give
            slightly different floating-point results with another thread count, and a tiny
            difference can change a grasp, so results are reproducible for a given value
            whatever workers is.
        workers: Parallel scene processes (the results do not depend on it).
        robot: panda (the arm; success = the object in the bin) or hand (the free-floating
            hand of the clutter-removal protocol; success = held after the retreat).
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
    workers: int = 1
    robot: str = "panda"

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects_per_scene", tuple(self.objects_per_scene))
        check_run_fields(self)


def make_env(cfg: EvalConfig):
    """The ``ZeroGraspPick-v0`` env of a run (objects, attempts, depth noise, image size)."""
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
        robot=cfg.robot,
    )


def run_scene(cfg: EvalConfig, scene: int, recorder=None, env=None) -> dict:
    """Run one scene to the end of the protocol.

    Args:
        cfg: The evaluation settings.
        scene: Scene index (the scene's seed is ``cfg.seed + scene``).
        recorder: Optional :class:`~zerograsp_env.recording.TrialRecorder` to log to.
        env: Optional env to reuse (else one is made and closed).

    Returns:
        ``{"objects": [...], "attempts": [...], "policy_errors": [...], "policy_time_s": [...],
        "execution_time_s": [...]}``; a policy that raises or returns garbage
        (:func:`~zerograsp_env.policies.decide`) costs that attempt (sent as an all-NaN action,
        an ``invalid_action`` of the env) and is listed in ``policy_errors`` with its message.
    """
    from zerograsp_env.policies import decide, fallback_grasp, is_privileged, make_policy

    own_env = env is None
    env = make_env(cfg) if own_env else env
    policy = make_policy(cfg.policy)
    privileged = is_privileged(policy)
    seed = cfg.seed + scene
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    if recorder:
        recorder.log_static_scene(env.unwrapped.sim)
    policy_times, exec_times, policy_errors = [], [], []
    done = False
    try:
        while not done:
            d = decide(policy, obs, env.unwrapped.privileged_objects() if privileged else None)
            out, action = d.output, d.action
            policy_times.append(d.seconds)
            if d.error is not None:  # the attempt goes to the env as "no grasp": the policy's failure
                policy_errors.append({"attempt": len(info.get("attempt_log", [])) + 1, "error": d.error})
            elif out.grasp is None:
                grasp = fallback_grasp(obs)
                if grasp is not None:  # nothing visible: the protocol still needs an attempt
                    out.grasp, action = grasp, grasp.to_action()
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
        "policy_errors": [dict(e, scene=scene) for e in policy_errors],
        "policy_time_s": policy_times,
        "execution_time_s": exec_times,
    }


def _run_scene_job(cfg: EvalConfig, scene: int, record_path: str | None) -> dict:
    """One scene in a worker process (its own env; its own recording file if any)."""
    from zerograsp_env.recording import TrialRecorder

    if record_path is None:
        return run_scene(cfg, scene)
    recorder = TrialRecorder(record_path)
    try:
        return run_scene(cfg, scene, recorder)
    finally:
        recorder.close()


class _SerialScenes:
    """The scenes of a serial run in this process: one env and one recording for all of them."""

    def __init__(self, record: str | None):
        self.record, self.env, self.recorder = record, None, None

    def __call__(self, cfg: EvalConfig, scene: int) -> dict:
        if self.env is None:  # made after the thread limit is set (the pool's initializer)
            from zerograsp_env.recording import TrialRecorder

            self.env = make_env(cfg)
            self.recorder = TrialRecorder(self.record) if self.record else None
        return run_scene(cfg, scene, self.recorder, env=self.env)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
        if self.recorder is not None:
            self.recorder.close()


def _limit_threads(threads: int) -> None:
    """``threads`` BLAS / torch threads in this process (the initializer of every scene process)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


def scene_tasks(cfg: EvalConfig, record_dir: str | None = None) -> list[tuple]:
    """The argument tuple of every scene's task in a parallel run: ``(cfg, i, recording file)``."""
    return [(cfg, i, os.path.join(record_dir, f"scene_{i:04d}.rrd") if record_dir else None)
            for i in range(cfg.scenes)]


def evaluate(cfg: EvalConfig, workers: int | None = None, record: str | None = None, progress: bool = True,
             checkpoint: str | Path | None = None) -> dict:
    """Run ``cfg.scenes`` scenes and summarise them (see :func:`summarize`).

    Scenes run through :func:`zerograsp_env.parallel.run_tasks`: inline with one worker (one
    env for all scenes), else in ``workers`` spawned processes; each process (this one for a
    serial run) first gets ``cfg.threads`` BLAS / torch threads, so ``workers`` does not change
    the results. With ``record``, a serial run writes one recording with every scene on one
    timeline; a parallel run records each scene in its own process and merges the files into
    ``record`` (one recording per scene inside the file).

    With ``checkpoint`` (a ``.jsonl`` file), every finished scene is appended to it (flushed to
    disk) and scenes found there from a run of the same configuration are not run again, so a
    run that was killed continues where it stopped and gives the same results (a last line cut
    by the kill is ignored). The caller deletes the file once the final results are written.

    Args:
        cfg: The run.
        workers: Scene processes (default ``cfg.workers``).
        record: Rerun recording to write (``.rrd``); it holds the scenes this call runs.
        progress: Progress bar.
        checkpoint: Scene-results file to resume from and append to, or None.

    Raises:
        ZeroGraspError: Unknown policy name, bad ``workers``.
    """
    from zerograsp_env.parallel import run_tasks
    from zerograsp_env.policies import check_policy_name

    workers = cfg.workers if workers is None else workers
    if workers < 1:
        raise ZeroGraspError(f"workers must be >= 1, got {workers}")
    check_policy_name(cfg.policy)
    t0 = time.perf_counter()
    results: list = [None] * cfg.scenes
    key = _run_key(cfg)
    for scene, res in _read_checkpoint(checkpoint, key):
        if scene < cfg.scenes:
            results[scene] = res
    todo = [i for i in range(cfg.scenes) if results[i] is None]
    if todo and cfg.object_dir is not None:  # converted once here, before the scene processes
        from zerograsp_env.object_pool import prepare_object_dir
        from zerograsp_env.objects import ObjectLoadConfig

        prepare_object_dir(cfg.object_dir, ObjectLoadConfig(scale=cfg.object_scale), progress=progress)
    tmp = tempfile.mkdtemp(prefix="zerograsp_rec_") if record and workers > 1 else None
    serial = _SerialScenes(record) if workers <= 1 else None
    if serial is not None:
        fn, jobs = serial, [(cfg, i) for i in todo]
    else:
        all_jobs = scene_tasks(cfg, tmp)
        fn, jobs = _run_scene_job, [all_jobs[i] for i in todo]
    if checkpoint:
        Path(checkpoint).parent.mkdir(parents=True, exist_ok=True)
    log = open(checkpoint, "a", encoding="utf-8") if checkpoint else None
    try:
        for j, res in run_tasks(fn, jobs, workers=workers, desc=cfg.policy, progress=progress,
                                initializer=_limit_threads, initargs=(cfg.threads,), unit="scene",
                                postfix=_postfix):
            results[todo[j]] = res
            if log is not None:
                log.write(json.dumps({"key": key, "scene": todo[j], "result": res}) + "\n")
                log.flush()
                os.fsync(log.fileno())
        if serial is not None:
            serial.close()  # flushes the recording
            serial = None
        if tmp:
            _merge_recordings([j[2] for j in jobs], record)
    finally:
        if log is not None:
            log.close()
        if serial is not None:
            serial.close()
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    summary = summarize(results, cfg)
    summary["wall_time_s"] = round(time.perf_counter() - t0, 3)
    return summary


def run_settings(cfg: EvalConfig) -> dict:
    """Everything that decides a run's results, JSON-normalised (``workers`` does not: a loaded
    file compares equal), with the policy's settings and weights
    (:func:`~zerograsp_env.policies.policy_fingerprint`) and the cell's physics
    (:func:`~zerograsp_env.physics_fingerprint.physics_fingerprint`)."""
    from zerograsp_env.physics_fingerprint import physics_fingerprint
    from zerograsp_env.policies import policy_fingerprint

    settings = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "workers"}
    settings["policy_settings"] = policy_fingerprint(cfg.policy)
    settings["physics"] = physics_fingerprint(cfg.robot)
    return json.loads(json.dumps(settings))


def _run_key(cfg: EvalConfig) -> str:
    """Short hash of :func:`run_settings` (the checkpoint lines of a run carry it)."""
    return hashlib.sha256(json.dumps(run_settings(cfg), sort_keys=True).encode()).hexdigest()[:16]


def _read_checkpoint(path: str | Path | None, key: str) -> list[tuple[int, dict]]:
    """(scene, result) of the lines of ``path`` written by a run with ``key``; a cut line is skipped."""
    if path is None or not Path(path).is_file():
        return []
    done = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:  # the last line of a killed run
            continue
        if entry.get("key") == key:
            done.append((int(entry["scene"]), entry["result"]))
    return done


def _postfix(done: list[dict]) -> dict:
    objs = [o for r in done for o in r["objects"]]
    return {"success": f"{sum(o['success'] for o in objs)}/{len(objs)}"}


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
    policy_time_per_attempt_mean_s (mean), policy_errors (scene, attempt, error of every call
    in which the policy raised or returned garbage), policy, seed, scenes.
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
        "policy_errors": [e for r in results for e in r.get("policy_errors", [])],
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


def build_parser():
    """The ``zerograsp-evaluate`` command line: every :class:`EvalConfig` field, plus
    ``--record FILE.rrd``, ``--json FILE.json`` and ``--quiet``."""
    p = config_parser(EvalConfig, prog="zerograsp-evaluate",
                      description="Run the paper's robot protocol with a policy and report per-object results.",
                      choices={"object_scale": OBJECT_SCALES})
    p.add_argument("--record", default=None, metavar="FILE.rrd", help="write a rerun recording")
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    from zerograsp_env.policies import check_policy_name

    args = build_parser().parse_args(argv)
    cfg = config_from_args(EvalConfig, args)
    check_policy_name(cfg.policy)
    # with --json, finished scenes go to FILE.partial.jsonl, so a killed run resumes from them
    checkpoint = f"{args.json}.partial.jsonl" if args.json else None
    summary = evaluate(cfg, record=args.record, progress=not args.quiet, checkpoint=checkpoint)
    print(format_table(summary))
    if args.json:
        write_json(args.json, summary)
        Path(checkpoint).unlink(missing_ok=True)
    if args.record:
        print(f"recording written to {args.record}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
