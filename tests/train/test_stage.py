"""The `train` stage end to end on a small synthetic `fit` output."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml

from pipeline.core.params import ParamsError
from pipeline.train import stage as train
from tests.helpers.rrd import assert_opens_on_content
from tests.helpers.train_data import copy_dataset, make_dataset, write_dataset

# The module's fixtures are costly: one worker builds them once (not one per worker).
pytestmark = pytest.mark.xdist_group("train-stage")


@contextmanager
def _in(path: Path):
    cwd, threads = os.getcwd(), torch.get_num_threads()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(cwd)
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("train_src"), make_dataset())


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory) -> Path:
    root = copy_dataset(dataset, tmp_path_factory.mktemp("train_run"))
    with _in(root):
        assert train.main([]) == 0
    return root


def test_stage_writes_its_outputs(run):
    for rel in ("data/models/networks.pt", "data/models/split.parquet", "reports/train.json",
                "reports/rerun/train.rrd", "reports/train_live/metrics.json",
                "reports/train_live/plots/metrics/lm/val_mse.tsv",
                "reports/train_live/plots/metrics/adam/val_mse.tsv", "reports/logs/train.log",
                "reports/train_curves/lm.csv", "reports/train_curves/adam.csv"):
        assert (run / rel).is_file(), rel
    report = json.loads((run / "reports/train.json").read_text())
    s = report["summary"]
    for key in ("goal_error_deg_median", "goal_error_deg_p95", "trajectory_rmse_deg_median",
                "weight_r2_test_median", "lm_val_mse", "adam_val_mse", "lm_wall_s",
                "adam_wall_s", "adaptation_error_mm_max"):
        assert isinstance(s[key], float), key
    assert len(report["networks"]) == 55
    assert {"train_mse", "val_mse", "test_mse"} <= set(report["networks"]["1-1/sAA"])
    assert s["planner_parity_rad"] < 1e-12
    assert set(report["adaptation"]) >= {"output", "input", "loops", "default_mode"}
    # Loop 0 is the unadapted volunteer network; the corrections must improve on it.
    out = report["adaptation"]["output"]
    assert out["loops_2"]["max"] < out["loops_0"]["max"]
    ad = report["adaptation"]
    assert ad["default_mode"] == "swivel"
    assert ad["swivel"]["goal_within_mechanical_limits"] == 1.0
    # every case but the refusals the reference sweep confirms is within 10 mm, no false refusal
    assert s["adaptation_error_mm_max"] < 10.0 and s["adaptation_false_refusals"] == 0
    assert ad["unreachable"]["reference_unreachable"] == s["adaptation_unreachable"]
    # reach subtasks only: the rest subtasks are scored in joint space
    assert set(ad["swivel"]["per_subtask"]).isdisjoint({"1-4", "2-4", "3-3"})
    assert set(ad["rest_subtasks"]) == {"1-4", "2-4", "3-3"}
    for entry in ad["rest_subtasks"].values():
        assert entry["goal_vs_rest_deg"]["max"] == 0.0  # the goal is the rest posture itself
        assert entry["plan_end_vs_rest_deg"]["max"] < 1.0
    assert s["adaptation_cases"] == ad["swivel"]["reach_subtasks"]["n"]
    assert s["adaptation_unreachable"] == ad["unreachable"]["n"]
    nets = torch.load(run / "data/models/networks.pt", weights_only=True)
    assert len(nets["rest_posture_rad"]) == 5


def test_networks_file_follows_the_contract(run):
    nets = torch.load(run / "data/models/networks.pt", weights_only=True)
    assert nets["format"] == "exo-lbd-networks/1"
    one = nets["subtasks"]["2-2"]
    assert one["context_columns"] == ["bottle_x", "bottle_y", "bottle_z", "glass_x", "glass_y",
                                      "glass_z"]
    # The profile's 2 restarts of M = 6 averaged: one network of 12 hidden units per joint.
    assert nets["hidden"] == 12
    assert one["W1"].shape == (5, 12, 6) and one["W2"].shape == (5, 9, 12)
    assert one["W1"].dtype == torch.float64
    # Inputs per subtask (`Subtask.inputs`): reaching the sphere from rest sees only the sphere.
    assert nets["subtasks"]["3-1"]["context_columns"] == ["sphere_x", "sphere_y", "sphere_z"]
    assert nets["subtasks"]["3-1"]["W1"].shape[2] == 3
    for key in ("b1", "b2", "x_mean", "x_std", "y_mean", "y_std"):
        assert torch.isfinite(one[key]).all()


def test_no_position_or_trial_in_two_parts(run):
    parts = pd.read_parquet(run / "data/models/split.parquet")
    assert list(parts.columns) == ["task", "position_index", "part"]
    assert not parts.duplicated(["task", "position_index"]).any()
    assert set(parts["part"]) == {"train", "val", "test"}
    episodes = pd.read_parquet(run / "data/interim/meta/episodes.parquet")
    merged = episodes.merge(parts, on=["task", "position_index"], how="left")
    assert merged["part"].notna().all()
    assert merged.groupby(["task", "position_index"])["part"].nunique().max() == 1


def test_rerun_recording_verifies(run):
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run([str(rerun), "rrd", "verify", str(run / "reports/rerun/train.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_retraining_reproduces_the_weights_bit_for_bit(run, dataset, tmp_path):
    root = copy_dataset(dataset, tmp_path)
    with _in(root):
        assert train.main([]) == 0
    a = torch.load(run / "data/models/networks.pt", weights_only=True)
    b = torch.load(root / "data/models/networks.pt", weights_only=True)
    for subtask, tensors in a["subtasks"].items():
        for key, value in tensors.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(value, b["subtasks"][subtask][key]), (subtask, key)
    pd.testing.assert_frame_equal(pd.read_parquet(run / "data/models/split.parquet"),
                                  pd.read_parquet(root / "data/models/split.parquet"))


def test_missing_input_names_the_file(dataset, tmp_path):
    root = copy_dataset(dataset, tmp_path)
    (root / "data/fit/dmp.parquet").unlink()
    with _in(root), pytest.raises(train.TrainInputError, match=r"data/fit/dmp.parquet.*not found"):
        train.main([])


def test_missing_column_names_file_and_column(dataset, tmp_path):
    root = copy_dataset(dataset, tmp_path)
    path = root / "data/fit/basis.parquet"
    pd.read_parquet(path).drop(columns="widths").to_parquet(path)
    with _in(root), pytest.raises(train.TrainInputError, match=r"basis.parquet.*'widths'"):
        train.main([])


def test_damaged_files_give_clear_errors(dataset, tmp_path):
    root = copy_dataset(dataset, tmp_path)
    (root / "data/fit/dmp.parquet").write_bytes(b"PAR1 not really")
    with _in(root), pytest.raises(train.TrainInputError, match="cannot be read as Parquet"):
        train.main([])
    root2 = copy_dataset(dataset, tmp_path / "b")
    (root2 / "data/sim/scene/scene.json").write_text("{not json")
    with _in(root2), pytest.raises(train.TrainInputError, match=r"scene.json.*not valid JSON"):
        train.main([])


def test_non_finite_targets_are_refused(dataset, tmp_path):
    root = copy_dataset(dataset, tmp_path)
    path = root / "data/fit/dmp.parquet"
    df = pd.read_parquet(path)
    df.loc[5, "g"] = float("nan")
    df.to_parquet(path)
    with _in(root), pytest.raises(ValueError, match="non-finite"):
        train.main([])


def test_malformed_params_fail_before_any_work(dataset, tmp_path):
    root = copy_dataset(dataset, tmp_path)
    params = yaml.safe_load((root / "params.yaml").read_text())
    params["train"]["hidden"] = 0
    params["train"]["lm"]["warp"] = 3
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    with _in(root), pytest.raises(ParamsError) as err:
        train.main([])
    assert "train.hidden" in str(err.value) and "train.lm.warp" in str(err.value)
    assert not (root / "reports").exists() and not (root / "data/models").exists()


def test_report_states_each_target_and_the_goal_error_floors(run):
    rep = json.loads((run / "reports/train.json").read_text())
    targets, s = rep["targets"], rep["summary"]
    assert targets["goal_error_reference"] == "position mean of the test demonstrations"
    assert targets["goal_error_p95_deg"]["value"] == s["goal_error_vs_position_mean_deg_p95"]
    for key in ("goal_error_median_deg", "goal_error_p95_deg", "trajectory_rmse_median_deg"):
        t = targets[key]
        assert t["met"] == (t["value"] <= t["target"])
    t = targets["adaptation_error_max_mm"]
    assert t["met"] == (t["value"] < t["target"])
    lm = rep["lm_vs_adam"]
    assert targets["lm_lower_val_loss_in_less_time_than_adam"] == (
        lm["lm"]["val_mse"] < lm["adam"]["val_mse"] and lm["lm"]["wall_s"] < lm["adam"]["wall_s"])
    # The noise floor is the leave-one-out floor scaled by sqrt((n - 1) / n) < 1, row by row.
    assert 0 < s["goal_noise_floor_deg_p95"] < s["goal_repetition_floor_deg_p95"]
    floor = (s["goal_vs_position_mean_floor_deg_median"], s["goal_vs_position_mean_floor_deg_p95"])
    assert 0 < floor[0] < floor[1]


def test_recording_opens_on_the_loss_curves_and_has_a_tab_per_test_trial(run):
    blueprint = assert_opens_on_content(run / "reports/rerun/train.rrd")
    root = blueprint.containers[blueprint.root]
    tabs = blueprint.containers[root["contents"][0]]
    assert blueprint.containers[tabs["active_tab"]]["name"] == "loss curves"
    assert len(tabs["contents"]) >= 2


def test_the_networks_goal_error_stands_beside_a_gp_reference_on_the_same_split(run):
    """Same split, same scoring: the networks' test figures in `goal_reference` are the
    headline's, and the GP reference's floors are the networks' (the floor is the data's)."""
    rep = json.loads((run / "reports/train.json").read_text())
    ref, s = rep["goal_reference"], rep["summary"]
    nets, gp = ref["networks"], ref["gaussian_process"]
    assert nets["test"]["median_deg"] == pytest.approx(s["goal_error_vs_position_mean_deg_median"])
    assert nets["test"]["p95_deg"] == pytest.approx(s["goal_error_vs_position_mean_deg_p95"])
    assert nets["test"]["floor_median_deg"] == pytest.approx(
        s["goal_vs_position_mean_floor_deg_median"])
    for part in ("val", "test"):
        assert gp[part]["n"] == nets[part]["n"] > 0
        for q in ("median", "p95"):
            assert gp[part][f"floor_{q}_deg"] == nets[part][f"floor_{q}_deg"]
            assert gp[part][f"ratio_{q}"] == pytest.approx(
                gp[part][f"{q}_deg"] / gp[part][f"floor_{q}_deg"])
    assert s["goal_gp_error_vs_position_mean_deg_p95"] == gp["test"]["p95_deg"]
