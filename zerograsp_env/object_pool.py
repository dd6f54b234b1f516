"""Where the objects of a scene come from: the built-in set, a folder of mesh files or of URDFs."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from .builtin_objects import builtin_object_assets
from .errors import MeshLoadError, ZeroGraspError
from .objects import (
    ObjectAsset,
    ObjectLoadConfig,
    collision_file_for,
    find_mesh_files,
    load_object_asset,
    object_names_for_files,
)
from .urdf_objects import find_urdf_files, load_urdf_object_asset, parse_urdf

__all__ = ["ObjectPool", "default_prepare_workers", "prepare_object_dir"]

#: Format of the per-object "prepared" records (bump when what a record promises changes).
_PREPARED_FORMAT = "zerograsp-prepared-v1"
#: Cache kind of the records: ``cache_dir(PREPARED_KIND) / <key>.json``.
PREPARED_KIND = "prepared"


def default_prepare_workers() -> int:
    """Processes of :meth:`ObjectPool.prepare` by default: the CPU cores this process may use,
    at most 8."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(8, cores))


class ObjectPool:
    """A set of candidate objects a scene draws from.

    Args:
        object_dir: Folder searched recursively for object files; None for the built-in set.
            If it holds ``*.urdf`` files, each URDF is one object (its meshes are not objects of
            their own; :mod:`~zerograsp_env.urdf_objects`); else each mesh file is one object.
        config: Scale mode, size range and density for mesh files (URDF objects are metric and
            take their mass from the URDF; they use only the CoACD settings, and the density
            when a URDF gives no mass).

    Files are converted lazily (and CoACD results cached on disk); :meth:`prepare` converts a
    whole folder first, in parallel processes, and the envs call it before their first scene.
    It first probes the cache without loading a mesh (:meth:`unprepared`), so on a folder
    converted before it costs milliseconds.
    """

    def __init__(self, object_dir: str | Path | None = None, config: ObjectLoadConfig = ObjectLoadConfig()):
        self.config = config
        self._cache: dict[tuple[int, float | None], ObjectAsset] = {}
        self._urdf = False
        #: Figures of the last :meth:`prepare` call (None before one).
        self.last_prepare: dict | None = None
        if object_dir is None:
            self._builtin = builtin_object_assets()
            self._files: list[Path] = []
            self.names = [a.name for a in self._builtin]
        else:
            self._builtin = []
            self._files = find_urdf_files(object_dir)
            self._urdf = bool(self._files)
            if not self._urdf:
                self._files = find_mesh_files(object_dir)
            self.names = object_names_for_files(self._files)
        if not self.names:
            raise ZeroGraspError(f"no objects found in {object_dir!r}")

    def __len__(self) -> int:
        return len(self.names)

    def _prepare_size(self) -> float | None:
        """The target size :meth:`prepare` converts mesh files at (None: their own size)."""
        return None if self._urdf or self.config.scale == "keep" else float(np.mean(self.config.size_range_m))

    def _source_files(self, index: int) -> list[Path]:
        """The files object ``index`` is made from: a mesh file and its collision file, or a
        URDF and every mesh file it names. Raises MeshLoadError for a broken URDF."""
        path = self._files[index]
        if self._urdf:
            urdf = parse_urdf(path)
            return [path, *(g.mesh_path for g in (*urdf.visuals, *urdf.collisions) if g.mesh_path is not None)]
        collision = collision_file_for(path)
        return [path] if collision is None else [path, collision]

    def prepared_key(self, index: int) -> str | None:
        """Key of object ``index``'s prepared record (see :meth:`prepare`): a content hash of its
        files (:meth:`_source_files`), of the settings its collision geometry depends on (scale
        mode and size, CoACD threshold, hull budget, concavity bound) and of the decomposition
        code's version. It reads the files' bytes but loads no mesh. None for the built-in set
        and for a URDF that cannot be read (converting it raises the error)."""
        from .cache import content_hash
        from .convex_decomposition import decomposition_version

        if not self._files:
            return None
        try:
            files = self._source_files(index)
            contents = [f.read_bytes() for f in files]
        except (OSError, ZeroGraspError):
            return None
        c, size = self.config, self._prepare_size()
        return content_hash(
            _PREPARED_FORMAT, decomposition_version(), "urdf" if self._urdf else "mesh", c.scale,
            -1.0 if size is None else size,
            float(c.coacd_threshold), int(c.max_convex_hulls), float(c.coacd_max_concavity_m),
            len(files), *contents,
        )

    def unprepared(self) -> list[int]:
        """Indices of the objects :meth:`prepare` still has to convert, found cheaply: an object
        is prepared when its record ``cache_dir("prepared") / <prepared_key>.json`` exists and
        every CoACD cache entry it names does too (file checks; no mesh is loaded)."""
        return list(self._probe())

    def _probe(self) -> dict[int, str | None]:
        """``{index: prepared_key}`` of the objects not prepared (see :meth:`unprepared`)."""
        from .cache import cache_dir

        if not self._files:
            return {}
        records, coacd = cache_dir(PREPARED_KIND), cache_dir("coacd")
        todo = {}
        for i in range(len(self._files)):
            key = self.prepared_key(i)
            if key is None or not _record_holds(records / f"{key}.json", coacd):
                todo[i] = key
        return todo

    def prepare(self, workers: int | None = None, progress: bool = True) -> int:
        """Convert every object of the folder not converted before, in ``workers`` processes
        (a progress bar counts the objects, shown only when there is work), so that the scenes
        load them from the cache (milliseconds each).

        First a cheap probe (:meth:`unprepared`): hashes of the objects' files, no mesh loaded;
        when every object is prepared no process is started. Each converted object gets a record
        (``cache_dir("prepared") / <key>.json``: the CoACD cache entries it uses, its time). With
        ``scale="normalize"`` files are converted at the middle of the size range. Nothing to do
        for the built-in set. ``last_prepare`` holds the figures of the call afterwards: the
        probe's time, the wall time, the workers' start-up and the summed per-object stages
        (mesh load / repair / mass properties, one-hull checks, CoACD, the rest of the
        decomposition), and every object's time.

        Args:
            workers: Processes (default :func:`default_prepare_workers`; at most one per object
                to convert; inline for one).
            progress: Show the progress bar.

        Returns:
            The number of objects converted (0 when all were prepared).

        Raises:
            MeshLoadError: Files that could not be converted (all others are converted first);
                the message names them.
        """
        from .cache import atomic_write_bytes, cache_dir
        from .parallel import run_tasks

        t0 = time.perf_counter()
        keys = self._probe()
        unique: dict[str, int] = {}
        for i, key in keys.items():  # identical objects are converted once
            unique.setdefault(f"#{i}" if key is None else key, i)
        jobs_idx = list(unique.values())
        probe_s = time.perf_counter() - t0
        self.last_prepare = {"objects": len(self), "converted": 0, "failed": 0, "workers": 0,
                             "probe_s": round(probe_s, 4), "wall_s": round(probe_s, 4)}
        if not jobs_idx:
            return 0
        workers = default_prepare_workers() if workers is None else int(workers)
        workers = max(1, min(workers, len(jobs_idx)))
        size = self._prepare_size()
        jobs = [(str(self._files[i]), self.config, self._urdf, size) for i in jobs_idx]
        records = cache_dir(PREPARED_KIND)
        started = time.time()
        results: dict[int, dict] = {}
        for j, res in run_tasks(_convert_file, jobs, workers=workers, desc="objects", progress=progress,
                                unit="object"):
            i = jobs_idx[j]
            results[i] = res
            if res.get("error") is None and keys[i] is not None:
                record = {"format": _PREPARED_FORMAT, "source": str(self._files[i]), "coacd": res["cache_files"],
                          "hulls": res["hulls"], "seconds": round(res["seconds"], 3)}
                atomic_write_bytes(records / f"{keys[i]}.json", json.dumps(record, indent=1).encode())
        self.last_prepare.update(_prepare_figures(results, self.names, workers, started))
        self.last_prepare["wall_s"] = round(time.perf_counter() - t0, 3)
        failed = {i: r["error"] for i, r in results.items() if r.get("error") is not None}
        if failed:
            shown = "; ".join(failed[i] for i in sorted(failed)[:3])
            more = f" (and {len(failed) - 3} more)" if len(failed) > 3 else ""
            raise MeshLoadError(f"{len(failed)} of {len(jobs)} objects could not be converted: {shown}{more}")
        return len(jobs)

    def __getitem__(self, index: int) -> ObjectAsset:
        """Object ``index`` at its own size (a pool is a lazy sequence of candidate objects)."""
        if not 0 <= index < len(self):
            raise IndexError(f"object index {index} out of range for a pool of {len(self)}")
        return self.get(index)

    def sample(self, n: int, rng: np.random.Generator) -> list[ObjectAsset]:
        """Draw ``n`` objects (without replacement while the pool is large enough)."""
        replace = n > len(self)
        idx = rng.choice(len(self), size=n, replace=replace)
        out = []
        for i in idx:
            size = None
            if self._files and not self._urdf and self.config.scale == "normalize":
                size = float(rng.uniform(*self.config.size_range_m))
            out.append(self.get(int(i), size))
        if replace:  # keep names unique within a scene
            seen: dict[str, int] = {}
            renamed = []
            for a in out:
                k = seen.get(a.name, 0)
                seen[a.name] = k + 1
                renamed.append(a if k == 0 else _renamed(a, f"{a.name}#{k + 1}"))
            out = renamed
        return out

    def get(self, index: int, target_size_m: float | None = None) -> ObjectAsset:
        """Object ``index`` of the pool (converted on first use)."""
        if self._builtin:
            return self._builtin[index]
        key = (index, None if target_size_m is None else round(target_size_m, 6))
        if key not in self._cache and self._urdf:
            self._cache[key] = load_urdf_object_asset(self._files[index], self.config, name=self.names[index])
        elif key not in self._cache:
            self._cache[key] = load_object_asset(
                self._files[index], self.config, target_size_m=target_size_m, name=self.names[index]
            )
        return self._cache[key]


