"""Objects of an evaluation (stage: object resolution): which meshes the scenes are built from.

An ``--objects`` value is resolved to the env's ``object_dir`` / ``object_scale``:

* ``test`` / ``val`` / ``train``: that split of the procedural object library
  (:mod:`policy.data.library`), objects the network never saw in training (``test``). The split
  is exported once as metric OBJ files into the user cache
  (``cache_dir("library") / <hash> / <split>``, see :mod:`zerograsp_env.cache`), keyed by a
  content hash of the :class:`~policy.data.library.LibraryConfig` and of the generator code,
  and every CoACD decomposition is computed right away, exactly as the env loads the files, so
  the evaluation's loads are cache hits. Metric, so ``object_scale="keep"``.
* ``builtin``: the env's built-in objects.
* a folder of mesh files (``object_scale`` applies).

Used by :mod:`.compare` and :mod:`.graspability` (the same objects for both).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from zerograsp_env.cache import atomic_write_bytes
from zerograsp_env.errors import ZeroGraspError

__all__ = ["OBJECT_SCALES", "check_objects", "library_key", "prepare_library_split", "resolve_objects"]

#: Values of ``object_scale`` (see :class:`zerograsp_env.objects.ObjectLoadConfig`).
OBJECT_SCALES: tuple[str, ...] = ("keep", "normalize")
_LIBRARY_FORMAT = "zerograsp-library-export-v1"
_MARKER = "prepared.json"  # inside the split folder; its presence = export + decompositions done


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
        atomic_write_bytes(tmp / split / _MARKER, json.dumps(marker, indent=1).encode())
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
    """Load every file as the env does (CoACD hulls into the cache), in ``workers`` processes
    (:func:`policy.data.library.decompose_files`); returns {id: error}."""
    from zerograsp_env.objects import ObjectLoadConfig

    from policy.data.library import decompose_files

    load_config = ObjectLoadConfig(scale="keep")  # what the env uses for object_dir files
    jobs = [(str(p), p.stem, load_config) for p in paths]
    results = decompose_files(jobs, workers, progress, desc="CoACD (library objects)")
    return {object_id: error for object_id, _, _, error in results if error is not None}


def check_objects(spec: str) -> None:
    """Raise unless ``spec`` is ``builtin``, a library split or an existing folder.

    Raises:
        ZeroGraspError: Names the valid values.
    """
    from policy.data.library import SPLITS

    if spec == "builtin" or spec in SPLITS:
        return
    if not Path(spec).is_dir():
        raise ZeroGraspError(
            f"--objects must be one of {['builtin', *SPLITS]} or an existing folder of mesh files, got {spec!r}"
        )


def resolve_objects(spec: str, object_scale: str = "keep", workers: int = 2,
                    progress: bool = True) -> tuple[str | None, str, dict]:
    """The env's objects for an ``--objects`` value (see the module docstring).

    Args:
        spec: ``builtin``, ``test`` / ``val`` / ``train`` or a folder of mesh files.
        object_scale: Scale mode of a folder (library objects are metric: always ``keep``).
        workers: Decomposition processes for a library split not prepared yet.
        progress: Progress bar while preparing a library split.

    Returns:
        ``(object_dir, object_scale, description)``: ``object_dir`` None for the built-in
        objects; the description (JSON-ready) names the source (and the library key, the
        number of files and the folder of a library split).

    Raises:
        ZeroGraspError: Anything else than the values above (see :func:`check_objects`).
    """
    from policy.data.library import SPLITS, LibraryConfig

    check_objects(spec)
    if spec == "builtin":
        return None, object_scale, {"source": "builtin"}
    if spec in SPLITS:
        folder = prepare_library_split(spec, workers=workers, progress=progress)
        info = {
            "source": "library",
            "split": spec,
            "library_key": library_key(),
            "library_config": dataclasses.asdict(LibraryConfig()),
            "num_files": sum(1 for _ in folder.glob("*.obj")),
            "dir": str(folder),
        }
        return str(folder), "keep", info
    folder = str(Path(spec).resolve())
    return folder, object_scale, {"source": "folder", "dir": folder}
