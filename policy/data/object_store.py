"""Per-object ground truth, computed once per object and stored as ``objects/<id>.npz``.

Contents (object frame, origin at the centre of mass): dense surface points and normals, SDF
samples, and the grasp candidates of :func:`policy.data.object_labels.object_ground_truth`
with the outcome of the physics test (:class:`policy.data.hand_validation.HandValidator`).
Only up to ``max_validated`` candidates per object go through the physics test (spread over
the surface points, best quality first); the others keep ``physics_ok = -1`` and never count
as valid.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from zerograsp_env.objects import ObjectAsset

from .hand_validation import HandValidationConfig, HandValidator
from .object_labels import ObjectLabelConfig, object_ground_truth
from .shards import is_complete_npz, read_npz, write_npz_atomic

__all__ = ["ObjectStoreConfig", "compute_object_record", "object_record_path", "load_object_record", "ensure_object_record"]


@dataclass(frozen=True)
class ObjectStoreConfig:
    """Per-object label settings.

    Attributes:
        labels: Surface / SDF / candidate sampling.
        validation: The physics test.
        max_validated: Candidates per object sent to the physics test.
    """

    labels: ObjectLabelConfig = field(default_factory=ObjectLabelConfig)
    validation: HandValidationConfig = field(default_factory=HandValidationConfig)
    max_validated: int = 384

    def as_dict(self) -> dict:
        return asdict(self)


def _select_for_validation(point_index: np.ndarray, quality: np.ndarray, k: int) -> np.ndarray:
    """Up to ``k`` candidate indices, round-robin over surface points, best quality first."""
    order = np.lexsort((-quality, point_index))  # by point, then quality descending
    rank = np.zeros(len(order), dtype=np.int64)
    pi = point_index[order]
    start = np.r_[0, np.nonzero(np.diff(pi))[0] + 1]
    for a, b in zip(start, np.r_[start[1:], len(pi)]):
        rank[a:b] = np.arange(b - a)
    pick = order[np.lexsort((-quality[order], rank))][:k]
    return np.sort(pick)


def compute_object_record(asset: ObjectAsset, config: ObjectStoreConfig, seed: int) -> dict[str, np.ndarray]:
    """Compute the stored arrays of one object (deterministic given ``seed``)."""
    rng = np.random.default_rng(seed)
    gt = object_ground_truth(asset, config.labels, rng)
    gs = gt.grasps
    physics = np.full(len(gs), -1, dtype=np.int8)
    if len(gs):
        chosen = _select_for_validation(gs.point_index, gs.quality, config.max_validated)
        held = HandValidator(asset, config.validation).validate(gs.subset(chosen))
        physics[chosen] = held.astype(np.int8)
    return {
        "points_m": gt.points_m.astype(np.float32),
        "normals": gt.normals.astype(np.float32),
        "sdf_points_m": gt.sdf_points_m.astype(np.float32),
        "sdf_m": gt.sdf_m.astype(np.float32),
        "grasp_centers_m": gs.centers_m.astype(np.float32),
        "grasp_rotations": gs.rotations.astype(np.float32),
        "grasp_widths_m": gs.widths_m.astype(np.float32),
        "grasp_depths_m": gs.depths_m.astype(np.float32),
        "grasp_quality": gs.quality.astype(np.float32),
        "grasp_min_friction": gs.min_friction.astype(np.float32),
        "grasp_point_index": gs.point_index.astype(np.int32),
        "grasp_physics_ok": physics,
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
        Summary stats: candidates, validated, held, whether it was computed now.
    """
    path = object_record_path(root, object_id)
    computed = False
    if not (path.is_file() and is_complete_npz(path)):
        write_npz_atomic(path, compute_object_record(asset_fn(), config, seed))
        computed = True
    rec = read_npz(path)
    ok = rec["grasp_physics_ok"]
    return {
        "object_id": object_id,
        "candidates": int(len(ok)),
        "validated": int((ok >= 0).sum()),
        "held": int((ok == 1).sum()),
        "computed": computed,
    }
