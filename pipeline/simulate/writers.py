"""Writers for the raw recordings a rig produces: NESM bags (three formats) and the IMU MCAP.

The writers take plain numpy arrays (one row per message, times as int64 ns) and hold no policy:
what is dropped, duplicated or jittered is decided by the caller (`pipeline.simulate`). They write
exactly what a real rig writes, so the ingest readers cannot tell the simulator from the lab:

* NESM log, one of the formats of `pipeline.core.recording_formats` (written by its fields:
  ROS 1 with rosbags.rosbag1 and the Noetic message definitions, ROS 2 with rosbags.rosbag2 and
  the entry's storage plugin):
  - ``"ros1"``: a ROS 1 ``.bag``,
  - ``"ros2_sqlite3"``: a ROS 2 bag directory with sqlite3 storage (``metadata.yaml`` + ``.db3``),
  - ``"ros2_mcap"``: a ROS 2 bag directory with MCAP storage (``metadata.yaml`` + ``.mcap``),
  carrying ``sensor_msgs/msg/JointState``, ``std_msgs/msg/String`` events and one
  ``geometry_msgs/msg/PoseStamped`` topic per tracked object.
* IMU log: a standalone ROS 2 ``.mcap`` (profile ``ros2``, ``ros2msg`` schemas, CDR messages)
  written with `mcap.writer.Writer`, two ``sensor_msgs/msg/Imu`` topics.

Every file is a pure function of its inputs: no wall-clock time, host name or random id is
embedded (rosbags and mcap write only message times), so the same arrays give the same bytes.
"""

from __future__ import annotations

import functools
import heapq
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_typestore

from pipeline.core import recording_formats
from pipeline.core.sqlite_uri import uri_unsafe_chars
from pipeline.simulate.errors import WriteError

NesmFormat = str  # a name of `pipeline.core.recording_formats.FORMATS` with `written`
NESM_FORMATS: tuple[NesmFormat, ...] = recording_formats.written_names()

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
IMU = "sensor_msgs/msg/Imu"

# The IMU MCAP's library string is fixed so that the file does not change with package versions.
IMU_LIBRARY = "exo-lbd imu logger"


@dataclass(frozen=True)
class Topics:
    """Topic names of the NESM and IMU logs (``params.yaml: sim.topics``).

    ``object_pose`` is a pattern with an ``{object}`` field, e.g. ``/optitrack/{object}/pose``.
    ``imu`` maps a segment name (``forearm``, ``hand``) to its topic.
    """

    joint_states: str = "/nesm/joint_states"
    events: str = "/nesm/events"
    object_pose: str = "/optitrack/{object}/pose"
    imu: Mapping[str, str] = field(
        default_factory=lambda: {"forearm": "/imu/forearm", "hand": "/imu/hand"}
    )

    def pose_topic(self, obj: str) -> str:
        return self.object_pose.format(object=obj)


@dataclass(frozen=True)
class JointStateSeries:
    """JointState messages: ``stamp_ns``/``log_ns`` (N,) int64, ``position`` etc. (N, J)."""

    names: tuple[str, ...]
    stamp_ns: np.ndarray  # header.stamp, the NESM clock
    log_ns: np.ndarray  # bag receive time (header stamp + transport latency)
    position: np.ndarray  # rad
    velocity: np.ndarray  # rad/s
    effort: np.ndarray  # N m
    frame_id: str = ""


@dataclass(frozen=True)
class PoseSeries:
    """PoseStamped messages of one object: times (M,) int64 ns, position (M, 3) [m], orientation
    (M, 4) quaternions x, y, z, w (ROS order), all in the tracker frame ``frame_id``."""

    stamp_ns: np.ndarray
    log_ns: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    frame_id: str = "optitrack"


@dataclass(frozen=True)
class EventSeries:
    """String events: bag times (K,) int64 ns and their texts (``start:1-1`` ...)."""

    log_ns: np.ndarray
    text: tuple[str, ...]


@dataclass(frozen=True)
class NesmLog:
    joint_states: JointStateSeries
    events: EventSeries
    poses: Mapping[str, PoseSeries]  # object name -> its poses


