"""Building and running the C++ runtime (controller/) against a small exported artifact."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.export_root import prepare_root

REPO = Path(__file__).resolve().parents[2]
BUILD = REPO / "build" / "controller"
# exo::Status, the exit codes of exo_plan (controller/include/exo_planner.h).
EXIT = {"ok": 0, "runtime_error": 1, "usage": 2, "refused": 3, "bad_input": 4, "integrity": 5,
        "not_open": 7}


def require_native_toolchain(what: str) -> None:
    """Skip, naming `what`, where g++ or the nlohmann/json header is missing (CI installs both)."""
    if shutil.which("g++") is None:
        pytest.skip(f"g++ is not installed (needed to build {what})")
    probe = subprocess.run(["g++", "-x", "c++", "-E", "-"], input="#include <nlohmann/json.hpp>\n",
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("nlohmann/json.hpp is missing (apt-get install nlohmann-json3-dev)")


def build_controller(build: Path = BUILD, sanitize: bool = False,
                     targets: tuple[str, ...] = ()) -> Path:
    """cmake + build of controller/ into `build` (incremental): every target, or only
    `targets` (and what they link); the build directory."""
    if shutil.which("cmake") is None or shutil.which("g++") is None:
        pytest.fail("cmake and g++ are needed to build controller/ (see controller/README.md)")
    flags = [f"-DEXO_SANITIZE={'ON' if sanitize else 'OFF'}", "-DCMAKE_BUILD_TYPE=Release"]
    conf = subprocess.run(["cmake", "-S", str(REPO / "controller"), "-B", str(build), *flags],
                          capture_output=True, text=True)
    assert conf.returncode == 0, conf.stdout[-4000:] + conf.stderr[-4000:]
    only = ["--target", *targets] if targets else []
    done = subprocess.run(["cmake", "--build", str(build), "-j2", *only], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    return build


def export_small_artifact(root: Path, edit=None) -> Path:
    """The real export stage on a small synthetic fit/train output (`prepare_root`) in `root`;
    `edit(params_dict)` may change params.yaml first. Returns ``root / data/planner``."""
    import yaml

    prepare_root(root)
    if edit is not None:
        params = yaml.safe_load((root / "params.yaml").read_text())
        edit(params)
        (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    proc = subprocess.run([sys.executable, "-m", "pipeline", "export", "--params",
                           str(root / "params.yaml")], cwd=root, capture_output=True, text=True,
                          timeout=1800)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return root / "data" / "planner"


@pytest.fixture(scope="session")
def build_dir() -> Path:
    return build_controller()


@pytest.fixture(scope="session")
def binary(build_dir: Path) -> Path:
    return build_dir / "exo_plan"


@pytest.fixture(scope="session")
def package(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small description exported by the real stage (manifest, arrays, SHA256SUMS)."""
    return export_small_artifact(tmp_path_factory.mktemp("artifact"))


def run(binary: Path, package: Path, extra: list[str], env: dict | None = None,
        prefix: list[str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*(prefix or []), str(binary), str(package), *extra],
                          capture_output=True, text=True, timeout=timeout, env=env)
