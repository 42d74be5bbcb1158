"""One task definition, one set of targets (`pipeline.core.targets`): the wrist points and hand
orientations every planner is given, and the feasibility sweep behind "cannot be met"."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core import kinematics as kin
from pipeline.core import targets as tg
from pipeline.core.tasks import SUBTASKS, TASKS

SCENE = {"mouth": [0.36, 0.16, 0.14], "rest": [0.30, -0.05, -0.25],
         "grasp_offset": {"glass": [-0.02, -0.04, 0.07], "bottle": [-0.02, -0.04, 0.09],
                          "sphere": [0.0, 0.0, 0.08], "target": [0.0, 0.0, 0.08]},
         "pour_offset": [-0.02, -0.07, 0.16]}
GEO = tg.Geometry.from_scene(SCENE)
REST_Q = np.deg2rad([-35.0, -10.0, -18.0, 85.0, -54.0])
MECH = np.deg2rad([[-90.0, 0.0], [-90.0, 0.0], [-75.0, 25.0], [0.0, 120.0], [-100.0, 100.0]])


def _pour_targets(n=2, arm=(0.30, 0.30)):
    glass = np.array([[0.4, -0.1, -0.32], [0.35, 0.0, -0.32]])[:n]
    bottle = glass + [0.0, -0.1, 0.0]
    return tg.build_targets("pour", {"bottle": bottle, "glass": glass}, GEO, REST_Q, *arm,
                            mouth_palm=[0.0, 1.0, -1.0], pour_pronation=np.pi / 4,
                            tip_in_hand=np.array([0.05, 0.0, 0.05])), glass, bottle


def test_targets_follow_the_task_definition():
    t, glass, bottle = _pour_targets()
    np.testing.assert_allclose(t["2-1"].wrist, bottle + SCENE["grasp_offset"]["bottle"])
    np.testing.assert_allclose(t["2-2"].wrist, glass + SCENE["pour_offset"])
    np.testing.assert_allclose(t["2-3"].wrist, bottle + SCENE["grasp_offset"]["bottle"])
    # Rest is the rest posture's own pose for this arm, not the scene's rest point.
    rest = kin.forward_kinematics(REST_Q, 0.30, 0.30)
    np.testing.assert_allclose(t["2-4"].wrist, np.tile(rest.wrist, (2, 1)))
    np.testing.assert_allclose(t["2-4"].direction, np.tile(rest.palm_normal, (2, 1)))
    assert t["2-1"].axis == "palm"
    np.testing.assert_allclose(t["2-1"].direction, np.tile([0.0, 1.0, 0.0], (2, 1)))
    np.testing.assert_allclose(t["2-2"].direction[0], [0.0, np.sqrt(0.5), -np.sqrt(0.5)])
    np.testing.assert_allclose(t["2-2"].glass, glass)
    assert t["2-1"].glass is None and t["2-2"].tip_in_hand is not None
    shap = tg.build_targets("shap", {"sphere": glass, "target": bottle}, GEO, REST_Q, 0.3, 0.3,
                            [0, 1, 0], 0.0, np.zeros(3))
    assert shap["3-1"].axis == "thumb" and shap["3-2"].axis == "thumb"
    drink = tg.build_targets("drink", {"glass": glass}, GEO, REST_Q, 0.3, 0.3, [0, 1, -1], 0.0,
                             np.zeros(3))
    np.testing.assert_allclose(drink["1-2"].wrist, np.tile(SCENE["mouth"], (2, 1)))
    np.testing.assert_allclose(drink["1-2"].direction[0], [0.0, np.sqrt(0.5), -np.sqrt(0.5)])


def test_rest_target_depends_on_the_arm():
    short, _, _ = _pour_targets(arm=(0.30, 0.30))
    long, _, _ = _pour_targets(arm=(0.38, 0.36))
    assert np.linalg.norm(short["2-4"].wrist[0] - long["2-4"].wrist[0]) > 0.05


def test_missing_inputs_are_named():
    with pytest.raises(tg.TargetError, match="sphere"):
        tg.build_targets("shap", {"glass": np.zeros((1, 3))}, GEO, REST_Q, 0.3, 0.3, [0, 1, 0],
                         0.0, np.zeros(3))
    with pytest.raises(tg.TargetError, match="pour_offset"):
        tg.Geometry.from_scene({k: v for k, v in SCENE.items() if k != "pour_offset"})


def test_every_subtask_has_one_rule():
    for sid, sub in SUBTASKS.items():
        fixed = tg.fixed_orientation(sid)
        assert (fixed is not None) == (sub.orientation in ("palm_left", "thumb_left")), sid
        mapping = tg.wrist_target_map(sid, GEO)
        assert (mapping is None) == (sub.target == "rest"), sid
    assert {s.id for t in TASKS.values() for s in t.subtasks if s.scored} == {
        "1-1", "2-1", "2-2", "3-1", "3-2"}


def test_axis_angle_hand_computed():
    # Forearm forward (eFE 90 deg), wPS 0: palm normal +y, thumb side +z, distal +x.
    hand = kin.forward_kinematics(np.array([0.0, 0.0, 0.0, np.pi / 2, 0.0]), 0.3, 0.3).hand
    assert tg.axis_angle(hand, "palm", tg.LEFT) == pytest.approx(0.0, abs=1e-12)
    assert tg.axis_angle(hand, "thumb", tg.LEFT) == pytest.approx(np.pi / 2)
    # Pronated 90 deg (wPS = -90): palm down, thumb side +y.
    hand = kin.forward_kinematics(np.array([0.0, 0.0, 0.0, np.pi / 2, -np.pi / 2]), 0.3, 0.3).hand
    assert tg.axis_angle(hand, "palm", tg.DOWN) == pytest.approx(0.0, abs=1e-12)
    assert tg.axis_angle(hand, "thumb", tg.LEFT) == pytest.approx(0.0, abs=1e-12)


def test_clamp_wps_takes_the_nearest_end_on_the_circle():
    lo, hi = np.deg2rad(-95.0), np.deg2rad(95.0)
    got = tg.clamp_wps(np.deg2rad(np.array([0.0, 100.0, -100.0, 179.0, -179.0])), lo, hi)
    np.testing.assert_allclose(np.rad2deg(got), [0.0, 95.0, -95.0, 95.0, -95.0])


@settings(max_examples=15, deadline=None)
@given(d=st.floats(0.40, 0.52), az=st.floats(-0.35, 0.35), z=st.floats(-0.28, -0.18),
       axis=st.sampled_from(["palm", "thumb"]))
def test_orientation_sweep_equals_a_brute_force_search(d, az, z, axis):
    """The closed-form wPS of each swivel angle is the best of a dense wPS grid inside the
    range, and the sweep's minimum is the minimum of the brute-force grid."""
    from pipeline.core.kinematics import inverse_kinematics_swivel
    wrist = np.array([[np.sqrt(d**2 - z**2) * np.cos(az), np.sqrt(d**2 - z**2) * np.sin(az), z]])
    sweep = tg.orientation_sweep(wrist, axis, tg.LEFT, 0.3, 0.3, MECH, n_gamma=90)
    wps = np.linspace(MECH[4, 0], MECH[4, 1], 2001)
    q = inverse_kinematics_swivel(wrist[:, None, :], sweep.gamma[None, :], 0.3, 0.3)
    qq = np.repeat(q[:, :, None, :], len(wps), 2)
    qq[..., 4] = wps
    err = tg.axis_angle(kin.forward_kinematics(qq, 0.3, 0.3).hand, axis, tg.LEFT)
    inside = kin.within_limits(q, MECH)[..., None] & np.ones_like(err, bool)
    brute = np.where(inside, err, np.inf).min(axis=2)
    finite = np.isfinite(brute)
    np.testing.assert_array_equal(finite, np.isfinite(sweep.error))
    np.testing.assert_allclose(sweep.error[finite], brute[finite], atol=2e-3)
    assert sweep.best()[0][0] == pytest.approx(brute.min(), abs=2e-3)


