"""pipeline.export.freeze pieces: the git state in the manifest, the CPU baselines, the always-on
input checks of the AOTI wrapper."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from pipeline.export import freeze


def _git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t.invalid", *args], cwd=root,
                   check=True, capture_output=True)


def test_dirty_means_code_or_params_differ_not_the_runs_own_outputs(tmp_path: Path) -> None:
    _git(tmp_path, "init", "-q")
    for name in ("dvc.lock", "params.yaml", "reports/export.json", "pipeline/x.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("a\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "c")
    assert freeze.git_revision(tmp_path)["dirty"] is False
    (tmp_path / "dvc.lock").write_text("b\n")  # what `dvc repro` rewrites
    (tmp_path / "reports/export.json").write_text("b\n")
    state = freeze.git_revision(tmp_path)
    assert state["dirty"] is False and state["changed"] == []
    (tmp_path / "params.yaml").write_text("b\n")
    state = freeze.git_revision(tmp_path)
    assert state["dirty"] is True and state["changed"] == ["params.yaml"]
    (tmp_path / "params.yaml").write_text("a\n")
    (tmp_path / "pipeline/x.py").write_text("b\n")
    assert freeze.git_revision(tmp_path)["changed"] == ["pipeline/x.py"]


def test_outside_git_the_revision_is_unknown(tmp_path: Path) -> None:
    assert freeze.git_revision(tmp_path / "nowhere")["revision"] == "unknown"


def test_cpu_baselines_are_cumulative_levels() -> None:
    v2, v3, v4 = (freeze.cpu_baseline(f"x86-64-v{k}") for k in (2, 3, 4))
    assert set(v2["required_features"]) < set(v3["required_features"]) < set(
        v4["required_features"])
    assert (v2["simdlen"], v3["simdlen"], v4["simdlen"]) == (0, 256, 512)
    assert v3["march"] == "x86-64-v3" and "avx2" in v3["required_features"]
    assert "avx512f" in v4["required_features"] and "avx512f" not in v3["required_features"]
    native = freeze.cpu_baseline("native")
    assert set(native["required_features"]) <= freeze.host_cpu_flags()
    with pytest.raises(ValueError, match="cpu baseline"):
        freeze.cpu_baseline("pentium")


def test_the_input_check_condition_is_the_one_torch_generates() -> None:
    """The text `_checked_wrapper_class` replaces by `true` (the compiled package's source is
    checked in tests/controller/test_controller.py)."""
    assert freeze._INPUT_CHECK_ENV == "env_var_value != nullptr && env_var_value[0] != '0'"
    from torch._inductor.codegen.cpp_wrapper_cpu_array_ref import CppWrapperCpuArrayRef

    assert issubclass(freeze._checked_wrapper_class(), CppWrapperCpuArrayRef)


def test_deflated_archive_keeps_every_entry_and_loads_the_same_program(tmp_path: Path) -> None:
    import zipfile

    import torch

    class Affine(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            # Mostly zeros then a smooth ramp, like the rollout maps: deflate has work to do.
            self.register_buffer("w", torch.cat([torch.zeros(4000), torch.linspace(0, 1, 4000)]))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x * self.w

    x = torch.randn(8000, dtype=torch.float32)
    path = tmp_path / "p.pt2"
    torch.export.save(torch.export.export(Affine(), (x,)), path)
    with zipfile.ZipFile(path) as z:
        before = [(i.filename, z.read(i.filename)) for i in z.infolist()]
    size = path.stat().st_size
    freeze.deflate_archive(path)
    with zipfile.ZipFile(path) as z:
        infos = z.infolist()
        assert [(i.filename, z.read(i.filename)) for i in infos] == before
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in infos)
    assert path.stat().st_size < 0.8 * size
    assert not list(tmp_path.glob("*.deflate-tmp"))
    got = torch.export.load(path).module()(x)
    assert torch.equal(got, x * Affine().w)


def test_a_failed_deflate_leaves_the_archive_whole(tmp_path: Path) -> None:
    path = tmp_path / "broken.pt2"
    import zipfile

    path.write_bytes(b"not a zip archive")
    with pytest.raises(zipfile.BadZipFile):
        freeze.deflate_archive(path)
    assert path.read_bytes() == b"not a zip archive"
    assert not list(tmp_path.glob("*.deflate-tmp"))
