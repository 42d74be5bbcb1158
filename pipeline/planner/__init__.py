"""The runtime contract that leaves the project: what the controller runs.

runtime (networks → DMP → trajectory, anthropometry adaptation), envelope (the safety checks
frozen with it), outputs (what a plan call returns: `PlanOutputs`), artifact (the
``data/planner/`` format, manifest and checked loader). Imports
`pipeline.core` only; every stage that plans (train, evaluate, export) imports it.
"""

__all__ = [
    "artifact",
    "envelope",
    "errors",
    "outputs",
    "runtime",
]
