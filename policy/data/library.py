"""A procedural object library with stable ids and train / val / test splits.

Object ``<family>_<index:04d>`` is the ``index``-th member of a shape family
(:mod:`policy.data.shapes`); families are assigned round-robin, so the default 330 objects are
30 per family. Every random draw of an object (shape, colour, density) is seeded from
``(config.seed, object_id)`` through :class:`numpy.random.SeedSequence` and a SHA-256 of the id,
so an id always gives the same object, in any process and whatever ``num_objects`` is.

Splits are stratified by family: within a family, objects are ranked by a hash of
``(seed, object_id)`` and the first ranks go to test, then val, the rest to train, in
``split_fractions`` proportions (at least one object per split when the family is large
enough). Each split thus holds every family and no id is in two splits.

:meth:`ObjectLibrary.export` writes ``<out>/<split>/<object_id>.obj`` (+ ``.mtl`` with the
colour), so a split folder can be the env's ``object_dir`` (``scale="keep"``: metres), and
``<out>/library.json``. :func:`prepare_library` also computes every CoACD decomposition in
parallel processes, which fills the content-hash cache the env reads.

Graspability filter (:func:`graspability`, thresholds in :class:`GraspabilityConfig`): an object
is kept if, in some likely stable rest pose of its convex hull, its footprint's minimum caliper
width fits the Panda hand's top-down grasp (0.07 m) and it is tall enough for the pads; else it is
uniformly shrunk about its base centre until its narrowest pose fits (``"rescaled"``), or, if that
needs a scale below ``min_scale`` or leaves it too low, ``"dropped"``: it keeps its id but leaves
:meth:`ObjectLibrary.ids` and the exports. Results are cached per mesh content on disk.

CLI (``zerograsp-library``, or ``python -m policy.data.library``)::

    zerograsp-library --out DIR [--num-objects 330] [--seed 0] [--families box,can] [--workers 2]
        [--no-decompose] [--preview FILE.png]
    zerograsp-library --summary    # only the graspability table (kept / rescaled / dropped)
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from zerograsp_env.cache import atomic_write_bytes, cache_dir, content_hash
from zerograsp_env.cli import add_config_arguments, command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.objects import ObjectAsset, ObjectLoadConfig, load_object_asset, make_object_asset
from zerograsp_env.parallel import map_tasks

from .shapes import FAMILIES, convex_pieces, generate_shape, shape_rgba

__all__ = ["SPLITS", "Graspability", "GraspabilityConfig", "LibraryCommand", "LibraryEntry", "LibraryConfig",
           "ObjectLibrary", "decompose_files", "graspability", "prepare_library", "main"]

SPLITS: tuple[str, ...] = ("train", "val", "test")
_STREAM_SHAPE, _STREAM_DENSITY = 0, 1  # independent random streams per object
_GRASPABILITY_VERSION = "graspability-v1"  # bump when graspability() changes: old cache entries unused


@dataclass(frozen=True)
class LibraryEntry:
    """One object of the library.

    Attributes:
        object_id: Stable id ``<family>_<index:04d>``, e.g. ``"bottle_0007"``.
        family: Shape family (one of :data:`policy.data.shapes.FAMILIES`).
        index: Index within the family.
        split: ``"train"``, ``"val"`` or ``"test"``.
        graspability: ``"kept"``, ``"rescaled"`` or ``"dropped"`` (see :func:`graspability`).
        scale: Uniform scale applied to the generated shape (1.0 unless rescaled).
    """

    object_id: str
    family: str
    index: int
    split: str
    graspability: str = "kept"
    scale: float = 1.0


@dataclass(frozen=True)
class GraspabilityConfig:
    """Thresholds of the graspability filter: top-down grasps of the Panda hand in a rest pose.

    Attributes:
        max_grasp_width_m: Widest footprint (minimum caliper width, [m]) a top-down grasp can
            close on: the hand's 0.08 m opening minus 1 cm for approach and pose errors.
        min_height_m: Lowest object (in its rest pose, [m]) the pads can grip. The pads are
            17.5 mm long and the fingertips stay a few mm above the table (the grasp metric's
            3 mm clearance), so an object of height h touches a pad over about h - 3 mm; 1 cm
            gives at least 7 mm (40 % of the pad) of contact.
        min_pose_probability: Stable rest poses at least this likely (trimesh's quasi-static
            drop probability) are considered; the most likely pose always is.
        min_scale: Smallest uniform scale a too-wide object may be shrunk by; below it, dropped.
        rescaled_width_fraction: A rescaled object's narrowest footprint becomes this fraction
            of ``max_grasp_width_m``.
    """

    max_grasp_width_m: float = 0.07
    min_height_m: float = 0.01
    min_pose_probability: float = 0.05
    min_scale: float = 0.6
    rescaled_width_fraction: float = 0.95

    def __post_init__(self) -> None:
        if not (self.max_grasp_width_m > 0 and self.min_height_m >= 0 and 0 <= self.min_pose_probability <= 1
                and 0 < self.min_scale <= 1 and 0 < self.rescaled_width_fraction <= 1):
            raise ZeroGraspError(
                "graspability needs max_grasp_width_m > 0, min_height_m >= 0, 0 <= min_pose_probability <= 1, "
                f"0 < min_scale <= 1 and 0 < rescaled_width_fraction <= 1, got {self}"
            )


@dataclass(frozen=True)
class Graspability:
    """The filter's verdict on one object (:func:`graspability`).

    Attributes:
        status: ``"kept"`` (graspable as generated), ``"rescaled"`` (graspable once scaled
            uniformly by ``scale``) or ``"dropped"``.
        scale: Uniform scale factor to apply (1.0 unless rescaled).
        min_width_m: Smallest top-down grasp width (minimum caliper width of the footprint)
            over the considered rest poses, before scaling [m].
        reason: One line on why, e.g. the deciding pose's width and height.
    """

    status: str
    scale: float
    min_width_m: float
    reason: str


def _min_caliper_width(points_xy: np.ndarray) -> float:
    """Minimum width of a 2D point set [m]: over the edges of its convex hull (rotating
    calipers: the narrowest strip has one side on a hull edge), the farthest hull point from
    the edge's line."""
    p = points_xy[ConvexHull(points_xy).vertices]
    edges = np.roll(p, -1, axis=0) - p
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1, keepdims=True)
    return float(np.abs(np.einsum("ek,epk->ep", normals, p[None] - p[:, None])).max(axis=1).min())


