"""Perception stage of the depth-based policies: the observation turned into geometry.

Everything here reads only what a real robot has (depth, intrinsics, camera pose, masks):

* :class:`DepthView` / :func:`depth_view`: the organised (H, W, 3) world point image of the
  depth map (the one unprojection, :func:`zerograsp_env.camera.depth_to_points_organised`) with
  per-pixel normals on the objects;
* :func:`image_normals`: normals from neighbouring pixels of an organised point image;
* :func:`voxel_downsample`: the voxel-grid downsampling (mean point per voxel) of every policy;
* :func:`free_space_state`: is a world point free, just behind an observed surface, or unknown?

Frames: world unless a name says otherwise; lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from zerograsp_env.camera import depth_to_points_organised, project_points

__all__ = ["DepthView", "depth_view", "free_space_state", "image_normals", "voxel_downsample"]


@dataclass
class DepthView:
    """One depth observation as geometry (world frame, metres).

    Attributes:
        depth: (H, W) float32 z-depth [m], 0 = no return.
        K: (3, 3) intrinsics [px].
        cam_to_world: (4, 4) camera (OpenCV axes) to world transform.
        cam_pos: (3,) camera centre in the world [m].
        points: (H, W, 3) world point of every pixel [m] (the camera centre where depth == 0).
        normals: (H, W, 3) unit world normals towards the camera, NaN where unknown.
        seg: (H, W) int32 instance labels, 0 = background.
    """

    depth: np.ndarray
    K: np.ndarray
    cam_to_world: np.ndarray
    cam_pos: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    seg: np.ndarray


def depth_view(depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray, seg: np.ndarray) -> DepthView:
    """The :class:`DepthView` of an observation; normals only in the bounding box of the masks.

    The normals use neighbours ``step = round(W / 320)`` pixels away (at least 1).

    Args:
        depth: (H, W) float32 z-depth [m].
        K: (3, 3) intrinsics.
        cam_to_world: (4, 4) camera (OpenCV axes) to world transform.
        seg: (H, W) int32 instance labels (0 = background).
    """
    P = depth_to_points_organised(depth, K, cam_to_world)
    cam_pos = cam_to_world[:3, 3].copy()
    step = max(1, round(depth.shape[1] / 320))
    normals = np.full(P.shape, np.nan)
    rows, cols = np.nonzero(seg > 0)
    if len(rows):  # normals are only needed on objects: their bounding box
        pad = step + 2
        r0, r1 = max(0, rows.min() - pad), min(depth.shape[0], rows.max() + pad + 1)
        c0, c1 = max(0, cols.min() - pad), min(depth.shape[1], cols.max() + pad + 1)
        normals[r0:r1, c0:c1] = image_normals(P[r0:r1, c0:c1], depth[r0:r1, c0:c1], seg[r0:r1, c0:c1], cam_pos, step)
    return DepthView(depth, K, cam_to_world, cam_pos, P, normals, seg)


def image_normals(
    points: np.ndarray, depth: np.ndarray, seg: np.ndarray, cam_pos: np.ndarray, step: int
) -> np.ndarray:
    """(H, W, 3) unit normals of an organised point image, oriented towards the camera.

    Per pixel the cross product of the differences to its neighbours ``step`` pixels away
    (left/right and up/down; all four with a return, the same label and a depth jump below
    ``0.01 * step`` m), summed over its 3x3 neighbourhood (which smooths the pixel
    quantisation; at least 3 valid cross products needed). NaN where unknown, and on the
    ``step``-pixel border.

    Args:
        points: (H, W, 3) points [m] (any frame; ``cam_pos`` in the same one).
        depth: (H, W) z-depth [m], 0 = no return.
        seg: (H, W) labels.
        cam_pos: (3,) camera centre [m].
        step: Neighbour distance [px].
    """
    H, W = depth.shape
    s = step
    n = np.full((H, W, 3), np.nan)
    P = points
    c = (slice(s, H - s), slice(s, W - s))
    du = P[s:H - s, 2 * s:] - P[s:H - s, : W - 2 * s]
    dv = P[2 * s:, s:W - s] - P[: H - 2 * s, s:W - s]
    cr = np.cross(du, dv)
    d0 = depth[c]
    ok = d0 > 0
    jump = 0.01 * s
    for sl in ((slice(s, H - s), slice(2 * s, W)), (slice(s, H - s), slice(0, W - 2 * s)),
               (slice(2 * s, H), slice(s, W - s)), (slice(0, H - 2 * s), slice(s, W - s))):
        dn = depth[sl]
        ok &= (dn > 0) & (np.abs(dn - d0) < jump) & (seg[sl] == seg[c])
    cr[~ok] = 0.0
    # 3x3 box sums (zero outside) of the unnormalised cross products and of the valid count.
    box = np.ones((3, 3))
    acc = np.stack([ndimage.correlate(cr[..., k], box, mode="constant") for k in range(3)], axis=-1)
    cnt = ndimage.correlate(ok.astype(float), box, mode="constant")
    norm = np.linalg.norm(acc, axis=-1)
    good = ok & (norm > 1e-12) & (cnt >= 3)
    out = np.where(good[..., None], acc / np.maximum(norm, 1e-12)[..., None], np.nan)
    flip = np.einsum("hwi,hwi->hw", out, cam_pos - P[c]) < 0
    out[flip] *= -1.0
    n[c] = out
    return n


def voxel_downsample(
    points: np.ndarray, voxel_m: float, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Voxel-grid downsampling: the mean point (and mean normal) of every occupied voxel.

    Voxels are the cells ``floor(p / voxel_m)`` of a grid aligned with the frame's origin;
    the output is ordered by voxel index (x major, then y, then z).

    Args:
        points: (N, 3) points [m].
        voxel_m: Voxel edge [m].
        normals: Optional (N, 3) unit normals (NaN rows = unknown). A voxel's normal is the
            renormalised mean of its known normals, NaN unless that mean is longer than half
            the voxel's count of known normals (they roughly agree).

    Returns:
        ``(points (V, 3), normals (V, 3) or None)``.
    """
    if len(points) == 0:
        return points, normals
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    uniq, inv = np.unique(flat, return_inverse=True)
    cnt = np.bincount(inv, minlength=len(uniq)).astype(float)
    pts = np.stack([np.bincount(inv, points[:, k], len(uniq)) for k in range(3)], axis=1) / cnt[:, None]
    if normals is None:
        return pts, None
    good = np.all(np.isfinite(normals), axis=1)
    nz = np.where(good[:, None], normals, 0.0)
    nrm = np.stack([np.bincount(inv, nz[:, k], len(uniq)) for k in range(3)], axis=1)
    ln = np.linalg.norm(nrm, axis=1)
    agree = (ln > 0.5 * np.bincount(inv, good.astype(float), len(uniq))) & (ln > 1e-9)
    nrm = np.where(agree[:, None], nrm / np.maximum(ln, 1e-12)[:, None], np.nan)
    return pts, nrm


