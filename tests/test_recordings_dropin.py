"""docs/recordings.md, followed literally: a lab's sessions dropped into a copy of the repository.

Simulated sessions (small profile, their ground truth removed, as real recordings have none)
stand in for the lab's files. Every ``sh`` block of the document runs, in order, with bash in the
repository copy — copy into ``data/recordings``, ``check-recordings``, ``dvc add``, switch
``paths.recordings``, ``dvc repro`` (the real DVC CLI). Then: every byte of every recording is
unchanged (sha256 of every file against the lab's originals), nothing was added to or removed from
the folder, not even its files' metadata changed during ``dvc repro``, every trial was ingested
from it, and the pipeline ran through to the frozen planner.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
import yaml

from pipeline.core.readonly import inventory
from tests.helpers.recordings import sha256_tree
from tests.helpers.repo import ROOT, copy_repo, run, small_profile, tool_env

# Its own group: the other e2e module runs on the other worker at the same time.
pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("e2e-dropin")]

DOC = ROOT / "docs" / "recordings.md"


def doc_steps() -> list[str]:
    """The ``sh`` blocks of docs/recordings.md, in order, dedented."""
    blocks = re.findall(r"^( *)```sh\n(.*?)^\1```", DOC.read_text(), flags=re.M | re.S)
    steps = []
    for indent, body in blocks:
        lines = [line[len(indent):] if line.startswith(indent) else line
                 for line in body.splitlines()]
        steps.append("\n".join(lines))
    return steps


def _bash(script: str, cwd: Path, lab: Path) -> str:
    import subprocess

    env = tool_env(cwd)
    env["LAB"] = str(lab)
    env["DVC_REMOTE"] = str(lab.parent / "lab-dvc-remote")  # the lab's remote: a local folder
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, (f"docs/recordings.md step failed:\n{script}\n--- stdout\n"
                                  f"{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-6000:]}")
    return proc.stdout + proc.stderr


def test_the_document_has_the_steps_it_promises() -> None:
    steps = "\n".join(doc_steps())
    for command in ("cp -a \"$LAB\"/. data/recordings/", "check-recordings", "dvc add",
                    "dvc remote add --default --force lab \"$DVC_REMOTE\"", "dvc push",
                    "recordings: data/recordings", "dvc repro", "dvc data status --granular"):
        assert command in steps, command


@pytest.fixture(scope="module")
def dropped(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("dropin")
    # The small profile with fewer evaluation positions and GCA arms: what this test checks is
    # the recordings' safety and that every stage runs on them, not the scores.
    profile = small_profile()
    profile["protocol"].update({"eval_counts": {"drink": 6, "pour": 3, "shap": 3},
                                "gca": {**profile["protocol"]["gca"], "step_m": 0.08}})
    repo = copy_repo(tmp / "repo", profile)
    # The lab's sessions: a simulation written elsewhere, without its ground truth.
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["seed"] = 20240501  # another world than the repository's own simulation
    params["paths"].update({"sim": str(tmp / "lab"), "recordings": str(tmp / "lab"),
                            "reports": str(tmp / "lab-reports")})
    (tmp / "lab-params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    run(["python", "-m", "pipeline", "simulate", "--params", str(tmp / "lab-params.yaml")],
        repo, timeout=1800)
    lab = tmp / "lab"
    shutil.rmtree(lab / "truth")
    originals = sha256_tree(lab)
    steps = doc_steps()
    outputs, snapshots = [], {}
    for step in steps:
        if "dvc repro" in step:
            snapshots["before_repro"] = inventory(repo / "data/recordings")
        outputs.append(_bash(step, repo, lab))
        if "dvc repro" in step:
            snapshots["after_repro"] = inventory(repo / "data/recordings")
    return {"repo": repo, "lab": lab, "originals": originals, "outputs": outputs,
            "snapshots": snapshots, "n_trials": len((lab / "trials.csv").read_text()
                                                    .strip().splitlines()) - 1}


def test_every_recording_byte_is_unchanged(dropped) -> None:
    recordings = dropped["repo"] / "data/recordings"
    assert sha256_tree(recordings) == dropped["originals"]  # same files, same bytes
    assert sha256_tree(dropped["lab"]) == dropped["originals"]  # the lab's copy untouched too
    snaps = dropped["snapshots"]
    assert snaps["before_repro"] == snaps["after_repro"]  # dvc repro touched nothing there


def test_the_recordings_are_pushed_to_the_lab_remote(dropped) -> None:
    """Step 3 configures the remote and pushes: a fresh clone pulls every byte back."""
    repo, tmp = dropped["repo"], dropped["lab"].parent
    remote = tmp / "lab-dvc-remote"
    assert sum(1 for p in remote.rglob("*") if p.is_file()) >= len(dropped["originals"])
    clone = tmp / "clone"
    run(["git", "clone", "-q", str(repo), str(clone)], tmp)
    run(["dvc", "pull", "-q", "data/recordings.dvc"], clone)
    assert sha256_tree(clone / "data/recordings") == dropped["originals"]


def test_every_trial_is_ingested_from_the_recordings(dropped) -> None:
    repo = dropped["repo"]
    assert yaml.safe_load((repo / "params.yaml").read_text())["paths"]["recordings"] == \
        "data/recordings"
    ingest = json.loads((repo / "reports/ingest.json").read_text())
    assert ingest["trials_in"] == ingest["trials_out"] == dropped["n_trials"] == 48
    assert ingest["quarantined"] == 0
    assert ingest["recordings"]["folder"] == "data/recordings"
    assert ingest["recordings"]["source"] == "recordings" and ingest["recordings"]["unchanged"]
    assert "wps_rmse_deg" not in ingest  # no truth: nothing scored against it
    assert ingest["ground_truth"] is False
    info = json.loads((repo / "data/interim/meta/info.json").read_text())
    assert info["source"] == "data/recordings"


def test_the_pipeline_ran_through_on_real_data_without_truth(dropped) -> None:
    repo = dropped["repo"]
    segment = json.loads((repo / "reports/segment.json").read_text())
    assert "vs_truth" not in segment and segment["n_trials_segmented"] == 48
    manifest = json.loads((repo / "data/planner/manifest.json").read_text())
    assert manifest["joints"] == ["sAA", "sFE", "sIE", "eFE", "wPS"]
    lock = yaml.safe_load((repo / "dvc.lock").read_text())["stages"]
    assert any(d["path"] == "data/recordings" for d in lock["ingest"]["deps"])
    assert lock["simulate"]["outs"][0]["path"] == "data/sim"  # simulate kept to its own folder
    status = json.loads(run(["dvc", "status", "--json"], repo).stdout)
    assert status == {}, status
    summary = json.loads((repo / "reports/summary.json").read_text())
    truth_scored = {"ingest_wps_rmse_deg", "ingest_wps_smoothed_over_raw",
                    "ingest_clock_error_ms_max", "segment_boundary_error_ms_p95",
                    "segment_right_count_fraction"}
    assert set(summary["not_measured"]) == truth_scored
    assert not truth_scored & set(summary) and "dmp_success_ca_pct" in summary
