"""Stage `train`: networks per (subtask, joint) by Levenberg–Marquardt (paper 2.3.2.2–2.3.2.3).

Reads  data/fit/basis.parquet, data/fit/dmp.parquet, data/interim/meta/episodes.parquet,
       <paths.recordings>/scene/{scene.json, eval_positions.parquet, gca_subjects.parquet}
Writes data/models/networks.pt, data/models/split.parquet, reports/train.json,
       reports/train_live/ (dvclive), reports/train_curves/{lm,adam}.csv, reports/rerun/train.rrd
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.core.atomic import atomic_dir
from pipeline.core.kinematics import JOINTS
from pipeline.core.logs import progress
from pipeline.core.params import stage_sections
from pipeline.core.schema import read_json_object, read_parquet_table
from pipeline.core.stage_cli import start_stage
from pipeline.core.tasks import OBJECT_COLUMNS, SUBTASK_IDS, SUBTASKS, TASKS
from pipeline.planner.build import (
    NETWORKS_FORMAT,
    REST_KEY,
    TIME_SCALE_KEY,
    planner_from_params,
    planner_input_slots,
)
from pipeline.planner.params import SECTIONS as PLANNER_SECTIONS
from pipeline.planner.rest import rest_posture_from_params
from pipeline.train import networks, split
from pipeline.train.adaptation_scores import adaptation_errors, rest_errors
from pipeline.train.errors import TrainInputError
from pipeline.train.params import SECTIONS
from pipeline.train.recording import record
from pipeline.train.reference import gp_goal_predictions
from pipeline.train.scores import adaptation_report, trajectory_errors
from pipeline.train.time_scale import (
    calibrate_time_scale,
    interior_positions,
    training_positions,
)

STAGE = "train"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "limits", "train", "planner", "executability", "rerun", "paths")
# Input tables by file name (their folders come from params `paths`).
BASIS = "basis.parquet"
DMP = "dmp.parquet"
EPISODES = "episodes.parquet"
# Normalised-time samples of the trajectory comparison (predicted vs demonstrated DMP).
TRAJ_SAMPLES = 201
# The Done-when thresholds, reported beside the figures in train.json `targets`.
GOAL_MEDIAN_DEG, GOAL_P95_DEG, TRAJECTORY_MEDIAN_DEG, ADAPTATION_MAX_MM = 0.5, 1.5, 1.0, 10.0

log = logging.getLogger(f"pipeline.{STAGE}")


REQUIRED = {
    BASIS: [
        "subtask",
        "joint",
        "n_kernels",
        "centres",
        "widths",
        "alpha_x",
        "alpha_q",
        "beta_q",
        "tau",
        "mode",
        "amplitude",
    ],
    DMP: [
        "trial_id",
        "task",
        "position_index",
        "subtask",
        "joint",
        "q0",
        "g",
        "mode",
        "scale",
        "weights",
    ],
    EPISODES: ["trial_id", "task", "position_index"],
}


def read_table(path: Path, extra: list[str] | None = None) -> pd.DataFrame:
    return read_parquet_table(
        path, REQUIRED.get(path.name, []) + (extra or []), TrainInputError, allow_empty=False
    )


def read_scene(scene_dir: Path) -> dict[str, Any]:
    return read_json_object(scene_dir / "scene.json", TrainInputError)


def context_columns() -> dict[str, list[str]]:
    """Network inputs per subtask: its `Subtask.inputs` objects' positions."""
    return {s: SUBTASKS[s].input_columns() for s in SUBTASK_IDS}


