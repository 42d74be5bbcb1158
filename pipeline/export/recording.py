"""``reports/rerun/export.rrd``: the frozen artifact beside the in-process planner, case by case.

For ``export.rerun_positions_per_task`` evaluation positions of each task (the volunteer's arm,
from the rest posture, the task's subtasks chained), the loaded artifact (`data/planner`, through
its checked loader) and the pipeline's planner plan the same requests. One tab per case, opening on
the first: the NESM URDF driven by the artifact's trajectory with the objects, the pipeline's wrist
path as a line and the artifact's wrist positions as markers on it; per joint [deg] the pipeline's
trajectory as a line and the artifact's samples as markers (markers on the line: they agree; no
markers: no artifact output); and the residual artifact - pipeline [deg] of all joints on its own
axis, with the parity tolerance. A refused request is logged as a warning and its case left out.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch

from pipeline.core import kinematics as kin
from pipeline.core import viz
from pipeline.core.tasks import TASKS
from pipeline.export.freeze import chained_plans, stacked_requests
from pipeline.planner.envelope import rest_postures, status_reasons

STAGE = "export"
LINE_HZ = 100.0  # the pipeline's trajectory as drawn
MARKER_HZ = 10.0  # the artifact's samples as markers


def blueprint(cases: list[dict[str, Any]]) -> rrb.Blueprint:
    tabs = []
    for c in cases:
        base = f"/cases/{c['id']}"
        tabs.append(rrb.Vertical(
            rrb.Horizontal(
                viz.scene_view(f"{base}/scene", f"{c['id']}: artifact's plan on the URDF arm; "
                               "pipeline wrist path (line), artifact (markers)"),
                viz.series_view(f"{base}/residual", f"{c['id']}: artifact - pipeline [deg] "
                                f"(max |difference| {c['max_abs_deg']:.3g} deg)"),
                column_shares=[3, 2],
            ),
            rrb.Horizontal(*[viz.series_view(f"{base}/joints/{j}", f"{j} [deg]")
                             for j in kin.JOINTS]),
            row_shares=[3, 2],
            name=c["id"],
        ))
    logs = rrb.TextLogView(origin="/logs", name="warnings")
    root = rrb.Vertical(rrb.Tabs(*tabs, active_tab=0), logs, row_shares=[5, 1]) if tabs else logs
    return viz.blueprint(root)


def plan_cases(params: Any, planner: Any, frozen: Any, inputs: dict, subtasks: list[str],
               rest_q: np.ndarray, task_contexts: Any) -> tuple[list[dict], list[str]]:
    """Plan the sample cases with both (`task_contexts(positions, task)`: the stage's request
    contexts); returns the cases and the refusal messages."""
    ep = params.export
    arm = np.array([[params.subject.upper_arm_m, params.subject.forearm_m]])
    rest = rest_postures(rest_q, arm)
    cases, refusals = [], []
    for task_id, task in TASKS.items():
        ids = [s.id for s in task.subtasks if s.id in subtasks]
        ctx = task_contexts(inputs["eval_positions"], task_id)[: ep.rerun_positions_per_task]
        if not ids or len(ctx) == 0:
            continue
        req = stacked_requests(chained_plans(planner, [subtasks.index(s) for s in ids], ctx,
                                             arm, rest))
        with torch.no_grad():
            q_ref, _, n_ref = planner(*req)  # the in-process planner: (q, qd, n_valid)
        got = frozen(*req)  # the artifact's `PlanOutputs`
        for p in range(len(ctx)):
            rows = [k * len(ctx) + p for k in range(len(ids))]  # chunk, then subtask
            refused = [r for r in rows if int(got.status[r]) != 0]
            if refused:
                refusals.append(f"{task_id} position {p}: the artifact refuses "
                                f"{[status_reasons(int(got.status[r])) for r in refused]}")
                logging.getLogger(f"pipeline.{STAGE}").warning("rerun: %s", refusals[-1])
                continue
            traj = {}
            for name, q, n_valid in (("pipeline", q_ref, n_ref), ("artifact", got.q, got.n_valid)):
                traj[name] = np.concatenate([np.asarray(q[r, : int(n_valid[r])]) for r in rows])
            n = min(len(traj["pipeline"]), len(traj["artifact"]))
            diff = traj["artifact"][:n] - traj["pipeline"][:n]
            cases.append({
                "id": f"{task_id}-p{p:02d}",
                "task": task_id,
                "objects": dict(zip(task.objects, ctx[p, : task.context_size].reshape(-1, 3),
                                    strict=True)),
                "t": np.arange(n) / planner.rate_hz,
                "pipeline": traj["pipeline"][:n],
                "artifact": traj["artifact"][:n],
                "lengths_match": len(traj["pipeline"]) == len(traj["artifact"]),
                "max_abs_deg": float(np.rad2deg(np.abs(diff).max())) if n else float("nan"),
            })
    return cases, refusals


def _window_extreme(t: np.ndarray, d: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Per window of `step` samples the sample of largest |d| (per column): a downsampled
    residual that still shows any single differing sample."""
    n = (len(t) // step) * step
    if n == 0:
        return t, d
    w = d[:n].reshape(-1, step, d.shape[1])
    k = np.abs(w).argmax(axis=1)
    picked = np.take_along_axis(w, k[:, None, :], axis=1)[:, 0, :]
    return t[:n].reshape(-1, step)[:, 0], picked


def record(params: Any, cases: list[dict], refusals: list[str], rrd_dir: Path) -> None:
    """Record the planned cases into ``<rrd_dir>/export.rrd``."""
    rec = viz.open_recording(STAGE, params.seed, blueprint(cases), rrd_dir,
                             params.rerun.application_id)
    handler = viz.attach_warnings(rec)
    try:
        lengths = (params.subject.upper_arm_m, params.subject.forearm_m)
        tol_deg = float(np.rad2deg(params.export.parity_tolerance_rad))
        for c in cases:
            base = f"cases/{c['id']}"
            t, qp, qa = c["t"], c["pipeline"], c["artifact"]
            rate = 1.0 / float(t[1] - t[0]) if len(t) > 1 else 1.0
            arm_step = max(1, round(rate / params.rerun.arm_fps))
            line = max(1, round(rate / LINE_HZ))
            mark = max(1, round(rate / MARKER_HZ))
            arm = viz.Arm(rec, f"{base}/scene/arm", lengths)
            arm.move(t[::arm_step], qa[::arm_step])
            rec.log(f"{base}/scene/objects", rr.Points3D(
                list(c["objects"].values()), labels=list(c["objects"]), radii=0.03,
                colors=[viz.OBJECT_COLOUR]), static=True)
            viz.log_path(rec, f"{base}/scene/pipeline_wrist", kin.wrist_position(qp[::line],
                         *lengths), viz.STYLES["pipeline"].color, radius=0.004)
            rec.log(f"{base}/scene/artifact_wrist", rr.Points3D(
                kin.wrist_position(qa[::mark], *lengths), radii=0.008,
                colors=[viz.STYLES["artifact"].color]), static=True)
            for j, joint in enumerate(kin.JOINTS):
                viz.log_series(rec, f"{base}/joints/{joint}/pipeline", t[::line],
                               np.rad2deg(qp[::line, j]), "pipeline")
                viz.log_series(rec, f"{base}/joints/{joint}/artifact", t[::mark],
                               np.rad2deg(qa[::mark, j]), "artifact", markers=True)
            tw, dw = _window_extreme(t, qa - qp, line)
            viz.log_joints(rec, f"{base}/residual/difference", tw, dw,
                           suffix=" artifact - pipeline")
            for sign, name in ((1.0, "+tolerance"), (-1.0, "-tolerance")):
                viz.log_series(rec, f"{base}/residual/{name}", t[[0, -1]],
                               np.array([sign * tol_deg] * 2), "tolerance",
                               name=f"parity tolerance {sign * tol_deg:+.2g} deg")
            if not c["lengths_match"]:
                log_warning = logging.getLogger(f"pipeline.{STAGE}").warning
                log_warning("rerun: %s: artifact and pipeline plans differ in length", c["id"])
        for msg in refusals:
            viz.log_text(rec, "logs", f"rerun: {msg}", rr.TextLogLevel.WARN)
        viz.log_info_if_quiet(rec, handler, f"no warnings: {len(cases)} cases planned by both, "
                              "none refused", n_logged=len(refusals))
    finally:
        logging.getLogger().removeHandler(handler)
        viz.close_recording(rec)
