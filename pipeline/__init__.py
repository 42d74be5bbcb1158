"""exo-lbd: learning by demonstration for the NESM exoskeleton (Lauretti et al.).

The package is laid out like the pipeline. `core` is the shared domain model (imports nothing
else of the project), `planner` the runtime contract that leaves the project (imports `core`),
and one package per DVC stage (`simulate`, `ingest`, `segment`, `fit`, `train`, `evaluate`,
`export`, and `summarize`: the headline figures) holding its params, its entry point
(``stage.py``) and the algorithms only it uses; a stage imports `core` and `planner`, never
another stage. `cli` (``python -m pipeline``) sits on top and dispatches to the stages.
"""

__all__ = [
    "cli",
    "core",
    "evaluate",
    "export",
    "fit",
    "ingest",
    "planner",
    "segment",
    "simulate",
    "summarize",
    "train",
]