def graspability(mesh: trimesh.Trimesh, config: GraspabilityConfig = GraspabilityConfig()) -> Graspability:
    """Can the Panda hand grasp ``mesh`` top-down in one of its stable rest poses?

    The rest poses are those of the convex hull on a plane (``trimesh.poses.compute_stable_poses``
    with the mesh's centre of mass, deterministic: no sampling), with probability at least
    ``config.min_pose_probability`` (always the likeliest). In each pose the hull rests on
    z = 0; its footprint (vertices projected on the table) gives the grasp width, its minimum
    caliper width, and the pose its height. A pose is graspable if width <= ``max_grasp_width_m``
    and height >= ``min_height_m``. Not graspable in any pose: the shape is shrunk uniformly
    (the poses do not change) by ``f = rescaled_width_fraction * max_grasp_width_m / min width``
    if ``min_scale <= f < 1`` and some pose is graspable once scaled; else it is dropped.

    Args:
        mesh: Watertight surface in [m] (any frame).
        config: Thresholds.
    """
    hull = mesh.convex_hull
    center = mesh.center_mass if mesh.is_volume else hull.center_mass
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=center, sigma=0.0, n_samples=1, seed=0)
    considered = transforms[(probs >= config.min_pose_probability) | (np.arange(len(probs)) == 0)]
    v = np.einsum("pij,nj->pni", considered[:, :3, :3], hull.vertices)  # rotated hull, per pose
    heights = np.ptp(v[:, :, 2], axis=1)
    widths = np.array([_min_caliper_width(pose[:, :2]) for pose in v])
    w_min = float(widths.min())
    max_w, min_h = config.max_grasp_width_m, config.min_height_m
    ok = (widths <= max_w) & (heights >= min_h)
    if ok.any():
        i = int(np.flatnonzero(ok)[0])
        return Graspability("kept", 1.0, w_min, f"rest pose {i}: width {widths[i]:.4f} m, height {heights[i]:.4f} m")
    f = config.rescaled_width_fraction * max_w / w_min
    summary = f"narrowest of {len(widths)} rest poses {w_min:.4f} m wide; heights {np.round(heights, 4).tolist()} m"
    if f >= 1.0:
        return Graspability("dropped", 1.0, w_min, f"too low to grip in every pose narrow enough ({summary})")
    if f < config.min_scale:
        return Graspability("dropped", 1.0, w_min, f"would need scale {f:.3f} < min_scale ({summary})")
    if not ((f * widths <= max_w) & (f * heights >= min_h)).any():
        return Graspability("dropped", 1.0, w_min, f"too low to grip once scaled by {f:.3f} ({summary})")
    return Graspability("rescaled", float(f), w_min, f"scaled by {f:.3f} ({summary})")


