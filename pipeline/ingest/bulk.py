"""Bulk decoding of fixed-layout ROS messages (JointState, Imu, PoseStamped) with numpy.

Deserialising message by message in Python costs several times the raw read. Within one recording
the messages of a topic share one byte layout (same frame id, same joint names, same array
lengths), so a whole topic is one ``(M, L)`` byte matrix: the layout is walked once on a template
message, every other message must match the template's constant bytes exactly (lengths, names,
frame id), and the numeric fields are read as strided float64/uint32 views. Messages that do not
match go to their own layout group, so nothing is guessed. Callers verify a sample of messages
against the library's own deserialiser (`pipeline.ingest.readers`).

Wire formats: ROS 1 (little-endian, no alignment, strings without terminator, header with a
``seq``) and CDR as used by ROS 2 (4-byte encapsulation header, alignment to the field size
relative to the payload start, strings with a NUL terminator).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from pipeline.ingest.errors import LayoutError

# Field kinds: "header" (stamp + frame id), "string", "string[]", "f64[]", ("f64", n).
JOINT_STATE = (("header", "header"), ("name", "string[]"), ("position", "f64[]"),
               ("velocity", "f64[]"), ("effort", "f64[]"))
IMU = (("header", "header"), ("orientation", ("f64", 4)), ("orientation_covariance", ("f64", 9)),
       ("angular_velocity", ("f64", 3)), ("angular_velocity_covariance", ("f64", 9)),
       ("linear_acceleration", ("f64", 3)), ("linear_acceleration_covariance", ("f64", 9)))
POSE_STAMPED = (("header", "header"), ("position", ("f64", 3)), ("orientation", ("f64", 4)))

CDR_LE = b"\x00\x01"


@dataclass(frozen=True)
class Layout:
    """Where each field sits in one message; ``const`` marks bytes that must repeat exactly."""

    size: int
    stamp: int  # offset of (sec, nanosec) as two 32-bit ints
    arrays: dict[str, tuple[int, int]]  # name -> (byte offset, number of float64)
    strings: dict[str, list[str]]
    const: np.ndarray  # (size,) bool


def walk_layout(raw: bytes, spec: tuple, ros1: bool) -> Layout:
    """Walk one serialised message and return its layout; raise `LayoutError` when it is not one.

    Parameters
    ----------
    raw : bytes
        One serialised message (ROS 1 or CDR).
    spec : tuple
        Field kinds in order, e.g. `JOINT_STATE`.
    ros1 : bool
        ROS 1 wire format when True, else CDR.
    """
    n = len(raw)
    const = np.ones(n, dtype=bool)
    arrays: dict[str, tuple[int, int]] = {}
    strings: dict[str, list[str]] = {}
    base = 0 if ros1 else 4
    if not ros1:
        if n < 4 or raw[:2] != CDR_LE:
            raise LayoutError(f"not little-endian CDR (encapsulation {raw[:4].hex()})")
    pos = base

    def align(size: int) -> None:
        nonlocal pos
        if not ros1:
            pos = base + (-(-(pos - base) // size)) * size

    def u32() -> int:
        nonlocal pos
        align(4)
        if pos + 4 > n:
            raise LayoutError(f"message ends inside a length field at byte {pos}")
        (value,) = struct.unpack_from("<I", raw, pos)
        pos += 4
        return value

    def string() -> str:
        nonlocal pos
        length = u32()
        if pos + length > n:
            raise LayoutError(f"string of {length} bytes runs past the message end ({n})")
        data = raw[pos:pos + length]
        pos += length
        if not ros1:
            if length == 0 or data[-1:] != b"\x00":
                raise LayoutError("CDR string without NUL terminator")
            data = data[:-1]
        return bytes(data).decode("utf-8", errors="replace")

    def f64(name: str, count: int) -> None:
        nonlocal pos
        if count:
            align(8)
        if pos + 8 * count > n:
            raise LayoutError(f"{name}: {count} float64 run past the message end ({n})")
        arrays[name] = (pos, count)
        const[pos:pos + 8 * count] = False
        pos += 8 * count

    stamp = -1
    for name, kind in spec:
        if kind == "header":
            if ros1:
                align(4)
                const[pos:pos + 4] = False  # seq changes every message
                pos += 4
            align(4)
            stamp = pos
            const[pos:pos + 8] = False
            pos += 8
            strings["frame_id"] = [string()]
        elif kind == "string":
            strings[name] = [string()]
        elif kind == "string[]":
            count = u32()
            if count > n:
                raise LayoutError(f"{name}: implausible sequence length {count}")
            strings[name] = [string() for _ in range(count)]
        elif kind == "f64[]":
            count = u32()
            if 8 * count > n:
                raise LayoutError(f"{name}: implausible sequence length {count}")
            f64(name, count)
        else:
            f64(name, kind[1])
    # CDR writers may pad the end to a multiple of 4; anything beyond is not this type.
    if n - pos > (0 if ros1 else 3) or pos > n:
        raise LayoutError(f"{n - pos} unexplained trailing bytes (message of {n} bytes)")
    return Layout(size=n, stamp=stamp, arrays=arrays, strings=strings, const=const)


@dataclass
class BulkResult:
    """Decoded fields of M messages, in input order."""

    stamp_ns: np.ndarray  # (M,) int64
    arrays: dict[str, np.ndarray]  # name -> (M, count) float64
    strings: dict[str, list[str]]  # from the (single) layout
    index: np.ndarray  # (M,) positions in the caller's message list
    template: int  # caller's index of the template message


def decode_group(raws: list[bytes], index: np.ndarray, spec: tuple, ros1: bool) -> list[BulkResult]:
    """Decode messages in bulk, one `BulkResult` per distinct layout.

    Raises
    ------
    LayoutError
        A message cannot be walked as `spec` at all.
    """
    results: list[BulkResult] = []
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
    for length in np.unique(lengths):
        members = np.flatnonzero(lengths == length)
        while members.size:
            template = raws[members[0]]
            layout = walk_layout(template, spec, ros1)
            block = np.frombuffer(b"".join(raws[i] for i in members), dtype=np.uint8)
            block = block.reshape(members.size, int(length))
            const_idx = np.flatnonzero(layout.const)
            tmpl = np.frombuffer(template, dtype=np.uint8)
            same = np.all(block[:, const_idx] == tmpl[const_idx], axis=1)
            rows = block[same]
            words = np.ascontiguousarray(rows[:, layout.stamp:layout.stamp + 8]).view("<u4")
            sec = words[:, 0].astype(np.int64)
            if not ros1:
                sec = words[:, 0].view("<i4").astype(np.int64)  # builtin_interfaces: int32 sec
            stamp = sec * 1_000_000_000 + words[:, 1].astype(np.int64)
            arrays = {
                name: np.ascontiguousarray(rows[:, off:off + 8 * cnt]).view("<f8").reshape(-1, cnt)
                for name, (off, cnt) in layout.arrays.items()
            }
            results.append(BulkResult(stamp, arrays, layout.strings, index[members[same]],
                                      int(index[members[0]])))
            members = members[~same]
    return results
