"""Stage `fit`: DMP parameters of every demonstrated subtask (contracts.md "data/fit/").

``python -m pipeline fit [--params params.yaml] [--interim data/interim]
[--segments data/segments] [--out data/fit] [--reports reports]``

Every (trial, subtask) of `data/segments/boundaries.parquet` is a demonstration. One basis per
(subtask, joint) is built from the critical points of all its demonstrations (eqs 5–9), the LWR
weights (eqs 10–12) are fitted per demonstration and each is reconstructed with the fast rollout
to give its RMSE. A sweep over kernel counts compares the critical-point allocation with the
uniform ones (`reports/fit_kernels.csv`). Work runs in parallel over trials (reading, smoothing,
critical points) and over subtasks (pooling, fitting).
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
from joblib import Parallel, delayed

from pipeline.core.atomic import atomic_dir
from pipeline.core.compute import parallel_backend, worker_path
from pipeline.core.kinematics import JOINTS
from pipeline.core.logs import progress
from pipeline.core.params import stage_sections
from pipeline.core.schema import check_table
from pipeline.core.stage_cli import start_stage
from pipeline.core.stream import ParquetStream
from pipeline.core.tasks import SUBTASK_IDS
from pipeline.fit import subtask as fitting
from pipeline.fit.errors import FitInputError
from pipeline.fit.params import SECTIONS, FitParams
from pipeline.fit.recording import record

STAGE = "fit"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "fit", "rerun", "compute", "paths")
log = logging.getLogger(f"pipeline.{STAGE}")

ALLOCATIONS = ("critical", "uniform", "uniform_eq7")
# contracts.md "data/fit/"
BASIS = {
    "subtask": "O",
    "joint": "O",
    "n_kernels": "i",
    "centres": "O",
    "widths": "O",
    "alpha_x": "f",
    "alpha_q": "f",
    "beta_q": "f",
    "tau": "f",
    "mode": "O",
    "amplitude": "f",
    "critical_points": "O",
}
DMP_TABLE = {
    "trial_id": "O",
    "task": "O",
    "position_index": "i",
    "repetition": "i",
    "subtask": "O",
    "joint": "O",
    "q0": "f",
    "g": "f",
    "tau": "f",
    "mode": "O",
    "scale": "f",
    "weights": "O",
    "rmse": "f",
    "critical_points": "O",
}
# Its Parquet types, fixed (a first chunk of rows without critical points must not decide them).
DMP_ARROW = pa.schema(
    [(c, pa.list_(pa.float64()) if c in ("weights", "critical_points")
      else {"O": pa.large_string(), "i": pa.int64(), "f": pa.float64()}[k])
     for c, k in DMP_TABLE.items()]
)
SEGMENTS = {"trial_id": "O", "subtask": "O", "t_start": "f", "t_end": "f"}
EPISODE_KEYS = {"trial_id": "O", "task": "O", "position_index": "i", "repetition": "i"}


def _demo_samples(
    t: np.ndarray, q: np.ndarray, t0: float, t1: float, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """The subtask's samples on a grid from its onset t0 to offset t1 (interpolated, (T, J))."""
    n = max(round((t1 - t0) * rate_hz) + 1, 2)
    tt = np.linspace(t0, t1, n)
    return tt - t0, np.stack([np.interp(tt, t, q[:, j]) for j in range(q.shape[1])], axis=1)


