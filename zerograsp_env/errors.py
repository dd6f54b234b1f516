"""Exceptions raised by the simulated pick cell.

Three tiers, as in the rest of the project:

* :class:`ZeroGraspError` (and subclasses) for problems a user can fix: a bad mesh file, an
  unknown policy name, a missing asset. Messages name the bad value and the valid choices.
* :class:`ValueError` for arrays of the wrong shape (expected vs found).
* ``assert`` only for internal invariants.
"""

from __future__ import annotations


class ZeroGraspError(Exception):
    """Base class of every error raised on purpose by this project."""


class AssetError(ZeroGraspError):
    """A robot or object asset cannot be found or converted."""


class MeshLoadError(AssetError):
    """A mesh file is missing, corrupt, empty or cannot be made usable.

    The message always names the offending file.
    """


class PhysicsError(ZeroGraspError):
    """The simulation diverged (NaN / Inf state or MuJoCo instability warning)."""
