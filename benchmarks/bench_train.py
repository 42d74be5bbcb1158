"""Benchmark of the `train` networks: LM wall time on the default dataset, Adam as the baseline.

Uses the pipeline's own `data/fit/` + `data/interim/meta/episodes.parquet` when they exist (run
from the repository root), else a synthetic dataset of the default protocol's size (41/15/25
positions x 5 repetitions, 20 kernels) from the tests' generator; `dataset` says which.
Also times one LM step of the Schur-complement solver against the dense ``torch.func.jacrev``
normal equations on the same networks.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd
import torch

from pipeline import nn, split
from pipeline.config import load_params
from pipeline.kinematics import JOINTS
from pipeline.tasks import SUBTASK_IDS, SUBTASKS, TASKS

ROOT = Path(__file__).resolve().parents[1]


def _inputs() -> tuple[pd.DataFrame, pd.DataFrame, str]:
    dmp_path = ROOT / "data/fit/dmp.parquet"
    ep_path = ROOT / "data/interim/meta/episodes.parquet"
    if dmp_path.is_file() and ep_path.is_file():
        return pd.read_parquet(dmp_path), pd.read_parquet(ep_path), "pipeline"
    sys.path.insert(0, str(ROOT / "tests"))
    from test_train_fixtures import make_dataset

    data = make_dataset({"drink": 41, "pour": 15, "shap": 25}, repetitions=5, n_kernels=20)
    return data["dmp"], data["episodes"], "synthetic"


def run() -> dict:
    params = load_params(ROOT / "params.yaml")
    p = params.train
    torch.set_num_threads(p.torch_threads)
    dmp_df, episodes, source = _inputs()
    positions = []
    for task_id, task in TASKS.items():
        ep = episodes[episodes["task"] == task_id]
        if len(ep):
            mean = ep.groupby("position_index")[task.context_columns()].mean().reset_index()
            positions.append(mean.assign(task=task_id))
    parts = split.split_positions(pd.concat(positions, ignore_index=True),
                                  {t: TASKS[t].context_columns() for t in TASKS},
                                  (p.split.train, p.split.val, p.split.test), p.split.anchors,
                                  params.seed, p.split.train_extremes)
    index = {(r.task, int(r.position_index)): split.PARTS.index(r.part)
             for r in parts.itertuples()}
    ep = episodes.set_index("trial_id")
    part_of_trial = {t: index[(r.task, int(r.position_index))] for t, r in ep.iterrows()}
    subtasks = [s for s in SUBTASK_IDS if s in set(dmp_df["subtask"])]
    keys = [(s, j) for s in subtasks for j in JOINTS]
    ctx = {s: SUBTASKS[s].input_columns() for s in SUBTASK_IDS}  # as the train stage
    data = nn.assemble_network_data(dmp_df, ep, part_of_trial, keys, ctx)
    scaling = nn.fit_scaling(data.x, data.y, data.sample_mask * (data.part == 0),
                             data.in_mask, data.out_mask)
    tr, va = (data.problem(scaling, i, p.goal_weight) for i in (0, 1))

    lm = nn.train_lm(tr, va, p.hidden, params.seed, p.lm.restarts, p.lm.max_iter,
                     p.lm.eps_grad, p.lm.eps_step, p.lm.mu_init, p.lm.patience, p.init_scale,
                     p.lm.weight_decay, combine=p.lm.combine)
    lm1 = nn.train_lm(tr, va, p.hidden, params.seed, 1, p.lm.max_iter, p.lm.eps_grad,
                      p.lm.eps_step, p.lm.mu_init, p.lm.patience, p.init_scale)
    adam = nn.train_adam(tr, va, p.hidden, params.seed, p.adam.lr, p.adam.max_epochs,
                         p.adam.patience, p.init_scale)

    # One LM step, Schur complement vs dense jacrev, on the first 5 networks.
    sub = tr.take(torch.arange(5))
    nets = nn.init_nets(5, sub.x.shape[2], sub.y.shape[2], p.hidden,
                        torch.Generator().manual_seed(0), p.init_scale, sub.in_mask)
    mu = torch.full((5,), 1e-2, dtype=nn.DTYPE)

    def best_of(fn, n=5):
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times)

    schur_s = best_of(lambda: nn.lm_step(nets, sub, mu))
    dense_s = best_of(lambda: nn.dense_lm_step(nets, sub, mu), n=2)
    return {
        "dataset": source,
        "networks": len(keys),
        "samples_max": int(data.x.shape[1]),
        "outputs_max": int(data.y.shape[2]),
        "lm_wall_s": lm.wall_s,
        "lm_restarts": p.lm.restarts,
        "lm_iterations": len(lm.history),
        "lm_val_mse": float(lm.val_mse.mean()),
        "lm_single_restart_wall_s": lm1.wall_s,
        "lm_single_restart_val_mse": float(lm1.val_mse.mean()),
        "adam_wall_s": adam.wall_s,
        "adam_epochs": len(adam.history),
        "adam_val_mse": float(adam.val_mse.mean()),
        "baseline": "adam",
        "ratio_lm_over_adam_wall": lm.wall_s / adam.wall_s,
        "ratio_lm_over_adam_val_mse": float(lm.val_mse.mean() / adam.val_mse.mean()),
        "lm_step_schur_s_5nets": schur_s,
        "lm_step_dense_jacrev_s_5nets": dense_s,
        "ratio_dense_over_schur_step": dense_s / schur_s,
        "target_lm_wall_s": 60.0,
        "torch_threads": p.torch_threads,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
