"""Stage `simulate`: a simulated volunteer and rig write `paths.sim` (contracts.md).

``python -m pipeline simulate [--params params.yaml]``

`paths.sim` (``data/sim/``) is the only folder this stage writes, built whole in a temporary
sibling and renamed into place (`pipeline.core.atomic`). When `paths.recordings` names a lab's
folder of real recordings, that folder is guarded read-only for the whole run
(`pipeline.core.readonly`): simulating never touches it.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline.core import kinematics as kin
from pipeline.core import recording_formats
from pipeline.core.atomic import atomic_dir, atomic_write_text
from pipeline.core.compute import parallel_backend, worker_path
from pipeline.core.errors import ParamsError
from pipeline.core.logs import progress
from pipeline.core.params import Params, stage_sections
from pipeline.core.readonly import read_only
from pipeline.core.schema import MANIFEST
from pipeline.core.stage_cli import start_stage
from pipeline.core.stream import ParquetStream
from pipeline.simulate import preflight
from pipeline.simulate import scene as sc
from pipeline.simulate.params import SECTIONS
from pipeline.simulate.recording import record
from pipeline.simulate.trial import (
    TrialSpec,
    simulate_trial,
    topics_from_params,
)
from pipeline.simulate.writers import write_imu_mcap, write_nesm_log

STAGE = "simulate"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "subject", "limits", "sim", "protocol", "rerun", "compute", "paths")
log = logging.getLogger(f"pipeline.{STAGE}")

TRUTH_TABLES = ("joints", "boundaries", "clock", "objects")  # <paths.sim>/truth/<table>.parquet
MANIFEST_COLUMNS = list(MANIFEST)  # the contract's columns, in its order (trials.csv's header)


def subject_ids(subject_id: str, n: int) -> list[str]:
    """Ids of `n` demonstrating volunteers: `subject_id`, then ``subject_id-02``, ... ."""
    return [subject_id] + [f"{subject_id}-{k:02d}" for k in range(2, n + 1)]


def trial_specs(params: Params, positions: pd.DataFrame) -> tuple[list[TrialSpec], pd.DataFrame]:
    """Every trial of the protocol (volunteer, task, position, repetition order), the manifest."""
    protocol, sim, subject = params.protocol, params.sim, params.subject
    scene = sc.Scene.from_params(protocol)
    chosen = sc.subsample(positions, protocol.positions_per_task)
    specs, rows = [], []
    index = 0
    for k, subject_id in enumerate(subject_ids(subject.subject_id, protocol.subjects), start=1):
        prefix = "" if k == 1 else f"s{k:02d}-"
        for task in protocol.tasks:
            for _, row in chosen[chosen["task"] == task].iterrows():
                objects = {
                    o: np.array([row[f"{o}_{a}"] for a in "xyz"]) for o in sc.TASK_OBJECTS[task]
                }
                targets = sc.wrist_targets(row, task, scene)
                for rep in range(1, protocol.repetitions + 1):
                    pos = int(row["position_index"])
                    trial_id = f"{prefix}{task}-p{pos:02d}-r{rep}"
                    fmt = sim.formats[index % len(sim.formats)]
                    nesm_path = f"nesm/{recording_formats.get(fmt).log_name(trial_id)}"
                    specs.append(
                        TrialSpec(
                            trial_id=trial_id,
                            trial_index=index,
                            task=task,
                            position_index=pos,
                            repetition=rep,
                            subject_id=subject_id,
                            upper_arm=subject.upper_arm_m,
                            forearm=subject.forearm_m,
                            objects=objects,
                            targets=targets,
                            t0_ns=(sim.nesm_epoch_s + index * sim.trial_spacing_s) * 1_000_000_000,
                        )
                    )
                    rows.append(
                        (
                            trial_id,
                            subject_id,
                            subject.upper_arm_m,
                            subject.forearm_m,
                            task,
                            pos,
                            rep,
                            nesm_path,
                            f"imu/{trial_id}{recording_formats.IMU_SUFFIX}",
                        )
                    )
                    index += 1
    return specs, pd.DataFrame(rows, columns=MANIFEST_COLUMNS)


def _run_trial(
    spec: TrialSpec, params: Params, out: Path, nesm_path: str, imu_path: str, keep_plan: bool
) -> dict[str, Any]:
    """Worker: simulate one trial and write its two logs; return its truth tables and stats."""
    limits = kin.intersect_ranges(
        params.limits.mechanical_deg.as_array_rad(), params.limits.physiological_deg.as_array_rad()
    )
    data = simulate_trial(spec, params.sim, params.protocol, limits, params.seed)
    topics = topics_from_params(params.sim)
    fmt = params.sim.formats[spec.trial_index % len(params.sim.formats)]
    write_nesm_log(out / nesm_path, data.nesm, fmt, topics)  # type: ignore[arg-type]
    write_imu_mcap(out / imu_path, data.imu, topics)
    return {
        "joints": data.joints,
        "boundaries": data.boundaries,
        "clock": data.clock,
        "objects": data.objects,
        "stats": data.stats,
        "format": fmt,
        "plan": data.plan if keep_plan else None,
    }


def _write_parquet(df: pd.DataFrame, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_parquet(path, index=False, engine="pyarrow", compression="zstd")


def _simulate_into(
    out: Path,
    params: Params,
    specs: list[TrialSpec],
    manifest: pd.DataFrame,
    train: pd.DataFrame,
    evaluation: pd.DataFrame,
) -> tuple[list[dict[str, Any]], list[str], list[tuple[TrialSpec, Any]]]:
    """Every trial's logs, the scene, the manifest and the truth into the empty folder `out`;
    return each trial's stats and log format, and the plans kept for the recording."""
    (out / "nesm").mkdir(parents=True)
    (out / "imu").mkdir(parents=True)
    _write_parquet(train, out / "scene/train_positions.parquet")
    _write_parquet(evaluation, out / "scene/eval_positions.parquet")
    _write_parquet(sc.gca_subjects(params.protocol), out / "scene/gca_subjects.parquet")
    (out / "scene/scene.json").write_text(sc.Scene.from_params(params.protocol).to_json())

    n_rec = params.rerun.sample_trials_per_task if params.rerun.enabled else 0
    seen: Counter[str] = Counter()
    keep = []
    for s in specs:
        keep.append(seen[s.task] < n_rec)
        seen[s.task] += 1
    # Streamed: each trial's truth goes to its file as the trial comes back (in trial order),
    # so memory holds a few trials, not the dataset.
    jobs = (
        delayed(_run_trial)(s, params, worker_path(out), row.nesm_path, row.imu_path, k)
        for s, row, k in zip(specs, manifest.itertuples(), keep, strict=True)
    )
    stats_rows, formats, samples = [], [], []
    truth = [(t, ParquetStream(out / f"truth/{t}.parquet")) for t in TRUTH_TABLES]
    with parallel_backend(params.compute, params.sim.n_jobs) as engine, ExitStack() as stack:
        log.info("per-trial work on %s", engine)
        for _, stream in truth:
            stack.enter_context(stream)
        runner = Parallel(return_as="generator", batch_size=4)
        results = progress(runner(jobs), desc=STAGE, total=len(specs))
        for spec, r in zip(specs, results, strict=True):
            for table, stream in truth:
                stream.write(r[table])
            stats_rows.append(r["stats"])
            formats.append(r["format"])
            if r["plan"] is not None:
                samples.append((spec, r["plan"]))

    manifest.to_csv(out / "trials.csv", index=False, float_format="%.6g")
    return stats_rows, formats, samples


