"""The C++ runtime (controller/) on a description exported by the real stage: it loads and
verifies it, plans as the pipeline's planner does, refuses what the envelope refuses, fails
closed on every integrity fault, and links nothing but the C/C++ system libraries."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.cli import load_all_params
from pipeline.export import freeze, stage
from pipeline.planner import artifact, description
from pipeline.planner.build import planner_from_params
from pipeline.planner.envelope import SafePlanner, decode_status
from pipeline.planner.errors import PlannerArtifactError
from pipeline.planner.executability import body_from_params
from pipeline.planner.native import NativePlanner
from pipeline.planner.rest import rest_posture_from_params
from tests.helpers.controller import EXIT, run

pytestmark = pytest.mark.xdist_group("controller")

SYSTEM_LIBS = {"linux-vdso.so.1", "libstdc++.so.6", "libm.so.6", "libgcc_s.so.1", "libc.so.6",
               "ld-linux-x86-64.so.2"}


def _pipeline_planner(package: Path) -> tuple[SafePlanner, dict]:
    root = package.parents[1]
    params = load_all_params(root / "params.yaml")
    inputs = stage.load_inputs(params.paths.under(root))
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"],
                                  params).eval()
    rest_q = rest_posture_from_params(params, inputs["demos"])
    env = stage.envelope_from_training(params, planner, inputs, rest_q)
    safe = SafePlanner(planner, env, 1.0 / planner.rate_hz, body_from_params(params)).eval()
    return safe, {"inputs": inputs, "rest_q": rest_q}


def _example_args(package: Path) -> list[str]:
    ex = json.loads((package / "manifest.json").read_text())["example_request"]
    fmt = lambda key: [repr(float(v)) for v in ex[key]]  # noqa: E731
    return ["--subtask-index", str(ex["subtask_index"]), "--context", *fmt("context"), "--arm",
            *fmt("arm_lengths"), "--q-start", *fmt("q_start"), "--qd-start", *fmt("qd_start")]


def _copy(package: Path, tmp_path: Path) -> Path:
    out = tmp_path / "planner"
    shutil.copytree(package, out)
    return out


def _resum(directory: Path) -> None:
    """SHA256SUMS rewritten for the files as they are (what someone editing on purpose does)."""
    lines = [f"{artifact.sha256_file(directory / n)}  {n}\n"
             for n in sorted((description.ARRAYS_FILE, description.MANIFEST_FILE))]
    (directory / description.SUMS_FILE).write_text("".join(lines))


def test_runtime_links_only_system_libraries(build_dir: Path) -> None:
    for target in ("exo_plan", "libexo_planner.so", "exo_double_buffer"):
        out = subprocess.run(["ldd", str(build_dir / target)], capture_output=True, text=True,
                             check=True).stdout
        libs = {line.split()[0].split("/")[-1] for line in out.splitlines() if line.strip()}
        assert libs <= SYSTEM_LIBS, f"{target} links {sorted(libs - SYSTEM_LIBS)}"


def test_description_is_small_and_declares_every_array(package: Path) -> None:
    manifest = json.loads((package / "manifest.json").read_text())
    assert manifest["schema"] == description.SCHEMA
    arrays = description.read_arrays(package / description.ARRAYS_FILE)
    assert set(arrays) == set(description.ARRAY_SHAPES) == set(manifest["arrays"])
    for name, spec in manifest["arrays"].items():
        assert list(arrays[name].shape) == spec["shape"], name
    assert sum(p.stat().st_size for p in package.iterdir()) < 2 * 1024 * 1024


def test_example_plans_and_starts_at_the_request(binary: Path, package: Path) -> None:
    out = run(binary, package, ["--example"])
    assert out.returncode == 0, out.stderr
    rows = [line.split(",") for line in out.stdout.strip().splitlines()]
    assert rows[0][0] == "t" and len(rows[0]) == 11
    ex = json.loads((package / "manifest.json").read_text())["example_request"]
    assert [float(v) for v in rows[1][1:6]] == ex["q_start"]
    spelled = run(binary, package, _example_args(package))
    assert spelled.returncode == 0 and spelled.stdout == out.stdout


def test_binding_plans_as_the_pipeline_planner(package: Path) -> None:
    """Random requests around and outside the trained ranges: the same status word on every
    one, the same plan to 1e-9 rad on every accepted one (NaN, bad indices and padding too)."""
    safe, _ = _pipeline_planner(package)
    manifest = json.loads((package / "manifest.json").read_text())
    env = manifest["envelope"]  # scalars only; the boxes come from the arrays
    arrays = description.read_arrays(package / description.ARRAYS_FILE)
    rng = np.random.default_rng(0)
    n, n_sub = 400, len(manifest["subtasks"])
    index = rng.integers(-1, n_sub + 1, n)
    s = np.clip(index, 0, n_sub - 1)
    low, high = arrays["context_low"][s], arrays["context_high"][s]
    context = low + (high - low) * rng.uniform(-0.2, 1.2, (n, 6))
    context[arrays["context_used"][s] < 0.5] = 0.0
    context[rng.random(n) < 0.05, 5] = 0.1  # padding not zero (where it is padding)
    arm = rng.uniform(arrays["arm_low"] - 0.01, arrays["arm_high"] + 0.01, (n, 2))
    q0 = rng.uniform(arrays["start_low"][s] - 0.05, arrays["start_high"][s] + 0.05)
    qd0 = rng.normal(0, 0.2, (n, 5)) * (rng.random((n, 1)) < 0.5)
    q0[rng.random(n) < 0.02, 2] = np.nan
    with NativePlanner(package) as runtime, torch.no_grad():
        got = runtime.plan_batch(index, context, arm, q0, qd0)
        ref = safe(*(torch.as_tensor(x) for x in (index, context, arm, q0, qd0)))
    result = freeze.ParityResult()
    result.add(got, ref)
    assert result.n_status_mismatch == 0, result.mismatches
    assert result.max_abs_q_rad <= 1e-9 and result.max_abs_qd_rad_s <= 1e-8
    assert 0 < result.n_refused < n  # both kinds were exercised
    assert env["start_tolerance"] > 0


def test_held_samples_and_refused_rows(package: Path) -> None:
    frozen = artifact.load_planner(package)
    ex = frozen.manifest["example_request"]
    out = frozen(*(np.asarray([ex[k]]) for k in (
        "subtask_index", "context", "arm_lengths", "q_start", "qd_start")))
    q, qd, n_valid, status = out.q, out.qd, out.n_valid, out.status
    n = int(n_valid[0])
    assert status[0] == 0 and 0 < n <= q.shape[1]
    assert (q[0, n:] == q[0, n - 1]).all() and (qd[0, n:] == 0).all()
    bad = np.asarray([ex["arm_lengths"]]) + [[1.0, 0.0]]
    out = frozen(np.asarray([ex["subtask_index"]]), np.asarray([ex["context"]]), bad,
                 np.asarray([ex["q_start"]]), np.asarray([ex["qd_start"]]))
    q, qd, n_valid, status = out.q, out.qd, out.n_valid, out.status
    assert "arm_length_out_of_range" in decode_status(int(status[0])).reasons
    assert np.isnan(q).all() and np.isnan(qd).all() and n_valid[0] == 0
    with pytest.raises(artifact.PlannerRefusal, match="arm_length_out_of_range"):
        frozen.plan(ex["subtask_index"], ex["context"], bad[0], ex["q_start"])


@pytest.mark.parametrize(("name", "value", "match"), [
    ("subtask_index", np.array([0.0]), "integer"),
    ("context", np.zeros((1, 6), np.float32), "float32"),
    ("arm_lengths", np.zeros((1, 3)), "shape"),
    ("q_start", np.zeros((1, 5), np.int32), "floating"),
])
def test_binding_refuses_malformed_inputs(package: Path, name: str, value, match: str) -> None:
    ex = json.loads((package / "manifest.json").read_text())["example_request"]
    inputs = {"subtask_index": np.asarray([ex["subtask_index"]]),
              "context": np.asarray([ex["context"]]),
              "arm_lengths": np.asarray([ex["arm_lengths"]]),
              "q_start": np.asarray([ex["q_start"]]), "qd_start": np.asarray([ex["qd_start"]])}
    inputs[name] = value
    with NativePlanner(package) as runtime, pytest.raises(PlannerArtifactError, match=match):
        runtime.plan_batch(*inputs.values())


# --- integrity: every documented check fails closed ----------------------------------------

def _corrupt(directory: Path, case: str) -> None:
    sums = directory / description.SUMS_FILE
    manifest = directory / description.MANIFEST_FILE
    if case == "truncated_sums":
        sums.write_text(sums.read_text()[:-40])
    elif case == "non_hex_hash":
        text = sums.read_text()
        sums.write_text("g" + text[1:])
    elif case == "sums_without_manifest":
        sums.write_text("".join(line for line in sums.read_text().splitlines(True)
                                if description.MANIFEST_FILE not in line))
    elif case == "edited_manifest":  # a limit widened, SHA256SUMS left as it was
        m = json.loads(manifest.read_text())
        m["envelope"]["end_speed"] = 10.0
        manifest.write_text(json.dumps(m))
    elif case == "missing_arrays":
        (directory / description.ARRAYS_FILE).unlink()
    elif case == "flipped_array_byte":
        path = directory / description.ARRAYS_FILE
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x10
        path.write_bytes(bytes(data))
    elif case == "missing_sums":
        sums.unlink()
    else:
        raise AssertionError(case)


CORRUPTIONS = ("truncated_sums", "non_hex_hash", "sums_without_manifest", "edited_manifest",
               "missing_arrays", "flipped_array_byte", "missing_sums")


@pytest.mark.parametrize("case", CORRUPTIONS)
def test_integrity_fails_closed_everywhere(binary: Path, package: Path, tmp_path: Path,
                                           case: str) -> None:
    """The C++ runtime, the Python binding and `sha256sum -c --strict` all refuse."""
    bad = _copy(package, tmp_path)
    _corrupt(bad, case)
    out = run(binary, bad, ["--example"])
    assert out.returncode == EXIT["integrity"], out.stderr
    with pytest.raises(PlannerArtifactError, match="integrity"):
        artifact.load_planner(bad)
    if (bad / description.SUMS_FILE).exists():
        strict = subprocess.run(["sha256sum", "-c", "--strict", "--quiet",
                                 description.SUMS_FILE], cwd=bad, capture_output=True, text=True)
        listed = "sums_without_manifest" == case  # sha256sum checks only what is listed
        assert strict.returncode != 0 or listed, strict.stdout


def test_resummed_edit_is_refused_where_it_breaks_the_schema(binary: Path, package: Path,
                                                              tmp_path: Path) -> None:
    """SHA-256 is not a signature: an edit with a rewritten SHA256SUMS passes the hashes. The
    schema checks still refuse what no export writes (a declared shape that is not the file's,
    another schema version)."""
    for edit in ("shape", "version"):
        bad = _copy(package, tmp_path / edit)
        m = json.loads((bad / "manifest.json").read_text())
        if edit == "shape":
            m["arrays"]["tau"]["shape"] = [1]
        else:
            m["schema_version"] = "3.0"
        (bad / "manifest.json").write_text(json.dumps(m))
        _resum(bad)
        # the arrays file's hash in the manifest is unchanged, so only the schema can refuse
        out = run(binary, bad, ["--example"])
        assert out.returncode == EXIT["integrity"], out.stderr
        assert ("tau" in out.stderr) if edit == "shape" else ("3.0" in out.stderr)


# --- the command line -----------------------------------------------------------------------

@pytest.mark.parametrize("extra", [["--context", "0.3", "0.1", "-0.2"], ["--subtask", "1-1"],
                                   ["--q-start", "0", "0", "0", "0", "0"]])
def test_example_conflicts_with_request_options(binary: Path, package: Path, extra) -> None:
    out = run(binary, package, ["--example", *extra])
    assert out.returncode == EXIT["usage"] and "conflicts" in out.stderr and not out.stdout


def test_subtask_and_index_together_is_a_usage_error(binary: Path, package: Path) -> None:
    args = _example_args(package)
    out = run(binary, package, ["--subtask", "1-1", *args])
    assert out.returncode == EXIT["usage"] and "not both" in out.stderr


def test_refusal_names_reason_joint_and_sample(binary: Path, package: Path) -> None:
    args = _example_args(package)
    k = args.index("--arm")
    args[k + 1] = "0.9"
    out = run(binary, package, args)
    assert out.returncode == EXIT["refused"] and not out.stdout
    assert "arm_length_out_of_range" in out.stderr


def test_bench_prints_percentiles_and_parts(binary: Path, package: Path) -> None:
    out = run(binary, package, ["--example", "--bench", "200"])
    assert out.returncode == 0
    figures = dict(re.findall(r"(\w+)=([0-9.e+-]+)", out.stderr))
    assert float(figures["cycle_us_median"]) > 0 and figures["iterations"] == "200"
    for part in ("networks_adaptation", "rollout", "torque", "acceleration"):
        assert float(figures[part]) >= 0


# --- hardening ------------------------------------------------------------------------------

def test_fuzzed_requests_are_refused_or_planned_inside(build_dir: Path, package: Path) -> None:
    out = subprocess.run([str(build_dir / "exo_planner_checks"), "fuzz", str(package), "20000",
                          "11"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    counts = dict(re.findall(r"(\w+)=(\d+)", out.stdout))
    assert counts["violations"] == "0" and int(counts["refused"]) > 1000


def test_shared_planner_gives_each_thread_the_same_plans(build_dir: Path, package: Path) -> None:
    out = subprocess.run([str(build_dir / "exo_planner_checks"), "threads", str(package), "200"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "mismatches=0" in out.stdout, out.stdout + out.stderr


def test_a_million_plans_do_not_grow_memory(build_dir: Path, package: Path) -> None:
    out = subprocess.run([str(build_dir / "exo_planner_checks"), "memory", str(package),
                          "1000000"], capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr
    figures = {k: int(v) for k, v in re.findall(r"(\w+)=(-?\d+)", out.stdout)}
    assert figures["status"] == 0
    assert figures["rss_kib_after"] - figures["rss_kib_before"] <= 64, out.stdout


def test_corrupted_descriptions_are_refused_cleanly(build_dir: Path, package: Path,
                                                    tmp_path: Path) -> None:
    """Random structural corruption with SHA256SUMS rewritten to match (so the schema and array
    checks, not the hashes, must catch it): truncation, header bytes, declared shapes. Each
    load ends with a status (no crash, no hang); a load that succeeds must still plan cleanly."""
    rng = np.random.default_rng(5)
    checks = build_dir / "exo_planner_checks"
    outcomes = {"refused": 0, "loaded": 0}
    for k in range(60):
        bad = _copy(package, tmp_path / f"c{k}")
        path = bad / (description.ARRAYS_FILE if k % 3 else description.MANIFEST_FILE)
        data = bytearray(path.read_bytes())
        kind = k % 4
        if kind == 0:
            data = data[: int(rng.integers(0, len(data)))]
        elif kind == 1:  # the safetensors header / the manifest text
            for _ in range(4):
                data[int(rng.integers(0, min(len(data), 4096)))] = int(rng.integers(0, 256))
        elif kind == 2:
            data[:8] = int(rng.integers(0, 2**63)).to_bytes(8, "little")
        else:
            data[int(rng.integers(0, len(data)))] ^= 0xFF
        path.write_bytes(bytes(data))
        if path.name == description.ARRAYS_FILE:  # keep the manifest's record of it in step
            m = json.loads((bad / "manifest.json").read_text())
            m["files"][description.ARRAYS_FILE]["sha256"] = artifact.sha256_file(path)
            (bad / "manifest.json").write_text(json.dumps(m))
        _resum(bad)
        verify = subprocess.run([str(checks), "verify", str(bad)], capture_output=True,
                                text=True, timeout=60)
        assert verify.stderr.isascii(), verify.stderr  # messages quote no raw bytes
        assert verify.returncode in (0, EXIT["integrity"]), verify.stderr
        if verify.returncode == 0:
            outcomes["loaded"] += 1
            fuzz = subprocess.run([str(checks), "fuzz", str(bad), "200", str(k)],
                                  capture_output=True, text=True, timeout=60)
            assert fuzz.returncode in (0, 1) and "violations=" in fuzz.stdout, fuzz.stderr
        else:
            outcomes["refused"] += 1
    assert outcomes["refused"] >= 30
