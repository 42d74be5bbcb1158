"""The integration guides run as written: every ```sh and ```python block of docs/artifact.md and
controller/README.md, from a root laid out like the repository (data/planner = the small test
description exported by the real stage, build/controller = the test build, .venv and controller/
the repository's)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.helpers.controller import BUILD, REPO

pytestmark = pytest.mark.xdist_group("controller")

GUIDES = ("docs/artifact.md", "controller/README.md")
FENCE = re.compile(r"^```(sh|python)\n(.*?)^```", re.S | re.M)


def blocks() -> list[tuple[str, int, str, str]]:
    out = []
    for guide in GUIDES:
        for k, m in enumerate(FENCE.finditer((REPO / guide).read_text())):
            out.append((guide, k, m.group(1), m.group(2)))
    return out


def test_the_guides_have_runnable_examples() -> None:
    kinds = {(g, lang) for g, _, lang, _ in blocks()}
    assert {("docs/artifact.md", "python"), ("docs/artifact.md", "sh"),
            ("controller/README.md", "sh")} <= kinds


@pytest.mark.parametrize(("guide", "k", "lang", "code"), blocks(),
                         ids=[f"{g}#{k}" for g, k, _, _ in blocks()])
def test_example_runs_as_written(binary: Path, package: Path, tmp_path: Path, guide: str,
                                 k: int, lang: str, code: str) -> None:
    root = tmp_path / "repo"
    (root / "data").mkdir(parents=True)
    (root / "build").mkdir()
    (root / "data/planner").symlink_to(package)
    # The build's products, not its directory: the guide's own build block configures a fresh
    # tree there (CMake refuses a cache made for another path, and must not rewrite the tests').
    (root / "build/controller").mkdir()
    if "cmake" not in code:  # a build block builds its own; the others use the tests' build
        for built in ("exo_plan", "exo_double_buffer", "exo_planner_checks",
                      "libexo_planner.so", "libexo_planner.a"):
            (root / "build/controller" / built).symlink_to(BUILD / built)
    (root / ".venv").symlink_to(REPO / ".venv")
    (root / "controller").symlink_to(REPO / "controller")
    argv = ["bash", "-euo", "pipefail", "-c", code] if lang == "sh" else [
        str(REPO / ".venv/bin/python"), "-c", code]
    out = subprocess.run(argv, cwd=root, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{guide} block {k}:\n{code}\n--- stderr:\n{out.stderr[-3000:]}"
