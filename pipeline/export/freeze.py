"""Freezing the planner: the description's files, its provenance, and the parity check.

No file paths live here: stage code passes directories in.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from pipeline.planner import description
from pipeline.planner.artifact import sha256_file
from pipeline.planner.envelope import status_reasons
from pipeline.planner.outputs import PlanOutputs


def chained_plans(
    planner: nn.Module,
    subtask_indices: Sequence[int],
    contexts: np.ndarray,
    arms: np.ndarray,
    rest: np.ndarray,
    chunk: int = 256,
) -> Iterator[tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]]:
    """Every (position, arm) pair of one task planned through its subtasks in order.

    Each subtask starts where the previous one's valid samples end (the first from `rest`), as
    the controller chains them, at rest (qd_start = 0, as `evaluate` chains them). Yields, chunk
    by chunk and within a chunk subtask by subtask, the planner inputs (index (R,), context
    (R, 6), arm_lengths (R, 2), q_start (R, 5), qd_start (R, 5)) and the plan's q (R, T, 5) and
    n_valid (R,).

    Parameters
    ----------
    contexts : (P, 6) [m] zero-padded; arms : (A, 2) [m]; rest : (A, 5) [rad] start per arm
    """
    n_pos, n_arm = len(contexts), len(arms)
    ctx_all = torch.as_tensor(np.repeat(np.asarray(contexts, float), n_arm, 0))
    arm_all = torch.as_tensor(np.tile(np.asarray(arms, float), (n_pos, 1)))
    q_all = torch.as_tensor(np.tile(np.asarray(rest, float), (n_pos, 1)))
    with torch.no_grad():
        for start in range(0, len(ctx_all), chunk):
            ctx, arm = ctx_all[start:start + chunk], arm_all[start:start + chunk]
            q0 = q_all[start:start + chunk]
            qd0 = torch.zeros_like(q0)
            rows = torch.arange(len(ctx))
            for s in subtask_indices:
                index = torch.full((len(ctx),), int(s), dtype=torch.int64)
                q, _, n_valid = planner(index, ctx, arm, q0, qd0)
                yield (index, ctx, arm, q0, qd0), q, n_valid
                q0 = q[rows, n_valid - 1].clone()


def stacked_requests(
    plans: Iterable[tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]],
) -> tuple[torch.Tensor, ...]:
    """The planner inputs of every step of `plans` (`chained_plans`), stacked in their order
    (chunk, then subtask): index (R,), context (R, 6), arm_lengths (R, 2), q_start (R, 5),
    qd_start (R, 5)."""
    out: list[list[torch.Tensor]] = [[], [], [], [], []]
    for request, _q, _n_valid in plans:
        for k, t in enumerate(request):
            out[k].append(t)
    return tuple(torch.cat(parts) for parts in out)


# --------------------------------------------------------------------------------------------
# The description's files and provenance
# --------------------------------------------------------------------------------------------


def tree_hash(roots: Iterable[Path], relative_to: Path) -> str:
    """One SHA-256 over every file under `roots` (relative path + content hash, sorted)."""
    digest = hashlib.sha256()
    files = sorted(p for r in roots for p in ([r] if r.is_file() else r.rglob("*")) if p.is_file())
    for path in files:
        digest.update(f"{path.relative_to(relative_to).as_posix()}\0{sha256_file(path)}\n".encode())
    return digest.hexdigest()


def json_hash(value: Any) -> str:
    """SHA-256 of canonical JSON (sorted keys): the params hash."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()


# Tracked files a run itself rewrites (DVC's lock file, the metrics the stages write): a change
# there says nothing about the code or params the artifact was built from.
RUN_OUTPUTS = ("dvc.lock", "reports/")


def git_revision(repo: Path) -> dict[str, Any]:
    """``git rev-parse HEAD`` and whether code or params differ from it; "unknown" outside git.

    ``dirty`` is true when a tracked file other than the run's own outputs (`RUN_OUTPUTS`:
    ``dvc.lock``, ``reports/``) differs from the commit, so a clean ``make repro`` (which
    rewrites dvc.lock and the metrics) is not dirty; ``changed`` lists those files.
    """
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                             text=True, check=True, timeout=20).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=repo, capture_output=True, text=True, check=True,
                                timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return {"revision": "unknown", "dirty": None, "changed": []}
    changed = sorted(line[3:].strip() for line in status.splitlines() if line.strip())
    code = [f for f in changed
            if not any(f == o or (o.endswith("/") and f.startswith(o)) for o in RUN_OUTPUTS)]
    return {"revision": rev, "dirty": bool(code), "changed": code}


