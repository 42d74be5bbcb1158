"""The safety envelope (pipeline.planner.envelope): workspace, refusals, status word, dynamics."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core import dynamics
from pipeline.core.tasks import SUBTASK_IDS
from pipeline.planner import envelope
from tests.helpers.artifact import (
    REFUSAL_REASON,
    StandInPlanner,
    good_inputs,
    make_envelope,
    refusal_cases,
    safe_planner,
    training_contexts,
    velocity_case,
)

pytestmark = pytest.mark.xdist_group("export")


@pytest.fixture(scope="module")
def planner() -> StandInPlanner:
    return StandInPlanner()


@pytest.fixture(scope="module")
def safe(planner: StandInPlanner) -> envelope.SafePlanner:
    return safe_planner(planner)


def test_object_halfspaces_square_closed_form() -> None:
    pts = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1], [0.5, 0.5, 1]], dtype=float)
    hs = envelope.object_halfspaces(pts, margin=0.1)
    assert hs.shape == (4, 4)  # a square in (x, y): z is flat and left to the box
    np.testing.assert_allclose(np.linalg.norm(hs[:, :3], axis=1), 1.0)
    inside = lambda p: np.all(hs[:, :3] @ p + hs[:, 3] <= 0)  # noqa: E731
    assert inside(np.array([1.09, 0.5, 1.0])) and not inside(np.array([1.11, 0.5, 1.0]))
    assert inside(np.array([-0.09, -0.09, 1.0])) and not inside(np.array([0.5, -0.11, 1.0]))


def test_object_halfspaces_degenerate_gives_box_only() -> None:
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    assert envelope.object_halfspaces(line, 0.1).shape == (0, 4)


def test_workspace_envelope_box_and_padding() -> None:
    ctx = [np.array([[0.3, 0.0, -0.2], [0.4, 0.1, -0.2]]),
           np.zeros((2, 6)) + [[0.1] * 6, [0.2] * 6]]
    low, high, used, normals, offsets = envelope.workspace_envelope(ctx, margin=0.05)
    np.testing.assert_allclose(low[0, :3], [0.25, -0.05, -0.25])
    np.testing.assert_allclose(high[1], [0.25] * 6)
    assert used[0].tolist() == [True] * 3 + [False] * 3 and used[1].all()
    assert normals.shape[:2] == offsets.shape


def test_accepts_training_like_requests(safe: envelope.SafePlanner) -> None:
    with torch.no_grad():
        q, _, n_valid, status = safe(*good_inputs(33))
    assert status.tolist() == [0] * 33
    assert torch.isfinite(q).all() and (n_valid > 0).all()


@pytest.mark.parametrize("case", sorted(refusal_cases()))
def test_every_refusal_reason(safe: envelope.SafePlanner, case: str) -> None:
    expected = REFUSAL_REASON.get(case, case)
    with torch.no_grad():
        q, qd, n_valid, status = safe(*refusal_cases()[case])
    assert envelope.status_reasons(int(status[0])) == [expected]
    assert torch.isnan(q).all() and torch.isnan(qd).all() and int(n_valid[0]) == 0
    detail = envelope.decode_status(int(status[0]))
    if expected in ("non_finite_input", "unknown_subtask", "object_outside_workspace",
                    "context_padding_not_zero", "arm_length_out_of_range"):
        assert detail.joint is None and detail.sample is None  # nothing per joint to name
    else:
        assert detail.joint is not None and detail.sample is not None


def test_hull_case_is_inside_the_box() -> None:
    env = make_envelope()
    ctx = refusal_cases()["object_outside_hull_inside_box"][1][0].numpy()
    assert np.all((ctx[:3] >= env.context_low[0, :3]) & (ctx[:3] <= env.context_high[0, :3]))


def test_velocity_refusal(planner: StandInPlanner) -> None:
    env, row = velocity_case(planner)
    with torch.no_grad():
        status = safe_planner(planner, env)(*row)[3]
        qd = planner(*row)[1]
    detail = envelope.decode_status(int(status[0]))
    assert detail.reasons == ["velocity_over_limit"]
    # The detail names the first sample (then joint) above the limit.
    over = qd[0].abs() > torch.as_tensor(env.qd_max) + env.tolerance
    t, j = map(int, torch.nonzero(over)[0])
    assert (detail.sample, detail.joint) == (t, envelope.JOINTS[j])


def test_refused_row_does_not_spoil_the_batch(safe: envelope.SafePlanner) -> None:
    good = good_inputs(3)
    bad = refusal_cases()["arm_length_out_of_range"]
    batch = [torch.cat([g, b]) for g, b in zip(good, bad, strict=True)]
    with torch.no_grad():
        ref = safe(*good)
        got = safe(*batch)
    assert got[3].tolist()[:3] == [0, 0, 0]
    assert envelope.status_reasons(int(got[3][3])) == ["arm_length_out_of_range"]
    torch.testing.assert_close(got[0][:3], ref[0], rtol=0, atol=0)


@settings(max_examples=40, deadline=None)
@given(st.integers(-3, 14), st.floats(-1, 1), st.floats(0.2, 0.5), st.floats(-0.6, 0.6),
       st.floats(-4, 4))
def test_status_zero_means_executable(safe, index, cx, arm, dq, v0) -> None:
    index_t, ctx, arm_t, q0, qd0 = good_inputs(1)
    index_t = torch.tensor([index])
    ctx = ctx + cx * 0.2
    arm_t = torch.tensor([[arm, 0.33]], dtype=torch.float64)
    q0 = q0 + dq
    qd0 = qd0 + v0 * torch.tensor([[1.0, -0.5, 0.3, 0.8, -1.0]], dtype=torch.float64)
    with torch.no_grad():
        q, qd, n_valid, status = safe(index_t, ctx, arm_t, q0, qd0)
    if int(status[0]) != 0:
        assert torch.isnan(q).all() and int(n_valid[0]) == 0
        return
    n, tol, dt = int(n_valid[0]), 1e-9, safe.dt_s
    lo, hi = safe.q_low.flatten(), safe.q_high.flatten()
    assert (q[0, :n] >= lo).all() and (q[0, :n] <= hi).all()
    assert (qd[0, :n].abs() <= safe.qd_max.flatten()).all()
    qdd = envelope.central_acceleration(qd[0].T, dt).T
    assert (qdd[:n].abs() <= safe.qdd_max.flatten()).all()
    torch.testing.assert_close(q[0, 0], q0[0], rtol=0, atol=tol)
    torch.testing.assert_close(qd[0, 0], qd0[0], rtol=0, atol=tol)
    assert (qd[0, n - 1].abs() <= 0.01).all() and (qd[0, n:] == 0).all()
    params = dynamics.link_params_torch(arm_t[:, 0:1], arm_t[:, 1:2], 75.0)
    tau = dynamics.inverse_dynamics_torch(q, qd, qdd[None], params)
    assert (tau[0, :n].abs() <= safe.torque_max.flatten()).all()
    assert 0 <= index < len(SUBTASK_IDS)


class _Broken(torch.nn.Module):
    """The stand-in with one fault injected, so each new check is seen to fail."""

    def __init__(self, fault: str) -> None:
        super().__init__()
        self.inner, self.fault, self.dt_s = StandInPlanner(), fault, 0.01

    def forward(self, index, ctx, arm, q0, qd0):
        q, qd, n_valid = self.inner(index, ctx, arm, q0, qd0)
        q, qd = q.clone(), qd.clone()
        if self.fault == "start":  # q[0] off by 1e-6 rad on sIE
            q[:, 0, 2] += 1e-6
        elif self.fault == "end":  # still moving at the last sample (eFE 0.02 rad/s)
            qd[torch.arange(len(q)), n_valid - 1, 3] += 0.02
        elif self.fault == "held":  # a sample past n_valid moves
            qd[:, -1, 1] = 1e-3
        return q, qd, n_valid


@pytest.mark.parametrize(("fault", "reason", "joint", "where"), [
    ("start", "start_mismatch", "sIE", "first"), ("end", "not_at_rest_at_end", "eFE", "last"),
    ("held", "not_at_rest_at_end", "sFE", "final")])
def test_start_and_rest_checks_name_joint_and_sample(fault, reason, joint, where) -> None:
    broken = _Broken(fault)
    inputs = tuple(t[1:2].clone() for t in good_inputs(2))  # subtask 1-2: 113 of 120 samples
    with torch.no_grad():
        status = safe_planner(broken)(*inputs)[3]
        n = int(broken.inner(*inputs)[2][0])
    detail = envelope.decode_status(int(status[0]))
    assert detail.reasons == [reason] and detail.joint == joint
    assert detail.sample == {"first": 0, "last": n - 1, "final": 119}[where]


@pytest.mark.parametrize("kind", ["torque", "acceleration"])
def test_dynamic_limits_refuse_at_the_first_sample_over(planner, kind) -> None:
    inputs = good_inputs(1, seed=8)
    with torch.no_grad():
        q, qd, n_valid = planner(*inputs)
    n = int(n_valid[0])
    qdd = envelope.central_acceleration(qd.permute(2, 0, 1), planner.dt_s)
    if kind == "torque":
        arm = inputs[2]
        params = dynamics.link_params_torch(arm[:, 0:1], arm[:, 1:2], 75.0)
        value = dynamics.inverse_dynamics_torch(q.permute(2, 0, 1), qd.permute(2, 0, 1), qdd,
                                                params, joint_axis=0)[:, 0, :n].abs()
    else:
        value = qdd[:, 0, :n].abs()
    joint = int(value.amax(1).argmax())
    limit = np.full(5, np.inf)
    limit[joint] = float(value[joint].amax()) * 0.9
    key = "torque_nm" if kind == "torque" else "acceleration_rad_s2"
    with torch.no_grad():
        status = safe_planner(planner, make_envelope(**{key: limit}))(*inputs)[3]
    detail = envelope.decode_status(int(status[0]))
    first = int(torch.nonzero(value[joint] > limit[joint])[0])
    earlier = value[:, :first] > torch.as_tensor(limit)[:, None]
    assert not earlier.any()  # no other joint fails before it
    assert detail.reasons == [f"{kind}_over_limit"]
    assert (detail.joint, detail.sample) == (envelope.JOINTS[joint], first)


def test_envelope_torque_is_pinocchio_rnea_of_the_plan(planner) -> None:
    """The torque the graph checks is the inverse dynamics of the planned (q, qd, qdd): equal to
    Pinocchio's RNEA on the same samples to 1e-6 Nm."""
    inputs = good_inputs(2, seed=4)
    with torch.no_grad():
        q, qd, n_valid = planner(*inputs)
    qdd = envelope.central_acceleration(qd.permute(2, 0, 1), planner.dt_s)
    arm = inputs[2]
    params = dynamics.link_params_torch(arm[:, 0:1], arm[:, 1:2], 75.0)
    tau = dynamics.inverse_dynamics_torch(q.permute(2, 0, 1), qd.permute(2, 0, 1), qdd, params,
                                          joint_axis=0)
    for b in range(2):
        n = int(n_valid[b])
        ref = dynamics.inverse_dynamics_pinocchio(
            q[b, :n].numpy(), qd[b, :n].numpy(), qdd[:, b, :n].T.numpy(),
            float(arm[b, 0]), float(arm[b, 1]), 75.0)
        assert np.abs(tau[:, b, :n].T.numpy() - ref).max() <= 1e-6
        assert np.abs(ref).max() > 1.0  # gravity alone: not a vacuous comparison


