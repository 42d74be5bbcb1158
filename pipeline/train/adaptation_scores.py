"""Train-time scores of the planner's adaptation: the reach and rest subtasks at every
evaluation position × GCA arm (`reports/train.json: adaptation`).

Only `train` scores the planner this way (evaluate scores whole plans; export checks the
artifact), so it lives here and not in `pipeline.planner`: the planner module stays the runtime
contract, and an edit here reruns train and what follows it only.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import torch

from pipeline.core import kinematics as kin
from pipeline.core.kinematics import within_limits
from pipeline.core.tasks import TASKS
from pipeline.planner.build import REST_KEY
from pipeline.planner.errors import PlannerError
from pipeline.planner.runtime import CONTEXT_SIZE, DTYPE, MODES, Planner


def _eval_requests(task_id: str, eval_positions: pd.DataFrame, arms: np.ndarray
                   ) -> tuple[pd.DataFrame, torch.Tensor, torch.Tensor] | None:
    """Every evaluation position of a task × every arm: (positions, context (P·A, 6),
    arm lengths (P·A, 2)), position-major; None when the task has no positions."""
    task = TASKS[task_id]
    pos = eval_positions[eval_positions["task"] == task_id]
    if pos.empty:
        return None
    ctx = np.zeros((len(pos), CONTEXT_SIZE))
    ctx[:, : task.context_size] = pos[task.context_columns()].to_numpy(float)
    n_a = len(arms)
    return (pos, torch.as_tensor(np.repeat(ctx, n_a, 0)),
            torch.as_tensor(np.tile(arms, (len(pos), 1))))


def adaptation_errors(planner: Planner, eval_positions: pd.DataFrame, subjects: pd.DataFrame,
                      loops: int | None = None, limits_rad: np.ndarray | None = None
                      ) -> pd.DataFrame:
    """Reach error |P_d − FK_patient(Q)| [m] of every reach subtask (a wrist target; the rest
    subtasks are scored by `rest_errors`) at every evaluation position × subject, for each
    adaptation mode (``swivel``, ``output``, ``input``; with joint limits also ``output`` without
    them: ``output_unbounded``), after 0..`loops` loops (default: the planner's). Columns:
    task, subtask, scored, mode, loops, position_index, subject, error_m, within_limits (the
    goal inside `limits_rad`, when given), reachable (the planner's flag), reference_reachable
    (`kinematics.reachable_in_limits` on the rows the planner's own mode refuses after its
    loops: 1/0; NaN elsewhere). The planner's settings are restored afterwards."""
    loops = planner.loops if loops is None else int(loops)
    saved = (planner.loops, planner.mode, planner.limits.clone())
    unbounded = torch.full_like(planner.limits, math.inf) * torch.tensor([-1.0, 1.0],
                                                                          dtype=DTYPE)
    variants = [(m, m, saved[2]) for m in MODES]
    if bool(torch.isfinite(saved[2]).any()):
        variants.append(("output_unbounded", "output", unbounded))
    ref_limits = saved[2].numpy()
    arms = subjects[["upper_arm_m", "forearm_m"]].to_numpy(float)
    rows = []
    try:
        for task_id, task in TASKS.items():
            req = _eval_requests(task_id, eval_positions, arms)
            if req is None:
                continue
            pos, c, a = req
            n_a = len(arms)
            for st in task.subtasks:
                if st.id not in planner.subtasks or st.target == "rest":
                    continue
                sub_i = planner.subtasks.index(st.id)
                idx = torch.full((len(c),), sub_i, dtype=torch.long)
                target = planner.target(idx, c)
                for name, mode, lim in variants:
                    planner.limits.copy_(lim)
                    planner.loops, planner.mode = loops, mode
                    history: list = []
                    with torch.no_grad():
                        planner.adapted_status(idx, c, a, subtask=sub_i, history=history)
                    for n_loops, (goals, reachable) in enumerate(history):
                        err = planner.reach_error(goals, target, a).norm(dim=1).numpy()
                        ok = reachable.numpy()
                        ref = np.full(len(err), np.nan)
                        if mode == saved[1] and name == mode and n_loops == loops and (~ok).any():
                            bad = np.flatnonzero(~ok)
                            ref[bad] = kin.reachable_in_limits(
                                target.numpy()[bad], a.numpy()[bad, 0], a.numpy()[bad, 1],
                                ref_limits)
                        rows.append(pd.DataFrame({
                            "task": task_id, "subtask": st.id, "scored": st.scored,
                            "mode": name, "loops": n_loops,
                            "position_index": np.repeat(pos["position_index"].to_numpy(), n_a),
                            "subject": np.tile(np.arange(n_a), len(pos)),
                            "error_m": err,
                            "within_limits": (within_limits(goals.numpy(), limits_rad)
                                              if limits_rad is not None else True),
                            "reachable": ok,
                            "reference_reachable": ref,
                        }))
    finally:
        planner.loops, planner.mode = saved[:2]
        planner.limits.copy_(saved[2])
    return pd.concat(rows, ignore_index=True)


def rest_errors(planner: Planner, eval_positions: pd.DataFrame, subjects: pd.DataFrame
                ) -> pd.DataFrame:
    """How the rest subtasks end, per evaluation position × subject (joint space: rest is a
    posture). Each starts from the previous subtask's adapted goal and is rolled out; columns:
    task, subtask, position_index, subject, goal_dev_rad (max |Q − rest| over the joints of
    the planner's goal), learnt_dev_rad (the same for the networks' own rest goal),
    end_dev_rad (of the plan's last sample), end_speed_rad_s (max joint speed over its last
    sample interval) — all against the planner's rest posture (``rest_q``)."""
    if float(planner.has_rest) != 1.0:
        raise PlannerError("the planner holds no rest posture (networks.pt without "
                           f"'{REST_KEY}'): nothing to score the rest subtasks against")
    rest = planner.rest_q
    arms = subjects[["upper_arm_m", "forearm_m"]].to_numpy(float)
    rows = []
    for task_id, task in TASKS.items():
        req = _eval_requests(task_id, eval_positions, arms)
        if req is None:
            continue
        pos, c, a = req
        for k, st in enumerate(task.subtasks):
            if st.target != "rest" or st.id not in planner.subtasks or k == 0:
                continue
            prev = planner.subtasks.index(task.subtasks[k - 1].id)
            i = planner.subtasks.index(st.id)
            idx_prev = torch.full((len(c),), prev, dtype=torch.long)
            idx = torch.full((len(c),), i, dtype=torch.long)
            n = int(planner.n_valid[i])
            ends, speeds = [], []
            with torch.no_grad():
                start, _ = planner.adapted(idx_prev, c, a, subtask=prev)
                goals, _ = planner.adapted(idx, c, a, subtask=i)
                learnt, _ = planner.networks(idx, c, subtask=i)
                for rows_ in torch.split(torch.arange(len(c)), max(1, len(arms) * 16)):
                    q = planner.plan_subtask(i, c[rows_], a[rows_], start[rows_])
                    ends.append(q[:, n - 1])
                    speeds.append((q[:, n - 1] - q[:, n - 2]).abs().amax(-1) * planner.rate_hz)
            end = torch.cat(ends)

            def dev(x: torch.Tensor) -> np.ndarray:
                return (x - rest).abs().amax(-1).numpy()

            rows.append(pd.DataFrame({
                "task": task_id, "subtask": st.id,
                "position_index": np.repeat(pos["position_index"].to_numpy(), len(arms)),
                "subject": np.tile(np.arange(len(arms)), len(pos)),
                "goal_dev_rad": dev(goals), "learnt_dev_rad": dev(learnt),
                "end_dev_rad": dev(end), "end_speed_rad_s": torch.cat(speeds).numpy(),
            }))
    return pd.concat(rows, ignore_index=True)
