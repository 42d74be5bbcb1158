"""Paths that an SQLite ``file:`` URI cannot carry as they are, and a way around them.

rosbags opens (and writes) a ROS 2 bag's ``.db3`` storage through ``file:<path>?...`` URIs
without percent-encoding the path: a ``#`` ends the path (the rest is a fragment), a ``?``
starts the query, and ``%HH`` is decoded, so a bag under ``/lab/session#2/`` or
``/lab/50%25/`` is opened as another file or not at all ("unable to open database file").
Non-ASCII characters and spaces pass through unchanged. The bag is reached instead through a
symlink whose path holds none of these characters (`uri_safe_dir`); a storage file whose own
name holds one cannot be aliased that way (its name is written in ``metadata.yaml``), so the
recordings check refuses it, naming the character (`uri_unsafe_chars`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

URI_SPECIAL = ("#", "?", "%")


def uri_unsafe_chars(text: str | Path) -> list[str]:
    """The characters of `text` that an unescaped SQLite ``file:`` URI misreads, in order."""
    return [c for c in URI_SPECIAL if c in str(text)]


@contextmanager
def uri_safe_dir(folder: str | Path) -> Iterator[Path]:
    """`folder` itself, or (when its resolved path holds ``#``, ``?`` or ``%``) a symlink to it
    in a fresh temporary folder, removed on exit. Nothing is created inside `folder`."""
    real = Path(os.path.realpath(folder))
    if not uri_unsafe_chars(real):
        yield Path(folder)
        return
    with tempfile.TemporaryDirectory(prefix="exo-lbd-uri-") as tmp:
        if uri_unsafe_chars(tmp):
            raise OSError(f"the temporary folder {tmp} itself holds {uri_unsafe_chars(tmp)}: "
                          "set TMPDIR to a folder without '#', '?' or '%'")
        link = Path(tmp) / "bag"
        link.symlink_to(real, target_is_directory=True)
        yield link
