"""Stage `export`: the planner behind its safety envelope, as a description, in `data/planner/`.

Reads ``data/fit/`` (basis, demonstrated starts), ``data/models/networks.pt``,
``<paths.recordings>/scene/`` (scene, training/evaluation positions, GCA subjects),
``params.yaml`` and, if present, ``reports/evaluation.json``. Writes, whole or not at all, and
only once the parity check has passed (built in a temporary sibling, `pipeline.core.atomic`):

- ``data/planner/planner.safetensors`` every array of the description (planner.description)
- ``data/planner/manifest.json``     what the artifact is (schema, dims, grid, settings, arrays,
                                     status codes, provenance) and the arrays file's SHA-256
- ``data/planner/SHA256SUMS``        ``sha256sum -c --strict`` list of both files
- ``reports/export.json``            parity of the C++ runtime against the pipeline's planner on
                                     every evaluation x GCA request and the replan set, sizes,
                                     hashes, timings
- ``reports/rerun/export.rrd``       artifact trajectories beside the pipeline's at sample positions
"""

from __future__ import annotations

import json
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.core import kinematics as kin
from pipeline.core.atomic import atomic_dir, atomic_write_text
from pipeline.core.logs import progress
from pipeline.core.params import Paths, stage_sections
from pipeline.core.schema import read_json_object, read_parquet_table
from pipeline.core.stage_cli import start_stage
from pipeline.core.tasks import OBJECT_COLUMNS, SUBTASKS, TASKS
from pipeline.export import freeze, recording
from pipeline.export.errors import ExportInputError, ExportParityError
from pipeline.export.params import SECTIONS
from pipeline.planner import artifact, description
from pipeline.planner.build import planner_from_params
from pipeline.planner.envelope import (
    CONTEXT_WIDTH,
    Envelope,
    SafePlanner,
    build_envelope,
    rest_postures,
)
from pipeline.planner.executability import body_from_params, limits_from_params
from pipeline.planner.native import NativePlanner
from pipeline.planner.params import SECTIONS as PLANNER_SECTIONS
from pipeline.planner.rest import rest_posture_from_params

STAGE = "export"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "subject", "limits", "planner", "executability", "export", "rerun", "paths")
log = logging.getLogger(f"pipeline.{STAGE}")


def _parquet(path: Path, columns: list[str]) -> pd.DataFrame:
    return read_parquet_table(path, columns, ExportInputError)


def load_inputs(paths: Paths) -> dict[str, Any]:
    scene_dir = paths["recordings"] / "scene"
    scene = read_json_object(scene_dir / "scene.json", ExportInputError)
    obj_cols = list(OBJECT_COLUMNS)
    nets_path = paths["models"] / "networks.pt"
    if not nets_path.is_file():
        raise ExportInputError(f"{nets_path}: not found (run `train` first)")
    evaluation = paths["reports"] / "evaluation.json"
    return {
        "scene": scene,
        "basis": _parquet(
            paths["fit"] / "basis.parquet",
            ["subtask", "joint", "tau", "alpha_x", "alpha_q", "beta_q", "mode", "n_kernels",
             "centres", "widths"],
        ),
        "demos": _parquet(paths["fit"] / "dmp.parquet", ["trial_id", "subtask", "joint", "q0"]),
        # Untrusted input: tensors and plain containers only, no pickled code.
        "networks": torch.load(nets_path, map_location="cpu", weights_only=True),
        "train_positions": _parquet(
            scene_dir / "train_positions.parquet", ["task", "position_index", *obj_cols]
        ),
        "eval_positions": _parquet(
            scene_dir / "eval_positions.parquet", ["task", "position_index", *obj_cols]
        ),
        "subjects": _parquet(
            scene_dir / "gca_subjects.parquet", ["subject_id", "upper_arm_m", "forearm_m"]
        ),
        "evaluation": json.loads(evaluation.read_text()) if evaluation.is_file() else None,
    }


