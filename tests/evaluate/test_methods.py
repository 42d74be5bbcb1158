"""The table of evaluated methods (`pipeline.evaluate.methods`): what reads it, what it refuses.

A baseline registered through the table's public API reaches the report (metrics, markdown,
figures) and the recording's views without any other edit; an unknown name raises everywhere a
method is looked up. The report's input is the real scoring of a tiny CA run (two positions per
task, the DMP stood in for by a planner holding the start posture).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.core import kinematics as kin
from pipeline.core import targets as tg
from pipeline.core import viz
from pipeline.core.params import load_params, stage_sections
from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.evaluate import baselines as bl
from pipeline.evaluate import indices as mt
from pipeline.evaluate import methods, recording, report
from pipeline.evaluate import stage as evaluate
from pipeline.evaluate.params import SECTIONS
from pipeline.planner.params import SECTIONS as PLANNER_SECTIONS
from pipeline.simulate import scene as sc
from pipeline.simulate.params import ProtocolParams
from tests.helpers.repo import ROOT

HOLD = "hold_start"
HOLD_LABEL = "Hold the start posture"
N_POS = 2
ARM = (0.30, 0.30)


def hold_start(q_start: np.ndarray, target: tg.SubtaskTarget, upper_arm: np.ndarray,
               forearm: np.ndarray, duration: float, settings: bl.BaselineSettings
               ) -> bl.BaselineResult:
    """A trivial baseline: stay at the start posture for the subtask's duration."""
    t = bl.time_grid(duration, settings.rate_hz)
    q = np.repeat(np.asarray(q_start, float)[:, None, :], len(t), axis=1)
    return bl.BaselineResult(q=q, t=t, failure=np.full(len(q), "", dtype=str))


@pytest.fixture
def hold(monkeypatch):
    """`HOLD` in the table (its own style in `viz.STYLES`) for one test, removed after it."""
    monkeypatch.setitem(viz.STYLES, HOLD, viz.Style("hold (test baseline)", (1, 2, 3)))
    calls: list[str] = []

    def plan(q_start, target, *args):
        calls.append(target.subtask)
        return hold_start(q_start, target, *args)

    entry = methods.Method(HOLD, HOLD_LABEL, "#010203", HOLD, plan=plan)
    with methods.registered(entry):
        yield calls
    assert HOLD not in methods.names()


def test_the_table_is_the_order_and_the_numbers_the_outputs_had() -> None:
    assert methods.names() == ("dmp", "ik_jacobian", "ik_swivel")
    assert methods.baseline_names() == ("ik_jacobian", "ik_swivel")
    assert [m.label for m in methods.all_methods()] == [
        "DMP (LbD)", "IK inverse Jacobian", "IK swivel angle"]
    assert [(m.paper_ca_success_pct, m.paper_cycle_ms) for m in methods.all_methods()] == [
        (100.0, 0.4), (71.4, 7.2), (84.7, 0.1)]


def test_every_registered_method_has_a_style() -> None:
    for m in methods.all_methods():
        assert m.style in viz.STYLES, m
    styles = recording.method_styles()
    assert list(styles) == list(methods.names())
    # They share the recording's views and the report's figures: one colour each, the same in
    # both (the figures' hex is the style's RGB).
    assert len({s.color for s in styles.values()}) == len(styles)
    for m in methods.all_methods():
        assert m.colour == "#{:02x}{:02x}{:02x}".format(*styles[m.name].color), m


def test_an_unknown_method_raises_naming_it_and_the_known_ones() -> None:
    with pytest.raises(methods.UnknownMethodError,
                       match=r"'ik_nope' \(known: dmp, ik_jacobian, ik_swivel\)"):
        methods.get("ik_nope")
    with pytest.raises(methods.UnknownMethodError, match="ik_nope"):
        methods.subtask_planner("ik_nope", None, {}, None)
    with pytest.raises(methods.UnknownMethodError, match="'dmp' is not a baseline"):
        methods.subtask_planner("dmp", None, {}, None)
    # The stage dispatches through the table: an unknown name is never planned by some baseline.
    ctx = SimpleNamespace(planner=None, durations={}, settings=None)
    with pytest.raises(methods.UnknownMethodError, match="ik_nope"):
        evaluate.Context.planner_for(ctx, "ik_nope", None, {})
    with pytest.raises(methods.UnknownMethodError, match="ik_nope"):
        report.summarise(*_empty_tables(), {"ik_nope": {"1-1": 1e-3}}, _no_stats())
    with pytest.raises(ValueError, match="registered already"):
        methods.register(methods.get("ik_swivel"))
    with pytest.raises(ValueError, match="needs a plan function"):
        methods.register(methods.Method("ik_planless", "no plan", "#000000", "ik_swivel"))


