"""Errors of reading and checking recordings."""

from __future__ import annotations

from pathlib import Path

from pipeline.core.errors import ComputationError, InputError

__all__ = [
    "RULES",
    "WHOLE_FILE",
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
    None when the logs disagree with each other; ``rule`` names the decision (one of `RULES`:
    ``clock_motion``, ``imu_coverage``, ``clock_overlap``, ``clock_search_bound``,
    ``clock_correlation``).
    """

    def __init__(self, message: str, side: str | None = None, rule: str = "clock") -> None:
        self.side = side
        self.rule = rule
        super().__init__(message)


class ImuAlignmentError(InputError):
    """The IMU data cannot give a prono-supination angle (no still pose, degenerate axis...)."""


class McapChunkError(InputError):
    """A chunk that cannot be decompressed, fails its CRC or holds a malformed record."""


WHOLE_FILE = "whole file"

# Every rule a trial can be quarantined by, and the params key that bounds the decision where
# one does (its reasons name that key and its value; tests/ingest/test_reasons.py walks every
# reason in pipeline/ingest/ against this table). None: the file itself is at fault.
RULES: dict[str, str | None] = {
    # integrity: the recording cannot be read as what it claims to be
    "missing_file": None,
    "format": None,
    "unreadable": None,
    "truncated": None,
    "chunk": None,
    "message_count": None,
    "message_encoding": None,
    "topic_empty": None,
    "layout": None,
    "decoder": None,
    "finite": None,
    "duplicate_stamp": None,
    "schema": None,
    "manifest_files": None,
    "orphan": None,
    # what the rig is configured to record
    "topic_missing": "ingest.topics",
    "message_type": "ingest.msgtypes",
    "joint_names": "ingest.joint_names",
    # plausibility (pipeline/ingest/plausibility.py)
    "stamp_order": "ingest.plausibility.max_reorder_s",
    "joint_range": "ingest.plausibility.joint_margin_deg",
    "joint_speed": "ingest.plausibility.max_joint_speed_deg_s",
    "joint_jump": "ingest.plausibility.max_joint_speed_deg_s",
    "position_velocity": "ingest.plausibility.step_tolerance_deg",
    "velocity_difference": "ingest.plausibility.velocity_tolerance_deg_s",
    "imu_gyro_range": "ingest.plausibility.imu_gyro_range_deg_s",
    "imu_accel_range": "ingest.plausibility.imu_accel_range_m_s2",
    "quaternion_norm": "ingest.plausibility.quaternion_norm_tolerance",
    "object_jump": "ingest.plausibility.max_object_speed_m_s",
    "stamp_latency": "ingest.plausibility.max_latency_jitter_s",
    # clock alignment and prono-supination (pipeline/ingest/clock.py, trial.py)
    "clock_motion": None,
    "clock_correlation": "ingest.clock.min_correlation",
    "clock_search_bound": "ingest.clock.max_offset_s",
    "imu_coverage": "ingest.max_gap_s",
    "clock_overlap": "ingest.clock.window_s",
    "wps_estimate": "ingest.imu.still_s",
}


class RecordingError(InputError):
    """A recording that cannot be used; carries where (file, topic, time), why, and the rule
    that failed (``rule``: a plausibility rule, or the integrity or alignment check).

    A reason about one sample carries its stamp (``time_ns``); one about the file as a whole
    (unreadable, a missing topic, a clock that cannot be aligned) has ``time_ns`` None and says
    so: ``at`` is ``"whole file"``.
    """

    def __init__(
        self,
        file: str | Path,
        reason: str,
        topic: str | None = None,
        time_ns: int | None = None,
        rule: str = "integrity",
    ) -> None:
        self.file = str(file)
        self.reason = reason
        self.topic = topic
        self.time_ns = time_ns
        self.rule = rule
        where = f"{self.file}" + (f" [{topic}]" if topic else "")
        when = f" at t={time_ns} ns" if time_ns is not None else f" ({WHOLE_FILE})"
        super().__init__(f"{where}{when} ({rule}): {reason}")

    @property
    def at(self) -> str:
        """``"t=<ns>"`` of the offending sample, or ``"whole file"``."""
        return WHOLE_FILE if self.time_ns is None else f"t={self.time_ns}"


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
