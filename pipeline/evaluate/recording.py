"""``reports/rerun/evaluate.rrd``: the comparative analysis (CA), one case at a time.

One tab per sample case (task, evaluation position; the first failure of each baseline, then
positions spread over the rest), opening on the first. In a case's tab: three 3-D views, one per
method (the LbD DMP planner and the two IK baselines), each with the NESM URDF of the CA subject
driven by that method's joint trajectory (`viz.Arm`), its wrist path, the task's objects and the
subtasks' wrist targets; the view's name says the method's outcome. Below each, that method's joint
angles [deg] (joints in their fixed colours), and the case's log: each method's outcome at the
time its chain of subtasks ends. The methods, their order and their styles are those of the
`pipeline.evaluate.methods` table.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from pipeline.core import kinematics as kin
from pipeline.core import viz
from pipeline.core.tasks import TASKS
from pipeline.evaluate import methods

STAGE = "evaluate"
SERIES_HZ = 25.0


def method_styles() -> dict[str, viz.Style]:
    """Every method of the `methods` table (in its order) with the `viz.STYLES` style it is
    drawn in: the recording's views, one per method, in this order."""
    out = {}
    for m in methods.all_methods():
        if m.style not in viz.STYLES:
            raise KeyError(f"evaluation method {m.name!r}: style {m.style!r} is not one of "
                           f"pipeline.core.viz.STYLES")
        out[m.name] = viz.STYLES[m.style]
    return out


def case_id(task_id: str, pos: int) -> str:
    return f"{task_id}-p{pos:03d}"


def outcome(row: pd.Series) -> str:
    return "success" if bool(row["success"]) else f"failed ({row['reason']})"


def blueprint(cases: list[tuple[str, int]], outcomes: dict[tuple[str, int, str], str]
              ) -> rrb.Blueprint:
    tabs = []
    styles = method_styles()
    for task_id, pos in cases:
        case = case_id(task_id, pos)
        base = f"/cases/{case}"
        views = [
            viz.scene_view(f"{base}/{m}", f"{style.name}: "
                           f"{outcomes.get((task_id, pos, m), 'not planned')}",
                           contents=["$origin/**", f"{base}/scene/**"])
            for m, style in styles.items()
        ]
        plots = [viz.series_view(f"{base}/{m}/joints", f"{m}: joint angles [deg]")
                 for m in styles]
        tabs.append(rrb.Vertical(
            rrb.Horizontal(*views),
            rrb.Horizontal(*plots),
            rrb.TextLogView(origin=f"{base}/log", name=f"{case}: outcomes"),
            row_shares=[5, 3, 1],
            name=f"{task_id} position {pos}",
        ))
    if not tabs:
        return viz.blueprint(rrb.TextLogView(origin="/logs", name="warnings"))
    return viz.blueprint(rrb.Tabs(*tabs, active_tab=0))


def record(ctx: Any, kept: dict, ca_trial: pd.DataFrame, task_objects: Any) -> None:
    """The CA sample cases `evaluate_ca` kept: per case and method the arm executing the
    trajectory, objects and targets, the joint angles and the outcome."""
    params = ctx.params
    styles = method_styles()
    cases = [(t, int(p)) for t in TASKS if (t, "positions") in kept for p in kept[(t, "positions")]]
    outcomes = {}
    for task_id, pos in cases:
        for method in styles:
            rows = ca_trial[(ca_trial["task"] == task_id) & (ca_trial["method"] == method)
                            & (ca_trial["position_index"] == pos)]
            if len(rows):
                outcomes[(task_id, pos, method)] = outcome(rows.iloc[0])
    rec = viz.open_recording(STAGE, params.seed, blueprint(cases, outcomes),
                             params.paths["reports"] / "rerun",
                             application_id=params.rerun.application_id)
    handler = viz.attach_warnings(rec)
    try:
        ca = params.evaluate.ca_subject
        lengths = (ca.upper_arm_m, ca.forearm_m)
        table_z = ctx.scene.get("table_z") if isinstance(ctx.scene, dict) else None
        for task_id in TASKS:
            if (task_id, "positions") not in kept:
                continue
            objects = task_objects(ctx.positions, task_id)
            task_targets = kept[(task_id, "targets")]  # what every method was given
            for local, pos in enumerate(kept[(task_id, "positions")]):
                base = f"cases/{case_id(task_id, pos)}"
                if table_z is not None:
                    viz.log_table(rec, f"{base}/scene/table", float(table_z))
                rec.log(f"{base}/scene/objects", rr.Points3D(
                    [objects[o][pos] for o in objects], labels=list(objects), radii=0.03,
                    colors=[viz.OBJECT_COLOUR]), static=True)
                subs = TASKS[task_id].subtasks
                rec.log(f"{base}/scene/targets", rr.Points3D(
                    [task_targets[s.id].wrist[pos] for s in subs],
                    labels=[f"target {s.id}" for s in subs], radii=0.008,
                    colors=[viz.TARGET_COLOUR]), static=True)
                for method, style in styles.items():
                    pieces, t0, rate = [], 0.0, None
                    for sub in subs:
                        p = kept[(task_id, method)][sub.id]
                        n = int(p.n_valid[local])
                        if n == 0:
                            break
                        rate = 1.0 / p.dt
                        pieces.append((t0 + np.arange(n) * p.dt, p.q[local, :n]))
                        t0 += (n - 1) * p.dt
                    if not pieces:
                        continue
                    t = np.concatenate([pc[0] for pc in pieces])
                    q = np.concatenate([pc[1] for pc in pieces])
                    arm_step = max(1, round(rate / params.rerun.arm_fps))
                    arm = viz.Arm(rec, f"{base}/{method}/arm", lengths)
                    arm.move(t[::arm_step], q[::arm_step])
                    wrist = kin.wrist_position(q[::arm_step], *lengths)
                    viz.log_path(rec, f"{base}/{method}/wrist_path", wrist, style.color)
                    step = max(1, round(rate / SERIES_HZ))
                    viz.log_joints(rec, f"{base}/{method}/joints", t[::step], q[::step])
                    text = outcomes.get((task_id, pos, method), "not scored")
                    viz.log_text(rec, f"{base}/log", f"{method}: {text}",
                                 rr.TextLogLevel.INFO if text == "success"
                                 else rr.TextLogLevel.WARN, t=float(t[-1]))
    finally:
        logging.getLogger().removeHandler(handler)
        viz.close_recording(rec)
