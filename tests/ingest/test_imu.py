"""wPS from two IMUs: swing-twist, alignment from the still pose, Kalman filter + RTS smoother."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pipeline.core.kinematics import HAND_AT_ZERO, link_rotations
from pipeline.ingest import imu

NOISE = imu.KalmanNoise(angle_meas_std=np.deg2rad(2.0), rate_meas_std=np.deg2rad(1.0),
                        rate_process_std=np.deg2rad(400.0), bias_process_std=np.deg2rad(0.05))


@given(angle=st.floats(-3.1, 3.1), swing=st.floats(-1.2, 1.2),
       axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(
           lambda v: np.linalg.norm(v) > 0.2))
@settings(max_examples=60, deadline=None)
def test_twist_recovers_the_twist_of_swing_times_twist(angle, swing, axis):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    perp = np.cross(axis, [0.3, -0.5, 0.8])
    if np.linalg.norm(perp) < 1e-3:
        perp = np.cross(axis, [1.0, 0.0, 0.0])
    perp /= np.linalg.norm(perp)
    # A swing about an axis orthogonal to `axis`, then the twist: q = q_swing * q_twist.
    rot = Rotation.from_rotvec(swing * perp) * Rotation.from_rotvec(angle * axis)
    assert np.isclose(imu.twist_angle(rot, axis)[0], angle, atol=1e-9)


def _synthetic_trial(seed: int, duration: float = 20.0, rate: float = 100.0,
                     heading_drift_deg_min: float = 3.0, jump_deg: float = 0.0,
                     wps_amplitude: float = 1.0, heading_offset_deg: float = 0.0):
    """Two IMUs on a moving arm (NESM joints + wPS), mounted with unknown small rotations."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate)
    move = np.clip((t - 1.0) / (duration - 2.0), 0, 1)
    q = np.zeros((t.size, 5))
    q[:, 0] = -0.3 - 0.3 * np.sin(np.pi * move)
    q[:, 1] = -0.4 - 0.6 * np.sin(2 * np.pi * move) ** 2
    q[:, 3] = 0.6 + 0.8 * np.sin(3 * np.pi * move) ** 2
    q[:, 4] = -1.2 + wps_amplitude * np.sin(4 * np.pi * move) ** 2  # wPS
    r04 = Rotation.from_matrix(link_rotations(q)[3])
    r05 = Rotation.from_matrix(link_rotations(q)[4] @ HAND_AT_ZERO)
    forearm_seg = r04 * Rotation.from_matrix(HAND_AT_ZERO)  # hand frame at wPS = 0
    mount_f = Rotation.from_rotvec(rng.normal(0, np.deg2rad(4), 3))
    mount_h = Rotation.from_rotvec(rng.normal(0, np.deg2rad(4), 3))
    heading = np.deg2rad(heading_drift_deg_min) * t / 60.0
    burst = np.where((t > 8) & (t < 10), np.deg2rad(jump_deg) * np.exp(-(t - 8) / 0.5), 0.0)
    world_f = Rotation.from_rotvec(np.outer(heading, [0, 0, 1]))
    world_h = Rotation.from_rotvec(
        np.outer(1.3 * heading + burst + np.deg2rad(heading_offset_deg), [0, 0, 1]))
    sens_f = world_f * forearm_seg * mount_f
    sens_h = world_h * r05 * mount_h
    noise = Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.5), (t.size, 3)))
    sens_h_meas = sens_h * noise
    # Gyros: body rates from finite differences of the true orientations (sensor frame).
    def body_rate(r):
        d = (r[:-1].inv() * r[1:]).as_rotvec() * rate
        return np.vstack([d, d[-1:]])
    bias_f, bias_h = rng.normal(0, 0.01, 3), rng.normal(0, 0.01, 3)
    gyro_f = body_rate(forearm_seg * mount_f) + bias_f + rng.normal(0, 0.005, (t.size, 3))
    gyro_h = body_rate(r05 * mount_h) + bias_h + rng.normal(0, 0.005, (t.size, 3))
    nominal = mount_h.inv().apply([0.0, 0.0, 1.0])  # z_H is distal
    return dict(t=t, q=q, quat_f=sens_f.as_quat(), quat_h=sens_h_meas.as_quat(), gyro_f=gyro_f,
                gyro_h=gyro_h, still=t < 0.6, nominal=np.array([0.05, -0.03, 1.0]),
                true_axis=nominal, forearm_seg=forearm_seg, omega_seg=body_rate(forearm_seg))


