"""Attempt bookkeeping of the paper's real-robot protocol.

Every attempt is attributed to one object; an object is removed after it is picked or after
its ``max_attempts``-th failed attempt; the episode ends when no object is left.
Success rate = objects picked / objects.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

__all__ = ["AttemptRecord", "ClutterRemovalRound", "ObjectRecord", "PickProtocol", "ROUND_TERMINATIONS"]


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


#: Why a clutter-removal round ended.
ROUND_TERMINATIONS = ("clear", "failures", "no_grasp", "max_grasps")


class ClutterRemovalRound:
    """Bookkeeping of one clutter-removal round (VGN / GIGA): grasps, successes, termination.

    GSR = successful grasps / attempted grasps; DR = objects removed by a successful grasp /
    objects presented. Objects pushed out of the workspace leave the round without counting as
    cleared.

    Args:
        object_names: Names of the objects presented; labels are 1..N in this order.
        max_consecutive_failures: The round stops after this many failed grasps in a row (2:
            the released code of VGN and GIGA, ``MAX_CONSECUTIVE_FAILURES = 2``; its counter
            starts at 1, is reset to 1 after every grasp that is not a second failure in a row,
            and the loop runs while it is below 2).
    """

    def __init__(self, object_names: list[str], max_consecutive_failures: int = 2):
        if max_consecutive_failures < 1:
            raise ValueError(f"max_consecutive_failures must be >= 1, found {max_consecutive_failures}")
        self.max_consecutive_failures = int(max_consecutive_failures)
        self.objects = [ObjectRecord(n, i + 1) for i, n in enumerate(object_names)]
        self.attempts: list[dict] = []
        self.consecutive_failures = 0
        self.termination: str | None = None

    @property
    def remaining_labels(self) -> list[int]:
        """Labels (1..N) of the objects still on the table."""
        return [o.label for o in self.objects if not o.removed]

    @property
    def done(self) -> bool:
        return self.termination is not None

    def record(self, label: int | None, success: bool, reason: str | None, sim_time_s: float = 0.0,
               detail: str | None = None) -> dict:
        """Log a grasp (on object ``label``, None when it touched none); returns its record."""
        if self.done:
            raise ValueError(f"the round has ended ({self.termination})")
        name = None
        if label is not None:
            obj = self.objects[label - 1]
            obj.attempts += 1
            name = obj.name
            if success:
                obj.success = obj.removed = True
            else:
                obj.failure_reasons.append(reason)
        if not success and reason is None:
            raise ValueError("a failed grasp needs a reason")
        self.consecutive_failures = 0 if success else self.consecutive_failures + 1
        rec = {"attempt": len(self.attempts) + 1, "object": name, "object_label": label, "success": bool(success),
               "failure_reason": None if success else reason, "sim_time_s": round(float(sim_time_s), 6),
               "detail": detail}
        self.attempts.append(rec)
        return rec

    def remove(self, label: int, reason: str) -> None:
        """An object left the workspace without a grasp (not cleared)."""
        obj = self.objects[label - 1]
        if not obj.removed:
            obj.removed = True
            obj.failure_reasons.append(reason)

    def update_termination(self, no_grasp: bool = False, max_grasps: int | None = None) -> str | None:
        """Decide whether the round ends now (first match: clear, no grasp, failures, max grasps)."""
        if self.termination is None:
            if not self.remaining_labels:
                self.termination = "clear"
            elif no_grasp:
                self.termination = "no_grasp"
            elif self.consecutive_failures >= self.max_consecutive_failures:
                self.termination = "failures"
            elif max_grasps is not None and len(self.attempts) >= max_grasps:
                self.termination = "max_grasps"
        return self.termination

    def summary(self) -> dict:
        """``objects_presented``, ``objects_cleared``, ``grasps``, ``successes``, ``gsr``, ``dr``,
        ``termination``, ``failure_reasons`` (counts)."""
        grasps = len(self.attempts)
        successes = sum(a["success"] for a in self.attempts)
        cleared = sum(o.success for o in self.objects)
        reasons: dict[str, int] = {}
        for a in self.attempts:
            if not a["success"]:
                reasons[a["failure_reason"]] = reasons.get(a["failure_reason"], 0) + 1
        n = len(self.objects)
        return {
            "objects_presented": n,
            "objects_cleared": cleared,
            "objects_left_workspace": sum(o.removed and not o.success for o in self.objects),
            "grasps": grasps,
            "successes": successes,
            "gsr": successes / grasps if grasps else None,
            "dr": cleared / n if n else None,
            "termination": self.termination,
            "failure_reasons": reasons,
        }
