"""``vgn``: Volumetric Grasping Network (Breyer et al., CoRL 2020) with its published weights.

Stages (the network itself is :mod:`policy.vgn_network`):

1. :func:`workspace_tsdf`: a single-view TSDF of the 0.30 m workspace cube on a 40^3 grid
   (voxel 7.5 mm, truncation 4 voxels), in VGN's input encoding: each voxel centre is
   projected into the depth image (nearest pixel); ``tsdf = min(1, (observed depth - voxel
   depth) / truncation)`` where the pixel has a return and the voxel is not more than one
   truncation behind it; observed voxels with ``|tsdf| < 0.98`` get ``(tsdf + 1) / 2``
   (0.5 at the surface, > 0.5 on the camera side), all others 0. Indexed [x, y, z] in the
   workspace frame, whose axes are the world's and whose origin is the cube's corner.
2. :func:`detect_grasps`: Gaussian smoothing of the quality (sigma 1 voxel); quality kept only
   in voxels reached by 2 binary dilations of the free-side voxels (TSDF > 0.5) that do not
   enter voxels behind the surface (0.001 < TSDF < 0.5); local maxima of a 3^3 max filter
   above the threshold, best first.
3. :func:`vgn_to_grasp`: VGN's grasp (position = voxel index x voxel size, frame z = approach,
   y = closing) to our :class:`~zerograsp_env.grasp.Grasp` (x = approach, y = closing,
   z = x × y, position at the TCP). VGN's grasp point lies behind our TCP (the centre
   between the Panda's finger pads): the TCP is moved :attr:`VGNConfig.tcp_offset_m` forward
   along the approach; that constant was calibrated in this cell, see
   :attr:`VGNConfig.tcp_offset_m`.
4. :class:`VGNPolicy`: the workspace cube on the pick area (origin (0.37, -0.15, -0.05) m, so
   the table lies 5 cm above the cube's floor as in VGN's scenes), grasps best first by
   quality, the first one the executor can plan
   (:meth:`~zerograsp_env.reachability.ReachabilityChecker.first_reachable`), else no grasp
   (as VGN: the clutter-removal round then ends; ``zerograsp-evaluate`` tries
   :func:`~zerograsp_env.policies.fallback_grasp` instead).

VGN's own simulation approaches with the hand fully open; so does this policy by default
(the predicted width is kept in ``debug["widths_m"]``).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from scipy import ndimage
from scipy.spatial.transform import Rotation

from zerograsp_env.camera import project_points, transform_points
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.policies import PolicyOutput
from zerograsp_env.reachability import ReachabilityChecker

from .support_plane import table_corrected_depth
from .vgn_network import RESOLUTION, VGNNetwork, load_vgn, resolve_weights_path

__all__ = [
    "R_VGN_GRIPPER",
    "TRUNCATION_VOXELS",
    "VOXEL_SIZE_M",
    "WORKSPACE_SIZE_M",
    "VGNConfig",
    "VGNDetections",
    "VGNPolicy",
    "detect_grasps",
    "surface_points_world",
    "vgn_table_scale",
    "vgn_to_grasp",
    "workspace_tsdf",
]

#: Side of the workspace cube [m] (6 x the Panda's finger depth of 5 cm, as in VGN).
WORKSPACE_SIZE_M = 0.30
#: Voxel side [m].
VOXEL_SIZE_M = WORKSPACE_SIZE_M / RESOLUTION
#: TSDF truncation distance [voxels].
TRUNCATION_VOXELS = 4
#: Rotation from our gripper frame to VGN's: our x (approach) = VGN z, our y (closing) = VGN y,
#: our z = x × y = -(VGN x). ``R_ours = R_vgn @ R_VGN_GRIPPER``.
R_VGN_GRIPPER = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def workspace_tsdf(
    depth_m: np.ndarray,
    K: np.ndarray,
    cam_to_world: np.ndarray,
    T_world_workspace: np.ndarray,
    resolution: int = RESOLUTION,
    voxel_size_m: float = VOXEL_SIZE_M,
    truncation_voxels: float = TRUNCATION_VOXELS,
) -> np.ndarray:
    """Single-view TSDF of the workspace cube in VGN's input encoding (see the module docstring).

    Args:
        depth_m: (H, W) z-depth [m], 0 = no return.
        K: (3, 3) intrinsics.
        cam_to_world: (4, 4) camera pose (OpenCV axes).
        T_world_workspace: (4, 4) pose of the workspace frame (origin at the cube's corner).
        resolution: Voxels per side.
        voxel_size_m: Voxel side [m].
        truncation_voxels: Truncation distance [voxels].

    Returns:
        (R, R, R) float32 in [0, 1], indexed [x, y, z] in the workspace frame; voxel (i, j, k)
        is centred at ``((i, j, k) + 0.5) * voxel_size_m``.

    Raises:
        ValueError: Arrays of the wrong shape.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), found {depth.shape}")
    if np.shape(K) != (3, 3) or np.shape(cam_to_world) != (4, 4) or np.shape(T_world_workspace) != (4, 4):
        raise ValueError(f"K / cam_to_world / T_world_workspace: expected (3, 3) / (4, 4) / (4, 4), found "
                         f"{np.shape(K)} / {np.shape(cam_to_world)} / {np.shape(T_world_workspace)}")
    H, W = depth.shape
    trunc = truncation_voxels * voxel_size_m
    i = np.arange(resolution, dtype=np.float64)
    centres = (np.stack(np.meshgrid(i, i, i, indexing="ij"), axis=-1) + 0.5) * voxel_size_m  # (R, R, R, 3)
    uv, z = project_points(transform_points(centres, T_world_workspace), K, cam_to_world)
    in_front = z > 0
    uv = np.where(in_front[..., None], uv, -1.0)
    u = np.floor(uv[..., 0] + 0.5)
    v = np.floor(uv[..., 1] + 0.5)
    inside = in_front & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    d = np.zeros_like(z)
    d[inside] = depth[v[inside].astype(np.intp), u[inside].astype(np.intp)]
    sdf = d - z
    observed = inside & (d > 0) & (sdf >= -trunc)
    tsdf = np.minimum(1.0, sdf / trunc)
    keep = observed & (np.abs(tsdf) < 0.98)
    return np.where(keep, (tsdf + 1.0) / 2.0, 0.0).astype(np.float32)


