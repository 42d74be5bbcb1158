"""Errors of the simulated volunteer and rig."""

from __future__ import annotations

from pipeline.core.errors import ComputationError

__all__ = ["MotorModelError", "WriteError"]


class MotorModelError(ComputationError):
    """The motor model cannot produce a movement (no feasible swivel, limits left).

    ``index``: the point of the batch that failed, where the failure lies at one point;
    ``pose``: which pose of the trial that was (``rest``, ``2-2 pour_point``, ...), once known.
    """

    def __init__(self, message: str, index: int | None = None, pose: str | None = None) -> None:
        self.index = index
        self.pose = pose
        super().__init__(message)


class WriteError(ComputationError):
    """A recording could not be written; the message names the file and the offending input."""
