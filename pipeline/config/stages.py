"""Registry of the stage sections; each stage's schema lives in its own module.

A module `pipeline/config/<section>.py` defines `SECTION`, the pydantic model of
`params.yaml:<section>`.
"""

from __future__ import annotations

import importlib

from pipeline.config.base import Section

SECTION_NAMES = (
    "sim",
    "protocol",
    "ingest",
    "segment",
    "fit",
    "train",
    "evaluate",
    "export",
    "rerun",
)


def _load() -> dict[str, type[Section]]:
    sections: dict[str, type[Section]] = {}
    for name in SECTION_NAMES:
        module = importlib.import_module(f"pipeline.config.{name}")
        sections[name] = module.SECTION
    return sections


SECTIONS = _load()
