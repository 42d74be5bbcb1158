"""Errors of the headline summary."""

from __future__ import annotations

from pipeline.core.errors import InputError

__all__ = ["SummaryInputError"]


class SummaryInputError(InputError):
    """A metrics file or key a headline figure names is missing or not a number."""
