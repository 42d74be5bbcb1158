"""`params.yaml:planner` — the runtime planner's settings, shared by train, evaluate and export.

The evaluated planner and the exported one are built from this one section
(`pipeline.planner.build.planner_from_params`), so they cannot differ in their settings.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from pipeline.core.params import Section


class SwivelParams(Section):
    """The swivel search of the ``swivel`` adaptation (`pipeline.planner.adaptation`)."""

    grid: int = Field(default=180, ge=12, le=3600)  # uniform first-level swivel angles
    levels: int = Field(default=3, ge=0, le=8)  # refinement levels around the best one
    points: int = Field(default=21, ge=3, le=101)  # angles per refinement level (odd)

    @field_validator("points")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError(f"points must be odd (centred on the best angle), got {v}")
        return v


class AdaptationParams(Section):
    """Anthropometry adaptation (paper 2.3.2.3, Figure 5)."""

    loops: int = Field(default=2, ge=0, le=20)
    mode: Literal["swivel", "output", "input"] = "swivel"
    # Damping of the minimum-norm Jacobian pseudo-inverse in the output correction [m].
    damping_m: float = Field(default=1e-4, ge=0, lt=0.1)
    # Keep corrected goals inside the mechanical ranges (`limits.mechanical_deg`).
    respect_limits: bool = True
    # A reach goal farther than this from its target is refused as 'unreachable' [m] (the
    # paper's acceptable adaptation error, 2.3.2.3).
    reach_tolerance_m: float = Field(default=0.010, gt=0, le=0.1)
    swivel: SwivelParams = SwivelParams()
    # Shrink a joint's learnt shape (DMP forcing term) just enough to keep its plan inside the
    # mechanical ranges (`pipeline.planner.adaptation.range_scale`); off: plans may leave them.
    range_guard: bool = True


class TimeScaleParams(Section):
    """`pipeline.train.time_scale`: slow a subtask down just enough for the NESM's velocity
    and acceleration limits, calibrated by `train` on its training positions × the GCA arms."""

    enabled: bool = True
    margin: float = Field(default=0.9, gt=0.0, le=1.0)  # share of each limit calibration may use
    max_scale: float = Field(default=2.0, ge=1.0, le=10.0)  # at most this much slower
    # Calibration positions per task inside the training positions' hull, beside them.
    interior_per_task: int = Field(default=100, ge=0, le=100_000)


class PlannerParams(Section):
    rate_hz: float = Field(default=1000.0, gt=10, le=10_000)  # controller grid
    # After the DMP phase ends (t = τ), the plan goes on for settle_fraction · τ with the
    # forcing term off, so it ends at rest (`build_planner`); 0: it ends at t = τ, still moving.
    settle_fraction: float = Field(default=0.3, ge=0.0, le=4.0)
    # Every plan starts with zero acceleration whatever its start, start velocity and goal (a
    # phase-decaying term added to the forcing, `dmp.linear_rollout_maps`); false: eq. 1 as
    # printed, whose start acceleration jumps wherever the start or goal is not a demonstrated
    # one, and which brakes a replan from a moving state at once.
    zero_start_acceleration: bool = True
    time_scale: TimeScaleParams = TimeScaleParams()
    adaptation: AdaptationParams = AdaptationParams()
    # Rest joints sAA..wPS [deg] every task starts from; None = the volunteer's demonstrated rest.
    rest_posture_deg: tuple[float, float, float, float, float] | None = None


class ExoInertiaParams(Section):
    """Exoskeleton link inertias (`pipeline.core.dynamics.ExoInertia`, links sAA..wPS order).

    The defaults are that class's placeholder assumptions, not NESM data: the paper publishes
    no masses or inertias. Replace them with CAD or identified values before drawing any
    conclusion about actuator sizing.
    """

    mass_kg: tuple[float, float, float, float, float] = (1.5, 1.0, 1.2, 0.4, 0.6)
    com_offset_m: tuple[tuple[float, float, float], ...] = (
        (0.0, -0.12, 0.0), (0.0, -0.08, 0.0), (0.0, -0.06, 0.0), (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.02))
    com_fraction: tuple[float, float, float, float, float] = (0.0, 0.15, 0.75, 0.5, 0.3)
    inertia_diag_kg_m2: tuple[tuple[float, float, float], ...] = (
        (4e-3, 2e-3, 4e-3), (3e-3, 3e-3, 2e-3), (8e-3, 8e-3, 2e-3), (3e-3, 3e-3, 5e-4),
        (1e-3, 1e-3, 1e-3))

    @model_validator(mode="after")
    def _five_links(self) -> ExoInertiaParams:
        if len(self.com_offset_m) != 5 or len(self.inertia_diag_kg_m2) != 5:
            raise ValueError("com_offset_m and inertia_diag_kg_m2 need one row per link (5)")
        if min(self.mass_kg) < 0 or min(min(r) for r in self.inertia_diag_kg_m2) < 0:
            raise ValueError("masses and inertias must be >= 0")
        return self


class ExecutabilityParams(Section):
    """What a plan must satisfy to be executable on the NESM (`pipeline.planner.executability`);
    ranges and velocity limits come from `limits`."""

    end_speed_rad_s: float = Field(default=0.01, gt=0, le=1.0)  # "ends at rest"
    start_tolerance_rad: float = Field(default=1e-6, gt=0, le=0.1)  # first sample = current
    limit_tolerance: float = Field(default=1e-9, ge=0, le=1e-3)  # rounding slack
    # Joint acceleration limits sAA..wPS [deg/s²] (the artifact envelope checks the same);
    # null: unconstrained.
    acceleration_deg_s2: tuple[float, float, float, float, float] | None = (5000.0,) * 5
    # SEA peak torques of sAA, sFE, sIE, eFE [Nm] (paper 2.1.1).
    sea_peak_nm: tuple[float, float, float, float] = (60.0, 60.0, 30.0, 30.0)
    # Wrist module peak torque [Nm]; null: not in the paper, unconstrained.
    wps_peak_nm: float | None = Field(default=None, gt=0)
    # Subject body mass for the de Leva (1996) segment masses [kg] (an assumption: the paper
    # gives none).
    body_mass_kg: float = Field(default=75.0, gt=20, le=200)
    exo: ExoInertiaParams = ExoInertiaParams()

    @field_validator("acceleration_deg_s2")
    @classmethod
    def _positive(cls, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if value is not None and not all(v > 0 for v in value):
            raise ValueError(f"acceleration limits must be > 0, got {value}")
        return value


SECTIONS = {"planner": PlannerParams, "executability": ExecutabilityParams}
