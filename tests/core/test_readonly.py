"""A guarded folder cannot be changed from the process, and a changed one is detected."""

from __future__ import annotations

import os
import shutil
import sqlite3
from pathlib import Path

import pandas as pd
import pytest

from pipeline.core.readonly import (
    RecordingsChanged,
    RecordingsWriteRefused,
    assert_unchanged,
    inventory,
    read_only,
)


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    root = tmp_path / "recordings"
    (root / "nesm").mkdir(parents=True)
    (root / "nesm" / "a.bag").write_bytes(b"bag")
    (root / "trials.csv").write_text("trial_id\na\n")
    con = sqlite3.connect(root / "x.db3")
    con.execute("create table t (x)")
    con.commit()
    con.close()
    return root


WRITES = {
    "open w": lambda r: open(r / "trials.csv", "w"),
    "open a": lambda r: open(r / "trials.csv", "a"),
    "open r+": lambda r: open(r / "trials.csv", "r+b"),
    "new file": lambda r: (r / "new.txt").write_text("x"),
    "os.open": lambda r: os.open(r / "n", os.O_CREAT | os.O_WRONLY),
    "unlink": lambda r: (r / "trials.csv").unlink(),
    "rename out": lambda r: os.rename(r / "trials.csv", r.parent / "moved.csv"),
    "rename in": lambda r: os.replace(r.parent / "elsewhere.txt", r / "trials.csv"),
    "rmtree": lambda r: shutil.rmtree(r),
    "mkdir": lambda r: (r / "sub").mkdir(),
    "chmod": lambda r: os.chmod(r / "trials.csv", 0o600),
    "utime": lambda r: os.utime(r / "trials.csv"),
    "truncate": lambda r: os.truncate(r / "trials.csv", 0),
    "copy into": lambda r: shutil.copyfile(r.parent / "elsewhere.txt", r / "c.txt"),
    "symlink into": lambda r: os.symlink("/etc/passwd", r / "link"),
    "pandas": lambda r: pd.DataFrame({"a": [1]}).to_csv(r / "trials.csv"),
    "sqlite rw": lambda r: sqlite3.connect(r / "x.db3"),
}


@pytest.mark.parametrize("name", sorted(WRITES))
def test_every_kind_of_write_into_a_guarded_folder_is_refused(folder: Path, name: str) -> None:
    (folder.parent / "elsewhere.txt").write_text("outside")
    before = inventory(folder)
    with read_only(folder), pytest.raises(RecordingsWriteRefused, match="read-only"):
        WRITES[name](folder)
    assert inventory(folder) == before
    assert (folder / "nesm" / "a.bag").read_bytes() == b"bag"


def test_reads_pass_and_writes_elsewhere_pass(folder: Path, tmp_path: Path) -> None:
    with read_only(folder):
        assert (folder / "trials.csv").read_text() == "trial_id\na\n"
        assert pd.read_csv(folder / "trials.csv")["trial_id"].tolist() == ["a"]
        con = sqlite3.connect(f"file:{folder / 'x.db3'}?immutable=1", uri=True)  # as rosbags
        con.execute("select * from t").fetchall()
        con.close()
        (tmp_path / "out.txt").write_text("fine")
    # the guard ends with the block
    (folder / "after.txt").write_text("allowed again")


def test_a_symlink_pointing_into_the_folder_is_guarded_too(folder: Path, tmp_path: Path) -> None:
    link = tmp_path / "alias"
    link.symlink_to(folder)
    with read_only(folder), pytest.raises(RecordingsWriteRefused):
        (link / "trials.csv").write_text("via the alias")


def test_inventory_sees_additions_removals_and_changes(folder: Path) -> None:
    before = inventory(folder)
    assert_unchanged(folder, before)
    (folder / "nesm" / "a.bag").write_bytes(b"bag!")
    (folder / "extra").write_text("x")
    (folder / "trials.csv").unlink()
    with pytest.raises(RecordingsChanged) as info:
        assert_unchanged(folder, before)
    message = str(info.value)
    assert "added ['extra']" in message and "removed ['trials.csv']" in message
    assert "nesm/a.bag" in message
