"""`params.yaml:export` — parameters of the `export` stage (owner: the export stage)."""

from __future__ import annotations

from pipeline.config.base import Section


class ExportParams(Section):
    pass


SECTION = ExportParams