def _read_trial(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t (T,), q (T, J) and the gap flags (T,) of one trial table."""
    if not path.exists():
        raise FitInputError(f"{path}: missing trial table")
    df = pd.read_parquet(path)
    check_table(df, {"t": "f", **{j: "f" for j in JOINTS}}, str(path), finite=True)
    t, q = df["t"].to_numpy(float), df[list(JOINTS)].to_numpy(float)
    gap = df["gap"].to_numpy(bool) if "gap" in df else np.zeros(len(t), bool)
    return t, q, gap


def _cut(t: np.ndarray, q: np.ndarray, t0: float, t1: float, p: FitParams) -> fitting.Demo:
    """The demonstration between t0 and t1 of a trial, smoothed (`fitting.prepare_demo`)."""
    tt, qq = _demo_samples(t, q, t0, t1, 1.0 / float(np.median(np.diff(t))))
    return fitting.prepare_demo(tt, qq, p.smooth_window_s, p.polyorder)


DEMO_FIELDS = ("s", "q", "qs", "dq", "ddq")


def prepare_trial(
    path: Path, spans: pd.DataFrame, p: FitParams, spill_dir: Path
) -> list[dict[str, Any]]:
    """Worker, pass 1: read one trial, cut its subtasks, smooth them; return per demonstration
    only its summary (critical points, q0, g, range, tau) and leave its samples in
    ``spill_dir/<trial>.npz`` for pass 2 (so nothing dataset-sized travels or stays in memory)."""
    t, q, gap = _read_trial(path)
    crit = p.critical_settings()
    out, arrays = [], {}
    spill = spill_dir / f"{path.stem}.npz"
    for r in spans.itertuples():
        if gap[(t >= r.t_start) & (t <= r.t_end)].any():
            # Interpolated across a dropout: not a demonstration to learn from.
            out.append({"trial_id": r.trial_id, "subtask": r.subtask, "skipped": "gap"})
            continue
        demo = _cut(t, q, r.t_start, r.t_end, p)
        q0, g, ranges, tau = fitting.demo_summary(demo)
        key = f"d{len(arrays) // len(DEMO_FIELDS)}"
        for field in DEMO_FIELDS:
            arrays[f"{key}.{field}"] = getattr(demo, field)
        out.append(
            {
                "trial_id": r.trial_id,
                "subtask": r.subtask,
                "t_start": r.t_start,
                "t_end": r.t_end,
                "points": fitting.demo_critical_points(demo, crit),
                "q0": q0,
                "g": g,
                "range": ranges,
                "tau": tau,
                "spill": (str(spill), key),
            }
        )
    if arrays:
        np.savez(spill, **arrays)
    return out


def _spilled_demo(it: dict[str, Any]) -> fitting.Demo:
    """The demonstration `prepare_trial` left on disk for item `it` (the same arrays)."""
    path, key = it["spill"]
    with np.load(path) as z:
        return fitting.Demo(*(z[f"{key}.{f}"] for f in DEMO_FIELDS), tau=float(it["tau"]))


Variant = tuple[int, str]  # (kernel count, allocation)


def subtask_models(
    items: list[dict[str, Any]], p: FitParams, variants: list[Variant]
) -> dict[Variant, fitting.SubtaskModel]:
    """One subtask's shared model (basis, modes, amplitude) per variant, from the summaries."""
    points = [it["points"] for it in items]
    q0, g, ranges = (np.stack([it[k] for it in items]) for k in ("q0", "g", "range"))
    taus = [it["tau"] for it in items]
    return {
        (n, alloc): fitting.subtask_model(points, q0, g, ranges, taus, n, p.constants(),
                                      p.allocation_settings(alloc), p.critical_settings(),
                                      p.mode_threshold)
        for n, alloc in variants
    }


@dataclass
class SubtaskResult:
    """One subtask's fit with the stage's kernels, and the sweep's RMSE per variant."""

    model: fitting.SubtaskModel
    q0: np.ndarray  # (D, J)
    g: np.ndarray
    scale: np.ndarray  # (D, J)
    weights: np.ndarray  # (D, J, N)
    rmse: np.ndarray  # (D, J) [rad]
    end_residual: np.ndarray  # (D, J) [rad]
    sweep_rmse: dict[Variant, np.ndarray]  # (D, J) per sweep variant [rad]


def fit_subtask_streamed(
    items: list[dict[str, Any]],
    models: dict[Variant, fitting.SubtaskModel],
    main: Variant,
    sweep: list[Variant],
    p: FitParams,
) -> SubtaskResult:
    """Worker, pass 2: every demonstration of one subtask loaded from where pass 1 left it, one
    at a time, fitted with the main model and reconstructed with each sweep variant's.

    Memory holds one demonstration and the rollout maps of this subtask's variants, whatever
    the number of trials. The same numbers as `fitting.fit_subtask` on all demonstrations at once.
    """
    maps = {v: fitting.model_maps(m, p.grid_samples) for v, m in models.items()}
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("weights", "scale", "rmse", "residual")}
    swept: dict[Variant, list[np.ndarray]] = {v: [] for v in sweep}
    for it in items:
        demo = _spilled_demo(it)
        for v in dict.fromkeys([main, *sweep]):
            weights, scale, rmse, residual = fitting.fit_demo(demo, models[v], maps[v])
            if v == main:
                for k, a in zip(out, (weights, scale, rmse, residual), strict=True):
                    out[k].append(a)
            if v in swept:
                swept[v].append(rmse)
    return SubtaskResult(
        models[main],
        np.stack([it["q0"] for it in items]),
        np.stack([it["g"] for it in items]),
        np.stack(out["scale"]),
        np.stack(out["weights"]),
        np.stack(out["rmse"]),
        np.stack(out["residual"]),
        {v: np.stack(r) for v, r in swept.items()},
    )


