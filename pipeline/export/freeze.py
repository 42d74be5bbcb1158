"""Freezing the planner: `torch.export` and AOTInductor, the manifest, and the parity check.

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

from pipeline.core.kinematics import JOINTS
from pipeline.planner.artifact import (
    MANIFEST_FILE,
    REQUIRED_MANIFEST_KEYS,
    SCHEMA_VERSION,
    SUMS_FILE,
    sha256_file,
)
from pipeline.planner.envelope import CONTEXT_WIDTH, STATUS, SafePlanner, status_reasons
from pipeline.planner.errors import PlannerArtifactError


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
    the controller chains them, at rest (qd_start = 0, as `evaluate` chains them). Returns the
    planner inputs of every step, rows grouped by chunk then subtask: index (R,), context (R, 6),
    arm_lengths (R, 2), q_start (R, 5), qd_start (R, 5).

    Parameters
    ----------
    contexts : (P, 6) [m] zero-padded; arms : (A, 2) [m]; rest : (A, 5) [rad] start per arm
    """
    n_pos, n_arm = len(contexts), len(arms)
    ctx_all = torch.as_tensor(np.repeat(np.asarray(contexts, float), n_arm, 0))
    arm_all = torch.as_tensor(np.tile(np.asarray(arms, float), (n_pos, 1)))
    q_all = torch.as_tensor(np.tile(np.asarray(rest, float), (n_pos, 1)))
    out: list[list[torch.Tensor]] = [[], [], [], [], []]
    with torch.no_grad():
        for start in range(0, len(ctx_all), chunk):
            ctx, arm = ctx_all[start:start + chunk], arm_all[start:start + chunk]
            q0 = q_all[start:start + chunk]
            qd0 = torch.zeros_like(q0)
            rows = torch.arange(len(ctx))
            for s in subtask_indices:
                index = torch.full((len(ctx),), int(s), dtype=torch.int64)
                for k, t in enumerate((index, ctx, arm, q0, qd0)):
                    out[k].append(t)
                q, _, n_valid = planner(index, ctx, arm, q0, qd0)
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
    baseline = manifest_core["cpu_baseline"]
    meta = {
        "exo_lbd.schema_version": SCHEMA_VERSION,
        "exo_lbd.joints": ",".join(JOINTS),
        "exo_lbd.subtasks": ",".join(manifest_core["subtasks"]),
        "exo_lbd.dt_s": repr(float(manifest_core["time_grid"]["dt_s"])),
        "exo_lbd.t_max_steps": str(int(manifest_core["time_grid"]["t_max_steps"])),
        "exo_lbd.cpu_baseline": baseline["name"],
        "exo_lbd.cpu_features": ",".join(baseline["required_features"]),
        "exo_lbd.status_layout": "reasons=bits0-15;joint=bits16-19(15=none);"
                                 "sample=bits20-51(minus1,0=none)",
    }
    for bit, (name, text) in STATUS.items():
        meta[f"exo_lbd.status.{bit}"] = f"{name}: {text}"
    return meta


# --------------------------------------------------------------------------------------------
# CPU baseline of the compiled package
# --------------------------------------------------------------------------------------------

# x86-64 micro-architecture levels (the psABI's, as gcc's -march=x86-64-vN): the CPU flags (as
# /proc/cpuinfo and cpuid name them) each level adds, and inductor's vector width for it.
_X86_LEVELS: dict[str, tuple[tuple[str, ...], int]] = {
    "x86-64": (("cmov", "cx8", "fpu", "fxsr", "mmx", "sse", "sse2"), 0),
    "x86-64-v2": (("cx16", "lahf_lm", "popcnt", "sse4_1", "sse4_2", "ssse3"), 0),
    "x86-64-v3": (("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"), 256),
    "x86-64-v4": (("avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"), 512),
}
CPU_BASELINES = (*_X86_LEVELS, "native")