def _cached_graspability(mesh: trimesh.Trimesh, config: GraspabilityConfig) -> Graspability:
    """:func:`graspability` through the content-hash cache: one small JSON per (mesh, config)."""
    key = content_hash(_GRASPABILITY_VERSION, trimesh.__version__, np.ascontiguousarray(mesh.vertices).tobytes(),
                       np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes(),
                       json.dumps(dataclasses.asdict(config), sort_keys=True))
    path = cache_dir("graspability") / f"{key}.json"
    try:
        return Graspability(**json.loads(path.read_bytes()))
    except (OSError, ValueError, TypeError):  # missing or unreadable: compute again
        verdict = graspability(mesh, config)
        atomic_write_bytes(path, json.dumps(dataclasses.asdict(verdict)).encode())
        return verdict


@dataclass(frozen=True)
class LibraryConfig:
    """Which objects the library holds.

    Attributes:
        num_objects: Number of objects, spread round-robin over ``families``.
        seed: Library seed; with the id it determines every object.
        split_fractions: (train, val, test) fractions, non-negative, summing to 1.
        density_range_kg_m3: (min, max) uniform density in [kg/m^3], drawn per object.
        families: Shape families to use, a subset of :data:`~policy.data.shapes.FAMILIES`.
        graspability: Thresholds of the graspability filter (rescale or drop objects the hand
            cannot grasp top-down); a dict (as in a saved config) is converted.
    """

    num_objects: int = 330
    seed: int = 0
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    density_range_kg_m3: tuple[float, float] = (300.0, 900.0)
    families: tuple[str, ...] = FAMILIES
    graspability: GraspabilityConfig = field(default_factory=GraspabilityConfig)

    def __post_init__(self) -> None:
        if isinstance(self.graspability, dict):  # read back from JSON (dataclasses.asdict)
            object.__setattr__(self, "graspability", GraspabilityConfig(**self.graspability))
        unknown = [f for f in self.families if f not in FAMILIES]
        if unknown or not self.families or len(set(self.families)) != len(self.families):
            raise ZeroGraspError(
                f"families must be distinct names from {list(FAMILIES)}, got {list(self.families)}"
            )
        if self.num_objects < 1:
            raise ZeroGraspError(f"num_objects must be >= 1, got {self.num_objects}")
        fractions = np.asarray(self.split_fractions, dtype=np.float64)
        if fractions.shape != (3,) or np.any(fractions < 0) or not np.isclose(fractions.sum(), 1.0):
            raise ZeroGraspError(
                f"split_fractions must be 3 non-negative numbers (train, val, test) summing to 1, "
                f"got {self.split_fractions}"
            )
        lo, hi = self.density_range_kg_m3
        if not 0.0 < lo <= hi:
            raise ZeroGraspError(f"density_range_kg_m3 must satisfy 0 < min <= max, got {(lo, hi)}")


