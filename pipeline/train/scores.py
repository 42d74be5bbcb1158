"""Scores of the trained networks that need the DMP rollout (the train stage's report)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch

from pipeline.core.kinematics import JOINTS
from pipeline.planner.build import rollout_maps_for
from pipeline.train.networks import NetworkData


def trajectory_errors(data: NetworkData, pred: torch.Tensor, basis_df: pd.DataFrame,
                      part: int, n_samples: int = 201) -> pd.DataFrame:
    """RMSE per (trial, subtask) over joints and normalised time of the DMP rollout from the
    predicted (Q, w) vs the rollout of the demonstration's fitted (g, w), same q0 [rad].

    `data` / `pred` (K, S, O) are the raw targets and network outputs of `pipeline.train.networks`;
    `part` selects the samples (2 = test); the grid has `n_samples` points in s ∈ [0, 1].
    """
    s_grid = np.linspace(0.0, 1.0, n_samples)
    key_index = {key: k for k, key in enumerate(data.keys)}
    basis_idx = basis_df.set_index(["subtask", "joint"])
    rows = []
    for subtask in dict.fromkeys(k[0] for k in data.keys):
        maps = rollout_maps_for(basis_df, subtask, s_grid)
        per_joint = []
        for joint, m in zip(JOINTS, maps, strict=True):
            k = key_index[(subtask, joint)]
            sel = ((data.part[k] == part) & (data.sample_mask[k] > 0)).numpy()
            if not sel.any():
                break
            b = basis_idx.loc[(subtask, joint)]
            n_w = data.n_out[k] - 1
            q0 = data.q0[k, sel].numpy()
            g_fit = data.y[k, sel, 0].numpy()
            w_fit = data.y[k, sel, 1: 1 + n_w].numpy()
            g_hat = pred[k, sel, 0].numpy()
            w_hat = pred[k, sel, 1: 1 + n_w].numpy()
            k_fit = data.scale[k, sel].numpy()
            amp = float(b["amplitude"])
            k_hat = g_hat - q0 if b["mode"] == "goal" else np.full_like(q0, amp)
            demo = m.A[None] * q0[:, None] + m.B[None] * g_fit[:, None] + np.einsum(
                "tn,sn->st", m.C[0], k_fit[:, None] * w_fit)
            hat = m.A[None] * q0[:, None] + m.B[None] * g_hat[:, None] + np.einsum(
                "tn,sn->st", m.C[0], k_hat[:, None] * w_hat)
            ids = np.asarray(data.trial_ids[k])[sel]
            per_joint.append((ids, demo, hat))
        if len(per_joint) != len(JOINTS):
            continue
        ids = per_joint[0][0]
        sq = np.mean([np.mean((hat - demo) ** 2, axis=1) for _, demo, hat in per_joint], axis=0)
        for t, e in zip(ids, np.sqrt(sq), strict=True):
            rows.append({"trial_id": t, "subtask": subtask, "rmse_rad": float(e)})
    return pd.DataFrame(rows, columns=["trial_id", "subtask", "rmse_rad"])


def _mm(values: np.ndarray) -> dict[str, float]:
    """Median, p95, max [mm] and the share below 10 mm of reach errors [m] (empty: {})."""
    v = np.asarray(values, float) * 1000.0
    if not v.size:
        return {}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max()), "share_below_10mm": float(np.mean(v < 10.0)), "n": int(v.size)}


def _deg(values: np.ndarray) -> dict[str, float]:
    v = np.rad2deg(np.asarray(values, float))
    if not v.size:
        return {}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max()), "n": int(v.size)}


def adaptation_report(adapt: pd.DataFrame, rest: pd.DataFrame, loops: int, mode: str,
                      tolerance_m: float) -> tuple[dict, dict]:
    """train.json's ``adaptation`` section and its summary figures.

    `adapt` = `pipeline.train.adaptation_scores.adaptation_errors` (reach subtasks), `rest` =
    `rest_errors` (rest subtasks, joint space). The headline error is taken over every reach
    case (evaluation position × GCA subject × reach subtask) of the planner's mode after its
    loops except those it refuses *and* the reference sweep finds unreachable: a refusal of a
    case some in-range posture reaches (a false refusal) stays in, with its error.

    Returns
    -------
    section : per mode (loops_0..L, reach_subtasks, per_subtask, goal_within_mechanical_limits,
        unreachable), the rest subtasks' deviations, the counts
    summary : adaptation_error_mm_max / _median, adaptation_cases, adaptation_unreachable,
        adaptation_unreachable_share, adaptation_false_refusals, rest_end_deviation_deg_max,
        rest_end_speed_rad_s_max
    """
    section: dict = {"loops": loops, "default_mode": mode, "reach_tolerance_mm": 1e3 * tolerance_m,
                     "scope": "reach subtasks (a wrist target); rest subtasks: joint space"}
    for name, grp in adapt.groupby("mode"):
        last = grp[grp["loops"] == loops]
        entry: dict = {f"loops_{n}": _mm(g["error_m"].to_numpy()) for n, g in grp.groupby("loops")}
        entry["reach_subtasks"] = _mm(last["error_m"].to_numpy())
        entry["scored_subtasks"] = _mm(last[last["scored"]]["error_m"].to_numpy())
        entry["goal_within_mechanical_limits"] = float(last["within_limits"].mean())
        entry["unreachable"] = int((~last["reachable"]).sum())
        entry["per_subtask"] = {
            s: {**_mm(g["error_m"].to_numpy()), "unreachable": int((~g["reachable"]).sum())}
            for s, g in last.groupby("subtask")}
        section[name] = entry
    chosen = adapt[(adapt["mode"] == mode) & (adapt["loops"] == loops)]
    refused = ~chosen["reachable"].to_numpy()
    ref = chosen["reference_reachable"].to_numpy()
    truly_unreachable = refused & (ref == 0)
    false_refusals = refused & (ref == 1)
    counted = chosen["error_m"].to_numpy()[~truly_unreachable]
    per_sub_refused = chosen[refused].groupby("subtask").size()
    section["unreachable"] = {
        "n": int(refused.sum()), "share": float(refused.mean()) if refused.size else 0.0,
        "reference_unreachable": int(truly_unreachable.sum()),
        "false_refusals": int(false_refusals.sum()),
        "per_subtask": {s: int(n) for s, n in per_sub_refused.items()},
        "definition": "no posture inside the mechanical ranges puts the wrist within the reach "
                      "tolerance of the target (planner flag); reference: a 0.25 deg swivel "
                      "sweep (kinematics.reachable_in_limits)",
    }
    rest_section = {}
    for s, g in rest.groupby("subtask"):
        rest_section[s] = {"goal_vs_rest_deg": _deg(g["goal_dev_rad"].to_numpy()),
                           "learnt_goal_vs_rest_deg": _deg(g["learnt_dev_rad"].to_numpy()),
                           "plan_end_vs_rest_deg": _deg(g["end_dev_rad"].to_numpy()),
                           "plan_end_speed_rad_s_max": float(g["end_speed_rad_s"].max())}
    section["rest_subtasks"] = rest_section
    summary = {
        "adaptation_error_mm_max": float(counted.max() * 1e3) if counted.size else float("nan"),
        "adaptation_error_mm_median": (float(np.median(counted) * 1e3) if counted.size
                                       else float("nan")),
        "adaptation_cases": len(chosen),
        "adaptation_unreachable": int(refused.sum()),
        "adaptation_unreachable_share": float(refused.mean()) if refused.size else 0.0,
        "adaptation_false_refusals": int(false_refusals.sum()),
        "rest_end_deviation_deg_max": (float(np.rad2deg(rest["end_dev_rad"].max()))
                                       if len(rest) else float("nan")),
        "rest_end_speed_rad_s_max": (float(rest["end_speed_rad_s"].max()) if len(rest)
                                     else float("nan")),
    }
    return section, summary
