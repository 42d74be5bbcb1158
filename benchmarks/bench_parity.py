"""Export parity: the old way (request by request through the interpreted `.pt2`) against the new
(one reference pass that also chains, the compiled AOTI package in fresh children), same run.

On the real artifact (``data/planner``, from `dvc repro`) and the real requests (evaluation
positions x GCA subjects, each task's subtasks chained), a sample of `SAMPLE_BATCHES` batches
per task (`export.parity_chunk` position x arm rows each) is checked both ways, alternately, twice:

- ``old``: `chained_requests` (the eager planner, to chain) then `parity_fresh_process` (the
  eager reference beside the `.pt2` program run by `torch.export`'s interpreter in a fresh
  process), what the export stage did before issue 18;
- ``new``: `chained_parity` with the export params (`parity_jobs` threads, the AOTI package on
  every request, the `.pt2` on every `parity_pt2_every`-th batch).

Reported: seconds per 1,000 requests each way (median of the repeats and both runs), their ratio,
and both extrapolated to the stage's full request count. The machine is shared: the ratio within
one run is the figure to read; absolute seconds move with the load (``load_avg``).
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_BATCHES = 2  # per task
REPEATS = 2


def _setup() -> dict[str, Any]:
    from pipeline.cli import load_all_params
    from pipeline.core.tasks import TASKS
    from pipeline.export import freeze, stage
    from pipeline.planner import artifact
    from pipeline.planner.envelope import SafePlanner, rest_postures
    from pipeline.planner.runtime import planner_from_params, rest_posture_from_params

    params = load_all_params(ROOT / "params.yaml")
    paths = params.paths.under(ROOT)
    inputs = stage.load_inputs(paths)
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"],
                                  params).eval()
    if params.export.maps_dtype != "float64":  # as the artifact
        planner.maps = planner.maps.to(getattr(torch, params.export.maps_dtype))
    subtasks = list(planner.subtasks)
    out_dir = paths["planner"]
    manifest = artifact.read_manifest(out_dir)
    env = SafePlanner(planner, envelope_from_manifest(manifest), 1.0 / planner.rate_hz).eval()
    gca = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)
    rest = rest_postures(rest_posture_from_params(params, inputs["demos"]), gca)
    plan, n_total = [], 0
    for task_id, task in TASKS.items():
        ids = [subtasks.index(s.id) for s in task.subtasks if s.id in subtasks]
        ctx = stage.task_contexts(inputs["eval_positions"], task_id)
        batches = freeze.chained_batches(ids, ctx, gca, rest, params.export.parity_chunk)
        n_total += len(ctx) * len(gca) * len(ids)
        plan.append((ids, batches[:SAMPLE_BATCHES]))
    return {"freeze": freeze, "safe": env, "planner": planner, "plan": plan,
            "n_total": n_total, "gca": gca, "export": params.export,
            "pt2": out_dir / artifact.PT2_FILE, "aoti": out_dir / artifact.AOTI_FILE}


def envelope_from_manifest(manifest: dict[str, Any]):
    """The envelope the artifact was frozen with, from its manifest (JSON floats round-trip)."""
    import numpy as np

    from pipeline.planner.envelope import Envelope

    def unjson(value: Any) -> Any:  # "inf" is how the manifest writes infinity
        if isinstance(value, list):
            return [unjson(v) for v in value]
        return np.inf if value == "inf" else value

    fields = {}
    for key, value in manifest["envelope"].items():
        if not isinstance(value, list):
            fields[key] = float(unjson(value))
        else:
            fields[key] = np.asarray(unjson(value), dtype=bool if key == "context_used" else float)
    return Envelope(**fields)


def _old(s: dict[str, Any]) -> tuple[float, Any]:
    freeze = s["freeze"]
    start = time.perf_counter()
    parts = []
    for ids, batches in s["plan"]:
        for b in batches:
            parts.append(freeze.chained_requests(s["planner"], ids, b.contexts, b.arms, b.starts,
                                                 chunk=len(b.contexts)))
    requests = tuple(torch.cat([p[k] for p in parts]) for k in range(5))
    result = freeze.parity_fresh_process(s["pt2"], s["safe"], requests, s["export"].parity_chunk)
    return time.perf_counter() - start, result


def _new(s: dict[str, Any]) -> tuple[float, Any]:
    freeze = s["freeze"]
    batches = [b for _, bs in s["plan"] for b in bs]
    start = time.perf_counter()
    checked = freeze.chained_parity(s["safe"], batches, s["pt2"], s["aoti"],
                                    jobs=s["export"].parity_jobs,
                                    pt2_sample_every=s["export"].parity_pt2_every)
    return time.perf_counter() - start, checked.result


def run() -> dict[str, Any]:
    torch.set_num_threads(1)
    s = _setup()
    per_k: dict[str, list[float]] = {"old": [], "new": []}
    results: dict[str, Any] = {}
    for _ in range(REPEATS):
        for name, fn in (("old", _old), ("new", _new)):
            seconds, res = fn(s)
            results[name] = res
            per_k[name].append(1000 * seconds / res.n_rows)
    med = {k: statistics.median(v) for k, v in per_k.items()}
    new = results["new"]
    return {
        "requests_sampled": new.n_rows,
        "new_max_abs_q_rad": new.max_abs_q_rad,
        "new_n_status_mismatch": new.n_valid_mismatch,
        "new_n_refused": new.n_refused,
        "old_n_refused": results["old"].n_refused,
        "both_passed": bool(all(r.n_valid_mismatch == 0 and r.max_abs_q_rad <= 1e-6
                                for r in results.values())),
        "requests_in_stage": s["n_total"],
        "old_s_per_1000_requests": [round(v, 2) for v in per_k["old"]],
        "new_s_per_1000_requests": [round(v, 2) for v in per_k["new"]],
        "speedup_new_vs_old": round(med["old"] / med["new"], 2),
        "old_extrapolated_stage_parity_s": round(med["old"] * s["n_total"] / 1000, 1),
        "new_extrapolated_stage_parity_s": round(med["new"] * s["n_total"] / 1000, 1),
        "parity_jobs": s["export"].parity_jobs,
        "load_avg": [round(x, 2) for x in os.getloadavg()],
    }
