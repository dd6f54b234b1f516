"""RGB-D camera: placement, intrinsics, rendering, unprojection and a stereo-like depth noise.

Camera frame convention of everything this module returns: **OpenCV** (x right, y down,
z forward along the optical axis). MuJoCo's own camera frame (x right, y up, looking along -z)
is converted in :func:`cam_to_world_opencv`. Pixel (u, v) has its centre at integer
coordinates; ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` with ``cx = (W - 1) / 2``.

Depth is metric z-depth (distance along the optical axis) in metres; 0 marks "no return"
(background beyond the far plane, or a dropout of the noise model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
from scipy import ndimage

__all__ = [
    "CameraConfig",
    "DepthNoiseConfig",
    "CameraRenderer",
    "intrinsics_matrix",
    "look_at_xyaxes",
    "cam_to_world_opencv",
    "depth_to_points_camera",
    "depth_to_points_organised",
    "organised_points_at",
    "depth_to_points_world",
    "project_points",
    "transform_points",
    "unproject_pixels",
    "apply_depth_noise",
]


@dataclass(frozen=True)
class CameraConfig:
    """A fixed RGB-D camera looking at the pick area.

    Attributes:
        width: Image width [px].
        height: Image height [px].
        focal_px: Focal length [px] (square pixels); 615 px at 640x480 matches an Intel
            RealSense D435 colour stream (horizontal FOV about 55 deg).
        position_world_m: (3,) camera centre in the world frame [m].
        target_world_m: (3,) point the optical axis passes through [m].
        far_m: Depth beyond this reads 0 (no return) [m].
    """

    width: int = 640
    height: int = 480
    focal_px: float = 615.0
    position_world_m: tuple[float, float, float] = (0.9, 0.0, 0.52)
    target_world_m: tuple[float, float, float] = (0.52, 0.0, 0.0)
    far_m: float = 3.0

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view [deg] (MuJoCo's camera parameter)."""
        return math.degrees(2.0 * math.atan(self.height / 2.0 / self.focal_px))

    def intrinsics(self) -> np.ndarray:
        """(3, 3) pinhole intrinsics K (OpenCV convention)."""
        return intrinsics_matrix(self.width, self.height, self.focal_px)


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Stereo-like depth noise (an active-stereo sensor such as the D435).

    The model, applied to the clean z-depth ``z`` [m]:

    1. Disparity noise: ``d = f * b / z`` gets Gaussian noise of ``disparity_sigma_px`` px,
       so the depth error grows with the square of the distance,
       ``sigma_z = z**2 * disparity_sigma_px / (f * b)`` (about 1.5 mm at 0.7 m).
    2. Disparity quantisation to ``1 / subpixel_levels`` px.
    3. Edge dropouts: a pixel whose 3x3 neighbourhood spans more than ``edge_jump_m`` of depth
       is dropped (set to 0) with probability ``edge_dropout_prob``; stereo matching fails at
       depth discontinuities.
    4. Random dropouts with probability ``random_dropout_prob`` everywhere.

    Attributes:
        baseline_m: Stereo baseline [m] (D435: 50 mm).
        disparity_sigma_px: Disparity noise standard deviation [px].
        subpixel_levels: Disparity quantisation steps per pixel.
        edge_jump_m: Depth jump that counts as an edge [m].
        edge_dropout_prob: Dropout probability at edges.
        random_dropout_prob: Dropout probability elsewhere.
    """

    baseline_m: float = 0.05
    disparity_sigma_px: float = 0.1
    subpixel_levels: int = 8
    edge_jump_m: float = 0.02
    edge_dropout_prob: float = 0.5
    random_dropout_prob: float = 0.002


def intrinsics_matrix(width: int, height: int, focal_px: float) -> np.ndarray:
    """(3, 3) intrinsics of a centred pinhole camera with square pixels."""
    return np.array(
        [[focal_px, 0.0, (width - 1) / 2.0], [0.0, focal_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


def look_at_xyaxes(position_m: np.ndarray, target_m: np.ndarray) -> np.ndarray:
    """MuJoCo ``xyaxes`` (6,) of a camera at ``position_m`` looking at ``target_m`` (world z up)."""
    forward = np.asarray(target_m, float) - np.asarray(position_m, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        raise ValueError("camera looks straight up or down; look_at_xyaxes needs a tilt")
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def cam_to_world_opencv(model: mujoco.MjModel, data: mujoco.MjData, camera: str) -> np.ndarray:
    """(4, 4) pose of the camera in the world frame, camera axes in the OpenCV convention."""
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam_id < 0:
        raise ValueError(f"no camera named {camera!r} in the model")
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = data.cam_xpos[cam_id]
    return T


class CameraRenderer:
    """Renders RGB, depth and per-geom segmentation of one camera of a compiled model.

    Args:
        model: Compiled model containing the camera.
        camera: Camera name.
        config: Image size and far plane.
    """

    def __init__(self, model: mujoco.MjModel, camera: str, config: CameraConfig):
        self.camera = camera
        self.config = config
        self._renderer = mujoco.Renderer(model, height=config.height, width=config.width)
        self._option = mujoco.MjvOption()
        # Groups 0-2 visible (visual geoms are in group 2); collision geoms (group 3) hidden.
        self._option.geomgroup[:] = [1, 1, 1, 0, 0, 0]
        self._option.sitegroup[:] = 0

    def close(self) -> None:
        """Release the OpenGL context."""
        self._renderer.close()

    def _update(self, data: mujoco.MjData) -> None:
        self._renderer.update_scene(data, camera=self.camera, scene_option=self._option)

    def render_rgb(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W, 3) uint8 colour image."""
        self._renderer.disable_depth_rendering()
        self._renderer.disable_segmentation_rendering()
        self._update(data)
        return self._renderer.render().copy()

    def render_depth(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W) float32 z-depth [m]; 0 where nothing lies closer than ``far_m``."""
        self._renderer.disable_segmentation_rendering()
        self._renderer.enable_depth_rendering()
        self._update(data)
        depth = self._renderer.render().astype(np.float32)
        self._renderer.disable_depth_rendering()
        depth[(depth >= self.config.far_m) | ~np.isfinite(depth)] = 0.0
        return depth

    def render_geom_ids(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W) int32 id of the geom seen at each pixel, -1 for background."""
        self._renderer.disable_depth_rendering()
        self._renderer.enable_segmentation_rendering()
        self._update(data)
        seg = self._renderer.render()
        self._renderer.disable_segmentation_rendering()
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids


