"""`params.yaml:export` — parameters of the `export` stage (owner: the export stage)."""

from __future__ import annotations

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
    # The thresholds of the envelope's per-sample checks (ranges, velocity, acceleration,
    # torque, start, end at rest) and the torque check's inertias are the device model's:
    # `limits` and `executability` (pipeline.planner.executability), the same evaluate scores.
    # Replanning: states every this many samples of the trained plans join the start box.
    replan_state_stride: int = Field(default=10, ge=1, le=1000)
    # Parity of the C++ runtime against the pipeline's planner [rad, rad/s], on every request
    # of its set: every evaluation position, chained through its task, for every GCA subject
    # (0), or for `parity_subjects` of them (the shortest, the longest and evenly between by
    # total arm length): a quicker export for experiments, never the published default.
    parity_subjects: int = Field(default=0, ge=0, le=100_000)
    parity_tolerance_rad: float = Field(default=1e-9, gt=0.0, le=1e-3)
    parity_velocity_tolerance_rad_s: float = Field(default=1e-8, gt=0.0, le=1e-2)
    parity_chunk: int = Field(default=128, ge=1, le=65536)  # requests per reference call
    parity_jobs: int = Field(default=2, ge=1, le=64)  # reference threads
    # The replan set of the parity: from the commanded state every replan_period_ms along the
    # first replan_plans_per_batch accepted plans of each parity batch.
    replan_period_ms: float = Field(default=20.0, gt=0.0, le=10_000.0)
    replan_plans_per_batch: int = Field(default=1, ge=0, le=65536)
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
