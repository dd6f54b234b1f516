"""Exact convex pieces of solids built from primitives: boxes, solids of revolution, rings, tubes.

A shape whose convex decomposition is known from its construction gives its collision geometry
as point sets whose convex hulls together cover the solid, instead of a CoACD run
(:mod:`zerograsp_env.convex_decomposition`): the built-in objects
(:mod:`zerograsp_env.builtin_objects`) and the procedural library's mugs, bottles and
composites (:mod:`policy.data.shapes`). Neighbouring pieces share no vertex: the collision mesh
(:func:`pieces_mesh`) is split back into its pieces by connectivity when it is loaded. Points in
metres, in the shape's frame; every piece is a (K, 3) float64 array.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh

from .convex_decomposition import MAX_HULL_VERTICES

__all__ = ["PIECE_OVERLAP_RAD", "PIECE_SAGITTA_M", "box_piece", "disc_piece", "pieces_mesh", "revolved_pieces",
           "sector_pieces", "tube_pieces"]

#: Largest depth [m] by which a piece's flat chord may cut into a cavity (or off a curved outer
#: wall): it sets the number of wall sectors of revolved pieces. About the 3 mm that CoACD's
#: concavity bound allows (``ObjectLoadConfig.coacd_max_concavity_m``), halved.
PIECE_SAGITTA_M = 0.0015
#: Angle [rad] by which neighbouring pieces overlap: they share no vertex (a shared vertex
#: would join them into one non-convex body when the collision mesh is read back).
PIECE_OVERLAP_RAD = 0.01


def sector_pieces(section_rz_m: np.ndarray, outer: np.ndarray, inner_radius_m: float) -> list[np.ndarray]:
    """Convex pieces of a convex (r, z) cross-section revolved about z, off the axis.

    The ring is cut into the fewest equal sectors whose flat inner chords cut at most
    :data:`PIECE_SAGITTA_M` into the hole (its largest radius ``inner_radius_m``); each piece is the point
    set of the section's corners at the sector's two edge angles, the ``outer`` corners (bool
    mask) also at its middle angle, so the outer wall loses a quarter of that sagitta.
    """
    k = max(6, int(np.ceil(np.pi / np.arccos(1.0 - min(PIECE_SAGITTA_M / inner_radius_m, 1.0)))))
    edges = np.linspace(0.0, 2.0 * np.pi, k + 1)

    def at(rows: np.ndarray, a: float) -> np.ndarray:
        return np.stack([rows[:, 0] * np.cos(a), rows[:, 0] * np.sin(a), rows[:, 1]], axis=1)

    return [np.concatenate([at(section_rz_m, a0 - PIECE_OVERLAP_RAD), at(section_rz_m[outer], 0.5 * (a0 + a1)),
                            at(section_rz_m, a1 + PIECE_OVERLAP_RAD)])
            for a0, a1 in zip(edges[:-1], edges[1:])]


def _rings(rings_rz_m, angles_rad: np.ndarray) -> np.ndarray:
    """The points of circles about z, one of radius r at height z per (r, z), at ``angles_rad``."""
    a = angles_rad
    return np.concatenate([np.stack([r * np.cos(a), r * np.sin(a), np.full_like(a, z)], axis=1) for r, z in rings_rz_m])


def disc_piece(rings_rz_m: Sequence[tuple[float, float]], sections: int) -> np.ndarray:
    """Points of a revolved solid around the axis (convex: radii concave in z): circles of the
    given (r, z), ``sections`` points each."""
    # turned by half the overlap: no vertex shared with sector pieces
    return _rings(rings_rz_m, np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False) + 0.5 * PIECE_OVERLAP_RAD)


def tube_pieces(path_m: np.ndarray, radius_m: float, segments: int, sections: int = 10) -> list[np.ndarray]:
    """Convex pieces of a tube of circular cross-section along a polyline (N, 3) [m]: the
    circles (``sections`` points, perpendicular to the local tangent) of ``segments`` runs of
    consecutive path points; a run starts a hair (0.1 mm along the path) behind where the
    previous one ends, so that they overlap without sharing a vertex."""
    path = np.asarray(path_m, dtype=np.float64)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    cuts = np.linspace(0, len(path) - 1, segments + 1).round().astype(int)
    phi = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    pieces = []
    for j, (i0, i1) in enumerate(zip(cuts[:-1], cuts[1:])):
        rings = []
        for i in range(i0, i1 + 1):
            n = np.cross(tangent[i], [0.0, 1.0, 0.0])  # any unit vector across the tangent will do
            if np.linalg.norm(n) < 1e-6:
                n = np.cross(tangent[i], [1.0, 0.0, 0.0])
            n /= np.linalg.norm(n)
            b = np.cross(tangent[i], n)
            centre = path[i] - (1e-4 * tangent[i] if i == i0 and j > 0 else 0.0)
            rings.append(centre + radius_m * (np.cos(phi)[:, None] * n + np.sin(phi)[:, None] * b))
        pieces.append(np.concatenate(rings))
    return pieces


def revolved_pieces(profile_rz_m: Sequence[tuple[float, float]] | np.ndarray, sections: int) -> list[np.ndarray]:
    """Convex pieces of the solid ``trimesh.creation.revolve`` makes from an (r, z) profile whose
    z never decreases, with ``sections`` sections.

    The profile is cut into the longest runs along which r is a concave function of z (each run
    revolved is convex, so its piece's hull is exactly that part of the solid); radial steps
    (equal z) end a run, and so does the hull vertex cap (:data:`MAX_HULL_VERTICES`). Each piece
    is its run's rings of ``sections`` points at the revolve's angles, every other piece turned
    by :data:`PIECE_OVERLAP_RAD` so that neighbours share no vertex."""
    p = np.asarray(profile_rz_m, dtype=np.float64)
    assert np.all(np.diff(p[:, 1]) >= 0.0), "the profile's z must not decrease"
    runs: list[list[int]] = []
    for i in range(len(p) - 1):
        if p[i + 1, 1] == p[i, 1]:
            continue  # a radial step: the faces of the pieces beside it close it
        run = runs[-1] if runs and runs[-1][-1] == i else None
        if run is not None and (len(run) + 1) * sections > MAX_HULL_VERTICES:
            run = None  # a hull's vertices are capped: a longer run would be thinned out
        if run is not None and len(run) >= 2:
            (r0, z0), (r1, z1), (r2, z2) = p[run[-2]], p[i], p[i + 1]
            # concave r(z): the slope may only fall (cross product of the two steps <= 0)
            if (z1 - z0) * (r2 - r1) - (r1 - r0) * (z2 - z1) > 1e-12:
                run = None
        if run is None:
            runs.append([i, i + 1])
        else:
            run.append(i + 1)
    angles = 2.0 * np.pi * np.arange(sections) / sections
    return [_rings(p[run], angles + (k % 2) * PIECE_OVERLAP_RAD) for k, run in enumerate(runs)]


def box_piece(x0: float, y0: float, x1: float, y1: float, z0: float, z1: float) -> np.ndarray:
    """The (8, 3) corners of the axis-aligned box [x0, x1] x [y0, y1] x [z0, z1] [m]."""
    return np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], dtype=np.float64)


def pieces_mesh(pieces: Sequence[np.ndarray]) -> trimesh.Trimesh:
    """One collision mesh of the pieces' convex hulls (their frame and units)."""
    return trimesh.util.concatenate([trimesh.convex.convex_hull(np.asarray(p, dtype=np.float64)) for p in pieces])
