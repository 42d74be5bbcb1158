"""Portable by default: the AOTI package is compiled for the declared CPU baseline, recorded in the
manifest, and both loaders check the running CPU before loading it (never SIGILL).

The emulated CPUs come from qemu-user (``apt-get install -y qemu-user``, in .ci/run): Haswell has
AVX2 but no AVX-512 (x86-64-v3), Nehalem has neither (x86-64-v2).
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

from pipeline.export import freeze
from pipeline.planner import artifact
from tests.helpers.artifact import build_small_artifact, good_inputs
from tests.helpers.controller import BUILD, EXIT, args_of, run

pytestmark = pytest.mark.xdist_group("export")

QEMU = shutil.which("qemu-x86_64")


def qemu(cpu: str) -> list[str]:
    if QEMU is None:
        pytest.fail("qemu-x86_64 not found: apt-get install -y qemu-user (.ci/run does)")
    return [QEMU, "-cpu", cpu]


def test_manifest_and_package_record_the_baseline(package: Path) -> None:
    manifest = artifact.read_manifest(package)
    assert manifest["cpu_baseline"] == freeze.cpu_baseline("x86-64-v3")
    assert {"avx2", "fma", "bmi2"} <= set(manifest["cpu_baseline"]["required_features"])
    assert "avx512f" not in manifest["cpu_baseline"]["required_features"]


def test_v3_package_has_no_avx512_instructions(package: Path, tmp_path: Path) -> None:
    """-march=x86-64-v3 and 256-bit vectors: no zmm register anywhere in the compiled code."""
    with zipfile.ZipFile(package / artifact.AOTI_FILE) as z:
        sos = [n for n in z.namelist() if n.endswith(".so")]
        assert sos
        z.extractall(tmp_path, sos)
    for so in sos:
        dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(tmp_path / so)],
                             capture_output=True, text=True, check=True).stdout
        assert "ymm" in dis  # AVX2 is used ...
        assert "zmm" not in dis  # ... AVX-512 is not


def test_python_loader_refuses_a_cpu_without_the_features(package: Path, monkeypatch) -> None:
    baseline = artifact.read_manifest(package)["cpu_baseline"]
    nehalem = {"fpu", "cx8", "cmov", "mmx", "fxsr", "sse", "sse2", "ssse3", "cx16", "sse4_1",
               "sse4_2", "popcnt", "lahf_lm"}
    missing = artifact.missing_cpu_features(baseline, nehalem, "DEFAULT")
    assert {"avx2", "fma", "bmi2", "movbe"} <= set(missing)
    assert artifact.missing_cpu_features(baseline, nehalem | set(missing), "AVX2") == []
    # torch's cpuid view overrides a /proc/cpuinfo that claims more than the CPU has
    assert artifact.missing_cpu_features(baseline, nehalem | set(missing), "DEFAULT")
    monkeypatch.setattr(artifact, "cpu_flags", lambda: nehalem)
    with pytest.raises(artifact.PlannerArtifactError, match=r"compiled for x86-64-v3; this CPU "
                                                           r"lacks .*avx2"):
        artifact.load_planner(package, backend="aoti")
    assert artifact.load_planner(package).plan("1-1", *good_inputs(1)[1:]).n_valid[0] > 0


def test_cpp_library_sees_this_cpus_features() -> None:
    out = subprocess.run([str(BUILD / "exo_planner_checks"), "cpu", "sse2", "avx2",
                          "no_such_feature"], capture_output=True, text=True, check=True)
    host = artifact.cpu_flags()
    expected = [f for f in ("sse2", "avx2") if f not in host] + ["no_such_feature"]
    assert out.stdout.split() == expected


def test_plans_on_an_emulated_haswell(binary: Path, package: Path) -> None:
    native = run(binary, package, args_of(good_inputs(1)))
    emulated = run(binary, package, args_of(good_inputs(1)), prefix=qemu("Haswell"),
                   timeout=1800)
    assert native.returncode == 0 and emulated.returncode == 0, emulated.stderr[-2000:]
    assert emulated.stdout == native.stdout


def test_refused_on_an_emulated_nehalem(binary: Path, package: Path) -> None:
    out = run(binary, package, args_of(good_inputs(1)), prefix=qemu("Nehalem"), timeout=1800)
    assert out.returncode == EXIT["unsupported_cpu"], out.stderr[-2000:]
    assert "compiled for x86-64-v3; this CPU lacks" in out.stderr and "avx2" in out.stderr
    assert out.stdout == ""


def test_avx512_package_refused_on_haswell_not_sigill(binary: Path) -> None:
    """A package built for x86-64-v4 (what -march=native gave on this AVX-512 machine) is refused
    with a message on a Haswell, instead of dying of SIGILL inside the loader."""
    v4 = build_small_artifact(BUILD / "test-artifact-v4", cpu_baseline="x86-64-v4")
    out = run(binary, v4, args_of(good_inputs(1)), prefix=qemu("Haswell"), timeout=1800)
    assert out.returncode == EXIT["unsupported_cpu"], (out.returncode, out.stderr[-2000:])
    assert "avx512f" in out.stderr
