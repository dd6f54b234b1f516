"""Your own grasp policy: a top-down grasp at the top of the largest visible object.

A policy is any object with a ``name``, ``reset(seed)`` and ``act(obs) -> PolicyOutput`` (the
:class:`zerograsp_env.policies.Policy` protocol). ``obs`` is the observation of
``ZeroGraspPick-v0``: ``rgb``, ``depth`` [m], ``segmentation`` (0 background, 1..N objects),
``intrinsics`` (3x3) and ``cam_to_world`` (4x4, OpenCV camera axes); the world frame is the
robot base, z up, metres. ``act`` returns a :class:`~zerograsp_env.policies.PolicyOutput` whose
``grasp`` is a :class:`~zerograsp_env.grasp.Grasp` (TCP position, rotation with columns
approach / closing / normal, opening width) or None; the other fields are only drawn in
recordings (``--record``).

Try it without installing anything (a ``module:attribute`` spec)::

    PYTHONPATH=examples zerograsp-evaluate --policy custom_policy:TopDownPolicy --scenes 2
    python examples/custom_policy.py --scenes 2          # the same

Give it a name: in the ``pyproject.toml`` of the package that holds it, add an entry point to
the group the evaluation looks policies up in, install the package (``pip install -e .``), and
use the name::

    [project.entry-points."zerograsp_env.policies"]
    top-down = "custom_policy:TopDownPolicy"

    zerograsp-evaluate --policy top-down --scenes 10 --json runs/top_down.json

The entry point (or spec) names a callable that takes no arguments: a class, or a factory
function returning a configured instance. A policy that needs Triton (torch's kernel compiler,
e.g. through ocnn) should call ``policy.load_triton()`` before importing it: Triton crashes when
it is first loaded after Mesa's software renderer, unless loaded that way (see ``policy``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from zerograsp_env.camera import depth_to_points_world
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.policies import PolicyOutput

__all__ = ["TopDownPolicy"]


class TopDownPolicy:
    """Grasp the largest visible object from above, across its narrow side, at its top.

    Args:
        top_band_m: Points within this distance of the highest observed point of the object
            make up its top; the grasp is centred on them.
        depth_m: How far below the top the fingertips' centre goes [m].
        min_height_m: Lowest TCP height above the table [m] (the fingers must not hit it).
    """

    name = "top-down"

    def __init__(self, top_band_m: float = 0.01, depth_m: float = 0.02, min_height_m: float = 0.015):
        self.top_band_m = top_band_m
        self.depth_m = depth_m
        self.min_height_m = min_height_m

    def reset(self, seed: int | None = None) -> None:
        """Nothing to forget between episodes (the policy is deterministic)."""

    def act(self, obs: dict) -> PolicyOutput:
        seg = np.asarray(obs["segmentation"])
        labels, counts = np.unique(seg[seg > 0], return_counts=True)
        if len(labels) == 0:
            return PolicyOutput(grasp=None)  # nothing visible
        mask = seg == labels[np.argmax(counts)]
        points = depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], mask)
        if len(points) < 3:
            return PolicyOutput(grasp=None)
        top_z = points[:, 2].max()
        top = points[points[:, 2] >= top_z - self.top_band_m]
        position = top.mean(axis=0)
        position[2] = max(self.min_height_m, top_z - self.depth_m)
        # Close across the narrow side: the minor horizontal principal axis of the whole object.
        xy = points[:, :2] - points[:, :2].mean(axis=0)
        minor = np.linalg.eigh(xy.T @ xy)[1][:, 0]
        approach, closing = np.array([0.0, 0.0, -1.0]), np.array([minor[0], minor[1], 0.0])
        rotation = np.column_stack([approach, closing, np.cross(approach, closing)])
        grasp = Grasp(position, rotation, MAX_OPENING_M, score=1.0)
        return PolicyOutput(grasp=grasp, candidates=[grasp], points_world_m=points,
                            debug={"object_label": int(labels[np.argmax(counts)]), "top_z_m": float(top_z)})


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # so that `custom_policy` imports
    from zerograsp_env.evaluation.evaluate import main

    sys.exit(main(["--policy", "custom_policy:TopDownPolicy", *sys.argv[1:]]))
