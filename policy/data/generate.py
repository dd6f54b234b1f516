"""Generate the synthetic grasp dataset (a small ZeroGrasp-11B): sharded, resumable.

Example::

    python -m policy.data.generate --out data/zg --scenes 2000 --split train --workers 2

Two phases, both parallel and resumable: (1) per-object ground truth of every object the
requested scenes use (``objects/<id>.npz``: surface, SDF, physics-validated grasps), (2) the
scenes, ``--scenes-per-shard`` per shard file (``<split>/shard_00000.npz``, written
atomically). The manifest records the configuration; running the same command again skips
what exists and writes what is missing. Scene ``i`` of a split is seeded from
``(--seed, split, i)``, so any backend and any number of workers give the same data.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from zerograsp_env.parallel import BACKENDS, run_tasks
from .library import LibraryConfig, ObjectLibrary
from .object_store import ObjectStoreConfig, ensure_object_record, load_object_record
from .scenes import SceneConfig, render_scene, scene_grasp_labels
from .shards import Manifest, is_complete_npz, write_npz_atomic

__all__ = ["GenerateConfig", "scene_plan", "generate", "main"]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines the data.

    Attributes:
        seed: Base seed of the scenes.
        library: The object library (ids, splits, shapes).
        scene: Scene composition and rendering.
        objects: Per-object labels.
        scenes_per_shard: Scenes stored per shard file.
    """

    seed: int = 0
    library: LibraryConfig = field(default_factory=LibraryConfig)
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


def scene_plan(config: GenerateConfig, library: ObjectLibrary, split: str, index: int) -> list[str]:
    """Object ids of scene ``index`` of ``split`` (deterministic)."""
    rng = np.random.default_rng(_seed(config.seed, split, index, "objects"))
    ids = library.ids(split)
    lo, hi = config.scene.objects_range
    n = int(rng.integers(lo, hi + 1))
    return [ids[i] for i in rng.choice(len(ids), size=min(n, len(ids)), replace=False)]


def _object_task(root: str, config: GenerateConfig, object_id: str) -> dict:
    library = ObjectLibrary(config.library)
    return ensure_object_record(
        root, object_id, lambda: library.asset(object_id), config.objects, _seed(config.library.seed, object_id, "labels")
    )


def _shard_task(root: str, config: GenerateConfig, split: str, shard: int, scene_indices: list[int]) -> dict:
    """Render and label the scenes of one shard and write it atomically."""
    t0 = time.perf_counter()
    library = ObjectLibrary(config.library)
    arrays: dict[str, np.ndarray] = {}
    n_grasps = 0
    for j, index in enumerate(scene_indices):
        ids = scene_plan(config, library, split, index)
        rng = np.random.default_rng(_seed(config.seed, split, index, "scene"))
        scene = render_scene([library.asset(i) for i in ids], config.scene, rng)
        records = [load_object_record(root, i) for i in ids]
        labels = scene_grasp_labels(scene["poses"], scene["placed"], records, config.scene.label_radius_m)
        p = f"s{j:03d}/"
        arrays[p + "scene_index"] = np.int64(index)
        arrays[p + "object_ids"] = np.array(ids)
        arrays[p + "families"] = np.array([library.entry(i).family for i in ids])
        arrays[p + "poses"] = scene["poses"].astype(np.float64)
        arrays[p + "placed"] = scene["placed"]
        arrays[p + "grasp_rows"] = labels["grasp_rows"].astype(np.float32)
        for k in range(len(ids)):
            arrays[p + f"o{k}/valid_index"] = labels["valid_index"][k]
            arrays[p + f"o{k}/point_labels"] = labels["point_labels"][k].astype(np.float16)
        for v, view in enumerate(scene["views"]):
            for key, value in view.items():
                arrays[p + f"v{v}/{key}"] = value
        n_grasps += len(labels["grasp_rows"])
    path = Path(root) / split / f"shard_{shard:05d}.npz"
    write_npz_atomic(path, arrays)
    return {"file": path.name, "scenes": list(map(int, scene_indices)), "valid_grasps": n_grasps, "seconds": round(time.perf_counter() - t0, 2)}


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
    from zerograsp_env.errors import ZeroGraspError

    if split not in SPLITS:
        raise ZeroGraspError(f"unknown split {split!r}; valid: {list(SPLITS)}")
    if scenes < 1:
        raise ZeroGraspError(f"--scenes must be >= 1, got {scenes}")
    root = Path(out)
    manifest = Manifest(root)
    manifest.check_config(config.as_dict())
    library = ObjectLibrary(config.library)
    t0 = time.perf_counter()

    object_ids = sorted({i for s in range(scenes) for i in scene_plan(config, library, split, s)})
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
        "validated_grasps": sum(s["validated"] for s in obj_stats.values()),
        "held_grasps": sum(s["held"] for s in obj_stats.values()),
        "shards_written_now": len(written),
        "scenes_written_now": sum(len(w["scenes"]) for w in written),
        "scene_valid_grasps_written_now": sum(w["valid_grasps"] for w in written),
        "object_phase_s": round(t_objects, 1),
        "wall_time_s": round(wall, 1),
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m policy.data.generate", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="dataset directory")
    p.add_argument("--scenes", type=int, required=True, help="scenes of the split (total, not added)")
    p.add_argument("--split", default="train", choices=SPLITS)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--backend", default="auto", choices=BACKENDS)
    p.add_argument("--address", default=None, help="Ray cluster address (backend ray)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--scenes-per-shard", type=int, default=8)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--library-size", type=int, default=330)
    p.add_argument("--max-validated", type=int, default=384, help="grasps per object sent to the physics test")
    p.add_argument("--quiet", action="store_true")
    return p


def config_from_args(args) -> GenerateConfig:
    return GenerateConfig(
        seed=args.seed,
        library=LibraryConfig(num_objects=args.library_size),
        scene=SceneConfig(views=args.views, width=args.width, height=args.height),
        objects=ObjectStoreConfig(max_validated=args.max_validated),
        scenes_per_shard=args.scenes_per_shard,
    )


def main(argv: list[str] | None = None) -> int:
    import json

    from zerograsp_env.errors import ZeroGraspError

    args = build_parser().parse_args(argv)
    try:
        stats = generate(args.out, args.scenes, args.split, config_from_args(args), args.workers, args.backend, args.address, not args.quiet)
    except ZeroGraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(stats, indent=2))
    return 0


if __name__ == "__main__":
    import zerograsp_env  # noqa: F401  (pinocchio before coacd)

    sys.exit(main())
