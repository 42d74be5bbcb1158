"""The NESM log formats, one table: how each is named, laid out, detected, read and written.

A rig's NESM log is a ROS 1 bag (one ``.bag`` file) or a ROS 2 bag (a folder with
``metadata.yaml`` and one storage file named after the folder: sqlite3 ``.db3`` or ``.mcap``);
docs/contracts.md ("Recordings"). Everything that names or recognises a format reads `FORMATS`:
``sim.formats`` (which formats `simulate` writes, trial by trial), the simulator's writer and the
names of its files, ingest's format detection and reader, `check-recordings` (the sqlite storage
file's name) and the simulated-folder check (`pipeline.ingest.simfolder`). The stages pick their
code by an entry's fields (its ROS version, its rosbag2 storage plugin, whether it is SQLite),
never by its name, so another storage that rosbags reads and writes is one entry here.

The IMU log is not one of these: it is always one standalone ROS 2 MCAP file (`IMU_SUFFIX`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pipeline.core.registry import lookup

__all__ = ["FORMATS", "IMU_SUFFIX", "RecordingFormat", "by_file_suffix", "by_storage", "get",
           "names", "suffix_list", "written_names"]

IMU_SUFFIX = ".mcap"


@dataclass(frozen=True)
class RecordingFormat:
    """One NESM log format.

    Attributes
    ----------
    name : str
        Its id: ``sim.formats``, the ingested trials' ``source_format``, the metrics' keys.
    what : str
        What it is, for messages and docs.
    ros : 1 or 2
        1: a single bag file, rosbags' ``rosbag1`` reader and writer (Noetic definitions).
        2: a bag folder (``metadata.yaml`` + storage file), rosbags' ``rosbag2`` reader/writer.
    suffix : str
        The bag file's suffix (ROS 1), or the suffix of the folder's storage file (ROS 2); a lone
        storage file with it is read as this format too.
    storage : str or None
        The ``rosbags.rosbag2.StoragePlugin`` member a ROS 2 bag is written with; None for ROS 1.
    written : bool
        `simulate` writes it (``sim.formats`` may name it); else it is read only.
    """

    name: str
    what: str
    ros: Literal[1, 2]
    suffix: str
    storage: str | None = None
    written: bool = True

    @property
    def folder(self) -> bool:
        """The log is a folder (a ROS 2 bag), not one file."""
        return self.ros == 2

    @property
    def sqlite(self) -> bool:
        """Its storage is an SQLite file, which rosbags opens (and writes) through a ``file:``
        URI it builds unescaped (`pipeline.core.sqlite_uri`)."""
        return self.storage == "SQLITE3"

    def log_name(self, trial_id: str) -> str:
        """The name of a trial's log: ``<trial>.bag``, or the bag folder ``<trial>``."""
        return trial_id if self.folder else f"{trial_id}{self.suffix}"

    def folder_files(self, folder_name: str) -> tuple[str, ...]:
        """The files a bag folder named `folder_name` holds (none for a single-file format)."""
        return ("metadata.yaml", f"{folder_name}{self.suffix}") if self.folder else ()


# The table. Its order is the default `sim.formats` (trial i is written as formats[i % n]) and
# the order suffixes are listed in messages, so it is the order these had before the table.
FORMATS: dict[str, RecordingFormat] = {f.name: f for f in (
    RecordingFormat("ros1", "ROS 1 bag", 1, ".bag"),
    RecordingFormat("ros2_sqlite3", "ROS 2 bag, sqlite3 storage", 2, ".db3", storage="SQLITE3"),
    RecordingFormat("ros2_mcap", "ROS 2 bag, MCAP storage", 2, ".mcap", storage="MCAP"),
)}


def names() -> tuple[str, ...]:
    return tuple(FORMATS)


def written_names() -> tuple[str, ...]:
    """The formats `simulate` can write (``sim.formats``' choices and default)."""
    return tuple(f.name for f in FORMATS.values() if f.written)


def get(name: str) -> RecordingFormat:
    """The format `name`; `ValueError` naming it and the known ones otherwise."""
    return lookup(FORMATS, name, "NESM log format")


def by_file_suffix(suffix: str) -> RecordingFormat | None:
    """The format a single file with `suffix` is read as (a ``.bag``, or a lone storage file)."""
    return next((f for f in FORMATS.values() if f.suffix == suffix), None)


def by_storage(suffixes: set[str]) -> RecordingFormat | None:
    """The format of a bag folder holding files with `suffixes`; None when it holds no storage.

    Later entries are tried first, so a folder holding both storages is read as MCAP, as it was
    before the table existed.
    """
    return next((f for f in reversed(FORMATS.values()) if f.folder and f.suffix in suffixes),
                None)


def suffix_list(formats: tuple[RecordingFormat, ...] | None = None) -> str:
    """The suffixes of `formats` (default every format) for a message: ``.bag, .db3 or .mcap``."""
    suffixes = [f.suffix for f in (FORMATS.values() if formats is None else formats)]
    return suffixes[0] if len(suffixes) == 1 else f"{', '.join(suffixes[:-1])} or {suffixes[-1]}"
