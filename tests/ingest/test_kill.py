"""SIGKILL the ingest stage at several points: never a partial `data/interim`; the next run
recovers to byte-identical data and leaves no temporary sibling behind."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.simulate import stage as simulate
from tests.helpers.kill import (
    assert_whole_or_absent,
    files_in_temp,
    kill_when,
    start_stage,
    temp_siblings,
)
from tests.helpers.params import small_scene
from tests.helpers.recordings import sha256_tree
from tests.helpers.repo import ROOT

pytestmark = pytest.mark.xdist_group("kill")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ingest-kill")
    params = small_scene(yaml.safe_load((ROOT / "params.yaml").read_text()))
    params["protocol"].update({"positions_per_task": 1, "repetitions": 2})
    params["sim"]["n_jobs"] = 1
    params["ingest"]["n_jobs"] = 2  # workers too: the whole process group is killed
    params["rerun"]["enabled"] = False
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    cwd = Path.cwd()
    os.chdir(root)
    try:
        assert simulate.main(["--params", "params.yaml"]) == 0
    finally:
        os.chdir(cwd)
    return root


def _run(root: Path) -> None:
    proc = start_stage("ingest", root, root / "params.yaml")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err.decode()[-3000:]


def test_killed_ingest_leaves_no_partial_interim_and_recovers(root: Path) -> None:
    final = root / "data/interim"
    recordings = sha256_tree(root / "data/sim")
    _run(root)
    reference = sha256_tree(final)
    assert len([k for k in reference if k.startswith("data/")]) == 6
    shutil.rmtree(final)
    rng = np.random.default_rng(14)
    points = [
        ("temp folder created", lambda: bool(temp_siblings(final)), 0.0),
        ("two trials written", lambda: files_in_temp(final, "*.parquet") >= 2, 0.0),
        ("all trials written", lambda: files_in_temp(final, "data/*.parquet") >= 6, 0.0),
        ("a random moment", lambda: bool(temp_siblings(final)), float(rng.uniform(0.0, 1.5))),
    ]
    killed = 0
    for name, ready, delay in points:
        proc = start_stage("ingest", root, root / "params.yaml")
        killed += kill_when(proc, ready, delay=delay)
        assert_whole_or_absent(final, reference)
        assert not final.exists() or sha256_tree(final) == reference, name
    assert killed >= 3  # the kill points were reached before the stage ended
    _run(root)
    assert sha256_tree(final) == reference  # the next run recovers, byte for byte
    assert temp_siblings(final) == []  # and cleans up what the killed runs left
    assert sha256_tree(root / "data/sim") == recordings
