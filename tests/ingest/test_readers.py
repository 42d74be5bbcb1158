"""Readers: every format reads back exactly; every kind of bad file becomes a reason, never a crash.

The files are real recordings written by `pipeline.simulate.writers` (or by rosbags directly when
the writer refuses the fault, e.g. NaN) and then damaged on disk.
"""

from __future__ import annotations

import ast
import dataclasses
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.typesys import Stores, get_typestore

from pipeline.ingest import bulk
from pipeline.ingest.readers import (
    RecordingError,
    read_imu,
    read_nesm,
    read_raw_bytes,
    salvage_mcap,
    sha256_path,
)
from pipeline.simulate.writers import (
    NESM_FORMATS,
    EventSeries,
    ImuLog,
    ImuSeries,
    JointStateSeries,
    NesmLog,
    PoseSeries,
    Topics,
    write_imu_mcap,
    write_nesm_log,
)
from tests.helpers.ingest_logs import CFG, NAMES, T0, _imu_log
from tests.helpers.params import ingest_params

MARKER = 0.123456789012345  # a value we can find in an uncompressed bag's bytes


def _nesm(n: int = 400, names=NAMES, stamp=None, log_ns=None) -> NesmLog:
    rng = np.random.default_rng(1)
    stamp = T0 + np.arange(n, dtype=np.int64) * 5_000_000 if stamp is None else stamp
    log_ns = stamp + 300_000 if log_ns is None else log_ns
    pos = rng.normal(size=(n, len(names)))
    pos[n // 2, 2 % len(names)] = MARKER
    js = JointStateSeries(tuple(names), stamp, log_ns, pos,
                          rng.normal(size=(n, len(names))), rng.normal(size=(n, len(names))))
    ev = EventSeries(np.array([stamp[3], stamp[-3]], dtype=np.int64), ("start:1-1", "end:1-1"))
    m = max(n // 7, 1)
    pst = T0 + np.arange(m, dtype=np.int64) * 33_333_333
    poses = {"glass": PoseSeries(pst, pst + 1000, rng.normal(size=(m, 3)),
                                 np.tile([0.0, 0.0, 0.0, 1.0], (m, 1)))}
    return NesmLog(js, ev, poses)


def _write(tmp_path: Path, fmt: str, log: NesmLog | None = None, topics=None) -> Path:
    path = tmp_path / ("trial.bag" if fmt == "ros1" else f"trial_{fmt}")
    return write_nesm_log(path, log or _nesm(), fmt, topics or Topics())  # type: ignore[arg-type]


def _storage(path: Path) -> Path:
    return path if path.is_file() else next(p for p in path.iterdir() if p.suffix != ".yaml")


def _reason(exc: pytest.ExceptionInfo) -> str:
    err = exc.value
    assert isinstance(err, RecordingError) and err.reason and err.file
    return str(err)


# ------------------------------------------------------------------------------ good files


@pytest.mark.parametrize("fmt", NESM_FORMATS)
def test_every_nesm_format_reads_back_exactly(tmp_path: Path, fmt: str) -> None:
    log = _nesm()
    rec = read_nesm(_write(tmp_path, fmt, log), CFG, ["glass"])
    assert rec.format == fmt
    np.testing.assert_array_equal(rec.joints.stamp_ns, log.joint_states.stamp_ns)
    np.testing.assert_array_equal(rec.joints.fields["position"], log.joint_states.position)
    np.testing.assert_array_equal(rec.joints.fields["velocity"], log.joint_states.velocity)
    np.testing.assert_array_equal(rec.poses["glass"].fields["position"],
                                  log.poses["glass"].position)
    assert [text for _, text in rec.events] == ["start:1-1", "end:1-1"]
    assert rec.counts["/nesm/joint_states"] == 400


def test_imu_log_reads_back_exactly(tmp_path: Path) -> None:
    log = _imu_log()
    rec = read_imu(write_imu_mcap(tmp_path / "imu.mcap", log, Topics()), CFG)
    assert rec.crc_checked
    for seg in ("forearm", "hand"):
        np.testing.assert_array_equal(rec.streams[seg].fields["orientation"],
                                      log.streams[seg].orientation)
        np.testing.assert_array_equal(rec.streams[seg].fields["linear_acceleration"],
                                      log.streams[seg].linear_acceleration)


def test_joint_order_follows_params_not_the_log(tmp_path: Path) -> None:
    log = _nesm(names=("eFE", "sAA", "sIE", "sFE"))
    rec = read_nesm(_write(tmp_path, "ros1", log), CFG, ["glass"])
    order = [("eFE", "sAA", "sIE", "sFE").index(j) for j in NAMES]
    np.testing.assert_array_equal(rec.joints.fields["position"],
                                  log.joint_states.position[:, order])


def _resent(log: NesmLog, idx: np.ndarray) -> NesmLog:
    """`log` with its joint-state messages at `idx` (sorted) sent again, values and all."""
    js = log.joint_states
    order = np.sort(np.concatenate([np.arange(len(js.stamp_ns)), idx]), kind="stable")
    js = dataclasses.replace(js, stamp_ns=js.stamp_ns[order], log_ns=js.log_ns[order],
                             position=js.position[order], velocity=js.velocity[order],
                             effort=js.effort[order])
    return dataclasses.replace(log, joint_states=js)


def test_duplicates_are_removed_and_counted(tmp_path: Path) -> None:
    log = _resent(_nesm(n=400), np.array([10, 200]))  # two re-sent messages
    rec = read_nesm(_write(tmp_path, "ros2_sqlite3", log), CFG, ["glass"])
    assert rec.joints.n_duplicates == 2
    assert np.all(np.diff(rec.joints.stamp_ns) > 0)


def test_a_same_stamp_message_with_other_values_is_refused(tmp_path: Path) -> None:
    log = _resent(_nesm(n=400), np.array([10]))
    log.joint_states.position[11, 0] += 0.5  # the second copy is not a copy
    with pytest.raises(RecordingError) as info:
        read_nesm(_write(tmp_path, "ros1", log), CFG, ["glass"])
    assert info.value.rule == "duplicate_stamp" and info.value.topic == "/nesm/joint_states"


@given(n=st.integers(1, 8), frame=st.text(max_size=12), ros1=st.booleans(),
       values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=8, max_size=8))
@settings(max_examples=40, deadline=None)
def test_bulk_decoder_matches_the_library(n, frame, ros1, values):
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    t = store.types
    header = t["std_msgs/msg/Header"]
    time = t["builtin_interfaces/msg/Time"]
    msgs, raws = [], []
    for i in range(3):
        kw = {"seq": i} if ros1 else {}
        msg = t["sensor_msgs/msg/JointState"](
            header=header(**kw, stamp=time(sec=100 + i, nanosec=7 * i), frame_id=frame),
            name=[f"j{k}" for k in range(n)], position=np.array(values[:n], float) + i,
            velocity=np.array(values[-n:], float), effort=np.zeros(n))
        ser = store.serialize_ros1 if ros1 else store.serialize_cdr
        msgs.append(msg)
        raws.append(bytes(ser(msg, "sensor_msgs/msg/JointState")))
    (group,) = bulk.decode_group(raws, np.arange(3), bulk.JOINT_STATE, ros1)
    for i, msg in enumerate(msgs):
        np.testing.assert_array_equal(group.arrays["position"][i], msg.position)
        np.testing.assert_array_equal(group.arrays["velocity"][i], msg.velocity)
        assert group.stamp_ns[i] == (100 + i) * 10**9 + 7 * i
    assert group.strings["name"] == [f"j{k}" for k in range(n)]


# ------------------------------------------------------------------------------- bad files


@pytest.mark.parametrize("fmt", NESM_FORMATS)
def test_truncated_nesm_log_is_a_reason(tmp_path: Path, fmt: str) -> None:
    path = _write(tmp_path, fmt)
    storage = _storage(path)
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError) as exc:
        read_nesm(path, CFG, ["glass"])
    _reason(exc)


