"""Whole-pipeline wall time: per-stage times of the last `dvc repro` (targets: issue 27).

Every stage logs to ``reports/logs/<stage>.log`` with timestamps; the first and last line of
each bound the stage's run. `make bench` runs `make repro` first, so these are the times of the
run that produced the current outputs. Targets: the whole pipeline (the stages' sum) <= 200 s
and `export` <= 30 s on this 2-core machine; the slowest stage's share shows where the time
goes. The machine is shared: ``load_avg`` is the 1/5/15-minute load when the bench ran (a
load above 2 means the stages shared the 2 cores with other work while they ran, if it held).
"""

from __future__ import annotations

import os
from datetime import datetime
from pathlib import Path

from pipeline.cli import STAGES

LOGS = Path("reports/logs")
TARGET_S = 200.0
EXPORT_TARGET_S = 30.0


def _stamp(line: str) -> datetime | None:
    try:
        return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
    except ValueError:
        return None


def stage_seconds(log: Path) -> float:
    stamps = [s for s in map(_stamp, log.read_text().splitlines()) if s is not None]
    if len(stamps) < 2:
        raise ValueError(f"{log}: fewer than two timestamped lines")
    return (stamps[-1] - stamps[0]).total_seconds()


def run() -> dict:
    seconds = {stage: stage_seconds(LOGS / f"{stage}.log") for stage in STAGES}
    total = sum(seconds.values())
    slowest = max(seconds, key=seconds.get)
    return {
        "stage_wall_s": {k: round(v, 2) for k, v in seconds.items()},
        "stage_share": {k: round(v / total, 3) for k, v in seconds.items()},
        "total_wall_s": round(total, 2),
        "target_s": TARGET_S,
        "ratio_to_target": round(total / TARGET_S, 3),
        "passed": bool(total <= TARGET_S),
        "export_wall_s": round(seconds["export"], 2),
        "export_target_s": EXPORT_TARGET_S,
        "export_passed": bool(seconds["export"] <= EXPORT_TARGET_S),
        "slowest_stage": slowest,
        "slowest_share": round(seconds[slowest] / total, 3),
        "run_started": min(_first(LOGS / f"{s}.log") for s in STAGES).isoformat(),
        "load_avg": [round(x, 2) for x in os.getloadavg()],
    }


def _first(log: Path) -> datetime:
    for line in log.read_text().splitlines():
        stamp = _stamp(line)
        if stamp is not None:
            return stamp
    raise ValueError(f"{log}: no timestamped line")
