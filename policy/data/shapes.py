"""Procedural household-like shapes, in the spirit of the Objaverse-LVIS objects of ZeroGrasp-11B.

Each family is a function ``(rng) -> trimesh.Trimesh`` drawing one random member. Every shape
is, in its own frame:

* metric (metres), watertight, outward-facing and of positive volume;
* z-up and resting on a sensible base (a bottle on its bottom, a tool on its side), with the
  base at z = 0 and the bounding box centred on x = y = 0;
* of longest extent within ``EXTENT_RANGE_M`` and at most ``MAX_FACES`` triangles, so CoACD
  decomposes it in seconds;
* coloured: one rgba of shape (4,) in [0, 1], drawn from a per-family household palette, stored
  in ``mesh.metadata["rgba"]`` and as uniform face colours;
* rounded to whole micrometres, so an OBJ written with 6 decimals reads back bit-identical
  (and hits the same CoACD cache entry).

A family whose convex decomposition is known from its construction gives it in
``mesh.metadata["convex_pieces"]`` (a tuple of (K, 3) point sets in the mesh's frame, whose
convex hulls together cover the solid; see :func:`convex_pieces`), so that no CoACD run is
needed: the mug (a ring of wall sectors, the floor, the handle in segments), which CoACD took
about a minute per object for, the bottle (runs of its profile along which it is convex) and
the composite (its boxes).

Families: ``box`` (blocks, cartons, thin cartons, gable-top cartons), ``can``, ``bottle``,
``bowl``, ``mug``, ``plate`` (discs, dishes, boards), ``torus``, ``superquadric``, ``composite``
(L / T / U / cross blocks), ``blob`` (stones, potatoes) and ``tool`` (hammer, mallet, spatula,
brush). Unions (mug handle, tools, stepped blocks) are exact booleans by manifold3d.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import shapely.geometry
import shapely.ops
import trimesh

from zerograsp_env.convex_pieces import (
    box_piece,
    disc_piece,
    pieces_mesh,
    revolved_pieces,
    sector_pieces,
    tube_pieces,
)
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.mesh_repair import repair_mesh

__all__ = ["EXTENT_RANGE_M", "FAMILIES", "MAX_FACES", "convex_pieces", "generate_shape",
           "shape_rgba"]

#: Allowed longest bounding-box extent [m]: small enough for the pick area, large enough to see.
EXTENT_RANGE_M = (0.03, 0.25)
#: Upper bound on triangles per shape (CoACD time grows with it).
MAX_FACES = 3000

RGB = tuple[float, float, float]

# Household-ish palettes: cardboard, tin, glass, ceramic, wood, rubber, toy plastic, stone.
_CARDBOARD: list[RGB] = [(0.72, 0.56, 0.38), (0.80, 0.68, 0.50), (0.93, 0.92, 0.88)]
_PRINTED: list[RGB] = [(0.85, 0.15, 0.12), (0.12, 0.35, 0.75), (0.95, 0.75, 0.10), (0.15, 0.55, 0.25)]
_METAL: list[RGB] = [(0.75, 0.76, 0.78), (0.62, 0.63, 0.66), (0.80, 0.70, 0.45)]
_CERAMIC: list[RGB] = [(0.95, 0.94, 0.90), (0.90, 0.86, 0.76), (0.30, 0.45, 0.70), (0.75, 0.30, 0.25)]
_WOOD: list[RGB] = [(0.62, 0.45, 0.28), (0.76, 0.60, 0.40), (0.45, 0.30, 0.18)]
_RUBBER: list[RGB] = [(0.12, 0.12, 0.12), (0.20, 0.22, 0.25)]
_TOY: list[RGB] = [(0.90, 0.20, 0.20), (0.20, 0.45, 0.90), (0.98, 0.80, 0.15), (0.20, 0.70, 0.35),
                   (0.60, 0.30, 0.75), (0.98, 0.50, 0.10)]
_PALETTES: dict[str, list[RGB]] = {
    "box": _CARDBOARD + _PRINTED,
    "can": _METAL + [(0.80, 0.10, 0.12), (0.10, 0.40, 0.20), (0.15, 0.25, 0.60)],
    "bottle": [(0.20, 0.50, 0.25), (0.45, 0.28, 0.12), (0.70, 0.85, 0.92), (0.95, 0.95, 0.95),
               (0.20, 0.40, 0.80)],
    "bowl": _CERAMIC + [(0.55, 0.40, 0.25)],
    "mug": _CERAMIC + [(0.10, 0.10, 0.12), (0.95, 0.80, 0.20)],
    "plate": _CERAMIC[:2] + _WOOD[:2] + [(0.55, 0.70, 0.80)],
    "torus": _RUBBER + _TOY[:4],
    "superquadric": _TOY,
    "composite": _WOOD + _TOY,
    "blob": [(0.55, 0.53, 0.50), (0.40, 0.40, 0.42), (0.70, 0.55, 0.35), (0.95, 0.55, 0.10),
             (0.55, 0.75, 0.20), (0.75, 0.15, 0.15)],
    "tool": _WOOD + _RUBBER + [(0.85, 0.15, 0.10), (0.15, 0.30, 0.75)],
}


def shape_rgba(mesh: trimesh.Trimesh) -> np.ndarray:
    """The colour a family gave ``mesh``: shape (4,) float64 in [0, 1].

    Raises:
        ZeroGraspError: The mesh did not come from :func:`generate_shape` (no colour stored).
    """
    if "rgba" not in mesh.metadata:
        raise ZeroGraspError("mesh has no metadata['rgba']; was it made by generate_shape()?")
    return np.array(mesh.metadata["rgba"], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Building blocks


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _revolved(profile_rz_m: Sequence[tuple[float, float]] | np.ndarray, sections: int) -> trimesh.Trimesh:
    """Revolve an (r, z) profile in [m] about z; it must start and end on the axis (r = 0)."""
    profile = np.asarray(profile_rz_m, dtype=np.float64)
    assert profile[0, 0] == 0.0 and profile[-1, 0] == 0.0 and np.all(profile[1:-1, 0] > 0.0)
    mesh = trimesh.creation.revolve(profile, sections=int(sections))
    if mesh.volume < 0.0:  # the profile's direction decides the winding
        mesh.invert()
    return mesh


def _prism(polygon: shapely.geometry.Polygon, height_m: float) -> trimesh.Trimesh:
    """Extrude a polygon (x, y in [m]) along +z by ``height_m``."""
    return trimesh.creation.extrude_polygon(polygon, float(height_m))


def _union(meshes: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Exact boolean union (manifold3d); the result is one closed surface."""
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _tube(path_m: np.ndarray, radius_m: float, sections: int = 10) -> trimesh.Trimesh:
    """A closed tube of circular cross-section along a polyline of shape (N, 3) in [m].

    Each ring is perpendicular to the local tangent (rotation-minimising frames); both ends
    are capped with a triangle fan.
    """
    path = np.asarray(path_m, dtype=np.float64)
    n = len(path)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    seed = np.cross(tangent[0], [0.0, 0.0, 1.0])
    if np.linalg.norm(seed) < 1e-6:
        seed = np.cross(tangent[0], [1.0, 0.0, 0.0])
    normal = seed / np.linalg.norm(seed)
    phi = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    rings = []
    for i in range(n):
        normal = normal - tangent[i] * (normal @ tangent[i])  # transport the frame along the path
        normal /= np.linalg.norm(normal)
        binormal = np.cross(tangent[i], normal)
        rings.append(path[i] + radius_m * (np.cos(phi)[:, None] * normal + np.sin(phi)[:, None] * binormal))
    vertices = np.vstack([*rings, path[0], path[-1]])
    faces = []
    for i in range(n - 1):
        a, b = i * sections, (i + 1) * sections
        for j in range(sections):
            k = (j + 1) % sections
            faces += [(a + j, b + j, b + k), (a + j, b + k, a + k)]
    start, end = n * sections, n * sections + 1
    last = (n - 1) * sections
    for j in range(sections):
        k = (j + 1) % sections
        faces += [(start, j, k), (end, last + k, last + j)]
    mesh = trimesh.Trimesh(vertices, np.array(faces), process=True)
    if mesh.volume < 0.0:
        mesh.invert()
    return mesh


