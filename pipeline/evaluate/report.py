"""Summary metrics, figures (matplotlib, Agg) and the markdown report of `evaluate`.

Every number written here comes from the tables the stage passes in; the paper's own numbers
(`PAPER_*`, and per method `methods.Method.paper_*`) stand beside ours, never instead of them.
Methods are named, coloured and ordered as `pipeline.evaluate.methods` says. Functions take
output paths as arguments and hold none themselves.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from pipeline.core.kinematics import JOINTS
from pipeline.core.tasks import TASKS
from pipeline.evaluate import methods
from pipeline.evaluate.indices import ALTERNATIVES, PRIMARY
from pipeline.planner.executability import CONDITIONS

SCORED = ("1-1", "2-1", "2-2", "3-1", "3-2")

# Paper, section 3 and Table 2 (GCA-sim column): (mean, SD).
PAPER_TABLE2_GCA_SIM = {
    ("drink", "position_err_mm"): (2.7, 0.4),
    ("drink", "orientation_err_rad"): (0.14, 0.01),
    ("drink", "phjl"): (0.51, 0.03),
    ("2-1", "position_err_mm"): (3.2, 0.9),
    ("2-1", "orientation_err_rad"): (0.10, 0.07),
    ("2-2", "position_err_mm"): (19.0, 6.0),
    ("2-2", "orientation_err_rad"): (0.57, 0.07),
    ("pour", "phjl"): (0.56, 0.04),
    ("shap", "position_err_mm"): (7.3, 1.2),
    ("shap", "orientation_err_rad"): (0.157, 0.02),
    ("shap", "phjl"): (0.6, 0.4),
}
PAPER_GCA_SUCCESS = 100.0
# The paper's per-method numbers (CA success over all tasks, cycle time) are in the methods table
# (`pipeline.evaluate.methods`), beside each method's label and colour.
# A baseline whose success differs from the paper's by more than this gets a measured cause.
PAPER_GAP_POINTS = 20.0
# Which subtasks a task's position error refers to (Table 2 rows).
TASK_POSITION_SUBTASKS = {"drink": ("1-1",), "pour": ("2-1",), "shap": ("3-1", "3-2")}
# Secondary per-subtask columns reported beside the primary ones when present.
SECONDARY = ("upright_err_rad", "palm_down_err_rad", "forearm_axis_err_rad", "pour_err_xz_mm",
             "pour_tilt_rad", "target_err_rad")
TORQUE_JOINTS = JOINTS
# The key of the DMP planner's GCA-sim entry in `feasibility_summary` (beside the CA methods').
GCA_FEASIBLE_KEY = f"{methods.DMP}_gca"


def _r(x, nd: int = 4) -> float | None:
    if x is None:
        return None
    x = float(x)
    return None if not np.isfinite(x) else round(x, nd)


def _pct(mask) -> float | None:
    mask = np.asarray(mask, bool)
    return _r(100.0 * mask.mean(), 2) if mask.size else None


def _failure_counts(trials: pd.DataFrame) -> dict[str, int]:
    """Failed trials by their first failed condition (category)."""
    failed = trials[~trials["success"]]
    return {str(k): int(v) for k, v in failed["primary_reason"].value_counts().items()}


def _conditions(reasons: pd.Series) -> pd.Series:
    conditions = reasons.astype(str).str.split("; ").explode()
    # A method's own failure text carries a time; keep its kind only.
    conditions = conditions.str.replace(r" at t = [0-9.]+ s", "", regex=True)
    return conditions[conditions != ""]


def _condition_counts(trials: pd.DataFrame) -> dict[str, int]:
    """Every failed condition (subtask, index, joint for PhJL) over the failed trials."""
    conditions = _conditions(trials.loc[~trials["success"], "reason"])
    return {str(k): int(v) for k, v in conditions.value_counts().items()}


def _subtask_stats(sub: pd.DataFrame) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    cols = ["position_err_mm", "position_err_eq27_mm", "orientation_err_rad", "wrist_err_mm"]
    cols += [c for c in SECONDARY if c in sub.columns and sub[c].notna().any()]
    for col in cols:
        values = sub[col].dropna()
        out[f"{col}_median"] = _r(values.median())
        out[f"{col}_mean"] = _r(values.mean())
        out[f"{col}_sd"] = _r(values.std(ddof=1)) if len(values) > 1 else None
        out[f"{col}_p95"] = _r(values.quantile(0.95)) if len(values) else None
        out[f"{col}_max"] = _r(values.max())
    return out


def trials_within(sub: pd.DataFrame) -> float:
    """Share of positions whose whole chain stays inside the mechanical ranges."""
    keys = [k for k in ("subject_id", "position_index") if k in sub.columns]
    per_pos = sub.groupby(keys)["within_mechanical"].all()
    return float(per_pos.mean()) if len(per_pos) else float("nan")


def _execution(trials: pd.DataFrame, sub: pd.DataFrame) -> dict:
    """Executability figures of one (task, method) or one GCA task."""
    if "executable" not in trials:
        return {}
    out = {
        "executable_rate": _pct(trials["executable"]),
        "success_and_executable_rate": _pct(trials["success_and_executable"]),
        "exec_failed_conditions": {c: int((~trials[f"exec_{c}"]).sum()) for c in CONDITIONS},
        "end_speed_rad_s_max": _r(sub["end_speed_rad_s"].max()),
        "end_speed_rad_s_median": _r(sub["end_speed_rad_s"].median()),
        "end_speed_rad_s_p95": _r(sub["end_speed_rad_s"].quantile(0.95)),
        "end_speed_rad_s_p99": _r(sub["end_speed_rad_s"].quantile(0.99)),
        "peak_speed_ratio_max": _r(sub["peak_speed_ratio"].max()),
        "torque": {j: {"peak_nm_max": _r(trials[f"peak_torque_{j}_nm"].max(), 3),
                       "peak_nm_median": _r(trials[f"peak_torque_{j}_nm"].median(), 3),
                       "margin_nm_min": _r(trials[f"torque_margin_{j}_nm"].min(), 3)}
                   for j in TORQUE_JOINTS},
    }
    accepted = trials[trials["success"]]
    if len(accepted):
        out["accepted_not_ending_at_rest"] = int((~accepted["exec_ends_at_rest"]).sum())
    return out


def _entry(trials: pd.DataFrame, sub: pd.DataFrame) -> dict:
    entry = {
        "success_rate": _pct(trials["success"]),
        "success_by_reading": {r.name: _pct(trials[f"success_{r.name}"]) for r in ALTERNATIVES
                               if f"success_{r.name}" in trials},
        "n": len(trials),
        "phjl_max": _r(sub["phjl"].max()),
        "phjl_euclid_max": _r(sub["phjl_euclid"].max()),
        "within_mechanical_rate": _r(100.0 * trials_within(sub), 2),
        # Largest jump from a subtask's start state to its first sample (the swivel method
        # imposes its own γ; the others start where the arm is).
        "start_jump_deg_max": _r(np.rad2deg(sub["start_jump_rad"].max()), 3),
        "failures": _failure_counts(trials),
        "failed_conditions": _condition_counts(trials),
    }
    entry.update(_execution(trials, sub))
    for sid in SCORED:
        rows = sub[sub["subtask"] == sid]
        if len(rows):
            entry[sid] = _subtask_stats(rows)
    return entry


def _by_reading(trials: pd.DataFrame) -> dict[str, float | None]:
    out = {PRIMARY.name: _pct(trials["success"])}
    out.update({r.name: _pct(trials[f"success_{r.name}"]) for r in ALTERNATIVES
                if f"success_{r.name}" in trials})
    return out


def _overall(trials: pd.DataFrame, col: str) -> dict[str, float | None]:
    if col not in trials:
        return {}
    return {m: _pct(t[col]) for m, t in trials.groupby("method")}


def summarise(ca_sub: pd.DataFrame, ca_trial: pd.DataFrame, gca_sub: pd.DataFrame,
              gca_trial: pd.DataFrame, cycles: dict[str, dict[str, float]],
              stats: pd.DataFrame) -> dict:
    """The metrics of `reports/evaluation.json` (nested by analysis / task / method)."""
    for name in sorted({*ca_trial["method"], *cycles}):
        methods.get(name)  # an unknown method is an error here, not an unlabelled row later
    out: dict = {"ca": {}, "gca": {}}
    for task_id in TASKS:
        out["ca"][task_id] = {}
        for method, trials in ca_trial[ca_trial["task"] == task_id].groupby("method"):
            sub = ca_sub[(ca_sub["task"] == task_id) & (ca_sub["method"] == method)]
            out["ca"][task_id][method] = _entry(trials, sub)
        g_trial = gca_trial[gca_trial["task"] == task_id]
        if len(g_trial):
            g_sub = gca_sub[gca_sub["task"] == task_id]
            per_subject = g_trial.groupby("subject_id")["success"].mean()
            entry = _entry(g_trial, g_sub)
            entry.update({
                "subjects_all_success": int((per_subject == 1.0).sum()),
                "n_subjects": len(per_subject),
                "phjl_mean": _r(g_sub.groupby(["subject_id", "position_index"])["phjl"].max()
                                .mean()),
            })
            out["gca"][task_id] = entry
    out["ca_success_rate"] = _overall(ca_trial, "success")
    out["ca_executable_rate"] = _overall(ca_trial, "executable")
    out["ca_success_and_executable_rate"] = _overall(ca_trial, "success_and_executable")
    out["ca_success_by_reading"] = {m: _by_reading(t) for m, t in ca_trial.groupby("method")}
    if len(gca_trial):
        out["gca_success_rate"] = _pct(gca_trial["success"])
        out["gca_executable_rate"] = (_pct(gca_trial["executable"])
                                      if "executable" in gca_trial else None)
        out["gca_success_and_executable_rate"] = (
            _pct(gca_trial["success_and_executable"])
            if "success_and_executable" in gca_trial else None)
        out["gca_success_by_reading"] = _by_reading(gca_trial)
    mean_ms = {m: _r(1e3 * np.mean(list(v.values())), 5) for m, v in cycles.items() if v}
    out["cycle_time_ms"] = mean_ms
    out["cycle_time_ms_per_subtask"] = {m: {s: _r(1e3 * t, 5) for s, t in v.items()}
                                        for m, v in cycles.items()}
    for base in methods.baselines():
        if mean_ms.get(methods.DMP) and mean_ms.get(base.name):
            out[methods.cycle_ratio_key(base.name)] = _r(
                mean_ms[base.name] / mean_ms[methods.DMP], base.cycle_ratio_digits)
    out["n_comparisons"] = len(stats)
    out["n_significant"] = int(stats["significant"].sum()) if len(stats) else 0
    return out


def adaptation_summary(ca_sub: pd.DataFrame, ca_trial: pd.DataFrame, gca_sub: pd.DataFrame,
                       gca_trial: pd.DataFrame, default_loops: int) -> dict:
    """The DMP planner with 0, 1, 2 ... adaptation loops: wrist errors of the scored subtasks
    (what the networks alone reach, and what the correction adds) and success, CA and GCA."""
    out: dict = {"default_loops": default_loops, "ca": {}, "gca": {}}
    for name, sub, trials in (("ca", ca_sub, ca_trial), ("gca", gca_sub, gca_trial)):
        if not len(trials):
            continue
        t_dmp = trials[trials["method"] == methods.DMP]
        s_dmp = sub[sub["method"] == methods.DMP] if len(sub) else sub
        for loops, group in t_dmp.groupby("loops"):
            entry = {"success_rate": _pct(group["success"]),
                     "n": len(group),
                     "tasks": {t: _pct(g["success"]) for t, g in group.groupby("task")}}
            if "executable" in group and group["executable"].notna().all():
                entry["executable_rate"] = _pct(group["executable"].astype(bool))
            rows = s_dmp[s_dmp["loops"] == loops] if len(s_dmp) else s_dmp
            errors = {}
            for sid in SCORED:
                r = rows[rows["subtask"] == sid]["wrist_err_mm"] if len(rows) else []
                if len(r):
                    errors[sid] = {"median_mm": _r(r.median(), 3),
                                   "p95_mm": _r(r.quantile(0.95), 3),
                                   "max_mm": _r(r.max(), 3)}
            entry["wrist_err"] = errors
            out[name][str(int(loops))] = entry
    return out


def _task_feasible(feas: pd.DataFrame, subject: str) -> dict[str, pd.Series]:
    """Per task: position -> every swept scored orientation of the task can be met."""
    rows = feas[(feas["subject_id"] == subject) & feas["subtask"].isin(SCORED)]
    return {t: g.groupby("position_index")["feasible"].all() for t, g in rows.groupby("task")}


def feasibility_summary(feas: pd.DataFrame, ca_trial: pd.DataFrame,
                        gca_trial: pd.DataFrame) -> dict:
    """Where the printed orientation thresholds can be met inside the NESM's ranges, and how
    every method does where they can and where they cannot."""
    out: dict = {"ca": {}, "gca": {}, "success_where_feasible": {}}
    ca = feas[feas["subject_id"] == "ca"]
    for label, g in ca.groupby("subtask", sort=False):
        entry = {"n": len(g), "feasible_pct": _pct(g["feasible"]),
                 "feasible_mechanical_only_pct": _pct(g["feasible_mech"]),
                 "min_err_deg_median": _r(np.rad2deg(g["min_err_rad"].median()), 3),
                 "min_err_deg_max": _r(np.rad2deg(g["min_err_rad"].max()), 3)}
        if "binding" in g:
            b = g.loc[g["binding"] != "", "binding"].value_counts()
            entry["binding_limits"] = {str(k): int(v) for k, v in b.items()}
        out["ca"][label] = entry
    gca = feas[feas["subject_id"] != "ca"]
    for label, g in gca.groupby("subtask", sort=False):
        per = g.groupby("subject_id")["feasible"].mean()
        out["gca"][label] = {"n": len(g), "feasible_pct": _pct(g["feasible"]),
                             "feasible_pct_min_subject": _r(100 * per.min(), 2),
                             "feasible_pct_max_subject": _r(100 * per.max(), 2)}
    tf = _task_feasible(feas, "ca")
    for (task_id, method), trials in ca_trial.groupby(["task", "method"]):
        if task_id not in tf:
            continue
        ok = tf[task_id].reindex(trials["position_index"]).to_numpy(bool)
        entry = {"n_feasible": int(ok.sum()), "n_infeasible": int((~ok).sum()),
                 "success_rate_where_feasible": _pct(trials["success"].to_numpy()[ok]),
                 "success_rate_where_infeasible": _pct(trials["success"].to_numpy()[~ok])}
        if "executable" in trials:
            entry["success_and_executable_where_feasible"] = _pct(
                trials["success_and_executable"].to_numpy()[ok])
        out["success_where_feasible"].setdefault(method, {})[task_id] = entry
    if len(gca_trial) and len(gca):
        rows = []
        for (subject, task_id), trials in gca_trial.groupby(["subject_id", "task"]):
            f = gca[(gca["subject_id"] == subject) & (gca["task"] == task_id)
                    & gca["subtask"].isin(SCORED)]
            if not len(f):
                continue
            ok = f.groupby("position_index")["feasible"].all().reindex(
                trials["position_index"]).to_numpy(bool)
            rows.append((task_id, trials["success"].to_numpy(), ok))
        for task_id in TASKS:
            sel = [(s, o) for t, s, o in rows if t == task_id]
            if sel:
                s = np.concatenate([x for x, _ in sel])
                o = np.concatenate([y for _, y in sel])
                out["success_where_feasible"].setdefault(GCA_FEASIBLE_KEY, {})[task_id] = {
                    "n_feasible": int(o.sum()), "n_infeasible": int((~o).sum()),
                    "success_rate_where_feasible": _pct(s[o]),
                    "success_rate_where_infeasible": _pct(s[~o])}
    return out


def paper_gaps(summary: dict, ca_trial: pd.DataFrame, feas: pd.DataFrame) -> dict:
    """For every method whose CA success differs from the paper's by more than
    `PAPER_GAP_POINTS`: the measured causes (failed conditions by subtask with their trial
    counts, and how many failed trials sit where the sweep says the threshold cannot be met)."""
    out = {}
    tf = _task_feasible(feas, "ca")
    for method, ours in summary["ca_success_rate"].items():
        paper = methods.get(method).paper_ca_success_pct
        if ours is None or paper is None:
            continue
        entry: dict = {"ours": ours, "paper": paper, "difference_points": _r(ours - paper, 2)}
        trials = ca_trial[ca_trial["method"] == method]
        failed = trials[~trials["success"]]
        if abs(ours - paper) > PAPER_GAP_POINTS and len(failed):
            counts = _conditions(failed["reason"]).value_counts()
            entry["n_failed"] = len(failed)
            entry["n_total"] = len(trials)
            entry["failed_conditions"] = {str(k): int(v) for k, v in counts.head(12).items()}
            per_task = {}
            for task_id, g in failed.groupby("task"):
                per_task[task_id] = {"failed": len(g),
                                     "of": int((trials["task"] == task_id).sum())}
                if task_id in tf:
                    ok = tf[task_id].reindex(g["position_index"]).to_numpy(bool)
                    per_task[task_id]["at_positions_where_threshold_unreachable"] = \
                        int((~ok).sum())
            entry["failed_per_task"] = per_task
        out[method] = entry
    return out


def variants_summary(variants: pd.DataFrame, descriptions: dict[str, str]) -> dict:
    """CA success of the baselines given other targets (scored on the primary ones)."""
    out: dict = {}
    if not len(variants):
        return out
    for (name, method), g in variants.groupby(["variant", "method"]):
        entry = out.setdefault(name, {"what": descriptions.get(name, "")})
        entry[method] = {"success_rate": _pct(g["success"]),
                         "tasks": {t: _pct(x["success"]) for t, x in g.groupby("task")}}
    return out


def demonstrator_check(demonstrations: dict) -> dict:
    """Whether the demonstrator's own demonstrations meet eq. 36's position and orientation
    thresholds on >= 95 % per scored subtask, at the positions where the sweep says it can."""
    source = "truth" if demonstrations.get("truth") else "fitted"
    per = demonstrations.get(source) or {}
    out: dict = {"source": source}
    for sid, e in per.items():
        share = e.get("share_meeting_eq36_at_feasible_pct", e["share_meeting_eq36_pct"])
        out[sid] = None if share is None else bool(share >= 95.0)
    return out


def positions_table(sub: pd.DataFrame, trials: pd.DataFrame) -> pd.DataFrame:
    """Per-position plot data: one row per scored (position, subtask, method[, subject])."""
    keys = ["analysis", "subject_id", "task", "method", "position_index"]
    scored = sub[sub["scored"]]
    cols = keys + ["subtask", "position_err_mm", "position_err_eq27_mm", "orientation_err_rad",
                   "phjl", "object_x", "object_y"]
    cols += [c for c in SECONDARY if c in scored.columns]
    extra = [c for c in ("upper_arm_m", "forearm_m") if c in scored.columns]
    trial_cols = ["success", "primary_reason", "reason"]
    trial_cols += [c for c in ("executable", "exec_reason") if c in trials.columns]
    merged = scored[cols + extra].merge(trials[keys + trial_cols], on=keys, how="left")
    rounding = {c: 5 for c in ("orientation_err_rad", "phjl", *SECONDARY)}
    rounding.update({"position_err_mm": 4, "position_err_eq27_mm": 4, "pour_err_xz_mm": 4,
                     "object_x": 4, "object_y": 4})
    return merged.round({k: v for k, v in rounding.items() if k in merged.columns})


# --- figures -------------------------------------------------------------------------------


def _label(method: str) -> str:
    """The report's name of `method` (`methods` table; an unknown name raises)."""
    return methods.get(method).label


