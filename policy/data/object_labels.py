"""Per-object ground truth in the OBJECT frame: surface samples, SDF, and the grasp container.

* :func:`surface_ground_truth`: area-weighted surface samples with their face normals
  (outward), and SDF samples near the surface (gaussian offsets along the normals) plus
  uniform samples in the expanded bounding box, signed NEGATIVE INSIDE.
* :class:`GraspSet`: G parallel-jaw grasps in the GraspNet convention (grasp point ``t``, depth,
  width, rotation), with their TCPs, hand openings and GraspNet rows. The dataset's grasps are
  executed tries (:mod:`policy.data.executed_labels`); a scene moves them with the object's pose
  (:meth:`GraspSet.transformed`).

All arrays are in the object frame (origin at the centre of mass), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import GRASPNET_ROW_SIZE
from zerograsp_env.hand import MAX_OPENING_M, PAD_HALF_LENGTH_M
from zerograsp_env.objects import ObjectAsset

__all__ = ["ObjectLabelConfig", "GraspSet", "sample_surface", "signed_distance_m", "surface_ground_truth"]

#: GraspNet's gripper "height" column (finger size along z) [m].
_GRASPNET_HEIGHT_M = 0.02


@dataclass(frozen=True)
class ObjectLabelConfig:
    """How an object's surface and SDF are sampled.

    Attributes:
        surface_points: Dense surface samples (points + normals). 16384 points space about
            1.5 mm on a 10 cm object, several per 5 mm voxel.
        sdf_samples: SDF samples per object.
        sdf_band_m: Near-surface SDF samples are offset along the normal by N(0, band / 2)
            clipped to +-band [m]; the box samples cover the bounding box grown by the band.
        sdf_near_fraction: Share of SDF samples near the surface (the rest uniform in the box).
    """

    surface_points: int = 16384
    sdf_samples: int = 4096
    sdf_band_m: float = 0.02
    sdf_near_fraction: float = 0.75

    def __post_init__(self) -> None:
        for name in ("surface_points", "sdf_samples"):
            if getattr(self, name) < 1:
                raise ZeroGraspError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.sdf_near_fraction <= 1.0 or self.sdf_band_m <= 0.0:
            raise ZeroGraspError(
                f"need 0 < sdf_near_fraction <= 1 and sdf_band_m > 0, got "
                f"{self.sdf_near_fraction}, {self.sdf_band_m}"
            )


@dataclass
class GraspSet:
    """G parallel-jaw grasps in one frame (the object frame unless transformed).

    Attributes:
        centers_m: (G, 3) float64 GraspNet grasp points ``t`` [m] (NOT the TCP): centre between
            the fingertips at depth 0; see :meth:`tcp_positions`.
        rotations: (G, 3, 3) float64 gripper frames; columns x approach, y closing, z = x × y.
        widths_m: (G,) float64 contact span, distance between the two contacts [m] (the hand
            opening before closing must be larger, see :meth:`to_graspnet_rows`).
        depths_m: (G,) float64 GraspNet depth [m]: fingertips at ``t + depth * x``.
        quality: (G,) float64 ``min(n_L . c_LR, n_R . c_LR)`` in [0, 1] (1 = facing contacts).
        min_friction: (G,) float64 smallest friction coefficient of the config at which the
            grasp is force-closure; inf if none.
        point_index: (G,) int64 index of the surface point (``ObjectGroundTruth.points_m``)
            the grasp was sampled from.
        physics_ok: (G,) int8 executed outcome: 1 success, 0 failure (-1: not executed).
    """

    centers_m: np.ndarray
    rotations: np.ndarray
    widths_m: np.ndarray
    depths_m: np.ndarray
    quality: np.ndarray
    min_friction: np.ndarray
    point_index: np.ndarray
    physics_ok: np.ndarray

    def __post_init__(self) -> None:
        g = len(self.centers_m)
        expected = {
            "centers_m": (g, 3), "rotations": (g, 3, 3), "widths_m": (g,), "depths_m": (g,),
            "quality": (g,), "min_friction": (g,), "point_index": (g,), "physics_ok": (g,),
        }
        for name, shape in expected.items():
            found = np.shape(getattr(self, name))
            if found != shape:
                raise ValueError(f"GraspSet.{name}: expected shape {shape}, found {found}")

    def __len__(self) -> int:
        return len(self.centers_m)

    @staticmethod
    def empty() -> "GraspSet":
        """A set of zero grasps."""
        return GraspSet(
            np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0), np.zeros(0),
            np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int8),
        )

    def subset(self, mask_or_index: np.ndarray) -> "GraspSet":
        """The grasps selected by a boolean mask (G,) or an index array."""
        k = np.asarray(mask_or_index)
        return GraspSet(
            self.centers_m[k], self.rotations[k], self.widths_m[k], self.depths_m[k],
            self.quality[k], self.min_friction[k], self.point_index[k], self.physics_ok[k],
        )

    def transformed(self, T: np.ndarray) -> "GraspSet":
        """The same grasps in another frame: ``T`` (4, 4) maps this frame to the new one."""
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T: expected shape (4, 4), found {T.shape}")
        R, p = T[:3, :3], T[:3, 3]
        return GraspSet(
            self.centers_m @ R.T + p, np.einsum("ij,gjk->gik", R, self.rotations),
            self.widths_m.copy(), self.depths_m.copy(), self.quality.copy(),
            self.min_friction.copy(), self.point_index.copy(), self.physics_ok.copy(),
        )

    def tcp_positions(self) -> np.ndarray:
        """(G, 3) TCP positions [m] (centre between the pads): ``t + (depth - PAD_HALF_LENGTH_M) x``."""
        return self.centers_m + (self.depths_m - PAD_HALF_LENGTH_M)[:, None] * self.rotations[:, :, 0]

    def openings_m(self, width_margin_m: float = 0.01) -> np.ndarray:
        """(G,) hand opening before closing [m]: span + margin, at most ``MAX_OPENING_M``."""
        return np.minimum(self.widths_m + width_margin_m, MAX_OPENING_M)

    def to_graspnet_rows(
        self, object_id: int, score: np.ndarray | None = None, width_margin_m: float = 0.01
    ) -> np.ndarray:
        """GraspNet-1Billion rows (G, 17) float64.

        Layout: score, width, height (0.02), depth, rotation (9, row-major), t (3), object id.
        ``width`` is the hand OPENING (:meth:`openings_m`), as in GraspNet and the env action,
        so :func:`zerograsp_env.grasp.actions_from_graspnet_array` turns a row into an action
        that opens the hand ``width_margin_m`` wider than the contacts (0 = the span itself).

        Args:
            object_id: Written in the last column.
            score: (G,) scores; default ``quality``.
            width_margin_m: Opening beyond the contact span [m].
        """
        s = self.quality if score is None else np.asarray(score, dtype=float)
        if s.shape != (len(self),):
            raise ValueError(f"score: expected shape ({len(self)},), found {s.shape}")
        rows = np.zeros((len(self), GRASPNET_ROW_SIZE))
        rows[:, 0] = s
        rows[:, 1] = self.openings_m(width_margin_m)
        rows[:, 2] = _GRASPNET_HEIGHT_M
        rows[:, 3] = self.depths_m
        rows[:, 4:13] = self.rotations.reshape(-1, 9)
        rows[:, 13:16] = self.centers_m
        rows[:, 16] = object_id
        return rows


def sample_surface(
    asset: ObjectAsset, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface samples: points (count, 3) float64 [m] and face normals (count, 3)."""
    mesh = asset.trimesh()
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(1 << 31)))
    return np.asarray(points, dtype=float), np.asarray(mesh.face_normals[face_index], dtype=float)


