"""Real meshes as objects: a folder of mesh files, or a local Objaverse download.

Nothing is downloaded here. :func:`find_objaverse` only looks for the cache that the
``objaverse`` package leaves behind (``objaverse.load_objects`` / ``load_lvis_annotations``)::

    <root, default ~/.objaverse>/hf-objaverse-v1/
        glbs/<000-xxx>/<uid>.glb
        lvis-annotations.json.gz      # {"<LVIS category>": ["<uid>", ...], ...}

Objaverse GLBs are y-up and in arbitrary units: :meth:`ObjaverseLayout.load` scales the mesh to a
target size (``scale="normalize"``), turns it z-up (+90 deg about x: y -> z) and returns it in
the object frame (origin at the centre of mass). Meshes are repaired by
:mod:`zerograsp_env.mesh_repair` on the way; ones that stay open keep their convex-hull mass
(see :func:`~zerograsp_env.objects.make_object_asset`) unless ``require_watertight`` refuses them.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from zerograsp_env.errors import AssetError, MeshLoadError
from zerograsp_env.objects import (
    ObjectAsset,
    ObjectLoadConfig,
    find_mesh_files,
    load_object_asset,
    object_names_for_files,
)

__all__ = ["ImportResult", "ObjaverseLayout", "import_mesh_folder", "find_objaverse", "R_ZUP_FROM_YUP"]

#: Rotation taking glTF's y-up frame to the project's z-up frame (+90 deg about x): y -> z, z -> -y.
R_ZUP_FROM_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_VERSION_DIR = "hf-objaverse-v1"
_LVIS_FILE = "lvis-annotations.json.gz"


@dataclass(frozen=True)
class ImportResult:
    """What became of one mesh file.

    Attributes:
        path: The file.
        asset: The object, or None if the file could not be used.
        error: Why not (the :class:`MeshLoadError` message, which names the file), else None.
    """

    path: Path
    asset: ObjectAsset | None
    error: str | None

    @property
    def ok(self) -> bool:
        return self.asset is not None


def import_mesh_folder(
    directory: str | Path, config: ObjectLoadConfig = ObjectLoadConfig(), target_size_m: float | None = None
) -> list[ImportResult]:
    """Load every mesh file below ``directory``; one bad file never stops the others.

    Args:
        directory: Folder searched recursively (:func:`~zerograsp_env.objects.find_mesh_files`).
        config: Scale mode, density and decomposition settings.
        target_size_m: Longest extent in [m] with ``scale="normalize"``; default the middle of
            ``config.size_range_m``. Ignored with ``"keep"``.

    Returns:
        One result per file, sorted by path; object names as the env gives them
        (:func:`~zerograsp_env.objects.object_names_for_files`).

    Raises:
        AssetError: The folder is missing or holds no mesh file.
    """
    files = find_mesh_files(directory)
    if config.scale == "normalize" and target_size_m is None:
        target_size_m = 0.5 * sum(config.size_range_m)
    results = []
    for path, name in zip(files, object_names_for_files(files)):
        try:
            asset = load_object_asset(path, config, target_size_m=target_size_m, name=name)
        except MeshLoadError as exc:
            results.append(ImportResult(path, None, str(exc)))
        else:
            results.append(ImportResult(path, asset, None))
    return results


class ObjaverseLayout:
    """A local Objaverse 1.0 download in the ``objaverse`` package's cache layout.

    Args:
        root: Folder holding ``hf-objaverse-v1`` (e.g. ``~/.objaverse``).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self._glbs: dict[str, Path] | None = None

    @property
    def version_dir(self) -> Path:
        return self.root / _VERSION_DIR

    def glb_paths(self) -> dict[str, Path]:
        """{uid: path} of every downloaded GLB, sorted by uid."""
        if self._glbs is None:
            found = sorted((self.version_dir / "glbs").glob("*/*.glb"))
            self._glbs = {p.stem: p for p in sorted(found, key=lambda p: p.stem)}
        return dict(self._glbs)

    def lvis_categories(self) -> dict[str, str]:
        """{uid: LVIS category} from ``lvis-annotations.json.gz``; empty if that file is missing.

        Raises:
            AssetError: The file exists but is not a gzip'd JSON {category: [uid, ...]}.
        """
        path = self.version_dir / _LVIS_FILE
        if not path.is_file():
            return {}
        try:
            with gzip.open(path, "rt", encoding="utf-8") as f:
                annotations = json.load(f)
            return {uid: category for category, uids in annotations.items() for uid in uids}
        except (OSError, ValueError, AttributeError, TypeError) as exc:
            raise AssetError(
                f"cannot read LVIS annotations {str(path)!r}: expected gzip'd JSON "
                f"{{category: [uid, ...]}} ({type(exc).__name__}: {exc})"
            ) from exc

    def load(
        self,
        uid: str,
        target_size_m: float,
        config: ObjectLoadConfig | None = None,
        require_watertight: bool = False,
    ) -> ObjectAsset:
        """One Objaverse object, scaled to ``target_size_m`` and turned z-up.

        Args:
            uid: Objaverse uid (the GLB's stem).
            target_size_m: Longest bounding-box extent in [m] (> 0).
            config: Density and decomposition settings; ``scale`` is forced to ``"normalize"``.
            require_watertight: Refuse meshes that are still open after repair (by default
                they are kept, with mass properties from their convex hull).

        Returns:
            The object, named ``uid``, in the z-up object frame (origin at its centre of mass).

        Raises:
            AssetError: ``uid`` is not downloaded here.
            MeshLoadError: The GLB is unreadable, empty or flat (zero volume), or open after
                repair with ``require_watertight``; the message names the file and the reason.
        """
        path = self.glb_paths().get(uid)
        if path is None:
            raise AssetError(
                f"Objaverse object {uid!r} is not in {str(self.version_dir / 'glbs')!r} "
                f"({len(self.glb_paths())} GLBs there)"
            )
        config = dataclasses.replace(config or ObjectLoadConfig(), scale="normalize")
        asset = load_object_asset(path, config, target_size_m=target_size_m, name=uid)
        surface = trimesh.Trimesh(asset.vertices_m, asset.faces, process=False)  # already repaired
        if require_watertight and not surface.is_watertight:
            raise MeshLoadError(
                f"mesh file {str(path)!r} is not watertight after repair "
                f"({len(surface.faces)} faces, {_open_edges(surface)} open edges)"
            )
        return _rotated(asset, R_ZUP_FROM_YUP)