class ObjectLibrary:
    """The objects of a :class:`LibraryConfig`, generated on demand (and cached per instance).

    The graspability filter runs lazily, per object, the first time its mesh, entry or status
    is asked for (:meth:`ids` of a split evaluates that split's objects); verdicts are cached in
    memory and on disk (``cache_dir("graspability")``, keyed by mesh content and thresholds).

    Args:
        config: Size, seed, splits, densities and graspability thresholds of the library.
    """

    def __init__(self, config: LibraryConfig = LibraryConfig()) -> None:
        self.config = config
        n_fam = len(config.families)
        members: dict[str, list[str]] = {f: [] for f in config.families}
        for i in range(config.num_objects):
            family = config.families[i % n_fam]
            members[family].append(f"{family}_{i // n_fam:04d}")
        split_of: dict[str, str] = {}
        for family, ids in members.items():
            ranked = sorted(ids, key=lambda oid: hashlib.sha256(f"{config.seed}:{oid}".encode()).hexdigest())
            n_train, n_val, n_test = _split_counts(len(ranked), config.split_fractions)
            for rank, oid in enumerate(ranked):
                split_of[oid] = "test" if rank < n_test else "val" if rank < n_test + n_val else "train"
        self._entries = [  # identity only; graspability / scale are filled in by entry()
            LibraryEntry(object_id=oid, family=oid.rsplit("_", 1)[0], index=int(oid.rsplit("_", 1)[1]),
                         split=split_of[oid])
            for oid in (f"{config.families[i % n_fam]}_{i // n_fam:04d}" for i in range(config.num_objects))
        ]
        self._by_id = {e.object_id: e for e in self._entries}
        self._meshes: dict[str, tuple[trimesh.Trimesh, np.ndarray]] = {}  # as served: rescaled
        self._graspability: dict[str, Graspability] = {}

    @property
    def entries(self) -> list[LibraryEntry]:
        """All entries (dropped ones included), in id order (round-robin over families); this
        evaluates the graspability of every object."""
        return [self.entry(e.object_id) for e in self._entries]

    def ids(self, split: str | None = None) -> list[str]:
        """Object ids of one split, or of all objects with ``split=None``; dropped objects
        (:func:`graspability`) are left out, so this evaluates the filter for those objects.

        Raises:
            ZeroGraspError: Unknown split; the message lists the valid ones.
        """
        if split is not None and split not in SPLITS:
            raise ZeroGraspError(f"unknown split {split!r}; available: {list(SPLITS)}")
        return [e.object_id for e in self._entries
                if (split is None or e.split == split) and self.graspability(e.object_id).status != "dropped"]

    def entry(self, object_id: str) -> LibraryEntry:
        """The entry of ``object_id``, with its graspability status and scale (dropped ids too).

        Raises:
            ZeroGraspError: The id is not in this library (the message names it).
        """
        verdict = self.graspability(object_id)
        return dataclasses.replace(self._by_id[object_id], graspability=verdict.status, scale=verdict.scale)

    def graspability(self, object_id: str) -> Graspability:
        """The graspability verdict of ``object_id`` (:func:`graspability` of the generated,
        unscaled shape under ``config.graspability``).

        Raises:
            ZeroGraspError: The id is not in this library.
        """
        if object_id not in self._graspability:
            self.mesh(object_id)  # computes it
        return self._graspability[object_id]

    def graspability_summary(self) -> dict[str, dict[str, int]]:
        """``{family: {"kept": n, "rescaled": n, "dropped": n}}`` over all objects, in family order."""
        summary = {f: {"kept": 0, "rescaled": 0, "dropped": 0} for f in self.config.families}
        for e in self._entries:
            summary[e.family][self.graspability(e.object_id).status] += 1
        return summary

    def mesh(self, object_id: str) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Surface and colour of an object; the same id always gives the same mesh.

        A rescaled object (:meth:`graspability`) is scaled uniformly about its base centre and
        rounded to micrometres again; a dropped one is returned as generated.

        Returns:
            A fresh copy of the watertight surface in [m] (z-up, base at z = 0, centred in x/y)
            and its rgba of shape (4,) float64 in [0, 1].
        """
        if object_id not in self._meshes:
            entry = self._lookup(object_id)
            mesh = generate_shape(entry.family, self._rng(object_id, _STREAM_SHAPE))
            verdict = self._graspability[object_id] = _cached_graspability(mesh, self.config.graspability)
            if verdict.status == "rescaled":  # base centre at the origin: the base stays at z = 0
                mesh.vertices = np.round(mesh.vertices * verdict.scale, 6) + 0.0
                if mesh.metadata.get("convex_pieces"):
                    mesh.metadata["convex_pieces"] = tuple(np.round(q * verdict.scale, 6) + 0.0
                                                           for q in mesh.metadata["convex_pieces"])
            self._meshes[object_id] = (mesh, shape_rgba(mesh))
        mesh, rgba = self._meshes[object_id]
        return mesh.copy(), rgba.copy()

    def density_kg_m3(self, object_id: str) -> float:
        """The object's uniform density in [kg/m^3], drawn from ``config.density_range_kg_m3``."""
        self._lookup(object_id)
        return float(self._rng(object_id, _STREAM_DENSITY).uniform(*self.config.density_range_kg_m3))

    def asset(self, object_id: str, load_config: ObjectLoadConfig | None = None) -> ObjectAsset:
        """The object ready for the scene (mass properties; the convex pieces its family builds it
        from, else CoACD hulls from the cache), rescaled as :meth:`mesh`.

        Args:
            object_id: Library id; it becomes the asset's name.
            load_config: Decomposition settings (default :class:`ObjectLoadConfig`); its density
                is replaced by the object's own (:meth:`density_kg_m3`), its scale is unused.
        """
        mesh, rgba = self.mesh(object_id)
        config = dataclasses.replace(
            load_config or ObjectLoadConfig(), density_kg_m3=self.density_kg_m3(object_id)
        )
        return make_object_asset(mesh, name=object_id, source=f"library:{object_id}", config=config, rgba=rgba,
                                 collision_mesh=convex_pieces(mesh))

    def export(self, out_dir: str | Path, split: str | None = None) -> list[Path]:
        """Write the objects of one split (or all) as metric OBJ + MTL files; dropped objects are
        skipped.

        Files go to ``<out_dir>/<split>/<object_id>.obj`` (and ``.mtl``, the colour as ``Kd``, and
        for a family built from convex pieces ``<object_id>_collision.obj``, which the env uses
        instead of a CoACD decomposition);
        ``<out_dir>/library.json`` lists every object (id, family, index, split, graspability,
        scale, density, rgba, file; ``file`` is None for a dropped one) and the config. Vertices
        are written with 6 decimals, which is exact: shapes are rounded to micrometres, so a file
        reads back into the same mesh (and CoACD cache entry).

        Returns:
            The OBJ paths written, in id order.
        """
        out = Path(out_dir)
        paths = []
        for object_id in self.ids(split):
            mesh, rgba = self.mesh(object_id)
            path = _write_obj(out / self._by_id[object_id].split / f"{object_id}.obj", mesh, rgba, object_id)
            collision = convex_pieces(mesh)
            if collision is not None:
                _write_obj(path.with_name(f"{object_id}_collision.obj"), collision, rgba, f"{object_id}_collision")
            paths.append(path)
        objects = [
            {
                **dataclasses.asdict(e),
                # written only if its split was exported
                "file": None if e.graspability == "dropped" else f"{e.split}/{e.object_id}.obj",
                "density_kg_m3": round(self.density_kg_m3(e.object_id), 3),
                "rgba": [float(c) for c in self.mesh(e.object_id)[1]],
            }
            for e in self.entries
        ]
        index = {
            "format": "zerograsp-object-library-v1",
            "config": dataclasses.asdict(self.config),
            "families": list(self.config.families),
            "splits": {s: self.ids(s) for s in SPLITS},
            "objects": objects,
        }
        atomic_write_bytes(out / "library.json", json.dumps(index, indent=1).encode())
        return paths

    def _lookup(self, object_id: str) -> LibraryEntry:
        """The identity entry (no graspability evaluated); unknown ids raise ZeroGraspError."""
        try:
            return self._by_id[object_id]
        except KeyError:
            examples = [e.object_id for e in self._entries[:3]]
            raise ZeroGraspError(
                f"unknown object id {object_id!r}: this library has {len(self._entries)} objects "
                f"'<family>_<index:04d>' with families {list(self.config.families)} "
                f"(e.g. {examples})"
            ) from None

    def _rng(self, object_id: str, stream: int) -> np.random.Generator:
        digest = int.from_bytes(hashlib.sha256(object_id.encode()).digest()[:16], "little")
        return np.random.default_rng(np.random.SeedSequence([self.config.seed, digest], spawn_key=(stream,)))


