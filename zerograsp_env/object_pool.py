"""Where the objects of a scene come from: the built-in set, a folder of mesh files or of URDFs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .builtin_objects import builtin_object_assets
from .errors import ZeroGraspError
from .objects import ObjectAsset, ObjectLoadConfig, find_mesh_files, load_object_asset, object_names_for_files
from .urdf_objects import find_urdf_files, load_urdf_object_asset

__all__ = ["ObjectPool"]


class ObjectPool:
    """A set of candidate objects a scene draws from.

    Args:
        object_dir: Folder searched recursively for object files; None for the built-in set.
            If it holds ``*.urdf`` files, each URDF is one object (its meshes are not objects of
            their own; :mod:`~zerograsp_env.urdf_objects`); else each mesh file is one object.
        config: Scale mode, size range and density for mesh files (URDF objects are metric and
            take their mass from the URDF; they use only the CoACD settings, and the density
            when a URDF gives no mass).

    Files are converted lazily (and CoACD results cached on disk), so a large folder costs only
    what the scenes use; :meth:`prepare` converts a whole folder first, in parallel processes.
    """

    def __init__(self, object_dir: str | Path | None = None, config: ObjectLoadConfig = ObjectLoadConfig()):
        self.config = config
        self._cache: dict[tuple[int, float | None], ObjectAsset] = {}
        self._urdf = False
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

    def prepare(self, workers: int = 2, progress: bool = True) -> int:
        """Convert every file of the folder in ``workers`` processes (a progress bar counts the
        objects), so that later scenes load them from the CoACD cache (milliseconds each).

        The decompositions are cached independently of the object's scale, so this also serves
        ``scale="normalize"``. Nothing to do for the built-in set.

        Returns:
            The number of objects converted.
        """
        from .parallel import run_tasks

        if not self._files:
            return 0
        size = None if self._urdf or self.config.scale == "keep" else float(np.mean(self.config.size_range_m))
        jobs = [(str(f), self.config, self._urdf, size) for f in self._files]
        for _ in run_tasks(_convert_file, jobs, workers=min(workers, len(jobs)), desc="objects", progress=progress,
                           unit="object"):
            pass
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


def _convert_file(path: str, config: ObjectLoadConfig, urdf: bool, size_m: float | None) -> None:
    """Load one file in a worker process, which fills the decomposition cache."""
    if urdf:
        load_urdf_object_asset(path, config)
    else:
        load_object_asset(path, config, target_size_m=size_m)


def _renamed(asset: ObjectAsset, name: str) -> ObjectAsset:
    import dataclasses

    return dataclasses.replace(asset, name=name)
