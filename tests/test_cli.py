"""``python -m pipeline``: malformed params and bad inputs end in one line, exit 2, no traceback."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from pipeline.cli import EXIT_PROJECT_ERROR, STAGES, load_all_params
from tests.helpers.repo import ROOT


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def test_the_repository_params_validate_as_a_whole() -> None:
    params = load_all_params(ROOT / "params.yaml")
    assert params.paths.interim == "data/interim"


def test_malformed_params_are_one_line_naming_the_key(tmp_path: Path) -> None:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["train"]["hidden"] = -3
    raw["surprise"] = {}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    proc = _run(["fit"], tmp_path)  # any stage: the whole file is checked before work
    assert proc.returncode == EXIT_PROJECT_ERROR
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith("pipeline fit: error: ParamsError:")
    assert "train.hidden" in proc.stderr and "surprise: unknown section" in proc.stderr
    assert not (tmp_path / "data").exists() and not (tmp_path / "reports").exists()


def test_a_missing_input_is_one_line_naming_the_file(tmp_path: Path) -> None:
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    proc = _run(["segment"], tmp_path)
    assert proc.returncode == EXIT_PROJECT_ERROR
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(lines) == 1 and "data/interim/meta/episodes.parquet" in lines[0]


def test_an_unknown_stage_prints_the_usage(tmp_path: Path) -> None:
    proc = _run(["nope"], tmp_path)
    assert proc.returncode == EXIT_PROJECT_ERROR
    assert all(stage in proc.stderr for stage in STAGES)
