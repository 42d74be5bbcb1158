"""The C++ consumer on the real `pipeline.planner.runtime.Planner`, frozen by the `export` stage.

Runs the stage (with AOTInductor) on the small synthetic fit/train output of
tests/test_export_stage.py and checks the C++ trajectories against the in-process planner.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from pipeline.core.kinematics import JOINTS
from pipeline.core.tasks import TASKS
from pipeline.export import freeze
from pipeline.planner import artifact as artifact_format
from pipeline.planner import envelope
from tests.helpers.controller import args_of, run
from tests.helpers.export_root import prepare_root

pytestmark = pytest.mark.xdist_group("export")


@pytest.fixture(scope="module")
def artifact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = prepare_root(tmp_path_factory.mktemp("export-aoti"), aoti=True, rate_hz=100.0)
    params = yaml.safe_load((root / "params.yaml").read_text())
    params["rerun"]["enabled"] = False  # recorded and verified in test_export_stage.py
    params["export"]["parity_chunk"] = 1024
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    proc = subprocess.run([sys.executable, "-m", "pipeline", "export", "--params",
                           str(root / "params.yaml")],
                          cwd=root, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return root


def test_cpp_reproduces_the_pipeline_planner(binary: Path, artifact: Path) -> None:
    from pipeline.cli import load_all_params
    from pipeline.export import stage
    from pipeline.planner.runtime import planner_from_params, rest_posture_from_params

    params = load_all_params(artifact / "params.yaml")
    inputs = stage.load_inputs(params.paths.under(artifact))
    # The planner as export builds it (settle tail, time scale, float64 maps).
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"], params)
    tol_q = params.export.parity_tolerance_rad
    tol_qd = params.export.parity_velocity_tolerance_rad_s
    arms = np.array([[0.30, 0.375], [0.36, 0.31]])
    rest = envelope.rest_postures(rest_posture_from_params(params, inputs["demos"]), arms)
    frozen = artifact_format.load_planner(artifact / "data/planner")
    package = artifact / "data/planner"
    checked = 0
    for task_id, task in TASKS.items():
        ctx = stage.task_contexts(inputs["train_positions"], task_id)[:2]
        ids = [frozen.subtasks.index(s.id) for s in task.subtasks]
        req = freeze.chained_requests(planner, ids, ctx, arms, rest)
        with torch.no_grad():
            q, qd, n_valid = planner(*req)
        for r in range(0, len(req[0]), 3):
            row = tuple(t[r:r + 1] for t in req)
            out = run(binary, package, args_of(row, by_index=True))
            assert out.returncode == 0, out.stderr
            table = pd.read_csv(io.StringIO(out.stdout))
            n = int(n_valid[r])
            assert len(table) == n
            np.testing.assert_allclose(table[list(JOINTS)].to_numpy(), q[r, :n].numpy(),
                                       atol=tol_q, rtol=0)
            # the artifact (export.maps_dtype maps) vs this float64 planner: the stated parity
            np.testing.assert_allclose(table[[f"{j}_vel" for j in JOINTS]].to_numpy(),
                                       qd[r, :n].numpy(), atol=tol_qd, rtol=0)
            checked += 1
    assert checked >= 9


def test_cpp_refuses_outside_the_trained_arm_range(binary: Path, artifact: Path) -> None:
    frozen = artifact_format.load_planner(artifact / "data/planner")
    env = frozen.manifest["envelope"]
    centre = (np.array(env["context_low"][0]) + np.array(env["context_high"][0])) / 2
    centre[3:] = 0.0  # drink: one object, the rest is padding
    q0 = (np.array(env["start_low"][0]) + np.array(env["start_high"][0])) / 2
    row = (torch.tensor([0]), torch.tensor(centre).reshape(1, 6),
           torch.tensor([[0.45, 0.30]], dtype=torch.float64), torch.tensor(q0).reshape(1, 5),
           torch.zeros(1, 5, dtype=torch.float64))
    out = run(binary, artifact / "data/planner", args_of(row))
    assert out.returncode == 3 and "arm_length_out_of_range" in out.stderr


def test_aoti_package_allocates_only_its_outputs(artifact: Path) -> None:
    """The real planner compiles with stack-allocated intermediates: a matmul (an extern
    kernel) slipping into `Planner.forward` turns that off and doubles the cycle time."""
    report = json.loads((artifact / "reports/export.json").read_text())
    package = artifact / "data/planner" / artifact_format.AOTI_FILE
    assert freeze.aoti_heap_buffers(package) == report["aoti_heap_buffers_per_call"]
    assert report["aoti_heap_buffers_per_call"] <= 4  # q, qd, n_valid, status
