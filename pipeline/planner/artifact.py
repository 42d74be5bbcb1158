"""The artifact `data/planner/` and its checked loader.

What leaves the project is a description (`pipeline.planner.description`: ``manifest.json``,
``planner.safetensors``, ``SHA256SUMS``) that the C++ runtime in ``controller/`` executes.
`load_planner` is the Python consumer: it opens the description with that runtime
(`pipeline.planner.native`), so Python verifies and plans exactly as the controller does: the
strict SHA256SUMS, every hash, the schema and every array are checked before a number is used.
``docs/artifact.md`` is the integration guide.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.planner.description import ARRAYS_FILE, MANIFEST_FILE, SCHEMA_VERSION, SUMS_FILE
from pipeline.planner.envelope import CONTEXT_WIDTH, describe_status, status_reasons
from pipeline.planner.errors import PlannerArtifactError, PlannerRefusal
from pipeline.planner.native import NativePlanner
from pipeline.planner.outputs import PlanOutputs

__all__ = ["ARRAYS_FILE", "MANIFEST_FILE", "SCHEMA_VERSION", "SUMS_FILE", "FrozenPlanner",
           "Plan", "PlanOutputs", "example_request", "load_planner", "read_manifest",
           "sha256_file"]


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def read_manifest(artifact_dir: Path | str) -> dict[str, Any]:
    """The manifest, after the runtime has verified the whole description (the same checks the
    controller makes); `PlannerArtifactError` naming what failed otherwise."""
    artifact_dir = Path(artifact_dir)
    NativePlanner(artifact_dir).close()
    return json.loads((artifact_dir / MANIFEST_FILE).read_text())


def example_request(inputs: Sequence[Any], row: int = 0) -> dict[str, Any]:
    """Row `row` of planner inputs as the manifest's ``example_request`` (plain JSON lists):
    an accepted request a consumer can plan as a smoke test (``exo_plan DIR --example``)."""
    index, ctx, arm, q0, qd0 = (np.asarray(t)[row] for t in inputs)
    return {"subtask_index": int(index), "context": ctx.tolist(), "arm_lengths": arm.tolist(),
            "q_start": q0.tolist(), "qd_start": qd0.tolist()}


@dataclass
class Plan:
    """One accepted plan per batch row."""

    t: np.ndarray  # (T,) [s]
    q: np.ndarray  # (B, T, 5) [rad]; samples from n_valid on hold the last planned one
    qd: np.ndarray  # (B, T, 5) [rad/s]; 0 from n_valid on
    n_valid: np.ndarray  # (B,)


class FrozenPlanner:
    """A verified `data/planner/`: ``plan(...)`` raises `PlannerRefusal` on refusal; calling
    it returns the runtime's raw `PlanOutputs` (q, qd, n_valid, status) numpy arrays."""

    def __init__(self, artifact_dir: Path | str) -> None:
        self.artifact_dir = Path(artifact_dir)
        self.native = NativePlanner(self.artifact_dir)
        self.manifest = json.loads((self.artifact_dir / MANIFEST_FILE).read_text())
        self.subtasks: list[str] = list(self.manifest["subtasks"])
        self.dt = self.native.dt_s

    def subtask_index(self, subtask: str | int) -> int:
        if isinstance(subtask, str):
            if subtask not in self.subtasks:
                raise KeyError(f"unknown subtask {subtask!r}; the artifact plans {self.subtasks}")
            return self.subtasks.index(subtask)
        return int(subtask)

    def __call__(self, *inputs: Any) -> PlanOutputs[np.ndarray]:
        """The runtime's raw call on (index, context, arm_lengths, q_start, qd_start) arrays or
        tensors (row-major; float64 and int64 only: anything else raises)."""
        if len(inputs) != 5:
            raise PlannerArtifactError(f"the planner takes 5 inputs, got {len(inputs)}")
        arrays = [x.numpy() if hasattr(x, "numpy") else np.asarray(x) for x in inputs]
        return self.native.plan_batch(*arrays)

    def plan(self, subtask: str | int | Sequence[str | int], context: Any, arm_lengths: Any,
             q_start: Any, qd_start: Any = None) -> Plan:
        """Plan one row or a batch; refuse with a named reason instead of returning bad data.

        `context` (B, <=6) [m] is zero-padded to 6; `arm_lengths` (B, 2) [m]; `q_start` (B, 5)
        [rad]; `qd_start` (B, 5) [rad/s], None = at rest.
        """
        subs = [subtask] if isinstance(subtask, str | int) else list(subtask)
        index = np.array([self.subtask_index(s) for s in subs], dtype=np.int64)
        ctx = np.atleast_2d(np.asarray(context, dtype=float))
        ctx = np.pad(ctx, ((0, 0), (0, CONTEXT_WIDTH - ctx.shape[1])))
        arm = np.atleast_2d(np.asarray(arm_lengths, dtype=float))
        q0 = np.atleast_2d(np.asarray(q_start, dtype=float))
        qd0 = (np.zeros_like(q0) if qd_start is None
               else np.atleast_2d(np.asarray(qd_start, dtype=float)))
        out = self.native.plan_batch(index, ctx, arm, q0, qd0)
        status = out.status
        if np.any(status != 0):
            reasons = [status_reasons(int(c)) for c in status]
            bad = np.flatnonzero(status)
            lines = [f"row {i} (subtask {subs[i]!r}): status {int(status[i])} = "
                     f"{describe_status(int(status[i]))}" for i in bad[:10]]
            raise PlannerRefusal(
                f"{self.artifact_dir}: planner refused {len(bad)} of {len(status)} requests:\n  "
                + "\n  ".join(lines), status, reasons)
        return Plan(t=np.arange(out.q.shape[1]) * self.dt, q=out.q, qd=out.qd,
                    n_valid=out.n_valid)


def load_planner(artifact_dir: Path | str) -> FrozenPlanner:
    """Open `data/planner/` with the C++ runtime (verified as the controller verifies it)."""
    return FrozenPlanner(artifact_dir)
