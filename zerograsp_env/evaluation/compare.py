"""Compare grasp policies in closed loop: the same scenes, the same seeds, one table.

Every policy runs :func:`zerograsp_env.evaluate.evaluate` on the same scenes (scene ``i`` uses
seed ``seed + i``, for the env and the policy), 3-4 objects per scene, up to 3 attempts per
object (the paper's protocol). Objects:

* ``test`` (default; also ``val`` / ``train``): that split of the procedural object library
  (:mod:`policy.data.library`), objects the network never saw in training. The split is
  exported once as metric OBJ files into the user cache
  (``cache_dir("library") / <hash> / <split>``, see :mod:`zerograsp_env.cache`), keyed by a
  content hash of the :class:`~policy.data.library.LibraryConfig` and of the generator code,
  and every CoACD decomposition is computed right away, exactly as the env loads the files, so
  the evaluation's loads are cache hits. Metric, so ``object_scale="keep"``.
* ``builtin``: the env's built-in objects.
* a folder of mesh files (``object_scale`` applies; default ``"keep"``).

Outputs under ``--out`` (default ``runs/compare``): ``<policy>.json`` per policy (the config and
the evaluate summary; an existing file with the same config is reused unless ``--force``),
``comparison.json``, ``comparison.md`` (table, command, config) and ``comparison.png``.

CLI::

    python -m policy.compare --policies geometric,zerograsp --scenes 20 --objects test --workers 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation.evaluate import EvalConfig, evaluate

__all__ = [
    "DEFAULT_POLICIES",
    "CompareConfig",
    "check_policies",
    "compare",
    "format_markdown_table",
    "known_graspable",
    "library_key",
    "main",
    "prepare_library_split",
    "table_rows",
]

DEFAULT_POLICIES: tuple[str, ...] = (
    "geometric",
    "octree-unet",
    "zerograsp-no-refine",
    "zerograsp-no-collision",
    "zerograsp-depth-collision",
    "zerograsp-depth-masks",
    "zerograsp",
)
_FORMAT = "zerograsp-compare-v1"
_LIBRARY_FORMAT = "zerograsp-library-export-v1"
_MARKER = "prepared.json"  # inside the split folder; its presence = export + decompositions done
_TABLE_HEADER = (
    "| policy | objects | success % | first-attempt % | mean attempts | policy s/attempt (median / mean) "
    "| top failure reasons |"
)


@dataclass(frozen=True)
class CompareConfig:
    """One comparison run.

    Attributes:
        policies: Policy names (see :func:`zerograsp_env.policies.policy_names`, or ``module:Class``), in table order.
        scenes: Scenes per policy (scene i uses seed ``seed + i``).
        objects: ``"test"`` / ``"val"`` / ``"train"`` (a split of the object library),
            ``"builtin"`` (the env's built-in set) or a folder of mesh files.
        seed: Seed of scene 0.
        workers: Processes for the scenes and for the CoACD decompositions (same results).
        out: Output folder.
        objects_per_scene: (min, max) objects per scene, inclusive.
        max_attempts: Attempts per object.
        object_scale: ``"keep"`` (metric meshes) or ``"normalize"``; only used for a folder
            (library objects are metric and always use ``"keep"``).
        depth_noise: Stereo-like depth noise in the observations.
        width, height: Camera image size [px].
        force: Re-run policies whose ``<out>/<policy>.json`` already matches this config.
        labels: Dataset folder with the objects' label records (``objects/<name>.npz``); adds
            the columns over *known graspable* objects (see :func:`known_graspable`).
    """

    policies: tuple[str, ...] = DEFAULT_POLICIES
    scenes: int = 20
    objects: str = "test"
    seed: int = 0
    workers: int = 2
    out: str = "runs/compare"
    objects_per_scene: tuple[int, int] = (3, 4)
    max_attempts: int = 3
    object_scale: str = "keep"
    depth_noise: bool = False
    width: int = 640
    height: int = 480
    force: bool = False
    labels: str | None = None


# --------------------------------------------------------------------------------------------
# Objects


def library_key(config=None) -> str:
    """Content hash of a library config and of the code that generates and writes its meshes.

    A changed config or a changed generator gives a new key, so a cached export is never stale.
    """
    from zerograsp_env.cache import content_hash

    from policy.data import library, shapes
    from policy.data.library import LibraryConfig

    config = config or LibraryConfig()
    code = b"".join(Path(m.__file__).read_bytes() for m in (shapes, library))
    return content_hash(_LIBRARY_FORMAT, json.dumps(dataclasses.asdict(config), sort_keys=True), code)


def prepare_library_split(split: str = "test", config=None, workers: int = 2, progress: bool = True) -> Path:
    """Export one split of the object library into the user cache and decompose every object.

    The first call writes ``cache_dir("library") / library_key(config) / <split>/<id>.obj``
    (+ ``.mtl``; ``library.json`` one level up) and computes each CoACD decomposition by
    loading the files as the env does (filling the CoACD content-hash cache), with a progress
    bar. The folder appears atomically (built in a temporary folder, then renamed) with a
    ``prepared.json`` marker, so later calls, parallel ones included, return it at once.

    Args:
        split: ``"train"``, ``"val"`` or ``"test"``.
        config: The :class:`~policy.data.library.LibraryConfig` (default: the standard 330).
        workers: Decomposition processes (inline with ``workers <= 1``).
        progress: Show a progress bar.

    Returns:
        The split folder, usable as the env's ``object_dir`` with ``object_scale="keep"``.

    Raises:
        ZeroGraspError: Unknown split, or an object could not be loaded / decomposed.
    """
    from zerograsp_env.cache import cache_dir

    from policy.data.library import SPLITS, LibraryConfig, ObjectLibrary

    if split not in SPLITS:
        raise ZeroGraspError(f"unknown split {split!r}; available: {list(SPLITS)}")
    config = config or LibraryConfig()
    root = cache_dir("library") / library_key(config)
    final = root / split
    if (final / _MARKER).is_file():
        return final
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".tmp-{split}-"))
    try:
        t0 = time.perf_counter()
        library = ObjectLibrary(config)
        paths = library.export(tmp, split=split)
        failures = _decompose(paths, workers, progress)
        if failures:
            raise ZeroGraspError(
                f"{len(failures)} library objects could not be prepared: "
                + "; ".join(f"{oid}: {msg}" for oid, msg in sorted(failures.items()))
            )
        marker = {
            "format": _LIBRARY_FORMAT,
            "split": split,
            "config": dataclasses.asdict(config),
            "objects": [p.stem for p in paths],
            "seconds": round(time.perf_counter() - t0, 2),
        }
        (tmp / split / _MARKER).write_text(json.dumps(marker, indent=1))
        os.replace(tmp / "library.json", root / "library.json")
        if final.exists() and not (final / _MARKER).is_file():  # left over from an older layout
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.rename(tmp / split, final)
        except OSError:  # another process finished first: its folder is the same
            if not (final / _MARKER).is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def _decompose(paths: list[Path], workers: int, progress: bool) -> dict[str, str]:
    """Load every file as the env does (CoACD hulls into the cache); returns {id: error}."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    from zerograsp_env.objects import ObjectLoadConfig

    from policy.data.library import _decompose_one, _init_worker

    load_config = ObjectLoadConfig(scale="keep")  # what the env uses for object_dir files
    jobs = [(str(p), p.stem, load_config) for p in paths]
    failures: dict[str, str] = {}
    with tqdm(total=len(jobs), desc="CoACD (library objects)", unit="obj", disable=not progress) as bar:
        if workers <= 1:
            results = []
            for job in jobs:
                results.append(_decompose_one(*job))
                bar.update()
        else:
            results = []
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker) as pool:
                for future in as_completed([pool.submit(_decompose_one, *job) for job in jobs]):
                    results.append(future.result())
                    bar.update()
    for object_id, _, _, error in results:
        if error is not None:
            failures[object_id] = error
    return failures


