"""End to end: the real DVC pipeline on the small profile, in a temporary copy of the repo.

One `dvc repro` builds simulate → … → export; the tests then check what its users rely on:
every stage's outputs, metrics and Rerun recording; a second `dvc repro` does nothing; a forced
re-run reproduces the data hashes; `dvc exp run -S` gives a second run that `dvc exp show
--json` compares with the first; the artifact is declared for `dvc artifacts get`.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from benchmarks import bench_pipeline
from pipeline.cli import STAGES
from tests.helpers.repo import VENV_BIN, copy_repo, run, small_profile

pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("e2e")]



@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    root = copy_repo(tmp_path_factory.mktemp("e2e") / "repo", small_profile())
    run(["dvc", "repro"], root, timeout=3600)
    # Commit the run like a data scientist would, so `dvc exp show` has a baseline to compare.
    run(["git", "add", "-A"], root)
    run(["git", "commit", "-qm", "repro on the small profile"], root)
    return root


def _lock_outs(root: Path, stage: str) -> dict[str, str]:
    lock = yaml.safe_load((root / "dvc.lock").read_text())
    return {o["path"]: o["md5"] for o in lock["stages"][stage]["outs"]}


def test_every_stage_writes_outputs_metrics_and_a_verified_recording(repo) -> None:
    for stage in STAGES:
        metrics = repo / "reports" / f"{stage}.json"
        if stage == "evaluate":
            metrics = repo / "reports" / "evaluation.json"
        if stage == "summarize":
            metrics = repo / "reports" / "summary.json"
        assert json.loads(metrics.read_text()), f"{metrics} is empty"
        rrd = repo / "reports" / "rerun" / f"{stage}.rrd"
        proc = run([str(VENV_BIN / "rerun"), "rrd", "verify", str(rrd)], repo)
        assert proc.returncode == 0
        assert (repo / "reports" / "logs" / f"{stage}.log").stat().st_size > 0
    # `make bench`'s rebuild figure is read from these logs' first and last lines (it raises on
    # a log with fewer than two).
    for stage in STAGES:
        bench_pipeline.stage_seconds(repo / "reports" / "logs" / f"{stage}.log")
    trials = (repo / "data/sim/trials.csv").read_text().strip().splitlines()
    assert len(trials) - 1 == 3 * 8 * 2  # three tasks x 8 positions x 2 repetitions
    ingest = json.loads((repo / "reports/ingest.json").read_text())
    assert ingest["trials_out"] == ingest["trials_in"] == 48
    manifest = json.loads((repo / "data/planner/manifest.json").read_text())
    assert manifest["joints"] == ["sAA", "sFE", "sIE", "eFE", "wPS"]
    report = (repo / "reports/report.md").read_text()
    for figure in sorted((repo / "reports/figures").glob("*.png")):
        assert figure.name in report


def test_second_repro_is_a_no_op_and_forced_runs_reproduce_hashes(repo) -> None:
    status = run(["dvc", "status", "--json"], repo).stdout
    assert json.loads(status) == {}, status
    again = run(["dvc", "repro"], repo).stdout
    for stage in STAGES:
        assert f"Running stage '{stage}'" not in again, again
    before = {s: _lock_outs(repo, s) for s in ("simulate", "ingest", "fit", "train")}
    run(["dvc", "repro", "--force", "--single-item", "simulate"], repo, timeout=1800)
    assert _lock_outs(repo, "simulate")["data/sim"] == before["simulate"]["data/sim"]
    run(["dvc", "repro", "--force", "--single-item", "train"], repo, timeout=1800)
    assert _lock_outs(repo, "train")["data/models"] == before["train"]["data/models"]


def test_exp_run_with_another_train_param_is_compared_by_exp_show(repo) -> None:
    hidden = int(yaml.safe_load((repo / "params.yaml").read_text())["train"]["hidden"])
    run(["dvc", "exp", "run", "-n", "wider", "-S", f"train.hidden={hidden + 2}"], repo,
        timeout=3600)
    shown = json.loads(run(["dvc", "exp", "show", "--json"], repo).stdout)
    runs = []

    def collect(node) -> None:
        if isinstance(node, dict):
            data = node.get("data")
            if isinstance(data, dict) and "metrics" in data and "params" in data:
                runs.append(data)
            for value in node.values():
                collect(value)
        elif isinstance(node, list):
            for value in node:
                collect(value)

    collect(shown)
    hiddens = set()
    for data in runs:
        evaluation = data["metrics"].get("reports/evaluation.json", {}).get("data")
        params = data["params"]["params.yaml"]["data"]
        if evaluation:
            assert set(evaluation["ca_success_rate"]) == {"dmp", "ik_jacobian", "ik_swivel"}
            hiddens.add(params["train"]["hidden"])
    assert {hidden, hidden + 2} <= hiddens, json.dumps(shown)[:4000]
    diff = json.loads(run(["dvc", "metrics", "diff", "--json"], repo).stdout)
    assert isinstance(diff, dict)
    artifacts = yaml.safe_load((repo / "dvc.yaml").read_text())["artifacts"]
    assert artifacts["exo-lbd-planner"]["type"] == "model"