def _rotate(mesh: trimesh.Trimesh, angle_rad: float, axis: Sequence[float]) -> trimesh.Trimesh:
    mesh.apply_transform(trimesh.transformations.rotation_matrix(angle_rad, axis))
    return mesh


def _box_at(size_m: Sequence[float], centre_m: Sequence[float]) -> trimesh.Trimesh:
    return trimesh.creation.box(size_m, trimesh.transformations.translation_matrix(centre_m))


def convex_pieces(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """The convex pieces a shape was built from (``mesh.metadata["convex_pieces"]``) as one
    collision mesh (their convex hulls, in the mesh's frame), or None for a shape without."""
    pieces = mesh.metadata.get("convex_pieces")
    return pieces_mesh(pieces) if pieces else None


def _finish(mesh: trimesh.Trimesh, rng: np.random.Generator, family: str,
            pieces: Sequence[np.ndarray] | None = None) -> trimesh.Trimesh:
    """Rest on z = 0, centre x/y, bound the size, round to micrometres, repair, colour; the
    convex ``pieces`` (point sets in the mesh's frame) are moved along into
    ``mesh.metadata["convex_pieces"]``."""
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), process=True)
    lo, hi = EXTENT_RANGE_M
    extent = float(np.max(mesh.extents))
    scale = 1.0
    if not lo <= extent <= hi:  # safety net; the families draw sizes inside the range
        scale = float(np.clip(extent, lo, hi)) / extent
        mesh.apply_scale(scale)
    b_lo, b_hi = mesh.bounds
    shift = np.array([-0.5 * (b_lo[0] + b_hi[0]), -0.5 * (b_lo[1] + b_hi[1]), -b_lo[2]])
    mesh.apply_translation(shift)
    vertices = np.round(mesh.vertices, 6) + 0.0  # + 0.0: no negative zeros
    mesh = repair_mesh(trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False))
    if mesh.volume < 0.0:
        mesh.invert()
    assert mesh.is_watertight and mesh.volume > 0.0, f"{family}: generated a broken mesh"
    assert len(mesh.faces) <= MAX_FACES, f"{family}: {len(mesh.faces)} faces > {MAX_FACES}"
    palette = _PALETTES[family]
    rgb = np.clip(np.asarray(palette[int(rng.integers(len(palette)))]) + rng.normal(0.0, 0.03, 3), 0, 1)
    rgba_u8 = np.round(np.append(rgb, 1.0) * 255).astype(np.uint8)  # 8-bit: survives an MTL file
    rgba = rgba_u8 / 255.0
    mesh.visual.face_colors = np.tile(rgba_u8, (len(mesh.faces), 1))
    mesh.metadata["rgba"] = rgba
    mesh.metadata["family"] = family
    if pieces:
        mesh.metadata["convex_pieces"] = tuple(np.round(np.asarray(q) * scale + shift, 6) + 0.0 for q in pieces)
    return mesh