def _stats_deg(values: np.ndarray) -> dict[str, float]:
    v = np.rad2deg(np.abs(np.asarray(values, float)))
    return (
        {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
        if v.size
        else {}
    )


def _stats_mm(values: np.ndarray) -> dict[str, float]:
    v = np.asarray(values, float) * 1000.0
    return {
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "share_below_10mm": float(np.mean(v < 10.0)),
    }


# --------------------------------------------------------------------------- stage


def networks_payload(
    data: networks.NetworkData, nets: networks.Nets, scaling: networks.Scaling, hidden: int,
    meta: dict[str, Any],
) -> dict[str, Any]:
    """The plain dict of `networks.pt` (contracts.md "data/models/"), stacked over joints."""
    out: dict[str, Any] = {
        "format": NETWORKS_FORMAT,
        "joints": list(JOINTS),
        "hidden": hidden,
        "output_layout": "[Q (goal angle, rad), w_1 .. w_N]",
        **meta,
        "subtasks": {},
    }
    key_index = {key: k for k, key in enumerate(data.keys)}
    for subtask in dict.fromkeys(k[0] for k in data.keys):
        ks = [key_index[(subtask, j)] for j in JOINTS]
        n_in = data.n_in[ks[0]]
        n_out = max(data.n_out[k] for k in ks)
        out["subtasks"][subtask] = {
            "task": SUBTASKS[subtask].task,
            "context_columns": SUBTASKS[subtask].input_columns(),
            "n_kernels": [data.n_out[k] - 1 for k in ks],
            "W1": nets.W1[ks][:, :, :n_in].clone(),
            "b1": nets.b1[ks].clone(),
            "W2": nets.W2[ks][:, :n_out].clone(),
            "b2": nets.b2[ks][:, :n_out].clone(),
            "x_mean": scaling.x_mean[ks[0], :n_in].clone(),
            "x_std": scaling.x_std[ks[0], :n_in].clone(),
            "y_mean": scaling.y_mean[ks][:, :n_out].clone(),
            "y_std": scaling.y_std[ks][:, :n_out].clone(),
        }
    return out


def split_and_assemble(params, dmp_df: pd.DataFrame, episodes: pd.DataFrame, subtasks: list[str]):
    """The grouped split and the networks' data: (split_df, NetworkData, Scaling, [train, val,
    test] Problems). `episodes` has a trial_id column and every subtask's context columns."""
    p = params.train
    ctx_cols = context_columns()
    needed = sorted({c for s in subtasks for c in ctx_cols[s]})
    missing = [c for c in needed if c not in episodes.columns]
    if missing:
        raise TrainInputError(f"meta/{EPISODES}: missing context columns {missing}")
    episodes = episodes.set_index("trial_id")

    # Split: one row per (task, position), the mean measured object positions of its trials.
    positions = []
    for task_id, task in TASKS.items():
        ep = episodes[episodes["task"] == task_id]
        if ep.empty:
            continue
        mean = ep.groupby("position_index")[task.context_columns()].mean().reset_index()
        positions.append(mean.assign(task=task_id))
    positions_df = pd.concat(positions, ignore_index=True)
    split_df = split.split_positions(
        positions_df,
        {t: TASKS[t].context_columns() for t in TASKS},
        (p.split.train, p.split.val, p.split.test),
        p.split.anchors,
        params.seed,
        p.split.train_extremes,
    )
    part_index = {name: i for i, name in enumerate(split.PARTS)}
    lookup = {(r.task, int(r.position_index)): part_index[r.part] for r in split_df.itertuples()}
    part_of_trial = {
        t: lookup[(r.task, int(r.position_index))]
        for t, r in episodes.iterrows()
        if (r.task, int(r.position_index)) in lookup
    }

    keys = [(s, j) for s in subtasks for j in JOINTS]
    data = networks.assemble_network_data(dmp_df, episodes, part_of_trial, keys, ctx_cols)
    train_mask = data.sample_mask * (data.part == 0).to(networks.DTYPE)
    scaling = networks.fit_scaling(data.x, data.y, train_mask, data.in_mask, data.out_mask)
    problems = [data.problem(scaling, i, p.goal_weight) for i in range(3)]
    return split_df, data, scaling, problems


def _train_lm(problems: list[networks.Problem], p, seed: int, restarts: int, combine: str
              ) -> networks.TrainResult:
    """`networks.train_lm` on the train and validation problems with ``train``'s settings."""
    lm = p.lm
    return networks.train_lm(
        problems[0], problems[1], p.hidden, seed, restarts=restarts, max_iter=lm.max_iter,
        eps_grad=lm.eps_grad, eps_step=lm.eps_step, mu_init=lm.mu_init, patience=lm.patience,
        init_scale=p.init_scale, weight_decay=lm.weight_decay, combine=combine,
        sample_block=lm.sample_block, regularisation=lm.regularisation,
        bayes_tolerance=lm.bayes_tolerance)


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, {**SECTIONS, **PLANNER_SECTIONS}))
    paths = params.paths
    p = params.train
    torch.set_num_threads(p.torch_threads)
    torch.use_deterministic_algorithms(True)
    t_start = time.perf_counter()

    scene_dir, models = paths["recordings"] / "scene", paths["models"]
    basis_df = read_table(paths["fit"] / BASIS)
    dmp_df = read_table(paths["fit"] / DMP)
    episodes = read_table(paths["interim"] / "meta" / EPISODES)
    scene = read_scene(scene_dir)
    eval_positions = read_table(scene_dir / "eval_positions.parquet", ["task", "position_index"])
    subjects = read_table(scene_dir / "gca_subjects.parquet", ["upper_arm_m", "forearm_m"])

    subtasks = [s for s in SUBTASK_IDS if s in set(dmp_df["subtask"])]
    split_df, data, scaling, problems = split_and_assemble(params, dmp_df, episodes, subtasks)
    keys = data.keys
    log.info(
        "%d networks (%d subtasks x %d joints), %d samples max, %d inputs max, %d outputs max",
        len(keys),
        len(subtasks),
        len(JOINTS),
        data.x.shape[1],
        data.x.shape[2],
        data.y.shape[2],
    )

    lm = _train_lm(problems, p, params.seed, restarts=p.lm.restarts, combine=p.lm.combine)
    log.info(
        "LM: %.2f s, mean val MSE %.3g (%d restarts, %s)",
        lm.wall_s,
        float(lm.val_mse.mean()),
        p.lm.restarts,
        p.lm.combine,
    )
    lm_single = _train_lm(problems, p, params.seed, restarts=1, combine="best")
    adam = networks.train_adam(
        problems[0],
        problems[1],
        p.hidden,
        params.seed,
        p.adam.lr,
        p.adam.max_epochs,
        p.adam.patience,
        p.init_scale,
    )
    log.info("Adam: %.2f s, mean val MSE %.3g", adam.wall_s, float(adam.val_mse.mean()))

    with torch.no_grad():
        pred = scaling.y_inverse(networks.forward(lm.nets, problems[0].x))
    test_mask = problems[2].sample_mask
    goal_err = networks.goal_errors(data, pred, 2)
    w_mask = data.out_mask.clone()
    w_mask[:, 0] = 0
    r2 = networks.r_squared(pred, data.y, test_mask, w_mask)
    traj = trajectory_errors(data, pred, basis_df, 2, TRAJ_SAMPLES)

    # hidden: the restarts' average is one network of restarts x hidden units
    rest_q = rest_posture_from_params(params, dmp_df)
    payload = networks_payload(
        data,
        lm.nets,
        scaling,
        int(lm.nets.W1.shape[1]),
        {"seed": params.seed, REST_KEY: [float(v) for v in rest_q]},
    )
    planner = planner_from_params(basis_df, payload, scene, params)
    time_scale_figures: dict[str, Any] = {}
    ts = params.planner.time_scale
    if ts.enabled:
        # Calibrated on the training positions and positions inside their hull × the GCA-sim
        # arms, never the evaluation positions the scoreboard uses (pipeline.train.time_scale).
        calibration = training_positions(episodes, split_df, OBJECT_COLUMNS)
        calibration = pd.concat([calibration, interior_positions(
            calibration, OBJECT_COLUMNS, ts.interior_per_task, params.seed)], ignore_index=True)
        qdd_max = params.executability.acceleration_deg_s2
        scale, time_scale_figures = calibrate_time_scale(
            planner, calibration, subjects[["upper_arm_m", "forearm_m"]].to_numpy(float),
            rest_q, params.limits.velocity_deg_s.as_array_rad(),
            None if qdd_max is None else np.deg2rad(np.asarray(qdd_max, float)),
            ts.margin, ts.max_scale)
        payload[TIME_SCALE_KEY] = scale
        planner = planner_from_params(basis_df, payload, scene, params)
        log.info("time scale per subtask (speed, acceleration / limit of the unscaled plans): %s",
                 {k: f"{v['scale']:.3f} ({v['speed_ratio']:.2f}, {v['acceleration_ratio']:.2f})"
                  for k, v in time_scale_figures.items()})
    with atomic_dir(models) as out:  # whole or not at all (pipeline.core.atomic)
        split_df.to_parquet(out / "split.parquet", index=False)
        torch.save(payload, out / "networks.pt")

    limits = params.limits.mechanical_deg.as_array_rad()
    # Parity: the planner's stacked networks vs the trained batch on the test samples.
    parity = 0.0
    for k, (subtask, joint) in enumerate(progress(keys, "parity", total=len(keys))):
        sel = test_mask[k] > 0
        if not sel.any():
            continue
        ctx = torch.zeros(int(sel.sum()), 6, dtype=networks.DTYPE)  # the task's context vector
        slots = planner_input_slots(subtask)
        ctx[:, slots] = data.x[k, sel, : len(slots)]
        idx = torch.full((len(ctx),), planner.subtasks.index(subtask), dtype=torch.long)
        with torch.no_grad():
            goals, _ = planner.networks(idx, ctx)
        parity = max(parity, float((goals[:, JOINTS.index(joint)] - pred[k, sel, 0]).abs().max()))
    adapt = adaptation_errors(
        planner, eval_positions, subjects, params.planner.adaptation.loops, limits
    )
    rest = rest_errors(planner, eval_positions, subjects)

    metrics = build_report(
        p,
        Training(keys=keys, data=data, problems=problems, split=split_df, lm=lm,
                 lm_single=lm_single, adam=adam),
        Scores(goal_errors=goal_err, weight_r2=r2, trajectory=traj, adaptation=adapt, rest=rest,
               parity_rad=parity),
        params.planner.adaptation,
    )
    metrics["time_scale"] = time_scale_figures
    if p.reference_gp.enabled:
        metrics["goal_reference"] = goal_reference(data, pred, p.reference_gp, params.seed)
        gp = metrics["goal_reference"]["gaussian_process"]["test"]
        metrics["summary"]["goal_gp_error_vs_position_mean_deg_median"] = gp["median_deg"]
        metrics["summary"]["goal_gp_error_vs_position_mean_deg_p95"] = gp["p95_deg"]
        log.info("goal error / floor on test, median and p95: networks %.2f / %.2f, "
                 "GP reference %.2f / %.2f",
                 metrics["goal_reference"]["networks"]["test"]["ratio_median"],
                 metrics["goal_reference"]["networks"]["test"]["ratio_p95"],
                 gp["ratio_median"], gp["ratio_p95"])
    metrics["wall_s"] = time.perf_counter() - t_start
    report = paths["reports"] / f"{STAGE}.json"
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    write_live(lm, adam, metrics, paths["reports"])

    if params.rerun.enabled:
        record(params, lm, adam, data, pred, basis_df, p.rerun_test_trials,
               paths["reports"] / "rerun")
    s = metrics["summary"]
    log.info(
        "test goal error median %.3f deg, p95 %.3f deg; trajectory RMSE median %.3f deg; "
        "adaptation (%s, %d loops) max %.2f mm; %d of %d reach cases unreachable "
        "(%d false refusals)",
        s["goal_error_deg_median"],
        s["goal_error_deg_p95"],
        s["trajectory_rmse_deg_median"],
        params.planner.adaptation.mode,
        params.planner.adaptation.loops,
        s["adaptation_error_mm_max"],
        s["adaptation_unreachable"],
        s["adaptation_cases"],
        s["adaptation_false_refusals"],
    )
    return 0


