"""Grasp non-maximum suppression (GraspNet-1Billion's rule).

Two grasps are duplicates when they belong to the same object, their positions are closer than
``translation_m`` (3 cm) and the rotation between their gripper frames is smaller than
``rotation_deg`` (30 deg). A parallel-jaw gripper is symmetric under a half turn about its
approach axis (swapping the fingers), so a frame and its twin ``R @ diag(1, -1, -1)`` count as
the same orientation. Greedy: the best remaining grasp suppresses its duplicates.
"""

from __future__ import annotations

import numpy as np

from zerograsp_env.grasp import FINGER_SWAP, rotation_angle_rad

__all__ = ["FINGER_SWAP", "grasp_nms", "rotation_angle_rad"]


def grasp_nms(
    positions_m: np.ndarray,
    rotations: np.ndarray,
    scores: np.ndarray,
    object_ids: np.ndarray | None = None,
    translation_m: float = 0.03,
    rotation_deg: float = 30.0,
    max_keep: int | None = None,
) -> np.ndarray:
    """Indices of the grasps kept by greedy grasp-NMS, best score first.

    Args:
        positions_m: (G, 3) grasp positions [m] (any frame, the same for all).
        rotations: (G, 3, 3) gripper frames (columns approach, closing, normal).
        scores: (G,) higher is better; ties keep the earlier grasp.
        object_ids: (G,) grasps of different objects never suppress each other (None: one object).
        translation_m: Duplicate if closer than this [m].
        rotation_deg: ... and rotated by less than this [deg].
        max_keep: Stop after this many kept grasps (None: all).

    Returns:
        (K,) int64 indices into the inputs, in decreasing score order.

    Raises:
        ValueError: Inconsistent shapes.
    """
    P = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    s = np.asarray(scores, dtype=float).reshape(-1)
    G = len(P)
    if len(R) != G or len(s) != G:
        raise ValueError(f"grasp_nms: positions {P.shape}, rotations {R.shape} and scores {s.shape} disagree")
    obj = np.zeros(G, dtype=np.int64) if object_ids is None else np.asarray(object_ids).reshape(-1)
    if len(obj) != G:
        raise ValueError(f"grasp_nms: object_ids has {len(obj)} entries for {G} grasps")
    if G == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-s, kind="stable")
    angle_limit = np.radians(rotation_deg)
    suppressed = np.zeros(G, dtype=bool)
    kept: list[int] = []
    for i in order:
        if suppressed[i]:
            continue
        kept.append(int(i))
        if max_keep is not None and len(kept) >= max_keep:
            break
        cand = np.flatnonzero(~suppressed & (obj == obj[i]))
        near = cand[np.linalg.norm(P[cand] - P[i], axis=1) < translation_m]
        if len(near):
            close = near[rotation_angle_rad(R[near], np.broadcast_to(R[i], R[near].shape)) < angle_limit]
            suppressed[close] = True
    return np.asarray(kept, dtype=np.int64)
