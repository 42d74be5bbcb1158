"""Replanning as the documented pattern does it, with the C++ runtime (issue 28).

`controller/examples/double_buffer.cpp` replans every 20 ms from the state the loop last
commanded. Here, on the real description (`data/planner/`), every task's evaluation positions
are chained through their subtasks for the 25 GCA arms (each subtask from the end of the one
before, from the rest posture, at rest), and along every `PLAN_STRIDE`-th accepted plan the
runtime is asked to replan from the commanded state (q[k], qd[k]) at every k = 20, 40, ... ms
before the plan's end. Reported: how many replans are accepted, the refusals by reason, and the
step in the command when the loop swaps to the new plan m ticks after the state it was planned
from (m = 1: swap as soon as the plan is ready; m = 20: one replan period later):
|q_new[m] - q_old[k + m]| and |qd_new[m] - qd_old[k + m]|, max over joints, median/p99/max.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PERIOD_MS = 20.0
PLAN_STRIDE = 8
SWAP_TICKS = (1, 20)
CHUNK = 512


def _stats(x: np.ndarray) -> dict[str, float]:
    if len(x) == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(x)), "p99": float(np.quantile(x, 0.99)),
            "max": float(x.max())}


def chained_plans(runtime, params, inputs) -> list[tuple[tuple[np.ndarray, ...], Any]]:
    """Every evaluation position x GCA arm of every task, chained through its subtasks by the
    runtime: per subtask, (requests (5 arrays), the runtime's `PlanOutputs`)."""
    from pipeline.core.tasks import TASKS
    from pipeline.export import stage
    from pipeline.planner.rest import rest_posture_from_params

    gca = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)
    rest = rest_posture_from_params(params, inputs["demos"])
    subtasks = list(runtime_subtasks(inputs))
    out = []
    for task_id, task in TASKS.items():
        ids = [subtasks.index(s.id) for s in task.subtasks if s.id in subtasks]
        ctx = stage.task_contexts(inputs["eval_positions"], task_id)
        if not ids or len(ctx) == 0:
            continue
        context = np.repeat(ctx, len(gca), 0)
        arm = np.tile(gca, (len(ctx), 1))
        q0 = np.tile(rest, (len(context), 1))
        for s in ids:
            index = np.full(len(context), s, dtype=np.int64)
            req = (index, context, arm, q0, np.zeros_like(q0))
            plan = runtime.plan_batch(*req)
            out.append((req, plan))
            rows = np.arange(len(context))
            q0 = np.where((plan.status == 0)[:, None],
                          plan.q[rows, np.maximum(plan.n_valid - 1, 0)], q0)
    return out


def runtime_subtasks(inputs) -> list[str]:
    import json

    return json.loads((ROOT / "data/planner/manifest.json").read_text())["subtasks"]


def run() -> dict[str, Any]:
    from pipeline.cli import load_all_params
    from pipeline.export import stage
    from pipeline.planner.envelope import decode_status
    from pipeline.planner.native import NativePlanner

    params = load_all_params(ROOT / "params.yaml")
    inputs = stage.load_inputs(params.paths.under(ROOT))
    every = max(1, round(PERIOD_MS * 1e-3 * params.planner.rate_hz))
    started = time.perf_counter()
    refused: dict[str, int] = {}
    n_replans = n_accepted = n_plans = 0
    steps: dict[int, list[np.ndarray]] = {m: [] for m in SWAP_TICKS}
    vsteps: dict[int, list[np.ndarray]] = {m: [] for m in SWAP_TICKS}
    with NativePlanner(ROOT / "data/planner") as runtime:
        accepted_plans = 0
        for req, plan in chained_plans(runtime, params, inputs):
            q, qd, n_valid, status = plan.q, plan.qd, plan.n_valid, plan.status
            for r in np.flatnonzero(status == 0):
                accepted_plans += 1
                if accepted_plans % PLAN_STRIDE:
                    continue
                n_plans += 1
                ticks = np.arange(every, int(n_valid[r]) - 1, every)
                if len(ticks) == 0:
                    continue
                m = len(ticks)
                rq = (np.full(m, req[0][r]), np.repeat(req[1][r][None], m, 0),
                      np.repeat(req[2][r][None], m, 0), q[r, ticks], qd[r, ticks])
                replan = runtime.plan_batch(*rq)
                nq, nqd, st = replan.q, replan.qd, replan.status
                n_replans += m
                ok = st == 0
                n_accepted += int(ok.sum())
                for code in st[~ok].tolist():
                    for reason in decode_status(int(code)).reasons:
                        refused[reason] = refused.get(reason, 0) + 1
                for lag in SWAP_TICKS:
                    old = np.minimum(ticks + lag, int(n_valid[r]) - 1)
                    steps[lag].append(np.abs(nq[ok, lag] - q[r, old[ok]]).max(-1))
                    vsteps[lag].append(np.abs(nqd[ok, lag] - qd[r, old[ok]]).max(-1))
    return {
        "period_ms": PERIOD_MS,
        "plan_stride": PLAN_STRIDE,
        "plans": n_plans,
        "replans": n_replans,
        "accepted": n_accepted,
        "accepted_share": n_accepted / n_replans if n_replans else None,
        "target_accepted_share": 0.99,
        "refused_by_reason": refused,
        "swap_step_rad": {str(m): _stats(np.concatenate(steps[m])) for m in SWAP_TICKS},
        "swap_step_rad_s": {str(m): _stats(np.concatenate(vsteps[m])) for m in SWAP_TICKS},
        "seconds": time.perf_counter() - started,
    }