def test_truncated_imu_log_says_what_can_be_salvaged(tmp_path: Path) -> None:
    path = write_imu_mcap(tmp_path / "imu.mcap", _imu_log(3000), Topics())
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(RecordingError) as exc:
        read_imu(path, CFG)
    assert "salvage" in _reason(exc)
    assert "recoverable" in salvage_mcap(path)


def test_corrupt_imu_chunk_fails_the_crc(tmp_path: Path) -> None:
    path = write_imu_mcap(tmp_path / "imu.mcap", _imu_log(3000), Topics())
    data = bytearray(path.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 16] = bytes(255 - b for b in data[mid:mid + 16])
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError) as exc:
        read_imu(path, CFG)
    _reason(exc)


def test_renamed_topic_is_a_reason_naming_the_topic(tmp_path: Path) -> None:
    path = _write(tmp_path, "ros2_mcap", topics=Topics(joint_states="/nesm/joint_state"))
    with pytest.raises(RecordingError) as exc:
        read_nesm(path, CFG, ["glass"])
    assert exc.value.topic == "/nesm/joint_states" and "missing" in _reason(exc)
    imu = write_imu_mcap(tmp_path / "imu.mcap", _imu_log(),
                         Topics(imu={"forearm": "/imu/forearm", "hand": "/imu/palm"}))
    with pytest.raises(RecordingError, match="hand IMU topic missing"):
        read_imu(imu, CFG)


