"""Readers for the raw recordings: NESM bags (ROS 1, ROS 2 sqlite3/MCAP) and IMU MCAP logs.

The libraries fail silently in several ways (no CRC check unless asked, fewer messages than the
summary says, zero messages from a bag whose QoS metadata disagrees, 0 CRCs from rosbags' writer),
so every reader here checks what it got: CRCs where the file has them, messages read per topic
against the file's own counts, required topics not empty, message types and joint names as
configured, finite samples, header stamps that do not run backwards. Any library exception is
caught at this boundary and becomes a `RecordingError` naming the file, topic and time.

Numeric messages are decoded in bulk (`pipeline.ingest.bulk`); a sample of each topic is compared
with
the library's own per-message deserialiser, so the fast path cannot drift from the slow one.
Library code: paths come in as arguments, topic names and types from the params section.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core import recording_formats
from pipeline.core.readonly import RecordingsWriteRefused
from pipeline.core.sqlite_uri import uri_safe_dir, uri_unsafe_chars
from pipeline.ingest import bulk
from pipeline.ingest.errors import WHOLE_FILE, RecordingError
from pipeline.ingest.mcap_chunks import McapChunkError, read_channels
from pipeline.ingest.params import IngestParams

NESM_FORMATS = recording_formats.names()

# Per-process caches of the libraries' deserialisers, keyed by the message definition text the
# recording carries: generating them costs more than reading a trial, and every trial of a rig
# carries the same definitions. A recording with another definition gets its own entry.
_ROSBAGS_STORES: dict[tuple[bool, str, str], Any] = {}
_MCAP_DECODERS: dict[tuple[str, str, bytes], Any] = {}


@dataclass(frozen=True)
class QuarantineReason:
    """Why a trial (or an orphan file) was set aside; one row of `ingest_quarantine.json`."""

    trial_id: str | None
    file: str
    topic: str | None
    time_ns: int | None
    reason: str
    rule: str  # the plausibility, integrity, alignment or manifest rule that failed
    # "t=<ns>" of the offending sample (time_ns), or "whole file" for a reason about the file
    # as a whole; filled from time_ns when left empty.
    at: str = ""

    def __post_init__(self) -> None:
        if not self.at:
            object.__setattr__(self, "at", WHOLE_FILE if self.time_ns is None
                               else f"t={self.time_ns}")

    @classmethod
    def from_error(cls, trial_id: str | None, err: RecordingError) -> QuarantineReason:
        return cls(trial_id, err.file, err.topic, err.time_ns, err.reason, err.rule, err.at)


@dataclass
class Stream:
    """One topic's samples in header-stamp order, duplicates removed.

    ``stamp_ns``/``log_ns`` (N,) int64; ``fields`` name -> (N, K) float64.
    """

    topic: str
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    fields: dict[str, np.ndarray]
    n_read: int = 0
    n_duplicates: int = 0
    n_reordered: int = 0


@dataclass
class NesmRecording:
    path: str
    format: str
    joint_names: list[str]
    joints: Stream  # fields position, velocity, effort: (N, J) in `joint_names` order
    events: list[tuple[int, str]]  # (bag log time ns, text)
    poses: dict[str, Stream]  # object -> fields position (N, 3), orientation (N, 4) xyzw
    counts: dict[str, int] = field(default_factory=dict)  # messages read per topic


@dataclass
class ImuRecording:
    path: str
    streams: dict[str, Stream]  # "forearm"/"hand" -> orientation (N,4) xyzw, angular_velocity,
    counts: dict[str, int] = field(default_factory=dict)  # linear_acceleration (N,3)
    crc_checked: bool = False


# ---------------------------------------------------------------------------------- hashing


def sha256_path(path: str | Path) -> str:
    """sha256 of a file, or of a bag directory (relative names and contents, sorted)."""
    path = Path(path)
    digest = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        if path.is_dir():
            digest.update(str(p.relative_to(path)).encode() + b"\0")
        with p.open("rb") as f:
            for block in iter(lambda f=f: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def detect_format(path: str | Path) -> str:
    """The `pipeline.core.recording_formats` name of the log at `path` (a file by its suffix,
    a bag folder by its storage file); `RecordingError` otherwise."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "recording does not exist", rule="missing_file")
    if path.is_file():
        fmt = recording_formats.by_file_suffix(path.suffix)
        if fmt is None:
            raise RecordingError(path, f"unknown recording format (suffix {path.suffix!r}; "
                                 f"{recording_formats.suffix_list()})", rule="format")
        return fmt.name
    storage = {p.suffix for p in path.iterdir()}
    fmt = recording_formats.by_storage(storage)
    if fmt is None:
        folders = tuple(f for f in recording_formats.FORMATS.values() if f.folder)
        raise RecordingError(path, f"bag directory holds no "
                             f"{recording_formats.suffix_list(folders)} storage "
                             f"({sorted(storage)})", rule="format")
    return fmt.name


