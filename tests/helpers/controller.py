"""Building and running the C++ consumer (controller/) against small test artifacts."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from pipeline.core.tasks import SUBTASK_IDS
from tests.helpers.artifact import REPO, build_small_artifact

BUILD = REPO / "build" / "controller"
TARGETS = ("exo_plan", "exo_double_buffer", "exo_planner_checks")
# exo::Status, the exit codes of exo_plan (controller/include/exo_planner.h).
EXIT = {"ok": 0, "runtime_error": 1, "usage": 2, "refused": 3, "bad_input": 4, "integrity": 5,
        "unsupported_cpu": 6}


def build_controller() -> Path:
    """cmake + build of controller/ into build/controller (incremental); the build directory."""
    if shutil.which("cmake") is None or shutil.which("g++") is None:
        pytest.fail("cmake and g++ are needed to build controller/ (see controller/README)")
    prefix = torch.utils.cmake_prefix_path
    subprocess.run(["cmake", "-S", str(REPO / "controller"), "-B", str(BUILD),
                    f"-DCMAKE_PREFIX_PATH={prefix}"], check=True, capture_output=True)
    build = subprocess.run(["cmake", "--build", str(BUILD), "-j1"], capture_output=True, text=True)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    return BUILD


@pytest.fixture(scope="module")
def binary() -> Path:
    return build_controller() / "exo_plan"


@pytest.fixture(scope="module")
def package() -> Path:
    """The small test artifact's directory (manifest, SHA256SUMS, planner_aoti.pt2)."""
    return build_small_artifact(BUILD / "test-artifact")


def args_of(row: tuple[torch.Tensor, ...], by_index: bool = False) -> list[str]:
    index, ctx, arm, q0 = (t[0] for t in row[:4])
    fmt = lambda v: repr(float(v)) if math.isfinite(float(v)) else str(float(v))  # noqa: E731
    sub = (["--subtask-index", str(int(index))] if by_index or not 0 <= int(index) < 11
           else ["--subtask", SUBTASK_IDS[int(index)]])
    out = [*sub, "--context", *map(fmt, ctx), "--arm", *map(fmt, arm),
           "--q-start", *map(fmt, q0)]
    if len(row) > 4:
        out += ["--qd-start", *map(fmt, row[4][0])]
    return out


def run(binary: Path, package: Path, extra: list[str], env: dict | None = None,
        prefix: list[str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*(prefix or []), str(binary), str(package), *extra],
                          capture_output=True, text=True, timeout=timeout, cwd=BUILD, env=env)