def test_unknown_message_type_is_a_reason(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "strings.bag"
    with Rosbag1Writer(path) as writer:
        conn = writer.add_connection("/nesm/joint_states", "std_msgs/msg/String", typestore=store)
        for i in range(5):
            raw = store.serialize_ros1(store.types["std_msgs/msg/String"](data="x"),
                                       "std_msgs/msg/String")
            writer.write(conn, T0 + i, raw)
    with pytest.raises(RecordingError, match="message type 'std_msgs/msg/String'"):
        read_nesm(path, CFG, [])


@pytest.mark.parametrize("names", [("a", "b", "c", "d"), ("sAA", "sFE", "sIE")])
def test_wrong_joint_names_or_count_is_a_reason(tmp_path: Path, names) -> None:
    path = _write(tmp_path, "ros1", _nesm(names=names))
    with pytest.raises(RecordingError, match="joint names"):
        read_nesm(path, CFG, ["glass"])


def test_nan_sample_is_a_reason_with_its_time(tmp_path: Path) -> None:
    log = _nesm()
    path = _write(tmp_path, "ros1", log)  # ROS 1 bags are stored uncompressed
    data = path.read_bytes()
    marker = struct.pack("<d", MARKER)
    assert data.count(marker) == 1
    path.write_bytes(data.replace(marker, struct.pack("<d", float("nan"))))
    with pytest.raises(RecordingError, match="NaN or inf") as exc:
        read_nesm(path, CFG, ["glass"])
    assert exc.value.time_ns == int(log.joint_states.stamp_ns[200])


def test_timestamps_going_backwards_are_a_reason(tmp_path: Path) -> None:
    stamp = T0 + np.arange(400, dtype=np.int64) * 5_000_000
    arrival = stamp + 300_000  # the bag's receive time goes on...
    stamp[250:] -= 500_000_000  # ...while the NESM clock jumps back half a second
    path = _write(tmp_path, "ros2_sqlite3", _nesm(stamp=stamp, log_ns=arrival))
    with pytest.raises(RecordingError, match="backwards") as exc:
        read_nesm(path, CFG, ["glass"])
    assert exc.value.time_ns == int(stamp[250])


def test_empty_bag_is_a_reason(tmp_path: Path) -> None:
    log = _nesm()
    empty = NesmLog(JointStateSeries(NAMES, *(np.zeros(0, np.int64),) * 2,
                                     *(np.zeros((0, 4)),) * 3), log.events, log.poses)
    path = _write(tmp_path, "ros2_mcap", empty)
    with pytest.raises(RecordingError, match="no messages"):
        read_nesm(path, CFG, ["glass"])


def test_fewer_messages_than_the_metadata_count_is_a_reason(tmp_path: Path) -> None:
    path = _write(tmp_path, "ros2_sqlite3")
    meta_path = path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    for topic in meta["rosbag2_bagfile_information"]["topics_with_message_count"]:
        if topic["topic_metadata"]["name"] == "/nesm/joint_states":
            topic["message_count"] += 7
    meta_path.write_text(yaml.safe_dump(meta))
    with pytest.raises(RecordingError, match="metadata counts 407"):
        read_nesm(path, CFG, ["glass"])


def test_missing_recording_is_a_reason(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        read_nesm(tmp_path / "nope.bag", CFG, [])
    with pytest.raises(RecordingError, match="does not exist"):
        read_imu(tmp_path / "nope.mcap", CFG)


def test_every_file_is_hashed(tmp_path: Path) -> None:
    path = _write(tmp_path, "ros2_mcap")
    before = sha256_path(path)
    copy = shutil.copytree(path, tmp_path / "copy")
    assert sha256_path(copy) == before
    (copy / "metadata.yaml").write_text((copy / "metadata.yaml").read_text() + "\n")
    assert sha256_path(copy) != before


# ------------------------------------------------------------------------ third-party files


def _recordings(root: Path) -> list[Path]:
    files = [p for p in root.rglob("*") if p.is_file() and p.name not in ("README.md",
                                                                       "SHA256SUMS")
             and p.suffix != ".yaml"]
    dirs = [p.parent for p in root.rglob("metadata.yaml")]
    return sorted(files + dirs)


def test_every_thirdparty_recording_is_read_or_refused_with_a_reason(shared_thirdparty: Path):
    recordings = _recordings(shared_thirdparty)
    assert len(recordings) >= 25
    for path in recordings:
        for reader in (lambda p: read_nesm(p, CFG, ["glass"]), lambda p: read_imu(p, CFG)):
            try:
                rec = reader(path)
            except RecordingError as err:
                assert err.reason and err.file, path
                continue
            # Nothing here is an NESM or exo IMU log: a silent pass would be a bug.
            raise AssertionError(f"{path}: read as a valid recording: {rec}")


def test_thirdparty_bag_folder_that_silently_yields_nothing_is_caught(shared_thirdparty: Path):
    talker = shared_thirdparty / "ros2+rosbag2/rosbag2_py/test/resources/mcap/talker"
    cfg = ingest_params(topics={"joint_states": "/topic"},
                       msgtypes={"joint_state": ["std_msgs/msg/String"]})
    with pytest.raises(RecordingError, match="read 0 messages but the recording's"):
        read_nesm(talker, cfg, [])
    assert read_raw_bytes(talker / "talker.mcap")[0] == 20  # the bare file has them


def test_thirdparty_files_with_matching_topics_are_taken(shared_thirdparty: Path):
    # robot_localization's bags carry sensor_msgs/Imu on /imu/data: configured as "joint
    # states" they must be refused for their type, not crash or pass.
    bag = shared_thirdparty / "cra-ros-pkg+robot_localization/test/test2.bag"
    cfg = ingest_params(topics={"joint_states": "/imu/data"})
    with pytest.raises(RecordingError, match="message type 'sensor_msgs/msg/Imu'"):
        read_nesm(bag, cfg, [])


def test_thirdparty_legacy_jointstate_bag_is_taken_when_configured_for_it(shared_thirdparty):
    # Legacy roslib/Header definitions: AnyReader refuses them, the ROS 1 fallback reads them.
    legacy = shared_thirdparty / "ros+robot_state_publisher/test/joint_states_indexed.bag"
    cfg = ingest_params(topics={"joint_states": "joint_states"})
    with pytest.raises(RecordingError, match="do not match the configured") as exc:
        read_nesm(legacy, cfg, [])
    names = ast.literal_eval(str(exc.value).split("joint names ")[1].split(" do not")[0])
    rec = read_nesm(legacy, ingest_params(topics={"joint_states": "joint_states"},
                                         joint_names=names), [])
    assert rec.counts["joint_states"] == 1598
    assert rec.joints.fields["position"].shape == (1598 - rec.joints.n_duplicates, len(names))


@pytest.mark.parametrize("field", ["quat", "gyro", "accel"])
def test_inf_imu_sample_is_a_reason_with_its_time(tmp_path: Path, field: str,
                                                  monkeypatch) -> None:
    # Our writer refuses non-finite samples; a faulty logger does not: let this one through.
    from pipeline.simulate import writers as write

    monkeypatch.setattr(write, "_check_rows", lambda *args, **kwargs: None)
    log = _imu_log()
    hand = log.streams["hand"]
    arrays = {"quat": hand.orientation.copy(), "gyro": hand.angular_velocity.copy(),
              "accel": hand.linear_acceleration.copy()}
    arrays[field][120, 1] = np.inf
    streams = dict(log.streams)
    streams["hand"] = ImuSeries(hand.stamp_ns, hand.log_ns, arrays["quat"], arrays["gyro"],
                                arrays["accel"], frame_id=hand.frame_id)
    path = write_imu_mcap(tmp_path / "imu.mcap", ImuLog(streams), Topics())
    with pytest.raises(RecordingError, match="NaN or inf") as exc:
        read_imu(path, CFG)
    assert exc.value.topic == "/imu/hand"
    assert exc.value.time_ns == int(hand.stamp_ns[120])


def test_imu_timestamps_going_backwards_are_a_reason(tmp_path: Path) -> None:
    log = _imu_log()
    fore = log.streams["forearm"]
    stamp = fore.stamp_ns.copy()
    stamp[150:] -= 400_000_000
    streams = dict(log.streams)
    streams["forearm"] = ImuSeries(stamp, fore.log_ns, fore.orientation, fore.angular_velocity,
                                   fore.linear_acceleration,
                                   fore.frame_id)
    path = write_imu_mcap(tmp_path / "imu.mcap", ImuLog(streams), Topics())
    with pytest.raises(RecordingError, match="backwards") as exc:
        read_imu(path, CFG)
    assert exc.value.topic == "/imu/forearm"
    assert exc.value.time_ns == int(stamp[150])
