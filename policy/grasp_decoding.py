"""Decode the network's per-voxel grasp predictions into grasp candidates (world frame).

The network (:meth:`policy.model.ZeroGraspNet.predict`) gives, per reconstructed surface point
``p`` of an object (camera frame), one grasp: approach ``x``, closing ``y`` (in the labels
``y = -n_p``, into the object at the contact ``p``; decoded by default as the negated predicted
normal, the closing head being a sign-free blend of nearby labels), contact span ``w``, GraspNet depth ``d`` and
``score = graspness x quality``. Following the dataset's labels (``policy.data.object_labels``)
the other contact is ``p + w y`` and the TCP (centre between the pads) goes to the contact
centre ``p + (w / 2) y``, so both contacts lie on the pads.

A decoded grasp keeps ``d``, so it also has an exact GraspNet row: ``t = TCP - (d - pad_half) x``.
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
    use_normal_closing: bool = True,
    extra_approaches_deg: tuple[float, ...] = (),
) -> GraspCandidates:
    """The ``max_grasps`` best-scoring grasps of one object's prediction, in the world frame.

    Args:
        prediction: One object's dict from :meth:`ZeroGraspNet.predict` (camera frame):
            ``points_m`` (M, 3), ``normals`` (M, 3), ``approach`` (M, 3), ``closing`` (M, 3), ``width_m``,
            ``depth_m``, ``score`` (M,).
        cam_to_world: (4, 4) camera-to-world transform (OpenCV camera axes).
        object_index: Written to ``object_index`` of every candidate.
        max_grasps: Keep at most this many, best score first.
        min_score: Drop grasps scoring below this.
        use_normal_closing: Close along the negated predicted surface normal (trained on every
            surface voxel, sharper than the closing head, which regresses a blend of the
            sampled grasps near a point); the approach is made orthogonal to it.
        extra_approaches_deg: Per decoded point, also these approaches: the most downward
            direction orthogonal to the closing direction turned by each angle [deg] about it
            (the labels cover the full circle of approaches about the closing axis, so the
            approach head regresses a blend); each copy keeps the point's score.

    Returns:
        ``max_grasps x (1 + len(extra_approaches_deg))`` candidates at most.
    """
    T = np.asarray(cam_to_world, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"cam_to_world: expected shape (4, 4), found {T.shape}")
    score = np.asarray(prediction["score"], dtype=float).reshape(-1)
    order = np.argsort(-score, kind="stable")
    order = order[score[order] >= min_score][:max_grasps]
    p = np.asarray(prediction["points_m"], dtype=float)[order]
    x = np.asarray(prediction["approach"], dtype=float)[order]
    n = np.asarray(prediction["normals"], dtype=float)[order]
    if use_normal_closing:
        y = -n  # the labels' closing direction: into the object at the contact p
    else:
        y = np.asarray(prediction["closing"], dtype=float)[order]
        # the closing loss is sign-free: point y into the object, against the outward normal at p
        y *= np.where((y * n).sum(1) > 0.0, -1.0, 1.0)[:, None]
    y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-9)
    # the most downward approach orthogonal to y (world -z in the camera frame; any normal to y
    # when y is vertical)
    down = T[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    a = down[None] - (y @ down)[:, None] * y
    flat = np.linalg.norm(a, axis=1) < 1e-6
    if flat.any():
        alt = np.where(np.abs(y[flat, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
        a[flat] = alt - (alt * y[flat]).sum(1, keepdims=True) * y[flat]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    x = x - (x * y).sum(1, keepdims=True) * y  # approach orthogonal to the closing direction
    degenerate = np.linalg.norm(x, axis=1) < 1e-3  # predicted approach along the closing line
    x[degenerate] = a[degenerate]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    w = np.asarray(prediction["width_m"], dtype=float)[order]
    d = np.asarray(prediction["depth_m"], dtype=float)[order]
    s = score[order]
    approaches = [x]
    if extra_approaches_deg:
        # the downward approach turned about y: top-down-ish grasps suit a table-mounted arm
        b = np.cross(y, a)
        for deg in extra_approaches_deg:
            t = np.radians(deg)
            approaches.append(np.cos(t) * a + np.sin(t) * b)
    n_var = len(approaches)
    x = np.concatenate(approaches)
    y, p, w, d, s = (np.concatenate([v] * n_var) for v in (y, p, w, d, s))
    tcp_cam = p + 0.5 * w[:, None] * y
    R_cam = np.stack([x, y, np.cross(x, y)], axis=2)
    Rw = T[:3, :3]
    return GraspCandidates(
        positions_m=transform_points(tcp_cam, T),
        rotations=np.einsum("ij,gjk->gik", Rw, R_cam),
        widths_m=w,
        depths_m=d,
        scores=s,
        object_index=np.full(len(s), int(object_index), dtype=np.int64),
    )