def goal_reference(data: networks.NetworkData, pred: torch.Tensor, settings, seed: int
                   ) -> dict[str, Any]:
    """The networks' goal error against the position mean beside a Gaussian-process reference
    learner's (`pipeline.train.reference`) on the same split, scored by the same code, on the
    validation and test parts: each figure, its floor and their ratio."""
    t0 = time.perf_counter()
    train_mask = (data.sample_mask * (data.part == 0).to(networks.DTYPE)).numpy()
    gp_goal = gp_goal_predictions(data.x.numpy(), data.y[..., 0].numpy(), train_mask,
                                  data.in_mask.numpy(), data.position.numpy(),
                                  settings.optimizer_restarts, seed)
    gp_pred = torch.zeros_like(data.y)
    gp_pred[..., 0] = torch.as_tensor(gp_goal)
    out: dict[str, Any] = {}
    for name, prediction in (("networks", pred), ("gaussian_process", gp_pred)):
        out[name] = {part: networks.goal_error_vs_floor(networks.goal_errors(data, prediction, i))
                     for i, part in ((1, "val"), (2, "test"))}
    out["gaussian_process"]["kernel"] = "constant x anisotropic RBF + white noise, ML-II"
    out["gaussian_process"]["wall_s"] = time.perf_counter() - t0
    return out


