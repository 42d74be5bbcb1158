"""A small synthetic fit/train output in a temp root, ready for the export stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import yaml

from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.planner.build import NETWORKS_FORMAT
from tests.helpers.train_data import make_dataset, write_dataset


def fake_networks(data: dict, hidden: int = 4, seed: int = 0) -> dict:
    """A `networks.pt` payload whose outputs stay near the demonstrations' mean goal/weights."""
    gen = torch.Generator().manual_seed(seed)
    dmp_df, positions = data["dmp"], data["train_positions"]
    out = {"format": NETWORKS_FORMAT, "joints": ["sAA", "sFE", "sIE", "eFE", "wPS"],
           "hidden": hidden, "subtasks": {}}
    for sid, st in SUBTASKS.items():
        task = TASKS[st.task]
        ctx = positions[positions.task == st.task][task.context_columns()].to_numpy(float)
        rows = dmp_df[dmp_df.subtask == sid]
        n_k = len(rows.iloc[0]["weights"])
        y_mean = torch.zeros(5, n_k + 1, dtype=torch.float64)
        for j, joint in enumerate(out["joints"]):
            jr = rows[rows.joint == joint]
            y_mean[j, 0] = float(jr["g"].mean())
            y_mean[j, 1:] = torch.as_tensor(np.mean(np.stack(jr["weights"].to_list()), 0))
        n_in = task.context_size
        out["subtasks"][sid] = {
            "task": st.task, "context_columns": task.context_columns(), "n_kernels": [n_k] * 5,
            "W1": torch.randn(5, hidden, n_in, generator=gen, dtype=torch.float64),
            "b1": torch.zeros(5, hidden, dtype=torch.float64),
            "W2": 0.01 * torch.randn(5, n_k + 1, hidden, generator=gen, dtype=torch.float64),
            "b2": torch.zeros(5, n_k + 1, dtype=torch.float64),
            "x_mean": torch.as_tensor(ctx.mean(0)), "x_std": torch.as_tensor(ctx.std(0) + 1e-3),
            "y_mean": y_mean, "y_std": torch.ones(5, n_k + 1, dtype=torch.float64),
        }
    return out


DATASET = {"drink": 24, "pour": 16, "shap": 24}


def prepare_root(root: Path, rate_hz: float = 100.0) -> Path:
    """Synthetic fit/train outputs and params in `root`, ready for the stage."""
    data = make_dataset(DATASET, repetitions=1)
    write_dataset(root, data)
    (root / "data/models").mkdir(parents=True, exist_ok=True)
    torch.save(fake_networks(data), root / "data/models/networks.pt")
    params = yaml.safe_load((root / "params.yaml").read_text())
    params["planner"]["rate_hz"] = rate_hz
    params["export"]["workspace_margin_m"] = 0.05
    params["export"]["replan_plans_per_batch"] = 1  # 100 Hz: a 20 ms replan is every 2nd sample
    # The synthetic goals and weights are not a human's: widen the limits so that plans are
    # accepted here (the refusals are unit-tested in test_export.py / test_controller.py).
    limits = params["limits"]
    limits["mechanical_deg"] = {j: [-200.0, 200.0] for j in limits["mechanical_deg"]}
    limits["velocity_deg_s"] = {j: 5000.0 for j in limits["velocity_deg_s"]}
    ex = params["executability"]  # the device model the envelope checks
    ex["acceleration_deg_s2"] = [1.0e6] * 5
    ex["sea_peak_nm"] = [1.0e6] * 4
    ex["wps_peak_nm"] = None
    ex["end_speed_rad_s"] = 1.0
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    (root / "reports").mkdir(exist_ok=True)
    (root / "reports/evaluation.json").write_text(json.dumps({"success_pct": 97.5}))
    return root
