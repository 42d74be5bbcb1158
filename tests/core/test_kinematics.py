"""The NESM kinematic model: hand-worked poses, Jacobians, IK round trips, URDF parity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.cli import load_all_params
from pipeline.core import kinematics as k
from pipeline.core.urdf import nesm_urdf, urdf_for_params

ROOT = Path(__file__).resolve().parents[2]
D3, D5 = 0.33, 0.30
MECH = load_all_params(ROOT / "params.yaml").limits.mechanical_deg.as_array_rad()


def test_zero_configuration_hangs_along_the_trunk() -> None:
    pose = k.forward_kinematics(np.zeros(5), D3, D5)
    np.testing.assert_allclose(pose.elbow, [0, 0, -D3], atol=1e-15)
    np.testing.assert_allclose(pose.wrist, [0, 0, -D3 - D5], atol=1e-15)
    np.testing.assert_allclose(pose.hand, k.HAND_AT_ZERO, atol=1e-15)


@pytest.mark.parametrize(
    ("q_deg", "elbow", "wrist", "palm"),
    [
        # Shoulder flexed 90 deg: the straight arm points forward, palm still medial.
        ([0, -90, 0, 0, 0], [D3, 0, 0], [D3 + D5, 0, 0], [0, 1, 0]),
        # Abducted 90 deg: the arm points to the right (-y), the medial palm now faces down.
        ([-90, 0, 0, 0, 0], [0, -D3, 0], [0, -D3 - D5, 0], [0, 0, -1]),
        # Elbow flexed 90 deg: forearm forward, palm left (drinking grasp).
        ([0, 0, 0, 90, 0], [0, 0, -D3], [D5, 0, -D3], [0, 1, 0]),
        # ... then pronated 90 deg: palm down.
        ([0, 0, 0, 90, -90], [0, 0, -D3], [D5, 0, -D3], [0, 0, -1]),
        # ... or internally rotated 90 deg: forearm across the belly (+y).
        ([0, 0, -90, 90, 0], [0, 0, -D3], [0, D5, -D3], [-1, 0, 0]),
    ],
)
def test_hand_worked_configurations(q_deg, elbow, wrist, palm) -> None:
    pose = k.forward_kinematics(np.deg2rad(q_deg), D3, D5)
    np.testing.assert_allclose(pose.elbow, elbow, atol=1e-12)
    np.testing.assert_allclose(pose.wrist, wrist, atol=1e-12)
    np.testing.assert_allclose(pose.palm_normal, palm, atol=1e-12)
    assert np.linalg.det(pose.hand) == pytest.approx(1.0)


def test_batched_over_configurations_and_arm_lengths() -> None:
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (7, 3, 5))
    d3 = rng.uniform(0.3, 0.38, (7, 3))
    d5 = rng.uniform(0.3, 0.38, (7, 3))
    batched = k.forward_kinematics(q, d3, d5).wrist
    for idx in np.ndindex(7, 3):
        single = k.forward_kinematics(q[idx], d3[idx], d5[idx]).wrist
        np.testing.assert_allclose(batched[idx], single, atol=1e-15)


def test_torch_and_numpy_agree() -> None:
    q = np.random.default_rng(1).uniform(-2, 2, (50, 5))
    pt = k.forward_kinematics(torch.tensor(q), 0.31, 0.37)
    pn = k.forward_kinematics(q, 0.31, 0.37)
    np.testing.assert_allclose(pt.wrist.numpy(), pn.wrist, atol=1e-15)
    np.testing.assert_allclose(pt.hand.numpy(), pn.hand, atol=1e-15)


def test_dh_table_reproduces_the_chain() -> None:
    q = np.random.default_rng(2).uniform(-np.pi, np.pi, (500, 5))
    dh = k.forward_kinematics_dh(q, D3, D5)
    pose = k.forward_kinematics(q, D3, D5)
    np.testing.assert_allclose(dh[..., :3, 3], pose.wrist, atol=1e-12)
    np.testing.assert_allclose(dh[..., :3, :3], pose.hand, atol=1e-12)


def _finite_difference(fun, q, eps=1e-6):
    cols = [(fun(q + eps * e) - fun(q - eps * e)) / (2 * eps) for e in np.eye(5)]
    return np.stack(cols, -1)


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, 5, elements=st.floats(-2.5, 2.5)))
def test_geometric_jacobian_matches_finite_differences(q) -> None:
    jac = k.geometric_jacobian(q, D3, D5)
    num = _finite_difference(lambda x: k.wrist_position(x, D3, D5), q)
    np.testing.assert_allclose(jac[:3], num, atol=1e-6)
    # Angular rows: d(hand)/dq_i = [a_i]x hand.
    hand = k.forward_kinematics(q, D3, D5).hand
    for i in range(5):
        e = np.eye(5)[i] * 1e-6
        dR = (
            k.forward_kinematics(q + e, D3, D5).hand - k.forward_kinematics(q - e, D3, D5).hand
        ) / 2e-6
        omega_hat = dR @ hand.T
        omega = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
        np.testing.assert_allclose(jac[3:, i], omega, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(
    arrays(np.float64, 5, elements=st.floats(-2.5, 2.5)),
    st.sampled_from([k.PALM_LEFT, k.PALM_DOWN, np.array([0.6, 0.0, 0.8])]),
)
def test_analytical_jacobian_matches_finite_differences(q, palm) -> None:
    jac = k.analytical_jacobian(q, D3, D5, palm)
    num = _finite_difference(lambda x: k.task_coordinates(x, D3, D5, palm), q)
    np.testing.assert_allclose(jac, num, atol=1e-6)


valid_q = st.tuples(
    st.floats(-np.pi / 2, 0),
    st.floats(-np.pi / 2 + 0.05, 0),
    st.floats(-1.3, 0.43),
    st.floats(0.2, 2.09),
    st.floats(-1.7, 1.7),
).map(np.array)


@settings(max_examples=200, deadline=None)
@given(valid_q, st.floats(0.28, 0.40), st.floats(0.28, 0.40))
def test_ik_of_fk_is_identity(q, d3, d5) -> None:
    wrist = k.wrist_position(q, d3, d5)
    gamma = k.swivel_angle(q, d3, d5)
    back = k.inverse_kinematics_swivel(wrist, gamma, d3, d5)
    np.testing.assert_allclose(back[:4], q[:4], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.05, 0.6).map(lambda r: r),
    st.floats(-np.pi, np.pi),
    st.floats(-np.pi / 2, np.pi / 2),
    st.floats(-np.pi, np.pi),
)
def test_fk_of_ik_reaches_the_target(reach_fraction, azimuth, elevation, gamma) -> None:
    d3, d5 = 0.33, 0.30
    dist = abs(d3 - d5) + 1e-3 + reach_fraction / 0.6 * (d3 + d5 - abs(d3 - d5) - 2e-3)
    target = dist * np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    q = k.inverse_kinematics_swivel(target, gamma, d3, d5, palm_direction=k.PALM_DOWN)
    np.testing.assert_allclose(k.wrist_position(q, d3, d5), target, atol=1e-9)
    if np.sin(q[3]) > 1e-3:
        assert np.isclose(np.cos(k.swivel_angle(q, d3, d5) - gamma), 1.0, atol=1e-9)


def test_palm_constraint_is_the_best_wps() -> None:
    q = np.deg2rad([-10.0, -40.0, -20.0, 80.0, 0.0])
    for palm in (k.PALM_LEFT, k.PALM_DOWN):
        best = k.wps_for_palm(q, palm)
        grid = np.linspace(-np.pi, np.pi, 3601)
        qs = np.tile(q, (grid.size, 1))
        qs[:, 4] = grid
        cosines = k.forward_kinematics(qs, D3, D5).palm_normal @ palm
        assert np.isclose(grid[np.argmax(cosines)], best, atol=2 * np.pi / 3600)


def test_elbow_angle_is_eq_20() -> None:
    q4 = k.elbow_flexion_for_reach(np.array([D3 + D5, np.hypot(D3, D5)]), D3, D5)
    np.testing.assert_allclose(q4, [0.0, np.pi / 2], atol=1e-7)


@pytest.mark.parametrize("target", [[0.7, 0, 0], [0.0, 0.0, 0.01], [np.nan, 0, 0]])
def test_unreachable_targets_raise(target) -> None:
    with pytest.raises(k.UnreachableError):
        k.inverse_kinematics_swivel(np.array(target), 0.0, D3, D5)


@pytest.mark.parametrize("gamma", [4.0, -3.5, np.nan, np.inf])
def test_out_of_range_swivel_raises(gamma) -> None:
    with pytest.raises(k.KinematicsError, match="swivel"):
        k.inverse_kinematics_swivel(np.array([0.4, 0.0, -0.2]), gamma, D3, D5)


def test_limits_check_names_joint_and_sample() -> None:
    q = np.zeros((3, 5))
    q[2, 3] = np.deg2rad(130)
    assert list(k.within_limits(q, MECH)) == [True, True, False]
    with pytest.raises(k.JointLimitError, match=r"eFE = 130.00 deg at sample \(2,\)"):
        k.check_limits(q, MECH)


def test_shipped_urdf_is_generated_from_the_model() -> None:
    params = load_all_params(ROOT / "params.yaml")
    assert (ROOT / "pipeline/core/robots/nesm.urdf").read_text() == urdf_for_params(params)


@pytest.mark.parametrize(("d3", "d5"), [(0.33, 0.30), (0.30, 0.38), (0.38, 0.34)])
def test_third_party_urdf_fk_matches(tmp_path, d3, d5) -> None:
    yourdfpy = pytest.importorskip("yourdfpy")
    path = tmp_path / "nesm.urdf"
    path.write_text(nesm_urdf(d3, d5, MECH, np.full(5, 3.0)))
    robot = yourdfpy.URDF.load(str(path), load_meshes=False)
    rng = np.random.default_rng(3)
    for q in rng.uniform(MECH[:, 0], MECH[:, 1], (25, 5)):
        robot.update_cfg(dict(zip(k.JOINTS, q, strict=True)))
        hand = robot.get_transform("hand", "base_link")
        pose = k.forward_kinematics(q, d3, d5)
        np.testing.assert_allclose(hand[:3, 3], pose.wrist, atol=1e-9)
        np.testing.assert_allclose(hand[:3, :3], pose.hand, atol=1e-9)
        elbow = robot.get_transform("forearm_link", "base_link")[:3, 3]
        np.testing.assert_allclose(elbow, pose.elbow, atol=1e-9)


# --- the arm's redundancy: swivel postures, the reach shell, reference reachability ----------


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0.0, 1.0), st.floats(-np.pi, np.pi), st.floats(-np.pi / 2, np.pi / 2),
    st.floats(-np.pi, np.pi), st.floats(0.28, 0.40), st.floats(0.25, 0.40),
)
def test_swivel_postures_are_the_analytic_ik_in_numpy_and_torch(fraction, azimuth, elevation,
                                                                gamma, d3, d5) -> None:
    lo, hi = abs(d3 - d5) + 1e-3, d3 + d5 - 1e-3
    target = (lo + fraction * (hi - lo)) * np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
         np.sin(elevation)])
    ref = k.inverse_kinematics_swivel(target, gamma, d3, d5)[:4]
    got = k.swivel_postures(target, np.float64(gamma), d3, d5)
    np.testing.assert_allclose(got, ref, atol=1e-9)
    got_t = k.swivel_postures(torch.as_tensor(target), torch.tensor(gamma, dtype=torch.float64),
                              torch.tensor(d3, dtype=torch.float64),
                              torch.tensor(d5, dtype=torch.float64))
    np.testing.assert_allclose(got_t.numpy(), got, atol=1e-12)
    np.testing.assert_allclose(k.wrist_position(got, d3, d5), target, atol=1e-9)


def test_reach_shell_is_eq_20_at_the_elbow_limits() -> None:
    # eFE 0..120 deg: |p| from sqrt(d3² + d5² + 2 d3 d5 cos 120°) to d3 + d5.
    r_min, r_max = k.reach_shell(D3, D5, (0.0, np.deg2rad(120.0)))
    assert r_max == pytest.approx(0.63, abs=1e-12)
    assert r_min == pytest.approx(np.sqrt(D3**2 + D5**2 - D3 * D5), abs=1e-12)
    # ... and those distances give back the eFE limits through eq. 20
    assert k.elbow_flexion_for_reach(r_min, D3, D5) == pytest.approx(np.deg2rad(120.0))
    # unbounded: the geometric shell |d3 - d5| .. d3 + d5
    r_min, r_max = k.reach_shell(D3, D5, (-np.inf, np.inf))
    assert (r_min, r_max) == (pytest.approx(0.03), pytest.approx(0.63))


def test_limit_violation_sums_the_distances_outside() -> None:
    lim = np.array([[-1.0, 0.0], [0.0, 2.0]])
    q = np.array([[-0.5, 1.0], [0.5, 2.5], [-1.5, -0.25]])
    np.testing.assert_allclose(k.limit_violation(q, lim), [0.0, 1.0, 0.75])
    got = k.limit_violation(torch.as_tensor(q), torch.as_tensor(lim))
    np.testing.assert_allclose(got.numpy(), [0.0, 1.0, 0.75])


@pytest.mark.parametrize(
    ("wrist", "expected", "why"),
    [
        ([0.0, 0.0, -(D3 + D5)], True, "the zero posture's wrist: straight arm hanging, every "
                                     "NESM joint at 0 (each on its range's edge)"),
        ([0.0, 0.0, -(D3 + D5) - 1e-3], False, "1 mm beyond d3 + d5"),
        ([D5, 0.0, -D3], True, "elbow flexed 90 deg, forearm forward: q = (0, 0, 0, 90, 0)"),
        ([0.20, 0.0, -0.15], False, "|p| = 0.25 m < 0.316 m: eFE would exceed 120 deg"),
        ([-0.63 * np.sin(np.deg2rad(30)), 0.0, -0.63 * np.cos(np.deg2rad(30))], False,
         "straight arm 30 deg behind the trunk: sFE = +30 deg (extension), no swivel helps"),
        ([0.63 * np.sin(np.deg2rad(30)), 0.0, -0.63 * np.cos(np.deg2rad(30))], True,
         "straight arm 30 deg forward: sFE = -30 deg"),
        ([0.0, 0.63, 0.0], False, "straight arm to the left: sAA = +90 deg (adduction)"),
        ([0.0, -0.63, 0.0], True, "straight arm to the right: sAA = -90 deg, the range's end"),
    ],
)
def test_reference_reachability_hand_cases(wrist, expected, why) -> None:
    assert bool(k.reachable_in_limits(np.array(wrist), D3, D5, MECH)) is expected, why


def test_reference_reachability_of_in_range_postures() -> None:
    """Every wrist an in-range posture puts somewhere is reachable; batched and broadcast."""
    rng = np.random.default_rng(5)
    q = rng.uniform(MECH[:, 0], MECH[:, 1], (400, 5))
    d3, d5 = rng.uniform(0.28, 0.38, 400), rng.uniform(0.25, 0.38, 400)
    wrist = k.wrist_position(q, d3, d5)
    assert k.reachable_in_limits(wrist, d3, d5, MECH).all()
    # The same wrists for an arm 10 cm longer in both segments: many are too close to reach
    # with eFE <= 120 deg: the answer must be no wherever eq. 20's shell (the eFE range
    # widened by the reference's slack) excludes the target.
    r_min, r_max = k.reach_shell(d3 + 0.1, d5 + 0.1, MECH[3] + np.array([-2e-3, 2e-3]))
    dist = np.linalg.norm(wrist, axis=-1)
    out_of_shell = (dist < r_min) | (dist > r_max)
    got = k.reachable_in_limits(wrist, d3 + 0.1, d5 + 0.1, MECH)
    assert out_of_shell.any() and not got[out_of_shell].any()


def test_intersect_ranges_is_what_both_tables_allow() -> None:
    mechanical = np.deg2rad([[-90, 0], [-90, 0], [-75, 25], [0, 120], [-90, 90]])
    physiological = np.deg2rad([[-80, 10], [-100, -5], [-60, 30], [0, 150], [-85, 85]])
    both = k.intersect_ranges(mechanical, physiological)
    np.testing.assert_array_equal(both, np.deg2rad([[-80, 0], [-90, -5], [-60, 25], [0, 120],
                                                    [-85, 85]]))
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (2000, 5))
    inside_both = k.within_limits(q, mechanical, 0.0) & k.within_limits(q, physiological, 0.0)
    np.testing.assert_array_equal(k.within_limits(q, both, 0.0), inside_both)
