"""Sensors and faults: closed forms on a planned trial (noise switched off where it matters)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.cli import load_all_params
from pipeline.core import kinematics as kin
from pipeline.simulate import motor, sensors
from pipeline.simulate import scene as sc
from pipeline.simulate.trial import object_poses

ROOT = Path(__file__).resolve().parents[2]
PARAMS = load_all_params(ROOT / "params.yaml")
SCENE = sc.Scene.from_params(PARAMS.protocol)
TRAIN = sc.train_positions(PARAMS.protocol, PARAMS.seed)
LIMITS = kin.intersect_ranges(PARAMS.limits.mechanical_deg.as_array_rad(),
                         PARAMS.limits.physiological_deg.as_array_rad())
ARMS = (PARAMS.subject.upper_arm_m, PARAMS.subject.forearm_m)
QUIET_IMU = PARAMS.sim.imu.model_copy(update={
    "orientation_noise_deg": 0.0, "gyro_noise_rad_s": 0.0, "gyro_bias_rad_s": 0.0,
    "accel_noise_m_s2": 0.0, "disturbance_per_min": 0.0, "heading_drift_deg_min": 0.0,
    "heading_offset_sd_deg": 0.0})


def _plan(task: str = "drink", pos: int = 3) -> motor.TrialPlan:
    row = TRAIN[(TRAIN.task == task) & (TRAIN.position_index == pos)].iloc[0]
    return motor.plan_trial(task, sc.wrist_targets(row, task, SCENE), SCENE.head, *ARMS, LIMITS,
                            PARAMS.sim.motor, 0.7, np.random.default_rng(0))


def test_timing_faults_drop_duplicate_and_keep_the_first() -> None:
    rng = np.random.default_rng(0)
    t = sensors.nominal_times(0.0, 200.0, 200.0)
    s = sensors.apply_timing(rng, t, PARAMS.sim.timing)
    n = len(t)
    assert s.index[0] == 0 and s.stamp[0] == 0.0
    assert abs(s.n_dropped / n - PARAMS.sim.timing.drop_rate) < 4 * np.sqrt(0.005 / n)
    assert len(s.index) == n - s.n_dropped + s.n_duplicated
    assert len(np.unique(s.index)) == n - s.n_dropped
    assert np.all(np.diff(s.log) >= 0)  # log order
    lat = s.log - s.stamp
    assert lat.min() >= PARAMS.sim.timing.latency_s[0] - 1e-12
    jitter = s.stamp - t[s.index]
    assert 0 < np.std(jitter) < 3 * PARAMS.sim.timing.jitter_s


def test_encoder_positions_are_quantised() -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (500, 4))
    pos, _, eff = sensors.encoders(rng, q, np.zeros_like(q), PARAMS.sim.nesm)
    res = 2 * np.pi / PARAMS.sim.nesm.encoder_counts
    counts = pos / res
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.abs(pos - q).max() < res + 5 * PARAMS.sim.nesm.position_noise_rad
    assert np.abs(eff).max() < 0.5  # transparent mode


def test_imu_clock_roundtrip() -> None:
    truth = sensors.draw_imu_truth(np.random.default_rng(3), PARAMS.sim.imu, 10.0)
    assert abs(truth.clock_offset_s) <= PARAMS.sim.imu.clock_offset_s
    assert abs(truth.clock_drift_ppm) <= PARAMS.sim.imu.clock_drift_ppm
    t = np.linspace(0, 10, 11)
    t_imu = sensors.imu_clock(truth, t)
    np.testing.assert_allclose(t_imu, t * (1 + truth.clock_drift_ppm * 1e-6) + truth.clock_offset_s)
    np.testing.assert_allclose(sensors.nesm_time(truth, t_imu), t, atol=1e-12)


def test_imu_at_rest_measures_gravity_and_bias_only() -> None:
    plan = _plan()
    imu = PARAMS.sim.imu.model_copy(update={"orientation_noise_deg": 0.0, "gyro_noise_rad_s": 0.0,
                                            "accel_noise_m_s2": 0.0})
    truth = sensors.draw_imu_truth(np.random.default_rng(4), imu, plan.duration)
    t = np.linspace(0.1, PARAMS.sim.motor.still_s - 0.1, 50)
    out = sensors.imu_samples(np.random.default_rng(5), plan, truth, t, imu)
    for seg, s in out.items():
        np.testing.assert_allclose(np.linalg.norm(s["linear_acceleration"], axis=1), 9.81,
                                   atol=1e-6)
        np.testing.assert_allclose(s["angular_velocity"], np.tile(truth.gyro_bias[seg], (50, 1)),
                                   atol=1e-9)


def test_forearm_to_hand_rotation_is_a_twist_by_wps() -> None:
    plan = _plan("pour", 4)
    truth = sensors.draw_imu_truth(np.random.default_rng(6), QUIET_IMU, plan.duration)
    t = np.linspace(0, plan.duration, 300)
    out = sensors.imu_samples(np.random.default_rng(7), plan, truth, t, QUIET_IMU)
    q, _ = plan.evaluate(t)
    r_f = Rotation.from_quat(out["forearm"]["orientation"]) * Rotation.from_matrix(
        truth.mount["forearm"]).inv()
    r_h = Rotation.from_quat(out["hand"]["orientation"]) * Rotation.from_matrix(
        truth.mount["hand"]).inv()
    rel = (r_f.inv() * r_h).as_rotvec()  # forearm -> hand, in the forearm frame
    # a pure rotation about the distal axis z_H: R_05 = R_04 Rz_B(-wPS) and H0 maps z_B to -z_H,
    # so the twist is +wPS about z_H
    np.testing.assert_allclose(rel[:, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(rel[:, 2], q[:, 4], atol=1e-9)


def test_gyro_matches_orientation_derivative() -> None:
    plan = _plan("shap", 8)
    truth = sensors.draw_imu_truth(np.random.default_rng(8), QUIET_IMU, plan.duration)
    t = np.linspace(1.5, plan.duration - 1.5, 200)
    h = 1e-4
    a = sensors.imu_samples(np.random.default_rng(0), plan, truth, t, QUIET_IMU)
    b = sensors.imu_samples(np.random.default_rng(0), plan, truth, t + h, QUIET_IMU)
    for seg in ("forearm", "hand"):
        ra = Rotation.from_quat(a[seg]["orientation"])
        rb = Rotation.from_quat(b[seg]["orientation"])
        body_rate = (ra.inv() * rb).as_rotvec() / h  # in the sensor frame
        np.testing.assert_allclose(a[seg]["angular_velocity"], body_rate, atol=2e-3)


def test_carried_object_follows_the_hand() -> None:
    plan = _plan("drink", 6)
    glass0 = np.array([0.35, -0.05, -0.32])
    t = np.array([0.0, plan.movements[1].start + 0.5 * plan.movements[1].duration,
                  plan.duration])
    poses = object_poses(plan, "drink", {"glass": glass0}, t)
    pos, _ = poses["glass"]
    _, wrist = plan.evaluate(t)
    np.testing.assert_allclose(pos[0], glass0)
    assert pos[1][2] > glass0[2] + 0.15  # lifted towards the mouth
    grab = plan.movements[1].start
    _, w_grab = plan.evaluate(np.array([grab]))
    np.testing.assert_allclose(pos[1] - glass0, wrist[1] - w_grab[0], atol=1e-12)
    assert np.linalg.norm(pos[2] - glass0) < 0.03  # put back near where it stood


def test_segment_frames_follow_the_kinematics() -> None:
    q = np.deg2rad([[-20.0, -40.0, -10.0, 70.0, 30.0]])
    rot = sensors.segment_rotations(q)
    hand = kin.forward_kinematics(q, *ARMS).hand
    np.testing.assert_allclose(rot["hand"], hand)
    q0 = q.copy()
    q0[:, 4] = 0
    np.testing.assert_allclose(rot["forearm"], kin.forward_kinematics(q0, *ARMS).hand)


@pytest.mark.parametrize("seg", ["forearm", "hand"])
def test_heading_drift_and_disturbance(seg: str) -> None:
    truth = sensors.draw_imu_truth(np.random.default_rng(9), PARAMS.sim.imu, 60.0)
    t = np.linspace(0, 60, 6001)
    psi = sensors.heading(truth, seg, t)
    base = truth.heading0[seg] + truth.heading_rate[seg] * t
    bursts = truth.bursts[seg]
    if len(bursts) == 0:
        np.testing.assert_allclose(psi, base)
    else:
        onset, jump, _ = bursts[0]
        k = np.searchsorted(t, onset)
        assert abs((psi - base)[k] - (psi - base)[k - 1]) > 0.5 * abs(jump)
        assert abs((psi - base)[-1]) < abs(bursts[:, 1]).sum()
    assert abs(truth.heading_rate[seg]) <= np.deg2rad(PARAMS.sim.imu.heading_drift_deg_min) / 60
