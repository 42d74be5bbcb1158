"""The C++ consumer (controller/): the exo_planner library through exo_plan and its checks driver.

Builds against the wheel's libtorch, plans like Python, refuses with reasons, joint and sample,
refuses malformed inputs (library and package), verifies every file's SHA-256, leaves no
extraction directory behind. The build directory `build/controller` (gitignored) and the small
test artifacts are cached, so only the first run pays for cmake and AOTInductor.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.core.kinematics import JOINTS
from pipeline.planner import artifact, envelope
from tests.helpers.artifact import (
    REFUSAL_REASON,
    StandInPlanner,
    build_small_artifact,
    good_inputs,
    refusal_cases,
    safe_planner,
    velocity_case,
)
from tests.helpers.controller import BUILD, EXIT, args_of, run

pytestmark = pytest.mark.xdist_group("export")

MALFORMED = ("non_contiguous_context", "strided_arm", "batch_2", "batch_0", "float32_context",
             "float32_q_start", "context_1x3", "int32_index", "four_inputs")


def _moving(inputs: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
    """The same requests with a small start velocity on every other row."""
    qd0 = inputs[4].clone()
    qd0[1::2] = torch.tensor([0.05, -0.03, 0.02, 0.04, -0.05], dtype=torch.float64)
    return (*inputs[:4], qd0)


def test_cpp_matches_python_every_subtask(binary: Path, package: Path) -> None:
    safe = safe_planner()
    inputs = _moving(good_inputs(11, seed=21))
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
        np.testing.assert_allclose(table[list(JOINTS)].to_numpy(), q[b, :n].numpy(), atol=1e-9,
                                   rtol=0)
        np.testing.assert_allclose(table[[f"{j}_vel" for j in JOINTS]].to_numpy(),
                                   qd[b, :n].numpy(), atol=1e-9, rtol=0)
        np.testing.assert_allclose(table["t"].to_numpy(), np.arange(n) * 0.01, atol=1e-12)


@pytest.mark.parametrize("case", sorted(refusal_cases()))
def test_cpp_refuses_with_reason(binary: Path, package: Path, case: str) -> None:
    row = refusal_cases()[case]
    out = run(binary, package, args_of(row))
    assert out.returncode == EXIT["refused"], out.stdout + out.stderr
    assert REFUSAL_REASON.get(case, case) in out.stderr and out.stdout == ""
    with torch.no_grad():
        detail = envelope.decode_status(int(safe_planner()(*row)[3][0]))
    if detail.joint is not None:  # the C++ side decodes the same joint and sample
        assert f"joint {detail.joint}, sample {detail.sample}" in out.stderr


def test_cpp_refuses_velocity_naming_joint_and_sample(binary: Path) -> None:
    package = build_small_artifact(BUILD / "test-artifact-velocity", velocity=True)
    env, row = velocity_case(StandInPlanner())
    out = run(binary, package, args_of(row))
    with torch.no_grad():
        detail = envelope.decode_status(int(safe_planner(env=env)(*row)[3][0]))
    assert out.returncode == EXIT["refused"] and "velocity_over_limit" in out.stderr
    assert f"(joint {detail.joint}, sample {detail.sample})" in out.stderr


def test_cpp_unknown_subtask_and_usage(binary: Path, package: Path) -> None:
    argv = args_of(good_inputs(1))
    argv[1] = "9-9"
    out = run(binary, package, argv)
    assert out.returncode == EXIT["refused"] and "unknown subtask '9-9'" in out.stderr
    out = run(binary, package, ["--subtask", "1-1", "--arm", "0.3"])
    assert out.returncode == EXIT["usage"] and "usage" in out.stderr
    argv = args_of(good_inputs(1), by_index=True)
    argv[1] = "one"  # was an uncaught std::invalid_argument (abort, rc 134)
    out = run(binary, package, argv)
    assert out.returncode == EXIT["usage"] and "bad integer 'one'" in out.stderr


def test_cpp_reports_missing_artifact(binary: Path, tmp_path: Path) -> None:
    out = run(binary, tmp_path / "nope", args_of(good_inputs(1)))
    assert out.returncode == EXIT["integrity"] and "nope/manifest.json" in out.stderr


def test_cpp_bench_reports_tails(binary: Path, package: Path) -> None:
    out = run(binary, package, [*args_of(good_inputs(1)), "--bench", "200"])
    assert out.returncode == 0, out.stderr
    line = out.stderr.split("cycle_us_median=")[1].split("\n")[0]
    fields = dict(kv.split("=") for kv in f"median={line}".split())
    values = [float(fields[k]) for k in ("median", "p99", "p999", "max")]
    assert 0 < values[0] <= values[1] <= values[2] <= values[3]
    assert fields["iterations"] == "200"


def test_malformed_inputs_refused_by_library_and_package(package: Path) -> None:
    """Each malformed input of the integration report is refused twice over: by the library's
    own checks (kBadInput) and, for the same tensors, by the package's generated input checks
    (on whatever the environment says); the good request passes."""
    # exo_planner_checks takes its command first
    out = run(BUILD / "exo_planner_checks", Path("malformed"), [str(package)])
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    assert lines.pop("good") == "library=ok"
    assert sorted(lines) == sorted(MALFORMED)
    for case, text in lines.items():
        assert text.startswith("library=bad_input "), (case, text)
        if case != "four_inputs":  # the loader itself counts its inputs
            assert "package=refused" in text, (case, text)


@pytest.mark.parametrize("case", MALFORMED[:-1])
def test_python_package_refuses_malformed_inputs(package: Path, case: str) -> None:
    """The bare AOTI package, loaded with plain torch and no AOTI_RUNTIME_CHECK_INPUTS, raises
    on each malformed input instead of reading out of bounds; the checked loader raises first."""
    assert "AOTI_RUNTIME_CHECK_INPUTS" not in os.environ
    good = good_inputs(1)
    f32 = torch.float32
    bad = {
        # The same values as a (1, 6) view with strides (1, 1) instead of (6, 1).
        "non_contiguous_context": lambda x: [x[0], x[1].reshape(6, 1).t(), *x[2:]],
        "strided_arm": lambda x: [x[0], x[1], torch.zeros(1, 4, dtype=torch.float64)[:, ::2],
                                  *x[3:]],
        "batch_2": lambda x: [torch.cat([t, t]) for t in x],
        "batch_0": lambda x: [t[:0] for t in x],
        "float32_context": lambda x: [x[0], x[1].to(f32), *x[2:]],
        "float32_q_start": lambda x: [*x[:3], x[3].to(f32), x[4]],
        "context_1x3": lambda x: [x[0], x[1][:, :3].contiguous(), *x[2:]],
        "int32_index": lambda x: [x[0].to(torch.int32), *x[1:]],
    }[case](list(good))
    raw = torch._inductor.aoti_load_package(str(package / artifact.AOTI_FILE))
    with pytest.raises(RuntimeError, match=r"input_handles\[\d\]|dim value|dtype|stride"):
        raw(*bad)
    frozen = artifact.load_planner(package, backend="aoti")
    if case == "non_contiguous_context":
        # A size-1 dimension with another stride: torch calls it contiguous, the package's
        # exact stride check does not; the loader copies it to row-major, same plan.
        assert bad[1].is_contiguous()
        torch.testing.assert_close(frozen(*bad)[0], frozen(*good)[0], rtol=0, atol=0)
    else:
        with pytest.raises(artifact.PlannerArtifactError):
            frozen(*bad)
    assert int(frozen(*good)[3][0]) == 0


def test_kept_outputs_survive_the_next_plan_in_python_and_cpp(binary: Path, package: Path) -> None:
    """The AOTI runtime reuses its output buffers; both loaders hand out copies, so a plan kept
    by the caller does not change when the next request is planned."""
    frozen = artifact.load_planner(package, backend="aoti")
    requests = good_inputs(2, seed=8)
    first = frozen(*(t[0:1] for t in requests))
    snapshot = [t.clone() for t in first]
    second = frozen(*(t[1:2] for t in requests))
    for kept, copy in zip(first, snapshot, strict=True):
        torch.testing.assert_close(kept, copy, rtol=0, atol=0, equal_nan=True)
    assert int(first[2][0]) != int(second[2][0])  # the two subtasks have other lengths
    out = run(BUILD / "exo_planner_checks", Path("kept"), [str(package)])
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["kept", "unchanged=1", "differ=1"]


def test_package_source_checks_inputs_unconditionally(package: Path) -> None:
    with zipfile.ZipFile(package / artifact.AOTI_FILE) as z:
        src = "".join(z.read(n).decode() for n in z.namelist() if n.endswith(".wrapper.cpp"))
    assert "const static bool result = true;" in src and "check_input_4(" in src
    assert "env_var_value[0] != '0'" not in src


def test_sha256_matches_hashlib(package: Path) -> None:
    files = sorted(p for p in package.iterdir() if p.is_file())
    out = run(BUILD / "exo_planner_checks", Path("sha256"), [str(p) for p in files])
    assert out.returncode == 0, out.stderr
    got = [line.split("  ")[0] for line in out.stdout.splitlines()]
    assert got == [hashlib.sha256(p.read_bytes()).hexdigest() for p in files]


@pytest.mark.parametrize("name", [artifact.PT2_FILE, artifact.AOTI_FILE, artifact.MANIFEST_FILE,
                                  artifact.SUMS_FILE])
def test_a_flipped_byte_in_any_file_is_refused(binary: Path, package: Path, tmp_path: Path,
                                               name: str) -> None:
    copy = tmp_path / "planner"
    shutil.copytree(package, copy)
    data = bytearray((copy / name).read_bytes())
    data[len(data) // 2] ^= 0x01
    (copy / name).write_bytes(bytes(data))
    out = run(binary, copy, args_of(good_inputs(1)))
    assert out.returncode == EXIT["integrity"], out.stderr
    assert out.stdout == "" and ("SHA" in out.stderr or "manifest" in out.stderr)
    with pytest.raises(artifact.PlannerArtifactError):
        artifact.load_planner(copy)


def test_no_extraction_directory_is_left_behind(binary: Path, package: Path,
                                                tmp_path: Path) -> None:
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    for argv in (args_of(good_inputs(1)), args_of(refusal_cases()["arm_length_out_of_range"])):
        out = run(binary, package, argv, env=env)
        assert out.returncode in (EXIT["ok"], EXIT["refused"]), out.stderr
    assert list(tmp_path.iterdir()) == []
    old = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(tmp_path)
    try:
        frozen = artifact.load_planner(package, backend="aoti")
        assert int(frozen(*good_inputs(1))[3][0]) == 0
    finally:
        os.environ.pop("TMPDIR") if old is None else os.environ.__setitem__("TMPDIR", old)
    assert list(tmp_path.iterdir()) == []


def test_double_buffer_loop_never_waits(package: Path) -> None:
    """The integration pattern: a planning thread with the documented stack replans from the
    loop's commanded state; the 1 kHz-style loop (here the test grid's 100 Hz) never lacks a
    command and its commanded position steps continuously through every swap."""
    build = BUILD / "exo_double_buffer"
    row = _moving(good_inputs(1))
    argv = args_of(row, by_index=True)
    cut = argv.index("--qd-start")  # the loop starts from rest
    out = run(build, package, [*argv[:cut], "--seconds", "1.0", "--replan-ms", "40"])
    assert out.returncode == 0, out.stderr
    fields = dict(kv.split("=") for kv in out.stdout.split())
    assert int(fields["loop_waits"]) == 0 and int(fields["swaps"]) >= 3
    assert int(fields["stack_kib"]) == 2048  # exo::kPlanningStackBytes
    # Commanded position continuous: the step at a swap is within one step of the motion.
    assert float(fields["max_jump_rad"]) <= 1e-3
    assert float(fields["loop_body_us_max"]) < 1000.0
