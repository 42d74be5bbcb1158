"""`params.yaml:sim` — the simulated volunteer's motor model and the rig's sensors and faults
(owner: the simulate stage). Rates in Hz, times in s, angles in rad unless a key says _deg."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from pipeline.config.base import Section


class SimTopics(Section):
    joint_states: str = "/nesm/joint_states"
    events: str = "/nesm/events"
    object_pose: str = "/optitrack/{object}/pose"
    imu_forearm: str = "/imu/forearm"
    imu_hand: str = "/imu/hand"


class Motor(Section):
    """Human motor model (see `pipeline.sim.motor`)."""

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
    clock_offset_s: float = Field(ge=0.0, le=5.0)  # |offset| bound, uniform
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
    # NESM log format of trial i: formats[i % len(formats)]
    formats: tuple[Literal["ros1", "ros2_sqlite3", "ros2_mcap"], ...] = Field(
        default=("ros1", "ros2_sqlite3", "ros2_mcap"), min_length=1)
    truth_rate_hz: float = Field(gt=10.0, le=1000.0)
    nesm_epoch_s: int = Field(ge=0)  # NESM clock of the first trial's start (Unix s)
    trial_spacing_s: int = Field(ge=60)  # NESM clock between trial starts
    topics: SimTopics
    motor: Motor
    timing: Timing
    nesm: Nesm
    tracker: Tracker
    imu: Imu


SECTION = SimParams