def cpu_baseline(name: str) -> dict[str, Any]:
    """What a package compiled for `name` needs: gcc ``-march``, inductor's SIMD width, and the
    CPU features (cumulative over the x86-64 levels) the loaders check before loading it.

    ``native`` is the build machine itself: its flags of every level become the requirement.
    """
    if name == "native":
        flags = host_cpu_flags()
        required = [f for feats, _ in _X86_LEVELS.values() for f in feats if f in flags]
        simd = 512 if "avx512f" in flags else 256 if "avx2" in flags else 0
        return {"name": name, "march": "native", "simdlen": simd, "required_features": required}
    if name not in _X86_LEVELS:
        raise ValueError(f"cpu baseline must be one of {CPU_BASELINES}, got {name!r}")
    required: list[str] = []
    for level, (feats, simd) in _X86_LEVELS.items():
        required += feats
        if level == name:
            return {"name": name, "march": name, "simdlen": simd,
                    "required_features": required}
    raise AssertionError("unreachable")


def host_cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The CPU flags of this machine (the first ``flags`` line of /proc/cpuinfo)."""
    for line in cpuinfo.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    raise PlannerArtifactError(f"{cpuinfo}: no flags line; cannot tell this CPU's features")


_INPUT_CHECK_ENV = "env_var_value != nullptr && env_var_value[0] != '0'"


def _checked_wrapper_class() -> type:
    """The stack-allocating CPU wrapper with its input checks always on.

    AOTInductor generates a check of every input's dtype, sizes, strides and device before the
    kernels run, but runs it only when ``AOTI_RUNTIME_CHECK_INPUTS`` is set in the consumer's
    environment; here the generated condition is ``true``, so the package refuses a wrong input
    (a ``std::runtime_error`` naming the input and what differs) whoever loads it.
    """
    from torch._inductor.codegen.cpp_wrapper_cpu_array_ref import CppWrapperCpuArrayRef

    class CheckedCppWrapperCpuArrayRef(CppWrapperCpuArrayRef):
        @staticmethod
        def create(is_subgraph, subgraph_name, parent_wrapper, partition_signatures=None):
            return CheckedCppWrapperCpuArrayRef()

        def generate_input_output_runtime_checks(self) -> None:
            super().generate_input_output_runtime_checks()
            replaced = 0
            for buf in (self.prefix, getattr(self.prefix, "aot", None)):
                lines = getattr(buf, "_lines", None)
                if lines is None:
                    continue
                for i, line in enumerate(lines):
                    if isinstance(line, str) and _INPUT_CHECK_ENV in line:
                        lines[i] = line.replace(_INPUT_CHECK_ENV, "true")
                        replaced += 1
            if not replaced:
                raise PlannerArtifactError(
                    "this torch's AOTInductor input checks look different: cannot switch them "
                    "on in the package (pipeline.export.freeze._checked_wrapper_class)")

    return CheckedCppWrapperCpuArrayRef


_CHECKED_WRAPPER: list[type] = []


def _use_stack_allocating_wrapper() -> None:
    """Make AOTInductor's CPU C++ wrapper the stack-allocating one, with its input checks always
    on (`_checked_wrapper_class`), for this process.

    Inductor picks the wrapper class once, at its first compile in a process, from
    ``aot_inductor.allow_stack_allocation``; a compile that ran earlier in the same process
    (another test, a ``torch.compile``) would silently keep the heap-allocating class.
    """
    from torch._inductor.codegen import common

    if not _CHECKED_WRAPPER:
        _CHECKED_WRAPPER.append(_checked_wrapper_class())
    common.init_backend_registration()
    cpu = common.device_codegens["cpu"]
    if cpu.cpp_wrapper_codegen is not _CHECKED_WRAPPER[0]:
        common.device_codegens["cpu"] = dataclasses.replace(
            cpu, cpp_wrapper_codegen=_CHECKED_WRAPPER[0])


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
    baseline: Mapping[str, Any] | None = None,
) -> Path:
    """AOTInductor package of `program` at `package_path` (C++-loadable, batch as exported).

    Intermediate buffers are stack-allocated (``aot_inductor.allow_stack_allocation``): at
    batch 1 the planner's ~60 small intermediates otherwise cost a malloc and a TensorImpl each,
    half of the cycle time (`benchmarks/bench_export.py`: 121 -> 60 µs from C++). Inductor
    applies it only when the graph has no extern kernel (hence no matmul in the planner, see
    `pipeline.planner.runtime._matvec`) and the intermediates fit in 100 KiB.

    `baseline` (`cpu_baseline`, default x86-64-v3) sets gcc's ``-march`` and inductor's SIMD width,
    so the package runs on every CPU of that level, not only on the build machine's; the
    generated input checks are always on (`_checked_wrapper_class`).
    """
    baseline = dict(baseline or cpu_baseline("x86-64-v3"))
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", str(compile_threads))
    configs = {"compile_threads": compile_threads, "aot_inductor.metadata": dict(metadata),
               "aot_inductor.allow_stack_allocation": True}
    if baseline["name"] != "native":
        configs["cpp.march"] = baseline["march"]
        configs["cpp.simdlen"] = int(baseline["simdlen"])
    _use_stack_allocating_wrapper()
    out = torch._inductor.aoti_compile_and_package(
        program, package_path=str(package_path), inductor_configs=configs
    )
    return Path(out)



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



def deflate_archive(path: Path) -> Path:
    """Rewrite the zip archive at `path` with every entry deflate-compressed, in place.

    ``torch.export.save`` and AOTInductor store their entries uncompressed. The rollout maps
    (exact zeros before a kernel's response starts, smooth after), the graph's JSON and the
    compiled library shrink by a third (68.6 -> ~46 MB on the default world). Entry names,
    order, bytes and permissions are kept; ``torch.export.load``, ``aoti_load_package`` and the
    C++ ``AOTIModelPackageLoader`` read deflated entries (tests load the stage's archives with
    each). Written to a sibling and renamed, so a failure leaves the original whole.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".deflate-tmp")
    try:
        with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED,
                                                           compresslevel=6) as dst:
            for info in src.infolist():
                entry = zipfile.ZipInfo(info.filename, info.date_time)
                entry.compress_type = zipfile.ZIP_DEFLATED
                entry.external_attr = info.external_attr
                dst.writestr(entry, src.read(info.filename))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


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




