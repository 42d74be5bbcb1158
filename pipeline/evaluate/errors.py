"""Errors of the evaluation."""

from __future__ import annotations

from pipeline.core.errors import InputError

__all__ = ["EvaluateInputError", "MetricsError", "UnknownMethodError"]


class MetricsError(InputError):
    """Inputs to a performance index have inconsistent shapes or unknown ids."""


class EvaluateInputError(InputError):
    """An input file of the stage is missing or malformed; the message names it."""


class UnknownMethodError(ValueError):
    """A method name that `pipeline.evaluate.methods` does not hold (or not as a baseline);
    the message names it and the known ones."""
