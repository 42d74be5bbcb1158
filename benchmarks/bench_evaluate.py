"""Evaluate: the baselines batched over positions vs one position at a time; one plan call per
method (DMP planner vs IK inverse Jacobian, when the trained planner exists); the stage's wall
time and peak memory on the current data (when `data/models/networks.pt` exists)."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.timing import median_seconds
from pipeline.core import kinematics as kin
from pipeline.evaluate import baselines as bl

PHYS = np.deg2rad(np.array([[-95.0, 10.0], [-110.0, 10.0], [-80.0, 35.0], [-5.0, 140.0],
                            [-95.0, 95.0]]))
N_POSITIONS = 238
DURATION_S = 1.0
RATE_HZ = 1000.0


def _problem(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    rest = np.array([0.30, -0.05, -0.25])
    q0 = kin.inverse_kinematics_swivel(np.tile(rest, (n, 1)), 0.35, 0.30, 0.30, kin.PALM_DOWN)
    target = np.stack([rng.uniform(0.32, 0.44, n), rng.uniform(-0.2, 0.08, n),
                       np.full(n, -0.25)], -1)
    return q0, target, np.tile(kin.PALM_LEFT, (n, 1))


def _baselines() -> dict:
    q0, target, palm = _problem(N_POSITIONS)

    def ikj(sl: slice):
        return bl.ik_inverse_jacobian(q0[sl], target[sl], palm[sl], 0.30, 0.30, DURATION_S,
                                      RATE_HZ, 20.0, 20.0)

    def swivel(sl: slice):
        return bl.ik_swivel(q0[sl], target[sl], palm[sl], 0.30, 0.30, DURATION_S, RATE_HZ,
                            np.deg2rad(30.0), PHYS)

    out = {}
    for name, fn, reps in (("ik_jacobian", ikj, 3), ("ik_swivel", swivel, 10)):
        batched = median_seconds(lambda fn=fn: fn(slice(None)), reps, 1)
        single = median_seconds(lambda fn=fn: fn(slice(0, 1)), reps * 3, 1)
        out[f"{name}_{N_POSITIONS}_positions_batched_s"] = batched
        out[f"{name}_one_position_s"] = single
        out[f"{name}_loop_estimate_s"] = single * N_POSITIONS
        out[f"{name}_speedup_batched_vs_loop"] = single * N_POSITIONS / batched
    return out


def _planner_cycle() -> dict:
    """One plan call (subtask 1-1, one position) of the trained planner vs IK inverse Jacobian."""
    nets = Path("data/models/networks.pt")
    if not nets.is_file():
        return {"planner_cycle": "skipped: data/models/networks.pt not found"}
    import pandas as pd

    from pipeline.planner.build import build_planner

    torch.set_num_threads(1)
    scene = json.loads(Path("data/sim/scene/scene.json").read_text())
    planner = build_planner(pd.read_parquet("data/fit/basis.parquet"),
                            torch.load(nets, map_location="cpu", weights_only=True), scene)
    idx = torch.tensor([planner.subtasks.index("1-1")])
    q0, target, palm = _problem(1)
    ctx = torch.zeros(1, 6, dtype=torch.float64)
    ctx[0, :3] = torch.as_tensor(target[0] - np.asarray(scene["grasp_offset"]["glass"]))
    arm = torch.tensor([[0.30, 0.30]], dtype=torch.float64)
    qs = torch.as_tensor(q0, dtype=torch.float64)

    def dmp_call():
        with torch.no_grad():
            return planner(idx, ctx, arm, qs)

    tau = float(planner.tau[idx[0]])
    dmp_s = median_seconds(dmp_call, 200, 10)
    ikj_s = median_seconds(lambda: bl.ik_inverse_jacobian(q0, target, palm, 0.30, 0.30, tau,
                                                          planner.rate_hz, 20.0, 20.0), 5, 1)
    return {"dmp_plan_call_ms": dmp_s * 1e3, "ik_jacobian_plan_call_ms": ikj_s * 1e3,
            "ratio_ik_jacobian_over_dmp": ikj_s / dmp_s, "paper_ratio": 18.0,
            "subtask_duration_s": tau}


def _stage() -> dict:
    if not Path("data/models/networks.pt").is_file():
        return {"stage": "skipped: no trained planner"}
    # The stage runs in a scratch directory that sees the workspace's data/ and params.yaml: it
    # writes only under reports/, so the workspace's reports (and dvc status) stay as they are.
    with tempfile.TemporaryDirectory(prefix="exo-lbd-bench-evaluate-") as scratch:
        work = Path(scratch)
        (work / "data").symlink_to(Path("data").resolve())
        (work / "params.yaml").symlink_to(Path("params.yaml").resolve())
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pipeline", "evaluate"], capture_output=True,
                              text=True, cwd=work)
        wall = time.perf_counter() - start
        written = (work / "reports/evaluation.json").is_file()
    if proc.returncode == 0 and not written:
        raise RuntimeError("evaluate ran but wrote no reports/evaluation.json in its directory")
    if proc.returncode != 0:
        raise RuntimeError(f"evaluate failed: {proc.stderr[-2000:]}")
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"stage_wall_s": wall, "stage_target_s": 120.0, "stage_peak_rss_mib": peak_kib / 1024}


def run() -> dict:
    return {**_baselines(), **_planner_cycle(), **_stage()}
