"""``reports/rerun/ingest.rrd``: what ingest made of each sampled trial, and the clock summary.

One tab per sampled trial (``rerun.sample_trials_per_task`` per task), opening on the first:

* the NESM URDF driven by the interim table's joints (the four NESM encoders, wPS from the two
  IMUs), with the two IMUs as boxes strapped on the forearm and the hand;
* the interim joints [deg]; the raw encoder angles minus the aligned ones [deg] (the raw samples,
  against the interim table interpolated at their stamps);
* wPS [deg]: raw (IMU relative angle), filtered (Kalman), smoothed (interim table) and the
  simulated truth where there is one; each estimate minus the truth on its own axis;
* the IMUs' orientation (roll, pitch, yaw) [deg] and the hand IMU heading offset.

A last tab, "clock (all trials)", has one bar per trial: the clock offset [ms], drift [ppm] and
alignment error against the truth [ms] on three plots, and the stage's warnings (quarantined
recordings), or an entry saying there were none.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from pipeline.core import kinematics as kin
from pipeline.core import viz

STAGE = "ingest"
SERIES_HZ = 50.0
IMU_AXES = ("roll", "pitch", "yaw")
IMU_COLOURS = {
    "forearm": ((31, 119, 180), (44, 160, 44), (214, 39, 40)),
    "hand": ((174, 199, 232), (152, 223, 138), (255, 152, 150)),
}


def blueprint(samples: list[str]) -> rrb.Blueprint:
    tabs = []
    for tid in samples:
        base = f"/trials/{tid}"
        tabs.append(
            rrb.Vertical(
                rrb.Horizontal(
                    viz.scene_view(f"{base}/scene", f"{tid}: interim joints on the URDF arm, "
                                   "IMUs on forearm and hand"),
                    viz.series_view(f"{base}/joints", f"{tid}: interim joints [deg]"),
                    column_shares=[1, 1],
                ),
                rrb.Grid(
                    viz.series_view(f"{base}/raw_minus_aligned",
                                    f"{tid}: NESM raw - aligned [deg]"),
                    viz.series_view(f"{base}/wps", f"{tid}: wPS [deg]"),
                    viz.series_view(f"{base}/wps_error", f"{tid}: wPS - truth [deg]"),
                    viz.series_view(f"{base}/imu", f"{tid}: IMU orientation [deg]"),
                    grid_columns=4,
                ),
                row_shares=[3, 2],
                name=tid,
            )
        )
    clock = rrb.Vertical(
        rrb.Horizontal(
            rrb.BarChartView(origin="/clock/offset_ms", name="clock offset per trial [ms] "
                             "(x: trial in episodes order)"),
            rrb.BarChartView(origin="/clock/drift_ppm", name="clock drift per trial [ppm]"),
            rrb.BarChartView(origin="/clock/alignment_error_ms",
                             name="clock alignment error vs truth per trial [ms]"),
        ),
        rrb.TextLogView(origin="/logs", name="warnings (quarantined recordings)"),
        row_shares=[3, 1],
        name="clock (all trials)",
    )
    return viz.blueprint(rrb.Tabs(*tabs, clock, active_tab=0))


def _record_trial(rec: rr.RecordingStream, tid: str, data: dict[str, Any],
                  lengths: tuple[float, float] | None, arm_fps: float) -> None:
    base = f"trials/{tid}"
    table: pd.DataFrame = data["table"]
    t = table["t"].to_numpy(float)
    q = table[list(kin.JOINTS)].to_numpy(float)
    step = max(1, round(len(t) / max(t[-1] - t[0], 1e-9) / SERIES_HZ))
    viz.log_joints(rec, f"{base}/joints", t[::step], q[::step])

    # Raw encoder samples against the interim table interpolated at their stamps.
    t_raw = np.asarray(data["t_raw"], float)
    q_raw = np.asarray(data["q_raw"], float)
    order = np.argsort(t_raw, kind="stable")
    t_raw, q_raw = t_raw[order], q_raw[order]
    keep = (t_raw >= t[0]) & (t_raw <= t[-1])
    aligned = np.stack([np.interp(t_raw[keep], t, q[:, j]) for j in range(q_raw.shape[1])], 1)
    raw_step = max(1, round(keep.sum() / max(len(t[::step]), 1)))
    viz.log_joints(rec, f"{base}/raw_minus_aligned", t_raw[keep][::raw_step],
                   (q_raw[keep] - aligned)[::raw_step], kin.NESM_JOINTS, suffix=" raw - aligned")

    # wPS estimates, and each minus the truth.
    wps = {"raw": table["wPS_raw"].to_numpy(float), "filtered": table["wPS_filt"].to_numpy(float),
           "smoothed": table["wPS"].to_numpy(float)}
    for key, values in wps.items():
        viz.log_series(rec, f"{base}/wps/{key}", t[::step], np.rad2deg(values[::step]), key)
    if data["truth"] is not None:
        tt, wt = (np.asarray(a, float) for a in data["truth"])
        viz.log_series(rec, f"{base}/wps/truth", tt[:: max(1, len(tt) // len(t[::step]))],
                       np.rad2deg(wt[:: max(1, len(tt) // len(t[::step]))]), "truth")
        truth_on_grid = np.interp(t, tt, wt)
        for key, values in wps.items():
            viz.log_series(rec, f"{base}/wps_error/{key}", t[::step],
                           np.rad2deg(values - truth_on_grid)[::step], key,
                           name=f"{viz.STYLES[key].name} - truth")

    # IMU orientations, and the hand IMU's heading offset.
    for seg in ("forearm", "hand"):
        euler = Rotation.from_quat(data["imu"][f"{seg}_quat"]).as_euler("xyz", degrees=True)
        for k, axis in enumerate(IMU_AXES):
            viz.log_series(rec, f"{base}/imu/{seg}_{axis}", t[::step], euler[::step, k],
                           viz.Style(f"{seg} {axis}", IMU_COLOURS[seg][k], 1.2))
    viz.log_series(rec, f"{base}/imu/hand_heading_offset", t[::step],
                   np.rad2deg(np.asarray(data["heading"], float))[::step],
                   viz.Style("hand IMU heading offset", (40, 40, 40), 2.0))

    # The arm: interim joints on the URDF, the IMUs strapped on the forearm and the hand.
    arm_step = max(1, round(len(t) / max(t[-1] - t[0], 1e-9) / arm_fps))
    arm = viz.Arm(rec, f"{base}/scene/arm", lengths)
    arm.move(t[::arm_step], q[::arm_step])
    rec.log(f"{base}/scene/arm/imu_forearm", rr.CoordinateFrame(arm.frame("forearm_link")),
            rr.Boxes3D(centers=[[0.0, 0.045, -0.2]], half_sizes=[[0.02, 0.012, 0.03]],
                       colors=[(31, 119, 180)], labels=["forearm IMU"], fill_mode="solid"),
            static=True)
    rec.log(f"{base}/scene/arm/imu_hand", rr.CoordinateFrame(arm.frame("hand")),
            rr.Boxes3D(centers=[[0.03, 0.0, 0.06]], half_sizes=[[0.01, 0.02, 0.025]],
                       colors=[(174, 199, 232)], labels=["hand IMU"], fill_mode="solid"),
            static=True)


def _bars(rec: rr.RecordingStream, entity: str, values: np.ndarray, style: viz.Style) -> None:
    values = np.asarray(values, float)
    rec.log(entity, rr.BarChart(np.nan_to_num(values), color=style.color,
                                abscissa=np.arange(len(values), dtype=float)), static=True)


def record(
    params: Any,
    samples: dict[str, dict[str, Any]],
    episodes: pd.DataFrame,
    metrics_rows: list[dict[str, Any]],
    reasons: list[Any],
    rrd_dir: Path,
) -> None:
    """Record the sampled trials and the clock summary into ``<rrd_dir>/ingest.rrd``."""
    rec = viz.open_recording(STAGE, params.seed, blueprint(list(samples)), rrd_dir,
                             application_id=params.rerun.application_id)
    handler = viz.attach_warnings(rec)
    try:
        for r in reasons:
            viz.log_text(rec, "logs", f"quarantined {r.trial_id}: {r.file} [{r.topic}] "
                         f"{r.reason}", rr.TextLogLevel.WARN)
        viz.log_info_if_quiet(rec, handler, f"no warnings: {len(episodes)} trials ingested, "
                              "none quarantined", n_logged=len(reasons))
        if len(episodes):
            _bars(rec, "clock/offset_ms", episodes["clock_offset_s"].to_numpy(float) * 1e3,
                  viz.STYLES["aligned"])
            _bars(rec, "clock/drift_ppm", episodes["clock_drift_ppm"].to_numpy(float),
                  viz.STYLES["aligned"])
            err = [m.get("clock_error_s", np.nan) * 1e3 for m in metrics_rows]
            _bars(rec, "clock/alignment_error_ms", np.asarray(err, float),
                  viz.STYLES["filtered"])
        arms = episodes.set_index("trial_id")[["upper_arm_m", "forearm_m"]] if len(
            episodes) else None
        for tid, data in samples.items():
            row = arms.loc[tid] if arms is not None and tid in arms.index else None
            lengths = None if row is None else (float(row["upper_arm_m"]), float(row["forearm_m"]))
            _record_trial(rec, tid, data, lengths, params.rerun.arm_fps)
    finally:
        logging.getLogger().removeHandler(handler)
        viz.close_recording(rec)
