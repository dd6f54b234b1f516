"""The policy interface: what a grasp policy is, what it returns, and how one is found by name.

A policy is any object with a ``name``, ``reset(seed)`` and ``act(obs) -> PolicyOutput``
(:class:`Policy`). It sees only the observation of the env. A *privileged* policy (the
``oracle``) sets ``privileged = True`` and receives the simulator's ground truth through an
explicit second argument, ``act(obs, ground_truth)``, where ``ground_truth`` is
``ZeroGraspPickEnv.privileged_objects()``; it never holds the env.

Policies are found by name through the entry-point group :data:`ENTRY_POINT_GROUP`
(``zerograsp_env.policies``). A package of your own adds one in its ``pyproject.toml``::

    [project.entry-points."zerograsp_env.policies"]
    my-policy = "my_package.my_module:MyPolicy"

The entry point is a callable (a class or a factory) taking no arguments. Without installing
anything, ``module:attribute`` (``my_package.my_module:MyPolicy``) names one directly. See
``examples/custom_policy.py``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
import time
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .cache import file_sha256
from .camera import depth_to_points_world
from .errors import ZeroGraspError
from .grasp import Grasp
from .hand import MAX_OPENING_M

__all__ = [
    "ENTRY_POINT_GROUP",
    "Decision",
    "Policy",
    "PolicyOutput",
    "check_policy_name",
    "decide",
    "fallback_grasp",
    "is_privileged",
    "make_policy",
    "policy_fingerprint",
    "policy_names",
]

#: Entry-point group under which packages register policies.
ENTRY_POINT_GROUP = "zerograsp_env.policies"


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


@runtime_checkable
class Policy(Protocol):
    """A grasp policy: observation in, one grasp out.

    A privileged policy also sets ``privileged = True`` and takes ``act(obs, ground_truth)``.
    """

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clear per-episode memory, reseed)."""

    def act(self, obs: dict) -> PolicyOutput:
        """Choose a grasp from an observation of ``ZeroGraspPick-v0``."""


@dataclass
class Decision:
    """One guarded call of a policy (:func:`decide`).

    Attributes:
        output: What the policy returned (an empty :class:`PolicyOutput` if it failed).
        action: (8,) float32 env action of ``output.grasp``; all NaN when there is none.
        error: ``"ExceptionType: message"`` when the policy raised or returned something that
            is not a :class:`PolicyOutput` with a :class:`Grasp` (or None); else None.
        seconds: Wall time of the call [s].
    """

    output: PolicyOutput
    action: np.ndarray
    error: str | None
    seconds: float


def decide(policy: Policy, obs: dict, privileged_objects: list | None = None) -> Decision:
    """Ask ``policy`` for a grasp without letting a policy bug end an evaluation.

    A policy that raises, or returns garbage, gives a :class:`Decision` with ``error`` set and
    an all-NaN action; evaluations record that attempt as the policy's failure and go on.

    Args:
        policy: The policy.
        obs: The observation.
        privileged_objects: Ground truth for a privileged policy (passed as its second argument).
    """
    t0 = time.perf_counter()
    error = None
    try:
        out = policy.act(obs) if privileged_objects is None else policy.act(obs, privileged_objects)
        if not isinstance(out, PolicyOutput):
            raise TypeError(f"act() returned {type(out).__name__}, not a PolicyOutput")
        if out.grasp is not None and not isinstance(out.grasp, Grasp):
            raise TypeError(f"PolicyOutput.grasp is a {type(out.grasp).__name__}, not a Grasp or None")
        action = np.full(8, np.nan, np.float32) if out.grasp is None else np.asarray(out.grasp.to_action(), np.float32)
    except Exception as exc:  # noqa: BLE001 - any policy failure is recorded, not raised
        out, action, error = PolicyOutput(grasp=None), np.full(8, np.nan, np.float32), f"{type(exc).__name__}: {exc}"
    return Decision(out, action, error, time.perf_counter() - t0)


def _entry_points() -> dict:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def policy_names() -> list[str]:
    """Names of the installed policies (entry points of :data:`ENTRY_POINT_GROUP`)."""
    return sorted(_entry_points())


def _load_spec(spec: str):
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ZeroGraspError(f"policy {spec!r}: cannot import module {module_name!r}: {exc}") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ZeroGraspError(f"policy {spec!r}: module {module_name!r} has no attribute {attr!r}") from None


def check_policy_name(name: str) -> None:
    """Raise :class:`ZeroGraspError` unless ``name`` is an installed policy or a ``module:attr`` spec.

    Does not import anything for installed names (cheap); a spec is imported to be checked.
    """
    _find_factory(name, load=False)


def _find_factory(name: str, load: bool):
    """The factory of ``name`` (a spec is always imported; an installed name only with ``load``)."""
    if ":" in name:
        return _load_spec(name)
    installed = _entry_points()
    if name not in installed:
        raise ZeroGraspError(f"unknown policy {name!r}; available: {', '.join(sorted(installed))} (or module:Class)")
    return installed[name].load() if load else None


def make_policy(name: str) -> Policy:
    """Build the policy ``name``: an installed name (see :func:`policy_names`) or ``module:attr``.

    Raises:
        ZeroGraspError: Unknown name (the message lists the installed ones), a spec that does
            not import, or an object that is not a policy.
    """
    factory = _find_factory(name, load=True)
    policy = factory()
    if not isinstance(policy, Policy):
        raise ZeroGraspError(f"policy {name!r}: {factory!r}() returned {type(policy).__name__}, "
                             "which lacks name / reset / act")
    return policy


def _settings_json(value):
    """``value`` (a dataclass as a dict) with every path of an existing file replaced by the
    file's sha256, so a fingerprint follows the weights a policy loads, not where they lie."""
    if isinstance(value, dict):
        return {k: _settings_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_settings_json(v) for v in value]
    if isinstance(value, str) and os.path.isfile(value):
        return "sha256:" + file_sha256(value)
    return value if value is None or isinstance(value, (bool, int, float, str)) else repr(value)


def policy_fingerprint(name: str) -> str | None:
    """Short hash of what policy ``name`` is set to: its dataclass ``config`` (defaults included;
    weight files by content). Saved results carry it, so results of a policy whose settings or
    weights changed are not reused. None for a policy without a dataclass ``config``.

    Raises:
        ZeroGraspError: As :func:`make_policy`.
    """
    config = getattr(make_policy(name), "config", None)
    if config is None or not dataclasses.is_dataclass(config):
        return None
    settings = {"type": f"{type(config).__module__}.{type(config).__qualname__}",
                "config": _settings_json(dataclasses.asdict(config))}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def is_privileged(policy: Policy) -> bool:
    """Whether ``policy.act`` takes the simulator's ground truth as a second argument."""
    return bool(getattr(policy, "privileged", False))


def fallback_grasp(obs: dict, masks: np.ndarray | None = None) -> Grasp | None:
    """A last-resort grasp when a policy finds none: top-down, fully open, at the centroid of
    the largest visible object mask, 2 cm below the highest of its observed points, closing
    across the narrow side of the mask's points (their minor horizontal principal axis).

    Args:
        obs: The observation (``depth``, ``intrinsics``, ``cam_to_world`` and, unless
            ``masks`` is given, ``segmentation``).
        masks: (H, W) int instance labels to use instead of ``obs["segmentation"]``.

    Returns:
        The grasp (world frame), or None when no object is visible.
    """
    seg = np.asarray(obs["segmentation"] if masks is None else masks)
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
    return Grasp(center, rotation, MAX_OPENING_M, score=0.0)
