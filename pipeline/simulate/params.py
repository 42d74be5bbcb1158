"""`params.yaml:sim` (the simulated volunteer and rig) and `params.yaml:protocol` (the scene).

Both sections belong to the simulate stage.

Geometry is in the base frame B (right shoulder centre; x forward, y left, z up) in metres.
Object positions are generated so that their *wrist targets* (object + grasp offset) lie in an
annular sector ("fan", as in the paper's Figure 9) around the shoulder: 3-D shoulder-wrist distance
in `workspace.distance_m`, azimuth (about z, from +x towards +y) in `workspace.azimuth_deg`.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, Field, model_validator

from pipeline.core import recording_formats
from pipeline.core.params import RosTopics, Section


def _written_format(name: str) -> str:
    """`name` if `simulate` can write that NESM log format (`core.recording_formats`)."""
    if name not in recording_formats.written_names():
        raise ValueError(f"unknown NESM log format {name!r} (simulate writes: "
                         f"{', '.join(recording_formats.written_names())})")
    return name


class Motor(Section):
    """Human motor model (see `pipeline.simulate.motor`)."""

    fitts_a_s: float = Field(gt=0.0, le=2.0)  # T = a + b log2(1 + D / W)
    fitts_b_s: float = Field(ge=0.0, le=1.0)
    target_width_m: float = Field(gt=0.0, le=0.2)
    duration_cv: float = Field(ge=0.0, le=0.3)  # trial-to-trial variation of movement time
    curvature: float = Field(ge=0.0, le=0.2)  # path deviation / distance (upward bow)
    curvature_cv: float = Field(default=0.15, ge=0.0, le=1.0)  # repetition scatter of the bow
    curvature_direction_sd_deg: float = Field(default=10.0, ge=0.0, le=90.0)  # about the chord
    endpoint_sd_m: float = Field(ge=0.0, le=0.02)  # reach end-point scatter
    swivel_sd_deg: float = Field(ge=0.0, le=15.0)  # per-trial posture offset on the swivel angle
    swivel_grid: int = Field(ge=16, le=2000)  # candidates in the 1-D swivel search
    limit_margin_deg: float = Field(ge=0.0, le=15.0)  # swivel search stays this far inside
    # The hand axis a subtask fixes (eqs 29-30) is brought this close to its direction when the
    # ranges allow; among such swivel angles the one nearest Kim's optimum (motor.best_swivel).
    orientation_tolerance_deg: float = Field(default=5.0, ge=0.0, le=45.0)
    # A hand rule may bring the arm this close to the ends of the ranges (the free swivel search
    # keeps limit_margin_deg): the NESM's sAA stop is what binds the left-side targets.
    orientation_limit_margin_deg: float = Field(default=1.0, ge=0.0, le=15.0)
    still_s: float = Field(ge=1.0, le=5.0)  # at rest at start and end of every trial
    grasp_pause_s: float = Field(ge=0.0, le=3.0)
    release_pause_s: float = Field(ge=0.0, le=3.0)
    drink_pause_s: float = Field(ge=0.0, le=5.0)
    pour_pause_s: float = Field(ge=0.0, le=5.0)
    pause_cv: float = Field(ge=0.0, le=0.5)


class Timing(Section):
    jitter_s: float = Field(ge=0.0, le=0.01)  # header stamp jitter, SD
    latency_s: tuple[float, float] = (0.0002, 0.002)  # log time - stamp, uniform
    drop_rate: float = Field(ge=0.0, le=0.1)
    duplicates_per_stream: tuple[int, int] = (0, 3)  # uniform integer count, inclusive


class Nesm(Section):
    rate_hz: float = Field(gt=10.0, le=2000.0)
    encoder_counts: int = Field(ge=256, le=2**24)  # counts per revolution
    position_noise_rad: float = Field(ge=0.0, le=0.01)
    velocity_noise_rad_s: float = Field(ge=0.0, le=0.5)
    effort_sd_nm: float = Field(ge=0.0, le=1.0)
    event_latency_s: tuple[float, float] = (0.02, 0.15)  # trigger/FSM delay, uniform


class Tracker(Section):
    rate_hz: float = Field(gt=1.0, le=1000.0)
    noise_m: float = Field(ge=0.0, le=0.01)


class Imu(Section):
    rate_hz: float = Field(gt=10.0, le=2000.0)
    # |offset| bound, uniform: separate loggers started by hand are seconds to minutes apart
    clock_offset_s: float = Field(ge=0.0, le=3600.0)
    clock_drift_ppm: float = Field(ge=0.0, le=500.0)  # |drift| bound, uniform
    lead_s: float = Field(ge=0.0, le=5.0)  # logger starts this long before / stops after the NESM
    mount_nominal_deg: dict[str, tuple[float, float, float]]  # sensor->segment, xyz Euler
    mount_error_deg: float = Field(ge=0.0, le=20.0)  # per-trial random mounting error, SD/axis
    forearm_position: float = Field(ge=0.0, le=1.0)  # along the forearm from the elbow
    heading_drift_deg_min: float = Field(ge=0.0, le=30.0)  # |drift| bound per sensor, uniform
    heading_offset_sd_deg: float = Field(ge=0.0, le=30.0)  # between the two sensors
    disturbance_per_min: float = Field(ge=0.0, le=60.0)  # magnetic bursts (Poisson rate)
    disturbance_deg: tuple[float, float] = (5.0, 20.0)  # heading jump size, uniform
    disturbance_decay_s: tuple[float, float] = (0.5, 3.0)
    orientation_noise_deg: float = Field(ge=0.0, le=5.0)
    gyro_noise_rad_s: float = Field(ge=0.0, le=0.5)
    gyro_bias_rad_s: float = Field(ge=0.0, le=0.2)  # SD per axis, fixed per trial
    accel_noise_m_s2: float = Field(ge=0.0, le=2.0)


class SimParams(Section):
    n_jobs: int = Field(default=2, ge=1, le=64)
    # NESM log format of trial i: formats[i % len(formats)] (names: core.recording_formats)
    formats: tuple[Annotated[str, AfterValidator(_written_format)], ...] = Field(
        default=recording_formats.written_names(), min_length=1)
    truth_rate_hz: float = Field(gt=10.0, le=1000.0)
    nesm_epoch_s: int = Field(ge=0)  # NESM clock of the first trial's start (Unix s)
    trial_spacing_s: int = Field(ge=60)  # NESM clock between trial starts
    topics: RosTopics
    motor: Motor
    timing: Timing
    nesm: Nesm
    tracker: Tracker
    imu: Imu


# --- protocol ------------------------------------------------------------------------
Vec3 = tuple[float, float, float]
Count = Annotated[int, Field(ge=1, le=5000)]


class Range(Section):
    lo: float
    hi: float

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.lo < self.hi:
            raise ValueError(f"lo {self.lo} must be below hi {self.hi}")
        return self


class Workspace(Section):
    distance_m: Range  # shoulder-wrist distance of every object's wrist target
    azimuth_deg: Range
    eval_margin_m: float = Field(ge=0.0, le=0.05)  # eval targets stay this far inside the fan
    eval_margin_deg: float = Field(ge=0.0, le=10.0)
    # Keep only positions where the volunteer and every GCA arm can bring the scored hand axis
    # within `orientation_deg` of its target inside the joint ranges
    # (`scene.OrientationFeasibility`); default eq. 36's pi/12 less 1 deg.
    orientation_feasible: bool = True
    orientation_deg: float = Field(default=14.0, gt=0.0, le=90.0)
    feasibility_swivel_grid: int = Field(default=180, ge=36, le=7200)


class GraspOffsets(Section):
    """Wrist centre relative to the object's reference point (its base, on the table) when
    grasped [m]; z is the grasp height above the table."""

    glass: Vec3
    bottle: Vec3
    sphere: Vec3
    target: Vec3


class Pour(Section):
    offset_m: Vec3  # wrist at the pour point, relative to the glass
    azimuth_deg: Range  # the pour point lies this far medially (in azimuth) from the bottle target
    tilt_rad: Range  # pronation while pouring: lo at the near, hi at the far workspace edge
    tilt_sd_rad: float = Field(default=0.02, ge=0.0, le=0.2)  # repetition scatter of the tilt


class Shap(Section):
    move_azimuth_deg: Range  # |azimuth change| sphere -> target, either side
    move_distance_m: Range  # signed radial change sphere -> target


class TaskCounts(Section):
    drink: Count
    pour: Count
    shap: Count


class TrackerPlacement(Section):
    """Fixed tracker->base transform: p_base = R(rpy) p_tracker + translation."""

    translation_m: Vec3
    rpy_deg: Vec3  # extrinsic x-y-z Euler angles (scipy "xyz")


class Gca(Section):
    """Generalisation-assessment subjects: upper arm x forearm on a grid."""

    arm_min_m: float = Field(gt=0.15, lt=0.6)
    arm_max_m: float = Field(gt=0.15, lt=0.6)
    step_m: float = Field(gt=0.0, le=0.1)


class ProtocolParams(Section):
    repetitions: int = Field(ge=1, le=20)
    # Demonstrating volunteers, each performing the whole protocol (a multi-subject dataset for
    # the scale benchmark). All share `subject`'s arm lengths: the networks take no arm-length
    # input, so volunteers of other sizes would need one (docs/scale.md). Ids: subject_id, then
    # subject_id-02, -03, ...; trial ids of volunteer k >= 2 start with s<k>- (s02-drink-...).
    subjects: int = Field(default=1, ge=1, le=100)
    # Small profile for tests: keep this many positions per task (evenly spread over the list);
    # null keeps the whole protocol.
    positions_per_task: int | None = Field(default=None, ge=1)
    tasks: tuple[str, ...] = ("drink", "pour", "shap")
    table_z_m: float = Field(lt=0.0)
    mouth_m: Vec3  # wrist point while drinking (the glass rim is at the lips)
    rest_m: Vec3  # wrist at rest, hand on the table
    head_m: Vec3  # head centre, the swivel model's reference (Kim et al. 2012)
    grasp_offset_m: GraspOffsets
    pour: Pour
    shap: Shap
    workspace: Workspace
    train_counts: TaskCounts
    eval_counts: TaskCounts
    tracker_to_base: TrackerPlacement
    gca: Gca

    @model_validator(mode="after")
    def _known_tasks(self) -> ProtocolParams:
        unknown = set(self.tasks) - {"drink", "pour", "shap"}
        if unknown or not self.tasks:
            raise ValueError(f"tasks must be a non-empty subset of drink, pour, shap: {unknown}")
        return self


SECTIONS = {"sim": SimParams, "protocol": ProtocolParams}
