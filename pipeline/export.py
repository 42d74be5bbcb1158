"""The frozen planner: safety envelope, freezing, manifest, hashing and the checked loader.

What leaves the project is `data/planner/`: the runtime planner wrapped in `SafePlanner` and frozen
with `torch.export` (``planner.pt2``, dynamic batch) and AOTInductor (``planner_aoti.pt2``, batch 1,
for the C++ controller), plus ``manifest.json`` that says what it is and ``SHA256SUMS``.

An exported graph cannot raise on data, so the envelope returns a status word beside the
trajectory: 0 when the plan may be used, else the OR of the `STATUS` bits of every failed check.
On a non-zero status the trajectory rows are NaN and ``n_valid`` is 0, so a caller that ignores
the status cannot move an arm with it; `FrozenPlanner.plan` (Python) and ``controller/`` (C++)
turn it into an error naming the reasons.

No file paths live here: stage code passes directories in.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from pipeline.kinematics import JOINTS

SCHEMA_VERSION = "1.0"
CONTEXT_WIDTH = 6  # planner context (B, 6): one task's object positions, zero-padded
PT2_FILE = "planner.pt2"
AOTI_FILE = "planner_aoti.pt2"
MANIFEST_FILE = "manifest.json"
SUMS_FILE = "SHA256SUMS"

# Status bits: distinct per reason, OR-ed when several checks fail on one row.
STATUS: dict[int, tuple[str, str]] = {
    1: ("non_finite_input", "an input (context, arm lengths or start joints) holds NaN or inf"),
    2: ("unknown_subtask", "the subtask index is not one the planner was trained for"),
    4: ("object_outside_workspace", "an object lies outside the trained workspace (+ margin)"),
    8: ("context_padding_not_zero", "context entries beyond the subtask's objects are not 0"),
    16: ("arm_length_out_of_range", "upper arm or forearm length outside the trained range"),
    32: ("start_far_from_trajectory_start",
         "start joints farther than max_start_deviation_rad from the trained starts"),
    64: ("position_out_of_range", "a planned sample leaves the mechanical joint ranges"),
    128: ("velocity_over_limit", "a planned sample exceeds the joint velocity limits"),
}
STATUS_BIT = {name: bit for bit, (name, _) in STATUS.items()}
# Once the inputs themselves are unusable the downstream checks say nothing: report only these.
_INPUT_BITS = STATUS_BIT["non_finite_input"] | STATUS_BIT["unknown_subtask"]


class PlannerArtifactError(RuntimeError):
    """`data/planner/` is not the artifact its manifest describes (schema, hash, missing file)."""


class PlannerRefusal(RuntimeError):
    """The frozen planner refused a request; `reasons` lists the status names per refused row."""

    def __init__(self, message: str, status: np.ndarray, reasons: list[list[str]]) -> None:
        super().__init__(message)
        self.status = status
        self.reasons = reasons


def status_reasons(code: int) -> list[str]:
    """Names of the `STATUS` bits set in `code` (empty for 0)."""
    names = [name for bit, (name, _) in STATUS.items() if code & bit]
    unknown = code & ~sum(STATUS)
    if unknown:
        names.append(f"unknown_status_bits_{unknown:#x}")
    return names


# --------------------------------------------------------------------------------------------
# The envelope
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Envelope:
    """What the frozen planner accepts, computed at export time from the training data.

    Shapes: S subtasks, F hull facets (padded), W = `CONTEXT_WIDTH`.

    Attributes
    ----------
    context_low, context_high : (S, W) [m]
        Axis-aligned box of the training contexts, widened by the workspace margin.
    context_used : (S, W) bool
        Which context entries a subtask reads; the others must be exactly 0 (padding).
    facet_normals : (S, F, W), facet_offsets : (S, F)
        Convex-hull half-spaces ``n . c + o <= 0`` per object (unit normals, offsets already
        shifted by the margin); padding facets are ``0 . c - 1 <= 0``.
    arm_low, arm_high : (2,) [m]
        Upper arm and forearm length range.
    start_low, start_high : (S, 5) [rad]
        Box of the training start joints per subtask, widened by max_start_deviation_rad.
    q_low, q_high : (5,) [rad]
        Mechanical joint ranges.
    qd_max : (5,) [rad/s]
        Velocity limits.
    tolerance : float
        Slack on the output limit checks (float rounding only).
    """

    context_low: np.ndarray
    context_high: np.ndarray
    context_used: np.ndarray
    facet_normals: np.ndarray
    facet_offsets: np.ndarray
    arm_low: np.ndarray
    arm_high: np.ndarray
    start_low: np.ndarray
    start_high: np.ndarray
    q_low: np.ndarray
    q_high: np.ndarray
    qd_max: np.ndarray
    tolerance: float = 1e-9

    @property
    def n_subtasks(self) -> int:
        return self.context_low.shape[0]

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form for the manifest (lists, radians and metres)."""
        out: dict[str, Any] = {}
        for name, value in self.__dict__.items():
            out[name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out


def object_halfspaces(points: np.ndarray, margin: float, eps: float = 1e-6) -> np.ndarray:
    """Half-spaces (K, D + 1) ``[n, o]`` with ``n . p + o <= 0`` around `points` (N, D) + margin.

    The convex hull is taken over the dimensions the points actually span (objects on a table
    share z: their hull is 2-D, the box handles the flat dimension); with fewer than D' + 1
    points in general position there is no hull and only the box applies (K = 0).
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, dtype=float)
    n_dims = points.shape[1]
    spread = np.ptp(points, axis=0) > eps
    dims = np.flatnonzero(spread)
    if dims.size < 2 or len(points) < dims.size + 1:
        return np.zeros((0, n_dims + 1))
    try:
        hull = ConvexHull(points[:, dims])
    except QhullError:
        return np.zeros((0, n_dims + 1))
    eq = np.unique(np.round(hull.equations, 12), axis=0)  # coplanar simplices repeat facets
    out = np.zeros((len(eq), n_dims + 1))
    out[:, dims] = eq[:, :-1]
    out[:, -1] = eq[:, -1] - margin  # unit normals: the facet moves outwards by `margin`
    return out


def workspace_envelope(
    contexts: Sequence[np.ndarray], margin: float, width: int = CONTEXT_WIDTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Box, used-mask and hull facets of the training contexts, one entry per subtask.

    Parameters
    ----------
    contexts : sequence of S arrays (N_s, C_s) [m]
        Training contexts of each subtask (C_s = 3 per object, C_s <= width), NaN-free.
    margin : float [m]
        How far outside the training positions an object may be.

    Returns
    -------
    low, high : (S, width); used : (S, width) bool; normals : (S, F, width); offsets : (S, F)
    """
    n_sub = len(contexts)
    low = np.zeros((n_sub, width))
    high = np.zeros((n_sub, width))
    used = np.zeros((n_sub, width), dtype=bool)
    facets: list[np.ndarray] = []
    for s, ctx in enumerate(contexts):
        ctx = np.asarray(ctx, dtype=float)
        if ctx.ndim != 2 or ctx.shape[1] > width or ctx.shape[1] % 3 or len(ctx) == 0:
            raise ValueError(f"subtask {s}: training contexts must be (N>0, 3k<= {width}), "
                             f"got {ctx.shape}")
        if not np.all(np.isfinite(ctx)):
            raise ValueError(f"subtask {s}: training contexts hold NaN/inf")
        c = ctx.shape[1]
        used[s, :c] = True
        low[s, :c] = ctx.min(0) - margin
        high[s, :c] = ctx.max(0) + margin
        rows = []
        for k in range(0, c, 3):
            hs = object_halfspaces(ctx[:, k:k + 3], margin)
            full = np.zeros((len(hs), width + 1))
            full[:, k:k + 3] = hs[:, :3]
            full[:, -1] = hs[:, -1]
            rows.append(full)
        facets.append(np.concatenate(rows) if rows else np.zeros((0, width + 1)))
    n_facets = max(1, max(len(f) for f in facets))
    normals = np.zeros((n_sub, n_facets, width))
    offsets = np.full((n_sub, n_facets), -1.0)  # padding facet: 0 . c - 1 <= 0 always holds
    for s, f in enumerate(facets):
        normals[s, : len(f)] = f[:, :-1]
        offsets[s, : len(f)] = f[:, -1]
    return low, high, used, normals, offsets


def build_envelope(
    contexts: Sequence[np.ndarray],
    start_joints: Sequence[np.ndarray],
    arm_range: np.ndarray,
    mechanical_rad: np.ndarray,
    velocity_rad_s: np.ndarray,
    workspace_margin_m: float,
    max_start_deviation_rad: float,
    tolerance: float = 1e-9,
) -> Envelope:
    """The envelope from the training data and the limits.

    Parameters
    ----------
    contexts : S arrays (N_s, C_s) [m]
        Training contexts per subtask, in the planner's subtask order.
    start_joints : S arrays (M_s, 5) [rad]
        Demonstrated start joints (q0) per subtask.
    arm_range : (2, 2) [m]
        Rows upper arm, forearm; columns min, max.
    mechanical_rad : (5, 2) [rad]; velocity_rad_s : (5,) [rad/s]
    """
    if len(start_joints) != len(contexts):
        raise ValueError(f"{len(contexts)} subtasks of contexts but {len(start_joints)} of starts")
    low, high, used, normals, offsets = workspace_envelope(contexts, workspace_margin_m)
    start_low = np.zeros((len(contexts), len(JOINTS)))
    start_high = np.zeros_like(start_low)
    for s, q0 in enumerate(start_joints):
        q0 = np.asarray(q0, dtype=float).reshape(-1, len(JOINTS))
        if len(q0) == 0 or not np.all(np.isfinite(q0)):
            raise ValueError(f"subtask {s}: no finite demonstrated start joints")
        start_low[s] = q0.min(0) - max_start_deviation_rad
        start_high[s] = q0.max(0) + max_start_deviation_rad
    arm_range = np.asarray(arm_range, dtype=float)
    mech = np.asarray(mechanical_rad, dtype=float)
    return Envelope(
        context_low=low, context_high=high, context_used=used,
        facet_normals=normals, facet_offsets=offsets,
        arm_low=arm_range[:, 0].copy(), arm_high=arm_range[:, 1].copy(),
        start_low=start_low, start_high=start_high,
        q_low=mech[:, 0].copy(), q_high=mech[:, 1].copy(),
        qd_max=np.asarray(velocity_rad_s, dtype=float).copy(), tolerance=float(tolerance),
    )


class SafePlanner(nn.Module):
    """The planner behind its safety envelope; exported as one graph.

    forward(subtask_index (B,) int64, context (B, 6) float64, arm_lengths (B, 2) float64,
    q_start (B, 5) float64) -> q (B, T, 5) [rad], qd (B, T, 5) [rad/s], n_valid (B,) int64,
    status (B,) int64. Rows with status != 0 have q = qd = NaN and n_valid = 0.

    The wrapped planner only ever sees sanitised inputs (a clamped index, finite numbers), so an
    out-of-range request cannot index outside its tables, in Python or in the AOTI kernels.
    """

    def __init__(self, planner: nn.Module, envelope: Envelope) -> None:
        super().__init__()
        self.planner = planner
        self.n_subtasks = envelope.n_subtasks
        self.tolerance = envelope.tolerance
        f64 = torch.float64
        for name in ("context_low", "context_high", "facet_normals", "facet_offsets", "arm_low",
                     "arm_high", "start_low", "start_high", "q_low", "q_high", "qd_max"):
            self.register_buffer(name, torch.as_tensor(getattr(envelope, name), dtype=f64).clone())
        self.register_buffer("context_pad", torch.as_tensor(~envelope.context_used).clone())

    def forward(
        self,
        subtask_index: torch.Tensor,
        context: torch.Tensor,
        arm_lengths: torch.Tensor,
        q_start: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        finite_ctx = torch.isfinite(context)
        finite_arm = torch.isfinite(arm_lengths)
        finite_q0 = torch.isfinite(q_start)
        finite = finite_ctx.all(-1) & finite_arm.all(-1) & finite_q0.all(-1)
        known = (subtask_index >= 0) & (subtask_index < self.n_subtasks)
        index = subtask_index.clamp(0, self.n_subtasks - 1)
        context = torch.where(finite_ctx, context, 0.0)
        arm_lengths = torch.where(finite_arm, arm_lengths, self.arm_low)
        q_start = torch.where(finite_q0, q_start, 0.0)

        pad = self.context_pad[index]
        padding_ok = (torch.where(pad, context, 0.0) == 0.0).all(-1)
        in_box = (pad | ((context >= self.context_low[index])
                         & (context <= self.context_high[index]))).all(-1)
        facet = torch.einsum("bfw,bw->bf", self.facet_normals[index], context)
        in_hull = (facet + self.facet_offsets[index] <= self.tolerance).all(-1)
        arm_ok = ((arm_lengths >= self.arm_low) & (arm_lengths <= self.arm_high)).all(-1)
        start_ok = ((q_start >= self.start_low[index])
                    & (q_start <= self.start_high[index])).all(-1)

        q, qd, n_valid = self.planner(index, context, arm_lengths, q_start)
        steps = torch.arange(q.shape[1], device=q.device)
        padded = (steps[None, :] >= n_valid[:, None])[..., None]  # samples past n_valid
        tol = self.tolerance
        # Reduce over time first, then compare (B, 5) extremes with the limits: one contiguous
        # pass per joint instead of a comparison per sample and limit (4x faster under AOTI).
        # amin/amax propagate NaN, and NaN fails every comparison: a broken plan is refused.
        big = torch.finfo(q.dtype).max
        q_min = torch.where(padded, big, q).amin(1)
        q_max = torch.where(padded, -big, q).amax(1)
        qd_max = torch.where(padded, 0.0, qd.abs()).amax(1)
        pos_ok = ((q_min >= self.q_low - tol) & (q_max <= self.q_high + tol)).all(-1)
        vel_ok = (qd_max <= self.qd_max + tol).all(-1)

        def bit(ok: torch.Tensor, name: str) -> torch.Tensor:
            return torch.where(ok, 0, STATUS_BIT[name])

        inputs = bit(finite, "non_finite_input") | bit(known, "unknown_subtask")
        checks = (bit(in_box & in_hull, "object_outside_workspace")
                  | bit(padding_ok, "context_padding_not_zero")
                  | bit(arm_ok, "arm_length_out_of_range")
                  | bit(start_ok, "start_far_from_trajectory_start")
                  | bit(pos_ok, "position_out_of_range")
                  | bit(vel_ok, "velocity_over_limit"))
        status = torch.where(inputs != 0, inputs, checks).to(torch.int64)
        ok = status == 0
        nan = torch.full_like(q, float("nan"))
        q = torch.where(ok[:, None, None], q, nan)
        qd = torch.where(ok[:, None, None], qd, nan)
        n_valid = torch.where(ok, n_valid, 0).to(torch.int64)
        return q, qd, n_valid, status


# --------------------------------------------------------------------------------------------
# Requests as the controller makes them: a task's subtasks chained from the rest posture
# --------------------------------------------------------------------------------------------


def rest_postures(rest_q: np.ndarray, arms: np.ndarray) -> np.ndarray:
    """Start joints (A, 5) of every task for arms (A, 2): the rest posture (5,) [rad] of
    `pipeline.planner.rest_posture`, the same for every arm, as `evaluate` starts its chains."""
    return np.tile(np.asarray(rest_q, dtype=float), (len(np.asarray(arms)), 1))


def chained_requests(
    planner: nn.Module,
    subtask_indices: Sequence[int],
    contexts: np.ndarray,
    arms: np.ndarray,
    rest: np.ndarray,
    chunk: int = 256,
) -> tuple[torch.Tensor, ...]:
    """Every (position, arm) pair of one task planned through its subtasks in order.

    Each subtask starts where the previous one's valid samples end (the first from `rest`), as
    the controller chains them. Returns the planner inputs of every step, rows grouped by chunk
    then subtask: index (R,), context (R, 6), arm_lengths (R, 2), q_start (R, 5).

    Parameters
    ----------
    contexts : (P, 6) [m] zero-padded; arms : (A, 2) [m]; rest : (A, 5) [rad] start per arm
    """
    n_pos, n_arm = len(contexts), len(arms)
    ctx_all = torch.as_tensor(np.repeat(np.asarray(contexts, float), n_arm, 0))
    arm_all = torch.as_tensor(np.tile(np.asarray(arms, float), (n_pos, 1)))
    q_all = torch.as_tensor(np.tile(np.asarray(rest, float), (n_pos, 1)))
    out: list[list[torch.Tensor]] = [[], [], [], []]
    with torch.no_grad():
        for start in range(0, len(ctx_all), chunk):
            ctx, arm = ctx_all[start:start + chunk], arm_all[start:start + chunk]
            q0 = q_all[start:start + chunk]
            rows = torch.arange(len(ctx))
            for s in subtask_indices:
                index = torch.full((len(ctx),), int(s), dtype=torch.int64)
                for k, t in enumerate((index, ctx, arm, q0)):
                    out[k].append(t)
                q, _, n_valid = planner(index, ctx, arm, q0)
                q0 = q[rows, n_valid - 1].clone()
    return tuple(torch.cat(parts) for parts in out)


# --------------------------------------------------------------------------------------------
# Freezing
# --------------------------------------------------------------------------------------------


def example_inputs(batch: int, n_subtasks: int) -> tuple[torch.Tensor, ...]:
    """Tracing inputs of the planner signature (values only steer tracing, never specialise)."""
    f64 = torch.float64
    return (
        torch.arange(batch, dtype=torch.int64) % n_subtasks,
        torch.zeros(batch, CONTEXT_WIDTH, dtype=f64),
        torch.full((batch, 2), 0.32, dtype=f64),
        torch.zeros(batch, len(JOINTS), dtype=f64),
    )


def export_program(
    safe: SafePlanner, dynamic_batch: bool, max_batch: int = 65536
) -> torch.export.ExportedProgram:
    """`torch.export` the guarded planner: dynamic batch (the .pt2) or batch 1 (AOTI)."""
    safe = safe.eval()
    if dynamic_batch:
        batch = torch.export.Dim("batch", min=1, max=max_batch)
        args = example_inputs(3, safe.n_subtasks)
        shapes = tuple({0: batch} for _ in args)
        return torch.export.export(safe, args, dynamic_shapes=shapes, strict=False)
    return torch.export.export(safe, example_inputs(1, safe.n_subtasks), strict=False)


def aoti_metadata(manifest_core: Mapping[str, Any]) -> dict[str, str]:
    """String key/value metadata embedded in the AOTI package for the C++ consumer.

    The consumer names refusal reasons, subtasks and joints from it without parsing JSON.
    """
    meta = {
        "exo_lbd.schema_version": SCHEMA_VERSION,
        "exo_lbd.joints": ",".join(JOINTS),
        "exo_lbd.subtasks": ",".join(manifest_core["subtasks"]),
        "exo_lbd.dt_s": repr(float(manifest_core["time_grid"]["dt_s"])),
    }
    for bit, (name, text) in STATUS.items():
        meta[f"exo_lbd.status.{bit}"] = f"{name}: {text}"
    return meta


def _use_stack_allocating_wrapper() -> None:
    """Make AOTInductor's CPU C++ wrapper the stack-allocating one for this process.

    Inductor picks the wrapper class once, at its first compile in a process, from
    ``aot_inductor.allow_stack_allocation``; a compile that ran earlier in the same process
    (another test, a ``torch.compile``) would silently keep the heap-allocating class.
    """
    from torch._inductor.codegen import common
    from torch._inductor.codegen.cpp_wrapper_cpu_array_ref import CppWrapperCpuArrayRef

    common.init_backend_registration()
    cpu = common.device_codegens["cpu"]
    if cpu.cpp_wrapper_codegen is not CppWrapperCpuArrayRef:
        common.device_codegens["cpu"] = dataclasses.replace(
            cpu, cpp_wrapper_codegen=CppWrapperCpuArrayRef)


def aoti_heap_buffers(package_path: Path) -> int:
    """Tensors the AOTI package's generated wrapper allocates on the heap per call.

    Counted in the wrapper source inside the package (``aoti_torch_empty_strided`` calls): with
    stack allocation only the outputs remain.
    """
    with zipfile.ZipFile(package_path) as archive:
        wrappers = [n for n in archive.namelist() if n.endswith(".wrapper.cpp")]
        if not wrappers:
            raise PlannerArtifactError(f"{package_path}: no generated wrapper source inside")
        return sum(archive.read(n).decode().count("aoti_torch_empty_strided(") for n in wrappers)


def compile_aoti(
    program: torch.export.ExportedProgram,
    package_path: Path,
    metadata: Mapping[str, str],
    compile_threads: int = 1,
) -> Path:
    """AOTInductor package of `program` at `package_path` (C++-loadable, batch as exported).

    Intermediate buffers are stack-allocated (``aot_inductor.allow_stack_allocation``): at
    batch 1 the planner's ~60 small intermediates otherwise cost a malloc and a TensorImpl each,
    half of the cycle time (`benchmarks/bench_export.py`: 121 -> 60 µs from C++). Inductor
    applies it only when the graph has no extern kernel (hence no matmul in the planner, see
    `pipeline.planner._matvec`) and the intermediates fit in 100 KiB.
    """
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", str(compile_threads))
    configs = {"compile_threads": compile_threads, "aot_inductor.metadata": dict(metadata),
               "aot_inductor.allow_stack_allocation": True}
    _use_stack_allocating_wrapper()
    out = torch._inductor.aoti_compile_and_package(
        program, package_path=str(package_path), inductor_configs=configs
    )
    return Path(out)


# --------------------------------------------------------------------------------------------
# Hashes and manifest
# --------------------------------------------------------------------------------------------


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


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


def git_revision(repo: Path) -> dict[str, Any]:
    """``git rev-parse HEAD`` and whether the work tree is dirty; "unknown" outside git."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                             text=True, check=True, timeout=20).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, check=True, timeout=20).stdout
        return {"revision": rev, "dirty": bool(dirty.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"revision": "unknown", "dirty": None}


REQUIRED_MANIFEST_KEYS = (
    "schema_version", "joints", "units", "time_grid", "subtasks", "subtask_table", "inputs",
    "outputs", "limits", "envelope", "status_codes", "files",
)


def write_artifact_files(out_dir: Path, manifest: dict[str, Any]) -> dict[str, Any]:
    """Hash the artifact files, write ``manifest.json`` and ``SHA256SUMS``; return the manifest.

    ``manifest["files"]`` must name the artifact files (relative to `out_dir`); their SHA-256 and
    sizes are filled in here. ``SHA256SUMS`` (``sha256sum -c`` format) also covers the manifest.
    """
    files = {}
    for name in manifest["files"]:
        path = out_dir / name
        files[name] = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
    manifest = {**manifest, "files": files}
    missing = [k for k in REQUIRED_MANIFEST_KEYS if k not in manifest]
    if missing:
        raise ValueError(f"manifest lacks {missing}")
    (out_dir / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    lines = [f"{info['sha256']}  {name}" for name, info in sorted(files.items())]
    lines.append(f"{sha256_file(out_dir / MANIFEST_FILE)}  {MANIFEST_FILE}")
    (out_dir / SUMS_FILE).write_text("\n".join(lines) + "\n")
    return manifest


def read_manifest(artifact_dir: Path) -> dict[str, Any]:
    """The manifest after checking its schema version and every file's SHA-256.

    Raises
    ------
    PlannerArtifactError
        Missing or malformed manifest, other schema (major) version, a missing file or a hash
        mismatch; the message names the file.
    """
    artifact_dir = Path(artifact_dir)
    path = artifact_dir / MANIFEST_FILE
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise PlannerArtifactError(f"{path}: no manifest; not a planner artifact") from exc
    except json.JSONDecodeError as exc:
        raise PlannerArtifactError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(manifest, dict):
        raise PlannerArtifactError(f"{path}: top level must be an object")
    version = str(manifest.get("schema_version"))
    if version.split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        raise PlannerArtifactError(
            f"{path}: schema_version {version!r}, this loader reads {SCHEMA_VERSION!r}")
    missing = [k for k in REQUIRED_MANIFEST_KEYS if k not in manifest]
    if missing:
        raise PlannerArtifactError(f"{path}: missing keys {missing}")
    if tuple(manifest["joints"]) != JOINTS:
        raise PlannerArtifactError(f"{path}: joints {manifest['joints']} != {list(JOINTS)}")
    files = manifest["files"]
    if not isinstance(files, dict) or PT2_FILE not in files:
        raise PlannerArtifactError(f"{path}: 'files' must list {PT2_FILE} with its sha256")
    for name, info in files.items():
        fpath = artifact_dir / name
        if not fpath.is_file():
            raise PlannerArtifactError(f"{fpath}: listed in the manifest but missing")
        actual = sha256_file(fpath)
        if actual != info.get("sha256"):
            raise PlannerArtifactError(
                f"{fpath}: SHA-256 {actual[:16]}… does not match the manifest's "
                f"{str(info.get('sha256'))[:16]}…; the file was changed after export")
    return manifest


@dataclass
class Plan:
    """One accepted plan per batch row; trajectories cut to their valid samples."""

    t: np.ndarray  # (T,) [s]
    q: np.ndarray  # (B, T, 5) [rad], NaN past n_valid
    qd: np.ndarray  # (B, T, 5) [rad/s]
    n_valid: np.ndarray  # (B,)


class FrozenPlanner:
    """A verified `data/planner/` artifact: ``plan(...)`` raises `PlannerRefusal` on refusal."""

    def __init__(self, module: Any, manifest: dict[str, Any], artifact_dir: Path) -> None:
        self.module = module
        self.manifest = manifest
        self.artifact_dir = artifact_dir
        self.subtasks: list[str] = list(manifest["subtasks"])
        self.dt = float(manifest["time_grid"]["dt_s"])

    def subtask_index(self, subtask: str | int) -> int:
        if isinstance(subtask, str):
            if subtask not in self.subtasks:
                raise KeyError(f"unknown subtask {subtask!r}; the artifact plans {self.subtasks}")
            return self.subtasks.index(subtask)
        return int(subtask)

    def __call__(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The raw graph: (q, qd, n_valid, status), no refusal handling."""
        with torch.no_grad():
            return tuple(self.module(*inputs))

    def plan(
        self,
        subtask: str | int | Sequence[str | int],
        context: Any,
        arm_lengths: Any,
        q_start: Any,
    ) -> Plan:
        """Plan one row or a batch; refuse with a named reason instead of returning bad data.

        `context` (B, <=6) [m] is zero-padded to 6; `arm_lengths` (B, 2) [m]; `q_start` (B, 5).
        """
        subs = [subtask] if isinstance(subtask, str | int) else list(subtask)
        index = torch.tensor([self.subtask_index(s) for s in subs], dtype=torch.int64)
        ctx = torch.as_tensor(np.atleast_2d(np.asarray(context, dtype=float)), dtype=torch.float64)
        ctx = torch.nn.functional.pad(ctx, (0, CONTEXT_WIDTH - ctx.shape[1]))
        arm = torch.as_tensor(np.atleast_2d(np.asarray(arm_lengths, dtype=float)))
        q0 = torch.as_tensor(np.atleast_2d(np.asarray(q_start, dtype=float)))
        q, qd, n_valid, status = self(index, ctx, arm, q0)
        status_np = status.numpy()
        if np.any(status_np != 0):
            reasons = [status_reasons(int(c)) for c in status_np]
            bad = np.flatnonzero(status_np)
            lines = [f"row {i} (subtask {subs[i]!r}): status {int(status_np[i])} = "
                     f"{', '.join(reasons[i])}" for i in bad[:10]]
            raise PlannerRefusal(
                f"{self.artifact_dir}: planner refused {len(bad)} of {len(status_np)} requests:\n  "
                + "\n  ".join(lines), status_np, reasons)
        steps = q.shape[1]
        return Plan(t=np.arange(steps) * self.dt, q=q.numpy(), qd=qd.numpy(),
                    n_valid=n_valid.numpy())


def load_planner(artifact_dir: Path | str, backend: str = "export") -> FrozenPlanner:
    """Load `data/planner/` after checking schema version and SHA-256 of every file.

    backend: "export" (``torch.export.load(planner.pt2).module()``, any batch) or "aoti"
    (``torch._inductor.aoti_load_package(planner_aoti.pt2)``, batch 1).
    """
    artifact_dir = Path(artifact_dir)
    manifest = read_manifest(artifact_dir)
    if backend == "export":
        module = torch.export.load(str(artifact_dir / PT2_FILE)).module()
    elif backend == "aoti":
        if AOTI_FILE not in manifest["files"]:
            raise PlannerArtifactError(f"{artifact_dir}: manifest lists no {AOTI_FILE}")
        module = torch._inductor.aoti_load_package(str(artifact_dir / AOTI_FILE))
    else:
        raise ValueError(f"backend must be 'export' or 'aoti', got {backend!r}")
    return FrozenPlanner(module, manifest, artifact_dir)


# --------------------------------------------------------------------------------------------
# Parity in a fresh process (plain torch, another directory)
# --------------------------------------------------------------------------------------------

# Runs with `python -S` and only torch's site-packages on sys.path: the editable install of this
# project is not importable, so the artifact is proven to load without project code.
_CHILD = r"""
import importlib.util, sys
sys.path.append(sys.argv[2])
import torch
torch.set_num_threads(1)
project = importlib.util.find_spec("pipeline") is not None
module = torch.export.load(sys.argv[1]).module()
print("ready project_importable=%d" % project, flush=True)
for line in sys.stdin:
    src, dst = line.split()
    inputs = torch.load(src)
    with torch.no_grad():
        q, qd, n_valid, status = module(*inputs)
    torch.save({"q": q, "qd": qd, "n_valid": n_valid, "status": status}, dst)
    print("done", flush=True)
"""


class FreshProcessPlanner:
    """The exported `.pt2` run in a child process: cwd elsewhere, no project on sys.path.

    Use as a context manager; ``run(inputs)`` ships tensors through files in the child's cwd.
    """

    def __init__(self, pt2_path: Path, workdir: Path | None = None) -> None:
        self.pt2_path = Path(pt2_path).resolve()
        self._tmp = tempfile.TemporaryDirectory(prefix="exo-lbd-parity-", dir=workdir)
        self.cwd = Path(self._tmp.name)
        self.project_importable: bool | None = None
        self._proc: subprocess.Popen[str] | None = None
        self._n = 0

    def __enter__(self) -> FreshProcessPlanner:
        site = str(Path(torch.__file__).resolve().parents[1])
        env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG", "TMPDIR")}
        env["OMP_NUM_THREADS"] = "1"
        # stderr goes to a file: warnings must never fill a pipe nobody reads.
        self._stderr = open(self.cwd / "stderr.txt", "w+")  # closed in __exit__
        self._proc = subprocess.Popen(
            [sys.executable, "-S", "-c", _CHILD, str(self.pt2_path), site],
            cwd=self.cwd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=self._stderr, text=True)
        first = self._proc.stdout.readline()
        if not first.startswith("ready"):
            raise PlannerArtifactError(
                f"{self.pt2_path}: fresh process failed to load it: {self._child_errors()}")
        self.project_importable = first.strip().endswith("=1")
        return self

    def run(self, inputs: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
        assert self._proc is not None, "use FreshProcessPlanner as a context manager"
        self._n += 1
        src, dst = self.cwd / f"in{self._n}.pt", self.cwd / f"out{self._n}.pt"
        torch.save(tuple(inputs), src)
        self._proc.stdin.write(f"{src} {dst}\n")
        self._proc.stdin.flush()
        if self._proc.stdout.readline().strip() != "done":
            raise PlannerArtifactError(
                f"{self.pt2_path}: fresh process failed on chunk {self._n}: "
                f"{self._child_errors()}")
        out = torch.load(dst)
        src.unlink()
        dst.unlink()
        return out

    def _child_errors(self) -> str:
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read()[-4000:]

    def __exit__(self, *exc: object) -> None:
        if self._proc is not None:
            self._proc.stdin.close()
            try:
                self._proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
            self._stderr.close()
        self._tmp.cleanup()


def chunks(inputs: Sequence[torch.Tensor], size: int) -> Iterator[tuple[torch.Tensor, ...]]:
    n = inputs[0].shape[0]
    for start in range(0, n, size):
        yield tuple(t[start:start + size] for t in inputs)


@dataclass
class ParityResult:
    max_abs_q_rad: float
    max_abs_qd_rad_s: float
    n_rows: int
    n_refused: int  # rows the artifact refused (compared on status, not on values)
    n_valid_mismatch: int
    project_importable_in_child: bool
    refusals: dict[str, int]  # rows of the artifact per refusal reason


def parity_fresh_process(
    pt2_path: Path,
    reference: nn.Module,
    inputs: Sequence[torch.Tensor],
    chunk: int = 1024,
    progress: Any = None,
) -> ParityResult:
    """Max |artifact - reference| over all rows, the artifact run in a fresh process.

    `reference` is the in-process module with the same signature (the unfrozen `SafePlanner`);
    rows either side refuses must be refused by both (status equal) and are not compared on
    values. Compared samples: those below n_valid.
    """
    worst_q = worst_qd = 0.0
    refused = mismatch = rows = 0
    reasons: dict[str, int] = {}
    batches = list(chunks(inputs, chunk))
    iterator = progress(batches, "parity") if progress else batches
    with FreshProcessPlanner(pt2_path) as child, torch.no_grad():
        for part in iterator:
            got = child.run(part)
            q, qd, n_valid, status = reference(*part)
            rows += len(status)
            refused += int((got["status"] != 0).sum())
            for code in got["status"][got["status"] != 0].tolist():
                for name in status_reasons(int(code)):
                    reasons[name] = reasons.get(name, 0) + 1
            mismatch += int((got["status"] != status).sum() + (got["n_valid"] != n_valid).sum())
            ok = (status == 0) & (got["status"] == 0)
            mask = (torch.arange(q.shape[1])[None, :] < n_valid[:, None]) & ok[:, None]
            if mask.any():
                worst_q = max(worst_q, float((got["q"] - q).abs()[mask].max()))
                worst_qd = max(worst_qd, float((got["qd"] - qd).abs()[mask].max()))
    return ParityResult(worst_q, worst_qd, rows, refused, mismatch,
                        bool(child.project_importable), reasons)
