"""Small in-memory NESM/IMU logs for reader tests."""

from __future__ import annotations

import numpy as np

from pipeline.simulate.writers import (
    ImuLog,
    ImuSeries,
)
from tests.helpers.params import ingest_params

NAMES = ("sAA", "sFE", "sIE", "eFE")


CFG = ingest_params()
T0 = 1_555_000_000 * 10**9


def _imu_log(n: int = 300) -> ImuLog:
    rng = np.random.default_rng(2)
    stamp = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    streams = {}
    for seg in ("forearm", "hand"):
        quat = rng.normal(size=(n, 4))
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        streams[seg] = ImuSeries(stamp, stamp, quat, rng.normal(size=(n, 3)),
                                 rng.normal(size=(n, 3)), frame_id=f"imu_{seg}")
    return ImuLog(streams)
