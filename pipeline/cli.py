"""``python -m pipeline STAGE``: validate the whole `params.yaml`, then run one DVC stage.

The top floor of the package: the only module that knows every stage. A stage is the package
``pipeline.<stage>`` with ``params.py`` (``SECTIONS``, its params sections) and ``stage.py``
(``PARAMS``, the keys it reads, and ``main``); `COMMANDS` are the other entry points
(``check-recordings``: the manifest check a lab runs before ``dvc repro``). Any project error
(`ExoLbdError`) becomes one line on stderr naming the file, key or row (and one more line per
item when the error lists several), and exit code 2; any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

from pipeline.core.errors import ExoLbdError
from pipeline.core.params import SHARED_SECTIONS, Params, Section, load_params, validate_params
from pipeline.core.readonly import read_only

# The DVC stages in pipeline order (dvc.yaml runs them in dependency order; summarize reads the
# metrics of the others).
STAGES = ("simulate", "ingest", "segment", "fit", "train", "evaluate", "export", "summarize")
# Commands that are not DVC stages: name -> module with ``main(argv)``.
COMMANDS = {"check-recordings": "pipeline.ingest.check", "worlds": "pipeline.worlds"}
EXIT_PROJECT_ERROR = 2


def all_sections() -> dict[str, type[Section]]:
    """Every params section of the project: the shared ones, the planner's, each stage's."""
    sections: dict[str, type[Section]] = dict(SHARED_SECTIONS)
    for package in ("planner", *STAGES):
        sections.update(importlib.import_module(f"pipeline.{package}.params").SECTIONS)
    return sections


def load_all_params(path: Path | str = "params.yaml") -> Params:
    """The whole params file, validated (unknown sections refused): what every stage may read."""
    return load_params(path, all_sections(), only_known=True)


def _params_path(argv: list[str]) -> str:
    for i, arg in enumerate(argv):
        if arg == "--params" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--params="):
            return arg.split("=", 1)[1]
    return "params.yaml"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or (argv[0] not in STAGES and argv[0] not in COMMANDS):
        names = ",".join((*STAGES, *COMMANDS))
        print(f"usage: python -m pipeline {{{names}}} [args]", file=sys.stderr)
        return EXIT_PROJECT_ERROR
    stage, rest = argv[0], argv[1:]
    try:
        params = load_all_params(_params_path(rest))  # malformed params fail before any work
        module = importlib.import_module(COMMANDS.get(stage, f"pipeline.{stage}.stage"))
        # Recordings are input: no stage may change them; only `simulate` writes the simulated
        # folder when that is the source (pipeline.core.readonly).
        writes_source = stage == "simulate" and params.paths.simulated
        with read_only(*([] if writes_source else [params.paths["recordings"]])):
            return int(module.main(rest) or 0)
    except ExoLbdError as exc:
        return _one_line(stage, exc)


def _one_line(command: str, exc: ExoLbdError) -> int:
    first, *more = str(exc).splitlines() or [type(exc).__name__]
    print(f"pipeline {command}: error: {type(exc).__name__}: {first}", file=sys.stderr)
    for line in more:
        print(f"  {line.strip()}", file=sys.stderr)
    return EXIT_PROJECT_ERROR


def validate_all_params(raw: object, path: Path | str = "params.yaml") -> Params:
    """`load_all_params` on an already parsed mapping."""
    return validate_params(raw, all_sections(), path, only_known=True)