def _split_counts(n: int, fractions: tuple[float, float, float]) -> tuple[int, int, int]:
    """(train, val, test) counts for ``n`` objects; every split with a positive fraction gets at
    least one object while that leaves one for train."""
    f_train, f_val, f_test = fractions
    n_val = int(round(n * f_val))
    n_test = int(round(n * f_test))
    if f_val > 0 and n_val == 0 and n >= 2:
        n_val = 1
    if f_test > 0 and n_test == 0 and n - n_val >= 2:
        n_test = 1
    if f_train > 0:  # keep at least one for train
        while n_val + n_test >= n and (n_val or n_test):
            if n_val >= n_test:
                n_val -= 1
            else:
                n_test -= 1
    n_test = min(n_test, n - n_val)
    return n - n_val - n_test, n_val, n_test


def _write_obj(path: Path, mesh: trimesh.Trimesh, rgba: np.ndarray, name: str) -> Path:
    r, g, b, a = (float(c) for c in rgba)
    atomic_write_bytes(
        path.with_suffix(".mtl"),
        f"newmtl {name}\nKa 0 0 0\nKd {r:.4f} {g:.4f} {b:.4f}\nKs 0 0 0\nd {a:.4f}\nillum 1\n".encode(),
    )
    lines = [f"# ZeroGrasp-Sim object library: {name}, metres, z-up", f"mtllib {path.with_suffix('.mtl').name}",
             f"o {name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.vertices)]
    lines.append(f"usemtl {name}")
    lines += [f"f {i + 1} {j + 1} {k + 1}" for i, j, k in np.asarray(mesh.faces)]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path


# --------------------------------------------------------------------------------------------
# Preparing a library: export + all convex decompositions


def _init_worker() -> None:
    """Initializer of a decomposition worker process: one core per worker."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _decompose_one(path: str, object_id: str, load_config: ObjectLoadConfig) -> tuple[str, int, float, str | None]:
    """Load one exported file as the env would (fills the CoACD cache): (id, hulls, s, error).

    A module-level task for :func:`zerograsp_env.parallel.run_tasks` (with :func:`_init_worker`
    as the initializer of worker processes), also used by the evaluation's library preparation
    (:mod:`zerograsp_env.evaluation`).
    """
    t0 = time.perf_counter()
    try:
        asset = load_object_asset(path, load_config, name=object_id)
    except ZeroGraspError as exc:
        return object_id, 0, time.perf_counter() - t0, str(exc)
    return object_id, len(asset.hulls_m), time.perf_counter() - t0, None


def decompose_files(jobs: list[tuple[str, str, ObjectLoadConfig]], workers: int = 2, progress: bool = True,
                    desc: str = "CoACD") -> list[tuple[str, int, float, str | None]]:
    """:func:`_decompose_one` for every ``(path, object_id, load_config)`` in ``workers``
    spawned processes (inline with ``workers <= 1``), with a progress bar.

    Returns:
        The results in the order of ``jobs``.
    """
    initializer = _init_worker if workers > 1 else None  # inline runs leave this process's settings alone
    return map_tasks(_decompose_one, jobs, workers=workers, backend="local", desc=desc, progress=progress,
                     initializer=initializer, unit="obj")


def prepare_library(
    out_dir: str | Path,
    config: LibraryConfig = LibraryConfig(),
    workers: int = 2,
    progress: bool = True,
    load_config: ObjectLoadConfig | None = None,
) -> dict:
    """Export every object that is not dropped and compute every CoACD decomposition (warming
    the cache).

    Decompositions run in ``workers`` spawned processes (inline with ``workers <= 1``), on the
    exported files exactly as the env loads them, so its later loads are cache hits.

    Args:
        out_dir: Output folder (see :meth:`ObjectLibrary.export`).
        config: The library.
        workers: Number of worker processes.
        progress: Show a tqdm progress bar.
        load_config: Decomposition settings the env will use; default ``ObjectLoadConfig()``
            (``scale="keep"``). Densities are the objects' own.

    Returns:
        Stats (also written to ``<out_dir>/prepare_stats.json``): ``objects_per_family`` and
        ``objects_per_split`` (exported objects), ``graspability_per_family``
        (:meth:`ObjectLibrary.graspability_summary`), ``hulls_per_object`` {id: n}, ``hulls_median``, ``hulls_max``,
        ``seconds_per_object`` {id: s}, ``decompose_seconds_per_family`` (summed worker time),
        ``decompose_seconds_total``, ``export_seconds``, ``wall_seconds`` and ``failures``
        {id: message}.
    """
    t_start = time.perf_counter()
    library = ObjectLibrary(config)
    paths = library.export(out_dir)
    t_export = time.perf_counter() - t_start
    base = load_config or ObjectLoadConfig()
    jobs = [
        (str(p), p.stem, dataclasses.replace(base, scale="keep", density_kg_m3=library.density_kg_m3(p.stem)))
        for p in paths
    ]
    results = decompose_files(jobs, workers, progress)
    results.sort()
    family_of = {oid: library.entry(oid).family for oid in library.ids()}
    hulls = {oid: n for oid, n, _, err in results if err is None}
    seconds = {oid: round(s, 3) for oid, _, s, _ in results}
    per_family_s: dict[str, float] = {f: 0.0 for f in config.families}
    for oid, s in seconds.items():
        per_family_s[family_of[oid]] += s
    stats = {
        "num_objects": config.num_objects,
        "objects_per_family": {f: sum(1 for fam in family_of.values() if fam == f) for f in config.families},
        "graspability_per_family": library.graspability_summary(),
        "objects_per_split": {s: len(library.ids(s)) for s in SPLITS},
        "hulls_per_object": hulls,
        "hulls_median": float(statistics.median(hulls.values())) if hulls else 0.0,
        "hulls_max": max(hulls.values(), default=0),
        "seconds_per_object": seconds,
        "decompose_seconds_per_family": {f: round(s, 2) for f, s in per_family_s.items()},
        "decompose_seconds_total": round(sum(seconds.values()), 2),
        "export_seconds": round(t_export, 2),
        "wall_seconds": round(time.perf_counter() - t_start, 2),
        "failures": {oid: err for oid, _, _, err in results if err is not None},
    }
    atomic_write_bytes(Path(out_dir) / "prepare_stats.json", json.dumps(stats, indent=1).encode())
    return stats


def render_preview(library: ObjectLibrary, object_ids: list[str], path: str | Path, cols: int = 6) -> Path:
    """Render objects on a grid (MuJoCo offscreen, needs ``MUJOCO_GL``) to a PNG at ``path``."""
    import mujoco
    from PIL import Image

    spacing, width, height = 0.26, 1500, 1000
    rows = -(-len(object_ids) // cols)
    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = width, height
    spec.visual.headlight.ambient = [0.35] * 3
    spec.visual.headlight.diffuse = [0.5] * 3
    world = spec.worldbody
    world.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.01], rgba=[0.85, 0.85, 0.85, 1])
    world.add_light(pos=[0, -1, 3], dir=[0, 0.3, -1], diffuse=[0.6] * 3, castshadow=True)
    for i, object_id in enumerate(object_ids):
        mesh, rgba = library.mesh(object_id)
        spec.add_mesh(name=object_id, uservert=mesh.vertices.astype(np.float32).ravel().tolist(),
                      userface=mesh.faces.astype(np.int32).ravel().tolist())
        row, col = divmod(i, cols)
        pos = [(col - (cols - 1) / 2) * spacing, ((rows - 1) / 2 - row) * spacing, 0.0]
        world.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=object_id, pos=pos, rgba=rgba.tolist())
    # Camera 40 deg below the horizontal-ish (view axis (0, 0.64, -0.77)), fovy 40 deg at a 3:2
    # aspect (horizontal half-angle 28.6 deg): far enough to see the whole grid plus a margin.
    half_w, half_d = 0.5 * cols * spacing + 0.1, 0.5 * rows * spacing + 0.1
    distance = 1.1 * max(half_w / np.tan(np.radians(28.6)), half_d / np.tan(np.radians(20.0)) * 0.8)
    world.add_camera(name="top", pos=[0, -0.64 * distance, 0.77 * distance], xyaxes=[1, 0, 0, 0, 0.77, 0.64], fovy=40)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera="top")
        image = renderer.render()
    path = Path(path)
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format=Image.registered_extensions().get(path.suffix.lower(), "PNG"))
    atomic_write_bytes(path, buf.getvalue())
    return path


@dataclass(frozen=True)
class LibraryCommand:
    """What ``zerograsp-library`` does with the library of :class:`LibraryConfig`.

    Attributes:
        out: Output folder (required unless --summary): <out>/<split>/<id>.obj, library.json,
            prepare_stats.json.
        workers: CoACD worker processes.
        decompose: Compute every CoACD decomposition (fills the cache the env reads); with
            --no-decompose only the files are exported.
        preview: Also render the first 24 objects (2 or 3 per family, dropped ones left out)
            to this PNG.
        summary: Only print the graspability table (kept / rescaled / dropped per family);
            needs no --out.
    """

    out: str | None = None
    workers: int = 2
    decompose: bool = True
    preview: str | None = None
    summary: bool = False

    def __post_init__(self) -> None:
        if not self.out and not self.summary:
            raise ZeroGraspError("--out DIR is required (the output folder)")
        if self.workers < 1:
            raise ZeroGraspError(f"--workers must be >= 1, got {self.workers}")


def build_parser():
    """The ``zerograsp-library`` parser: :class:`LibraryConfig` and :class:`LibraryCommand` options."""
    parser = config_parser(LibraryConfig, prog="zerograsp-library", description=__doc__.split("\n\n")[0])
    add_config_arguments(parser, LibraryCommand)
    return parser


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-library --out DIR [--num-objects 330] [--seed 0] [--workers 2]`` or
    ``zerograsp-library --summary``."""
    args = build_parser().parse_args(argv)
    config = config_from_args(LibraryConfig, args)
    run = config_from_args(LibraryCommand, args)
    library = ObjectLibrary(config)
    if run.summary:
        _print_graspability(library)
        return 0
    if run.preview:
        os.environ.setdefault("MUJOCO_GL", "egl")
        first = [e.object_id for e in library._entries[:24]]  # only these are evaluated
        ids = [oid for oid in first if library.graspability(oid).status != "dropped"]
        ids = sorted(ids, key=lambda oid: config.families.index(library.entry(oid).family))
        print(f"preview: {render_preview(library, ids, run.preview)}")
    if not run.decompose:
        paths = library.export(run.out)
        print(f"exported {len(paths)} objects to {run.out}")
        _print_graspability(library)
        return 0
    stats = prepare_library(run.out, config, workers=run.workers)
    hulls = list(stats["hulls_per_object"].values())
    print(f"objects per family: {stats['objects_per_family']}")
    print(f"objects per split:  {stats['objects_per_split']}")
    print(f"hulls per object: median {stats['hulls_median']:g}, max {stats['hulls_max']}, "
          f"mean {np.mean(hulls) if hulls else 0:.1f}")
    print("decomposition seconds per family (summed over workers):")
    for family, s in stats["decompose_seconds_per_family"].items():
        n = stats["objects_per_family"][family]
        print(f"  {family:13s} {s:8.1f} s  ({s / max(n, 1):.1f} s/object)")
    print(f"total {stats['decompose_seconds_total']:.1f} s of worker time, wall {stats['wall_seconds']:.1f} s")
    _print_graspability(library)
    if stats["failures"]:
        print(f"FAILED ({len(stats['failures'])}): {stats['failures']}")
    return 0


def _print_graspability(library: ObjectLibrary) -> None:
    """Print :meth:`ObjectLibrary.graspability_summary` as a table with a total row."""
    summary = library.graspability_summary()
    print(f"graspability ({library.config.num_objects} objects):")
    print(f"  {'family':13s} {'kept':>5s} {'rescaled':>9s} {'dropped':>8s}")
    for family, counts in [*summary.items(), ("total", {k: sum(c[k] for c in summary.values())
                                                         for k in ("kept", "rescaled", "dropped")})]:
        print(f"  {family:13s} {counts['kept']:5d} {counts['rescaled']:9d} {counts['dropped']:8d}")


if __name__ == "__main__":
    raise SystemExit(main())
