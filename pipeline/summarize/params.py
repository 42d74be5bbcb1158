"""`params.yaml:summary` — which figures lead the comparison of runs, and their targets."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field, field_validator

from pipeline.core.params import Section, matching_name, unique_names

NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


class Figure(Section):
    """One headline figure: ``file``'s value at ``key`` (dotted path), compared with a target."""

    name: str
    file: str  # a metrics file under paths.reports, e.g. evaluation.json
    key: str  # dotted path inside it, e.g. ca_success_rate.dmp
    op: Literal[">=", "<=", "=="]
    target: float
    unit: str = ""
    # Compare with target × (the value at this key) instead of the bare target (e.g. 1.25 × a
    # noise floor the same run measured).
    relative_to: str | None = None
    # Scored against the simulation's ground truth: "not measured" (not a failure, not an
    # error) when the recordings carry none, as a lab's real sessions do.
    needs_truth: bool = False
    # A reference method's figure (e.g. another learner on the same split, scored by the same
    # code): reported beside ours with its pass/fail, never counted in n_passed / failed.
    reference: bool = False
    # False: our own figure, reported with its target and pass/fail but not judged by, so left
    # out of n_passed / failed (e.g. the goal error against its noise floor, which the
    # protocol's size sets rather than the learner: docs/generalisation.md).
    counted: bool = True

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return matching_name(v, NAME, "name")


class SummaryParams(Section):
    figures: list[Figure] = Field(min_length=1, max_length=40)

    @field_validator("figures")
    @classmethod
    def _unique(cls, v: list[Figure]) -> list[Figure]:
        return unique_names(v, "figure")


SECTIONS = {"summary": SummaryParams}