def surface_points_world(tsdf: np.ndarray, T_world_workspace: np.ndarray, voxel_size_m: float = VOXEL_SIZE_M,
                         band: float = 0.125) -> np.ndarray:
    """(N, 3) world centres [m] of the voxels within ``band`` of the surface (encoded 0.5)."""
    idx = np.argwhere((tsdf > 0) & (np.abs(tsdf - 0.5) <= band))
    return transform_points((idx + 0.5) * voxel_size_m, T_world_workspace)


class VGNDetections(NamedTuple):
    """VGN grasps in the workspace frame, best first.

    Attributes:
        index: (N, 3) int voxel index [x, y, z].
        quality: (N,) smoothed quality.
        quat_xyzw: (N, 4) unit quaternion (x, y, z, w) of the VGN frame (z approach, y closing).
        width_vox: (N,) opening [voxels].
    """

    index: np.ndarray
    quality: np.ndarray
    quat_xyzw: np.ndarray
    width_vox: np.ndarray


def detect_grasps(
    tsdf: np.ndarray,
    quality: np.ndarray,
    rotation: np.ndarray,
    width: np.ndarray,
    threshold: float = 0.9,
    sigma_vox: float = 1.0,
    dilations: int = 2,
) -> VGNDetections:
    """VGN's detection on the network's volumes (see the module docstring).

    Args:
        tsdf: (R, R, R) network input (0.5 = surface).
        quality: (R, R, R) raw quality.
        rotation: (4, R, R, R) quaternions (x, y, z, w).
        width: (R, R, R) opening [voxels].
        threshold: Smoothed quality a maximum must exceed.
        sigma_vox: Gaussian smoothing of the quality [voxels].
        dilations: Binary dilations of the free-side voxels that bound where grasps may lie.

    Returns:
        The local maxima above ``threshold``, best first (ties by index order).

    Raises:
        ValueError: Volumes of mismatched shapes.
    """
    tsdf, quality = np.asarray(tsdf), np.asarray(quality, dtype=np.float64)
    if quality.shape != tsdf.shape or width.shape != tsdf.shape or rotation.shape != (4, *tsdf.shape):
        raise ValueError(f"volumes: expected tsdf/quality/width {tsdf.shape} and rotation (4, *{tsdf.shape}), "
                         f"found {quality.shape} / {width.shape} / {rotation.shape}")
    smooth = ndimage.gaussian_filter(quality, sigma=sigma_vox, mode="nearest")
    free_side = tsdf > 0.5
    behind = (tsdf > 1e-3) & (tsdf < 0.5)
    allowed = ndimage.binary_dilation(free_side, iterations=dilations, mask=~behind)
    smooth = np.where(allowed, smooth, 0.0)
    peaks = (smooth == ndimage.maximum_filter(smooth, size=3)) & (smooth > threshold)
    index = np.argwhere(peaks)
    q = smooth[tuple(index.T)]
    order = np.argsort(-q, kind="stable")
    index, q = index[order], q[order]
    quat = np.asarray(rotation)[(slice(None), *index.T)].T.reshape(-1, 4)
    return VGNDetections(index, q, quat.astype(np.float64), np.asarray(width)[tuple(index.T)].astype(np.float64))