# --------------------------------------------------------------------------- stream checks


def _finish_stream(file: str, topic: str, stamp: np.ndarray, log: np.ndarray,
                   fields: dict[str, np.ndarray], max_reorder_ns: int) -> Stream:
    """Order by header stamp, drop exact duplicates, refuse NaN/inf, backward jumps and
    same-stamp messages whose values differ."""
    n_read = stamp.size
    for name, values in fields.items():
        bad = ~np.all(np.isfinite(values), axis=1)
        if np.any(bad):
            first = int(np.argmax(bad))
            raise RecordingError(file, f"{int(bad.sum())} of {n_read} samples of '{name}' are "
                                 f"NaN or inf", topic, int(stamp[first]), rule="finite")
    steps = np.diff(stamp)
    back = np.flatnonzero(steps < 0)
    n_reordered = 0
    if back.size:
        worst = int(back[np.argmin(steps[back])])
        if -steps[worst] > max_reorder_ns:
            raise RecordingError(file, f"header stamps go backwards by {-steps[worst] / 1e9:.6f} s "
                                 f"(from {int(stamp[worst])} to {int(stamp[worst + 1])} ns; "
                                 "transport reorders stay within ingest.plausibility."
                                 f"max_reorder_s = {max_reorder_ns / 1e9:g} s)",
                                 topic, int(stamp[worst + 1]), rule="stamp_order")
        n_reordered = int(back.size)  # transport jitter reorders arrivals; stamps are the truth
    order = np.argsort(stamp, kind="stable")
    stamp, log = stamp[order], log[order]
    fields = {k: v[order] for k, v in fields.items()}
    keep = np.ones(stamp.size, dtype=bool)
    keep[1:] = stamp[1:] != stamp[:-1]
    n_dup = int((~keep).sum())
    if n_dup:
        # A transport duplicate repeats the message; the same stamp with other values is not one.
        first = np.maximum.accumulate(np.where(keep, np.arange(stamp.size), 0))
        for name, values in fields.items():
            differs = ~keep & np.any(values != values[first], axis=1)
            if differs.any():
                k = int(np.argmax(differs))
                raise RecordingError(file, f"two messages stamped {int(stamp[k])} ns carry "
                                     f"different '{name}' values", topic, int(stamp[k]),
                                     rule="duplicate_stamp")
        stamp, log = stamp[keep], log[keep]
        fields = {k: v[keep] for k, v in fields.items()}
    return Stream(topic, stamp, log, fields, n_read, n_dup, n_reordered)


# ------------------------------------------------------------------------- bulk + checking


def _fields_from_message(msg: Any, kind: str) -> tuple[int, dict[str, np.ndarray], list[str]]:
    """(stamp ns, numeric fields, names) of one deserialised message (rosbags or mcap_ros2)."""
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    if kind == "joint_state":
        return stamp, {
            "position": np.asarray(msg.position, float),
            "velocity": np.asarray(msg.velocity, float),
            "effort": np.asarray(msg.effort, float),
        }, list(msg.name)

    def vec(v: Any, names: str) -> np.ndarray:
        return np.array([getattr(v, c) for c in names], float)

    if kind == "imu":
        return stamp, {
            "orientation": vec(msg.orientation, "xyzw"),
            "angular_velocity": vec(msg.angular_velocity, "xyz"),
            "linear_acceleration": vec(msg.linear_acceleration, "xyz"),
        }, []
    return stamp, {
        "position": vec(msg.pose.position, "xyz"),
        "orientation": vec(msg.pose.orientation, "xyzw"),
    }, []


SPECS = {"joint_state": bulk.JOINT_STATE, "imu": bulk.IMU, "pose": bulk.POSE_STAMPED}
KEEP = {
    "joint_state": ("position", "velocity", "effort"),
    "imu": ("orientation", "angular_velocity", "linear_acceleration"),
    "pose": ("position", "orientation"),
}


