"""Finite but impossible samples quarantine the trial, naming the stream, the time and the rule.

Each rule of `pipeline.ingest.plausibility` (and the stamp rules of the readers) on a clean
synthetic stream with one fault injected; then the stage's own path on simulated ROS 1 bags:
the 1e306 velocity that was blamed on ``/imu/forearm``, and a seeded sweep of single-bit flips in
joint positions (the full sweep is ``benchmarks/bench_ingest_bitflips.py``).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from benchmarks.bitflips import locate_joint_states, sweep
from pipeline.core.params import Limits
from pipeline.core.tasks import TASKS
from pipeline.ingest import stage as ingest
from pipeline.ingest.params import IngestParams
from pipeline.ingest.plausibility import PlausibilityLimits, check_imu, check_nesm
from pipeline.ingest.readers import (
    ImuRecording,
    NesmRecording,
    RecordingError,
    Stream,
    _finish_stream,
    read_imu,
    read_nesm,
)
from pipeline.ingest.trial import assemble_trial
from pipeline.simulate import stage as simulate
from tests.helpers.params import small_scene
from tests.helpers.repo import ROOT

PARAMS = yaml.safe_load((ROOT / "params.yaml").read_text())
CFG = IngestParams.model_validate(PARAMS["ingest"])
LIMITS = PlausibilityLimits.from_params(
    Limits.model_validate(PARAMS["limits"]).mechanical_deg.as_array_rad()[:4], CFG.plausibility)
NAMES = ["sAA", "sFE", "sIE", "eFE"]
T0 = 1_555_000_000 * 10**9
JS = "/nesm/joint_states"


def _joints(n: int = 400, rate: float = 200.0) -> Stream:
    t = np.arange(n) / rate
    centre = np.array([-0.6, -0.6, -0.3, 1.0])
    q = centre + 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    v = np.repeat((0.3 * np.pi * np.cos(2 * np.pi * 0.5 * t))[:, None], 4, axis=1)
    stamp = T0 + np.round(t * 1e9).astype(np.int64)
    return Stream(JS, stamp, stamp + 1_000_000,
                  {"position": q, "velocity": v, "effort": np.zeros_like(q)})


def _pose(n: int = 60) -> Stream:
    stamp = T0 + np.round(np.arange(n) / 30 * 1e9).astype(np.int64)
    p = np.tile([0.4, 0.1, -0.3], (n, 1))
    return Stream("/optitrack/glass/pose", stamp, stamp + 1_000_000,
                  {"position": p, "orientation": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))})


def _imu_stream(seg: str, n: int = 200) -> Stream:
    stamp = T0 + np.round(np.arange(n) / 100 * 1e9).astype(np.int64)
    return Stream(f"/imu/{seg}", stamp, stamp.copy(), {
        "orientation": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        "angular_velocity": np.full((n, 3), 0.5),
        "linear_acceleration": np.tile([0.0, 0.0, 9.81], (n, 1)),
    })


def _nesm(joints: Stream | None = None, pose: Stream | None = None) -> NesmRecording:
    return NesmRecording("nesm/t.bag", "ros1", NAMES, joints or _joints(), [],
                         {"glass": pose or _pose()})


def _imu(**streams: Stream) -> ImuRecording:
    base = {"forearm": _imu_stream("forearm"), "hand": _imu_stream("hand")}
    return ImuRecording("imu/t.mcap", {**base, **streams})


def _with(stream: Stream, field: str, k: int, j: int, value: float) -> Stream:
    fields = {name: v.copy() for name, v in stream.fields.items()}
    fields[field][k, j] = value
    return dataclasses.replace(stream, fields=fields)


def _fails(fn, *args) -> RecordingError:
    with pytest.raises(RecordingError) as info:
        fn(*args)
    return info.value


def test_clean_streams_pass() -> None:
    check_nesm(_nesm(), LIMITS)
    check_imu(_imu(), LIMITS)


@pytest.mark.parametrize(("field", "value", "rule"), [
    ("position", np.deg2rad(-123.0), "joint_range"),   # sFE beyond -90 - 5 deg
    ("position", np.deg2rad(20.0), "joint_range"),     # sFE beyond 0 + 5 deg
    ("velocity", np.deg2rad(700.0), "joint_speed"),
    ("velocity", 1e306, "joint_speed"),
    ("position", ("+", 1.5), "position_velocity"),     # +1.5 deg: in range, no speed limit hit
    ("velocity", ("+", 300.0), "position_velocity"),   # +300 deg/s on one sample
    ("velocity", ("+", 100.0), "velocity_difference"),  # +100 deg/s: v dt / 2 is only 0.25 deg
])
def test_joint_rules_name_topic_time_and_rule(field: str, value, rule: str) -> None:
    joints = _joints()
    k, j = 150, 1
    if isinstance(value, tuple):
        value = joints.fields[field][k, j] + np.deg2rad(value[1])
    err = _fails(check_nesm, _nesm(_with(joints, field, k, j, value)), LIMITS)
    assert err.rule == rule and err.topic == JS
    assert err.time_ns in (int(joints.stamp_ns[k]), int(joints.stamp_ns[k + 1]))
    assert f"{(err.time_ns - T0) / 1e9:.4f} s" in err.reason and "sFE" in err.reason


def test_a_jump_faster_than_the_speed_limit_is_a_jump() -> None:
    joints = _joints()
    q = joints.fields["position"].copy()
    q[200:, 3] += np.deg2rad(8.0)  # a step: 8 deg in 5 ms, velocities say nothing of it
    err = _fails(check_nesm, _nesm(dataclasses.replace(joints, fields={**joints.fields,
                                                                        "position": q})), LIMITS)
    assert err.rule == "joint_jump" and "eFE" in err.reason
    assert err.time_ns == int(joints.stamp_ns[200])


def test_long_gaps_are_not_integrated_but_still_bounded_by_speed() -> None:
    joints = _joints()
    keep = np.ones(len(joints.stamp_ns), bool)
    keep[100:120] = False  # 100 ms without samples: the trapezoid rule does not apply
    gap = Stream(JS, joints.stamp_ns[keep], joints.log_ns[keep],
                 {k: v[keep] for k, v in joints.fields.items()})
    check_nesm(_nesm(gap), LIMITS)


@pytest.mark.parametrize(("seg", "field", "axis", "value", "rule"), [
    ("forearm", "angular_velocity", 2, np.deg2rad(2100.0), "imu_gyro_range"),
    ("hand", "angular_velocity", 0, -np.deg2rad(5000.0), "imu_gyro_range"),
    ("hand", "linear_acceleration", 1, 170.0, "imu_accel_range"),
    ("forearm", "orientation", 3, 1.01, "quaternion_norm"),
])
def test_imu_rules_blame_the_sensor_that_is_bad(seg: str, field: str, axis: int, value: float,
                                                rule: str) -> None:
    stream = _with(_imu_stream(seg), field, 77, axis, value)
    err = _fails(check_imu, _imu(**{seg: stream}), LIMITS)
    assert (err.rule, err.topic, err.time_ns) == (rule, f"/imu/{seg}", int(stream.stamp_ns[77]))


def test_a_teleporting_object_and_a_bad_object_quaternion_are_flagged() -> None:
    pose = _with(_pose(), "position", 30, 0, 2.4)
    err = _fails(check_nesm, _nesm(pose=pose), LIMITS)
    assert (err.rule, err.topic) == ("object_jump", "/optitrack/glass/pose")
    err = _fails(check_nesm, _nesm(pose=_with(_pose(), "orientation", 3, 3, 0.5)), LIMITS)
    assert err.rule == "quaternion_norm"


def test_a_stamp_far_from_its_log_time_is_corrupt() -> None:
    joints = _joints()
    stamp = joints.stamp_ns.copy()
    stamp[-1] += 2 * 10**9  # a flipped seconds bit: the trial would end 2 s later
    err = _fails(check_nesm, _nesm(dataclasses.replace(joints, stamp_ns=stamp)), LIMITS)
    assert err.rule in ("stamp_latency", "position_velocity", "joint_jump")
    latency_only = dataclasses.replace(_imu_stream("hand"))
    latency_only.log_ns[10] += 3 * 10**9
    err = _fails(check_imu, _imu(hand=latency_only), LIMITS)
    assert (err.rule, err.topic) == ("stamp_latency", "/imu/hand")


def test_stamps_out_of_order_beyond_transport_reordering_are_refused() -> None:
    js = _joints()
    stamp = js.stamp_ns.copy()
    stamp[[50, 51]] = stamp[[51, 50]]  # 5 ms: a transport reorder, sorted back
    out = _finish_stream("f", JS, stamp, js.log_ns, js.fields, 20_000_000)
    assert out.n_reordered == 1 and np.all(np.diff(out.stamp_ns) > 0)
    stamp = js.stamp_ns.copy()
    stamp[60] -= 50_000_000
    err = _fails(_finish_stream, "f", JS, stamp, js.log_ns, js.fields, 20_000_000)
    assert (err.rule, err.topic) == ("stamp_order", JS)


def test_a_duplicate_stamp_with_other_values_is_not_a_transport_duplicate() -> None:
    js = _joints()
    idx = np.r_[np.arange(100), 99, np.arange(100, 400)]  # message 99 twice
    fields = {k: v[idx].copy() for k, v in js.fields.items()}
    out = _finish_stream("f", JS, js.stamp_ns[idx], js.log_ns[idx], fields, 20_000_000)
    assert out.n_duplicates == 1
    fields["position"][100, 2] += 1e-3
    err = _fails(_finish_stream, "f", JS, js.stamp_ns[idx], js.log_ns[idx], fields, 20_000_000)
    assert (err.rule, err.time_ns) == ("duplicate_stamp", int(js.stamp_ns[99]))


# ------------------------------------------------------------------ on simulated ROS 1 bags


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """Three simulated ROS 1 trials (one per task) with their IMU logs."""
    root = tmp_path_factory.mktemp("plausibility")
    params = small_scene(yaml.safe_load((ROOT / "params.yaml").read_text()))
    params["protocol"].update({"positions_per_task": 1, "repetitions": 1})
    params["sim"].update({"n_jobs": 1, "formats": ["ros1"]})
    params["rerun"]["enabled"] = False
    params["paths"].update({"sim": "sim", "recordings": "sim"})
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    cwd = Path.cwd()
    os.chdir(root)
    try:
        assert simulate.main(["--params", "params.yaml"]) == 0
    finally:
        os.chdir(cwd)
    return root / "sim"


def _process(raw: Path, row: pd.Series, data_dir: Path):
    data_dir.mkdir(parents=True, exist_ok=True)
    return ingest.process_trial(row.to_dict(), raw, data_dir, CFG, None, False, LIMITS)


def test_clean_simulated_trials_are_not_quarantined(world: Path, tmp_path: Path) -> None:
    manifest = pd.read_csv(world / "trials.csv")
    for _, row in manifest.iterrows():
        res = _process(world, row, tmp_path)
        assert "quarantine" not in res, res["quarantine"]


def _corrupt_copy(world: Path, dest: Path, row: pd.Series, field: str, message: int,
                  joint: int, value: float) -> Path:
    data, targets = locate_joint_states(world / row["nesm_path"], JS)
    at = targets[message].offsets[field] + 8 * joint
    corrupt = bytearray(data)
    corrupt[at:at + 8] = np.array([value], "<f8").tobytes()
    for rel in (row["nesm_path"], row["imu_path"]):
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
    (dest / row["nesm_path"]).write_bytes(bytes(corrupt))
    (dest / row["imu_path"]).write_bytes((world / row["imu_path"]).read_bytes())
    return dest


def test_a_huge_nesm_velocity_is_blamed_on_the_nesm_stream(world: Path, tmp_path: Path) -> None:
    """Issue #14: velocity 1e306 was quarantined as an /imu/forearm alignment failure."""
    row = pd.read_csv(world / "trials.csv").iloc[0]
    raw = _corrupt_copy(world, tmp_path / "raw", row, "velocity", 300, 1, 1e306)
    res = _process(raw, row, tmp_path / "out")
    reason = res["quarantine"]
    assert (reason.topic, reason.rule) == (JS, "joint_speed")
    assert reason.file.endswith(row["nesm_path"])
    # The cause of the wrong blame: the clock estimate saw a non-finite NESM speed and the error
    # was always attributed to the IMU. Without the plausibility rules it now names the NESM.
    nesm = read_nesm(raw / row["nesm_path"], CFG, TASKS[row["task"]].objects)
    imu = read_imu(raw / row["imu_path"], CFG)
    err = _fails(assemble_trial, nesm, imu, CFG)
    assert err.topic == JS and err.file.endswith(row["nesm_path"])


