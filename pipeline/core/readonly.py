"""Folders no stage may change: a guard on the process and a before/after inventory.

Real recordings are input, never output (docs/recordings.md). Two mechanisms make that structural
rather than a convention:

* `read_only` installs (once per process) a Python audit hook (PEP 578) that refuses, with
  `RecordingsWriteRefused`, every operation that would create, write, truncate, rename, delete or
  re-permission anything inside a guarded folder: ``open`` for writing, ``os.remove``/``rename``/
  ``mkdir``/``rmdir``/``chmod``/``utime``/``truncate``/``link``/``symlink``, ``shutil.rmtree``,
  ``shutil.copyfile``/``move`` into it, and ``sqlite3.connect`` without ``immutable=1`` or
  ``mode=ro``. Library code that runs inside the process (rosbags, mcap, pandas) goes through these
  calls too. The hook stays installed; guarded folders are added and removed by the context manager.
* `inventory` lists every file under a folder with its size and modification time, so a stage
  can prove after its run that nothing was added, removed or changed there (`assert_unchanged`),
  covering writes from C code that the audit hook cannot see.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipeline.core.errors import ComputationError

__all__ = ["RecordingsChanged", "RecordingsWriteRefused", "assert_unchanged", "inventory",
           "read_only"]

_GUARDED: dict[str, int] = {}  # resolved folder -> nesting count
_LOCK = threading.Lock()
_INSTALLED = False

_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
# audit event -> indices of its path arguments that must not point into a guarded folder
_PATH_EVENTS = {
    "os.remove": (0,), "os.rmdir": (0,), "os.mkdir": (0,), "os.chmod": (0,),
    "os.chown": (0,), "os.utime": (0,), "os.truncate": (0,), "os.chflags": (0,),
    "os.setxattr": (0,), "os.removexattr": (0,),
    "os.rename": (0, 1), "os.link": (0, 1), "os.symlink": (1,),
    "shutil.rmtree": (0,), "shutil.copyfile": (1,), "shutil.copymode": (1,),
    "shutil.copystat": (1,), "shutil.move": (0, 1), "shutil.chown": (0,),
}


class RecordingsWriteRefused(PermissionError):
    """Something tried to change a folder that `read_only` guards (a bug, never data)."""


class RecordingsChanged(ComputationError):
    """A guarded folder differs after a stage ran: files added, removed or modified."""


def _as_path(value: Any) -> str | None:
    if isinstance(value, bytes):
        value = os.fsdecode(value)
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    return value if isinstance(value, str) else None


def _inside(path: str) -> str | None:
    """The guarded folder `path` lies in (after resolving symlinks), or None."""
    if not _GUARDED:
        return None
    try:
        resolved = os.path.realpath(path)
    except (OSError, ValueError):
        return None
    for root in _GUARDED:
        if resolved == root or resolved.startswith(root + os.sep):
            return root
    return None


def _refuse(event: str, path: str, root: str) -> None:
    raise RecordingsWriteRefused(
        f"{event} on {path!r} refused: {root} holds recordings and is read-only for every stage")


def _hook(event: str, args: tuple) -> None:
    if not _GUARDED:
        return
    if event == "open":
        path, mode, flags = (list(args) + [None, None, None])[:3]
        writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
            isinstance(flags, int) and bool(flags & _WRITE_FLAGS))
        target = _as_path(path)
        if writing and target is not None and (root := _inside(target)):
            _refuse(f"open({mode or flags!r})", target, root)
    elif event == "sqlite3.connect":
        target = _as_path(args[0]) if args else None
        if target is None:
            return
        file_part = target[5:] if target.startswith("file:") else target
        file_part, _, query = file_part.partition("?")
        if (root := _inside(file_part)) and not any(
                opt in query.split("&") for opt in ("immutable=1", "mode=ro")):
            _refuse("sqlite3.connect (writable)", file_part, root)
    elif event in _PATH_EVENTS:
        for i in _PATH_EVENTS[event]:
            target = _as_path(args[i]) if i < len(args) else None
            if target is not None and (root := _inside(target)):
                _refuse(event, target, root)


@contextmanager
def read_only(*folders: Path | str) -> Iterator[None]:
    """Refuse every change to `folders` (and everything under them) inside this block.

    Re-entrant and usable from several threads; folders that do not exist are still guarded
    (nothing may create them either).
    """
    global _INSTALLED
    roots = [os.path.realpath(f) for f in folders]
    with _LOCK:
        if not _INSTALLED:
            sys.addaudithook(_hook)
            _INSTALLED = True
        for root in roots:
            _GUARDED[root] = _GUARDED.get(root, 0) + 1
    try:
        yield
    finally:
        with _LOCK:
            for root in roots:
                _GUARDED[root] -= 1
                if not _GUARDED[root]:
                    del _GUARDED[root]


def inventory(folder: Path | str) -> dict[str, tuple[int, int, int]]:
    """Every entry under `folder`: relative path -> (size, mtime ns, mode); symlinks not
    followed (a link is listed as itself)."""
    folder = Path(folder)
    out: dict[str, tuple[int, int, int]] = {}
    if not folder.exists():
        return out
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            path = os.path.join(dirpath, name)
            st = os.lstat(path)
            out[os.path.relpath(path, folder)] = (st.st_size, st.st_mtime_ns, st.st_mode)
    return out


def assert_unchanged(folder: Path | str, before: dict[str, tuple[int, int, int]]) -> None:
    """Raise `RecordingsChanged` naming what was added, removed or modified since `before`."""
    after = inventory(folder)
    added = sorted(set(after) - set(before))
    removed = sorted(set(before) - set(after))
    changed = sorted(k for k in set(after) & set(before) if after[k] != before[k])
    if added or removed or changed:
        parts = [f"{what} {names[:5]}{' ...' if len(names) > 5 else ''}"
                 for what, names in (("added", added), ("removed", removed),
                                     ("modified", changed)) if names]
        raise RecordingsChanged(f"{folder}: recordings changed during the stage: "
                                + "; ".join(parts))