def task_contexts(positions: pd.DataFrame, task_id: str) -> np.ndarray:
    """Zero-padded contexts (P, 6) of one task's positions, in position order [m]."""
    rows = positions[positions["task"] == task_id].sort_values("position_index")
    cols = TASKS[task_id].context_columns()
    ctx = np.zeros((len(rows), CONTEXT_WIDTH))
    ctx[:, : len(cols)] = rows[cols].to_numpy(float)
    if not np.all(np.isfinite(ctx)):
        raise ExportInputError(f"positions of task {task_id}: NaN in {cols}")
    return ctx


def demo_starts(demos: pd.DataFrame, subtask: str) -> np.ndarray:
    """Demonstrated start joints (M, 5) of one subtask (data/fit/dmp.parquet q0)."""
    wide = demos[demos["subtask"] == subtask].pivot_table(
        index="trial_id", columns="joint", values="q0"
    )
    missing = [j for j in kin.JOINTS if j not in wide.columns]
    if missing:
        raise ExportInputError(f"data/fit/dmp.parquet: subtask {subtask} lacks q0 of {missing}")
    return wide[list(kin.JOINTS)].dropna().to_numpy(float)


def arm_range(params, subjects: pd.DataFrame) -> np.ndarray:
    """(2, 2) [m] rows upper arm, forearm: params, else the GCA range with the volunteer."""
    ep = params.export
    out = np.zeros((2, 2))
    volunteer = (params.subject.upper_arm_m, params.subject.forearm_m)
    for k, (name, col) in enumerate(
        (("upper_arm_range_m", "upper_arm_m"), ("forearm_range_m", "forearm_m"))
    ):
        given = getattr(ep, name)
        if given is not None:
            out[k] = given
        else:
            values = np.append(subjects[col].to_numpy(float), volunteer[k])
            out[k] = values.min(), values.max()
    return out + np.array([-1.0, 1.0]) * ep.arm_length_margin_m


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, {**SECTIONS, **PLANNER_SECTIONS}))
    paths = params.paths
    torch.set_num_threads(1)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    inputs = load_inputs(paths)
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"],
                                  params).eval()
    subtasks = list(planner.subtasks)
    log.info("planner: %d subtasks, %d samples at %.0f Hz", len(subtasks), planner.n_samples,
             planner.rate_hz)
    rest_q = rest_posture_from_params(params, inputs["demos"])
    env = envelope_from_training(params, planner, inputs, rest_q)
    # The one device model (`limits` + `executability`): the envelope's thresholds above and
    # its torque check's inertias here are the ones evaluate scores executability with.
    safe = SafePlanner(planner, env, 1.0 / planner.rate_hz, body_from_params(params)).eval()
    timing["envelope_s"] = time.perf_counter() - t0

    # The artifact is built in a temporary sibling and appears at `final_dir` only after the
    # runtime loaded it and parity passed: a failed or killed export leaves nothing a
    # controller could load.
    with atomic_dir(paths["planner"]) as out_dir:
        t1 = time.perf_counter()
        manifest = freeze_description(out_dir, paths, params, planner, safe, env, inputs,
                                      subtasks, rest_q)
        timing["describe_s"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        parity, replans = check_parity(out_dir, params, safe, inputs, subtasks, rest_q)
        timing["parity_s"] = time.perf_counter() - t2
        record(paths, params, planner, artifact.load_planner(out_dir), inputs, subtasks, rest_q)
        timing["total_s"] = time.perf_counter() - t0
        report = build_report(params, manifest, env, parity, replans, timing)
        atomic_write_text(paths["reports"] / f"{STAGE}.json",
                          json.dumps(report, indent=2, sort_keys=True) + "\n")
        if not report["parity"]["passed"]:
            raise ExportParityError(parity_failure(params, parity, replans))
    log.info("artifact published: %s (%s)", paths["planner"], ", ".join(report["files"]))
    log.info("export done in %.1f s", timing["total_s"])
    return 0


def envelope_from_training(params, planner, inputs: dict, rest_q: np.ndarray) -> Envelope:
    """The envelope: the training positions' workspace, the trained arm range, the device
    model's limits, and the states a request may start from: demonstrated q0, every chained
    start of the training positions for the trained arms (from the rest posture), and the
    states along those plans (every `replan_state_stride`-th sample), where a replan starts."""
    ep = params.export
    subtasks = list(planner.subtasks)
    gca_arms = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)
    arms = np.vstack([gca_arms, [params.subject.upper_arm_m, params.subject.forearm_m]])
    chained: dict[str, list[np.ndarray]] = {s: [] for s in subtasks}
    jobs = []
    for task_id, task in TASKS.items():
        ids = [subtasks.index(s.id) for s in task.subtasks if s.id in subtasks]
        ctx = task_contexts(inputs["train_positions"], task_id)
        per_job = max(1, ep.parity_chunk // len(arms))  # positions, each with every arm
        jobs += [(ids, ctx[a:a + per_job]) for a in range(0, len(ctx), per_job) if ids]

    def plan_states(job: tuple[list[int], np.ndarray]) -> list[tuple[int, np.ndarray]]:
        """(subtask, starts and every `replan_state_stride`-th planned state) of one job."""
        ids, ctx = job
        out = []
        for request, q, n_valid in freeze.chained_plans(
                planner, ids, ctx, arms, rest_postures(rest_q, arms), chunk=len(ctx) * len(arms)):
            n = int(n_valid[0])  # one subtask per call: one plan length
            out.append((int(request[0][0]), np.concatenate(
                [request[3].numpy(), q[:, :n:ep.replan_state_stride].reshape(-1, 5).numpy()])))
        return out

    # The planner spends its time in torch kernels, which release the GIL (as in the parity).
    with ThreadPoolExecutor(ep.parity_jobs) as pool:
        for part in pool.map(plan_states, jobs):
            for index, states in part:
                chained[subtasks[index]].append(states)
    contexts, starts = [], []
    for s in subtasks:
        task_id = SUBTASKS[s].task
        contexts.append(
            task_contexts(inputs["train_positions"], task_id)[:, : TASKS[task_id].context_size])
        starts.append(np.concatenate([demo_starts(inputs["demos"], s), *chained[s]]))
    lim = limits_from_params(params)
    return build_envelope(contexts, starts, arm_range(params, inputs["subjects"]),
                          np.stack([lim.q_low, lim.q_high], 1), lim.qd_max,
                          ep.workspace_margin_m, ep.max_start_deviation_rad,
                          tolerance=lim.limit_tolerance, acceleration_rad_s2=lim.qdd_max,
                          torque_nm=lim.torque_peak, end_speed_rad_s=lim.end_speed,
                          start_tolerance=lim.start_tolerance,
                          body_mass_kg=body_from_params(params).body_mass_kg)


def freeze_description(out_dir: Path, paths: Paths, params, planner, safe: SafePlanner,
                       env: Envelope, inputs: dict, subtasks: list[str], rest_q: np.ndarray
                       ) -> dict[str, Any]:
    """Write the description of `safe` into the empty folder `out_dir`; return its manifest."""
    core, arrays = description.describe(planner, inputs["basis"], env, safe.device_arrays,
                                        params.planner.settle_fraction,
                                        params.planner.zero_start_acceleration)
    gca_arms = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)
    example_subtask = subtasks.index("1-1") if "1-1" in subtasks else 0
    root = Path(".")  # the repository: git revision and relative hashes
    manifest = {
        **core,
        "what": "exo-lbd motion planner (Lauretti et al. LbD: networks -> DMP weights and goals "
        "-> anthropometry adaptation -> DMP rollout) behind its safety envelope, as a "
        "description the controller's runtime executes (controller/, docs/artifact.md)",
        "units": {"q": "rad", "qd": "rad/s", "context": "m (base frame B, docs/contracts.md)",
                  "arm_lengths": "m", "t": "s", "torque": "Nm"},
        "example_request": example_request(
            safe, _example_requests(planner, subtasks, inputs, gca_arms, rest_q, example_subtask),
            example_subtask),
        "training_data_sha256": freeze.tree_hash([paths["fit"], paths["models"]], root),
        "params_sha256": freeze.json_hash(params.raw),
        "git": freeze.git_revision(root),
        "evaluation": inputs["evaluation"],
    }
    manifest = freeze.write_description(out_dir, manifest, arrays)
    log.info("description written: %s (%d arrays, %d bytes)", ", ".join(sorted(
        [description.ARRAYS_FILE, description.MANIFEST_FILE, description.SUMS_FILE])),
        len(arrays), manifest["files"][description.ARRAYS_FILE]["bytes"])
    return manifest