def test_replan_mid_motion_is_continuous(planner) -> None:
    """A replan from the commanded state (q[k], qd[k]) of a running plan starts there: the step
    of the command at the switch is below what one grid step of either plan moves."""
    rng = np.random.default_rng(12)
    inputs = good_inputs(1, seed=6)
    with torch.no_grad():
        q, qd, n_valid = planner(*inputs)
    n, dt = int(n_valid[0]), planner.dt_s
    for k in rng.integers(1, n - 2, 8):
        state = (inputs[0], inputs[1], inputs[2], q[:, k].clone(), qd[:, k].clone())
        with torch.no_grad():
            q2, qd2, _ = planner(*state)
        assert torch.equal(q2[0, 0], q[0, k]) and torch.allclose(qd2[0, 0], qd[0, k], atol=1e-12)
        acc = (envelope.central_acceleration(qd[0].T, dt).abs().amax()
               + envelope.central_acceleration(qd2[0].T, dt).abs().amax())
        assert (q2[0, 1] - q[0, k + 1]).abs().max() <= acc * dt**2
        assert (qd2[0, 1] - qd[0, k + 1]).abs().max() <= acc * dt
        # Without the start velocity the same replan would step by qd[k] * dt at once.
        with torch.no_grad():
            q3, _, _ = planner(*state[:4], torch.zeros_like(state[4]))
        if float(qd[0, k].abs().max()) > 0.05:
            assert float((q3[0, 1] - q[0, k + 1]).abs().max()) > float(acc * dt**2)