def _table(
    sub: str, res: SubtaskResult, items: list[dict[str, Any]], meta: pd.DataFrame
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The basis rows and the dmp rows (one per demonstration and joint) of one subtask."""
    m = res.model
    c = m.basis.constants
    basis_rows = pd.DataFrame(
        [
            {
                "subtask": sub,
                "joint": jn,
                "n_kernels": m.basis.n_kernels,
                "centres": m.basis.centres[j].tolist(),
                "widths": m.basis.widths[j].tolist(),
                "alpha_x": c.alpha_x,
                "alpha_q": c.alpha_q,
                "beta_q": c.beta_q,
                "tau": m.tau,
                "mode": m.modes[j],
                "amplitude": float(m.amplitude[j]),
                "critical_points": m.critical_points[j].tolist(),
            }
            for j, jn in enumerate(JOINTS)
        ],
        columns=list(BASIS),
    )
    dmp_rows = []
    for i, it in enumerate(items):
        ep = meta.loc[it["trial_id"]]
        for j, jn in enumerate(JOINTS):
            dmp_rows.append(
                {
                    "trial_id": it["trial_id"],
                    "task": ep["task"],
                    "position_index": int(ep["position_index"]),
                    "repetition": int(ep["repetition"]),
                    "subtask": sub,
                    "joint": jn,
                    "q0": float(res.q0[i, j]),
                    "g": float(res.g[i, j]),
                    "tau": float(it["tau"]),
                    "mode": m.modes[j],
                    "scale": float(res.scale[i, j]),
                    "weights": res.weights[i, j].tolist(),
                    "rmse": float(res.rmse[i, j]),
                    "critical_points": it["points"][j].tolist(),
                }
            )
    return basis_rows, pd.DataFrame(dmp_rows, columns=list(DMP_TABLE))


def trial_demos(path: Path, p: FitParams) -> Any:
    """``demo_of(item)``: the demonstration of one of this trial's items, cut and smoothed
    again from the trial table (as pass 1 did: the same numbers), for the recording."""
    t, q, _ = _read_trial(path)
    return lambda it: _cut(t, q, it["t_start"], it["t_end"], p)


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, SECTIONS), __doc__)
    paths = params.paths
    p = params.fit

    seg_path = paths["segments"] / "boundaries.parquet"
    ep_path = paths["interim"] / "meta" / "episodes.parquet"
    for path in (seg_path, ep_path):
        if not path.exists():
            raise FitInputError(f"{path}: missing (run the earlier stages first)")
    spans = pd.read_parquet(seg_path)
    episodes = pd.read_parquet(ep_path)
    check_table(spans, SEGMENTS, str(seg_path), finite=True)
    check_table(episodes, EPISODE_KEYS, str(ep_path))
    spans = spans[spans["trial_id"].isin(episodes["trial_id"])]
    trials = sorted(spans["trial_id"].unique())
    log.info("fitting %d trials, %d demonstrations (n_jobs=%d)", len(trials), len(spans), p.n_jobs)

    data_dir = worker_path(paths["interim"] / "data")
    trial_paths = {tid: data_dir / f"{tid}.parquet" for tid in trials}
    groups = dict(tuple(spans.groupby("trial_id")))
    main_variant: Variant = (p.n_kernels, p.allocation)
    sweep_variants: list[Variant] = [(n, a) for n in p.sweep_kernels for a in ALLOCATIONS]
    # The whole output is built in the stage's temporary folder and published only when complete
    # (pipeline.core.atomic). Pass 1 leaves each trial's smoothed demonstrations in a spill folder
    # inside it (the workers of a cluster see the same folder; a killed run's is removed with
    # it), pass 2 reads them back one at a time; the spill is removed before publishing.
    with atomic_dir(paths["fit"]) as out:
        spill = worker_path(out) / ".demos"
        spill.mkdir()
        with parallel_backend(params.compute, p.n_jobs) as engine:
            log.info("per-trial work on %s", engine)
            # Pass 1, over trials: each demonstration's summary (critical points, q0, g, range,
            # tau).
            jobs = (
                delayed(prepare_trial)(trial_paths[tid], groups[tid], p, spill) for tid in trials
            )
            prepared = [
                it
                for res in progress(
                    Parallel(return_as="generator")(jobs), desc=f"{STAGE}: demos",
                    total=len(trials)
                )
                for it in res
            ]
            skipped = [it for it in prepared if "skipped" in it]
            for it in skipped:
                log.warning(
                    "%s %s: skipped, the subtask spans a data gap (ingest.max_gap_s)",
                    it["trial_id"],
                    it["subtask"],
                )
            by_sub: dict[str, list[dict[str, Any]]] = {}
            for it in prepared:
                if "skipped" not in it:
                    by_sub.setdefault(it["subtask"], []).append(it)
            subtasks = [s for s in SUBTASK_IDS if s in by_sub]
            variants = list(dict.fromkeys([main_variant, *sweep_variants]))
            models = {s: subtask_models(by_sub[s], p, variants) for s in subtasks}
            # Pass 2, over subtasks: every demonstration fitted, one at a time.
            log.info("fit + kernel-count sweep %s x %s", p.sweep_kernels, ALLOCATIONS)
            jobs = (
                delayed(fit_subtask_streamed)(by_sub[s], models[s], main_variant, sweep_variants,
                                              p)
                for s in subtasks
            )
            results = dict(
                zip(
                    subtasks,
                    progress(Parallel(return_as="generator")(jobs), f"{STAGE}: fit",
                             len(subtasks)),
                    strict=True,
                )
            )
        shutil.rmtree(spill)  # not part of the output

        meta = episodes.set_index("trial_id")
        basis_parts, rmse_parts = [], []
        with ParquetStream(out / "dmp.parquet", compression="snappy",
                           schema=DMP_ARROW) as dmp_out:
            for sub in subtasks:
                b, d = _table(sub, results[sub], by_sub[sub], meta)
                check_table(d, DMP_TABLE, str(paths["fit"] / "dmp.parquet"), extra=[],
                            finite=True)
                dmp_out.write(d)
                basis_parts.append(b)
                rmse_parts.append(d[["subtask", "joint", "rmse"]])
        basis_table = pd.concat(basis_parts, ignore_index=True)
        check_table(basis_table, BASIS, str(paths["fit"] / "basis.parquet"), extra=[],
                    finite=True)
        basis_table.to_parquet(out / "basis.parquet", index=False)
    rmse_table = pd.concat(rmse_parts, ignore_index=True)

    plot_rows = []
    for n in p.sweep_kernels:
        row: dict[str, Any] = {"n_kernels": n}
        for alloc in ALLOCATIONS:
            rmse = np.concatenate(
                [results[s].sweep_rmse[(n, alloc)].reshape(-1) for s in subtasks]
            )
            row[f"{alloc}_rmse_deg"] = float(np.degrees(np.median(rmse)))
        plot_rows.append(row)
    paths["reports"].mkdir(parents=True, exist_ok=True)
    pd.DataFrame(plot_rows).to_csv(paths["reports"] / "fit_kernels.csv", index=False)

    rmse_deg = np.degrees(rmse_table["rmse"].to_numpy())
    residual = np.degrees(np.concatenate([r.end_residual.reshape(-1) for r in results.values()]))
    modes = basis_table["mode"].value_counts().to_dict()
    metrics: dict[str, Any] = {
        "n_demonstrations": len(spans) - len(skipped),
        "n_demonstrations_skipped_gap": len(skipped),
        "n_trials": len(trials),
        "n_kernels": p.n_kernels,
        "allocation": p.allocation,
        "rmse_deg_median": float(np.median(rmse_deg)),
        "rmse_deg_p95": float(np.percentile(rmse_deg, 95)),
        "rmse_deg_max": float(rmse_deg.max()),
        "rmse_deg_median_by_joint": {
            j: float(np.median(np.degrees(g["rmse"]))) for j, g in rmse_table.groupby("joint")
        },
        "rmse_deg_median_by_subtask": {
            s: float(np.median(np.degrees(g["rmse"]))) for s, g in rmse_table.groupby("subtask")
        },
        "end_residual_deg_median": float(np.median(residual)),
        "end_residual_deg_p95": float(np.percentile(residual, 95)),
        "modes": {str(k): int(v) for k, v in modes.items()},
        "critical_beats_uniform_all_counts": bool(
            all(
                r["critical_rmse_deg"] < min(r["uniform_rmse_deg"], r["uniform_eq7_rmse_deg"])
                for r in plot_rows
            )
        ),
        "sweep": plot_rows,
    }
    (paths["reports"] / f"{STAGE}.json").write_text(json.dumps(metrics, indent=2) + "\n")
    log.info(
        "median RMSE %.3f deg (p95 %.3f) with %d %s kernels",
        metrics["rmse_deg_median"],
        metrics["rmse_deg_p95"],
        p.n_kernels,
        p.allocation,
    )

    if params.rerun.enabled:
        n = params.rerun.sample_trials_per_task
        sample = [
            tid
            for _, g in episodes[episodes["trial_id"].isin(trials)].groupby("task")
            for tid in g["trial_id"].head(n)
        ]
        demos = {tid: trial_demos(trial_paths[tid], p) for tid in sample}
        record(params, sample, subtasks, results, by_sub, skipped, paths["reports"] / "rerun",
               lambda it: demos[it["trial_id"]](it))
    return 0