def check_workspace_within_reach(params: Params) -> None:
    """`ParamsError` when the protocol places wrist targets beyond the volunteer's reach.

    ``protocol.workspace.distance_m`` bounds the shoulder-wrist distance of every object's
    wrist target; no posture puts the wrist farther than upper arm + forearm (eFE = 0, the
    NESM's own limit). Checked here, before any trial is simulated: otherwise the motor model
    refuses the first such trial minutes later (`MotorModelError`). A necessary condition only:
    a target inside the reach may still need a posture outside the joint ranges, which the
    motor model reports for that trial.
    """
    reach = params.subject.upper_arm_m + params.subject.forearm_m
    far = params.protocol.workspace.distance_m.hi
    if far >= reach:
        raise ParamsError(
            f"protocol.workspace.distance_m.hi = {far} m puts wrist targets at or beyond the "
            f"volunteer's reach (subject.upper_arm_m + subject.forearm_m = {reach:.3f} m); "
            f"place the objects within it, e.g. hi <= {0.9 * reach:.2f} m (0.9 x the reach)")


def workspace_feasibility(params: Params) -> sc.OrientationFeasibility | None:
    """The protocol's orientation feasibility (None when ``workspace.orientation_feasible`` is
    off): the volunteer's arm and every GCA arm, inside mechanical and physiological ranges."""
    w = params.protocol.workspace
    if not w.orientation_feasible:
        return None
    gca = sc.gca_subjects(params.protocol)[["upper_arm_m", "forearm_m"]].to_numpy(float)
    arms = np.unique(np.vstack([[params.subject.upper_arm_m, params.subject.forearm_m], gca]),
                     axis=0)
    limits = kin.intersect_ranges(params.limits.mechanical_deg.as_array_rad(),
                                  params.limits.physiological_deg.as_array_rad())
    return sc.OrientationFeasibility(arms=arms, limits_rad=limits,
                                     threshold_rad=float(np.deg2rad(w.orientation_deg)),
                                     n_gamma=w.feasibility_swivel_grid)


