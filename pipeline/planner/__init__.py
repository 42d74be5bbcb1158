"""The runtime contract that leaves the project: what the controller runs.

runtime (the `Planner` module: networks → adaptation → DMP rollout), adaptation (the swivel
search and the range guard), build (the `Planner` from the pipeline's tables and params), scene
(the reach targets), rest (the rest posture), envelope (the safety checks frozen with it),
outputs (what a plan call returns: `PlanOutputs`), artifact (the ``data/planner/`` format,
manifest and checked loader). Imports
`pipeline.core` only; every stage that plans (train, evaluate, export) imports it.
"""

__all__ = [
    "adaptation",
    "artifact",
    "build",
    "envelope",
    "errors",
    "outputs",
    "rest",
    "runtime",
    "scene",
]