@dataclass(frozen=True)
class ImuSeries:
    """Imu messages of one sensor: times (N,) int64 ns (the IMU logger's clock), orientation (N, 4)
    x, y, z, w, angular velocity (N, 3) [rad/s] and linear acceleration (N, 3) [m/s^2], both in
    the sensor frame."""

    stamp_ns: np.ndarray
    log_ns: np.ndarray
    orientation: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    frame_id: str
    orientation_cov: float = 0.0  # diagonal variances written to the covariance fields
    angular_velocity_cov: float = 0.0
    linear_acceleration_cov: float = 0.0


@dataclass(frozen=True)
class ImuLog:
    streams: Mapping[str, ImuSeries]  # segment name ("forearm", "hand") -> its sensor


# --------------------------------------------------------------------------------------------
# message construction (rosbags typestores; ROS 1 and ROS 2 differ in Header and Time)


class _Messages:
    """Builds and serialises messages for one ROS version."""

    def __init__(self, ros: Literal[1, 2]) -> None:
        self.ros = ros
        self.store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        t = self.store.types
        self._time = t["builtin_interfaces/msg/Time"]
        self._header = t["std_msgs/msg/Header"]
        self._js = t[JOINT_STATE]
        self._string = t[STRING]
        self._pose_stamped = t[POSE_STAMPED]
        self._pose = t["geometry_msgs/msg/Pose"]
        self._point = t["geometry_msgs/msg/Point"]
        self._quat = t["geometry_msgs/msg/Quaternion"]
        self._vec3 = t["geometry_msgs/msg/Vector3"]
        self._imu = t[IMU]
        self.serialize = self.store.serialize_ros1 if ros == 1 else self.store.serialize_cdr

    def header(self, sec: int, nsec: int, frame_id: str, seq: int) -> Any:
        stamp = self._time(sec=int(sec), nanosec=int(nsec))
        if self.ros == 1:
            return self._header(seq=int(seq), stamp=stamp, frame_id=frame_id)
        return self._header(stamp=stamp, frame_id=frame_id)

    # One message from one row of columns (the reference path, rosbags' own serialiser).

    def _joint_state(self, row: dict[str, Any], seq: int, names: list[str], frame: str) -> bytes:
        msg = self._js(
            header=self.header(row["sec"], row["nsec"], frame, seq), name=names,
            position=np.array(row["position"], dtype=np.float64),
            velocity=np.array(row["velocity"], dtype=np.float64),
            effort=np.array(row["effort"], dtype=np.float64),
        )
        return self.serialize(msg, JOINT_STATE)

    def _pose_msg(self, row: dict[str, Any], seq: int, frame: str) -> bytes:
        x, y, z = (float(v) for v in row["position"])
        qx, qy, qz, qw = (float(v) for v in row["orientation"])
        msg = self._pose_stamped(
            header=self.header(row["sec"], row["nsec"], frame, seq),
            pose=self._pose(position=self._point(x=x, y=y, z=z),
                            orientation=self._quat(x=qx, y=qy, z=qz, w=qw)),
        )
        return self.serialize(msg, POSE_STAMPED)

    def _imu_msg(self, row: dict[str, Any], seq: int, frame: str, cov: list[np.ndarray]) -> bytes:
        qx, qy, qz, qw = (float(v) for v in row["orientation"])
        wx, wy, wz = (float(v) for v in row["angular_velocity"])
        ax, ay, az = (float(v) for v in row["linear_acceleration"])
        msg = self._imu(
            header=self.header(row["sec"], row["nsec"], frame, seq),
            orientation=self._quat(x=qx, y=qy, z=qz, w=qw), orientation_covariance=cov[0],
            angular_velocity=self._vec3(x=wx, y=wy, z=wz), angular_velocity_covariance=cov[1],
            linear_acceleration=self._vec3(x=ax, y=ay, z=az),
            linear_acceleration_covariance=cov[2],
        )
        return self.serialize(msg, IMU)

    # Whole streams. Every message of a stream has the same layout (fixed frame id, joint names
    # and array lengths), so the stream is serialised once as a template and the numeric fields
    # are written into a (N, size) byte array with numpy: ~20x faster than one rosbags call per
    # message, and checked against rosbags on the first message of every stream.

    def _stream(self, build: Any, columns: dict[str, np.ndarray]) -> list[bytes]:
        n = len(columns["sec"])
        if n == 0:
            return []
        sentinel: dict[str, Any] = {}
        counter = 0
        for name, col in columns.items():
            if name in ("sec", "nsec"):
                continue
            k = col.shape[1]
            sentinel[name] = 1.0e3 + 0.1234567891 * (counter + np.arange(k) + 1)
            counter += k
        sentinel["sec"], sentinel["nsec"] = _SENTINEL_SEC, _SENTINEL_NSEC
        template = bytes(build(sentinel, _SENTINEL_SEQ))
        fields: list[tuple[int, np.ndarray]] = []
        for name, col in columns.items():
            if name in ("sec", "nsec"):
                dtype = np.int32 if (name == "sec" and self.ros == 2) else np.uint32
                values = col.astype(dtype)[:, None]
                marks = [np.array([sentinel[name]], dtype=dtype).tobytes()]
            else:
                values = np.ascontiguousarray(col, dtype="<f8")
                marks = [np.float64(v).tobytes() for v in sentinel[name]]
            offset = _locate(template, marks[0], name)
            for k, mark in enumerate(marks):
                if template[offset + k * len(mark): offset + (k + 1) * len(mark)] != mark:
                    raise WriteError(f"fast serialiser: field {name} is not contiguous")
            fields.append((offset, values))
        seq_at = _locate(template, np.uint32(_SENTINEL_SEQ).tobytes(), "seq") if self.ros == 1 \
            else None
        buf = np.tile(np.frombuffer(template, np.uint8), (n, 1))
        for offset, values in fields:
            raw = values.astype(values.dtype.newbyteorder("<")).view(np.uint8).reshape(n, -1)
            buf[:, offset: offset + raw.shape[1]] = raw
        if seq_at is not None:
            buf[:, seq_at: seq_at + 4] = np.arange(n, dtype="<u4").view(np.uint8).reshape(n, 4)
        out = [row.tobytes() for row in buf]
        if out[0] != bytes(build({k: v[0] for k, v in columns.items()}, 0)):
            raise WriteError("fast serialiser disagrees with rosbags on the first message")
        return out

    @staticmethod
    def _stamp_columns(stamp_ns: np.ndarray) -> dict[str, np.ndarray]:
        sec, nsec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), 1_000_000_000)
        return {"sec": sec, "nsec": nsec}

    def joint_states(self, js: JointStateSeries) -> list[bytes]:
        names = list(js.names)
        cols = {**self._stamp_columns(js.stamp_ns), "position": js.position,
                "velocity": js.velocity, "effort": js.effort}
        return self._stream(lambda row, seq: self._joint_state(row, seq, names, js.frame_id),
                            cols)

    def strings(self, texts: Sequence[str]) -> list[bytes]:
        return [self.serialize(self._string(data=text), STRING) for text in texts]

    def poses(self, ps: PoseSeries) -> list[bytes]:
        cols = {**self._stamp_columns(ps.stamp_ns), "position": ps.position,
                "orientation": ps.orientation}
        return self._stream(lambda row, seq: self._pose_msg(row, seq, ps.frame_id), cols)

    def imus(self, s: ImuSeries) -> list[bytes]:
        cov = [np.eye(3).ravel() * c for c in
               (s.orientation_cov, s.angular_velocity_cov, s.linear_acceleration_cov)]
        cols = {**self._stamp_columns(s.stamp_ns), "orientation": s.orientation,
                "angular_velocity": s.angular_velocity,
                "linear_acceleration": s.linear_acceleration}
        return self._stream(lambda row, seq: self._imu_msg(row, seq, s.frame_id, cov), cols)


