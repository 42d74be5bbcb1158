"""Errors of reading and checking recordings."""

from __future__ import annotations

from pathlib import Path

from pipeline.core.errors import ComputationError, InputError

__all__ = [
    "ClockAlignmentError",
    "ImuAlignmentError",
    "IngestError",
    "LayoutError",
    "ManifestError",
    "McapChunkError",
    "RecordingError",
]


class LayoutError(InputError):
    """A message does not have the byte layout its type implies."""


class ClockAlignmentError(InputError):
    """The two logs cannot be aligned (no overlap, no motion, no correlation peak).

    ``side`` says which log the failure lies in when it is one of them (``"nesm"``, ``"imu"``),
    None when the logs disagree with each other.
    """

    def __init__(self, message: str, side: str | None = None) -> None:
        self.side = side
        super().__init__(message)


class ImuAlignmentError(InputError):
    """The IMU data cannot give a prono-supination angle (no still pose, degenerate axis...)."""


class McapChunkError(InputError):
    """A chunk that cannot be decompressed, fails its CRC or holds a malformed record."""


class RecordingError(InputError):
    """A recording that cannot be used; carries where (file, topic, time), why, and the
    plausibility rule that failed (``rule``, None for integrity failures)."""

    def __init__(
        self,
        file: str | Path,
        reason: str,
        topic: str | None = None,
        time_ns: int | None = None,
        rule: str | None = None,
    ) -> None:
        self.file = str(file)
        self.reason = reason
        self.topic = topic
        self.time_ns = time_ns
        self.rule = rule
        where = f"{self.file}" + (f" [{topic}]" if topic else "")
        when = f" at t={time_ns} ns" if time_ns is not None else ""
        what = f" ({rule})" if rule else ""
        super().__init__(f"{where}{when}{what}: {reason}")


class ManifestError(InputError):
    """The trial manifest (or the recordings folder around it) breaks its contract; one line per
    violation, each naming file, row and column. Raised before any output exists."""

    def __init__(self, path: str | Path, violations: list) -> None:
        self.path = str(path)
        self.violations = list(violations)
        n = len(self.violations)
        head = (f"{self.path}: {n} violation{'s' if n != 1 else ''} of the manifest contract "
                "(docs/recordings.md); nothing is ingested until they are fixed")
        super().__init__("\n".join([head, *(str(v) for v in self.violations)]))


class IngestError(ComputationError):
    """The stage cannot run (no manifest) or quarantined too many trials."""
