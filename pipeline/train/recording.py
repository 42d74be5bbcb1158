"""``reports/rerun/train.rrd``: the training curves, and predicted against demonstrated motions.

The first tab has the loss curves of Levenberg-Marquardt and Adam, log10 of the mean MSE over
all networks (validation, training), against the training's wall time [s] on the `time`
timeline, which is what the comparison is about (lower loss in less time); the same rows are also
on the `iteration` timeline. Then one tab per test trial (``train.rerun_test_trials`` per task):
per joint [deg], the demonstration's fitted DMP and the DMP the networks predict from the trial's
object positions, the subtasks one after another (each lasting its basis tau) on the `time`
timeline, and the residual predicted - fitted of all joints on its own axis. Under the tabs, the
stage's warnings or an entry saying there were none.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
import torch

from pipeline.core import viz
from pipeline.core.kinematics import JOINTS
from pipeline.core.tasks import TASKS
from pipeline.planner.build import rollout_maps_for

STAGE = "train"
ITERATION = "iteration"
TRAJ_SAMPLES = 201


def blueprint(cases: list[tuple[str, str]]) -> rrb.Blueprint:
    loss = rrb.Vertical(
        viz.series_view("/loss/val", "validation loss: log10 mean MSE vs training wall time [s]"),
        viz.series_view("/loss/train", "training loss: log10 mean MSE vs training wall time [s]"),
        name="loss curves",
    )
    tabs = [
        rrb.Grid(
            *[viz.series_view(f"/trajectories/{trial}/{j}", f"{trial} {j} [deg]") for j in JOINTS],
            viz.series_view(f"/trajectories/{trial}/residual",
                            f"{trial}: predicted - fitted DMP [deg]"),
            grid_columns=3,
            name=f"{trial} (test)",
        )
        for _, trial in cases
    ]
    logs = rrb.TextLogView(origin="/logs", name="warnings")
    return viz.blueprint(rrb.Vertical(rrb.Tabs(loss, *tabs, active_tab=0), logs,
                                      row_shares=[5, 1]))


def trajectories(data: Any, pred: torch.Tensor, basis_df: pd.DataFrame, per_task: int
                 ) -> dict[tuple[str, str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Per (task, test trial): {"fitted"|"predicted": (t (T,) [s], q (T, 5) [deg])}, the
    subtasks one after another."""
    s_grid = np.linspace(0.0, 1.0, TRAJ_SAMPLES)
    key_index = {key: k for k, key in enumerate(data.keys)}
    basis = basis_df.set_index(["subtask", "joint"])
    out: dict[tuple[str, str], dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for task_id, task in TASKS.items():
        first = (task.subtasks[0].id, JOINTS[0])
        if first not in key_index:
            continue
        k0 = key_index[first]
        test = (data.part[k0] == 2).numpy() & (data.sample_mask[k0] > 0).numpy()
        trials = sorted(set(np.asarray(data.trial_ids[k0])[test]))[:per_task]
        pieces: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
        offset = 0.0
        for st in task.subtasks:
            if (st.id, JOINTS[0]) not in key_index:
                continue
            maps = rollout_maps_for(basis_df, st.id, s_grid)
            tau = float(basis.loc[(st.id, JOINTS[0]), "tau"])
            for trial in trials:
                cols: dict[str, list[np.ndarray]] = {"fitted": [], "predicted": []}
                for joint, m in zip(JOINTS, maps, strict=True):
                    k = key_index[(st.id, joint)]
                    ids = list(data.trial_ids[k])
                    if trial not in ids:
                        break
                    i = ids.index(trial)
                    row = basis.loc[(st.id, joint)]
                    n_w = data.n_out[k] - 1
                    q0 = float(data.q0[k, i])
                    g, w = data.y[k, i, 0].item(), data.y[k, i, 1 : 1 + n_w].numpy()
                    gh, wh = pred[k, i, 0].item(), pred[k, i, 1 : 1 + n_w].numpy()
                    kh = gh - q0 if row["mode"] == "goal" else float(row["amplitude"])
                    scale = float(data.scale[k, i])
                    cols["fitted"].append(m.A * q0 + m.B * g + m.C[0] @ (scale * w))
                    cols["predicted"].append(m.A * q0 + m.B * gh + m.C[0] @ (kh * wh))
                else:
                    for kind, q in cols.items():
                        pieces.setdefault((trial, kind), []).append(
                            (offset + s_grid * tau, np.rad2deg(np.stack(q, axis=1))))
            offset += tau
        for trial in trials:
            if (trial, "fitted") in pieces:
                out[(task_id, trial)] = {
                    kind: (np.concatenate([p[0] for p in pieces[(trial, kind)]]),
                           np.concatenate([p[1] for p in pieces[(trial, kind)]]))
                    for kind in ("fitted", "predicted")
                }
    return out


def _log_losses(rec: rr.RecordingStream, name: str, history: np.ndarray) -> None:
    if history.size == 0:
        return
    style = viz.STYLES[name]
    for col, what in ((2, "train"), (3, "val")):
        entity = f"loss/{what}/{name}"
        viz.style_series(rec, entity, style)
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn(viz.TIMELINE, duration=history[:, 1]),
                     rr.TimeColumn(ITERATION, sequence=history[:, 0].astype(np.int64))],
            columns=rr.Scalars.columns(scalars=np.log10(np.maximum(history[:, col], 1e-300))),
        )


def record(params: Any, lm: Any, adam: Any, data: Any, pred: torch.Tensor,
           basis_df: pd.DataFrame, per_task: int, rrd_dir: Path) -> None:
    """Record the loss curves and the test trials' trajectories into ``<rrd_dir>/train.rrd``."""
    cases = trajectories(data, pred, basis_df, per_task)
    rec = viz.open_recording(STAGE, params.seed, blueprint(list(cases)), rrd_dir,
                             application_id=params.rerun.application_id)
    handler = viz.attach_warnings(rec)
    try:
        for name, res in (("lm", lm), ("adam", adam)):
            _log_losses(rec, name, np.asarray(res.history, float))
        fitted_style = viz.Style("fitted DMP (demonstration)", viz.STYLES["dmp"].color, 3.0)
        for (_, trial), curves in cases.items():
            base = f"trajectories/{trial}"
            t, fitted = curves["fitted"]
            _, predicted = curves["predicted"]
            for j, joint in enumerate(JOINTS):
                viz.log_series(rec, f"{base}/{joint}/fitted", t, fitted[:, j], fitted_style)
                viz.log_series(rec, f"{base}/{joint}/predicted", t, predicted[:, j], "predicted")
            viz.log_joints(rec, f"{base}/residual", t, np.deg2rad(predicted - fitted),
                           suffix=" predicted - fitted")
        viz.log_info_if_quiet(rec, handler, "no warnings")
    finally:
        logging.getLogger().removeHandler(handler)
        viz.close_recording(rec)
