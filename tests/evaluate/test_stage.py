"""Stage `evaluate` end to end on a small synthetic upstream (scene from `pipeline.simulate.scene`,
a stand-in planner built with `pipeline.planner.build.build_planner` from constant networks)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from pipeline.core import dmp
from pipeline.core import kinematics as kin
from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.evaluate import methods
from pipeline.planner.build import NETWORKS_FORMAT
from pipeline.simulate import scene as sc
from pipeline.simulate.params import ProtocolParams
from tests.helpers.repo import ROOT, VENV_BIN
from tests.helpers.rrd import assert_opens_on_content, driven_arms

N_KERNELS = 4
HIDDEN = 2
TAU_S = 0.6
VOLUNTEER = (0.33, 0.30)
DEMO_REST_SWIVEL = 0.3


def _write_upstream(root, raw_params: dict) -> None:
    protocol = ProtocolParams.model_validate(raw_params["protocol"])
    scene = sc.Scene.from_params(protocol)
    scene_dir = root / "data/sim/scene"
    scene_dir.mkdir(parents=True)
    positions = sc.eval_positions(protocol, raw_params["seed"])
    positions.to_parquet(scene_dir / "eval_positions.parquet")
    sc.gca_subjects(protocol).to_parquet(scene_dir / "gca_subjects.parquet")
    train = sc.train_positions(protocol, raw_params["seed"])
    train.to_parquet(scene_dir / "train_positions.parquet")
    (scene_dir / "scene.json").write_text(scene.to_json())

    consts = dmp.DMPConstants()
    basis = dmp.uniform_basis(N_KERNELS, consts)
    rows, subtasks = [], {}
    geo = json.loads(scene.to_json())
    for sid, sub in SUBTASKS.items():
        task = TASKS[sub.task]
        # Goal posture: swivel IK of the volunteer at the subtask's mean target.
        objs = positions[positions["task"] == sub.task]
        mean_obj = {o: objs[[f"{o}_{a}" for a in "xyz"]].to_numpy().mean(0)
                    for o in task.objects}
        if sub.target in ("mouth", "rest"):
            wrist = np.array(geo[sub.target])
        elif sub.target == "pour_point":
            wrist = mean_obj["glass"] + np.array(geo["pour_offset"])
        else:
            wrist = mean_obj[sub.target] + np.array(geo["grasp_offset"][sub.target])
        palm = kin.PALM_LEFT if sub.palm in ("left", "pour") else kin.PALM_DOWN
        goal = kin.inverse_kinematics_swivel(wrist, 0.35, *VOLUNTEER, palm)
        n_in = task.context_size
        y_mean = torch.zeros(5, N_KERNELS + 1, dtype=torch.float64)
        y_mean[:, 0] = torch.as_tensor(goal)
        subtasks[sid] = {
            "W1": 0.1 * torch.ones(5, HIDDEN, n_in, dtype=torch.float64),
            "b1": torch.zeros(5, HIDDEN, dtype=torch.float64),
            "W2": torch.zeros(5, N_KERNELS + 1, HIDDEN, dtype=torch.float64),
            "b2": torch.zeros(5, N_KERNELS + 1, dtype=torch.float64),
            "x_mean": torch.zeros(n_in, dtype=torch.float64),
            "x_std": torch.ones(n_in, dtype=torch.float64),
            "y_mean": y_mean,
            "y_std": torch.ones(5, N_KERNELS + 1, dtype=torch.float64),
            "context_columns": task.context_columns(),
        }
        for joint in kin.JOINTS:
            rows.append({"subtask": sid, "joint": joint, "n_kernels": N_KERNELS,
                         "centres": basis.centres.tolist(), "widths": basis.widths.tolist(),
                         "alpha_x": consts.alpha_x, "alpha_q": consts.alpha_q,
                         "beta_q": consts.beta_q, "tau": TAU_S, "mode": "goal",
                         "amplitude": 0.0, "critical_points": []})
    (root / "data/fit").mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(root / "data/fit/basis.parquet")
    # Demonstrations: start postures at the rest point with swivel DEMO_REST_SWIVEL, and pour
    # end postures (2-2 goals) at the pour point, for the stage's data-driven calibrations.
    demo_rows = []
    rest = np.array(geo["rest"])
    for k, (_, row) in enumerate(train.iterrows()):
        trial = f"{row['task']}-p{row['position_index']:02d}"
        first = TASKS[row["task"]].subtasks[0].id
        q0 = kin.inverse_kinematics_swivel(rest, DEMO_REST_SWIVEL, *VOLUNTEER, kin.PALM_DOWN)
        goal = q0
        if row["task"] == "pour":
            pour = np.array([row[f"glass_{a}"] for a in "xyz"]) + np.array(geo["pour_offset"])
            goal = kin.inverse_kinematics_swivel(pour, 0.3 + 0.01 * k, *VOLUNTEER)
            goal[4] = kin.wps_for_palm(goal, kin.PALM_LEFT) - 0.75
        mouth = kin.inverse_kinematics_swivel(np.array(geo["mouth"]), 0.5, *VOLUNTEER,
                                              kin.PALM_LEFT)
        for sid, q in ((first, q0), ("2-2", goal), ("1-2", mouth)):
            if (sid == "2-2" and row["task"] != "pour") or (sid == "1-2"
                                                           and row["task"] != "drink"):
                continue
            for j, joint in enumerate(kin.JOINTS):
                demo_rows.append({"trial_id": trial, "task": row["task"],
                                  "position_index": int(row["position_index"]),
                                  "subtask": sid, "joint": joint, "q0": q0[j], "g": q[j]})
    pd.DataFrame(demo_rows).to_parquet(root / "data/fit/dmp.parquet")
    (root / "data/models").mkdir(parents=True)
    torch.save({"format": NETWORKS_FORMAT, "hidden": HIDDEN, "subtasks": subtasks},
               root / "data/models/networks.pt")


@pytest.fixture(scope="module")
def spied(tmp_path_factory):
    """The stage run with spies on every planner factory and on the scoring: which Targets
    object each received, per task (see `test_every_planner_and_the_scoring_get_one_target`)."""
    return _run_evaluate(tmp_path_factory, spy=True)


@pytest.fixture(scope="module")
def evaluated(spied):
    return spied[0]


def _run_evaluate(tmp_path_factory, spy: bool):
    root = tmp_path_factory.mktemp("evaluate")
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["protocol"]["eval_counts"] = {"drink": 8, "pour": 5, "shap": 6}
    raw["protocol"]["gca"] = {"arm_min_m": 0.30, "arm_max_m": 0.32, "step_m": 0.02}
    raw["planner"].update({"rate_hz": 200.0, "rest_posture_deg": None})
    raw["subject"].update({"upper_arm_m": VOLUNTEER[0], "forearm_m": VOLUNTEER[1]})
    raw["evaluate"].update({"rate_hz": 200.0, "timing_repeats": 3, "gca_subjects_per_batch": 2,
                            "bottle_tip_in_hand_m": None})
    raw["rerun"]["sample_trials_per_task"] = 1
    (root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    _write_upstream(root, raw)
    mp = pytest.MonkeyPatch()
    mp.chdir(root)
    from pipeline.evaluate import indices as mt
    from pipeline.evaluate import stage as evaluate

    seen: list[tuple[str, str, int, object]] = []  # (who, task, id, the object)

    def spy_on(module, name, who, arg):
        real = getattr(module, name)

        def wrapper(*args, **kwargs):
            targets = args[arg] if len(args) > arg else kwargs["targets"]
            seen.append((who if who != "baseline" else args[0], targets.task, id(targets),
                         targets))
            return real(*args, **kwargs)

        mp.setattr(module, name, wrapper)

    if spy:
        spy_on(evaluate, "dmp_subtask_planner", "dmp", 1)
        spy_on(methods, "subtask_planner", "baseline", 1)
        spy_on(mt, "score_task", "scoring", 1)
    try:
        assert evaluate.main([]) == 0
    finally:
        mp.undo()
    return root, seen


def test_every_planner_and_the_scoring_get_one_target(spied):
    """CA: per task, the DMP planner, both baselines and the scoring receive the very same
    Targets object (built once), and nobody is scored on a target no planner was given."""
    _, seen = spied
    first_ca = {}
    for _who, task, ident, targets in seen:
        if len(targets) == {"drink": 8, "pour": 5, "shap": 6}[task] and \
                float(targets.upper_arm[0]) == 0.30 and task not in first_ca:
            first_ca[task] = ident
    assert set(first_ca) == {"drink", "pour", "shap"}
    for task, ident in first_ca.items():
        users = {who for who, t, i, _ in seen if t == task and i == ident}
        assert {*methods.names(), "scoring"} <= users, (task, users)
    # Every Targets object that was scored was also given to a planner.
    planned = {i for who, _, i, _ in seen if who != "scoring"}
    assert {i for who, _, i, _ in seen if who == "scoring"} <= planned


def test_writes_every_output(evaluated):
    for rel in ("reports/evaluation.json", "reports/evaluate.json", "reports/eval_positions.csv",
                "reports/gca_positions.csv", "reports/evaluate_stats.csv", "reports/report.md",
                "reports/figures/ca_indices.png", "reports/figures/success_rates.png",
                "reports/figures/workspace_failures.png", "reports/figures/gca_position.png",
                "reports/rerun/evaluate.rrd"):
        assert (evaluated / rel).is_file(), rel
        assert (evaluated / rel).stat().st_size > 0, rel


def test_metrics_agree_with_the_per_position_table(evaluated):
    summary = json.loads((evaluated / "reports/evaluation.json").read_text())
    table = pd.read_csv(evaluated / "reports/eval_positions.csv")
    assert set(table["method"]) == set(methods.names())
    assert set(table["subtask"]) == {"1-1", "2-1", "2-2", "3-1", "3-2"}
    for task_id, n in (("drink", 8), ("pour", 5), ("shap", 6)):
        for method in methods.names():
            rows = table[(table["task"] == task_id) & (table["method"] == method)]
            trials = rows.drop_duplicates("position_index")
            assert len(trials) == n
            entry = summary["ca"][task_id][method]
            # evaluation.json rounds rates to 2 decimals
            assert entry["success_rate"] == pytest.approx(100 * trials["success"].mean(), abs=0.006)
            first = {"drink": "1-1", "pour": "2-1", "shap": "3-1"}[task_id]
            assert entry[first]["position_err_mm_median"] == pytest.approx(
                rows[rows["subtask"] == first]["position_err_mm"].median(), abs=1e-3)
            assert sum(entry["failures"].values()) == int((~trials["success"]).sum())
    gca = pd.read_csv(evaluated / "reports/gca_positions.csv")
    assert gca["subject_id"].nunique() == 4  # 2 x 2 arm sizes
    assert len(gca.drop_duplicates(["subject_id", "task", "position_index"])) == 4 * 19
    assert summary["cycle_time_ms"]["ik_jacobian"] > 0
    assert summary["cycle_ratio_ik_jacobian_over_dmp"] == pytest.approx(
        summary["cycle_time_ms"]["ik_jacobian"] / summary["cycle_time_ms"]["dmp"], rel=1e-2)


def test_stand_in_planner_reaches_its_targets(evaluated):
    # The constant networks plus the output-correction adaptation put the wrist on the target
    # of every reaching subtask; the evaluation must see that.
    table = pd.read_csv(evaluated / "reports/eval_positions.csv")
    dmp_rows = table[(table["method"] == "dmp") & (table["subtask"] != "2-2")]
    assert dmp_rows["position_err_mm"].max() < 15.0
    # And the swivel baseline reaches its wrist targets exactly when it does not fail.
    sw = table[(table["method"] == "ik_swivel") & (table["subtask"] != "2-2")]
    ok = sw["primary_reason"].isin(["success", "orientation", "PhJL", "no swivel solution"])
    assert sw[ok]["position_err_mm"].max() < 1e-3


def test_calibrations_come_from_the_demonstrations(evaluated):
    summary = json.loads((evaluated / "reports/evaluation.json").read_text())
    geo = json.loads((evaluated / "data/sim/scene/scene.json").read_text())
    rest_q = kin.inverse_kinematics_swivel(np.array(geo["rest"]), DEMO_REST_SWIVEL, *VOLUNTEER,
                                           kin.PALM_DOWN)
    assert summary["rest_posture_deg"] == pytest.approx(np.rad2deg(rest_q).tolist(), abs=1e-3)
    info = summary["bottle_tip_calibration"]
    assert info["source"] == "demonstrations"
    assert info["n_pours"] == 15
    assert set(summary["bottle_tip_in_hand_m"]) == {"x_H", "y_H", "z_H"}
    # The demonstrated pours are scored too (their tip offset was fitted on them).
    fitted = summary["demonstrations"]["fitted"]
    assert fitted["2-2"]["n"] == 15
    assert fitted["2-2"]["position_err_mm_median"] < 30.0
    # The mouth palm target is the demonstrated one (every drink demo ends 1-2 the same way).
    mouth = summary["mouth_palm_source"]
    assert mouth["source"] == "demonstrations" and mouth["deg_from_mean_max"] < 1e-6
    q = kin.inverse_kinematics_swivel(np.array(geo["mouth"]), 0.5, *VOLUNTEER, kin.PALM_LEFT)
    np.testing.assert_allclose(summary["mouth_palm"],
                               kin.forward_kinematics(q, *VOLUNTEER).palm_normal, atol=1e-5)


def test_statistics_are_bonferroni_corrected(evaluated):
    stats = pd.read_csv(evaluated / "reports/evaluate_stats.csv")
    # DMP vs each baseline: 5 scored subtasks x 3 indices, and 3 tasks' success
    assert len(stats) == (5 * 3 + 3) * len(methods.baseline_names())
    np.testing.assert_allclose(stats["threshold"], 0.05 / len(stats))
    assert ((stats["p_value"] < stats["threshold"]) == stats["significant"]).all()


def test_report_links_existing_figures(evaluated):
    md = (evaluated / "reports/report.md").read_text()
    for name in ("ca_indices.png", "success_rates.png", "workspace_failures.png",
                 "gca_position.png"):
        assert f"figures/{name}" in md
    assert "71.4" in md and "18×" in md  # the paper's numbers beside ours


def test_rrd_verifies(evaluated):
    proc = subprocess.run([str(VENV_BIN / "rerun"), "rrd", "verify",
                           str(evaluated / "reports/rerun/evaluate.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_shared_map_rollout_equals_planner_forward(evaluated):
    from pipeline.planner.build import build_planner

    scene = json.loads((evaluated / "data/sim/scene/scene.json").read_text())
    planner = build_planner(pd.read_parquet(evaluated / "data/fit/basis.parquet"),
                            torch.load(evaluated / "data/models/networks.pt",
                                       weights_only=True), scene, rate_hz=100.0)
    gen = torch.Generator().manual_seed(0)
    n = 7
    ctx = 0.3 + 0.05 * torch.rand(n, 6, generator=gen, dtype=torch.float64)
    arm = 0.3 + 0.08 * torch.rand(n, 2, generator=gen, dtype=torch.float64)
    q0 = 0.3 * torch.rand(n, 5, generator=gen, dtype=torch.float64)
    for i in (0, 5, len(planner.subtasks) - 1):
        idx = torch.full((n,), i, dtype=torch.long)
        ref, _, _ = planner(idx, ctx, arm, q0)
        fast = planner.plan_subtask(i, ctx, arm, q0)
        torch.testing.assert_close(fast, ref, rtol=0.0, atol=1e-12)


def test_recording_shows_one_case_per_tab_with_an_arm_per_method(evaluated):
    rrd = evaluated / "reports/rerun/evaluate.rrd"
    blueprint = assert_opens_on_content(rrd)
    arms = driven_arms(rrd)
    cases = {a.split("/")[2] for a in arms}  # /cases/<case>/<method>/arm
    assert cases and len(arms) == len(methods.names()) * len(cases)
    for case in cases:
        assert {a.split("/")[3] for a in arms if a.split("/")[2] == case} == set(methods.names())
    names = [v.name for v in blueprint.views.values() if v.kind == "TimeSeries"]
    assert all(n.endswith("[deg]") for n in names), names


def test_reports_executability_readings_adaptation_and_feasibility(evaluated):
    summary = json.loads((evaluated / "reports/evaluation.json").read_text())
    table = pd.read_csv(evaluated / "reports/eval_positions.csv")
    from pipeline.evaluate.indices import READINGS

    for method in methods.names():
        assert 0.0 <= summary["ca_executable_rate"][method] <= 100.0
        assert set(summary["ca_success_by_reading"][method]) == {r.name for r in READINGS}
        assert summary["ca_success_by_reading"][method]["primary"] == \
            summary["ca_success_rate"][method]
        rows = table[table["method"] == method].drop_duplicates(["task", "position_index"])
        assert summary["ca_executable_rate"][method] == pytest.approx(
            100 * rows["executable"].mean(), abs=0.006)
        for task_id in ("drink", "pour", "shap"):
            entry = summary["ca"][task_id][method]
            assert set(entry["torque"]) == {"sAA", "sFE", "sIE", "eFE", "wPS"}
            assert entry["success_and_executable_rate"] <= min(entry["success_rate"],
                                                               entry["executable_rate"])
    # The swivel baseline imposes its own swivel angle: it never starts at the current joints.
    assert summary["ca"]["drink"]["ik_swivel"]["exec_failed_conditions"]["starts_at_current"] \
        == 8
    adaptation = summary["adaptation"]["ca"]
    assert set(adaptation) == {"0", "1", "2"}
    # Constant networks miss the targets of other positions; the correction closes the gap.
    assert adaptation["0"]["wrist_err"]["1-1"]["median_mm"] > \
        adaptation["2"]["wrist_err"]["1-1"]["median_mm"]
    assert adaptation["2"]["wrist_err"]["1-1"]["max_mm"] < 1.0
    assert set(summary["adaptation"]["gca"]) == {"0", "1", "2"}
    feas = summary["feasibility"]["ca"]
    assert {"1-1", "2-1", "3-1", "3-2", "1-2 (eq. 25)"} <= set(feas)
    assert feas["1-2 (eq. 25)"]["feasible_pct"] == 0.0  # palm +y at the mouth: sAA > 0
    md = (evaluated / "reports/report.md").read_text()
    for reading in READINGS:
        assert f"`{reading.name}`: {reading.what}" in md
    assert "eq. 29, X_ee = x_H" in md and "eq. 30, Z_ee read as the thumb side" in md
