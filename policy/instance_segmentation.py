"""Class-agnostic instance masks from a depth image (no simulator segmentation), optionally
sharpened by the colour image.

What a real robot can do with one calibrated RGB-D view of its pick area:

1. **Unproject** the z-depth to 3-D points in the world frame (OpenCV camera axes: x right,
   y down, z forward; ``cam_to_world`` as in :mod:`zerograsp_env.camera`).
2. **Workspace crop**: keep the points inside an axis-aligned box of the world frame (the robot
   knows its pick area; the default is the :class:`~zerograsp_env.scene.CellLayout` pick area
   grown by a margin, which leaves the drop bin out).
3. **Support plane**: a deterministic RANSAC plane fit (seeded :class:`numpy.random.Generator`)
   on the workspace points, restricted to planes within ``max_plane_tilt_deg`` of horizontal,
   refined by total least squares on its inliers. The table's height and tilt are estimated,
   never assumed. Points more than ``min_height_above_plane_m`` above it are *seed*
   foreground; points between ``fringe_height_m`` and that are *fringe* (the bottom rim of an
   object, which only joins an object it touches).
4. **Clustering** on the image grid: two 8-neighbour pixels are connected when both are
   foreground and their 3-D points are closer than ``max(connect_distance_m,
   connect_pixel_factor * z / f)`` (depth discontinuities split objects; the second term
   follows the pixel footprint, so the rule holds at any resolution). Objects that touch
   without a depth jump form a concave valley in the surface seen by the camera; *crease*
   pixels at the bottom of such valleys (``crease_ratio``; on lightly smoothed points,
   isolated ones dropped as noise, lines dilated by a pixel) are taken out, the seeds are
   split into connected components (:func:`scipy.sparse.csgraph.connected_components`), and
   crease and fringe pixels then join the component they connect to (breadth first).
   When an ``rgb`` image is given, an edge is also cut where the chromaticity jumps
   (``max_chroma_difference``), and components split by a crease merge again when their mean
   colours match (``merge_chroma_difference``: a dumbbell stays one object).
5. Components smaller than ``min_pixels`` (given at 640 x 480, scaled with the pixel count)
   are dropped, no-return pixels surrounded by one object join it (``fill_dropouts``), and the
   objects are labelled 1..K by decreasing pixel count.

Everything is vectorised numpy / scipy; nothing is kept between calls and the result is
deterministic for a given input and config. This module holds the pipeline (steps 1-3 and the
public API); the stages live in :mod:`policy.segmentation_config` (parameters, workspace),
:mod:`policy.support_plane` (step 3's plane fit) and :mod:`policy.instance_clustering`
(steps 4-5).
"""

from __future__ import annotations

import numpy as np

from zerograsp_env.camera import depth_to_points_organised, organised_points_at

from .instance_clustering import cluster_instances, fill_dropouts
from .segmentation_config import REFERENCE_PIXELS, DepthSegmentationConfig, workspace_from_layout  # noqa: F401
from .support_plane import PlaneFit, fit_support_plane

__all__ = [
    "DepthSegmentationConfig",
    "PlaneFit",
    "fit_support_plane",
    "instance_iou",
    "segment_instances",
    "segment_observation",
    "workspace_from_layout",
]


def _check_inputs(depth_m, intrinsics, cam_to_world, rgb):
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"depth_m: expected shape (H, W), found {depth.shape}")
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics: expected shape (3, 3), found {K.shape}")
    T = np.asarray(cam_to_world, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"cam_to_world: expected shape (4, 4), found {T.shape}")
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (*depth.shape, 3):
            raise ValueError(f"rgb: expected shape {(*depth.shape, 3)}, found {rgb.shape}")
    return depth.astype(np.float64), K, T, rgb


