"""Cycle time of the frozen planner: one subtask, all joints, object position -> trajectory.

Measured on `data/planner/` (or ``$EXO_LBD_PLANNER_DIR``) with one thread:
- Python, the `torch.export` program (``torch.export.load(planner.pt2).module()``), batch 1;
- Python, the AOTInductor package (``torch._inductor.aoti_load_package``), batch 1;
- C++, ``controller/`` (the exo_planner library's checked ``plan()``, timed inside exo_plan):
  the median, and p50/p99/p99.9/max over `CPP_CALLS` consecutive calls (the tails a 1 kHz loop
  would see if it planned inline; docs/artifact.md's double buffer keeps them out of the loop);
beside the IK inverse-Jacobian baseline (`pipeline.evaluate.baselines.ik_inverse_jacobian`, batched
numpy, the Euler loop over the same grid and duration) in the same run, with the ratios.

The `.pt2` module runs as a Python-interpreted FX graph (one Python call per node), so it is the
slow Python path; the AOTI package is what a latency-bound Python or C++ caller should use.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import torch

from benchmarks.timing import median_seconds
from pipeline.cli import load_all_params
from pipeline.core import kinematics as kin
from pipeline.core.tasks import SUBTASKS, palm_direction
from pipeline.evaluate import baselines as bl
from pipeline.planner import artifact

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "build" / "controller"
TIMED_SUBTASK = "1-1"
# The CPU is shared: each median is the smallest of BLOCKS medians, so a burst of load from
# another process inflates one block, not the figure. The tails are not filtered.
BLOCKS = 5
CPP_CALLS = 100_000


def _quiet_median(fn, repeats: int) -> float:
    return min(median_seconds(fn, repeats=repeats, warmup=20) for _ in range(BLOCKS))


def _request(frozen: artifact.FrozenPlanner) -> tuple[torch.Tensor, ...]:
    """An accepted batch-1 request of TIMED_SUBTASK: the centre of its envelope."""
    env = frozen.manifest["envelope"]
    s = frozen.subtasks.index(TIMED_SUBTASK)
    used = np.asarray(env["context_used"][s])
    ctx = (np.asarray(env["context_low"][s]) + np.asarray(env["context_high"][s])) / 2 * used
    q0 = (np.asarray(env["start_low"][s]) + np.asarray(env["start_high"][s])) / 2
    arm = (np.asarray(env["arm_low"]) + np.asarray(env["arm_high"])) / 2
    return tuple(torch.tensor(a).reshape(1, -1) if a.ndim else torch.tensor([s])
                 for a in (np.array(s), ctx, arm, q0, np.zeros(5)))


def _cpp_cycle_us(artifact_dir: Path, req: tuple[torch.Tensor, ...], iterations: int
                  ) -> dict[str, float]:
    """exo_plan's --bench figures [µs]: median, p99, p999, max over `iterations` calls."""
    if not (BUILD / "exo_plan").is_file():
        subprocess.run(["cmake", "-S", str(REPO / "controller"), "-B", str(BUILD),
                        f"-DCMAKE_PREFIX_PATH={torch.utils.cmake_prefix_path}"],
                       check=True, capture_output=True)
        subprocess.run(["cmake", "--build", str(BUILD), "-j1"], check=True, capture_output=True)
    index, ctx, arm, q0, qd0 = (t.flatten() for t in req)
    argv = [str(BUILD / "exo_plan"), str(artifact_dir), "--subtask-index", str(int(index[0])),
            "--context", *map(repr, ctx.tolist()), "--arm", *map(repr, arm.tolist()),
            "--q-start", *map(repr, q0.tolist()), "--qd-start", *map(repr, qd0.tolist()),
            "--bench", str(iterations)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(argv, capture_output=True, text=True, check=False, env=env,
                         timeout=3600)
    if "cycle_us_median=" not in out.stderr:
        raise RuntimeError(f"exo_plan failed ({out.returncode}): {out.stderr[-2000:]}")
    line = out.stderr.split("cycle_us_median=")[1].split("\n")[0]
    fields = dict(kv.split("=") for kv in f"median={line}".split() if "=" in kv)
    return {k: float(fields[k]) for k in ("median", "p99", "p999", "max")}


def rollout_map_shape(manifest: dict) -> tuple[int, int]:
    """(rows, columns) of the rollout maps one plan multiplies: the 5 joints' start, goal,
    start-velocity and kernel responses (N_max + 3 rows each) over positions and velocities
    (2 T_max)."""
    consts = manifest["dmp_constants"]
    n_max = max(int(j["n_kernels"]) for s in consts.values() for j in s.values())
    t_max = max(int(n) for n in manifest["time_grid"]["n_valid"].values())
    return len(manifest["joints"]) * (n_max + 3), 2 * t_max


def stream_floor_us(rows: int, cols: int, dtype: torch.dtype = torch.float32) -> float:
    """What reading the rollout maps once costs on this machine [µs]: MKL's GEMV (`torch.mm`, one
    thread) of a (1, rows) x (rows, cols) product in the maps' dtype — the bytes and
    multiply-adds of one plan's rollout — minus the same call on 8 columns (its overhead)."""
    gen = torch.Generator().manual_seed(0)
    maps = torch.randn(rows, cols, generator=gen, dtype=dtype)
    narrow = maps[:, :8].contiguous()
    coeffs = torch.randn(1, rows, generator=gen, dtype=dtype)
    out, out_narrow = torch.empty(1, cols, dtype=dtype), torch.empty(1, 8, dtype=dtype)
    full = _quiet_median(lambda: torch.mm(coeffs, maps, out=out), 2000)
    call = _quiet_median(lambda: torch.mm(coeffs, narrow, out=out_narrow), 2000)
    return max(full - call, 0.0) * 1e6


def run() -> dict:
    torch.set_num_threads(1)
    artifact_dir = Path(os.environ.get("EXO_LBD_PLANNER_DIR", REPO / "data" / "planner"))
    if not (artifact_dir / artifact.MANIFEST_FILE).is_file():
        raise FileNotFoundError(f"{artifact_dir}: no planner artifact; run `dvc repro export` "
                                "first or set EXO_LBD_PLANNER_DIR")
    frozen = artifact.load_planner(artifact_dir)
    req = _request(frozen)
    status = int(frozen(*req)[3][0])
    n_valid = int(frozen(*req)[2][0])
    python_s = _quiet_median(lambda: frozen(*req), 300)

    aoti = artifact.load_planner(artifact_dir, backend="aoti")
    aoti_s = _quiet_median(lambda: aoti.module(*req), 1000)
    cpp_us = min(_cpp_cycle_us(artifact_dir, req, 2000)["median"] for _ in range(BLOCKS))
    tails = _cpp_cycle_us(artifact_dir, req, CPP_CALLS)

    # Baseline: the same subtask, start, duration and grid, planned by inverse-Jacobian IK.
    params = load_all_params(REPO / "params.yaml")
    ev = params.evaluate
    rate = float(frozen.manifest["time_grid"]["rate_hz"])
    duration = (n_valid - 1) / rate
    q0 = req[3].numpy()
    arm = req[2][0].numpy()
    target = kin.wrist_position(q0, arm[0], arm[1]) + np.array([[0.10, 0.05, 0.05]])
    palm = palm_direction(SUBTASKS[TIMED_SUBTASK].palm)[None]
    ik_s = median_seconds(lambda: bl.ik_inverse_jacobian(
        q0, target, palm, arm[0], arm[1], duration, rate, ev.ik_gain_position,
        ev.ik_gain_orientation, ev.ik_max_condition), repeats=7, warmup=1)

    py_us, aoti_us, ik_us = python_s * 1e6, aoti_s * 1e6, ik_s * 1e6
    rows, cols = rollout_map_shape(frozen.manifest)
    maps_dtype = getattr(torch, frozen.manifest.get("maps_dtype", "float64"))
    floor_us = stream_floor_us(rows, cols, maps_dtype)
    return {
        "artifact": str(artifact_dir),
        "artifact_bytes": sum(int(f["bytes"]) for f in frozen.manifest["files"].values()),
        "cpu_baseline": frozen.manifest["cpu_baseline"]["name"],
        "cpp_calls": CPP_CALLS,
        "cpp_us_p50": tails["median"],
        "cpp_us_p99": tails["p99"],
        "cpp_us_p999": tails["p999"],
        "cpp_us_max": tails["max"],
        "subtask": TIMED_SUBTASK,
        "samples": n_valid,
        "rate_hz": rate,
        "request_status": status,
        "python_export_us_median": py_us,
        "python_aoti_us_median": aoti_us,
        "cpp_aoti_us_median": cpp_us,
        "target_python_us": 100.0,  # met, if at all, by the AOTI package called from Python
        "target_cpp_us": 50.0,  # C++ median (issue 17)
        # The rollout alone reads this many bytes per plan; streaming them once through the best
        # GEMV here (MKL) takes `rollout_stream_floor_us`, whatever the rest of the plan costs.
        "rollout_map_bytes": rows * cols * maps_dtype.itemsize,
        "rollout_stream_floor_us": floor_us,
        "baseline_ik_inverse_jacobian_us_median": ik_us,
        "speedup_python_export_vs_ik": ik_us / py_us,
        "speedup_python_aoti_vs_ik": ik_us / aoti_us,
        "speedup_cpp_vs_ik": ik_us / cpp_us,
        "target_speedup": 100.0,
    }
