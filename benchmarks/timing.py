"""Small timing helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import psutil


def median_seconds(fn: Callable[[], object], repeats: int = 200, warmup: int = 10) -> float:
    """Median wall time of `fn()` over `repeats` calls after `warmup` calls [s]."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def tree_rss(proc: psutil.Process) -> int:
    """Resident memory [bytes] of `proc` and all its descendants (those that ended are skipped)."""
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total
