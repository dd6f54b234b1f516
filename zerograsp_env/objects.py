"""Turn any triangle mesh (file or built-in) into a simulatable rigid object.

An :class:`ObjectAsset` holds everything the scene builder needs, in the OBJECT frame (origin at
the centre of mass, axes = the mesh's own axes, units = metres):

* the visual / true surface (``vertices_m``, ``faces``), used for rendering and for metrics;
* convex collision pieces (``hulls_m``) from a CoACD convex decomposition, cached on disk by
  content hash (:func:`convex_decomposition`);
* mass and inertia from the closed mesh and a uniform density.

Meshes are repaired first: vertices merged (UV seams), degenerate and duplicate faces dropped,
winding made consistent, simple holes closed with triangle fans, faces turned outward. If a mesh
is still open after that, its mass, centre of mass and inertia are computed from its convex
hull, which over-estimates the mass of non-convex shapes; the visual surface is kept as is.
Repair is done here with numpy / scipy because trimesh's own ``fix_winding`` and ``fill_holes``
need networkx, which this project does not depend on.

Each edge-connected body of a mesh (a mug and its handle as two overlapping shells, the parts of
a GLB scene) is decomposed on its own: CoACD on self-intersecting surfaces is slow and loose.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import io
import logging
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import coacd
import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import ConvexHull, QhullError

from .cache import atomic_write_bytes, cache_dir, content_hash
from .errors import AssetError, MeshLoadError, ZeroGraspError

__all__ = [
    "MESH_SUFFIXES",
    "ObjectAsset",
    "ObjectLoadConfig",
    "find_mesh_files",
    "object_names_for_files",
    "load_object_asset",
    "make_object_asset",
    "convex_decomposition",
]

_log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf")
SCALE_MODES = ("keep", "normalize")
#: Longest extent [m] accepted with ``scale="keep"``: 5 mm .. 1 m covers everything a Panda can
#: pick; anything outside is almost surely in millimetres / centimetres / arbitrary units.
KEEP_EXTENT_RANGE_M = (0.005, 1.0)
#: Upper bound on the vertex count of one collision hull. MuJoCo's own limit is far higher, but
#: contact cost grows with hull size and ~200 vertices is visually indistinguishable at 5-15 cm.
MAX_HULL_VERTICES = 200
#: Volume ratio mesh / convex hull above which a mesh is treated as convex (one hull, no CoACD).
_CONVEX_VOLUME_RATIO = 0.995
#: Bump when the decomposition or hull clean-up changes, so old cache entries are not reused.
_COACD_CACHE_VERSION = "zerograsp-coacd-v1"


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
    """

    name: str
    vertices_m: np.ndarray
    faces: np.ndarray
    hulls_m: tuple[np.ndarray, ...]
    mass_kg: float
    inertia_kg_m2: np.ndarray
    rgba: np.ndarray
    source: str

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
        max_convex_hulls: Upper bound on the number of hulls per object. CoACD merges its
            pieces down to this number, which costs time and tightness; 16 keeps a cup's or a
            ring's hole open and is cheap in MuJoCo.
    """

    scale: str = "keep"
    size_range_m: tuple[float, float] = (0.05, 0.15)
    density_kg_m3: float = 400.0
    coacd_threshold: float = 0.05
    max_convex_hulls: int = 16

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
    if not files:
        raise AssetError(
            f"object directory {str(root)!r} contains no mesh file with a suffix in "
            f"{list(MESH_SUFFIXES)}"
        )
    return files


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
    name = path.stem if name is None else name
    rgba = _mesh_color(loaded)
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.asarray(loaded.faces), process=False)

    extent = float(np.max(mesh.extents))
    if extent <= 0.0:
        raise MeshLoadError(f"mesh file {str(path)!r} is degenerate (all vertices coincide)")
    if config.scale == "normalize":
        mesh.apply_scale(float(target_size_m) / extent)
    else:
        lo, hi = KEEP_EXTENT_RANGE_M
        if not lo <= extent <= hi:
            raise MeshLoadError(
                f"mesh file {str(path)!r} has a longest extent of {extent:.4g}, which as metres is "
                f"outside [{lo}, {hi}] m; if it is not in metres, load it with scale='normalize'"
            )
    return make_object_asset(mesh, name=name, source=str(path), config=config, rgba=rgba)


# --------------------------------------------------------------------------------------------
# Mesh -> object


def make_object_asset(
    mesh: trimesh.Trimesh,
    name: str,
    source: str,
    config: ObjectLoadConfig = ObjectLoadConfig(),
    rgba: Sequence[float] | np.ndarray | None = None,
) -> ObjectAsset:
    """Build an object from a mesh already in metres (shared by files and built-ins).

    Repairs the mesh, computes mass properties with ``config.density_kg_m3``, moves the origin
    to the centre of mass and decomposes it into convex hulls.

    Args:
        mesh: Surface in [m], any frame; not modified.
        name: Object name.
        source: Where it came from (file path or ``"builtin:<name>"``), used in error messages.
        config: Density and decomposition settings (``scale`` is not used here).
        rgba: Colour of shape (4,) (or (3,)) in [0, 1]; default derived from ``name``.

    Raises:
        MeshLoadError: No faces, non-finite vertices or zero volume; the message names ``source``.
    """
    if len(mesh.faces) == 0:
        raise MeshLoadError(f"mesh {source!r} contains no triangle faces")
    vertices = np.array(mesh.vertices, dtype=np.float64)  # a copy: ``mesh`` stays untouched
    if not np.all(np.isfinite(vertices)):
        raise MeshLoadError(f"mesh {source!r} has NaN or infinite vertex coordinates")
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate meshes are caught below
        work = _repaired(trimesh.Trimesh(vertices, np.array(mesh.faces), process=False))
    if len(work.faces) == 0:
        raise MeshLoadError(f"mesh {source!r} has only degenerate (zero-area) faces")
    hull = _convex_hull_or_none(work.vertices)
    extent = float(np.max(work.extents))
    if hull is None or hull.volume <= 1e-6 * extent**3:
        raise MeshLoadError(f"mesh {source!r} is degenerate: zero volume (flat or a line)")

    # Mass properties: from the closed mesh, else (still open after repair) from its hull.
    body = work if work.is_watertight and work.volume > 0.0 else hull
    if body is hull:
        _log.info("mesh %s is not watertight; mass and inertia from its convex hull", source)
    props = trimesh.Trimesh(body.vertices, body.faces, process=False)
    props.density = float(config.density_kg_m3)
    mp = props.mass_properties
    com = np.asarray(mp.center_mass, dtype=np.float64)
    inertia = np.asarray(mp.inertia, dtype=np.float64)
    inertia = 0.5 * (inertia + inertia.T)
    mass = float(mp.mass)
    if not (mass > 0.0 and np.all(np.linalg.eigvalsh(inertia) > 0.0)):
        raise MeshLoadError(
            f"mesh {source!r} has no usable mass properties (mass {mass:.3g} kg, inertia "
            f"eigenvalues {np.linalg.eigvalsh(inertia)}); is it inside out or self-intersecting?"
        )

    work.apply_translation(-com)  # object frame: origin at the centre of mass
    hulls = convex_decomposition(
        work, threshold=config.coacd_threshold, max_convex_hulls=config.max_convex_hulls
    )
    color = _default_color(name) if rgba is None else _as_rgba(rgba)
    return ObjectAsset(
        name=name,
        vertices_m=_frozen(work.vertices, np.float64),
        faces=_frozen(work.faces, np.int32),
        hulls_m=tuple(_frozen(h, np.float64) for h in hulls),
        mass_kg=mass,
        inertia_kg_m2=_frozen(inertia, np.float64),
        rgba=_frozen(color, np.float64),
        source=source,
    )


def convex_decomposition(
    mesh: trimesh.Trimesh, threshold: float = 0.05, max_convex_hulls: int = 16
) -> tuple[np.ndarray, ...]:
    """Convex pieces of a mesh, by CoACD, cached by content hash in ``cache_dir("coacd")``.

    Each connected body of the mesh (e.g. a mug and a handle modelled as two overlapping shells)
    is decomposed on its own, which is much faster and tighter than decomposing self-intersecting
    surfaces. Per body:

    * a convex or nearly convex body (watertight with volume >= 99.5 % of its hull, or whose hull
      surface stays within ``threshold`` x its size of the body's surface) gets one piece, its
      convex hull, without CoACD;
    * otherwise CoACD runs on the body normalised to unit size (centred bounding box, longest
      extent 1), so the cache entry does not depend on scale or position; pieces are scaled back.

    Bodies whose hull volume is under 1 % of the total are left out (specks, scan debris), as
    are all but the ``max_convex_hulls`` largest. The hull budget ``max_convex_hulls`` is shared:
    each kept body gets ``min(4, max_convex_hulls // n_bodies)`` (at least 1) plus its
    hull-volume share of the rest, so the result never has more than ``max_convex_hulls`` pieces.

    Args:
        mesh: Surface, any units and frame, with non-zero volume.
        threshold: CoACD concavity threshold in (0, 1].
        max_convex_hulls: Upper bound on the number of pieces.

    Returns:
        Pieces in the mesh's frame and units, each of shape (Vi, 3) float64 with
        4 <= Vi <= ``MAX_HULL_VERTICES`` vertices that are all on the piece's hull and not
        coplanar. Never empty: if nothing usable comes out, the mesh's convex hull.

    Raises:
        ValueError: The mesh is flat or degenerate (its convex hull has no volume).
    """
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), process=False)
    whole = _clean_hull(mesh.vertices, min_volume=0.0)
    if whole is None:
        raise ValueError("convex_decomposition: the mesh is flat or degenerate (zero volume)")
    bodies = _split_bodies(mesh)
    volumes = [_hull_volume(b.vertices) for b in bodies]
    kept = sorted(
        ((v, i) for i, v in enumerate(volumes) if v > 0.0 and v >= 0.01 * sum(volumes)),
        reverse=True,
    )[:max_convex_hulls]
    total = sum(v for v, _ in kept)
    base = max(1, min(4, max_convex_hulls // max(1, len(kept))))
    spare = max_convex_hulls - base * len(kept)
    pieces: list[np.ndarray] = []
    for volume, i in kept:
        budget = base + int(spare * volume / total)
        pieces += _decompose_body(bodies[i], threshold, budget)
    if not pieces:
        warnings.warn(
            "convex decomposition produced no usable piece; using the mesh's convex hull",
            RuntimeWarning,
            stacklevel=2,
        )
        pieces = [whole]
    return tuple(pieces)


def _split_bodies(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """Edge-connected pieces of a mesh (``Trimesh.split`` would try to repair them via networkx)."""
    n = len(mesh.faces)
    if n == 0:
        return []
    pairs = np.asarray(mesh.face_adjacency)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    bodies = []
    for label in range(count):
        used, local = np.unique(mesh.faces[labels == label], return_inverse=True)
        bodies.append(trimesh.Trimesh(mesh.vertices[used], local.reshape(-1, 3), process=False))
    return bodies


def _decompose_body(body: trimesh.Trimesh, threshold: float, max_hulls: int) -> list[np.ndarray]:
    """Convex pieces of one connected body (its frame and units); [] if it is flat."""
    vertices = np.asarray(body.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(body.faces, dtype=np.int32)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    scale = float(np.max(hi - lo))
    if scale <= 0.0:
        return []
    # Rounding makes the key independent of last-bit differences from scaling / translating.
    unit = np.ascontiguousarray(np.round((vertices - centre) / scale, 9) + 0.0)
    whole = _clean_hull(unit)
    if whole is None:
        return []
    unit_mesh = trimesh.Trimesh(unit, faces, process=False)
    if unit_mesh.is_watertight and abs(unit_mesh.volume) >= _CONVEX_VOLUME_RATIO * _hull_volume(unit):
        pieces = [whole]
    else:
        key = content_hash(
            unit.tobytes(), faces.tobytes(), float(threshold), int(max_hulls),
            _COACD_CACHE_VERSION, importlib.metadata.version("coacd"),
        )
        path = cache_dir("coacd") / f"{key}.npz"
        pieces = _read_hulls(path)
        if pieces is None:
            if unit_mesh.is_watertight:
                one_hull = _hull_hugs_surface(unit_mesh, whole, threshold)
            else:  # holes are far from the surface, so ask whether the surface hugs the hull
                one_hull = _surface_hugs_hull(unit, threshold)
            if one_hull:
                pieces = [whole]
            else:
                pieces = _run_coacd(unit, faces, threshold, max_hulls) or [whole]
            _write_hulls(path, pieces)
    return [p * scale + centre for p in pieces]


def _hull_hugs_surface(unit_mesh: trimesh.Trimesh, hull_vertices: np.ndarray, tol: float) -> bool:
    """Whether every sampled point of the convex hull's surface is within ``tol`` of the mesh.

    Args:
        unit_mesh: Surface normalised to unit size.
        hull_vertices: Vertices of its convex hull, shape (H, 3).
        tol: Largest allowed gap, in the unit-size frame (a fraction of the longest extent).
    """
    hull = _convex_hull_or_none(hull_vertices)
    if hull is None:
        return False
    samples = trimesh.sample.sample_surface(hull, 1000, seed=0)[0]
    points = np.vstack([samples, hull.triangles_center])
    _, distance, _ = trimesh.proximity.closest_point(unit_mesh, points)
    return bool(np.max(distance) <= tol)


def _surface_hugs_hull(unit_vertices: np.ndarray, tol: float) -> bool:
    """Whether every vertex lies within ``tol`` of its convex hull's boundary (unit-size frame).

    Used for open surfaces, whose holes defeat :func:`_hull_hugs_surface`. It misjudges thin
    open shells (a single-sided cup is "convex" if its wall is thinner than ``tol``).
    """
    hull = ConvexHull(unit_vertices)
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]  # inside: n.x + d <= 0
    for chunk in np.array_split(unit_vertices, max(1, len(unit_vertices) // 2048)):
        depth = np.min(-(chunk @ normals.T + offsets), axis=1)  # distance to the boundary
        if np.max(depth) > tol:
            return False
    return True


def _hull_volume(points: np.ndarray) -> float:
    try:
        return float(ConvexHull(np.asarray(points, dtype=np.float64)).volume)
    except (QhullError, ValueError):
        return 0.0


# --------------------------------------------------------------------------------------------
# Helpers


def _repaired(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge vertices, drop degenerate / duplicate faces, fix winding, fill holes, face outward.

    Implemented here rather than with ``trimesh.repair.fix_winding`` / ``fill_holes``, which
    need networkx (not a dependency of this project).
    """
    mesh.merge_vertices()  # no visuals attached, so UV seams do not keep vertices apart
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        return mesh
    if not mesh.is_winding_consistent:
        _fix_winding(mesh)
    if not mesh.is_watertight:
        _fill_holes(mesh)
    trimesh.repair.fix_inversion(mesh, multibody=True)  # uses scipy only
    if mesh.is_watertight and mesh.volume < 0.0:
        mesh.invert()
    return mesh


def _fix_winding(mesh: trimesh.Trimesh) -> None:
    """Flip faces in place so that neighbours traverse their shared edge in opposite directions.

    Breadth-first over the face-adjacency graph of each connected piece: a face is flipped iff
    its parent ended up flipped XOR the two disagreed originally. Non-orientable meshes (Moebius)
    keep some inconsistency, which only costs the watertight mass path.
    """
    faces = np.asarray(mesh.faces).copy()
    pairs = np.asarray(mesh.face_adjacency)  # (P, 2) face indices
    if len(pairs) == 0:
        return
    shared = np.asarray(mesh.face_adjacency_edges)  # (P, 2) vertex indices of the shared edge

    def runs_forward(face_idx: np.ndarray) -> np.ndarray:  # does face traverse shared[0]->[1]?
        f = faces[face_idx]  # (P, 3)
        pos = np.argmax(f == shared[:, :1], axis=1)
        return f[np.arange(len(f)), (pos + 1) % 3] == shared[:, 1]

    disagree = runs_forward(pairs[:, 0]) == runs_forward(pairs[:, 1])
    n = len(faces)
    lookup = dict(zip(map(tuple, np.sort(pairs, axis=1).tolist()), disagree.tolist()))
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    flip = np.zeros(n, dtype=bool)
    _, labels = connected_components(graph, directed=False)
    for root in np.unique(labels, return_index=True)[1]:
        order, pred = breadth_first_order(graph, int(root), directed=False, return_predecessors=True)
        for node in order[1:].tolist():
            parent = int(pred[node])
            key = (parent, node) if parent < node else (node, parent)
            flip[node] = flip[parent] ^ lookup[key]
    if flip.any():
        faces[flip] = faces[flip][:, ::-1]
        mesh.faces = faces


def _fill_holes(mesh: trimesh.Trimesh) -> None:
    """Close each simple boundary loop of a consistently wound mesh with a triangle fan.

    Fans are exact for convex planar holes and a fair guess for small others. If the boundary
    is not a set of simple loops (a vertex with two boundary edges leaving it), nothing is filled.
    """
    edges = np.asarray(mesh.edges)  # (3F, 2) directed, as wound in the faces
    once = trimesh.grouping.group_rows(np.sort(edges, axis=1), require_count=1)
    if len(once) < 3:
        return
    boundary = edges[once]
    _, counts = np.unique(boundary[:, 0], return_counts=True)
    if np.any(counts > 1):
        return
    following = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist()))
    new_faces = []
    unvisited = set(following)
    while unvisited:
        start = unvisited.pop()
        loop = [start]
        v = following[start]
        while v != start and v in unvisited:
            unvisited.discard(v)
            loop.append(v)
            v = following.get(v, -1)  # -1: the chain breaks, the loop stays open
        if v != start or len(loop) < 3:
            continue
        # The boundary runs u->v in the existing faces, so new faces must run v->u.
        new_faces += [(loop[0], loop[i + 1], loop[i]) for i in range(1, len(loop) - 1)]
    if new_faces:
        mesh.faces = np.vstack([mesh.faces, np.asarray(new_faces, dtype=np.int64)])