def _run(d, still=None):
    return imu.prono_supination(d["t"], d["quat_f"], d["quat_h"], d["gyro_f"], d["gyro_h"],
                                d["forearm_seg"], d["omega_seg"],
                                d["still"] if still is None else still, d["q"][0, 4],
                                d["nominal"], NOISE)


def _rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_prono_supination_tracks_truth_and_smoothing_helps():
    d = _synthetic_trial(1)
    res = _run(d)
    truth = d["q"][:, 4]
    raw, smooth = _rmse(res.raw, truth), _rmse(res.smoothed, truth)
    assert np.rad2deg(smooth) < 1.0
    assert smooth < raw
    assert _rmse(res.filtered, truth) < raw
    # The axis comes from the data, not from the (deliberately off) nominal.
    assert np.rad2deg(np.arccos(min(1.0, res.axis_hand_sensor @ d["true_axis"]))) < 1.0


@given(seed=st.integers(0, 10_000))
@settings(max_examples=8, deadline=None)
def test_axis_is_found_where_wps_moves_little(seed):
    """The SHAP task turns the hand by ~40 deg while the forearm sweeps: the relative angular
    velocity then carries forearm motion (the two IMUs' headings differ, so R_f^-1 R_h is not
    the forearm-to-hand rotation) comparable to wPS, and its principal direction misses the
    axis by degrees. Minimising Wahba's loss over
    the axis recovers it (the alternating refinement this replaced stopped ~10 deg off)."""
    d = _synthetic_trial(seed, wps_amplitude=0.3, heading_offset_deg=60.0)
    res = _run(d)
    truth = d["q"][:, 4]
    assert np.rad2deg(np.arccos(min(1.0, res.axis_hand_sensor @ d["true_axis"]))) < 1.0
    assert np.rad2deg(_rmse(res.smoothed, truth)) < 0.5


def test_minimise_on_sphere_finds_the_closed_form_minimiser():
    target = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])
    found = imu.minimise_on_sphere(lambda p: -float(p @ target), np.array([0.0, 0.0, 1.0]),
                                   tol_rad=1e-9)
    assert np.linalg.norm(found) == pytest.approx(1.0)
    assert np.rad2deg(np.arccos(min(1.0, found @ target))) < 1e-3


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_minimise_on_sphere_stops_on_the_axis_tolerance_whatever_the_loss_scale(scale):
    """The stop is the simplex size (the axis error), not the loss value, whose scale depends
    on a trial's length and motion: the same accuracy for a loss scaled by 1e-6 or 1e6."""
    for direction in ([0.1, -0.05, 1.0], [0.3, 0.2, 0.9], [-0.02, 0.01, 1.0]):
        target = np.array(direction) / np.linalg.norm(direction)
        found = imu.minimise_on_sphere(lambda p, t=target: scale * (1.0 - float(p @ t)),
                                       np.array([0.0, 0.0, 1.0]), tol_rad=1e-6)
        assert np.arccos(min(1.0, float(found @ target))) < 1e-6


