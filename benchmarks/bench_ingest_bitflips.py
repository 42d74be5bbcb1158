"""Detection of single-bit flips in the joint values of ROS 1 bags (issue #14), on the default
world's recordings (``paths.recordings``, after ``dvc repro``).

* ``position``: `POSITION_TRIES` seeded flips (trial, JointState message, joint, bit 0..63) in
  ``position``, each judged by the ingest stage's own per-trial function (`process_trial`: read,
  plausibility, clock alignment, wPS, schema). Target: flips that move a value by more than 1°
  are flagged in >= 99 % of the tries.
* ``velocity``: `VELOCITY_TRIES` flips in ``velocity`` judged by the NESM half of the stage
  (read + plausibility), binned by how far the flip moves the value; for the record (no stage
  downstream of ingest reads the logged velocities).
* ``clean``: the same function on every clean ROS 1 trial used: false quarantines (must be 0).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.bitflips import sweep
from pipeline.cli import load_all_params
from pipeline.core.kinematics import NESM_JOINTS
from pipeline.ingest.plausibility import PlausibilityLimits
from pipeline.ingest.stage import process_trial

POSITION_TRIES = 2500  # ~a quarter move a value by > 1 deg
VELOCITY_TRIES = 600
SEED = 14


def run() -> dict:
    params = load_all_params()
    cfg = params.ingest
    root = params.paths["recordings"]
    manifest = pd.read_csv(root / cfg.manifest.file)
    limits = PlausibilityLimits.from_params(
        params.limits.mechanical_deg.as_array_rad()[: len(NESM_JOINTS)], cfg.plausibility)
    out_dir = Path(tempfile.mkdtemp(prefix="bench-bitflips-"))

    def stage(work: Path, row: pd.Series):
        imu = work / row["imu_path"]
        if not imu.exists():
            imu.parent.mkdir(parents=True, exist_ok=True)
            os.symlink((root / row["imu_path"]).resolve(), imu)
        res = process_trial(row.to_dict(), work, out_dir, cfg, None, False, limits)
        return res.get("quarantine")

    ros1 = manifest[manifest["nesm_path"].str.endswith(".bag")]
    started = time.perf_counter()
    clean = [process_trial(r.to_dict(), root, out_dir, cfg, None, False, limits)
             for _, r in ros1.iterrows()]
    false_quarantines = [c["quarantine"].reason for c in clean if "quarantine" in c]
    clean_s = time.perf_counter() - started

    started = time.perf_counter()
    position = sweep(root, ros1, cfg, limits, POSITION_TRIES, SEED, "position", stage)
    position_s = time.perf_counter() - started
    started = time.perf_counter()
    velocity = sweep(root, ros1, cfg, limits, VELOCITY_TRIES, SEED + 1, "velocity",
                     return_rows=True)
    velocity_s = time.perf_counter() - started
    rows = velocity.pop("rows")
    change = np.rad2deg(rows["delta"].to_numpy())  # deg/s, inf when the result is not finite
    velocity["by_change_deg_s"] = {}
    # velocity_difference fires above 60 deg/s, position_velocity above ~200 deg/s (0.5 deg over
    # half a 5 ms step), joint_speed beyond 600 deg/s
    for name, lo, hi in (("<=10", -1.0, 10.0), ("10-60", 10.0, 60.0), ("60-200", 60.0, 200.0),
                         (">200", 200.0, np.inf)):
        mask = (change > lo) & (change <= hi)
        n, k = int(mask.sum()), int(rows.loc[mask, "flagged"].sum())
        velocity["by_change_deg_s"][name] = {"tries": n, "flagged": k,
                                             "rate": k / n if n else None}
    return {
        "dataset": {"recordings": str(root), "ros1_trials": len(ros1), "seed": SEED},
        "position": position,
        "velocity": velocity,
        "clean": {"trials": len(ros1), "false_quarantines": len(false_quarantines),
                  "reasons": false_quarantines[:10]},
        "target": {"moved_over_1deg_rate_min": 0.99, "met": bool(
            position["moved_over_1deg"]["rate"] is not None
            and position["moved_over_1deg"]["rate"] >= 0.99 and not false_quarantines)},
        "seconds": {"clean": clean_s, "position": position_s, "velocity": velocity_s},
    }