def test_training_contexts_accepted_at_margin_zero(planner: StandInPlanner) -> None:
    env = make_envelope(workspace_margin_m=0.0, max_start_deviation_rad=0.2)
    safe0 = safe_planner(planner, env)
    ctxs = training_contexts()
    index = torch.tensor([s for s, c in enumerate(ctxs) for _ in c])
    ctx = torch.zeros(len(index), 6, dtype=torch.float64)
    ctx[:, :6] = torch.as_tensor(np.concatenate([np.pad(c, ((0, 0), (0, 6 - c.shape[1])))
                                                 for c in ctxs]))
    arm = torch.full((len(index), 2), 0.33, dtype=torch.float64)
    q0 = torch.as_tensor(np.tile(good_inputs(1)[3].numpy(), (len(index), 1)))
    with torch.no_grad():
        status = safe0(index, ctx, arm, q0, torch.zeros_like(q0))[3]
    # The training positions themselves lie on or inside their hull (to rounding).
    assert (status & envelope.STATUS_BIT["object_outside_workspace"] == 0).all()


def test_status_bits_keep_their_values_and_unreachable_is_new() -> None:
    """Existing bits keep their values (decoders in the field read them); 'unreachable' is
    4096, inside the reason bits the C++ library reads from the package metadata."""
    assert {bit: name for bit, (name, _) in envelope.STATUS.items()} == {
        1: "non_finite_input", 2: "unknown_subtask", 4: "object_outside_workspace",
        8: "context_padding_not_zero", 16: "arm_length_out_of_range",
        32: "start_far_from_trajectory_start", 64: "position_out_of_range",
        128: "velocity_over_limit", 256: "start_mismatch", 512: "not_at_rest_at_end",
        1024: "acceleration_over_limit", 2048: "torque_over_limit", 4096: "unreachable"}
    assert max(envelope.STATUS) <= envelope.REASON_MASK


