"""A small built-in object set that ships as code: no files, metric sizes, Panda-graspable.

Every object fits the Panda's 0.08 m finger opening along at least one axis. Sizes are in metres
(like YCB, i.e. ``scale="keep"``); densities of 400-900 kg/m^3 give masses of about 50-200 g.
The shapes are low-poly (24-section cylinders, 2x subdivided spheres). The non-convex ones (L, T,
U blocks, ring, cup, dumbbell) bring the convex pieces they are built from
(:mod:`zerograsp_env.convex_pieces`: boxes, the ring and the cup's wall in sectors, the
dumbbell's profile in convex runs) as their collision geometry, so no CoACD runs for them; the
convex ones are their own hull.
Shapes are built from :mod:`trimesh.creation` primitives, prisms (shapely polygons extruded by
``extrude_polygon``, triangulated by mapbox-earcut) and solids of revolution (``revolve``), each
a single closed surface.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely.geometry
import trimesh

from .convex_pieces import box_piece, disc_piece, pieces_mesh, revolved_pieces, sector_pieces
from .errors import ZeroGraspError
from .objects import ObjectAsset, ObjectLoadConfig, make_object_asset

__all__ = ["builtin_object_names", "builtin_object_asset", "builtin_object_assets"]

_CYLINDER_SECTIONS = 24
_REVOLVE_SECTIONS = 24


@dataclass(frozen=True)
class _Spec:
    make: Callable[[], trimesh.Trimesh]  # surface in [m]
    density_kg_m3: float
    rgb: tuple[float, float, float]
    pieces: Callable[[], list[np.ndarray]] | None = None  # convex pieces in the surface's frame [m]


def _prism(polygon_xy_m: Sequence[tuple[float, float]], height_m: float) -> trimesh.Trimesh:
    """Extrude a simple polygon (x, y in [m]) along +z by ``height_m``; closed surface."""
    return trimesh.creation.extrude_polygon(shapely.geometry.Polygon(polygon_xy_m), height_m)


def _revolved(profile_rz_m: Sequence[tuple[float, float]]) -> trimesh.Trimesh:
    """Revolve an (r, z) profile in [m] about z; the profile starts and ends on the axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz_m, float), sections=_REVOLVE_SECTIONS)
    if mesh.volume < 0.0:  # the profile's direction decides the winding
        mesh.invert()
    return mesh


#: Cup: outer radius 32 mm, height 80 mm, 6 mm wall, 8 mm bottom: graspable across the rim wall.
_CUP_R, _CUP_H, _CUP_WALL, _CUP_BOTTOM = 0.032, 0.080, 0.006, 0.008


def _cup() -> trimesh.Trimesh:
    r, h, wall, bottom = _CUP_R, _CUP_H, _CUP_WALL, _CUP_BOTTOM
    return _revolved([(0.0, 0.0), (r, 0.0), (r, h), (r - wall, h), (r - wall, bottom), (0.0, bottom)])


def _cup_pieces() -> list[np.ndarray]:
    """The floor (a disc) and the wall in sectors."""
    r, h, wall, bottom = _CUP_R, _CUP_H, _CUP_WALL, _CUP_BOTTOM
    wall_rz = np.array([(r, bottom), (r, h), (r - wall, h), (r - wall, bottom)])
    return [disc_piece([(r, 0.0), (r, bottom)], _REVOLVE_SECTIONS),
            *sector_pieces(wall_rz, np.array([True, True, False, False]), r - wall)]


def _dumbbell_profile() -> list[tuple[float, float]]:
    # Two balls of radius 21 mm whose centres are 90 mm apart, joined by a bar of radius 9 mm.
    r_ball, r_bar, z_centre, n_arc = 0.021, 0.009, 0.045, 8
    phi_end = np.pi - np.arcsin(r_bar / r_ball)  # polar angle where the ball meets the bar
    top = [(r_ball * np.sin(a), z_centre + r_ball * np.cos(a)) for a in np.linspace(0, phi_end, n_arc)]
    profile = top + [(r, -z) for r, z in reversed(top)]
    profile[0] = (0.0, profile[0][1])
    profile[-1] = (0.0, profile[-1][1])
    return profile


def _dumbbell() -> trimesh.Trimesh:
    return _revolved(_dumbbell_profile())


def _dumbbell_pieces() -> list[np.ndarray]:
    """The two balls and the bar (the profile runs top-down: reversed for z upwards)."""
    return revolved_pieces(_dumbbell_profile()[::-1], _REVOLVE_SECTIONS)


#: Rubber ring: major radius 26 mm, tube radius 11 mm (outer diameter 74 mm, tube diameter 22 mm).
_RING_MAJOR, _RING_MINOR, _RING_MAJOR_SECTIONS, _RING_MINOR_SECTIONS = 0.026, 0.011, 24, 12


def _ring_pieces() -> list[np.ndarray]:
    """The tube's (r, z) cross-section revolved in sectors."""
    phi = 2.0 * np.pi * np.arange(_RING_MINOR_SECTIONS) / _RING_MINOR_SECTIONS
    section = np.stack([_RING_MAJOR + _RING_MINOR * np.cos(phi), _RING_MINOR * np.sin(phi)], axis=1)
    return sector_pieces(section, np.cos(phi) > 0.0, _RING_MAJOR - _RING_MINOR)


