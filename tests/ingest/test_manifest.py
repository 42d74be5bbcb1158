"""The manifest contract: every violation named with file, row and column; nothing else passes.

One test per rule of `pipeline.ingest.manifest`, each with the hostile input that used to pass
(issue #14): ids that escape the output folder, absolute and ``..`` paths, NaN and negative arm
lengths, repetition -4, position 999, an empty id, duplicates, an unknown task.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.ingest.manifest import SAFE_ID, check_recordings
from pipeline.ingest.params import MANIFEST_COLUMNS
from tests.helpers.params import ingest_params
from tests.helpers.recordings import good_row, write_manifest, write_scene
from tests.helpers.repo import ROOT, tool_env

CFG = ingest_params()


@pytest.fixture
def root(tmp_path: Path) -> Path:
    root = tmp_path / "recordings"
    write_scene(root)
    return root


def _violations(root: Path, rows: list[dict], **kw) -> list[tuple[int | None, str | None, str]]:
    write_manifest(root, rows, **kw)
    check = check_recordings(root, CFG)
    return [(v.row, v.column, v.message) for v in check.violations]


def _one(root: Path, **changes) -> tuple[int | None, str | None, str]:
    bad = {**good_row(1), **changes}
    found = _violations(root, [good_row(0), bad, good_row(2)])
    assert len(found) >= 1, f"{changes} passed the check"
    return found[0]


def test_a_clean_manifest_passes_with_typed_rows(root: Path) -> None:
    write_manifest(root, [good_row(i) for i in range(3)] + [good_row(0, "pour")])
    check = check_recordings(root, CFG)
    assert check.ok, check.violations
    assert list(check.rows.columns) == list(MANIFEST_COLUMNS)
    assert check.rows["upper_arm_m"].dtype.kind == "f"
    assert check.rows["position_index"].dtype.kind == "i"
    assert check.unmatched == [] and check.orphans == []


@pytest.mark.parametrize("tid", ["../../escaped", "../../raw/truth/joints", "a/b", ".hidden",
                                 "-x", "has space", "x" * 129, "naïve", "a\\b", "trial;rm"])
def test_unsafe_trial_ids_are_refused(root: Path, tid: str) -> None:
    row, column, message = _one(root, trial_id=tid)
    assert (row, column) == (3, "trial_id") and "not a safe id" in message


def test_the_safe_set_is_what_the_contract_says() -> None:
    assert SAFE_ID.fullmatch("drink-p07-r3") and SAFE_ID.fullmatch("P01_s2.rep1")
    assert not SAFE_ID.fullmatch("") and not SAFE_ID.fullmatch("..")


def test_an_empty_id_is_refused_not_stored_as_nan(root: Path) -> None:
    assert _one(root, trial_id="")[:2] == (3, "trial_id")


def test_duplicate_ids_are_refused_naming_both_lines(root: Path) -> None:
    rows = [good_row(0), good_row(1), {**good_row(2), "trial_id": good_row(0)["trial_id"].upper()}]
    (row, column, message), = _violations(root, rows)
    assert (row, column) == (4, "trial_id") and "line 2" in message


@pytest.mark.parametrize("column", ["nesm_path", "imu_path"])
@pytest.mark.parametrize("value", ["/etc/passwd", "../outside.bag", "nesm/../../outside.bag",
                                   "~/x.bag", "C:\\data\\x.bag", ""])
def test_paths_must_stay_relative_and_inside_the_folder(root: Path, column: str,
                                                        value: str) -> None:
    row, col, _ = _one(root, **{column: value})
    assert (row, col) == (3, column)


def test_a_symlink_out_of_the_folder_is_refused(root: Path, tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "x.bag").touch()
    (root / "nesm").mkdir(parents=True, exist_ok=True)
    os.symlink(outside, root / "nesm" / "linked")
    row, column, message = _one(root, nesm_path="nesm/linked/x.bag")
    assert (row, column) == (3, "nesm_path") and "outside the recordings folder" in message


def test_two_rows_may_not_share_a_recording(root: Path) -> None:
    rows = [good_row(0), {**good_row(1), "imu_path": good_row(0)["imu_path"]}]
    (row, column, message), = _violations(root, rows)
    assert (row, column) == (3, "imu_path") and "line 2" in message


@pytest.mark.parametrize(("column", "value", "expect"), [
    ("upper_arm_m", "nan", "not finite"), ("upper_arm_m", "inf", "not finite"),
    ("forearm_m", "-0.3", "outside the human range"), ("upper_arm_m", "0", "outside"),
    ("forearm_m", "30", "outside"), ("upper_arm_m", "0.33m", "not a number"),
    ("upper_arm_m", "", "not a number"),
    ("repetition", "-4", "< 1"), ("repetition", "0", "< 1"), ("repetition", "1.5", "integer"),
    ("position_index", "999", "not a drink position"), ("position_index", "-1", "< 0"),
    ("position_index", "two", "integer"),
    ("task", "juggle", "not a task"), ("subject_id", "", "empty"),
    ("subject_id", "../p1", "not a safe id"),
])
def test_values_must_be_finite_in_range_and_known(root: Path, column: str, value: str,
                                                  expect: str) -> None:
    row, col, message = _one(root, **{column: value})
    assert (row, col) == (3, column) and expect in message, message


def test_every_violation_is_reported_not_only_the_first(root: Path) -> None:
    rows = [good_row(0), {**good_row(1), "upper_arm_m": "nan", "repetition": "-4"},
            {**good_row(2), "trial_id": "../../escaped"}]
    found = _violations(root, rows)
    assert [(r, c) for r, c, _ in found] == [(3, "upper_arm_m"), (3, "repetition"),
                                              (4, "trial_id")]


def test_missing_columns_and_ragged_rows_are_named(root: Path) -> None:
    cols = [c for c in MANIFEST_COLUMNS if c != "forearm_m"]
    (row, _, message), = _violations(root, [good_row(0)], columns=cols)
    assert row == 1 and "forearm_m" in message
    path = write_manifest(root, [good_row(0)])
    path.write_text(path.read_text() + "short,row\n")
    check = check_recordings(root, CFG)
    assert [(v.row, v.column) for v in check.violations] == [(3, None)]


def test_an_empty_manifest_and_missing_scene_files_are_violations(root: Path) -> None:
    assert [m for _, _, m in _violations(root, [])] == ["no trial rows"]
    (root / "scene" / "eval_positions.parquet").unlink()
    write_manifest(root, [good_row(0)])
    (v,) = check_recordings(root, CFG).violations
    assert v.file.endswith("scene/eval_positions.parquet") and "missing" in v.message


def test_missing_files_and_orphans_are_listed_for_quarantine_not_refused(root: Path) -> None:
    write_manifest(root, [good_row(0), good_row(1)])
    (root / good_row(1)["imu_path"]).unlink()
    (root / "nesm" / "stray.bag").touch()
    check = check_recordings(root, CFG)
    assert check.ok
    assert [u.trial_id for u in check.unmatched] == [good_row(1)["trial_id"]]
    assert [o.trial_id for o in check.orphans] == ["stray"]
    assert list(check.usable["trial_id"]) == [good_row(0)["trial_id"]]


def test_check_recordings_command_prints_one_line_per_violation_and_exits_2(
        root: Path, tmp_path: Path) -> None:
    write_manifest(root, [good_row(0), {**good_row(1), "forearm_m": "-0.3",
                                        "trial_id": "../../escaped"}])
    import yaml

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["paths"].update({"recordings": str(root)})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    cmd = [sys.executable, "-m", "pipeline", "check-recordings", "--params",
           str(tmp_path / "params.yaml")]
    proc = subprocess.run(cmd, cwd=ROOT, env=tool_env(ROOT), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[0].startswith("pipeline check-recordings: error: ManifestError:")
    assert "2 violations" in lines[0]
    assert lines[1].strip().endswith("trials.csv:3 [trial_id]: '../../escaped' is not a safe id "
                                     "([A-Za-z0-9][A-Za-z0-9._-]{0,127}: it names the trial's "
                                     "output file)")
    assert "trials.csv:3 [forearm_m]: -0.3 m is outside the human range" in lines[2]
    write_manifest(root, [good_row(0), good_row(1)])
    proc = subprocess.run(cmd, cwd=ROOT, env=tool_env(ROOT), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "2 trials meet the manifest contract" in proc.stdout