class _Unreachable(StandInPlanner):
    """The stand-in with the runtime planner's reach flag: rows with a forearm shorter than
    0.34 m count as unreachable."""

    def plan_with_status(self, index, ctx, arm, q0, qd0):
        q, qd, n_valid = self(index, ctx, arm, q0, qd0)
        return q, qd, n_valid, arm[:, 1] >= 0.34


def test_unreachable_rows_are_refused_by_name_and_the_others_kept() -> None:
    inputs = list(good_inputs(11))
    inputs[2] = inputs[2].clone()
    inputs[2][:, 1] = torch.linspace(0.30, 0.38, 11, dtype=torch.float64)
    flagged = safe_planner(_Unreachable())
    with torch.no_grad():
        q, qd, n_valid, status = flagged(*inputs)
        ref = safe_planner(StandInPlanner())(*inputs)
    far = inputs[2][:, 1] < 0.34
    assert 0 < int(far.sum()) < len(far)
    for row in range(len(far)):
        if far[row]:
            detail = envelope.decode_status(int(status[row]))
            assert detail.reasons == ["unreachable"]
            assert detail.joint is None and detail.sample is None
            assert torch.isnan(q[row]).all() and torch.isnan(qd[row]).all()
            assert int(n_valid[row]) == 0
        else:
            assert int(status[row]) == int(ref[3][row]) == 0
            assert torch.equal(q[row], ref[0][row]) and torch.equal(qd[row], ref[1][row])
