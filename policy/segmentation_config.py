"""Parameters of the depth-based instance segmentation (:mod:`policy.instance_segmentation`)
and the default world-frame workspace box around the cell's pick area.

Shared by its stages: the support-plane fit (:mod:`policy.support_plane`) and the image-grid
clustering (:mod:`policy.instance_clustering`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zerograsp_env.scene import CellLayout

__all__ = ["REFERENCE_PIXELS", "DepthSegmentationConfig", "workspace_from_layout"]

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