def _check_objects(spec: str) -> None:
    from policy.data.library import SPLITS

    if spec == "builtin" or spec in SPLITS:
        return
    if not Path(spec).is_dir():
        raise ZeroGraspError(
            f"--objects must be one of {['builtin', *SPLITS]} or an existing folder of mesh files, got {spec!r}"
        )


def _resolve_objects(cfg: CompareConfig, progress: bool) -> tuple[str | None, str, dict]:
    """(object_dir for EvalConfig, object_scale, description of the objects)."""
    from policy.data.library import SPLITS, LibraryConfig

    if cfg.objects == "builtin":
        return None, cfg.object_scale, {"source": "builtin"}
    if cfg.objects in SPLITS:
        folder = prepare_library_split(cfg.objects, workers=cfg.workers, progress=progress)
        info = {
            "source": "library",
            "split": cfg.objects,
            "library_key": library_key(),
            "library_config": dataclasses.asdict(LibraryConfig()),
            "num_files": sum(1 for _ in folder.glob("*.obj")),
            "dir": str(folder),
        }
        return str(folder), "keep", info
    return str(Path(cfg.objects).resolve()), cfg.object_scale, {"source": "folder", "dir": str(Path(cfg.objects).resolve())}


# --------------------------------------------------------------------------------------------
# Running


