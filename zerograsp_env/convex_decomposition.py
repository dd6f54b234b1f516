"""Convex collision pieces of a mesh: CoACD, a content-hash disk cache and hull clean-up.

Each edge-connected body of a mesh (a mug and its handle as two overlapping shells, the parts of
a GLB scene) is decomposed on its own: CoACD on self-intersecting surfaces is slow and loose.

``coacd`` is imported only when CoACD actually runs: its shared library breaks urdfdom's number
parsing if it is loaded before Pinocchio (see ``zerograsp_env/__init__.py``).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import io
import logging
import time
import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from .cache import atomic_write_bytes, cache_dir, content_hash
from .errors import MeshLoadError
from .mesh_repair import convex_hull_or_none

__all__ = ["CONVEX_VOLUME_TOLERANCE", "MAX_HULL_VERTICES", "collision_pieces", "convex_decomposition",
           "decomposition_tally", "decomposition_version", "is_convex_mesh"]

_log = logging.getLogger(__name__)

#: Upper bound on the vertex count of one collision hull. MuJoCo's own limit is far higher, but
#: contact cost grows with hull size and ~200 vertices is visually indistinguishable at 5-15 cm.
MAX_HULL_VERTICES = 200
#: Volume ratio mesh / convex hull above which a mesh is treated as convex (one hull, no CoACD).
_CONVEX_VOLUME_RATIO = 0.995
#: Finest CoACD threshold :func:`convex_decomposition` goes to for ``max_concavity`` (time bound).
MIN_THRESHOLD = 0.01
#: Bump when the decomposition or hull clean-up changes, so old cache entries are not reused.
_COACD_CACHE_VERSION = "zerograsp-coacd-v2"


@functools.cache
def decomposition_version() -> str:
    """What the decompositions' cache entries depend on besides their input: this module's cache
    version and CoACD's package version (a key part for records that promise those entries)."""
    return f"{_COACD_CACHE_VERSION}/coacd-{importlib.metadata.version('coacd')}"


#: The tally of :func:`decomposition_tally` in progress in this process, else None.
_TALLY: dict | None = None


@contextlib.contextmanager
def decomposition_tally():
    """Tally what this process's decompositions do inside the block; yields the tally: seconds
    in :func:`convex_decomposition` (``decomposition_s``), in the one-hull checks that spare
    CoACD (``one_hull_check_s``) and in CoACD (``coacd_s``, ``coacd_runs`` runs), and the names
    of the CoACD cache entries read or written (``cache_files``, in ``cache_dir("coacd")``).

    :meth:`ObjectPool.prepare <zerograsp_env.object_pool.ObjectPool.prepare>` tallies each
    object it converts. Outside a tally nothing is recorded.
    """
    global _TALLY
    outer = _TALLY
    _TALLY = {"decomposition_s": 0.0, "one_hull_check_s": 0.0, "coacd_s": 0.0, "coacd_runs": 0, "cache_files": []}
    try:
        yield _TALLY
    finally:
        _TALLY = outer


def _tally(key: str, value) -> None:
    if _TALLY is not None:
        if isinstance(_TALLY[key], list):
            _TALLY[key].append(value)
        else:
            _TALLY[key] += value


