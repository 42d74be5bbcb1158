"""The hazards around a lab's recordings that sit outside the pipeline (issue 31).

* A session dropped into ``data/sim/`` (simulate's output, deleted by the next ``dvc repro``)
  is refused by ``check-recordings`` and by ``make repro`` before it calls ``dvc repro``,
  naming each file and where it belongs.
* A recordings folder whose path holds ``#``, ``?``, ``%`` or non-ASCII characters is checked
  and ingested end to end, every format included (rosbags builds the ``.db3`` SQLite URI
  unescaped); a ``.db3`` whose own name holds one is refused by the check, naming it.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.ingest import check
from pipeline.ingest import stage as ingest
from pipeline.ingest.errors import ManifestError
from pipeline.ingest.simfolder import foreign_files
from tests.helpers import rig
from tests.helpers.recordings import sha256_tree, write_manifest, write_scene
from tests.helpers.repo import ROOT, VENV_BIN, copy_repo, tool_env

LAB_SESSION = ("nesm/lab-s01-drink-r1.bag", "imu/lab-s01-drink-r1.mcap")


def _simulated_folder(root: Path, monkeypatch) -> Path:
    """A folder as simulate writes it: three trials, scene, truth (clock included)."""
    rows, clocks = [], []
    for k, (task, fmt) in enumerate(zip(("drink", "pour", "shap"), rig.FORMATS, strict=True)):
        data = rig.simulate(task, k, 0.3, 20.0, monkeypatch=monkeypatch)
        rows.append(rig.write(root, data, f"{task}-p00-r1", fmt))
        clocks.append(data.clock.assign(trial_id=f"{task}-p00-r1"))
    write_scene(root)
    write_manifest(root, [{k: str(v) for k, v in r.items()} for r in rows], touch_files=False)
    (root / "truth").mkdir()
    pd.concat(clocks).to_parquet(root / "truth/clock.parquet", index=False)
    for name in ("joints", "boundaries", "objects"):
        pd.DataFrame({"trial_id": []}).to_parquet(root / f"truth/{name}.parquet")
    return root


_ROOT_CACHE: dict[str, Path] = {}


def _simulated_root() -> Path:
    """The module's simulated folder (built once per process, outside any test's tmp)."""
    if "sim" not in _ROOT_CACHE:
        import tempfile

        mp = pytest.MonkeyPatch()
        try:
            base = Path(tempfile.mkdtemp(prefix="exo-lbd-hazards-"))
            _ROOT_CACHE["sim"] = _simulated_folder(base / "sim", mp)
        finally:
            mp.undo()
    return _ROOT_CACHE["sim"]


def _drop_session(sim: Path) -> None:
    for rel in LAB_SESSION:
        (sim / rel).write_bytes(b"a lab's session")


def test_a_simulated_folder_holds_nothing_foreign() -> None:
    assert foreign_files(_simulated_root()) == []


def test_check_recordings_refuses_a_session_dropped_into_data_sim(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    shutil.copytree(_simulated_root(), repo / "data/sim")
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _drop_session(repo / "data/sim")
    before = sha256_tree(repo / "data/sim")
    proc = subprocess.run([str(VENV_BIN / "python"), "-m", "pipeline", "check-recordings"],
                          cwd=repo, env=tool_env(ROOT), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    for rel in LAB_SESSION:
        assert f"data/sim/{rel}: not written by simulate; belongs in data/recordings/{rel}" \
            in proc.stderr
    assert "dvc repro` deletes" in proc.stderr
    assert sha256_tree(repo / "data/sim") == before  # the check only reads


def test_rows_added_to_the_simulated_manifest_are_foreign(tmp_path: Path) -> None:
    sim = tmp_path / "data/sim"
    shutil.copytree(_simulated_root(), sim)
    _drop_session(sim)
    with (sim / "trials.csv").open("a") as f:
        f.write(f"lab-s01-drink-r1,lab-01,0.3,0.28,drink,0,1,{LAB_SESSION[0]},{LAB_SESSION[1]}\n")
    found = {f.path: f.why for f in foreign_files(sim)}
    assert set(found) == set(LAB_SESSION)
    assert all("'lab-s01-drink-r1', which simulate did not write" in w for w in found.values())


@pytest.mark.xdist_group("e2e")
def test_make_repro_refuses_before_dvc_repro(tmp_path: Path) -> None:
    repo = copy_repo(tmp_path / "repo")
    shutil.copytree(_simulated_root(), repo / "data/sim")
    _drop_session(repo / "data/sim")
    before = sha256_tree(repo / "data/sim")
    # `setup` must count as done without touching any venv: a stand-in VENV holding only the
    # stamp of this pyproject.toml (newer than it), and the running interpreter as PY.
    venv = tmp_path / "venv"
    venv.mkdir()
    digest = hashlib.sha256((repo / "pyproject.toml").read_bytes()).hexdigest()[:12]
    (venv / f".installed-{digest}").touch()
    proc = subprocess.run(["make", "repro", f"VENV={venv}", f"PY={VENV_BIN / 'python'}"],
                          cwd=repo, env=tool_env(repo), capture_output=True, text=True,
                          timeout=600)
    assert "pip install" not in proc.stdout
    assert proc.returncode != 0
    assert f"data/sim/{LAB_SESSION[0]}: not written by simulate" in proc.stderr
    assert "dvc repro" not in proc.stdout  # make never echoed (nor ran) its next command
    assert not (repo / "dvc.lock").exists() and not (repo / "data/interim").exists()
    assert sha256_tree(repo / "data/sim") == before


@pytest.mark.parametrize("name", ["lab #2", "session?b", "50%25 done", "sesión-ü", "a#b?c%41é"])
def test_special_characters_in_the_recordings_path_work_end_to_end(
        name: str, tmp_path: Path, monkeypatch) -> None:
    rec = tmp_path / name / "recordings"
    shutil.copytree(_simulated_root(), rec)
    shutil.rmtree(rec / "truth")  # real recordings carry no truth
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["rerun"]["enabled"] = False
    params["ingest"]["n_jobs"] = 1
    params["paths"].update({"recordings": str(rec), "interim": str(tmp_path / "interim"),
                            "reports": str(tmp_path / "reports"), "sim": str(tmp_path / "sim")})
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    before = sha256_tree(rec)
    assert check.main(["--params", str(path)]) == 0
    assert ingest.main(["--params", str(path)]) == 0
    metrics = json.loads((tmp_path / "reports/ingest.json").read_text())
    assert (metrics["trials_in"], metrics["trials_out"]) == (3, 3), metrics
    assert set(metrics["formats"]) == {"ros1", "ros2_sqlite3", "ros2_mcap"}
    assert sha256_tree(rec) == before


def test_a_storage_file_named_with_a_uri_character_is_refused_naming_it(
        tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # paths.sim (data/sim) of the params file: absent here
    rec = tmp_path / "recordings"
    shutil.copytree(_simulated_root(), rec)
    bag = rec / "nesm/pour-p00-r1"  # the ros2_sqlite3 trial
    (bag / "pour-p00-r1.db3").rename(bag / "pour#1.db3")
    with pytest.raises(ManifestError) as info:
        check.main(["--params", str(ROOT / "params.yaml"), "--recordings", str(rec)])
    assert "'pour#1.db3' holds '#'" in str(info.value)
