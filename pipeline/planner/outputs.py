"""What the frozen planner answers, defined once: `PlanOutputs` (q, qd, n_valid, status).

The safety envelope (`pipeline.planner.envelope.SafePlanner`, torch tensors), the C++ runtime's
binding (`pipeline.planner.native.NativePlanner.plan_batch`, numpy arrays) and so the loaded
artifact (`pipeline.planner.artifact.FrozenPlanner`) all return one `PlanOutputs`, and every
consumer (the artifact's `plan`, the export's parity, example request and recording) reads it
by field name, never by position: an output added here is added for all of them, and no
consumer's unpacking breaks or silently shifts. The layout of each field is docs/artifact.md's
"Outputs"; the order of the fields is the C ABI's (``exo_plan_batch``).
"""

from __future__ import annotations

from typing import Generic, NamedTuple, TypeVar

__all__ = ["PlanOutputs"]

A = TypeVar("A")  # numpy array (the runtime) or torch tensor (the envelope)


class PlanOutputs(NamedTuple, Generic[A]):
    """One batch of B plans.

    Attributes
    ----------
    q : (B, T, 5) [rad]
        Joint positions; samples from `n_valid` on hold the last planned one; NaN on a refused row.
    qd : (B, T, 5) [rad/s]
        Joint velocities; 0 from `n_valid` on; NaN on a refused row.
    n_valid : (B,) int64
        Planned samples per row (0 on a refused row).
    status : (B,) int64
        0 = accepted, else the refusal word (`pipeline.planner.envelope.decode_status`).
    """

    q: A
    qd: A
    n_valid: A
    status: A
