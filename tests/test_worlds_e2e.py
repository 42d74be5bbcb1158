"""A two-world sweep end to end: `python -m pipeline worlds` queues real DVC experiments.

Small profile (tests/profiles/small.yaml) in a temp copy of the repository; the aggregate must
hold both worlds' headline figures, read back from `dvc exp show --json`.
"""

from __future__ import annotations

import json
import sys

import pytest
import yaml

from tests.helpers.repo import copy_repo, run, small_profile

pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("e2e-worlds")]

WORLDS = {"worlds": [
    {"name": "default", "description": "small profile as is", "set": {}},
    {"name": "other", "description": "another volunteer and rig",
     "set": {"seed": 5, "subject.upper_arm_m": 0.31, "subject.forearm_m": 0.27,
             "sim.nesm.rate_hz": 500.0, "sim.timing.drop_rate": 0.02}},
]}


def test_two_worlds_run_as_experiments_and_compare(tmp_path) -> None:
    repo = copy_repo(tmp_path / "repo", small_profile())
    (repo / "two-worlds.yaml").write_text(yaml.safe_dump(WORLDS, sort_keys=False))
    run(["git", "add", "-A"], repo)
    run(["git", "commit", "-qm", "two worlds"], repo)
    proc = run([sys.executable, "-m", "pipeline", "worlds", "--worlds", "two-worlds.yaml",
                "--jobs", "1"], repo, check=False, timeout=3000)
    assert proc.returncode in (0, 1), proc.stderr[-4000:]  # 1: some figure missed its target
    agg = json.loads((repo / "reports/worlds.json").read_text())
    assert agg["worlds"]["default"]["ran"] and agg["worlds"]["other"]["ran"]
    assert agg["all_passed"] == (proc.returncode == 0)
    ingest = agg["figures"]["ingest_trials_quarantined"]["worlds"]
    assert set(ingest) == {"default", "other"}
    md = (repo / "reports/worlds.md").read_text()
    assert "| figure | target | default | other |" in md
    # The two worlds really differ: another seed and volunteer give other figures.
    fit = agg["figures"]["fit_rmse_deg_median"]["worlds"]
    assert fit["default"]["value"] != fit["other"]["value"]

    # A commit after the sweep (HEAD moves): the worlds are still found from their baseline.
    baseline = run(["git", "rev-parse", "HEAD"], repo).stdout.strip()
    (repo / "NOTES.md").write_text("a later commit\n")
    run(["git", "add", "NOTES.md"], repo)
    run(["git", "commit", "-qm", "later"], repo)
    (repo / "reports/worlds.json").unlink()
    run([sys.executable, "-m", "pipeline", "worlds", "--worlds", "two-worlds.yaml",
         "--aggregate-only", baseline], repo, check=False)
    again = json.loads((repo / "reports/worlds.json").read_text())
    assert again["figures"] == agg["figures"]
    assert again["worlds"]["default"]["ran"] and again["worlds"]["other"]["ran"]