def check_parity(out_dir: Path, params, safe: SafePlanner, inputs: dict, subtasks: list[str],
                 rest_q: np.ndarray) -> tuple[freeze.ParityResult, freeze.ParityResult]:
    """The C++ runtime (loaded from `out_dir` through its own verification) against the
    pipeline's planner on every evaluation position x `parity_subjects` GCA subjects, chained
    like `evaluate`,
    and on the replan set: from the commanded state every `replan_period_ms` along the first
    `replan_plans_per_batch` accepted plans of every batch."""
    ep = params.export
    gca_arms = parity_subjects(inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float),
                               ep.parity_subjects)
    every = max(1, round(ep.replan_period_ms * 1e-3 * params.planner.rate_hz))
    batches = []
    for task_id, task in TASKS.items():
        ids = [s.id for s in task.subtasks if s.id in subtasks]
        ctx = task_contexts(inputs["eval_positions"], task_id)
        if ids and len(ctx):
            batches += freeze.chained_batches([subtasks.index(s) for s in ids], ctx, gca_arms,
                                              rest_postures(rest_q, gca_arms), ep.parity_chunk)
    def check(batch: freeze.ChainedBatch) -> tuple[freeze.ParityResult, freeze.ParityResult]:
        chained, replans = freeze.ParityResult(), freeze.ParityResult()
        with NativePlanner(out_dir) as runtime, torch.no_grad():
            for request, ref in freeze.chained_reference(safe, batch):
                chained.add(runtime.plan_batch(*(t.numpy() for t in request)), ref, request)
                more = freeze.replan_requests(request, ref, every, ep.replan_plans_per_batch)
                if more is not None:
                    replans.add(runtime.plan_batch(*(t.numpy() for t in more)), safe(*more),
                                more)
        return chained, replans

    # The reference spends its time in torch kernels, which release the GIL: `parity_jobs`
    # threads keep both cores busy, each with its own runtime (a workspace per thread).
    chained, replans = freeze.ParityResult(), freeze.ParityResult()
    with ThreadPoolExecutor(ep.parity_jobs) as pool:
        for part_chained, part_replans in progress(pool.map(check, batches),
                                                   desc=f"{STAGE} parity", total=len(batches)):
            chained.merge(part_chained)
            replans.merge(part_replans)
    for name, r in (("evaluation x GCA", chained), ("replan", replans)):
        log.info("parity on %d %s requests: max |dq| %.3g rad, max |dqd| %.3g rad/s, "
                 "%d status differences, %d refused", r.n_rows, name, r.max_abs_q_rad,
                 r.max_abs_qd_rad_s, r.n_status_mismatch, r.n_refused)
    return chained, replans


