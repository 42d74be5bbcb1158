"""The `simulate` stage on a small profile: data/sim per contracts.md, read back with rosbags'
AnyReader and mcap, deterministic to the byte, and a Rerun recording that verifies."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from pipeline.simulate import stage as simulate
from tests.helpers.params import small_scene
from tests.helpers.rrd import assert_opens_on_content, driven_arms

# The module's fixtures are costly: one worker builds them once (not one per worker).
pytestmark = pytest.mark.xdist_group("simulate-stage")

ROOT = Path(__file__).resolve().parents[2]
RERUN = Path(sys.executable).parent / "rerun"


def _small_params(path: Path) -> Path:
    raw = small_scene(yaml.safe_load((ROOT / "params.yaml").read_text()))
    raw["protocol"]["positions_per_task"] = 2
    raw["protocol"]["repetitions"] = 2
    raw["sim"]["n_jobs"] = 1
    raw["rerun"]["sample_trials_per_task"] = 1
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _run(tmp: Path) -> tuple[Path, Path]:
    params = _small_params(tmp / "params.yaml")
    out, reports = tmp / "raw", tmp / "reports"
    raw = yaml.safe_load(params.read_text())
    raw["paths"].update({"sim": str(out), "recordings": str(out), "reports": str(reports)})
    params.write_text(yaml.safe_dump(raw, sort_keys=False))
    rc = simulate.main(["--params", str(params)])
    assert rc == 0
    return out, reports


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def run_twice(tmp_path_factory) -> tuple[Path, Path, Path]:
    a = tmp_path_factory.mktemp("a")
    b = tmp_path_factory.mktemp("b")
    out_a, reports = _run(a)
    out_b, _ = _run(b)
    return out_a, out_b, reports


@pytest.fixture(scope="module")
def raw(run_twice) -> Path:
    return run_twice[0]


def test_same_seed_same_bytes(run_twice) -> None:
    out_a, out_b, _ = run_twice
    da, db = _digests(out_a), _digests(out_b)
    assert da.keys() == db.keys()
    differ = [k for k in da if da[k] != db[k]]
    assert not differ, f"files differ between two runs: {differ}"


def test_layout_and_manifest_follow_the_contract(raw: Path) -> None:
    manifest = pd.read_csv(raw / "trials.csv")
    assert list(manifest.columns) == simulate.MANIFEST_COLUMNS
    assert len(manifest) == 3 * 2 * 2 and manifest.trial_id.is_unique
    assert set(manifest.task) == {"drink", "pour", "shap"}
    assert sorted(set(manifest.repetition)) == [1, 2]
    kinds = {"bag": 0, "db3": 0, "mcap": 0}
    for row in manifest.itertuples():
        nesm, imu = raw / row.nesm_path, raw / row.imu_path
        assert imu.is_file() and imu.suffix == ".mcap"
        if nesm.suffix == ".bag":
            kinds["bag"] += 1
        else:
            assert (nesm / "metadata.yaml").is_file()
            kinds["db3" if list(nesm.glob("*.db3")) else "mcap"] += 1
    assert all(v == 4 for v in kinds.values()), kinds  # every reader path runs
    for name in ("train_positions", "eval_positions", "gca_subjects"):
        assert (raw / "scene" / f"{name}.parquet").is_file()
    scene = json.loads((raw / "scene/scene.json").read_text())
    assert {"table_z", "mouth", "rest", "grasp_offset", "tracker_to_base"} <= scene.keys()
    joints = pd.read_parquet(raw / "truth/joints.parquet")
    assert list(joints.columns) == ["trial_id", "t", "sAA", "sFE", "sIE", "eFE", "wPS"]
    bounds = pd.read_parquet(raw / "truth/boundaries.parquet")
    assert list(bounds.columns) == ["trial_id", "subtask", "t_start", "t_end"]
    assert (bounds.t_end > bounds.t_start).all()
    clock = pd.read_parquet(raw / "truth/clock.parquet")
    assert {"trial_id", "offset_s", "drift_ppm"} <= set(clock.columns)
    assert (clock.offset_s.abs() <= 0.5).all() and (clock.drift_ppm.abs() <= 50).all()
    objects = pd.read_parquet(raw / "truth/objects.parquet")
    assert list(objects.columns) == ["trial_id", "object", "x", "y", "z"]
    assert set(joints.trial_id) == set(manifest.trial_id) == set(clock.trial_id)


def _rate(stamps: list[int]) -> float:
    return 1e9 / float(np.median(np.diff(np.sort(stamps))))


def test_nesm_logs_read_back_with_counts_rates_topics_and_types(raw: Path) -> None:
    manifest = pd.read_csv(raw / "trials.csv")
    bounds = pd.read_parquet(raw / "truth/boundaries.parquet")
    joints = pd.read_parquet(raw / "truth/joints.parquet")
    store = get_typestore(Stores.ROS2_HUMBLE)
    for row in manifest.itertuples():
        duration = joints[joints.trial_id == row.trial_id].t.max()
        with AnyReader([raw / row.nesm_path], default_typestore=store) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            objs = {"drink": ["glass"], "pour": ["bottle", "glass"],
                    "shap": ["sphere", "target"]}[row.task]
            assert types == {"/nesm/joint_states": "sensor_msgs/msg/JointState",
                             "/nesm/events": "std_msgs/msg/String",
                             **{f"/optitrack/{o}/pose": "geometry_msgs/msg/PoseStamped"
                                for o in objs}}
            stamps: dict[str, list[int]] = {t: [] for t in types}
            events, names = [], set()
            for conn, _, data in reader.messages():
                msg = reader.deserialize(data, conn.msgtype)
                if conn.topic == "/nesm/events":
                    events.append(msg.data)
                    continue
                stamps[conn.topic].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
                if conn.topic == "/nesm/joint_states":
                    names.add(tuple(msg.name))
        assert names == {("sAA", "sFE", "sIE", "eFE")}
        js = stamps["/nesm/joint_states"]
        assert _rate(js) == pytest.approx(200.0, rel=0.01)
        nominal = duration * 200 + 1
        assert 0.97 * nominal < len(js) < 1.01 * nominal  # ~0.5 % dropped, a few duplicated
        for o in objs:
            assert _rate(stamps[f"/optitrack/{o}/pose"]) == pytest.approx(30.0, rel=0.02)
        subtasks = bounds[bounds.trial_id == row.trial_id].subtask.tolist()
        assert events == [f"{k}:{s}" for s in subtasks for k in ("start", "end")]


def test_imu_logs_read_back_with_mcap(raw: Path) -> None:
    manifest = pd.read_csv(raw / "trials.csv")
    clock = pd.read_parquet(raw / "truth/clock.parquet").set_index("trial_id")
    for row in manifest.itertuples():
        with (raw / row.imu_path).open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            topics = {c.topic for c in summary.channels.values()}
            assert topics == {"/imu/forearm", "/imu/hand"}
            assert {s.name for s in summary.schemas.values()} == {"sensor_msgs/msg/Imu"}
            stamps: dict[str, list[int]] = {t: [] for t in topics}
            acc = []
            for _, channel, message, ros in reader.iter_decoded_messages():
                stamps[channel.topic].append(message.log_time)
                acc.append([ros.linear_acceleration.x, ros.linear_acceleration.y,
                            ros.linear_acceleration.z])
        for t in topics:
            assert _rate(stamps[t]) == pytest.approx(100.0, rel=0.01)
        # the IMU logger's clock starts before the NESM trial start by lead - offset
        t0 = clock.loc[row.trial_id, "nesm_t0_ns"]
        first = min(min(v) for v in stamps.values())
        expected = -0.6 * (1 + clock.loc[row.trial_id, "drift_ppm"] * 1e-6) + clock.loc[
            row.trial_id, "offset_s"]
        assert (first - t0) / 1e9 == pytest.approx(expected, abs=0.05)
        g = np.linalg.norm(np.array(acc), axis=1)
        assert np.median(g) == pytest.approx(9.81, abs=0.5)  # gravity in the accelerometer


def test_report_counts(run_twice) -> None:
    _, _, reports = run_twice
    metrics = json.loads((reports / "simulate.json").read_text())
    assert metrics["n_trials"] == 12
    assert metrics["trials_per_format"] == {"ros1": 4, "ros2_sqlite3": 4, "ros2_mcap": 4}
    assert 0.002 < metrics["drop_rate"] < 0.01
    assert metrics["duplicated"] > 0


def test_rerun_recording_verifies(run_twice) -> None:
    _, _, reports = run_twice
    rrd = reports / "rerun" / "simulate.rrd"
    assert rrd.stat().st_size > 10_000
    proc = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_malformed_params_fail_before_work(tmp_path: Path) -> None:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["sim"]["nesm"]["rate_hz"] = -5
    raw["paths"].update({"sim": str(tmp_path / "raw"), "recordings": str(tmp_path / "raw"),
                         "reports": str(tmp_path / "reports")})
    bad = tmp_path / "params.yaml"
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match=r"sim\.nesm\.rate_hz"):
        simulate.main(["--params", str(bad)])
    assert not (tmp_path / "raw").exists()


@pytest.mark.parametrize(("hi", "fails"), [(0.53, True), (0.60, True), (0.52, False)])
def test_a_workspace_beyond_the_volunteers_reach_fails_before_work(tmp_path: Path, hi: float,
                                                                   fails: bool) -> None:
    """The small volunteer (0.28 + 0.25 = 0.53 m) with targets up to 0.53 m: refused before a
    trial is simulated (the motor model used to refuse its first trial minutes later)."""
    from pipeline.core.errors import ParamsError
    from pipeline.core.params import load_params, stage_sections

    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["subject"].update({"upper_arm_m": 0.28, "forearm_m": 0.25})
    raw["protocol"]["workspace"]["distance_m"]["hi"] = hi
    raw["paths"].update({"sim": str(tmp_path / "raw"), "recordings": str(tmp_path / "raw"),
                         "reports": str(tmp_path / "reports")})
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    params = load_params(path, stage_sections(simulate.PARAMS, simulate.SECTIONS))
    if not fails:
        simulate.check_workspace_within_reach(params)
        return
    with pytest.raises(ParamsError, match=r"protocol\.workspace\.distance_m\.hi.*0\.48"):
        simulate.main(["--params", str(path)])
    assert not (tmp_path / "raw").exists()


def test_rerun_recording_opens_on_each_trial_with_its_urdf_arm(run_twice) -> None:
    _, _, reports = run_twice
    rrd = reports / "rerun" / "simulate.rrd"
    blueprint = assert_opens_on_content(rrd)
    trials = {v.name.split(":")[0] for v in blueprint.views.values() if v.kind == "3D"}
    assert len(trials) == 3  # one trial per task (rerun.sample_trials_per_task = 1)
    assert driven_arms(rrd) == sorted(f"/trials/{t}/scene/arm" for t in trials)
