"""Inverse dynamics of the worn arm: closed forms, Pinocchio parity, energy identities, de Leva."""

from __future__ import annotations

import math

import numpy as np
import pinocchio
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core import dynamics as dyn
from pipeline.core import kinematics as k

G = 9.81
D3, D5 = 0.33, 0.30
# Mechanical ranges (paper 2.1.1 / params.yaml) with wPS at +-90 deg.
MECH = np.deg2rad([[-90, 0], [-90, 0], [-75, 25], [0, 120], [-90, 90]])
NONE = dyn.ExoInertia.none()
HYP = settings(max_examples=30, deadline=None)

# de Leva (1996) Table 4, males, typed from the paper independently of the module:
# (mass fraction, CoM fraction from the proximal joint, radii sagittal/transverse/longitudinal)
UPPER_ARM = (0.0271, 0.5772, (0.285, 0.269, 0.158))
FOREARM = (0.0162, 0.4574, (0.276, 0.265, 0.121))
HAND = (0.0061, 0.7900, (0.628, 0.513, 0.401))
HAND_RATIO = 86.2 / 268.9  # de Leva's mean WJC-MET3 / EJC-WJC lengths


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=float), dtype=torch.float64)


def _torch_tau(q, qd, qdd, params, gravity=G) -> np.ndarray:
    return dyn.inverse_dynamics_torch(_t(q), _t(qd), _t(qdd), params, gravity).numpy()


@st.composite
def states(draw, velocity=True):
    unit = draw(st.lists(st.floats(0, 1), min_size=5, max_size=5))
    q = MECH[:, 0] + np.array(unit) * (MECH[:, 1] - MECH[:, 0])
    speed = st.floats(-3, 3)
    qd = np.array(draw(st.lists(speed, min_size=5, max_size=5))) * velocity
    d3, d5 = draw(st.floats(0.28, 0.38)), draw(st.floats(0.28, 0.38))
    return q, qd, d3, d5


# ----------------------------------------------------------------------- de Leva scaling


def test_de_leva_numbers_as_cited() -> None:
    arm = dyn.DE_LEVA_MALE
    for seg, cited in ((arm.upper_arm, UPPER_ARM), (arm.forearm, FOREARM), (arm.hand, HAND)):
        assert (seg.mass_fraction, seg.com_fraction, seg.gyration) == cited
    assert arm.hand_length_ratio == pytest.approx(HAND_RATIO)


def test_human_links_follow_de_leva() -> None:
    mass = 75.0
    links = dyn.link_inertials(D3, D5, mass, exo=NONE)
    assert [li.name for li in links] == list(dyn.LINKS)
    assert links[0].mass == links[1].mass == 0.0
    ua, fa, hand = links[2], links[3], links[4]
    # Total arm mass: (2.71 + 1.62 + 0.61) % of body mass.
    assert ua.mass + fa.mass + hand.mass == pytest.approx(0.0494 * mass, rel=1e-12)
    lh = HAND_RATIO * D5
    for li, (frac, com, radii), length, axes in (
        (ua, UPPER_ARM, D3, (0, 1, 2)),
        (fa, FOREARM, D5, (0, 1, 2)),
        (hand, HAND, lh, (1, 0, 2)),  # hand: palm normal (link y) takes the sagittal radius
    ):
        assert li.mass == pytest.approx(frac * mass, rel=1e-12)
        np.testing.assert_allclose(li.com, [0, 0, -com * length], atol=1e-15)
        expected = [li.mass * (radii[a] * length) ** 2 for a in axes]
        np.testing.assert_allclose(li.inertia, np.diag(expected), atol=1e-15)


