"""The clutter-removal benchmark of VGN / GIGA (stage: running policies over rounds of
``ZeroGraspClutterRemoval-v0``), ``zerograsp-clutter-removal``.

Every policy runs ``--rounds`` rounds for every seed of ``--seeds``; round ``r`` of seed ``s``
resets the env and the policy with ``s * 1_000_000 + r`` (:func:`round_seed`), so the same seeds
give the same scenes for every policy. One round is one task of
:func:`zerograsp_env.parallel.run_tasks` (inline, local processes or Ray); every process runs
with ``threads`` BLAS / torch threads and keeps one env (and one instance of each policy,
reseeded every round) between rounds, so the results do not depend on ``--workers`` or
``--backend``. Example::

    zerograsp-clutter-removal --policies vgn,geometric,zerograsp --scene packed \\
        --object-dir /data/clutter-objects/packed/test --rounds 100 --seeds 0-4 --workers 2 \\
        --vgn-weights vgn_conv.pth --out runs/clutter_removal/packed

(also ``python -m zerograsp_env.evaluation.clutter_removal``).

Outputs under ``--out``: ``<policy>.json`` per policy (:func:`summarize_rounds`, with the
``config`` it was run with, the policy's settings and weights fingerprint and the cell's
physics fingerprint included; an existing file with the same config is reused unless ``--force``;
while a policy runs, its finished rounds are kept in ``<policy>.partial.json`` so an interrupted
run resumes where it stopped), ``clutter_removal.json`` (every policy and the pairwise tests),
``clutter_removal.md`` (the measured table beside GIGA's published Table I) and
``clutter_removal.png``.

Metrics (as GIGA): grasp success rate GSR = successful grasps / grasps, declutter rate DR =
objects cleared / objects presented, both pooled over all rounds (and per seed, with the mean
and std over seeds). Statistics (:mod:`.statistics`): 95 % percentile bootstrap CIs with rounds
as clusters; for every pair of policies the paired bootstrap over the rounds both ran (DR:
objects cleared / presented on the same scenes; GSR: the difference of the pooled rates,
successes / grasps, each policy with its own number of grasps) and the exact McNemar test on per-object "cleared" outcomes paired by
(seed, round, object index) on identical scenes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import shlex
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zerograsp_env.cache import file_sha256
from zerograsp_env.cli import CliError, command, command_line, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .comparison_report import run_footer
from .output import write_figure, write_json, write_text
from .statistics import bootstrap_ci, mcnemar, paired_bootstrap, paired_ratio_bootstrap

__all__ = [
    "CONFIDENCE",
    "PUBLISHED_GIGA_TABLE_I",
    "ROUND_SEED_STRIDE",
    "ClutterRemovalConfig",
    "build_parser",
    "clutter_removal",
    "format_markdown",
    "format_table",
    "main",
    "pairwise_tests",
    "parse_seeds",
    "plot_results",
    "round_seed",
    "round_tasks",
    "run_policy",
    "run_round",
    "summarize_rounds",
]

_PROG = "zerograsp-clutter-removal"
_FORMAT = "zerograsp-clutter-removal-v1"
#: Round ``r`` of seed ``s`` uses the seed ``s * ROUND_SEED_STRIDE + r`` (env and policy).
ROUND_SEED_STRIDE = 1_000_000
#: Coverage, resamples and seed of every bootstrap (the same seed for all: common random numbers).
CONFIDENCE = 0.95
RESAMPLES = 10000
BOOTSTRAP_SEED = 0
#: Environment variable the VGN policy reads its weights from (policy.vgn_network.WEIGHTS_ENV_VAR).
VGN_WEIGHTS_ENV_VAR = "ZEROGRASP_VGN_WEIGHTS"
#: Seconds between two checkpoints of the finished rounds of a running policy.
_CHECKPOINT_EVERY_S = 15.0

#: GIGA (Jiang et al., RSS 2021) Table I, clutter removal with the simulated free-floating hand in
#: PyBullet, mean over 5 seeds x 100 rounds: {scene: {method: (GSR %, DR %)}}.
PUBLISHED_GIGA_TABLE_I: dict[str, dict[str, tuple[float, float]]] = {
    "packed": {"GPD": (35.4, 30.7), "SHAF": (56.6, 58.0), "VGN": (74.5, 79.2), "GIGA-Aff": (77.2, 78.9),
               "GIGA": (83.5, 84.3), "GIGA-HR": (87.9, 86.0)},
    "pile": {"GPD": (17.7, 9.2), "SHAF": (50.7, 42.6), "VGN": (60.7, 44.0), "GIGA-Aff": (67.8, 49.7),
             "GIGA": (69.3, 49.8), "GIGA-HR": (69.8, 51.1)},
}
_PUBLISHED_LABEL = "published (PyBullet, GIGA RSS 2021 Table I)"
_MEASURED_LABEL = "measured here (MuJoCo)"


# ----------------------------------------------------------------------------- config
def parse_seeds(text) -> tuple[int, ...]:
    """``"0-4"`` -> (0, 1, 2, 3, 4); ``"3"`` -> (3,); ``"0,2,5"`` -> (0, 2, 5); also mixed
    (``"0-2,7"``) and a sequence of ints. Seeds are distinct integers >= 0, kept in order.

    Raises:
        ZeroGraspError: Anything else (empty, negative, a reversed range, a repeated seed).
    """
    if isinstance(text, (tuple, list)):
        parts = [str(t) for t in text]
    else:
        parts = [p.strip() for p in str(text).split(",")]
    seeds: list[int] = []
    for part in parts:
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise ZeroGraspError(f"seeds: expected N, A-B or a comma-separated list of them (integers >= 0), "
                                 f"got {text!r}")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise ZeroGraspError(f"seeds: range {part!r} ends before it starts (got {text!r})")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise ZeroGraspError(f"seeds: a seed is given twice in {text!r}")
    if not seeds:
        raise ZeroGraspError(f"seeds: no seed in {text!r}")
    return tuple(seeds)


def round_seed(seed: int, round_index: int) -> int:
    """The env and policy seed of round ``round_index`` of ``seed``: ``seed * 1_000_000 + round``."""
    if not 0 <= round_index < ROUND_SEED_STRIDE:
        raise ZeroGraspError(f"round index must be within 0..{ROUND_SEED_STRIDE - 1}, got {round_index}")
    return int(seed) * ROUND_SEED_STRIDE + int(round_index)


@dataclass(frozen=True)
class ClutterRemovalConfig:
    """One clutter-removal benchmark run.

    Attributes:
        policies: Policy names (see zerograsp_env.policies.policy_names, or module:Class), in
            table order; the last one is the reference of the paired tests.
        scene: Scene type: pile or packed.
        object_dir: Folder of URDF (or mesh) objects, e.g. .../clutter-objects/packed/test;
            none for the env's built-in objects.
        rounds: Rounds (scenes) per seed.
        seeds: Seeds: N, A-B (inclusive) or a comma-separated list; round r of seed s uses
            the seed s * 1000000 + r for the env and the policy.
        robot: hand (the protocol's free-floating hand) or panda (the arm with IK).
        num_objects: Objects per scene (a packed scene may hold fewer).
        depth_noise: GIGA's "dex" depth noise in the observations.
        max_consecutive_failures: A round ends after this many failed grasps in a row (2: the
            released code of VGN and GIGA).
        workers: Parallel round processes (the results do not depend on it).
        backend: local (processes) or ray (a local Ray, or the cluster at address).
        address: Ray cluster address (backend ray only).
        threads: BLAS / torch threads of every round process (network results depend on it).
        vgn_weights: VGN weights file (sets ZEROGRASP_VGN_WEIGHTS for every worker); none: the
            environment variable as it is.
        out: Output folder.
        force: Re-run policies whose <out>/<policy>.json already matches this config.
        record: Folder for one rerun recording per round run (<record>/<policy>/seed<S>_round<R>.rrd):
            the workspace cube, the camera, what the policy used (TSDF or reconstruction points),
            its grasps and the motion. Rounds reused from earlier results are not recorded.
    """

    policies: tuple[str, ...] = ("vgn", "geometric", "zerograsp")
    scene: str = "packed"
    object_dir: str | None = None
    rounds: int = 100
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    robot: str = "hand"
    num_objects: int = 5
    depth_noise: bool = True
    max_consecutive_failures: int = 2
    workers: int = 1
    backend: str = "local"
    address: str | None = None
    threads: int = 1
    vgn_weights: str | None = None
    out: str = "runs/clutter_removal"
    force: bool = False
    record: str | None = None

    def __post_init__(self) -> None:
        from zerograsp_env.clutter_removal_v0 import ROBOTS, SCENES
        from zerograsp_env.parallel import BACKENDS

        names = (self.policies,) if isinstance(self.policies, str) else self.policies
        if isinstance(self.policies, str):
            names = self.policies.split(",")
        object.__setattr__(self, "policies", tuple(dict.fromkeys(n.strip() for n in names if n.strip())))
        object.__setattr__(self, "seeds", parse_seeds(self.seeds))
        if self.scene not in SCENES:
            raise ZeroGraspError(f"unknown scene {self.scene!r}; valid: {', '.join(SCENES)}")
        if self.robot not in ROBOTS:
            raise ZeroGraspError(f"unknown robot {self.robot!r}; valid: {', '.join(ROBOTS)}")
        if self.backend not in BACKENDS:
            raise ZeroGraspError(f"unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}")
        for name in ("rounds", "workers", "threads", "max_consecutive_failures", "num_objects"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ZeroGraspError(f"{name} must be an integer >= 1, got {value!r}")
        if self.rounds > ROUND_SEED_STRIDE:
            raise ZeroGraspError(f"rounds must be <= {ROUND_SEED_STRIDE} (the round seed stride), got {self.rounds}")
        if not 1 <= self.num_objects <= 12:
            raise ZeroGraspError(f"num_objects must be within 1..12, got {self.num_objects}")
        if self.object_dir is not None and not Path(self.object_dir).is_dir():
            raise ZeroGraspError(f"object_dir {self.object_dir!r} is not a folder")
        if self.address is not None and self.backend == "local":
            raise ZeroGraspError(f"address {self.address!r} is a Ray cluster address: it needs backend ray")
        if self.vgn_weights == "":
            object.__setattr__(self, "vgn_weights", None)


def _env_settings(cfg: ClutterRemovalConfig) -> tuple:
    """What the env of a round depends on (the key of a worker's env cache)."""
    return (cfg.scene, cfg.object_dir, cfg.robot, cfg.num_objects, cfg.depth_noise, cfg.max_consecutive_failures)


# ------------------------------------------------------------------- policy checks
def _policy_target(name: str) -> str:
    """``module:attr`` of a policy (the entry point's value for an installed name)."""
    if ":" in name:
        return name
    from importlib.metadata import entry_points

    from zerograsp_env.policies import ENTRY_POINT_GROUP

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            return ep.value
    return name


def _needs_vgn_weights(name: str) -> bool:
    """Whether the policy is the VGN policy (it reads ZEROGRASP_VGN_WEIGHTS)."""
    return _policy_target(name).split(":")[0] in ("policy.vgn", "policy.vgn_network")


def _vgn_weights_file() -> Path:
    """The VGN weights file the workers will use; an error naming both ways of giving it."""
    from policy.vgn_network import resolve_weights_path

    return resolve_weights_path(None)


def _apply_vgn_weights(cfg: ClutterRemovalConfig) -> None:
    """``--vgn-weights``: set the environment variable (inherited by spawned workers)."""
    if cfg.vgn_weights is not None:
        os.environ[VGN_WEIGHTS_ENV_VAR] = os.path.abspath(os.path.expanduser(cfg.vgn_weights))


def check_policies(cfg: ClutterRemovalConfig) -> dict[str, str | None]:
    """Check every policy name (and the VGN weights) before anything runs.

    Returns:
        ``{policy: sha256 of its VGN weights file, or None}``.

    Raises:
        ZeroGraspError: No policy, an unknown one (the message lists the installed ones), a
            missing VGN weights file (the message names --vgn-weights and ZEROGRASP_VGN_WEIGHTS).
    """
    from zerograsp_env.policies import check_policy_name, policy_names

    if not cfg.policies:
        raise ZeroGraspError(f"no policy given; available: {', '.join(policy_names())}")
    for name in cfg.policies:
        check_policy_name(name)
    _apply_vgn_weights(cfg)
    if cfg.vgn_weights is not None and any(_needs_vgn_weights(n) for n in cfg.policies):
        given = os.environ[VGN_WEIGHTS_ENV_VAR]
        if not Path(given).is_file():
            raise ZeroGraspError(f"--vgn-weights: VGN weights file {given!r} does not exist (it is passed to the "
                                 f"workers as {VGN_WEIGHTS_ENV_VAR}; give an existing vgn_conv.pth with "
                                 f"--vgn-weights PATH or set {VGN_WEIGHTS_ENV_VAR})")
    weights: dict[str, str | None] = {}
    for name in cfg.policies:
        weights[name] = file_sha256(_vgn_weights_file()) if _needs_vgn_weights(name) else None
    return weights


# -------------------------------------------------------------------- one round
_WORKER_ENVS: dict[tuple, object] = {}
_WORKER_POLICIES: dict[str, object] = {}


def _worker_env(cfg: ClutterRemovalConfig):
    """This process's env for ``cfg``'s settings (made once, reused by every round)."""
    key = _env_settings(cfg)
    env = _WORKER_ENVS.get(key)
    if env is None:
        import gymnasium as gym

        import zerograsp_env  # noqa: F401  (registers the env)

        env = gym.make("ZeroGraspClutterRemoval-v0", scene=cfg.scene, object_dir=cfg.object_dir, robot=cfg.robot,
                       num_objects=cfg.num_objects, depth_noise=cfg.depth_noise,
                       max_consecutive_failures=cfg.max_consecutive_failures)
        _WORKER_ENVS[key] = env
    return env


def _worker_policy(name: str):
    """This process's instance of policy ``name`` (reseeded by every round's ``reset``)."""
    policy = _WORKER_POLICIES.get(name)
    if policy is None:
        from zerograsp_env.policies import make_policy

        policy = _WORKER_POLICIES[name] = make_policy(name)
    return policy


def _close_worker_cache() -> None:
    """Close this process's envs and drop its policies (after a run in this process)."""
    for env in _WORKER_ENVS.values():
        env.close()
    _WORKER_ENVS.clear()
    _WORKER_POLICIES.clear()


def run_round(cfg: ClutterRemovalConfig, policy_name: str, seed: int, round_index: int) -> dict:
    """Run one round (one scene) of ``policy_name`` to its end.

    The env and the policy are reset with :func:`round_seed`. A policy that proposes no grasp
    (``out.grasp is None``) steps the env with 8 NaNs ("no grasp proposed": the round ends,
    not a grasp). So does a policy that raises or returns garbage
    (:func:`~zerograsp_env.policies.decide`): its round ends with termination ``policy_error``
    and the message in ``policy_errors``, and the run goes on with the next round.

    Returns:
        The round's record: ``seed``, ``round``, ``round_seed``, ``presented``, ``cleared``,
        ``left_workspace``, ``grasps``, ``successes``, ``termination``, ``failure_reasons``
        (counts), ``objects`` (per object in label order: ``name``, ``cleared``, ``attempts``,
        ``failure_reasons``), ``attempts`` (per grasp: ``object``, ``label``, ``success``,
        ``failure_reason``, ``action``: the executed env action (8,), world frame, see
        :mod:`zerograsp_env.grasp`), ``policy_errors`` (``grasp``, ``error``), ``timing`` (``decisions_s``:
        wall time of every ``policy.act``,
        ``round_s``: the whole round with the reset).
    """
    from zerograsp_env.policies import decide, is_privileged

    if cfg.vgn_weights is not None:  # Ray workers do not always inherit the driver's environment
        os.environ[VGN_WEIGHTS_ENV_VAR] = os.path.abspath(os.path.expanduser(cfg.vgn_weights))
    t_round = time.perf_counter()
    env = _worker_env(cfg)
    policy = _worker_policy(policy_name)
    privileged = is_privileged(policy)
    rs = round_seed(seed, round_index)
    obs, info = env.reset(seed=rs)
    policy.reset(rs)
    recorder = _round_recorder(cfg, policy_name, seed, round_index, env.unwrapped)
    decisions: list[float] = []
    attempt_actions: list[list[float]] = []  # the action of every executed grasp, in attempt order
    policy_errors: list[dict] = []
    done, truncated = False, False
    try:
        while not done:
            d = decide(policy, obs, env.unwrapped.privileged_objects() if privileged else None)
            out, action = d.output, d.action  # a policy error proposes nothing: the round ends
            decisions.append(d.seconds)
            if d.error is not None:
                policy_errors.append({"grasp": len(info.get("attempt_log", [])) + 1, "error": d.error})
            prev_obs = obs
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            if info["attempt"] is not None:
                attempt_actions.append([round(float(v), 5) for v in np.asarray(action, dtype=float)])
                if recorder is not None:
                    recorder.log_attempt(rs, len(info["attempt_log"]), prev_obs, out, env.unwrapped.last_execution,
                                         info["attempt"])
    finally:
        if recorder is not None:
            recorder.close()
    rnd = info["round"]
    termination = "policy_error" if policy_errors else rnd["termination"] or ("time_limit" if truncated else "unknown")
    return {
        "seed": int(seed),
        "round": int(round_index),
        "round_seed": rs,
        "presented": int(rnd["objects_presented"]),
        "cleared": int(rnd["objects_cleared"]),
        "left_workspace": int(rnd.get("objects_left_workspace", 0)),
        "grasps": int(rnd["grasps"]),
        "successes": int(rnd["successes"]),
        "termination": termination,
        "failure_reasons": dict(sorted(rnd["failure_reasons"].items())),
        "objects": [{"name": o["name"], "cleared": bool(o["success"]), "attempts": int(o["attempts"]),
                     "failure_reasons": list(o["failure_reasons"])} for o in info["objects"]],
        "attempts": [{"object": a["object"], "label": a["object_label"], "success": bool(a["success"]),
                      "failure_reason": a["failure_reason"], "action": act}
                     for a, act in zip(info["attempt_log"], attempt_actions, strict=True)],
        "policy_errors": policy_errors,
        "timing": {"decisions_s": [round(t, 4) for t in decisions],
                   "round_s": round(time.perf_counter() - t_round, 4)},
    }


def _round_recorder(cfg: ClutterRemovalConfig, policy_name: str, seed: int, round_index: int, env):
    """A recorder for this round (scene and workspace cube logged), or None without ``record``."""
    if cfg.record is None:
        return None
    from zerograsp_env.recording import TrialRecorder

    path = Path(cfg.record) / _policy_file_stem(policy_name) / f"seed{seed}_round{round_index:04d}.rrd"
    path.parent.mkdir(parents=True, exist_ok=True)
    recorder = TrialRecorder(path)
    recorder.log_static_scene(env.sim)
    recorder.log_workspace(env.workspace.origin, env.workspace.size_m)
    return recorder


def round_tasks(cfg: ClutterRemovalConfig, policy_name: str) -> list[tuple]:
    """The argument tuple of every round of a policy: ``(cfg, policy, seed, round)``, seed-major."""
    return [(cfg, policy_name, s, r) for s in cfg.seeds for r in range(cfg.rounds)]


# ------------------------------------------------------------------- summaries
def _rate(num: float, den: float) -> float | None:
    return None if den == 0 else round(float(num) / float(den), 4)


def _mean_std(values: list[float | None]) -> dict:
    """Mean and sample std (ddof 1; None with fewer than 2 values) of the defined values."""
    v = [float(x) for x in values if x is not None]
    return {
        "mean": round(float(np.mean(v)), 4) if v else None,
        "std": round(float(np.std(v, ddof=1)), 4) if len(v) >= 2 else None,
        "values": [None if x is None else float(x) for x in values],
    }


def _ci(sums, counts) -> dict | None:
    """The percentile bootstrap CI of sum(sums) / sum(counts), clusters = rounds (counts > 0)."""
    sums, counts = np.asarray(sums, float), np.asarray(counts, float)
    keep = counts > 0
    if not keep.any():
        return None
    ci = bootstrap_ci(sums[keep], counts[keep], confidence=CONFIDENCE, resamples=RESAMPLES, seed=BOOTSTRAP_SEED)
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in ci.to_dict().items()}


def _times(values: list[float]) -> dict:
    return {"median": round(float(np.median(values)), 4) if values else None,
            "mean": round(float(np.mean(values)), 4) if values else None,
            "count": len(values)}


def summarize_rounds(records: list[dict], seeds=None) -> dict:
    """Aggregate round records (:func:`run_round`) of one policy.

    Args:
        records: The rounds, in any order (they are sorted by seed and round).
        seeds: The seeds in report order (default: those of the records, ascending).

    Returns:
        ``rounds``, ``grasps``, ``successes``, ``objects`` (presented), ``objects_cleared``,
        ``objects_left_workspace``, ``grasp_success_rate`` (successes / grasps over all rounds),
        ``declutter_rate`` (cleared / presented), ``grasp_success_rate_ci`` and
        ``declutter_rate_ci`` (bootstrap over rounds: ``estimate``, ``low``, ``high``, ...),
        ``per_seed`` (per seed: rounds, grasps, successes, objects, cleared, the two rates),
        ``grasp_success_rate_over_seeds`` / ``declutter_rate_over_seeds`` (``mean``, ``std``
        (sample std, ddof 1), ``values``), ``failure_reason_counts``, ``termination_counts``,
        ``decision_time_s`` and ``round_time_s`` (``median``, ``mean``, ``count``; round also
        ``total``), ``objects_per_minute_per_core`` (objects cleared per minute of one core's
        round time), ``records``.
    """
    records = sorted(records, key=lambda r: (r["seed"], r["round"]))
    seeds = list(seeds) if seeds is not None else sorted({r["seed"] for r in records})
    tot = {k: sum(r[k] for r in records) for k in ("grasps", "successes", "presented", "cleared", "left_workspace")}
    per_seed = []
    for s in seeds:
        rs = [r for r in records if r["seed"] == s]
        g, su = sum(r["grasps"] for r in rs), sum(r["successes"] for r in rs)
        n, c = sum(r["presented"] for r in rs), sum(r["cleared"] for r in rs)
        per_seed.append({"seed": s, "rounds": len(rs), "grasps": g, "successes": su, "objects": n, "cleared": c,
                         "grasp_success_rate": _rate(su, g), "declutter_rate": _rate(c, n)})
    reasons: Counter = Counter()
    for r in records:
        reasons.update(r["failure_reasons"])
    decisions = [t for r in records for t in r.get("timing", {}).get("decisions_s", [])]
    round_times = [r["timing"]["round_s"] for r in records if "timing" in r]
    total_round_s = float(sum(round_times))
    return {
        "rounds": len(records),
        "grasps": tot["grasps"],
        "successes": tot["successes"],
        "objects": tot["presented"],
        "objects_cleared": tot["cleared"],
        "objects_left_workspace": tot["left_workspace"],
        "grasp_success_rate": _rate(tot["successes"], tot["grasps"]),
        "declutter_rate": _rate(tot["cleared"], tot["presented"]),
        "grasp_success_rate_ci": _ci([r["successes"] for r in records], [r["grasps"] for r in records]),
        "declutter_rate_ci": _ci([r["cleared"] for r in records], [r["presented"] for r in records]),
        "per_seed": per_seed,
        "grasp_success_rate_over_seeds": _mean_std([p["grasp_success_rate"] for p in per_seed]),
        "declutter_rate_over_seeds": _mean_std([p["declutter_rate"] for p in per_seed]),
        "failure_reason_counts": dict(sorted(reasons.items())),
        "termination_counts": dict(sorted(Counter(r["termination"] for r in records).items())),
        "decision_time_s": _times(decisions),
        "round_time_s": {**_times(round_times), "total": round(total_round_s, 2)},
        "objects_per_minute_per_core": (round(60.0 * tot["cleared"] / total_round_s, 3) if total_round_s > 0
                                        else None),
        "records": records,
    }


# ------------------------------------------------------------------- running
def _run_key(cfg: ClutterRemovalConfig, policy: str, weights_sha256: str | None) -> dict:
    """What a policy's result depends on (JSON-normalised, so a loaded file compares equal),
    the policy's settings and weights included (:func:`~zerograsp_env.policies.policy_fingerprint`)
    and the cell's physics (:func:`~zerograsp_env.physics_fingerprint.physics_fingerprint`);
    not workers, backend, address, out or force, which do not change the results."""
    from zerograsp_env.physics_fingerprint import physics_fingerprint
    from zerograsp_env.policies import policy_fingerprint

    key = {
        "format": _FORMAT,
        "policy": policy,
        "scene": cfg.scene,
        "object_dir": None if cfg.object_dir is None else os.path.abspath(cfg.object_dir),
        "object_files": _dir_fingerprint(cfg.object_dir),
        "robot": cfg.robot,
        "num_objects": cfg.num_objects,
        "depth_noise": cfg.depth_noise,
        "max_consecutive_failures": cfg.max_consecutive_failures,
        "rounds": cfg.rounds,
        "seeds": list(cfg.seeds),
        "round_seed": f"seed * {ROUND_SEED_STRIDE} + round",
        "threads": cfg.threads,
        "vgn_weights_sha256": weights_sha256,
        "policy_settings": policy_fingerprint(policy),
        "physics": physics_fingerprint(cfg.robot),
    }
    return json.loads(json.dumps(key))


def _dir_fingerprint(path: str | None) -> str | None:
    """sha256 of the relative paths and sizes of every file under ``path`` (None: built-in)."""
    if path is None:
        return None
    root = Path(path)
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(f"{f.relative_to(root).as_posix()}\t{f.stat().st_size}\n".encode())
    return h.hexdigest()[:16]


def _policy_file_stem(policy: str) -> str:
    """A file name for a policy name (a module:Class spec keeps only safe characters)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", policy)


def _load_matching(path: Path, key: dict) -> dict | None:
    """The JSON at ``path`` if it is a dict whose ``config`` equals ``key``, else None."""
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return saved if isinstance(saved, dict) and saved.get("config") == key else None


def _postfix(done: list[dict]) -> dict:
    g, s = sum(r["grasps"] for r in done), sum(r["successes"] for r in done)
    n, c = sum(r["presented"] for r in done), sum(r["cleared"] for r in done)
    return {"GSR": f"{100 * s / g:.1f}%" if g else "n/a", "DR": f"{100 * c / n:.1f}%" if n else "n/a"}


def run_policy(cfg: ClutterRemovalConfig, policy: str, *, workers: int | None = None, backend: str | None = None,
               checkpoint: str | Path | None = None, checkpoint_key: dict | None = None,
               progress: bool = True) -> list[dict]:
    """Every round of ``policy`` (:func:`round_tasks`): the round records, seed-major.

    Args:
        cfg: The run.
        policy: Policy name.
        workers, backend: Override ``cfg.workers`` / ``cfg.backend`` (same results).
        checkpoint: A JSON file that keeps the finished rounds (written atomically, at most every
            15 s and at the end); rounds found there with ``checkpoint_key`` are not run again.
        checkpoint_key: What the checkpoint must match to be reused.
        progress: Progress bar with the running GSR and DR.
    """
    from zerograsp_env.parallel import run_tasks

    from .evaluate import _limit_threads

    workers = cfg.workers if workers is None else workers
    backend = cfg.backend if backend is None else backend
    tasks = round_tasks(cfg, policy)
    done: dict[tuple[int, int], dict] = {}
    if checkpoint is not None:
        saved = _load_matching(Path(checkpoint), checkpoint_key)
        wanted = {(t[2], t[3]) for t in tasks}
        for rec in (saved or {}).get("records", []):
            if (rec["seed"], rec["round"]) in wanted:
                done[(rec["seed"], rec["round"])] = rec
    todo = [t for t in tasks if (t[2], t[3]) not in done]
    if progress and done:
        print(f"{policy}: resuming, {len(done)} of {len(tasks)} rounds from {checkpoint}", file=sys.stderr, flush=True)

    def save() -> None:
        if checkpoint is not None:
            write_json(checkpoint, {"config": checkpoint_key, "records": list(done.values())}, indent=None)

    if todo and cfg.object_dir is not None:  # converted once here, before the round processes
        from zerograsp_env.object_pool import prepare_object_dir

        prepare_object_dir(cfg.object_dir, progress=progress)
    last = time.monotonic()
    try:
        if todo:
            for i, rec in run_tasks(run_round, todo, workers=workers, backend=backend, address=cfg.address,
                                    desc=policy, progress=progress, initializer=_limit_threads,
                                    initargs=(cfg.threads,), unit="round", postfix=_postfix):
                done[(rec["seed"], rec["round"])] = rec
                if checkpoint is not None and time.monotonic() - last > _CHECKPOINT_EVERY_S:
                    save()
                    last = time.monotonic()
    finally:
        if todo and workers <= 1 and backend != "ray":
            _close_worker_cache()
        if todo and len(done) < len(tasks):
            save()
    return [done[(t[2], t[3])] for t in tasks]


def _policy_result(cfg: ClutterRemovalConfig, policy: str, key: dict, out: Path, progress: bool) -> tuple[dict, bool]:
    """The result of one policy, reused from ``<out>/<policy>.json`` when its config matches."""
    path = out / f"{_policy_file_stem(policy)}.json"
    if not cfg.force:
        saved = _load_matching(path, key)
        if saved is not None:
            return saved, True
    partial = out / f"{_policy_file_stem(policy)}.partial.json"
    if cfg.force and partial.exists():
        partial.unlink()
    t0 = time.perf_counter()
    records = run_policy(cfg, policy, checkpoint=partial, checkpoint_key=key, progress=progress)
    result = {"config": key, "policy": policy, "scene": cfg.scene, "robot": cfg.robot,
              **summarize_rounds(records, cfg.seeds), "wall_time_s": round(time.perf_counter() - t0, 2)}
    write_json(path, result, indent=1)
    partial.unlink(missing_ok=True)
    return result, False


# ------------------------------------------------------------------ statistics
def _sig(p) -> float | None:
    return None if p is None or (isinstance(p, float) and math.isnan(p)) else float(f"{p:.3g}")


def _pct_ci(low, high) -> list[float] | None:
    if low is None or high is None or math.isnan(low) or math.isnan(high):
        return None
    return [round(100 * low, 1), round(100 * high, 1)]


def pairwise_tests(results: dict[str, dict], pairs: list[tuple[str, str]] | None = None) -> list[dict]:
    """Paired tests of two policies on the rounds both ran, matched by (seed, round).

    Args:
        results: ``{policy: result}`` (:func:`summarize_rounds`, with ``records``).
        pairs: ``[(policy, other), ...]``; default every pair ``(a, b)`` with ``a`` before ``b``
            in ``results`` (so every policy against the last one, the reference).

    Returns:
        Per pair: ``policy``, ``reference``, ``rounds`` (matched), ``same_scenes`` (matched
        rounds whose objects are the same, by name and order), ``declutter_rate``
        (``diff_pct``, ``diff_ci_pct``, ``bootstrap_p``: paired bootstrap over the rounds with
        the same scenes of cleared / presented), ``grasp_success_rate`` (``diff_pct`` of the
        pooled rates over the matched rounds, its ``diff_ci_pct`` and ``bootstrap_p``: paired
        bootstrap of the pooled-rate difference, rounds resampled once for both policies,
        :func:`~.statistics.paired_ratio_bootstrap`), ``mcnemar_cleared`` (``objects``,
        ``b01`` policy failed and other cleared, ``b10`` the reverse, exact ``p_value``).
        Differences in percentage points, p-values to 3 significant digits.
    """
    names = list(results)
    pairs = list(itertools.combinations(names, 2)) if pairs is None else pairs
    out = []
    for a, b in pairs:
        ra = {(r["seed"], r["round"]): r for r in results[a]["records"]}
        rb = {(r["seed"], r["round"]): r for r in results[b]["records"]}
        keys = sorted(set(ra) & set(rb))
        same = [k for k in keys if [o["name"] for o in ra[k]["objects"]] == [o["name"] for o in rb[k]["objects"]]]
        entry: dict = {"policy": a, "reference": b, "rounds": len(keys), "same_scenes": len(same)}
        # DR: cleared / presented on identical scenes (same denominators).
        dr = {"diff_pct": None, "diff_ci_pct": None, "bootstrap_p": None}
        if same:
            d = paired_bootstrap([ra[k]["cleared"] for k in same], [rb[k]["cleared"] for k in same],
                                 [ra[k]["presented"] for k in same], confidence=CONFIDENCE, resamples=RESAMPLES,
                                 seed=BOOTSTRAP_SEED)
            dr = {"diff_pct": round(100 * d.estimate, 1), "diff_ci_pct": _pct_ci(d.low, d.high),
                  "bootstrap_p": _sig(d.p_value)}
        entry["declutter_rate"] = dr
        # GSR: the pooled difference and its paired bootstrap (rounds resampled once for both).
        ga, sa = sum(ra[k]["grasps"] for k in keys), sum(ra[k]["successes"] for k in keys)
        gb, sb = sum(rb[k]["grasps"] for k in keys), sum(rb[k]["successes"] for k in keys)
        pooled = None if not ga or not gb else round(100 * (sa / ga - sb / gb), 1)
        gsr = {"diff_pct": pooled, "diff_ci_pct": None, "bootstrap_p": None}
        if ga and gb:
            d = paired_ratio_bootstrap([ra[k]["successes"] for k in keys], [ra[k]["grasps"] for k in keys],
                                       [rb[k]["successes"] for k in keys], [rb[k]["grasps"] for k in keys],
                                       confidence=CONFIDENCE, resamples=RESAMPLES, seed=BOOTSTRAP_SEED)
            gsr.update({"diff_ci_pct": _pct_ci(d.low, d.high), "bootstrap_p": _sig(d.p_value)})
        entry["grasp_success_rate"] = gsr
        # McNemar on per-object cleared outcomes, paired by (seed, round, object index).
        va = [o["cleared"] for k in same for o in ra[k]["objects"]]
        vb = [o["cleared"] for k in same for o in rb[k]["objects"]]
        m = mcnemar(va, vb)
        entry["mcnemar_cleared"] = {"objects": m.n, "b01": m.b01, "b10": m.b10, "p_value": _sig(m.p_value)}
        out.append(entry)
    return out


# --------------------------------------------------------------------- report
def _fmt_pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def _fmt_ci(ci: dict | None) -> str:
    if not ci or ci.get("low") is None or ci.get("high") is None:
        return "n/a"
    return f"[{100 * ci['low']:.1f}, {100 * ci['high']:.1f}]"


def _fmt_mean_std(ms: dict) -> str:
    if ms["mean"] is None:
        return "n/a"
    return f"{100 * ms['mean']:.1f} ± {100 * ms['std']:.1f}" if ms["std"] is not None else f"{100 * ms['mean']:.1f}"


def _fmt_num(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def _fmt_p(p) -> str:
    return "n/a" if p is None else f"{p:.3g}"


def _reference_entry(pairwise: list[dict], policy: str, reference: str) -> dict | None:
    for e in pairwise:
        if e["policy"] == policy and e["reference"] == reference:
            return e
    return None


def format_table(result: dict) -> str:
    """The measured table (Markdown) beside GIGA's published figures for the same scene type."""
    scene, results, pairwise = result["config"]["scene"], result["results"], result["pairwise"]
    reference = result["config"]["policies"][-1] if result["config"]["policies"] else None
    lines = [
        f"### {scene}: {_MEASURED_LABEL}",
        "",
        "| policy | GSR % [95 % CI] | DR % [95 % CI] | GSR % mean ± std over seeds | DR % mean ± std over seeds "
        f"| grasps | rounds | paired p vs `{reference}`: GSR / DR / McNemar |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for policy, r in results.items():
        e = _reference_entry(pairwise, policy, reference) if policy != reference else None
        p = "reference" if e is None else (f"{_fmt_p(e['grasp_success_rate']['bootstrap_p'])} / "
                                           f"{_fmt_p(e['declutter_rate']['bootstrap_p'])} / "
                                           f"{_fmt_p(e['mcnemar_cleared']['p_value'])}")
        lines.append(
            f"| `{policy}` | {_fmt_pct(r['grasp_success_rate'])} {_fmt_ci(r['grasp_success_rate_ci'])} | "
            f"{_fmt_pct(r['declutter_rate'])} {_fmt_ci(r['declutter_rate_ci'])} | "
            f"{_fmt_mean_std(r['grasp_success_rate_over_seeds'])} | {_fmt_mean_std(r['declutter_rate_over_seeds'])} | "
            f"{r['grasps']} | {r['rounds']} | {p} |")
    lines += ["", f"### {scene}: {_PUBLISHED_LABEL}", "", "| method | GSR % | DR % | source |", "|---|---|---|---|"]
    for method, (gsr, dr) in PUBLISHED_GIGA_TABLE_I[scene].items():
        lines.append(f"| {method} | {gsr:.1f} | {dr:.1f} | {_PUBLISHED_LABEL} |")
    return "\n".join(lines)


def _pairwise_table(pairwise: list[dict]) -> str:
    lines = ["| policy | other | rounds (same scenes) | GSR diff pp [95 % CI], p "
             "| DR diff pp [95 % CI], p | McNemar cleared: wins / losses, p |",
             "|---|---|---|---|---|---|"]
    for e in pairwise:
        g, d, m = e["grasp_success_rate"], e["declutter_rate"], e["mcnemar_cleared"]

        def pp(v):
            return "n/a" if v is None else f"{v:+.1f}"

        def ci(c):
            return "n/a" if c is None else f"[{c[0]:.1f}, {c[1]:.1f}]"

        lines.append(
            f"| `{e['policy']}` | `{e['reference']}` | {e['rounds']} ({e['same_scenes']}) | "
            f"{pp(g['diff_pct'])} {ci(g['diff_ci_pct'])}, {_fmt_p(g['bootstrap_p'])} | "
            f"{pp(d['diff_pct'])} {ci(d['diff_ci_pct'])}, {_fmt_p(d['bootstrap_p'])} | "
            f"{m['b10']} / {m['b01']}, {_fmt_p(m['p_value'])} |")
    return "\n".join(lines)


def format_markdown(result: dict) -> str:
    """``clutter_removal.md``: the tables, the pairwise tests, failures, timings, command, config."""
    cfg = result["config"]
    results = result["results"]
    objects = f"`{cfg['object_dir']}`" if cfg["object_dir"] else "the env's built-in objects"
    seeds = ", ".join(map(str, cfg["seeds"]))
    lines = [
        f"# Clutter removal ({cfg['scene']})",
        "",
        (f"`ZeroGraspClutterRemoval-v0`, scene `{cfg['scene']}`, {cfg['num_objects']} objects per scene from "
         f"{objects}; {cfg['rounds']} rounds per seed, seeds {seeds} (round r of seed s: env and policy seed "
         f"s * {ROUND_SEED_STRIDE} + r, the same scenes for every policy). Robot: `{cfg['robot']}` "
         f"({'free-floating Panda hand, as the published protocol' if cfg['robot'] == 'hand' else 'Panda arm with IK'}). "
         f"Depth noise: {'GIGA dex noise on' if cfg['depth_noise'] else 'off'}. Termination: a round ends when the "
         f"table is clear, when the policy proposes no grasp, or after {cfg['max_consecutive_failures']} failed "
         f"grasp(s) in a row (20 grasps at most)."),
        "",
        format_table(result),
        "",
        (f"GSR = successful grasps / grasps, DR = objects cleared / objects presented, pooled over all rounds; "
         f"95 % CIs: percentile bootstrap over rounds ({RESAMPLES} resamples, seed {BOOTSTRAP_SEED}); "
         f"mean ± std: of the per-seed rates (sample std). The published figures are GIGA's, from PyBullet with "
         f"their object meshes and hand: a different simulator, so they are context, not a paired comparison."),
        "",
    ]
    if result["pairwise"]:
        lines += [
            "## Paired tests",
            "",
            _pairwise_table(result["pairwise"]),
            "",
            ("diff = policy - other in percentage points. DR: paired bootstrap over the rounds with identical scenes "
             "(cleared / presented of the resampled rounds, both policies on the same resample). GSR: the difference "
             "of the pooled rates (successes / grasps, each policy with its own grasps), the rounds resampled once "
             "for both policies. p bootstrap = min(1, 2 (1 + #resamples on the smaller side of 0) / "
             "(resamples + 1)). McNemar: exact test on per-object cleared outcomes paired by (seed, round, object "
             "index) (wins = policy cleared it and the other did not); it treats objects as independent. No "
             "correction for multiple comparisons."),
            "",
        ]
    lines += ["## Failures, terminations and time", "",
              "| policy | failure reasons (grasps) | terminations (rounds) | left workspace | decision s median / mean "
              "| round s median | objects / min / core |",
              "|---|---|---|---|---|---|---|"]
    for policy, r in results.items():
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failure_reason_counts"].items(), key=lambda kv: -kv[1])) or "-"
        terms = ", ".join(f"{k} {v}" for k, v in r["termination_counts"].items()) or "-"
        dt, rt = r["decision_time_s"], r["round_time_s"]
        tput = r["objects_per_minute_per_core"]
        lines.append(
            f"| `{policy}` | {fails} | {terms} | {r['objects_left_workspace']} | "
            f"{_fmt_num(dt['median'], '.3f')} / {_fmt_num(dt['mean'], '.3f')} | "
            f"{_fmt_num(rt['median'], '.2f')} | {_fmt_num(tput, '.2f')} |")
    lines += [
        "",
        ("Failure reasons count failed grasps (`zerograsp_env.executor.FAILURE_REASONS` and the hand's). "
         "Decision = wall time of one `policy.act` (including the last one that proposed nothing); round = the "
         "round's wall time with the reset; objects / min / core = objects cleared per minute of one core's "
         "round time."),
        "",
    ]
    return "\n".join(lines + run_footer(result))


def plot_results(result: dict, path: str | Path) -> Path:
    """``clutter_removal.png``: GSR and DR per policy with CI whiskers; GIGA's published VGN and
    GIGA figures for the same scene type as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = result["results"]
    scene = result["config"]["scene"]
    names = list(results)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 1.4 * len(names) + 5.0), 5.0), constrained_layout=True)
    published = PUBLISHED_GIGA_TABLE_I[scene]
    for ax, (key, label, col) in zip(axes, (("grasp_success_rate", "grasp success rate", 0),
                                            ("declutter_rate", "declutter rate", 1))):
        values = [100 * (results[n][key] or 0.0) for n in names]
        err = []
        for n, v in zip(names, values):
            ci = results[n][f"{key}_ci"]
            if ci and ci.get("low") is not None and ci.get("high") is not None:
                err.append([max(0.0, v - 100 * ci["low"]), max(0.0, 100 * ci["high"] - v)])
            else:
                err.append([0.0, 0.0])
        bars = ax.bar(x, values, 0.6, yerr=np.array(err).T, capsize=4, color="tab:blue", label=_MEASURED_LABEL)
        ax.bar_label(bars, fmt="%.1f", fontsize=8, padding=2)
        for method, style in (("VGN", ("tab:orange", "--")), ("GIGA", ("tab:green", ":"))):
            ax.axhline(published[method][col], color=style[0], linestyle=style[1],
                       label=f"{method} {published[method][col]:.1f} (published, PyBullet)")
        ax.set_xticks(x, names, rotation=20, ha="right")
        ax.set_ylim(0, 122)  # room above 100 % for the legend, clear of the tick labels
        ax.set_yticks(np.arange(0, 101, 20))
        ax.set_ylabel(f"{label} [%]")
        ax.set_title(f"{scene}: {label}")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", ncol=3, frameon=False)
    return write_figure(path, fig)


# ----------------------------------------------------------------------- main
def command_for(cfg: ClutterRemovalConfig) -> str:
    """The command line that runs ``cfg`` (every result-relevant setting spelled out)."""
    return command_line(_PROG, cfg)


def clutter_removal(cfg: ClutterRemovalConfig, command: str | None = None, progress: bool = True) -> dict:
    """Run (or reuse) every policy on the same rounds and write the report files.

    Policy names and the VGN weights are checked before anything runs.

    Returns:
        The content of ``<out>/clutter_removal.json``: ``format``, ``command``, ``config``
        (every field of ``cfg``), ``results`` {policy: its ``<policy>.json``},
        ``pairwise`` (:func:`pairwise_tests`), ``statistics`` (their settings), ``published``
        (GIGA Table I for the scene type), ``reused`` {policy: bool}, ``wall_time_s``.
    """
    from zerograsp_env.parallel import resolve_backend

    weights = check_policies(cfg)
    resolve_backend(cfg.backend)  # ray without Ray installed: an error before anything runs
    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    results, reused = {}, {}
    n = len(cfg.policies)
    for i, policy in enumerate(cfg.policies):
        key = _run_key(cfg, policy, weights[policy])
        if progress:
            print(f"[{i + 1}/{n}] {policy}: {cfg.rounds} rounds x {len(cfg.seeds)} seeds, {cfg.scene}",
                  file=sys.stderr, flush=True)
        res, was_reused = _policy_result(cfg, policy, key, out, progress)
        results[policy], reused[policy] = res, was_reused
        if progress:
            note = f"reused {out / (_policy_file_stem(policy) + '.json')}" if was_reused else f"{res['wall_time_s']:.0f} s"
            print(f"[{i + 1}/{n}] {policy}: GSR {_fmt_pct(res['grasp_success_rate'])} %, "
                  f"DR {_fmt_pct(res['declutter_rate'])} % over {res['rounds']} rounds ({note})",
                  file=sys.stderr, flush=True)
    result = {
        "format": _FORMAT,
        "command": command or command_for(cfg),
        "config": json.loads(json.dumps(dataclasses.asdict(cfg))),
        "results": results,
        "pairwise": pairwise_tests(results),
        "statistics": {"confidence": CONFIDENCE, "resamples": RESAMPLES, "seed": BOOTSTRAP_SEED, "cluster": "round",
                       "reference": cfg.policies[-1],
                       "pairs": "every pair (a, b) with a before b in --policies; the table shows each against "
                                "the reference (the last policy)"},
        "published": {"label": _PUBLISHED_LABEL, "scene": cfg.scene,
                      "gsr_dr_pct": {k: list(v) for k, v in PUBLISHED_GIGA_TABLE_I[cfg.scene].items()}},
        "reused": reused,
        "wall_time_s": round(time.perf_counter() - t0, 2),
    }
    write_json(out / "clutter_removal.json", result, indent=1)
    write_text(out / "clutter_removal.md", format_markdown(result))
    plot_results(result, out / "clutter_removal.png")
    return result


def _seeds_argument(text: str) -> tuple[int, ...]:
    import argparse

    try:
        return parse_seeds(text)
    except ZeroGraspError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser():
    """The ``zerograsp-clutter-removal`` command line: every :class:`ClutterRemovalConfig`
    field, plus ``--json FILE`` and ``--quiet``."""
    from zerograsp_env.clutter_removal_v0 import ROBOTS, SCENES
    from zerograsp_env.parallel import BACKENDS

    p = config_parser(ClutterRemovalConfig, prog=_PROG, exclude=("seeds",),
                      description="Run the VGN / GIGA clutter-removal benchmark: policies x seeds x rounds, one report.",
                      choices={"scene": SCENES, "robot": ROBOTS, "backend": BACKENDS})
    p.add_argument("--seeds", type=_seeds_argument, default=ClutterRemovalConfig.seeds, metavar="SEEDS",
                   help="seeds: N, A-B (inclusive) or a comma-separated list; each runs --rounds rounds, round r "
                        "of seed s with seed s * 1000000 + r (default: 0-4)")
    p.add_argument("--json", default=None, metavar="FILE.json",
                   help="also write the result as JSON: the policy's result for one policy, else clutter_removal.json")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(ClutterRemovalConfig, args)
    except ZeroGraspError as exc:
        raise CliError(f"{_PROG}: {exc}") from None
    result = clutter_removal(cfg, command=f"{_PROG} " + shlex.join(argv) if argv else _PROG,
                             progress=not args.quiet)
    if args.json:
        write_json(args.json, result["results"][cfg.policies[0]] if len(cfg.policies) == 1 else result, indent=1)
    print(format_table(result))
    print(f"\nwritten: {', '.join(str(Path(cfg.out) / n) for n in ('clutter_removal.json', 'clutter_removal.md', 'clutter_removal.png'))}"
          + (f", {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