def _convex_hull_or_none(points: np.ndarray) -> trimesh.Trimesh | None:
    """Convex hull as a closed, outward-facing mesh, or None if the points are flat / too few."""
    points = np.asarray(points, dtype=np.float64)
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    faces = hull.simplices.copy()
    tri = points[faces]  # (F, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normals, tri.mean(axis=1) - points[hull.vertices].mean(axis=0)) < 0
    faces[inward] = faces[inward][:, ::-1]
    mesh = trimesh.Trimesh(points, faces, process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def _clean_hull(points: np.ndarray, min_volume: float = 1e-9) -> np.ndarray | None:
    """Vertices of the convex hull of ``points`` (unit-size frame), at most MAX_HULL_VERTICES.

    Returns ``None`` for degenerate pieces: fewer than 4 points, coplanar, or volume below
    ``min_volume`` (in the unit-size frame: 1e-9 of the object's bounding cube).
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 4 or not np.all(np.isfinite(points)):
        return None
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    if hull.volume < min_volume:
        return None
    verts = points[hull.vertices]
    if len(verts) > MAX_HULL_VERTICES:
        verts = _farthest_point_subsample(verts, MAX_HULL_VERTICES)
        try:
            hull = ConvexHull(verts)
        except (QhullError, ValueError):
            return None
        verts = verts[hull.vertices]
    return np.ascontiguousarray(verts)


def _farthest_point_subsample(points: np.ndarray, k: int) -> np.ndarray:
    """``k`` of ``points`` spread out by greedy farthest-point sampling (deterministic)."""
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return points[np.sort(chosen)]


def _run_coacd(
    unit_vertices: np.ndarray, faces: np.ndarray, threshold: float, max_hulls: int
) -> list[np.ndarray]:
    coacd.set_log_level("error")
    t0 = time.perf_counter()
    parts = coacd.run_coacd(
        coacd.Mesh(unit_vertices, faces),
        threshold=float(threshold),
        max_convex_hull=int(max_hulls),
        seed=0,  # deterministic decomposition
    )
    pieces = [h for h in (_clean_hull(np.asarray(v)) for v, _ in parts) if h is not None]
    _log.info(
        "CoACD: %d faces -> %d hulls (%d usable) in %.2f s",
        len(faces), len(parts), len(pieces), time.perf_counter() - t0,
    )
    return pieces


def _read_hulls(path: Path) -> list[np.ndarray] | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            pieces = [np.asarray(data[f"hull_{i}"], dtype=np.float64) for i in range(len(data.files))]
    except Exception:  # corrupt or foreign file: recompute and overwrite
        _log.warning("ignoring unreadable CoACD cache entry %s", path)
        return None
    if not pieces or any(p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 for p in pieces):
        return None
    return pieces


def _write_hulls(path: Path, pieces: Iterable[np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **{f"hull_{i}": p for i, p in enumerate(pieces)})
    atomic_write_bytes(path, buf.getvalue())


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
