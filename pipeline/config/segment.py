"""`params.yaml:segment` — parameters of the `segment` stage (owner: the segment stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class SegmentParams(Section):
    pass


SECTION = SegmentParams
