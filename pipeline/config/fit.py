"""`params.yaml:fit` — parameters of the `fit` stage (owner: the fit stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class FitParams(Section):
    pass


SECTION = FitParams
