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