def vgn_to_grasp(
    position_workspace_m: np.ndarray,
    quat_xyzw: np.ndarray,
    width_m: float,
    score: float,
    T_world_workspace: np.ndarray,
    tcp_offset_m: float,
) -> Grasp:
    """Our grasp (world frame, TCP convention) from one VGN grasp.

    Args:
        position_workspace_m: (3,) VGN grasp position in the workspace frame [m].
        quat_xyzw: (4,) VGN frame (z approach, y closing) in the workspace frame.
        width_m: Opening [m] (clipped to [0, MAX_OPENING_M]).
        score: Quality.
        T_world_workspace: (4, 4) workspace pose in the world.
        tcp_offset_m: How far our TCP lies in front of VGN's grasp point along the approach [m].
    """
    R_ws = Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)).as_matrix() @ R_VGN_GRIPPER
    R_world = T_world_workspace[:3, :3] @ R_ws
    position = transform_points(np.asarray(position_workspace_m, dtype=np.float64), T_world_workspace)
    position = position + tcp_offset_m * R_world[:, 0]
    return Grasp(position, R_world, float(np.clip(width_m, 0.0, MAX_OPENING_M)), float(score))


@dataclass(frozen=True)
class VGNConfig:
    """Parameters of :class:`VGNPolicy`.

    Attributes:
        workspace_origin_world_m: Corner of the workspace cube in the world [m] (axes = world).
        quality_threshold: Smoothed quality a grasp must exceed (VGN: 0.8-0.9).
        tcp_offset_m: Our TCP lies this far in front of VGN's grasp point along the approach
            [m]. Calibrated with ``zerograsp-evaluate`` (built-in objects, 8 scenes each from
            seeds 0 and 100, 58 objects, 3 attempts per object, fully open): success / first-
            attempt success 21 / 21 % at 0 cm (seed 100 only), 64 / 54 % at 3.5 cm (seed 100
            only), 91 / 79 % at 4 cm, 83 / 76 % at 4.5 cm, 81 / 76 % at 5 cm; 5.5-6.5 cm
            (seed 100 only) 75-64 %. Too short: the fingers close above the object (empty
            grasps, slips); too long: the hand hits the table or a neighbour (collisions).
        open_fully: Approach with the hand fully open (as VGN's simulation does) instead of
            the predicted width plus ``width_margin_m``.
        width_margin_m: Added to the predicted width when not ``open_fully`` [m].
        max_ik_checks: Grasps tried for reachability, best first.
        max_full_checks: Of those, how many get full line plans (the rest spot checks).
        num_candidates_out: Grasps returned for display.
        table_depth_scale: Divide the depth map by its global scale error, measured on the
            table (world z = 0) before the TSDF fusion, as ``zerograsp`` and ``geometric`` do
            (:func:`policy.support_plane.depth_scale_from_table`). Off in ``vgn`` (the
            published pipeline), on in ``vgn-table-scale``.
    """

    workspace_origin_world_m: tuple[float, float, float] = (0.37, -0.15, -0.05)
    quality_threshold: float = 0.9
    tcp_offset_m: float = 0.04
    open_fully: bool = True
    width_margin_m: float = 0.01
    max_ik_checks: int = 20
    max_full_checks: int = 5
    num_candidates_out: int = 20
    table_depth_scale: bool = False

    @property
    def T_world_workspace(self) -> np.ndarray:
        """(4, 4) workspace pose in the world."""
        T = np.eye(4)
        T[:3, 3] = self.workspace_origin_world_m
        return T


