"""Geometry for drawing the cell: MuJoCo geoms as triangle meshes, gripper glyphs, colours.

Pure geometry, no viewer: :mod:`zerograsp_env.recording` sends these meshes and polylines to
Rerun, :mod:`policy.data.preview` projects the glyphs into matplotlib figures.

* :func:`gripper_line_strips`: the GraspNet-style gripper glyph of a grasp (four polylines).
* :func:`geom_trimesh`, :func:`geom_rgba`, :func:`geom_signature`: one geom of an
  ``mujoco.MjModel`` as a mesh in its own frame, its colour, and a cheap identity of its drawing
  (to tell whether a body must be drawn again).
* :func:`score_colors`, :data:`PALETTE`: colours by grasp score and per object label.
"""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np
import trimesh

from .grasp import Grasp
from .hand import HandGeometry

__all__ = [
    "PALETTE",
    "geom_rgba",
    "geom_signature",
    "geom_trimesh",
    "gripper_line_strips",
    "mat_to_quat_xyzw",
    "quat_xyzw",
    "score_colors",
]

#: Twelve distinct colours for object labels (cycled).
PALETTE = np.array(
    [
        (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
        (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 190), (0, 128, 128), (170, 110, 40),
    ],
    dtype=np.uint8,
)


# ---------------------------------------------------------------------------- grasp glyphs
def gripper_line_strips(grasp: Grasp, hand: HandGeometry = HandGeometry()) -> list[np.ndarray]:
    """World-frame polylines of a GraspNet-style gripper glyph for ``grasp``.

    In the gripper frame (x approach, y closing, origin at the TCP), with ``w = grasp.width_m``,
    ``tip = hand.pad_half_length_m`` and ``base = tip - hand.finger_length_m``:

    0. finger +y: ``(base, +w/2, 0) -> (tip, +w/2, 0)`` (the Panda's left finger),
    1. finger -y: ``(base, -w/2, 0) -> (tip, -w/2, 0)``,
    2. palm bar: ``(base, -w/2, 0) -> (base, +w/2, 0)``,
    3. approach stem: ``(base, 0, 0) -> (base - hand.palm_depth_m, 0, 0)``.

    The fingers are drawn on their inner faces, so the glyph's opening equals the width.

    Returns:
        Four (2, 3) float64 arrays, world frame [m].
    """
    tip = hand.pad_half_length_m
    base = tip - hand.finger_length_m
    w = float(grasp.width_m) / 2
    stem = base - hand.palm_depth_m
    local = [
        np.array([[base, w, 0.0], [tip, w, 0.0]]),
        np.array([[base, -w, 0.0], [tip, -w, 0.0]]),
        np.array([[base, -w, 0.0], [base, w, 0.0]]),
        np.array([[base, 0.0, 0.0], [stem, 0.0, 0.0]]),
    ]
    R = np.asarray(grasp.rotation_world, dtype=float)
    p = np.asarray(grasp.position_world_m, dtype=float)
    return [pts @ R.T + p for pts in local]


def score_colors(scores: np.ndarray) -> np.ndarray:
    """(G, 3) uint8 colours from blue (lowest score) to red (highest); all red if they are equal,
    all mid-purple if none is finite, non-finite scores blue."""
    s = np.asarray(scores, dtype=float)
    finite = np.isfinite(s)
    if not finite.any():
        t = np.full(len(s), 0.5)
    else:
        lo, hi = float(s[finite].min()), float(s[finite].max())
        t = np.where(finite, (s - lo) / (hi - lo), 0.0) if hi > lo else np.ones(len(s))
    t = np.clip(t, 0.0, 1.0)
    return np.stack([255 * t, 40 * np.ones_like(t), 255 * (1 - t)], axis=1).astype(np.uint8)


# ---------------------------------------------------------------------------- MuJoCo geoms
def quat_xyzw(quat_wxyz: np.ndarray) -> list[float]:
    """MuJoCo's (w, x, y, z) quaternion in (x, y, z, w) order."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    return [x, y, z, w]


def mat_to_quat_xyzw(R: np.ndarray) -> list[float]:
    """(x, y, z, w) quaternion of a 3x3 rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return quat_xyzw(q)


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    """(4,) uint8 colour of geom ``g`` (its material's if it has one)."""
    mat = int(model.geom_matid[g])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
    return np.clip(np.round(np.asarray(rgba) * 255), 0, 255).astype(np.uint8)


def geom_trimesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The surface of geom ``g`` in its own frame [m], or None for types that are not drawn
    (height fields, SDFs). A plane of size 0 (infinite) is drawn 4 m x 4 m, 1 mm thick."""
    t = int(model.geom_type[g])
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        # process=True welds the vertices MuJoCo duplicated per normal (5x fewer for the Panda).
        return trimesh.Trimesh(model.mesh_vert[va:va + vn], model.mesh_face[fa:fa + fn], process=True)
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if t == G.mjGEOM_ELLIPSOID:
        s = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        s.apply_scale(size)
        return s
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if t == G.mjGEOM_PLANE:
        ext = [2 * size[0] if size[0] > 0 else 4.0, 2 * size[1] if size[1] > 0 else 4.0, 1e-3]
        box = trimesh.creation.box(extents=ext)
        box.apply_translation([0, 0, -5e-4])
        return box
    return None  # hfield, sdf, ...


def geom_signature(model: mujoco.MjModel, g: int) -> tuple:
    """Cheap identity of a geom's drawing (type, size, colour, local pose, mesh content)."""
    sig = (
        int(model.geom_type[g]),
        tuple(np.round(model.geom_size[g], 9)),
        tuple(geom_rgba(model, g)),
        tuple(np.round(model.geom_pos[g], 9)),
        tuple(np.round(model.geom_quat[g], 9)),
    )
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        h = hashlib.blake2b(np.ascontiguousarray(model.mesh_vert[va:va + vn]).tobytes(), digest_size=16)
        h.update(np.ascontiguousarray(model.mesh_face[fa:fa + fn]).tobytes())
        sig += (h.hexdigest(),)
    return sig
