"""The swivel-search adaptation: convergence where a posture exists, refusal where none does,
nearest-posture choice, the range guard, traceability."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.cli import load_all_params
from pipeline.core import kinematics as k
from pipeline.planner.adaptation import (
    ORIENTATION_SLACK_RAD,
    palm_wps,
    range_scale,
    reach_status,
    swivel_search,
)

ROOT = Path(__file__).resolve().parents[2]
MECH = load_all_params(ROOT / "params.yaml").limits.mechanical_deg.as_array_rad()
F64 = torch.float64
TOL_M = 0.010  # the paper's acceptable adaptation error (2.3.2.3)


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=float))


def _search(q_ref, target, arms, palm=(0.0, 1.0, 0.0), fix=1.0, limits=MECH, **kw):
    n = len(target)
    q4 = swivel_search(_t(q_ref), _t(target), _t(arms), _t(limits), _t(np.tile(palm, (n, 1))),
                       torch.full((n,), fix, dtype=F64), **kw)
    return q4.numpy()


def _wrist_error(q4: np.ndarray, target: np.ndarray, arms: np.ndarray) -> np.ndarray:
    q = np.concatenate([q4, np.zeros((len(q4), 1))], 1)
    return np.linalg.norm(k.wrist_position(q, arms[:, 0], arms[:, 1]) - target, axis=1)


# sFE is drawn from [-90 deg + 1e-4 rad, 0]: exactly at -90 deg the upper arm lies on the sAA axis,
# the swivel chart is singular and a target reachable *only* there (a measure-zero set on the
# range's edge) may be refused; 1e-4 rad (0.006 deg) from it the search still has to succeed.
_LOW = MECH[:, 0] + np.array([0.0, 1e-4, 0.0, 0.0, 0.0])
_edge_or_inside = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
posture = st.tuples(*[_edge_or_inside] * 5).map(
    lambda u: _LOW + np.asarray(u) * (MECH[:, 1] - _LOW))
arm = st.tuples(st.floats(0.28, 0.40), st.floats(0.25, 0.40)).map(np.array)


@settings(max_examples=300, deadline=None)
@given(posture, posture, arm, st.sampled_from([(0.0, 1.0, 0.0), (0.0, 0.0, -1.0)]))
def test_search_reaches_every_target_an_in_range_posture_reaches(q_true, q_ref, arm_m, palm):
    """Random arm × target pairs made reachable by construction (the wrist of an in-range
    posture, often with joints on their range edges), searched from an unrelated reference
    posture: the result is inside the ranges and on the target within 10 mm."""
    target = k.wrist_position(q_true, arm_m[0], arm_m[1])[None]
    arms = arm_m[None]
    q4 = _search(q_ref[None], target, arms, palm=palm)
    assert k.within_limits(np.concatenate([q4, [[0.0]]], 1), MECH, tol=1e-12).all()
    assert _wrist_error(q4, target, arms)[0] < TOL_M
    goals = torch.cat([_t(q4), torch.zeros(1, 1, dtype=F64)], 1)
    _, ok = reach_status(goals, _t(target), _t(arms), _t(MECH), TOL_M, torch.ones(1, dtype=F64))
    assert bool(ok[0])


def test_search_is_exact_on_a_batch_and_keeps_the_learnt_posture_when_it_reaches() -> None:
    rng = np.random.default_rng(0)
    n = 2000
    q_true = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    arms = rng.uniform([0.28, 0.25], [0.40, 0.40], (n, 2))
    target = k.wrist_position(q_true, arms[:, 0], arms[:, 1])
    q4 = _search(rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5)), target, arms)
    err = _wrist_error(q4, target, arms)
    assert err.max() < 1e-3  # 1 mm: generic cases are solved to the final step (~µm)
    assert np.median(err) < 1e-9
    # The reference posture itself reaches the target inside the ranges: nothing to change
    # (without the palm preference, which may move the swivel to bring the palm's wPS inside
    # its range). Near a straight arm sIE turns fast with the swivel: compare the squared
    # distance, as the search does.
    same = _search(q_true, target, arms, fix=0.0)
    moved = ((same[:, :3] - q_true[:, :3]) ** 2).sum(1)
    # (the final step, 0.002 deg of swivel, leaves ~1e-8 rad²)
    assert np.mean(moved < 1e-6) >= 0.99 and moved.max() < 1e-3


def test_search_picks_the_in_range_posture_nearest_the_reference() -> None:
    """Against a dense numpy sweep (3600 swivel angles): no in-range posture on the target is
    nearer the reference in (sAA, sFE, sIE) than the search's, beyond the sweep's resolution."""
    rng = np.random.default_rng(1)
    n = 300
    q_true = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    q_ref = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    arms = rng.uniform([0.28, 0.25], [0.40, 0.40], (n, 2))
    target = k.wrist_position(q_true, arms[:, 0], arms[:, 1])
    q4 = _search(q_ref, target, arms, fix=0.0)  # no palm term: distance is the only preference
    gamma = np.linspace(-np.pi, np.pi, 3600, endpoint=False)
    dense = k.swivel_postures(target[:, None], gamma[None], arms[:, :1], arms[:, 1:])
    inside = k.limit_violation(dense[..., :3], MECH[:3]) == 0.0
    dist = np.where(inside, ((dense[..., :3] - q_ref[:, None, :3]) ** 2).sum(-1), np.inf)
    best = dist.min(1)
    got = ((q4[:, :3] - q_ref[:, :3]) ** 2).sum(-1)
    assert np.isfinite(best).all()
    # The search is at least as near as the 0.1 deg sweep almost everywhere; where a joint
    # turns fast with the swivel (a near-straight arm) the two can differ by a few 1e-4 rad².
    assert np.mean(got <= best + 1e-9) >= 0.98
    assert np.all(got <= best + 1e-3), np.max(got - best)


@pytest.mark.parametrize(
    ("target", "why"),
    [
        ([0.0, 0.0, -0.64], "1 cm beyond d3 + d5 = 0.63 m"),
        ([0.6, 0.4, 0.2], "0.75 m away"),
        ([0.20, 0.0, -0.15], "0.25 m away: eFE would need more than 120 deg"),
        ([-0.63 * np.sin(0.5), 0.0, -0.63 * np.cos(0.5)], "straight arm behind the trunk "
                                                          "(sFE > 0)"),
        ([0.0, 0.63, 0.0], "straight arm to the left (sAA > 0)"),
    ],
)
def test_unreachable_targets_are_refused_inside_the_ranges(target, why) -> None:
    arms = np.array([[0.33, 0.30]])
    target = np.array([target])
    assert not k.reachable_in_limits(target, 0.33, 0.30, MECH)[0], why
    q4 = _search(np.zeros((1, 5)), target, arms)
    goals = torch.cat([_t(q4), torch.zeros(1, 1, dtype=F64)], 1)
    assert k.within_limits(goals.numpy(), MECH, tol=1e-12).all(), why  # never out of range
    err, ok = reach_status(goals, _t(target), _t(arms), _t(MECH), TOL_M,
                           torch.ones(1, dtype=F64))
    assert not bool(ok[0]) and float(err[0]) > TOL_M, why


def test_reachable_zero_posture_wrist_and_rest_rows() -> None:
    arms = np.array([[0.33, 0.30]])
    target = np.array([[0.0, 0.0, -0.63]])  # the zero posture's wrist: all joints on an edge
    q4 = _search(-0.3 * np.ones((1, 5)), target, arms)
    assert _wrist_error(q4, target, arms)[0] < 1e-6
    goals = torch.cat([_t(q4), torch.zeros(1, 1, dtype=F64)], 1)
    _, ok = reach_status(goals, _t(target), _t(arms), _t(MECH), TOL_M, torch.ones(1, dtype=F64))
    assert bool(ok[0])
    # A rest row (joint target) is judged by the ranges only, wherever its wrist is.
    far = _t([[1.0, 1.0, 1.0]])
    _, ok = reach_status(goals, far, _t(arms), _t(MECH), TOL_M, torch.zeros(1, dtype=F64))
    assert bool(ok[0])
    outside = goals.clone()
    outside[0, 1] = 0.1  # sFE in extension
    _, ok = reach_status(outside, far, _t(arms), _t(MECH), TOL_M, torch.zeros(1, dtype=F64))
    assert not bool(ok[0])


def test_palm_term_keeps_the_palm_wps_inside_its_range_where_a_swivel_allows() -> None:
    rng = np.random.default_rng(2)
    n = 400
    q_true = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    arms = rng.uniform([0.28, 0.25], [0.40, 0.40], (n, 2))
    target = k.wrist_position(q_true, arms[:, 0], arms[:, 1])
    palm = np.array([0.0, 0.0, -1.0])
    q4 = _search(q_true, target, arms, palm=palm)
    wps = k.wps_for_palm(q4, palm)
    gamma = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    dense = k.swivel_postures(target[:, None], gamma[None], arms[:, :1], arms[:, 1:])
    nesm_ok = k.limit_violation(dense[..., :3], MECH[:3]) == 0.0
    wps_ok = k.limit_violation(k.wps_for_palm(dense, palm)[..., None], MECH[4:5]) == 0.0
    possible = (nesm_ok & wps_ok).any(1)
    assert possible.mean() > 0.5
    inside = (wps >= MECH[4, 0] - 1e-9) & (wps <= MECH[4, 1] + 1e-9)
    assert inside[possible].all()


def test_palm_wps_is_eqs_24_25() -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(-2.0, 2.0, (64, 4))
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(palm_wps(_t(q), _t(d)).numpy(), k.wps_for_palm(q, d), atol=1e-12)


def test_palm_wps_of_the_thumb_side_is_eq_30s_construction() -> None:
    """palm_axis 1 turns the thumb side y_H onto the direction (`core.targets`' thumb_left
    subtasks 3-1, 3-2), as `kinematics.wps_phase` and `adaptation.palm_correction` do; per row."""
    rng = np.random.default_rng(5)
    q = rng.uniform(-2.0, 2.0, (64, 4))
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    axis = (np.arange(64) % 2).astype(float)
    got = palm_wps(_t(q), _t(d), _t(axis)).numpy()
    want = np.where(axis == 1, k.wps_phase(q, "thumb", d)[0], k.wps_phase(q, "palm", d)[0])
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(palm_wps(_t(q), _t(d), torch.zeros(64, dtype=F64)).numpy(),
                               k.wps_for_palm(q, d), atol=1e-12)


def _axis_error(q4: np.ndarray, axis: str, direction: np.ndarray) -> np.ndarray:
    """The angle between hand `axis` and `direction` with the best wPS clipped into its range:
    d · axis(q5) = R cos(q5 − q5*) (`kinematics.wps_phase`)."""
    best, reach = k.wps_phase(q4, axis, direction)
    clipped = np.clip(best, MECH[4, 0], MECH[4, 1])
    return np.arccos(np.clip(reach * np.cos(clipped - best), -1.0, 1.0))


@pytest.mark.parametrize("axis", ["thumb", "palm"])
def test_the_search_gets_the_hand_axis_as_close_as_any_in_range_swivel(axis: str) -> None:
    """The search scores the constrained hand axis it is given (the thumb side to +y_B for
    3-1, 3-2; the palm normal for the others), with what the wPS range cuts off and what no wPS
    can turn: its remaining error is within `ORIENTATION_SLACK_RAD` of the best of a dense
    in-range swivel grid (or below the slack), and a different axis is a different constraint."""
    rng = np.random.default_rng(8)
    n = 400
    q_true = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    arms = rng.uniform([0.28, 0.25], [0.40, 0.40], (n, 2))
    target = k.wrist_position(q_true, arms[:, 0], arms[:, 1])
    left = np.array([0.0, 1.0, 0.0])
    flag = torch.full((n,), float(axis == "thumb"), dtype=F64)
    q4 = swivel_search(_t(q_true), _t(target), _t(arms), _t(MECH), _t(np.tile(left, (n, 1))),
                       torch.ones(n, dtype=F64), palm_axis=flag).numpy()
    got = _axis_error(q4, axis, left)
    gamma = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    dense = k.swivel_postures(target[:, None], gamma[None], arms[:, :1], arms[:, 1:])
    nesm_ok = k.limit_violation(dense[..., :3], MECH[:3]) == 0.0
    possible = nesm_ok.any(1)
    assert possible.mean() > 0.5
    best = np.where(nesm_ok, _axis_error(dense, axis, left), np.inf).min(1)
    slack = ORIENTATION_SLACK_RAD
    ok = got <= np.maximum(best, slack) + np.deg2rad(0.5)  # the dense grid's 0.5° steps
    assert ok[possible].all()
    assert (k.limit_violation(q4[..., :3], MECH[:3])[possible] == 0.0).all()
    assert (best[possible] > slack).mean() > 0.05  # rows where the axis really constrains
    q_other = swivel_search(_t(q_true), _t(target), _t(arms), _t(MECH),
                            _t(np.tile(left, (n, 1))), torch.ones(n, dtype=F64),
                            palm_axis=1.0 - flag).numpy()
    assert not (_axis_error(q_other, axis, left)
                <= np.maximum(best, slack) + np.deg2rad(0.5))[possible].all()


def test_range_scale_joint_major_equals_row_major() -> None:
    rng = np.random.default_rng(9)
    base = _t(rng.uniform(-0.5, 0.5, (7, 5, 40)))
    forcing = _t(rng.normal(0.0, 1.0, (7, 5, 40)) * rng.choice([0.05, 1.0], (7, 5, 1)))
    lim = _t(np.tile([[-1.0, 1.0]], (5, 1)))
    row = range_scale(base, forcing, lim)
    joint = range_scale(base.transpose(0, 1), forcing.transpose(0, 1), lim, joint_axis=0)
    torch.testing.assert_close(joint, row.T, rtol=0, atol=0)
    assert bool((row < 1).any()) and bool((row == 1).any())


def test_unbounded_search_is_the_swivel_nearest_the_reference() -> None:
    """Without ranges the search returns the posture on the target at the reference's swivel
    (the nearest one), so a reference already on the target comes back unchanged."""
    rng = np.random.default_rng(4)
    q = rng.uniform(MECH[:, 0], MECH[:, 1], (50, 5))
    arms = np.tile([0.33, 0.30], (50, 1))
    target = k.wrist_position(q, 0.33, 0.30)
    free = np.tile([[-np.inf, np.inf]], (5, 1))
    q4 = _search(q, target, arms, limits=free, fix=0.0)
    np.testing.assert_allclose(q4, q[:, :4], atol=5e-4)  # the final swivel step: 3.5e-5 rad


# --- the range guard ---------------------------------------------------------------------


def test_range_scale_hand_case() -> None:
    t = np.linspace(0.0, 1.0, 101)
    base = np.full((1, 101, 5), 0.5)
    forcing = np.zeros((1, 101, 5))
    forcing[0, :, 0] = np.sin(np.pi * t)  # a bump of 1 rad on joint 0: peak 1.5 rad
    forcing[0, :, 1] = -np.sin(np.pi * t)  # and a dip on joint 1: low 0.0 rad
    limits = np.tile([[0.0, 1.0]], (5, 1))
    def scale(b, f, lim):  # the (B, 5, T) layout of the rollout
        return range_scale(_t(b).transpose(1, 2), _t(f).transpose(1, 2), _t(lim)).numpy()[0]

    lam = scale(base, forcing, limits)
    # joint 0: 0.5 + λ ≤ 1 → λ = 0.5; joint 1: 0.5 − λ ≥ 0 → λ = 0.5 ... exactly the edge
    np.testing.assert_allclose(lam, [0.5, 0.5, 1.0, 1.0, 1.0], atol=1e-12)
    limits[1] = [-1.0, 1.0]  # room below: joint 1 keeps its whole shape
    lam = scale(base, forcing, limits)
    np.testing.assert_allclose(lam, [0.5, 1.0, 1.0, 1.0, 1.0], atol=1e-12)
    # a base already outside cannot be rescued: λ = 0 (the envelope refuses such a plan)
    base[0, 50, 2] = 1.2
    forcing[0, :, 2] = 0.1
    assert scale(base, forcing, limits)[2] == 0.0


# --- traceability --------------------------------------------------------------------------


class _Search(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("limits", _t(MECH))

    def forward(self, q_ref, target, arms, palm, fix):
        q4 = swivel_search(q_ref, target, arms, self.limits, palm, fix)
        goals = torch.cat([q4, q_ref[:, 4:]], 1)
        return q4, reach_status(goals, target, arms, self.limits, TOL_M, torch.ones_like(fix))[1]


def test_search_exports_with_torch_export_and_matches_eager() -> None:
    rng = np.random.default_rng(6)
    n = 8
    q = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    arms = rng.uniform([0.28, 0.25], [0.40, 0.40], (n, 2))
    target = k.wrist_position(q, arms[:, 0], arms[:, 1])
    target[-1] = [0.0, 0.0, -0.9]  # one unreachable row
    args = (_t(rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))), _t(target), _t(arms),
            _t(np.tile([0.0, 1.0, 0.0], (n, 1))), torch.ones(n, dtype=F64))
    module = _Search()
    eager = module(*args)
    batch = torch.export.Dim("batch", min=1, max=1024)
    exported = torch.export.export(module, args, dynamic_shapes=({0: batch},) * 5)
    for rows in (slice(None), slice(0, 1), slice(2, 7)):
        out = exported.module()(*(a[rows] for a in args))
        torch.testing.assert_close(out[0], eager[0][rows], rtol=0, atol=1e-12)
        assert torch.equal(out[1], eager[1][rows])
    assert bool(eager[1][:-1].all()) and not bool(eager[1][-1])


def test_a_later_loop_refines_around_the_first_and_keeps_its_reach() -> None:
    """The planner's second loop (``sweep=False``: refinement around the current swivel only)
    started from the first loop's result stays on the target, inside the ranges, and within a
    refinement step of it (it may only polish a posture the first loop left on a range edge)."""
    rng = np.random.default_rng(7)
    n = 1000
    q_true = rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5))
    arms = rng.uniform([0.28, 0.25], [0.40, 0.40], (n, 2))
    target = k.wrist_position(q_true, arms[:, 0], arms[:, 1])
    first = _search(rng.uniform(MECH[:, 0], MECH[:, 1], (n, 5)), target, arms)
    again = _search(np.concatenate([first, np.zeros((n, 1))], 1), target, arms, sweep=False)
    assert np.abs(again - first).max() < 2e-3
    assert np.median(np.abs(again - first).max(1)) < 1e-9
    assert _wrist_error(again, target, arms).max() < 1e-3
    assert k.within_limits(np.concatenate([again, np.zeros((n, 1))], 1), MECH, tol=1e-12).all()