def test_a_registered_method_is_removed_after_its_block_however_it_ends() -> None:
    entry = methods.Method("ik_brief", "brief", "#000000", "ik_swivel", plan=hold_start)
    with pytest.raises(RuntimeError), methods.registered(entry):
        assert methods.names()[-1] == "ik_brief"
        raise RuntimeError
    assert "ik_brief" not in methods.names()


# --- a registered baseline in the report and the recording ----------------------------------


def _params():
    from pipeline.evaluate.stage import PARAMS

    return load_params(ROOT / "params.yaml",
                       stage_sections(PARAMS, {**SECTIONS, **PLANNER_SECTIONS}))


def _no_stats() -> pd.DataFrame:
    return pd.DataFrame(columns=["name", "n", "median_a", "median_b", "p_value", "significant",
                                 "threshold"])


def _empty_tables() -> tuple[pd.DataFrame, ...]:
    sub = pd.DataFrame({"task": [], "method": [], "subtask": [], "scored": []})
    trial = pd.DataFrame({"task": [], "method": [], "success": [], "position_index": []})
    return sub, trial, sub, trial


def _ca_tables(params) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """CA per-subtask and per-trial tables of every registered method on `N_POS` positions per
    task, scored by `indices.score_task` as the stage scores them; and the variants table."""
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["protocol"]["eval_counts"] = {t: N_POS for t in TASKS}
    protocol = ProtocolParams.model_validate(raw["protocol"])
    scene = json.loads(sc.Scene.from_params(protocol).to_json())
    positions = sc.eval_positions(protocol, raw["seed"])
    geometry = tg.Geometry.from_scene(scene)
    rest_q = kin.inverse_kinematics_swivel(geometry.rest_point, 0.3, *ARM, kin.PALM_DOWN)
    ep = params.evaluate
    physiological = params.limits.physiological_deg.as_array_rad()
    mechanical = params.limits.mechanical_deg.as_array_rad()
    thresholds = mt.SuccessThresholds(
        position_m=ep.thresholds.position_mm / 1e3,
        orientation_rad=float(np.deg2rad(ep.thresholds.orientation_deg)),
        pour_position_m=ep.thresholds.pour_position_mm / 1e3,
        pour_tilt_rad=tuple(float(v) for v in np.deg2rad(ep.thresholds.pour_tilt_deg)),
        phjl_max=ep.thresholds.phjl_max)
    settings = bl.BaselineSettings(rate_hz=100.0, gain_position=ep.ik_gain_position,
                                   gain_orientation=ep.ik_gain_orientation,
                                   max_condition=ep.ik_max_condition,
                                   swivel=float(np.deg2rad(ep.swivel_deg)),
                                   physiological_rad=physiological)
    durations = dict.fromkeys(SUBTASKS, 0.4)
    subs, trials, variants = [], [], []
    for task_id in TASKS:
        objects = evaluate.task_objects(positions, task_id)
        targets = tg.build_targets(task_id, objects, geometry, rest_q, np.full(N_POS, ARM[0]),
                                   np.full(N_POS, ARM[1]), tg.LEFT, 0.5, np.array([0, 0, 0.1]))
        for method in methods.names():
            if method == methods.DMP:  # the report only reads the tables: any planner will do
                plan = methods.subtask_planner(HOLD, targets, durations, settings)
            else:
                plan = methods.subtask_planner(method, targets, durations, settings)
            planned = mt.run_task_chain(task_id, plan, targets.rest_q)
            per_sub, per_trial = mt.score_task(planned, targets, physiological, mechanical,
                                               thresholds, ep.glass_height_m)
            tags = {"method": method, "task": task_id, "subject_id": "ca", "analysis": "ca",
                    "loops": 2 if method == methods.DMP else -1}
            subs.append(evaluate._annotate(per_sub, objects, task_id, **tags))
            trials.append(evaluate._annotate(per_trial, objects, task_id, **tags))
            if method != methods.DMP:
                variants.append(pd.DataFrame({"variant": "same", "method": method,
                                              "task": task_id, "success": per_trial["success"]}))
    return (pd.concat(subs, ignore_index=True), pd.concat(trials, ignore_index=True),
            pd.concat(variants, ignore_index=True))