# --------------------------------------------------------------------------------------------
# Parity in a fresh process (plain torch, another directory)
# --------------------------------------------------------------------------------------------

# Runs with `python -S` and only torch's site-packages on sys.path: the editable install of this
# project is not importable, so the artifact is proven to load without project code. It loads the
# `.pt2` program and, when given, the AOTInductor package (compiled C++, batch 1), and answers
# each request file with the outputs of the programs it names: "pt2" runs the exported program
# on the whole batch, "aoti" runs the compiled package on it row by row (its batch is 1).
_CHILD = r"""
import importlib.util, sys
sys.path.append(sys.argv[1])
import torch
torch.set_num_threads(1)
project = importlib.util.find_spec("pipeline") is not None
module = torch.export.load(sys.argv[2]).module()
aoti = torch._inductor.aoti_load_package(sys.argv[3]) if sys.argv[3] != "-" else None
print("ready project_importable=%d aoti=%d" % (project, aoti is not None), flush=True)

def run_aoti(inputs):
    # Copied at once: the package reuses the storage of its small outputs (n_valid, status)
    # from one call to the next.
    rows = [tuple(o.clone() for o in aoti(*(t[i:i + 1] for t in inputs)))
            for i in range(inputs[0].shape[0])]
    return tuple(torch.cat([r[k] for r in rows]) for k in range(4))

for line in sys.stdin:
    src, dst, names = line.split()
    inputs = torch.load(src, weights_only=True)
    out = {}
    with torch.no_grad():
        for name in names.split(","):
            q, qd, n_valid, status = run_aoti(inputs) if name == "aoti" else module(*inputs)
            out[name] = {"q": q, "qd": qd, "n_valid": n_valid, "status": status}
    torch.save(out, dst)
    print("done", flush=True)
"""