def segment_instances(
    depth_m: np.ndarray,
    intrinsics: np.ndarray,
    cam_to_world: np.ndarray,
    config: DepthSegmentationConfig = DepthSegmentationConfig(),
    rgb: np.ndarray | None = None,
) -> np.ndarray:
    """Instance label image from one depth image (see the module docstring for the pipeline).

    Args:
        depth_m: (H, W) metric z-depth [m] along the optical axis; <= 0 or non-finite means
            no return (never foreground).
        intrinsics: (3, 3) pinhole matrix K [px] (OpenCV convention, pixel centres at integers).
        cam_to_world: (4, 4) camera pose in the world frame, OpenCV camera axes (x right,
            y down, z forward) [m].
        config: Workspace, plane and clustering parameters.
        rgb: Optional (H, W, 3) colour image (uint8 or float in [0, 255]), registered with
            the depth; without it the masks come from depth alone. With it, the colour cues of
            ``config.max_chroma_difference`` / ``merge_chroma_difference`` apply.

    Returns:
        (H, W) int32 labels: 0 background (no return, outside the workspace, on or below the
        support plane, or in a dropped small component), 1..K objects ordered by decreasing
        pixel count (ties: the component whose first pixel in row-major order comes first).
        All zeros when no support plane is found.

    Raises:
        ValueError: Wrong input shapes (the message gives the expected and found shapes).
    """
    depth, K, T, rgb = _check_inputs(depth_m, intrinsics, cam_to_world, rgb)
    H, W = depth.shape
    labels = np.zeros((H, W), dtype=np.int32)
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return labels

    # 1. unproject every pixel to the world (invalid ones get z = 0 and are masked out below)
    z = np.where(valid, depth, 0.0)
    world = depth_to_points_organised(z, K, T)  # (H, W, 3), contiguous coordinate planes

    # 2. workspace crop
    lo, hi = np.asarray(config.workspace_min_m), np.asarray(config.workspace_max_m)
    inside = valid.copy()
    for i in range(3):
        inside &= (world[..., i] >= lo[i]) & (world[..., i] <= hi[i])
    at = np.flatnonzero(inside)  # flat pixel indices of the workspace points, row-major
    if len(at) < 3:
        return labels

    # 3. support plane, foreground = clearly above it
    pts_inside = organised_points_at(world, at)  # (N, 3)
    plane = fit_support_plane(pts_inside, config)
    if plane is None:
        return labels
    height = plane.height(pts_inside)  # (N,) [m]
    above = height > config.min_height_above_plane_m
    if not above.any():
        return labels
    fg = np.zeros(H * W, dtype=bool)
    fg[at[above]] = True
    fg = fg.reshape(H, W)
    fringe = np.zeros(H * W, dtype=bool)
    if config.fringe_height_m is not None:
        fringe[at[(height > config.fringe_height_m) & ~above]] = True
    fringe = fringe.reshape(H, W)

    # Steps 4-5 only need the foreground's bounding box (plus the growth margin).
    scale = W / 640.0
    radius = max(1, round(config.crease_radius_px * scale))
    grow = 2 * radius + 2 + round(config.fringe_grow_px * scale)
    rows_fg, cols_fg = np.flatnonzero(fg.any(axis=1)), np.flatnonzero(fg.any(axis=0))
    v0, v1 = max(0, rows_fg[0] - grow - 1), min(H, rows_fg[-1] + grow + 2)
    u0, u1 = max(0, cols_fg[0] - grow - 1), min(W, cols_fg[-1] + grow + 2)
    crop = (slice(v0, v1), slice(u0, u1))
    labels[crop] = cluster_instances(
        np.moveaxis(world[crop], -1, 0), z[crop], fg[crop], fringe[crop], None if rgb is None else rgb[crop], K, T[:3, 3],
        radius, grow, (H, W), config,
    )
    if config.fill_dropouts:
        labels[crop] = fill_dropouts(labels[crop], valid[crop])
    return labels


def segment_observation(
    obs: dict, config: DepthSegmentationConfig = DepthSegmentationConfig(), use_rgb: bool = False
) -> np.ndarray:
    """:func:`segment_instances` on a ``ZeroGraspPick-v0`` observation (``depth``, ``intrinsics``,
    ``cam_to_world``, and ``rgb`` when ``use_rgb``); never reads ``obs["segmentation"]``.

    Returns:
        (H, W) int32 labels, a drop-in replacement for ``obs["segmentation"]``.
    """
    return segment_instances(
        obs["depth"], obs["intrinsics"], obs["cam_to_world"], config, rgb=obs["rgb"] if use_rgb else None
    )


def instance_iou(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """IoU of every true instance with every predicted one.

    Args:
        pred: (H, W) int labels, 0 = background, instances 1..P.
        truth: (H, W) int labels, 0 = background, instances 1..G.

    Returns:
        (G, P) float64: entry [g - 1, p - 1] is the IoU of true label g with predicted label p
        (labels absent from an image give rows / columns of zeros).
    """
    pred, truth = np.asarray(pred), np.asarray(truth)
    if pred.shape != truth.shape or pred.ndim != 2:
        raise ValueError(f"pred, truth: expected equal (H, W) shapes, found {pred.shape}, {truth.shape}")
    if (pred.size and pred.min() < 0) or (truth.size and truth.min() < 0):
        raise ValueError("labels must be non-negative")
    P, G = int(pred.max(initial=0)), int(truth.max(initial=0))
    joint = np.bincount((truth.astype(np.int64) * (P + 1) + pred).ravel(), minlength=(G + 1) * (P + 1))
    joint = joint.reshape(G + 1, P + 1)
    inter = joint[1:, 1:].astype(np.float64)
    union = joint[1:].sum(axis=1)[:, None] + joint[:, 1:].sum(axis=0)[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
