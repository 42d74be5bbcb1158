"""`params.yaml:sim` — parameters of the `sim` stage (owner: the sim stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class SimParams(Section):
    pass


SECTION = SimParams
