"""A small built-in object set that ships as code: no files, metric sizes, Panda-graspable.

Every object fits the Panda's 0.08 m finger opening along at least one axis. Sizes are in metres
(like YCB, i.e. ``scale="keep"``); densities of 400-900 kg/m^3 give masses of about 50-200 g.
The shapes are low-poly (24-section cylinders, 2x subdivided spheres) so that the non-convex ones
(L, T, U blocks, ring, cup, dumbbell) decompose in seconds with CoACD; the hulls are cached.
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


def _prism(polygon_xy_m: Sequence[tuple[float, float]], height_m: float) -> trimesh.Trimesh:
    """Extrude a simple polygon (x, y in [m]) along +z by ``height_m``; closed surface."""
    return trimesh.creation.extrude_polygon(shapely.geometry.Polygon(polygon_xy_m), height_m)


def _revolved(profile_rz_m: Sequence[tuple[float, float]]) -> trimesh.Trimesh:
    """Revolve an (r, z) profile in [m] about z; the profile starts and ends on the axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz_m, float), sections=_REVOLVE_SECTIONS)
    if mesh.volume < 0.0:  # the profile's direction decides the winding
        mesh.invert()
    return mesh


def _cup() -> trimesh.Trimesh:
    # Outer radius 32 mm, height 80 mm, 6 mm wall, 8 mm bottom: graspable across the rim wall.
    r, h, wall, bottom = 0.032, 0.080, 0.006, 0.008
    return _revolved([(0.0, 0.0), (r, 0.0), (r, h), (r - wall, h), (r - wall, bottom), (0.0, bottom)])


def _dumbbell() -> trimesh.Trimesh:
    # Two balls of radius 21 mm whose centres are 90 mm apart, joined by a bar of radius 9 mm.
    r_ball, r_bar, z_centre, n_arc = 0.021, 0.009, 0.045, 8
    phi_end = np.pi - np.arcsin(r_bar / r_ball)  # polar angle where the ball meets the bar
    top = [(r_ball * np.sin(a), z_centre + r_ball * np.cos(a)) for a in np.linspace(0, phi_end, n_arc)]
    profile = top + [(r, -z) for r, z in reversed(top)]
    profile[0] = (0.0, profile[0][1])
    profile[-1] = (0.0, profile[-1][1])
    return _revolved(profile)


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
    ),
    "t_block": _Spec(
        lambda: _prism(
            [(-0.05, 0.07), (-0.05, 0.10), (0.05, 0.10), (0.05, 0.07),
             (0.0125, 0.07), (0.0125, 0.0), (-0.0125, 0.0), (-0.0125, 0.07)],
            0.025,
        ),
        500.0, (0.90, 0.40, 0.60),
    ),
    "u_block": _Spec(
        lambda: _prism(
            [(0, 0), (0.08, 0), (0.08, 0.07), (0.06, 0.07),
             (0.06, 0.02), (0.02, 0.02), (0.02, 0.07), (0, 0.07)],
            0.03,
        ),
        600.0, (0.45, 0.30, 0.15),
    ),
    # Rubber ring: outer diameter 74 mm, tube diameter 22 mm.
    "ring": _Spec(
        lambda: trimesh.creation.torus(0.026, 0.011, major_sections=24, minor_sections=12),
        900.0, (0.15, 0.15, 0.15),
    ),
    "cup": _Spec(_cup, 600.0, (0.95, 0.95, 0.90)),
    "dumbbell": _Spec(_dumbbell, 700.0, (0.35, 0.55, 0.20)),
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
    return make_object_asset(
        spec.make(), name=name, source=f"builtin:{name}", config=config, rgba=(*spec.rgb, 1.0)
    )


def builtin_object_assets() -> list[ObjectAsset]:
    """All built-in objects, in :func:`builtin_object_names` order."""
    return [builtin_object_asset(n) for n in builtin_object_names()]
