"""Per-object ground truth, computed once per object and stored as ``objects/<id>.npz``.

Contents (object frame, origin at the centre of mass): dense surface points and normals, SDF
samples, and the executed grasp tries of :func:`policy.data.executed_labels.execute_object_trials`
(positives AND negatives, each with its outcome, the rest pose it was tried in and its analytic
features). Scenes reuse these tries: :func:`policy.data.scenes.scene_grasp_labels` moves them
with the object's pose and re-tests them against the table and the other objects.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from zerograsp_env.objects import ObjectAsset

from .executed_labels import OUTCOMES, ExecutedLabelConfig, execute_object_trials
from .object_labels import ObjectLabelConfig, surface_ground_truth
from .shards import is_complete_npz, read_npz, write_npz_atomic

__all__ = ["ObjectStoreConfig", "compute_object_record", "object_record_path", "load_object_record", "ensure_object_record"]


@dataclass(frozen=True)
class ObjectStoreConfig:
    """Per-object label settings.

    Attributes:
        labels: Surface and SDF sampling (its grasp settings are unused).
        trials: Candidate sampling and execution with the floating hand.
    """

    labels: ObjectLabelConfig = field(default_factory=ObjectLabelConfig)
    trials: ExecutedLabelConfig = field(default_factory=ExecutedLabelConfig)

    def as_dict(self) -> dict:
        return asdict(self)


def compute_object_record(asset: ObjectAsset, config: ObjectStoreConfig, seed: int) -> dict[str, np.ndarray]:
    """Compute the stored arrays of one object (deterministic given ``seed``)."""
    rng = np.random.default_rng(seed)
    points, normals, sdf_points, sdf = surface_ground_truth(asset, config.labels, rng)
    trials = execute_object_trials(asset, points, normals, rng, config.trials)
    gs = trials.grasps
    return {
        "points_m": points.astype(np.float32),
        "normals": normals.astype(np.float32),
        "sdf_points_m": sdf_points.astype(np.float32),
        "sdf_m": sdf.astype(np.float32),
        "grasp_centers_m": gs.centers_m.astype(np.float32),
        "grasp_rotations": gs.rotations.astype(np.float32),
        "grasp_widths_m": gs.widths_m.astype(np.float32),
        "grasp_depths_m": gs.depths_m.astype(np.float32),
        "grasp_quality": gs.quality.astype(np.float32),
        "grasp_min_friction": gs.min_friction.astype(np.float32),
        "grasp_point_index": gs.point_index.astype(np.int32),
        "grasp_physics_ok": gs.physics_ok.astype(np.int8),
        "grasp_outcome": trials.outcome.astype(np.int8),
        "grasp_kind": trials.kind.astype(np.int8),
        "grasp_pose_index": trials.pose_index.astype(np.int16),
        "grasp_closed_width_m": trials.closed_width_m.astype(np.float32),
        "rest_poses_world": trials.rest_poses.astype(np.float64),
        "mass_kg": np.float32(asset.mass_kg),
    }


def object_record_path(root: str | Path, object_id: str) -> Path:
    return Path(root) / "objects" / f"{object_id}.npz"


def load_object_record(root: str | Path, object_id: str) -> dict[str, np.ndarray]:
    """Load a stored object record (float arrays as float64)."""
    rec = read_npz(object_record_path(root, object_id))
    return {k: (v.astype(np.float64) if v.dtype == np.float32 else v) for k, v in rec.items()}


def ensure_object_record(root: str | Path, object_id: str, asset_fn, config: ObjectStoreConfig, seed: int) -> dict:
    """Compute and store the record of ``object_id`` unless a complete one exists.

    Returns:
        Summary stats: tries, successes, tries per outcome, whether it was computed now and the
        seconds that took (0 if it was not; timings stay out of the record, which is
        deterministic).
    """
    path = object_record_path(root, object_id)
    computed, seconds = False, 0.0
    if not (path.is_file() and is_complete_npz(path)):
        t0 = time.perf_counter()
        write_npz_atomic(path, compute_object_record(asset_fn(), config, seed))
        computed, seconds = True, time.perf_counter() - t0
    rec = read_npz(path)
    outcome = Counter(OUTCOMES[int(o)] for o in rec["grasp_outcome"])
    return {
        "object_id": object_id,
        "tries": int(len(rec["grasp_outcome"])),
        "successes": int(outcome["success"]),
        "outcomes": {k: int(outcome[k]) for k in OUTCOMES},
        "label_seconds": seconds,
        "computed": computed,
    }