def test_a_registered_baseline_reaches_the_report(hold, tmp_path: Path) -> None:
    params = _params()
    ca_sub, ca_trial, variants = _ca_tables(params)
    assert hold  # the registered plan function planned
    gca_sub, gca_trial = ca_sub.iloc[:0].copy(), ca_trial.iloc[:0].copy()
    cycles = {m: {"1-1": 1e-3 * (k + 1)} for k, m in enumerate(methods.names())}
    summary = report.summarise(ca_sub, ca_trial, gca_sub, gca_trial, cycles, _no_stats())
    feas = pd.DataFrame(columns=["subject_id", "task", "subtask", "position_index", "feasible"])
    summary["paper_gaps"] = report.paper_gaps(summary, ca_trial, feas)
    summary["baseline_variants"] = report.variants_summary(variants, {"same": "the same"})
    summary["bottle_tip_in_hand_m"] = {"x_H": 0.0, "y_H": 0.0, "z_H": 0.1}

    for task_id in TASKS:
        assert list(summary["ca"][task_id]) == sorted(methods.names())
    assert list(summary["cycle_time_ms"]) == [*methods.names()]
    assert summary[methods.cycle_ratio_key(HOLD)] == pytest.approx(4.0)
    assert summary[methods.cycle_ratio_key("ik_jacobian")] == pytest.approx(2.0)
    assert HOLD in summary["ca_success_rate"] and HOLD not in summary["paper_gaps"]
    assert HOLD in summary["baseline_variants"]["same"]

    figures = report.make_figures(ca_sub, ca_trial, gca_sub, gca_trial, tmp_path / "figures")
    md = report.markdown(summary, _no_stats(), figures, tmp_path, gca_trial, params)
    for task_id in TASKS:
        assert f"| CA {task_id} | {HOLD_LABEL} |" in md
    assert f"| **CA all tasks** | **{HOLD_LABEL}** |" in md
    assert "(not in the paper)" in md
    assert f"| {HOLD_LABEL} | 4 | 1-1: 4 | – |" in md  # the cycle-time row, no paper figure
    assert f"| `same` | {HOLD_LABEL} |" in md  # the variants' loop over the baselines
    # The existing methods' lines stay as they were.
    assert "| IK inverse Jacobian | 2 | 1-1: 2 | 7.2 |" in md
    assert "Ratio IK inverse Jacobian / DMP: **2.0×** (paper: 7.2 / 0.4 = 18×)." in md
    assert "Ratio " + HOLD_LABEL not in md


def _views(node):
    for child in getattr(node, "contents", None) or ():
        yield from _views(child)
    if hasattr(node, "origin"):
        yield node


def test_a_registered_baseline_reaches_the_recording(hold) -> None:
    styles = recording.method_styles()
    assert list(styles) == ["dmp", "ik_jacobian", "ik_swivel", HOLD]
    assert styles[HOLD] == viz.STYLES[HOLD]
    bp = recording.blueprint([("drink", 0)], {})
    views = {str(v.origin): v for v in _views(bp.root_container)}
    assert views["/cases/drink-p000/hold_start"].name == "hold (test baseline): not planned"
    assert "/cases/drink-p000/hold_start/joints" in views
    arms = [o.split("/")[-1] for o, v in views.items() if type(v).__name__ == "Spatial3DView"]
    assert arms == [*styles]