def _paper_success(method: methods.Method) -> str:
    """The paper's CA success of `method` as the success figure's legend gives it."""
    if method.paper_ca_success_pct is None:
        return "not in the paper"
    return f"paper, all tasks: {method.paper_ca_success_pct:.1f} %"


def _present(table: pd.DataFrame) -> list[str]:
    """The methods of `table` in table order (`methods`): the order of every figure's bars."""
    have = set(table["method"])
    return [m for m in methods.names() if m in have]


def _bars(ax, table: pd.DataFrame, metric: str, present: list[str]) -> None:
    subs = [s for s in SCORED if s in set(table["subtask"])]
    width = 0.8 / max(len(present), 1)
    for k, method in enumerate(present):
        rows = table[table["method"] == method]
        means = [rows[rows["subtask"] == s][metric].mean() for s in subs]
        sds = [rows[rows["subtask"] == s][metric].std(ddof=1) for s in subs]
        x = np.arange(len(subs)) + (k - (len(present) - 1) / 2) * width
        m = methods.get(method)
        ax.bar(x, means, width, yerr=sds, capsize=3, color=m.colour, label=m.label)
    ax.set_xticks(np.arange(len(subs)), subs)


def figure_ca_indices(ca_sub: pd.DataFrame, path: Path) -> Path:
    """Analogue of the paper's Figure 11: mean ± SD of the indices per subtask and method."""
    present = _present(ca_sub)
    scored = ca_sub[ca_sub["scored"]]
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    specs = (("position_err_mm", "position error [mm]", True),
             ("orientation_err_rad", "orientation error [rad]", False),
             ("phjl", "PhJL (max over the motion)", False))
    for ax, (metric, label, log_y) in zip(axes, specs, strict=True):
        _bars(ax, scored, metric, present)
        ax.set_ylabel(label)
        if log_y:
            ax.set_yscale("symlog", linthresh=1.0)
            ax.set_ylim(bottom=0.0)
        ax.grid(axis="y", alpha=0.3)
    axes[2].axhline(1.0, color="k", lw=0.8, ls="--")
    axes[0].axhline(15.0, color="k", lw=0.8, ls="--")
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title("CA (0.30/0.30 m subject): mean ± SD over positions "
                      "(2-2: bottle tip over the glass, tilt β)")
    axes[2].set_xlabel("subtask")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_success(ca_trial: pd.DataFrame, gca_trial: pd.DataFrame, path: Path) -> Path:
    """Success rates (eq. 36, solid) and executable rates (hatched) per task and method, CA and
    GCA-sim, the paper's overall CA success in the legend."""
    present = [methods.get(m) for m in _present(ca_trial)]
    tasks = [t for t in TASKS if t in set(ca_trial["task"])]
    fig, ax = plt.subplots(figsize=(9, 5.0))
    n_groups = len(present) + (1 if len(gca_trial) else 0)
    width = 0.8 / n_groups
    groups = [(f"CA {m.label} ({_paper_success(m)})", ca_trial[ca_trial["method"] == m.name],
               m.colour) for m in present]
    if len(gca_trial):
        groups.append(("GCA-sim DMP, 25 arm sizes (paper: 100 %)", gca_trial, "#8fd19e"))
    for k, (label, rows, colour) in enumerate(groups):
        x = np.arange(len(tasks)) + (k - (n_groups - 1) / 2) * width
        rates = [100 * rows[rows["task"] == t]["success"].mean() for t in tasks]
        ax.bar(x, rates, width, color=colour, label=label)
        if "executable" in rows:
            exe = [100 * rows[rows["task"] == t]["executable"].mean() for t in tasks]
            ax.bar(x, exe, width * 0.45, color="none", edgecolor="k", hatch="//", lw=0.6)
    ax.bar([], [], color="none", edgecolor="k", hatch="//", label="executable on the NESM")
    ax.set_xticks(np.arange(len(tasks)), [f"task {TASKS[t].number} ({t})" for t in tasks])
    ax.set_ylabel("rate [%]")
    ax.set_ylim(0, 105)
    ax.set_title("eq. 36 success (bars) and executability (hatched)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


REASON_COLOURS = {"success": "#cfd8cf", "position": "#e6550d", "orientation": "#3182bd",
                  "pour position": "#fd8d3c", "pour tilt": "#6baed6", "PhJL": "#756bb1",
                  "singular": "#000000", "unreachable": "#636363",
                  "no swivel solution": "#e7298a"}


def figure_workspace(ca_trial: pd.DataFrame, path: Path) -> Path:
    """Table-plane maps: where each method fails and why (first failed condition)."""
    present = _present(ca_trial)
    tasks = [t for t in TASKS if t in set(ca_trial["task"])]
    fig, axes = plt.subplots(len(tasks), len(present), figsize=(3.6 * len(present),
                                                                  3.2 * len(tasks)),
                             squeeze=False)
    seen: dict[str, object] = {}
    for i, task_id in enumerate(tasks):
        for j, method in enumerate(present):
            ax = axes[i, j]
            rows = ca_trial[(ca_trial["task"] == task_id) & (ca_trial["method"] == method)]
            for reason, grp in rows.groupby("primary_reason"):
                h = ax.scatter(grp["object_y"], grp["object_x"], s=14,
                               color=REASON_COLOURS.get(reason, "#bcbd22"), label=reason)
                seen.setdefault(reason, h)
            ax.set_aspect("equal")
            ax.invert_xaxis()  # +y (left of the subject) on the left, as seen from above
            if i == 0:
                ax.set_title(_label(method), fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{task_id}: {TASKS[task_id].objects[0]} x_B [m]")
            if i == len(tasks) - 1:
                ax.set_xlabel("y_B [m] (left ←)")
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=5, fontsize=8)
    fig.suptitle("CA: where each method fails and why (table plane, seen from above)")
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _heatmap(fig, ax, grid: pd.DataFrame, title: str, fmt: str, cmap: str) -> None:
    im = ax.imshow(grid.to_numpy(), origin="lower", cmap=cmap)
    ax.set_xticks(range(grid.shape[1]), [f"{v:.2f}" for v in grid.columns], fontsize=7)
    ax.set_yticks(range(grid.shape[0]), [f"{v:.2f}" for v in grid.index], fontsize=7)
    ax.set_xlabel("forearm [m]")
    ax.set_ylabel("upper arm [m]")
    for (r, c), v in np.ndenumerate(grid.to_numpy()):
        ax.text(c, r, format(v, fmt), ha="center", va="center", fontsize=6, color="w")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046)


