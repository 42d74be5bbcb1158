"""The rest posture every task starts from and the rest subtasks return to (a joint target)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from pipeline.core.kinematics import JOINTS
from pipeline.core.tasks import TASKS
from pipeline.planner.errors import PlannerError


def rest_posture(demos: pd.DataFrame, fixed_deg: Sequence[float] | None = None) -> np.ndarray:
    """The rest posture (5,) [rad] every task starts from and the rest subtasks return to.

    Rest is a posture, not a point: a patient sits with the forearm on the table and the upper
    arm hanging whatever the arm lengths, so the volunteer's demonstrated rest joints (the median
    start of each task's first subtask, `demos` = ``data/fit/dmp.parquet``) serve every subject.
    A fixed wrist point instead pushes long forearms into shoulder extension (sFE > 0, outside
    the NESM's range). `fixed_deg` (params) overrides the demonstrations.
    """
    if fixed_deg is not None:
        return np.deg2rad(np.asarray(fixed_deg, dtype=float))
    firsts = [t.subtasks[0].id for t in TASKS.values()]
    starts = demos[demos["subtask"].isin(firsts)].pivot_table(
        index=["trial_id", "subtask"], columns="joint", values="q0")
    if starts.empty:
        raise PlannerError("no demonstrated task starts to take the rest posture from")
    return np.median(starts[list(JOINTS)].to_numpy(float), axis=0)


def rest_posture_from_params(params: Any, demos: pd.DataFrame | None) -> np.ndarray:
    """The rest posture (5,) [rad] the stages (evaluate, export) start every task from:
    ``planner.rest_posture_deg`` if set, else the volunteer's demonstrated rest joints."""
    fixed = params.planner.rest_posture_deg
    if fixed is None and demos is None:
        raise PlannerError("data/fit/dmp.parquet: not found, and planner.rest_posture_deg is "
                           "null (set it, or run `fit`)")
    return rest_posture(demos, fixed)