def signed_distance_m(asset: ObjectAsset, points_m: np.ndarray) -> np.ndarray:
    """(M,) float64 signed distance [m] of (M, 3) points to the surface, NEGATIVE inside.

    trimesh returns positive inside; the sign is flipped here. Inside/outside comes from ray
    tests, so it is only meaningful for closed surfaces.
    """
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    return -np.asarray(trimesh.proximity.signed_distance(asset.trimesh(), pts), dtype=float)


def surface_ground_truth(
    asset: ObjectAsset, config: ObjectLabelConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Surface points, normals, SDF points and SDF of an object (object frame).

    Returns:
        points (N, 3), normals (N, 3), sdf_points (M, 3), sdf (M,), all float32, [m]; the SDF
        is negative inside (trimesh's positive-inside sign flipped).
    """
    points, normals = sample_surface(asset, config.surface_points, rng)
    m = config.sdf_samples
    n_near = int(round(m * config.sdf_near_fraction))
    band = config.sdf_band_m
    pick = rng.integers(0, len(points), n_near)
    offsets = np.clip(rng.normal(0.0, band / 2, n_near), -band, band)
    near = points[pick] + offsets[:, None] * normals[pick]
    lo = asset.vertices_m.min(axis=0) - band
    hi = asset.vertices_m.max(axis=0) + band
    box = rng.uniform(lo, hi, (m - n_near, 3))
    sdf_points = np.concatenate([near, box])
    sdf = signed_distance_m(asset, sdf_points)
    f32 = np.float32
    return points.astype(f32), normals.astype(f32), sdf_points.astype(f32), sdf.astype(f32)
