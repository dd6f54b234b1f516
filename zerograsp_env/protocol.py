"""Attempt bookkeeping of the paper's real-robot protocol.

Every attempt is attributed to one object; an object is removed after it is picked or after
its ``max_attempts``-th failed attempt; the episode ends when no object is left.
Success rate = objects picked / objects.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

__all__ = ["AttemptRecord", "ObjectRecord", "PickProtocol"]


@dataclass(frozen=True)
class AttemptRecord:
    """One grasp attempt.

    Attributes:
        attempt: 1-based index of the attempt in the episode.
        object: Name of the object the attempt is attributed to.
        object_label: Its segmentation label (1..N).
        object_attempt: 1-based attempt number on that object.
        success: Whether that object ended in the drop bin.
        failure_reason: None on success, else one of ``executor.FAILURE_REASONS``.
        sim_time_s: Simulated duration of the attempt [s].
        detail: Human-readable detail of an ``invalid_action`` (what was wrong), else None.

    Wall-clock timings are kept out of the record so that the same seed and actions give the
    same records (see ``ZeroGraspPickEnv.last_execution`` for them).
    """

    attempt: int
    object: str
    object_label: int
    object_attempt: int
    success: bool
    failure_reason: str | None
    sim_time_s: float
    detail: str | None = None

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class ObjectRecord:
    """Per-object outcome: attempts used, success, reasons of failed attempts."""

    name: str
    label: int
    attempts: int = 0
    success: bool = False
    removed: bool = False
    failure_reasons: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "attempts": self.attempts,
            "success": self.success,
            "failure_reasons": list(self.failure_reasons),
        }


class PickProtocol:
    """Counts attempts per object and decides which objects remain.

    Args:
        object_names: Names of the objects in the scene; labels are 1..N in this order.
        max_attempts: Attempts allowed per object (3 in the paper).
    """

    def __init__(self, object_names: list[str], max_attempts: int = 3):
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, found {max_attempts}")
        self.max_attempts = max_attempts
        self.objects = [ObjectRecord(n, i + 1) for i, n in enumerate(object_names)]
        self.attempts: list[AttemptRecord] = []

    @property
    def remaining_labels(self) -> list[int]:
        """Labels (1..N) of the objects still in play."""
        return [o.label for o in self.objects if not o.removed]

    @property
    def done(self) -> bool:
        return not self.remaining_labels

    def record(
        self, label: int, success: bool, reason: str | None, sim_time_s: float = 0.0, detail: str | None = None
    ) -> AttemptRecord:
        """Log an attempt on object ``label``; returns the record. Removes the object if done."""
        obj = self.objects[label - 1]
        if obj.removed:
            raise ValueError(f"object {obj.name!r} (label {label}) was already removed")
        obj.attempts += 1
        if success:
            obj.success = True
            obj.removed = True
        else:
            assert reason is not None, "a failed attempt needs a reason"
            obj.failure_reasons.append(reason)
            if obj.attempts >= self.max_attempts:
                obj.removed = True
        rec = AttemptRecord(
            attempt=len(self.attempts) + 1,
            object=obj.name,
            object_label=label,
            object_attempt=obj.attempts,
            success=success,
            failure_reason=None if success else reason,
            sim_time_s=round(sim_time_s, 6),
            detail=detail,
        )
        self.attempts.append(rec)
        return rec

    def mark_removed(self, label: int, success: bool, reason: str | None = None) -> None:
        """Remove an object that left the pick area without an attempt of its own.

        An object knocked into the bin counts as picked; one knocked off the table is lost.
        """
        obj = self.objects[label - 1]
        if obj.removed:
            return
        obj.removed = True
        obj.success = success
        if not success and reason:
            obj.failure_reasons.append(reason)
