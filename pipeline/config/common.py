"""Sections shared by several stages: the volunteer and the joint limits."""

from __future__ import annotations

from pydantic import Field, model_validator

from pipeline.config.base import Section
from pipeline.kinematics import JOINTS


class Subject(Section):
    subject_id: str
    upper_arm_m: float = Field(gt=0.15, lt=0.6)
    forearm_m: float = Field(gt=0.15, lt=0.6)


class JointRanges(Section):
    sAA: tuple[float, float]
    sFE: tuple[float, float]
    sIE: tuple[float, float]
    eFE: tuple[float, float]
    wPS: tuple[float, float]

    @model_validator(mode="after")
    def _ordered(self) -> JointRanges:
        for name in JOINTS:
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower limit {lo} must be below upper limit {hi}")
        return self

    def as_array_rad(self):
        """Limits as a (5, 2) float array in radians, joint order `JOINTS`."""
        import numpy as np

        return np.deg2rad(np.array([getattr(self, j) for j in JOINTS], dtype=float))


class JointSpeeds(Section):
    sAA: float = Field(gt=0)
    sFE: float = Field(gt=0)
    sIE: float = Field(gt=0)
    eFE: float = Field(gt=0)
    wPS: float = Field(gt=0)

    def as_array_rad(self):
        import numpy as np

        return np.deg2rad(np.array([getattr(self, j) for j in JOINTS], dtype=float))


class Limits(Section):
    mechanical_deg: JointRanges
    physiological_deg: JointRanges
    velocity_deg_s: JointSpeeds
