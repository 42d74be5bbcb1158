"""The C++ torque check (controller/src/dynamics.*) against pipeline.core.dynamics: the torques
of `inverse_dynamics_torch(q, qd, qdd, link_components_torch(...), joint_axis=0)` as
`SafePlanner.forward` computes them, its sin/cos, and its two clones (x86-64-v3 and baseline).

The driver controller/tests/dynamics_check.cpp is compiled here and fed devices
(`device_model_arrays`), arm lengths and joint-major trajectories as JSON.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.core.dynamics import (
    DE_LEVA_MALE,
    DEFAULT_EXO,
    ArmInertia,
    DeLevaSegment,
    ExoInertia,
    device_model_arrays,
    inverse_dynamics_torch,
    link_components_torch,
)
from tests.helpers.controller import require_native_toolchain
from tests.helpers.repo import ROOT

F64 = torch.float64
LIBRARY = ROOT / "controller/src/dynamics.cpp"
LIBRARY_FLAGS = ["-std=gnu++17", "-O3", "-ffp-contract=off", "-Wall", "-Wextra",
                 "-I", str(ROOT / "controller/src")]
DRIVER = ROOT / "controller/tests/dynamics_check.cpp"
# The driver only parses and prints (nlohmann's templates: most of the compile time), so it is
# built unoptimised; the library with the runtime's flags.
DRIVER_FLAGS = ["-std=gnu++17", "-O0", "-Wall", "-Wextra", "-I", str(ROOT / "controller/src")]
QEMU = shutil.which("qemu-x86_64")
TAU_TOL_NM = 1e-9
N_SAMPLES = 1000

HEAVY_EXO = ExoInertia(mass=(2.1, 0.7, 1.9, 0.55, 0.35))  # every link's mass changed
# Every CoM in its link's y-z plane, but not in the NESM layout (link 0 off its y axis, links
# 3 and 4 off their z axes).
PLANAR_EXO = ExoInertia(
    com_offset=((0, -0.1, 0.01), (0, -0.08, 0), (0, -0.05, 0.02), (0, 0.01, 0), (0, -0.015, 0.02)))
GENERAL_EXO = ExoInertia(
    mass=(1.3, 0.9, 1.0, 0.5, 0.45),
    com_offset=((0.01, -0.11, 0.004), (-0.006, -0.07, 0.0), (0.012, -0.05, 0.01),
                (0.008, 0.01, 0.0), (-0.004, 0.0, 0.015)),
    com_fraction=(0.05, 0.2, 0.7, 0.45, 0.35),
    inertia_diag=((5e-3, 3e-3, 4e-3), (2e-3, 3e-3, 2.5e-3), (7e-3, 9e-3, 1e-3),
                  (2e-3, 3.5e-3, 6e-4), (1.2e-3, 8e-4, 1e-3)))
OTHER_ARM = ArmInertia(  # another anthropometric table: every field differs from de Leva's
    upper_arm=DeLevaSegment(0.0255, 0.5754, (0.278, 0.260, 0.148)),
    forearm=DeLevaSegment(0.0138, 0.4559, (0.261, 0.257, 0.094)),
    hand=DeLevaSegment(0.0056, 0.7474, (0.531, 0.454, 0.335)),
    hand_length_ratio=0.29)

# (exo, arm table, upper arm, forearm, body mass, kernel the C++ picks)
CASES = [
    (DEFAULT_EXO, DE_LEVA_MALE, 0.30, 0.27, 75.0, "nesm"),
    (DEFAULT_EXO, DE_LEVA_MALE, 0.20, 0.45, 52.0, "nesm"),
    (ExoInertia.none(), DE_LEVA_MALE, 0.45, 0.20, 110.0, "nesm"),
    (ExoInertia.none(), OTHER_ARM, 0.26, 0.31, 64.0, "nesm"),
    (HEAVY_EXO, DE_LEVA_MALE, 0.38, 0.25, 88.0, "nesm"),
    (PLANAR_EXO, DE_LEVA_MALE, 0.33, 0.36, 70.0, "planar"),
    (GENERAL_EXO, OTHER_ARM, 0.42, 0.29, 95.0, "general"),
]
SHAPES = {"exo_mass": (5,), "exo_com_offset": (5, 3), "exo_com_fraction": (5,),
          "exo_inertia_diag": (5, 3), "segment_mass_fraction": (3,),
          "segment_com_fraction": (3,), "segment_gyration": (3, 3), "hand_length_ratio": (),
          "body_mass_kg": (), "gravity": ()}


def _num(x: float) -> float | str:
    """A JSON number, or the driver's spelling of a non-finite one."""
    x = float(x)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _value(v: float | str) -> float:
    return float(v) if not isinstance(v, str) else float(v.replace("inf", "Infinity"))


