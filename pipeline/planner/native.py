"""The Python binding of the C++ planner runtime (``controller/``), over its C ABI by ctypes.

Python consumers run the very code the controller runs: `NativePlanner` opens a description
with the runtime's own verification (SHA256SUMS, hashes, schema, arrays) and plans batches with
``exo_plan_batch``. The shared library is built from ``controller/`` with CMake on first use,
into ``build/native/<hash of the sources>/`` (a source change builds a new one; concurrent
builders wait on a lock), or taken from ``$EXO_PLANNER_LIB`` when that names a built
``libexo_planner.so``. ``$EXO_PLANNER_BUILD_DIR`` moves the ``build/native`` cache elsewhere:
copies of the repository with the same sources then share one build (the tests do).
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from pipeline.planner.errors import PlannerArtifactError
from pipeline.planner.outputs import PlanOutputs

REPO = Path(__file__).resolve().parents[2]
CONTROLLER = REPO / "controller"
ABI_VERSION = 1
LIB_ENV = "EXO_PLANNER_LIB"
BUILD_DIR_ENV = "EXO_PLANNER_BUILD_DIR"
# exo::Status codes (controller/include/exo_planner.h).
STATUS_NAMES = {0: "ok", 1: "runtime_error", 2: "usage", 3: "refused", 4: "bad_input",
                5: "integrity", 7: "not_open"}


def source_hash(root: Path = CONTROLLER) -> str:
    """SHA-256 (12 hex digits) over the runtime's sources and build file."""
    digest = hashlib.sha256()
    files = sorted(p for p in root.rglob("*") if p.is_file()
                   and p.suffix in (".h", ".cpp", ".txt") and "build" not in p.parts)
    for path in files:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def build_library(build_root: Path | None = None, sanitize: bool = False) -> Path:
    """``libexo_planner.so`` built from ``controller/`` (cached by source hash)."""
    build_root = Path(build_root or os.environ.get(BUILD_DIR_ENV) or REPO / "build" / "native")
    tag = source_hash() + ("-san" if sanitize else "")
    out = build_root / tag
    lib = out / "libexo_planner.so"
    if lib.exists():
        return lib
    build_root.mkdir(parents=True, exist_ok=True)
    with open(build_root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if lib.exists():
            return lib
        if shutil.which("cmake") is None:
            raise PlannerArtifactError("building the planner runtime needs cmake and a C++17 "
                                       "compiler (Debian: cmake g++ nlohmann-json3-dev)")
        work = Path(tempfile.mkdtemp(prefix=f"{tag}.", dir=build_root))
        try:
            flags = ["-DCMAKE_BUILD_TYPE=Release", f"-DEXO_SANITIZE={'ON' if sanitize else 'OFF'}"]
            for cmd in (["cmake", "-S", str(CONTROLLER), "-B", str(work), *flags],
                        ["cmake", "--build", str(work), "--target", "exo_planner_shared", "-j2"]):
                done = subprocess.run(cmd, capture_output=True, text=True)
                if done.returncode != 0:
                    raise PlannerArtifactError(f"building the planner runtime failed: "
                                               f"{' '.join(cmd)}\n{done.stdout[-2000:]}"
                                               f"{done.stderr[-2000:]}")
            out.mkdir(exist_ok=True)
            os.replace(work / "libexo_planner.so", lib)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    return lib


_LIB: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """The loaded runtime with its C signatures declared (built on first use)."""
    global _LIB
    if _LIB is not None:
        return _LIB
    path = os.environ.get(LIB_ENV) or str(build_library())
    lib = ctypes.CDLL(path)
    i64 = ctypes.c_int64
    f64p, i64p = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
    vp = ctypes.c_void_p
    lib.exo_planner_abi_version.restype = ctypes.c_int
    lib.exo_planner_open.argtypes = [ctypes.c_char_p, ctypes.POINTER(vp), ctypes.c_char_p,
                                     ctypes.c_size_t]
    lib.exo_planner_open.restype = ctypes.c_int
    lib.exo_planner_close.argtypes = [vp]
    lib.exo_planner_t_max.argtypes = [vp]
    lib.exo_planner_t_max.restype = i64
    lib.exo_planner_n_subtasks.argtypes = [vp]
    lib.exo_planner_n_subtasks.restype = i64
    lib.exo_planner_dt_s.argtypes = [vp]
    lib.exo_planner_dt_s.restype = ctypes.c_double
    lib.exo_workspace_new.argtypes = [vp]
    lib.exo_workspace_new.restype = vp
    lib.exo_workspace_free.argtypes = [vp]
    lib.exo_plan_batch.argtypes = [vp, vp, i64, i64p, f64p, f64p, f64p, f64p, f64p, f64p, i64p,
                                   i64p]
    lib.exo_plan_batch.restype = ctypes.c_int
    lib.exo_planner_describe_status.argtypes = [vp, i64, ctypes.c_char_p, ctypes.c_size_t]
    lib.exo_planner_describe_status.restype = ctypes.c_size_t
    if lib.exo_planner_abi_version() != ABI_VERSION:
        raise PlannerArtifactError(f"{path}: ABI version {lib.exo_planner_abi_version()}, this "
                                   f"binding speaks {ABI_VERSION}")
    _LIB = lib
    return lib


def _rows(x: np.ndarray | list, dtype: type, tail: tuple[int, ...], name: str) -> np.ndarray:
    """`x` as a C-contiguous (B, *tail) array of `dtype`; a wrong dtype kind or shape raises
    (an integer index may not be a float, a position may not be an integer array)."""
    arr = np.asarray(x)
    if dtype is np.int64 and arr.dtype.kind not in "iu":
        raise PlannerArtifactError(f"{name}: integer subtask indices are needed, got {arr.dtype}")
    if dtype is np.float64 and arr.dtype.kind != "f":
        raise PlannerArtifactError(f"{name}: floating-point values are needed, got {arr.dtype}")
    if arr.dtype.kind == "f" and arr.dtype != np.float64:
        raise PlannerArtifactError(f"{name}: dtype {arr.dtype}; the planner takes float64 (a "
                                   "float32 value is not silently widened)")
    if arr.ndim != 1 + len(tail) or tuple(arr.shape[1:]) != tail:
        raise PlannerArtifactError(f"{name}: shape {arr.shape}, expected (B, "
                                   f"{', '.join(map(str, tail))})".replace(", )", ")"))
    return np.ascontiguousarray(arr, dtype=dtype)


class NativePlanner:
    """A description in `directory`, verified and loaded by the C++ runtime.

    `plan_batch` returns `PlanOutputs` (q, qd (B, T, 5), n_valid (B,), status (B,)) exactly as
    the controller gets them (refused rows NaN with n_valid 0).
    """

    def __init__(self, directory: Path | str) -> None:
        self.lib = library()
        self.directory = Path(directory)
        handle = ctypes.c_void_p()
        error = ctypes.create_string_buffer(2048)
        code = self.lib.exo_planner_open(str(self.directory).encode(), ctypes.byref(handle),
                                         error, len(error))
        if code != 0:
            raise PlannerArtifactError(f"{self.directory}: {STATUS_NAMES.get(code, code)}: "
                                       f"{error.value.decode(errors='replace')}")
        self._handle = handle
        self._workspace = ctypes.c_void_p(self.lib.exo_workspace_new(handle))
        self.t_max = int(self.lib.exo_planner_t_max(handle))
        self.n_subtasks = int(self.lib.exo_planner_n_subtasks(handle))
        self.dt_s = float(self.lib.exo_planner_dt_s(handle))

    def close(self) -> None:
        if getattr(self, "_handle", None):
            self.lib.exo_workspace_free(self._workspace)
            self.lib.exo_planner_close(self._handle)
            self._handle = None

    def __enter__(self) -> NativePlanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    def plan_batch(self, subtask_index: np.ndarray, context: np.ndarray,
                   arm_lengths: np.ndarray, q_start: np.ndarray, qd_start: np.ndarray
                   ) -> PlanOutputs[np.ndarray]:
        """Plan B requests (row-major inputs as in docs/artifact.md "Inputs")."""
        if not getattr(self, "_handle", None):
            raise PlannerArtifactError("the planner is closed")
        index = np.ascontiguousarray(np.asarray(subtask_index).reshape(-1))
        if index.dtype.kind not in "iu":
            raise PlannerArtifactError(f"subtask_index: integer subtask indices are needed, "
                                       f"got {index.dtype}")
        index = index.astype(np.int64)
        ctx = _rows(context, np.float64, (6,), "context")
        arm = _rows(arm_lengths, np.float64, (2,), "arm_lengths")
        q0 = _rows(q_start, np.float64, (5,), "q_start")
        qd0 = _rows(qd_start, np.float64, (5,), "qd_start")
        n = len(index)
        for name, arr in (("context", ctx), ("arm_lengths", arm), ("q_start", q0),
                          ("qd_start", qd0)):
            if len(arr) != n:
                raise PlannerArtifactError(f"{name}: batch {len(arr)} but subtask_index has {n}")
        if n == 0:
            raise PlannerArtifactError("batch 0: nothing to plan (B >= 1)")
        q = np.empty((n, self.t_max, 5))
        qd = np.empty_like(q)
        n_valid = np.empty(n, dtype=np.int64)
        status = np.empty(n, dtype=np.int64)

        def ptr(a: np.ndarray, kind: type) -> ctypes._Pointer:
            return a.ctypes.data_as(ctypes.POINTER(kind))

        f64, i64 = ctypes.c_double, ctypes.c_int64
        code = self.lib.exo_plan_batch(self._handle, self._workspace, n, ptr(index, i64),
                                       ptr(ctx, f64), ptr(arm, f64), ptr(q0, f64),
                                       ptr(qd0, f64), ptr(q, f64), ptr(qd, f64),
                                       ptr(n_valid, i64), ptr(status, i64))
        if code != 0:
            raise PlannerArtifactError(f"exo_plan_batch: {STATUS_NAMES.get(code, code)}")
        return PlanOutputs(q=q, qd=qd, n_valid=n_valid, status=status)

    def describe_status(self, status: int) -> str:
        """One line naming the reasons, the joint and the sample of a status word."""
        buf = ctypes.create_string_buffer(4096)
        self.lib.exo_planner_describe_status(self._handle, int(status), buf, len(buf))
        return buf.value.decode()