def prepare_object_dir(object_dir: str | Path | None, config: ObjectLoadConfig = ObjectLoadConfig(),
                       workers: int | None = None, progress: bool = True) -> ObjectPool | None:
    """:meth:`ObjectPool.prepare` of a folder, as an env does before its first scene; for runs
    whose envs are made in worker processes, so the folder is converted once, here, and not by
    every worker at once. None (nothing to do) for ``object_dir=None``, the built-in set."""
    if object_dir is None:
        return None
    pool = ObjectPool(object_dir, config)
    pool.prepare(workers=workers, progress=progress)
    return pool


def _convert_file(path: str, config: ObjectLoadConfig, urdf: bool, size_m: float | None) -> dict:
    """Load one file in a worker process, which fills the decomposition cache; returns its
    figures (:func:`~zerograsp_env.convex_decomposition.decomposition_tally`, ``seconds``,
    ``cpu_s``: this process's CPU time, ``hulls``, ``pid``, ``started``: wall-clock time) and
    ``error`` (None, or a message naming the file)."""
    from .convex_decomposition import decomposition_tally

    started, t0, c0 = time.time(), time.perf_counter(), time.process_time()
    with decomposition_tally() as tally:
        try:
            asset = (load_urdf_object_asset(path, config) if urdf
                     else load_object_asset(path, config, target_size_m=size_m))
        except ZeroGraspError as exc:
            return {"error": str(exc), "pid": os.getpid(), "started": started, "seconds": time.perf_counter() - t0}
    return {**tally, "seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "hulls": len(asset.hulls_m), "pid": os.getpid(), "started": started, "error": None}


def _record_holds(record: Path, coacd_dir: Path) -> bool:
    """Whether a prepared record exists, is readable and every CoACD entry it names exists."""
    try:
        data = json.loads(record.read_bytes())
    except (OSError, ValueError):
        return False
    if not isinstance(data, dict) or data.get("format") != _PREPARED_FORMAT:
        return False
    return all((coacd_dir / name).is_file() for name in data.get("coacd", []))


def _object_figures(r: dict) -> dict:
    if r.get("error") is not None:
        return {"error": r["error"]}
    return {"cpu_s": round(r["cpu_s"], 3), "coacd_s": round(r["coacd_s"], 3), "coacd_runs": r["coacd_runs"],
            "hulls": r["hulls"]}


def _prepare_figures(results: dict[int, dict], names: list[str], workers: int, started: float) -> dict:
    """The figures of one :meth:`ObjectPool.prepare` call from its objects' results."""
    ok = [r for r in results.values() if r.get("error") is None]
    first: dict[int, float] = {}
    for r in results.values():
        first[r["pid"]] = min(first.get(r["pid"], r["started"]), r["started"])
    total = sum(r["seconds"] for r in ok)
    decomposition = sum(r["decomposition_s"] for r in ok)
    checks = sum(r["one_hull_check_s"] for r in ok)
    coacd = sum(r["coacd_s"] for r in ok)
    return {
        "converted": len(ok),
        "failed": len(results) - len(ok),
        "workers": workers,
        # from the pool's start to each worker's first object (process spawn + imports)
        "startup_s": round(float(np.mean([t - started for t in first.values()])), 3) if workers > 1 else 0.0,
        "object_s": round(total, 3),  # summed over the objects (worker-seconds)
        "object_cpu_s": round(sum(r["cpu_s"] for r in ok), 3),  # their CPU time: not stretched by a busy machine
        "stages_s": {
            "load_repair_mass": round(total - decomposition, 3),
            "one_hull_checks": round(checks, 3),
            "coacd": round(coacd, 3),
            "decomposition_other": round(decomposition - checks - coacd, 3),
        },
        "coacd_runs": sum(r["coacd_runs"] for r in ok),
        "per_object": [{"name": names[i], "seconds": round(r["seconds"], 3), **_object_figures(r)}
                       for i, r in sorted(results.items())],
    }


def _renamed(asset: ObjectAsset, name: str) -> ObjectAsset:
    import dataclasses

    return dataclasses.replace(asset, name=name)
