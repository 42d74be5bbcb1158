"""The headline figures of a run: values read from the stages' metrics, compared with targets."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pipeline.summarize.errors import SummaryInputError
from pipeline.summarize.params import Figure

_OPS = {
    ">=": lambda v, t: v >= t,
    "<=": lambda v, t: v <= t,
    "==": lambda v, t: v == t,
}


def lookup(metrics: Mapping[str, Any], file: str, key: str) -> float:
    """The number at dotted `key` of `metrics[file]`; `SummaryInputError` naming both if absent."""
    node: Any = metrics.get(file)
    if node is None:
        raise SummaryInputError(f"{file}: missing (needed for the headline figure at {key!r})")
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise SummaryInputError(f"{file}: no key {key!r} (stopped at {part!r})")
        node = node[part]
    if isinstance(node, bool):
        return float(node)
    if not isinstance(node, int | float) or not math.isfinite(float(node)):
        raise SummaryInputError(f"{file}: {key!r} is {node!r}, not a finite number")
    return float(node)


def headline(metrics: Mapping[str, Any], figures: list[Figure],
             ground_truth: bool = True) -> dict[str, Any]:
    """``{"figures": {name: {value, op, target, unit, passed}}, "passed": n, "failed": [...]}``.

    `metrics` maps a metrics file name to its parsed JSON. A figure with ``relative_to`` is
    compared with ``target × value(relative_to)`` (its effective target is reported). Without
    `ground_truth` (real recordings), figures that need it are listed in ``not_measured`` with
    value and passed None; every other figure must be present. ``reference`` figures (another
    method's) are reported with their pass/fail, listed in ``references`` and left out of the
    counts and of ``failed``: they are not our result. Figures with ``counted`` False are ours
    but reported only: listed in ``reported``, left out of the counts and of ``failed``.
    """
    out: dict[str, Any] = {}
    failed, not_measured, references, reported = [], [], [], []
    for f in figures:
        if f.needs_truth and not ground_truth:
            out[f.name] = {"value": None, "op": f.op, "target": f.target, "unit": f.unit,
                           "passed": None, "source": f"{f.file}:{f.key}",
                           "why": "not measured: the recordings carry no ground truth"}
            not_measured.append(f.name)
            continue
        value = lookup(metrics, f.file, f.key)
        target = f.target * (lookup(metrics, f.file, f.relative_to) if f.relative_to else 1.0)
        ok = bool(_OPS[f.op](value, target))
        out[f.name] = {"value": value, "op": f.op, "target": target, "unit": f.unit,
                       "passed": ok, "source": f"{f.file}:{f.key}", "reference": f.reference}
        if not f.counted:
            out[f.name]["counted"] = False
        if f.reference:
            references.append(f.name)
        elif not f.counted:
            reported.append(f.name)
        elif not ok:
            failed.append(f.name)
    n_measured = len(figures) - len(not_measured) - len(references) - len(reported)
    return {"figures": out, "n_passed": n_measured - len(failed), "n_figures": n_measured,
            "failed": failed, "not_measured": not_measured, "references": references,
            "reported": reported}


def flat(summary: Mapping[str, Any]) -> dict[str, float]:
    """The measured figures as one flat mapping name → value (`dvc exp show`'s columns)."""
    return {name: fig["value"] for name, fig in summary["figures"].items()
            if fig["value"] is not None}
