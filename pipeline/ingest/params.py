"""`params.yaml:ingest` — parameters of the `ingest` stage (owner: the ingest stage).

Topic names, message types, joint names and the manifest schema live here, not in code, so a
real rig with other names is configured, never patched.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from pipeline.core.kinematics import NESM_JOINTS
from pipeline.core.params import RosTopics, Section
from pipeline.core.schema import MANIFEST
from pipeline.core.tasks import OBJECTS

MANIFEST_COLUMNS = tuple(MANIFEST)  # the contract's columns (docs/contracts.md), in its order


class IngestMsgTypes(Section):
    """Accepted message type names per stream (ROS 2 and ROS 1 spellings)."""

    joint_state: list[str] = Field(
        default=["sensor_msgs/msg/JointState", "sensor_msgs/JointState"], min_length=1
    )
    string: list[str] = Field(default=["std_msgs/msg/String", "std_msgs/String"], min_length=1)
    pose: list[str] = Field(
        default=["geometry_msgs/msg/PoseStamped", "geometry_msgs/PoseStamped"], min_length=1
    )
    imu: list[str] = Field(default=["sensor_msgs/msg/Imu", "sensor_msgs/Imu"], min_length=1)


class Manifest(Section):
    """The trial manifest (`<recordings>/trials.csv`) and the ranges its values must lie in
    (checked before any work: `pipeline.ingest.manifest`, docs/contracts.md)."""

    file: str = "trials.csv"
    columns: list[str] = Field(default=list(MANIFEST_COLUMNS))
    # Adult arm segments (shoulder-elbow, elbow-wrist) span roughly 0.2-0.4 m; outside this
    # range a value is a typo or a unit slip (cm, mm), not a person.
    upper_arm_range_m: tuple[float, float] = (0.15, 0.60)
    forearm_range_m: tuple[float, float] = (0.15, 0.60)

    @field_validator("columns")
    @classmethod
    def _needs_core(cls, value: list[str]) -> list[str]:
        missing = [c for c in MANIFEST_COLUMNS if c not in value]
        if missing:
            raise ValueError(f"manifest columns must include {missing}")
        return value

    @field_validator("upper_arm_range_m", "forearm_range_m")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 < value[0] < value[1]:
            raise ValueError(f"must be 0 < low < high, got {value}")
        return value


class Plausibility(Section):
    """Finite samples that no rig can produce quarantine the trial (`pipeline.ingest.plausibility`).

    The bags of ROS 1 carry no checksum, so a flipped bit in a float is read back as a valid
    number; these rules catch what the physics of the arm and the sensors exclude.
    """

    # Encoder angles this far beyond `limits.mechanical_deg` (the NESM's hard stops).
    joint_margin_deg: float = Field(default=5.0, ge=0.0, le=90.0)
    # A human arm inside the NESM in transparent mode: |velocity| and |dq/dt| above this are not
    # motion (healthy reaching peaks at a few hundred deg/s per joint).
    max_joint_speed_deg_s: float = Field(default=600.0, gt=0.0)
    # |dq - (v_k + v_k+1)/2 dt| per sample step: position and velocity disagree. Clean encoder
    # steps stay below ~0.2 deg (quantisation, stamp jitter x speed).
    step_tolerance_deg: float = Field(default=0.5, gt=0.0)
    # |v_k - central difference of the positions|: a velocity sample the positions do not show.
    # Clean simulated logs stay below 20 deg/s (stamp jitter, quantisation, velocity noise); a
    # rig's filtered velocity lags by tau q'' (10 ms x 30 rad/s^2 ~ 17 deg/s).
    velocity_tolerance_deg_s: float = Field(default=60.0, gt=0.0)
    # Steps longer than this (dropped messages, gaps) are not integrated; the jump rule applies.
    consistency_max_dt_s: float = Field(default=0.05, gt=0.0)
    # The central difference of `velocity_tolerance_deg_s` spans about this (at least one
    # sample each side): 2 samples at 200 Hz, 10 at 1 kHz, so stamp jitter counts the same.
    velocity_window_s: float = Field(default=0.01, gt=0.0, le=0.05)
    # Xsens MTw Awinda (the paper's M-IMU), User Manual MW0502P: gyroscope full range
    # +-2000 deg/s, accelerometer full range +-160 m/s^2 (16 g), per axis.
    imu_gyro_range_deg_s: float = Field(default=2000.0, gt=0.0)
    imu_accel_range_m_s2: float = Field(default=160.0, gt=0.0)
    quaternion_norm_tolerance: float = Field(default=1.0e-3, gt=0.0)
    # Tracked objects are carried by the hand: faster than this between two frames is a glitch.
    max_object_speed_m_s: float = Field(default=5.0, gt=0.0)
    # Stamps may arrive out of order by transport jitter up to this; further back is corruption.
    max_reorder_s: float = Field(default=0.02, ge=0.0)
    # log time - header stamp of a stream, about its median: a stamp this far off is corrupt.
    max_latency_jitter_s: float = Field(default=0.5, gt=0.0)


class RigidTransform(Section):
    """Pose of the tracker frame in the base frame: p_B = R(rpy) p_T + t.

    `rpy_deg` are extrinsic x-y-z Euler angles (scipy ``"xyz"``), as in ``protocol``.
    """

    # No default: a rig's calibration has no neutral value that could stand in for it.
    translation_m: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]

    def apply(self, points):
        """Points (..., 3) from the tracker frame to the base frame."""
        import numpy as np
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_euler("xyz", self.rpy_deg, degrees=True).as_matrix()
        return np.asarray(points, float) @ rot.T + np.asarray(self.translation_m)


class ImuParams(Section):
    """Prono-supination from the forearm and hand IMUs (see `pipeline.ingest.imu`)."""

    still_s: float = Field(default=0.8, gt=0.05, le=5.0)  # initial still pose used to align
    # Nominal forearm long axis (distal) in the hand sensor's frame: the sign reference of the
    # axis the data give (the forearm sensor's mounting comes from the data alone).
    forearm_axis_in_hand_sensor: tuple[float, float, float] = (0.0, 0.0, 1.0)
    # How wPS at the still pose is known: "palm_down" (the protocol's calibration pose:
    # palm on the table, eq. 24 applied to the NESM joints) or "zero".
    still_pose_wps: Literal["palm_down", "zero"] = "palm_down"
    angle_meas_std_deg: float = Field(default=2.0, gt=0)
    rate_meas_std_deg_s: float = Field(default=1.0, gt=0)
    rate_process_std_deg_s2: float = Field(default=400.0, gt=0)  # white angular acceleration
    bias_process_std_deg_s: float = Field(default=0.05, gt=0)  # bias random walk per sqrt(s)
    innovation_gate_sigma: float = Field(default=4.0, gt=1.0)  # outliers of the angle
    # "filterpy" (the reference) or "numpy" (same equations, ~8x faster; tested against it).
    kalman_backend: Literal["numpy", "filterpy"] = "numpy"


class ClockParams(Section):
    """IMU-to-NESM clock estimation (see `pipeline.ingest.clock`)."""

    grid_hz: float = Field(default=200.0, ge=20.0, le=2000.0)
    # None: every offset at which the IMU log covers the NESM trial (separate loggers started by
    # hand are seconds to minutes apart, or a wrong epoch); a number bounds |offset| [s].
    max_offset_s: float | None = Field(default=None, gt=0.0)
    # Consumer IMU crystals are specified at up to a few hundred ppm (+-300 ppm covered with
    # room for the slope's own estimation error); a steeper slope is noise, not a clock.
    max_drift_ppm: float = Field(default=500.0, ge=0.0, le=5000.0)
    window_s: float = Field(default=4.0, gt=0.5)
    max_local_lag_s: float = Field(default=0.02, gt=0.0)
    min_correlation: float = Field(default=0.6, gt=0.0, lt=1.0)


class IngestParams(Section):
    rate_hz: float = Field(default=100.0, gt=1.0, le=1000.0)
    max_gap_s: float = Field(default=0.1, gt=0.0)
    max_quarantine_fraction: float = Field(default=0.05, ge=0.0, le=1.0)
    n_jobs: int = Field(default=2, ge=1, le=64)
    joint_names: list[str] = Field(default=list(NESM_JOINTS), min_length=1)
    objects: list[str] = Field(default=list(OBJECTS))
    topics: RosTopics
    msgtypes: IngestMsgTypes = IngestMsgTypes()
    manifest: Manifest = Manifest()
    tracker_to_base: RigidTransform
    imu: ImuParams = ImuParams()
    clock: ClockParams = ClockParams()
    plausibility: Plausibility = Plausibility()
    # The bulk decoders are checked against the libraries' per-message decoders on this many
    # messages per topic and layout.
    verify_samples: int = Field(default=3, ge=1, le=1000)

    @model_validator(mode="after")
    def _distinct_joints(self) -> IngestParams:
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"joint_names has duplicates: {self.joint_names}")
        return self


SECTIONS = {"ingest": IngestParams}