def figure_gca_grid(gca_sub: pd.DataFrame, gca_trial: pd.DataFrame, path: Path) -> Path:
    """GCA-sim per arm size (upper arm × forearm) and task: median position error, success."""
    tasks = [t for t in TASKS if t in set(gca_trial["task"])]
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.2 * len(tasks), 7.0), squeeze=False)
    for k, task_id in enumerate(tasks):
        rows = gca_sub[(gca_sub["task"] == task_id)
                       & gca_sub["subtask"].isin(TASK_POSITION_SUBTASKS[task_id])]
        grid = rows.pivot_table(index="upper_arm_m", columns="forearm_m",
                                values="position_err_mm", aggfunc="median")
        subs = "/".join(TASK_POSITION_SUBTASKS[task_id])
        _heatmap(fig, axes[0, k], grid, f"{task_id} ({subs}): median position error [mm]",
                 ".1f", "viridis")
        trials = gca_trial[gca_trial["task"] == task_id].assign(
            rate=lambda d: 100.0 * d["success"])
        grid = trials.pivot_table(index="upper_arm_m", columns="forearm_m", values="rate",
                                  aggfunc="mean")
        _heatmap(fig, axes[1, k], grid, f"{task_id}: success rate [%] (eq. 36)", ".0f",
                 "RdYlGn")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def make_figures(ca_sub, ca_trial, gca_sub, gca_trial, directory: Path) -> dict[str, Path]:
    """Every figure of the report, PNG, under `directory`."""
    directory.mkdir(parents=True, exist_ok=True)
    figs = {
        "ca_indices": figure_ca_indices(ca_sub, directory / "ca_indices.png"),
        "success": figure_success(ca_trial, gca_trial, directory / "success_rates.png"),
        "workspace": figure_workspace(ca_trial, directory / "workspace_failures.png"),
    }
    if len(gca_trial):
        figs["gca_grid"] = figure_gca_grid(gca_sub, gca_trial, directory / "gca_position.png")
    return figs