def _boxes(*corners_xy_m: tuple[float, float, float, float], height_m: float) -> Callable[[], list[np.ndarray]]:
    """Pieces of a prism that is a union of axis-aligned rectangles (x0, y0, x1, y1) [m]."""
    return lambda: [box_piece(x0, y0, x1, y1, 0.0, height_m) for x0, y0, x1, y1 in corners_xy_m]


_SPECS: dict[str, _Spec] = {
    "cube_5cm": _Spec(lambda: trimesh.creation.box((0.05, 0.05, 0.05)), 600.0, (0.85, 0.20, 0.20)),
    "box_4x6x10cm": _Spec(lambda: trimesh.creation.box((0.04, 0.06, 0.10)), 500.0, (0.20, 0.45, 0.85)),
    "flat_box_3x6x12cm": _Spec(lambda: trimesh.creation.box((0.03, 0.06, 0.12)), 400.0, (0.95, 0.75, 0.15)),
    "can_r33_h100mm": _Spec(
        lambda: trimesh.creation.cylinder(radius=0.033, height=0.10, sections=_CYLINDER_SECTIONS),
        500.0, (0.75, 0.75, 0.80),
    ),
    "cylinder_r20_h80mm": _Spec(
        lambda: trimesh.creation.cylinder(radius=0.02, height=0.08, sections=_CYLINDER_SECTIONS),
        600.0, (0.20, 0.70, 0.30),
    ),
    "ball_r30mm": _Spec(lambda: trimesh.creation.icosphere(2, radius=0.03), 500.0, (0.95, 0.45, 0.10)),
    # Hard-rubber density: at 400-700 kg/m^3 a 25 mm ball would weigh under 50 g.
    "ball_r25mm": _Spec(lambda: trimesh.creation.icosphere(2, radius=0.025), 900.0, (0.60, 0.25, 0.75)),
    "l_block": _Spec(
        lambda: _prism([(0, 0), (0.08, 0), (0.08, 0.03), (0.03, 0.03), (0.03, 0.07), (0, 0.07)], 0.03),
        600.0, (0.10, 0.65, 0.65),
        # each arm starts half an arm width inside the bar: the pieces overlap, sharing no vertex
        _boxes((0, 0, 0.08, 0.03), (0, 0.015, 0.03, 0.07), height_m=0.03),
    ),
    "t_block": _Spec(
        lambda: _prism(
            [(-0.05, 0.07), (-0.05, 0.10), (0.05, 0.10), (0.05, 0.07),
             (0.0125, 0.07), (0.0125, 0.0), (-0.0125, 0.0), (-0.0125, 0.07)],
            0.025,
        ),
        500.0, (0.90, 0.40, 0.60),
        _boxes((-0.05, 0.07, 0.05, 0.10), (-0.0125, 0.0, 0.0125, 0.085), height_m=0.025),
    ),
    "u_block": _Spec(
        lambda: _prism(
            [(0, 0), (0.08, 0), (0.08, 0.07), (0.06, 0.07),
             (0.06, 0.02), (0.02, 0.02), (0.02, 0.07), (0, 0.07)],
            0.03,
        ),
        600.0, (0.45, 0.30, 0.15),
        _boxes((0, 0, 0.08, 0.02), (0, 0.01, 0.02, 0.07), (0.06, 0.01, 0.08, 0.07), height_m=0.03),
    ),
    "ring": _Spec(
        lambda: trimesh.creation.torus(_RING_MAJOR, _RING_MINOR, major_sections=_RING_MAJOR_SECTIONS,
                                       minor_sections=_RING_MINOR_SECTIONS),
        900.0, (0.15, 0.15, 0.15), _ring_pieces,
    ),
    "cup": _Spec(_cup, 600.0, (0.95, 0.95, 0.90), _cup_pieces),
    "dumbbell": _Spec(_dumbbell, 700.0, (0.35, 0.55, 0.20), _dumbbell_pieces),
}


def builtin_object_names() -> tuple[str, ...]:
    """Names of the built-in objects, in a fixed order."""
    return tuple(_SPECS)


@functools.lru_cache(maxsize=None)
def builtin_object_asset(name: str) -> ObjectAsset:
    """One built-in object (cached per process; its arrays are read-only).

    Args:
        name: One of :func:`builtin_object_names`.

    Raises:
        ZeroGraspError: Unknown name; the message lists the valid ones.
    """
    spec = _SPECS.get(name)
    if spec is None:
        raise ZeroGraspError(
            f"unknown built-in object {name!r}; available: {list(builtin_object_names())}"
        )
    config = ObjectLoadConfig(scale="keep", density_kg_m3=spec.density_kg_m3)
    collision = None if spec.pieces is None else pieces_mesh(spec.pieces())
    return make_object_asset(
        spec.make(), name=name, source=f"builtin:{name}", config=config, rgba=(*spec.rgb, 1.0),
        collision_mesh=collision,
    )


def builtin_object_assets() -> list[ObjectAsset]:
    """All built-in objects, in :func:`builtin_object_names` order."""
    return [builtin_object_asset(n) for n in builtin_object_names()]
