"""The objects the dataset draws from: the procedural library plus the benchmark's household train sets.

:class:`ObjectSet` joins

* the procedural :class:`~policy.data.library.ObjectLibrary` (its own train / val / test
  splits; ids ``<family>_<index:04d>``), and
* optionally the clutter-removal benchmark's train folders (VGN / GIGA ``pile/train`` and
  ``packed/train``: single-link URDFs with their collision meshes, 417 household objects;
  third-party data, passed by path). Their ids are ``pile-<stem>`` / ``packed-<stem>``, their
  family ``pile`` / ``packed``. A hash of ``(seed, id)`` puts ``val_fraction`` of each folder
  into ``val`` (held out for development), the rest into ``train``; they have no ``test``
  part (the benchmark's own ``test`` folders are the test set).

Benchmark objects are labelled and used at one fixed scale per folder (``pile_scale``,
``packed_scale``: the middle of the benchmark's scale ranges, 0.8-1.0 and 0.7-0.9), because an
executed label belongs to one object size.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from zerograsp_env.clutter_removal_scenes import scale_object_asset
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.urdf_objects import find_urdf_files, load_urdf_object_asset

from .library import SPLITS, LibraryConfig, ObjectLibrary

__all__ = ["BENCHMARK_FAMILIES", "ObjectSetConfig", "ObjectSet"]

#: Families of the benchmark's objects (the folder they come from).
BENCHMARK_FAMILIES = ("pile", "packed")


@dataclass(frozen=True)
class ObjectSetConfig:
    """Which objects the dataset uses.

    Attributes:
        library: The procedural library.
        pile_dir: The benchmark's ``pile/train`` folder (None: not used).
        packed_dir: The benchmark's ``packed/train`` folder (None: not used).
        val_fraction: Share of each benchmark folder held out as ``val``.
        pile_scale: Scale of the pile objects.
        packed_scale: Scale of the packed objects.
        seed: Seed of the benchmark objects' train / val assignment.
    """

    library: LibraryConfig = field(default_factory=LibraryConfig)
    pile_dir: str | None = None
    packed_dir: str | None = None
    val_fraction: float = 0.1
    pile_scale: float = 0.9
    packed_scale: float = 0.8
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.val_fraction < 1.0:
            raise ZeroGraspError(f"val_fraction must lie in [0, 1), got {self.val_fraction}")
        for name in ("pile_scale", "packed_scale"):
            if not getattr(self, name) > 0.0:
                raise ZeroGraspError(f"{name} must be positive, got {getattr(self, name)}")


class ObjectSet:
    """The procedural library and the benchmark's train objects behind one id space.

    Raises:
        ZeroGraspError: A benchmark folder that does not exist or holds no URDF file.
    """

    def __init__(self, config: ObjectSetConfig = ObjectSetConfig()):
        self.config = config
        self.library = ObjectLibrary(config.library)
        self._urdf: dict[str, Path] = {}
        self._split: dict[str, str] = {}
        self._family: dict[str, str] = {}
        for family, folder in (("pile", config.pile_dir), ("packed", config.packed_dir)):
            if folder is None:
                continue
            if not Path(folder).is_dir():
                raise ZeroGraspError(f"{family}_dir {folder!r} is not a folder (the benchmark's {family}/train)")
            files = find_urdf_files(folder)
            if not files:
                raise ZeroGraspError(f"{family}_dir {folder!r} holds no .urdf file")
            ranked = sorted(files, key=lambda f: hashlib.sha256(f"{config.seed}:{family}:{f.stem}".encode()).hexdigest())
            n_val = int(round(config.val_fraction * len(ranked)))
            for rank, f in enumerate(ranked):
                oid = f"{family}-{f.stem}"
                self._urdf[oid] = f
                self._split[oid] = "val" if rank < n_val else "train"
                self._family[oid] = family

    def ids(self, split: str, family: str | None = None) -> list[str]:
        """Object ids of ``split`` (library first, then benchmark objects sorted by id).

        Args:
            split: ``train``, ``val`` or ``test``.
            family: Only the benchmark objects of this folder (``pile`` / ``packed``), or only
                the library (``library``); None = all.
        """
        if split not in SPLITS:
            raise ZeroGraspError(f"unknown split {split!r}; available: {list(SPLITS)}")
        lib = self.library.ids(split) if family in (None, "library") else []
        bench = sorted(i for i, s in self._split.items() if s == split and family in (None, self._family[i]))
        return lib + bench

    def family(self, object_id: str) -> str:
        """Shape family of a library object, or ``pile`` / ``packed`` for a benchmark object."""
        if object_id in self._family:
            return self._family[object_id]
        return self.library.entry(object_id).family

    def asset(self, object_id: str) -> ObjectAsset:
        """The object ready for the scene, named ``object_id`` (benchmark objects scaled)."""
        if object_id not in self._urdf:
            return self.library.asset(object_id)
        family = self._family[object_id]
        scale = self.config.pile_scale if family == "pile" else self.config.packed_scale
        asset = scale_object_asset(load_urdf_object_asset(self._urdf[object_id]), scale)
        return dataclasses.replace(asset, name=object_id)
