"""Mesh repair, watertightness and mass properties, all done by trimesh.

:func:`repair_mesh` merges vertices (UV seams), drops degenerate and duplicate faces, makes the
winding consistent, closes holes with triangle fans and turns every closed body outward. The
graph work (winding traversal, hole loops) is trimesh's and needs networkx.

:func:`mass_properties` integrates a uniform density over the closed mesh. If a mesh is still
open after repair, its mass, centre of mass and inertia come from its convex hull, which
over-estimates the mass of non-convex shapes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import QhullError

from .errors import MeshLoadError

__all__ = ["MassProperties", "repair_mesh", "convex_hull_or_none", "mass_properties"]

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body properties of a solid of uniform density.

    Attributes:
        mass_kg: Mass in [kg].
        center_of_mass_m: Centre of mass of shape (3,) in [m], mesh frame.
        inertia_kg_m2: Symmetric positive definite inertia tensor of shape (3, 3) in [kg m^2]
            about the centre of mass, mesh axes.
        from_convex_hull: True if the mesh was open and its convex hull was integrated instead.
    """

    mass_kg: float
    center_of_mass_m: np.ndarray
    inertia_kg_m2: np.ndarray
    from_convex_hull: bool


def repair_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Repair ``mesh`` in place and return it.

    Merges vertices, drops degenerate and duplicate faces and unused vertices, makes the winding
    consistent (``trimesh.repair.fix_winding``), closes every boundary loop with a triangle fan
    (``trimesh.repair.fill_holes(use_fan=True)``: exact for convex planar holes, a fair guess for
    small others) and turns each closed body outward (``trimesh.repair.fix_normals``).
    Non-orientable meshes (Moebius) keep some inconsistency and stay open.

    Args:
        mesh: Surface without visuals (so UV seams do not keep vertices apart); modified.

    Returns:
        ``mesh``; it may have no faces left if all were degenerate.
    """
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        return mesh
    trimesh.repair.fix_winding(mesh)  # first: the fans take their winding from the boundary
    trimesh.repair.fill_holes(mesh, use_fan=True)
    trimesh.repair.fix_normals(mesh, multibody=True)  # winds the fans in, flips inverted bodies
    return mesh


def convex_hull_or_none(points: np.ndarray) -> trimesh.Trimesh | None:
    """Convex hull (``trimesh.convex.convex_hull``) as a closed, outward-facing mesh, or None if
    the points are too few, coincident or flat (no volume)."""
    try:
        with np.errstate(divide="ignore", invalid="ignore"):  # flat: zero-volume centre of mass
            hull = trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))
    except (QhullError, ValueError):
        return None
    return hull if len(hull.faces) >= 4 and hull.volume > 0.0 else None


def mass_properties(mesh: trimesh.Trimesh, density_kg_m3: float, source: str) -> MassProperties:
    """Mass, centre of mass and inertia of a repaired mesh filled with a uniform density.

    Args:
        mesh: Repaired surface (:func:`repair_mesh`) in [m]; not modified.
        density_kg_m3: Density in [kg/m^3].
        source: Where the mesh came from, for error messages.

    Raises:
        MeshLoadError: The mesh is flat or a line (zero volume), or its mass properties are not
            physical (e.g. inside out or self-intersecting); the message names ``source``.
    """
    hull = convex_hull_or_none(mesh.vertices)
    extent = float(np.max(mesh.extents))
    if hull is None or hull.volume <= 1e-6 * extent**3:
        raise MeshLoadError(f"mesh {source!r} is degenerate: zero volume (flat or a line)")
    from_hull = not (mesh.is_watertight and mesh.volume > 0.0)
    if from_hull:
        _log.info("mesh %s is not watertight; mass and inertia from its convex hull", source)
    body = hull if from_hull else mesh
    solid = trimesh.Trimesh(body.vertices, body.faces, process=False)  # own density, own cache
    solid.density = float(density_kg_m3)
    mp = solid.mass_properties
    inertia = np.asarray(mp.inertia, dtype=np.float64)
    inertia = 0.5 * (inertia + inertia.T)
    mass = float(mp.mass)
    if not (mass > 0.0 and np.all(np.linalg.eigvalsh(inertia) > 0.0)):
        raise MeshLoadError(
            f"mesh {source!r} has no usable mass properties (mass {mass:.3g} kg, inertia "
            f"eigenvalues {np.linalg.eigvalsh(inertia)}); is it inside out or self-intersecting?"
        )
    return MassProperties(
        mass_kg=mass,
        center_of_mass_m=np.asarray(mp.center_mass, dtype=np.float64),
        inertia_kg_m2=inertia,
        from_convex_hull=from_hull,
    )
