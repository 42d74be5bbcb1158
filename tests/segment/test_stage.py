"""The `segment` stage end to end on a small synthetic interim dataset."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.segment import stage
from tests.helpers.params import write_params
from tests.helpers.repo import VENV_BIN
from tests.helpers.rrd import assert_opens_on_content
from tests.helpers.segment_data import write_interim


@pytest.fixture(scope="module")
def segmented(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("segment")
    write_interim(root, seed=3, positions=2, repetitions=2)
    folders = {k: root / k for k in ("interim", "segments", "reports")}
    folders["recordings"] = root / "raw"  # the synthetic truth lives there
    params = write_params(root / "params.yaml", paths=folders, segment={"n_jobs": 1})
    rc = stage.main(["--params", str(params)])
    assert rc == 0
    return root


def test_outputs_follow_the_contract(segmented):
    for name in ("boundaries.parquet", "all_methods.parquet"):
        df = pd.read_parquet(segmented / "segments" / name)
        assert list(df.columns) == ["trial_id", "task", "subtask", "t_start", "t_end", "method"]
        assert (df["t_end"] > df["t_start"]).all()
    used = pd.read_parquet(segmented / "segments" / "boundaries.parquet")
    assert set(used["method"]) == {"events"}  # the synthetic logs carry triggers
    assert used.groupby("trial_id").size().eq(4).sum() == 8  # drink and pour: 4 subtasks
    assert used.groupby("trial_id").size().eq(3).sum() == 4  # shap: 3


def test_metrics_meet_the_issue_targets(segmented):
    metrics = json.loads((segmented / "reports" / "segment.json").read_text())
    for method in ("events", "kinematic", "used"):
        m = metrics["vs_truth"][method]
        assert m["trials_right_count_fraction"] == 1.0
        assert m["boundary_error_median_ms"] <= 30.0
        assert m["boundary_error_p95_ms"] <= 100.0
    assert metrics["agreement_events_vs_kinematic"]["pairs"] == 44


def test_rrd_verifies(segmented):
    rrd = segmented / "reports" / "rerun" / "segment.rrd"
    proc = subprocess.run([str(VENV_BIN / "rerun"), "rrd", "verify", str(rrd)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_kinematic_only_when_the_log_has_no_events(tmp_path):
    write_interim(tmp_path, seed=4, positions=1, repetitions=1, tasks=("shap",), events=False)
    folders = {k: tmp_path / k for k in ("interim", "segments", "reports")}
    folders["recordings"] = tmp_path / "raw"  # the synthetic truth lives there
    params = write_params(tmp_path / "params.yaml", paths=folders, segment={"n_jobs": 1})
    params_raw = yaml.safe_load(params.read_text())
    params_raw["rerun"]["enabled"] = False
    params.write_text(yaml.safe_dump(params_raw, sort_keys=False))
    stage.main(["--params", str(params)])
    used = pd.read_parquet(tmp_path / "segments" / "boundaries.parquet")
    assert set(used["method"]) == {"kinematic"} and len(used) == 3


def test_malformed_params_fail_before_work(tmp_path):
    from pipeline.core.params import ParamsError

    params = write_params(tmp_path / "params.yaml", segment={"on_fraction": 0.01})
    with pytest.raises(ParamsError, match="segment"):
        stage.main(["--params", str(params)])


def test_recording_opens_on_content(segmented):
    assert_opens_on_content(segmented / "reports" / "rerun" / "segment.rrd")
