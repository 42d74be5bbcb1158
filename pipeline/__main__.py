"""``python -m pipeline STAGE`` runs one DVC stage (see dvc.yaml)."""

from __future__ import annotations

import importlib
import sys

STAGES = ("simulate", "ingest", "segment", "fit", "train", "evaluate", "export")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in STAGES:
        print(f"usage: python -m pipeline {{{','.join(STAGES)}}} [args]", file=sys.stderr)
        return 2
    module = importlib.import_module(f"pipeline.stages.{argv[0]}")
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
