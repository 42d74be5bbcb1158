"""`params.yaml:protocol` — parameters of the `protocol` stage (owner: the protocol stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class ProtocolParams(Section):
    pass


SECTION = ProtocolParams
