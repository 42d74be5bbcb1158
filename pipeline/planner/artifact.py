"""The artifact format (`data/planner/`) and its checked loader.

What leaves the project is `data/planner/`: the runtime planner wrapped in
`pipeline.planner.envelope.SafePlanner` and frozen with `torch.export` (``planner.pt2``, dynamic
batch) and AOTInductor (``planner_aoti.pt2``, batch 1, for the C++ controller), plus
``manifest.json`` that says what it is and ``SHA256SUMS``. `load_planner` is the Python
consumer: it checks the schema version, every file's hash (the manifest's and SHA256SUMS') and,
for the AOTI package, that this CPU has the features the package was compiled for, before it
loads anything; `FrozenPlanner` checks every input's dtype, shape, batch, layout and device
before a call. ``docs/artifact.md`` is the integration guide.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.core.kinematics import JOINTS
from pipeline.planner.envelope import CONTEXT_WIDTH, describe_status, status_reasons
from pipeline.planner.errors import PlannerArtifactError, PlannerRefusal

SCHEMA_VERSION = "1.0"
PT2_FILE = "planner.pt2"
AOTI_FILE = "planner_aoti.pt2"
MANIFEST_FILE = "manifest.json"
SUMS_FILE = "SHA256SUMS"


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()



REQUIRED_MANIFEST_KEYS = (
    "schema_version", "joints", "units", "time_grid", "subtasks", "subtask_table", "inputs",
    "outputs", "limits", "envelope", "status_codes", "files",
)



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
    sums = read_sums(artifact_dir)
    if sums.get(MANIFEST_FILE) != sha256_file(path):
        raise PlannerArtifactError(f"{path}: SHA-256 does not match {SUMS_FILE}; the manifest "
                                   "was changed after export")
    for name, info in files.items():
        if sums.get(name) != info.get("sha256"):
            raise PlannerArtifactError(f"{artifact_dir / SUMS_FILE}: its hash of {name} "
                                       "differs from the manifest's")
        fpath = artifact_dir / name
        if not fpath.is_file():
            raise PlannerArtifactError(f"{fpath}: listed in the manifest but missing")
        actual = sha256_file(fpath)
        if actual != info.get("sha256"):
            raise PlannerArtifactError(
                f"{fpath}: SHA-256 {actual[:16]}… does not match the manifest's "
                f"{str(info.get('sha256'))[:16]}…; the file was changed after export")
    return manifest


def read_sums(artifact_dir: Path) -> dict[str, str]:
    """``SHA256SUMS`` as {file: sha256}; raises `PlannerArtifactError` if missing or malformed."""
    path = Path(artifact_dir) / SUMS_FILE
    try:
        text = path.read_text()
    except (FileNotFoundError, UnicodeDecodeError) as exc:
        raise PlannerArtifactError(f"{path}: missing or unreadable") from exc
    sums: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        digest, sep, name = line.partition("  ")
        if not sep or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise PlannerArtifactError(f"{path}:{n}: not a 'sha256  file' line")
        sums[name] = digest
    return sums


# --------------------------------------------------------------------------------------------
# CPU features
# --------------------------------------------------------------------------------------------

# torch's own cpuid-based view of the vector ISA (ATen's dispatch level), for the features
# /proc/cpuinfo can misreport (an emulator passes the host's file through).
_TORCH_CAPABILITY_RANK = {"DEFAULT": 0, "AVX2": 256, "AVX512": 512}


def cpu_flags() -> set[str]:
    """The running CPU's feature flags (Linux /proc/cpuinfo names)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError as exc:
        raise PlannerArtifactError(f"cannot read /proc/cpuinfo to check the CPU: {exc}") from exc
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    raise PlannerArtifactError("/proc/cpuinfo has no flags line; cannot check the CPU")


def missing_cpu_features(baseline: dict[str, Any], flags: set[str] | None = None,
                         capability: str | None = None) -> list[str]:
    """The features the package's `baseline` (manifest ``cpu_baseline``) needs and this CPU
    lacks; empty when it may be loaded. `flags`/`capability` default to this machine's."""
    flags = cpu_flags() if flags is None else flags
    required = [str(f) for f in baseline.get("required_features", [])]
    missing = [f for f in required if f not in flags]
    if capability is None:
        capability = torch.backends.cpu.get_cpu_capability()
    simd = int(baseline.get("simdlen") or 0)
    if _TORCH_CAPABILITY_RANK.get(capability, 0) < simd and not missing:
        missing.append(f"{simd}-bit vectors (torch reports {capability})")
    return missing


