"""Objects described by single-link URDF files (the VGN / GIGA clutter sets, PyBullet-style sets).

A URDF object is one ``<robot>`` with one ``<link>``. Read from it (standard library XML):

* ``<inertial><mass value>``: the mass [kg]. The centre of mass and the inertia come from the
  visual surface filled uniformly and scaled to that mass (the URDF's ``<inertia>`` and inertial
  ``<origin>`` are ignored: object sets often ship placeholder values such as ``ixx="1"``).
  Without a mass, the mass comes from ``ObjectLoadConfig.density_kg_m3`` as for mesh files.
* friction: ``<contact><lateral_friction value>`` (PyBullet style, what the clutter sets use), else
  ``<contact_coefficients mu>`` anywhere in the link; default 1.0.
* ``<visual>`` geometry: ``<mesh filename scale>`` (path relative to the URDF file, ``file://``
  allowed), ``<box size>``, ``<cylinder radius length>`` or ``<sphere radius>``, each with its
  optional ``<origin xyz rpy>``; several visuals are merged into one surface. Colour: the visual's
  ``<material><color rgba>`` (inline or by name from a top-level ``<material>``), else the mesh
  file's own material colour, else a colour derived from the name.
* ``<collision>`` geometry, same forms: a collision geometry that is convex (watertight and its
  convex hull's volume within :data:`CONVEX_VOLUME_TOLERANCE` of its own) becomes one hull, as it
  is, without CoACD; one that is a union of convex pieces (V-HACD output: about half the
  clutter-set objects) keeps each convex piece as it is; any other body is decomposed with CoACD
  (:func:`~zerograsp_env.convex_decomposition.convex_decomposition`, cached by content hash).
  Without a collision geometry the visual surface is decomposed, as for a plain mesh file.

Mesh ``scale`` applies to visual and collision alike. URDF units are metres, so
``ObjectLoadConfig.scale`` does not apply; sizes outside ``KEEP_EXTENT_RANGE_M`` are rejected.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .convex_decomposition import CONVEX_VOLUME_TOLERANCE, collision_pieces, convex_decomposition, is_convex_mesh
from .errors import AssetError, MeshLoadError
from .mesh_repair import mass_properties, repair_mesh
from .objects import (
    KEEP_EXTENT_RANGE_M,
    ObjectAsset,
    ObjectLoadConfig,
    _as_rgba,
    _default_color,
    _frozen,
    read_mesh_file,
)

__all__ = [
    "CONVEX_VOLUME_TOLERANCE",
    "UrdfGeometry",
    "UrdfObject",
    "find_urdf_files",
    "is_convex_mesh",
    "load_urdf_object_asset",
    "parse_urdf",
]

_log = logging.getLogger(__name__)



@dataclass(frozen=True)
class UrdfGeometry:
    """One ``<visual>`` or ``<collision>`` geometry of a URDF link.

    Attributes:
        kind: ``"mesh"``, ``"box"``, ``"cylinder"`` or ``"sphere"``.
        mesh_path: Absolute mesh file path (``kind == "mesh"``), else None.
        scale: Per-axis mesh scale of shape (3,).
        size: Primitive parameters: box (x, y, z) size, cylinder (radius, length), sphere (radius,).
        transform: 4x4 pose of the geometry in the link frame (from ``<origin xyz rpy>``).
    """

    kind: str
    mesh_path: Path | None
    scale: tuple[float, float, float]
    size: tuple[float, ...]
    transform: np.ndarray


@dataclass(frozen=True)
class UrdfObject:
    """What a single-link URDF says about an object.

    Attributes:
        path: The URDF file.
        mass_kg: ``<inertial><mass value>``, or None if absent.
        friction: Lateral friction coefficient, or None if absent.
        visuals: Visual geometries (never empty: the collisions if the link has no visual).
        collisions: Collision geometries (may be empty).
        rgba: ``<material><color rgba>`` of the first visual that has one, else None.
    """

    path: Path
    mass_kg: float | None
    friction: float | None
    visuals: tuple[UrdfGeometry, ...]
    collisions: tuple[UrdfGeometry, ...]
    rgba: np.ndarray | None


# --------------------------------------------------------------------------------------------
# Files and parsing


def find_urdf_files(directory: str | Path) -> list[Path]:
    """All ``*.urdf`` files below ``directory`` (recursive, suffix case-insensitive), sorted.

    Raises:
        AssetError: The folder does not exist or is not a folder. An empty list is not an error.
    """
    root = Path(directory).expanduser()
    if not root.is_dir():
        what = "is not a directory" if root.exists() else "does not exist"
        raise AssetError(f"object directory {str(root)!r} {what}")
    return sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() == ".urdf")


def parse_urdf(path: str | Path) -> UrdfObject:
    """Read a single-link URDF object file.

    Raises:
        MeshLoadError: The file is missing or not valid XML, has no ``<robot>`` root, no or
            several ``<link>``, no geometry, an unsupported or malformed geometry, a non-positive
            mass or scale, or a referenced mesh file that does not exist. The message names the
            URDF file (and the mesh file where it is the problem).
    """
    path = Path(path)
    where = f"URDF file {str(path)!r}"
    if not path.is_file():
        raise MeshLoadError(f"{where} does not exist or is not a file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MeshLoadError(f"{where} is not valid XML: {exc}") from exc
    except OSError as exc:
        raise MeshLoadError(f"cannot read {where}: {exc}") from exc
    if root.tag != "robot":
        raise MeshLoadError(f"{where} has root element <{root.tag}>, expected <robot>")
    links = root.findall("link")
    if not links:
        raise MeshLoadError(f"{where} has no <link>")
    if len(links) > 1:
        raise MeshLoadError(f"{where} has {len(links)} links; only single-link URDF objects are supported")
    link = links[0]

    mass = None
    mass_el = link.find("inertial/mass")
    if mass_el is not None:
        mass = _float_attr(mass_el, "value", where)
        if not mass > 0.0:
            raise MeshLoadError(f"{where}: <mass value> must be positive, got {mass}")
    friction = None
    friction_el = link.find("contact/lateral_friction")
    if friction_el is not None:
        friction = _float_attr(friction_el, "value", where)
    else:
        coeff = next((el for el in link.iter("contact_coefficients") if el.get("mu") is not None), None)
        if coeff is not None:
            friction = _float_attr(coeff, "mu", where)
    if friction is not None and not friction >= 0.0:
        raise MeshLoadError(f"{where}: friction must be >= 0, got {friction}")

    materials = {m.get("name"): m for m in root.findall("material") if m.get("name")}
    visuals, rgba = [], None
    for el in link.findall("visual"):
        visuals.append(_geometry(el, path, where))
        if rgba is None:
            rgba = _material_rgba(el.find("material"), materials, where)
    collisions = tuple(_geometry(el, path, where) for el in link.findall("collision"))
    if not visuals and not collisions:
        raise MeshLoadError(f"{where} has no <visual> or <collision> geometry")
    return UrdfObject(
        path=path,
        mass_kg=mass,
        friction=friction,
        visuals=tuple(visuals) if visuals else collisions,
        collisions=collisions,
        rgba=rgba,
    )


def _geometry(element: ET.Element, urdf_path: Path, where: str) -> UrdfGeometry:
    tag = element.tag
    geometry = element.find("geometry")
    shape = None if geometry is None else next(iter(geometry), None)
    if shape is None:
        raise MeshLoadError(f"{where}: <{tag}> has no <geometry> shape")
    transform = _origin(element.find("origin"), where)
    if shape.tag == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise MeshLoadError(f"{where}: <{tag}><mesh> has no filename")
        if filename.startswith("file://"):
            filename = filename[len("file://"):]
        elif "://" in filename:
            raise MeshLoadError(
                f"{where}: mesh filename {filename!r} is a URI; only paths (relative to the URDF) are supported"
            )
        mesh_path = (urdf_path.parent / filename).resolve()
        if not mesh_path.is_file():
            raise MeshLoadError(f"{where}: mesh file {str(mesh_path)!r} does not exist")
        scale = _floats(shape.get("scale", "1 1 1"), where, "scale")
        if len(scale) == 1:
            scale = scale * 3
        if len(scale) != 3 or not all(s > 0.0 for s in scale):
            raise MeshLoadError(f"{where}: mesh scale must be 1 or 3 positive numbers, got {shape.get('scale')!r}")
        return UrdfGeometry("mesh", mesh_path, tuple(scale), (), transform)
    counts = {"box": ("size", 3), "cylinder": (("radius", "length"), 2), "sphere": ("radius", 1)}
    if shape.tag not in counts:
        raise MeshLoadError(f"{where}: unsupported <{tag}> geometry <{shape.tag}>")
    names, n = counts[shape.tag]
    if isinstance(names, tuple):
        size = tuple(_float_attr(shape, k, where) for k in names)
    else:
        size = tuple(_floats(shape.get(names, ""), where, names))
    if len(size) != n or not all(s > 0.0 for s in size):
        raise MeshLoadError(f"{where}: <{shape.tag}> needs {n} positive number(s), got {size}")
    return UrdfGeometry(shape.tag, None, (1.0, 1.0, 1.0), size, transform)


def _origin(element: ET.Element | None, where: str) -> np.ndarray:
    if element is None:
        return np.eye(4)
    xyz = _floats(element.get("xyz", "0 0 0"), where, "origin xyz")
    rpy = _floats(element.get("rpy", "0 0 0"), where, "origin rpy")
    if len(xyz) != 3 or len(rpy) != 3:
        raise MeshLoadError(f"{where}: <origin> xyz and rpy need 3 numbers each")
    matrix = trimesh.transformations.euler_matrix(*rpy, axes="sxyz")  # URDF: fixed-axis roll, pitch, yaw
    matrix[:3, 3] = xyz
    return matrix


def _material_rgba(material: ET.Element | None, named: dict[str, ET.Element], where: str) -> np.ndarray | None:
    if material is None:
        return None
    color = material.find("color")
    if color is None and material.get("name") in named:
        color = named[material.get("name")].find("color")
    if color is None or color.get("rgba") is None:
        return None
    rgba = _floats(color.get("rgba"), where, "color rgba")
    if len(rgba) != 4:
        raise MeshLoadError(f"{where}: <color rgba> needs 4 numbers, got {color.get('rgba')!r}")
    return _as_rgba(rgba)


def _floats(text: str, where: str, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise MeshLoadError(f"{where}: {what} {text!r} is not a list of numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise MeshLoadError(f"{where}: {what} {text!r} is not finite")
    return values


def _float_attr(element: ET.Element, key: str, where: str) -> float:
    values = _floats(element.get(key, ""), where, f"<{element.tag} {key}>")
    if len(values) != 1:
        raise MeshLoadError(f"{where}: <{element.tag}> needs one number in {key!r}, got {element.get(key)!r}")
    return values[0]


# --------------------------------------------------------------------------------------------
# URDF -> object


def load_urdf_object_asset(
    path: str | Path, config: ObjectLoadConfig = ObjectLoadConfig(), name: str | None = None
) -> ObjectAsset:
    """Load a single-link URDF file as an object (see the module docstring for what is read).

    Args:
        path: The URDF file; mesh paths in it are relative to its folder.
        config: Density (used only without a URDF mass) and CoACD settings; ``scale`` is ignored.
        name: Object name; defaults to the file stem.

    Raises:
        MeshLoadError: Broken URDF, missing or unreadable mesh file, degenerate geometry, or a
            size outside ``KEEP_EXTENT_RANGE_M``. The message names the file.
    """
    urdf = parse_urdf(path)
    source = str(urdf.path)
    name = urdf.path.stem if name is None else name
    visual_meshes, file_rgba = [], None
    for geom in urdf.visuals:
        mesh, rgba = _geometry_mesh(geom, source)
        visual_meshes.append(mesh)
        file_rgba = rgba if file_rgba is None else file_rgba
    visual = trimesh.util.concatenate(visual_meshes) if len(visual_meshes) > 1 else visual_meshes[0]
    extent = float(np.max(visual.extents))
    lo, hi = KEEP_EXTENT_RANGE_M
    if not lo <= extent <= hi:
        raise MeshLoadError(
            f"URDF file {source!r}: its visual geometry has a longest extent of {extent:.4g} m, outside "
            f"[{lo}, {hi}] m (URDF units are metres; check the mesh scale)"
        )

    with np.errstate(divide="ignore", invalid="ignore"):
        work = repair_mesh(trimesh.Trimesh(visual.vertices, visual.faces, process=False))
    if len(work.faces) == 0:
        raise MeshLoadError(f"URDF file {source!r}: the visual mesh has only degenerate faces")
    props = mass_properties(work, config.density_kg_m3, source)
    mass = props.mass_kg if urdf.mass_kg is None else urdf.mass_kg
    inertia = props.inertia_kg_m2 * (mass / props.mass_kg)
    com = props.center_of_mass_m
    work.apply_translation(-com)

    decompose = dict(
        threshold=config.coacd_threshold, max_convex_hulls=config.max_convex_hulls,
        max_concavity=config.coacd_max_concavity_m,
    )
    hulls: list[np.ndarray] = []
    if not urdf.collisions:
        hulls += convex_decomposition(work, **decompose)
    for geom in urdf.collisions:
        mesh, _ = _geometry_mesh(geom, source)
        mesh.apply_translation(-com)
        with np.errstate(divide="ignore", invalid="ignore"):
            mesh = repair_mesh(mesh)
        what = f"collision mesh {str(geom.mesh_path or geom.kind)!r} of URDF file {source!r}"
        if len(mesh.faces) == 0:
            raise MeshLoadError(f"{what} has only degenerate faces")
        hulls += collision_pieces(mesh, what, decompose)

    if urdf.rgba is not None:
        color = urdf.rgba
    elif file_rgba is not None:
        color = file_rgba
    else:
        color = _default_color(name)
    return ObjectAsset(
        name=name,
        vertices_m=_frozen(work.vertices, np.float64),
        faces=_frozen(work.faces, np.int32),
        hulls_m=tuple(_frozen(h, np.float64) for h in hulls),
        mass_kg=float(mass),
        inertia_kg_m2=_frozen(inertia, np.float64),
        rgba=_frozen(color, np.float64),
        source=source,
        friction=1.0 if urdf.friction is None else float(urdf.friction),
    )


def _geometry_mesh(geom: UrdfGeometry, source: str) -> tuple[trimesh.Trimesh, np.ndarray | None]:
    """The geometry as a mesh in the link frame [m] (scale, then origin), and its file colour."""
    rgba = None
    if geom.kind == "mesh":
        try:
            mesh, rgba = read_mesh_file(geom.mesh_path)
        except MeshLoadError as exc:
            raise MeshLoadError(f"URDF file {source!r}: {exc}") from exc
        mesh.apply_transform(np.diag([*geom.scale, 1.0]))
    elif geom.kind == "box":
        mesh = trimesh.creation.box(extents=geom.size)
    elif geom.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=geom.size[0], height=geom.size[1], sections=32)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=geom.size[0])
    mesh.apply_transform(geom.transform)
    if float(np.max(mesh.extents)) <= 0.0:
        raise MeshLoadError(f"URDF file {source!r}: geometry {str(geom.mesh_path or geom.kind)!r} is degenerate")
    return mesh, rgba
