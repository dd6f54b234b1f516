"""A short hash of the cell's physics, so that results and labels say which cell made them.

A grasp outcome depends on more than the policy and the scene: on the pads' contact impedance,
the finger servo, the timestep, the executor's motion and success rule... When one of those
changes (as the pads' impedance did in commit 7b73c12), results computed before the change must
not be reused as if they were current. :func:`physics_fingerprint` hashes what decides the
outcome of a grasp in the cell, for one robot:

* the compiled model of the empty cell around that robot, with one built-in box: the
  physics options (timestep, integrator, cone, impratio ...) and the contact, joint, actuator,
  tendon, equality and inertial parameters of every element, rounded to 6 significant digits
  (so that the last bits of mesh-derived inertias do not make two hosts differ);
* the default executor config of that robot (:class:`~zerograsp_env.executor.ExecutionConfig`
  for the arm, :class:`~zerograsp_env.hand_execution.FloatingHandConfig` for the hand);
* MuJoCo's version.

Rendering settings, names and object meshes are not part of it: the scene's objects are keyed
separately by whoever keys on them (object folder fingerprints, the dataset's object set).

The clutter-removal CLI keys its result reuse on it and the data generator stores it in the
dataset's manifest (a set is only resumed by the same physics).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json

import mujoco
import numpy as np

from .builtin_objects import builtin_object_asset
from .clutter_removal_v0 import ROBOTS
from .errors import ZeroGraspError
from .executor import ExecutionConfig
from .hand_execution import FloatingHandConfig
from .hand_robot import build_hand_scene_spec
from .scene import CellLayout, build_cell_spec

__all__ = ["physics_fingerprint", "physics_summary"]

#: The built-in object the cell is compiled with: it carries the objects' contact parameters
#: (friction, condim, solver settings of :func:`~zerograsp_env.scene.build_cell_spec`) into the hash.
_REFERENCE_OBJECT = "box_4x6x10cm"

_OPTION_FIELDS = ("timestep", "integrator", "cone", "jacobian", "solver", "iterations", "tolerance",
                  "ls_iterations", "noslip_iterations", "impratio", "gravity", "o_margin", "disableflags",
                  "enableflags")
_MODEL_FIELDS = (
    "geom_type", "geom_size", "geom_contype", "geom_conaffinity", "geom_condim", "geom_priority",
    "geom_friction", "geom_solref", "geom_solimp", "geom_margin", "geom_gap",
    "body_mass", "body_inertia", "body_gravcomp",
    "jnt_type", "jnt_range", "jnt_solref", "jnt_solimp", "jnt_stiffness",
    "dof_armature", "dof_damping", "dof_frictionloss",
    "actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "actuator_ctrlrange",
    "tendon_solref_lim", "tendon_solimp_lim", "eq_type", "eq_solref", "eq_solimp",
)


def _rounded(values) -> list:
    """``values`` flattened, as floats rounded to 6 significant digits (JSON-stable)."""
    return [float(f"{v:.6g}") for v in np.asarray(values, dtype=float).reshape(-1)]


@functools.lru_cache(maxsize=None)
def physics_summary(robot: str) -> dict:
    """What :func:`physics_fingerprint` hashes for ``robot`` ("panda" or "hand"): a JSON-able dict
    ``{"mujoco": version, "option": {...}, "model": {...}, "executor": {...}}``.

    Raises:
        ZeroGraspError: For an unknown robot.
    """
    if robot not in ROBOTS:
        raise ZeroGraspError(f"robot must be one of {list(ROBOTS)}, got {robot!r}")
    objects = [builtin_object_asset(_REFERENCE_OBJECT)]
    if robot == "hand":
        spec, executor = build_hand_scene_spec(objects), FloatingHandConfig()
    else:
        spec, executor = build_cell_spec(CellLayout(), objects), ExecutionConfig()
    model = spec.compile()
    return {
        "mujoco": mujoco.__version__,
        "option": {name: _rounded(getattr(model.opt, name)) for name in _OPTION_FIELDS},
        "model": {name: _rounded(getattr(model, name)) for name in _MODEL_FIELDS},
        "executor": json.loads(json.dumps(dataclasses.asdict(executor), default=str)),
    }


def physics_fingerprint(robot: str) -> str:
    """16 hex digits of sha256 over :func:`physics_summary` of ``robot`` ("panda" or "hand").

    Equal fingerprints: grasps executed in either cell meet the same physics and the same
    executor. Compiling the cell takes about a second the first time; the result is cached for
    the process.
    """
    text = json.dumps(physics_summary(robot), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
