"""Generate the synthetic grasp dataset (a small ZeroGrasp-11B): sharded, resumable.

Example (``zerograsp-generate``, or ``python -m policy.data.generate``)::

    zerograsp-generate --out data/zg --scenes 2000 --split train --workers 2

Objects: the procedural library, plus the clutter-removal benchmark's household train
objects when ``--pile-dir`` / ``--packed-dir`` name their folders (``pile/train`` and
``packed/train``; :mod:`policy.data.object_sets`, a held-out ``val`` part of each).

Two phases, both parallel and resumable: (1) per-object ground truth of every object the
requested scenes use (``objects/<id>.npz``: surface, SDF and executed grasp tries, positives and
negatives, :mod:`policy.data.executed_labels`), (2) the scenes (``cell`` / ``pile`` / ``packed``
round-robin, one view per camera, clean and noisy depth, :mod:`policy.data.scenes`),
``--scenes-per-shard`` per shard file (``<split>/shard_00000.npz``, written atomically). The manifest records the configuration; running the same command again skips
what exists and writes what is missing. Scene ``i`` of a split is seeded from
``(--seed, split, i)``, so any backend and any number of workers give the same data.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from zerograsp_env.cli import add_config_arguments, command, config_from_args, config_parser
from zerograsp_env.errors import PhysicsError, ZeroGraspError
from zerograsp_env.parallel import BACKENDS, run_tasks
from zerograsp_env.physics_fingerprint import physics_fingerprint

from .executed_labels import OUTCOMES, ExecutedLabelConfig
from .library import LibraryConfig
from .object_sets import ObjectSet, ObjectSetConfig
from .object_store import ObjectStoreConfig, ensure_object_record, load_object_record
from .scenes import SceneConfig, render_scene, scene_grasp_labels
from .shards import Manifest, is_complete_npz, write_npz_atomic

__all__ = ["GenerateCommand", "GenerateConfig", "build_parser", "scene_plan", "generate", "main"]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines the data.

    Attributes:
        seed: Base seed of the scenes.
        object_set: The objects (procedural library and benchmark train folders).
        scene: Scene composition and rendering.
        objects: Per-object labels.
        scenes_per_shard: Scenes stored per shard file.
    """

    seed: int = 0
    object_set: ObjectSetConfig = field(default_factory=ObjectSetConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    objects: ObjectStoreConfig = field(default_factory=ObjectStoreConfig)
    scenes_per_shard: int = 8

    def as_dict(self) -> dict:
        return _jsonable(asdict(self))


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    return x


def _seed(*parts) -> int:
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:8], "little")


def scene_plan(config: GenerateConfig, objects: ObjectSet, split: str, index: int) -> tuple[str, list[str]]:
    """Kind and object ids of scene ``index`` of ``split`` (deterministic).

    A ``pile`` scene draws from the library and the pile objects, ``packed`` from the library
    and the packed objects, ``cell`` from all.
    """
    kinds = config.scene.kinds
    kind = kinds[index % len(kinds)]
    families = {"pile": ("library", "pile"), "packed": ("library", "packed")}.get(kind, (None,))
    ids = sorted({i for f in families for i in objects.ids(split, f)})
    if not ids:
        raise ZeroGraspError(f"split {split!r} has no objects for {kind} scenes")
    rng = np.random.default_rng(_seed(config.seed, split, index, "objects"))
    lo, hi = config.scene.objects_range
    n = int(rng.integers(lo, hi + 1))
    return kind, [ids[i] for i in rng.choice(len(ids), size=min(n, len(ids)), replace=False)]


@functools.lru_cache(maxsize=2)
def _object_set(config: ObjectSetConfig) -> ObjectSet:
    """One :class:`ObjectSet` per configuration and process (its graspability filter reads every
    library mesh once, a few seconds, which every shard task would otherwise repeat)."""
    return ObjectSet(config)


def _object_task(root: str, config: GenerateConfig, object_id: str) -> dict:
    objects = _object_set(config.object_set)
    return ensure_object_record(
        root, object_id, lambda: objects.asset(object_id), config.objects,
        _seed(config.object_set.library.seed, object_id, "labels"),
    )


#: Draws of a scene whose simulation fails (diverges, or a clutter scene keeps no object)
#: before the generation gives up; retry k > 0 re-draws the layout from ``(seed, split, index,
#: "scene", k)`` (retry 0 is the scene's own seed, so scenes that succeed are unchanged).
_SCENE_RETRIES = 3