def transform_points(points_m: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Points (..., 3) [m] mapped by a (4, 4) rigid transform (e.g. ``cam_to_world``).

    :func:`trimesh.transform_points` on any leading shape (an organised (H, W, 3) image too).
    """
    p = np.asarray(points_m, dtype=np.float64)
    return np.ascontiguousarray(trimesh.transform_points(p.reshape(-1, 3), T).reshape(p.shape))


def unproject_pixels(u_px: np.ndarray, v_px: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame (OpenCV) points (..., 3) [m] of pixels (u right, v down) at z-depths [m].

    The one pinhole unprojection of the project: ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``.
    ``u_px``, ``v_px`` and ``depth_m`` broadcast against each other (the result has their
    broadcast shape plus a last axis of 3).
    """
    z = np.asarray(depth_m, dtype=np.float64)
    x = (u_px - K[0, 2]) * z / K[0, 0]
    y = (v_px - K[1, 2]) * z / K[1, 1]
    x, y, z = np.broadcast_arrays(x, y, z)
    return np.stack([x, y, z], axis=-1)


def depth_to_points_organised(
    depth_m: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray | None = None
) -> np.ndarray:
    """(H, W, 3) point of every pixel [m]: camera frame (OpenCV), or world with ``cam_to_world``.

    Pixels without a return (depth 0) give the camera centre; the caller masks them (and must
    have replaced non-finite depths). The camera-frame points are :func:`unproject_pixels`'.
    The world points are the same unprojection fused with the rigid transform, ``t + z d(u, v)``
    with ``d`` the world direction of the pixel's ray per unit depth (an outer sum of a row and
    a column term): three multiply-adds a pixel, equal to ``transform_points`` of the camera
    points up to rounding (a few 1e-16 m) and about 8x faster on 640x480. They are stored as
    three contiguous coordinate planes, so ``points[..., i]`` is a contiguous (H, W) image.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), found {depth_m.shape}")
    H, W = depth_m.shape
    if cam_to_world is None:
        return unproject_pixels(np.arange(W, dtype=np.float64)[None, :], np.arange(H, dtype=np.float64)[:, None],
                                depth_m, K)
    T = np.asarray(cam_to_world, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    z = depth_m.astype(np.float64, copy=False)
    x_per_z = (np.arange(W, dtype=np.float64) - K[0, 2]) / K[0, 0]  # (W,) camera x / z
    y_per_z = (np.arange(H, dtype=np.float64) - K[1, 2]) / K[1, 1]  # (H,) camera y / z
    planes = np.empty((3, H, W))
    for i in range(3):
        np.add((R[i, 0] * x_per_z)[None, :], (R[i, 1] * y_per_z + R[i, 2])[:, None], out=planes[i])
        planes[i] *= z
        planes[i] += t[i]
    return np.moveaxis(planes, 0, -1)


def organised_points_at(points: np.ndarray, flat_px: np.ndarray) -> np.ndarray:
    """(N, 3) points of an organised (H, W, 3) image at row-major flat pixel indices (N,).

    Gathers each coordinate from its plane: with :func:`depth_to_points_organised`'s world
    points (contiguous planes) this is a contiguous read per coordinate, much faster than
    ``points.reshape(-1, 3)[flat_px]`` on its strided view; the values are the same.
    """
    return np.stack([points[..., i].reshape(-1)[flat_px] for i in range(3)], axis=1)


def depth_to_points_camera(
    depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None
) -> np.ndarray:
    """Unproject a depth map to (N, 3) points in the camera frame (OpenCV) [m].

    Points come in row-major pixel order (as ``np.nonzero``); see :func:`unproject_pixels`.

    Args:
        depth_m: (H, W) z-depth [m]; pixels with depth <= 0 are skipped.
        K: (3, 3) intrinsics.
        mask: Optional (H, W) bool; only pixels where it is True are unprojected.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), found {depth_m.shape}")
    valid = depth_m > 0
    if mask is not None:
        if mask.shape != depth_m.shape:
            raise ValueError(f"mask: expected shape {depth_m.shape}, found {mask.shape}")
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    return unproject_pixels(u, v, depth_m[v, u], K)


