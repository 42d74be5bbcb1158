"""The runtime under AddressSanitizer + UndefinedBehaviorSanitizer, on an old CPU model under
qemu, and in the documented double-buffer pattern."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.controller import BUILD, EXIT, build_controller, run

pytestmark = pytest.mark.xdist_group("controller")


def _example_args(package: Path) -> list[str]:
    ex = json.loads((package / "manifest.json").read_text())["example_request"]
    fmt = lambda key: [repr(float(v)) for v in ex[key]]  # noqa: E731
    return ["--subtask-index", str(ex["subtask_index"]), "--context", *fmt("context"), "--arm",
            *fmt("arm_lengths"), "--q-start", *fmt("q_start")]


@pytest.fixture(scope="module")
def sanitized() -> Path:
    # Only what the test runs: the shared library and the examples would compile the runtime's
    # sources again under the sanitizers for nothing.
    return build_controller(BUILD.with_name("controller-sanitize"), sanitize=True,
                            targets=("exo_plan", "exo_planner_checks"))


def test_sanitized_runtime_plans_fuzzes_and_verifies(sanitized: Path, package: Path,
                                                     tmp_path: Path) -> None:
    env = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=1",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1", "PATH": "/usr/bin:/bin"}
    out = run(sanitized / "exo_plan", package, ["--example", "--bench", "20"], env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    checks = sanitized / "exo_planner_checks"
    for cmd in (["fuzz", str(package), "3000", "3"], ["threads", str(package), "40"],
                ["memory", str(package), "2000"]):
        done = subprocess.run([str(checks), *cmd], capture_output=True, text=True, env=env,
                              timeout=900)
        assert done.returncode == 0, f"{cmd}: {done.stdout}{done.stderr[-3000:]}"
    # Refusals and integrity faults through the sanitized loader too.
    bad = tmp_path / "planner"
    shutil.copytree(package, bad)
    (bad / "planner.safetensors").write_bytes((bad / "planner.safetensors").read_bytes()[:100])
    out = run(sanitized / "exo_plan", bad, ["--example"], env=env)
    assert out.returncode == EXIT["integrity"], out.stderr[-3000:]
    args = _example_args(package)
    args[args.index("--arm") + 1] = "nan"
    out = run(sanitized / "exo_plan", package, args, env=env)
    assert out.returncode == EXIT["refused"] and "non_finite_input" in out.stderr


@pytest.mark.skipif(shutil.which("qemu-x86_64") is None, reason="needs qemu-user (Debian)")
def test_runs_on_an_old_cpu_with_the_same_plan(binary: Path, package: Path,
                                               tmp_path: Path) -> None:
    """Under qemu as Nehalem (2008: no AVX, AVX2, FMA) the baseline code runs and plans what
    this machine plans. Not bit for bit: our own loops round the same in every clone
    (-ffp-contract=off), but glibc's exp, sin, atan2 pick FMA variants by CPU too, a last-bit
    difference (measured ~1e-15 rad). The control: a program that uses AVX2 dies there, so the
    model does refuse what it lacks."""
    native = run(binary, package, ["--example"])
    old = run(binary, package, ["--example"], prefix=["qemu-x86_64", "-cpu", "Nehalem"],
              timeout=600)
    assert old.returncode == 0, old.stderr
    a = np.loadtxt(native.stdout.splitlines()[1:], delimiter=",")
    b = np.loadtxt(old.stdout.splitlines()[1:], delimiter=",")
    assert a.shape == b.shape and np.abs(a - b).max() <= 1e-12
    src = tmp_path / "avx2.cpp"
    src.write_text('int main() { asm volatile("vpaddd %ymm0, %ymm1, %ymm2"); return 0; }\n')
    subprocess.run(["g++", "-o", str(tmp_path / "avx2"), str(src)], check=True)
    control = subprocess.run(["qemu-x86_64", "-cpu", "Nehalem", str(tmp_path / "avx2")],
                             capture_output=True, text=True)
    assert control.returncode != 0


def test_double_buffer_loop_never_waits(build_dir: Path, package: Path) -> None:
    out = subprocess.run([str(build_dir / "exo_double_buffer"), str(package),
                          *_example_args(package), "--seconds", "1.5", "--replan-ms", "20"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    f = dict(re.findall(r"(\w+)=([0-9.e+-]+)", out.stdout))
    assert int(f["loop_waits"]) == 0 and int(f["replans"]) >= 10
    assert int(f["swaps"]) >= 1
    # a swap continues the command: position to the grid's resolution, velocity exactly
    assert float(f["max_jump_rad"]) < 1e-3 and float(f["max_jump_rad_s"]) < 1.0