# --------------------------------------------------------------------------------------------
# Families


def box(rng: np.random.Generator) -> trimesh.Trimesh:
    """Blocks, cartons (lying or upright), thin cartons and gable-top (milk) cartons."""
    kind = rng.choice(["block", "carton", "thin", "gable"], p=[0.25, 0.35, 0.25, 0.15])
    if kind == "gable":
        # Milk-carton: square base, body, a roof ridge along y.
        side, body_h, roof_h = _u(rng, 0.045, 0.075), _u(rng, 0.08, 0.17), _u(rng, 0.012, 0.025)
        outline = shapely.geometry.Polygon(
            [(-side / 2, 0), (side / 2, 0), (side / 2, body_h), (0, body_h + roof_h), (-side / 2, body_h)]
        )
        mesh = _rotate(_prism(outline, side * _u(rng, 0.8, 1.0)), np.pi / 2, [1, 0, 0])
        return _finish(mesh, rng, "box")
    if kind == "block":
        size = rng.uniform(0.035, 0.09, 3)
    else:
        long_, mid = _u(rng, 0.08, 0.21), _u(rng, 0.045, 0.12)
        short = _u(rng, 0.012, 0.025) if kind == "thin" else _u(rng, 0.025, 0.06)
        upright = kind == "carton" and rng.random() < 0.4
        size = np.array([mid, short, long_] if upright else [long_, mid, short])
    chamfer = kind != "thin" and rng.random() < 0.35
    if chamfer:  # bevelled vertical edges: an octagon extruded along z
        c = _u(rng, 0.002, 0.18 * min(size[0], size[1]))
        x, y = size[0] / 2, size[1] / 2
        outline = shapely.geometry.Polygon(
            [(-x + c, -y), (x - c, -y), (x, -y + c), (x, y - c), (x - c, y), (-x + c, y), (-x, y - c), (-x, -y + c)]
        )
        return _finish(_prism(outline, size[2]), rng, "box")
    return _finish(trimesh.creation.box(size), rng, "box")


