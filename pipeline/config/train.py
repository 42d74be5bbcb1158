"""`params.yaml:train` — parameters of the `train` stage (owner: the train stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class TrainParams(Section):
    pass


SECTION = TrainParams