def convex_decomposition(
    mesh: trimesh.Trimesh, threshold: float = 0.05, max_convex_hulls: int = 16, max_concavity: float | None = None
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

    CoACD's ``threshold`` is relative to the body's size, so a large thin-walled body (a 19 cm
    bowl at 0.05 bridges up to 9.5 mm of its cavity: a finger meets a phantom wall inside it)
    is decomposed more finely when ``max_concavity`` is given: its threshold becomes
    ``max_concavity / size`` (not below :data:`MIN_THRESHOLD`) and its hull budget grows by the
    same factor, up to 4x.

    Bodies whose hull volume is under 1 % of the total are left out (specks, scan debris), as
    are all but the ``max_convex_hulls`` largest. The hull budget ``max_convex_hulls`` is shared:
    each kept body gets ``min(4, max_convex_hulls // n_bodies)`` (at least 1) plus its
    hull-volume share of the rest, so the result never has more than ``max_convex_hulls`` pieces.

    Args:
        mesh: Surface, any units and frame, with non-zero volume.
        threshold: CoACD concavity threshold in (0, 1].
        max_convex_hulls: Hull budget (per mesh, shared by its bodies; see above).
        max_concavity: Largest concavity a piece may bridge, in the mesh's units (None: only
            the relative ``threshold``).

    Returns:
        Pieces in the mesh's frame and units, each of shape (Vi, 3) float64 with
        4 <= Vi <= ``MAX_HULL_VERTICES`` vertices that are all on the piece's hull and not
        coplanar; at most ``max_convex_hulls`` pieces (4x that with ``max_concavity``). Never
        empty: if nothing usable comes out, the mesh's convex hull.

    Raises:
        ValueError: The mesh is flat or degenerate (its convex hull has no volume).
    """
    t0 = time.perf_counter()
    try:
        return _convex_decomposition(mesh, threshold, max_convex_hulls, max_concavity)
    finally:
        _tally("decomposition_s", time.perf_counter() - t0)


def _convex_decomposition(
    mesh: trimesh.Trimesh, threshold: float, max_convex_hulls: int, max_concavity: float | None
) -> tuple[np.ndarray, ...]:
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), process=False)
    whole = _clean_hull(mesh.vertices, min_volume=0.0)
    if whole is None:
        raise ValueError("convex_decomposition: the mesh is flat or degenerate (zero volume)")
    # Edge-connected bodies as given: repair=False, so split does not fill their holes.
    bodies = mesh.split(only_watertight=False, repair=False)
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
        pieces += _decompose_body(bodies[i], threshold, budget, max_concavity)
    if not pieces:
        warnings.warn(
            "convex decomposition produced no usable piece; using the mesh's convex hull",
            RuntimeWarning,
            stacklevel=3,
        )
        pieces = [whole]
    return tuple(pieces)


def _decompose_body(
    body: trimesh.Trimesh, threshold: float, max_hulls: int, max_concavity: float | None = None
) -> list[np.ndarray]:
    """Convex pieces of one connected body (its frame and units); [] if it is flat.

    With ``max_concavity`` the relative ``threshold`` is lowered to ``max_concavity / size``
    (not below :data:`MIN_THRESHOLD`) and ``max_hulls`` raised by the same factor (up to 4x).
    """
    vertices = np.asarray(body.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(body.faces, dtype=np.int32)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    scale = float(np.max(hi - lo))
    if scale <= 0.0:
        return []
    if max_concavity is not None:
        fine = max(MIN_THRESHOLD, min(threshold, max_concavity / scale))
        max_hulls, threshold = min(4 * max_hulls, round(max_hulls * threshold / fine)), fine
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
        _tally("cache_files", path.name)
        pieces = _read_hulls(path)
        if pieces is None:
            t0 = time.perf_counter()
            if unit_mesh.is_watertight:
                one_hull = _hull_hugs_surface(unit_mesh, whole, threshold)
            else:  # holes are far from the surface, so ask whether the surface hugs the hull
                one_hull = _surface_hugs_hull(unit, threshold)
            _tally("one_hull_check_s", time.perf_counter() - t0)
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
    hull = convex_hull_or_none(hull_vertices)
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
    import coacd  # lazily, see the module docstring

    coacd.set_log_level("error")
    t0 = time.perf_counter()
    parts = coacd.run_coacd(
        coacd.Mesh(unit_vertices, faces),
        threshold=float(threshold),
        max_convex_hull=int(max_hulls),
        seed=0,  # deterministic decomposition
    )
    pieces = [h for h in (_clean_hull(np.asarray(v)) for v, _ in parts) if h is not None]
    _tally("coacd_s", time.perf_counter() - t0)
    _tally("coacd_runs", 1)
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


#: A collision mesh is used as one convex hull when it is watertight and its volume is at least
#: ``1 - CONVEX_VOLUME_TOLERANCE`` of its convex hull's. The clutter sets' convex collision hulls
#: have a ratio of 1.0 (a few 0.994-0.999, from vertex rounding); all others are 0.985 or less.
CONVEX_VOLUME_TOLERANCE = 0.01


def is_convex_mesh(mesh: trimesh.Trimesh, tolerance: float = CONVEX_VOLUME_TOLERANCE) -> bool:
    """Whether a (repaired) mesh is watertight with volume within ``tolerance`` of its hull's."""
    if not mesh.is_watertight:
        return False
    try:
        hull_volume = float(mesh.convex_hull.volume)
    except Exception:  # qhull on flat or degenerate input
        return False
    return hull_volume > 0.0 and abs(float(mesh.volume)) >= (1.0 - tolerance) * hull_volume


def collision_pieces(mesh: trimesh.Trimesh, what: str, decompose: dict) -> list[np.ndarray]:
    """Convex pieces of a collision mesh an asset provides (repaired, object frame): a URDF's
    collision geometry or a ``*_collision`` / ``*_vhacd`` file beside a mesh file.

    Each edge-connected body that is convex (:func:`is_convex_mesh`) is one piece, as it is: a
    convex collision mesh is one hull, and a union of convex pieces (V-HACD output, as in the
    clutter sets: up to ~80 pieces for a cup) keeps all its pieces. Flat bodies (a stray triangle)
    are dropped. The remaining bodies are decomposed together by
    :func:`~zerograsp_env.convex_decomposition.convex_decomposition` (CoACD, cached).
    """
    bodies = [mesh] if is_convex_mesh(mesh) else mesh.split(only_watertight=False, repair=False)
    pieces: list[np.ndarray] = []
    rest: list[trimesh.Trimesh] = []
    for body in bodies:
        if is_convex_mesh(body):
            hull = _clean_hull(body.vertices, min_volume=0.0)
            if hull is not None:
                pieces.append(hull)
        elif _clean_hull(body.vertices, min_volume=0.0) is not None:
            rest.append(body)
    if rest:
        _log.info("%s: %d of %d bodies are not convex; decomposing them", what, len(rest), len(bodies))
        try:
            pieces += convex_decomposition(trimesh.util.concatenate(rest), **decompose)
        except ValueError as exc:
            raise MeshLoadError(f"{what}: {exc}") from exc
    if not pieces:
        raise MeshLoadError(f"{what} is flat or degenerate")
    return pieces