PROGRAMS = ("pt2", "aoti")


def maps_parity(
    artifact_module: nn.Module,
    float64_module: nn.Module,
    inputs: Sequence[torch.Tensor],
    chunk: int = 128,
) -> dict[str, Any]:
    """The artifact's planner (maps stored as `export.maps_dtype`) against the float64 one.

    Values are compared on the samples below n_valid of rows both accept; rows whose status
    differs (a check sitting within rounding of its limit) are counted, not compared.
    """
    result = MapsParity()
    with torch.no_grad():
        for part in chunks(inputs, chunk):
            result.add(artifact_module(*part), float64_module(*part))
    return result.as_dict()


@dataclass
class MapsParity:
    """`maps_parity` folded in batch by batch (`add`), so the parity pass can compute it on the
    same requests as it goes; `as_dict` is `maps_parity`'s result."""

    max_abs_q_rad: float = 0.0
    max_abs_qd_rad_s: float = 0.0
    n_compared: int = 0
    n_status_differ: int = 0

    def add(self, got: Sequence[torch.Tensor], ref64: Sequence[torch.Tensor]) -> None:
        """The artifact planner's outputs `got` against the float64 planner's `ref64` (q, qd,
        n_valid, status) on the same requests."""
        q, qd, n_valid, status = got
        q64, qd64, _, status64 = ref64
        self.n_status_differ += int((status != status64).sum())
        ok = (status == 0) & (status64 == 0)
        mask = (torch.arange(q.shape[1])[None, :] < n_valid[:, None]) & ok[:, None]
        self.n_compared += int(ok.sum())
        if mask.any():
            self.max_abs_q_rad = max(self.max_abs_q_rad, float((q - q64).abs()[mask].max()))
            self.max_abs_qd_rad_s = max(self.max_abs_qd_rad_s,
                                        float((qd - qd64).abs()[mask].max()))

    def merge(self, other: MapsParity) -> None:
        self.max_abs_q_rad = max(self.max_abs_q_rad, other.max_abs_q_rad)
        self.max_abs_qd_rad_s = max(self.max_abs_qd_rad_s, other.max_abs_qd_rad_s)
        self.n_compared += other.n_compared
        self.n_status_differ += other.n_status_differ

    def as_dict(self) -> dict[str, Any]:
        return {"max_abs_q_rad": self.max_abs_q_rad, "max_abs_qd_rad_s": self.max_abs_qd_rad_s,
                "n_compared": self.n_compared, "n_status_differ": self.n_status_differ}


