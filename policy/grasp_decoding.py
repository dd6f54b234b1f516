"""Decode the network's per-voxel grasp predictions into grasp candidates (world frame).

The network (:meth:`policy.model.ZeroGraspNet.predict`) gives, per reconstructed surface point
``p`` of an object (camera frame), one grasp from its heads: approach ``x``, closing ``y``
(orthogonal to ``x``, sign-free), width ``w``, GraspNet depth ``d`` and
``score = graspness x quality``. As in the dataset's labels (:mod:`policy.data.executed_labels`)
``p`` is the GraspNet grasp point ``t`` where the approach line enters the surface, the TCP
(centre between the pads) lies ``d - pad_half`` beyond it along ``x``, and ``w`` is the grasp
width (the executor opens ``open_margin_m`` wider):

    TCP = p + (d - PAD_HALF_LENGTH_M) x,     R = [x, y, x × y]

Nothing is overridden here; the policy's refinement and checks come after.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zerograsp_env.camera import transform_points
from zerograsp_env.grasp import GRASPNET_ROW_SIZE, Grasp
from zerograsp_env.hand import PAD_HALF_LENGTH_M

__all__ = ["GraspCandidates", "decode_grasps"]

#: GraspNet's gripper "height" column [m].
_GRASPNET_HEIGHT_M = 0.02


@dataclass
class GraspCandidates:
    """G grasp candidates in the world frame.

    Attributes:
        positions_m: (G, 3) TCP positions [m].
        rotations: (G, 3, 3) gripper frames (columns approach, closing, normal = x × y).
        widths_m: (G,) grasp widths [m] (contact span until refined; the executor opens
            ``open_margin_m`` wider).
        depths_m: (G,) GraspNet depths [m] (for the rows only).
        scores: (G,) graspness x quality, later multiplied by other factors.
        object_index: (G,) index of the object (into the policy's object list).
    """

    positions_m: np.ndarray
    rotations: np.ndarray
    widths_m: np.ndarray
    depths_m: np.ndarray
    scores: np.ndarray
    object_index: np.ndarray

    def __len__(self) -> int:
        return len(self.positions_m)

    def subset(self, index: np.ndarray) -> GraspCandidates:
        """The candidates selected by an index array or boolean mask."""
        k = np.asarray(index)
        return GraspCandidates(self.positions_m[k], self.rotations[k], self.widths_m[k], self.depths_m[k],
                               self.scores[k], self.object_index[k])

    @staticmethod
    def concatenate(parts: list[GraspCandidates]) -> GraspCandidates:
        """One set from several (empty list: zero candidates)."""
        if not parts:
            return GraspCandidates(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0), np.zeros(0),
                                   np.zeros(0, np.int64))
        return GraspCandidates(*[np.concatenate([getattr(p, f) for p in parts]) for f in
                                 ("positions_m", "rotations", "widths_m", "depths_m", "scores", "object_index")])

    def grasps(self) -> list[Grasp]:
        """As :class:`zerograsp_env.grasp.Grasp` objects (the env's action convention)."""
        return [Grasp(self.positions_m[i].copy(), self.rotations[i].copy(), float(self.widths_m[i]), float(self.scores[i]))
                for i in range(len(self))]

    def graspnet_rows(self, object_ids: np.ndarray | None = None) -> np.ndarray:
        """(G, 17) GraspNet rows (world frame): score, width, height, depth, R, t, object id.

        ``t = TCP - (depth - pad_half) x``, so :func:`zerograsp_env.grasp.actions_from_graspnet_array`
        gives back the TCP. The id column holds ``object_ids[object_index]`` (default the index).
        """
        rows = np.zeros((len(self), GRASPNET_ROW_SIZE))
        rows[:, 0] = self.scores
        rows[:, 1] = self.widths_m
        rows[:, 2] = _GRASPNET_HEIGHT_M
        rows[:, 3] = self.depths_m
        rows[:, 4:13] = self.rotations.reshape(-1, 9)
        rows[:, 13:16] = self.positions_m - (self.depths_m - PAD_HALF_LENGTH_M)[:, None] * self.rotations[:, :, 0]
        ids = self.object_index if object_ids is None else np.asarray(object_ids)[self.object_index]
        rows[:, 16] = ids
        return rows


def decode_grasps(
    prediction: dict,
    cam_to_world: np.ndarray,
    object_index: int,
    max_grasps: int = 64,
    min_score: float = 0.0,
) -> GraspCandidates:
    """The ``max_grasps`` best-scoring grasps of one object's prediction, in the world frame.

    Args:
        prediction: One object's dict from :meth:`ZeroGraspNet.predict` (camera frame):
            ``points_m`` (M, 3), ``approach`` (M, 3), ``closing`` (M, 3), ``width_m``,
            ``depth_m``, ``score`` (M,).
        cam_to_world: (4, 4) camera-to-world transform (OpenCV camera axes).
        object_index: Written to ``object_index`` of every candidate.
        max_grasps: Keep at most this many, best score first.
        min_score: Drop grasps scoring below this.

    Returns:
        At most ``max_grasps`` candidates, best score first.
    """
    T = np.asarray(cam_to_world, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"cam_to_world: expected shape (4, 4), found {T.shape}")
    score = np.asarray(prediction["score"], dtype=float).reshape(-1)
    order = np.argsort(-score, kind="stable")
    order = order[score[order] >= min_score][:max_grasps]
    p = np.asarray(prediction["points_m"], dtype=float)[order]
    x = np.asarray(prediction["approach"], dtype=float)[order]
    x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)
    y = np.asarray(prediction["closing"], dtype=float)[order]
    y = y - (y * x).sum(1, keepdims=True) * x  # orthogonal to the approach (the network's already is)
    y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-9)
    w = np.asarray(prediction["width_m"], dtype=float)[order]
    d = np.asarray(prediction["depth_m"], dtype=float)[order]
    tcp_cam = p + (d - PAD_HALF_LENGTH_M)[:, None] * x
    R_cam = np.stack([x, y, np.cross(x, y)], axis=2)
    return GraspCandidates(
        positions_m=transform_points(tcp_cam, T),
        rotations=np.einsum("ij,gjk->gik", T[:3, :3], R_cam),
        widths_m=w,
        depths_m=d,
        scores=score[order],
        object_index=np.full(len(order), int(object_index), dtype=np.int64),
    )