def check_policies(names) -> None:
    """Raise unless every name is a registered policy (before any work is done).

    Raises:
        ZeroGraspError: An unknown or empty name list; the message lists the available names.
    """
    from zerograsp_env.policies import check_policy_name, policy_names

    if not names:
        raise ZeroGraspError(f"no policy given; available: {policy_names()}")
    for name in names:
        check_policy_name(name)


def _eval_config(cfg: CompareConfig, policy: str, object_dir: str | None, object_scale: str) -> EvalConfig:
    return EvalConfig(
        policy=policy,
        scenes=cfg.scenes,
        seed=cfg.seed,
        object_dir=object_dir,
        object_scale=object_scale,
        objects_per_scene=tuple(cfg.objects_per_scene),
        max_attempts=cfg.max_attempts,
        depth_noise=cfg.depth_noise,
        width=cfg.width,
        height=cfg.height,
    )


def _run_key(eval_cfg: EvalConfig, objects: dict) -> dict:
    """What a per-policy result depends on (JSON-normalised, so a loaded file compares equal)."""
    return json.loads(json.dumps({"format": _FORMAT, "eval": dataclasses.asdict(eval_cfg), "objects": objects}))


def _reuse_or_compute(path: Path, key_field: str, key, value_field: str, force: bool, compute) -> tuple[object, bool]:
    """``saved[value_field]`` of the JSON at ``path`` when ``saved[key_field] == key`` (and not
    ``force``), else ``compute()``, written there atomically as ``{key_field: key, value_field:
    value}``; returns ``(value, reused)``."""
    if path.is_file() and not force:
        try:
            saved = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            saved = None
        if saved and saved.get(key_field) == key and value_field in saved:
            return saved[value_field], True
    value = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({key_field: key, value_field: value}, indent=1))
    os.replace(tmp, path)
    return value, False


def _run_policy(eval_cfg: EvalConfig, objects: dict, path: Path, cfg: CompareConfig, progress: bool) -> tuple[dict, bool]:
    """The summary of one policy, reused from ``path`` when its config matches; (summary, reused)."""
    return _reuse_or_compute(path, "config", _run_key(eval_cfg, objects), "summary", cfg.force,
                             lambda: evaluate(eval_cfg, workers=cfg.workers, progress=progress))


def compare(cfg: CompareConfig, command: str | None = None, progress: bool = True) -> dict:
    """Run (or reuse) every policy on the same scenes and write the comparison files.

    Policy names, scene count and objects are checked before anything runs.

    Args:
        cfg: The comparison.
        command: The command line to write into the report (default: this module's CLI
            rebuilt from ``cfg``).
        progress: Progress bars and one line per policy.

    Returns:
        The content of ``<out>/comparison.json``: ``format``, ``command``, ``config``,
        ``objects``, ``rows`` (the table, same numbers as the Markdown), ``summaries``
        {policy: evaluate summary}, ``reused`` {policy: bool}, ``wall_time_s``.

    Raises:
        ZeroGraspError: Unknown policy (the message lists the available ones), bad arguments.
    """
    check_policies(cfg.policies)
    if cfg.scenes < 1:
        raise ZeroGraspError(f"scenes must be >= 1, got {cfg.scenes}")
    if cfg.workers < 1:
        raise ZeroGraspError(f"workers must be >= 1, got {cfg.workers}")
    _check_objects(cfg.objects)
    if cfg.labels and not (Path(cfg.labels) / "objects").is_dir():
        raise ZeroGraspError(f"--labels: {cfg.labels} has no objects/ folder of label records (a dataset folder "
                             f"written by python -m policy.data.generate)")
    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    object_dir, object_scale, objects = _resolve_objects(cfg, progress)
    summaries, reused = {}, {}
    for i, policy in enumerate(cfg.policies):
        eval_cfg = _eval_config(cfg, policy, object_dir, object_scale)
        if progress:
            print(f"[{i + 1}/{len(cfg.policies)}] {policy}: {cfg.scenes} scenes", file=sys.stderr, flush=True)
        summary, was_reused = _run_policy(eval_cfg, objects, out / f"{policy}.json", cfg, progress)
        summaries[policy], reused[policy] = summary, was_reused
        if progress:
            note = "reused " + str(out / f"{policy}.json") if was_reused else f"{summary.get('wall_time_s', 0):.0f} s"
            print(
                f"[{i + 1}/{len(cfg.policies)}] {policy}: success {100 * summary['success_rate']:.1f} % "
                f"of {summary['num_objects']} objects ({note})",
                file=sys.stderr,
                flush=True,
            )
    graspable = None
    if cfg.labels:
        eval_cfg = _eval_config(cfg, cfg.policies[0], object_dir, object_scale)
        graspable = known_graspable(_graspability(eval_cfg, objects, cfg, out / "graspability.json", progress), summaries)
    result = {
        "format": _FORMAT,
        "command": command or _command_for(cfg),
        "config": dataclasses.asdict(cfg),
        "objects": objects,
        "rows": table_rows(summaries, graspable),
        "graspable": None if graspable is None else sorted([s, n] for (s, n), ok in graspable.items() if ok),
        "summaries": summaries,
        "reused": reused,
        "wall_time_s": round(time.perf_counter() - t0, 2),
    }
    (out / "comparison.json").write_text(json.dumps(result, indent=1))
    (out / "comparison.md").write_text(format_markdown(result))
    plot_comparison(result, out / "comparison.png")
    return result


