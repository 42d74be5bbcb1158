"""`params.yaml:rerun` — what each stage records for the Rerun viewer."""

from __future__ import annotations

from pydantic import Field

from pipeline.config.base import Section


class RerunParams(Section):
    enabled: bool = True
    sample_trials_per_task: int = Field(default=2, ge=0, le=50)
    application_id: str = "exo-lbd"


SECTION = RerunParams
