"""Compare grasp policies in closed loop (stage: running every policy on the same scenes, with
reuse of earlier per-policy results), ``zerograsp-compare``.

Every policy runs :func:`zerograsp_env.evaluation.evaluate.evaluate` on the same scenes (scene
``i`` uses seed ``seed + i``, for the env and the policy), 3-4 objects per scene, up to 3
attempts per object (the paper's protocol). Objects (:mod:`.objects`): ``test`` (default; also
``val`` / ``train``), a split of the procedural object library exported once into the user cache
with its CoACD hulls; ``builtin``, the env's built-in objects; or a folder of mesh files
(``object_scale`` applies; default ``"keep"``).

Outputs under ``--out`` (default ``runs/compare``): ``<policy>.json`` per policy (the config and
the evaluate summary; an existing file with the same config is reused unless ``--force``),
``comparison.json``, ``comparison.md`` (table, pairwise tests, command, config) and
``comparison.png`` (:mod:`.comparison_report`). With ``--labels`` also ``graspability.json``
(:mod:`.graspability`, reused the same way). Statistics (:mod:`.statistics`): 95 % bootstrap CIs
over scenes per policy, and every policy tested against the reference, the last policy of
``--policies`` (paired bootstrap difference and exact McNemar test on the same objects).

CLI::

    zerograsp-compare --policies geometric,zerograsp --scenes 20 --objects test --workers 2
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from zerograsp_env.cli import command, command_line, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .comparison_report import (
    format_markdown_table,
    format_pairwise_table,
    known_graspable,
    pairwise_tests,
    statistics_settings,
    table_rows,
    write_report,
)
from .evaluate import EvalConfig, check_run_fields, derive_config, evaluate, run_settings
from .objects import OBJECT_SCALES, check_objects, resolve_objects
from .output import write_json

__all__ = [
    "DEFAULT_POLICIES",
    "CompareConfig",
    "build_parser",
    "check_policies",
    "command_for",
    "compare",
    "eval_config",
    "main",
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
_PROG = "zerograsp-compare"


@dataclass(frozen=True)
class CompareConfig:
    """One comparison run.

    Attributes:
        policies: Policy names (see zerograsp_env.policies.policy_names, or module:Class), in
            table order.
        scenes: Scenes per policy (scene i uses seed seed + i).
        objects: test / val / train (a split of the object library), builtin (the env's
            built-in set) or a folder of mesh files.
        seed: Seed of scene 0.
        workers: Processes for the scenes and for the CoACD decompositions (same results).
        threads: BLAS / torch threads of every scene process (network results depend on it).
        out: Output folder.
        objects_per_scene: Objects per scene, MIN-MAX inclusive.
        max_attempts: Attempts per object.
        object_scale: keep (metric meshes) or normalize; only used for a folder (library
            objects are metric and always use keep).
        depth_noise: Stereo-like depth noise in the observations.
        width, height: Camera image size [px].
        force: Re-run policies whose <out>/<policy>.json already matches this config.
        labels: Dataset folder with the objects' label records (objects/<name>.npz); adds the
            columns over known graspable objects.
        robot: panda (the arm; success = in the bin) or hand (the free-floating hand).
    """

    policies: tuple[str, ...] = DEFAULT_POLICIES
    scenes: int = 20
    objects: str = "test"
    seed: int = 0
    workers: int = 2
    threads: int = 1
    out: str = "runs/compare"
    objects_per_scene: tuple[int, int] = (3, 4)
    max_attempts: int = 3
    object_scale: str = "keep"
    depth_noise: bool = False
    width: int = 640
    height: int = 480
    force: bool = False
    labels: str | None = None
    robot: str = "panda"

    def __post_init__(self) -> None:
        names = (self.policies,) if isinstance(self.policies, str) else self.policies
        object.__setattr__(self, "policies", tuple(dict.fromkeys(n.strip() for n in names if n.strip())))
        object.__setattr__(self, "objects_per_scene", tuple(self.objects_per_scene))
        check_run_fields(self)


def check_policies(names) -> None:
    """Raise unless every name is a registered policy (before any work is done).

    Raises:
        ZeroGraspError: An unknown or empty name list; the message lists the available names.
    """
    from zerograsp_env.policies import check_policy_name, policy_names

    if not names:
        raise ZeroGraspError(f"no policy given; available: {', '.join(policy_names())}")
    for name in names:
        check_policy_name(name)


def eval_config(cfg: CompareConfig, policy: str, object_dir: str | None, object_scale: str) -> EvalConfig:
    """The :class:`EvalConfig` of one policy: every field shared with ``cfg`` copied."""
    return derive_config(EvalConfig, cfg, policy=policy, object_dir=object_dir, object_scale=object_scale)


def _run_key(eval_cfg: EvalConfig, objects: dict) -> dict:
    """What a per-policy result depends on (JSON-normalised, so a loaded file compares equal):
    :func:`~zerograsp_env.evaluation.evaluate.run_settings` and the objects."""
    return json.loads(json.dumps({"format": _FORMAT, "eval": run_settings(eval_cfg), "objects": objects}))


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
    write_json(path, {key_field: key, value_field: value}, indent=1)
    return value, False


def _run_policy(eval_cfg: EvalConfig, objects: dict, path: Path, cfg: CompareConfig, progress: bool) -> tuple[dict, bool]:
    """The summary of one policy, reused from ``path`` when its config matches; (summary, reused).

    While it runs, its finished scenes are kept in ``<policy>.partial.jsonl`` beside ``path``, so a
    killed comparison resumes inside the policy it was running."""
    partial = path.with_name(path.stem + ".partial.jsonl")
    if cfg.force:
        partial.unlink(missing_ok=True)
    summary, reused = _reuse_or_compute(path, "config", _run_key(eval_cfg, objects), "summary", cfg.force,
                                        lambda: evaluate(eval_cfg, progress=progress, checkpoint=partial))
    partial.unlink(missing_ok=True)
    return summary, reused


def _graspability(eval_cfg: EvalConfig, objects: dict, cfg: CompareConfig, path: Path, progress: bool) -> dict:
    """:func:`~zerograsp_env.evaluation.graspability.graspability_for_scenes` of the scenes,
    reused from ``path``."""
    from .graspability import GraspabilityConfig, graspability_for_scenes

    key = json.loads(json.dumps({
        "scenes": [eval_cfg.seed, eval_cfg.scenes, list(eval_cfg.objects_per_scene), eval_cfg.width, eval_cfg.height],
        "objects": objects, "labels": str(cfg.labels), "test": dataclasses.asdict(GraspabilityConfig()),
    }))
    result, _ = _reuse_or_compute(path, "key", key, "result", cfg.force,
                                  lambda: graspability_for_scenes(eval_cfg, cfg.labels, progress=progress))
    return result


def compare(cfg: CompareConfig, command: str | None = None, progress: bool = True) -> dict:
    """Run (or reuse) every policy on the same scenes and write the comparison files.

    Policy names, objects and the labels folder are checked before anything runs.

    Args:
        cfg: The comparison.
        command: The command line to write into the report (default: :func:`command_for`).
        progress: Progress bars and one line per policy.

    Returns:
        The content of ``<out>/comparison.json``: ``format``, ``command``, ``config``,
        ``objects``, ``rows`` (the table, same numbers as the Markdown, with the CIs),
        ``pairwise`` (:func:`~.comparison_report.pairwise_tests`: every policy against the last
        one), ``statistics`` (their settings), ``graspable``, ``summaries`` {policy: evaluate
        summary}, ``reused`` {policy: bool}, ``wall_time_s``.

    Raises:
        ZeroGraspError: Unknown policy (the message lists the available ones), bad objects or
            labels folder.
    """
    check_policies(cfg.policies)
    check_objects(cfg.objects)
    if cfg.labels and not (Path(cfg.labels) / "objects").is_dir():
        raise ZeroGraspError(f"--labels: {cfg.labels} has no objects/ folder of label records (a dataset folder "
                             f"written by zerograsp-generate)")
    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    object_dir, object_scale, objects = resolve_objects(cfg.objects, cfg.object_scale, cfg.workers, progress)
    summaries, reused = {}, {}
    for i, policy in enumerate(cfg.policies):
        ecfg = eval_config(cfg, policy, object_dir, object_scale)
        if progress:
            print(f"[{i + 1}/{len(cfg.policies)}] {policy}: {cfg.scenes} scenes", file=sys.stderr, flush=True)
        summary, was_reused = _run_policy(ecfg, objects, out / f"{policy}.json", cfg, progress)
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
        ecfg = eval_config(cfg, cfg.policies[0], object_dir, object_scale)
        graspable = known_graspable(_graspability(ecfg, objects, cfg, out / "graspability.json", progress), summaries)
    result = {
        "format": _FORMAT,
        "command": command or command_for(cfg),
        "config": dataclasses.asdict(cfg),
        "objects": objects,
        "rows": table_rows(summaries, graspable),
        "pairwise": pairwise_tests(summaries),
        "statistics": statistics_settings(cfg.policies[-1]),
        "graspable": None if graspable is None else sorted([s, n] for (s, n), ok in graspable.items() if ok),
        "summaries": summaries,
        "reused": reused,
        "wall_time_s": round(time.perf_counter() - t0, 2),
    }
    write_report(result, out)
    return result


def command_for(cfg: CompareConfig) -> str:
    """The ``zerograsp-compare`` command line that runs ``cfg`` (every setting spelled out;
    ``--force`` left out, it does not change the results)."""
    return command_line(_PROG, cfg)


def build_parser():
    """The ``zerograsp-compare`` command line: every :class:`CompareConfig` field and ``--quiet``."""
    p = config_parser(CompareConfig, prog=_PROG,
                      description="Compare grasp policies in closed loop: the same scenes, the same seeds, one table.",
                      choices={"object_scale": OBJECT_SCALES})
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    cfg = config_from_args(CompareConfig, args)
    result = compare(cfg, command=f"{_PROG} " + shlex.join(argv) if argv else _PROG, progress=not args.quiet)
    print(format_markdown_table(result["rows"]))
    if result["pairwise"]:
        print(f"\nagainst the reference `{cfg.policies[-1]}`:\n" + format_pairwise_table(result["pairwise"]))
    print(f"\nwritten: {', '.join(str(Path(cfg.out) / n) for n in ('comparison.json', 'comparison.md', 'comparison.png'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