def find_objaverse(root: str | Path | None = None) -> ObjaverseLayout | None:
    """The local Objaverse download, or None if there is none (nothing is downloaded).

    Args:
        root: Folder holding ``hf-objaverse-v1`` (or that folder itself); default
            ``~/.objaverse``, the ``objaverse`` package's cache.

    Returns:
        The layout if ``<root>/hf-objaverse-v1/glbs`` exists, else None.
    """
    base = Path("~/.objaverse" if root is None else root).expanduser()
    if base.name == _VERSION_DIR and not (base / _VERSION_DIR).is_dir():
        base = base.parent
    if not (base / _VERSION_DIR / "glbs").is_dir():
        return None
    return ObjaverseLayout(base)


def _open_edges(mesh: trimesh.Trimesh) -> int:
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts != 2))


def _rotated(asset: ObjectAsset, R: np.ndarray) -> ObjectAsset:
    """``asset`` with its object frame rotated by ``R`` (3, 3): points p -> R p, I -> R I R^T."""

    def frozen(a: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(a, dtype=np.float64)
        a.setflags(write=False)
        return a

    return dataclasses.replace(
        asset,
        vertices_m=frozen(asset.vertices_m @ R.T),
        hulls_m=tuple(frozen(h @ R.T) for h in asset.hulls_m),
        inertia_kg_m2=frozen(R @ asset.inertia_kg_m2 @ R.T),
    )