def _render_with_retries(config: GenerateConfig, objects: ObjectSet, split: str, index: int, kind: str,
                         planned: list[str]) -> tuple[dict, int]:
    """``render_scene`` of scene ``index``, re-drawn on a physics failure; (scene, retry used)."""
    assets = [objects.asset(i) for i in planned]
    for retry in range(_SCENE_RETRIES):
        parts = (config.seed, split, index, "scene") + ((retry,) if retry else ())
        try:
            return render_scene(assets, config.scene, np.random.default_rng(_seed(*parts)), kind), retry
        except (PhysicsError, ZeroGraspError) as err:
            last = err
    raise ZeroGraspError(f"{split} scene {index} ({kind}, objects {planned}) failed {_SCENE_RETRIES} times: {last}")


def _shard_task(root: str, config: GenerateConfig, split: str, shard: int, scene_indices: list[int]) -> dict:
    """Render and label the scenes of one shard and write it atomically."""
    t0 = time.perf_counter()
    objects = _object_set(config.object_set)
    arrays: dict[str, np.ndarray] = {}
    n_pos = n_neg = 0
    for j, index in enumerate(scene_indices):
        kind, planned = scene_plan(config, objects, split, index)
        scene, retry = _render_with_retries(config, objects, split, index, kind, planned)
        ids = scene["object_ids"]
        records = [load_object_record(root, i) for i in ids]
        labels = scene_grasp_labels(scene["poses"], scene["placed"], records, config.scene)
        p = f"s{j:03d}/"
        arrays[p + "scene_index"] = np.int64(index)
        arrays[p + "kind"] = np.array(kind)
        if retry:
            arrays[p + "retry"] = np.int64(retry)
        arrays[p + "object_ids"] = np.array(ids)
        arrays[p + "families"] = np.array([objects.family(i) for i in ids])
        arrays[p + "poses"] = scene["poses"].astype(np.float64)
        arrays[p + "placed"] = scene["placed"]
        arrays[p + "grasp_rows"] = labels["grasp_rows"].astype(np.float32)
        for k, rec in enumerate(records):
            arrays[p + f"o{k}/valid_index"] = labels["valid_index"][k]
            arrays[p + f"o{k}/clear"] = labels["clear"][k]
            arrays[p + f"o{k}/point_labels"] = labels["point_labels"][k].astype(np.float16)
            executed_fail = labels["clear"][k] & (rec["grasp_physics_ok"] != 1)
            n_neg += int(executed_fail.sum())
        for v, view in enumerate(scene["views"]):
            for key, value in view.items():
                arrays[p + f"v{v}/{key}"] = value
        n_pos += len(labels["grasp_rows"])
    path = Path(root) / split / f"shard_{shard:05d}.npz"
    write_npz_atomic(path, arrays)
    return {"file": path.name, "scenes": list(map(int, scene_indices)), "valid_grasps": n_pos,
            "clear_negatives": n_neg, "seconds": round(time.perf_counter() - t0, 2)}


