"""`params.yaml:export` — parameters of the `export` stage (owner: the export stage)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from pipeline.core.params import Section


class ExportParams(Section):
    # Safety envelope (pipeline.export.SafePlanner): how far beyond the training data it plans.
    workspace_margin_m: float = Field(default=0.03, ge=0.0, le=0.3)
    max_start_deviation_rad: float = Field(default=0.2, gt=0.0, le=1.5)
    # None: the GCA-sim range of <paths.recordings>/scene/gca_subjects.parquet; else [min, max] [m].
    upper_arm_range_m: tuple[float, float] | None = None
    forearm_range_m: tuple[float, float] | None = None
    arm_length_margin_m: float = Field(default=0.001, ge=0.0, le=0.05)
    # Slack on the joint/velocity limit checks, for float rounding only [rad, rad/s].
    limit_tolerance: float = Field(default=1e-9, ge=0.0, le=1e-3)
    # Executability (DESIGN.md "Scoring and executability"), checked on every planned sample:
    # the last sample's joint speed ("at rest") [rad/s], q[0] = q_start / qd[0] = qd_start [rad],
    # acceleration limits sAA..wPS [deg/s^2], SEA peak torques sAA..wPS [Nm] (None: unchecked;
    # the paper gives none for wPS), body mass of the inverse dynamics' human segments [kg].
    end_speed_rad_s: float = Field(default=0.01, gt=0.0, le=1.0)
    start_tolerance_rad: float = Field(default=1e-9, ge=0.0, le=1e-3)
    acceleration_deg_s2: tuple[float, float, float, float, float] = (
        5000.0, 5000.0, 5000.0, 5000.0, 5000.0)
    sea_peak_nm: tuple[float | None, float | None, float | None, float | None, float | None] = (
        60.0, 60.0, 30.0, 30.0, None)
    body_mass_kg: float = Field(default=75.0, gt=20.0, le=200.0)
    # Replanning: states every this many samples of the trained plans join the start box.
    replan_state_stride: int = Field(default=10, ge=1, le=1000)
    # Freezing: largest batch the .pt2 accepts (dynamic batch dim); the AOTI package is batch 1.
    max_batch: int = Field(default=65536, ge=2, le=1 << 20)
    aoti: bool = True
    compile_threads: int = Field(default=1, ge=1, le=8)
    # CPU the AOTI package is compiled for: an x86-64 level (portable) or native (this machine's).
    cpu_baseline: Literal["x86-64", "x86-64-v2", "x86-64-v3", "x86-64-v4", "native"] = (
        "x86-64-v3")
    # Storage of the rollout maps in the artifact (arithmetic is float64 either way).
    maps_dtype: Literal["float32", "float64"] = "float64"
    # Parity against the in-process planner (fresh process, another directory), and of the
    # artifact's maps against the float64 planner [rad, rad/s].
    parity_tolerance_rad: float = Field(default=1e-6, gt=0.0, le=1e-3)
    parity_velocity_tolerance_rad_s: float = Field(default=1e-5, gt=0.0, le=1e-2)
    parity_chunk: int = Field(default=128, ge=1, le=65536)  # requests per reference call
    parity_jobs: int = Field(default=2, ge=1, le=64)  # threads, each with its own fresh child
    # With the AOTI package checked on every request, the .pt2 also on every n-th batch.
    parity_pt2_every: int = Field(default=8, ge=1, le=100000)
    # Rerun: sample positions per task drawn beside the pipeline's trajectories.
    rerun_positions_per_task: int = Field(default=2, ge=0, le=20)

    @model_validator(mode="after")
    def _ordered_ranges(self) -> ExportParams:
        for name in ("upper_arm_range_m", "forearm_range_m"):
            rng = getattr(self, name)
            if rng is not None and not 0.0 < rng[0] < rng[1]:
                raise ValueError(f"{name}: need 0 < min < max, got {rng}")
        return self


SECTIONS = {"export": ExportParams}