def depth_to_points_world(
    depth_m: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray, mask: np.ndarray | None = None
) -> np.ndarray:
    """Unproject a depth map to (N, 3) points in the world frame [m] (see depth_to_points_camera)."""
    return transform_points(depth_to_points_camera(depth_m, K, mask), cam_to_world)


def project_points(points_world_m: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray):
    """Project world points (..., 3) [m] to pixels.

    Returns:
        ``(uv, z)``: (..., 2) float pixel coordinates (u right, v down) and (...,) z-depth [m].
    """
    pc = transform_points(points_world_m, np.linalg.inv(cam_to_world))
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[..., 0] / z + K[0, 2]
        v = K[1, 1] * pc[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def apply_depth_noise(
    depth_m: np.ndarray, focal_px: float, rng: np.random.Generator, config: DepthNoiseConfig
) -> np.ndarray:
    """Stereo-like noisy copy of a clean (H, W) z-depth map (see :class:`DepthNoiseConfig`)."""
    depth = np.asarray(depth_m, dtype=np.float64)
    valid = depth > 0
    fb = focal_px * config.baseline_m
    disparity = np.where(valid, fb / np.where(valid, depth, 1.0), 0.0)
    disparity = disparity + rng.normal(0.0, config.disparity_sigma_px, size=depth.shape)
    disparity = np.round(disparity * config.subpixel_levels) / config.subpixel_levels
    noisy = np.where(valid & (disparity > 0), fb / np.maximum(disparity, 1e-9), 0.0)
    # depth span of each pixel's 3x3 neighbourhood (the border repeated outwards)
    span = ndimage.maximum_filter(depth, size=3, mode="nearest") - ndimage.minimum_filter(depth, size=3, mode="nearest")
    edge = span > config.edge_jump_m
    drop = (edge & (rng.random(depth.shape) < config.edge_dropout_prob)) | (
        rng.random(depth.shape) < config.random_dropout_prob
    )
    noisy[drop] = 0.0
    return noisy.astype(np.float32)


def apply_dex_noise(
    depth_m: np.ndarray,
    rng: np.random.Generator,
    gamma_shape: float = 1000.0,
    gamma_scale: float = 0.001,
    field_probability: float = 0.5,
    field_sigma_m: float = 0.005,
    field_downsample: int = 4,
) -> np.ndarray:
    """GIGA's "dex" depth noise (from Dex-Net) on a clean (H, W) z-depth map [m].

    1. The whole image is multiplied by one draw of Gamma(``gamma_shape``, ``gamma_scale``)
       (mean 1, std about 0.032 at the defaults): a global depth-scale error.
    2. With probability ``field_probability``, a smooth additive field is added: Gaussian
       noise of std ``field_sigma_m`` on a grid of (H / ``field_downsample``,
       W / ``field_downsample``) samples, resized up to (H, W) bilinearly.

    Pixels without a return (depth <= 0) stay 0. Draws from ``rng`` in a fixed order (gamma,
    coin, field), so the result is deterministic per seed.

    Returns:
        The noisy (H, W) float32 depth.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), found {depth.shape}")
    valid = depth > 0
    noisy = depth * rng.gamma(gamma_shape, gamma_scale)
    if rng.random() < field_probability:
        H, W = depth.shape
        h, w = max(1, H // field_downsample), max(1, W // field_downsample)
        coarse = rng.normal(0.0, field_sigma_m, size=(h, w))
        fine = ndimage.zoom(coarse, (H / h, W / w), order=1, mode="nearest", grid_mode=True)
        noisy = noisy + fine[:H, :W]
    noisy[~valid] = 0.0
    return noisy.astype(np.float32)


__all__.append("apply_dex_noise")