def _graspability(eval_cfg: EvalConfig, objects: dict, cfg: CompareConfig, path: Path, progress: bool) -> dict:
    """:func:`policy.graspability.graspability_for_scenes` of the scenes, reused from ``path``."""
    from .graspability import GraspabilityConfig, graspability_for_scenes

    key = json.loads(json.dumps({
        "scenes": [eval_cfg.seed, eval_cfg.scenes, list(eval_cfg.objects_per_scene), eval_cfg.width, eval_cfg.height],
        "objects": objects, "labels": str(cfg.labels), "test": dataclasses.asdict(GraspabilityConfig()),
    }))
    result, _ = _reuse_or_compute(path, "key", key, "result", cfg.force,
                                  lambda: graspability_for_scenes(eval_cfg, cfg.labels, progress=progress))
    return result


def known_graspable(graspability: dict, summaries: dict[str, dict]) -> dict[tuple[int, str], bool]:
    """Objects known to be graspable: ``{(scene, name): bool}`` for every object of the scenes.

    Known graspable = a physics-verified label grasp is free and reachable at the start of the
    scene (:mod:`policy.graspability`), or some policy of this comparison put the object in the
    bin. The label test alone misses objects (only a few hundred label grasps per object are
    physics-verified, sampled without the table), hence the union; objects outside the set are
    the ones that neither the labels nor any policy could pick.
    """
    known = {(s["scene"], o["name"]): bool(o["graspable"]) for s in graspability["scenes"] for o in s["objects"]}
    for summary in summaries.values():
        for o in summary["objects"]:
            key = (o["scene"], o["name"])
            known[key] = known.get(key, False) or bool(o["success"])
    return known


# --------------------------------------------------------------------------------------------
# Report


def _top_failures(counts: dict[str, int], k: int = 3) -> str:
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[:k]
    return ", ".join(f"{name} {n}" for name, n in ranked) if ranked else "-"


def _round(value, digits: int):
    return None if value is None else round(float(value), digits)


def table_rows(summaries: dict[str, dict], graspable: dict[tuple[int, str], bool] | None = None) -> list[dict]:
    """One row per policy with the numbers exactly as the table shows them.

    Keys: policy, objects, success_pct, first_attempt_pct (1 decimal), mean_attempts
    (2 decimals), policy_s_median, policy_s_mean (3 decimals, None if no attempt),
    top_failures (the 3 most frequent failure reasons with counts), failure_reason_counts;
    with ``graspable`` (:func:`known_graspable`) also graspable_objects,
    graspable_success_pct and graspable_first_attempt_pct over the known graspable objects.
    """
    rows = []
    for policy, s in summaries.items():
        extra = {}
        if graspable is not None:
            sel = [o for o in s["objects"] if graspable.get((o["scene"], o["name"]), False)]
            n = max(1, len(sel))
            extra = {
                "graspable_objects": len(sel),
                "graspable_success_pct": round(100 * sum(bool(o["success"]) for o in sel) / n, 1),
                "graspable_first_attempt_pct": round(
                    100 * sum(bool(o["success"]) and o["attempts"] == 1 for o in sel) / n, 1),
            }
        rows.append(
            {
                "policy": policy,
                "objects": int(s["num_objects"]),
                "success_pct": round(100 * s["success_rate"], 1),
                "first_attempt_pct": round(100 * s["first_attempt_success_rate"], 1),
                "mean_attempts": round(s["mean_attempts"], 2),
                "policy_s_median": _round(s.get("policy_time_per_attempt_s"), 3),
                "policy_s_mean": _round(s.get("policy_time_per_attempt_mean_s"), 3),
                "top_failures": _top_failures(s.get("failure_reason_counts", {})),
                "failure_reason_counts": dict(s.get("failure_reason_counts", {})),
                **extra,
            }
        )
    return rows


