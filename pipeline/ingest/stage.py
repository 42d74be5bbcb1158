"""Stage `ingest`: raw bags and MCAP logs in, clean time-aligned trials out (contracts.md).

``python -m pipeline ingest [--params params.yaml] [--reports reports]``

Reads `paths.raw` (the trial manifest, NESM logs, IMU logs, truth where simulated), writes
`paths.interim` (LeRobot-v3-like: meta/info.json, meta/episodes.parquet, meta/stats.json,
meta/events.parquet, data/<trial_id>.parquet), `reports/ingest.json`,
`reports/ingest_quarantine.json` and `reports/rerun/ingest.rrd`. A bad recording is quarantined
with its reason; the stage fails only when the quarantined share exceeds
`ingest.max_quarantine_fraction`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import shutil
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
from joblib import Parallel, delayed

from pipeline.core import kinematics as kin
from pipeline.core import schema
from pipeline.core.compute import parallel_backend, worker_path
from pipeline.core.logs import progress, setup_stage_logging
from pipeline.core.params import load_params, stage_sections
from pipeline.core.stream import ParquetStream, iter_groups
from pipeline.core.tasks import TASKS
from pipeline.core.viz import (
    attach_warnings,
    close_recording,
    log_scalars_over_time,
    open_recording,
)
from pipeline.ingest.errors import IngestError
from pipeline.ingest.params import SECTIONS, IngestParams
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
PARAMS = ("seed", "ingest", "rerun", "compute", "paths")
log = logging.getLogger(f"pipeline.{STAGE}")

FEATURES = [c for c in schema.TRIAL if c != "gap"]


# ----------------------------------------------------------------------------- manifest


def load_manifest(raw: Path, cfg: IngestParams) -> tuple[pd.DataFrame, list[QuarantineReason]]:
    """Manifest rows whose recordings exist, and reasons for rows without files and for
    recordings without a row."""
    path = raw / cfg.manifest.file
    if not path.is_file():
        raise IngestError(f"{path}: trial manifest not found")
    try:
        manifest = pd.read_csv(path, dtype={"trial_id": str, "subject_id": str})
    except Exception as exc:
        raise IngestError(f"{path}: unreadable manifest: {exc}") from None
    missing = [c for c in cfg.manifest.columns if c not in manifest.columns]
    if missing:
        raise IngestError(f"{path}: manifest misses columns {missing}")
    schema.check_table(manifest, schema.MANIFEST, str(path))
    reasons: list[QuarantineReason] = []
    dup = manifest["trial_id"].duplicated(keep="first")
    for tid in manifest.loc[dup, "trial_id"]:
        reasons.append(
            QuarantineReason(
                tid, str(path), None, None, "duplicate manifest row (the first one is used)"
            )
        )
    manifest = manifest[~dup]
    ok = []
    for row in manifest.itertuples():
        absent = [
            p
            for p in (row.nesm_path, row.imu_path)
            if not isinstance(p, str) or not (raw / p).exists()
        ]
        if absent:
            reasons.append(
                QuarantineReason(
                    row.trial_id,
                    str(path),
                    None,
                    None,
                    f"manifest row without files: {absent} missing",
                )
            )
        if row.task not in TASKS:
            reasons.append(
                QuarantineReason(row.trial_id, str(path), None, None, f"unknown task {row.task!r}")
            )
            absent = absent or ["task"]
        ok.append(not absent)
    referenced = {str((raw / p).resolve()) for p in manifest["nesm_path"].dropna()} | {
        str((raw / p).resolve()) for p in manifest["imu_path"].dropna()
    }
    for sub in ("nesm", "imu"):
        folder = raw / sub
        if not folder.is_dir():
            continue
        for item in sorted(folder.iterdir()):
            if str(item.resolve()) not in referenced:
                reasons.append(
                    QuarantineReason(
                        item.stem, str(item), None, None, "recording without a manifest row"
                    )
                )
    return manifest[np.array(ok, dtype=bool)].reset_index(drop=True), reasons


def load_truth(raw: Path) -> dict[str, Any] | None:
    """Simulated ground truth (`data/raw/truth/`), or None for real recordings.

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
    root: Path | None = None,
) -> dict[str, Any]:
    """Read, align and write one trial; return its summary (or its quarantine reason).

    `root`: the stage's working directory when `raw` and `data_dir` are relative to it (a worker
    elsewhere, e.g. on a Dask cluster, opens ``root / raw``); reasons name files as ``raw/...``.
    """
    if root is not None:
        out = process_trial(row, root / raw, root / data_dir, cfg, truth, record)
        if "quarantine" in out:
            out["quarantine"] = _relative_to(out["quarantine"], root)
        return out
    tid = row["trial_id"]
    nesm_path, imu_path = raw / row["nesm_path"], raw / row["imu_path"]
    objects = TASKS[row["task"]].objects
    started = time.perf_counter()
    try:
        fmt = detect_format(nesm_path)
        nesm = read_nesm(nesm_path, cfg, objects)
        imu_rec = read_imu(imu_path, cfg)
        trial = assemble_trial(nesm, imu_rec, cfg)
        schema.check_table(trial.table, schema.TRIAL, f"{tid} table", extra=[], finite=True)
    except RecordingError as err:
        return {"trial_id": tid, "quarantine": QuarantineReason.from_error(tid, err)}
    except schema.SchemaError as err:
        return {
            "trial_id": tid,
            "quarantine": QuarantineReason(tid, str(nesm_path), None, None, str(err)),
        }
    trial.table.to_parquet(data_dir / f"{tid}.parquet", index=False)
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
    episode["nesm_sha256"] = sha256_path(nesm_path)
    episode["imu_sha256"] = sha256_path(imu_path)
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