def can(rng: np.random.Generator) -> trimesh.Trimesh:
    """Cylinders of varying radius, height and section count; most with a soda-can rim."""
    r, h = _u(rng, 0.02, 0.045), _u(rng, 0.04, 0.16)
    sections = int(rng.integers(12, 33))
    if rng.random() < 0.4:
        return _finish(trimesh.creation.cylinder(radius=r, height=h, sections=sections), rng, "can")
    c = _u(rng, 0.002, 0.004)  # how far the top and bottom are drawn in
    lip = 0.0015
    profile = [
        (0.0, 0.0), (r - c, 0.0), (r, 1.5 * c), (r, h - 2.5 * c), (r - c, h - c),
        (r - c, h), (r - c - lip, h), (r - c - lip, h - 0.002), (0.0, h - 0.002),
    ]
    return _finish(_revolved(profile, max(sections, 20)), rng, "can")


def bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    """A revolved random smooth profile: body (optional waist), shoulder, neck and cap."""
    height = _u(rng, 0.12, 0.25)
    r_body = _u(rng, 0.02, 0.04)
    r_neck = _u(rng, 0.008, min(0.016, 0.6 * r_body))
    cap_h = _u(rng, 0.012, 0.025)
    r_cap = r_neck + _u(rng, 0.001, 0.004)
    usable = height - cap_h
    neck_len, shoulder_len = _u(rng, 0.08, 0.22) * usable, _u(rng, 0.1, 0.3) * usable
    body_len = usable - neck_len - shoulder_len
    waist = _u(rng, 0.04, 0.12) if rng.random() < 0.4 else 0.0
    base_chamfer = _u(rng, 0.002, 0.006)
    round_shoulder = rng.random() < 0.6
    p = _u(rng, 1.5, 3.0)

    profile = [(0.0, 0.0), (r_body - base_chamfer, 0.0)]
    for z in np.linspace(base_chamfer, body_len, 6):
        profile.append((r_body * (1.0 - waist * np.sin(np.pi * z / body_len) ** 2), z))
    for t in np.linspace(0.0, 1.0, 9)[1:]:
        if round_shoulder:  # superellipse quarter: a domed shoulder
            f = (1.0 - t**p) ** (1.0 / p)
        else:  # cosine: an S-shaped (wine-bottle) shoulder
            f = 0.5 * (1.0 + np.cos(np.pi * t))
        profile.append((r_neck + (r_body - r_neck) * f, body_len + t * shoulder_len))
    profile += [
        (r_neck, usable), (r_cap, usable), (r_cap, height - 0.0015), (r_cap - 0.0015, height), (0.0, height),
    ]
    sections = int(rng.integers(20, 29))
    return _finish(_revolved(profile, sections), rng, "bottle", revolved_pieces(profile, sections))


