"""The human motor model: closed forms, the swivel criterion, and properties of planned trials."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.cli import load_all_params
from pipeline.core import kinematics as kin
from pipeline.core import targets as tg
from pipeline.core.tasks import TASKS, palm_direction
from pipeline.simulate import motor
from pipeline.simulate import scene as sc

ROOT = Path(__file__).resolve().parents[2]
PARAMS = load_all_params(ROOT / "params.yaml")
SCENE = sc.Scene.from_params(PARAMS.protocol)
TRAIN = sc.train_positions(PARAMS.protocol, PARAMS.seed)
LIMITS = kin.intersect_ranges(PARAMS.limits.mechanical_deg.as_array_rad(),
                         PARAMS.limits.physiological_deg.as_array_rad())
ARMS = (PARAMS.subject.upper_arm_m, PARAMS.subject.forearm_m)


def _plan(task: str, pos: int, seed: int, **motor_overrides) -> motor.TrialPlan:
    row = TRAIN[(TRAIN.task == task) & (TRAIN.position_index == pos)].iloc[0]
    m = PARAMS.sim.motor.model_copy(update=motor_overrides)
    return motor.plan_trial(task, sc.wrist_targets(row, task, SCENE), SCENE.head, *ARMS, LIMITS,
                            m, 0.75, np.random.default_rng(seed))


@given(st.floats(0.0, 1.0))
def test_min_jerk_closed_form(s: float) -> None:
    h = 1e-6
    assert motor.min_jerk(np.array(s)) == pytest.approx(10 * s**3 - 15 * s**4 + 6 * s**5)
    # symmetric about the midpoint, and the C2 bump vanishes with its slope at the ends
    assert motor.min_jerk(np.array(1 - s)) == pytest.approx(1 - motor.min_jerk(np.array(s)))
    assert motor.bump(np.array(s)) == pytest.approx(64 * s**3 * (1 - s) ** 3)
    for f in (motor.min_jerk, motor.bump):
        for end in (0.0, 1.0):
            assert (f(np.array(end + h)) - f(np.array(end - h))) / (2 * h) == pytest.approx(
                0.0, abs=1e-5)


def test_fitts_duration_grows_with_distance() -> None:
    m = PARAMS.sim.motor
    d = np.array([0.0, 0.1, 0.2, 0.4])
    t = motor.fitts_duration(d, m)
    assert t[0] == pytest.approx(m.fitts_a_s)
    assert np.all(np.diff(t) > 0)
    assert t[2] == pytest.approx(m.fitts_a_s + m.fitts_b_s * np.log2(1 + 0.2 / m.target_width_m))


@settings(max_examples=25, deadline=None)
@given(st.floats(0.42, 0.52), st.floats(-0.5, 0.25), st.sampled_from(["left", "down"]))
def test_best_swivel_maximises_directional_manipulability(d, az, palm) -> None:
    wrist = sc.fan_point(np.array([d]), np.array([az]), -0.25)
    gamma = motor.best_swivel(wrist, palm_direction(palm), SCENE.head, *ARMS, LIMITS, 181)
    dense = np.linspace(-np.pi, np.pi, 2001)
    q = kin.inverse_kinematics_swivel(np.broadcast_to(wrist, (2001, 3)), dense, *ARMS)
    q[:, 4] = kin.wps_for_palm(q, palm_direction(palm))
    h = motor.directional_manipulability(q, *ARMS, SCENE.head - wrist)
    h_best = np.max(np.where(kin.within_limits(q, LIMITS), h, -np.inf))
    q_g = kin.inverse_kinematics_swivel(wrist, gamma, *ARMS)
    q_g[:, 4] = kin.wps_for_palm(q_g, palm_direction(palm))
    assert kin.within_limits(q_g, LIMITS).all()
    h_g = motor.directional_manipulability(q_g, *ARMS, SCENE.head - wrist)[0]
    assert h_g >= h_best - 0.01 * abs(h_best)  # the grid is coarser than the dense check


def test_directional_manipulability_is_the_ellipsoid_extent() -> None:
    q = np.deg2rad([-30.0, -40.0, -10.0, 80.0, 0.0])
    u = np.array([0.0, 0.6, 0.8])
    jp = kin.geometric_jacobian(q, *ARMS)[:3, :4]
    # extent along u = max over unit joint speeds of u . J qdot, attained at qdot = J^T u / |J^T u|
    qdot = jp.T @ u / np.linalg.norm(jp.T @ u)
    assert motor.directional_manipulability(q, *ARMS, u) == pytest.approx(u @ jp @ qdot)


@pytest.mark.parametrize("task", ["drink", "pour", "shap"])
def test_one_bell_shaped_speed_peak_per_subtask(task: str) -> None:
    plan = _plan(task, 7, 0)
    for m in plan.movements:
        t = np.linspace(m.start, m.end, 401)
        _, w = plan.evaluate(t)
        speed = np.linalg.norm(np.gradient(w, t, axis=0), axis=1)
        peaks = np.flatnonzero((speed[1:-1] > speed[:-2]) & (speed[1:-1] >= speed[2:])
                               & (speed[1:-1] > 0.1 * speed.max()))
        assert len(peaks) == 1, f"{m.subtask}: {len(peaks)} speed peaks"
        assert 0.3 < (t[peaks[0] + 1] - m.start) / m.duration < 0.7
        assert speed[0] < 0.01 * speed.max() and speed[-1] < 0.01 * speed.max()


@pytest.mark.parametrize("task", ["drink", "pour", "shap"])
def test_trials_stay_inside_the_ranges_and_are_c2(task: str) -> None:
    for pos in (0, 5, len(TRAIN[TRAIN.task == task]) - 1):
        plan = _plan(task, pos, pos)
        t = np.arange(0.0, plan.duration, 1e-3)
        q, _ = plan.evaluate(t)
        kin.check_limits(q, LIMITS, f"{task} p{pos}")
        acc = np.diff(q, 2, axis=0) / 1e-6
        jump = np.abs(np.diff(acc, axis=0)).max()
        # C2: the acceleration change over a step shrinks with the step (a discontinuity would
        # not), and the jerk stays that of a human reach (< 1000 rad/s^3).
        fine = np.arange(0.0, plan.duration, 1e-4)
        qf, _ = plan.evaluate(fine)
        jump_fine = np.abs(np.diff(np.diff(qf, 2, axis=0) / 1e-8, axis=0)).max()
        assert jump_fine < 0.2 * jump + 1e-3, (jump, jump_fine)
        assert jump / 1e-3 < 1000.0, f"jerk {jump / 1e-3:.0f} rad/s^3"
        # still at rest at both ends, long enough to calibrate the IMUs
        still = t < PARAMS.sim.motor.still_s
        assert np.ptp(q[still], axis=0).max() < 1e-9
        assert np.ptp(q[t > plan.duration - PARAMS.sim.motor.still_s], axis=0).max() < 1e-9


def _ends(plan: motor.TrialPlan) -> tuple[np.ndarray, np.ndarray]:
    q, _ = plan.evaluate(np.array([m.end for m in plan.movements]))
    return q, kin.forward_kinematics(q, *ARMS).hand


def _right_and_left(task: str) -> tuple[int, int]:
    """A training position on the right of the fan and one on the far left (first object)."""
    rows = TRAIN[TRAIN.task == task]
    obj = TASKS[task].objects[0]
    return int(rows.loc[rows[f"{obj}_y"].idxmin(), "position_index"]), \
        int(rows.loc[rows[f"{obj}_y"].idxmax(), "position_index"])


def test_hand_orientation_matches_the_task_at_the_targets() -> None:
    motor_params = PARAMS.sim.motor
    tol = np.deg2rad(motor_params.orientation_tolerance_deg + 2 * motor_params.swivel_sd_deg)
    right, left = _right_and_left("drink")
    for pos in (right, left):
        plan = _plan("drink", pos, 1)
        q, hand = _ends(plan)
        subs = TASKS["drink"].subtasks
        wrist = np.array([m.p_b for m in plan.movements])
        for k, sub in enumerate(subs):
            if sub.orientation == "rest":  # palm down on the table (eq. 24)
                assert q[k, 4] == pytest.approx(kin.wps_for_palm(q[k], kin.PALM_DOWN))
                continue
            # wPS turns the palm normal as close to +y as the forearm allows (eqs 24-25) ...
            assert q[k, 4] == pytest.approx(kin.wps_for_axis(q[k], "palm", tg.LEFT)), sub.id
            # ... and the swivel angle makes that close to the best any posture inside the
            # ranges allows (the sweep), within the tolerance and the repetition's offset.
            best = tg.orientation_sweep(wrist[k:k + 1], "palm", tg.LEFT, *ARMS, LIMITS,
                                        360).best()[0][0]
            err = tg.axis_angle(hand[k], "palm", tg.LEFT)
            assert err <= max(best, 0.0) + tol, (pos, sub.id, np.rad2deg([err, best]))
    right, _ = _right_and_left("shap")
    q, hand = _ends(_plan("shap", right, 2))
    for k in (0, 1):  # 3-1, 3-2: thumb side to +y (eq. 30), palm down-ish
        assert tg.axis_angle(hand[k], "thumb", tg.LEFT) <= tol
        assert hand[k, :, 0] @ tg.DOWN > np.cos(np.deg2rad(35.0))
    pour = _plan("pour", 5, 2)
    m22 = next(m for m in pour.movements if m.subtask == "2-2")
    q_a, _ = pour.evaluate(np.array([m22.end]))
    untilted = kin.wps_for_axis(q_a, "palm", tg.LEFT)
    assert untilted - q_a[0, 4] == pytest.approx(0.75)  # pronated by the pour tilt


def test_demonstrator_meets_the_thresholds_where_they_can_be_met() -> None:
    """One repetition at every training position, scored with the evaluation's literal indices
    (eqs 27, 29, 30, 32) against the wrist targets: >= 95 % per scored subtask meet eq. 36's
    position and orientation thresholds at the positions where the feasibility sweep says a
    posture inside the ranges can; elsewhere the demonstrator comes as close as the sweep."""
    from pipeline.evaluate import indices as mt

    thr = np.pi / 12
    motor_params = PARAMS.sim.motor
    tol = np.deg2rad(motor_params.orientation_tolerance_deg + 2 * motor_params.swivel_sd_deg)
    results: dict[str, list[tuple[bool, bool, float, float]]] = {}
    for task in TASKS:
        for _, row in TRAIN[TRAIN.task == task].iterrows():
            pos = int(row.position_index)
            targets = sc.wrist_targets(row, task, SCENE)
            plan = _plan(task, pos, 100 + pos)
            q, hand = _ends(plan)
            wrist = kin.forward_kinematics(q, *ARMS).wrist
            for k, sub in enumerate(TASKS[task].subtasks):
                if not sub.scored:
                    continue
                pos_err = np.linalg.norm(wrist[k] - targets[sub.target])
                if sub.orientation == "pour":
                    ok = abs(float(mt.pour_tilt(hand[k]))) <= np.pi / 3
                    results.setdefault(sub.id, []).append((True, ok, 0.0, 0.0))
                    continue
                axis = "palm" if sub.orientation == "palm_left" else "thumb"
                err = float(mt.eq29_alpha(hand[k]) if axis == "palm" else mt.eq30_alpha(hand[k]))
                best = float(tg.orientation_sweep(targets[sub.target][None], axis, tg.LEFT, *ARMS,
                                                  LIMITS, 360).best()[0][0])
                ok = err <= thr and pos_err <= 0.015
                results.setdefault(sub.id, []).append((best <= thr, ok, err, best))
    for sid, rows in results.items():
        feasible = np.array([r[0] for r in rows])
        ok = np.array([r[1] for r in rows])
        assert feasible.any(), sid
        assert ok[feasible].mean() >= 0.95, (sid, ok[feasible].mean(), feasible.sum())
        err, best = np.array([r[2] for r in rows]), np.array([r[3] for r in rows])
        assert np.all(err[~feasible] <= best[~feasible] + tol), sid


def test_durations_and_swivel_vary_with_target() -> None:
    durations, gammas, dists = [], [], []
    for pos in range(0, 41, 4):
        plan = _plan("drink", pos, 0, duration_cv=0.0, swivel_sd_deg=0.0, endpoint_sd_m=0.0)
        m = plan.movements[0]
        durations.append(m.duration)
        gammas.append(m.gamma_b)
        dists.append(np.linalg.norm(m.p_b - m.p_a))
    np.testing.assert_allclose(durations, motor.fitts_duration(np.array(dists), PARAMS.sim.motor))
    order = np.argsort(dists)
    assert np.all(np.diff(np.array(durations)[order]) > 0)  # longer reaches take longer
    assert np.ptp(np.rad2deg(gammas)) > 5.0


def test_repetitions_differ_but_stay_close() -> None:
    plans = [_plan("shap", 12, seed) for seed in range(5)]
    grid = np.linspace(0, 1, 200)
    trajs = []
    for p in plans:
        first, last = p.movements[0].start, p.movements[-1].end
        q, _ = p.evaluate(first + grid * (last - first))  # time-normalised
        trajs.append(q)
    trajs = np.array(trajs)
    rms = np.sqrt(np.mean((trajs - trajs.mean(0)) ** 2, axis=(0, 1)))
    assert np.all(rms > np.deg2rad(0.2)), np.rad2deg(rms)
    assert np.all(rms < np.deg2rad(10.0)), np.rad2deg(rms)
    assert len({round(p.duration, 6) for p in plans}) == 5


def test_infeasible_plan_fails_loudly() -> None:
    tight = LIMITS.copy()
    tight[3] = [0.0, np.deg2rad(60.0)]  # an elbow that cannot flex enough for the mouth
    row = TRAIN[TRAIN.task == "drink"].iloc[0]
    with pytest.raises((motor.MotorModelError, kin.JointLimitError)):
        plan = motor.plan_trial("drink", sc.wrist_targets(row, "drink", SCENE), SCENE.head,
                                *ARMS, tight, PARAMS.sim.motor, 0.7, np.random.default_rng(0))
        motor.check_plan(plan, tight, "tight")
