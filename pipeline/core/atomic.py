"""Stage outputs that appear whole or not at all.

A stage that writes a folder (``data/interim``, ``data/planner``...) builds it in a temporary
sibling (``data/.interim.tmp-<pid>``) and renames it into place only when the block that builds it
succeeds: a stage that fails, raises or is killed leaves no folder that the next stage, a direct
``python -m pipeline <stage>`` or the controller could mistake for its output. The rename is one
``rename(2)`` on the same file system; the files are fsync'ed first, so after a power cut the
folder is either the old one, absent, or complete.

If a block fails, the folder it was replacing is removed too: it belongs to inputs that have
just been superseded (DVC removes a stage's outputs before running it for the same reason).
Temporary siblings of a killed run are removed by the next run (`clean_stale`).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_dir", "atomic_write_bytes", "atomic_write_text", "clean_stale", "temp_sibling"]

_KINDS = ("tmp", "old")


def temp_sibling(final: Path, kind: str = "tmp", pid: int | None = None) -> Path:
    """``<parent>/.<name>.<kind>-<pid>``: where `final` is built (tmp) or parked (old)."""
    final = Path(final)
    return final.parent / f".{final.name}.{kind}-{os.getpid() if pid is None else pid}"


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def clean_stale(final: Path) -> list[Path]:
    """Remove temporary siblings of `final` left by runs that are no longer alive (or by this
    process); return what was removed."""
    final = Path(final)
    removed = []
    if not final.parent.is_dir():
        return removed
    for kind in _KINDS:
        for path in final.parent.glob(f".{final.name}.{kind}-*"):
            pid = path.name.rsplit("-", 1)[-1]
            if pid.isdigit() and (int(pid) == os.getpid() or not _pid_alive(int(pid))):
                _remove(path)
                removed.append(path)
    return removed


def _fsync_tree(root: Path) -> None:
    """fsync every file and folder under `root` (bottom-up), so the rename publishes data that
    is on disk, not only in the page cache."""
    for dirpath, _, filenames in os.walk(root, topdown=False):
        for name in filenames:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(dirpath))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_dir(final: Path | str, durable: bool = True) -> Iterator[Path]:
    """Build the folder `final` in a temporary sibling; publish it by rename when the block ends
    without an exception.

    Yields the temporary folder (empty, on the same file system as `final`). On success an
    existing `final` is replaced; on any exception the temporary folder and the superseded
    `final` are removed and the exception propagates.

    Parameters
    ----------
    final : path of the output folder.
    durable : fsync the files before the rename (off only where a power cut does not matter).
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(final)
    tmp = temp_sibling(final)
    tmp.mkdir()
    try:
        yield tmp
        if durable:
            _fsync_tree(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if final.exists() or final.is_symlink():
            _remove(final)
        raise
    publish(tmp, final, durable)


def publish(tmp: Path, final: Path, durable: bool = True) -> None:
    """Rename the finished folder `tmp` to `final`, replacing what was there.

    ``rename(2)`` cannot replace a non-empty folder, so the old one is first parked under
    ``.<name>.old-<pid>``; a kill between the two renames leaves no `final` (never a partial
    one) and the next run's `clean_stale` removes the parked copy.
    """
    old = None
    if final.exists() or final.is_symlink():
        old = temp_sibling(final, "old")
        os.rename(final, old)
    os.rename(tmp, final)
    if durable:
        _fsync_dir(final.parent)
    if old is not None:
        _remove(old)


def atomic_write_bytes(path: Path | str, data: bytes, durable: bool = True) -> Path:
    """Write a file whole or not at all (temporary sibling, fsync, ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    tmp = temp_sibling(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: Path | str, text: str, durable: bool = True) -> Path:
    """`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"), durable)