def _relative_to(reason: QuarantineReason, root: Path) -> QuarantineReason:
    """`reason` with ``root/`` taken off the file names it holds (as the stage names them)."""
    prefix = str(root).rstrip("/") + "/"
    return dataclasses.replace(
        reason, file=reason.file.replace(prefix, ""), reason=reason.reason.replace(prefix, ""))


# -------------------------------------------------------------------------------- rerun


def _blueprint(samples: list[str]) -> rrb.Blueprint:
    tabs = []
    for tid in samples:
        base = f"trials/{tid}"
        tabs.append(
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.TimeSeriesView(
                        origin=f"{base}/joints", name=f"{tid}: joints raw vs aligned"
                    ),
                    rrb.Spatial3DView(origin=f"{base}/imu", name=f"{tid}: IMU orientations"),
                ),
                rrb.Horizontal(
                    rrb.TimeSeriesView(
                        origin=f"{base}/wps", name=f"{tid}: wPS raw/filt/smooth/truth"
                    ),
                    rrb.TimeSeriesView(origin=f"{base}/imu_euler", name=f"{tid}: IMU orientation"),
                ),
                name=tid,
            )
        )
    summary = rrb.Vertical(
        rrb.TimeSeriesView(origin="clock", name="clock offset / drift / error per trial"),
        rrb.TextLogView(origin="logs", name="warnings"),
        name="clock",
    )
    return rrb.Blueprint(rrb.Tabs(summary, *tabs), collapse_panels=True)