_SENTINEL_SEC = 0x5EC0A1B3
_SENTINEL_NSEC = 0x0BADF00D
_SENTINEL_SEQ = 0x00C0FFEE


def _locate(template: bytes, mark: bytes, what: str) -> int:
    """Offset of the one occurrence of `mark` in `template`."""
    at = template.find(mark)
    if at < 0 or template.find(mark, at + 1) >= 0:
        raise WriteError(f"fast serialiser: cannot locate field {what} in the message template")
    return at


@functools.cache
def _messages(ros: Literal[1, 2]) -> _Messages:
    """One message factory per ROS version and process (building a typestore is slow)."""
    return _Messages(ros)


def _check_times(what: str, path: Path, *arrays: np.ndarray) -> None:
    for a in arrays:
        a = np.asarray(a)
        if a.dtype.kind not in "iu":
            raise WriteError(f"{path}: {what} times must be integer ns, got dtype {a.dtype}")
        if a.size and a.min() < 0:
            raise WriteError(f"{path}: {what} has a negative time {int(a.min())} ns")


def _check_rows(what: str, path: Path, n: int, **arrays: np.ndarray) -> None:
    for name, a in arrays.items():
        if len(a) != n:
            raise WriteError(f"{path}: {what}.{name} has {len(a)} rows, expected {n}")
        if not np.all(np.isfinite(np.asarray(a, dtype=float))):
            raise WriteError(f"{path}: {what}.{name} contains NaN or inf")