def parity_subjects(arms: np.ndarray, n: int) -> np.ndarray:
    """The rows of the GCA table `arms` (S, 2) [m] the parity plans for: all when `n` is 0 or
    at least S; else the shortest and the longest total arm and `n` - 2 evenly between (by total
    length, in the table's order where totals tie)."""
    if n == 0 or n >= len(arms):
        return arms
    order = np.argsort(arms.sum(1), kind="stable")
    picks = np.unique(np.round(np.linspace(0, len(arms) - 1, n)).astype(int))
    return arms[np.sort(order[picks])]


def parity_passed(params, result: freeze.ParityResult) -> bool:
    ep = params.export
    return (result.max_abs_q_rad <= ep.parity_tolerance_rad
            and result.max_abs_qd_rad_s <= ep.parity_velocity_tolerance_rad_s
            and result.n_status_mismatch == 0)


def parity_failure(params, chained: freeze.ParityResult, replans: freeze.ParityResult) -> str:
    ep = params.export
    return "; ".join(
        f"data/planner: runtime parity on the {name} set failed: max |dq| "
        f"{r.max_abs_q_rad:.3g} rad (tolerance {ep.parity_tolerance_rad}), max |dqd| "
        f"{r.max_abs_qd_rad_s:.3g} rad/s ({ep.parity_velocity_tolerance_rad_s}), "
        f"{r.n_status_mismatch} status/n_valid differences (first: {r.mismatches[:1]})"
        for name, r in (("evaluation x GCA", chained), ("replan", replans))
        if not parity_passed(params, r))


