"""Stage `ingest`: recordings in, clean time-aligned trials out (contracts.md).

``python -m pipeline ingest [--params params.yaml]``

Reads `paths.recordings` (the trial manifest, NESM logs, IMU logs, ``scene/``, and ``truth/``
where the recordings are simulated) and never changes a byte there (`pipeline.core.readonly`:
the folder is guarded for the whole run and its inventory compared before and after). The
manifest is checked first (`pipeline.ingest.manifest`): any violation refuses the stage before any
output exists. Writes `paths.interim` (LeRobot-v3-like: meta/info.json, meta/episodes.parquet,
meta/stats.json, meta/events.parquet, data/<trial_id>.parquet) whole or not at all
(`pipeline.core.atomic`), `reports/ingest.json`, `reports/ingest_quarantine.json` and
`reports/rerun/ingest.rrd`. A bad recording (integrity or plausibility, `pipeline.ingest.
plausibility`) is quarantined with its reason; when the quarantined share exceeds
`ingest.max_quarantine_fraction` the stage fails and leaves no `paths.interim`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline.core import kinematics as kin
from pipeline.core import schema
from pipeline.core.atomic import atomic_dir, atomic_write_text
from pipeline.core.compute import parallel_backend, worker_path
from pipeline.core.logs import progress
from pipeline.core.params import stage_sections
from pipeline.core.readonly import assert_unchanged, inventory, read_only
from pipeline.core.stage_cli import start_stage
from pipeline.core.stream import ParquetStream, iter_groups
from pipeline.core.tasks import TASKS
from pipeline.ingest import recording
from pipeline.ingest.errors import IngestError, ManifestError
from pipeline.ingest.manifest import SAFE_ID, ManifestCheck, check_recordings
from pipeline.ingest.params import SECTIONS, IngestParams
from pipeline.ingest.plausibility import PlausibilityLimits, check_imu, check_nesm
from pipeline.ingest.readers import (
    QuarantineReason,
    RecordingError,
    detect_format,
    read_imu,
    read_nesm,
    sha256_path,
)
from pipeline.ingest.trial import assemble_trial, clock_error_s, wps_rmse

STAGE = "ingest"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "limits", "ingest", "rerun", "compute", "paths")
log = logging.getLogger(f"pipeline.{STAGE}")

FEATURES = [c for c in schema.TRIAL if c != "gap"]


# ----------------------------------------------------------------------------- manifest


def checked_manifest(root: Path, cfg: IngestParams) -> ManifestCheck:
    """The manifest check (`pipeline.ingest.manifest`); `ManifestError` listing every violation.

    Runs before the stage creates anything: a bad manifest leaves every output as it was.
    """
    check = check_recordings(root, cfg)
    if not check.ok:
        raise ManifestError(check.path, check.violations)
    return check


def unmatched_reasons(check: ManifestCheck) -> list[QuarantineReason]:
    """One quarantine entry per manifest row without files and per recording without a row."""
    return [QuarantineReason(u.trial_id, u.file, None, None, u.reason, rule)
            for rule, group in (("manifest_files", check.unmatched), ("orphan", check.orphans))
            for u in group]


def load_truth(raw: Path) -> dict[str, Any] | None:
    """Simulated ground truth (`<paths.recordings>/truth/`), or None for real recordings.

    The per-trial clock truth is read whole (a row per trial); the joint truth (a row per
    sample) is not: ``"joints"`` is a `TruthJoints` that streams it in file order.
    """
    truth_dir = raw / "truth"
    if not (truth_dir / "joints.parquet").is_file():
        return None
    clock = pd.read_parquet(truth_dir / "clock.parquet").set_index("trial_id")
    return {"joints": TruthJoints(truth_dir / "joints.parquet"), "clock": clock}


class TruthJoints:
    """The true wPS (t, wPS) of each trial, read from ``truth/joints.parquet`` one trial at a
    time in file order (simulate writes it in manifest order, so this holds one trial).

    `take(tid)` returns that trial's arrays, or None when the file has none; trials passed over
    on the way are kept until asked for (a file in another order costs memory, never results).
    """

    def __init__(self, path: Path) -> None:
        self._groups = iter_groups(path, "trial_id", ["t", "wPS"])
        self._waiting: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._done = False

    def take(self, tid: str) -> tuple[np.ndarray, np.ndarray] | None:
        while tid not in self._waiting and not self._done:
            try:
                key, rows = next(self._groups)
            except StopIteration:
                self._done = True
                break
            arrays = (rows["t"].to_numpy(), rows["wPS"].to_numpy())
            if key in self._waiting:  # a trial in two runs of rows: join them
                prev = self._waiting[key]
                arrays = (np.concatenate([prev[0], arrays[0]]),
                          np.concatenate([prev[1], arrays[1]]))
            self._waiting[key] = arrays
        return self._waiting.pop(tid, None)


# ------------------------------------------------------------------------------- worker


def _feature_stats(table: pd.DataFrame) -> dict[str, list[float]]:
    """Per feature: n, sum, sum of squares, min, max (combined across trials later)."""
    out = {}
    for col in FEATURES:
        v = table[col].to_numpy(float)
        out[col] = [
            float(v.size),
            float(v.sum()),
            float((v**2).sum()),
            float(v.min()),
            float(v.max()),
        ]
    return out


def process_trial(
    row: dict[str, Any],
    raw: Path,
    data_dir: Path,
    cfg: IngestParams,
    truth: dict[str, Any] | None,
    record: bool,
    limits: PlausibilityLimits,
    root: Path | None = None,
) -> dict[str, Any]:
    """Read, check, align and write one trial; return its summary (or its quarantine reason).

    Runs in a joblib worker: the recordings folder `raw` is guarded read-only here too.
    `root`: the stage's working directory when `raw` and `data_dir` are relative to it (a worker
    elsewhere, e.g. on a Dask cluster, opens ``root / raw``); reasons name files under `raw` as
    the stage does.
    """
    if root is not None:
        out = process_trial(row, root / raw, root / data_dir, cfg, truth, record, limits)
        if "quarantine" in out:
            out["quarantine"] = _renamed(out["quarantine"], root / raw, raw)
        return out
    tid = row["trial_id"]
    target = data_dir / f"{tid}.parquet"
    if not SAFE_ID.fullmatch(str(tid)) or target.parent != data_dir:
        raise IngestError(f"trial id {tid!r} is not a safe file name (the manifest check "
                          "refuses it)")
    nesm_path, imu_path = raw / row["nesm_path"], raw / row["imu_path"]
    objects = TASKS[row["task"]].objects
    started = time.perf_counter()
    with read_only(raw):
        try:
            fmt = detect_format(nesm_path)
            nesm = read_nesm(nesm_path, cfg, objects)
            check_nesm(nesm, limits)
            imu_rec = read_imu(imu_path, cfg)
            check_imu(imu_rec, limits)
            trial = assemble_trial(nesm, imu_rec, cfg)
            schema.check_table(trial.table, schema.TRIAL, f"{tid} table", extra=[], finite=True)
        except RecordingError as err:
            return {"trial_id": tid, "quarantine": QuarantineReason.from_error(tid, err)}
        except schema.SchemaError as err:
            return {
                "trial_id": tid,
                "quarantine": QuarantineReason(tid, str(nesm_path), None, None, str(err),
                                               "schema"),
            }
        nesm_sha, imu_sha = sha256_path(nesm_path), sha256_path(imu_path)
    trial.table.to_parquet(target, index=False)
    episode = {
        "trial_id": tid,
        "task": row["task"],
        "position_index": int(row["position_index"]),
        "repetition": int(row["repetition"]),
        "subject_id": str(row["subject_id"]),
        "upper_arm_m": float(row["upper_arm_m"]),
        "forearm_m": float(row["forearm_m"]),
        "n_samples": len(trial.table),
        "duration_s": float(trial.table["t"].iloc[-1]),
        "source_format": fmt,
        "clock_offset_s": trial.clock.offset_s,
        "clock_drift_ppm": trial.clock.drift_ppm,
    }
    for obj in cfg.objects:
        pos = trial.objects.get(obj, np.full(3, np.nan))
        for k, axis in enumerate("xyz"):
            episode[f"{obj}_{axis}"] = float(pos[k])
    episode["nesm_sha256"] = nesm_sha
    episode["imu_sha256"] = imu_sha
    out: dict[str, Any] = {
        "trial_id": tid,
        "episode": episode,
        "events": trial.events.assign(trial_id=tid)[["trial_id", "t", "event"]],
        "stats": _feature_stats(trial.table),
        "messages": sum(nesm.counts.values()) + sum(imu_rec.counts.values()),
        "dropped": sum(trial.dropped.values()),
        "duplicates": sum(trial.duplicates.values()),
        "reordered": sum(trial.reordered.values()),
        "gap_samples": trial.n_gap_samples,
        "gated_fraction": trial.wps.gated_fraction,
        "seconds": time.perf_counter() - started,
    }
    if truth is not None and tid in truth["joints"]:
        t_true, wps_true = truth["joints"][tid]
        out["wps_sq_err"] = {
            k: v for k, v in wps_rmse(trial.table, t_true, wps_true, squared_sum=True).items()
        }
        if tid in truth["clock"].index:
            c = truth["clock"].loc[tid]
            out["clock_error_s"] = clock_error_s(
                trial, float(c["offset_s"]), float(c["drift_ppm"]), int(c["nesm_t0_ns"])
            )
    if record:
        out["record"] = {
            "t_raw": (nesm.joints.stamp_ns - trial.t0_ns) / 1e9,
            "q_raw": nesm.joints.fields["position"],
            "table": trial.table,
            "imu": trial.imu_on_grid,
            "heading": trial.wps.hand_heading,
            "truth": truth["joints"].get(tid) if truth else None,
        }
    return out


def _renamed(reason: QuarantineReason, seen_as: Path, name: Path) -> QuarantineReason:
    """`reason` with the folder `seen_as` (a worker's absolute path) named `name` again."""
    old, new = f"{seen_as}/", f"{name}/"
    if old == new:
        return reason
    return dataclasses.replace(
        reason, file=reason.file.replace(old, new), reason=reason.reason.replace(old, new))


# --------------------------------------------------------------------------------- main


def _summary(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, float)
    return {
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "min": float(a.min()),
        "max": float(a.max()),
        "p95": float(np.percentile(a, 95)),
    }


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, SECTIONS), __doc__)
    paths = params.paths
    cfg: IngestParams = params.ingest
    raw, out = paths["recordings"], paths["interim"]
    started = time.perf_counter()

    check = checked_manifest(raw, cfg)  # refuses before any output exists
    limits = PlausibilityLimits.from_params(
        params.limits.mechanical_deg.as_array_rad()[: len(kin.NESM_JOINTS)], cfg.plausibility)
    reasons = unmatched_reasons(check)
    manifest = check.usable
    truth = load_truth(raw)
    log.info(
        "ingesting %d trials from %s (%s) into %s with %d jobs (truth: %s)",
        len(manifest),
        raw,
        "simulated" if paths.simulated else "recordings",
        out,
        cfg.n_jobs,
        "yes" if truth else "no",
    )
    before = inventory(raw)
    with read_only(raw), atomic_dir(out) as tmp:
        result = _ingest(params, raw, tmp, manifest, reasons, truth, limits, check, started)
        assert_unchanged(raw, before)  # C code the audit hook cannot see: proof by inventory
        result["metrics"]["recordings"] = {
            "folder": str(raw),
            "source": "simulated" if paths.simulated else "recordings",
            "entries": len(before),
            "unchanged": True,
        }
        _write_reports(paths["reports"], cfg, result)
        if params.rerun.enabled:
            _record_run(params, result)
        metrics = result["metrics"]
        if metrics["quarantined_fraction"] > cfg.max_quarantine_fraction:
            message = (
                f"quarantined {metrics['quarantined']} of {metrics['trials_in']} trials "
                f"({100 * metrics['quarantined_fraction']:.1f}%) > ingest.max_quarantine_fraction "
                f"{100 * cfg.max_quarantine_fraction:.1f}%; see "
                f"{paths['reports'] / f'{STAGE}_quarantine.json'}; no {out} is written"
            )
            log.error("%s", message)
            raise IngestError(message)
    log.info("%s written (%d trials)", out, result["metrics"]["trials_out"])
    return 0


