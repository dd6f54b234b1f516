"""What one attempt shows in a recording: the observation and the policy's decision.

Functions of :class:`~zerograsp_env.recording.TrialRecorder` that log, on an
``rr.RecordingStream`` at its current time, one observation of ``ZeroGraspPick-v0`` and one
:class:`~zerograsp_env.policies.PolicyOutput` (entity paths as in the
:mod:`zerograsp_env.recording` docstring):

* :func:`log_camera`: camera pose and intrinsics, colour, depth and segmentation images;
* :func:`log_points`: the policy's point cloud coloured from the image (or the depth
  unprojected when the policy gives none), at most :data:`MAX_POINTS` points;
* :func:`log_policy_state`: the policy's instance masks and per-object reconstructions;
* :func:`log_grasps`: candidate, refined, rejected (one entity per reason) and chosen grasps as
  gripper glyphs, at most :data:`MAX_GRASPS` per entity.

An entity the previous attempt drew but this one has nothing for is cleared, so scrubbing the
timeline never shows a stale grasp or mask.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from .camera import depth_to_points_world, project_points
from .drawing import PALETTE, gripper_line_strips, mat_to_quat_xyzw, score_colors
from .grasp import Grasp
from .policies import PolicyOutput

__all__ = ["MAX_GRASPS", "MAX_POINTS", "log_camera", "log_grasps", "log_points", "log_policy_state"]

#: Point clouds are subsampled to at most this many points.
MAX_POINTS = 30_000
#: At most this many candidate (and rejected) grasps are drawn per attempt.
MAX_GRASPS = 50

_CHOSEN_RGB = (40, 220, 60)
_REJECTED_RGB = (150, 150, 150)


def log_camera(rec: rr.RecordingStream, obs: dict, jpeg_quality: int | None = None) -> None:
    """``world/camera`` (pose, pinhole) and its ``rgb`` / ``depth`` / ``segmentation`` images.

    Args:
        jpeg_quality: If set (1-100), the colour image is stored JPEG-compressed.
    """
    K = np.asarray(obs["intrinsics"], dtype=float)
    T = np.asarray(obs["cam_to_world"], dtype=float)
    rgb = np.asarray(obs["rgb"])
    H, W = rgb.shape[:2]
    rec.log(
        "world/camera",
        rr.Transform3D(translation=T[:3, 3], quaternion=rr.Quaternion(xyzw=mat_to_quat_xyzw(T[:3, :3]))),
        rr.Pinhole(image_from_camera=K, resolution=[W, H], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1),
    )
    image = rr.Image(rgb)
    rec.log("world/camera/rgb", image if jpeg_quality is None else image.compress(int(jpeg_quality)))
    if "depth" in obs:
        rec.log("world/camera/depth", rr.DepthImage(np.asarray(obs["depth"], dtype=np.float32), meter=1.0))
    if "segmentation" in obs:
        seg = np.asarray(obs["segmentation"])
        rec.log("world/camera/segmentation", rr.SegmentationImage(seg.astype(np.uint16), opacity=0.5))


def log_points(rec: rr.RecordingStream, obs: dict, output: PolicyOutput | None) -> None:
    """``world/points``: ``output.points_world_m`` coloured by the pixel each projects to (grey
    outside the image), else the valid depth pixels unprojected; nothing without either."""
    K = np.asarray(obs["intrinsics"], dtype=float)
    T = np.asarray(obs["cam_to_world"], dtype=float)
    rgb = np.asarray(obs["rgb"])
    H, W = rgb.shape[:2]
    pts = None if output is None else output.points_world_m
    if pts is not None and len(np.asarray(pts)):
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        uv, z = project_points(pts, K, T)
        uv = np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0)
        u = np.round(uv[:, 0]).astype(np.int64)
        v = np.round(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        colors = np.full((len(pts), 3), 180, dtype=np.uint8)
        colors[inside] = rgb[v[inside], u[inside]]
    elif "depth" in obs:
        depth = np.asarray(obs["depth"])
        idx = np.flatnonzero(depth > 0)
        if len(idx) > MAX_POINTS:  # subsample the pixels before unprojecting
            idx = idx[np.linspace(0, len(idx) - 1, MAX_POINTS).astype(np.int64)]
        mask = np.zeros(depth.shape, dtype=bool)
        mask.flat[idx] = True
        pts = depth_to_points_world(depth, K, T, mask)
        vv, uu = np.nonzero(mask)  # same pixel order as depth_to_points_world
        colors = rgb[vv, uu]
    else:
        return
    if len(pts) > MAX_POINTS:
        idx = np.linspace(0, len(pts) - 1, MAX_POINTS).astype(np.int64)
        pts, colors = pts[idx], colors[idx]
    rec.log("world/points", rr.Points3D(pts.astype(np.float32), colors=colors, radii=0.002))


def log_policy_state(rec: rr.RecordingStream, output: PolicyOutput | None, previous_labels: set[int]) -> set[int]:
    """``world/camera/policy_masks`` and ``world/reconstruction/<label>`` (cleared when absent).

    Args:
        previous_labels: Reconstruction labels the previous attempt logged (cleared unless
            logged again).

    Returns:
        The reconstruction labels logged now.
    """
    masks = getattr(output, "masks", None) if output is not None else None
    if masks is not None:
        rec.log("world/camera/policy_masks", rr.SegmentationImage(np.asarray(masks).astype(np.uint16), opacity=0.5))
    else:
        rec.log("world/camera/policy_masks", rr.Clear(recursive=False))
    recons = list(getattr(output, "reconstructions", []) or []) if output is not None else []
    labels: set[int] = set()
    for r in recons:
        pts = np.asarray(r.get("points_world_m", np.zeros((0, 3))), dtype=np.float32).reshape(-1, 3)
        lab = int(r.get("label", len(labels)))
        labels.add(lab)
        if len(pts) > MAX_POINTS:
            pts = pts[np.linspace(0, len(pts) - 1, MAX_POINTS).astype(np.int64)]
        color = PALETTE[lab % len(PALETTE)]
        rec.log(f"world/reconstruction/{lab}", rr.Points3D(pts, colors=np.tile(color, (len(pts), 1)), radii=0.0015))
    for lab in previous_labels - labels:
        rec.log(f"world/reconstruction/{lab}", rr.Clear(recursive=False))
    return labels


def _log_strips(rec: rr.RecordingStream, path: str, grasps: list[Grasp], colors: np.ndarray, radius: float) -> None:
    if not grasps:
        rec.log(path, rr.Clear(recursive=False))
        return
    strips = np.concatenate([np.stack(gripper_line_strips(g)) for g in grasps]).astype(np.float32)  # (4G, 2, 3)
    rec.log(path, rr.LineStrips3D(strips, colors=np.repeat(colors, 4, axis=0), radii=radius))


def log_grasps(rec: rr.RecordingStream, output: PolicyOutput | None, previous_reasons: set[str]) -> set[str]:
    """``world/grasps/candidates | refined | chosen`` and ``world/grasps/rejected/<reason>``.

    Candidates and refined grasps are coloured by score (:func:`score_colors`), rejected ones
    grey, the chosen one green; a TextLog line on ``log`` counts the rejections by reason.

    Args:
        previous_reasons: Rejection reasons logged so far (their entities are cleared when this
            attempt has none of that reason).

    Returns:
        The rejection reasons logged so far, this attempt's included.
    """
    cand = list(output.candidates[:MAX_GRASPS]) if output is not None else []
    _log_strips(rec, "world/grasps/candidates", cand, score_colors(np.array([g.score for g in cand], dtype=float)),
                0.0008)
    refined = list(getattr(output, "refined", []) or [])[:MAX_GRASPS] if output is not None else []
    _log_strips(rec, "world/grasps/refined", refined, score_colors(np.array([g.score for g in refined], dtype=float)),
                0.0008)
    rejected = list(output.rejected) if output is not None else []
    by_reason: dict[str, list[Grasp]] = {}
    for g, reason in rejected:
        by_reason.setdefault(str(reason), []).append(g)
    for reason in sorted(set(by_reason) | previous_reasons):
        rej = by_reason.get(reason, [])[:MAX_GRASPS]
        _log_strips(rec, f"world/grasps/rejected/{reason}", rej,
                    np.tile(_REJECTED_RGB, (len(rej), 1)).astype(np.uint8), 0.0005)
    chosen = [output.grasp] if output is not None and output.grasp is not None else []
    _log_strips(rec, "world/grasps/chosen", chosen, np.array([_CHOSEN_RGB] * len(chosen), dtype=np.uint8), 0.002)
    if rejected:
        counts: dict[str, int] = {}
        for _, reason in rejected:
            counts[str(reason)] = counts.get(str(reason), 0) + 1
        summary = ", ".join(f"{n} {r}" for r, n in sorted(counts.items(), key=lambda kv: -kv[1]))
        rec.log("log", rr.TextLog(f"rejected grasps: {summary}", level=rr.TextLogLevel.DEBUG))
    return previous_reasons | set(by_reason)
