"""Clock offset and drift from the forearm's angular speed seen by the NESM and by the IMU."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.kinematics import geometric_jacobian
from pipeline.ingest import clock


def _motion(t: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Four joints making minimum-jerk moves with pauses; positions and exact rates."""
    rng = np.random.default_rng(seed)
    q = np.zeros((t.size, 4))
    qd = np.zeros_like(q)
    start = 1.0
    while start < 23.0:
        dur, amp = rng.uniform(0.6, 1.5), rng.normal(0, 0.5, 4)
        s = np.clip((t - start) / dur, 0, 1)
        inside = (t >= start) & (t <= start + dur)
        q += amp * (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
        qd += amp * ((30 * s**2 - 60 * s**3 + 30 * s**4) / dur * inside)[:, None]
        start += dur + rng.uniform(0.2, 0.8)
    return q + np.array([-0.3, -0.4, 0.0, 0.8]), qd


def _logs(seed: int, offset: float, drift: float):
    rng = np.random.default_rng(seed + 1)
    t_n = np.arange(0.0, 25.0, 0.005) + rng.normal(0, 1e-4, 5000)
    t_i = np.arange(-0.3 + offset, 25.3 + offset, 0.01)  # the IMU clock's own samples
    t_i_in_nesm = (t_i - offset) / (1 + drift)
    q, qd = _motion(np.concatenate([t_n, t_i_in_nesm]), seed)
    speed = clock.nesm_angular_speed(q, qd)
    s_n = speed[: t_n.size] + rng.normal(0, 0.01, t_n.size)
    s_i = speed[t_n.size:] + 0.02 + rng.normal(0, 0.02, t_i.size)  # gyro bias and noise
    return t_n, s_n, t_i, s_i


def test_angular_speed_matches_the_jacobian():
    q = np.array([[-0.3, -0.5, 0.2, 1.0], [0.0, -1.0, -0.4, 0.5]])
    qd = np.array([[0.5, -0.2, 0.3, 1.0], [-1.0, 0.0, 0.4, 0.2]])
    jac = geometric_jacobian(np.concatenate([q, np.zeros((2, 1))], 1), 0.33, 0.30)
    omega = np.einsum("tij,tj->ti", jac[:, 3:, :4], qd)
    assert np.allclose(clock.nesm_angular_speed(q, qd), np.linalg.norm(omega, axis=1))


@given(offset=st.floats(-120, 120), drift_ppm=st.floats(-300, 300), seed=st.integers(0, 10_000))
@settings(max_examples=12, deadline=None)
def test_offset_and_drift_are_recovered_within_3_ms(offset, drift_ppm, seed):
    """Any offset (no window to guess) and a consumer IMU's drift; 3 ms at the trial's ends,
    where the fitted slope extrapolates (the default world's target is 10 ms)."""
    drift = drift_ppm * 1e-6
    t_n, s_n, t_i, s_i = _logs(seed, offset, drift)
    est = clock.estimate_clock(t_n, s_n, t_i, s_i)
    error = est.to_imu(t_n) - (offset + (1 + drift) * t_n)
    assert np.max(np.abs(error)) < 3e-3
    assert np.allclose(est.to_nesm(est.to_imu(t_n)), t_n)


def test_an_offset_beyond_a_set_bound_is_refused_naming_the_key():
    t_n, s_n, t_i, s_i = _logs(3, 1.5, 0.0)
    with pytest.raises(clock.ClockAlignmentError, match=r"ingest\.clock\.max_offset_s = 1 s") as e:
        clock.estimate_clock(t_n, s_n, t_i, s_i, max_offset_s=1.0)
    assert e.value.rule == "clock_search_bound"
    assert abs(clock.estimate_clock(t_n, s_n, t_i, s_i, max_offset_s=2.0).offset_s - 1.5) < 3e-3


def test_an_imu_log_missing_part_of_the_trial_is_a_coverage_failure():
    t_n, s_n, t_i, s_i = _logs(4, 8.0, 0.0)
    keep = t_i < t_i[0] + 14.0  # the logger stopped 14 s into a 25 s trial
    with pytest.raises(clock.ClockAlignmentError, match="covers only") as e:
        clock.estimate_clock(t_n, s_n, t_i[keep], s_i[keep])
    assert e.value.rule == "imu_coverage" and "ingest.max_gap_s" in str(e.value)


def test_unrelated_logs_are_refused():
    t_n, s_n, _, _ = _logs(1, 0.1, 0.0)
    t_i, s_i = _logs(2, 0.1, 0.0)[2:]  # another trial's motion
    with pytest.raises(clock.ClockAlignmentError, match="cross-correlation peak") as e:
        clock.estimate_clock(t_n, s_n, t_i, s_i, min_correlation=0.6)
    assert e.value.rule == "clock_correlation"
    assert "ingest.clock.min_correlation = 0.6" in str(e.value)


def test_no_motion_is_refused():
    t = np.arange(0, 10, 0.01)
    with pytest.raises(clock.ClockAlignmentError, match="no motion"):
        clock.estimate_clock(t, np.zeros_like(t), t, np.ones_like(t))