def workspace_summary(params: Params, feasibility: sc.OrientationFeasibility | None,
                      train: pd.DataFrame) -> dict[str, Any]:
    """What the orientation feasibility keeps of the declared sector, for simulate.json."""
    requested = params.protocol.train_counts
    counts = train.groupby("task").size()
    out: dict[str, Any] = {
        "orientation_feasible": feasibility is not None,
        "train_positions": {t: int(counts.get(t, 0)) for t in ("drink", "pour", "shap")},
        "train_positions_requested": {t: getattr(requested, t) for t in ("drink", "pour", "shap")},
    }
    if feasibility is not None:
        out["orientation_deg"] = params.protocol.workspace.orientation_deg
        out["arms"] = len(feasibility.arms)
        out["sector_feasible_share"] = {
            t: round(v, 4)
            for t, v in sc.sector_feasible_share(params.protocol, feasibility, params.seed).items()}
    return out


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, SECTIONS), __doc__)
    check_workspace_within_reach(params)
    paths = params.paths
    final: Path = paths["sim"]

    feasibility = workspace_feasibility(params)
    train = sc.train_positions(params.protocol, params.seed, feasibility)
    # Every pose of every trial planned before anything is written: refused with the keys,
    # or (orientation_feasible) the positions some pose fails at dropped (`preflight`).
    train, dropped = preflight.feasible_positions(
        params, train, lambda positions: trial_specs(params, positions)[0])
    evaluation = sc.eval_positions(params.protocol, params.seed, feasibility)
    workspace = workspace_summary(params, feasibility, train)
    workspace["dropped_by_motor_model"] = dropped
    log.info("workspace: %s", workspace)
    specs, manifest = trial_specs(params, train)
    log.info(
        "simulating %d trials (%s) into %s",
        len(specs),
        dict(Counter(s.task for s in specs)),
        final,
    )
    # Real recordings elsewhere are never touched; the simulated folder is this stage's own.
    guarded = [] if paths.simulated else [paths["recordings"]]
    with read_only(*guarded), atomic_dir(final) as out:
        stats_rows, formats, samples = _simulate_into(
            out, params, specs, manifest, train, evaluation)
    log.info("%s written", final)
    stats = pd.DataFrame(stats_rows)
    metrics = {
        "n_trials": len(stats),
        "trials_per_task": dict(Counter(s.task for s in specs)),
        "trials_per_format": dict(Counter(formats)),
        "messages": int(stats["messages"].sum()),
        "dropped": int(stats["dropped"].sum()),
        "duplicated": int(stats["duplicated"].sum()),
        "drop_rate": float(stats["dropped"].sum() / stats["nominal"].sum()),
        "magnetic_disturbances": int(stats["disturbances"].sum()),
        "workspace": workspace,
        "duration_s": {
            "mean": float(stats["duration_s"].mean()),
            "min": float(stats["duration_s"].min()),
            "max": float(stats["duration_s"].max()),
            "total": float(stats["duration_s"].sum()),
        },
    }
    atomic_write_text(paths["reports"] / f"{STAGE}.json", json.dumps(metrics, indent=2) + "\n")
    log.info(
        "wrote %d trials, %d messages (%d dropped, %d duplicated)",
        metrics["n_trials"],
        metrics["messages"],
        metrics["dropped"],
        metrics["duplicated"],
    )

    if params.rerun.enabled and params.rerun.sample_trials_per_task:
        record(params, samples, paths["reports"] / "rerun")
    return 0