class FreshProcessPlanner:
    """The frozen artifact run in a child process: cwd elsewhere, no project on sys.path.

    Loads the `.pt2` program and, if `aoti_path` is given, the AOTInductor package. Use as a
    context manager. ``submit(inputs, programs)`` ships a batch of requests through a file in the
    child's cwd and returns at once (the child works while the caller does); ``result()`` waits
    for the oldest submitted batch: ``{program: {"q", "qd", "n_valid", "status"}}``. ``run`` is
    submit + result, of the `.pt2` program only (returns its outputs).
    """

    def __init__(self, pt2_path: Path, workdir: Path | None = None,
                 aoti_path: Path | None = None) -> None:
        self.pt2_path = Path(pt2_path).resolve()
        self.aoti_path = None if aoti_path is None else Path(aoti_path).resolve()
        self._tmp = tempfile.TemporaryDirectory(prefix="exo-lbd-parity-", dir=workdir)
        self.cwd = Path(self._tmp.name)
        self.project_importable: bool | None = None
        self._proc: subprocess.Popen[str] | None = None
        self._n = 0
        self._pending: list[tuple[int, Path, Path]] = []

    def __enter__(self) -> FreshProcessPlanner:
        site = str(Path(torch.__file__).resolve().parents[1])
        env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG", "TMPDIR")}
        env["OMP_NUM_THREADS"] = "1"
        # stderr goes to a file: warnings must never fill a pipe nobody reads.
        self._stderr = open(self.cwd / "stderr.txt", "w+")  # closed in __exit__
        aoti = "-" if self.aoti_path is None else str(self.aoti_path)
        self._proc = subprocess.Popen(
            [sys.executable, "-S", "-c", _CHILD, site, str(self.pt2_path), aoti],
            cwd=self.cwd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=self._stderr, text=True)
        first = self._proc.stdout.readline()
        if not first.startswith("ready"):
            raise PlannerArtifactError(
                f"{self.pt2_path}: fresh process failed to load it: {self._child_errors()}")
        self.project_importable = "project_importable=1" in first
        return self

    def submit(self, inputs: Sequence[torch.Tensor], programs: Sequence[str] = ("pt2",)) -> None:
        assert self._proc is not None, "use FreshProcessPlanner as a context manager"
        unknown = [p for p in programs if p not in PROGRAMS]
        if unknown or not programs:
            raise ValueError(f"programs must be a non-empty subset of {PROGRAMS}, got {programs}")
        if "aoti" in programs and self.aoti_path is None:
            raise ValueError("no AOTI package was given to this FreshProcessPlanner")
        self._n += 1
        src, dst = self.cwd / f"in{self._n}.pt", self.cwd / f"out{self._n}.pt"
        torch.save(tuple(inputs), src)
        self._proc.stdin.write(f"{src} {dst} {','.join(programs)}\n")
        self._proc.stdin.flush()
        self._pending.append((self._n, src, dst))

    def result(self) -> dict[str, dict[str, torch.Tensor]]:
        assert self._proc is not None and self._pending, "nothing submitted"
        n, src, dst = self._pending.pop(0)
        if self._proc.stdout.readline().strip() != "done":
            raise PlannerArtifactError(
                f"{self.pt2_path}: fresh process failed on chunk {n}: {self._child_errors()}")
        out = torch.load(dst, weights_only=True)
        src.unlink()
        dst.unlink()
        return out

    def run(self, inputs: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
        self.submit(inputs, ("pt2",))
        return self.result()["pt2"]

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

    @classmethod
    def empty(cls) -> ParityResult:
        return cls(0.0, 0.0, 0, 0, 0, False, {})

    def add(self, got: Mapping[str, torch.Tensor], ref: Sequence[torch.Tensor]) -> None:
        """Fold one batch in: the artifact's outputs `got` against the reference (q, qd, n_valid,
        status). Rows either side refuses must be refused by both (status equal) and are not
        compared on values; compared samples: those below n_valid."""
        q, qd, n_valid, status = ref
        self.n_rows += len(status)
        self.n_refused += int((got["status"] != 0).sum())
        for code in got["status"][got["status"] != 0].tolist():
            for name in status_reasons(int(code)):
                self.refusals[name] = self.refusals.get(name, 0) + 1
        self.n_valid_mismatch += int((got["status"] != status).sum()
                                     + (got["n_valid"] != n_valid).sum())
        ok = (status == 0) & (got["status"] == 0)
        mask = (torch.arange(q.shape[1])[None, :] < n_valid[:, None]) & ok[:, None]
        if mask.any():
            self.max_abs_q_rad = max(self.max_abs_q_rad,
                                     float((got["q"] - q).abs()[mask].max()))
            self.max_abs_qd_rad_s = max(self.max_abs_qd_rad_s,
                                        float((got["qd"] - qd).abs()[mask].max()))

    def merge(self, other: ParityResult) -> None:
        self.max_abs_q_rad = max(self.max_abs_q_rad, other.max_abs_q_rad)
        self.max_abs_qd_rad_s = max(self.max_abs_qd_rad_s, other.max_abs_qd_rad_s)
        self.n_rows += other.n_rows
        self.n_refused += other.n_refused
        self.n_valid_mismatch += other.n_valid_mismatch
        self.project_importable_in_child |= other.project_importable_in_child
        for name, n in other.refusals.items():
            self.refusals[name] = self.refusals.get(name, 0) + n


def parity_fresh_process(
    pt2_path: Path,
    reference: nn.Module,
    inputs: Sequence[torch.Tensor],
    chunk: int = 1024,
    progress: Any = None,
) -> ParityResult:
    """Max |artifact - reference| over all rows, the `.pt2` run in a fresh process.

    `reference` is the in-process module with the same signature (the unfrozen `SafePlanner`);
    rows either side refuses must be refused by both (status equal) and are not compared on
    values. Compared samples: those below n_valid. The child computes a batch while this process
    computes the reference of the same batch.
    """
    result = ParityResult.empty()
    batches = list(chunks(inputs, chunk))
    iterator = progress(batches, "parity") if progress else batches
    with FreshProcessPlanner(pt2_path) as child, torch.no_grad():
        for part in iterator:
            child.submit(part, ("pt2",))
            ref = reference(*part)
            result.add(child.result()["pt2"], ref)
        result.project_importable_in_child = bool(child.project_importable)
    return result


@dataclass(frozen=True)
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
    """The (position, arm) pairs of one task as `chained_requests` orders them, cut in chunks."""
    n_arm = len(arms)
    ctx_all = np.repeat(np.asarray(contexts, float), n_arm, 0)
    arm_all = np.tile(np.asarray(arms, float), (len(contexts), 1))
    q_all = np.tile(np.asarray(rest, float), (len(contexts), 1))
    return [ChainedBatch(tuple(int(s) for s in subtask_indices), ctx_all[a:a + chunk],
                         arm_all[a:a + chunk], q_all[a:a + chunk])
            for a in range(0, len(ctx_all), chunk)]


@dataclass
class ChainedParity:
    """Parity over chained requests: `artifact` (the program checked on every request) and,
    when the AOTI package is the one checked on all, `pt2` on the sampled batches."""

    artifact: str
    result: ParityResult
    pt2: ParityResult | None
    seconds: float
    maps: MapsParity | None = None  # `safe` against `float64` on every request, when given


def chained_parity(
    safe: nn.Module,
    batches: Sequence[ChainedBatch],
    pt2_path: Path,
    aoti_path: Path | None = None,
    jobs: int = 1,
    pt2_sample_every: int = 1,
    progress: Any = None,
    float64: nn.Module | None = None,
) -> ChainedParity:
    """The frozen artifact against the in-process `safe` planner on chained requests, in fresh
    processes that cannot import this project.

    Every batch is planned subtask by subtask as the controller chains them: each subtask starts
    where the unguarded planner's previous plan ends (`chained_requests`), and the reference
    (`safe` on those requests) is computed once, in this process, while a child computes the
    artifact's answer to the same requests. With `aoti_path` the compiled AOTInductor package
    (the controller's program) answers every request and the `.pt2` program every
    `pt2_sample_every`-th batch as well; without, the `.pt2` answers every request. `jobs`
    threads each own a child (the eager reference spends its time in torch kernels, which drop
    the GIL). With `float64` (the same planner with float64 maps, behind the same envelope),
    `safe` is also compared with it on every request (`MapsParity`, as `maps_parity`).
    """
    import queue
    import threading
    import time

    started = time.perf_counter()
    programs_all = ("aoti",) if aoti_path is not None else ("pt2",)
    todo: queue.Queue[tuple[int, ChainedBatch]] = queue.Queue()
    for k, batch in enumerate(batches):
        todo.put((k, batch))
    done: queue.Queue[Any] = queue.Queue()

    def worker() -> None:
        main, sampled, maps = ParityResult.empty(), ParityResult.empty(), MapsParity()
        try:
            with FreshProcessPlanner(pt2_path, aoti_path=aoti_path) as child, torch.no_grad():
                main.project_importable_in_child = sampled.project_importable_in_child = bool(
                    child.project_importable)
                while True:
                    try:
                        k, batch = todo.get_nowait()
                    except queue.Empty:
                        break
                    programs = programs_all
                    if aoti_path is not None and k % pt2_sample_every == 0:
                        programs = ("aoti", "pt2")
                    _chained_batch(safe, batch, child, programs, main, sampled, float64, maps)
                    done.put(1)
            done.put((main, sampled, maps))
        except BaseException as exc:  # reported by the caller
            done.put(exc)

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(max(1, jobs))]
    for t in threads:
        t.start()
    ticks = (done.get() for _ in range(len(batches) + len(threads)))
    finals: list[Any] = []
    iterator = progress(ticks, "parity", len(batches) + len(threads)) if progress else ticks
    for item in iterator:
        if isinstance(item, BaseException):
            for t in threads:
                t.join()
            raise item
        if item != 1:
            finals.append(item)
    for t in threads:
        t.join()
    result, pt2, maps = ParityResult.empty(), ParityResult.empty(), MapsParity()
    for main, sampled, part in finals:
        result.merge(main)
        pt2.merge(sampled)
        maps.merge(part)
    name = Path(pt2_path if aoti_path is None else aoti_path).name
    return ChainedParity(name, result, None if aoti_path is None else pt2,
                         time.perf_counter() - started, None if float64 is None else maps)


