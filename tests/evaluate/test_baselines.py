"""The paper's baselines (section 2.4): eq. 19 path, IK inverse Jacobian (eq. 26), IK swivel."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core import kinematics as kin
from pipeline.evaluate import baselines as bl

L3, L5 = 0.30, 0.30
PHYSIOLOGICAL = np.deg2rad(
    np.array([[-95.0, 10.0], [-110.0, 10.0], [-80.0, 35.0], [-5.0, 140.0], [-95.0, 95.0]])
)
# A forward reach with a bent elbow, far from singularities and limits.
Q_START = np.array([[-0.3, -0.4, -0.1, 1.2, -0.5]])
Q_GOAL = np.array([[-0.4, -0.7, -0.2, 1.0, -0.2]])


@settings(max_examples=40, deadline=None)
@given(
    start=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    end=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    duration=st.floats(0.2, 3.0),
)
def test_cubic_path_is_eq19(start, end, duration):
    t = bl.time_grid(duration, 200.0)
    x, xd = bl.cubic_path(np.array([start]), np.array([end]), t, duration)
    zi, zf = np.array(start), np.array(end)
    tt = t[:, None]
    expected = -2 * (zf - zi) / duration**3 * tt**3 + 3 * (zf - zi) / duration**2 * tt**2 + zi
    np.testing.assert_allclose(x[0], expected, atol=1e-12)
    np.testing.assert_allclose(x[0, -1], zf, atol=1e-9)
    np.testing.assert_allclose(xd[0, [0, -1]], 0.0, atol=1e-12)  # null velocity at both ends
    # The velocity is the derivative of the path (central differences on a fine grid).
    fine = bl.time_grid(duration, 20000.0)
    x, xd = bl.cubic_path(np.array([start]), np.array([end]), fine, duration)
    np.testing.assert_allclose(np.gradient(x[0], fine, axis=0)[1:-1], xd[0, 1:-1], atol=1e-3)


def test_palm_path_turns_on_the_great_circle():
    t = bl.time_grid(1.0, 500.0)
    n, nd = bl.palm_path(kin.PALM_DOWN[None], kin.PALM_LEFT[None], t, 1.0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(n[0, 0], kin.PALM_DOWN, atol=1e-12)
    np.testing.assert_allclose(n[0, -1], kin.PALM_LEFT, atol=1e-12)
    np.testing.assert_allclose(n[0, :, 0], 0.0, atol=1e-12)  # stays in the y-z plane
    np.testing.assert_allclose(np.gradient(n[0], t, axis=0)[1:-1], nd[0, 1:-1], atol=1e-3)


def test_ik_inverse_jacobian_reaches_a_reachable_target():
    goal = kin.forward_kinematics(Q_GOAL, L3, L5)
    res = bl.ik_inverse_jacobian(Q_START, goal.wrist, goal.palm_normal, L3, L5, duration=1.0,
                                 rate_hz=500.0, gain_position=20.0, gain_orientation=20.0)
    assert res.q.shape == (1, 501, 5)
    assert res.failure[0] == ""
    np.testing.assert_allclose(res.q[0, 0], Q_START[0])  # starts where it is
    end = kin.forward_kinematics(res.q[:, -1], L3, L5)
    assert np.linalg.norm(end.wrist - goal.wrist) < 1e-3
    assert np.dot(end.palm_normal[0], goal.palm_normal[0]) > np.cos(np.deg2rad(1.0))
    # It follows the eq. 19 path on the way, not only at the end.
    path, _ = bl.cubic_path(kin.forward_kinematics(Q_START, L3, L5).wrist, goal.wrist,
                            res.t, 1.0)
    wrist = kin.forward_kinematics(res.q, L3, L5).wrist
    assert np.max(np.linalg.norm(wrist - path, axis=-1)) < 5e-3


def test_ik_inverse_jacobian_reports_a_singular_start():
    straight = np.zeros((1, 5))  # elbow straight: J_A loses rank
    res = bl.ik_inverse_jacobian(straight, np.array([[0.2, -0.1, -0.4]]), kin.PALM_LEFT[None],
                                 L3, L5, 0.5, 200.0, 20.0, 20.0, max_condition=1e6)
    assert "singular" in res.failure[0]
    assert np.all(np.isfinite(res.q))


def test_ik_swivel_reaches_a_reachable_target():
    gamma = float(kin.swivel_angle(Q_GOAL, L3, L5)[0])
    goal = kin.forward_kinematics(Q_GOAL, L3, L5)
    res = bl.ik_swivel(Q_START, goal.wrist, goal.palm_normal, L3, L5, 1.0, 500.0, gamma,
                       PHYSIOLOGICAL)
    assert res.failure[0] == ""
    end = kin.forward_kinematics(res.q[:, -1], L3, L5)
    assert np.linalg.norm(end.wrist - goal.wrist) < 1e-9
    np.testing.assert_allclose(res.q[0, -1], Q_GOAL[0], atol=1e-6)  # the same arm posture
    np.testing.assert_allclose(kin.swivel_angle(res.q[0], L3, L5), gamma, atol=1e-6)


def test_ik_swivel_reports_unreachable_targets():
    far = np.array([[0.7, 0.0, 0.0]])  # beyond d3 + d5 = 0.6 m
    res = bl.ik_swivel(Q_START, far, kin.PALM_LEFT[None], L3, L5, 0.5, 200.0, 0.5,
                       PHYSIOLOGICAL)
    assert "unreachable" in res.failure[0]
    assert np.all(np.isfinite(res.q))


def test_ik_swivel_picks_the_elbow_placement_inside_the_ranges():
    goal = kin.forward_kinematics(Q_GOAL, L3, L5)
    gamma = float(kin.swivel_angle(Q_GOAL, L3, L5)[0])
    # Ask for the mirrored placement: it is outside the physiological ranges, so the method
    # must fall back to gamma itself.
    mirrored = (gamma + 2 * np.pi) % (2 * np.pi) - np.pi
    res = bl.ik_swivel(Q_START, goal.wrist, goal.palm_normal, L3, L5, 1.0, 200.0, mirrored,
                       PHYSIOLOGICAL)
    assert res.failure[0] == ""
    assert np.all(kin.within_limits(res.q[0], PHYSIOLOGICAL))
    np.testing.assert_allclose(res.q[0, -1], Q_GOAL[0], atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_task_state_equals_the_kinematics_module(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.5, 1.5, (4, 5))
    d3, d5 = rng.uniform(0.25, 0.4, 4), rng.uniform(0.25, 0.4, 4)
    palm = rng.normal(size=(4, 3))
    t1, t2 = kin.tangent_basis(palm)
    x, jac = bl.task_state(q, d3, d5, t1, t2)
    np.testing.assert_allclose(x, kin.task_coordinates(q, d3, d5, palm), atol=1e-12)
    np.testing.assert_allclose(jac, kin.analytical_jacobian(q, d3, d5, palm), atol=1e-12)


def test_task_state_thumb_axis_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.2, 1.2, (3, 5))
    d3, d5 = np.full(3, 0.31), np.full(3, 0.29)
    t1, t2 = kin.tangent_basis(rng.normal(size=(3, 3)))
    x, jac = bl.task_state(q, d3, d5, t1, t2, "thumb")
    thumb = kin.forward_kinematics(q, d3, d5).hand[..., :, 1]
    np.testing.assert_allclose(x[:, 3], np.sum(thumb * t1, -1), atol=1e-12)
    h = 1e-6
    for i in range(5):
        dq = np.zeros(5)
        dq[i] = h
        xp, _ = bl.task_state(q + dq, d3, d5, t1, t2, "thumb")
        xm, _ = bl.task_state(q - dq, d3, d5, t1, t2, "thumb")
        np.testing.assert_allclose((xp - xm) / (2 * h), jac[:, :, i], atol=1e-7)


def test_both_baselines_reach_a_thumb_target():
    """3-1/3-2 give the thumb side (eq. 30) as the target axis: both methods turn y_H to it."""
    goal = kin.forward_kinematics(Q_GOAL, L3, L5)
    thumb = goal.hand[..., :, 1]
    res = bl.ik_inverse_jacobian(Q_START, goal.wrist, thumb, L3, L5, 1.0, 500.0, 20.0, 20.0,
                                 axis="thumb")
    end = kin.forward_kinematics(res.q[:, -1], L3, L5)
    assert np.dot(end.hand[0, :, 1], thumb[0]) > np.cos(np.deg2rad(1.0))
    gamma = float(kin.swivel_angle(Q_GOAL, L3, L5)[0])
    res = bl.ik_swivel(Q_START, goal.wrist, thumb, L3, L5, 1.0, 500.0, gamma, PHYSIOLOGICAL,
                       axis="thumb")
    np.testing.assert_allclose(res.q[0, -1], Q_GOAL[0], atol=1e-6)