class VGNPolicy:
    """VGN with its published weights; see the module docstring.

    Args:
        weights_path: The state dict file (e.g. ``vgn_conv.pth``); None reads the
            ``ZEROGRASP_VGN_WEIGHTS`` environment variable.
        config: Detection and execution parameters.
        network: An already built network instead of loading ``weights_path`` (tests).

    Raises:
        ZeroGraspError: No weights given either way, or the file does not load strictly.
    """

    name = "vgn"

    def __init__(self, weights_path: str | os.PathLike | None = None, config: VGNConfig = VGNConfig(),
                 network: VGNNetwork | None = None):
        self.config = config
        self.network = network if network is not None else load_vgn(resolve_weights_path(weights_path))
        self.network.eval()
        self._reach = ReachabilityChecker()

    def reset(self, seed: int | None = None) -> None:
        """Nothing to forget (deterministic, no per-episode memory)."""

    def act(self, obs: dict) -> PolicyOutput:
        """Choose a grasp from an observation of ``ZeroGraspPick-v0``.

        Reads ``depth`` (H, W) [m], ``intrinsics``, ``cam_to_world`` and ``robot_qpos`` (and
        ``robot`` when present).

        Returns:
            The first reachable VGN grasp (None when there is none), the
            grasps best first, the unreachable ones, and the TSDF surface voxels (N, 3) [m].
        """
        cfg = self.config
        t0 = time.perf_counter()
        qpos = np.asarray(obs["robot_qpos"], dtype=np.float64).reshape(-1)
        if len(qpos) < 7:
            raise ValueError(f"robot_qpos: expected shape (9,), found {qpos.shape}")
        T_ws = cfg.T_world_workspace
        depth = np.asarray(obs["depth"], dtype=np.float32)
        K = np.asarray(obs["intrinsics"], dtype=np.float64)
        cam_to_world = np.asarray(obs["cam_to_world"], dtype=np.float64)
        if cfg.table_depth_scale:
            depth = table_corrected_depth(depth, K, cam_to_world, 0.0)
        tsdf = workspace_tsdf(depth, K, cam_to_world, T_ws)
        t1 = time.perf_counter()
        with torch.no_grad():
            out = self.network(torch.from_numpy(tsdf)[None, None])
        t2 = time.perf_counter()
        det = detect_grasps(tsdf, out.quality[0].numpy(), out.rotation[0].numpy(), out.width[0].numpy(),
                            threshold=cfg.quality_threshold)
        widths_m = det.width_vox * VOXEL_SIZE_M
        grasps = [
            vgn_to_grasp(idx * VOXEL_SIZE_M, quat, MAX_OPENING_M if cfg.open_fully else w + cfg.width_margin_m,
                         q, T_ws, cfg.tcp_offset_m)
            for idx, quat, w, q in zip(det.index, det.quat_xyzw, widths_m, det.quality)
        ]
        t3 = time.perf_counter()
        index, chosen, unreachable = self._reach.first_reachable(grasps, qpos[:7], cfg.max_ik_checks,
                                                                 cfg.max_full_checks, robot=obs.get("robot", "panda"))
        t4 = time.perf_counter()
        return PolicyOutput(
            grasp=chosen,
            candidates=grasps[: cfg.num_candidates_out],
            rejected=[(g, "ik_unreachable") for g in unreachable],
            points_world_m=surface_points_world(tsdf, T_ws),
            debug={
                "timings": {"tsdf_s": t1 - t0, "network_s": t2 - t1, "detection_s": t3 - t2, "ik_s": t4 - t3,
                            "total_s": t4 - t0},
                "counts": {"detections": len(grasps), "ik_unreachable": len(unreachable)},
                "chosen_index": index,
                "qualities": det.quality[: cfg.num_candidates_out].tolist(),
                "widths_m": widths_m[: cfg.num_candidates_out].tolist(),
            },
        )


def vgn_table_scale(weights_path: str | os.PathLike | None = None) -> VGNPolicy:
    """``vgn`` with the depth-scale correction on the table that ``zerograsp`` and
    ``geometric`` use (``VGNConfig.table_depth_scale``): the same published network, the same
    calibration as our policies."""
    policy = VGNPolicy(weights_path, VGNConfig(table_depth_scale=True))
    policy.name = "vgn-table-scale"
    return policy
