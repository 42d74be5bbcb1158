"""How the stages grow with the data: simulate -> ingest -> segment -> fit -> train at 1x, 4x, 16x.

Each size is the default protocol with more demonstrating volunteers and repetitions (params
overrides ``protocol.subjects`` and ``protocol.repetitions`` on a temporary copy of the
repository: its ``pipeline/`` and ``params.yaml``): 1x = 1 x 5 (405 trials), 4x = 2 x 10
(1,620), 16x = 4 x 20 (6,480). Every stage runs as ``python -m pipeline <stage>`` in a
subprocess; its wall time and the peak resident memory of its whole process tree (joblib workers
included, psutil, sampled every 0.2 s) are recorded.

Targets (issue 18), per stage, against the 1x run of the same benchmark run (the baseline):
time at k x <= 1.2 * k * time at 1x (linear or better) and peak memory at k x <= 2 * peak at 1x
(streamed, not held whole). The 1x size runs first and again last, so the drift of a shared
machine shows as the spread of the two; the baseline is their mean.

Sizes are chosen with ``EXO_LBD_SCALE_FACTORS`` (default ``1,4,16``); ``EXO_LBD_SCALE_APPEND=1``
keeps the rows of an earlier run (each row has its date and load). Every finished stage is
appended to ``reports/scale_runs.jsonl`` at once, so a run stopped part-way keeps what ran;
`run` reports exactly the (size, stage) pairs that finished, and the targets of those only.
The plot goes to ``docs/scale.png``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from benchmarks.timing import sample_peak_rss

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("simulate", "ingest", "segment", "fit", "train")
SIZES = {1: (1, 5), 4: (2, 10), 16: (4, 20)}  # factor -> (subjects, repetitions)
BASE_TRIALS = 405
TIME_SLACK = 1.2  # time at k x <= TIME_SLACK * k * time at 1x
MEMORY_FACTOR = 2.0  # peak at k x <= MEMORY_FACTOR * peak at 1x
RUNS = ROOT / "reports" / "scale_runs.jsonl"
PLOT = ROOT / "docs" / "scale.png"
SAMPLE_S = 0.2


def run_stage(root: Path, stage: str) -> dict[str, float]:
    """Wall time [s] and peak tree RSS [MiB] of ``python -m pipeline <stage>`` in `root`."""
    cmd = [sys.executable, "-m", "pipeline", stage, "--params", "params.yaml"]
    log = open(root / f"{stage}.stderr", "wb")  # closed below
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=log)
    peak_rss = sample_peak_rss(proc, SAMPLE_S)
    proc.wait()
    wall = time.perf_counter() - start
    peak = peak_rss()
    log.close()
    if proc.returncode != 0:
        tail = (root / f"{stage}.stderr").read_text(errors="replace")[-3000:]
        raise RuntimeError(f"{stage} failed ({proc.returncode}) in {root}:\n{tail}")
    return {"wall_s": round(wall, 2), "peak_rss_mib": round(peak / 2**20, 1)}


def snapshot(parent: Path) -> Path:
    """The repository's code and params as they are now (every size runs this same copy)."""
    code = parent / "code"
    shutil.copytree(ROOT / "pipeline", code / "pipeline",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy2(ROOT / "params.yaml", code / "params.yaml")
    return code


def make_root(factor: int, parent: Path) -> Path:
    """A copy of the snapshot's code and params with the protocol scaled by `factor`."""
    subjects, repetitions = SIZES[factor]
    code = parent / "code"
    root = parent / f"x{factor}"
    shutil.copytree(code / "pipeline", root / "pipeline")
    params = yaml.safe_load((code / "params.yaml").read_text())
    params["protocol"]["subjects"] = subjects
    params["protocol"]["repetitions"] = repetitions
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return root


def run_size(factor: int, label: str, parent: Path) -> list[dict[str, Any]]:
    """Every stage at one size; each finished stage appended to `RUNS` at once."""
    root = make_root(factor, parent)
    rows = []
    try:
        for stage in STAGES:
            row = {"factor": factor, "label": label, "stage": stage,
                   "trials": BASE_TRIALS * factor, "subjects": SIZES[factor][0],
                   "repetitions": SIZES[factor][1], "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
                   "load_avg_1min_before": round(os.getloadavg()[0], 2),
                   **run_stage(root, stage)}
            rows.append(row)
            RUNS.parent.mkdir(parents=True, exist_ok=True)
            with RUNS.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"[scale] {label} {stage}: {row['wall_s']} s, {row['peak_rss_mib']} MiB",
                  file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The scale table and the targets of every (size, stage) that ran, from `rows`."""
    base: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r["factor"] == 1:
            base.setdefault(r["stage"], []).append(r)
    table: dict[str, Any] = {}
    for stage in STAGES:
        ones = base.get(stage, [])
        if not ones:
            continue
        t1 = sum(r["wall_s"] for r in ones) / len(ones)
        m1 = sum(r["peak_rss_mib"] for r in ones) / len(ones)
        entry: dict[str, Any] = {
            "1x": {"trials": BASE_TRIALS, "wall_s": round(t1, 2), "peak_rss_mib": round(m1, 1),
                   "runs_wall_s": [r["wall_s"] for r in ones],
                   "runs_peak_rss_mib": [r["peak_rss_mib"] for r in ones]},
        }
        for r in rows:
            if r["stage"] != stage or r["factor"] == 1:
                continue
            k = r["factor"]
            time_limit = TIME_SLACK * k * t1
            mem_limit = MEMORY_FACTOR * m1
            entry[f"{k}x"] = {
                "trials": r["trials"],
                "wall_s": r["wall_s"],
                "peak_rss_mib": r["peak_rss_mib"],
                "time_ratio_to_linear": round(r["wall_s"] / (k * t1), 3),
                "target_time_s": round(time_limit, 1),
                "time_pass": bool(r["wall_s"] <= time_limit),
                "memory_ratio_to_1x": round(r["peak_rss_mib"] / m1, 3),
                "target_peak_rss_mib": round(mem_limit, 1),
                "memory_pass": bool(r["peak_rss_mib"] <= mem_limit),
            }
        table[stage] = entry
    ran = sorted({(r["factor"], r["stage"]) for r in rows})
    # Complete means every size issue 18 asks for (SIZES), not only those this run was asked
    # to measure (EXO_LBD_SCALE_FACTORS): a 1x/4x run is reported as incomplete.
    wanted = {(k, st) for k in SIZES for st in STAGES}
    missing = sorted(wanted - set(ran))
    return {
        "complete": not missing,
        "requested_factors": sorted(factors()),
        "not_run": [f"{k}x {st}" for k, st in missing],
        "sizes": {f"{k}x": {"trials": BASE_TRIALS * k, "subjects": s, "repetitions": n}
                  for k, (s, n) in SIZES.items()},
        "targets": {"time": f"<= {TIME_SLACK} x k x the 1x time",
                    "memory": f"<= {MEMORY_FACTOR} x the 1x peak RSS of the stage's tree"},
        "ran": [f"{k}x {s}" for k, s in ran],
        "stages": table,
        "machine_note": _load_note(rows),
    }


def _load_note(rows: list[dict[str, Any]]) -> str:
    loads = [r["load_avg_1min_before"] for r in rows]
    span = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "not recorded"
    return (f"{os.cpu_count()} CPU cores; 1-minute load before each stage {span} "
            "(load_avg_1min_before per row in reports/scale_runs.jsonl)")


def plot(summary: dict[str, Any], path: Path = PLOT) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(11, 4.2))
    for stage, entry in summary["stages"].items():
        ks = sorted(int(k[:-1]) for k in entry)
        trials = [entry[f"{k}x"]["trials"] for k in ks]
        ax_t.plot(trials, [entry[f"{k}x"]["wall_s"] for k in ks], "o-", label=stage)
        ax_m.plot(trials, [entry[f"{k}x"]["peak_rss_mib"] for k in ks], "o-", label=stage)
        t1 = entry["1x"]["wall_s"]
        ax_t.plot(trials, [TIME_SLACK * k * t1 for k in ks], ":", color="grey", lw=0.8)
    ax_t.set(xscale="log", yscale="log", xlabel="trials", ylabel="stage wall time [s]",
             title=f"time (dotted: {TIME_SLACK} x linear from 1x)")
    ax_m.set(xscale="log", xlabel="trials", ylabel="peak RSS of the stage's processes [MiB]",
             title="memory")
    ax_m.set_ylim(bottom=0)
    ax_t.legend(fontsize=8)
    for ax in (ax_t, ax_m):
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.suptitle(f"exo-lbd stages vs dataset size ({os.cpu_count()} CPU cores)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def factors() -> list[int]:
    raw = os.environ.get("EXO_LBD_SCALE_FACTORS", "1,4,16")
    out = [int(x) for x in raw.split(",") if x.strip()]
    unknown = [k for k in out if k not in SIZES]
    if unknown:
        raise ValueError(f"EXO_LBD_SCALE_FACTORS: sizes {unknown} not in {sorted(SIZES)}")
    return out


def load_runs(path: Path = RUNS) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run() -> dict[str, Any]:
    wanted = factors()
    if os.environ.get("EXO_LBD_SCALE_APPEND") != "1":  # 1: add to the rows of an earlier run
        RUNS.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="exo-lbd-scale-") as tmp:
        snapshot(Path(tmp))
        order = [(k, f"{k}x") for k in wanted]
        if 1 in wanted and len(wanted) > 1 and os.environ.get("EXO_LBD_SCALE_APPEND") != "1":
            order.append((1, "1x-again"))  # the drift of a shared machine
        for k, label in order:
            run_size(k, label, Path(tmp))
    summary = summarise(load_runs())
    plot(summary)
    summary["plot"] = str(PLOT.relative_to(ROOT))
    return summary


if __name__ == "__main__":
    # ``python -m benchmarks.bench_scale``: summarise what `reports/scale_runs.jsonl` holds (a run
    # stopped part-way included) into ``reports/bench.json: scale`` and the plot, running nothing.
    result = summarise(load_runs())
    plot(result)
    result["plot"] = str(PLOT.relative_to(ROOT))
    bench = ROOT / "reports" / "bench.json"
    merged = json.loads(bench.read_text()) if bench.exists() else {}
    merged["scale"] = result
    bench.write_text(json.dumps(merged, indent=2, sort_keys=True) + "\n")
    print(json.dumps(result, indent=2))