def decode_topic(file: str, topic: str, kind: str, raws: list[bytes], log_ns: np.ndarray,
                 ros1: bool, deserialize: Any, verify_samples: int
                 ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """Decode one topic's raw messages in bulk and check a sample against `deserialize`.

    Returns header stamps (N,) int64, fields name -> (N, K), and the string list of the layout
    (joint names for JointState). Messages that the bulk path cannot lay out are deserialised one
    by one. Raises `RecordingError` when layouts disagree in their names or the fast and slow
    decoders disagree.
    """
    n = len(raws)
    keep = KEEP[kind]
    try:
        groups = bulk.decode_group(raws, np.arange(n), SPECS[kind], ros1)
    except bulk.LayoutError:
        groups = []
    if not groups:  # not a layout the bulk path knows (e.g. big-endian CDR): the slow path
        stamps = np.empty(n, np.int64)
        cols: dict[str, list[np.ndarray]] = {k: [] for k in keep}
        names_seen: list[str] | None = None
        for i, raw in enumerate(raws):
            stamps[i], values, names = _fields_from_message(deserialize(raw), kind)
            if names_seen is None:
                names_seen = names
            elif names != names_seen:
                raise RecordingError(file, f"joint names change from {names_seen} to {names}",
                                     topic, int(stamps[i]), rule="layout")
            for k in keep:
                cols[k].append(values[k])
        try:
            fields = {k: np.vstack(v) if v else np.empty((0, 0)) for k, v in cols.items()}
        except ValueError as exc:
            raise RecordingError(file, f"array lengths change between messages: {exc}",
                                 topic, rule="layout") from None
        return stamps, fields, names_seen or []
    names = groups[0].strings.get("name", [])
    shapes = {k: groups[0].arrays[k].shape[1] for k in keep}
    for g in groups[1:]:
        if g.strings.get("name", []) != names or any(
                g.arrays[k].shape[1] != shapes[k] for k in keep):
            t = int(g.stamp_ns[0])
            raise RecordingError(file, f"message layout changes: names {g.strings.get('name')} "
                                 f"vs {names}, sizes {[g.arrays[k].shape[1] for k in keep]} vs "
                                 f"{list(shapes.values())}", topic, t, rule="layout")
    stamps = np.empty(n, np.int64)
    fields = {k: np.empty((n, shapes[k])) for k in keep}
    for g in groups:
        stamps[g.index] = g.stamp_ns
        for k in keep:
            fields[k][g.index] = g.arrays[k]
    # The fast path must agree with the library's deserialiser: first, last and spread samples
    # of each layout group.
    for g in groups:
        picks = np.unique(np.linspace(0, g.index.size - 1, min(verify_samples, g.index.size))
                          .round().astype(int))
        for p in g.index[picks]:
            stamp, values, msg_names = _fields_from_message(deserialize(raws[p]), kind)
            same = stamp == stamps[p] and msg_names == names and all(
                np.array_equal(values[k], fields[k][p], equal_nan=True) for k in keep)
            if not same:
                raise RecordingError(file, "bulk decoder disagrees with the library "
                                     f"deserialiser on message {p}", topic, stamp,
                                     rule="decoder")
    return stamps, fields, names


# ------------------------------------------------------------------------------ NESM logs


def _reorder_ns(cfg: IngestParams, given: int | None) -> int:
    """How far back a stamp may go in arrival order: `given`, else ingest.plausibility."""
    return round(cfg.plausibility.max_reorder_s * 1e9) if given is None else int(given)


def _kind_of(msgtype: str, cfg: IngestParams) -> str | None:
    types = cfg.msgtypes
    for kind, names in (("joint_state", types.joint_state), ("string", types.string),
                        ("pose", types.pose), ("imu", types.imu)):
        if msgtype in names:
            return kind
    return None


def read_nesm(path: str | Path, cfg: IngestParams, objects: Sequence[str],
              max_reorder_ns: int | None = None) -> NesmRecording:
    """Read one NESM log: joint states (required), events (optional), poses of `objects`.

    Raises
    ------
    RecordingError
        Anything that makes the log unusable; library exceptions are wrapped.
    """
    path = Path(path)
    fmt = detect_format(path)
    try:
        return _read_nesm(path, fmt, cfg, objects, _reorder_ns(cfg, max_reorder_ns))
    except (RecordingError, RecordingsWriteRefused):  # a refused write is a bug, not data
        raise
    except Exception as exc:  # rosbags, apsw, lz4, struct...: all become a reason
        raise RecordingError(path, f"{fmt} reader failed: {type(exc).__name__}: {exc}",
                             rule="unreadable") from None


@dataclass
class _Bag:
    """What `_read_nesm` needs from an open bag, whichever rosbags reader opened it."""

    connections: list[Any]
    messages: Any  # messages(connections=...) -> (connection, log time ns, raw bytes)
    is2: bool
    typestore: Any
    note: str = ""


@contextmanager
def _open_bag(path: Path, fmt: str, aliased: bool = False) -> Iterator[_Bag]:
    """AnyReader; for a ROS 1 bag whose embedded definitions AnyReader cannot build (legacy
    ``roslib/Header``), rosbags' ROS 1 reader with the Noetic definitions (same wire format).
    `fmt` is a `pipeline.core.recording_formats` name; `aliased`: `path` is the clean symlink
    an SQLite bag is opened through."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    spec = recording_formats.get(fmt)
    if spec.sqlite and not aliased and uri_unsafe_chars(os.path.realpath(path)):
        # rosbags builds the SQLite URI unescaped: open the bag through a clean symlink.
        with uri_safe_dir(path) as safe, _open_bag(safe, fmt, aliased=True) as bag:
            yield bag
        return
    reader = AnyReader([path])
    legacy = None
    try:
        reader.open()
    except AnyReaderError as exc:
        if spec.ros != 1 or "unknown" not in str(exc).lower():
            raise
        legacy = str(exc)
    if legacy is None:
        try:
            yield _Bag(reader.connections, reader.messages, reader.is2, reader.typestore)
        finally:
            reader.close()
        return
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.typesys import Stores, get_typestore

    low = Reader1(path)
    low.open()
    try:
        yield _Bag(list(low.connections), low.messages, False,
                   get_typestore(Stores.ROS1_NOETIC), note=f"legacy definitions ({legacy})")
    finally:
        low.close()


def _topic_key(topic: str, cfg: IngestParams) -> str:
    """The ``ingest.topics`` key that names `topic`, with its value (a rig with other names
    sets it there)."""
    for key in ("joint_states", "events"):
        if getattr(cfg.topics, key) == topic:
            return f"{key} = {topic!r}"
    return f"object_pose = {cfg.topics.object_pose!r}"


def _read_nesm(path: Path, fmt: str, cfg: IngestParams, objects: Sequence[str],
               max_reorder_ns: int) -> NesmRecording:
    topics = cfg.topics
    wanted = {topics.joint_states: "joint_state", topics.events: "string"}
    for obj in objects:
        wanted[topics.object_pose.format(object=obj)] = "pose"
    required = [topics.joint_states] + [topics.object_pose.format(object=o) for o in objects]
    file = str(path)
    with _open_bag(path, fmt) as reader:
        present = {c.topic: c for c in reader.connections}
        for topic in required:
            if topic not in present:
                raise RecordingError(file, f"required topic missing (topics present: "
                                     f"{sorted(present)}; the name is set by "
                                     f"ingest.topics.{_topic_key(topic, cfg)})", topic,
                                     rule="topic_missing")
        conns = []
        for topic, kind in wanted.items():
            for conn in (c for c in reader.connections if c.topic == topic):
                got = _kind_of(conn.msgtype, cfg)
                if got != kind:
                    expected = getattr(cfg.msgtypes, kind)
                    raise RecordingError(file, f"message type {conn.msgtype!r} is not one of "
                                         f"ingest.msgtypes.{kind} = {expected}", topic,
                                         rule="message_type")
                conns.append(conn)
        raws: dict[str, list[bytes]] = {t: [] for t in wanted}
        logs: dict[str, list[int]] = {t: [] for t in wanted}
        for conn, t, raw in reader.messages(connections=conns):
            raws[conn.topic].append(raw)
            logs[conn.topic].append(t)
        counts = {t: len(v) for t, v in raws.items()}
        for topic in wanted:
            expected = sum(c.msgcount for c in conns if c.topic == topic)
            if topic in present and counts[topic] != expected:
                raise RecordingError(file, f"read {counts[topic]} messages but the recording's "
                                     f"index/metadata counts {expected}", topic,
                                     rule="message_count")
        for topic in required:
            if counts[topic] == 0:
                raise RecordingError(file, "required topic has no messages", topic,
                                     rule="topic_empty")
        ros1 = not reader.is2
        typ = {c.topic: c.msgtype for c in conns}
        stores = {}
        for conn in conns:
            key = (reader.is2, conn.msgtype, conn.msgdef.data)
            stores[conn.topic] = _ROSBAGS_STORES.setdefault(key, reader.typestore)

        def deser(topic: str) -> Any:
            store, msgtype = stores[topic], typ[topic]
            if ros1:
                return lambda raw: store.deserialize_ros1(raw, msgtype)
            return lambda raw: store.deserialize_cdr(raw, msgtype)

        js_topic = topics.joint_states
        stamps, fields, names = decode_topic(
            file, js_topic, "joint_state", raws[js_topic], np.asarray(logs[js_topic], np.int64),
            ros1, deser(js_topic), cfg.verify_samples)
        fields = _reorder_joints(file, js_topic, names, fields, cfg.joint_names, stamps)
        joints = _finish_stream(file, js_topic, stamps, np.asarray(logs[js_topic], np.int64),
                                fields, max_reorder_ns)
        events = []
        if raws[topics.events]:
            decode_event = deser(topics.events)
            events = [(t, str(decode_event(raw).data))
                      for raw, t in zip(raws[topics.events], logs[topics.events], strict=True)]
        poses = {}
        for obj in objects:
            topic = topics.object_pose.format(object=obj)
            st, fl, _ = decode_topic(file, topic, "pose", raws[topic],
                                     np.asarray(logs[topic], np.int64), ros1, deser(topic),
                                     cfg.verify_samples)
            poses[obj] = _finish_stream(file, topic, st, np.asarray(logs[topic], np.int64), fl,
                                        max_reorder_ns)
    return NesmRecording(file, fmt, list(cfg.joint_names), joints, events, poses, counts)


def _reorder_joints(file: str, topic: str, names: list[str], fields: dict[str, np.ndarray],
                    expected: Sequence[str], stamps: np.ndarray) -> dict[str, np.ndarray]:
    """Columns in the configured joint order; a log with other joints is refused."""
    t0 = int(stamps[0]) if stamps.size else None
    if sorted(names) != sorted(expected):
        raise RecordingError(file, f"joint names {names} do not match the configured "
                             f"ingest.joint_names = {list(expected)}", topic, t0,
                             rule="joint_names")
    order = [names.index(j) for j in expected]
    out = {}
    for key, values in fields.items():
        if values.shape[1] != len(names):
            if key == "effort" and values.shape[1] == 0:  # effort is optional in JointState
                out[key] = np.zeros((values.shape[0], len(names)))
                continue
            raise RecordingError(file, f"JointState.{key} has {values.shape[1]} entries for "
                                 f"{len(names)} joint names", topic, t0, rule="layout")
        out[key] = values[:, order]
    return out


# ------------------------------------------------------------------------------- IMU logs


def read_imu(path: str | Path, cfg: IngestParams, max_reorder_ns: int | None = None
             ) -> ImuRecording:
    """Read one standalone IMU MCAP (CRC-checked, counts checked against the summary).

    Raises
    ------
    RecordingError
        Corrupt or truncated file (the reason says what a stream read could salvage), missing
        topics or summary, wrong message types, count mismatches, bad samples.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "IMU log does not exist", rule="missing_file")
    try:
        return _read_imu(path, cfg, _reorder_ns(cfg, max_reorder_ns))
    except (RecordingError, RecordingsWriteRefused):  # a refused write is a bug, not data
        raise
    except Exception as exc:
        salvage = salvage_mcap(path)
        raise RecordingError(path, f"MCAP reader failed: {type(exc).__name__}: {exc}; "
                             f"{salvage}", rule="unreadable") from None