@dataclass(frozen=True)
class Training:
    """What the trainers produced, with the data and the split they trained on."""

    keys: list[tuple[str, str]]  # (subtask, joint) per network
    data: networks.NetworkData
    problems: list[networks.Problem]  # train, val, test
    split: pd.DataFrame
    lm: networks.TrainResult
    lm_single: networks.TrainResult  # one restart: the paper's single network
    adam: networks.TrainResult


@dataclass(frozen=True)
class Scores:
    """The trained networks and planner scored on the held-out parts."""

    goal_errors: Any  # `networks.goal_errors` on the test part
    weight_r2: torch.Tensor  # (K,)
    trajectory: Any  # `scores.trajectory_errors`
    adaptation: pd.DataFrame  # `adaptation_scores.adaptation_errors`
    rest: pd.DataFrame  # `adaptation_scores.rest_errors`
    parity_rad: float  # planner vs trained batch


def build_report(p, run: Training, scores: Scores, adaptation_params) -> dict[str, Any]:
    """``reports/train.json`` from the training run and its scores."""
    keys, lm, lm_single, adam = run.keys, run.lm, run.lm_single, run.adam
    problems, split_df = run.problems, run.split
    goal_err, r2, traj = scores.goal_errors, scores.weight_r2, scores.trajectory
    adapt, rest, parity = scores.adaptation, scores.rest, scores.parity_rad
    per_net = {}
    losses = [networks.mse(lm.nets, pb) for pb in problems]
    for k, (subtask, joint) in enumerate(keys):
        per_net[f"{subtask}/{joint}"] = {
            "train_mse": float(losses[0][k]),
            "val_mse": float(losses[1][k]),
            "test_mse": float(losses[2][k]),
            "weight_r2_test": float(r2[k]),
            "iterations": int(lm.iterations[k]),
            "stop": lm.stop_reason[k],
        }
        if lm.gamma is not None:  # regularisation: bayesian (absent otherwise: report unchanged)
            per_net[f"{subtask}/{joint}"]["bayesian"] = {
                "effective_parameters": float(lm.gamma[k]), "parameters": float(lm.n_params[k]),
                "beta": float(lm.beta[k]),
                **{f"alpha_{g}": float(a) for g, a in zip(networks.BAYES_GROUPS, lm.alpha[k],
                                                          strict=True)}}
    goal_all = goal_err["error"].to_numpy()
    goal_stats = {}
    for col in ("error", "error_vs_position_mean", "repetition_floor", "noise_floor"):
        v = goal_err[col].dropna()
        goal_stats[col] = {
            "all": _stats_deg(v.to_numpy()),
            "per_subtask": {
                k: _stats_deg(g.to_numpy()) for k, g in v.groupby(goal_err.loc[v.index, "subtask"])
            },
            "per_joint": {
                k: _stats_deg(g.to_numpy()) for k, g in v.groupby(goal_err.loc[v.index, "joint"])
            },
        }
    adaptation, adapt_summary = adaptation_report(
        adapt,
        rest,
        adaptation_params.loops,
        adaptation_params.mode,
        adaptation_params.reach_tolerance_m,
    )
    traj_deg = np.rad2deg(traj["rmse_rad"].to_numpy()) if len(traj) else np.zeros(1)
    counts = split_df.groupby(["task", "part"]).size()
    se = goal_err["mean_standard_error"].to_numpy()
    mean_floor = [float(np.rad2deg(networks.half_normal_quantile(se, q))) for q in (0.5, 0.95)]
    summary = {
        "goal_error_deg_median": _stats_deg(goal_all)["median"],
        "goal_error_deg_p95": _stats_deg(goal_all)["p95"],
        "goal_error_vs_position_mean_deg_median": goal_stats["error_vs_position_mean"]["all"][
            "median"
        ],
        "goal_error_vs_position_mean_deg_p95": goal_stats["error_vs_position_mean"]["all"]["p95"],
        "goal_repetition_floor_deg_median": goal_stats["repetition_floor"]["all"]["median"],
        "goal_repetition_floor_deg_p95": goal_stats["repetition_floor"]["all"]["p95"],
        "goal_noise_floor_deg_median": goal_stats["noise_floor"]["all"]["median"],
        "goal_noise_floor_deg_p95": goal_stats["noise_floor"]["all"]["p95"],
        "goal_vs_position_mean_floor_deg_median": mean_floor[0],
        "goal_vs_position_mean_floor_deg_p95": mean_floor[1],
        "trajectory_rmse_deg_median": float(np.median(traj_deg)),
        "trajectory_rmse_deg_p95": float(np.percentile(traj_deg, 95)),
        "weight_r2_test_median": float(torch.median(r2)),
        "weight_r2_test_min": float(r2.min()),
        "lm_val_mse": float(lm.val_mse.mean()),
        "lm_single_val_mse": float(lm_single.val_mse.mean()),
        "adam_val_mse": float(adam.val_mse.mean()),
        "lm_wall_s": lm.wall_s,
        "lm_single_wall_s": lm_single.wall_s,
        "adam_wall_s": adam.wall_s,
        **adapt_summary,
        "planner_parity_rad": parity,
    }
    lm_beats_adam = bool(
        summary["lm_val_mse"] < summary["adam_val_mse"] and lm.wall_s < adam.wall_s
    )
    vs_mean = goal_stats["error_vs_position_mean"]["all"]
    bayes: dict[str, Any] = {}
    if lm.gamma is not None:  # regularisation: bayesian (absent otherwise: report unchanged)
        subtask_of = np.array([key[0] for key in keys])
        bayes = {"regularisation": p.lm.regularisation,
                 "effective_parameters_mean_per_subtask": {
                     s: float(lm.gamma[torch.as_tensor(subtask_of == s)].mean())
                     for s in dict.fromkeys(subtask_of.tolist())}}

    def at_most(value: float, target: float, strict: bool = False) -> dict[str, Any]:
        return {
            "target": target,
            "value": value,
            "met": bool(value < target if strict else value <= target),
        }

    targets = {
        # The goal target is read against the position mean of the test demonstrations: against
        # single demonstrations no predictor gets below the repetition scatter (noise floor).
        "goal_error_reference": "position mean of the test demonstrations",
        "goal_error_median_deg": at_most(vs_mean["median"], GOAL_MEDIAN_DEG),
        "goal_error_p95_deg": at_most(vs_mean["p95"], GOAL_P95_DEG),
        "trajectory_rmse_median_deg": at_most(
            summary["trajectory_rmse_deg_median"], TRAJECTORY_MEDIAN_DEG
        ),
        "adaptation_error_max_mm": at_most(
            summary["adaptation_error_mm_max"], ADAPTATION_MAX_MM, strict=True
        ),
        "lm_lower_val_loss_in_less_time_than_adam": lm_beats_adam,
    }
    return {
        "summary": summary,
        "targets": targets,
        "goal_error_deg_test": goal_stats["error"],
        "goal_error_vs_position_mean_deg_test": goal_stats["error_vs_position_mean"],
        "goal_repetition_floor_deg_test": goal_stats["repetition_floor"],
        "goal_noise_floor_deg_test": goal_stats["noise_floor"],
        "trajectory_rmse_deg_test": {
            "median": summary["trajectory_rmse_deg_median"],
            "p95": summary["trajectory_rmse_deg_p95"],
            "n": len(traj),
            "compared_with": "the demonstration's fitted DMP rollout",
        },
        "networks": per_net,
        "lm_vs_adam": {
            "lm": {
                "val_mse": summary["lm_val_mse"],
                "wall_s": lm.wall_s,
                "restarts": p.lm.restarts,
                "combine": p.lm.combine,
                "iterations": len(lm.history),
                **bayes,
            },
            "lm_single_restart": {
                "val_mse": summary["lm_single_val_mse"],
                "wall_s": lm_single.wall_s,
                "iterations": len(lm_single.history),
            },
            "adam": {
                "val_mse": summary["adam_val_mse"],
                "wall_s": adam.wall_s,
                "epochs": len(adam.history),
            },
        },
        "adaptation": adaptation,
        "split": {f"{t}/{part}": int(n) for (t, part), n in counts.items()},
    }