def generate(
    out: str | Path,
    scenes: int,
    split: str = "train",
    config: GenerateConfig = GenerateConfig(),
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> dict:
    """Generate (or complete) ``scenes`` scenes of ``split`` under ``out``; returns stats."""
    if split not in SPLITS:
        raise ZeroGraspError(f"unknown split {split!r}; valid: {list(SPLITS)}")
    if scenes < 1:
        raise ZeroGraspError(f"--scenes must be >= 1, got {scenes}")
    root = Path(out)
    manifest = Manifest(root)
    manifest.check_config(config.as_dict())
    manifest.check_physics(physics_fingerprint("hand"))
    objects = _object_set(config.object_set)
    t0 = time.perf_counter()

    object_ids = sorted({i for s in range(scenes) for i in scene_plan(config, objects, split, s)[1]})
    obj_stats = {}
    for _, st in run_tasks(
        _object_task, [(str(root), config, i) for i in object_ids], workers, backend, address, "objects", progress
    ):
        obj_stats[st["object_id"]] = st
    t_objects = time.perf_counter() - t0

    k = config.scenes_per_shard
    jobs = []
    for shard in range((scenes + k - 1) // k):
        indices = list(range(shard * k, min(scenes, (shard + 1) * k)))
        path = root / split / f"shard_{shard:05d}.npz"
        done = manifest.shards(split).get(path.name)
        if done is not None and done["scenes"] == indices and is_complete_npz(path):
            continue
        jobs.append((str(root), config, split, shard, indices))
    written = []
    for _, info in run_tasks(_shard_task, jobs, workers, backend, address, f"{split} shards", progress):
        manifest.add_shard(split, info["file"], info)
        written.append(info)
    wall = time.perf_counter() - t0
    shards = manifest.shards(split)
    return {
        "split": split,
        "scenes": sum(len(s["scenes"]) for s in shards.values()),
        "shards": len(shards),
        "objects": len(object_ids),
        "objects_computed_now": sum(s["computed"] for s in obj_stats.values()),
        "executed_tries": sum(s["tries"] for s in obj_stats.values()),
        "successful_tries": sum(s["successes"] for s in obj_stats.values()),
        "labelling_core_seconds_now": round(sum(s["label_seconds"] for s in obj_stats.values()), 1),
        "tries_per_core_second_now": round(sum(s["tries"] for s in obj_stats.values() if s["computed"])
                                           / max(sum(s["label_seconds"] for s in obj_stats.values()), 1e-9), 3),
        "success_fraction": round(sum(s["successes"] for s in obj_stats.values())
                                  / max(sum(s["tries"] for s in obj_stats.values()), 1), 4),
        "outcomes": {k: sum(s["outcomes"][k] for s in obj_stats.values()) for k in OUTCOMES},
        "success_fraction_by_family": _by_family(obj_stats, objects),
        "shards_written_now": len(written),
        "scenes_written_now": sum(len(w["scenes"]) for w in written),
        "scene_valid_grasps_written_now": sum(w["valid_grasps"] for w in written),
        "scene_clear_negatives_written_now": sum(w["clear_negatives"] for w in written),
        "object_phase_s": round(t_objects, 1),
        "wall_time_s": round(wall, 1),
    }


def _by_family(obj_stats: dict, objects: ObjectSet) -> dict:
    """{family: {objects, tries, success_fraction, objects_without_success}} of the labelled objects."""
    out: dict[str, dict] = {}
    for oid, st in sorted(obj_stats.items()):
        f = out.setdefault(objects.family(oid), {"objects": 0, "tries": 0, "successes": 0, "objects_without_success": 0})
        f["objects"] += 1
        f["tries"] += st["tries"]
        f["successes"] += st["successes"]
        f["objects_without_success"] += int(st["successes"] == 0)
    for f in out.values():
        f["success_fraction"] = round(f.pop("successes") / max(f["tries"], 1), 4)
    return out


@dataclass(frozen=True)
class GenerateCommand:
    """What ``zerograsp-generate`` writes, and how it runs (any run settings give the same data).

    Attributes:
        out: Dataset directory (required).
        scenes: Scenes of the split (required; the total, not a number to add).
        split: Split of the object library the scenes draw from.
        workers: Parallel worker processes (or Ray tasks at a time).
        backend: local processes, ray (extra "distributed"), or auto (Ray if installed).
        address: Ray cluster address (backend ray; default: a local Ray started here).
        quiet: No progress bars.
    """

    out: str | None = None
    scenes: int | None = None
    split: str = "train"
    workers: int = 1
    backend: str = "auto"
    address: str | None = None
    quiet: bool = False

    def __post_init__(self) -> None:
        if not self.out or self.scenes is None:
            raise ZeroGraspError("--out DIR and --scenes N are required")


def build_parser() -> argparse.ArgumentParser:
    """The ``zerograsp-generate`` parser: :class:`GenerateCommand`, and the :class:`GenerateConfig`
    settings with a command-line form (its own, the scene's, the object set's and the library's
    but their seeds, the executed tries')."""
    p = config_parser(GenerateCommand, prog="zerograsp-generate", description=__doc__.split("\n")[0],
                      choices={"split": SPLITS, "backend": BACKENDS})
    add_config_arguments(p, GenerateConfig)
    add_config_arguments(p, SceneConfig, dest_prefix="scene.")
    add_config_arguments(p, ObjectSetConfig, exclude=("seed",), dest_prefix="object_set.")
    add_config_arguments(p, LibraryConfig, exclude=("seed",), dest_prefix="library.")
    p.add_argument("--library-size", dest="library.num_objects", type=int, default=argparse.SUPPRESS,
                   help=argparse.SUPPRESS)  # the old name of --num-objects
    add_config_arguments(p, ExecutedLabelConfig, exclude=("hand",), dest_prefix="trials.")
    return p


def generate_config_from_args(args: argparse.Namespace) -> GenerateConfig:
    """The :class:`GenerateConfig` of parsed ``zerograsp-generate`` options."""
    return config_from_args(
        GenerateConfig, args,
        object_set=config_from_args(ObjectSetConfig, args, dest_prefix="object_set.",
                                    library=config_from_args(LibraryConfig, args, dest_prefix="library.")),
        scene=config_from_args(SceneConfig, args, dest_prefix="scene."),
        objects=ObjectStoreConfig(trials=config_from_args(ExecutedLabelConfig, args, dest_prefix="trials.")),
    )


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-generate --out DIR --scenes N [--split train] [--workers W] [--backend B]``."""
    args = build_parser().parse_args(argv)
    run = config_from_args(GenerateCommand, args)
    stats = generate(run.out, run.scenes, run.split, generate_config_from_args(args), run.workers, run.backend,
                     run.address, not run.quiet)
    print(json.dumps(stats, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