# --- markdown ------------------------------------------------------------------------------


def _ms(values: pd.Series, nd: int = 2) -> str:
    values = values.dropna()
    if not len(values):
        return "–"
    sd = values.std(ddof=1) if len(values) > 1 else 0.0
    return f"{values.mean():.{nd}f} ± {sd:.{nd}f}"


def _paper(key) -> str:
    if key not in PAPER_TABLE2_GCA_SIM:
        return "–"
    m, s = PAPER_TABLE2_GCA_SIM[key]
    return f"{m:g} ± {s:g}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _f(x, fmt: str = ".1f") -> str:
    return "–" if x is None else format(x, fmt)


def _cycle_ratio_lines(summary: dict) -> list[str]:
    """Each `report_cycle_ratio` baseline's cycle time over the DMP's, ours beside the paper's,
    one line each followed by a blank one."""
    dmp = methods.get(methods.DMP)
    lines = []
    for base in methods.baselines():
        if not base.report_cycle_ratio:
            continue
        ratio = summary.get(methods.cycle_ratio_key(base.name))
        paper = (f"{base.paper_cycle_ms:g} / {dmp.paper_cycle_ms:g} = "
                 f"{base.paper_cycle_ms / dmp.paper_cycle_ms:g}×"
                 if base.paper_cycle_ms and dmp.paper_cycle_ms else "not in the paper")
        lines += [f"Ratio {base.label} / DMP: **{ratio}×** (paper: {paper}).", ""]
    return lines