def test_a_left_target_needs_adduction_the_nesm_cannot_do():
    """Palm exactly +y at a wrist left of the shoulder needs the forearm in the x-z plane, so
    the elbow left of the shoulder: shoulder adduction (sAA > 0), outside the NESM's 0..-90."""
    wrist = np.array([[0.40, 0.15, -0.25], [0.40, -0.15, -0.25]])
    err, _, _ = tg.orientation_sweep(wrist, "palm", tg.LEFT, 0.3, 0.3, MECH).best()
    assert err[0] > np.deg2rad(15.0)  # left: the threshold of eq. 36 cannot be met
    assert err[1] < np.deg2rad(1.0)  # right: reachable
    relaxed = MECH.copy()
    relaxed[0, 1] = np.deg2rad(45.0)
    assert tg.orientation_sweep(wrist[:1], "palm", tg.LEFT, 0.3, 0.3, relaxed).best()[0][0] \
        < np.deg2rad(1.0)
    binding = tg.binding_joint(wrist, "palm", tg.LEFT, 0.3, 0.3, MECH, np.deg2rad(15.0))
    assert binding.tolist() == ["sAA upper", ""]


def test_mean_direction():
    v = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(tg.mean_direction(v), [np.sqrt(0.5), np.sqrt(0.5), 0.0])
    with pytest.raises(tg.TargetError):
        tg.mean_direction(np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
