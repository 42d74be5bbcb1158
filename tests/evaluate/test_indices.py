"""Performance indices (paper 2.6.2): eqs 27-36 against closed forms, and the statistics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.cli import load_all_params
from pipeline.core import kinematics as kin
from pipeline.core import targets as tg
from pipeline.evaluate import indices as m
from tests.helpers.repo import ROOT

LIMITS = load_all_params(ROOT / "params.yaml").limits
PHYS = LIMITS.physiological_deg.as_array_rad()
MECH = LIMITS.mechanical_deg.as_array_rad()
# Forearm pointing forward (x_B), upper arm hanging: sFE = 0, eFE = 90 deg.
FOREARM_FORWARD = np.array([0.0, 0.0, 0.0, np.pi / 2, 0.0])


def test_position_error_eq27_is_half_the_distance():
    half, dist = m.position_error(np.array([[0.3, 0.0, 0.0]]), np.array([[0.3, 0.03, 0.04]]))
    np.testing.assert_allclose(dist, 0.05)
    np.testing.assert_allclose(half, 0.025)


def _hand(q):
    return kin.forward_kinematics(np.asarray(q, float), 0.3, 0.3).hand


def test_eq29_alpha_hand_computed():
    """Eq. 29: alpha_1 = acos(X_ee . Y_0 / |X_ee||Y_0|) with X_ee the palm normal."""
    # Forearm forward, wPS = 0: palm normal +y (contracts.md): alpha_1 = 0.
    assert m.eq29_alpha(_hand(FOREARM_FORWARD)) == pytest.approx(0.0, abs=1e-12)
    # Pronated by 30 deg about the (forward) forearm: the palm normal leaves +y by 30 deg.
    q = FOREARM_FORWARD.copy()
    q[4] = -np.deg2rad(30.0)
    assert m.eq29_alpha(_hand(q)) == pytest.approx(np.deg2rad(30.0), abs=1e-12)
    # sIE swings the level forearm by -20 deg in azimuth; wPS cannot bring the palm normal
    # (orthogonal to the forearm) closer to +y than 20 deg.
    q = np.array([0.0, 0.0, np.deg2rad(-20.0), np.pi / 2, 0.0])
    q[4] = kin.wps_for_palm(q, kin.PALM_LEFT)
    assert m.eq29_alpha(_hand(q)) == pytest.approx(np.deg2rad(20.0), abs=1e-9)


def test_eq30_alpha_hand_computed():
    """Eq. 30: alpha_2 = acos(Z_ee . Y_0) with Z_ee the thumb side: 0 palm down, forearm
    forward; 90 deg with the palm left (thumb up)."""
    pronated = FOREARM_FORWARD.copy()
    pronated[4] = -np.pi / 2
    assert m.eq30_alpha(_hand(pronated)) == pytest.approx(0.0, abs=1e-12)
    assert m.palm_down_error(_hand(pronated)) == pytest.approx(0.0, abs=1e-12)
    assert m.eq30_alpha(_hand(FOREARM_FORWARD)) == pytest.approx(np.pi / 2)
    # Palm down with the forearm at 25 deg azimuth: the thumb side is 25 deg off +y while the
    # palm is still exactly down (the two readings differ).
    q = np.array([0.0, 0.0, np.deg2rad(25.0), np.pi / 2, 0.0])
    q[4] = kin.wps_for_palm(q, kin.PALM_DOWN)
    assert m.palm_down_error(_hand(q)) == pytest.approx(0.0, abs=1e-9)
    assert m.eq30_alpha(_hand(q)) == pytest.approx(np.deg2rad(25.0), abs=1e-9)
    # The distal-axis reading of Z_ee: the forearm points forward, 90 deg from +y.
    assert m.forearm_axis_error(_hand(pronated)) == pytest.approx(np.pi / 2)


@settings(max_examples=30, deadline=None)
@given(pronation=st.floats(0.0, np.pi / 2))
def test_pour_tilt_eq34_is_the_complement_of_the_pronation(pronation):
    q = FOREARM_FORWARD.copy()
    q[4] = -pronation
    hand = kin.forward_kinematics(q, 0.3, 0.3).hand
    assert m.pour_tilt(hand) == pytest.approx(np.pi / 2 - pronation, abs=1e-7)


def test_bottle_tip_eq33_and_the_two_readings_of_eq31():
    hand = kin.forward_kinematics(FOREARM_FORWARD, 0.3, 0.3)
    # Palm left, forearm forward: y_H (thumb side) points up, so the tip is above the wrist.
    tip = m.bottle_tip(hand.wrist, hand.hand, np.array([0.0, 0.15, 0.0]))
    np.testing.assert_allclose(tip, hand.wrist + [0.0, 0.0, 0.15], atol=1e-12)
    glass = tip + [0.03, 0.04, -0.3]
    half, dist = m.pour_position_error(tip, glass)  # horizontal: height ignored
    assert dist == pytest.approx(0.05)
    assert half == pytest.approx(0.025)
    # Printed x-z: the lateral 0.04 is ignored, the height above the rim counts.
    rim = glass + [0.0, 0.0, 0.28]
    assert m.pour_position_error_xz(tip, rim) == pytest.approx(np.hypot(0.03, 0.02))


def test_phjl_closed_forms():
    mid = PHYS.mean(axis=1)
    assert m.phjl(mid, PHYS)[0] == pytest.approx(0.0)
    at_limit = mid.copy()
    at_limit[3] = PHYS[3, 1]
    ph_max, ph_euc = m.phjl(at_limit, PHYS)
    assert ph_max == pytest.approx(1.0)
    assert ph_euc == pytest.approx(1.0)
    corner = PHYS[:, 1]
    ph_max, ph_euc = m.phjl(corner, PHYS)
    assert ph_max == pytest.approx(1.0)
    assert ph_euc == pytest.approx(np.sqrt(5.0))  # every joint at its limit


@settings(max_examples=60, deadline=None)
@given(q=st.lists(st.floats(-3.0, 3.0), min_size=5, max_size=5))
def test_phjl_max_norm_at_most_one_iff_within_the_ranges(q):
    q = np.array(q)
    ph_max, ph_euc = m.phjl(q, PHYS)
    assert (ph_max <= 1.0 + 1e-12) == bool(kin.within_limits(q, PHYS, tol=1e-12))
    assert ph_euc >= ph_max - 1e-12


def _scores(pos_mm, ori, phjl, tilt=None, **extra):
    n = len(pos_mm)
    sc = {"position_err_mm": np.asarray(pos_mm, float),
          "position_err_eq27_mm": 0.5 * np.asarray(pos_mm, float),
          "orientation_err_rad": np.asarray(ori, float), "phjl": np.asarray(phjl, float),
          "phjl_euclid": np.asarray(phjl, float),
          "pour_tilt_rad": np.full(n, np.nan) if tilt is None else np.asarray(tilt, float)}
    sc.update({k: np.asarray(v, float) for k, v in extra.items()})
    return sc


def test_task_success_eq36_conditions():
    th = m.SuccessThresholds()
    ok, bad_pos, bad_ori, bad_ph = 0, 1, 2, 3
    pos = [5.0, 16.0, 5.0, 5.0]
    ori = [0.1, 0.1, 0.3, 0.1]
    scores = {
        "3-1": _scores(pos, ori, [0.5, 0.5, 0.5, 0.5]),
        "3-2": _scores([1.0] * 4, [0.0] * 4, [0.5, 0.5, 0.5, 0.5]),
        "3-3": _scores([np.nan] * 4, [np.nan] * 4, [0.5, 0.5, 0.5, 1.2]),  # unscored but PhJL
    }
    success, reason = m.task_success("shap", scores, th)
    assert success.tolist() == [True, False, False, False]
    assert reason[ok] == ""
    assert "3-1 position" in reason[bad_pos]
    assert "3-1 orientation" in reason[bad_ori]
    assert "PhJL" in reason[bad_ph]
    assert m.success_rate(success) == pytest.approx(25.0)


def test_task_success_pouring_uses_the_tilt_window_and_the_glass_radius():
    th = m.SuccessThresholds()
    scores = {
        "2-1": _scores([5.0] * 4, [0.1] * 4, [0.5] * 4),
        "2-2": _scores([10.0, 31.0, 10.0, 10.0], [0.5, 0.5, 1.2, 0.2], [0.5] * 4,
                       tilt=[0.5, 0.5, 1.2, -0.2]),
        "2-3": _scores([np.nan] * 4, [np.nan] * 4, [0.5] * 4),
        "2-4": _scores([np.nan] * 4, [np.nan] * 4, [0.5] * 4),
    }
    success, reason = m.task_success("pour", scores, th,
                                     method_failure=np.array(["", "", "x", ""]))
    assert success.tolist() == [True, False, False, True]  # eq. 32: |beta| <= pi/3
    assert "pour position" in reason[1]
    assert reason[2].startswith("x") and "pour tilt" in reason[2]
    signed = next(r for r in m.ALTERNATIVES if r.name == "eq32_signed_beta")
    success, reason = m.task_success("pour", scores, th, reading=signed)
    assert success.tolist() == [True, False, False, False]  # beta itself in [0, pi/3]
    assert "pour tilt" in reason[3]


def test_each_reading_changes_only_its_condition():
    th = m.SuccessThresholds()
    readings = {r.name: r for r in m.ALTERNATIVES}
    # A 20 mm miss fails the Euclidean eq. 27 and passes its printed half (10 mm).
    sc = {"1-1": _scores([20.0], [0.1], [0.5], upright_err_rad=[0.1]),
          **{s: _scores([np.nan], [np.nan], [0.5]) for s in ("1-2", "1-3", "1-4")}}
    assert not m.task_success("drink", sc, th)[0][0]
    assert m.task_success("drink", sc, th, reading=readings["eq27_half"])[0][0]
    # Palm 40 deg off +y (eq. 29 fails) with the glass upright (the former reading passes).
    sc["1-1"] = _scores([5.0], [np.deg2rad(40.0)], [0.5], upright_err_rad=[0.05])
    assert not m.task_success("drink", sc, th)[0][0]
    assert m.task_success("drink", sc, th, reading=readings["upright"])[0][0]
    assert m.task_success("drink", sc, th, reading=readings["former_project"])[0][0]
    # Every joint inside its range, Euclidean norm 1.3: eq. 35's max-norm passes, 2-norm fails.
    sc["1-1"] = _scores([5.0], [0.1], [0.9], upright_err_rad=[0.05])
    sc["1-1"]["phjl_euclid"] = np.array([1.3])
    assert m.task_success("drink", sc, th)[0][0]
    assert not m.task_success("drink", sc, th, reading=readings["eq35_euclidean"])[0][0]


def _target(sid, wrist, axis="palm", direction=kin.PALM_LEFT, glass=None, tip=None):
    wrist = np.atleast_2d(wrist)
    return tg.SubtaskTarget(sid, wrist, axis, np.tile(direction, (len(wrist), 1)), glass, tip)


def test_score_subtask_measures_the_final_valid_sample():
    q = np.tile(FOREARM_FORWARD, (2, 4, 1))
    q[0, 3] = 0.0  # padding beyond n_valid must be ignored for row 0
    n_valid = np.array([3, 4])
    wrist = kin.forward_kinematics(FOREARM_FORWARD, 0.3, 0.3).wrist
    target = _target("1-1", np.tile(wrist + [0.01, 0.0, 0.0], (2, 1)))
    sc = m.score_subtask(q, n_valid, target, 0.3, 0.3, PHYS, MECH)
    np.testing.assert_allclose(sc["position_err_mm"], 10.0, atol=1e-9)
    np.testing.assert_allclose(sc["position_err_eq27_mm"], 5.0, atol=1e-9)
    np.testing.assert_allclose(sc["orientation_err_rad"], 0.0, atol=1e-9)  # eq. 29
    expected_ph = m.phjl(FOREARM_FORWARD, PHYS)[0]
    np.testing.assert_allclose(sc["phjl"], expected_ph)
    assert sc["within_mechanical"].tolist() == [True, True]


def test_score_subtask_uses_the_literal_index_of_each_subtask():
    q = FOREARM_FORWARD.copy()
    q[4] = -np.pi / 2  # palm down, thumb +y
    wrist = kin.forward_kinematics(q, 0.3, 0.3).wrist
    qq = np.tile(q, (1, 3, 1))
    sc = m.score_subtask(qq, np.array([3]), _target("3-1", wrist, "thumb"), 0.3, 0.3, PHYS,
                         MECH)
    assert sc["orientation_err_rad"][0] == pytest.approx(0.0, abs=1e-12)  # eq. 30
    sc = m.score_subtask(qq, np.array([3]), _target("1-1", wrist), 0.3, 0.3, PHYS, MECH)
    assert sc["orientation_err_rad"][0] == pytest.approx(np.pi / 2)  # eq. 29: palm not left
    assert sc["upright_err_rad"][0] == pytest.approx(np.pi / 2)
    # 2-2: |beta| of eq. 32, with beta from eq. 34 (palm down: beta = 0).
    tip = np.array([0.0, 0.0, 0.1])
    glass = np.atleast_2d(m.bottle_tip(wrist, kin.forward_kinematics(q, 0.3, 0.3).hand, tip))
    sc = m.score_subtask(qq, np.array([3]), _target("2-2", wrist, glass=glass, tip=tip),
                         0.3, 0.3, PHYS, MECH, glass_height_m=0.0)
    assert sc["pour_tilt_rad"][0] == pytest.approx(0.0, abs=1e-12)
    assert sc["orientation_err_rad"][0] == pytest.approx(0.0, abs=1e-12)
    assert sc["position_err_mm"][0] == pytest.approx(0.0, abs=1e-9)
    assert sc["pour_err_xz_mm"][0] == pytest.approx(0.0, abs=1e-9)


def test_wilcoxon_bonferroni_detects_a_shift_and_corrects_alpha():
    rng = np.random.default_rng(0)
    a = rng.normal(size=60)
    comparisons = [("shifted", a, a + 1.0), ("same", a, a.copy()),
                   ("noise", a, a + rng.normal(scale=1e-3, size=60))]
    res = m.wilcoxon_bonferroni(comparisons, alpha=0.05).set_index("name")
    np.testing.assert_allclose(res["threshold"], 0.05 / 3)
    assert res.loc["shifted", "significant"]
    assert not res.loc["same", "significant"]
    assert res.loc["same", "p_value"] == 1.0


def test_wilcoxon_drops_unpaired_nan():
    a = np.arange(10.0)
    b = a + 1.0
    b[3] = np.nan
    res = m.wilcoxon_bonferroni([("x", a, b)])
    assert res.loc[0, "n"] == 9


def test_bottle_tip_calibration_recovers_a_known_offset():
    rng = np.random.default_rng(3)
    q = np.tile(FOREARM_FORWARD, (12, 1)) + rng.normal(scale=0.3, size=(12, 5))
    pose = kin.forward_kinematics(q, 0.3, 0.3)
    true_tip = np.array([0.05, 0.08, 0.03])
    tip = m.bottle_tip(pose.wrist, pose.hand, true_tip)
    glass = tip - [0.0, 0.0, 0.2]  # the glass stands below the tip
    fitted, residual = m.calibrate_bottle_tip(pose.wrist, pose.hand, glass)
    np.testing.assert_allclose(fitted, true_tip, atol=1e-9)
    np.testing.assert_allclose(residual, 0.0, atol=1e-9)


def test_primary_reason_categories():
    assert m.primary_reason("") == "success"
    assert m.primary_reason("1-1: singular Jacobian (cond > 1e+06) at t = 0.2 s; 1-1 position") \
        == "singular"
    assert m.primary_reason("2-2 pour tilt; 2-4 PhJL > 1") == "pour tilt"
    assert m.primary_reason("1-2 PhJL > 1") == "PhJL"
    assert m.primary_reason("3-1 position; 3-1 orientation") == "position"


def test_phjl_names_the_joint_out_of_its_range():
    q = np.tile(PHYS.mean(axis=1), (1, 3, 1))
    q[0, 1, 3] = PHYS[3, 1] + 0.1  # eFE beyond its physiological maximum at one sample
    wrist = kin.forward_kinematics(q[:, -1], 0.3, 0.3).wrist
    scores = {sid: m.score_subtask(q, np.array([3]), _target(sid, wrist, "thumb", tg.LEFT),
                                   0.3, 0.3, PHYS, MECH)
              for sid in ("3-1", "3-2", "3-3")}
    assert scores["3-1"]["phjl"][0] > 1.0
    assert kin.JOINTS[scores["3-1"]["phjl_joint"][0]] == "eFE"
    _, reason = m.task_success("shap", scores, m.SuccessThresholds(orientation_rad=np.pi))
    assert "3-1 PhJL > 1 (eFE)" in reason[0]


def test_upright_error_ignores_the_reach_azimuth_but_not_the_tilt():
    """A thumb-up grasp with the forearm level is upright at any azimuth; tilt is an error."""
    d3, d5 = 0.33, 0.30
    for sie_deg in (-60.0, -20.0, 0.0, 20.0):  # sIE swings the level forearm's azimuth
        q = np.deg2rad([0.0, 0.0, sie_deg, 90.0, 0.0])
        q[4] = kin.wps_for_palm(q, kin.PALM_LEFT)
        hand = kin.forward_kinematics(q, d3, d5).hand
        assert m.upright_error(hand) == pytest.approx(0.0, abs=1e-9)
        assert m.eq29_alpha(hand) == pytest.approx(abs(np.deg2rad(sie_deg)))
    # The thumb is orthogonal to the forearm: it cannot be more upright than the forearm is level.
    rng = np.random.default_rng(0)
    q = rng.uniform([-1.5, -1.5, -1.3, 0.2, 0.0], [0.0, 0.0, 0.4, 2.0, 0.0], (200, 5))
    q[:, 4] = kin.wps_for_palm(q, kin.PALM_LEFT)
    pose = kin.forward_kinematics(q, d3, d5)
    forearm = pose.wrist - pose.elbow
    elevation = np.abs(np.arcsin(forearm[:, 2] / np.linalg.norm(forearm, axis=1)))
    assert np.all(m.upright_error(pose.hand) >= elevation - 1e-9)
    hand = kin.forward_kinematics(np.deg2rad([0.0, 0.0, 0.0, 90.0, -30.0]), d3, d5).hand
    assert m.upright_error(hand) == pytest.approx(np.deg2rad(30.0), abs=1e-9)