def _compile(source: Path, flags: list[str], out: Path) -> Path:
    build = subprocess.run(["g++", *flags, "-c", str(source), "-o", str(out)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-4000:]
    assert "warning" not in build.stderr, build.stderr[-4000:]
    return out


def _link(objects: list[Path], out: Path) -> Path:
    link = subprocess.run(["g++", *map(str, objects), "-o", str(out)], capture_output=True,
                          text=True)
    assert link.returncode == 0, link.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> dict[str, Path]:
    """'clones': the library as the runtime builds it (baseline + target_clones), linked with the
    driver; 'folder', 'driver' and 'clones_object' for the tests that build more."""
    require_native_toolchain("controller/tests/dynamics_check")
    folder = tmp_path_factory.mktemp("native_dynamics")
    driver = _compile(DRIVER, DRIVER_FLAGS, folder / "driver.o")
    lib = _compile(LIBRARY, LIBRARY_FLAGS, folder / "dynamics_clones.o")
    return {"folder": folder, "driver": driver, "clones_object": lib,
            "clones": _link([driver, lib], folder / "dynamics_check")}


def single_target(builds: dict[str, Path], march: str) -> Path:
    """The driver with the library's hot functions compiled for `march` alone: one clone's code
    on its own (EXO_DYNAMICS_SINGLE_TARGET)."""
    folder = builds["folder"]
    lib = _compile(LIBRARY, [*LIBRARY_FLAGS, "-DEXO_DYNAMICS_SINGLE_TARGET", f"-march={march}"],
                   folder / f"dynamics_{march}.o")
    return _link([builds["driver"], lib], folder / f"dynamics_check_{march}")


def run_driver(binary: Path, payload: dict, tmp_path: Path, *args: str,
               prefix: tuple[str, ...] = ()) -> str:
    """The driver's stdout for `payload` (written to a file) and options `args`."""
    path = tmp_path / "input.json"
    path.write_text(json.dumps(payload))
    done = subprocess.run([*prefix, str(binary), str(path), *args], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def torques(text: str) -> tuple[np.ndarray, dict]:
    out = json.loads(text)
    return np.array([[_value(v) for v in row] for row in out["tau"]]), out


def trajectory(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint-major (5, n) random motion: angles mostly in the joint ranges' scale, some far out
    (several turns), speeds up to 4 rad/s, accelerations up to 40 rad/s^2."""
    q = rng.uniform(-math.pi, math.pi, (5, n))
    far = rng.random((5, n)) < 0.1
    q[far] = rng.uniform(-30.0, 30.0, far.sum())
    return q, rng.uniform(-4.0, 4.0, (5, n)), rng.uniform(-40.0, 40.0, (5, n))


def payload_of(exo, arm, d3, d5, body_mass, q, qd, qdd, stride=None) -> dict:
    arrays = device_model_arrays(exo, arm, body_mass_kg=body_mass)
    device = {k: v.tolist() for k, v in arrays.items()}
    out = {"device": device, "upper_arm": d3, "forearm": d5,
           **{k: [[_num(x) for x in row] for row in a] for k, a in
              (("q", q), ("qd", qd), ("qdd", qdd))}}
    if stride is not None:
        out["stride"] = stride
    return out


def reference(exo, arm, d3, d5, body_mass, q, qd, qdd) -> tuple[np.ndarray, np.ndarray]:
    """Torques (5, n) as SafePlanner.forward computes them (joint-major (5, B, T), B = 1), and
    whether each sample's ten sin/cos values, as inverse_dynamics_torch takes them, are those
    of `sin_cos` (then the C++ torques must be the same numbers, bit for bit)."""
    t = [torch.as_tensor(a, dtype=F64)[:, None, :] for a in (q, qd, qdd)]
    params = link_components_torch(torch.tensor([[d3]], dtype=F64),
                                   torch.tensor([[d5]], dtype=F64), body_mass, exo, arm)
    tau = inverse_dynamics_torch(*t, params, joint_axis=0)[:, 0, :].numpy()
    angles = t[0].movedim(0, -1)  # how inverse_dynamics_torch slices them
    sin = torch.stack([torch.sin(angles[..., i]) for i in range(5)])[:, 0, :].numpy()
    cos = torch.stack([torch.cos(angles[..., i]) for i in range(5)])[:, 0, :].numpy()
    return tau, np.stack([sin, cos])


def native_sin_cos(binary: Path, x: np.ndarray, tmp_path: Path, prefix=()) -> np.ndarray:
    out = json.loads(run_driver(binary, {"x": [_num(v) for v in x.ravel()]}, tmp_path,
                                "--sin-cos", prefix=prefix))
    return np.stack([np.array([_value(v) for v in out[k]]).reshape(x.shape)
                     for k in ("sin", "cos")])


def test_device_model_arrays_layout() -> None:
    arrays = device_model_arrays(PLANAR_EXO, OTHER_ARM, body_mass_kg=81.5, gravity=9.80665)
    assert {k: v.shape for k, v in arrays.items()} == SHAPES
    assert all(v.dtype == np.float64 for v in arrays.values())
    assert arrays["exo_com_offset"][0].tolist() == [0.0, -0.1, 0.01]
    assert arrays["segment_gyration"][2].tolist() == [0.531, 0.454, 0.335]  # hand row
    assert arrays["segment_com_fraction"].tolist() == [0.5754, 0.4559, 0.7474]
    assert (float(arrays["hand_length_ratio"]), float(arrays["body_mass_kg"]),
            float(arrays["gravity"])) == (0.29, 81.5, 9.80665)


def test_torques_match_the_reference(builds: dict[str, Path], tmp_path: Path) -> None:
    """Every device kernel (nesm, planar, general) on random trajectories, arm lengths in
    [0.2, 0.45] m and body masses 52-110 kg: within 1e-9 Nm everywhere, and identical wherever
    the two implementations' sin/cos agree (the same formulas in the same order)."""
    rng = np.random.default_rng(11)
    worst = 0.0
    for index, (exo, arm, d3, d5, mass, kernel) in enumerate(CASES):
        q, qd, qdd = trajectory(rng, N_SAMPLES)
        stride = N_SAMPLES + 3 if index % 2 else None  # rows apart: the gaps stay untouched
        tau, out = torques(run_driver(builds["clones"], payload_of(
            exo, arm, d3, d5, mass, q, qd, qdd, stride), tmp_path))
        assert out["zero_pattern"] == kernel
        ref, ref_trig = reference(exo, arm, d3, d5, mass, q, qd, qdd)
        assert tau.shape == ref.shape
        worst = max(worst, float(np.abs(tau - ref).max()))
        assert np.abs(tau - ref).max() <= TAU_TOL_NM, (index, np.abs(tau - ref).max())
        same_trig = (native_sin_cos(builds["clones"], q, tmp_path) == ref_trig).all(axis=(0, 1))
        assert same_trig.mean() > 0.1  # enough samples for the exact comparison to say something
        assert np.array_equal(tau[:, same_trig], ref[:, same_trig]), index
    print(f"max |tau_C++ - tau_torch| = {worst:.3g} Nm")


def test_non_finite_and_huge_inputs_stay_in_their_sample(builds: dict[str, Path],
                                                          tmp_path: Path) -> None:
    """NaN and inf inputs give non-finite torques where the reference does, in their own sample
    only; angles far beyond the fast sin/cos range (glibc's then) still give the reference's
    torques; n not a multiple of the block size."""
    rng = np.random.default_rng(5)
    n = 300
    q, qd, qdd = trajectory(rng, n)
    q[2, 3] = math.nan
    qd[0, 140] = math.inf
    qdd[4, 141] = -math.inf
    q[1, 150], q[3, 150] = 1e6, -3.5e7
    q[0, 151], q[4, 151] = 1e300, -1.7e308
    q[:, 152] = -0.0
    case = (DEFAULT_EXO, DE_LEVA_MALE, 0.31, 0.26, 75.0)
    tau, _ = torques(run_driver(builds["clones"], payload_of(*case, q, qd, qdd), tmp_path))
    ref, _ = reference(*case, q, qd, qdd)
    assert np.array_equal(np.isfinite(tau), np.isfinite(ref))
    assert not np.isfinite(tau[:, [3, 140, 141]]).all(axis=0).any()
    bad = np.zeros(n, dtype=bool)
    bad[[3, 140, 141]] = True
    assert np.isfinite(tau[:, ~bad]).all()
    assert np.abs(tau[:, ~bad] - ref[:, ~bad]).max() <= TAU_TOL_NM
    # A block of one sample, and a block boundary (128) crossed by a trajectory of 129.
    for m in (1, 129):
        part, _ = torques(run_driver(builds["clones"], payload_of(*case, q[:, :m], qd[:, :m],
                                                                  qdd[:, :m]), tmp_path))
        assert np.array_equal(part, tau[:, :m], equal_nan=True)


def test_sin_cos_accuracy(builds: dict[str, Path], tmp_path: Path) -> None:
    """< 2 ulp against an extended-precision reference over [-1e3, 1e3] (random angles, and the
    doubles nearest to each multiple of pi/2 there, where the reduction cancels most), within
    4e-16 (relative + absolute) of numpy; glibc's values beyond the fast range; NaN and inf in,
    NaN out."""
    if np.finfo(np.longdouble).nmant < 63:
        pytest.skip("needs x87 extended long double for the reference")
    rng = np.random.default_rng(3)
    k = np.arange(-640, 641, dtype=float) * (math.pi / 2)
    hard = np.concatenate([k, np.nextafter(k, math.inf), np.nextafter(k, -math.inf)])
    tiny = np.array([5e-324, -5e-324, 1e-300, 2.2e-308, 1e-8, -3e-5])
    x = np.concatenate([rng.uniform(-1e3, 1e3, 60_000), rng.uniform(-math.pi, math.pi, 20_000),
                        hard, tiny])
    got = native_sin_cos(builds["clones"], x, tmp_path)
    xl = x.astype(np.longdouble)
    for name, value, exact, fn in (("sin", got[0], np.sin(xl), np.sin),
                                   ("cos", got[1], np.cos(xl), np.cos)):
        ulps = np.abs(value.astype(np.longdouble) - exact) / np.spacing(np.abs(exact.astype(float)))
        assert ulps.max() < 2.0, (name, float(ulps.max()), x[np.argmax(ulps)])
        ref = fn(x)
        assert (np.abs(value - ref) <= 4e-16 * (1.0 + np.abs(ref))).all(), name
    far = np.array([823551.0, -1e6, 3.5e7, 1e15, 1e300, -1.7976931348623157e308])
    special = np.array([math.nan, math.inf, -math.inf, -0.0, 0.0])
    got = native_sin_cos(builds["clones"], np.concatenate([far, special]), tmp_path)
    for value, fn in ((got[0], np.sin), (got[1], np.cos)):
        ref = fn(far.astype(np.longdouble))
        assert (np.abs(value[:far.size] - ref) <= 2 * np.spacing(np.abs(ref.astype(float)))).all()
        assert np.isnan(value[far.size:far.size + 3]).all()
    assert got[:, -2:].tolist() == [[0.0, 0.0], [1.0, 1.0]]


def test_clones_are_bit_identical(builds: dict[str, Path], tmp_path: Path) -> None:
    """The x86-64-v3 clone and the baseline clone of one binary, each picked by glibc's ifunc
    for the CPU it runs on (here, and under qemu as Nehalem: no AVX; as Haswell if this CPU is
    not x86-64-v3), give the same bits, torques and sin/cos. Without qemu: each clone's code
    compiled on its own and run here."""
    rng = np.random.default_rng(8)
    q, qd, qdd = trajectory(rng, 400)
    payloads = [payload_of(DEFAULT_EXO, DE_LEVA_MALE, 0.3, 0.28, 75.0, q, qd, qdd),
                payload_of(GENERAL_EXO, OTHER_ARM, 0.4, 0.3, 90.0, q, qd, qdd)]
    x = {"x": [_num(v) for v in np.concatenate([rng.uniform(-1e3, 1e3, 5_000),
                                                  [1e6, 1e300, math.nan]])]}
    native = json.loads(run_driver(builds["clones"], x, tmp_path, "--sin-cos"))["target"]
    if QEMU is not None:
        runs = {"native": (builds["clones"], ()),
                "Nehalem": (builds["clones"], (QEMU, "-cpu", "Nehalem"))}
        if native != "x86-64-v3":
            runs["Haswell"] = (builds["clones"], (QEMU, "-cpu", "Haswell"))
    else:
        runs = {"x86-64": (single_target(builds, "x86-64"), ())}
        if native == "x86-64-v3":
            runs["x86-64-v3"] = (single_target(builds, "x86-64-v3"), ())
    outputs, targets = {}, set()
    for name, (binary, prefix) in runs.items():
        texts = [run_driver(binary, p, tmp_path, prefix=prefix) for p in payloads]
        texts.append(run_driver(binary, x, tmp_path, "--sin-cos", prefix=prefix))
        targets.add(json.loads(texts[-1])["target"].split(" ")[0])
        outputs[name] = [re.sub(r'"target":"[^"]*"', "", t) for t in texts]
    first = next(iter(outputs.values()))
    for name, texts in outputs.items():
        assert texts == first, name
    if targets != {"default", "x86-64-v3"}:
        pytest.skip(f"only {sorted(targets)} could run here (no qemu-x86_64, CPU not x86-64-v3)")


def test_v3_clone_is_vectorised_four_wide(builds: dict[str, Path]) -> None:
    """The x86-64-v3 clone of inverse_dynamics works on ymm registers (4 doubles), the baseline
    clone on no AVX register at all (it must run on any x86-64)."""
    if shutil.which("objdump") is None:
        pytest.skip("objdump (binutils) is not installed")
    dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(builds["clones_object"])],
                         capture_output=True, text=True, check=True).stdout
    bodies = dict(re.findall(r"<(_ZN3exo16inverse_dynamics\S*)>:\n(.*?)(?:\n\n|\Z)", dis,
                             flags=re.S))
    v3 = [body for name, body in bodies.items() if name.endswith(".arch_x86_64_v3")]
    default = [body for name, body in bodies.items() if name.endswith(".default")]
    assert len(v3) == 1 and len(default) == 1, sorted(bodies)
    assert "ymm" in v3[0] and "vmulpd" in v3[0]
    assert "mulpd" in default[0]  # SSE2, two doubles wide
    assert not re.search(r"^\s*[0-9a-f]+:\s+v[a-z]", default[0], flags=re.M)  # no VEX (AVX) code


def test_bench_mode_reports_latency(builds: dict[str, Path], tmp_path: Path) -> None:
    case = payload_of(DEFAULT_EXO, DE_LEVA_MALE, 0.3, 0.27, 75.0, *trajectory(
        np.random.default_rng(1), 1))
    text = run_driver(builds["clones"], case, tmp_path, "--bench", "20", "--samples", "500")
    fields = dict(re.findall(r"(\w+)=(\S+)", text))
    assert fields["samples"] == "500" and fields["iterations"] == "20"
    assert fields["zero_pattern"] == "nesm"
    assert 0 < float(fields["median_us"]) <= float(fields["p99_us"])
