"""The shared domain model and plumbing every stage uses; imports nothing else of the project.

kinematics (the NESM + wrist chain: FK, Jacobians, swivel IK, limits — batched), tasks (the
paper's tasks, subtasks and their targets), dmp (canonical system, kernels, critical points, LWR,
rollout), dynamics (inverse dynamics of arm + exoskeleton: Pinocchio and torch),
urdf (the chain as URDF, shipped in ``robots/``), params (loading and the shared
sections), schema (table contracts), errors (the one base class), logs, viz (Rerun helpers),
compute (the engine of the per-trial work: local joblib or a Dask cluster), recording_formats
(the NESM log formats: names, files, how each is read and written).
"""

__all__ = [
    "compute",
    "dmp",
    "dynamics",
    "errors",
    "kinematics",
    "logs",
    "params",
    "recording_formats",
    "schema",
    "tasks",
    "urdf",
    "viz",
]