def _fmt_s(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def format_markdown_table(rows: list[dict]) -> str:
    """The comparison table as Markdown (one row per policy)."""
    graspable = bool(rows) and "graspable_objects" in rows[0]
    header, rule = _TABLE_HEADER, "|---|---|---|---|---|---|---|"
    if graspable:
        header = header.replace("| mean attempts", "| known graspable: objects / success % / first-attempt % | mean attempts")
        rule += "---|"
    lines = [header, rule]
    for r in rows:
        g = (f"{r['graspable_objects']} / {r['graspable_success_pct']:.1f} / {r['graspable_first_attempt_pct']:.1f} | "
             if graspable else "")
        lines.append(
            f"| `{r['policy']}` | {r['objects']} | {r['success_pct']:.1f} | {r['first_attempt_pct']:.1f} | {g}"
            f"{r['mean_attempts']:.2f} | {_fmt_s(r['policy_s_median'])} / {_fmt_s(r['policy_s_mean'])} | "
            f"{r['top_failures']} |"
        )
    return "\n".join(lines)


def format_markdown(result: dict) -> str:
    """``comparison.md``: title, table, the command, objects and config."""
    cfg = result["config"]
    objects = result["objects"]
    if objects["source"] == "library":
        what = (f"object library `{objects['split']}` split ({objects['num_files']} objects, "
                f"library key `{objects['library_key']}`, `{objects['dir']}`)")
    elif objects["source"] == "builtin":
        what = "the env's built-in objects"
    else:
        what = f"mesh folder `{objects['dir']}` (scale `{cfg['object_scale']}`)"
    lo, hi = cfg["objects_per_scene"]
    reused = [p for p, r in result["reused"].items() if r]
    lines = [
        "# Closed-loop policy comparison",
        "",
        (f"{cfg['scenes']} scenes per policy (scene i: seed {cfg['seed']} + i, same scenes for every policy), "
        f"{lo}-{hi} objects per scene from {what}, up to {cfg['max_attempts']} attempts per object, "
        f"{cfg['width']}x{cfg['height']}, depth noise {'on' if cfg['depth_noise'] else 'off'}."),
        "",
        format_markdown_table(result["rows"]),
        "",
        ("Success = the object ends in the drop bin. Mean attempts count objects that reached the bin "
        "without an attempt of their own as 0. Policy time = wall time of `policy.act` per attempt. "
        "Failure reasons count failed attempts, plus objects that left the pick area."
        + (" Known graspable = a physics-verified label grasp is collision-free and reachable at the start "
           "of the scene (`python -m policy.graspability`, labels from `" + str(cfg.get("labels")) + "`), or some "
           "policy of this table picked the object." if cfg.get("labels") else "")),
        "",
        "Command:",
        "",
        "```bash",
        result["command"],
        "```",
        "",
        "Config:",
        "",
        "```json",
        json.dumps(cfg, indent=1),
        "```",
        "",
        f"Wall time {result['wall_time_s']:.0f} s" + (f" (reused: {', '.join(reused)})." if reused else "."),
        "",
    ]
    return "\n".join(lines)


def plot_comparison(result: dict, path: str | Path) -> Path:
    """``comparison.png``: success and first-attempt success per policy; policy time per attempt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = result["rows"]
    names = [r["policy"] for r in rows]
    x = np.arange(len(rows))
    graspable = bool(rows) and "graspable_objects" in rows[0]
    w = 0.27 if graspable else 0.38
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(max(9.0, 1.6 * len(rows) + 5.0), 4.2), constrained_layout=True)
    series = [("success_pct", "success"), ("first_attempt_pct", "first attempt")]
    if graspable:
        series.append(("graspable_success_pct", f"success, known graspable ({rows[0]['graspable_objects']})"))
    for j, (key, label) in enumerate(series):
        offset = (j - (len(series) - 1) / 2) * w
        values = [r[key] for r in rows]
        bars = ax1.bar(x + offset, values, w, label=label)
        ax1.bar_label(bars, fmt="%.0f", fontsize=8)
    ax1.set_ylim(0, 110)
    ax1.set_ylabel("objects [%]")
    ax1.set_title(f"success ({rows[0]['objects'] if rows else 0} objects, {result['config']['scenes']} scenes)")
    ax1.legend(loc="lower right", fontsize=8)
    for offset, key, label in ((-w / 2, "policy_s_median", "median"), (w / 2, "policy_s_mean", "mean")):
        values = [r[key] or 0.0 for r in rows]
        bars = ax2.bar(x + offset, values, w, label=label)
        ax2.bar_label(bars, fmt="%.2f", fontsize=8)
    ax2.set_ylabel("policy time per attempt [s]")
    ax2.set_title("policy time per attempt")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.set_xticks(x, names, rotation=20, ha="right")
        ax.grid(axis="y", alpha=0.3)
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# CLI


def _command_for(cfg: CompareConfig) -> str:
    lo, hi = cfg.objects_per_scene
    argv = [
        "--policies", ",".join(cfg.policies), "--scenes", str(cfg.scenes), "--objects", cfg.objects,
        "--seed", str(cfg.seed), "--workers", str(cfg.workers), "--out", cfg.out,
        "--objects-per-scene", f"{lo}-{hi}", "--max-attempts", str(cfg.max_attempts),
        "--object-scale", cfg.object_scale, "--width", str(cfg.width), "--height", str(cfg.height),
    ]
    if cfg.depth_noise:
        argv.append("--depth-noise")
    if cfg.labels:
        argv += ["--labels", cfg.labels]
    return "python -m policy.compare " + shlex.join(argv)


def _parse_policies(text: str) -> tuple[str, ...]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    return tuple(dict.fromkeys(names))


def build_parser() -> argparse.ArgumentParser:
    from zerograsp_env.evaluation.evaluate import _parse_range

    p = argparse.ArgumentParser(prog="python -m policy.compare", description=__doc__.split("\n")[0])
    p.add_argument("--policies", type=_parse_policies, default=DEFAULT_POLICIES,
                   help=f"comma-separated policy names (default: {','.join(DEFAULT_POLICIES)})")
    p.add_argument("--scenes", type=int, default=CompareConfig.scenes)
    p.add_argument("--objects", default=CompareConfig.objects,
                   help="test (library test split, default), val, train, builtin, or a folder of meshes")
    p.add_argument("--seed", type=int, default=CompareConfig.seed)
    p.add_argument("--workers", type=int, default=CompareConfig.workers, help="parallel processes (same results)")
    p.add_argument("--out", default=CompareConfig.out, help="output folder")
    p.add_argument("--objects-per-scene", type=_parse_range, default=CompareConfig.objects_per_scene,
                   metavar="MIN-MAX")
    p.add_argument("--max-attempts", type=int, default=CompareConfig.max_attempts)
    p.add_argument("--object-scale", choices=["keep", "normalize"], default=CompareConfig.object_scale,
                   help="for a mesh folder only (library objects are metric)")
    p.add_argument("--depth-noise", action="store_true", help="stereo-like depth noise")
    p.add_argument("--width", type=int, default=CompareConfig.width)
    p.add_argument("--height", type=int, default=CompareConfig.height)
    p.add_argument("--labels", default=None,
                   help="dataset folder with objects/<name>.npz: add the known-graspable columns")
    p.add_argument("--force", action="store_true", help="re-run policies whose JSON already matches")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    cfg = CompareConfig(
        policies=args.policies,
        scenes=args.scenes,
        objects=args.objects,
        seed=args.seed,
        workers=args.workers,
        out=args.out,
        objects_per_scene=args.objects_per_scene,
        max_attempts=args.max_attempts,
        object_scale=args.object_scale,
        depth_noise=args.depth_noise,
        width=args.width,
        height=args.height,
        force=args.force,
        labels=args.labels,
    )
    command = "python -m policy.compare " + shlex.join(argv) if argv else "python -m policy.compare"
    try:
        result = compare(cfg, command=command, progress=not args.quiet)
    except ZeroGraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_markdown_table(result["rows"]))
    print(f"\nwritten: {', '.join(str(Path(cfg.out) / n) for n in ('comparison.json', 'comparison.md', 'comparison.png'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
