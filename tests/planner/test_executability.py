"""Executable on the NESM (`pipeline.planner.executability`): each condition against a
constructed trajectory that meets it and one that does not, and the torques against the
dynamics module's references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.core import dynamics as dyn
from pipeline.planner import executability as ex

MECH = np.deg2rad([[-90.0, 0.0], [-90.0, 0.0], [-75.0, 25.0], [0.0, 120.0], [-100.0, 100.0]])
QD_MAX = np.deg2rad([180.0, 180.0, 180.0, 240.0, 300.0])
LIMITS = ex.ExecutabilityLimits(q_low=MECH[:, 0], q_high=MECH[:, 1], qd_max=QD_MAX,
                                torque_peak=np.array([60.0, 60.0, 30.0, 30.0, math.inf]),
                                end_speed=0.01, start_tolerance=1e-6, limit_tolerance=1e-9,
                                qdd_max=None)
BODY = ex.BodyModel()
DT = 1e-3
Q0 = np.deg2rad([-30.0, -20.0, -10.0, 80.0, -40.0])
Q1 = np.deg2rad([-40.0, -50.0, -20.0, 60.0, -10.0])


def _min_jerk(q0, q1, duration=1.0):
    s = np.linspace(0.0, 1.0, round(duration / DT) + 1)
    phase = s**3 * (10 - 15 * s + 6 * s**2)
    return q0 + phase[:, None] * (q1 - q0)


def _check(q, q_start=None, n_valid=None, limits=LIMITS, body=BODY, stride=1):
    q = np.asarray(q, float)[None] if np.ndim(q) == 2 else np.asarray(q, float)
    n_valid = np.full(len(q), q.shape[1]) if n_valid is None else np.asarray(n_valid)
    q_start = q[:, 0] if q_start is None else np.atleast_2d(q_start)
    return ex.executability(q, n_valid, DT, q_start, np.full(len(q), 0.3), np.full(len(q), 0.3),
                            limits, body, stride)


def test_a_smooth_plan_inside_everything_is_executable():
    r = _check(_min_jerk(Q0, Q1))
    assert r.executable.tolist() == [True]
    assert r.reason.tolist() == [""]
    assert r.end_speed[0] < 1e-3
    assert np.all(r.torque_margin[0, :4] > 0)


def test_finite_differences_of_a_cubic_are_exact_inside():
    t = np.arange(0, 1.0 + DT / 2, DT)
    q = np.stack([t**3] * 5, -1)[None]
    qd, qdd = ex.finite_differences(q, np.array([len(t)]), DT)
    np.testing.assert_allclose(qd[0, 1:-1, 0], 3 * t[1:-1] ** 2 + DT**2, atol=1e-9)
    np.testing.assert_allclose(qdd[0, 1:-1, 0], 6 * t[1:-1], atol=1e-6)


def test_padding_never_enters_the_differences():
    q = _min_jerk(Q0, Q1)
    padded = np.concatenate([q, np.repeat(q[-1:], 50, 0)])[None]
    qd, _ = ex.finite_differences(padded, np.array([len(q)]), DT)
    ref, _ = ex.finite_differences(q[None], np.array([len(q)]), DT)
    np.testing.assert_allclose(qd[0, :len(q)], ref[0])
    assert np.all(qd[0, len(q):] == 0.0)


def test_each_condition_fails_on_its_own():
    q = _min_jerk(Q0, Q1)
    out = q.copy()
    out[500, 0] = np.deg2rad(2.0)  # sAA adducted past the NESM's 0 deg
    r = _check(out)
    assert not r.in_range[0] and "in_range" in r.reason[0]
    fast = _min_jerk(Q0, Q1, duration=0.1)  # ~1.9 x the sFE speed limit at its peak
    r = _check(fast)
    assert not r.within_velocity[0] and r.peak_speed_ratio[0] > 1.0
    r = _check(q, q_start=Q0 + 0.01)
    assert not r.starts_at_current[0] and r.start_jump[0] == pytest.approx(0.01)
    moving = q[:-100]  # cut before the end: still moving
    r = _check(moving)
    assert not r.ends_at_rest[0] and r.end_speed[0] > 0.01
    assert r.in_range[0] and r.within_velocity[0] and r.starts_at_current[0]
    heavy = ex.BodyModel(body_mass_kg=75.0, exo=dyn.ExoInertia(mass=(0, 0, 0, 0, 50.0)))
    r = _check(q, body=heavy)  # a 50 kg wrist module: the shoulder units cannot hold it
    assert not r.within_torque[0] and r.torque_margin[0, 1] < 0
    assert r.reason[0] == "within_torque"


def test_end_speed_is_the_backward_difference_at_the_last_valid_sample():
    q = _min_jerk(Q0, Q1)[:-100]
    padded = np.concatenate([q, np.repeat(q[-1:], 30, 0)])[None]
    r = ex.executability(padded, np.array([len(q)]), DT, q[None, 0], np.array([0.3]),
                         np.array([0.3]), LIMITS, BODY)
    expected = np.max(np.abs(q[-1] - q[-2])) / DT
    assert r.end_speed[0] == pytest.approx(expected)


def test_passive_torques_equal_pinocchio_rnea_per_row_and_arm():
    """The batched, chunked torch path gives the reference's torques for each row's own arm
    (the dynamics themselves are tested in tests/core/test_dynamics.py)."""
    rng = np.random.default_rng(2)
    q = rng.uniform(-1.0, 0.0, (3, 4, 5))
    qd = rng.normal(size=(3, 4, 5))
    qdd = rng.normal(size=(3, 4, 5))
    ua, fa = np.array([0.30, 0.34, 0.38]), np.array([0.30, 0.36, 0.32])
    tau = ex.passive_torques(q, qd, qdd, ua, fa, BODY, max_samples=5)  # several chunks
    for i in range(3):
        ref = dyn.inverse_dynamics_pinocchio(q[i], qd[i], qdd[i], ua[i], fa[i])
        np.testing.assert_allclose(tau[i], ref, atol=1e-6)


def test_a_static_arm_needs_the_gravity_torque():
    q = np.tile(Q0, (20, 1))
    r = _check(q)
    grav = dyn.inverse_dynamics_pinocchio(Q0, np.zeros(5), np.zeros(5), 0.3, 0.3)
    np.testing.assert_allclose(r.peak_torque[0], np.abs(grav), atol=1e-6)


def test_the_torque_stride_keeps_the_peak_of_a_smooth_plan():
    q = _min_jerk(Q0, Q1, duration=0.6)
    full = _check(q, stride=1).peak_torque[0]
    strided = _check(q, stride=5).peak_torque[0]
    np.testing.assert_allclose(strided, full, rtol=5e-3, atol=1e-3)


def test_limits_and_body_from_params():
    from pathlib import Path

    from pipeline.cli import load_all_params

    params = load_all_params(Path(__file__).resolve().parents[2] / "params.yaml")
    lim = ex.limits_from_params(params)
    np.testing.assert_allclose(lim.torque_peak[:4], [60.0, 60.0, 30.0, 30.0])
    assert lim.torque_peak[4] == math.inf
    np.testing.assert_allclose(lim.q_high, params.limits.mechanical_deg.as_array_rad()[:, 1])
    assert lim.end_speed == 0.01
    body = ex.body_from_params(params)
    assert body.exo == dyn.DEFAULT_EXO  # the params repeat the assumed defaults


def test_an_acceleration_over_the_limit_fails_only_that_condition():
    """Min-jerk over T peaks at 5.77 Δq / T² (closed form): the same path in 0.35 s is inside
    the velocity limits of every joint but over a 1000 deg/s² acceleration limit; in 1 s it
    is within both, and without acceleration limits the fast one passes."""
    from dataclasses import replace

    limits = replace(LIMITS, qdd_max=np.deg2rad(np.full(5, 1000.0)))
    dq = np.abs(Q1 - Q0)
    fast, slow = 0.35, 1.0
    assert np.all(1.875 * dq / fast <= QD_MAX)  # min-jerk peak speed 1.875 Δq / T
    assert np.max(5.7735 * dq / fast**2) > np.deg2rad(1000.0) > np.max(5.7735 * dq / slow**2)
    r = _check(_min_jerk(Q0, Q1, fast), limits=limits)
    assert r.within_acceleration.tolist() == [False]
    assert r.within_velocity.tolist() == [True]
    assert r.reason.tolist() == ["within_acceleration"]
    assert _check(_min_jerk(Q0, Q1, slow), limits=limits).executable.tolist() == [True]
    assert _check(_min_jerk(Q0, Q1, fast)).within_acceleration.tolist() == [True]
