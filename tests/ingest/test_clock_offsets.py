"""IMU loggers whose clocks lie seconds to a minute off the NESM's, on clean simulated trials.

A rig's two loggers are separate devices started by hand: the IMU clock may be 1.5 s, 10 s or a
minute off, drifting by a consumer crystal's few hundred ppm. Each case is one trial simulated
by the project's simulator with the IMU clock set exactly, written in the rig's formats and
ingested by the stage's own per-trial path on the default ingest settings: none is
quarantined, and the clock and wPS errors stay within the targets of the default world
(``summary.figures``: clock error <= 10 ms, wPS RMSE <= 1 deg).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.core.params import Limits
from pipeline.ingest import stage as ingest
from pipeline.ingest.params import IngestParams
from pipeline.ingest.plausibility import PlausibilityLimits
from tests.helpers import rig

CFG = IngestParams.model_validate(rig.PARAMS["ingest"])
LIMITS = PlausibilityLimits.from_params(
    Limits.model_validate(rig.PARAMS["limits"]).mechanical_deg.as_array_rad()[:4],
    CFG.plausibility)
TASKS = ("drink", "pour", "shap")
CASES = [(offset, drift) for offset in (0.0, 1.5, -1.5, 10.0, -10.0, 60.0, -60.0)
         for drift in (300.0, -300.0)]
# How long the IMU logger records before and after the NESM log: the simulator's 0.6 s, and a
# logger started (and stopped) 5 s apart from the NESM for the larger offsets.
LEAD_S = {0.0: 0.6, 1.5: 0.6, -1.5: 0.6, 10.0: 5.0, -10.0: 0.6, 60.0: 5.0, -60.0: 5.0}


def _ingest(root: Path, row: dict, cfg: IngestParams, truth: dict | None) -> dict:
    out = root / "out"
    out.mkdir(exist_ok=True)
    return ingest.process_trial(row, root, out, cfg, truth, False, LIMITS)


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> list[dict]:
    """Every (offset, drift) case: one trial each, tasks and formats taken in turn."""
    mp = pytest.MonkeyPatch()
    out = []
    try:
        for k, (offset, drift) in enumerate(CASES):
            root = tmp_path_factory.mktemp(f"rig{k:02d}")
            task, fmt = TASKS[k % 3], rig.FORMATS[(k // 3) % 3]
            data = rig.simulate(task, k, offset, drift, LEAD_S[offset], monkeypatch=mp)
            tid = f"{task}-i{k:02d}"
            row = rig.write(root, data, tid, fmt)
            res = _ingest(root, row, CFG, rig.truth(data, tid))
            out.append({"offset": offset, "drift": drift, "task": task, "fmt": fmt, **res})
    finally:
        mp.undo()
    return out


def test_every_offset_and_drift_is_aligned_within_the_targets(results) -> None:
    quarantined = [(r["offset"], r["drift"], r["quarantine"]) for r in results
                   if "quarantine" in r]
    assert not quarantined
    errors_ms = np.array([r["clock_error_s"] * 1e3 for r in results])
    assert errors_ms.max() <= 10.0, errors_ms.round(2)
    for r in results:  # the offset found is the one set, drift included (t = 0 of the trial)
        assert abs(r["episode"]["clock_offset_s"] - r["offset"]) < 0.01, r["episode"]
    sq = sum(r["wps_sq_err"]["smoothed"] for r in results)
    n = sum(r["wps_sq_err"]["n"] for r in results)
    assert np.rad2deg(np.sqrt(sq / n)) <= 1.0


def test_a_bound_on_the_offset_is_named_when_the_best_lag_sits_on_it(tmp_path, monkeypatch):
    """With ``max_offset_s`` set below the rig's offset, the reason names the key and its value
    instead of blaming the motion."""
    data = rig.simulate("drink", 40, 1.5, 0.0, monkeypatch=monkeypatch)
    row = rig.write(tmp_path, data, "drink-i40", "ros1")
    bounded = CFG.model_copy(update={"clock": CFG.clock.model_copy(update={"max_offset_s": 1.0})})
    reason = _ingest(tmp_path, row, bounded, None)["quarantine"]
    assert reason.rule == "clock_search_bound" and reason.at == "whole file"
    assert "ingest.clock.max_offset_s = 1 s" in reason.reason
    assert "same motion" not in reason.reason
    assert "quarantine" not in _ingest(tmp_path, row, CFG, None)  # the default finds it


def test_an_imu_log_covering_half_the_trial_is_blamed_on_its_coverage(tmp_path, monkeypatch):
    data = rig.simulate("pour", 41, 10.0, 100.0, monkeypatch=monkeypatch)
    n = data.imu.streams["forearm"].stamp_ns.size
    half = rig.keep_imu(data.imu, slice(0, n // 2))  # the logger stopped halfway
    row = rig.write(tmp_path, data, "pour-i41", "ros2_mcap", imu=half)
    reason = _ingest(tmp_path, row, CFG, None)["quarantine"]
    assert reason.rule == "imu_coverage" and reason.at == "whole file"
    assert "ingest.max_gap_s = 0.1 s" in reason.reason
    assert "same motion" not in reason.reason


def test_an_imu_logger_started_late_is_blamed_on_its_coverage(tmp_path, monkeypatch):
    """A log as long as the trial but shifted in time (started 3 s late, stopped 3 s late): the
    motion matches best at the edge of the lags at which the log could cover the trial."""
    data = rig.simulate("shap", 42, -10.0, 0.0, lead_s=3.0, monkeypatch=monkeypatch)
    stamps = data.imu.streams["forearm"].stamp_ns
    late = rig.keep_imu(data.imu, slice(int(np.searchsorted(stamps, stamps[0] + 6e9)), None))
    row = rig.write(tmp_path, data, "shap-i42", "ros1", imu=late)
    reason = _ingest(tmp_path, row, CFG, None)["quarantine"]
    assert reason.rule == "imu_coverage", reason
    assert "same motion" not in reason.reason
