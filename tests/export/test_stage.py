"""Stage `export` end to end on a small synthetic `fit`/`train` output (runs in a temp dir)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.export import freeze
from pipeline.planner import artifact, envelope
from tests.helpers.export_root import DATASET, prepare_root
from tests.helpers.rrd import assert_opens_on_content, driven_arms
from tests.helpers.train_data import make_dataset

pytestmark = pytest.mark.xdist_group("export")


@pytest.fixture(scope="module")
def stage_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = prepare_root(tmp_path_factory.mktemp("export-stage"))
    proc = subprocess.run([sys.executable, "-m", "pipeline", "export", "--params",
                           str(root / "params.yaml")],
                          cwd=root, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return root


def test_stage_writes_a_verified_artifact(stage_root: Path) -> None:
    manifest = artifact.read_manifest(stage_root / "data/planner")
    assert manifest["evaluation"] == {"success_pct": 97.5}
    assert manifest["time_grid"]["rate_hz"] == 100.0
    assert set(manifest["subtasks"]) == set(SUBTASKS)
    assert len(manifest["training_data_sha256"]) == 64 and len(manifest["params_sha256"]) == 64
    sums = (stage_root / "data/planner" / artifact.SUMS_FILE).read_text()
    assert artifact.ARRAYS_FILE in sums and artifact.MANIFEST_FILE in sums
    assert sorted(p.name for p in (stage_root / "data/planner").iterdir()) == sorted(
        [artifact.ARRAYS_FILE, artifact.MANIFEST_FILE, artifact.SUMS_FILE])


def test_stage_parity_report(stage_root: Path) -> None:
    report = json.loads((stage_root / "reports/export.json").read_text())
    parity = report["parity"]
    chained = parity["evaluation_gca"]
    assert parity["passed"] and chained["max_abs_q_rad"] <= 1e-9
    assert chained["max_abs_qd_rad_s"] <= 1e-8 and chained["n_status_mismatch"] == 0
    assert parity["replan"]["n_requests"] > 0 and parity["replan"]["n_status_mismatch"] == 0
    # every evaluation position x the parity's GCA subjects, each task's subtasks chained
    data = make_dataset(DATASET, repetitions=1)
    n_sub = {t: len(TASKS[t].subtasks) for t in TASKS}
    per_task = data["eval_positions"].groupby("task").size()
    n_subjects = yaml.safe_load((stage_root / "params.yaml").read_text())["export"][
        "parity_subjects"]
    assert n_subjects == 0  # the default: every subject
    expected = sum(per_task[t] * n_sub[t] for t in per_task.index) * len(data["gca_subjects"])
    assert chained["n_requests"] == expected and parity["subjects"] == n_subjects
    # Synthetic evaluation positions are random, so some lie outside the training hull + margin:
    # those, and only those kinds of refusal, are expected (the next test checks which rows).
    assert set(chained["refusals"]) <= {"object_outside_workspace"}


def test_positions_inside_the_training_hull_are_accepted(stage_root: Path) -> None:
    from scipy.spatial import Delaunay

    from pipeline.cli import load_all_params
    from pipeline.export import stage
    from pipeline.planner.build import build_planner
    from pipeline.planner.rest import rest_posture_from_params

    params = load_all_params(stage_root / "params.yaml")
    inputs = stage.load_inputs(params.paths.under(stage_root))
    planner = build_planner(inputs["basis"], inputs["networks"], inputs["scene"], 100.0)
    frozen = artifact.load_planner(stage_root / "data/planner")
    arms = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)
    rest = envelope.rest_postures(rest_posture_from_params(params, inputs["demos"]), arms)
    n_checked = 0
    for task_id, task in TASKS.items():
        train = stage.task_contexts(inputs["train_positions"], task_id)
        evals = stage.task_contexts(inputs["eval_positions"], task_id)
        inside = np.ones(len(evals), dtype=bool)
        for k in range(0, task.context_size, 3):  # objects on the table: hull in (x, y)
            tri = Delaunay(train[:, k:k + 2])
            inside &= tri.find_simplex(evals[:, k:k + 2]) >= 0
        ids = [frozen.subtasks.index(s.id) for s in task.subtasks]
        req = freeze.stacked_requests(freeze.chained_plans(planner, ids, evals, arms, rest,
                                                           chunk=10_000))
        status = frozen(*req).status.reshape(len(ids), len(evals), len(arms))
        assert (status[:, inside] == 0).all(), f"{task_id}: an in-hull position is refused"
        n_checked += int(inside.sum())
    assert n_checked >= 6


def test_stage_artifact_plans_like_the_pipeline(stage_root: Path) -> None:
    from pipeline.planner import description

    frozen = artifact.load_planner(stage_root / "data/planner")
    env = description.read_arrays(stage_root / "data/planner" / description.ARRAYS_FILE)
    ctx = env["context_low"][0][:3] + 0.06  # inside the drink box, past the margin
    q0 = (env["start_low"][0] + env["start_high"][0]) / 2
    try:
        plan = frozen.plan("1-1", ctx, [0.33, 0.30], q0)
    except artifact.PlannerRefusal as exc:  # the box centre may be outside the hull: say why
        pytest.fail(f"refused a central request: {exc}")
    assert np.isfinite(plan.q[0, : plan.n_valid[0]]).all()
    with pytest.raises(artifact.PlannerRefusal, match="arm_length_out_of_range"):
        frozen.plan("1-1", ctx, [0.45, 0.30], q0)


def test_stage_rerun_recording_verifies(stage_root: Path) -> None:
    rrd = stage_root / "reports/rerun/export.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 0
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_stage_rejects_bad_params(tmp_path: Path) -> None:
    params = yaml.safe_load((Path(__file__).resolve().parents[2] / "params.yaml").read_text())
    params["export"]["workspace_margin_m"] = -1.0
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    proc = subprocess.run([sys.executable, "-m", "pipeline", "export", "--params",
                           str(tmp_path / "params.yaml")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "export.workspace_margin_m" in proc.stderr


def test_stage_rerun_recording_opens_on_a_case_with_the_residual(stage_root: Path) -> None:
    rrd = stage_root / "reports/rerun/export.rrd"
    blueprint = assert_opens_on_content(rrd)
    residuals = [v for v in blueprint.views.values() if v.origin.endswith("/residual")]
    assert residuals and all("artifact - pipeline [deg]" in v.name for v in residuals)
    assert len(driven_arms(rrd)) == len(residuals)


def test_parity_subjects_span_the_arm_table() -> None:
    from pipeline.export.stage import parity_subjects

    rng = np.random.default_rng(3)
    arms = rng.uniform(0.25, 0.4, (25, 2))
    total = arms.sum(1)
    for n in (2, 3, 5):
        picked = parity_subjects(arms, n)
        assert len(picked) == n and len(np.unique(picked, axis=0)) == n
        assert {total.min(), total.max()} <= set(picked.sum(1))  # both ends of the table
        assert all(any((row == arms).all(1)) for row in picked)  # rows of the table itself
    assert (parity_subjects(arms, 0) == arms).all() and (parity_subjects(arms, 99) == arms).all()