def check_cpu(manifest: dict[str, Any], artifact_dir: Path) -> None:
    """Refuse (`PlannerArtifactError`) to load an AOTI package this CPU cannot execute.

    Loading it anyway would die of SIGILL inside the loader, before any request."""
    baseline = manifest.get("cpu_baseline")
    if not isinstance(baseline, dict):
        raise PlannerArtifactError(f"{artifact_dir / MANIFEST_FILE}: no cpu_baseline; cannot "
                                   f"tell which CPUs can run {AOTI_FILE}")
    missing = missing_cpu_features(baseline)
    if missing:
        raise PlannerArtifactError(
            f"{artifact_dir / AOTI_FILE}: compiled for {baseline.get('name')}; this CPU lacks "
            f"{', '.join(missing)} (use {PT2_FILE}, or export with export.cpu_baseline set to "
            "a level this CPU has)")


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------

INPUT_NAMES = ("subtask_index", "context", "arm_lengths", "q_start", "qd_start")
_INPUT_SPECS = ((torch.int64, ()), (torch.float64, (CONTEXT_WIDTH,)),
                (torch.float64, (2,)), (torch.float64, (len(JOINTS),)),
                (torch.float64, (len(JOINTS),)))


def check_inputs(inputs: Sequence[Any], batch: int | None = None) -> tuple[torch.Tensor, ...]:
    """The five inputs after checking dtype, shape, batch, layout and device of each.

    Parameters
    ----------
    inputs : subtask_index (B,) int64, context (B, 6), arm_lengths (B, 2), q_start (B, 5),
        qd_start (B, 5) float64, all CPU tensors, row-major contiguous
    batch : the batch the module takes (1 for the AOTI package), None = any B >= 1

    Returns the same tensors, each with the canonical row-major strides (a copy only where a
    size-1 dimension carries another stride, which torch calls contiguous and the AOTI package's
    exact stride check does not).

    Raises
    ------
    PlannerArtifactError naming the input and what is wrong (never a silent conversion)
    """
    if len(inputs) != len(INPUT_NAMES):
        raise PlannerArtifactError(f"the planner takes {len(INPUT_NAMES)} inputs "
                                   f"{INPUT_NAMES}, got {len(inputs)}")
    out = []
    n_rows = None
    for name, x, (dtype, tail) in zip(INPUT_NAMES, inputs, _INPUT_SPECS, strict=True):
        if not isinstance(x, torch.Tensor):
            raise PlannerArtifactError(f"{name}: a torch.Tensor is needed, got {type(x).__name__}")
        if x.dtype != dtype:
            raise PlannerArtifactError(f"{name}: dtype {x.dtype}, the planner takes {dtype}")
        if x.device.type != "cpu":
            raise PlannerArtifactError(f"{name}: on {x.device}, the planner runs on the CPU")
        if x.dim() != 1 + len(tail) or tuple(x.shape[1:]) != tail:
            raise PlannerArtifactError(f"{name}: shape {tuple(x.shape)}, expected (B, "
                                       f"{', '.join(map(str, tail))})".replace(", )", ")"))
        if n_rows is None:
            n_rows = x.shape[0]
        if x.shape[0] != n_rows:
            raise PlannerArtifactError(f"{name}: batch {x.shape[0]} but subtask_index has "
                                       f"{n_rows} rows")
        if not x.is_contiguous():
            raise PlannerArtifactError(f"{name}: not contiguous (strides {x.stride()}); pass "
                                       "x.contiguous()")
        canonical = torch.empty(x.shape, dtype=dtype).stride()
        out.append(x if x.stride() == canonical else x.clone(memory_format=torch.contiguous_format))
    if not n_rows:
        raise PlannerArtifactError("batch 0: nothing to plan (B >= 1)")
    if batch is not None and n_rows != batch:
        raise PlannerArtifactError(f"batch {n_rows}: this module takes batch {batch} "
                                   "(FrozenPlanner.plan plans row by row)")
    return tuple(out)


def example_request(inputs: Sequence[torch.Tensor], row: int = 0) -> dict[str, Any]:
    """Row `row` of planner inputs as the manifest's ``example_request`` (plain JSON lists):
    an accepted request a consumer can plan as a smoke test (``exo_plan DIR --example``)."""
    index, ctx, arm, q0, qd0 = (t[row] for t in inputs)
    return {"subtask_index": int(index), "context": ctx.tolist(), "arm_lengths": arm.tolist(),
            "q_start": q0.tolist(), "qd_start": qd0.tolist()}