def _record_trial(rec: rr.RecordingStream, tid: str, data: dict[str, Any]) -> None:
    from scipy.spatial.transform import Rotation

    base = f"trials/{tid}"
    table = data["table"]
    t = table["t"].to_numpy()
    log_scalars_over_time(
        rec, f"{base}/joints/raw", data["t_raw"], np.rad2deg(data["q_raw"]), kin.NESM_JOINTS
    )
    log_scalars_over_time(
        rec,
        f"{base}/joints/aligned",
        t,
        np.rad2deg(table[list(kin.NESM_JOINTS)].to_numpy()),
        kin.NESM_JOINTS,
    )
    wps = np.rad2deg(table[["wPS_raw", "wPS_filt", "wPS"]].to_numpy())
    log_scalars_over_time(rec, f"{base}/wps", t, wps, ["raw", "filtered", "smoothed"])
    if data["truth"] is not None:
        tt, wt = data["truth"]
        log_scalars_over_time(rec, f"{base}/wps", tt, np.rad2deg(wt)[:, None], ["truth"])
    log_scalars_over_time(
        rec, f"{base}/wps", t, np.rad2deg(data["heading"])[:, None], ["hand_imu_heading_offset"]
    )
    for k, seg in enumerate(("forearm", "hand")):
        quat = data["imu"][f"{seg}_quat"]
        log_scalars_over_time(
            rec,
            f"{base}/imu_euler/{seg}",
            t,
            Rotation.from_quat(quat).as_euler("xyz", degrees=True),
            ["roll", "pitch", "yaw"],
        )
        entity = f"{base}/imu/{seg}"
        rec.log(
            entity,
            rr.Boxes3D(
                half_sizes=[[0.04, 0.025, 0.01]],
                centers=[[0.0, 0.15 * k - 0.075, 0.0]],
                colors=[[60, 140, 230] if k == 0 else [230, 120, 40]],
                labels=[seg],
            ),
            static=True,
        )
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn("time", duration=t)],
            columns=rr.Transform3D.columns(quaternion=quat),
        )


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
    parser = argparse.ArgumentParser(prog="python -m pipeline ingest", description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args(argv)
    params = load_params(args.params, stage_sections(PARAMS, SECTIONS))  # before any work
    paths = params.paths
    setup_stage_logging(STAGE, paths["reports"] / "logs")
    cfg: IngestParams = params.ingest
    raw, out = paths["raw"], paths["interim"]
    started = time.perf_counter()

    manifest, reasons = load_manifest(raw, cfg)
    n_manifest = len(manifest) + len(
        {
            r.trial_id
            for r in reasons
            if r.reason.startswith(("manifest row without", "unknown task"))
        }
    )
    truth = load_truth(raw)
    log.info(
        "ingesting %d trials from %s into %s with %d jobs (truth: %s)",
        len(manifest),
        raw,
        out,
        cfg.n_jobs,
        "yes" if truth else "no",
    )
    if out.exists():
        shutil.rmtree(out)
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
            row, raw, out / "data", cfg, _truth_for(truth, row["trial_id"]), rec_it, root
        )
        for row, rec_it in zip(rows, record, strict=True)
    )
    episodes, stats, samples = [], {}, {}
    metrics_rows: list[dict[str, Any]] = []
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

    # Trials in: every distinct manifest row, plus every recording without a row.
    n_orphans = sum(1 for r in reasons if r.reason == "recording without a manifest row")
    n_in = n_manifest + n_orphans
    n_out = len(episodes_df)
    n_quarantined = n_in - n_out
    fraction = n_quarantined / max(n_in, 1)
    metrics: dict[str, Any] = {
        "trials_in": n_in,
        "trials_out": n_out,
        "quarantined": n_quarantined,
        "quarantined_fraction": fraction,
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
    paths["reports"].mkdir(parents=True, exist_ok=True)
    (paths["reports"] / f"{STAGE}.json").write_text(json.dumps(metrics, indent=2) + "\n")
    quarantine = {
        "max_quarantine_fraction": cfg.max_quarantine_fraction,
        "quarantined_fraction": fraction,
        "reasons": [asdict(r) for r in reasons],
    }
    (paths["reports"] / f"{STAGE}_quarantine.json").write_text(
        json.dumps(quarantine, indent=2) + "\n"
    )
    log.info(
        "ingested %d of %d trials (%d quarantined) in %.1f s",
        n_out,
        n_in,
        n_quarantined,
        metrics["wall_s"],
    )

    if params.rerun.enabled:
        rec = open_recording(
            STAGE,
            params.seed,
            _blueprint(list(samples)),
            paths["reports"] / "rerun",
            application_id=params.rerun.application_id,
        )
        handler = attach_warnings(rec)
        try:
            for r in reasons:
                rec.log(
                    "logs",
                    rr.TextLog(
                        f"quarantined {r.trial_id}: {r.file} [{r.topic}] {r.reason}",
                        level=rr.TextLogLevel.WARN,
                    ),
                )
            if n_out:
                idx = np.arange(n_out, dtype=float)
                for name, values in (
                    ("offset_ms", episodes_df["clock_offset_s"] * 1e3),
                    ("drift_ppm", episodes_df["clock_drift_ppm"]),
                ):
                    rec.send_columns(
                        f"clock/{name}",
                        indexes=[rr.TimeColumn("trial", sequence=idx.astype(int))],
                        columns=rr.Scalars.columns(scalars=np.asarray(values, float)),
                    )
                err = [m.get("clock_error_s", np.nan) * 1e3 for m in metrics_rows]
                rec.send_columns(
                    "clock/alignment_error_ms",
                    indexes=[rr.TimeColumn("trial", sequence=idx.astype(int))],
                    columns=rr.Scalars.columns(scalars=np.asarray(err, float)),
                )
            for tid, data in samples.items():
                _record_trial(rec, tid, data)
        finally:
            logging.getLogger().removeHandler(handler)
            close_recording(rec)

    if fraction > cfg.max_quarantine_fraction:
        log.error(
            "quarantined %d of %d trials (%.1f%%) > ingest.max_quarantine_fraction %.1f%%; see %s",
            n_quarantined,
            n_in,
            100 * fraction,
            100 * cfg.max_quarantine_fraction,
            paths["reports"] / f"{STAGE}_quarantine.json",
        )
        return 1
    return 0


def _truth_for(truth: dict[str, Any] | None, tid: str) -> dict[str, Any] | None:
    """Only this trial's truth goes to the worker (streaming: no dataset-sized arguments)."""
    if truth is None:
        return None
    wps = truth["joints"].take(tid)
    joints = {tid: wps} if wps is not None else {}
    clock = truth["clock"].loc[[tid]] if tid in truth["clock"].index else truth["clock"].iloc[:0]
    return {"joints": joints, "clock": clock}
