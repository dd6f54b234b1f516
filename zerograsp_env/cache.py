"""Content-hash cache for expensive derived assets (converted meshes, convex decompositions).

The cache lives in a user cache directory, never in the source tree:
``$ZEROGRASP_CACHE`` if set, else ``$XDG_CACHE_HOME/zerograsp``, else ``~/.cache/zerograsp``.
Entries are keyed by a SHA-256 of their inputs, so a changed input can never hit a stale entry.
Writes are atomic (temporary file + rename), so parallel workers can share the cache.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path

__all__ = ["CACHE_ENV_VAR", "atomic_write_bytes", "cache_dir", "cache_root", "content_hash", "file_sha256"]

#: The environment variable that names the cache root (inherited by worker processes).
CACHE_ENV_VAR = "ZEROGRASP_CACHE"


def cache_dir(kind: str) -> Path:
    """Return (and create) the cache sub-directory for one kind of asset.

    Args:
        kind: Sub-directory name, e.g. ``"coacd"`` or ``"panda"``.

    Returns:
        Absolute path of an existing directory.
    """
    root = os.environ.get(CACHE_ENV_VAR)
    if root is None:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = Path(xdg) if xdg else Path.home() / ".cache"
        root_path = base / "zerograsp"
    else:
        root_path = Path(root)
    path = root_path / kind
    path.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def cache_root(path: str | Path):
    """Use ``path`` as the cache root inside the block, in this process and in the worker
    processes it starts (through ``$ZEROGRASP_CACHE``); the previous setting is restored after.
    For a measurement on a cold cache (``zerograsp-benchmark --cold-folder``)."""
    before = os.environ.get(CACHE_ENV_VAR)
    os.environ[CACHE_ENV_VAR] = str(Path(path).resolve())
    try:
        yield Path(os.environ[CACHE_ENV_VAR])
    finally:
        if before is None:
            os.environ.pop(CACHE_ENV_VAR, None)
        else:
            os.environ[CACHE_ENV_VAR] = before


def content_hash(*parts: bytes | str | float | int) -> str:
    """SHA-256 hex digest (first 24 characters) of the given parts, in order.

    Strings and numbers are encoded with their ``repr`` so that ``1`` and ``"1"`` differ.
    """
    h = hashlib.sha256()
    for part in parts:
        data = part if isinstance(part, bytes) else repr(part).encode()
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:24]


def file_sha256(path: str | Path) -> str:
    """SHA-256 hex digest of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: readers (and a run started again after a crash) see
    the old file or the whole new one, never a part.

    The bytes go to a uniquely named temporary file in the same folder (so concurrent writers
    never share one), are flushed to disk, and the file is renamed over ``path``; on any error
    the temporary file is removed. Parent folders are created. This is the project's one atomic
    write: serialise to memory first (``np.savez`` / ``torch.save`` into a ``BytesIO``, JSON
    ``.encode()``), then call this.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
