"""The recordings folder's contract, checked before any work (docs/recordings.md, contracts.md).

`check_recordings` reads `<root>/trials.csv` with the standard `csv` module (every cell a string,
so a bad value is named rather than coerced) and the protocol's ``scene/`` files, and returns
every violation with its file, row (the CSV line number; the header is line 1) and column:

* columns: the configured ones present, none twice; at least one row; every row as wide as the
  header;
* ``trial_id``: present, from the safe set `SAFE_ID` (it becomes a file name), unique (ignoring
  case, for case-insensitive file systems); ``subject_id``: present, from the same set;
* ``upper_arm_m``, ``forearm_m``: numbers, finite, inside ``ingest.manifest.*_range_m``;
* ``task``: a task of the protocol (`pipeline.core.tasks.TASKS`); ``position_index``: an integer
  that names a row of ``scene/train_positions.parquet`` for that task; ``repetition``: an
  integer >= 1;
* ``nesm_path``, ``imu_path``: relative, and inside the root after resolving symlinks; no file
  used by two rows;
* ``scene/``: the four protocol files present and readable with their columns.

A row whose files do not exist, and a recording under ``nesm/`` or ``imu/`` that no row names, are
not violations: ingest quarantines them with a reason (`ManifestCheck.unmatched`). Library code:
no writes, nothing outside `root` is opened.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

import pandas as pd

from pipeline.core import recording_formats
from pipeline.core.sqlite_uri import uri_unsafe_chars
from pipeline.core.tasks import TASKS, object_columns
from pipeline.ingest.params import IngestParams

__all__ = ["SAFE_ID", "SCENE_FILES", "ManifestCheck", "Unmatched", "Violation",
           "check_recordings"]

# Becomes `data/interim/data/<trial_id>.parquet`: no separators, no leading dot, no spaces.
SAFE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
_INT = re.compile(r"[+-]?[0-9]+")

SCENE_FILES = {
    "scene/train_positions.parquet": ["task", "position_index"],
    "scene/eval_positions.parquet": ["task", "position_index"],
    "scene/gca_subjects.parquet": ["subject_id", "upper_arm_m", "forearm_m"],
    "scene/scene.json": [],
}


@dataclass(frozen=True)
class Violation:
    """One broken rule: where (file, CSV line, column) and what."""

    file: str
    row: int | None
    column: str | None
    message: str

    def __str__(self) -> str:
        where = self.file + (f":{self.row}" if self.row is not None else "")
        return f"{where}" + (f" [{self.column}]" if self.column else "") + f": {self.message}"


@dataclass(frozen=True)
class Unmatched:
    """A manifest row without its files, or a recording without a row (quarantined by ingest)."""

    trial_id: str
    file: str
    reason: str


@dataclass
class ManifestCheck:
    root: Path
    path: Path  # the manifest file
    rows: pd.DataFrame  # typed rows, manifest order (only meaningful without violations)
    violations: list[Violation] = field(default_factory=list)
    unmatched: list[Unmatched] = field(default_factory=list)  # rows whose files are missing
    orphans: list[Unmatched] = field(default_factory=list)  # recordings no row names

    @property
    def ok(self) -> bool:
        return not self.violations

    @property
    def usable(self) -> pd.DataFrame:
        """Rows whose recordings exist."""
        missing = {u.trial_id for u in self.unmatched}
        return self.rows[~self.rows["trial_id"].isin(missing)].reset_index(drop=True)


def _relative_inside(root_real: str, root: Path, value: str) -> str | None:
    """Why `value` is not a relative path inside the root, or None when it is."""
    if "\x00" in value:
        return "contains a NUL byte"
    if value != value.strip():
        return "has leading or trailing spaces"
    posix, win = PurePosixPath(value), PureWindowsPath(value)
    if posix.is_absolute() or win.is_absolute() or win.drive or value.startswith(("~", "\\")):
        return f"{value!r} is absolute; paths are relative to the recordings folder"
    resolved = os.path.realpath(root / value)
    if resolved != root_real and not resolved.startswith(root_real + os.sep):
        return (f"{value!r} resolves to {resolved}, outside the recordings folder {root_real} "
                "(through '..' or a symlink)")
    if resolved == root_real:
        return f"{value!r} is the recordings folder itself"
    return None


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _scene(root: Path, violations: list[Violation]) -> dict[str, set[int]]:
    """Known position indices per task from ``scene/train_positions.parquet``; violations for
    missing or unreadable scene files."""
    known: dict[str, set[int]] = {}
    for rel, columns in SCENE_FILES.items():
        path = root / rel
        if not path.is_file():
            violations.append(Violation(str(path), None, None,
                                        "missing (the protocol's scene, docs/contracts.md)"))
            continue
        if not columns:
            import json

            try:
                value = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                violations.append(Violation(str(path), None, None, f"not valid JSON: {exc}"))
                continue
            if not isinstance(value, dict):
                violations.append(Violation(str(path), None, None, "top level must be an object"))
            continue
        try:
            table = pd.read_parquet(path)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            violations.append(Violation(str(path), None, None, f"unreadable Parquet: {exc}"))
            continue
        absent = [c for c in columns if c not in table.columns]
        if rel.endswith("positions.parquet"):
            absent += [c for task in TASKS.values() for c in object_columns(task.objects)
                       if c not in table.columns and c not in absent]
        if absent:
            violations.append(Violation(str(path), None, None, f"missing columns {absent}"))
            continue
        if rel == "scene/train_positions.parquet":
            for task, idx in zip(table["task"].astype(str), table["position_index"], strict=True):
                if isinstance(idx, int | float) and math.isfinite(float(idx)):
                    known.setdefault(task, set()).add(int(idx))
    return known


def check_recordings(root: Path | str, cfg: IngestParams) -> ManifestCheck:
    """Check the manifest and scene of the recordings folder `root` against the contract.

    Never raises for bad content: every problem is a `Violation` (the caller decides: the
    ``check-recordings`` command prints them, ingest refuses to start).
    """
    root = Path(root)
    path = root / cfg.manifest.file
    rel = str(path)
    violations: list[Violation] = []
    required = list(cfg.manifest.columns)
    empty = pd.DataFrame({c: [] for c in required})
    if not root.is_dir():
        return ManifestCheck(root, path, empty, [Violation(str(root), None, None,
                                                           "recordings folder not found")])
    if not path.is_file():
        return ManifestCheck(root, path, empty, [Violation(
            rel, None, None, f"trial manifest not found (ingest.manifest.file = "
                             f"{cfg.manifest.file!r})")])
    root_real = os.path.realpath(root)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        return ManifestCheck(root, path, empty, [Violation(rel, None, None,
                                                           f"not UTF-8 text: {exc}")])
    known = _scene(root, violations)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
    except StopIteration:
        return ManifestCheck(root, path, empty, [*violations,
                                                 Violation(rel, 1, None, "empty file")])
    except csv.Error as exc:
        return ManifestCheck(root, path, empty, [*violations, Violation(rel, 1, None, str(exc))])
    header = [h.strip() for h in header]
    for name in sorted({h for h in header if header.count(h) > 1}):
        violations.append(Violation(rel, 1, name, "column appears more than once"))
    missing = [c for c in required if c not in header]
    if missing:
        violations.append(Violation(rel, 1, None, f"missing columns {missing} "
                                    f"(has {header}; ingest.manifest.columns lists those "
                                    "required)"))
        return ManifestCheck(root, path, empty, violations)
    col = {name: header.index(name) for name in header}
    lo_ua, hi_ua = cfg.manifest.upper_arm_range_m
    lo_fa, hi_fa = cfg.manifest.forearm_range_m
    records: list[dict] = []
    ids: dict[str, int] = {}
    files: dict[str, tuple[int, str]] = {}
    line = reader.line_num
    while True:
        try:
            cells = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            violations.append(Violation(rel, reader.line_num, None, f"malformed CSV: {exc}"))
            break
        row_no, line = line + 1, reader.line_num  # the line the row starts on
        if not cells or all(not c.strip() for c in cells):
            continue  # blank line
        if len(cells) != len(header):
            violations.append(Violation(rel, row_no, None, f"{len(cells)} fields, the header "
                                        f"has {len(header)}"))
            continue
        value = {name: cells[i] for name, i in col.items()}
        bad = len(violations)

        def fail(column: str, message: str, row_no: int = row_no) -> None:
            violations.append(Violation(rel, row_no, column, message))

        tid = value["trial_id"]
        if not tid:
            fail("trial_id", "empty")
        elif not SAFE_ID.fullmatch(tid):
            fail("trial_id", f"{tid!r} is not a safe id ([A-Za-z0-9][A-Za-z0-9._-]{{0,127}}: "
                 "it names the trial's output file)")
        elif tid.lower() in ids:
            fail("trial_id", f"{tid!r} duplicates the id of line {ids[tid.lower()]} (ids are "
                 "unique, ignoring case)")
        else:
            ids[tid.lower()] = row_no
        sid = value["subject_id"]
        if not sid:
            fail("subject_id", "empty")
        elif not SAFE_ID.fullmatch(sid):
            fail("subject_id", f"{sid!r} is not a safe id ([A-Za-z0-9][A-Za-z0-9._-]{{0,127}})")
        arms = {}
        for name, lo, hi in (("upper_arm_m", lo_ua, hi_ua), ("forearm_m", lo_fa, hi_fa)):
            number = _number(value[name])
            if number is None:
                fail(name, f"{value[name]!r} is not a number")
            elif not math.isfinite(number):
                fail(name, f"{value[name]!r} is not finite")
            elif not lo <= number <= hi:
                fail(name, f"{number:g} m is outside the human range [{lo:g}, {hi:g}] m "
                     f"(ingest.manifest.{name.removesuffix('_m')}_range_m; a unit slip?)")
            arms[name] = number
        task = value["task"]
        if task not in TASKS:
            fail("task", f"{task!r} is not a task of the protocol ({sorted(TASKS)})")
        ints = {}
        for name, minimum in (("position_index", 0), ("repetition", 1)):
            text_value = value[name].strip()
            if not _INT.fullmatch(text_value):
                fail(name, f"{value[name]!r} is not an integer")
                continue
            ints[name] = int(text_value)
            if ints[name] < minimum:
                fail(name, f"{ints[name]} < {minimum}")
        pos = ints.get("position_index")
        if (task in TASKS and pos is not None and pos >= 0 and known
                and pos not in known.get(task, set())):
            fail("position_index", f"{pos} is not a {task} position of "
                 "scene/train_positions.parquet")
        for name in ("nesm_path", "imu_path"):
            p = value[name]
            if not p:
                fail(name, "empty")
                continue
            why = _relative_inside(root_real, root, p)
            if why:
                fail(name, why)
                continue
            real = os.path.realpath(root / p)
            if name == "nesm_path" and os.path.isdir(real):
                # The folder is reached through a clean symlink (pipeline.core.sqlite_uri); a
                # storage file's own name is written in metadata.yaml and cannot be aliased.
                sqlite = [f.suffix for f in recording_formats.FORMATS.values() if f.sqlite]
                for db in sorted(p for s in sqlite for p in Path(real).glob(f"*{s}")):
                    if uri_unsafe_chars(db.name):
                        fail(name, f"the bag's storage file {db.name!r} holds "
                             f"{' '.join(repr(c) for c in uri_unsafe_chars(db.name))}, which "
                             "SQLite's file: URI misreads (rosbags does not escape it): rename "
                             "the file and its entry in metadata.yaml")
            if real in files:
                other_line, other_col = files[real]
                fail(name, f"{p!r} is also the {other_col} of line {other_line} (one recording "
                     "per trial)")
            else:
                files[real] = (row_no, name)
        if len(violations) == bad:
            records.append({**value, **{k: float(v) for k, v in arms.items()}, **ints})
    if not records and not violations:
        violations.append(Violation(rel, None, None, "no trial rows"))
    rows = pd.DataFrame(records, columns=header) if records else empty
    check = ManifestCheck(root, path, rows, violations)
    if violations:
        return check
    for name in ("position_index", "repetition"):
        check.rows[name] = check.rows[name].astype("int64")
    for name in ("upper_arm_m", "forearm_m"):
        check.rows[name] = check.rows[name].astype("float64")
    for r in check.rows.itertuples():
        absent = [p for p in (r.nesm_path, r.imu_path) if not (root / p).exists()]
        if absent:
            check.unmatched.append(Unmatched(r.trial_id, str(root / absent[0]),
                                             f"manifest row without files: {absent} missing"))
    check.orphans = _orphans(root, set(files), ("nesm", "imu"))
    return check


def _orphans(root: Path, referenced: set[str], folders: Sequence[str]) -> list[Unmatched]:
    """Recordings under `folders` that no manifest row names."""
    out = []
    for sub in folders:
        folder = root / sub
        if not folder.is_dir():
            continue
        for item in sorted(folder.iterdir()):
            if os.path.realpath(item) not in referenced:
                out.append(Unmatched(item.stem, str(item), "recording without a manifest row"))
    return out
