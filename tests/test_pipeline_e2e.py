"""End to end: the real DVC pipeline on the small profile, in a temporary copy of the repo.

One `dvc repro` builds simulate → … → export; the tests then check what its users rely on:
every stage's outputs, metrics and Rerun recording; a second `dvc repro` does nothing; a forced
re-run of a stage reproduces its data hashes; `dvc exp run -S` gives a second run that `dvc exp show
--json` compares with the first; the artifact is declared for `dvc artifacts get`. The world
sweep (`python -m pipeline worlds`) queues its experiments from the same committed run.
"""

from __future__ import annotations

import json
import sys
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


def test_every_declared_plot_renders_without_errors(repo) -> None:
    """`dvc plots show --json`, as a data scientist compares runs: every plot of dvc.yaml is
    rendered from the run's files, with data, and DVC reports no error (a field named in
    dvc.yaml that the CSV lacks is a `FieldNotFoundError` there, not a failure)."""
    shown = json.loads(run(["dvc", "plots", "show", "--json"], repo).stdout)
    assert not shown.get("errors"), shown.get("errors")
    declared = set()
    for entry in yaml.safe_load((repo / "dvc.yaml").read_text())["plots"]:
        declared |= set(entry)
    assert declared <= set(shown["data"]), sorted(declared - set(shown["data"]))
    for name in declared:
        for rendered in shown["data"][name]:
            assert rendered["type"] == "vega" and rendered["content"]["data"]["values"], name


def test_second_repro_is_a_no_op_and_a_forced_run_reproduces_the_hashes(repo) -> None:
    status = run(["dvc", "status", "--json"], repo).stdout
    assert json.loads(status) == {}, status
    again = run(["dvc", "repro"], repo).stdout
    for stage in STAGES:
        assert f"Running stage '{stage}'" not in again, again
    # A forced re-run through DVC gives the locked hashes again. One stage stands for all (fit:
    # parallel trials, pooled over workers); simulate and train, the costly ones, are re-run
    # for the same property byte for byte by tests/simulate/test_stage.py:
    # test_same_seed_same_bytes and tests/train/test_stage.py:
    # test_retraining_reproduces_the_weights_bit_for_bit.
    # (The data, not the Rerun recording: a recording's bytes differ from run to run.)
    before = _lock_outs(repo, "fit")["data/fit"]
    run(["dvc", "repro", "--force", "--single-item", "fit"], repo, timeout=1800)
    assert _lock_outs(repo, "fit")["data/fit"] == before


def _exp_runs(shown) -> list[dict]:
    """Every entry of ``dvc exp show --json`` that carries metrics and params (any nesting)."""
    runs = []

    def collect(node) -> None:
        if isinstance(node, dict):
            data = node.get("data")
            if isinstance(data, dict) and "metrics" in data and "params" in data:
                runs.append({"name": node.get("name"), **data})
            for value in node.values():
                collect(value)
        elif isinstance(node, list):
            for value in node:
                collect(value)

    collect(shown)
    return runs


def test_worlds_run_as_experiments_that_exp_show_and_metrics_diff_compare(repo) -> None:
    """`python -m pipeline worlds` queues real DVC experiments from the committed run: the
    default world (nothing changed) is restored from the cache, the other one (wider networks)
    reruns train and what follows it; `dvc exp show --json` compares the two and the aggregate
    reads both worlds' headline figures back from it. (A world of another seed or volunteer is
    the same mechanism with an earlier first stage: `tests/test_worlds.py` checks the overrides
    of every world of worlds.yaml, and `make worlds` runs them.)"""
    hidden = int(yaml.safe_load((repo / "params.yaml").read_text())["train"]["hidden"])
    worlds = {"worlds": [
        {"name": "default", "description": "small profile as is", "set": {}},
        {"name": "other", "description": "wider networks", "set": {"train.hidden": hidden + 2}},
    ]}
    (repo / "two-worlds.yaml").write_text(yaml.safe_dump(worlds, sort_keys=False))
    run(["git", "add", "-A"], repo)  # with the forced re-run's lock entry above
    run(["git", "commit", "-qm", "two worlds"], repo)
    proc = run([sys.executable, "-m", "pipeline", "worlds", "--worlds", "two-worlds.yaml",
                "--jobs", "1"], repo, check=False, timeout=3000)
    assert proc.returncode in (0, 1), proc.stderr[-4000:]  # 1: some figure missed its target
    agg = json.loads((repo / "reports/worlds.json").read_text())
    assert agg["worlds"]["default"]["ran"] and agg["worlds"]["other"]["ran"]
    assert agg["all_passed"] == (proc.returncode == 0)
    ingest = agg["figures"]["ingest_trials_quarantined"]["worlds"]
    assert set(ingest) == {"default", "other"}
    md = (repo / "reports/worlds.md").read_text()
    assert "| figure | target | default | other |" in md
    # The two worlds really differ where they should: the same fit, other networks.
    fit = agg["figures"]["fit_rmse_deg_median"]["worlds"]
    assert fit["default"]["value"] == fit["other"]["value"]
    goal = agg["figures"]["train_goal_error_deg_median"]["worlds"]
    assert goal["default"]["value"] != goal["other"]["value"]
    # The world without overrides is the committed run itself, figure for figure.
    summary = json.loads((repo / "reports/summary.json").read_text())
    for name, figure in agg["figures"].items():
        if isinstance(summary.get(name), int | float):
            assert figure["worlds"]["default"]["value"] == pytest.approx(summary[name]), name

    # exp show compares the experiments: each with its own params and evaluation.
    runs = _exp_runs(json.loads(run(["dvc", "exp", "show", "--json"], repo).stdout))
    hiddens = set()
    for data in runs:
        evaluation = data["metrics"].get("reports/evaluation.json", {}).get("data")
        if evaluation:
            assert set(evaluation["ca_success_rate"]) == {"dmp", "ik_jacobian", "ik_swivel"}
            hiddens.add(data["params"]["params.yaml"]["data"]["train"]["hidden"])
    assert {hidden, hidden + 2} <= hiddens, [r.get("name") for r in runs]
    diff = json.loads(run(["dvc", "metrics", "diff", "--json"], repo).stdout)
    assert isinstance(diff, dict)
    artifacts = yaml.safe_load((repo / "dvc.yaml").read_text())["artifacts"]
    assert artifacts["exo-lbd-planner"]["type"] == "model"

    # A commit after the sweep (HEAD moves): the worlds are still found from their baseline.
    baseline = run(["git", "rev-parse", "HEAD"], repo).stdout.strip()
    (repo / "NOTES.md").write_text("a later commit\n")
    run(["git", "add", "NOTES.md"], repo)
    run(["git", "commit", "-qm", "later"], repo)
    (repo / "reports/worlds.json").unlink()
    run([sys.executable, "-m", "pipeline", "worlds", "--worlds", "two-worlds.yaml",
         "--aggregate-only", baseline], repo, check=False)
    again = json.loads((repo / "reports/worlds.json").read_text())
    assert again["figures"] == agg["figures"]
    assert again["worlds"]["default"]["ran"] and again["worlds"]["other"]["ran"]
