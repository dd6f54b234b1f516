"""Sharded, resumable dataset storage: atomic ``.npz`` shards and a JSON manifest.

Layout of a dataset directory::

    DIR/manifest.json            config, seed, shards written so far (rewritten atomically)
    DIR/objects/<object_id>.npz  per-object ground truth (object frame), shared by all scenes
    DIR/<split>/shard_00000.npz  scenes 0 .. K-1 of the split, and so on

A shard file is written to a temporary name in the same folder and renamed into place, so a
reader (or an interrupted run) only ever sees complete shards; a run that is started again
skips the shards that exist and writes the missing ones.
"""

from __future__ import annotations

import fcntl
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from zerograsp_env.cache import atomic_write_bytes

__all__ = ["write_npz_atomic", "read_npz", "is_complete_npz", "Manifest"]


def write_npz_atomic(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as a compressed ``.npz`` at ``path`` atomically
    (:func:`zerograsp_env.cache.atomic_write_bytes`)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Load every array of a ``.npz`` file into memory."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def is_complete_npz(path: str | Path) -> bool:
    """Whether ``path`` is a complete zip archive (its central directory is intact).

    Shards are renamed into place only once fully written, so this cheap check (no CRC pass
    over the data) is enough to catch a file truncated or damaged from outside.
    """
    try:
        with zipfile.ZipFile(path) as z:
            return len(z.namelist()) > 0
    except (OSError, zipfile.BadZipFile):
        return False


class Manifest:
    """The dataset's ``manifest.json``: configuration and the shards written so far.

    Args:
        root: Dataset directory.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.path = self.root / "manifest.json"
        self.data: dict = json.loads(self.path.read_text()) if self.path.is_file() else {}

    def check_config(self, config: dict) -> None:
        """Store ``config`` on first use; later runs must match it (resuming is only valid then)."""
        from zerograsp_env.errors import ZeroGraspError

        old = self.data.get("config")
        if old is None:
            self.data["config"] = config
            self.save()
        elif old != config:
            diff = {k: (old.get(k), config.get(k)) for k in set(old) | set(config) if old.get(k) != config.get(k)}
            raise ZeroGraspError(
                f"{self.path} was written with a different configuration {diff} (old, new); "
                "use another --out directory or the same settings to resume"
            )

    def check_physics(self, fingerprint: str) -> None:
        """Store the cell's :func:`~zerograsp_env.physics_fingerprint.physics_fingerprint` in a new
        set; a set with shards is resumed only by the same physics (labels executed in another cell
        would be mixed in). A set with shards but no fingerprint was written before fingerprints were
        recorded, so its physics is unknown: it is refused too."""
        from zerograsp_env.errors import ZeroGraspError

        old = self.data.get("physics")
        if old == fingerprint:
            return
        has_shards = any(self.data.get("shards", {}).values())
        if old is None and not has_shards:
            self.data["physics"] = fingerprint
            self.save()
            return
        found = "no physics fingerprint (written before they were recorded)" if old is None else f"physics {old}"
        raise ZeroGraspError(
            f"{self.path} has {found}, but this cell's physics is {fingerprint}: its labels were executed "
            "in another cell; generate into another --out directory"
        )

    def add_shard(self, split: str, name: str, info: dict) -> None:
        """Record a finished shard (idempotent).

        Re-reads ``manifest.json`` under an exclusive lock first, so that generations of
        different splits running at the same time into one folder keep each other's shards.
        """
        with open(self.root / ".manifest.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if self.path.is_file():
                on_disk = json.loads(self.path.read_text())
                for other, shards in on_disk.get("shards", {}).items():
                    mine = self.data.setdefault("shards", {}).setdefault(other, {})
                    mine.update({k: v for k, v in shards.items() if k not in mine})
            self.data.setdefault("shards", {}).setdefault(split, {})[name] = info
            self.save()

    def shards(self, split: str) -> dict[str, dict]:
        return dict(self.data.get("shards", {}).get(split, {}))

    def save(self) -> None:
        """Rewrite ``manifest.json`` atomically."""
        atomic_write_bytes(self.path, json.dumps(self.data, indent=1, sort_keys=True).encode())
