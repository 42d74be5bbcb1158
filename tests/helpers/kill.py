"""Killing a stage mid-run: start it in its own process group, SIGKILL the group at a chosen
moment, and compare what is left with a reference run, byte by byte."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tests.helpers.recordings import sha256_tree
from tests.helpers.repo import tool_env


def start_stage(stage: str, root: Path, params: Path) -> subprocess.Popen:
    """``python -m pipeline <stage>`` in `root`, in a new session (its own process group, so
    its joblib workers and parity child die with it)."""
    return subprocess.Popen([sys.executable, "-m", "pipeline", stage, "--params", str(params)],
                            cwd=root, env=tool_env(Path(__file__).resolve().parents[2]),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)


def kill_when(proc: subprocess.Popen, ready: Callable[[], bool], timeout: float = 600.0,
              delay: float = 0.0) -> bool:
    """SIGKILL `proc`'s process group once `ready()` holds (then after `delay` s); False if the
    stage ended first."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            return False
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise TimeoutError("the kill point was never reached")
        time.sleep(0.01)
    time.sleep(delay)
    if proc.poll() is not None:
        return False
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return True


def temp_siblings(final: Path) -> list[Path]:
    return sorted(final.parent.glob(f".{final.name}.*-*"))


def files_in_temp(final: Path, pattern: str = "*") -> int:
    n = 0
    for temp in temp_siblings(final):
        try:
            n += len(list(temp.rglob(pattern)))
        except FileNotFoundError:  # the stage published (renamed) it while it was listed
            pass
    return n


def assert_whole_or_absent(final: Path, reference: dict[str, str]) -> None:
    """After a kill: `final` is absent, or exactly the reference output (never a part of it)."""
    if final.exists():
        assert sha256_tree(final) == reference, f"{final}: a partial or different output"