def _validate_nesm(path: Path, log: NesmLog) -> None:
    js = log.joint_states
    n = len(js.stamp_ns)
    _check_times("joint_states", path, js.stamp_ns, js.log_ns)
    _check_rows("joint_states", path, n, log_ns=js.log_ns, position=js.position,
                velocity=js.velocity, effort=js.effort)
    if js.position.ndim != 2 or js.position.shape[1] != len(js.names):
        raise WriteError(f"{path}: joint_states.position shape {js.position.shape} does not match "
                         f"{len(js.names)} joint names")
    _check_times("events", path, log.events.log_ns)
    if len(log.events.log_ns) != len(log.events.text):
        raise WriteError(f"{path}: {len(log.events.log_ns)} event times for "
                         f"{len(log.events.text)} event texts")
    for obj, ps in log.poses.items():
        _check_times(f"pose {obj}", path, ps.stamp_ns, ps.log_ns)
        _check_rows(f"pose {obj}", path, len(ps.stamp_ns), log_ns=ps.log_ns,
                    position=ps.position, orientation=ps.orientation)


def _nesm_streams(
    log: NesmLog, topics: Topics, msgs: _Messages
) -> tuple[list[tuple[str, str]], Iterator[tuple[int, int, int, bytes]]]:
    """Connections (topic, type) and the messages merged in log-time order as
    (log_ns, connection index, sequence, data); ties keep the per-stream order."""
    connections = [(topics.joint_states, JOINT_STATE), (topics.events, STRING)]
    streams = [
        zip(log.joint_states.log_ns.tolist(), msgs.joint_states(log.joint_states), strict=True),
        zip(log.events.log_ns.tolist(), msgs.strings(log.events.text), strict=True),
    ]
    for obj in sorted(log.poses):
        connections.append((topics.pose_topic(obj), POSE_STAMPED))
        ps = log.poses[obj]
        streams.append(zip(ps.log_ns.tolist(), msgs.poses(ps), strict=True))

    def tagged(
        k: int, stream: Iterator[tuple[int, bytes]]
    ) -> Iterator[tuple[int, int, int, bytes]]:
        for seq, (t, data) in enumerate(stream):
            yield t, k, seq, data

    merged = heapq.merge(*(tagged(k, s) for k, s in enumerate(streams)))
    return connections, merged


