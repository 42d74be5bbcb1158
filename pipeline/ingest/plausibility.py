"""Finite samples that no rig produces: per stream and sample rules that quarantine a trial.

The readers refuse what is structurally wrong (CRCs, counts, layouts, NaN/inf). A ROS 1 bag has
no checksum, though, and a flipped bit in a float64 is still a valid number: one flipped exponent
bit in a joint angle reads back as a value tens of degrees off. These rules catch what the
physics of the arm, the NESM and the sensors exclude; the first sample breaking a rule raises a
`RecordingError` naming the stream (topic), the sample's stamp and the rule:

=======================  ==========================================================================
rule                     fails when
=======================  ==========================================================================
``joint_range``          an encoder angle beyond ``limits.mechanical_deg`` + ``joint_margin_deg``
``joint_speed``          |velocity| > ``max_joint_speed_deg_s``
``joint_jump``           |q_k+1 - q_k| > ``max_joint_speed_deg_s`` dt + ``step_tolerance_deg``
``position_velocity``    |q_k+1 - q_k - (v_k + v_k+1) dt / 2| > ``step_tolerance_deg`` (trapezoid
                         rule: position and velocity disagree; steps up to ``consistency_max_dt_s``)
``velocity_difference``  |v_k - (q_k+m - q_k-m) / (t_k+m - t_k-m)| > ``velocity_tolerance_deg_s``,
                         m = max(1, round(``velocity_window_s`` / 2 dt)) (a velocity sample the
                         positions around it do not show; one-sided at the ends; steps up to
                         ``consistency_max_dt_s``)
``imu_gyro_range``       any axis of the angular velocity beyond the gyroscope's full range
``imu_accel_range``      any axis of the acceleration beyond the accelerometer's full range
``quaternion_norm``      | |q| - 1 | > ``quaternion_norm_tolerance`` (IMU and tracker orientations)
``object_jump``          a tracked object faster than ``max_object_speed_m_s`` between two frames
``stamp_latency``        log time - stamp further than ``max_latency_jitter_s`` from its median
=======================  ==========================================================================

Stamp order (``stamp_order``) and same-stamp messages that differ (``duplicate_stamp``) are
checked where the streams are sorted and de-duplicated (`pipeline.ingest.readers`).

Pure: decoded recordings and limits in, nothing out but an exception.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.ingest.errors import RecordingError
from pipeline.ingest.params import Plausibility
from pipeline.ingest.readers import ImuRecording, NesmRecording, Stream

__all__ = ["RULES", "PlausibilityLimits", "check_imu", "check_nesm"]

# The ingest.plausibility keys that bound each rule (named in its reasons).
RULE_KEYS: dict[str, tuple[str, ...]] = {
    "joint_range": ("joint_margin_deg",),
    "joint_speed": ("max_joint_speed_deg_s",),
    "joint_jump": ("max_joint_speed_deg_s", "step_tolerance_deg"),
    "position_velocity": ("step_tolerance_deg", "consistency_max_dt_s"),
    "velocity_difference": ("velocity_tolerance_deg_s", "velocity_window_s"),
    "imu_gyro_range": ("imu_gyro_range_deg_s",),
    "imu_accel_range": ("imu_accel_range_m_s2",),
    "quaternion_norm": ("quaternion_norm_tolerance",),
    "object_jump": ("max_object_speed_m_s",),
    "stamp_latency": ("max_latency_jitter_s",),
    "stamp_order": ("max_reorder_s",),
}

RULES = ("joint_range", "joint_speed", "joint_jump", "position_velocity", "velocity_difference",
         "imu_gyro_range",
         "imu_accel_range", "quaternion_norm", "object_jump", "stamp_latency", "stamp_order",
         "duplicate_stamp")


@dataclass(frozen=True)
class PlausibilityLimits:
    """The rules' bounds in SI units.

    ``joint_range_rad`` (J, 2): allowed [low, high] of each NESM joint in the recording's joint
    order (mechanical range widened by the margin).
    """

    joint_range_rad: np.ndarray
    max_joint_speed_rad_s: float
    step_tolerance_rad: float
    velocity_tolerance_rad_s: float
    consistency_max_dt_s: float
    velocity_window_s: float
    gyro_range_rad_s: float
    accel_range_m_s2: float
    quaternion_norm_tolerance: float
    max_object_speed_m_s: float
    max_latency_jitter_s: float
    # The ingest.plausibility values the bounds come from (key -> value), for the reasons.
    settings: dict[str, float] = field(default_factory=dict)

    def keys(self, rule: str) -> str:
        """The params keys that bound `rule`, with their values (what a rig would change)."""
        names = RULE_KEYS.get(rule, ())
        text = ", ".join(f"ingest.plausibility.{k} = {self.settings[k]:g}" for k in names
                         if k in self.settings)
        if rule == "joint_range":
            text = "limits.mechanical_deg" + (f" + {text}" if text else "")
        return text

    @classmethod
    def from_params(cls, mechanical_rad: np.ndarray, p: Plausibility) -> PlausibilityLimits:
        """`mechanical_rad` (J, 2) [rad] in the recording's joint order; `p` ingest.plausibility."""
        margin = np.deg2rad(p.joint_margin_deg)
        return cls(
            joint_range_rad=np.asarray(mechanical_rad, float) + np.array([-margin, margin]),
            max_joint_speed_rad_s=float(np.deg2rad(p.max_joint_speed_deg_s)),
            step_tolerance_rad=float(np.deg2rad(p.step_tolerance_deg)),
            velocity_tolerance_rad_s=float(np.deg2rad(p.velocity_tolerance_deg_s)),
            consistency_max_dt_s=p.consistency_max_dt_s,
            velocity_window_s=p.velocity_window_s,
            gyro_range_rad_s=float(np.deg2rad(p.imu_gyro_range_deg_s)),
            accel_range_m_s2=p.imu_accel_range_m_s2,
            quaternion_norm_tolerance=p.quaternion_norm_tolerance,
            max_object_speed_m_s=p.max_object_speed_m_s,
            max_latency_jitter_s=p.max_latency_jitter_s,
            settings={k: float(v) for k, v in p.model_dump().items()},
        )


