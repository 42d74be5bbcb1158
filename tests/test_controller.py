"""The C++ consumer (controller/): builds against the wheel's libtorch, plans, refuses.

The build directory `build/controller` (gitignored) and the small test artifacts are cached, so
only the first run pays for cmake and AOTInductor.
"""

from __future__ import annotations

import io
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from test_export_support import (
    REPO,
    StandInPlanner,
    build_small_artifact,
    good_inputs,
    make_envelope,
    refusal_cases,
    velocity_case,
)

from pipeline import export
from pipeline.kinematics import JOINTS
from pipeline.tasks import SUBTASK_IDS

pytestmark = pytest.mark.xdist_group("export")

BUILD = REPO / "build" / "controller"


@pytest.fixture(scope="module")
def binary() -> Path:
    if shutil.which("cmake") is None or shutil.which("g++") is None:
        pytest.fail("cmake and g++ are needed to build controller/ (see controller/README)")
    prefix = torch.utils.cmake_prefix_path
    subprocess.run(["cmake", "-S", str(REPO / "controller"), "-B", str(BUILD),
                    f"-DCMAKE_PREFIX_PATH={prefix}"], check=True, capture_output=True)
    build = subprocess.run(["cmake", "--build", str(BUILD), "-j1"], capture_output=True, text=True)
    assert build.returncode == 0, build.stdout + build.stderr
    return BUILD / "exo_plan"


@pytest.fixture(scope="module")
def package() -> Path:
    return build_small_artifact(BUILD / "test-artifact") / export.AOTI_FILE


def args_of(row: tuple[torch.Tensor, ...], by_index: bool = False) -> list[str]:
    index, ctx, arm, q0 = (t[0] for t in row)
    fmt = lambda v: repr(float(v)) if math.isfinite(float(v)) else str(float(v))  # noqa: E731
    sub = (["--subtask-index", str(int(index))] if by_index or not 0 <= int(index) < 11
           else ["--subtask", SUBTASK_IDS[int(index)]])
    return [*sub, "--context", *map(fmt, ctx), "--arm", *map(fmt, arm),
            "--q-start", *map(fmt, q0)]


def run(binary: Path, package: Path, extra: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(binary), str(package), *extra], capture_output=True, text=True,
                          timeout=120, cwd=BUILD)


def test_cpp_matches_python_every_subtask(binary: Path, package: Path) -> None:
    safe = export.SafePlanner(StandInPlanner(), make_envelope()).eval()
    inputs = good_inputs(11, seed=21)
    with torch.no_grad():
        q, qd, n_valid, status = safe(*inputs)
    assert status.tolist() == [0] * 11
    for b in range(11):
        row = tuple(t[b:b + 1] for t in inputs)
        out = run(binary, package, args_of(row))
        assert out.returncode == 0, out.stderr
        table = pd.read_csv(io.StringIO(out.stdout))
        n = int(n_valid[b])
        assert len(table) == n
        assert list(table.columns[1:6]) == list(JOINTS)
        np.testing.assert_allclose(table[list(JOINTS)].to_numpy(), q[b, :n].numpy(), atol=1e-6,
                                   rtol=0)
        np.testing.assert_allclose(table[[f"{j}_vel" for j in JOINTS]].to_numpy(),
                                   qd[b, :n].numpy(), atol=1e-6, rtol=0)
        np.testing.assert_allclose(table["t"].to_numpy(), np.arange(n) * 0.01, atol=1e-12)


@pytest.mark.parametrize("case", sorted(refusal_cases()))
def test_cpp_refuses_with_reason(binary: Path, package: Path, case: str) -> None:
    expected = {"non_finite_input_q0": "non_finite_input",
                "unknown_subtask_negative": "unknown_subtask",
                "object_outside_hull_inside_box": "object_outside_workspace"}.get(case, case)
    out = run(binary, package, args_of(refusal_cases()[case]))
    assert out.returncode == 3, out.stdout + out.stderr
    assert expected in out.stderr and out.stdout == ""


def test_cpp_refuses_velocity(binary: Path) -> None:
    package = build_small_artifact(BUILD / "test-artifact-velocity", velocity=True)
    _, row = velocity_case(StandInPlanner())
    out = run(binary, package / export.AOTI_FILE, args_of(row))
    assert out.returncode == 3 and "velocity_over_limit" in out.stderr


def test_cpp_unknown_subtask_name_and_usage(binary: Path, package: Path) -> None:
    row = good_inputs(1)
    argv = args_of(row)
    argv[1] = "9-9"
    out = run(binary, package, argv)
    assert out.returncode == 3 and "unknown subtask '9-9'" in out.stderr
    out = run(binary, package, ["--subtask", "1-1", "--arm", "0.3"])
    assert out.returncode == 2 and "usage" in out.stderr


def test_cpp_reports_missing_package(binary: Path, tmp_path: Path) -> None:
    out = run(binary, tmp_path / "nope.pt2", args_of(good_inputs(1)))
    assert out.returncode == 1 and "nope.pt2" in out.stderr


def test_cpp_bench_flag(binary: Path, package: Path) -> None:
    out = run(binary, package, [*args_of(good_inputs(1)), "--bench", "50"])
    assert out.returncode == 0
    assert float(out.stderr.split("cycle_us_median=")[1].split()[0]) > 0
