"""Per-subtask time scaling: slow a subtask's DMP down just enough to stay inside the NESM's
velocity and acceleration limits on the planner's operating domain.

A DMP's trajectory in normalised time s = t / τ does not depend on τ (eq. 1 with τ ẋ = −α_x x):
running it over c·τ instead of τ gives the same path with every velocity divided by c and every
acceleration by c². So for a required slow-down the velocity limits ask c ≥ max |q̇| / q̇_max
and the acceleration limits c ≥ sqrt(max |q̈| / q̈_max), each over the plans the planner makes.

`calibrate_time_scale` measures those maxima on calibration requests (`train` passes its own
training positions and positions inside their convex hull (`interior_positions`) × the GCA-sim
arm sizes, never the evaluation positions the scoreboard is computed on), every task's subtask
chain planned from the rest posture as the evaluation plans it, and returns per subtask
c = max(1, v / margin, sqrt(a / margin)), capped at `max_scale`:
the planner is never sped up, and a subtask already inside its limits keeps its demonstrated
duration. The margin leaves room for requests between the calibration ones. `build_planner`
multiplies each τ by its c (`networks.pt: time_scale`); the artifact's envelope still checks
every plan, so a request outside the calibration set that still exceeds a limit is refused,
never executed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from pipeline.core.tasks import TASKS
from pipeline.planner.errors import PlannerError
from pipeline.planner.executability import finite_differences


def calibrate_time_scale(planner, positions: pd.DataFrame, arms: np.ndarray,
                         rest_q: np.ndarray, qd_max: np.ndarray, qdd_max: np.ndarray | None,
                         margin: float = 0.9, max_scale: float = 2.0,
                         ) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """Per subtask the slow-down c ≥ 1 that keeps the calibration plans inside the limits.

    Parameters
    ----------
    planner : `runtime.Planner` with no time scaling of its own (its τ are the demonstrated ones)
    positions : one row per calibration position: ``task``, ``position_index`` and the task's
        context columns (`Task.context_columns`)
    arms : (A, 2) upper arm, forearm [m]
    rest_q : (5,) [rad] where every task's chain starts
    qd_max : (5,) [rad/s]; qdd_max : (5,) [rad/s²] or None (no acceleration limit)
    margin : the fraction of each limit the calibration plans may use, in (0, 1]
    max_scale : cap on c (a subtask that needs more stays refused where it exceeds a limit)

    Returns
    -------
    scale : {subtask: c}
    figures : {subtask: {"speed_ratio", "acceleration_ratio", "scale", "n"}}, the ratios of the
        unscaled plans' maxima to the limits
    """
    if not 0.0 < margin <= 1.0:
        raise PlannerError(f"time-scale margin must be in (0, 1], got {margin}")
    if max_scale < 1.0:
        raise PlannerError(f"max time scale must be >= 1, got {max_scale}")
    arms = np.asarray(arms, float).reshape(-1, 2)
    qd_max = np.asarray(qd_max, float)
    dt = 1.0 / planner.rate_hz
    scale: dict[str, float] = {}
    figures: dict[str, dict[str, float]] = {}
    for task_id, task in TASKS.items():
        pos = positions[positions["task"] == task_id]
        if pos.empty or any(s.id not in planner.subtasks for s in task.subtasks):
            continue
        ctx = np.zeros((len(pos), 6))
        ctx[:, : task.context_size] = pos[task.context_columns()].to_numpy(float)
        n_a = len(arms)
        ctx_t = torch.as_tensor(np.repeat(ctx, n_a, 0), dtype=torch.float64)
        arm_t = torch.as_tensor(np.tile(arms, (len(pos), 1)), dtype=torch.float64)
        q0 = torch.as_tensor(np.tile(np.asarray(rest_q, float), (len(ctx_t), 1)))
        for sub in task.subtasks:
            i = planner.subtasks.index(sub.id)
            with torch.no_grad():
                q = planner.plan_subtask(i, ctx_t, arm_t, q0)
            n = int(planner.n_valid[i])
            q_np = q[:, :n].numpy()
            qd, qdd = finite_differences(q_np, np.full(len(q_np), n), dt)
            v = float(np.max(np.abs(qd) / qd_max))
            a = 0.0 if qdd_max is None else float(np.max(np.abs(qdd) / np.asarray(qdd_max)))
            c = min(max(1.0, v / margin, float(np.sqrt(a / margin))), float(max_scale))
            scale[sub.id] = max(scale.get(sub.id, 1.0), c)
            prev = figures.get(sub.id, {"speed_ratio": 0.0, "acceleration_ratio": 0.0, "n": 0})
            figures[sub.id] = {"speed_ratio": max(prev["speed_ratio"], v),
                               "acceleration_ratio": max(prev["acceleration_ratio"], a),
                               "scale": scale[sub.id], "n": prev["n"] + len(q_np)}
            q0 = q[:, n - 1]
    return scale, figures


def training_positions(episodes: pd.DataFrame, split: pd.DataFrame,
                       columns: Sequence[str]) -> pd.DataFrame:
    """The training split's positions (one row per task × position) with the object columns
    `columns`, from the episodes' recorded objects (first repetition)."""
    train = split[split["part"] == "train"][["task", "position_index"]]
    objects = episodes.sort_values(["task", "position_index", "repetition"]).drop_duplicates(
        ["task", "position_index"])[["task", "position_index", *columns]]
    return train.merge(objects, on=["task", "position_index"], how="inner",
                       validate="one_to_one").reset_index(drop=True)


def interior_positions(positions: pd.DataFrame, columns: Sequence[str], n_per_task: int,
                       seed: int) -> pd.DataFrame:
    """`n_per_task` positions per task inside the convex hull of that task's `positions`:
    each a random convex combination (flat Dirichlet weights) of three of them, every object
    column mixed with the same weights (so a task's objects keep their relative layout on
    average). The planner is asked about any position of its trained workspace, not only the
    demonstrated ones, and the networks' plans between training positions can be faster than
    at any of them; calibrating on these too keeps such requests inside the limits.

    Returns rows with ``task``, ``position_index`` (numbered after the task's own) and
    `columns`; an empty frame when `n_per_task` is 0.
    """
    rng = np.random.default_rng([seed, 404])
    frames = []
    for task_id in TASKS:
        pos = positions[positions["task"] == task_id]
        if pos.empty or n_per_task == 0:
            continue
        values = pos[list(columns)].to_numpy(float)  # (P, C), NaN where the task has no object
        picks = rng.integers(0, len(pos), (n_per_task, 3))
        weights = rng.dirichlet(np.ones(3), n_per_task)  # (n, 3)
        mixed = np.einsum("nk,nkc->nc", weights, values[picks])
        first = int(pos["position_index"].max()) + 1
        frame = pd.DataFrame(mixed, columns=list(columns))
        frame.insert(0, "position_index", np.arange(first, first + n_per_task))
        frame.insert(0, "task", task_id)
        frames.append(frame)
    if not frames:
        return positions.iloc[:0][["task", "position_index", *columns]]
    return pd.concat(frames, ignore_index=True)