def _first(bad: np.ndarray) -> tuple[int, int] | None:
    """(sample, column) of the first True in a (N, K) mask, or None."""
    if not bad.any():
        return None
    k = int(np.argmax(bad.any(axis=1)))
    return k, int(np.argmax(bad[k]))


def _deg(x: float) -> float:
    with np.errstate(over="ignore"):  # a corrupt value may be ~1e308 rad
        return float(np.rad2deg(x))


def _fail(file: str, stream: Stream, k: int, rule: str, what: str,
          limits: PlausibilityLimits) -> RecordingError:
    t = (int(stream.stamp_ns[k]) - int(stream.stamp_ns[0])) / 1e9
    keys = limits.keys(rule)
    bound = f" [bound: {keys}]" if keys else ""
    return RecordingError(file, f"implausible sample {k} at {t:.4f} s into the stream: "
                          f"{what}{bound}", stream.topic, int(stream.stamp_ns[k]), rule=rule)


def _latency(file: str, stream: Stream, limits: PlausibilityLimits) -> None:
    lag = (stream.log_ns - stream.stamp_ns) / 1e9
    off = np.abs(lag - np.median(lag))
    bad = off > limits.max_latency_jitter_s
    if bad.any():
        k = int(np.argmax(bad))
        raise _fail(file, stream, k, "stamp_latency",
                    f"log time - stamp = {lag[k]:+.6f} s, {off[k]:.3f} s from the stream's median "
                    f"{np.median(lag):+.6f} s (> {limits.max_latency_jitter_s} s: a corrupt stamp)",
                    limits)


