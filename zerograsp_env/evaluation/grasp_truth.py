"""Ground truth at a grasp: what the true surface of an object looks like between the pads.

Privileged (it reads the simulator's meshes and poses, ``privileged_objects()``): for failure
analysis only, never for a policy. The diagnosis examples (``examples/empty_grasp_diagnosis.py``
for clutter removal, ``examples/pick_failure_diagnosis.py`` for the arm cell) measure every
executed grasp with it.

For a grasp (gripper frame: x approach, y closing, z = x × y; TCP at the centre of the pads) and
an object's surface samples in the world frame:

* :func:`points_between`: samples inside the hand's closing region
  (:func:`zerograsp_env.hand.check_grasps`, no table test);
* :func:`contact_quality`: the force-closure measure ``min(n_L . y, -n_R . y)`` of the two
  contact bands' median outward normals, as the contact refinement measures it
  (:func:`policy.contact_refinement.refine_grasps` with no gap, shift or turn); 1 for pads on
  opposite faces square to the closing axis, about 0.7 across a box's vertical edge at 45 deg;
  a contact holds only while ``n . y >= cos(atan(mu))`` (0.64 for the pads' mu = 1.2);
* :func:`contact_span_m`: the object's extent between the two contacts along y;
* :func:`pad_overlap` : how far the object reaches between the fingers from their tips
  (:func:`zerograsp_env.hand.pad_overlap_m`).

:func:`column` and :func:`success_by_band` summarise such per-grasp rows. Lengths in metres.
"""

from __future__ import annotations

import numpy as np
import trimesh

from policy.contact_refinement import ContactRefinementConfig, refine_grasps
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M, check_grasps, pad_overlap_m

__all__ = ["SURFACE_SAMPLES", "TrueSurfaces", "column", "contact_quality", "contact_span_m", "measure_grasp",
           "pad_overlap", "points_between", "success_by_band"]

#: True-surface samples per object.
SURFACE_SAMPLES = 4000


class TrueSurfaces:
    """Evenly spaced samples of each object's true surface, drawn once per object name.

    Args:
        samples: Samples per object.
        seed: Seed of the sampling.
    """

    def __init__(self, samples: int = SURFACE_SAMPLES, seed: int = 0):
        if samples < 1:
            raise ValueError(f"samples must be >= 1, found {samples}")
        self.samples, self.seed = int(samples), int(seed)
        self._object_frame: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def world(self, obj) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points [m] and (N, 3) outward unit normals of ``obj``'s surface in the world frame.

        Args:
            obj: A :class:`~zerograsp_env.pick_v0.PrivilegedObject` (``name``, ``asset`` with
                ``vertices_m`` / ``faces`` in the object frame, ``T_world_object`` (4, 4)).
        """
        if obj.name not in self._object_frame:
            mesh = trimesh.Trimesh(obj.asset.vertices_m, obj.asset.faces, process=False)
            pts, faces = trimesh.sample.sample_surface_even(mesh, self.samples, seed=self.seed)
            self._object_frame[obj.name] = (np.asarray(pts), np.asarray(mesh.face_normals[faces]))
        pts, nrm = self._object_frame[obj.name]
        T = np.asarray(obj.T_world_object, dtype=float)
        return pts @ T[:3, :3].T + T[:3, 3], nrm @ T[:3, :3].T


def points_between(grasp: Grasp, points_world_m: np.ndarray) -> int:
    """Points (N, 3) [m, world] in the closing region of ``grasp`` (no table test)."""
    res = check_grasps(grasp.position_world_m[None], grasp.rotation_world[None], np.array([grasp.width_m]),
                       np.asarray(points_world_m, dtype=float).reshape(-1, 3), table_height_m=None)
    return int(res.points_between_fingers[0])


#: :func:`policy.contact_refinement.refine_grasps` as a measurement only: the grasp's own slab
#: (no gap beyond the opening, no depth or side shift, no turn, no width limit).
_MEASURE = ContactRefinementConfig(min_gap_m=0.0, max_gap_m=0.0, max_depth_shift_m=0.0, max_side_shift_m=0.0,
                                   max_align_rad=0.0, max_span_m=np.inf)


def _refine_in_place(grasp: Grasp, points_world_m: np.ndarray, normals_world: np.ndarray | None, width_m: float):
    """The contact refinement as a measurement only: the grasp's own slab at ``width_m``."""
    return refine_grasps(grasp.position_world_m[None], grasp.rotation_world[None], [width_m],
                         np.asarray(points_world_m, dtype=float).reshape(-1, 3), config=_MEASURE,
                         object_normals=normals_world)


def contact_quality(grasp: Grasp, points_world_m: np.ndarray, normals_world: np.ndarray) -> float | None:
    """``min(n_L . y, -n_R . y)`` of the contacts at ``grasp`` on a surface (points and outward
    unit normals (N, 3), world frame), in [-1, 1]; None without contacts on both sides."""
    q = _refine_in_place(grasp, points_world_m, np.asarray(normals_world, dtype=float), grasp.width_m).quality[0]
    return None if np.isnan(q) else float(q)


def contact_span_m(grasp: Grasp, points_world_m: np.ndarray) -> float:
    """Distance along the closing axis between the two contacts of the surface points (N, 3)
    [m, world] in the grasp's slab, searched over the hand's full 80 mm opening, not only the
    grasp's own; nan where nothing lies there (an object wider than the opening reads nan)."""
    return float(_refine_in_place(grasp, points_world_m, None, MAX_OPENING_M).contact_span_m[0])


def pad_overlap(grasp: Grasp, points_world_m: np.ndarray) -> float:
    """How far the points (N, 3) [m, world] reach between the fingers of ``grasp`` from the
    fingertips back [m] (:func:`zerograsp_env.hand.pad_overlap_m`); 0 when none lies between."""
    return float(pad_overlap_m(grasp.position_world_m[None], grasp.rotation_world[None], [grasp.width_m],
                               np.asarray(points_world_m, dtype=float).reshape(-1, 3))[0])


def measure_grasp(grasp: Grasp, points_world_m: np.ndarray, normals_world: np.ndarray | None = None) -> dict:
    """All four measures of one surface at ``grasp``: ``between``, ``quality`` (None without
    normals or contacts), ``span_m`` (None where nan) and ``overlap_m``."""
    span = contact_span_m(grasp, points_world_m)
    return {
        "between": points_between(grasp, points_world_m),
        "quality": None if normals_world is None else contact_quality(grasp, points_world_m, normals_world),
        "span_m": None if np.isnan(span) else span,
        "overlap_m": pad_overlap(grasp, points_world_m),
    }


# ------------------------------------------------------------------ summaries of per-grasp rows
def column(rows: list[dict], key: str) -> np.ndarray:
    """(len(rows),) float values of ``key`` in ``rows``, NaN where it is None or missing."""
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=float)


def success_by_band(values: np.ndarray, ok: np.ndarray, bands, label) -> list[str]:
    """One line per band ``[lo, hi)`` of ``values`` (G,): its grasps and the success rate of
    ``ok`` (G,) bool among them; ``label(lo, hi)`` names the band."""
    values, ok = np.asarray(values, dtype=float), np.asarray(ok, dtype=bool)
    if values.shape != ok.shape:
        raise ValueError(f"values and ok: expected the same shape, found {values.shape} and {ok.shape}")
    lines = []
    for lo, hi in bands:
        sel = (values >= lo) & (values < hi)
        lines.append(f"  {label(lo, hi)}: {sel.sum():4d} grasps, success {np.mean(ok[sel]) if sel.any() else float('nan'):.2f}")
    return lines