def salvage_mcap(path: str | Path) -> str:
    """Read records in order until the damage; describe what could be recovered."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    counts: dict[str, int] = {}
    channels: dict[int, str] = {}
    last = None
    error = "end of file"
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, validate_crcs=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, f"channel {record.channel_id}")
                    counts[topic] = counts.get(topic, 0) + 1
                    last = record.log_time
    except Exception as exc:
        error = f"{type(exc).__name__}"
    if not counts:
        return f"salvage: no messages recoverable ({error})"
    return (f"salvage: {sum(counts.values())} messages recoverable {counts} up to log time "
            f"{last} ns before {error}")


def _read_imu(path: Path, cfg: IngestParams, max_reorder_ns: int) -> ImuRecording:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    file = str(path)
    topics = {"forearm": cfg.topics.imu_forearm, "hand": cfg.topics.imu_hand}
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise RecordingError(file, f"MCAP has no summary/statistics (truncated or never "
                                 f"finished); {salvage_mcap(path)}", rule="truncated")
        by_topic = {c.topic: c for c in summary.channels.values()}
        for seg, topic in topics.items():
            if topic not in by_topic:
                raise RecordingError(file, f"required {seg} IMU topic missing (topics present: "
                                     f"{sorted(by_topic)}; the name is set by "
                                     f"ingest.topics.imu_{seg})", topic, rule="topic_missing")
            chan = by_topic[topic]
            schema = summary.schemas.get(chan.schema_id)
            name = schema.name if schema else None
            if name not in cfg.msgtypes.imu:
                raise RecordingError(file, f"message type {name!r} is not one of "
                                     f"ingest.msgtypes.imu = {cfg.msgtypes.imu}", topic,
                                     rule="message_type")
            if chan.message_encoding != "cdr":
                raise RecordingError(file, f"message encoding {chan.message_encoding!r} is not "
                                     "cdr", topic, rule="message_encoding")
        raws: dict[str, list[bytes]] = {t: [] for t in topics.values()}
        logs: dict[str, list[int]] = {t: [] for t in topics.values()}
        ids = {by_topic[t].id: t for t in topics.values()}
        try:
            chunked = read_channels(f, summary, ids, validate_crcs=True)
        except McapChunkError as exc:
            raise RecordingError(file, f"{exc}; {salvage_mcap(path)}", rule="chunk") from None
        if chunked is not None:
            for cid, topic in ids.items():
                raws[topic], logs[topic] = chunked[0][cid], chunked[1][cid]
        else:  # not chunked: mcap's own reader; stamps are sorted per stream later
            for _, channel, message in reader.iter_messages(topics=list(topics.values()),
                                                            log_time_order=False):
                raws[channel.topic].append(message.data)
                logs[channel.topic].append(message.log_time)
        stats = summary.statistics.channel_message_counts
        counts = {t: len(v) for t, v in raws.items()}
        for topic in topics.values():
            expected = stats.get(by_topic[topic].id, 0)
            if counts[topic] != expected:
                raise RecordingError(file, f"read {counts[topic]} messages but the summary counts "
                                     f"{expected}; {salvage_mcap(path)}", topic,
                                     rule="message_count")
            if counts[topic] == 0:
                raise RecordingError(file, "required IMU topic has no messages", topic,
                                     rule="topic_empty")
        streams = {}
        for seg, topic in topics.items():
            chan = by_topic[topic]
            schema = summary.schemas[chan.schema_id]
            key = (schema.name, schema.encoding, schema.data)
            if key not in _MCAP_DECODERS:
                _MCAP_DECODERS[key] = DecoderFactory().decoder_for(chan.message_encoding, schema)
            decoder = _MCAP_DECODERS[key]
            if decoder is None:
                raise RecordingError(file, "no ROS 2 decoder for the channel's schema", topic,
                                     rule="decoder")
            st, fl, _ = decode_topic(file, topic, "imu", raws[topic],
                                     np.asarray(logs[topic], np.int64), False, decoder,
                                     cfg.verify_samples)
            streams[seg] = _finish_stream(file, topic, st, np.asarray(logs[topic], np.int64), fl,
                                          max_reorder_ns)
    return ImuRecording(file, streams, counts, crc_checked=True)


# ------------------------------------------------------------------ raw read (bench baseline)


def read_raw_bytes(path: str | Path) -> tuple[int, int]:
    """Iterate every message's raw bytes without decoding: (messages, payload bytes).

    The baseline of the ingest benchmark: what the libraries cost before any deserialisation.
    """
    path = Path(path)
    n = size = 0
    if path.is_file() and path.suffix == ".mcap":
        from mcap.reader import make_reader

        with path.open("rb") as f:
            for _, _, message in make_reader(f).iter_messages(log_time_order=False):
                n += 1
                size += len(message.data)
        return n, size
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        for _, _, raw in reader.messages():
            n += 1
            size += len(raw)
    return n, size
