"""`params.yaml:ingest` — parameters of the `ingest` stage (owner: the ingest stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class IngestParams(Section):
    pass


SECTION = IngestParams
