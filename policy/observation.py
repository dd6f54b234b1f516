"""Turn an env observation into the network's per-object input (what a real robot has).

Uses only the RGB-D image, the intrinsics and the instance masks; points are in the CAMERA
frame (OpenCV axes, metres), as the network expects.
"""

from __future__ import annotations

import numpy as np

from zerograsp_env.camera import unproject_pixels

__all__ = ["scene_from_arrays", "scene_from_observation"]


def scene_from_observation(obs: dict, max_points: int = 2048, min_pixels: int = 50, seed: int = 0) -> dict:
    """The scene dict of :func:`policy.model.build_batch` from a ``ZeroGraspPick-v0`` observation.

    Args:
        obs: Observation (``rgb``, ``depth``, ``segmentation``, ``intrinsics``).
        max_points: Each object's observed points are subsampled to at most this many.
        min_pixels: Objects with fewer valid mask pixels are skipped.
        seed: Seed of the subsampling.

    Returns:
        See :func:`scene_from_arrays`.
    """
    return scene_from_arrays(obs["rgb"], obs["depth"], obs["segmentation"], obs["intrinsics"],
                             max_points, min_pixels, np.random.default_rng(seed))


def scene_from_arrays(rgb: np.ndarray, depth_m: np.ndarray, masks: np.ndarray, intrinsics: np.ndarray,
                      max_points: int, min_pixels: int, rng: np.random.Generator) -> dict:
    """The network's scene dict from an RGB-D image and instance masks.

    Args:
        rgb: (H, W, 3) uint8 image.
        depth_m: (H, W) z-depth [m], 0 = no measurement.
        masks: (H, W) int instance labels, 0 = background.
        intrinsics: (3, 3) pinhole intrinsics.
        max_points: Each object's observed points are subsampled to at most this many.
        min_pixels: Objects with fewer valid mask pixels are skipped.
        rng: Generator of the subsampling (one draw per subsampled object, in label order).

    Returns:
        ``{"rgb", "depth", "segmentation", "intrinsics", "objects": [{"label", "partial_points" (P, 3),
        "partial_colors" (P, 3) in [0, 1]}, ...]}``, points in the camera frame [m] in row-major
        pixel order (as ``zerograsp_env.camera.depth_to_points_camera`` with the label's mask).

    Raises:
        ValueError: ``masks`` or ``rgb`` not of the depth image's height and width.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    seg = np.asarray(masks)
    K = np.asarray(intrinsics, dtype=np.float64)
    rgb = np.asarray(rgb)
    if seg.shape != depth.shape or rgb.shape[:2] != depth.shape:
        raise ValueError(f"masks / rgb: expected shape {depth.shape} / {depth.shape + (3,)}, found {seg.shape} / {rgb.shape}")
    w = depth.shape[1]
    # one pass over the image: the measured object pixels in row-major order, grouped by label
    # (a stable sort keeps the row-major order within a label, that of ``np.nonzero(mask)``)
    pix = np.flatnonzero((seg > 0) & (depth > 0))
    pix_label = seg.reshape(-1)[pix]
    order = np.argsort(pix_label, kind="stable")
    pix, pix_label = pix[order], pix_label[order]
    objects = []
    for label in np.unique(seg[seg > 0]):
        lo, hi = np.searchsorted(pix_label, label, "left"), np.searchsorted(pix_label, label, "right")
        if hi - lo < min_pixels:
            continue
        v, u = np.divmod(pix[lo:hi], w)
        pts = unproject_pixels(u, v, depth[v, u], K)  # = depth_to_points_camera(depth, K, mask)
        cols = rgb[v, u].astype(np.float32) / 255.0
        if len(pts) > max_points:
            sel = np.sort(rng.choice(len(pts), max_points, replace=False))
            pts, cols = pts[sel], cols[sel]
        objects.append({"label": int(label), "partial_points": pts.astype(np.float32), "partial_colors": cols})
    return {"rgb": rgb, "depth": depth, "segmentation": seg, "intrinsics": K, "objects": objects}