def _counts(d: dict | None) -> str:
    return ", ".join(f"{k}: {v}" for k, v in (d or {}).items() if v) or "–"


def _tip_source(summary: dict) -> str:
    info = summary.get("bottle_tip_calibration") or {}
    if info.get("source") != "demonstrations":
        return "from params"
    return (f"least-squares calibrated on {info['n_pours']} demonstrated pours, residual "
            f"median {info['residual_mm_median']:.1f} mm, max {info['residual_mm_max']:.1f} mm")


def _headline(summary: dict) -> list[str]:
    rows = []
    for task_id, per in summary["ca"].items():
        for method, e in per.items():
            rows.append([f"CA {task_id}", _label(method), _f(e["success_rate"]),
                         _f(e.get("executable_rate")), _f(e.get("success_and_executable_rate")),
                         e["n"]])
    for method in summary["ca_success_rate"]:
        paper = methods.get(method).paper_ca_success_pct
        rows.append(["**CA all tasks**", f"**{_label(method)}**",
                     f"**{_f(summary['ca_success_rate'][method])}** "
                     + ("(not in the paper)" if paper is None else f"(paper {paper:g})"),
                     f"**{_f(summary['ca_executable_rate'].get(method))}**",
                     f"**{_f(summary['ca_success_and_executable_rate'].get(method))}**", ""])
    for task_id, e in summary["gca"].items():
        rows.append([f"GCA-sim {task_id}", _label(methods.DMP), _f(e["success_rate"]),
                     _f(e.get("executable_rate")), _f(e.get("success_and_executable_rate")),
                     e["n"]])
    if "gca_success_rate" in summary:
        rows.append(["**GCA-sim all tasks**", f"**{_label(methods.DMP)}**",
                     f"**{_f(summary['gca_success_rate'])}** (paper 100)",
                     f"**{_f(summary.get('gca_executable_rate'))}**",
                     f"**{_f(summary.get('gca_success_and_executable_rate'))}**", ""])
    return [_table(["analysis", "method", "eq. 36 success [%]", "executable on the NESM [%]",
                    "both [%]", "trials"], rows)]


@dataclass(frozen=True)
class ReportInputs:
    """What `markdown` turns into `reports/report.md` (each section reads what it needs)."""

    summary: dict
    stats: pd.DataFrame
    figures: dict[str, Path]
    reports_dir: Path
    gca_trial: pd.DataFrame
    params: Any


def _section_intro(r: ReportInputs) -> list[str]:
    """The title, the purpose and the success/executability headline."""
    summary = r.summary
    figures = r.figures
    reports_dir = r.reports_dir
    ca = r.params.evaluate.ca_subject
    ca_sub_note = f"{ca.upper_arm_m:.2f}/{ca.forearm_m:.2f} m"
    out = ["# exo-lbd evaluation: comparative analysis and GCA-sim",
           "",
           "Reproduction in simulation of the paper's section 2.6.2 and section 3 (Lauretti et "
           "al.). Every number of ours below comes from this run; the paper's numbers stand "
           "beside them. Generated by `python -m pipeline evaluate`. Every planner is given the "
           "same targets (one `core.targets.Targets` object per task) and scored by the same "
           "code; success is eq. 36 with the paper's indices as printed (readings and every "
           "deviation: `docs/scoreboard.md` and *Definitions used* below). *Executable* is a "
           "separate test: the plan stays inside the NESM's mechanical ranges and velocity "
           "limits, starts at the current joints, ends at rest and needs no more than the SEA "
           "peak torques for passive mobilisation (inverse dynamics of arm + exoskeleton, "
           "exoskeleton inertias **assumed**, not NESM data).",
           ""]
    out += [f"## Success (eq. 36) and executability, CA on the {ca_sub_note} subject and "
            "GCA-sim", "", *_headline(summary), "",
            f"![success rates]({figures['success'].relative_to(reports_dir)})", ""]
    return out


def _section_readings(r: ReportInputs) -> list[str]:
    """Success under every reading of the printed equations."""
    summary = r.summary
    out: list[str] = []
    names = [PRIMARY.name] + [r.name for r in ALTERNATIVES]
    rows = [[_label(m)] + [_f(v.get(n)) for n in names]
            for m, v in summary["ca_success_by_reading"].items()]
    if summary.get("gca_success_by_reading"):
        rows.append(["DMP GCA-sim"] + [_f(summary["gca_success_by_reading"].get(n))
                                       for n in names])
    out += ["## Success under every reading of the printed equations (all tasks, %)", "",
            "`primary` is the success criterion; each other column changes one reading "
            "(the last, `former_project`, is what this project scored before: uprightness for "
            "1-1/2-1, palm down for 3-1/3-2, signed β).", "",
            _table(["method", *names], rows), "",
            *[f"- `{r.name}`: {r.what}" for r in (PRIMARY, *ALTERNATIVES)], ""]
    return out


def _section_failures(r: ReportInputs) -> list[str]:
    """Which conditions of eq. 36 the CA trials fail."""
    summary = r.summary
    out: list[str] = []
    out += ["## Why trials fail (eq. 36), CA", "",
            _table(["task", "method", "failed conditions (trials; a trial can fail several)"],
                   [[t, _label(m), _counts(e["failed_conditions"])]
                    for t, per in summary["ca"].items() for m, e in per.items()]), ""]
    return out


