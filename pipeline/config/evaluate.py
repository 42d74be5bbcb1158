"""`params.yaml:evaluate` — parameters of the `evaluate` stage (owner: the evaluate stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class EvaluateParams(Section):
    pass


SECTION = EvaluateParams