def write_live(
    lm: networks.TrainResult, adam: networks.TrainResult, metrics: dict[str, Any], reports: Path
) -> None:
    """dvclive curves (x = iteration) and `reports/train_curves/<optimizer>.csv` (with the
    elapsed wall time, for a loss-vs-time plot of LM against Adam)."""
    from dvclive import Live

    curves_dir = reports / "train_curves"
    curves_dir.mkdir(parents=True, exist_ok=True)
    for name, res in (("lm", lm), ("adam", adam)):
        pd.DataFrame(
            res.history, columns=["iteration", "elapsed_s", "train_mse", "val_mse"]
        ).to_csv(curves_dir / f"{name}.csv", index=False)

    with Live(str(reports / "train_live"), dvcyaml=False, save_dvc_exp=False) as live:
        for name, res in (("lm", lm), ("adam", adam)):
            for it, elapsed, train_mse, val_mse in res.history:
                live.step = int(it)
                live.log_metric(f"{name}/train_mse", train_mse)
                live.log_metric(f"{name}/val_mse", val_mse)
                live.log_metric(f"{name}/elapsed_s", elapsed)
        live.step = max(len(lm.history), len(adam.history))
        for key, value in metrics["summary"].items():
            if isinstance(value, float) and math.isfinite(value):
                live.summary[key] = value