@contextlib.contextmanager
def private_tmpdir() -> Iterator[Path]:
    """TMPDIR pointed at a fresh directory for the block, removed afterwards, even on error.

    The AOTI loader extracts its package into ``$TMPDIR/aotinductor_*`` and removes that only
    in its destructor, so a process that dies later leaves ~the package's size behind. The
    loaded library stays mapped after its files are unlinked (Linux), so the extraction can go
    as soon as the loader is built."""
    old = os.environ.get("TMPDIR")
    path = Path(tempfile.mkdtemp(prefix="exo-lbd-aoti-"))
    os.environ["TMPDIR"] = str(path)
    try:
        yield path
    finally:
        if old is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old
        shutil.rmtree(path, ignore_errors=True)


@dataclass
class Plan:
    """One accepted plan per batch row; trajectories cut to their valid samples."""

    t: np.ndarray  # (T,) [s]
    q: np.ndarray  # (B, T, 5) [rad], NaN past n_valid
    qd: np.ndarray  # (B, T, 5) [rad/s]
    n_valid: np.ndarray  # (B,)


class FrozenPlanner:
    """A verified `data/planner/` artifact: ``plan(...)`` raises `PlannerRefusal` on refusal."""

    def __init__(self, module: Any, manifest: dict[str, Any], artifact_dir: Path,
                 batch: int | None = None) -> None:
        self.module = module
        self.manifest = manifest
        self.artifact_dir = artifact_dir
        self.batch = batch  # 1 for the AOTI package, None for the dynamic-batch .pt2
        self.subtasks: list[str] = list(manifest["subtasks"])
        self.dt = float(manifest["time_grid"]["dt_s"])

    def subtask_index(self, subtask: str | int) -> int:
        if isinstance(subtask, str):
            if subtask not in self.subtasks:
                raise KeyError(f"unknown subtask {subtask!r}; the artifact plans {self.subtasks}")
            return self.subtasks.index(subtask)
        return int(subtask)

    def __call__(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The raw graph: (q, qd, n_valid, status), no refusal handling; every input checked
        first (`check_inputs`: a wrong dtype, shape, batch, layout or device raises)."""
        inputs = check_inputs(inputs, self.batch)
        with torch.no_grad():
            # The AOTI runtime reuses its output buffers on the next call: without a copy, a
            # kept plan (or its status) would change when the next request is planned.
            return tuple(t.clone() for t in self.module(*inputs))

    def plan(
        self,
        subtask: str | int | Sequence[str | int],
        context: Any,
        arm_lengths: Any,
        q_start: Any,
        qd_start: Any = None,
    ) -> Plan:
        """Plan one row or a batch; refuse with a named reason instead of returning bad data.

        `context` (B, <=6) [m] is zero-padded to 6; `arm_lengths` (B, 2) [m]; `q_start` (B, 5)
        [rad]; `qd_start` (B, 5) [rad/s], None = at rest. The AOTI package is planned row by row.
        """
        subs = [subtask] if isinstance(subtask, str | int) else list(subtask)
        index = torch.tensor([self.subtask_index(s) for s in subs], dtype=torch.int64)
        ctx = torch.as_tensor(np.atleast_2d(np.asarray(context, dtype=float)), dtype=torch.float64)
        ctx = torch.nn.functional.pad(ctx, (0, CONTEXT_WIDTH - ctx.shape[1]))
        arm = torch.as_tensor(np.atleast_2d(np.asarray(arm_lengths, dtype=float)))
        q0 = torch.as_tensor(np.atleast_2d(np.asarray(q_start, dtype=float)))
        qd0 = (torch.zeros_like(q0) if qd_start is None
               else torch.as_tensor(np.atleast_2d(np.asarray(qd_start, dtype=float))))
        inputs = [t.contiguous() for t in (index, ctx, arm, q0, qd0)]
        if self.batch is None:
            q, qd, n_valid, status = self(*inputs)
        else:
            rows = [self(*(t[b:b + 1] for t in inputs)) for b in range(len(index))]
            q, qd, n_valid, status = (torch.cat(parts) for parts in zip(*rows, strict=True))
        status_np = status.numpy()
        if np.any(status_np != 0):
            reasons = [status_reasons(int(c)) for c in status_np]
            bad = np.flatnonzero(status_np)
            lines = [f"row {i} (subtask {subs[i]!r}): status {int(status_np[i])} = "
                     f"{describe_status(int(status_np[i]))}" for i in bad[:10]]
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
        return FrozenPlanner(module, manifest, artifact_dir)
    if backend == "aoti":
        if AOTI_FILE not in manifest["files"]:
            raise PlannerArtifactError(f"{artifact_dir}: manifest lists no {AOTI_FILE}")
        check_cpu(manifest, artifact_dir)
        with private_tmpdir():
            module = torch._inductor.aoti_load_package(str(artifact_dir / AOTI_FILE))
        return FrozenPlanner(module, manifest, artifact_dir, batch=1)
    raise ValueError(f"backend must be 'export' or 'aoti', got {backend!r}")
