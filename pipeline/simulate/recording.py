"""``reports/rerun/simulate.rrd``: the simulated demonstrations, one trial per tab.

Each sampled trial (``rerun.sample_trials_per_task`` per task) has its own tab, named by the
trial: the NESM URDF driven by the planned joint angles (`viz.Arm`), the task's objects (moving
with the hand while carried), the wrist targets, the wrist path of the whole trial, and the joint
angles in degrees; a note says which trial it is (task, position, repetition, subtask times).
Every trial starts at 0 s on the `time` timeline; the arm holds its last pose after the trial.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.core import viz
from pipeline.core.params import Params
from pipeline.simulate import scene as sc
from pipeline.simulate.trial import TrialSpec, object_poses

STAGE = "simulate"
SERIES_HZ = 25.0  # joint angle samples per second


def trial_title(spec: TrialSpec) -> str:
    return f"{spec.trial_id}: {spec.task}, position {spec.position_index}, rep {spec.repetition}"


def blueprint(specs: list[TrialSpec]) -> rrb.Blueprint:
    tabs = []
    for spec in specs:
        base = f"/trials/{spec.trial_id}"
        tabs.append(
            rrb.Horizontal(
                viz.scene_view(f"{base}/scene", f"{trial_title(spec)} - arm (URDF), objects, "
                               "wrist path", contents=["$origin/**", "/world/**"]),
                rrb.Vertical(
                    viz.series_view(f"{base}/joints", f"{spec.trial_id}: joint angles [deg]"),
                    rrb.TextDocumentView(origin=f"{base}/about", name=f"{spec.trial_id}: trial"),
                    row_shares=[2, 1],
                ),
                column_shares=[3, 2],
                name=spec.trial_id,
            )
        )
    return viz.blueprint(rrb.Tabs(*tabs, active_tab=0))


def _about(spec: TrialSpec, plan: Any) -> str:
    lines = [
        f"**{spec.trial_id}**: task `{spec.task}`, position {spec.position_index}, "
        f"repetition {spec.repetition}; subject {spec.subject_id} "
        f"(upper arm {spec.upper_arm:.2f} m, forearm {spec.forearm:.2f} m); "
        f"{plan.duration:.2f} s.",
        "",
        "| subtask | start [s] | end [s] |",
        "|---|---|---|",
    ]
    lines += [f"| {m.subtask} | {m.start:.2f} | {m.end:.2f} |" for m in plan.movements]
    return "\n".join(lines)


def record(params: Params, samples: list[tuple[TrialSpec, Any]], rrd_dir) -> None:
    """Record the sampled trials `samples` [(spec, plan)] into ``<rrd_dir>/simulate.rrd``."""
    specs = [s for s, _ in samples]
    rec = viz.open_recording(STAGE, params.seed, blueprint(specs), rrd_dir=rrd_dir,
                             application_id=params.rerun.application_id)
    try:
        scene = sc.Scene.from_params(params.protocol)
        viz.log_table(rec, "world/table", scene.table_z)
        rec.log("world/landmarks", rr.Points3D(
            [scene.mouth, scene.head], labels=["mouth", "head"], radii=0.012,
            colors=[viz.TARGET_COLOUR]), static=True)
        for spec, plan in samples:
            base = f"trials/{spec.trial_id}"
            fps = params.rerun.arm_fps
            t = np.arange(0.0, plan.duration + 0.5 / fps, 1.0 / fps)
            q, wrist = plan.evaluate(t)
            arm = viz.Arm(rec, f"{base}/scene/arm", (plan.upper_arm, plan.forearm))
            arm.move(t, q)
            viz.log_path(rec, f"{base}/scene/wrist_path", wrist, viz.STYLES["truth"].color)
            rec.log(f"{base}/scene/targets", rr.Points3D(
                list(spec.targets.values()), labels=list(spec.targets), radii=0.008,
                colors=[viz.TARGET_COLOUR]), static=True)
            objs = object_poses(plan, spec.task, spec.objects, t)
            names = list(objs)
            rec.send_columns(
                f"{base}/scene/objects",
                indexes=[rr.TimeColumn(viz.TIMELINE, duration=t)],
                columns=rr.Points3D.columns(
                    positions=np.concatenate([np.stack([objs[o][0][k] for o in names])
                                              for k in range(len(t))]),
                ).partition([len(names)] * len(t)),
            )
            rec.log(f"{base}/scene/objects", rr.Points3D.from_fields(
                labels=names, radii=[0.03], colors=[viz.OBJECT_COLOUR]), static=True)
            t_fine = np.arange(0.0, plan.duration, 1.0 / SERIES_HZ)
            q_fine, _ = plan.evaluate(t_fine)
            viz.log_joints(rec, f"{base}/joints", t_fine, q_fine)
            rec.log(f"{base}/about", rr.TextDocument(_about(spec, plan),
                                                     media_type=rr.MediaType.MARKDOWN), static=True)
    finally:
        viz.close_recording(rec)