def chained_reference(
    safe: nn.Module, batch: ChainedBatch
) -> Iterator[tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]]:
    """``(request, reference)`` of each subtask of `batch`, in order: the requests
    `chained_requests` builds (each subtask starts where the unguarded planner's previous plan
    ends) and `safe`'s answer to them (q, qd, n_valid, status), computed once for both."""
    planner = safe.planner
    ctx = torch.as_tensor(batch.contexts)
    arm = torch.as_tensor(batch.arms)
    q0 = torch.as_tensor(batch.starts)
    qd0 = torch.zeros_like(q0)  # chained at rest, as `chained_requests` and `evaluate` chain
    rows = torch.arange(len(ctx))
    for s in batch.subtask_indices:
        index = torch.full((len(ctx),), int(s), dtype=torch.int64)
        request = (index, ctx, arm, q0, qd0)
        ref = safe(*request)
        # Rows the envelope passes carry the planner's plan in the reference (the guard only
        # masks refused rows); the refused ones are planned again, unguarded, for their end.
        q, n_valid, status = ref[0], ref[2], ref[3]
        nxt = q[rows, (n_valid - 1).clamp(min=0)].clone()
        refused = status != 0
        if refused.any():
            sel = torch.nonzero(refused).flatten()
            q_raw, _, n_raw = planner(*(t[sel] for t in request))
            nxt[sel] = q_raw[torch.arange(len(sel)), n_raw - 1]
        yield request, ref
        q0 = nxt


def _chained_batch(
    safe: nn.Module, batch: ChainedBatch, child: FreshProcessPlanner,
    programs: Sequence[str], main: ParityResult, sampled: ParityResult,
    float64: nn.Module | None = None, maps: MapsParity | None = None,
) -> None:
    """One batch through its task's subtasks: each request goes to the child as soon as it is
    known, so the child answers while this thread computes the next reference (and, with
    `float64`, the float64 planner's answer, folded into `maps`)."""
    in_flight = []
    for request, ref in chained_reference(safe, batch):
        child.submit(request, programs)
        in_flight.append(ref)
        if float64 is not None and maps is not None:
            maps.add(ref, float64(*request))
    for ref in in_flight:
        got = child.result()
        main.add(got[programs[0]], ref)
        if "pt2" in got and programs[0] != "pt2":
            sampled.add(got["pt2"], ref)
