"""`params.yaml:evaluate` — the comparative analysis (CA), GCA-sim, baselines and indices.

Paper 2.4 (baselines), 2.6.2 (indices and protocol). Thresholds default to the paper's values
(section 2.6.2.6); the paper's own reported numbers are constants of `pipeline.evaluate.report`, not
parameters.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from pipeline.core.params import Section


class CASubject(Section):
    """The simulated CA subject (paper 2.6.2.1: 30 cm upper arm and forearm)."""

    upper_arm_m: float = Field(default=0.30, gt=0.15, lt=0.6)
    forearm_m: float = Field(default=0.30, gt=0.15, lt=0.6)


class Thresholds(Section):
    """Success conditions of eq. 36 (paper 2.6.2.6)."""

    position_mm: float = Field(default=15.0, gt=0)
    orientation_deg: float = Field(default=15.0, gt=0, le=180)  # pi/12
    pour_position_mm: float = Field(default=30.0, gt=0)  # the glass radius
    pour_tilt_deg: tuple[float, float] = (0.0, 60.0)  # beta in [0, pi/3]
    phjl_max: float = Field(default=1.0, gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> Thresholds:
        lo, hi = self.pour_tilt_deg
        if not lo < hi:
            raise ValueError(f"pour_tilt_deg: lower {lo} must be below upper {hi}")
        return self


class EvaluateParams(Section):
    ca_subject: CASubject = CASubject()
    # Baseline time grid: the Euler step of eq. 26 and the sampling of the eq. 19 path [Hz].
    rate_hz: float = Field(default=1000.0, ge=50.0, le=10000.0)
    # Duration D of eq. 19 [s]; null: each subtask's DMP duration tau from data/fit/basis.parquet,
    # so the three methods move over the same time.
    duration_s: float | None = Field(default=None, gt=0.1, le=10.0)
    # Diagonal gain K of eq. 26 [1/s]: wrist position rows, palm-direction rows.
    ik_gain_position: float = Field(default=20.0, gt=0)
    ik_gain_orientation: float = Field(default=20.0, gt=0)
    # cond(J_A) above this counts as a singularity of the inverse-Jacobian method.
    ik_max_condition: float = Field(default=1e6, gt=1)
    # Swivel angle fixed a priori (paper 2.4.1) [deg]; 0 = elbow down, > 0 elbow lateral.
    swivel_deg: float = Field(default=30.0, ge=-180, le=180)
    # Nominal palm target of the pour (2-2) for the planners that need a direction (the IK
    # baselines): pronation from palm-left towards palm-down [deg]; 2-2 is scored by beta.
    pour_pronation_deg: float = Field(default=43.0, ge=0, le=90)
    # Palm-normal target at the mouth (1-2, not scored by the paper) for every planner; null:
    # the volunteer's demonstrated one (mean palm normal of the 1-2 goals, data/fit/dmp.parquet).
    mouth_palm: tuple[float, float, float] | None = None
    # Glass rim above the glass's reference point [m], for eq. 31's printed x-z reading (an
    # assumption: a 12 cm drinking glass; the primary reading is horizontal and does not use it).
    glass_height_m: float = Field(default=0.12, gt=0, le=0.5)
    # Adaptation loops the DMP planner is also evaluated with (paper 2.3.2.3: "two loops");
    # planner.adaptation.loops is the evaluated default.
    adaptation_loops: tuple[int, ...] = (0, 1, 2)
    # Swivel grid of the orientation feasibility sweep (core.targets.orientation_sweep).
    feasibility_swivel_grid: int = Field(default=720, ge=36, le=7200)
    # Torque of the executability check evaluated at every k-th sample (and the last); 1 = all.
    torque_stride: int = Field(default=5, ge=1, le=50)
    # Bottle tip in the hand frame (x_H palm normal, y_H thumb side, z_H distal) [m] (eq. 33);
    # null: calibrated from the volunteer's demonstrated pours (least squares: the tip over the
    # glass at the end of every demonstrated 2-2; data/fit/dmp.parquet goals).
    bottle_tip_in_hand_m: tuple[float, float, float] | None = None
    thresholds: Thresholds = Thresholds()
    # Family-wise significance level of the Wilcoxon tests (Bonferroni-corrected).
    alpha: float = Field(default=0.05, gt=0, lt=1)
    # Cycle time: repeats of one single plan call per method (median reported).
    timing_repeats: int = Field(default=50, ge=3, le=10000)
    # ... or as many as fit in this many seconds per (method, subtask), at least 3 [s].
    timing_budget_s: float = Field(default=2.0, gt=0, le=600)
    # GCA-sim subjects planned per planner batch (memory: positions x T x 5 per subject).
    gca_subjects_per_batch: int = Field(default=1, ge=1, le=25)


SECTIONS = {"evaluate": EvaluateParams}