@HYP
@given(st.floats(40, 120), st.floats(0.5, 2.0), st.floats(0.28, 0.38), st.floats(0.28, 0.38))
def test_masses_scale_with_body_mass_inertias_with_length_squared(mass, scale, d3, d5) -> None:
    base = dyn.link_inertials(d3, d5, mass, exo=NONE)
    heavier = dyn.link_inertials(d3, d5, 2 * mass, exo=NONE)
    longer = dyn.link_inertials(scale * d3, scale * d5, mass, exo=NONE)
    for b, h, lo in zip(base, heavier, longer, strict=True):
        assert h.mass == pytest.approx(2 * b.mass, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(h.inertia, 2 * b.inertia, rtol=1e-12, atol=1e-15)
        assert lo.mass == pytest.approx(b.mass, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(lo.com, scale * b.com, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(lo.inertia, scale**2 * b.inertia, rtol=1e-12, atol=1e-15)


def test_torch_params_per_row_equal_numpy() -> None:
    d3 = np.array([0.28, 0.31, 0.35, 0.38])
    d5 = np.array([0.38, 0.30, 0.33, 0.28])
    mass = np.array([60.0, 75.0, 80.0, 95.0])
    batched = dyn.link_params_torch(d3, d5, mass)
    assert batched.mass.dtype == torch.float64
    assert batched.inertia.shape == (4, 5, 3, 3)
    for r in range(4):
        single = dyn.link_params(d3[r], d5[r], mass[r])
        via_inertials = dyn.link_params_from_inertials(
            dyn.link_inertials(d3[r], d5[r], mass[r]), d3[r], d5[r]
        )
        for a, b, c in zip(batched, single, via_inertials, strict=True):
            np.testing.assert_allclose(a[r].numpy(), b, atol=1e-14)
            np.testing.assert_allclose(c.numpy(), b, atol=1e-14)


# --------------------------------------------------------------------------------- URDF


def test_urdf_inertials_reach_pinocchio_and_keep_the_kinematics() -> None:
    urdf = dyn.urdf_with_inertia(D3, D5, MECH, np.full(5, 3.0), 75.0)
    model = pinocchio.buildModelFromXML(urdf)
    assert tuple(model.names[1:]) == k.JOINTS
    for i, li in enumerate(dyn.link_inertials(D3, D5, 75.0)):
        inertia = model.inertias[i + 1]
        assert inertia.mass == pytest.approx(li.mass, rel=1e-14)
        np.testing.assert_allclose(inertia.lever, li.com, atol=1e-14)
        np.testing.assert_allclose(inertia.inertia, li.inertia, atol=1e-14)
    np.testing.assert_allclose(model.effortLimit, [60, 60, 30, 30, 60])
    data = model.createData()
    for q in np.random.default_rng(1).uniform(MECH[:, 0], MECH[:, 1], (10, 5)):
        pinocchio.forwardKinematics(model, data, q)
        pose = k.forward_kinematics(q, D3, D5)
        np.testing.assert_allclose(data.oMi[4].translation, pose.elbow, atol=1e-12)
        np.testing.assert_allclose(data.oMi[5].translation, pose.wrist, atol=1e-12)
        np.testing.assert_allclose(data.oMi[5].rotation, k.link_rotations(q)[4], atol=1e-12)


# ----------------------------------------------------------------- single-link pendulum


@pytest.mark.parametrize(
    ("joint", "axis", "swings"),
    [(0, 0, True), (1, 1, True), (3, 1, True), (4, 2, False)],
    ids=["sAA", "sFE", "eFE", "wPS"],
)
def test_single_massive_link_is_a_pendulum(joint, axis, swings) -> None:
    """One link of mass m, CoM l along its -z: tau = m g l sin(theta) + (I + m l^2) theta''.

    Only that joint moves. sAA, sFE and eFE swing the hanging link in a vertical plane; wPS turns
    it about its own (vertical) axis, so no gravity and no m l^2 term.
    """
    m, lc = 2.0, 0.17
    inertia_com = np.diag([0.011, 0.013, 0.004])
    inertials = tuple(
        dyn.LinkInertial(name, m, np.array([0, 0, -lc]), inertia_com)
        if i == joint
        else dyn.LinkInertial(name, 0.0, np.zeros(3), np.zeros((3, 3)))
        for i, name in enumerate(dyn.LINKS)
    )
    rng = np.random.default_rng(joint)
    n = 50
    theta, rate, accel = rng.uniform(-2, 2, n), rng.uniform(-3, 3, n), rng.uniform(-10, 10, n)
    q, qd, qdd = np.zeros((3, n, 5))
    q[:, joint], qd[:, joint], qdd[:, joint] = theta, rate, accel
    arm_moment = m * lc**2 if swings else 0.0
    expected = (inertia_com[axis, axis] + arm_moment) * accel
    if swings:
        expected = expected + m * G * lc * np.sin(theta)
    params = dyn.link_params_from_inertials(inertials, D3, D5)
    tau_torch = _torch_tau(q, qd, qdd, params)
    tau_pin = dyn.inverse_dynamics_pinocchio(q, qd, qdd, D3, D5, inertials=inertials)
    for tau in (tau_torch, tau_pin):
        np.testing.assert_allclose(tau[:, joint], expected, atol=1e-10)
        # Joints proximal to the moving one carry its reaction; distal joints carry nothing.
        np.testing.assert_allclose(tau[:, joint + 1 :], 0.0, atol=1e-12)


# ------------------------------------------------------------------ torch vs Pinocchio


def test_torch_rnea_equals_pinocchio_on_random_states() -> None:
    rng = np.random.default_rng(20190411)
    pairs = [(0.28, 0.38), (0.30, 0.30), (0.33, 0.30), (0.38, 0.34)]
    pairs += [tuple(rng.uniform(0.28, 0.38, 2)) for _ in range(3)]
    per = 40
    rows = len(pairs) * per  # 280 states, each row with its own arm lengths in the torch call
    q = rng.uniform(MECH[:, 0], MECH[:, 1], (rows, 5))
    qd = rng.uniform(-4, 4, (rows, 5))
    qdd = rng.uniform(-30, 30, (rows, 5))
    d3 = np.repeat([p[0] for p in pairs], per)
    d5 = np.repeat([p[1] for p in pairs], per)
    for mass, exo in ((75.0, dyn.DEFAULT_EXO), (62.0, NONE)):
        tau_torch = _torch_tau(q, qd, qdd, dyn.link_params_torch(d3, d5, mass, exo))
        for j, (a, b) in enumerate(pairs):
            rows_j = slice(j * per, (j + 1) * per)
            tau_pin = dyn.inverse_dynamics_pinocchio(
                q[rows_j], qd[rows_j], qdd[rows_j], a, b, mass, exo
            )
            assert np.max(np.abs(tau_torch[rows_j] - tau_pin)) <= 1e-6
            assert np.max(np.abs(tau_pin)) > 1.0  # not a vacuous comparison


def test_batched_shapes_broadcast() -> None:
    q = np.zeros((2, 7, 5))
    q[..., 3] = 1.0
    tau_pin = dyn.inverse_dynamics_pinocchio(q, 0.0, np.zeros(5), D3, D5)
    assert tau_pin.shape == (2, 7, 5)
    # Per-trajectory lengths (B, 1) against trajectories (B, T, 5).
    params = dyn.link_params_torch(np.array([[D3], [0.36]]), np.array([[D5], [0.29]]))
    tau = _torch_tau(q, np.zeros(5), np.zeros(5), params)
    assert tau.shape == (2, 7, 5)
    np.testing.assert_allclose(tau[0], tau_pin[0], atol=1e-12)
    np.testing.assert_allclose(
        tau[1], dyn.inverse_dynamics_pinocchio(q[1], 0.0, 0.0, 0.36, 0.29), atol=1e-12
    )


# ------------------------------------------------------------------ dynamical identities


def _potential(q: torch.Tensor, d3: float, d5: float, params: dyn.LinkParams) -> torch.Tensor:
    """g * sum m_i z_com,i from pipeline.core.kinematics' FK (independent of the RNEA code)."""
    rot = k.link_rotations(q)
    pose = k.forward_kinematics(q, d3, d5)
    origins = [torch.zeros_like(pose.elbow)] * 3 + [pose.elbow, pose.wrist]
    energy = 0.0
    for i in range(5):
        com_moment = rot[i] @ params.first_moment[i]
        energy = energy + G * (params.mass[i] * origins[i][2] + com_moment[2])
    return energy


@HYP
@given(states(velocity=False))
def test_static_torque_is_the_gradient_of_potential_energy(state) -> None:
    q, _, d3, d5 = state
    params = dyn.link_params_torch(d3, d5)
    qt = _t(q).requires_grad_(True)
    (grad,) = torch.autograd.grad(_potential(qt, d3, d5, params), qt)
    tau = _torch_tau(q, np.zeros(5), np.zeros(5), params)
    np.testing.assert_allclose(tau, grad.numpy(), atol=1e-10)
    # And without gravity a resting arm needs no torque.
    np.testing.assert_allclose(_torch_tau(q, np.zeros(5), np.zeros(5), params, 0.0), 0, atol=0)


def _mass_matrix(q: np.ndarray, params: dyn.LinkParams) -> np.ndarray:
    qs = np.tile(q, (6, 1))
    tau = _torch_tau(qs, np.zeros(5), np.vstack([np.zeros(5), np.eye(5)]), params, 0.0)
    return (tau[1:] - tau[0]).T  # column j = M e_j


@HYP
@given(states(), st.floats(-3, 3), st.integers(0, 2**31))
def test_torque_is_affine_in_acceleration_with_a_positive_mass_matrix(state, c, seed) -> None:
    q, qd, d3, d5 = state
    params = dyn.link_params_torch(d3, d5)
    a, b = np.random.default_rng(seed).normal(size=(2, 5)) * 10
    accelerations = {"0": np.zeros(5), "a": a, "b": b, "a+cb": a + c * b}
    tau = {key: _torch_tau(q, qd, acc, params) for key, acc in accelerations.items()}
    np.testing.assert_allclose(
        tau["a+cb"] - tau["0"], (tau["a"] - tau["0"]) + c * (tau["b"] - tau["0"]), atol=1e-10
    )
    mass = _mass_matrix(q, params)
    np.testing.assert_allclose(tau["a"] - tau["0"], mass @ a, atol=1e-10)
    np.testing.assert_allclose(mass, mass.T, atol=1e-12)
    assert np.linalg.eigvalsh(mass).min() > 0


@HYP
@given(states())
def test_velocity_terms_do_no_work_beyond_the_inertia_change(state) -> None:
    """Without gravity and qdd: qd . tau(q, qd, 0) = qd^T C qd = 1/2 qd^T dM/dt qd."""
    q, qd, d3, d5 = state
    params = dyn.link_params_torch(d3, d5)
    power = qd @ _torch_tau(q, qd, np.zeros(5), params, 0.0)
    eps = 1e-5
    m_dot = (_mass_matrix(q + eps * qd, params) - _mass_matrix(q - eps * qd, params)) / (2 * eps)
    assert power == pytest.approx(0.5 * qd @ m_dot @ qd, rel=1e-6, abs=1e-8)


# ----------------------------------------------------------------- plausibility by hand


@pytest.mark.parametrize(
    ("q_deg", "joint", "elbow_loaded"),
    [([-90, 0, 0, 0, 0], 0, False), ([0, -90, 0, 0, 0], 1, True)],
    ids=["abducted", "flexed"],
)
def test_horizontal_straight_arm_matches_hand_computation(q_deg, joint, elbow_loaded) -> None:
    """Arm abducted (or flexed) 90 deg, elbow straight, 75 kg, human arm only.

    Hand computation: shoulder g [m_ua c_ua d3 + m_fa (d3 + c_fa d5) + m_h (d3 + d5 + c_h L_h)]
    = 9.81 (2.0325*0.1905 + 1.215*0.4672 + 0.4575*0.7060) = 12.54 Nm, the actuator pushing
    towards abduction/flexion (negative torque). Abducted, the eFE axis is vertical (no elbow
    load); flexed, it is horizontal and the elbow holds the forearm and hand,
    g [m_fa c_fa d5 + m_h (d5 + c_h L_h)] = 9.81 (1.215*0.1372 + 0.4575*0.3760) = 3.32 Nm towards
    flexion (positive).
    """
    mass = 75.0
    lh = HAND_RATIO * D5
    shoulder_nm = G * (
        UPPER_ARM[0] * mass * UPPER_ARM[1] * D3
        + FOREARM[0] * mass * (D3 + FOREARM[1] * D5)
        + HAND[0] * mass * (D3 + D5 + HAND[1] * lh)
    )
    elbow_nm = G * (FOREARM[0] * mass * FOREARM[1] * D5 + HAND[0] * mass * (D5 + HAND[1] * lh))
    assert shoulder_nm == pytest.approx(12.54, abs=0.01)
    assert elbow_nm == pytest.approx(3.32, abs=0.01)
    q = np.deg2rad(q_deg)
    tau = dyn.inverse_dynamics_pinocchio(q, 0.0, 0.0, D3, D5, mass, NONE)
    expected = np.zeros(5)
    expected[joint] = -shoulder_nm
    expected[3] = elbow_nm if elbow_loaded else 0.0
    np.testing.assert_allclose(tau, expected, atol=1e-9)
    np.testing.assert_allclose(_torch_tau(q, 0, 0, dyn.link_params_torch(D3, D5, mass, NONE)),
                               expected, atol=1e-9)  # fmt: skip
    with_exo = dyn.inverse_dynamics_pinocchio(q, 0.0, 0.0, D3, D5, mass)
    assert -dyn.SEA_PEAK_NM[joint] < with_exo[joint] < -shoulder_nm  # exo adds load, within peak


# ------------------------------------------------------------------------- peak margins


def test_torque_margins_worst_sample_per_joint() -> None:
    tau = np.zeros((3, 4, 5))
    tau[1, 2] = [-61.0, 10.0, 29.0, -5.0, 2.0]
    tau[1, 0] = [20.0, -45.0, 0.0, 0.0, -7.0]
    margins = dyn.torque_margins(tau)
    assert margins.shape == (3, 5)
    np.testing.assert_allclose(margins[1], [-1.0, 15.0, 1.0, 25.0, np.inf])
    np.testing.assert_allclose(margins[0], [60, 60, 30, 30, np.inf])
    peaks = dyn.sea_peak_torques(wps_peak_nm=5.0)
    np.testing.assert_allclose(peaks, [60, 60, 30, 30, 5])
    torch_margins = dyn.torque_margins(torch.as_tensor(tau), peaks)
    np.testing.assert_allclose(torch_margins[1].numpy(), [-1.0, 15.0, 1.0, 25.0, -2.0])
    np.testing.assert_allclose(dyn.torque_margins(tau[1], time_axis=0), margins[1])


# ----------------------------------------------------------------------------- export


def test_torch_rnea_exports_with_lengths_as_graph_inputs() -> None:
    class Torques(torch.nn.Module):
        def forward(self, q, qd, qdd, upper_arm, forearm):
            return dyn.inverse_dynamics_torch(q, qd, qdd, dyn.link_params(upper_arm, forearm))

    rng = np.random.default_rng(5)
    q, qd, qdd = (_t(rng.uniform(-1, 1, (4, 5))) for _ in range(3))
    lengths = (_t([0.28, 0.31, 0.35, 0.38]), _t([0.30, 0.38, 0.28, 0.33]))
    program = torch.export.export(Torques(), (q, qd, qdd, *lengths))
    ops = {str(node.target) for node in program.graph.nodes if node.op == "call_function"}
    assert not any("mm" in op or "matmul" in op for op in ops)
    other = (_t([0.29, 0.37, 0.32, 0.36]), _t([0.36, 0.29, 0.31, 0.30]))
    out = program.module()(q, qd, qdd, *other)
    for r in range(4):
        ref = dyn.inverse_dynamics_pinocchio(
            q[r].numpy(), qd[r].numpy(), qdd[r].numpy(), float(other[0][r]), float(other[1][r])
        )
        np.testing.assert_allclose(out[r].numpy(), ref, atol=1e-10)
    assert math.isinf(dyn.SEA_PEAK_NM[4])


# ------------------------------------------------------------- structural zeros (components)


def _aten_ops(fn) -> int:
    from torch.utils._python_dispatch import TorchDispatchMode

    class Count(TorchDispatchMode):
        n = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            Count.n += 1
            return func(*args, **(kwargs or {}))

    with Count():
        fn()
    return Count.n


@pytest.mark.parametrize("exo", [dyn.DEFAULT_EXO, NONE], ids=["exo", "human-only"])
def test_components_give_the_stacked_params_torques_bitwise_and_pinocchios(exo) -> None:
    rng = np.random.default_rng(17)
    rows, steps = 6, 40
    q = _t(rng.uniform(MECH[:, 0], MECH[:, 1], (rows, steps, 5)))
    qd, qdd = _t(rng.uniform(-4, 4, (rows, steps, 5))), _t(rng.uniform(-30, 30, (rows, steps, 5)))
    d3, d5 = rng.uniform(0.28, 0.38, (rows, 1)), rng.uniform(0.25, 0.33, (rows, 1))
    stacked = dyn.link_params_torch(d3, d5, 70.0, exo)
    parts = dyn.link_components_torch(d3, d5, 70.0, exo)
    # The stacked params are the components broadcast: the same numbers entry by entry.
    zero = torch.zeros(rows, 1, dtype=torch.float64)
    assert torch.equal(stacked.mass[..., 4], parts.mass[4] + zero)
    tau_stacked = dyn.inverse_dynamics_torch(q, qd, qdd, stacked)
    tau_parts = dyn.inverse_dynamics_torch(q, qd, qdd, parts)
    assert torch.equal(tau_stacked, tau_parts)  # skipping exact zeros changes no bit
    for r in range(rows):
        ref = dyn.inverse_dynamics_pinocchio(q[r].numpy(), qd[r].numpy(), qdd[r].numpy(),
                                             float(d3[r, 0]), float(d5[r, 0]), 70.0, exo)
        assert np.max(np.abs(tau_parts[r].numpy() - ref)) <= 1e-6
    # Joint-major layout (the planner's): same torques, joints first.
    major = dyn.inverse_dynamics_torch(q.permute(2, 0, 1), qd.permute(2, 0, 1),
                                       qdd.permute(2, 0, 1), parts, joint_axis=0)
    assert torch.equal(major.permute(1, 2, 0), tau_parts)


def test_components_skip_the_structural_zeros() -> None:
    """The reason for `link_components`: the zero terms cost no operation (graph node)."""
    rng = np.random.default_rng(3)
    q, qd, qdd = (_t(rng.uniform(-1, 1, (5, 4, 30))) for _ in range(3))
    arm = _t(rng.uniform(0.28, 0.38, (4, 2)))

    def stacked():
        params = dyn.link_params_torch(arm[:, :1], arm[:, 1:], 75.0)
        return dyn.inverse_dynamics_torch(q, qd, qdd, params, joint_axis=0)

    def parts():
        params = dyn.link_components_torch(arm[:, :1], arm[:, 1:], 75.0)
        return dyn.inverse_dynamics_torch(q, qd, qdd, params, joint_axis=0)

    assert torch.equal(stacked(), parts())
    assert _aten_ops(parts) <= 0.6 * _aten_ops(stacked)  # 638 vs 1254 ops here
    # Joint origins and link 0's parameters are constants: structural zeros and floats.
    comps = dyn.link_components(D3, D5)
    assert comps.joint_origin[0] == (0.0, 0.0, 0.0)
    assert all(isinstance(v, float) for v in comps.first_moment[0])
    assert comps.inertia[3][0][1] == 0.0 and isinstance(comps.inertia[3][0][1], float)
