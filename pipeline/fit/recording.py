"""``reports/rerun/fit.rrd``: the DMP fit of each sampled trial, and the kernel bases.

One tab per sampled trial, opening on the first: one plot per joint [deg] with the demonstration
(wide line), its DMP reconstruction (thin line on top) and the critical points (markers on the
demonstration), every subtask of the trial on the trial's own time, with gaps between subtasks;
and the residual DMP - demonstration [deg] of all five joints on its own axis. A tab "kernels"
holds one tab per subtask with the kernel activations over the phase and the critical points
that placed them. Under the tabs, the stage's warnings or an entry saying there were none.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.core import dmp, viz
from pipeline.core.kinematics import JOINTS
from pipeline.fit import subtask as fitting

STAGE = "fit"


def blueprint(trials: list[str], subtasks: list[str]) -> rrb.Blueprint:
    trial_tabs = [
        rrb.Grid(
            *[viz.series_view(f"/trials/{tid}/{jn}", f"{tid} {jn} [deg]") for jn in JOINTS],
            viz.series_view(f"/trials/{tid}/residual", f"{tid}: DMP - demonstration [deg]"),
            grid_columns=3,
            name=tid,
        )
        for tid in trials
    ]
    kernel_tabs = [
        rrb.Grid(
            *[
                rrb.Spatial2DView(origin=f"/kernels/{sub}/{jn}",
                                  name=f"{sub} {jn}: kernels over phase x (x100), critical points")
                for jn in JOINTS
            ],
            grid_columns=3,
            name=sub,
        )
        for sub in subtasks
    ]
    tabs = [*trial_tabs]
    if kernel_tabs:
        tabs.append(rrb.Tabs(*kernel_tabs, active_tab=0, name="kernels"))
    logs = rrb.TextLogView(origin="/logs", name="warnings")
    root = rrb.Vertical(rrb.Tabs(*tabs, active_tab=0), logs, row_shares=[5, 1]) if tabs else logs
    return viz.blueprint(root)


def _record_kernels(rec: rr.RecordingStream, sub: str, model: fitting.SubtaskModel) -> None:
    x = np.linspace(0.0, 1.0, 400)
    for j, jn in enumerate(JOINTS):
        psi = dmp.kernels(x, model.basis.centres[j], model.basis.widths[j])  # (T, N)
        # Phase on the horizontal axis, activation x100 so the plot is not a flat line.
        strips = [np.stack([100 * x, -100 * psi[:, i]], axis=1) for i in range(psi.shape[1])]
        rec.log(f"kernels/{sub}/{jn}/psi",
                rr.LineStrips2D(strips, colors=[viz.STYLES["dmp"].color]), static=True)
        cp_x = dmp.phase(model.critical_points[j], model.basis.constants.alpha_x)
        rec.log(
            f"kernels/{sub}/{jn}/critical_points",
            rr.Points2D(np.stack([100 * cp_x, np.zeros_like(cp_x)], axis=1), radii=1.0,
                        colors=[viz.STYLES["critical_points"].color]),
            static=True,
        )


def _record_trial(
    rec: rr.RecordingStream,
    tid: str,
    results: dict[str, Any],
    items: dict[tuple[str, str], tuple[int, dict]],
    grid_samples: int,
    demo_of: Callable[[dict[str, Any]], fitting.Demo],
) -> None:
    demo_pieces: list[tuple[np.ndarray, np.ndarray]] = []
    dmp_pieces: list[tuple[np.ndarray, np.ndarray]] = []
    points: list[list[tuple[float, float]]] = [[] for _ in JOINTS]
    for sub, res in results.items():
        if (tid, sub) not in items:
            continue
        i, it = items[(tid, sub)]
        demo = demo_of(it)
        maps = fitting.model_maps(res.model, grid_samples)
        rec_q = dmp.reconstruct(
            maps, demo.s, res.q0[i], res.g[i], res.scale[i][:, None] * res.weights[i]
        )
        t = it["t_start"] + demo.s * demo.tau
        demo_pieces.append((t, np.degrees(np.asarray(demo.q).T)))
        dmp_pieces.append((t, np.degrees(rec_q)))
        for j in range(len(JOINTS)):
            cp_t = it["t_start"] + np.asarray(it["points"][j]) * demo.tau
            points[j] += list(zip(cp_t, np.degrees(np.interp(cp_t, t, demo.q[j])), strict=True))
    if not demo_pieces:
        return
    order = np.argsort([p[0][0] for p in demo_pieces])
    t_all, demo_all = viz.with_gaps([demo_pieces[k] for k in order])
    _, dmp_all = viz.with_gaps([dmp_pieces[k] for k in order])
    for j, jn in enumerate(JOINTS):
        base = f"trials/{tid}/{jn}"
        viz.log_series(rec, f"{base}/demonstration", t_all, demo_all[:, j], "demonstration")
        viz.log_series(rec, f"{base}/dmp", t_all, dmp_all[:, j], "dmp")
        if points[j]:
            cp = np.array(sorted(points[j]))
            viz.log_series(rec, f"{base}/critical_points", cp[:, 0], cp[:, 1],
                           "critical_points", markers=True)
    residual = dmp_all - demo_all
    viz.log_joints(rec, f"trials/{tid}/residual", t_all, np.deg2rad(residual),
                   suffix=" DMP - demonstration")


def record(
    params: Any,
    sample: list[str],
    subtasks: list[str],
    results: dict[str, Any],
    by_sub: dict[str, list[dict[str, Any]]],
    skipped: list[dict[str, Any]],
    rrd_dir: Path,
    demo_of: Callable[[dict[str, Any]], fitting.Demo],
) -> None:
    """Record the kernel bases and the sampled trials' fits into ``<rrd_dir>/fit.rrd``.

    `results`: per subtask the stage's fit (``model``: basis, critical points; ``q0``, ``g``,
    ``scale``, ``weights`` per demonstration, in the order of `by_sub`). The stage streams its
    demonstrations and keeps none, so `demo_of(item)` gives a sampled item's demonstration
    again (cut and smoothed from its trial table as the fit did).
    """
    rec = viz.open_recording(STAGE, params.seed, blueprint(sample, subtasks), rrd_dir=rrd_dir,
                             application_id=params.rerun.application_id)
    handler = viz.attach_warnings(rec)
    try:
        for sub in subtasks:
            _record_kernels(rec, sub, results[sub].model)
        index = {
            (it["trial_id"], sub): (i, it) for sub in subtasks for i, it in enumerate(by_sub[sub])
        }
        for tid in sample:
            _record_trial(rec, tid, results, index, params.fit.grid_samples, demo_of)
        for it in skipped:
            viz.log_text(rec, "logs", f"{it['trial_id']} {it['subtask']}: skipped, the subtask "
                         "spans a data gap (ingest.max_gap_s)", rr.TextLogLevel.WARN)
        viz.log_info_if_quiet(rec, handler, "no warnings: every demonstration fitted",
                              n_logged=len(skipped))
    finally:
        logging.getLogger().removeHandler(handler)
        viz.close_recording(rec)
