"""Re-planning stage: the per-episode memory of earlier attempts and the repeat penalty.

After a failed attempt the next observation usually shows the scene much as before, and a
policy without memory would choose the same grasp again. :class:`RepeatMemory` remembers every
grasp a policy returned in the episode and penalises candidates that repeat one of them.

**Definition.** A candidate *repeats* an earlier attempt when both

* its TCP lies closer than ``distance_m`` [m] to the attempt's TCP, and
* the rotation between the two gripper frames is smaller than ``angle_deg`` [deg], measured
  finger-swap symmetrically (:func:`zerograsp_env.grasp.rotation_angle_rad`: a frame and its
  twin turned half a turn about the approach are the same grasp).

Its score is multiplied by ``penalty`` once per earlier attempt it repeats. All attempts of the
episode count, whatever their outcome (a successful one removed its object, so nothing of it
is left to repeat); :meth:`RepeatMemory.reset` starts a new episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zerograsp_env.grasp import Grasp, rotation_angle_rad

__all__ = ["RepeatConfig", "RepeatMemory"]


@dataclass(frozen=True)
class RepeatConfig:
    """The repeat penalty (see the module docstring).

    Attributes:
        distance_m: TCP distance below which a candidate may repeat an attempt [m].
        angle_deg: Finger-swap-symmetric rotation angle below which it does [deg].
        penalty: Score factor per repeated attempt [-].
    """

    distance_m: float
    angle_deg: float
    penalty: float


class RepeatMemory:
    """The attempts of one episode and the repeat penalty on new candidates.

    Args:
        config: Radii and penalty factor.
    """

    def __init__(self, config: RepeatConfig):
        self.config = config
        self._attempts: list[tuple[np.ndarray, np.ndarray]] = []  # (TCP position (3,) [m], R (3, 3))

    def __len__(self) -> int:
        """Number of attempts remembered."""
        return len(self._attempts)

    def reset(self) -> None:
        """New episode: forget every attempt."""
        self._attempts.clear()

    def snapshot(self) -> RepeatMemory:
        """A copy holding the attempts so far (later :meth:`remember` calls leave it as is)."""
        copy = RepeatMemory(self.config)
        copy._attempts = list(self._attempts)
        return copy

    def remember(self, grasp: Grasp) -> None:
        """Record a grasp the policy returned (world frame)."""
        self._attempts.append((np.array(grasp.position_world_m, dtype=float), np.array(grasp.rotation_world, dtype=float)))

    def repeats(self, positions_m: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(G, A) bool: candidate g repeats attempt a.

        Args:
            positions_m: (G, 3) candidate TCP positions [m] (world frame).
            rotations: (G, 3, 3) candidate gripper frames (columns approach, closing, normal).
        """
        P = np.asarray(positions_m, dtype=float).reshape(-1, 3)
        R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
        out = np.zeros((len(P), len(self._attempts)), dtype=bool)
        limit = np.radians(self.config.angle_deg)
        for a, (pos, rot) in enumerate(self._attempts):
            near = np.linalg.norm(P - pos, axis=1) < self.config.distance_m
            if near.any():
                near[near] = rotation_angle_rad(R[near], np.broadcast_to(rot, R[near].shape)) < limit
            out[:, a] = near
        return out

    def penalise(self, scores: np.ndarray, positions_m: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scores after the repeat penalty, and per candidate the number of attempts it repeats.

        Args:
            scores: (G,) candidate scores.
            positions_m: (G, 3) candidate TCP positions [m].
            rotations: (G, 3, 3) candidate gripper frames.

        Returns:
            ``(scores (G,), repeats (G,) int)``: each score multiplied by ``penalty`` once per
            attempt it repeats.
        """
        scores = np.asarray(scores, dtype=float)
        rep = self.repeats(positions_m, rotations)
        for a in range(rep.shape[1]):  # one factor per attempt (the old per-attempt products)
            scores = np.where(rep[:, a], scores * self.config.penalty, scores)
        return scores, rep.sum(axis=1)
