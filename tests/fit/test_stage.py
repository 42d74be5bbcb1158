"""The `fit` stage end to end on a small synthetic interim dataset (after `segment`)."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.core import dmp
from pipeline.core.kinematics import JOINTS
from pipeline.fit import stage as fit_stage
from pipeline.segment import stage as segment_stage
from tests.helpers.params import write_params
from tests.helpers.repo import VENV_BIN
from tests.helpers.rrd import assert_opens_on_content
from tests.helpers.segment_data import write_interim

BASIS_COLUMNS = ["subtask", "joint", "n_kernels", "centres", "widths", "alpha_x", "alpha_q",
                 "beta_q", "tau", "mode", "amplitude", "critical_points"]
DMP_COLUMNS = ["trial_id", "task", "position_index", "repetition", "subtask", "joint", "q0", "g",
               "tau", "mode", "scale", "weights", "rmse", "critical_points"]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fit")
    write_interim(root, seed=5, positions=2, repetitions=2)
    # A dropout inside one subtask: that demonstration must be skipped, not learnt from.
    path = root / "interim" / "data" / "drink-p00-r1.parquet"
    truth = pd.read_parquet(root / "raw" / "truth" / "boundaries.parquet")
    span = truth[(truth["trial_id"] == "drink-p00-r1") & (truth["subtask"] == "1-2")].iloc[0]
    trial = pd.read_parquet(path)
    trial["gap"] = trial["t"].between(span["t_start"] + 0.3, span["t_start"] + 0.5)
    trial.to_parquet(path, index=False)
    folders = {k: root / k for k in ("interim", "segments", "fit", "reports")}
    folders["recordings"] = root / "raw"  # the synthetic truth lives there
    params = write_params(root / "params.yaml", paths=folders, segment={"n_jobs": 1},
                          fit={"n_jobs": 1, "sweep_kernels": [5, 20]})
    assert segment_stage.main(["--params", str(params)]) == 0
    assert fit_stage.main(["--params", str(params)]) == 0
    return root


def test_tables_follow_the_contract(fitted):
    basis = pd.read_parquet(fitted / "fit" / "basis.parquet")
    table = pd.read_parquet(fitted / "fit" / "dmp.parquet")
    assert list(basis.columns) == BASIS_COLUMNS
    assert list(table.columns) == DMP_COLUMNS
    assert len(basis) == 11 * len(JOINTS)  # one basis per (subtask, joint)
    assert not basis.duplicated(["subtask", "joint"]).any()
    assert table["trial_id"].nunique() == 12  # 3 tasks x 2 positions x 2 repetitions
    assert table.groupby(["trial_id", "subtask"]).size().eq(len(JOINTS)).all()
    pairs = set(zip(table["trial_id"], table["subtask"], strict=True))
    assert len(pairs) == 4 * 4 + 4 * 4 + 4 * 3 - 1
    assert ("drink-p00-r1", "1-2") not in pairs  # the subtask with a data gap
    assert set(basis["mode"]) <= {"goal", "amplitude"}
    assert (table["weights"].map(len) == 20).all() and (basis["centres"].map(len) == 20).all()
    # The mode and scale of every row follow its basis.
    merged = table.merge(basis[["subtask", "joint", "mode", "amplitude"]],
                         on=["subtask", "joint"], suffixes=("", "_basis"))
    assert (merged["mode"] == merged["mode_basis"]).all()
    goal = merged["mode"] == "goal"
    assert np.allclose(merged.loc[goal, "scale"], merged.loc[goal, "g"] - merged.loc[goal, "q0"])
    assert np.allclose(merged.loc[~goal, "scale"], merged.loc[~goal, "amplitude"])


def test_a_row_reproduces_its_demonstration(fitted):
    # Rebuild one demonstration from the tables alone, as the planner will.
    basis = pd.read_parquet(fitted / "fit" / "basis.parquet")
    table = pd.read_parquet(fitted / "fit" / "dmp.parquet")
    row = table[(table["subtask"] == "1-1") & (table["joint"] == "sFE")].iloc[0]
    b = basis[(basis["subtask"] == "1-1") & (basis["joint"] == "sFE")].iloc[0]
    consts = dmp.DMPConstants(b["alpha_q"], b["beta_q"], b["alpha_x"])
    one = dmp.Basis(np.asarray([b["centres"]]), np.asarray([b["widths"]]), consts)
    seg = pd.read_parquet(fitted / "segments" / "boundaries.parquet")
    span = seg[(seg["trial_id"] == row["trial_id"]) & (seg["subtask"] == "1-1")].iloc[0]
    demo = pd.read_parquet(fitted / "interim" / "data" / f"{row['trial_id']}.parquet")
    inside = (demo["t"] >= span["t_start"]) & (demo["t"] <= span["t_end"])
    s = (demo.loc[inside, "t"].to_numpy() - span["t_start"]) / row["tau"]
    maps = dmp.linear_rollout_maps(one, np.linspace(0, 1, 1001))
    rec = dmp.reconstruct(maps, s, np.array([row["q0"]]), np.array([row["g"]]),
                          row["scale"] * np.asarray([row["weights"]]))[:, 0]
    err = np.sqrt(np.mean((rec - demo.loc[inside, "sFE"].to_numpy()) ** 2))
    assert err == pytest.approx(row["rmse"], abs=math.radians(0.02))
    assert err < math.radians(0.3)


def test_metrics_and_kernel_sweep(fitted):
    metrics = json.loads((fitted / "reports" / "fit.json").read_text())
    assert metrics["rmse_deg_median"] <= 0.3
    assert metrics["n_demonstrations_skipped_gap"] == 1
    sweep = pd.read_csv(fitted / "reports" / "fit_kernels.csv")
    assert list(sweep.columns) == ["n_kernels", "critical_rmse_deg", "uniform_rmse_deg",
                                   "uniform_eq7_rmse_deg"]
    assert list(sweep["n_kernels"]) == [5, 20]
    assert (sweep["critical_rmse_deg"] < sweep["uniform_rmse_deg"]).all()
    row20 = sweep[sweep["n_kernels"] == 20].iloc[0]
    assert row20["critical_rmse_deg"] == pytest.approx(metrics["rmse_deg_median"], rel=1e-9)


def test_rrd_verifies(fitted):
    rrd = fitted / "reports" / "rerun" / "fit.rrd"
    proc = subprocess.run([str(VENV_BIN / "rerun"), "rrd", "verify", str(rrd)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_malformed_fit_params_fail_before_work(tmp_path):
    from pipeline.core.params import ParamsError

    params = write_params(tmp_path / "params.yaml", fit={"critical_kinds": ["inflections"]})
    with pytest.raises(ParamsError, match=r"fit\.critical_kinds"):
        fit_stage.main(["--params", str(params)])


def test_recording_opens_on_content_and_logs_the_skipped_demonstration(fitted):
    from pipeline import viewcheck

    rrd = fitted / "reports" / "rerun" / "fit.rrd"
    assert_opens_on_content(rrd)
    assert viewcheck.read_entities(rrd)["/logs"].rows["time"] == 1  # the gap, not "no warnings"