def check_joints(file: str, stream: Stream, names: list[str], limits: PlausibilityLimits) -> None:
    """The joint-state rules on one stream (fields ``position``, ``velocity`` (N, J) [rad])."""
    q, v = stream.fields["position"], stream.fields["velocity"]
    lo, hi = limits.joint_range_rad[:, 0], limits.joint_range_rad[:, 1]
    hit = _first((q < lo) | (q > hi))
    if hit:
        k, j = hit
        raise _fail(file, stream, k, "joint_range",
                    f"{names[j]} = {_deg(q[k, j]):.3f} deg outside its mechanical range "
                    f"+ margin [{_deg(lo[j]):.1f}, {_deg(hi[j]):.1f}] deg", limits)
    vmax = limits.max_joint_speed_rad_s
    hit = _first(np.abs(v) > vmax)
    if hit:
        k, j = hit
        raise _fail(file, stream, k, "joint_speed",
                    f"{names[j]} velocity {_deg(v[k, j]):.1f} deg/s beyond "
                    f"+-{_deg(vmax):.0f} deg/s", limits)
    if q.shape[0] < 2:
        return
    dt = np.diff(stream.stamp_ns)[:, None] / 1e9  # > 0: sorted, de-duplicated
    dq = np.diff(q, axis=0)
    tol = limits.step_tolerance_rad
    hit = _first(np.abs(dq) > vmax * dt + tol)
    if hit:
        k, j = hit
        raise _fail(file, stream, k + 1, "joint_jump",
                    f"{names[j]} moved {_deg(dq[k, j]):+.3f} deg in {dt[k, 0] * 1e3:.2f} ms "
                    f"(at most {_deg(vmax * dt[k, 0] + tol):.3f} deg at "
                    f"{_deg(vmax):.0f} deg/s)", limits)
    residual = dq - 0.5 * (v[1:] + v[:-1]) * dt  # trapezoid rule
    hit = _first((np.abs(residual) > tol) & (dt <= limits.consistency_max_dt_s))
    if hit:
        k, j = hit
        raise _fail(file, stream, k + 1, "position_velocity",
                    f"{names[j]} moved {_deg(dq[k, j]):+.4f} deg in {dt[k, 0] * 1e3:.2f} ms "
                    f"but its velocities integrate to "
                    f"{_deg(dq[k, j] - residual[k, j]):+.4f} deg (difference "
                    f"{_deg(residual[k, j]):+.4f} > {_deg(tol):.2f} deg)", limits)
    # Each velocity against the positions around it: central differences inside, one-sided at
    # the ends (a glitch in one velocity sample moves the trapezoid sum by only v dt / 2). The
    # difference spans about `velocity_window_s` (at least the neighbours): stamp jitter and
    # quantisation are fixed in seconds and degrees, so over two samples of a 1 kHz rig they
    # alone exceed the tolerance (1 kHz simulated logs: 98 % quarantined over 2 ms).
    t = (stream.stamp_ns - stream.stamp_ns[0]) / 1e9
    n = q.shape[0]
    step = float(np.median(np.diff(t))) if n > 1 else 0.0
    half = max(1, round(limits.velocity_window_s / (2.0 * step))) if step > 0 else 1
    k_all = np.arange(n)
    lo_i = np.clip(k_all - half, 0, n - 1)
    hi_i = np.clip(k_all + half, 0, n - 1)
    ends = lo_i == hi_i  # a one-sample stream: nothing to difference
    hi_i = np.where(ends, np.minimum(lo_i + 1, n - 1), hi_i)
    span = (t[hi_i] - t[lo_i])[:, None]
    slope = (q[hi_i] - q[lo_i]) / span
    gap = np.maximum(t[hi_i] - t, t - t[lo_i])[:, None]  # the longer of the steps used
    miss = np.abs(v - slope)
    hit = _first((miss > limits.velocity_tolerance_rad_s) & (gap <= limits.consistency_max_dt_s))
    if hit:
        k, j = hit
        raise _fail(file, stream, k, "velocity_difference",
                    f"{names[j]} velocity {_deg(v[k, j]):+.1f} deg/s but its positions move at "
                    f"{_deg(slope[k, j]):+.1f} deg/s (difference {_deg(miss[k, j]):.1f} > "
                    f"{_deg(limits.velocity_tolerance_rad_s):.0f} deg/s)", limits)
    _latency(file, stream, limits)


def _quaternions(file: str, stream: Stream, limits: PlausibilityLimits) -> None:
    norm = np.linalg.norm(stream.fields["orientation"], axis=1)
    bad = np.abs(norm - 1.0) > limits.quaternion_norm_tolerance
    if bad.any():
        k = int(np.argmax(bad))
        raise _fail(file, stream, k, "quaternion_norm",
                    f"orientation quaternion of norm {norm[k]:.6f} (tolerance "
                    f"{limits.quaternion_norm_tolerance:g})", limits)


def check_nesm(nesm: NesmRecording, limits: PlausibilityLimits) -> None:
    """Every rule on a NESM log: joint states, then each object's poses.

    Raises
    ------
    RecordingError
        The first implausible sample, with its topic, stamp and ``rule``.
    """
    check_joints(nesm.path, nesm.joints, nesm.joint_names, limits)
    for obj, stream in nesm.poses.items():
        _quaternions(nesm.path, stream, limits)
        p = stream.fields["position"]
        if p.shape[0] >= 2:
            dt = np.diff(stream.stamp_ns) / 1e9
            speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
            bad = speed > limits.max_object_speed_m_s
            if bad.any():
                k = int(np.argmax(bad))
                raise _fail(nesm.path, stream, k + 1, "object_jump",
                            f"{obj} moved {speed[k] * dt[k]:.3f} m in {dt[k] * 1e3:.1f} ms "
                            f"({speed[k]:.1f} m/s > {limits.max_object_speed_m_s} m/s)", limits)
        _latency(nesm.path, stream, limits)


def check_imu(imu: ImuRecording, limits: PlausibilityLimits) -> None:
    """Every rule on an IMU log's streams: sensor ranges, quaternion norms, stamps.

    Raises
    ------
    RecordingError
        The first implausible sample, with its topic, stamp and ``rule``.
    """
    for stream in imu.streams.values():
        for key, bound, rule, unit, scale in (
                ("angular_velocity", limits.gyro_range_rad_s, "imu_gyro_range", "deg/s",
                 180.0 / np.pi),
                ("linear_acceleration", limits.accel_range_m_s2, "imu_accel_range", "m/s^2",
                 1.0)):
            hit = _first(np.abs(stream.fields[key]) > bound)
            if hit:
                k, axis = hit
                raise _fail(imu.path, stream, k, rule,
                            f"{key}.{'xyz'[axis]} = {stream.fields[key][k, axis] * scale:.1f} "
                            f"{unit} beyond the sensor's full range +-{bound * scale:.0f} {unit}",
                            limits)
        _quaternions(imu.path, stream, limits)
        _latency(imu.path, stream, limits)
