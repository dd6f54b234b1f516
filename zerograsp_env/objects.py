"""Turn any triangle mesh (file or built-in) into a simulatable rigid object.

An :class:`ObjectAsset` holds everything the scene builder needs, in the OBJECT frame (origin at
the centre of mass, axes = the mesh's own axes, units = metres):

* the visual / true surface (``vertices_m``, ``faces``), used for rendering and for metrics;
* convex collision pieces (``hulls_m``) from a CoACD convex decomposition, cached on disk by
  content hash (:func:`~zerograsp_env.convex_decomposition.convex_decomposition`);
* mass and inertia from the closed mesh and a uniform density
  (:mod:`zerograsp_env.mesh_repair`).

Meshes are repaired first (:func:`~zerograsp_env.mesh_repair.repair_mesh`: vertices merged,
degenerate and duplicate faces dropped, winding made consistent, holes closed, faces turned
outward). If a mesh is still open after that, its mass, centre of mass and inertia are computed
from its convex hull, which over-estimates the mass of non-convex shapes; the visual surface is
kept as is.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .convex_decomposition import MAX_HULL_VERTICES, collision_pieces, convex_decomposition
from .errors import AssetError, MeshLoadError, ZeroGraspError
from .mesh_repair import mass_properties, repair_mesh

__all__ = [
    "COLLISION_FILE_SUFFIXES",
    "MESH_SUFFIXES",
    "MAX_HULL_VERTICES",
    "ObjectAsset",
    "ObjectLoadConfig",
    "collision_file_for",
    "find_mesh_files",
    "object_names_for_files",
    "load_object_asset",
    "read_mesh_file",
    "make_object_asset",
    "convex_decomposition",
]

_log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf")
SCALE_MODES = ("keep", "normalize")
#: Longest extent [m] accepted with ``scale="keep"``: 5 mm .. 1 m covers everything a Panda can
#: pick; anything outside is almost surely in millimetres / centimetres / arbitrary units.
KEEP_EXTENT_RANGE_M = (0.005, 1.0)


@dataclass(frozen=True, eq=False)
class ObjectAsset:
    """A rigid object ready to be added to a MuJoCo scene.

    All arrays are read-only.

    Attributes:
        name: Unique object name (file stem, with parent directories if needed, or builtin name).
        vertices_m: Surface vertices of shape (V, 3) float64 in [m], object frame (origin at the
            centre of mass, axes = mesh axes).
        faces: Triangle vertex indices of shape (F, 3) int32.
        hulls_m: Convex collision pieces; each of shape (Vi, 3) float64 in [m], object frame,
            4 <= Vi <= ``MAX_HULL_VERTICES``, not coplanar.
        mass_kg: Mass in [kg].
        inertia_kg_m2: Inertia tensor of shape (3, 3) in [kg m^2] about the centre of mass,
            object frame; symmetric positive definite.
        rgba: Colour of shape (4,) float64 in [0, 1].
        source: File path the mesh came from, or ``"builtin:<name>"``.
        friction: Sliding friction coefficient of the collision hulls (from the URDF for URDF
            objects; 1.0, the scene's object friction, otherwise).
    """

    name: str
    vertices_m: np.ndarray
    faces: np.ndarray
    hulls_m: tuple[np.ndarray, ...]
    mass_kg: float
    inertia_kg_m2: np.ndarray
    rgba: np.ndarray
    source: str
    friction: float = 1.0

    @property
    def extents_m(self) -> np.ndarray:
        """Axis-aligned bounding-box size of shape (3,) in [m], object frame."""
        return self.vertices_m.max(axis=0) - self.vertices_m.min(axis=0)

    def trimesh(self) -> trimesh.Trimesh:
        """A fresh, writable :class:`trimesh.Trimesh` of the surface (object frame, [m])."""
        rgba_u8 = np.round(self.rgba * 255).astype(np.uint8)
        return trimesh.Trimesh(
            vertices=self.vertices_m.copy(),
            faces=self.faces.copy(),
            face_colors=np.tile(rgba_u8, (len(self.faces), 1)),
            process=False,
        )


@dataclass(frozen=True)
class ObjectLoadConfig:
    """How mesh files are turned into objects.

    Attributes:
        scale: ``"keep"`` for metric meshes (e.g. YCB): coordinates are metres and are kept.
            ``"normalize"`` for arbitrary units: the mesh is scaled so its longest bounding-box
            extent equals the target size passed to :func:`load_object_asset`.
        size_range_m: (min, max) target longest extent in [m] for ``"normalize"``; the caller
            draws one size per object from it (``rng.uniform(*size_range_m)``).
        density_kg_m3: Uniform density in [kg/m^3] (400 = light wood / hollow plastic).
        coacd_threshold: CoACD concavity threshold in (0, 1]; smaller = more, tighter hulls.
        max_convex_hulls: Hull budget per object. CoACD merges its pieces down to this number,
            which costs time and tightness; 16 keeps a cup's or a ring's hole open and is cheap
            in MuJoCo.
        coacd_max_concavity_m: Largest concavity a hull may bridge [m]: objects larger than
            ``coacd_max_concavity_m / coacd_threshold`` (6 cm) get a finer threshold and up to
            4x the hulls (see :func:`~zerograsp_env.convex_decomposition.convex_decomposition`);
            at the relative threshold alone, the hulls of a 19 cm bowl reach 14 mm into its
            cavity, where a rim grasp puts a finger.
    """

    scale: str = "keep"
    size_range_m: tuple[float, float] = (0.05, 0.15)
    density_kg_m3: float = 400.0
    coacd_threshold: float = 0.05
    max_convex_hulls: int = 16
    coacd_max_concavity_m: float = 0.003

    def __post_init__(self) -> None:
        if self.scale not in SCALE_MODES:
            raise ZeroGraspError(f"unknown scale mode {self.scale!r}; valid: {list(SCALE_MODES)}")
        lo, hi = self.size_range_m
        if not 0.0 < lo <= hi:
            raise ZeroGraspError(f"size_range_m must satisfy 0 < min <= max, got {self.size_range_m}")
        if not self.density_kg_m3 > 0.0:
            raise ZeroGraspError(f"density_kg_m3 must be positive, got {self.density_kg_m3}")
        if not 0.0 < self.coacd_threshold <= 1.0:
            raise ZeroGraspError(f"coacd_threshold must be in (0, 1], got {self.coacd_threshold}")
        if self.max_convex_hulls < 1:
            raise ZeroGraspError(f"max_convex_hulls must be >= 1, got {self.max_convex_hulls}")
        if not self.coacd_max_concavity_m > 0.0:
            raise ZeroGraspError(f"coacd_max_concavity_m must be positive, got {self.coacd_max_concavity_m}")


# --------------------------------------------------------------------------------------------
# Files


def find_mesh_files(directory: str | Path) -> list[Path]:
    """All mesh files below ``directory`` (recursive), sorted.

    Args:
        directory: Folder to search.

    Returns:
        Paths whose suffix (case-insensitive) is one of ``MESH_SUFFIXES``, sorted.

    Raises:
        AssetError: The folder does not exist, is not a folder, or holds no mesh file.
    """
    root = Path(directory).expanduser()
    if not root.is_dir():
        what = "is not a directory" if root.exists() else "does not exist"
        raise AssetError(f"object directory {str(root)!r} {what}")
    files = sorted(
        p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
    )
    collision = {c for p in files if (c := collision_file_for(p)) is not None}
    files = [p for p in files if p not in collision]
    if not files:
        raise AssetError(
            f"object directory {str(root)!r} contains no mesh file with a suffix in "
            f"{list(MESH_SUFFIXES)}"
        )
    return files


#: A mesh file ``<stem><suffix>.<ext>`` beside ``<stem>.<ext2>`` is that mesh's collision geometry
#: (convex pieces used as they are, e.g. V-HACD output), not an object of its own.
COLLISION_FILE_SUFFIXES = ("_collision", "_vhacd")


def collision_file_for(path: str | Path) -> Path | None:
    """The collision mesh file provided beside mesh file ``path`` (``<stem>_collision.*`` or
    ``<stem>_vhacd.*``, any mesh suffix), or None."""
    path = Path(path)
    for suffix in COLLISION_FILE_SUFFIXES:
        for ext in MESH_SUFFIXES:
            for candidate in (path.with_name(f"{path.stem}{suffix}{ext}"), path.with_name(f"{path.stem}{suffix}{ext.upper()}")):
                if candidate.is_file():
                    return candidate
    return None


def object_names_for_files(paths: Sequence[str | Path]) -> list[str]:
    """Unique object names for mesh files: the stem, prefixed by parent folders only if needed.

    ``a/mug.obj, b/can.obj`` -> ``mug, can``; ``ycb/003/textured.obj, ycb/004/textured.obj`` ->
    ``003/textured, 004/textured``.
    """
    parts = [Path(p).with_suffix("").parts for p in paths]
    depth = [1] * len(parts)
    while True:
        names = ["/".join(pp[-d:]) for pp, d in zip(parts, depth)]
        seen: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            seen.setdefault(n, []).append(i)
        clashes = [idx for idx in seen.values() if len(idx) > 1]
        if not clashes:
            return names
        grew = False
        for idx in clashes:
            for i in idx:
                if depth[i] < len(parts[i]):
                    depth[i] += 1
                    grew = True
        if not grew:  # identical paths given twice: number them
            counts: dict[str, int] = {}
            out = []
            for n in names:
                counts[n] = counts.get(n, 0) + 1
                out.append(n if counts[n] == 1 else f"{n}#{counts[n]}")
            return out


def load_object_asset(
    path: str | Path,
    config: ObjectLoadConfig = ObjectLoadConfig(),
    target_size_m: float | None = None,
    name: str | None = None,
) -> ObjectAsset:
    """Load a mesh file as an object.

    Args:
        path: OBJ / STL / PLY / GLB / GLTF file. GLB/GLTF scenes are flattened into one mesh.
        config: Scaling, density and decomposition settings.
        target_size_m: Longest bounding-box extent in [m] after scaling; required (and > 0)
            with ``config.scale == "normalize"``, ignored with ``"keep"``.
        name: Object name; defaults to the file stem.

    Returns:
        The object, with colour from the file's material / texture / vertex colours if any,
        else a deterministic colour derived from the name.

    Raises:
        ValueError: ``scale="normalize"`` without a positive ``target_size_m``.
        MeshLoadError: The file is missing, unreadable, has no faces, NaN vertices, zero volume,
            or (with ``"keep"``) a size outside ``KEEP_EXTENT_RANGE_M``. The message names it.
    """
    path = Path(path)
    if config.scale == "normalize" and (target_size_m is None or not target_size_m > 0.0):
        raise ValueError(
            f"scale='normalize' needs a positive target_size_m [m], got {target_size_m!r}"
        )
    mesh, rgba = read_mesh_file(path)
    name = path.stem if name is None else name
    collision_path = collision_file_for(path)
    collision = read_mesh_file(collision_path)[0] if collision_path is not None else None

    extent = float(np.max(mesh.extents))
    if extent <= 0.0:
        raise MeshLoadError(f"mesh file {str(path)!r} is degenerate (all vertices coincide)")
    if config.scale == "normalize":
        mesh.apply_scale(float(target_size_m) / extent)
        if collision is not None:
            collision.apply_scale(float(target_size_m) / extent)
    else:
        lo, hi = KEEP_EXTENT_RANGE_M
        if not lo <= extent <= hi:
            raise MeshLoadError(
                f"mesh file {str(path)!r} has a longest extent of {extent:.4g}, which as metres is "
                f"outside [{lo}, {hi}] m; if it is not in metres, load it with scale='normalize'"
            )
    return make_object_asset(mesh, name=name, source=str(path), config=config, rgba=rgba, collision_mesh=collision)


def read_mesh_file(path: str | Path) -> tuple[trimesh.Trimesh, np.ndarray | None]:
    """Read a mesh file as one unprocessed triangle mesh (file units) and its colour.

    Args:
        path: OBJ / STL / PLY / GLB / GLTF file. GLB/GLTF scenes are flattened into one mesh.

    Returns:
        The mesh (vertices as in the file, no merging) and its mean colour (4,) in [0, 1] from
        the file's material / texture / vertex colours, or None if it has none.

    Raises:
        MeshLoadError: The file is missing, unreadable, has no faces or non-finite vertices. The
            message names it.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshLoadError(f"mesh file {str(path)!r} does not exist or is not a file")
    try:
        # process=False keeps NaN vertices visible to the check below; vertices are merged later.
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises anything from ValueError to ImportError
        if isinstance(exc, ImportError):  # trimesh wanted an optional helper to make sense of it
            reason = f"not a readable {path.suffix} file (trimesh needed the optional {exc.name!r})"
        else:
            reason = f"{type(exc).__name__}: {exc}"
        raise MeshLoadError(f"cannot read mesh file {str(path)!r}: {reason}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshLoadError(f"mesh file {str(path)!r} contains no triangle faces")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    if not np.all(np.isfinite(vertices)):
        raise MeshLoadError(f"mesh file {str(path)!r} has NaN or infinite vertex coordinates")
    rgba = _mesh_color(loaded)
    return trimesh.Trimesh(vertices=vertices, faces=np.asarray(loaded.faces), process=False), rgba


# --------------------------------------------------------------------------------------------
# Mesh -> object


def make_object_asset(
    mesh: trimesh.Trimesh,
    name: str,
    source: str,
    config: ObjectLoadConfig = ObjectLoadConfig(),
    rgba: Sequence[float] | np.ndarray | None = None,
    collision_mesh: trimesh.Trimesh | None = None,
) -> ObjectAsset:
    """Build an object from a mesh already in metres (shared by files and built-ins).

    Repairs the mesh, computes mass properties with ``config.density_kg_m3``, moves the origin
    to the centre of mass and decomposes it into convex hulls, or, with ``collision_mesh``
    (in the mesh's frame), uses the convex pieces that mesh provides
    (:func:`~zerograsp_env.convex_decomposition.collision_pieces`: CoACD only for its bodies
    that are not convex).

    Args:
        mesh: Surface in [m], any frame; not modified.
        name: Object name.
        source: Where it came from (file path or ``"builtin:<name>"``), used in error messages.
        config: Density and decomposition settings (``scale`` is not used here).
        rgba: Colour of shape (4,) (or (3,)) in [0, 1]; default derived from ``name``.
        collision_mesh: Collision geometry the asset provides [m], or None (CoACD).

    Raises:
        MeshLoadError: No faces, non-finite vertices or zero volume; the message names ``source``.
    """
    if len(mesh.faces) == 0:
        raise MeshLoadError(f"mesh {source!r} contains no triangle faces")
    vertices = np.array(mesh.vertices, dtype=np.float64)  # a copy: ``mesh`` stays untouched
    if not np.all(np.isfinite(vertices)):
        raise MeshLoadError(f"mesh {source!r} has NaN or infinite vertex coordinates")
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate meshes are caught below
        work = repair_mesh(trimesh.Trimesh(vertices, np.array(mesh.faces), process=False))
    if len(work.faces) == 0:
        raise MeshLoadError(f"mesh {source!r} has only degenerate (zero-area) faces")
    # From the closed mesh, else (still open after repair) from its convex hull.
    props = mass_properties(work, config.density_kg_m3, source)

    work.apply_translation(-props.center_of_mass_m)  # object frame: origin at the centre of mass
    decompose = dict(threshold=config.coacd_threshold, max_convex_hulls=config.max_convex_hulls,
                     max_concavity=config.coacd_max_concavity_m)
    if collision_mesh is None:
        hulls = convex_decomposition(work, **decompose)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            pieces = repair_mesh(trimesh.Trimesh(np.array(collision_mesh.vertices, dtype=np.float64),
                                                 np.array(collision_mesh.faces), process=False))
        pieces.apply_translation(-props.center_of_mass_m)
        hulls = collision_pieces(pieces, f"collision mesh of {source!r}", decompose)
    color = _default_color(name) if rgba is None else _as_rgba(rgba)
    return ObjectAsset(
        name=name,
        vertices_m=_frozen(work.vertices, np.float64),
        faces=_frozen(work.faces, np.int32),
        hulls_m=tuple(_frozen(h, np.float64) for h in hulls),
        mass_kg=props.mass_kg,
        inertia_kg_m2=_frozen(props.inertia_kg_m2, np.float64),
        rgba=_frozen(color, np.float64),
        source=source,
    )


# --------------------------------------------------------------------------------------------
# Helpers


def _mesh_color(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """Mean surface colour (4,) in [0, 1] from texture, material or vertex colours; else None."""
    visual = mesh.visual
    try:
        if isinstance(visual, trimesh.visual.TextureVisuals):
            material = visual.material
            image = getattr(material, "image", None)
            if image is None:
                image = getattr(material, "baseColorTexture", None)
            if image is not None and visual.uv is not None and len(visual.uv) == len(mesh.vertices):
                colors = trimesh.visual.uv_to_color(visual.uv, image)
                return _as_rgba(np.asarray(colors, dtype=np.float64).mean(axis=0) / 255.0)
            if image is not None:
                pixels = np.asarray(image.convert("RGBA"), dtype=np.float64).reshape(-1, 4)
                return _as_rgba(pixels.mean(axis=0) / 255.0)
            if material is not None:
                return _as_rgba(np.asarray(material.main_color, dtype=np.float64) / 255.0)
        elif isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind in ("vertex", "face"):
            colors = visual.vertex_colors if visual.kind == "vertex" else visual.face_colors
            return _as_rgba(np.asarray(colors, dtype=np.float64).mean(axis=0) / 255.0)
    except Exception as exc:  # a broken material only costs the colour
        _log.info("cannot read mesh colour (%s); using a default", exc)
    return None


def _default_color(name: str) -> np.ndarray:
    """A deterministic, fairly saturated colour derived from ``name``."""
    digest = hashlib.sha256(name.encode()).digest()
    hue = digest[0] / 256.0
    sat = 0.55 + 0.3 * digest[1] / 255.0
    val = 0.65 + 0.3 * digest[2] / 255.0
    i = int(hue * 6.0) % 6
    f = hue * 6.0 - int(hue * 6.0)
    p, q, t = val * (1 - sat), val * (1 - f * sat), val * (1 - (1 - f) * sat)
    rgb = [(val, t, p), (q, val, p), (p, val, t), (p, q, val), (t, p, val), (val, p, q)][i]
    return np.array([*rgb, 1.0])


def _as_rgba(color: Sequence[float] | np.ndarray) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64).reshape(-1)
    if c.shape not in ((3,), (4,)):
        raise ValueError(f"rgba must have shape (3,) or (4,), got {c.shape}")
    if c.shape == (3,):
        c = np.append(c, 1.0)
    return np.clip(c, 0.0, 1.0)


def _frozen(array: np.ndarray, dtype: type) -> np.ndarray:
    out = np.array(array, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out