def build_report(params, manifest: dict[str, Any], env: Envelope, chained: freeze.ParityResult,
                 replans: freeze.ParityResult, timing: dict[str, float]) -> dict[str, Any]:
    ep = params.export
    sizes = {name: info["bytes"] for name, info in manifest["files"].items()}
    return {
        "artifact_bytes": sum(sizes.values()),
        "parity": {
            "evaluation_gca": chained.as_dict(),
            "subjects": ep.parity_subjects,
            "replan": {**replans.as_dict(), "period_ms": ep.replan_period_ms,
                       "accepted_share": (1.0 - replans.n_refused / replans.n_rows)
                       if replans.n_rows else None},
            "tolerance_rad": ep.parity_tolerance_rad,
            "tolerance_rad_s": ep.parity_velocity_tolerance_rad_s,
            "passed": parity_passed(params, chained) and parity_passed(params, replans),
        },
        "files": manifest["files"],
        "training_data_sha256": manifest["training_data_sha256"],
        "params_sha256": manifest["params_sha256"],
        "git": manifest["git"],
        "envelope": {
            "hull_facets_max": int(env.facet_normals.shape[1]),
            "upper_arm_range_m": [env.arm_low[0], env.arm_high[0]],
            "forearm_range_m": [env.arm_low[1], env.arm_high[1]],
        },
        "timing_s": timing,
    }


def _example_requests(planner, subtasks: list[str], inputs: dict, gca_arms: np.ndarray,
                      rest_q: np.ndarray, subtask: int, scan: int = 256
                      ) -> tuple[torch.Tensor, ...] | None:
    """The chained evaluation requests `example_request` scans for `subtask`: those of its task
    on only as many evaluation positions as its first `scan` rows need (each row's chain depends
    on its own position and arm, and the first chunk of `freeze.chained_plans` is the same
    one as on all positions), so the manifest's example is the one all requests give, without
    planning them all before the parity pass does."""
    task_id = SUBTASKS[subtasks[subtask]].task
    ids = [s.id for s in TASKS[task_id].subtasks if s.id in subtasks]
    ctx = task_contexts(inputs["eval_positions"], task_id)
    if len(ctx) == 0 or len(gca_arms) == 0:
        return None
    n_pos = -(-scan // len(gca_arms))
    return freeze.stacked_requests(freeze.chained_plans(
        planner, [subtasks.index(s) for s in ids], ctx[:n_pos], gca_arms,
        rest_postures(rest_q, gca_arms)))


def example_request(safe: SafePlanner, requests: tuple[torch.Tensor, ...] | None, subtask: int,
                    scan: int = 256) -> dict[str, Any] | None:
    """The first of the evaluation requests of `subtask` the envelope accepts, as the manifest's
    ``example_request`` (the integration guide's examples plan it); None if none of the first
    `scan` is accepted."""
    if requests is None:
        return None
    rows = torch.nonzero(requests[0] == subtask).flatten()[:scan]
    if len(rows) == 0:
        return None
    part = tuple(t[rows] for t in requests)
    with torch.no_grad():
        status = safe(*part).status
    ok = torch.nonzero(status == 0).flatten()
    return artifact.example_request(part, int(ok[0])) if len(ok) else None


def record(
    paths: Paths,
    params,
    planner,
    frozen: artifact.FrozenPlanner,
    inputs: dict,
    subtasks: list[str],
    rest_q: np.ndarray,
) -> None:
    """Rerun: per task, sample positions planned by the loaded artifact beside the pipeline."""
    if not params.rerun.enabled:
        return
    cases, refusals = recording.plan_cases(
        params, planner, frozen, inputs, subtasks, rest_q, task_contexts
    )
    recording.record(params, cases, refusals, paths["reports"] / "rerun")


if __name__ == "__main__":
    raise SystemExit(main())
