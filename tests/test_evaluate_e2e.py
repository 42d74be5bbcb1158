"""End to end (issue 7): two `dvc exp run`s on the small profile in a temporary copy of the repo,
differing in a train parameter; `dvc exp show --json` must hold both runs' evaluation metrics."""

from __future__ import annotations

import json

import pytest
import yaml

from tests.conftest import ROOT, copy_repo, run, small_profile

pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("e2e")]


def _evaluation_metrics(node, found: list) -> None:
    """Collect every `reports/evaluation.json` metrics payload in `dvc exp show --json`."""
    if isinstance(node, dict):
        metrics = node.get("metrics")
        if isinstance(metrics, dict) and "reports/evaluation.json" in metrics:
            payload = metrics["reports/evaluation.json"]
            found.append(payload.get("data", payload) if isinstance(payload, dict) else payload)
        for value in node.values():
            _evaluation_metrics(value, found)
    elif isinstance(node, list):
        for value in node:
            _evaluation_metrics(value, found)


def test_dvc_exp_runs_compare_evaluation_metrics(tmp_path):
    dvc_yaml = ROOT / "dvc.yaml"
    if not dvc_yaml.is_file() or "evaluate" not in yaml.safe_load(dvc_yaml.read_text()).get(
            "stages", {}):
        pytest.skip("dvc.yaml has no evaluate stage yet")
    if not (ROOT / "tests/profiles/small.yaml").is_file():
        pytest.skip("tests/profiles/small.yaml not found")
    repo = copy_repo(tmp_path / "repo", small_profile())
    hidden = yaml.safe_load((repo / "params.yaml").read_text())["train"].get("hidden", 10)
    run(["dvc", "exp", "run", "-n", "base"], repo, timeout=3600)
    run(["dvc", "exp", "run", "-n", "other", "-S", f"train.hidden={int(hidden) + 2}"], repo,
        timeout=3600)
    shown = json.loads(run(["dvc", "exp", "show", "--json"], repo).stdout)
    found: list = []
    _evaluation_metrics(shown, found)
    runs = [m for m in found if isinstance(m, dict) and "ca_success_rate" in m]
    assert len(runs) >= 2, json.dumps(shown)[:3000]
    for metrics in runs:
        assert set(metrics["ca_success_rate"]) == {"dmp", "ik_jacobian", "ik_swivel"}
        assert metrics["cycle_time_ms"]["dmp"] > 0
