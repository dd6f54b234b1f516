"""Grasp non-maximum suppression (GraspNet-1Billion's rule).

Two grasps are duplicates when they belong to the same object, their positions are closer than
``translation_m`` (3 cm) and the rotation between their gripper frames is smaller than
``rotation_deg`` (30 deg). A parallel-jaw gripper is symmetric under a half turn about its
approach axis (swapping the fingers), so a frame and its twin ``R @ diag(1, -1, -1)`` count as
the same orientation. Greedy: the best remaining grasp suppresses its duplicates.

:class:`RankedGrasps` runs the same NMS over candidates whose final scores are known only after
an expensive step (the policy's collision check), on demand: only as many candidates go through
that step as settle the grasps asked for, best first.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from zerograsp_env.grasp import FINGER_SWAP, rotation_angle_rad

from .grasp_decoding import GraspCandidates

__all__ = ["FINGER_SWAP", "RankedGrasps", "grasp_nms", "rotation_angle_rad"]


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


class RankedGrasps(Sequence):
    """Grasp-NMS over candidates finished on demand: a best-first sequence of grasps.

    ``finish`` is the expensive step between decoding and NMS (the collision check with its
    back-offs and score factors). It may drop candidates and lower scores, never raise one, so a
    candidate's score before it bounds its final score. Candidates go through ``finish`` in
    decreasing order of that bound, ``chunk`` at a time, until the ranking's asked-for prefix
    is settled: once every candidate whose bound exceeds ``s`` is finished, the NMS picks
    scoring above ``s`` are those of NMS over all of them. So ``ranking[i]`` is always the i-th grasp :func:`grasp_nms` (``max_keep``) keeps from
    every finished candidate (ties broken by candidate order, as there), while indexing the
    first grasp usually finishes a fraction of the candidates. Iteration (the ``Sequence``
    mixin's, index by index) settles as it goes; ``len()`` and slices settle the whole ranking.

    Args:
        candidates: The candidates before ``finish``; their scores must be >= 0 (the bounds).
        finish: ``finish(subset) -> (kept (g,) bool, finished)``: the candidates of ``subset``
            that survive, as ``GraspCandidates`` with their final scores.
        max_keep: Grasps kept by NMS at most.
        translation_m, rotation_deg: NMS duplicates (see :func:`grasp_nms`).
        chunk: Candidates finished at a time (a fixed size: the first grasp usually needs one
            or a few chunks, the whole ranking most of the candidates).

    Attributes:
        finished: Candidates that went through ``finish`` so far.
    """

    def __init__(self, candidates: GraspCandidates,
                 finish: Callable[[GraspCandidates], tuple[np.ndarray, GraspCandidates]],
                 max_keep: int, translation_m: float = 0.03, rotation_deg: float = 30.0, chunk: int = 32):
        if max_keep < 0 or chunk < 1:
            raise ValueError(f"RankedGrasps: max_keep must be >= 0 and chunk >= 1, found {max_keep} and {chunk}")
        if len(candidates) and np.min(candidates.scores) < 0:
            raise ValueError("RankedGrasps: candidate scores must be >= 0 (they bound the final scores)")
        self._cand, self._finish, self._max_keep = candidates, finish, int(max_keep)
        self._nms = dict(translation_m=translation_m, rotation_deg=rotation_deg)
        self._order = np.argsort(-candidates.scores, kind="stable")
        self._chunk = int(chunk)
        self._index: list[np.ndarray] = []  # candidate indices of the finished survivors, per chunk
        self._parts: list[GraspCandidates] = []
        self._picks = GraspCandidates.concatenate([])
        self._complete = max_keep == 0 or not len(candidates)
        self.finished = 0

    def _settle(self, n: int) -> None:
        """Finish candidates until the best ``min(n, max_keep)`` grasps are known (or all are)."""
        n = min(n, self._max_keep)
        while not self._complete and len(self._picks) < n:
            take = self._order[self.finished: self.finished + self._chunk]
            kept, done = self._finish(self._cand.subset(take))
            kept = np.asarray(kept, dtype=bool).reshape(-1)
            if len(kept) != len(take) or len(done) != int(kept.sum()):
                raise ValueError(f"RankedGrasps: finish returned {len(kept)} flags and {len(done)} candidates for {len(take)}")
            if np.any(done.scores > self._cand.scores[take[kept]] + 1e-12):
                raise ValueError("RankedGrasps: finish raised a score (it may only lower them)")
            self._index.append(take[kept])
            self._parts.append(done)
            self.finished += len(take)
            index = np.concatenate(self._index)
            pool = GraspCandidates.concatenate(self._parts).subset(np.argsort(index, kind="stable"))  # candidate order
            keep = grasp_nms(pool.positions_m, pool.rotations, pool.scores, pool.object_index, max_keep=self._max_keep,
                             **self._nms)
            if self.finished >= len(self._cand):
                self._complete = True
            else:  # picks above the best bound left are final (keep is in decreasing score order)
                bound = self._cand.scores[self._order[self.finished]]
                keep = keep[pool.scores[keep] > bound]
            self._picks = pool.subset(keep)
            if len(self._picks) >= self._max_keep:
                self._complete = True

    def settled(self) -> GraspCandidates:
        """The grasps ranked so far, best first, without finishing more candidates."""
        return self._picks

    def all(self) -> GraspCandidates:
        """The whole ranking (every candidate needed is finished)."""
        self._settle(self._max_keep)
        return self._picks

    def __len__(self) -> int:
        return len(self.all())

    def __getitem__(self, i):
        if isinstance(i, slice):
            return self.all().grasps()[i]
        i = int(i)
        if i < 0:
            return self.all().grasps()[i]
        self._settle(i + 1)
        if i >= len(self._picks):
            raise IndexError(f"RankedGrasps: index {i} out of range ({len(self._picks)} grasps)")
        return self._picks.subset([i]).grasps()[0]
