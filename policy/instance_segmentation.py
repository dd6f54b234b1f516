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
deterministic for a given input and config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components

from zerograsp_env.scene import CellLayout

__all__ = [
    "DepthSegmentationConfig",
    "PlaneFit",
    "fit_support_plane",
    "instance_iou",
    "segment_instances",
    "segment_observation",
    "workspace_from_layout",
]

#: Image size at which :attr:`DepthSegmentationConfig.min_pixels` is given.
REFERENCE_PIXELS = 640 * 480


def workspace_from_layout(
    layout: CellLayout | None = None,
    margin_m: float = 0.1,
    z_range_m: tuple[float, float] = (-0.1, 0.4),
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """World-frame workspace box ``(min_xyz, max_xyz)`` [m] around a cell's pick area.

    Args:
        layout: The cell (default :class:`CellLayout`).
        margin_m: Growth of the pick area on each side in x and y [m]; objects may settle a
            little outside it. The drop bin lies far outside (it must stay excluded).
        z_range_m: (min, max) world z of the box [m]; generous, since the support plane is
            estimated rather than assumed at z = 0.
    """
    layout = CellLayout() if layout is None else layout
    cx, cy = layout.pick_center_m
    hx, hy = layout.pick_half_size_m
    lo = (cx - hx - margin_m, cy - hy - margin_m, float(z_range_m[0]))
    hi = (cx + hx + margin_m, cy + hy + margin_m, float(z_range_m[1]))
    return lo, hi


_DEFAULT_WORKSPACE = workspace_from_layout()


@dataclass(frozen=True)
class DepthSegmentationConfig:
    """Parameters of :func:`segment_instances`.

    Pixel-valued parameters marked "at 640 px" are given for a 640-pixel-wide image and scaled
    by ``W / 640`` (rounded, at least 1 where a radius must be positive).

    Attributes:
        workspace_min_m: (3,) lower corner of the world-frame workspace box [m]. Default: the
            pick area of :class:`~zerograsp_env.scene.CellLayout` grown by 10 cm in x and y,
            z >= -0.1 m (:func:`workspace_from_layout`); the drop bin lies outside.
        workspace_max_m: (3,) upper corner of that box [m] (default z <= 0.4 m).
        up_world: (3,) direction opposite to gravity in the world frame (need not be unit).
        max_plane_tilt_deg: Only support planes whose normal is within this angle of
            ``up_world`` are accepted [deg] (a large box face is never the table).
        ransac_iterations: Number of 3-point plane hypotheses.
        ransac_inlier_threshold_m: Point-to-plane distance of a plane inlier [m].
        ransac_score_points: Hypotheses are scored on at most this many workspace points (a
            seeded subsample).
        ransac_refine_points: The least-squares refinement uses at most this many workspace
            points (a seeded subsample; plenty for a plane, and it bounds the cost).
        ransac_refine_iterations: Least-squares refinements (fit to inliers, re-select inliers).
        ransac_seed: Seed of the RANSAC generator; results are deterministic.
        min_plane_inliers: Fewer plane inliers (among the refinement points) than this -> no
            plane, hence no instances.
        min_height_above_plane_m: Points higher than this above the plane are seed
            foreground [m] (clean depth: the plane fit is good to about 1 mm; the D435-like
            noise of the env has sigma about 1.5 mm at 0.7 m).
        fringe_height_m: Points between this height and ``min_height_above_plane_m`` join an
            object they are connected to, but never start one [m] (recovers an object's bottom
            rim); None disables.
        fringe_grow_px: How far (8-neighbour steps, at 640 px) fringe pixels may be reached
            from seed pixels, on top of ``2 * crease radius + 2``.
        connect_distance_m: Neighbouring foreground pixels are connected when their 3-D
            distance is below ``max(connect_distance_m, connect_pixel_factor * z / f)`` [m].
        connect_pixel_factor: Multiple of the pixel footprint ``z / f`` [m] (z depth, f focal
            length [px]) allowed between connected neighbours (slanted surfaces stretch it).
        connectivity: 4 or 8 neighbours on the image grid.
        crease_ratio: A seed pixel is a crease pixel when, along one of 4 image directions, it
            lies behind the chord between its neighbours at +-``crease_radius_px`` (seen from
            the camera) by more than this fraction of the chord length [-] (0.25: a bend of
            about 50 deg); None disables crease splitting.
        crease_radius_px: Half length of that chord [px at 640 px].
        crease_smooth_px: Half width of the box filter (normalised over seed pixels) applied
            to the points before the crease test [px at 640 px]; 0 disables (depth noise).
        crease_min_neighbors: A crease pixel with fewer crease 8-neighbours is dropped (noise
            gives isolated ones; a real crease is a line).
        crease_dilate_px: The remaining crease pixels are dilated by this many pixels (not
            scaled), which closes one-pixel gaps through which two objects would merge.
        max_chroma_difference: If not None and ``rgb`` is given, an edge is also cut where the
            chromaticities ``rgb / sum(rgb)`` of its two pixels differ by more than this
            (Euclidean, in [0, sqrt(2)]); dark pixels (``chroma_min_intensity``) never cut.
            Colour cues help with uniformly coloured objects (the simulator's) and can hurt
            with textured ones: set both colour parameters to None, or pass no ``rgb``.
        merge_chroma_difference: If not None and ``rgb`` is given, two components that touch
            (split by a crease, not by a depth jump) are merged again when their mean
            chromaticities differ by less than this (one object with a concave part, e.g. a
            dumbbell or an L-block, keeps one colour; touching objects of one colour merge).
        merge_min_contact_px: Touching components need at least this many connected
            neighbour pairs across their boundary to be merge candidates.
        chroma_min_intensity: Mean channel value [0, 255] below which chromaticity is ignored.
        min_pixels: Components with fewer pixels are dropped [px, for 640 x 480; scaled by
            ``H * W / (640 * 480)``, at least 1].
        fill_dropouts: Give a no-return pixel (depth 0) the label of the majority of its valid
            8-neighbours, if that label also outnumbers the valid background neighbours.
    """

    workspace_min_m: tuple[float, float, float] = _DEFAULT_WORKSPACE[0]
    workspace_max_m: tuple[float, float, float] = _DEFAULT_WORKSPACE[1]
    up_world: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_plane_tilt_deg: float = 30.0
    ransac_iterations: int = 200
    ransac_inlier_threshold_m: float = 0.004
    ransac_score_points: int = 4000
    ransac_refine_points: int = 20000
    ransac_refine_iterations: int = 2
    ransac_seed: int = 0
    min_plane_inliers: int = 50
    min_height_above_plane_m: float = 0.007
    fringe_height_m: float | None = 0.003
    fringe_grow_px: float = 8.0
    connect_distance_m: float = 0.005
    connect_pixel_factor: float = 4.0
    connectivity: int = 8
    crease_ratio: float | None = 0.25
    crease_radius_px: float = 3.0
    crease_smooth_px: float = 1.0
    crease_min_neighbors: int = 3
    crease_dilate_px: int = 1
    max_chroma_difference: float | None = 0.1
    merge_chroma_difference: float | None = 0.05
    merge_min_contact_px: int = 3
    chroma_min_intensity: float = 30.0
    min_pixels: int = 150
    fill_dropouts: bool = True

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError(
                f"workspace_min_m / workspace_max_m: expected shape (3,), found {lo.shape}, {hi.shape}"
            )
        if not np.all(lo < hi):
            raise ValueError(f"workspace box is empty: min {tuple(lo)} !< max {tuple(hi)}")
        if np.linalg.norm(self.up_world) < 1e-9:
            raise ValueError("up_world must be a non-zero vector")
        if self.connectivity not in (4, 8):
            raise ValueError(f"connectivity: expected 4 or 8, found {self.connectivity}")
        if self.ransac_iterations < 1 or min(self.ransac_score_points, self.ransac_refine_points) < 3:
            raise ValueError("ransac_iterations must be >= 1, ransac_*_points >= 3")
        if self.fringe_height_m is not None and self.fringe_height_m > self.min_height_above_plane_m:
            raise ValueError("fringe_height_m must not exceed min_height_above_plane_m")


@dataclass(frozen=True)
class PlaneFit:
    """A support plane ``normal . p + offset = 0`` (world frame).

    Attributes:
        normal: (3,) unit normal, pointing to the side of ``up_world`` [-].
        offset: Plane offset [m]; the signed height of a point is ``normal . p + offset``.
        num_inliers: Refinement points within the inlier threshold after refinement.
    """

    normal: np.ndarray
    offset: float
    num_inliers: int

    def height(self, points_m: np.ndarray) -> np.ndarray:
        """Signed height [m] of (..., 3) points above the plane (positive on the up side)."""
        return np.asarray(points_m) @ self.normal + self.offset


def _fit_plane_lstsq(points: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least-squares plane through (N, 3) points; normal oriented along ``up``."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, eigvecs = np.linalg.eigh(centred.T @ centred)  # ascending eigenvalues
    n = eigvecs[:, 0]
    if n @ up < 0:
        n = -n
    return n, float(-n @ centroid)


def fit_support_plane(points_m: np.ndarray, config: DepthSegmentationConfig = DepthSegmentationConfig()) -> PlaneFit | None:
    """Deterministic RANSAC + least-squares fit of the dominant near-horizontal plane.

    Args:
        points_m: (N, 3) points in the world frame [m] (the workspace points).
        config: RANSAC parameters (iterations, threshold, tilt limit, seed, ...).

    Returns:
        The plane, or None when no hypothesis within the tilt limit has at least
        ``config.min_plane_inliers`` inliers.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_m: expected shape (N, 3), found {pts.shape}")
    if len(pts) < max(3, config.min_plane_inliers):
        return None
    up = np.asarray(config.up_world, dtype=np.float64)
    up = up / np.linalg.norm(up)
    rng = np.random.default_rng(config.ransac_seed)
    if len(pts) > config.ransac_refine_points:
        pts = pts[np.sort(rng.choice(len(pts), config.ransac_refine_points, replace=False))]
    sample = pts
    if len(pts) > config.ransac_score_points:
        sample = pts[np.sort(rng.choice(len(pts), config.ransac_score_points, replace=False))]
    tri = sample[rng.integers(0, len(sample), size=(config.ransac_iterations, 3))]  # (I, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
    ok &= normals @ up >= math.cos(math.radians(config.max_plane_tilt_deg))
    if not ok.any():
        return None
    normals, anchors = normals[ok], tri[ok, 0]
    offsets = -np.einsum("ij,ij->i", normals, anchors)
    thr = config.ransac_inlier_threshold_m
    counts = (np.abs(sample @ normals.T + offsets) < thr).sum(axis=0)  # (I,)
    best = int(np.argmax(counts))  # first maximum: deterministic
    n, d = normals[best], float(offsets[best])
    inliers = np.abs(pts @ n + d) < thr
    for _ in range(config.ransac_refine_iterations):
        if inliers.sum() < 3:
            break
        n, d = _fit_plane_lstsq(pts[inliers], up)
        inliers = np.abs(pts @ n + d) < thr
    if inliers.sum() < config.min_plane_inliers or n @ up < math.cos(math.radians(config.max_plane_tilt_deg)):
        return None
    return PlaneFit(normal=n, offset=d, num_inliers=int(inliers.sum()))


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

    # 1. unproject every pixel (invalid ones get z = 0 and are masked out below)
    z = np.where(valid, depth, 0.0)
    xc = (np.arange(W, dtype=np.float64)[None, :] - K[0, 2]) / K[0, 0] * z
    yc = (np.arange(H, dtype=np.float64)[:, None] - K[1, 2]) / K[1, 1] * z
    R, t = T[:3, :3], T[:3, 3]
    world = [R[i, 0] * xc + R[i, 1] * yc + R[i, 2] * z + t[i] for i in range(3)]  # 3 x (H, W)

    # 2. workspace crop
    lo, hi = config.workspace_min_m, config.workspace_max_m
    inside = valid.copy()
    for i in range(3):
        inside &= (world[i] >= lo[i]) & (world[i] <= hi[i])
    if inside.sum() < 3:
        return labels

    # 3. support plane, foreground = clearly above it
    pts_inside = np.stack([c[inside] for c in world], axis=-1)
    plane = fit_support_plane(pts_inside, config)
    if plane is None:
        return labels
    height = np.full((H, W), -np.inf)
    height[inside] = plane.height(pts_inside)
    fg = height > config.min_height_above_plane_m
    if not fg.any():
        return labels
    fringe = np.zeros((H, W), dtype=bool)
    if config.fringe_height_m is not None:
        fringe = (height > config.fringe_height_m) & ~fg

    # Steps 4-5 only need the foreground's bounding box (plus the growth margin).
    scale = W / 640.0
    radius = max(1, round(config.crease_radius_px * scale))
    grow = 2 * radius + 2 + round(config.fringe_grow_px * scale)
    rows_fg, cols_fg = np.flatnonzero(fg.any(axis=1)), np.flatnonzero(fg.any(axis=0))
    v0, v1 = max(0, rows_fg[0] - grow - 1), min(H, rows_fg[-1] + grow + 2)
    u0, u1 = max(0, cols_fg[0] - grow - 1), min(W, cols_fg[-1] + grow + 2)
    crop = (slice(v0, v1), slice(u0, u1))
    pw = np.stack([c[crop] for c in world], axis=-1)  # (h, w, 3) world points of the crop
    labels[crop] = _cluster(
        pw, z[crop], fg[crop], fringe[crop], None if rgb is None else rgb[crop], K, T[:3, 3],
        radius, grow, (H, W), config,
    )
    if config.fill_dropouts:
        labels[crop] = _fill_dropouts(labels[crop], valid[crop])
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


def _fill_dropouts(labels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Give a no-return pixel the label held by most of its valid 8-neighbours (if any).

    The label must outnumber the other labels together and, separately, the valid background
    neighbours, so dropouts along an object's silhouette are shared between it and the table.
    """
    K = int(labels.max())
    holes = ~valid
    if K == 0 or not holes.any():
        return labels
    votes = np.zeros((K + 1, *labels.shape), dtype=np.int16)  # index 0: valid background
    padded = np.pad(labels, 1, constant_values=0)
    pvalid = np.pad(valid, 1, constant_values=False)
    H, W = labels.shape
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            if dv == 0 and du == 0:
                continue
            lab = padded[1 + dv : 1 + dv + H, 1 + du : 1 + du + W]
            ok = pvalid[1 + dv : 1 + dv + H, 1 + du : 1 + du + W] & holes
            vv, uu = np.nonzero(ok)
            np.add.at(votes, (lab[vv, uu], vv, uu), 1)
    best = votes[1:].argmax(axis=0) + 1
    best_votes = np.take_along_axis(votes, best[None], axis=0)[0]
    wins = holes & (best_votes > votes[0]) & (2 * best_votes > votes[1:].sum(axis=0))
    out = labels.copy()
    out[wins] = best[wins]
    return out


def _cluster(pw, z, seed_fg, fringe, rgb, K, cam_pos, radius, grow, full_shape, config):
    """Steps 4-5 of :func:`segment_instances` on a (h, w) crop; returns its int32 labels."""
    H, W = seed_fg.shape
    H_full, W_full = full_shape
    fg = seed_fg | fringe
    labels = np.zeros((H, W), dtype=np.int32)
    # 4. connectivity graph on the image grid; optional concave-crease pixels split later
    focal = 0.5 * (abs(K[0, 0]) + abs(K[1, 1]))
    thr = np.maximum(config.connect_distance_m, config.connect_pixel_factor * z / focal)  # (H, W)
    chroma = dark = None
    if rgb is not None and (config.max_chroma_difference is not None or config.merge_chroma_difference is not None):
        c = np.asarray(rgb, dtype=np.float64)
        total = c.sum(axis=-1)
        chroma = c / np.maximum(total, 1e-9)[..., None]
        dark = total / 3.0 < config.chroma_min_intensity
    ea, eb = _grid_edges(
        pw, fg, thr, config.connectivity, None if config.max_chroma_difference is None else chroma, dark,
        config.max_chroma_difference,
    )
    crease = np.zeros((H, W), dtype=bool)
    if config.crease_ratio is not None:
        pts = pw
        smooth = round(config.crease_smooth_px * W_full / 640.0)
        if smooth > 0:  # box filter normalised over the seed pixels
            size = 2 * smooth + 1
            w = ndimage.uniform_filter(seed_fg.astype(np.float64), size=size, mode="constant")
            pts = np.stack(
                [ndimage.uniform_filter(np.where(seed_fg, pw[..., i], 0.0), size=size, mode="constant") for i in range(3)],
                axis=-1,
            ) / np.maximum(w, 1e-9)[..., None]
        crease = seed_fg & _concave_creases(pts, seed_fg, thr, cam_pos, radius, config.crease_ratio)
        if config.crease_min_neighbors > 0:  # isolated crease pixels are noise, lines are creases
            n_nb = ndimage.correlate(crease.astype(np.int16), np.ones((3, 3), np.int16), mode="constant") - crease
            crease &= n_nb >= config.crease_min_neighbors
        if config.crease_dilate_px > 0:  # close pinholes in crease lines
            crease = seed_fg & ndimage.binary_dilation(crease, iterations=config.crease_dilate_px)
    crease |= fringe
    flat_crease = crease.reshape(-1)
    seed_edge = ~flat_crease[ea] & ~flat_crease[eb]
    seeds = np.flatnonzero((fg & ~crease).reshape(-1))
    compact = np.full(H * W, -1, dtype=np.int64)
    compact[seeds] = np.arange(len(seeds))
    r, c = compact[ea[seed_edge]], compact[eb[seed_edge]]
    graph = sparse.coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(len(seeds), len(seeds)))
    _, comp = connected_components(graph, directed=False)
    flat = np.zeros(H * W, dtype=np.int64)  # component id + 1, 0 = none
    flat[seeds] = comp + 1
    if crease.any():  # crease pixels join the component they connect to (breadth-first)
        for _ in range(grow):
            grow_b = (flat[ea] > 0) & (flat[eb] == 0)
            grow_a = (flat[eb] > 0) & (flat[ea] == 0)
            if not (grow_a.any() or grow_b.any()):
                break
            flat[eb[grow_b]] = flat[ea[grow_b]]
            flat[ea[grow_a]] = flat[eb[grow_a]]

    if chroma is not None and config.merge_chroma_difference is not None:
        flat = _merge_similar_colours(flat, ea, eb, chroma.reshape(-1, 3), dark.reshape(-1), config)

    # 5. drop small components, order by decreasing size (ties: first pixel in row-major order)
    nodes = np.flatnonzero(flat)
    ids, first, sizes = np.unique(flat[nodes], return_index=True, return_counts=True)
    min_px = max(1, round(config.min_pixels * H_full * W_full / REFERENCE_PIXELS))
    kept = np.flatnonzero(sizes >= min_px)
    order = kept[np.lexsort((first[kept], -sizes[kept]))]
    new_label = np.zeros(int(ids.max()) + 1 if len(ids) else 1, dtype=np.int32)
    new_label[ids[order]] = np.arange(1, len(order) + 1, dtype=np.int32)
    labels.reshape(-1)[nodes] = new_label[flat[nodes]]
    return labels


def _merge_similar_colours(flat, ea, eb, chroma, dark, config):
    """Merge components that touch (3-D connected neighbours with different labels, i.e. split
    by a crease) when their mean chromaticities differ by less than
    ``config.merge_chroma_difference``; returns the relabelled flat component ids."""
    la, lb = flat[ea], flat[eb]
    touching = (la > 0) & (lb > 0) & (la != lb)
    if not touching.any():
        return flat
    n = int(flat.max()) + 1
    lit = (flat > 0) & ~dark
    counts = np.bincount(flat[lit], minlength=n).astype(np.float64)
    sums = [np.bincount(flat[lit], weights=chroma[lit, i], minlength=n) for i in range(3)]
    mean = np.stack(sums, axis=1).astype(np.float64) / np.maximum(counts, 1.0)[:, None]
    a, b = np.minimum(la[touching], lb[touching]), np.maximum(la[touching], lb[touching])
    pairs, contact = np.unique(a * n + b, return_counts=True)
    a, b = pairs // n, pairs % n
    similar = (
        (contact >= config.merge_min_contact_px)
        & (counts[a] > 0)
        & (counts[b] > 0)
        & (np.linalg.norm(mean[a] - mean[b], axis=1) < config.merge_chroma_difference)
    )
    if not similar.any():
        return flat
    graph = sparse.coo_matrix((np.ones(int(similar.sum()), np.int8), (a[similar], b[similar])), shape=(n, n))
    _, root = connected_components(graph, directed=False)
    root = root + 1
    root[0] = 0
    return root[flat]


_OFFSETS_8 = ((0, 1), (1, 0), (1, 1), (1, -1))


def _pair_slices(H: int, W: int, dv: int, du: int):
    """Slices ``a``, ``b`` such that ``x[b]`` is the neighbour at (+dv, +du) of ``x[a]``."""
    a = (slice(0, H - dv), slice(max(0, -du), W - max(0, du)))
    b = (slice(dv, H), slice(max(0, du), W - max(0, -du)))
    return a, b


def _grid_edges(pw, fg, thr, connectivity, chroma, dark, max_chroma):
    """Flat pixel indices (E,), (E,) of the connected neighbour pairs on the image grid."""
    H, W = fg.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols = [], []
    for dv, du in _OFFSETS_8[: 2 if connectivity == 4 else 4]:
        a, b = _pair_slices(H, W, dv, du)
        keep = fg[a] & fg[b]
        keep &= _sqdist(pw[a], pw[b]) < np.minimum(thr[a], thr[b]) ** 2
        if chroma is not None:
            cut = np.linalg.norm(chroma[a] - chroma[b], axis=-1) > max_chroma
            keep &= ~(cut & ~dark[a] & ~dark[b])
        rows.append(idx[a][keep])
        cols.append(idx[b][keep])
    return np.concatenate(rows), np.concatenate(cols)


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distance along the last axis."""
    d = a - b
    return np.einsum("...i,...i->...", d, d)


def _shift(x: np.ndarray, dv: int, du: int, fill) -> np.ndarray:
    """``y[v, u] = x[v + dv, u + du]`` (``fill`` outside the image)."""
    H, W = x.shape[:2]
    y = np.full_like(x, fill)
    a, b = _pair_slices(H, W, abs(dv), du if dv >= 0 else -du)
    if dv >= 0:
        y[a] = x[b]
    else:
        y[b] = x[a]
    return y


def _concave_creases(pw, fg, thr, cam_pos, radius, ratio):
    """(H, W) bool: pixels at the bottom of a concave valley of the surface seen by the camera.

    Along each of 4 image directions, pixel p with foreground neighbours at +-radius (on a
    continuous surface) is a crease pixel when it lies behind the chord between them, seen from
    the camera, by more than ``ratio`` times the chord length (two convex objects touching
    form such a valley; a flat or convex surface never does).
    """
    ray = pw - cam_pos
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True) + 1e-300
    out = np.zeros(fg.shape, dtype=bool)
    for dv, du in _OFFSETS_8:
        sv, su = dv * radius, du * radius
        p_minus, p_plus = _shift(pw, -sv, -su, np.nan), _shift(pw, sv, su, np.nan)
        ok = fg & _shift(fg, -sv, -su, False) & _shift(fg, sv, su, False)
        reach = 1.5 * radius * thr
        with np.errstate(invalid="ignore"):
            ok &= (_sqdist(p_plus, pw) < reach**2) & (_sqdist(p_minus, pw) < reach**2)
            chord = np.sqrt(_sqdist(p_plus, p_minus))
            behind = np.einsum("...i,...i->...", pw - 0.5 * (p_plus + p_minus), ray)
            out |= ok & (behind > ratio * chord)
    return out