def write_nesm_log(path: Path | str, log: NesmLog, fmt: NesmFormat, topics: Topics) -> Path:
    """Write one trial's NESM log and return the path written.

    Parameters
    ----------
    path
        ``<trial>.bag`` for ``"ros1"``; the bag directory ``<trial>/`` for the ROS 2 formats
        (it must not exist: rosbags never overwrites).
    log
        Joint states, events and object poses; times int64 ns.
    fmt
        One of `NESM_FORMATS` (``"ros1"``, ``"ros2_sqlite3"``, ``"ros2_mcap"``).
    topics
        Topic names.

    Raises
    ------
    WriteError
        Unknown format, the target exists, or inconsistent/non-finite input arrays.
    """
    path = Path(path)
    known = recording_formats.written_names()  # read at call time: the table decides
    if fmt not in known:
        raise WriteError(f"{path}: unknown NESM log format {fmt!r} (known: {known})")
    if path.exists():
        raise WriteError(f"{path}: exists already; writers never overwrite a recording")
    _validate_nesm(path, log)
    spec = recording_formats.get(fmt)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        if spec.ros == 1:
            _write_ros1(path, log, topics)
        elif spec.sqlite and uri_unsafe_chars(os.path.realpath(path.parent)):
            # rosbags' SQLite URI is unescaped: a '#' in the folder would write elsewhere.
            with tempfile.TemporaryDirectory(prefix="exo-lbd-bag-") as tmp:
                _write_ros2(Path(tmp) / path.name, log, topics, StoragePlugin[spec.storage])
                shutil.move(str(Path(tmp) / path.name), path)
        else:
            _write_ros2(path, log, topics, StoragePlugin[spec.storage])
    except WriteError:
        raise
    except Exception as exc:  # leave no half-written recording behind
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        raise WriteError(f"{path}: writing the {fmt} log failed: {exc}") from exc
    return path


def _write_ros1(path: Path, log: NesmLog, topics: Topics) -> None:
    msgs = _messages(1)
    specs, merged = _nesm_streams(log, topics, msgs)
    writer = Rosbag1Writer(path)
    writer.open()
    try:
        conns = [writer.add_connection(topic, typ, typestore=msgs.store, callerid="/nesm_logger")
                 for topic, typ in specs]
        for t, k, _, data in merged:
            writer.write(conns[k], t, data)
    finally:
        writer.close()


def _write_ros2(path: Path, log: NesmLog, topics: Topics, plugin: StoragePlugin) -> None:
    msgs = _messages(2)
    specs, merged = _nesm_streams(log, topics, msgs)
    writer = Rosbag2Writer(path, version=Rosbag2Writer.VERSION_LATEST, storage_plugin=plugin)
    writer.open()
    try:
        conns = [writer.add_connection(topic, typ, typestore=msgs.store) for topic, typ in specs]
        for t, k, _, data in merged:
            writer.write(conns[k], t, data)
    finally:
        writer.close()


def write_imu_mcap(path: Path | str, log: ImuLog, topics: Topics) -> Path:
    """Write one trial's standalone IMU log (ROS 2 CDR in MCAP, profile ``ros2``).

    Message log time = header stamp = the IMU logger's clock; messages are written in log-time
    order across both topics. Raises `WriteError` on inconsistent input or an existing file.
    """
    path = Path(path)
    if path.exists():
        raise WriteError(f"{path}: exists already; writers never overwrite a recording")
    for seg, s in log.streams.items():
        if seg not in topics.imu:
            raise WriteError(f"{path}: no topic configured for IMU segment {seg!r}")
        _check_times(f"imu {seg}", path, s.stamp_ns, s.log_ns)
        _check_rows(f"imu {seg}", path, len(s.stamp_ns), log_ns=s.log_ns,
                    orientation=s.orientation, angular_velocity=s.angular_velocity,
                    linear_acceleration=s.linear_acceleration)
    msgs = _messages(2)
    msgdef, _ = msgs.store.generate_msgdef(IMU, ros_version=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    segments = sorted(log.streams)

    def tagged(k: int, s: ImuSeries) -> Iterator[tuple[int, int, int, bytes]]:
        for seq, (t, data) in enumerate(zip(s.log_ns.tolist(), msgs.imus(s), strict=True)):
            yield t, k, seq, data

    try:
        with path.open("wb") as f:
            writer = McapFileWriter(f, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library=IMU_LIBRARY)
            schema = writer.register_schema(IMU, SchemaEncoding.ROS2, msgdef.encode())
            channels = [writer.register_channel(topics.imu[seg], MessageEncoding.CDR, schema)
                        for seg in segments]
            merged = heapq.merge(*(tagged(k, log.streams[seg]) for k, seg in enumerate(segments)))
            for t, k, seq, data in merged:
                writer.add_message(channels[k], log_time=t, data=data, publish_time=t,
                                   sequence=seq)
            writer.finish()
    except Exception as exc:
        path.unlink(missing_ok=True)
        raise WriteError(f"{path}: writing the IMU log failed: {exc}") from exc
    return path
