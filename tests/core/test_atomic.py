"""Stage folders appear whole or not at all: `pipeline.core.atomic`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pipeline.core.atomic import atomic_dir, atomic_write_text, clean_stale, temp_sibling
from tests.helpers.repo import ROOT


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_success_publishes_the_folder_and_replaces_the_old_one(tmp_path: Path) -> None:
    final = tmp_path / "out"
    final.mkdir()
    (final / "stale.txt").write_text("old")
    with atomic_dir(final) as tmp:
        assert tmp.parent == final.parent and tmp.name.startswith(".out.tmp-")
        assert not (tmp / "stale.txt").exists()  # built from empty, never on top of the old
        (tmp / "a").mkdir()
        (tmp / "a" / "x.txt").write_text("new")
        assert (final / "stale.txt").read_text() == "old"  # untouched until the block ends
    assert _tree(final) == {"a/x.txt": b"new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_failure_leaves_neither_a_partial_nor_the_superseded_folder(tmp_path: Path) -> None:
    final = tmp_path / "out"
    final.mkdir()
    (final / "old.txt").write_text("old")
    with pytest.raises(RuntimeError, match="boom"), atomic_dir(final) as tmp:
        (tmp / "half.txt").write_text("partial")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_stale_siblings_of_dead_runs_are_removed_and_live_ones_kept(tmp_path: Path) -> None:
    final = tmp_path / "out"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale_tmp = temp_sibling(final, "tmp", dead.pid)
    stale_old = temp_sibling(final, "old", dead.pid)
    live = temp_sibling(final, "tmp", os.getppid())  # a live process that is not us
    for path in (stale_tmp, stale_old, live):
        path.mkdir()
    removed = clean_stale(final)
    assert sorted(removed) == sorted([stale_tmp, stale_old])
    assert live.exists()


def test_atomic_write_text_replaces_whole_files(tmp_path: Path) -> None:
    path = tmp_path / "r" / "x.json"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.json"]


_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from pipeline.core.atomic import atomic_dir
    final = Path(sys.argv[1])
    with atomic_dir(final) as tmp:
        for i in range(200):
            (tmp / f"{i:03d}.bin").write_bytes(bytes([i % 256]) * 4096)
            if i == 20:
                print("writing", flush=True)
            time.sleep(0.005)
""")


def test_sigkill_mid_build_leaves_no_folder_and_the_next_run_recovers(tmp_path: Path) -> None:
    final = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(final)], stdout=subprocess.PIPE,
                            text=True, env=env)
    assert proc.stdout.readline().strip() == "writing"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not final.exists()
    assert [p.name for p in tmp_path.iterdir()] == [f".out.tmp-{proc.pid}"]
    subprocess.run([sys.executable, "-c", _WRITER, str(final)], check=True, env=env,
                   stdout=subprocess.DEVNULL)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # the stale sibling is gone
    assert len(_tree(final)) == 200