def _section_executability(r: ReportInputs) -> list[str]:
    """Executability on the NESM, per analysis and method."""
    summary = r.summary
    out: list[str] = []
    rows = []
    for label, entries in ([(f"CA {t}", per) for t, per in summary["ca"].items()]
                           + [(f"GCA-sim {t}", {methods.DMP: e})
                              for t, e in summary["gca"].items()]):
        for m, e in entries.items():
            if "executable_rate" not in e:
                continue
            torque = e["torque"]
            rows.append([label, _label(m), _f(e["executable_rate"]),
                         _counts(e["exec_failed_conditions"]),
                         " / ".join(_f(e[f"end_speed_rad_s_{k}"], ".3g")
                                    for k in ("median", "p95", "max")),
                         _f(e["peak_speed_ratio_max"], ".2f"),
                         e.get("accepted_not_ending_at_rest", "–"),
                         " / ".join(f"{_f(torque[j]['peak_nm_max'])}" for j in TORQUE_JOINTS),
                         " / ".join(f"{_f(torque[j]['margin_nm_min'])}"
                                    for j in TORQUE_JOINTS[:4])])
    model = summary.get("executability_model", {})
    out += ["## Executability on the NESM", "",
            "Conditions per subtask of the chain (`pipeline/planner/executability.py`), counted "
            "per trial (a trial fails a condition when one of its subtasks does): `in_range` "
            "(mechanical ranges), `within_velocity` (velocity limits), `within_acceleration` "
            "(acceleration limits, the artifact envelope's), `starts_at_current` "
            "(first sample = current joints), `ends_at_rest` (every joint ≤ "
            f"{model.get('end_speed_rad_s', 0.01):g} rad/s at the last sample), `within_torque` "
            "(|τ| ≤ 60/60/30/30 Nm for sAA/sFE/sIE/eFE; wPS not bounded by the paper). Torques: "
            f"inverse dynamics (torch RNEA) of the de Leva arm of a "
            f"{model.get('body_mass_kg', 75):g} kg subject plus the exoskeleton links, whose "
            "inertias are **placeholder assumptions** (`executability.exo`), along finite-"
            f"difference q̇, q̈, evaluated every {model.get('torque_stride', 1)} samples.", "",
            _table(["analysis", "method", "executable [%]", "failed conditions (trials)",
                    "end speed median/p95/max [rad/s]", "max speed / limit",
                    "eq. 36 successes not ending at rest",
                    f"peak |τ| {'/'.join(TORQUE_JOINTS)} [Nm]",
                    "min margin sAA/sFE/sIE/eFE [Nm]"], rows), ""]
    return out


def _section_feasibility(r: ReportInputs) -> list[str]:
    """Where the printed orientation thresholds can be met at all."""
    summary = r.summary
    ep = r.params.evaluate
    deg = r.params.evaluate.thresholds.orientation_deg
    out: list[str] = []
    feas = summary.get("feasibility") or {}
    if feas.get("ca"):
        rows = [[label, e["n"], _f(e["feasible_pct"]), _f(e["feasible_mechanical_only_pct"]),
                 _f(e["min_err_deg_median"], ".2f"), _f(e["min_err_deg_max"]),
                 _counts(e.get("binding_limits")),
                 _f((feas.get("gca", {}).get(label) or {}).get("feasible_pct"))]
                for label, e in feas["ca"].items()]
        out += ["## Where the printed orientation thresholds can be met at all", "",
                f"A sweep over the arm's redundancy (swivel angle, {ep.feasibility_swivel_grid} "
                "steps) and wPS (closed form, inside its range) at every evaluation position: "
                "the smallest orientation error of eqs 29–30 any posture inside the mechanical "
                "∩ physiological ranges reaches (`core.targets.orientation_sweep`). Where it "
                f"exceeds π/12 ({deg:g}°) no planner can succeed. *Binding limit*: the single "
                "joint limit whose relaxation (by 45°) makes the threshold reachable. "
                "`1-2 (eq. 25)` is the palm-left of eq. 25 at the mouth, which the targets "
                "therefore do not ask for.", "",
                _table(["subtask", "positions", "reachable [%] (mech ∩ phys)",
                        "reachable [%] (mech only)", "median min error [°]",
                        "max min error [°]", "binding limit (positions)",
                        "GCA-sim reachable [%]"], rows), ""]
        rows = []
        for m, per in feas.get("success_where_feasible", {}).items():
            for t, e in per.items():
                rows.append(["DMP GCA-sim" if m == GCA_FEASIBLE_KEY else _label(m), t,
                             e["n_feasible"],
                             _f(e["success_rate_where_feasible"]), e["n_infeasible"],
                             _f(e["success_rate_where_infeasible"])])
        out += ["Success where every scored orientation of the task can be met vs where one "
                "cannot:", "",
                _table(["method", "task", "positions reachable", "success there [%]",
                        "positions unreachable", "success there [%]"], rows), ""]
    return out


def _section_adaptation(r: ReportInputs) -> list[str]:
    """The DMP planner before and after the anthropometry adaptation."""
    ad = r.summary.get("adaptation") or {}
    if not ad.get("ca"):
        return []
    rows = []
    for name in ("ca", "gca"):
        for loops, e in (ad.get(name) or {}).items():
            errs = "; ".join(f"{s} {v['median_mm']:.2f}/{v['p95_mm']:.2f}/{v['max_mm']:.1f}"
                             for s, v in e["wrist_err"].items() if s != "2-2")
            rows.append([name.upper(), loops, _f(e["success_rate"]),
                         _f(e.get("executable_rate")),
                         ", ".join(f"{t} {_f(v)}" for t, v in e["tasks"].items()),
                         errs or "–"])
    return ["## The DMP planner before and after the anthropometry adaptation", "",
            "Loops of the output correction (paper 2.3.2.3, Figure 5: a damped Newton step "
            "of the NESM joints on the wrist error, then wPS from the fixed orientation "
            "target). 0 loops = the networks' own goals. Wrist error = distance of the "
            "reached wrist to its target (median / p95 / max, mm). Default: "
            f"{ad.get('default_loops')} loops.", "",
            _table(["analysis", "loops", "success [%]", "executable [%]",
                    "success per task [%]", "wrist error median/p95/max [mm]"], rows), ""]


def _section_baseline_variants(r: ReportInputs) -> list[str]:
    """The baselines given other targets (diagnostic)."""
    variants = r.summary.get("baseline_variants") or {}
    if not variants:
        return []
    rows = [[f"`{name}`", _label(m), _f(e[m]["success_rate"]),
             _f(r.summary["ca_success_rate"].get(m)),
             ", ".join(f"{t} {_f(v)}" for t, v in e[m]["tasks"].items())]
            for name, e in variants.items() for m in methods.baseline_names() if m in e]
    return ["## The baselines given other targets (diagnostic, not the scoreboard)", "",
            "CA success (eq. 36, primary criterion) when the baselines are given these targets "
            "instead (the scored wrist points are the same; the criterion's literal indices do "
            "not depend on the hand axis a planner is given):",
            "", *[f"- `{k}`: {v['what']}" for k, v in variants.items()], "",
            _table(["given", "method", "success [%]", "with the shared targets [%]",
                    "per task [%]"], rows), ""]


def _section_paper_gaps(r: ReportInputs) -> list[str]:
    """Our success rates against the paper's, with the measured causes."""
    summary = r.summary
    out: list[str] = []
    gaps = summary.get("paper_gaps") or {}
    lines = []
    for m, e in gaps.items():
        line = (f"- **{_label(m)}**: {e['ours']:.1f} % vs the paper's {e['paper']:g} % "
                f"({e['difference_points']:+.1f} points).")
        if "failed_conditions" in e:
            tasks = "; ".join(
                f"{t}: {v['failed']} of {v['of']} failed"
                + (f", {v['at_positions_where_threshold_unreachable']} of them where the "
                   "orientation threshold is unreachable"
                   if "at_positions_where_threshold_unreachable" in v else "")
                for t, v in e["failed_per_task"].items())
            line += (f" Measured cause ({e['n_failed']} of {e['n_total']} trials failed): "
                     f"{tasks}. Conditions: {_counts(e['failed_conditions'])}.")
        lines.append(line)
    out += ["## Our success rates against the paper's", "",
            f"Differences over {PAPER_GAP_POINTS:g} points come with the measured cause "
            "(failed conditions with their trial counts; the paper reports only the overall "
            "rate per method).", "", *lines, ""]
    return out