def test_heading_jump_of_the_hand_imu_does_not_reach_wps():
    d = _synthetic_trial(2, jump_deg=60.0)
    res = _run(d)
    truth = d["q"][:, 4]
    burst = (d["t"] > 8) & (d["t"] < 9)
    # The plain relative rotation is hit by the jump; the heading-referenced twist is not.
    rel = imu.relative_rotation(d["quat_f"], d["quat_h"])
    plain = imu.twist_angle(imu.mean_rotation(rel[d["still"]]).inv() * rel, res.axis_hand_sensor)
    plain = np.unwrap(plain) + truth[0]
    assert np.max(np.abs(plain - truth)[burst]) > np.deg2rad(5)
    assert np.max(np.abs(res.raw - truth)[burst]) < np.deg2rad(2)
    assert np.max(np.abs(res.smoothed - truth)[burst]) < np.deg2rad(1)
    # The heading offset found follows the simulated jump (60 deg on top of a slow drift).
    assert np.ptp(res.hand_heading[burst]) > np.deg2rad(30)


def test_twist_unwraps_past_pi():
    t = np.arange(0, 10, 0.01)
    angle = 3 * np.pi * np.clip((t - 0.5) / 9.0, 0, 1)  # still for 0.5 s, then 1.5 turns
    rate = np.gradient(angle, t)
    gyro_h = np.outer(rate, [0, 0, 1])
    # Forearm horizontal and still (segment = sensor), hand turning about the forearm axis.
    seg = Rotation.from_matrix(np.tile(np.eye(3), (t.size, 1, 1))) * Rotation.from_rotvec(
        [0, np.pi / 2, 0])
    quat_f = seg.as_quat()
    quat_h = (seg * Rotation.from_rotvec(np.outer(angle, [0, 0, 1]))).as_quat()
    res = imu.prono_supination(t, quat_f, quat_h, np.zeros_like(gyro_h), gyro_h, seg,
                               np.zeros_like(gyro_h), t < 0.3, 0.0, np.array([0, 0, 1.0]), NOISE)
    assert np.allclose(res.raw, angle, atol=1e-6)
    assert np.max(np.abs(res.smoothed - angle)) < np.deg2rad(0.5)


def test_kalman_estimates_gyro_bias():
    t = np.arange(0, 30, 0.01)
    truth = 0.5 * np.sin(0.7 * t)
    rng = np.random.default_rng(3)
    angle = truth + rng.normal(0, np.deg2rad(2.0), t.size)
    bias = np.deg2rad(3.0)
    rate = 0.35 * np.cos(0.7 * t) + bias + rng.normal(0, np.deg2rad(1.0), t.size)
    _, smoothed, _ = imu.kalman_wps(t, angle, rate, NOISE, 0.0)
    assert abs(np.median(smoothed[:, 2]) - bias) < np.deg2rad(0.5)
    assert _rmse(smoothed[:, 0], truth) < 0.5 * _rmse(angle, truth)


def test_too_short_still_pose_is_an_alignment_error():
    d = _synthetic_trial(4, duration=5.0)
    still = np.zeros_like(d["still"])
    still[:2] = True
    try:
        _run(d, still)
    except imu.ImuAlignmentError as exc:
        assert "still pose" in str(exc)
    else:
        raise AssertionError("expected ImuAlignmentError")


def test_numpy_kalman_backend_equals_filterpy():
    d = _synthetic_trial(5, duration=8.0)
    rng = np.random.default_rng(6)
    t = d["t"]
    angle = d["q"][:, 4] + rng.normal(0, np.deg2rad(2.0), t.size)
    angle[300:305] += np.deg2rad(40)  # outliers: the gate must act the same in both
    rate = np.gradient(d["q"][:, 4], t) + 0.01 + rng.normal(0, np.deg2rad(1.0), t.size)
    std = np.deg2rad(2.0) / np.clip(np.abs(np.cos(t)), 0.1, None)
    fast = imu.kalman_wps(t, angle, rate, NOISE, 0.0, std, backend="numpy")
    ref = imu.kalman_wps(t, angle, rate, NOISE, 0.0, std, backend="filterpy")
    assert fast[2] == ref[2] > 0
    np.testing.assert_allclose(fast[0], ref[0], atol=1e-9)
    np.testing.assert_allclose(fast[1], ref[1], atol=1e-9)
