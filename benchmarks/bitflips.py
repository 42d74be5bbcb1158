"""Single-bit flips in the joint values of ROS 1 bags, and whether ingest flags them.

ROS 1 bags carry no checksum: a bit flipped on disk or in transit is read back as a valid bag
whose JointState holds a different float64. `sweep` flips one bit per try in a copy of a clean
bag — a seeded draw of trial, message, joint and bit (0..63, sign, exponent and mantissa alike) in
the ``position`` (or ``velocity``) array — and runs what the ingest stage runs on the copy. A try
counts as flagged when the trial is quarantined (any rule; the rule and topic are kept).

The figure the issue asks for is the flagged share of flips that move the value by more than 1°
(non-finite results included; they are reported apart as well). Flips that move it by less are
reported for the record: they change the demonstration by less than the encoder noise allows to
see.

Used by ``benchmarks/bench_ingest_bitflips.py`` (the full sweep) and by a fast test.
"""

from __future__ import annotations

import shutil
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.stats import beta

from pipeline.core.tasks import TASKS
from pipeline.ingest import bulk
from pipeline.ingest.params import IngestParams
from pipeline.ingest.plausibility import PlausibilityLimits, check_nesm
from pipeline.ingest.readers import RecordingError, read_nesm

ONE_DEG = np.deg2rad(1.0)  # rad (position) or rad/s (velocity: "moved by more than 1 deg/s")
MAX_LISTED = 20


@dataclass(frozen=True)
class Target:
    """Where one JointState's arrays sit in a bag file: byte offsets of its float64 fields."""

    message: int
    stamp_ns: int
    offsets: dict[str, int]  # field -> file offset of element 0


def locate_joint_states(bag: Path, topic: str) -> tuple[bytes, list[Target]]:
    """The bag's bytes and, for every message on `topic`, the file offsets of its arrays.

    A ROS 1 bag stores message data verbatim (the simulator writes uncompressed chunks); each
    message is found after the previous one, its layout walked with the bulk decoder's walker.
    """
    from rosbags.rosbag1 import Reader

    data = bag.read_bytes()
    targets: list[Target] = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        start = 0
        for k, (_, _, raw) in enumerate(reader.messages(connections=conns)):
            at = data.find(raw, start)
            if at < 0:
                raise ValueError(f"{bag}: message {k} not found verbatim (compressed chunks?)")
            layout = bulk.walk_layout(raw, bulk.JOINT_STATE, ros1=True)
            sec, nsec = np.frombuffer(raw[layout.stamp:layout.stamp + 8], "<u4")
            targets.append(Target(k, int(sec) * 10**9 + int(nsec),
                                  {name: at + off for name, (off, _) in layout.arrays.items()}))
            start = at + len(raw)
    return data, targets


def flipped(value: float, bit: int) -> float:
    """`value` with bit `bit` of its IEEE-754 double flipped (0 = mantissa LSB, 63 = sign)."""
    raw = np.array([value], "<f8").view("<u8")
    raw ^= np.uint64(1) << np.uint64(bit)
    return float(raw.view("<f8")[0])


def sweep(root: Path, manifest: pd.DataFrame, cfg: IngestParams, limits: PlausibilityLimits,
          n_tries: int, seed: int, field: str = "position",
          stage: Any = None, return_rows: bool = False) -> dict[str, Any]:
    """`n_tries` seeded single-bit flips in `field` of the ROS 1 trials of `manifest` under `root`.

    Parameters
    ----------
    stage : callable ``(bag_path, row) -> QuarantineReason | None``, optional
        What decides "flagged"; default: `read_nesm` + `check_nesm`, the NESM half of the stage's
        `process_trial` (the benchmark passes the whole `process_trial`).

    Returns
    -------
    dict: counts and rates per class (moved > 1° / <= 1° / non-finite), rules that fired, the
    topics blamed, and the missed flips (trial, message, joint, bit, values); with `return_rows`
    also ``rows``, one per try (a DataFrame).
    """
    rng = np.random.default_rng(seed)
    ros1 = manifest[manifest["nesm_path"].str.endswith(".bag")].reset_index(drop=True)
    if ros1.empty:
        raise ValueError("no ROS 1 trials to corrupt")
    topic = cfg.topics.joint_states
    bags = {r.trial_id: locate_joint_states(root / r.nesm_path, topic) for r in ros1.itertuples()}
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bitflips-") as tmp:
        work = Path(tmp)
        for _ in range(n_tries):
            row = ros1.iloc[int(rng.integers(len(ros1)))]
            data, targets = bags[row["trial_id"]]
            target = targets[int(rng.integers(len(targets)))]
            joint = int(rng.integers(len(cfg.joint_names)))
            bit = int(rng.integers(64))
            at = target.offsets[field] + 8 * joint
            before = float(np.frombuffer(data, "<f8", 1, at)[0])
            after = flipped(before, bit)
            corrupt = bytearray(data)
            corrupt[at:at + 8] = np.array([after], "<f8").tobytes()
            bag = work / row["nesm_path"]
            bag.parent.mkdir(parents=True, exist_ok=True)
            bag.write_bytes(bytes(corrupt))
            if stage is None:
                reason = _nesm_half(bag, row, cfg, limits)
            else:
                reason = stage(work, row)
            delta = abs(after - before) if np.isfinite(after) else np.inf
            rows.append({
                "trial_id": row["trial_id"], "message": target.message, "joint": joint,
                "bit": bit, "before": before, "after": after, "delta": delta,
                "flagged": reason is not None,
                "rule": getattr(reason, "rule", None), "topic": getattr(reason, "topic", None),
            })
        shutil.rmtree(work, ignore_errors=True)
    table = pd.DataFrame(rows)
    out = summarise(table, field, topic)
    if return_rows:
        out["rows"] = table
    return out


def _nesm_half(bag: Path, row: pd.Series, cfg: IngestParams, limits: PlausibilityLimits):
    try:
        check_nesm(read_nesm(bag, cfg, TASKS[row["task"]].objects), limits)
    except RecordingError as err:
        return err
    return None


def summarise(df: pd.DataFrame, field: str, topic: str) -> dict[str, Any]:
    """Rates per class of the tries in `df` (one row per flip)."""
    big = df["delta"] > ONE_DEG  # inf included
    nonfinite = ~np.isfinite(df["after"])

    def rate(mask: pd.Series) -> dict[str, Any]:
        n = int(mask.sum())
        k = int(df.loc[mask, "flagged"].sum())
        # one-sided 95 % Clopper-Pearson lower bound: what the tries can vouch for
        lower = float(beta.ppf(0.05, k, n - k + 1)) if k else 0.0
        return {"tries": n, "flagged": k, "rate": (k / n) if n else None,
                "rate_lower95": lower if n else None}

    flagged_big = df[big & df["flagged"]]
    missed = df[big & ~df["flagged"]]
    return {
        "field": field,
        "tries": len(df),
        "trials": int(df["trial_id"].nunique()),
        "moved_over_1deg": rate(big),
        "moved_over_1deg_finite": rate(big & ~nonfinite),
        "non_finite": rate(nonfinite),
        "moved_at_most_1deg": rate(~big),
        "rules": dict(Counter(df.loc[df["flagged"], "rule"].fillna("none"))),
        "blamed_the_joint_stream": (float((flagged_big["topic"] == topic).mean())
                                    if len(flagged_big) else None),
        "n_missed": len(missed),
        "missed": missed[["trial_id", "message", "joint", "bit", "before", "after"]]
        .head(MAX_LISTED).to_dict("records"),
    }