def _section_comparative_analysis(r: ReportInputs) -> list[str]:
    """The Figure 11 analogue and the demonstrations scored the same way."""
    summary = r.summary
    figures = r.figures
    reports_dir = r.reports_dir
    out: list[str] = []
    rows = []
    for task_id, per in summary["ca"].items():
        for method, e in per.items():
            for sid in SCORED:
                if sid in e:
                    s = e[sid]
                    sec = []
                    for col, lab in (("upright_err_rad", "upright"),
                                     ("palm_down_err_rad", "palm down"),
                                     ("forearm_axis_err_rad", "Z_ee=z_H"),
                                     ("pour_err_xz_mm", "eq. 31 x–z [mm]")):
                        if s.get(f"{col}_median") is not None:
                            sec.append(f"{lab} {s[f'{col}_median']:.3g}")
                    rows.append([sid, _label(method),
                                 f"{s['position_err_mm_mean']:.2f} ± "
                                 f"{s['position_err_mm_sd'] or 0:.2f}",
                                 f"{s['position_err_mm_median']:.2f}",
                                 f"{s['position_err_eq27_mm_median']:.2f}",
                                 f"{s['orientation_err_rad_mean']:.3f} ± "
                                 f"{s['orientation_err_rad_sd'] or 0:.3f}",
                                 ", ".join(sec) or "–"])
            rows.append([f"{task_id} (task)", _label(method), "", "", "",
                         f"PhJL max {e['phjl_max']:.3f} (Euclidean {e['phjl_euclid_max']:.3f})",
                         f"within mechanical ranges {e['within_mechanical_rate']:.1f} %; "
                         f"start jump max {e['start_jump_deg_max']:.1f}°"])
    out += ["## Comparative analysis (analogue of Figure 11)", "",
            "Mean ± SD over positions of the primary indices; secondary columns are medians "
            "(orientations in rad). Figure 11 gives the paper's numbers only as bars: its text "
            "reports DMP position errors above both baselines (except 2-2), DMP orientation "
            "comparable to IK swivel and above IK inverse Jacobian, and PhJL of IK inverse "
            "Jacobian above the other two.", "",
            _table(["subtask", "method", "position [mm]", "median [mm]", "eq. 27 ½ median [mm]",
                    "orientation [rad]", "secondary (median)"], rows), "",
            f"![Figure 11 analogue]({figures['ca_indices'].relative_to(reports_dir)})", "",
            f"![where methods fail]({figures['workspace'].relative_to(reports_dir)})", ""]

    demos = summary.get("demonstrations") or {}
    for source, label in (("truth", "the simulated demonstrator's true end postures"),
                          ("fitted", "the DMP goals fitted to the recorded demonstrations")):
        if not demos.get(source):
            continue
        rows = [[sid, e["n"], f"{e['position_err_mm_median']:.2f}",
                 f"{e['orientation_err_rad_median']:.3f}", f"{e['orientation_err_rad_p95']:.3f}",
                 f"{e['share_meeting_eq36_pct']:.1f}",
                 (f"{e['n_positions_infeasible']} of {e['n_positions']}"
                  if "n_positions" in e else "–"),
                 _f(e.get("share_meeting_eq36_at_feasible_pct"))]
                for sid, e in demos[source].items()]
        out += [f"## The demonstrations, scored the same way ({source})", "",
                f"{label[0].upper() + label[1:]}, at the training positions with the volunteer's "
                "arm, against the same targets and thresholds. Where the orientation threshold "
                "cannot be met inside the NESM's ranges (sweep), no demonstrator can meet it; "
                "the last column counts the other positions only.", "",
                _table(["subtask", "demos", "position median [mm]", "orientation median [rad]",
                        "orientation p95 [rad]", "meet eq. 36 position+orientation [%]",
                        "positions where unreachable", "meet it where reachable [%]"], rows),
                ""]
    check = summary.get("demonstrator_meets_95_pct_at_feasible") or {}
    if len(check) > 1:
        out += [f"Demonstrator meets eq. 36 on ≥ 95 % where reachable ({check['source']}): "
                + ", ".join(f"{k} {'yes' if v else '**no**'}" for k, v in check.items()
                            if k != "source"), ""]
    return out


def _section_statistics(r: ReportInputs) -> list[str]:
    """The Wilcoxon signed-rank tests (2.6.2.8)."""
    stats = r.stats
    out: list[str] = []
    rows = []
    for _, r in stats.iterrows():
        rows.append([r["name"], r["n"], f"{r['median_a']:.4g}", f"{r['median_b']:.4g}",
                     f"{r['p_value']:.3g}", "yes" if r["significant"] else "no"])
    thr = stats["threshold"].iloc[0] if len(stats) else float("nan")
    out += ["## Wilcoxon signed-rank tests (2.6.2.8)", "",
            f"Paired per position (`scipy.stats.wilcoxon`, zero differences split), "
            f"Bonferroni over {len(stats)} comparisons: significant when p < {thr:.2g}. "
            "Paper (section 3): success DMP vs IK-J p = 0.0031, vs IK-S p = 0.0045; position "
            "error p = 0.0012 / 0.0008; 2-2 position p = 0.09 / 0.0033; orientation vs IK-J "
            "p = 0.0028, vs IK-S p = 0.12; PhJL DMP vs IK-J p = 0.0024.", "",
            _table(["comparison", "n", "median DMP", "median baseline", "p", "significant"],
                   rows), ""]
    return out


def _section_gca_table(r: ReportInputs) -> list[str]:
    """GCA-sim, the analogue of Table 2."""
    summary = r.summary
    figures = r.figures
    reports_dir = r.reports_dir
    gca_trial = r.gca_trial
    out: list[str] = []
    if len(gca_trial):
        g = summary["gca"]
        rows = []
        for task_id, e in g.items():
            for sid in SCORED:
                if sid in e and sid[0] == str(TASKS[task_id].number):
                    s = e[sid]
                    key_pos = (task_id if task_id != "pour" else sid, "position_err_mm")
                    key_ori = (task_id if task_id != "pour" else sid, "orientation_err_rad")
                    rows.append([sid, "position err [mm]",
                                 f"{s['position_err_mm_mean']:.2f} ± {s['position_err_mm_sd']:.2f}",
                                 f"{s['position_err_eq27_mm_mean']:.2f} ± "
                                 f"{s['position_err_eq27_mm_sd']:.2f}",
                                 _paper(key_pos)])
                    rows.append([sid, "orientation err [rad]",
                                 f"{s['orientation_err_rad_mean']:.3f} ± "
                                 f"{s['orientation_err_rad_sd']:.3f}", "", _paper(key_ori)])
            rows.append([task_id, "PhJL (mean of per-position max)", f"{e['phjl_mean']:.3f}",
                         f"max {e['phjl_max']:.3f}", _paper((task_id, "phjl"))])
            rows.append([task_id, "success [%]", f"{e['success_rate']:.1f}",
                         f"{e['subjects_all_success']}/{e['n_subjects']} subjects at 100 %",
                         f"{PAPER_GCA_SUCCESS:g}"])
            rows.append([task_id, "executable [%]", _f(e.get("executable_rate")), "", "–"])
            rows.append([task_id, "failed conditions (trials)",
                         _counts(e["failed_conditions"]), "", ""])
        out += ["## GCA-sim (analogue of Table 2)", "",
                "DMP planner with anthropometry adaptation, 25 arm sizes × every evaluation "
                "position; mean ± SD over subjects and positions. The paper pools subtasks 3-1 "
                "and 3-2 into one task-3 row; ours are listed per subtask.", "",
                _table(["subtask/task", "index", "ours (primary)", "ours (eq. 27, ½)",
                        "paper GCA-sim"], rows), ""]
        if "gca_grid" in figures:
            out += [f"![GCA-sim grid]({figures['gca_grid'].relative_to(reports_dir)})", ""]
    return out