def _bowl_profile(
    r_rim: float, height: float, r_foot: float, wall: float, bottom: float, exponent: float, n: int = 10
) -> np.ndarray:
    """(r, z) profile of a bowl: flat foot, curved outer wall, rim, inner wall offset by ``wall``."""
    u = np.linspace(0.0, 1.0, n)
    outer = np.stack([r_foot + (r_rim - r_foot) * (1.0 - (1.0 - u) ** exponent), height * u], axis=1)
    tangent = np.gradient(outer, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    inner = outer + wall * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)  # towards the inside
    inner = inner[::-1]  # from the rim down
    inner[0] = (inner[0, 0], height)
    keep = [inner[0]]
    for point in inner[1:]:
        if point[1] <= bottom:  # cross the floor: stop on it
            prev = keep[-1]
            s = (prev[1] - bottom) / (prev[1] - point[1])
            keep.append(np.array([prev[0] + s * (point[0] - prev[0]), bottom]))
            break
        if point[1] < keep[-1][1]:
            keep.append(point)
    return np.vstack([[0.0, 0.0], outer, *keep, [0.0, bottom]])


def bowl(rng: np.random.Generator) -> trimesh.Trimesh:
    """A revolved bowl with a foot and a wall at least 4 mm thick."""
    r_rim = _u(rng, 0.05, 0.095)
    height = _u(rng, 0.035, min(0.08, 0.75 * r_rim))
    wall = _u(rng, 0.004, 0.008)
    profile = _bowl_profile(
        r_rim, height, r_foot=_u(rng, 0.35, 0.6) * r_rim, wall=wall,
        bottom=_u(rng, max(wall, 0.005), 0.01), exponent=_u(rng, 1.4, 3.0),
    )
    return _finish(_revolved(profile, int(rng.integers(28, 37))), rng, "bowl")


def mug(rng: np.random.Generator) -> trimesh.Trimesh:
    """A revolved cup (possibly tapered) with a C- or D-shaped tube handle along +x."""
    r_top = _u(rng, 0.03, 0.045)
    r_bottom = r_top * _u(rng, 0.8, 1.0)
    height = _u(rng, 0.07, 0.11)
    wall, bottom = _u(rng, 0.004, 0.007), _u(rng, 0.006, 0.01)
    r_floor = r_bottom - wall + (r_top - r_bottom) * bottom / height  # inner radius at the floor
    sections = int(rng.integers(24, 33))
    cup = _revolved(
        [(0.0, 0.0), (r_bottom, 0.0), (r_top, height), (r_top - wall, height), (r_floor, bottom), (0.0, bottom)],
        sections,
    )
    # Handle: half a superellipse from the wall's mid-surface out along +x and back.
    tube_r = _u(rng, 0.004, 0.0065)
    reach = _u(rng, 0.018, 0.03)
    margin = 0.008  # the handle (tube included) stays this far below the rim and above the base
    half_span = min(_u(rng, 0.018, 0.035), 0.5 * height - margin - tube_r)
    z_lo, z_hi = half_span + tube_r + margin, height - half_span - tube_r - margin
    z_mid = float(np.clip(_u(rng, 0.48, 0.58) * height, z_lo, z_hi))
    power = _u(rng, 0.5, 1.0)  # < 1: squarer (D-shaped) handle

    def wall_mid(z: float) -> float:
        return r_bottom + (r_top - r_bottom) * z / height - 0.5 * wall

    theta = np.linspace(-np.pi / 2, np.pi / 2, 21)
    z = z_mid + half_span * np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** power
    x = np.array([wall_mid(zi) for zi in z]) + reach * np.abs(np.cos(theta)) ** power
    path = np.stack([x, np.zeros_like(x), z], axis=1)
    handle = _tube(path, tube_r, sections=10)
    # Pieces: the floor (a frustum up to the floor's top), the wall above it in sectors (each a
    # convex quad of the profile revolved over the sector), the handle in 4 runs.
    r_wall_floor = r_bottom + (r_top - r_bottom) * bottom / height  # outer radius at the floor's top
    wall_rz = np.array([(r_wall_floor, bottom), (r_top, height), (r_top - wall, height), (r_floor, bottom)])
    pieces = [disc_piece([(r_bottom, 0.0), (r_wall_floor, bottom)], sections),
              *sector_pieces(wall_rz, np.array([True, True, False, False]), r_top - wall),
              *tube_pieces(path, tube_r, segments=4)]
    return _finish(_union([cup, handle]), rng, "mug", pieces)


