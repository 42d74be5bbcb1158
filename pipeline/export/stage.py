"""Stage `export`: freeze the runtime planner behind its safety envelope into `data/planner/`.

Reads ``data/fit/`` (basis, demonstrated starts), ``data/models/networks.pt``,
``<paths.recordings>/scene/`` (scene, training/evaluation positions, GCA subjects),
``params.yaml`` and, if present, ``reports/evaluation.json``. Writes, whole or not at all, and
only once the parity check has passed (built in a temporary sibling, `pipeline.core.atomic`):

- ``data/planner/planner.pt2``       `torch.export` program, dynamic batch (plain torch loads it)
- ``data/planner/planner_aoti.pt2``  AOTInductor package, batch 1, for the C++ controller
- ``data/planner/manifest.json``     what the artifact is (schema, units, grid, limits, hashes...)
- ``data/planner/SHA256SUMS``        ``sha256sum -c`` list of the files above
- ``reports/export.json``            parity against the in-process planner, sizes, hashes, timings
- ``reports/rerun/export.rrd``       artifact trajectories beside the pipeline's at sample positions
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.core import kinematics as kin
from pipeline.core.atomic import atomic_dir, atomic_write_text
from pipeline.core.logs import progress, setup_stage_logging
from pipeline.core.params import Paths, load_params, stage_sections
from pipeline.core.schema import read_json_object, read_parquet_table
from pipeline.core.tasks import OBJECT_COLUMNS, SUBTASKS, TASKS
from pipeline.export import freeze, recording
from pipeline.export.errors import ExportInputError, ExportParityError
from pipeline.export.params import SECTIONS
from pipeline.planner import artifact
from pipeline.planner.envelope import (
    CONTEXT_WIDTH,
    STATUS,
    Envelope,
    SafePlanner,
    build_envelope,
    rest_postures,
)
from pipeline.planner.params import SECTIONS as PLANNER_SECTIONS
from pipeline.planner.runtime import planner_from_params, rest_posture_from_params

STAGE = "export"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "subject", "limits", "planner", "export", "rerun", "paths")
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
            ["subtask", "joint", "tau", "alpha_x", "alpha_q", "beta_q", "mode", "n_kernels"],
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
    parser = argparse.ArgumentParser(prog=f"python -m pipeline {STAGE}")
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args(argv or [])
    params = load_params(
        args.params, stage_sections(PARAMS, {**SECTIONS, **PLANNER_SECTIONS})
    )  # before any work
    paths = params.paths
    ep = params.export
    setup_stage_logging(STAGE, paths["reports"] / "logs")
    torch.set_num_threads(1)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()

    inputs = load_inputs(paths)
    # The pipeline's planner (float64 maps, as train and evaluate plan) and the artifact's (its
    # maps stored as export.maps_dtype); the second is what is frozen, measured against the first.
    # With float64 maps (the default) they are one planner, and parity against the float64
    # pipeline is the artifact's parity itself (float32 maps: docs/artifact.md, "Rollout maps").
    planner64 = planner_from_params(
        inputs["basis"], inputs["networks"], inputs["scene"], params
    ).eval()
    planner = planner64
    if ep.maps_dtype != "float64":
        planner = copy.deepcopy(planner64)
        planner.maps = planner64.maps.to(getattr(torch, ep.maps_dtype))
    subtasks = list(planner.subtasks)
    log.info(
        "planner: %d subtasks, %d samples at %.0f Hz",
        len(subtasks),
        planner.n_samples,
        planner.rate_hz,
    )

    # Envelope: the training positions' workspace, the trained arm range, and the states a
    # request may start from: demonstrated q0, every chained start of the training positions for
    # the trained arm range (from the rest posture), and the states along those plans (every
    # replan_state_stride-th sample), where a replan mid-motion starts.
    arms_range = arm_range(params, inputs["subjects"])
    subjects = inputs["subjects"]
    gca_arms = subjects[["upper_arm_m", "forearm_m"]].to_numpy(float)
    envelope_arms = np.vstack([gca_arms, [params.subject.upper_arm_m, params.subject.forearm_m]])
    rest_q = rest_posture_from_params(params, inputs["demos"])
    contexts, starts = [], []
    chained: dict[str, list[np.ndarray]] = {s: [] for s in subtasks}
    for task_id, task in TASKS.items():
        ids = [s.id for s in task.subtasks if s.id in subtasks]
        if not ids:
            continue
        ctx = task_contexts(inputs["train_positions"], task_id)
        req = freeze.chained_requests(
            planner,
            [subtasks.index(s) for s in ids],
            ctx,
            envelope_arms,
            rest_postures(rest_q, envelope_arms),
        )
        for s in ids:
            rows = torch.nonzero(req[0] == subtasks.index(s))[:, 0]
            chained[s].append(req[3][rows].numpy())
            # One subtask per call: the planner reads its maps once for all rows (a mixed
            # batch gathers every row's maps).
            for part in rows.split(ep.parity_chunk):
                with torch.no_grad():
                    q_s, _, nv_s = planner64(*(t[part] for t in req))
                n = int(nv_s[0])
                chained[s].append(q_s[:, :n:ep.replan_state_stride].reshape(-1, 5).numpy())
    for s in subtasks:
        task_id = SUBTASKS[s].task
        contexts.append(
            task_contexts(inputs["train_positions"], task_id)[:, : TASKS[task_id].context_size]
        )
        starts.append(np.concatenate([demo_starts(inputs["demos"], s), *chained[s]]))
    env = build_envelope(
        contexts,
        starts,
        arms_range,
        params.limits.mechanical_deg.as_array_rad(),
        params.limits.velocity_deg_s.as_array_rad(),
        ep.workspace_margin_m,
        ep.max_start_deviation_rad,
        ep.limit_tolerance,
        np.deg2rad(ep.acceleration_deg_s2),
        np.array([np.inf if v is None else v for v in ep.sea_peak_nm]),
        ep.end_speed_rad_s,
        ep.start_tolerance_rad,
        ep.body_mass_kg,
    )
    dt = 1.0 / planner.rate_hz
    safe = SafePlanner(planner, env, dt).eval()
    # float64 maps: the artifact's planner is the float64 one, so there is nothing to compare.
    safe64 = None if planner is planner64 else SafePlanner(planner64, env, dt).eval()
    timing["envelope_s"] = time.perf_counter() - t0

    final_dir = paths["planner"]
    # The artifact is built in a temporary sibling and appears at `final_dir` only after the
    # checked loader accepted it and parity passed: a failed or killed export leaves nothing a
    # controller could load.
    with atomic_dir(final_dir) as out_dir:
        report = _freeze_and_check(out_dir, paths, params, planner, safe, safe64, env, inputs,
                                   subtasks, rest_q, gca_arms, timing, t0)
    log.info("artifact published: %s (%s)", final_dir, ", ".join(report["files"]))
    log.info("export done in %.1f s", timing["total_s"])
    return 0


def _freeze_and_check(out_dir: Path, paths: Paths, params, planner, safe: SafePlanner,
                      safe64: SafePlanner | None, env: Envelope, inputs: dict, subtasks: list[str],
                      rest_q: np.ndarray, gca_arms: np.ndarray, timing: dict[str, float], t0: float
                      ) -> dict[str, Any]:
    """Freeze `safe` into the empty folder `out_dir`, load it back with the checked loader, run
    parity in a fresh process, record and report; `ExportParityError` when parity fails."""
    ep = params.export
    root = Path(".")  # the repository: git revision and relative hashes
    t1 = time.perf_counter()
    program = freeze.export_program(safe, dynamic_batch=True, max_batch=ep.max_batch)
    torch.export.save(program, out_dir / artifact.PT2_FILE)
    freeze.deflate_archive(out_dir / artifact.PT2_FILE)
    timing["torch_export_s"] = time.perf_counter() - t1

    manifest = build_manifest(root, paths, params, planner, env, inputs, subtasks)
    example_subtask = subtasks.index("1-1") if "1-1" in subtasks else 0
    manifest["example_request"] = example_request(
        safe, _example_requests(planner, subtasks, inputs, gca_arms, rest_q, example_subtask),
        example_subtask)
    if ep.aoti:
        t2 = time.perf_counter()
        freeze.compile_aoti(
            freeze.export_program(safe, dynamic_batch=False),
            out_dir / artifact.AOTI_FILE,
            freeze.aoti_metadata(manifest),
            ep.compile_threads,
            manifest["cpu_baseline"],
        )
        freeze.deflate_archive(out_dir / artifact.AOTI_FILE)
        timing["aoti_compile_s"] = time.perf_counter() - t2
        heap_buffers = freeze.aoti_heap_buffers(out_dir / artifact.AOTI_FILE)
        log.info(
            "AOTI package: %d heap-allocated buffers per call (the 4 outputs when the "
            "intermediates are stack-allocated)",
            heap_buffers,
        )
    else:
        heap_buffers = None
        manifest["files"] = [artifact.PT2_FILE]
    manifest = freeze.write_artifact_files(out_dir, manifest)
    frozen = artifact.load_planner(out_dir)  # the checked loader, as a controller would
    log.info("artifact written and verified: %s", ", ".join(manifest["files"]))

    # Parity: every evaluation position x GCA subject, chained like `evaluate`, in fresh
    # processes that can import torch but not this project: the AOTI package (the controller's
    # compiled program) on every request, the .pt2 on every parity_pt2_every-th batch too (on
    # every request when there is no AOTI package); the reference computed once, here. The same
    # pass compares the artifact's planner (maps stored as export.maps_dtype) with the float64
    # one on every request (`freeze.maps_parity`'s figures).
    t3 = time.perf_counter()
    batches = []
    for task_id, task in TASKS.items():
        ids = [s.id for s in task.subtasks if s.id in subtasks]
        ctx = task_contexts(inputs["eval_positions"], task_id)
        if not ids or len(ctx) == 0:
            continue
        batches += freeze.chained_batches(
            [subtasks.index(s) for s in ids], ctx, gca_arms, rest_postures(rest_q, gca_arms),
            ep.parity_chunk,
        )
    checked = freeze.chained_parity(
        safe, batches, out_dir / artifact.PT2_FILE,
        out_dir / artifact.AOTI_FILE if ep.aoti else None,
        jobs=ep.parity_jobs, pt2_sample_every=ep.parity_pt2_every, progress=_ticks_progress,
        float64=safe64,
    )
    parity = checked.result
    timing["parity_s"] = time.perf_counter() - t3
    log.info(
        "parity of %s on %d requests: max |dq| %.3g rad, max |dqd| %.3g rad/s, %d refused",
        checked.artifact,
        parity.n_rows,
        parity.max_abs_q_rad,
        parity.max_abs_qd_rad_s,
        parity.n_refused,
    )
    if checked.pt2 is not None:
        log.info(
            "parity of %s on %d of them: max |dq| %.3g rad, max |dqd| %.3g rad/s",
            artifact.PT2_FILE,
            checked.pt2.n_rows,
            checked.pt2.max_abs_q_rad,
            checked.pt2.max_abs_qd_rad_s,
        )
    if checked.maps is None:  # float64 maps: the reference is the float64 planner itself
        maps_parity = {**freeze.MapsParity().as_dict(), "same_planner": True}
    else:
        maps_parity = {**checked.maps.as_dict(), "same_planner": False}
        log.info(
            "%s maps vs float64 on %d accepted requests: max |dq| %.3g rad, max |dqd| %.3g "
            "rad/s, %d status differences",
            ep.maps_dtype,
            maps_parity["n_compared"],
            maps_parity["max_abs_q_rad"],
            maps_parity["max_abs_qd_rad_s"],
            maps_parity["n_status_differ"],
        )
    if parity.n_refused:
        log.warning(
            "%d of %d evaluation x GCA requests are refused by the envelope: %s",
            parity.n_refused,
            parity.n_rows,
            parity.refusals,
        )

    record(paths, params, planner, frozen, inputs, subtasks, rest_q)
    timing["total_s"] = time.perf_counter() - t0
    maps_ok = (
        maps_parity["max_abs_q_rad"] <= ep.parity_tolerance_rad
        and maps_parity["max_abs_qd_rad_s"] <= ep.parity_velocity_tolerance_rad_s
    )
    report = {
        "maps_vs_float64": {
            **maps_parity,
            "maps_dtype": ep.maps_dtype,
            "tolerance_rad": ep.parity_tolerance_rad,
            "tolerance_rad_s": ep.parity_velocity_tolerance_rad_s,
            "passed": bool(maps_ok),
        },
        "artifact_bytes": sum(int(f["bytes"]) for f in manifest["files"].values()),
        "parity": {
            "max_abs_q_rad": parity.max_abs_q_rad,
            "max_abs_qd_rad_s": parity.max_abs_qd_rad_s,
            "tolerance_rad": ep.parity_tolerance_rad,
            "n_requests": parity.n_rows,
            "n_refused": parity.n_refused,
            "refusals": parity.refusals,
            "n_status_mismatch": parity.n_valid_mismatch,
            "project_importable_in_child": parity.project_importable_in_child,
            "artifact": checked.artifact,
            "pt2_sample": None if checked.pt2 is None else {
                "every_nth_batch": ep.parity_pt2_every,
                "n_requests": checked.pt2.n_rows,
                "max_abs_q_rad": checked.pt2.max_abs_q_rad,
                "max_abs_qd_rad_s": checked.pt2.max_abs_qd_rad_s,
                "n_status_mismatch": checked.pt2.n_valid_mismatch,
            },
            "passed": bool(
                all(
                    r.max_abs_q_rad <= ep.parity_tolerance_rad
                    and r.max_abs_qd_rad_s <= ep.parity_velocity_tolerance_rad_s
                    and r.n_valid_mismatch == 0
                    and not r.project_importable_in_child
                    for r in (parity, checked.pt2) if r is not None
                )
            ),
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
        "aoti_heap_buffers_per_call": heap_buffers,
        "timing_s": timing,
    }
    reports = paths["reports"]
    atomic_write_text(reports / f"{STAGE}.json", json.dumps(report, indent=2, sort_keys=True)
                      + "\n")
    if not maps_ok:
        raise ExportParityError(
            f"data/planner: {ep.maps_dtype} maps differ from the float64 planner by "
            f"{maps_parity['max_abs_q_rad']:.3g} rad / {maps_parity['max_abs_qd_rad_s']:.3g} "
            f"rad/s (tolerances {ep.parity_tolerance_rad}, "
            f"{ep.parity_velocity_tolerance_rad_s})")
    if not report["parity"]["passed"]:
        worst = [(checked.artifact, parity)]
        if checked.pt2 is not None:
            worst.append((artifact.PT2_FILE, checked.pt2))
        raise ExportParityError(
            "; ".join(
                f"data/planner/{name}: parity failed: max |dq| {r.max_abs_q_rad:.3g} rad "
                f"(tolerance {ep.parity_tolerance_rad}), max |dqd| {r.max_abs_qd_rad_s:.3g} "
                f"rad/s ({ep.parity_velocity_tolerance_rad_s}), {r.n_valid_mismatch} "
                f"status/n_valid mismatches, project importable in the child: "
                f"{r.project_importable_in_child}"
                for name, r in worst
            )
        )
    return report


def _example_requests(planner, subtasks: list[str], inputs: dict, gca_arms: np.ndarray,
                      rest_q: np.ndarray, subtask: int, scan: int = 256
                      ) -> tuple[torch.Tensor, ...] | None:
    """The chained evaluation requests `example_request` scans for `subtask`: those of its task
    on only as many evaluation positions as its first `scan` rows need (each row's chain depends
    on its own position and arm, and the first chunk of `freeze.chained_requests` is the same
    one as on all positions), so the manifest's example is the one all requests give, without
    planning them all before the parity pass does."""
    task_id = SUBTASKS[subtasks[subtask]].task
    ids = [s.id for s in TASKS[task_id].subtasks if s.id in subtasks]
    ctx = task_contexts(inputs["eval_positions"], task_id)
    if len(ctx) == 0 or len(gca_arms) == 0:
        return None
    n_pos = -(-scan // len(gca_arms))
    return freeze.chained_requests(planner, [subtasks.index(s) for s in ids], ctx[:n_pos],
                                   gca_arms, rest_postures(rest_q, gca_arms))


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
        status = safe(*part)[3]
    ok = torch.nonzero(status == 0).flatten()
    return artifact.example_request(part, int(ok[0])) if len(ok) else None


def _ticks_progress(items, desc, total):
    return progress(items, desc=f"{STAGE} {desc}", total=total)


def build_manifest(
    root: Path, paths: Paths, params, planner, env: Envelope, inputs: dict, subtasks: list[str]
) -> dict[str, Any]:
    basis = inputs["basis"]
    dmp_constants = {}
    for s in subtasks:
        rows = basis[basis["subtask"] == s].set_index("joint")
        dmp_constants[s] = {
            j: {
                k: (float(rows.loc[j, k]) if k != "mode" else str(rows.loc[j, k]))
                for k in ("alpha_x", "alpha_q", "beta_q", "tau", "mode", "n_kernels")
            }
            for j in kin.JOINTS
        }
    n_valid = planner.n_valid.tolist()
    return {
        "schema_version": artifact.SCHEMA_VERSION,
        "what": "exo-lbd frozen motion planner (Lauretti et al. LbD: networks -> DMP weights "
        "and goals -> anthropometry adaptation -> DMP rollout), behind its safety "
        "envelope",
        "joints": list(kin.JOINTS),
        "units": {
            "q": "rad",
            "qd": "rad/s",
            "context": "m (base frame B, docs/contracts.md)",
            "arm_lengths": "m",
            "t": "s",
        },
        "time_grid": {
            "rate_hz": planner.rate_hz,
            "dt_s": 1.0 / planner.rate_hz,
            "t_max_steps": planner.n_samples,
            "n_valid": dict(zip(subtasks, n_valid, strict=True)),
            "note": "sample j is at t = j * dt_s; samples at or past n_valid hold the "
            "last one and are not part of the plan",
        },
        "subtasks": subtasks,
        "subtask_table": {
            s: {
                "index": i,
                "task": SUBTASKS[s].task,
                "description": SUBTASKS[s].description,
                "context_columns": TASKS[SUBTASKS[s].task].context_columns(),
            }
            for i, s in enumerate(subtasks)
        },
        "inputs": [
            {"name": "subtask_index", "dtype": "int64", "shape": ["B"]},
            {
                "name": "context",
                "dtype": "float64",
                "shape": ["B", 6],
                "unit": "m",
                "note": "the task's objects in subtask_table.context_columns order, zero-padded",
            },
            {
                "name": "arm_lengths",
                "dtype": "float64",
                "shape": ["B", 2],
                "unit": "m",
                "note": "upper arm, forearm",
            },
            {"name": "q_start", "dtype": "float64", "shape": ["B", 5], "unit": "rad",
             "note": "current joints sAA..wPS"},
            {"name": "qd_start", "dtype": "float64", "shape": ["B", 5], "unit": "rad/s",
             "note": "current joint velocities (0 at rest); a replan mid-motion passes the "
             "commanded state, and the plan starts there in position and velocity"},
        ],
        "input_layout": "every input row-major contiguous on the CPU (strides (1,), (6, 1), "
        "(2, 1), (5, 1), (5, 1)); the AOTI package refuses any other dtype, shape or stride",
        "outputs": [
            {"name": "q", "dtype": "float64", "shape": ["B", "T", 5], "unit": "rad"},
            {"name": "qd", "dtype": "float64", "shape": ["B", "T", 5], "unit": "rad/s"},
            {"name": "n_valid", "dtype": "int64", "shape": ["B"]},
            {
                "name": "status",
                "dtype": "int64",
                "shape": ["B"],
                "note": "0 = usable; else refused: q = qd = NaN, n_valid = 0; see status_layout",
            },
        ],
        "status_layout": {
            "reasons": "bits 0-15: OR of status_codes",
            "joint": "bits 16-19: joint index of the detail (joints order), 15 = none",
            "sample": "bits 20-51: sample index of the detail + 1, 0 = none",
            "detail": "the earliest sample (then lowest joint) at which a per-sample check "
            "fails; if only the start box fails, its first joint outside it at sample 0",
        },
        "cpu_baseline": freeze.cpu_baseline(params.export.cpu_baseline),
        "dynamics": {
            "what": "torque check: pipeline.core.dynamics inverse dynamics (RNEA) of the worn "
            "arm, de Leva (1996) human segments + exoskeleton links, gravity z-down",
            "body_mass_kg": params.export.body_mass_kg,
            "exoskeleton_inertia": "pipeline.core.dynamics.DEFAULT_EXO: assumed values, not "
            "NESM data (the paper gives none)",
            "acceleration": "central differences of qd on the grid (one-sided at the ends)",
        },
        "maps_dtype": params.export.maps_dtype,
        "archive_compression": "zip deflate on every entry (torch.export.load, "
        "aoti_load_package and AOTIModelPackageLoader read it)",
        "batch": {
            artifact.PT2_FILE: f"dynamic, 1..{params.export.max_batch}",
            artifact.AOTI_FILE: "1",
        },
        "limits": {
            "mechanical_deg": params.section_dict("limits")["mechanical_deg"],
            "velocity_deg_s": params.section_dict("limits")["velocity_deg_s"],
        },
        "dmp_constants": dmp_constants,
        "adaptation": params.section_dict("planner")["adaptation"],
        "envelope": env.to_json(),
        "export_params": params.section_dict("export"),
        "status_codes": {str(bit): {"name": n, "meaning": m} for bit, (n, m) in STATUS.items()},
        "training_data_sha256": freeze.tree_hash([paths["fit"], paths["models"]], root),
        "params_sha256": freeze.json_hash(params.raw),
        "git": freeze.git_revision(root),
        "evaluation": inputs["evaluation"],
        "torch_version": torch.__version__,
        "files": [artifact.PT2_FILE, artifact.AOTI_FILE],
    }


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