def test_single_bit_flips_over_one_degree_are_flagged_in_99_percent(world: Path) -> None:
    manifest = pd.read_csv(world / "trials.csv")
    result = sweep(world, manifest, CFG, LIMITS, n_tries=240, seed=14)
    big = result["moved_over_1deg"]
    assert big["tries"] >= 40, result  # about a fifth of the 64 bits move a value by > 1 deg
    assert big["rate"] >= 0.99, result["missed"]
    assert result["blamed_the_joint_stream"] == 1.0
    assert result["trials"] == 3


@pytest.mark.parametrize("rate", [100.0, 200.0, 500.0, 1000.0])
def test_the_velocity_rule_holds_at_every_rig_rate_and_still_catches_a_glitch(rate) -> None:
    """Stamp jitter (0.2 ms sd, the simulated rig's) and encoder quantisation are fixed in
    seconds and degrees: over two samples of a 1 kHz rig they alone exceed the tolerance at
    200 deg/s, so the difference spans `velocity_window_s`. A clean jittered stream passes at
    every rate; one velocity sample off by +100 deg/s is still refused."""
    n = int(3.0 * rate)
    t = np.arange(n) / rate
    amplitude, freq = np.array([0.1, 0.5, 0.1, 0.3]), 1.1  # sFE peaks at 3.5 rad/s, 200 deg/s
    phase = 2 * np.pi * freq * t[:, None]
    q = np.array([-0.6, -0.6, -0.3, 1.0]) + amplitude * np.sin(phase)
    v = amplitude * 2 * np.pi * freq * np.cos(phase)
    quantum = 2 * np.pi / 2**14
    q = np.round(q / quantum) * quantum
    stamp = T0 + np.round((t + np.random.default_rng(3).normal(0.0, 0.2e-3, n)) * 1e9)
    order = np.argsort(stamp, kind="stable")  # as the readers sort a stream by its stamps
    stamp, q, v = stamp[order].astype(np.int64), q[order], v[order]
    clean = Stream(JS, stamp, stamp + 1_000_000,
                   {"position": q, "velocity": v, "effort": np.zeros_like(q)})
    check_nesm(_nesm(clean), LIMITS)
    k = n // 3
    glitch = _with(clean, "velocity", k, 1, v[k, 1] + np.deg2rad(100.0))
    err = _fails(check_nesm, _nesm(glitch), LIMITS)
    # At 100 Hz the glitch moves the trapezoid sum by 0.5 deg: that rule refuses it first.
    assert err.rule == ("position_velocity" if rate < 200 else "velocity_difference")
    assert err.time_ns in (int(stamp[k]), int(stamp[k + 1]))
