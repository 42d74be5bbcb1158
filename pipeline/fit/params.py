"""`params.yaml:fit` — DMP constants, kernel allocation and LWR (owner: the fit stage).

See `pipeline.core.dmp` for the DMP form, the allocation (eqs 5–9) and where the kernels live.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from pipeline.core.params import Section

CRITICAL_KINDS = ("velocity_zero", "motion_ends", "acceleration_peak")


class FitParams(Section):
    n_kernels: int = Field(default=20, ge=2, le=200)
    allocation: Literal["critical", "uniform", "uniform_eq7"] = "critical"
    alpha_q: float = Field(default=25.0, gt=0.0)
    beta_q: float = Field(default=6.25, gt=0.0)
    alpha_x: float = Field(default=4.6, gt=0.0, le=20.0)
    # eqs 5–9
    alpha_z: float = Field(default=0.8, gt=0.0, lt=1.0)
    beta_z: float = Field(default=50.0, gt=0.0)
    gamma_z: float = Field(default=0.3, gt=0.0)
    delta_z: float = Field(default=0.001, gt=0.0)
    v_floor: float = Field(default=0.05, gt=0.0, lt=1.0)
    uniform_overlap: float = Field(default=0.5, gt=0.0, lt=1.0)
    # critical points
    critical_kinds: list[str] = Field(default_factory=lambda: ["velocity_zero", "motion_ends"])
    hysteresis: float = Field(default=0.1, gt=0.0, lt=1.0)
    min_prominence_deg: float = Field(default=0.5, ge=0.0)
    rest_fraction: float = Field(default=0.02, gt=0.0, lt=1.0)
    acc_prominence: float = Field(default=0.3, gt=0.0, lt=1.0)
    pool_bandwidth: float = Field(default=0.03, gt=0.0, lt=0.5)
    pool_min_support: float = Field(default=0.3, gt=0.0)
    # demonstrations
    smooth_window_s: float = Field(default=0.11, gt=0.0, le=1.0)
    polyorder: int = Field(default=3, ge=2, le=5)
    mode_threshold: float = Field(default=0.2, ge=0.0, lt=1.0)
    grid_samples: int = Field(default=1001, ge=101, le=20001)
    sweep_kernels: list[int] = Field(default_factory=lambda: [5, 10, 15, 20, 25, 30])
    n_jobs: int = Field(default=2, ge=1, le=64)

    @field_validator("critical_kinds")
    @classmethod
    def _known_kinds(cls, value: list[str]) -> list[str]:
        unknown = [k for k in value if k not in CRITICAL_KINDS]
        if unknown:
            raise ValueError(f"critical_kinds must be among {CRITICAL_KINDS}, got {unknown}")
        return value

    @field_validator("sweep_kernels")
    @classmethod
    def _counts(cls, value: list[int]) -> list[int]:
        if any(n < 2 for n in value):
            raise ValueError(f"sweep_kernels must all be ≥ 2, got {value}")
        return value

    def constants(self):
        from pipeline.core.dmp import DMPConstants

        return DMPConstants(self.alpha_q, self.beta_q, self.alpha_x)

    def allocation_settings(self, method: str | None = None):
        from pipeline.fit.subtask import AllocationSettings

        return AllocationSettings(
            method or self.allocation, self.alpha_z, self.beta_z, self.gamma_z, self.delta_z,
            self.v_floor, self.uniform_overlap,
        )

    def critical_settings(self):
        import math

        from pipeline.fit.subtask import CriticalSettings

        return CriticalSettings(
            self.hysteresis, math.radians(self.min_prominence_deg), self.rest_fraction,
            self.acc_prominence, tuple(self.critical_kinds), self.pool_bandwidth,
            self.pool_min_support,
        )


SECTIONS = {"fit": FitParams}
