"""Cycle time of the planner runtime: one subtask, all joints, request -> checked trajectory.

Measured on `data/planner/` (or ``$EXO_LBD_PLANNER_DIR``) with one thread:
- C++, ``controller/`` (``exo::Planner::plan_into``, timed inside ``exo_plan --bench``): the
  median of the quietest of `BLOCKS` blocks, then p50/p99/p99.9/max over `CPP_CALLS`
  consecutive calls on a quiet machine and again with the other core busy (`busy_loop`), and
  the median of each part of a plan (request checks, networks + adaptation, rollout, range and
  velocity checks, acceleration, torque, outputs);
- Python, the binding (`pipeline.planner.native.NativePlanner.plan_batch`, batch 1: the same C++
  behind ctypes);
- the pipeline's own planner behind its envelope (`SafePlanner`, torch eager, batch 1 and per
  row of a batch of 128), the reference the export's parity runs;
beside the IK inverse-Jacobian baseline (`pipeline.evaluate.baselines.ik_inverse_jacobian`,
batched numpy, the Euler loop over the same grid and duration) in the same run, with ratios.
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.timing import median_seconds
from pipeline.cli import load_all_params
from pipeline.core import kinematics as kin
from pipeline.core.tasks import SUBTASKS, palm_direction
from pipeline.evaluate import baselines as bl
from pipeline.planner import artifact
from pipeline.planner.native import NativePlanner

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "build" / "controller"
TIMED_SUBTASK = "1-1"
# The CPU is shared: each median is the smallest of BLOCKS medians, so a burst of load from
# another process inflates one block, not the figure. The tails are not filtered.
BLOCKS = 5
CPP_CALLS = 100_000
PARTS = ("request_checks", "networks_adaptation", "rollout", "range_velocity_checks",
         "acceleration", "torque", "outputs")


def _quiet_median(fn, repeats: int) -> float:
    return min(median_seconds(fn, repeats=repeats, warmup=20) for _ in range(BLOCKS))


def _example(frozen: artifact.FrozenPlanner) -> list[np.ndarray]:
    ex = frozen.manifest["example_request"]
    return [np.asarray([ex[k]]) for k in ("subtask_index", "context", "arm_lengths", "q_start",
                                          "qd_start")]


def _build() -> None:
    subprocess.run(["cmake", "-S", str(REPO / "controller"), "-B", str(BUILD),
                    "-DCMAKE_BUILD_TYPE=Release"], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(BUILD), "-j2"], check=True, capture_output=True)


def _cpp_bench(artifact_dir: Path, iterations: int) -> dict[str, float]:
    """exo_plan --example --bench figures [µs]: median, p99, p999, max and the parts."""
    out = subprocess.run([str(BUILD / "exo_plan"), str(artifact_dir), "--example", "--bench",
                          str(iterations)], capture_output=True, text=True, timeout=3600)
    if "cycle_us_median=" not in out.stderr:
        raise RuntimeError(f"exo_plan failed ({out.returncode}): {out.stderr[-2000:]}")
    fields = {}
    for line in out.stderr.splitlines():
        for kv in line.replace("cycle_us_median", "median").replace("parts_us:", "").split():
            key, _, value = kv.partition("=")
            fields[key] = float(value)
    return fields


def _spin(stop) -> None:  # the other core busy: a pure CPU loop
    x = 0
    while not stop.is_set():
        x += 1


def busy_loop(fn):
    """`fn()` while another process keeps one core busy."""
    stop = multiprocessing.Event()
    proc = multiprocessing.Process(target=_spin, args=(stop,), daemon=True)
    proc.start()
    try:
        time.sleep(0.2)
        return fn()
    finally:
        stop.set()
        proc.join(5)


def run() -> dict:
    torch.set_num_threads(1)
    artifact_dir = Path(os.environ.get("EXO_LBD_PLANNER_DIR", REPO / "data" / "planner"))
    if not (artifact_dir / artifact.MANIFEST_FILE).is_file():
        raise FileNotFoundError(f"{artifact_dir}: no planner artifact; run `dvc repro export` "
                                "first or set EXO_LBD_PLANNER_DIR")
    _build()
    frozen = artifact.load_planner(artifact_dir)
    req = _example(frozen)
    plan = frozen(*req)
    n_valid, status = plan.n_valid, plan.status
    blocks = [_cpp_bench(artifact_dir, 2000) for _ in range(BLOCKS)]
    quiet = min(blocks, key=lambda b: b["median"])
    tails = _cpp_bench(artifact_dir, CPP_CALLS)
    busy = busy_loop(lambda: _cpp_bench(artifact_dir, CPP_CALLS))
    with NativePlanner(artifact_dir) as native:
        binding_s = _quiet_median(lambda: native.plan_batch(*req), 2000)

    # The pipeline's planner behind its envelope, as the export's parity runs it.
    from pipeline.export import stage
    from pipeline.planner.build import planner_from_params
    from pipeline.planner.envelope import SafePlanner
    from pipeline.planner.executability import body_from_params
    from pipeline.planner.rest import rest_posture_from_params

    params = load_all_params(REPO / "params.yaml")
    inputs = stage.load_inputs(params.paths)
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"],
                                  params).eval()
    env = stage.envelope_from_training(params, planner, inputs,
                                       rest_posture_from_params(params, inputs["demos"]))
    safe = SafePlanner(planner, env, 1.0 / planner.rate_hz, body_from_params(params)).eval()
    treq = [torch.as_tensor(x) for x in req]
    batch = [t.repeat(128, *([1] * (t.dim() - 1))) for t in treq]
    with torch.no_grad():
        python_one_s = _quiet_median(lambda: safe(*treq), 20)
        python_row_s = min(median_seconds(lambda: safe(*batch), repeats=3, warmup=1)
                           for _ in range(2)) / 128

    # Baseline: the same subtask, start, duration and grid, planned by inverse-Jacobian IK.
    ev = params.evaluate
    rate = float(frozen.manifest["time_grid"]["rate_hz"])
    duration = (int(n_valid[0]) - 1) / rate
    q0 = req[3]
    arm = req[2][0]
    target = kin.wrist_position(q0, arm[0], arm[1]) + np.array([[0.10, 0.05, 0.05]])
    palm = palm_direction(SUBTASKS[TIMED_SUBTASK].palm)[None]
    ik_s = median_seconds(lambda: bl.ik_inverse_jacobian(
        q0, target, palm, arm[0], arm[1], duration, rate, ev.ik_gain_position,
        ev.ik_gain_orientation, ev.ik_max_condition), repeats=7, warmup=1)
    cpp_us, ik_us = quiet["median"], ik_s * 1e6
    return {
        "artifact": str(artifact_dir),
        "artifact_bytes": sum(p.stat().st_size for p in artifact_dir.iterdir()),
        "subtask": frozen.subtasks[int(req[0][0])],
        "samples": int(n_valid[0]),
        "rate_hz": rate,
        "request_status": int(status[0]),
        "cpp_us_median": cpp_us,
        "cpp_parts_us_median": {k: quiet[k] for k in PARTS},
        "cpp_calls": CPP_CALLS,
        "cpp_us_p50": tails["median"],
        "cpp_us_p99": tails["p99"],
        "cpp_us_p999": tails["p999"],
        "cpp_us_max": tails["max"],
        "cpp_busy_core_us_p50": busy["median"],
        "cpp_busy_core_us_p99": busy["p99"],
        "cpp_busy_core_us_p999": busy["p999"],
        "cpp_busy_core_us_max": busy["max"],
        "python_binding_us_median": binding_s * 1e6,
        "python_pipeline_planner_us_median": python_one_s * 1e6,
        "python_pipeline_planner_us_per_row_of_128": python_row_s * 1e6,
        "target_cpp_us": 100.0,
        "stretch_cpp_us": 60.0,
        "baseline_ik_inverse_jacobian_us_median": ik_us,
        "speedup_cpp_vs_ik": ik_us / cpp_us,
        "speedup_binding_vs_ik": ik_us / (binding_s * 1e6),
    }
