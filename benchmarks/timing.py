"""Small timing helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
import subprocess
import threading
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


def sample_peak_rss(proc: subprocess.Popen, every_s: float = 0.2) -> Callable[[], int]:
    """Sample the tree RSS of `proc` every `every_s` until it ends, in a thread; the returned
    function waits for the thread and gives the peak [bytes]."""
    ps = psutil.Process(proc.pid)
    peak = [0]

    def sample() -> None:
        while proc.poll() is None:
            try:
                peak[0] = max(peak[0], tree_rss(ps))
            except psutil.Error:
                pass
            time.sleep(every_s)

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()

    def result() -> int:
        thread.join()
        return peak[0]

    return result