def write_description(out_dir: Path, manifest: dict[str, Any],
                      arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """``planner.safetensors``, then ``manifest.json`` naming its SHA-256 and size, then
    ``SHA256SUMS`` over both (the manifest's own hash lives there: a file cannot hold its own
    hash). Returns the manifest as written."""
    arrays_path = out_dir / description.ARRAYS_FILE
    description.write_arrays(arrays_path, arrays)
    files = {description.ARRAYS_FILE: {"sha256": sha256_file(arrays_path),
                                       "bytes": arrays_path.stat().st_size}}
    manifest = description.json_safe({**manifest, "files": files})
    manifest_path = out_dir / description.MANIFEST_FILE
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    sums = {description.ARRAYS_FILE: files[description.ARRAYS_FILE]["sha256"],
            description.MANIFEST_FILE: sha256_file(manifest_path)}
    (out_dir / description.SUMS_FILE).write_text(
        "".join(f"{digest}  {name}\n" for name, digest in sorted(sums.items())))
    return manifest


# --------------------------------------------------------------------------------------------
# Parity: the C++ runtime against the Python planner
# --------------------------------------------------------------------------------------------


@dataclass
class ChainedBatch:
    """`rows` (position x arm) requests of one task, planned through its subtasks in order."""

    subtask_indices: tuple[int, ...]
    contexts: np.ndarray  # (R, 6) [m], zero-padded
    arms: np.ndarray  # (R, 2) [m]
    starts: np.ndarray  # (R, 5) [rad] the first subtask's start (at rest: qd_start = 0)


def chained_batches(
    subtask_indices: Sequence[int], contexts: np.ndarray, arms: np.ndarray, rest: np.ndarray,
    chunk: int = 256,
) -> list[ChainedBatch]:
    """The (position, arm) pairs of one task as `chained_plans` orders them, cut in chunks."""
    n_arm = len(arms)
    ctx_all = np.repeat(np.asarray(contexts, float), n_arm, 0)
    arm_all = np.tile(np.asarray(arms, float), (len(contexts), 1))
    q_all = np.tile(np.asarray(rest, float), (len(contexts), 1))
    return [ChainedBatch(tuple(int(s) for s in subtask_indices), ctx_all[a:a + chunk],
                         arm_all[a:a + chunk], q_all[a:a + chunk])
            for a in range(0, len(ctx_all), chunk)]


def chained_reference(
    safe: nn.Module, batch: ChainedBatch
) -> Iterator[tuple[tuple[torch.Tensor, ...], PlanOutputs[torch.Tensor]]]:
    """``(request, reference)`` of each subtask of `batch`, in order: the requests
    `chained_plans` builds (each subtask starts where the unguarded planner's previous plan
    ends) and `safe`'s answer to them (`PlanOutputs`), computed once for both."""
    planner = safe.planner
    ctx = torch.as_tensor(batch.contexts)
    arm = torch.as_tensor(batch.arms)
    q0 = torch.as_tensor(batch.starts)
    qd0 = torch.zeros_like(q0)  # chained at rest, as `chained_plans` and `evaluate` chain
    rows = torch.arange(len(ctx))
    for s in batch.subtask_indices:
        index = torch.full((len(ctx),), int(s), dtype=torch.int64)
        request = (index, ctx, arm, q0, qd0)
        ref = safe(*request)
        # Rows the envelope passes carry the planner's plan in the reference (the guard only
        # masks refused rows); the refused ones are planned again, unguarded, for their end.
        nxt = ref.q[rows, (ref.n_valid - 1).clamp(min=0)].clone()
        refused = ref.status != 0
        if refused.any():
            sel = torch.nonzero(refused).flatten()
            q_raw, _, n_raw = planner(*(t[sel] for t in request))
            nxt[sel] = q_raw[torch.arange(len(sel)), n_raw - 1]
        yield request, ref
        q0 = nxt


def replan_requests(request: Sequence[torch.Tensor], reference: PlanOutputs[torch.Tensor],
                    every: int, rows: int) -> tuple[torch.Tensor, ...] | None:
    """Replans from the commanded state every `every` samples along the first `rows` accepted
    plans of a reference batch: (index, context, arm, q[k], qd[k]) for each such k < n_valid - 1,
    the state a controller replanning on that period hands the planner; None if there are none.
    """
    q, qd, n_valid = reference.q, reference.qd, reference.n_valid
    accepted = torch.nonzero(reference.status == 0).flatten()[:rows]
    parts: list[list[torch.Tensor]] = [[], [], [], [], []]
    for r in accepted.tolist():
        ticks = torch.arange(every, int(n_valid[r]) - 1, every)
        if len(ticks) == 0:
            continue
        n = len(ticks)
        parts[0].append(request[0][r].repeat(n))
        for k in (1, 2):
            parts[k].append(request[k][r].repeat(n, 1))
        parts[3].append(q[r, ticks])
        parts[4].append(qd[r, ticks])
    if not parts[0]:
        return None
    return tuple(torch.cat(p) for p in parts)


@dataclass
class ParityResult:
    """The runtime's answers against the Python planner's, folded over batches."""

    max_abs_q_rad: float = 0.0
    max_abs_qd_rad_s: float = 0.0
    n_rows: int = 0
    n_refused: int = 0  # rows the runtime refused (compared on status, not on values)
    n_status_mismatch: int = 0  # rows whose status word or n_valid differ
    refusals: dict[str, int] = field(default_factory=dict)  # runtime rows per refusal reason
    mismatches: list[dict[str, Any]] = field(default_factory=list)  # the first few, for the log

    def add(self, got: PlanOutputs[np.ndarray], ref: PlanOutputs[torch.Tensor],
            request: Sequence[torch.Tensor] | None = None) -> None:
        """Fold one batch in: the runtime's `got` against the Python reference `ref`. Refused
        rows must be refused by both with the same status word and are not compared on values;
        compared samples: every sample of the (T, 5) output, the held ones past n_valid
        included."""
        q, qd, n_valid, status = (ref.q.numpy(), ref.qd.numpy(), ref.n_valid.numpy(),
                                  ref.status.numpy())
        gq, gqd, gnv, gst = got.q, got.qd, got.n_valid, got.status
        self.n_rows += len(status)
        self.n_refused += int((gst != 0).sum())
        for code in gst[gst != 0].tolist():
            for name in status_reasons(int(code)):
                self.refusals[name] = self.refusals.get(name, 0) + 1
        differ = (gst != status) | (gnv != n_valid)
        self.n_status_mismatch += int(differ.sum())
        for r in np.flatnonzero(differ)[: max(0, 5 - len(self.mismatches))]:
            entry = {"status_python": int(status[r]), "status_runtime": int(gst[r])}
            if request is not None:
                entry["request"] = [np.asarray(t[r]).tolist() for t in request]
            self.mismatches.append(entry)
        ok = (status == 0) & (gst == 0)
        if ok.any():
            self.max_abs_q_rad = max(self.max_abs_q_rad, float(np.abs(gq[ok] - q[ok]).max()))
            self.max_abs_qd_rad_s = max(self.max_abs_qd_rad_s,
                                        float(np.abs(gqd[ok] - qd[ok]).max()))

    def merge(self, other: ParityResult) -> None:
        self.max_abs_q_rad = max(self.max_abs_q_rad, other.max_abs_q_rad)
        self.max_abs_qd_rad_s = max(self.max_abs_qd_rad_s, other.max_abs_qd_rad_s)
        self.n_rows += other.n_rows
        self.n_refused += other.n_refused
        self.n_status_mismatch += other.n_status_mismatch
        for name, n in other.refusals.items():
            self.refusals[name] = self.refusals.get(name, 0) + n
        self.mismatches = (self.mismatches + other.mismatches)[:5]

    def as_dict(self) -> dict[str, Any]:
        return {"max_abs_q_rad": self.max_abs_q_rad, "max_abs_qd_rad_s": self.max_abs_qd_rad_s,
                "n_requests": self.n_rows, "n_refused": self.n_refused,
                "n_status_mismatch": self.n_status_mismatch, "refusals": self.refusals,
                "mismatches": self.mismatches}