def plate(rng: np.random.Generator) -> trimesh.Trimesh:
    """Thin discs, dishes with a raised rim, and rounded boards; never thinner than 8 mm."""
    kind = rng.choice(["disc", "dish", "board"], p=[0.3, 0.35, 0.35])
    thickness = _u(rng, 0.008, 0.016)
    if kind == "disc":
        disc = trimesh.creation.cylinder(_u(rng, 0.04, 0.11), thickness, sections=int(rng.integers(24, 41)))
        return _finish(disc, rng, "plate")
    if kind == "dish":
        # Outer: a flat foot, then a straight rise to the rim. Inner: the same slope from the
        # rim's inner edge down to the floor at ``thickness``, so the wall is >= thickness thick.
        r_rim = _u(rng, 0.07, 0.12)
        r_foot = _u(rng, 0.45, 0.7) * r_rim
        rim_h = thickness + _u(rng, 0.006, 0.016)
        rim_w = _u(rng, 0.004, 0.008)
        profile = [
            (0.0, 0.0), (r_foot, 0.0), (r_rim, rim_h - thickness), (r_rim, rim_h),
            (r_rim - rim_w, rim_h), (r_foot - rim_w, thickness), (0.0, thickness),
        ]
        return _finish(_revolved(profile, int(rng.integers(32, 41))), rng, "plate")
    length, width = _u(rng, 0.09, 0.22), _u(rng, 0.06, 0.15)
    corner = _u(rng, 0.0, 0.2 * min(length, width))
    outline = shapely.geometry.box(-length / 2 + corner, -width / 2 + corner, length / 2 - corner, width / 2 - corner)
    if corner > 1e-3:
        outline = outline.buffer(corner, quad_segs=4)
    else:
        outline = shapely.geometry.box(-length / 2, -width / 2, length / 2, width / 2)
    return _finish(_prism(outline, thickness + _u(rng, 0.0, 0.01)), rng, "plate")


def torus(rng: np.random.Generator) -> trimesh.Trimesh:
    """Rings of varying radii, some with a flattened (elliptic) cross-section; lying flat."""
    major = _u(rng, 0.02, 0.07)
    minor = _u(rng, 0.006, min(0.022, 0.55 * major))
    ring = trimesh.creation.torus(
        major, minor, major_sections=int(rng.integers(24, 37)), minor_sections=int(rng.integers(10, 15))
    )
    if rng.random() < 0.4:
        ring.apply_scale([1.0, 1.0, _u(rng, 0.6, 1.0)])
    return _finish(ring, rng, "torus")


def superquadric(rng: np.random.Generator) -> trimesh.Trimesh:
    """A superellipsoid with random radii and exponents (convex: exponents <= 2).

    Made by mapping each unit direction of an icosphere onto the surface
    ``(|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1`` along its ray (a star-shaped
    map, so the surface stays closed). The smallest radius is vertical, and the top/bottom
    exponent stays <= 1.2 so the shape rests on a flat-ish base rather than a tip.
    """
    a, b, c = sorted(rng.uniform(0.015, 0.06, 3), reverse=True)
    e1, e2 = _u(rng, 0.25, 1.2), _u(rng, 0.25, 1.8)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    d = np.asarray(sphere.vertices)
    f = (np.abs(d[:, 0] / a) ** (2 / e2) + np.abs(d[:, 1] / b) ** (2 / e2)) ** (e2 / e1) + np.abs(d[:, 2] / c) ** (2 / e1)
    vertices = d * f[:, None] ** (-e1 / 2.0)  # F is homogeneous of degree 2/e1 along a ray
    return _finish(trimesh.Trimesh(vertices, sphere.faces, process=False), rng, "superquadric")