def _ingest(params, raw: Path, out: Path, manifest: pd.DataFrame,
            reasons: list[QuarantineReason], truth: dict[str, Any] | None,
            limits: PlausibilityLimits, check: ManifestCheck, started: float) -> dict[str, Any]:
    """Every trial into `out` (the stage's temporary folder); the metrics and the samples."""
    cfg: IngestParams = params.ingest
    (out / "meta").mkdir(parents=True)
    (out / "data").mkdir(parents=True)
    n_rec = params.rerun.sample_trials_per_task if params.rerun.enabled else 0
    seen: Counter[str] = Counter()
    record = []
    for task in manifest["task"]:
        record.append(seen[task] < n_rec)
        seen[task] += 1
    rows = manifest.to_dict("records")
    root = worker_path(".")
    jobs = (
        delayed(process_trial)(
            row, raw, out / "data", cfg, _truth_for(truth, row["trial_id"]), rec_it, limits, root
        )
        for row, rec_it in zip(rows, record, strict=True)
    )
    episodes, stats, samples = [], {}, {}
    metrics_rows: list[dict[str, Any]] = []
    # Streamed: each trial's events go to the file as the trial comes back (in trial order).
    events = ParquetStream(out / "meta/events.parquet", compression="snappy",
                           empty=pd.DataFrame({"trial_id": [], "t": [], "event": []}))
    with parallel_backend(params.compute, cfg.n_jobs) as engine, events:
        log.info("per-trial work on %s", engine)
        runner = Parallel(return_as="generator", batch_size=2)
        for res in progress(runner(jobs), desc=STAGE, total=len(rows)):
            if "quarantine" in res:
                reasons.append(res["quarantine"])
                log.warning("quarantined %s: %s", res["trial_id"], res["quarantine"].reason)
                continue
            episodes.append(res["episode"])
            if len(res["events"]):
                events.write(res["events"])
            for col, (n, s, ss, lo, hi) in res["stats"].items():
                acc = stats.setdefault(col, [0.0, 0.0, 0.0, np.inf, -np.inf])
                acc[0] += n
                acc[1] += s
                acc[2] += ss
                acc[3] = min(acc[3], lo)
                acc[4] = max(acc[4], hi)
            if "record" in res:
                samples[res["trial_id"]] = res.pop("record")
            metrics_rows.append(
                {k: v for k, v in res.items() if k not in ("episode", "events", "stats")}
            )
    for r in reasons[: len(check.unmatched) + len(check.orphans)]:
        log.warning("quarantined %s: %s (%s)", r.trial_id, r.reason, r.file)

    episodes_df = pd.DataFrame(episodes)
    if len(episodes_df):
        schema.check_table(episodes_df, schema.EPISODES, "meta/episodes.parquet")
    episodes_df.to_parquet(out / "meta/episodes.parquet", index=False)
    feature_stats = {}
    for col, (n, s, ss, lo, hi) in stats.items():
        mean = s / n
        feature_stats[col] = {
            "mean": mean,
            "std": float(np.sqrt(max(ss / n - mean**2, 0.0))),
            "min": lo,
            "max": hi,
        }
    (out / "meta/stats.json").write_text(json.dumps(feature_stats, indent=2) + "\n")
    info = {
        "codebase_version": "exo-lbd-interim-v1 (LeRobot v3-like)",
        "rate_hz": cfg.rate_hz,
        "n_trials": len(episodes_df),
        "n_samples": int(episodes_df["n_samples"].sum()) if len(episodes_df) else 0,
        "time": "t: s from the trial start (first NESM joint state), NESM clock",
        "features": {
            c: {"dtype": "bool" if k == "b" else "float64", "unit": schema.UNITS[c]}
            for c, k in schema.TRIAL.items()
        },
        "joints": list(kin.JOINTS),
        "objects": list(cfg.objects),
        "object_frame": "base (tracker_to_base applied), metres; the pose at the trial start",
        "data_path": "data/{trial_id}.parquet",
        "source": str(raw),
    }
    (out / "meta/info.json").write_text(json.dumps(info, indent=2) + "\n")

    # Trials in: every manifest row, plus every recording without a row. Each quarantine entry
    # is one of them (a row without files, a recording without a row, a failed trial).
    n_in = len(check.rows) + len(check.orphans)
    n_out = len(episodes_df)
    n_quarantined = n_in - n_out
    if n_quarantined != len(reasons):
        raise IngestError(f"internal: {n_in} trials in, {n_out} out, but {len(reasons)} "
                          "quarantine entries")
    fraction = n_quarantined / max(n_in, 1)
    metrics: dict[str, Any] = {
        "trials_in": n_in,
        "trials_out": n_out,
        "quarantined": n_quarantined,
        "quarantined_fraction": fraction,
        "quarantined_by_rule": dict(Counter(r.rule for r in reasons)),
        "formats": dict(Counter(episodes_df["source_format"])) if n_out else {},
        "messages": {
            "read": int(sum(m["messages"] for m in metrics_rows)),
            "dropped": int(sum(m["dropped"] for m in metrics_rows)),
            "duplicated": int(sum(m["duplicates"] for m in metrics_rows)),
            "reordered": int(sum(m["reordered"] for m in metrics_rows)),
        },
        "gap_samples": int(sum(m["gap_samples"] for m in metrics_rows)),
        "clock": {
            "offset_s": _summary(list(episodes_df.get("clock_offset_s", []))),
            "drift_ppm": _summary(list(episodes_df.get("clock_drift_ppm", []))),
        },
        "wps_gated_fraction": _summary([m["gated_fraction"] for m in metrics_rows]),
        # Whether the recordings carried simulated ground truth to score against (real ones
        # do not); summarize reports the truth-scored figures as "not measured" without it.
        "ground_truth": truth is not None,
        "wall_s": time.perf_counter() - started,
    }
    scored = [m for m in metrics_rows if "wps_sq_err" in m]
    if scored:
        n = sum(m["wps_sq_err"]["n"] for m in scored)
        metrics["wps_rmse_deg"] = {
            k: float(np.rad2deg(np.sqrt(sum(m["wps_sq_err"][k] for m in scored) / n)))
            for k in ("raw", "filtered", "smoothed")
        }
        metrics["wps_rmse_deg"]["smoothed_over_raw"] = (
            metrics["wps_rmse_deg"]["smoothed"] / metrics["wps_rmse_deg"]["raw"]
        )
        per_trial = [
            float(np.rad2deg(np.sqrt(m["wps_sq_err"]["smoothed"] / m["wps_sq_err"]["n"])))
            for m in scored
        ]
        metrics["wps_rmse_deg"]["smoothed_per_trial"] = _summary(per_trial)
    clocked = [m["clock_error_s"] * 1e3 for m in metrics_rows if "clock_error_s" in m]
    if clocked:
        metrics["clock"]["alignment_error_ms"] = _summary(clocked)
    log.info(
        "ingested %d of %d trials (%d quarantined) in %.1f s",
        n_out,
        n_in,
        n_quarantined,
        metrics["wall_s"],
    )
    return {"metrics": metrics, "reasons": reasons, "episodes": episodes_df,
            "metrics_rows": metrics_rows, "samples": samples}


def _write_reports(reports: Path, cfg: IngestParams, result: dict[str, Any]) -> None:
    metrics = result["metrics"]
    atomic_write_text(reports / f"{STAGE}.json", json.dumps(metrics, indent=2) + "\n")
    quarantine = {
        "max_quarantine_fraction": cfg.max_quarantine_fraction,
        "quarantined_fraction": metrics["quarantined_fraction"],
        "reasons": [asdict(r) for r in result["reasons"]],
    }
    atomic_write_text(reports / f"{STAGE}_quarantine.json", json.dumps(quarantine, indent=2)
                      + "\n")


def _record_run(params, result: dict[str, Any]) -> None:
    recording.record(params, result["samples"], result["episodes"], result["metrics_rows"],
                     result["reasons"], params.paths["reports"] / "rerun")


def _truth_for(truth: dict[str, Any] | None, tid: str) -> dict[str, Any] | None:
    """Only this trial's truth goes to the worker (streaming: no dataset-sized arguments)."""
    if truth is None:
        return None
    wps = truth["joints"].take(tid)
    joints = {tid: wps} if wps is not None else {}
    clock = truth["clock"].loc[[tid]] if tid in truth["clock"].index else truth["clock"].iloc[:0]
    return {"joints": joints, "clock": clock}
