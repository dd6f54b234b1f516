"""The interface every grasp policy implements, and the registry of policy names."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import Grasp

__all__ = ["Policy", "PolicyOutput", "make_policy", "policy_names", "register_policy"]


@dataclass
class PolicyOutput:
    """What a policy decided for one attempt.

    Attributes:
        grasp: The grasp to execute (world frame), or None if the policy found nothing.
        candidates: Grasps considered, best first (for display); may include the chosen one.
        rejected: Grasps rejected, with the reason (for display): ``[(grasp, reason), ...]``.
        points_world_m: (N, 3) point cloud the policy reasoned on, if any (for display).
        debug: Free-form extras (timings, per-stage counts).
        masks: (H, W) int instance labels the policy used, if any (for display).
        reconstructions: Per object ``{"label", "points_world_m" (M, 3), ...}`` the policy
            reconstructed, if any (for display).
        refined: Grasps after a refinement stage, if any (for display).
    """

    grasp: Grasp | None
    candidates: list[Grasp] = field(default_factory=list)
    rejected: list[tuple[Grasp, str]] = field(default_factory=list)
    points_world_m: Any = None
    debug: dict = field(default_factory=dict)
    masks: Any = None
    reconstructions: list = field(default_factory=list)
    refined: list[Grasp] = field(default_factory=list)


class Policy(Protocol):
    """A grasp policy: observation in, one grasp out."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clear per-episode memory, reseed)."""

    def act(self, obs: dict) -> PolicyOutput:
        """Choose a grasp from an observation of ``ZeroGraspPick-v0``."""


_REGISTRY: dict[str, Callable[..., Policy]] = {}


def register_policy(name: str, factory: Callable[..., Policy]) -> None:
    """Register ``factory(env) -> Policy`` under ``name``."""
    _REGISTRY[name] = factory


def policy_names() -> list[str]:
    """Names accepted by :func:`make_policy`."""
    _load_builtin()
    return sorted(_REGISTRY)


def make_policy(name: str, env) -> Policy:
    """Build the policy ``name`` for ``env`` (the oracle needs the env's privileged state).

    Raises:
        ZeroGraspError: Unknown name; the message lists the valid ones.
    """
    _load_builtin()
    if name not in _REGISTRY:
        raise ZeroGraspError(f"unknown policy {name!r}; available: {sorted(_REGISTRY)}")
    return _REGISTRY[name](env)


def _load_builtin() -> None:
    from . import geometric, oracle, zerograsp  # noqa: F401  (registration side effects)


def fallback_grasp(obs: dict) -> Grasp | None:
    """A last-resort grasp when a policy finds none: top-down, fully open, at the centroid of
    the largest visible object mask, 2 cm below the highest of its observed points, closing
    across the narrow side of the mask's points (their minor horizontal principal axis).

    Returns None when no object is visible.
    """
    import numpy as np

    from zerograsp_env.camera import depth_to_points_world

    seg = np.asarray(obs["segmentation"])
    labels, counts = np.unique(seg[seg > 0], return_counts=True)
    if len(labels) == 0:
        return None
    mask = seg == labels[np.argmax(counts)]
    pts = depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], mask)
    if len(pts) == 0:
        return None
    center = pts.mean(axis=0)
    center[2] = max(0.015, pts[:, 2].max() - 0.02)
    xy = pts[:, :2] - center[:2]
    minor = np.linalg.eigh(xy.T @ xy)[1][:, 0] if len(pts) >= 3 else np.array([0.0, 1.0])
    down, closing = np.array([0.0, 0.0, -1.0]), np.array([minor[0], minor[1], 0.0])
    rotation = np.column_stack([down, closing, np.cross(down, closing)])
    return Grasp(center, rotation, 0.08, score=0.0)
