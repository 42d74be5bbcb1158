"""``reports/rerun/segment.rrd``: the subtask boundaries of each sampled trial, one per tab.

Per trial: the joint angles [deg]; the joint-space speed [deg/s] the kinematic method thresholds;
the subtask index over time (the truth as a line where it exists, each method's boundaries as
markers on it: a marker off the truth's corner is a boundary error); and each method's boundary
error against the truth [ms], one marker per boundary. Without truth (real recordings) the methods
are drawn as lines. Under the tabs, the stage's warnings (segmentation failures) or an entry
saying there were none.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from pipeline.core import viz
from pipeline.core.tasks import TASKS
from pipeline.segment import boundaries as sg

STAGE = "segment"
METHODS = ("events", "kinematic")


def blueprint(trials: list[str]) -> rrb.Blueprint:
    tabs = [
        rrb.Vertical(
            viz.series_view(f"/trials/{tid}/joints", f"{tid}: joints [deg]"),
            viz.series_view(f"/trials/{tid}/speed", f"{tid}: joint-space speed [deg/s]"),
            rrb.Horizontal(
                viz.series_view(f"/trials/{tid}/subtask",
                                f"{tid}: subtask index (0 = between subtasks)"),
                viz.series_view(f"/trials/{tid}/boundary_error",
                                f"{tid}: boundary - truth [ms]"),
                column_shares=[3, 2],
            ),
            name=tid,
        )
        for tid in trials
    ]
    logs = rrb.TextLogView(origin="/logs", name="warnings")
    root = rrb.Vertical(rrb.Tabs(*tabs, active_tab=0), logs, row_shares=[5, 1]) if tabs else logs
    return viz.blueprint(root)


def _subtask_signal(t: np.ndarray, spans: pd.DataFrame, order: list[str]) -> np.ndarray:
    sig = np.zeros_like(t)
    for _, r in spans.iterrows():
        sig[(t >= r["t_start"]) & (t <= r["t_end"])] = order.index(r["subtask"]) + 1
    return sig


def record_trial(
    rec: rr.RecordingStream,
    trial_id: str,
    task: str,
    t: np.ndarray,
    q: np.ndarray,
    joints: list[str],
    speed_joints: list[str],
    spans: dict[str, pd.DataFrame],
    cfg: sg.SegmentSettings,
) -> None:
    """One trial: `t` (T,) [s], `q` (T, J) [rad], `spans` per method (and "truth")."""
    base = f"trials/{trial_id}"
    viz.log_joints(rec, f"{base}/joints", t, q, joints)
    idx = [joints.index(j) for j in speed_joints]
    speed = sg.joint_speed(q[:, idx], float(np.median(np.diff(t))), cfg.smooth_window_s)
    viz.log_series(rec, f"{base}/speed/speed", t, np.degrees(speed),
                   viz.Style(f"speed of {', '.join(speed_joints)}", (40, 40, 40), 1.5))
    order = [s.id for s in TASKS[task].subtasks]
    truth = spans.get("truth")
    if truth is not None and len(truth):
        viz.log_series(rec, f"{base}/subtask/truth", t, _subtask_signal(t, truth, order), "truth")
    for method in METHODS:
        df = spans.get(method)
        if df is None or not len(df):
            continue
        if truth is None or not len(truth):
            viz.log_series(rec, f"{base}/subtask/{method}", t, _subtask_signal(t, df, order),
                           method)
            continue
        df = df.sort_values("t_start")
        times = np.concatenate([df["t_start"].to_numpy(float), df["t_end"].to_numpy(float)])
        level = np.array([order.index(s) + 1 for s in df["subtask"]], dtype=float)
        levels = np.concatenate([level, level])
        k = np.argsort(times)
        viz.log_series(rec, f"{base}/subtask/{method}", times[k], levels[k], method,
                       markers=True, name=f"{viz.STYLES[method].name} boundaries")
        merged = df.merge(truth, on="subtask", suffixes=("", "_true"))
        if len(merged):
            t_true = np.concatenate([merged["t_start_true"], merged["t_end_true"]]).astype(float)
            err = np.concatenate([merged["t_start"] - merged["t_start_true"],
                                  merged["t_end"] - merged["t_end_true"]]).astype(float)
            k = np.argsort(t_true)
            viz.log_series(rec, f"{base}/boundary_error/{method}", t_true[k], 1e3 * err[k],
                           method, markers=True, name=f"{viz.STYLES[method].name} - truth")


def record(
    params: Any,
    sample: list[str],
    read_trial: Any,
    task_of: dict[str, str],
    all_methods: pd.DataFrame,
    truth: pd.DataFrame | None,
    unreadable: set[str],
    failures: dict[str, str],
    joints: list[str],
    cfg: sg.SegmentSettings,
    rrd_dir: Path,
) -> None:
    """Record the sampled trials into ``<rrd_dir>/segment.rrd``; `read_trial(tid)` gives
    (t, q) of a trial's interim table."""
    rec = viz.open_recording(STAGE, params.seed, blueprint(sample), rrd_dir=rrd_dir,
                             application_id=params.rerun.application_id)
    handler = viz.attach_warnings(rec)
    try:
        for tid in (t for t in sample if t not in unreadable):
            rows = all_methods[all_methods["trial_id"] == tid]
            spans = {m: df for m, df in rows.groupby("method")}
            if truth is not None:
                spans["truth"] = truth[truth["trial_id"] == tid]
            t, q = read_trial(tid)
            record_trial(rec, tid, task_of[tid], t, q, joints, params.segment.speed_joints, spans,
                         cfg)
        for msg in failures.values():
            viz.log_text(rec, "logs", f"segmentation failed: {msg}", rr.TextLogLevel.WARN)
        viz.log_info_if_quiet(rec, handler, "no warnings: every trial segmented by both methods",
                              n_logged=len(failures))
    finally:
        logging.getLogger().removeHandler(handler)
        viz.close_recording(rec)
