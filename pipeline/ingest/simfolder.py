"""What `simulate` writes in its folder (``paths.sim``), and what it did not.

``paths.sim`` (``data/sim/``) is the `simulate` stage's DVC output: ``dvc repro`` deletes and
rewrites it whenever the simulation re-runs, so a lab session dropped there is lost without a
warning. Its content is fixed by its own manifest: ``trials.csv``, one NESM log (a ``.bag``, or
a bag folder with ``metadata.yaml`` and one ``.db3``/``.mcap`` named after the folder) and one
IMU log per row, ``scene/`` and ``truth/`` with fixed names, and a truth row in
``truth/clock.parquet`` for every trial it simulated. Anything else is a file simulate did not
write; `check-recordings` and ``make repro`` refuse to go on while one is there
(docs/recordings.md).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import pandas as pd

from pipeline.core import recording_formats
from pipeline.core.errors import InputError

SCENE_FILES = ("train_positions.parquet", "eval_positions.parquet", "gca_subjects.parquet",
               "scene.json")
TRUTH_FILES = ("joints.parquet", "boundaries.parquet", "clock.parquet", "objects.parquet")
MANIFEST = "trials.csv"
# A manifest path ending so is one file (a single-file NESM log, or the IMU log), else a bag folder.
_FILE_SUFFIXES = (*(f.suffix for f in recording_formats.FORMATS.values() if not f.folder),
                  recording_formats.IMU_SUFFIX)


class SimFolderError(InputError):
    """``paths.sim`` holds files `simulate` did not write; the next ``dvc repro`` deletes them."""


@dataclass(frozen=True)
class Foreign:
    """A file in the simulated folder that simulate did not write, and where it belongs."""

    path: str  # relative to the folder, POSIX
    why: str
    belongs: str  # where it goes instead, e.g. data/recordings/nesm/x.bag


def _simulated_ids(folder: Path) -> set[str] | None:
    """Trial ids simulate wrote truth for; None without a readable ``truth/clock.parquet``."""
    try:
        return set(pd.read_parquet(folder / "truth" / "clock.parquet", columns=["trial_id"])
                   ["trial_id"].astype(str))
    except Exception:  # absent or unreadable: nothing can be vouched for
        return None


def _manifest_rows(folder: Path) -> list[dict[str, str]]:
    try:
        with (folder / MANIFEST).open(newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error):
        return []


def foreign_files(folder: str | Path, recordings: str = "data/recordings") -> list[Foreign]:
    """Every file under `folder` (``paths.sim``) that simulate did not write, in path order.

    A manifest row is simulate's only when ``truth/clock.parquet`` has its trial; the files of
    other rows, and files no row names, are foreign (`recordings`: the folder suggested for
    them). An absent `folder` holds nothing foreign.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    ids = _simulated_ids(folder)
    expected = {MANIFEST, *(f"scene/{n}" for n in SCENE_FILES),
                *(f"truth/{n}" for n in TRUTH_FILES)}
    foreign_rows: dict[str, str] = {}
    for row in _manifest_rows(folder):
        tid = str(row.get("trial_id", ""))
        owned = ids is not None and tid in ids
        for col in ("nesm_path", "imu_path"):
            rel = str(PurePosixPath(str(row.get(col) or "")))
            if not rel or rel == ".":
                continue
            if not owned:
                foreign_rows[rel] = f"named by trials.csv row {tid!r}, which simulate did not " \
                                    "write (no truth/clock.parquet entry)"
                continue
            if rel.endswith(_FILE_SUFFIXES):
                expected.add(rel)
            else:  # a ROS 2 bag folder: any storage a format's folder may hold
                name = PurePosixPath(rel).name
                expected.update(f"{rel}/{f}" for fmt in recording_formats.FORMATS.values()
                                for f in fmt.folder_files(name))
    out = []
    for path in sorted(p for p in folder.rglob("*") if p.is_file() or p.is_symlink()):
        rel = path.relative_to(folder).as_posix()
        if rel in expected and not path.is_symlink():
            continue
        owner = next((r for r in foreign_rows if rel == r or rel.startswith(r + "/")), None)
        why = foreign_rows[owner] if owner else (
            "a symlink; simulate writes files" if path.is_symlink() else "not written by simulate")
        out.append(Foreign(rel, why, f"{recordings}/{rel}"))
    return out


def refuse_foreign(folder: str | Path, recordings: str = "data/recordings",
                   limit: int = 20) -> None:
    """`SimFolderError` naming the files of `foreign_files` and where each belongs."""
    found = foreign_files(folder, recordings)
    if not found:
        return
    lines = [f"  {folder}/{f.path}: {f.why}; belongs in {f.belongs}" for f in found[:limit]]
    if len(found) > limit:
        lines.append(f"  ... and {len(found) - limit} more")
    raise SimFolderError(
        f"{folder} holds {len(found)} file(s) simulate did not write. That folder is the "
        f"simulate stage's output: the next `dvc repro` deletes and rewrites it, and them with "
        f"it. Move them into a recordings folder of their own (docs/recordings.md, step 1), "
        f"e.g. `mkdir -p {recordings} && mv {folder}/<file> {recordings}/<file>`, then check "
        f"that folder: `python -m pipeline check-recordings --recordings {recordings}`.\n"
        + "\n".join(lines))
