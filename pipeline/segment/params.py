"""`params.yaml:segment` — subtask segmentation (owner: the segment stage).

See `pipeline.segment.boundaries` for the boundary convention and the two methods.
"""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from pipeline.core.kinematics import JOINTS, NESM_JOINTS
from pipeline.core.params import Section


class SegmentParams(Section):
    speed_joints: list[str] = Field(default_factory=lambda: list(NESM_JOINTS))
    smooth_window_s: float = Field(default=0.25, gt=0.0, le=1.0)
    on_fraction: float = Field(default=0.1, gt=0.0, lt=1.0)
    off_fraction: float = Field(default=0.04, gt=0.0, lt=1.0)
    noise_factor: float = Field(default=5.0, ge=0.0)
    edge_lo: float = Field(default=0.05, gt=0.0, lt=1.0)
    edge_hi: float = Field(default=0.25, gt=0.0, lt=1.0)
    min_peak_fraction: float = Field(default=0.15, ge=0.0, lt=1.0)
    min_dwell_s: float = Field(default=0.08, ge=0.0)
    min_motion_s: float = Field(default=0.25, ge=0.0)
    event_margin_s: float = Field(default=0.2, ge=0.0)
    n_jobs: int = Field(default=2, ge=1, le=64)

    @field_validator("speed_joints")
    @classmethod
    def _known_joints(cls, value: list[str]) -> list[str]:
        unknown = [j for j in value if j not in JOINTS]
        if unknown or not value:
            raise ValueError(f"speed_joints must be a non-empty subset of {JOINTS}, got {value}")
        return value

    @model_validator(mode="after")
    def _ordered(self) -> SegmentParams:
        if not self.off_fraction < self.on_fraction:
            raise ValueError("off_fraction must be below on_fraction (hysteresis)")
        if not self.edge_lo < self.edge_hi:
            raise ValueError("edge_lo must be below edge_hi")
        return self

    def settings(self):
        """The library's `SegmentSettings` from these params."""
        from pipeline.segment.boundaries import SegmentSettings

        return SegmentSettings(**self.model_dump(exclude={"speed_joints", "n_jobs"}))


SECTIONS = {"segment": SegmentParams}