def composite(rng: np.random.Generator) -> trimesh.Trimesh:
    """L, T, U and cross blocks: unions of boxes, lying flat or standing in the x-z plane.

    Convex pieces: the boxes themselves; an arm that starts on the bar starts half an arm width
    inside it instead, so that the pieces overlap without sharing a vertex."""
    kind = rng.choice(["L", "T", "U", "cross"])
    arm = _u(rng, 0.018, 0.035)  # arm width
    a, b = _u(rng, 0.06, 0.15), _u(rng, 0.05, 0.12)  # arm lengths
    box2d = shapely.geometry.box
    if kind == "L":
        parts = [(0, 0, a, arm), (0, 0, arm, b)]
        footprints = [parts[0], (0, arm / 2, arm, b)]
    elif kind == "T":  # bar along x at the bottom, stem up (an inverted T stands on its bar)
        parts = [(-a / 2, 0, a / 2, arm), (-arm / 2, 0, arm / 2, b)]
        footprints = [parts[0], (-arm / 2, arm / 2, arm / 2, b)]
    elif kind == "U":
        parts = [(0, 0, a, arm), (0, 0, arm, b), (a - arm, 0, a, b)]
        footprints = [parts[0], (0, arm / 2, arm, b), (a - arm, arm / 2, a, b)]
    else:
        parts = [(-a / 2, -arm / 2, a / 2, arm / 2), (-arm / 2, -b / 2, arm / 2, b / 2)]
        footprints = parts  # the arms' corners lie on different lines: no vertex is shared
    outline = shapely.ops.unary_union([box2d(*q) for q in parts])
    depth = _u(rng, 0.02, 0.045)
    mesh = _prism(outline, depth)
    pieces = [box_piece(x0, y0, x1, y1, 0.0, depth) for x0, y0, x1, y1 in footprints]
    if kind != "cross" and rng.random() < 0.4:  # standing: outline in x-z, extruded along y
        turn = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
        mesh.apply_transform(turn)
        pieces = [q @ turn[:3, :3].T for q in pieces]
    elif rng.random() < 0.3:  # a stepped block: a box on top of the first arm
        lo, hi = np.asarray(parts[0][:2]), np.asarray(parts[0][2:])
        step_h = _u(rng, 0.01, 0.03)
        size, centre = np.array([*(0.5 * (hi - lo)), step_h]), np.array([*(0.5 * (lo + hi)), depth + 0.5 * step_h - 0.001])
        mesh = _union([mesh, _box_at(size, centre)])
        (x0, y0, z0), (x1, y1, z1) = centre - 0.5 * size, centre + 0.5 * size
        pieces.append(box_piece(x0, y0, x1, y1, z0, z1))
    return _finish(mesh, rng, "composite", pieces)


