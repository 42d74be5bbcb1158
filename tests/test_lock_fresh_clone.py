"""The committed dvc.lock describes the committed code in any clone.

A fresh clone has no `__pycache__`, and a clone where Python has run has one of its own (its
bytes depend on the interpreter and the files' mtimes): neither may make a stage's code
dependency look changed, or `dvc repro` in a new clone and every `dvc exp run` rebuild all stages
for nothing (`.dvcignore` keeps bytecode out of the hashes).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.repo import ROOT, run

pytestmark = pytest.mark.e2e


def _changed_code_deps(status: dict) -> dict[str, list[str]]:
    """Stage -> its changed dependencies that are code or params (data deps of a clone without
    the DVC cache are absent, which is expected)."""
    out: dict[str, list[str]] = {}
    for stage, entries in status.items():
        for entry in entries:
            if not isinstance(entry, dict):
                continue
            for path, state in (entry.get("changed deps") or {}).items():
                if path.startswith(("pipeline", "params.yaml")) and state != "deleted":
                    out.setdefault(stage, []).append(f"{path}: {state}")
    return out


def test_a_fresh_clone_sees_no_changed_code_with_or_without_bytecode(tmp_path: Path) -> None:
    if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"],
                      capture_output=True).returncode != 0:
        pytest.skip("not a git checkout")
    clone = tmp_path / "clone"
    run(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone)], cwd=tmp_path)
    before = json.loads(run(["dvc", "status", "--json"], cwd=clone).stdout or "{}")
    assert _changed_code_deps(before) == {}, "dvc.lock does not match the committed code"
    run([sys.executable, "-m", "compileall", "-q", "pipeline"], cwd=clone)
    assert list((clone / "pipeline" / "core").glob("__pycache__/*.pyc"))
    after = json.loads(run(["dvc", "status", "--json"], cwd=clone).stdout or "{}")
    assert _changed_code_deps(after) == {}, "bytecode changed a stage's code hash"
