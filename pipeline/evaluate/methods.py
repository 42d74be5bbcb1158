"""The evaluation's methods, one table: the DMP planner and the IK baselines (paper 2.4, 2.6.2).

Every place that lists, labels, colours, times or plans the methods reads this table: the stage
(which methods run, the cycle times, the Wilcoxon pairs, the cases the recording shows), the
report (its sections, labels, colours, the paper's numbers, the cycle-time ratios) and the
recording (one view per method, drawn in its `pipeline.core.viz.STYLES` style). A baseline is
added by registering one `Method` whose `plan` has the `BaselinePlan` signature; a name the table
does not hold is an `UnknownMethodError`, never a silent fallback to some other method.

The table's order is the order of every list built from it (report rows, figure bars, recording
views), so it is the order the outputs had before the table existed: the DMP first, then the
inverse-Jacobian and the swivel-angle baselines. `core.viz` keeps the styles (core imports
nothing above it); `Method.style` names the one each method is drawn in.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from pipeline.core.registry import lookup
from pipeline.core.targets import SubtaskTarget, Targets
from pipeline.evaluate import baselines as bl
from pipeline.evaluate.errors import UnknownMethodError
from pipeline.evaluate.indices import PlannedSubtask, SubtaskPlanner

__all__ = ["DMP", "BaselinePlan", "Method", "UnknownMethodError", "all_methods", "baseline_names",
           "baselines", "cycle_ratio_key", "get", "names", "register", "registered",
           "subtask_planner", "unregister"]

# The method the others are compared with (GCA-sim, the adaptation loops, the Wilcoxon pairs):
# planned by the runtime planner, which the stage builds from its inputs.
DMP = "dmp"

# One subtask for B positions: (q_start (B, 5) [rad], its target, upper arm (B,), forearm (B,)
# [m], duration D [s], the shared settings) -> joint trajectories on the method's own grid.
BaselinePlan = Callable[
    [np.ndarray, SubtaskTarget, np.ndarray, np.ndarray, float, bl.BaselineSettings],
    bl.BaselineResult,
]


@dataclass(frozen=True)
class Method:
    """One evaluated method.

    Attributes
    ----------
    name : str
        Its id in every table, file and metric (``method`` column, ``evaluation.json`` keys).
    label : str
        Its name in the report (tables, figure legends and titles).
    colour : str
        Its colour in the report's figures (matplotlib).
    style : str
        The `pipeline.core.viz.STYLES` key it is drawn with in ``evaluate.rrd``.
    paper_ca_success_pct, paper_cycle_ms : float or None
        The paper's CA success over all tasks [%] and cycle time [ms] (section 3, 2.6.2.7),
        printed beside ours; None for a method the paper does not have.
    plan : BaselinePlan or None
        How a baseline plans one subtask; None for the DMP planner (the stage's runtime planner).
    cycle_ratio_digits : int
        Decimals of its ``cycle_ratio_<name>_over_dmp`` metric (kept per method: the
        inverse-Jacobian ratio was always written with 2, the swivel one with 3).
    report_cycle_ratio : bool
        The report states its cycle-time ratio over the DMP's beside the paper's (the paper's own
        comparison is the inverse Jacobian's, 7.2 / 0.4 ms).
    """

    name: str
    label: str
    colour: str
    style: str
    paper_ca_success_pct: float | None = None
    paper_cycle_ms: float | None = None
    plan: BaselinePlan | None = None
    cycle_ratio_digits: int = 3
    report_cycle_ratio: bool = False

    @property
    def is_baseline(self) -> bool:
        return self.plan is not None


_TABLE: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add `method` at the end of the table; a name already there is a `ValueError`."""
    if method.name in _TABLE:
        raise ValueError(f"evaluation method {method.name!r} is registered already")
    if method.name != DMP and method.plan is None:
        raise ValueError(f"evaluation method {method.name!r}: a baseline needs a plan function")
    _TABLE[method.name] = method
    return method


def unregister(name: str) -> Method:
    """Remove the method `name` from the table and return it."""
    get(name)
    return _TABLE.pop(name)


@contextlib.contextmanager
def registered(method: Method) -> Iterator[Method]:
    """`method` in the table for the duration of the block, removed after it however it ends
    (tests, and any caller evaluating a method only for a while)."""
    register(method)
    try:
        yield method
    finally:
        _TABLE.pop(method.name, None)


def get(name: str) -> Method:
    """The method `name`; `UnknownMethodError` naming it and the known ones otherwise."""
    return lookup(_TABLE, name, "evaluation method", UnknownMethodError)


def all_methods() -> tuple[Method, ...]:
    """Every method, in table order (read at call time, so a registration is seen)."""
    return tuple(_TABLE.values())


def names() -> tuple[str, ...]:
    return tuple(_TABLE)


def baselines() -> tuple[Method, ...]:
    """The methods compared with the DMP planner, in table order."""
    return tuple(m for m in _TABLE.values() if m.is_baseline)


def baseline_names() -> tuple[str, ...]:
    return tuple(m.name for m in baselines())


def cycle_ratio_key(name: str) -> str:
    """The ``evaluation.json`` key of a baseline's cycle-time ratio over the DMP's."""
    return f"cycle_ratio_{name}_over_{DMP}"


def subtask_planner(
    method: str,
    targets: Targets,
    durations: dict[str, float],
    settings: bl.BaselineSettings,
) -> SubtaskPlanner:
    """A `indices.SubtaskPlanner` for one baseline: (subtask id, q_start (B, 5)) → planned.

    `targets` is the task's `core.targets.Targets` (the same object the DMP planner and the
    scoring get): each subtask's wrist point, hand axis and direction, and the arm lengths;
    `durations` gives each subtask's D of eq. 19 [s].
    """
    entry = get(method)
    if entry.plan is None:
        raise UnknownMethodError(f"{method!r} is not a baseline (baselines: "
                                 f"{', '.join(baseline_names())})")
    plan_fn = entry.plan
    upper_arm, forearm = targets.upper_arm, targets.forearm

    def plan(subtask_id: str, q_start: np.ndarray) -> PlannedSubtask:
        res = plan_fn(q_start, targets[subtask_id], upper_arm, forearm, durations[subtask_id],
                      settings)
        return PlannedSubtask(q=res.q, n_valid=res.n_valid, failure=res.failure,
                              dt=float(res.t[1] - res.t[0]))

    return plan


# The table. `colour` is the figures'; the recording's styles in core.viz use the same RGB.
register(Method(DMP, "DMP (LbD)", "#2ca05a", "method_dmp", paper_ca_success_pct=100.0,
                paper_cycle_ms=0.4))
register(Method("ik_jacobian", "IK inverse Jacobian", "#d73c32", "ik_jacobian",
                paper_ca_success_pct=71.4, paper_cycle_ms=7.2, plan=bl.plan_inverse_jacobian,
                cycle_ratio_digits=2, report_cycle_ratio=True))
register(Method("ik_swivel", "IK swivel angle", "#3270dc", "ik_swivel",
                paper_ca_success_pct=84.7, paper_cycle_ms=0.1, plan=bl.plan_swivel,
                cycle_ratio_digits=3))
