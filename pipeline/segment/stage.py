"""Stage `segment`: subtask boundaries of every ingested trial (contracts.md "data/segments/").

``python -m pipeline segment [--params params.yaml]``

Both methods run on every trial: `events` (trigger windows) where the log has start/end events,
and `kinematic` (speed, dwell, the task's known subtask count). The events result is used
downstream when it exists. Where `<paths.recordings>/truth/boundaries.parquet` exists (simulated
recordings; real ones have no truth) both are scored. `paths.segments` is written whole or not at
all (`pipeline.core.atomic`).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline.core.atomic import atomic_dir
from pipeline.core.compute import parallel_backend, worker_path
from pipeline.core.kinematics import JOINTS
from pipeline.core.logs import progress
from pipeline.core.params import stage_sections
from pipeline.core.schema import EVENTS, SchemaError, check_table
from pipeline.core.stage_cli import start_stage
from pipeline.core.tasks import TASKS
from pipeline.segment import boundaries as sg
from pipeline.segment.errors import SegmentInputError
from pipeline.segment.params import SECTIONS
from pipeline.segment.recording import record

STAGE = "segment"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "segment", "rerun", "compute", "paths")
log = logging.getLogger(f"pipeline.{STAGE}")

COLUMNS = ["trial_id", "task", "subtask", "t_start", "t_end", "method"]
# contracts.md "data/segments/": boundaries.parquet and all_methods.parquet
SEGMENTS = {
    "trial_id": "O",
    "task": "O",
    "subtask": "O",
    "t_start": "f",
    "t_end": "f",
    "method": "O",
}
EPISODE_KEYS = {"trial_id": "O", "task": "O"}
TRUTH = {"trial_id": "O", "subtask": "O", "t_start": "f", "t_end": "f"}


def _read_trial(path: Path, joints: list[str]) -> tuple[np.ndarray, np.ndarray]:
    if not path.exists():
        raise SegmentInputError(f"{path}: missing trial table")
    df = pd.read_parquet(path)
    check_table(df, {"t": "f", **{j: "f" for j in joints}}, str(path), finite=True)
    return df["t"].to_numpy(float), df[joints].to_numpy(float)


def segment_trial(
    trial_id: str,
    task: str,
    path: Path,
    events: pd.DataFrame,
    joints: list[str],
    cfg: sg.SegmentSettings,
) -> dict[str, Any]:
    """Worker: both methods on one trial. Returns rows per method and any failure reasons."""
    subtasks = [s.id for s in TASKS[task].subtasks]
    rows: list[tuple] = []
    failures: dict[str, str] = {}
    try:
        t, q = _read_trial(path, joints)
    except (SegmentInputError, SchemaError) as exc:  # one bad table must not stop the stage
        return {"trial_id": trial_id, "rows": rows, "failures": {"read": str(exc)}}
    try:
        kin = sg.segment_kinematic(t, q, len(subtasks), cfg)
        rows += [
            (trial_id, task, s, a, b, "kinematic") for s, (a, b) in zip(subtasks, kin, strict=True)
        ]
    except sg.SegmentationError as exc:
        failures["kinematic"] = f"{trial_id}: {exc}"
    if len(events):
        try:
            ev = sg.segment_events(
                t, q, events["t"].to_numpy(float), events["event"].tolist(), subtasks, cfg
            )
            rows += [
                (trial_id, task, s, a, b, "events") for s, (a, b) in zip(subtasks, ev, strict=True)
            ]
        except sg.SegmentationError as exc:
            failures["events"] = f"{trial_id}: {exc}"
    return {"trial_id": trial_id, "rows": rows, "failures": failures}


def _score(est: pd.DataFrame, truth: pd.DataFrame, n_trials: int) -> dict[str, Any]:
    merged = est.merge(truth, on=["trial_id", "subtask"], suffixes=("", "_true"))
    err = np.abs(
        np.concatenate(
            [merged["t_start"] - merged["t_start_true"], merged["t_end"] - merged["t_end_true"]]
        )
    )
    counts = est.groupby("trial_id").size()
    expected = truth.groupby("trial_id").size()
    right = (counts.reindex(expected.index).fillna(0) == expected).sum()
    signed = np.concatenate(
        [merged["t_start"] - merged["t_start_true"], merged["t_end"] - merged["t_end_true"]]
    )
    return {
        "boundary_error_median_ms": float(np.median(err) * 1e3) if len(err) else None,
        "boundary_error_p95_ms": float(np.percentile(err, 95) * 1e3) if len(err) else None,
        "boundary_error_max_ms": float(err.max() * 1e3) if len(err) else None,
        "boundary_bias_ms": float(np.median(signed) * 1e3) if len(err) else None,
        "trials_right_count": int(right),
        "trials_scored": len(expected),
        "trials_right_count_fraction": float(right / max(len(expected), 1)),
        "trials_segmented": int(est["trial_id"].nunique()),
        "trials_total": n_trials,
    }


def _agreement(all_rows: pd.DataFrame) -> dict[str, Any]:
    ev = all_rows[all_rows["method"] == "events"]
    kin = all_rows[all_rows["method"] == "kinematic"]
    m = ev.merge(kin, on=["trial_id", "subtask"], suffixes=("_ev", "_kin"))
    if not len(m):
        return {"pairs": 0}
    d = np.abs(np.concatenate([m["t_start_ev"] - m["t_start_kin"], m["t_end_ev"] - m["t_end_kin"]]))
    return {
        "pairs": len(m),
        "median_ms": float(np.median(d) * 1e3),
        "p95_ms": float(np.percentile(d, 95) * 1e3),
        "max_ms": float(d.max() * 1e3),
        "within_30ms_fraction": float(np.mean(d <= 0.03)),
    }


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, SECTIONS), __doc__)
    paths = params.paths
    p = params.segment
    cfg = p.settings()
    joints = list(JOINTS)

    episodes_path = paths["interim"] / "meta" / "episodes.parquet"
    if not episodes_path.exists():
        raise SegmentInputError(f"{episodes_path}: missing (run ingest first)")
    episodes = pd.read_parquet(episodes_path)
    check_table(episodes, EPISODE_KEYS, str(episodes_path))
    unknown = sorted(set(episodes["task"]) - set(TASKS))
    if unknown:
        raise SegmentInputError(f"{episodes_path}: unknown task(s) {unknown}")
    events_path = paths["interim"] / "meta" / "events.parquet"
    events = (
        pd.read_parquet(events_path)
        if events_path.exists()
        else pd.DataFrame(columns=["trial_id", "t", "event"])
    )
    if len(events):
        check_table(events, EVENTS, str(events_path))
    by_trial = {tid: df for tid, df in events.groupby("trial_id")}
    empty = pd.DataFrame(columns=["trial_id", "t", "event"])
    log.info("segmenting %d trials (n_jobs=%d)", len(episodes), p.n_jobs)

    data_dir = worker_path(paths["interim"] / "data")
    jobs = (
        delayed(segment_trial)(
            r.trial_id,
            r.task,
            data_dir / f"{r.trial_id}.parquet",
            by_trial.get(r.trial_id, empty),
            p.speed_joints,
            cfg,
        )
        for r in episodes.itertuples()
    )
    with parallel_backend(params.compute, p.n_jobs) as engine:
        log.info("per-trial work on %s", engine)
        runner = Parallel(return_as="generator")
        results = list(progress(runner(jobs), desc=STAGE, total=len(episodes)))
    rows = [row for res in results for row in res["rows"]]
    failures = {
        f"{res['trial_id']}:{m}": msg for res in results for m, msg in res["failures"].items()
    }
    for msg in failures.values():
        log.warning("segmentation failed: %s", msg)
    all_methods = pd.DataFrame(rows, columns=COLUMNS)
    # Downstream: events where the trial has a full events result, else kinematic.
    has_events = set(all_methods.loc[all_methods["method"] == "events", "trial_id"])
    chosen = all_methods[
        ((all_methods["method"] == "events") & all_methods["trial_id"].isin(has_events))
        | ((all_methods["method"] == "kinematic") & ~all_methods["trial_id"].isin(has_events))
    ]
    chosen = chosen.sort_values(["trial_id", "t_start"]).reset_index(drop=True)
    for df, name in ((chosen, "boundaries.parquet"), (all_methods, "all_methods.parquet")):
        if len(df):
            check_table(df, SEGMENTS, str(paths["segments"] / name), extra=[], finite=True)
    with atomic_dir(paths["segments"]) as out:
        chosen.to_parquet(out / "boundaries.parquet", index=False)
        all_methods.to_parquet(out / "all_methods.parquet", index=False)

    metrics: dict[str, Any] = {
        "n_trials": len(episodes),
        "n_trials_segmented": int(chosen["trial_id"].nunique()),
        "n_failures": len(failures),
        "method_used": chosen.groupby("method")["trial_id"].nunique().to_dict(),
        "agreement_events_vs_kinematic": _agreement(all_methods),
    }
    truth_path = paths["recordings"] / "truth" / "boundaries.parquet"
    if truth_path.exists():
        truth = pd.read_parquet(truth_path)
        check_table(truth, TRUTH, str(truth_path))
        truth = truth[truth["trial_id"].isin(episodes["trial_id"])]
        metrics["vs_truth"] = {
            m: _score(all_methods[all_methods["method"] == m], truth, len(episodes))
            for m in ("events", "kinematic")
        }
        metrics["vs_truth"]["used"] = _score(chosen, truth, len(episodes))
        used = metrics["vs_truth"]["used"]
        log.info(
            "vs truth (used): median %.1f ms, p95 %.1f ms, right count %d/%d",
            used["boundary_error_median_ms"] or np.nan,
            used["boundary_error_p95_ms"] or np.nan,
            used["trials_right_count"],
            used["trials_scored"],
        )
    else:
        truth = None
    paths["reports"].mkdir(parents=True, exist_ok=True)
    (paths["reports"] / f"{STAGE}.json").write_text(json.dumps(metrics, indent=2) + "\n")

    if params.rerun.enabled:
        n = params.rerun.sample_trials_per_task
        sample = [
            tid for _, g in episodes.groupby("task", sort=True) for tid in g["trial_id"].head(n)
        ]
        task_of = dict(zip(episodes["trial_id"], episodes["task"], strict=True))
        unreadable = {res["trial_id"] for res in results if "read" in res["failures"]}
        record(
            params,
            sample,
            lambda tid: _read_trial(paths["interim"] / "data" / f"{tid}.parquet", joints),
            task_of,
            all_methods,
            truth,
            unreadable,
            failures,
            joints,
            cfg,
            paths["reports"] / "rerun",
        )
    return 0
