"""The start every stage shares: its command line, its params validated, its log opened."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping

from pipeline.core.logs import setup_stage_logging
from pipeline.core.params import Params, Section, load_params


def start_stage(
    stage: str,
    argv: list[str] | None,
    sections: Mapping[str, type[Section]],
    description: str | None = None,
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
) -> tuple[Params, argparse.Namespace]:
    """Parse ``python -m pipeline <stage> [--params FILE] …``, validate the stage's params
    sections before any work, and send the log to ``<paths.reports>/logs/<stage>.log``.

    `argv` None means no arguments (never ``sys.argv``: `pipeline.cli` passes each stage its
    own), so a stage called from Python reads the default ``params.yaml``.
    """
    parser = argparse.ArgumentParser(prog=f"python -m pipeline {stage}", description=description)
    parser.add_argument("--params", default="params.yaml")
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args([] if argv is None else argv)
    params = load_params(args.params, sections)
    setup_stage_logging(stage, params.paths["reports"] / "logs")
    return params, args
