"""Repository paths, subprocess runs with the venv, and temporary repo copies for DVC runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
# CI lays shared/ beside the clone; .ci/run links it there too.
SHARED = Path(os.environ.get("EXO_LBD_SHARED", ROOT.parent / "shared"))
THIRDPARTY = SHARED / "testdata" / "thirdparty"
VENV_BIN = Path(sys.executable).parent

GIT_IDENTITY = {
    "GIT_AUTHOR_NAME": "exo-lbd tests",
    "GIT_AUTHOR_EMAIL": "tests@exo-lbd.invalid",
    "GIT_COMMITTER_NAME": "exo-lbd tests",
    "GIT_COMMITTER_EMAIL": "tests@exo-lbd.invalid",
}


def tool_env(cwd: Path | None = None) -> dict[str, str]:
    """Environment for subprocesses: the venv first on PATH, no analytics, a git identity."""
    env = dict(os.environ)
    env.update(GIT_IDENTITY)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    env["RERUN_ANALYTICS"] = "false"
    # Repository copies share this checkout's runtime builds (keyed by the sources' hash).
    env.setdefault("EXO_PLANNER_BUILD_DIR", str(ROOT / "build" / "native"))
    if cwd is not None:
        env["PYTHONPATH"] = str(cwd)
    return env


def run(
    cmd: list[str], cwd: Path, check: bool = True, timeout: float = 1800
) -> subprocess.CompletedProcess:
    """Run a command, returning its output; on failure the assertion shows stdout and stderr."""
    proc = subprocess.run(
        cmd, cwd=cwd, env=tool_env(cwd), capture_output=True, text=True, timeout=timeout
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} exited {proc.returncode}\n--- stdout\n{proc.stdout[-6000:]}"
            f"\n--- stderr\n{proc.stderr[-6000:]}"
        )
    return proc


def _deep_update(base: dict, update: dict) -> dict:
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _deep_update(base[key], value)
        else:
            base[key] = value
    return base


def small_profile() -> dict:
    """Overrides that make the whole pipeline run in a couple of minutes (tests/profiles)."""
    return yaml.safe_load((ROOT / "tests" / "profiles" / "small.yaml").read_text())


def copy_repo(dest: Path, overrides: dict | None = None) -> Path:
    """Copy the repository's tracked and new files (not data, venv or caches) into `dest`, apply
    params overrides, and make it a fresh git + DVC repo with one commit."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for rel in files:
        if rel.startswith(("data/", "reports/")) or rel.endswith(".lock"):
            continue
        src = ROOT / rel
        if src.is_file():
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
    if overrides:
        params_path = dest / "params.yaml"
        params = yaml.safe_load(params_path.read_text())
        params_path.write_text(yaml.safe_dump(_deep_update(params, overrides), sort_keys=False))
    run(["git", "init", "-q"], dest)
    run(["git", "add", "-A"], dest)
    run(["git", "commit", "-qm", "test copy"], dest)
    return dest
