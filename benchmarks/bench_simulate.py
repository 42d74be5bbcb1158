"""Benchmark of the `simulate` stage: wall time and peak memory on the default protocol.

Runs ``python -m pipeline simulate`` in a subprocess on the repository's params (405 trials by
default) into a temporary directory, sampling the resident memory of the whole process tree
(joblib workers included). Baseline, measured in the same run: the same stage on a small profile
with one job, scaled to the full trial count (the serial cost); the ratio is the parallel speed-up.
Targets (issue 3): under 120 s and under 2 GiB.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from benchmarks.timing import sample_peak_rss

ROOT = Path(__file__).resolve().parents[1]


def _timed_run(params: Path, tmp: Path) -> dict[str, float]:
    raw = yaml.safe_load(params.read_text())
    raw["paths"].update({"sim": str(tmp / "raw"), "recordings": str(tmp / "raw"),
                         "reports": str(tmp / "reports")})
    params.write_text(yaml.safe_dump(raw, sort_keys=False))
    cmd = [sys.executable, "-m", "pipeline", "simulate", "--params", str(params)]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak_rss = sample_peak_rss(proc)
    _, err = proc.communicate()
    wall = time.perf_counter() - start
    peak = peak_rss()
    if proc.returncode != 0:
        raise RuntimeError(f"simulate failed ({proc.returncode}):\n{err.decode()[-3000:]}")
    metrics = json.loads((tmp / "reports" / "simulate.json").read_text())
    size = sum(p.stat().st_size for p in (tmp / "raw").rglob("*") if p.is_file())
    return {"wall_s": wall, "peak_rss_mib": peak / 2**20, "n_trials": metrics["n_trials"],
            "messages": metrics["messages"], "raw_mib": size / 2**20}


def run() -> dict:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    with tempfile.TemporaryDirectory(prefix="bench_simulate_") as d:
        tmp = Path(d)
        small = dict(raw)
        small["protocol"] = {**raw["protocol"], "positions_per_task": 3, "repetitions": 2}
        small["sim"] = {**raw["sim"], "n_jobs": 1}
        (tmp / "small.yaml").write_text(yaml.safe_dump(small, sort_keys=False))
        base = _timed_run(tmp / "small.yaml", tmp / "small")
        full = _timed_run(ROOT / "params.yaml", tmp / "full")
    serial_s = base["wall_s"] / base["n_trials"] * full["n_trials"]
    return {
        "wall_s": round(full["wall_s"], 2),
        "peak_rss_mib": round(full["peak_rss_mib"], 1),
        "n_trials": full["n_trials"],
        "n_jobs": raw["sim"]["n_jobs"],
        "messages": full["messages"],
        "raw_mib": round(full["raw_mib"], 1),
        "ms_per_trial": round(1000 * full["wall_s"] / full["n_trials"], 1),
        "baseline_serial_s": round(serial_s, 2),
        "baseline_ms_per_trial": round(1000 * base["wall_s"] / base["n_trials"], 1),
        "speedup_vs_serial": round(serial_s / full["wall_s"], 2),
        "target_wall_s": 120,
        "target_peak_mib": 2048,
        "within_target": bool(full["wall_s"] < 120 and full["peak_rss_mib"] < 2048),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