def free_space_state(view: DepthView, points_m: np.ndarray, tol_m: float, thickness_m: float) -> np.ndarray:
    """Free-space state of world points (..., 3) in the depth map: 0 free, 1 blocked, 2 unknown.

    Free: the camera sees a surface at or beyond the point (within ``tol_m``). Blocked: the
    point lies less than ``thickness_m`` behind an observed surface (probably inside a hidden
    part of it). Unknown: deeper behind a surface, outside the image, closer than 5 cm to the
    camera, or no depth return.

    Returns:
        int8 array of the points' leading shape.
    """
    uv, z = project_points(points_m, view.K, view.cam_to_world)
    shape = z.shape
    z, uv = z.reshape(-1), uv.reshape(-1, 2)
    H, W = view.depth.shape
    with np.errstate(invalid="ignore"):
        u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = (z > 0.05) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    state = np.full(len(z), 2, dtype=np.int8)
    ui = np.where(inside, u, 0).astype(np.int64)
    vi = np.where(inside, v, 0).astype(np.int64)
    D = view.depth[vi, ui].astype(np.float64)
    seen = inside & (D > 0)
    state[seen & (D >= z - tol_m)] = 0
    behind = z - D
    state[seen & (D < z - tol_m) & (behind < thickness_m)] = 1
    return state.reshape(shape)