def _section_cycle_times(r: ReportInputs) -> list[str]:
    """Cycle times (2.6.2.7)."""
    summary = r.summary
    out: list[str] = []
    rows = []
    for m, v in summary["cycle_time_ms"].items():
        per = summary["cycle_time_ms_per_subtask"][m]
        rows.append([_label(m), f"{v:.4g}",
                     ", ".join(f"{s}: {x:.4g}" for s, x in per.items()),
                     _f(methods.get(m).paper_cycle_ms, "g")])
    ratios = _cycle_ratio_lines(summary)
    load = summary.get("cycle_time_load_average")
    load_txt = (f" The machine's 1-minute load average was {load:.1f} while timing (on "
                f"{summary.get('cycle_time_cpus')} CPUs): absolute times are inflated by other "
                "work; the ratio is the comparable figure." if load is not None else "")
    out += ["## Cycle time (2.6.2.7)", "",
            "One plan call = one subtask for one position (object position + task → joint "
            "trajectory), median over repeats, same machine and run, one CPU thread. The paper "
            "measured MATLAB R2014b on a Core 2 Duo." + load_txt, "",
            _table(["method", "ours [ms] (mean of subtasks)", "per subtask [ms]", "paper [ms]"],
                   rows), "", *ratios]
    return out


def _section_definitions(r: ReportInputs) -> list[str]:
    """The definitions the scoring implements."""
    summary = r.summary
    ep = r.params.evaluate
    out: list[str] = []
    tip = ", ".join(f"{v:.3f}" for v in summary["bottle_tip_in_hand_m"].values())
    mouth = summary.get("mouth_palm_source") or {}
    mouth_txt = (f"the volunteer's demonstrated palm normal ({mouth.get('n')} demonstrations, "
                 f"{mouth.get('deg_from_palm_left')}° from +y_B)"
                 if mouth.get("source") == "demonstrations" else "from params")
    out += ["## Definitions used", "",
            "These are the definitions `pipeline/evaluate/indices.py` and "
            "`pipeline/core/targets.py` implement; `docs/scoreboard.md` lists every deviation "
            "from the printed equations with its measured effect.", "",
            "- Targets (one object per task, given to all three planners and the scoring): "
            "wrist = object + grasp offset (1-1, 1-3, 2-1, 2-3, 3-1, 3-2), glass + pour offset "
            "(2-2), the scene's mouth point (1-2), the rest posture's own wrist point (1-4, "
            "2-4, 3-3). Orientation: palm normal x_H → +y_B (1-1, 1-3, 2-1, 2-3; eq. 29), "
            "thumb side y_H → +y_B (3-1, 3-2; eq. 30), palm normal → "
            f"{mouth_txt} (1-2), the rest posture's palm normal (rest), and for 2-2 the palm "
            f"pronated {ep.pour_pronation_deg:g}° from +y_B for the planners that need a "
            "direction (2-2 is scored by β).",
            "- Position error (eq. 27): the Euclidean wrist–target distance, success ≤ "
            f"{ep.thresholds.position_mm:g} mm; the printed ½·distance is reported beside it "
            "(`eq27_half`).",
            "- Orientation error (eqs 28–30), success ≤ π/12: 1-1, 2-1 the angle between the "
            "palm normal x_H and +y_B (eq. 29, X_ee = x_H); 3-1, 3-2 the angle between the "
            "thumb side y_H and +y_B (eq. 30, Z_ee read as the thumb side). Secondary, never "
            "the criterion: uprightness (y_H vs +z_B) for 1-1/2-1, palm down (x_H vs −z_B) and "
            "the distal-axis reading (z_H vs +y_B) for 3-1/3-2.",
            f"- 2-2 (eqs 31–34): bottle tip = wrist + R_H · ({tip}) m (x_H, y_H, z_H; "
            f"{_tip_source(summary)}); position error = horizontal (x_B, y_B) distance tip ↔ "
            f"glass, success ≤ {ep.thresholds.pour_position_mm:g} mm (the printed x–z distance "
            f"to the rim centre, rim {ep.glass_height_m:g} m above the glass base, beside it as "
            "`eq31_xz`); tilt β = π/2 − acos(x_H·y_B) (eq. 34), orientation error |β| "
            f"(eq. 32, β_t = 0), success |β| ≤ {ep.thresholds.pour_tilt_deg[1]:g}°; β ∈ "
            f"[{ep.thresholds.pour_tilt_deg[0]:g}°, {ep.thresholds.pour_tilt_deg[1]:g}°] "
            "beside it (`eq32_signed_beta`).",
            "- PhJL (eq. 35): max-norm over joints at every sample (PhJL ≤ 1 ⇔ every joint in "
            "its physiological range), the maximum over the whole chain for success; the "
            "Euclidean norm beside it (`eq35_euclidean`).",
            f"- Baselines: eq. 19 path with D = each subtask's DMP τ; IK inverse Jacobian with "
            f"K = {ep.ik_gain_position:g}/{ep.ik_gain_orientation:g} s⁻¹ at {ep.rate_hz:g} Hz "
            f"on the wrist and the target hand axis (no anthropomorphic term, no limit "
            f"handling); IK swivel with γ = {ep.swivel_deg:g}° fixed a priori, wPS from eqs "
            "24–25 generalised to the target hand axis. Each choice and its source: "
            "`pipeline/evaluate/baselines.py`.",
            "- Every task is planned as its chain of subtasks, each starting from the previous "
            "one's end; the first from the rest posture.", ""]
    return out


REPORT_SECTIONS = (
    _section_intro,
    _section_readings,
    _section_failures,
    _section_executability,
    _section_feasibility,
    _section_adaptation,
    _section_baseline_variants,
    _section_paper_gaps,
    _section_comparative_analysis,
    _section_statistics,
    _section_gca_table,
    _section_cycle_times,
    _section_definitions,
)


def markdown(summary: dict, stats: pd.DataFrame, figures: dict[str, Path], reports_dir: Path,
             gca_trial: pd.DataFrame, params) -> str:
    """`reports/report.md`: tables with the paper's numbers beside ours, figures, definitions
    (one function per section, in `REPORT_SECTIONS` order)."""
    r = ReportInputs(summary, stats, figures, reports_dir, gca_trial, params)
    return "\n".join(line for section in REPORT_SECTIONS for line in section(r))
