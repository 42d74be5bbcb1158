"""SIGKILL the export stage at several points, parity included: `data/planner/` is never a
partial or unverified artifact (nothing `load_planner` would accept before parity passed); the
next run recovers to a byte-identical artifact. A failed parity leaves no artifact either."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pipeline.planner import artifact
from tests.helpers.export_root import prepare_root
from tests.helpers.kill import (
    assert_whole_or_absent,
    files_in_temp,
    kill_when,
    start_stage,
    temp_siblings,
)
from tests.helpers.recordings import sha256_tree

pytestmark = [pytest.mark.xdist_group("export"), pytest.mark.e2e]


def _run(root: Path, params: Path | None = None, ok: bool = True) -> str:
    proc = start_stage("export", root, params or root / "params.yaml")
    _, err = proc.communicate(timeout=1200)
    assert (proc.returncode == 0) == ok, err.decode()[-3000:]
    return err.decode()


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return prepare_root(tmp_path_factory.mktemp("export-kill"))


def test_killed_export_never_leaves_an_unverified_artifact(root: Path) -> None:
    final = root / "data/planner"
    _run(root)
    reference = sha256_tree(final)
    assert set(reference) == {artifact.ARRAYS_FILE, artifact.MANIFEST_FILE, artifact.SUMS_FILE}
    shutil.rmtree(final)
    points = [
        ("arrays written, before the manifest", lambda: files_in_temp(final, artifact.ARRAYS_FILE)
         >= 1, 0.0),
        ("manifest written, parity running", lambda: files_in_temp(final, artifact.SUMS_FILE)
         >= 1, 0.5),
    ]
    for name, ready, delay in points:
        proc = start_stage("export", root, root / "params.yaml")
        assert kill_when(proc, ready, delay=delay), f"{name}: the stage ended first"
        assert not final.exists(), name  # parity never finished: nothing to load
        assert_whole_or_absent(final, reference)
    _run(root)
    assert sha256_tree(final) == reference  # recovered, byte for byte
    assert temp_siblings(final) == []
    artifact.load_planner(final)


def test_failed_parity_publishes_nothing(root: Path, monkeypatch) -> None:
    from pipeline.export import stage
    from pipeline.export.errors import ExportParityError
    from pipeline.export.freeze import ParityResult

    def failing(out_dir, *args, **kwargs) -> tuple[ParityResult, ParityResult]:
        artifact.load_planner(out_dir)  # what parity sees: a whole, verified description
        return ParityResult(max_abs_q_rad=1.0, n_rows=1), ParityResult()

    assert (root / "data/planner").exists()  # the previous test's artifact
    monkeypatch.chdir(root)
    monkeypatch.setattr(stage, "check_parity", failing)
    with pytest.raises(ExportParityError, match="parity on the evaluation x GCA set failed"):
        stage.main(["--params", "params.yaml"])
    assert not (root / "data/planner").exists()  # the superseded artifact is gone too
    assert temp_siblings(root / "data/planner") == []