def blob(rng: np.random.Generator) -> trimesh.Trimesh:
    """Irregular stones and potatoes: an icosphere displaced along its rays by smooth
    low-frequency noise (star-shaped, so still closed), stretched, often with a flat base."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    d = np.asarray(sphere.vertices)
    log_r = np.zeros(len(d))
    for _ in range(int(rng.integers(3, 7))):
        w = rng.normal(size=3)
        w *= _u(rng, 1.0, 3.0) / np.linalg.norm(w)
        log_r += _u(rng, 0.04, 0.12) * np.sin(d @ w + _u(rng, 0.0, 2 * np.pi))
    vertices = d * np.exp(np.clip(log_r, -0.35, 0.35))[:, None]
    half = sorted(rng.uniform(0.02, 0.06, 3), reverse=True)
    half[2] = min(half[2], half[1])
    vertices *= np.asarray(half)
    if rng.random() < 0.6:  # flat base: project the lowest part onto a plane along the rays
        z_cut = -_u(rng, 0.6, 0.85) * np.max(-vertices[:, 2])
        low = vertices[:, 2] < z_cut
        vertices[low] *= (z_cut / vertices[low, 2])[:, None]
    return _finish(trimesh.Trimesh(vertices, sphere.faces, process=False), rng, "blob")


def tool(rng: np.random.Generator) -> trimesh.Trimesh:
    """Elongated tools lying on their side: a handle along x plus a head (hammer, mallet,
    spatula or brush)."""
    kind = rng.choice(["hammer", "mallet", "spatula", "brush"])
    r_handle = _u(rng, 0.007, 0.013)
    length = _u(rng, 0.08, 0.15)
    handle = trimesh.creation.cylinder(r_handle, length + 0.01, sections=16)
    _rotate(handle, np.pi / 2, [0, 1, 0]).apply_translation([(length + 0.01) / 2 - 0.01, 0, 0])
    if kind == "hammer":  # a box head across the handle's end
        size = [_u(rng, 0.02, 0.03), _u(rng, 0.06, 0.1), _u(rng, 0.02, 0.03)]
        head = _box_at(size, [length + size[0] / 2 - 0.005, 0, 0])
    elif kind == "mallet":  # a cylinder head across the handle's end
        r_head, w_head = _u(rng, 0.015, 0.025), _u(rng, 0.05, 0.09)
        head = _rotate(trimesh.creation.cylinder(r_head, w_head, sections=18), np.pi / 2, [1, 0, 0])
        head.apply_translation([length + r_head - 0.004, 0, 0])
    elif kind == "spatula":  # a flat paddle (>= 8 mm thick) continuing the handle
        paddle_l, paddle_w = _u(rng, 0.05, 0.08), _u(rng, 0.04, 0.07)
        thickness = _u(rng, 0.008, 0.012)
        outline = shapely.geometry.box(0, -paddle_w / 2, paddle_l, paddle_w / 2)
        outline = outline.buffer(-0.008).buffer(0.008, quad_segs=3)  # rounded corners
        head = _prism(outline, thickness)
        head.apply_translation([length - 0.01, 0, -thickness / 2])
    else:  # brush: a back block with a bristle block below
        back = [_u(rng, 0.04, 0.07), _u(rng, 0.03, 0.05), _u(rng, 0.012, 0.02)]
        bristle_h = _u(rng, 0.01, 0.02)
        x_mid = length + back[0] / 2 - 0.01
        head = _union([
            _box_at(back, [x_mid, 0, 0]),
            _box_at([back[0] - 0.006, back[1] - 0.006, bristle_h], [x_mid, 0, -back[2] / 2 - bristle_h / 2 + 0.001]),
        ])
    return _finish(_union([handle, head]), rng, "tool")


_FAMILIES: dict[str, Callable[[np.random.Generator], trimesh.Trimesh]] = {
    "box": box,
    "can": can,
    "bottle": bottle,
    "bowl": bowl,
    "mug": mug,
    "plate": plate,
    "torus": torus,
    "superquadric": superquadric,
    "composite": composite,
    "blob": blob,
    "tool": tool,
}
#: Names of the shape families, in a fixed order.
FAMILIES: tuple[str, ...] = tuple(_FAMILIES)


def generate_shape(family: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """Draw one shape of a family.

    Args:
        family: One of :data:`FAMILIES`.
        rng: Source of all randomness; the same generator state gives the same shape.

    Returns:
        A watertight surface in [m] (z-up, base at z = 0, centred in x/y) with its colour in
        ``mesh.metadata["rgba"]`` (see :func:`shape_rgba`).

    Raises:
        ZeroGraspError: Unknown family; the message lists the valid ones.
    """
    make = _FAMILIES.get(family)
    if make is None:
        raise ZeroGraspError(f"unknown shape family {family!r}; available: {list(FAMILIES)}")
    return make(rng)
