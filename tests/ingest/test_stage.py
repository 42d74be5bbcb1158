"""The ingest stage end to end on a small simulated dataset, clean and with damaged trials.

Also: a bad manifest refuses the stage before any output exists; a stage over the quarantine
limit leaves no `data/interim`; every quarantine is counted; not one byte of the recordings
changes.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.core import schema
from pipeline.ingest import stage as ingest
from pipeline.ingest.errors import IngestError, ManifestError
from pipeline.simulate import stage as simulate
from tests.helpers.params import small_scene
from tests.helpers.recordings import sha256_tree
from tests.helpers.repo import ROOT, VENV_BIN
from tests.helpers.rrd import assert_opens_on_content

# The module's fixtures are costly: one worker builds them once (not one per worker).
pytestmark = pytest.mark.xdist_group("ingest-stage")


def _params(root: Path, **ingest_overrides) -> Path:
    params = small_scene(yaml.safe_load((ROOT / "params.yaml").read_text()))
    params["protocol"]["positions_per_task"] = 1
    params["protocol"]["repetitions"] = 2
    params["sim"]["n_jobs"] = 1
    params["ingest"]["n_jobs"] = 1
    params["ingest"].update(ingest_overrides)
    params["rerun"]["sample_trials_per_task"] = 1
    params["paths"].update({"sim": "data/sim", "recordings": "data/sim"})
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ingest")
    _params(root)
    cwd = Path.cwd()
    try:
        import os

        os.chdir(root)
        assert simulate.main(["--params", "params.yaml"]) == 0
    finally:
        os.chdir(cwd)
    return root


def _run(root: Path, monkeypatch) -> int:
    monkeypatch.chdir(root)
    return ingest.main(["--params", "params.yaml"])


def test_clean_dataset_is_ingested_whole_and_scored(dataset: Path, monkeypatch) -> None:
    before = sha256_tree(dataset / "data/sim")
    assert _run(dataset, monkeypatch) == 0
    assert sha256_tree(dataset / "data/sim") == before  # not one byte of the recordings
    metrics = json.loads((dataset / "reports/ingest.json").read_text())
    assert metrics["trials_in"] == metrics["trials_out"] == 6
    assert metrics["quarantined"] == 0 and metrics["quarantined_by_rule"] == {}
    assert metrics["recordings"] == {"folder": "data/sim", "source": "simulated",
                                     "entries": len(list((dataset / "data/sim").rglob("*"))),
                                     "unchanged": True}
    assert set(metrics["formats"]) == {"ros1", "ros2_sqlite3", "ros2_mcap"}
    sim = json.loads((dataset / "reports/simulate.json").read_text())
    assert metrics["messages"]["duplicated"] == sim["duplicated"]
    assert abs(metrics["messages"]["dropped"] - sim["dropped"]) <= 0.05 * sim["dropped"] + 3
    rmse = metrics["wps_rmse_deg"]
    assert rmse["smoothed"] < 1.0 and rmse["smoothed"] < rmse["raw"]
    assert rmse["smoothed_over_raw"] <= 0.5  # issue 16's target: the filter halves the error
    assert metrics["clock"]["alignment_error_ms"]["max"] < 10.0
    interim = dataset / "data/interim"
    info = json.loads((interim / "meta/info.json").read_text())
    assert info["rate_hz"] == 100.0 and info["n_trials"] == 6
    episodes = pd.read_parquet(interim / "meta/episodes.parquet")
    schema.check_table(episodes, schema.EPISODES, "episodes")
    truth = pd.read_parquet(dataset / "data/sim/truth/objects.parquet")
    for row in truth.itertuples():  # objects in the base frame: tracker transform applied
        ep = episodes.set_index("trial_id").loc[row.trial_id]
        got = np.array([ep[f"{row.object}_{a}"] for a in "xyz"])
        assert np.linalg.norm(got - [row.x, row.y, row.z]) < 0.005
    for tid in episodes["trial_id"]:
        table = pd.read_parquet(interim / f"data/{tid}.parquet")
        schema.check_table(table, schema.TRIAL, tid, extra=[], finite=True)
        assert np.allclose(np.diff(table["t"]), 0.01)
    events = pd.read_parquet(interim / "meta/events.parquet")
    assert set(events["trial_id"]) == set(episodes["trial_id"])
    stats = json.loads((interim / "meta/stats.json").read_text())
    assert set(stats) >= {"sAA", "wPS", "wPS_raw"}
    rrd = dataset / "reports/rerun/ingest.rrd"
    proc = subprocess.run([str(VENV_BIN / "rerun"), "rrd", "verify", str(rrd)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert_opens_on_content(rrd)


def _copy(raw: Path, rel: str, stem: str) -> str:
    """Copy the recording `rel` (a file or a ROS 2 bag folder) to `stem` + its suffix."""
    src = raw / rel
    dst = f"{stem}{src.suffix}"
    if src.is_dir():
        shutil.copytree(src, raw / dst)
    else:
        shutil.copy(src, raw / dst)
    return dst


def _damaged(dataset: Path, dest: Path) -> Path:
    shutil.copytree(dataset / "data/sim", dest / "data/sim")
    raw = dest / "data/sim"
    manifest = pd.read_csv(raw / "trials.csv")
    ros1 = manifest[manifest["nesm_path"].str.endswith(".bag")].iloc[0]
    drink = manifest[manifest["task"] == "drink"].iloc[0]
    shap = manifest[manifest["task"] == "shap"].iloc[0]
    rows = []
    # 1. a truncated ROS 1 bag
    trunc = ros1.copy()
    trunc["trial_id"] = "bad-truncated"
    trunc["nesm_path"] = "nesm/bad-truncated.bag"
    trunc["imu_path"] = _copy(raw, ros1["imu_path"], "imu/bad-truncated")
    data = (raw / ros1["nesm_path"]).read_bytes()
    (raw / trunc["nesm_path"]).write_bytes(data[: len(data) // 3])
    rows.append(trunc)
    # 2. an IMU log of another trial (another task), copied under this trial's name: cannot be
    # aligned (two rows may not name one file: the manifest check refuses that)
    wrong = drink.copy()
    wrong["trial_id"] = "bad-imu"
    wrong["nesm_path"] = _copy(raw, drink["nesm_path"], "nesm/bad-imu")
    wrong["imu_path"] = _copy(raw, shap["imu_path"], "imu/bad-imu")
    rows.append(wrong)
    # 3. a manifest row without files
    ghost = drink.copy()
    ghost["trial_id"] = "bad-ghost"
    ghost["nesm_path"], ghost["imu_path"] = "nesm/ghost.bag", "imu/ghost.mcap"
    rows.append(ghost)
    pd.concat([manifest, pd.DataFrame(rows)], ignore_index=True).to_csv(raw / "trials.csv",
                                                                      index=False)
    # 4. a recording without a manifest row
    shutil.copy(raw / ros1["nesm_path"], raw / "nesm/orphan.bag")
    return dest


def test_bad_trials_are_quarantined_with_reasons_and_the_rest_goes_on(
        dataset: Path, tmp_path: Path, monkeypatch) -> None:
    root = _damaged(dataset, tmp_path)
    _params(root, max_quarantine_fraction=0.9)
    before = sha256_tree(root / "data/sim")
    assert _run(root, monkeypatch) == 0
    assert sha256_tree(root / "data/sim") == before
    metrics = json.loads((root / "reports/ingest.json").read_text())
    assert (metrics["trials_in"], metrics["trials_out"], metrics["quarantined"]) == (10, 6, 4)
    # Every reason carries its rule (issue 31: integrity and clock failures were "unspecified").
    assert metrics["quarantined_by_rule"] == {"manifest_files": 1, "orphan": 1,
                                              "unreadable": 1, "clock_correlation": 1}
    reasons = json.loads((root / "reports/ingest_quarantine.json").read_text())["reasons"]
    assert len(reasons) == metrics["quarantined"]  # every quarantine counted, once
    # ... and a time, or says it is about the whole file.
    assert all(r["at"] == "whole file" and r["time_ns"] is None for r in reasons), reasons
    by_trial = {r["trial_id"]: r for r in reasons}
    assert set(by_trial) == {"bad-truncated", "bad-imu", "bad-ghost", "orphan"}
    assert by_trial["bad-truncated"]["file"].endswith("bad-truncated.bag")
    assert "cannot be aligned" in by_trial["bad-imu"]["reason"]
    assert by_trial["bad-imu"]["topic"] == "/imu/forearm"
    assert "without files" in by_trial["bad-ghost"]["reason"]
    assert "without a manifest row" in by_trial["orphan"]["reason"]
    assert len(list((root / "data/interim/data").glob("*.parquet"))) == 6


def test_too_many_quarantined_trials_fail_the_stage_and_leave_no_interim(
        dataset: Path, tmp_path: Path, monkeypatch) -> None:
    root = _damaged(dataset, tmp_path)
    _params(root, max_quarantine_fraction=0.1)
    stale = root / "data/interim/meta"
    stale.mkdir(parents=True)  # an older run's output: superseded, must not survive either
    (stale / "info.json").write_text("{}")
    with pytest.raises(IngestError, match="max_quarantine_fraction"):
        _run(root, monkeypatch)
    assert "max_quarantine_fraction" in (root / "reports/logs/ingest.log").read_text()
    assert not (root / "data/interim").exists()
    assert sorted(p.name for p in (root / "data").iterdir()) == ["sim"]  # no temp sibling
    metrics = json.loads((root / "reports/ingest.json").read_text())  # the why is reported
    assert metrics["quarantined"] == 4


def _edit_manifest(root: Path, changes: dict[tuple[int, str], str]) -> None:
    path = root / "data/sim/trials.csv"
    manifest = pd.read_csv(path, dtype=str, keep_default_na=False)
    for (row, column), value in changes.items():
        manifest.loc[row, column] = value
    manifest.to_csv(path, index=False)


@pytest.mark.parametrize("changes", [
    {(0, "trial_id"): "../../escaped"},
    {(1, "trial_id"): "../../raw/truth/joints"},
    {(0, "nesm_path"): "/etc/passwd"},
    {(0, "upper_arm_m"): "nan"},
    {(2, "forearm_m"): "-0.3"},
    {(1, "upper_arm_m"): "0"},
    {(0, "repetition"): "-4"},
    {(0, "position_index"): "999"},
    {(3, "trial_id"): ""},
])
def test_a_bad_manifest_refuses_before_any_output(dataset: Path, tmp_path: Path, monkeypatch,
                                                  changes) -> None:
    root = tmp_path
    shutil.copytree(dataset / "data/sim", root / "data/sim")
    _params(root)
    _edit_manifest(root, changes)
    before = sha256_tree(root / "data")
    with pytest.raises(ManifestError) as info:
        _run(root, monkeypatch)
    ((row, column),) = changes
    assert f"trials.csv:{row + 2} [{column}]" in str(info.value)
    assert sha256_tree(root / "data") == before  # nothing created, nothing changed
    assert not (root / "data/escaped.parquet").exists()
    assert not (root / "reports/ingest.json").exists()


def test_duplicate_ids_are_refused_and_named(dataset: Path, tmp_path: Path,
                                             monkeypatch) -> None:
    root = tmp_path
    shutil.copytree(dataset / "data/sim", root / "data/sim")
    _params(root)
    manifest = pd.read_csv(root / "data/sim/trials.csv")
    dup = manifest.iloc[[0]].assign(nesm_path="nesm/copy.bag", imu_path="imu/copy.mcap")
    pd.concat([manifest, dup]).to_csv(root / "data/sim/trials.csv", index=False)
    with pytest.raises(ManifestError, match=r"trials.csv:8 \[trial_id\]: .* duplicates the id "
                                            r"of line 2"):
        _run(root, monkeypatch)
    assert not (root / "data/interim").exists()
