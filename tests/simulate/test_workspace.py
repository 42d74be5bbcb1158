"""The protocol's orientation-feasible workspace (`scene.OrientationFeasibility`).

Objects are placed only where the volunteer and every GCA arm can bring the scored hand axis
(1-1, 2-1: palm normal; 3-1, 3-2: thumb side) within the threshold of +y_B inside the joint
ranges. Checked here with the evaluation's own sweep (`targets.orientation_sweep`, 720 swivel
steps, eq. 36's pi/12), independently of the 360-step sweep the protocol uses.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import load_all_params
from pipeline.core import kinematics as kin
from pipeline.core import targets as tg
from pipeline.core.errors import ParamsError
from pipeline.simulate import scene as sc
from pipeline.simulate.stage import workspace_feasibility, workspace_summary

# The module's fixtures are costly: one worker builds them once (not one per worker).
pytestmark = pytest.mark.xdist_group("simulate-workspace")

ROOT = Path(__file__).resolve().parents[2]
PARAMS = load_all_params(ROOT / "params.yaml")
SCENE = sc.Scene.from_params(PARAMS.protocol)
SCORED = {"drink": [("glass", "palm")], "pour": [("bottle", "palm")],
          "shap": [("sphere", "thumb"), ("target", "thumb")]}


@pytest.fixture(scope="module")
def feasibility() -> sc.OrientationFeasibility:
    feas = workspace_feasibility(PARAMS)
    assert feas is not None
    return feas


@pytest.fixture(scope="module")
def positions(feasibility):
    return (sc.train_positions(PARAMS.protocol, PARAMS.seed, feasibility),
            sc.eval_positions(PARAMS.protocol, PARAMS.seed, feasibility))


def min_error(positions, task: str, arms: tuple[float, float]) -> np.ndarray:
    """Per position, the largest over the task's scored objects of the smallest in-range error
    [rad] (the evaluation's definition of feasible: <= pi/12)."""
    rows = positions[positions.task == task]
    worst = np.zeros(len(rows))
    for obj, axis in SCORED[task]:
        wrist = rows[[f"{obj}_{a}" for a in "xyz"]].to_numpy(float) + SCENE.grasp_offset[obj]
        limits = kin.intersect_ranges(PARAMS.limits.mechanical_deg.as_array_rad(),
                                 PARAMS.limits.physiological_deg.as_array_rad())
        err = tg.orientation_sweep(wrist, axis, tg.LEFT, *arms, limits, 720).best()[0]
        worst = np.maximum(worst, err)
    return worst


def test_the_arms_are_the_volunteer_and_the_gca_grid(feasibility) -> None:
    arms = {tuple(np.round(a, 4)) for a in feasibility.arms}
    assert (PARAMS.subject.upper_arm_m, PARAMS.subject.forearm_m) in arms
    assert (0.30, 0.30) in arms and (0.38, 0.38) in arms and (0.30, 0.38) in arms
    assert feasibility.threshold_rad == pytest.approx(np.deg2rad(14.0))


def test_counts_are_kept(positions) -> None:
    train, evaluation = positions
    assert train.groupby("task").size().to_dict() == {"drink": 41, "pour": 15, "shap": 25}
    assert evaluation.groupby("task").size().to_dict() == {"drink": 238, "pour": 75, "shap": 125}
    for df in positions:
        for _task, rows in df.groupby("task"):
            assert list(rows.position_index) == list(range(len(rows)))


@pytest.mark.parametrize("arms", [(0.30, 0.30), (0.33, 0.30), (0.38, 0.38), (0.30, 0.38)])
@pytest.mark.parametrize("task", ["drink", "pour", "shap"])
def test_every_position_meets_the_printed_threshold_for_every_arm(positions, task, arms) -> None:
    for df in positions:
        assert np.all(min_error(df, task, arms) <= np.pi / 12)


def test_without_the_rule_the_sector_asks_for_impossible_grasps() -> None:
    """The rule is not a no-op: the plain sector has drinking and SHAP positions where no
    in-range posture of the CA arm meets pi/12."""
    plain = sc.eval_positions(PARAMS.protocol, PARAMS.seed)
    for task in ("drink", "shap"):
        assert np.mean(min_error(plain, task, (0.30, 0.30)) > np.pi / 12) > 0.05


def test_the_training_fan_covers_the_feasible_evaluation_positions(positions) -> None:
    train, evaluation = positions
    for task in ("drink", "pour", "shap"):
        obj = sc.TASK_OBJECTS[task][0]
        tr = train[train.task == task][[f"{obj}_{a}" for a in "xyz"]].to_numpy()
        ev = evaluation[evaluation.task == task][[f"{obj}_{a}" for a in "xyz"]].to_numpy()
        nearest = np.min(np.linalg.norm(ev[:, None, :2] - tr[None, :, :2], axis=-1), axis=1)
        assert nearest.max() < 0.08
        d_tr, az_tr = sc.polar(tr + SCENE.grasp_offset[obj])
        d_ev, az_ev = sc.polar(ev + SCENE.grasp_offset[obj])
        # within the training fan, up to one ring/ray spacing of slack at the feasible edge
        assert d_ev.min() > d_tr.min() - 0.02 and d_ev.max() < d_tr.max()
        assert az_ev.min() > az_tr.min() and az_ev.max() < az_tr.max() + np.deg2rad(2.0)


def test_positions_are_deterministic(feasibility, positions) -> None:
    again = sc.eval_positions(PARAMS.protocol, PARAMS.seed, feasibility)
    assert again.equals(positions[1])


def test_the_summary_reports_the_share_of_the_sector_kept(feasibility, positions) -> None:
    summary = workspace_summary(PARAMS, feasibility, positions[0])
    assert summary["orientation_feasible"] and summary["arms"] == len(feasibility.arms)
    share = summary["sector_feasible_share"]
    assert set(share) == {"drink", "pour", "shap"}
    assert all(0.2 < v < 1.0 for v in share.values())  # the rule removes part, never all
    assert summary["train_positions"] == summary["train_positions_requested"]


def test_a_sector_with_no_feasible_position_is_a_params_error(feasibility) -> None:
    """All medial (azimuth 40..70 deg): the palm normal cannot reach +y_B without adduction."""
    w = PARAMS.protocol.workspace
    medial = w.azimuth_deg.model_copy(update={"lo": 40.0, "hi": 70.0})
    proto = PARAMS.protocol.model_copy(
        update={"workspace": w.model_copy(update={"azimuth_deg": medial})})
    with pytest.raises(ParamsError, match=r"protocol\.workspace"):
        sc.train_positions(proto, PARAMS.seed, feasibility)
    with pytest.raises(ParamsError, match=r"protocol\.workspace"):
        sc.eval_positions(proto, PARAMS.seed, feasibility, max_rounds=3)


def test_the_rule_can_be_switched_off() -> None:
    w = PARAMS.protocol.workspace.model_copy(update={"orientation_feasible": False})
    off = copy.copy(PARAMS)
    off.protocol = PARAMS.protocol.model_copy(update={"workspace": w})
    assert workspace_feasibility(off) is None
