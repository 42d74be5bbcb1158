"""Ingest throughput against a raw read of the same files, measured in the same run.

``run()`` times, in one process (no joblib, so the figures compare like with like):

* ``raw_read``: every NESM and IMU recording's messages iterated as bytes, no decoding
  (rosbags' AnyReader for the bags, mcap's reader for the IMU logs) — the floor;
* ``ingest``: what the stage does per trial minus the Parquet writes: read + bulk-decode + check
  both logs, clock alignment, grid, wPS Kalman filter + RTS smoother;
* ``per_message_deserialise``: rosbags' / mcap-ros2's per-message deserialisers on the first
  trials, the path bulk decoding replaces (for the record; scaled to messages/s).

Dataset: ``paths.recordings`` of ``params.yaml`` (the default dataset after ``dvc repro``).
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from pipeline.cli import load_all_params
from pipeline.core.tasks import TASKS
from pipeline.ingest.readers import read_imu, read_nesm, read_raw_bytes
from pipeline.ingest.trial import assemble_trial

PER_MESSAGE_TRIALS = 15


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() \
        else path.stat().st_size


def _per_message(paths: list[tuple[Path, Path]]) -> tuple[int, float]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    n = 0
    start = time.perf_counter()
    for nesm, imu in paths:
        with AnyReader([nesm]) as reader:
            for conn, _, raw in reader.messages():
                reader.deserialize(raw, conn.msgtype)
                n += 1
        with imu.open("rb") as f:
            for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    log_time_order=False):
                n += 1
    return n, time.perf_counter() - start


def run() -> dict:
    params = load_all_params()
    cfg = params.ingest
    raw = params.paths["recordings"]
    manifest = pd.read_csv(raw / cfg.manifest.file)
    paths = [(raw / r.nesm_path, raw / r.imu_path) for r in manifest.itertuples()]
    n_bytes = sum(_size(a) + _size(b) for a, b in paths)

    # Warm the page cache so that neither side pays the disk.
    for a, b in paths:
        read_raw_bytes(a)
        read_raw_bytes(b)
    start = time.perf_counter()
    n_messages = 0
    for a, b in paths:
        n_messages += read_raw_bytes(a)[0] + read_raw_bytes(b)[0]
    raw_s = time.perf_counter() - start

    start = time.perf_counter()
    decode_s = 0.0
    for row, (a, b) in zip(manifest.itertuples(), paths, strict=True):
        t0 = time.perf_counter()
        nesm = read_nesm(a, cfg, TASKS[row.task].objects)
        imu = read_imu(b, cfg)
        decode_s += time.perf_counter() - t0
        assemble_trial(nesm, imu, cfg)
    ingest_s = time.perf_counter() - start

    n_pm, pm_s = _per_message(paths[:PER_MESSAGE_TRIALS])
    mb = n_bytes / 1e6
    return {
        "trials": len(paths),
        "messages": n_messages,
        "megabytes": mb,
        "raw_read_s": raw_s,
        "raw_read_mb_s": mb / raw_s,
        "raw_read_msg_s": n_messages / raw_s,
        "ingest_s": ingest_s,
        "ingest_mb_s": mb / ingest_s,
        "ingest_msg_s": n_messages / ingest_s,
        "ingest_over_raw": ingest_s / raw_s,
        "decode_s": decode_s,
        "decode_over_raw": decode_s / raw_s,
        "per_message_deserialise_msg_s": n_pm / pm_s,
        "per_message_trials": min(PER_MESSAGE_TRIALS, len(paths)),
        "bulk_decode_msg_s": n_messages / decode_s,
        "target_ingest_over_raw": 2.0,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
