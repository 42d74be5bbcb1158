"""One device model: a lab that enters another link mass in `executability.exo` changes the
scoreboard's executability check, the description's device model and the C++ runtime's torque
check together (issue 27: they used to check two different robots)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.cli import load_all_params
from pipeline.export import freeze, stage
from pipeline.planner import description
from pipeline.planner.build import planner_from_params
from pipeline.planner.envelope import decode_status, rest_postures
from pipeline.planner.executability import body_from_params, executability, limits_from_params
from pipeline.planner.native import NativePlanner
from pipeline.planner.rest import rest_posture_from_params
from tests.helpers.controller import export_small_artifact
from tests.helpers.export_root import prepare_root

pytestmark = pytest.mark.xdist_group("export")

HEAVY_LINK = 3  # forearm_link: 0.4 kg assumed -> 4.0 kg entered by the lab
HEAVY_KG = 4.0


def _request_and_plan(root: Path):
    """The first chained evaluation request of subtask 1-1 and the pipeline planner's plan."""
    params = load_all_params(root / "params.yaml")
    inputs = stage.load_inputs(params.paths.under(root))
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"],
                                  params).eval()
    arms = inputs["subjects"][["upper_arm_m", "forearm_m"]].to_numpy(float)[:1]
    rest = rest_postures(rest_posture_from_params(params, inputs["demos"]), arms)
    ctx = stage.task_contexts(inputs["eval_positions"], "drink")[:1]
    ids = [list(planner.subtasks).index("1-1")]
    req = freeze.stacked_requests(freeze.chained_plans(planner, ids, ctx, arms, rest))
    with torch.no_grad():
        q, _, n_valid = planner(*req)
    return params, req, q.numpy(), int(n_valid[0])


def _heavy(params: dict) -> None:
    params["executability"]["exo"]["mass_kg"][HEAVY_LINK] = HEAVY_KG


def test_one_link_mass_changes_scoreboard_description_and_runtime(tmp_path: Path) -> None:
    probe = prepare_root(tmp_path / "probe")
    params, req, q, n = _request_and_plan(probe)
    arm = req[2].numpy()
    light = body_from_params(params)
    heavy = dataclasses.replace(light, exo=dataclasses.replace(light.exo, mass=tuple(
        HEAVY_KG if k == HEAVY_LINK else m for k, m in enumerate(light.exo.mass))))
    assert heavy.exo.mass[HEAVY_LINK] == HEAVY_KG != light.exo.mass[HEAVY_LINK]
    # The peak torques of that plan under each model: a SEA peak between them is what the
    # device model decides.
    lim = limits_from_params(params)
    peaks = {}
    for name, body in (("light", light), ("heavy", heavy)):
        ex = executability(q, np.array([n]), 1.0 / params.planner.rate_hz, req[3].numpy(),
                           arm[:, 0], arm[:, 1], lim, body)
        peaks[name] = ex.peak_torque[0]
    joint = int(np.argmax(np.abs(peaks["heavy"][:4] - peaks["light"][:4])))
    assert abs(peaks["heavy"][joint] - peaks["light"][joint]) > 0.05
    between = float((peaks["heavy"][joint] + peaks["light"][joint]) / 2)

    def sea(p: dict) -> None:
        p["executability"]["sea_peak_nm"][joint] = between

    packages = {"light": export_small_artifact(tmp_path / "light", sea),
                "heavy": export_small_artifact(tmp_path / "heavy",
                                               lambda p: (sea(p), _heavy(p)))}
    # The scoreboard's check, with each root's own params: the same split as the peaks.
    verdicts, statuses = {}, {}
    for name, package in packages.items():
        root = package.parents[1]
        p = load_all_params(root / "params.yaml")
        ex = executability(q, np.array([n]), 1.0 / p.planner.rate_hz, req[3].numpy(),
                           arm[:, 0], arm[:, 1], limits_from_params(p), body_from_params(p))
        verdicts[name] = bool(ex.within_torque[0])
        arrays = description.read_arrays(package / description.ARRAYS_FILE)
        assert arrays["device.exo_mass"][HEAVY_LINK] == (HEAVY_KG if name == "heavy" else 0.4)
        assert arrays["torque_max"][joint] == pytest.approx(between)
        manifest = json.loads((package / description.MANIFEST_FILE).read_text())
        assert manifest["arrays"]["device.exo_mass"]["shape"] == [5]
        with NativePlanner(package) as runtime:
            statuses[name] = int(runtime.plan_batch(*(t.numpy() for t in req)).status[0])
    assert verdicts == {"light": True, "heavy": False}
    assert "torque_over_limit" not in decode_status(statuses["light"]).reasons
    heavy_status = decode_status(statuses["heavy"])
    assert "torque_over_limit" in heavy_status.reasons
