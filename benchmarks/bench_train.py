"""Benchmark of the `train` networks: LM wall time on the default dataset, Adam as the baseline.

Uses the pipeline's own `data/fit/` + `data/interim/meta/episodes.parquet` when they exist (run
from the repository root), else a synthetic dataset of the default protocol's size (41/15/25
positions x 5 repetitions, 20 kernels) from the tests' generator; `dataset` says which.
The LM also runs with its sums over samples in one pass (``sample_block`` = all samples), the
baseline of the blocked sums' speed. Also times one LM step of the Schur-complement solver
against the dense ``torch.func.jacrev`` normal equations on the same networks.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd
import torch

from pipeline.cli import load_all_params
from pipeline.core.tasks import SUBTASK_IDS
from pipeline.train import networks as nn
from pipeline.train import stage as train_stage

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
    params = load_all_params(ROOT / "params.yaml")
    p = params.train
    torch.set_num_threads(p.torch_threads)
    dmp_df, episodes, source = _inputs()
    subtasks = [s for s in SUBTASK_IDS if s in set(dmp_df["subtask"])]
    _, data, _, problems = train_stage.split_and_assemble(params, dmp_df, episodes, subtasks)
    tr, va = problems[0], problems[1]

    lm = nn.train_lm(tr, va, p.hidden, params.seed, p.lm.restarts, p.lm.max_iter,
                     p.lm.eps_grad, p.lm.eps_step, p.lm.mu_init, p.lm.patience, p.init_scale,
                     p.lm.weight_decay, combine=p.lm.combine, sample_block=p.lm.sample_block)
    lm1 = nn.train_lm(tr, va, p.hidden, params.seed, 1, p.lm.max_iter, p.lm.eps_grad,
                      p.lm.eps_step, p.lm.mu_init, p.lm.patience, p.init_scale,
                      p.lm.weight_decay, sample_block=p.lm.sample_block)
    # The same LM with its sums over samples in one pass (the baseline of sample_block).
    lm_one_pass = nn.train_lm(tr, va, p.hidden, params.seed, p.lm.restarts, p.lm.max_iter,
                              p.lm.eps_grad, p.lm.eps_step, p.lm.mu_init, p.lm.patience,
                              p.init_scale, p.lm.weight_decay, combine=p.lm.combine,
                              sample_block=max(int(tr.x.shape[1]), 1))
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
        "networks": len(data.keys),
        "samples_max": int(data.x.shape[1]),
        "outputs_max": int(data.y.shape[2]),
        "lm_wall_s": lm.wall_s,
        "lm_restarts": p.lm.restarts,
        "lm_iterations": len(lm.history),
        "lm_val_mse": float(lm.val_mse.mean()),
        "lm_sample_block": p.lm.sample_block,
        "lm_one_pass_wall_s": lm_one_pass.wall_s,
        "lm_one_pass_val_mse": float(lm_one_pass.val_mse.mean()),
        "ratio_lm_blocked_over_one_pass_wall": lm.wall_s / lm_one_pass.wall_s,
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
