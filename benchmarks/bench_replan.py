"""Replanning from a moving state: the zero start acceleration against eq. 1 as printed, same run.

On the real data (`dvc repro`) and the export's envelope (`stage.envelope_from_training`), the
evaluation requests of every task are chained from rest for the GCA arms (as `export` checks
parity); `N_REPLANS` accepted plans are drawn, and each is replanned from the state (q[k], qd[k])
at a random sample k, with the same context and arm, by both planners behind the same envelope:

- ``zero_start``: the pipeline's planner (`planner.zero_start_acceleration: true`, the default);
- ``eq1``: the same planner with eq. 1's start as printed (that setting off), the baseline.

Same requests, same envelope, same scoring. Reported per method: the replans refused, by reason;
and the velocity step a controller sees when it swaps to the new plan m ticks after the state
(|qd_new[m] − qd_old[k + m]|, max over joints), max and median over the replans both accept.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
N_REPLANS = 200
POSITIONS_PER_TASK = 4
SWAP_TICKS = (1, 20)
SEED = 7


def _setup() -> dict[str, Any]:
    from pipeline.cli import load_all_params
    from pipeline.core.tasks import TASKS
    from pipeline.export import freeze, stage
    from pipeline.planner.build import planner_from_params
    from pipeline.planner.envelope import SafePlanner, rest_postures
    from pipeline.planner.executability import body_from_params
    from pipeline.planner.rest import rest_posture_from_params

    params = load_all_params(ROOT / "params.yaml")
    paths = params.paths.under(ROOT)
    inputs = stage.load_inputs(paths)
    safes = {}
    env = None
    for name, zero in (("zero_start", True), ("eq1", False)):
        variant = copy.copy(params)  # the one setting changed, every other as params.yaml
        variant.planner = params.planner.model_copy(update={"zero_start_acceleration": zero})
        planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"],
                                      variant).eval()
        if env is None:  # the export's envelope, from the default planner's trained states
            env = stage.envelope_from_training(params, planner, inputs,
                                               rest_posture_from_params(params, inputs["demos"]))
        safes[name] = SafePlanner(planner, env, 1.0 / planner.rate_hz,
                                  body_from_params(params)).eval()
    subtasks = list(safes["zero_start"].planner.subtasks)
    gca = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)
    rest = rest_postures(rest_posture_from_params(params, inputs["demos"]), gca)
    parts = []
    for task_id, task in TASKS.items():
        ids = [subtasks.index(s.id) for s in task.subtasks if s.id in subtasks]
        ctx = stage.task_contexts(inputs["eval_positions"], task_id)[:POSITIONS_PER_TASK]
        if ids and len(ctx):
            parts.append(freeze.stacked_requests(freeze.chained_plans(
                safes["zero_start"].planner, ids, ctx, gca, rest)))
    requests = tuple(torch.cat([p[k] for p in parts]) for k in range(5))
    return {"safes": safes, "requests": requests}


def _replan_states(safe: torch.nn.Module, requests: tuple[torch.Tensor, ...],
                   rng: np.random.Generator) -> tuple[tuple[torch.Tensor, ...], dict]:
    """`N_REPLANS` accepted plans of `requests` and the replan requests from a random moving
    state of each (k with room for the longest swap after it)."""
    with torch.no_grad():
        plan = safe(*requests)
    q, qd, n_valid, status = plan.q, plan.qd, plan.n_valid, plan.status
    accepted = torch.nonzero((status == 0) & (n_valid > 2 * max(SWAP_TICKS)))[:, 0].numpy()
    rows = torch.as_tensor(rng.choice(accepted, size=min(N_REPLANS, len(accepted)),
                                      replace=False))
    k = torch.as_tensor([int(rng.integers(1, int(n_valid[r]) - max(SWAP_TICKS) - 1))
                         for r in rows])
    replans = (requests[0][rows], requests[1][rows], requests[2][rows], q[rows, k].clone(),
               qd[rows, k].clone())
    return replans, {"qd": qd[rows], "k": k}


def _score(safe: torch.nn.Module, replans: tuple[torch.Tensor, ...], old: dict
           ) -> tuple[dict[str, Any], torch.Tensor, torch.Tensor]:
    from pipeline.planner.envelope import decode_status

    with torch.no_grad():
        plan = safe(*replans)
    qd_new, status = plan.qd, plan.status
    refused: dict[str, int] = {}
    for code in status[status != 0].tolist():
        for reason in decode_status(code).reasons:
            refused[reason] = refused.get(reason, 0) + 1
    rows = torch.arange(len(status))
    steps = torch.stack([(qd_new[:, m] - old["qd"][rows, old["k"] + m]).abs().amax(-1)
                         for m in SWAP_TICKS], -1)  # (N, len(SWAP_TICKS)) [rad/s]
    return ({"replans": len(status), "refused": int((status != 0).sum()),
             "refused_by_reason": dict(sorted(refused.items()))}, status == 0, steps)


def run() -> dict[str, Any]:
    s = _setup()
    rng = np.random.default_rng(SEED)
    replans, old = _replan_states(s["safes"]["zero_start"], s["requests"], rng)
    out: dict[str, Any] = {"n_requests_chained": len(s["requests"][0]),
                           "swap_ticks": list(SWAP_TICKS)}
    ok, steps = {}, {}
    for name, safe in s["safes"].items():
        out[name], ok[name], steps[name] = _score(safe, replans, old)
    both = ok["zero_start"] & ok["eq1"]
    out["both_accept"] = int(both.sum())
    for name in s["safes"]:
        for j, m in enumerate(SWAP_TICKS):
            v = steps[name][both, j]
            out[name][f"swap_step_m{m}_rad_s_max"] = float(v.max())
            out[name][f"swap_step_m{m}_rad_s_median"] = float(v.median())
    for m in SWAP_TICKS:
        out[f"ratio_swap_step_m{m}_median_zero_over_eq1"] = (
            out["zero_start"][f"swap_step_m{m}_rad_s_median"]
            / out["eq1"][f"swap_step_m{m}_rad_s_median"])
    out["ratio_refused_zero_over_eq1"] = (out["zero_start"]["refused"]
                                          / max(out["eq1"]["refused"], 1))
    return out
