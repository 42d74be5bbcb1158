"""Every pose the motor model needs, checked before simulate writes anything (issue 31).

The world of the issue: a 0.29/0.27 m volunteer on the default workspace. At one pour position
near the far edge some repetitions put the pour point (2-2) where no swivel angle keeps the arm
inside the ranges; simulate used to stop there, 268 trials into the run, naming no key.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pipeline.core.errors import ParamsError
from pipeline.core.params import load_params, stage_sections
from pipeline.simulate import preflight
from pipeline.simulate import scene as sc
from pipeline.simulate import stage as simulate
from pipeline.simulate.params import SECTIONS
from tests.helpers.repo import ROOT

# Seed 3: the far pour position p14 fails at 2-2 in 4 of its 5 repetitions; pour only and one
# GCA arm keep the test to seconds (the feasibility sweep runs per arm).
SMALL = {"seed": 3, "subject": {"upper_arm_m": 0.29, "forearm_m": 0.27},
         "protocol": {"tasks": ["pour"], "gca": {"arm_min_m": 0.30, "arm_max_m": 0.30,
                                                 "step_m": 0.02}},
         "sim": {"n_jobs": 1}}


def _params(tmp: Path, feasible: bool):
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    for section, values in SMALL.items():
        if isinstance(values, dict):
            raw[section].update(values)
        else:
            raw[section] = values
    raw["protocol"]["workspace"]["orientation_feasible"] = feasible
    raw["rerun"]["enabled"] = False
    raw["paths"].update({"sim": str(tmp / "sim"), "recordings": str(tmp / "sim"),
                         "reports": str(tmp / "reports")})
    path = tmp / "params.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path, load_params(path, stage_sections(simulate.PARAMS, SECTIONS))


def test_positions_kept_are_those_every_pose_allows(tmp_path: Path) -> None:
    _, params = _params(tmp_path, feasible=True)
    train = sc.train_positions(params.protocol, params.seed, simulate.workspace_feasibility(params))
    pour = train[train["task"] == "pour"]

    def specs(positions):
        return simulate.trial_specs(params, positions)[0]

    failures = preflight.plan_failures(params, specs(train))
    assert {f.pose for f in failures} == {"2-2 pour_point"}  # what used to stop simulate
    kept, dropped = preflight.feasible_positions(params, train, specs)
    assert len(dropped["pour"]) == 1 and set(dropped["pour"][0]["failed"].values()) == {
        "2-2 pour_point"}
    assert (kept["task"] == "pour").sum() == len(pour) - 1
    assert preflight.plan_failures(params, specs(kept)) == []  # every trial left can be made


def test_with_orientation_feasible_off_simulate_refuses_before_writing_naming_the_keys(
        tmp_path: Path) -> None:
    path, _ = _params(tmp_path, feasible=False)
    with pytest.raises(ParamsError) as info:
        simulate.main(["--params", str(path)])
    message = str(info.value)
    for key in ("protocol.workspace.distance_m = {lo: 0.43, hi: 0.53}",
                "protocol.workspace.azimuth_deg = {lo: -18, hi: 18}",
                "protocol.pour.offset_m = [-0.02, -0.07, 0.16]",
                "subject.upper_arm_m = 0.29", "subject.forearm_m = 0.27",
                "protocol.workspace.orientation_feasible is off"):
        assert key in message, key
    assert "pour_point" in message and "Nothing was simulated" in message
    assert not (tmp_path / "sim").exists()
    assert not list(tmp_path.glob(".sim*"))  # not even the stage's temporary sibling
