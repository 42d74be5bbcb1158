"""Stage `evaluate`: the paper's comparative analysis (CA) and GCA-sim (section 2.6.2, 3).

Reads the runtime planner's inputs (``data/fit/basis.parquet``, ``data/models/networks.pt``,
``<paths.recordings>/scene/``), the volunteer's demonstrations (``data/fit/dmp.parquet``, and
``<paths.recordings>/truth/`` when the recordings are simulated), and for every task builds **one**
`pipeline.core.targets.Targets` object per subject batch, which the DMP planner, both IK baselines
and the scoring all receive. It plans every evaluation position of every task as its chain of
subtasks (CA on the 0.30/0.30 m subject with the three methods; GCA-sim with the DMP planner for
the 25 arm sizes, and the DMP planner again with 0, 1, 2 adaptation loops), scores them with the
paper's indices as printed (`pipeline.evaluate.indices`, alternative readings beside), checks every
plan for executability on the NESM (`pipeline.planner.executability`), sweeps where the printed
orientation thresholds can be met at all (`core.targets.orientation_sweep`), scores the
demonstrations with the same code, tests the differences (Wilcoxon, Bonferroni), times one plan
call per method, and writes:

- ``reports/evaluation.json``  ``dvc metrics``: success, executability, readings, errors, timing
- ``reports/evaluate.json``    the stage's own run figures (counts, wall times)
- ``reports/eval_positions.csv`` / ``reports/gca_positions.csv``  per position, for ``dvc plots``
- ``reports/evaluate_stats.csv``  the Wilcoxon tests
- ``reports/report.md`` + ``reports/figures/*.png``
- ``reports/rerun/evaluate.rrd``
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from pipeline.core import kinematics as kin
from pipeline.core import targets as tg
from pipeline.core.atomic import atomic_write_text
from pipeline.core.logs import progress
from pipeline.core.params import Paths, stage_sections
from pipeline.core.schema import read_json_object, read_parquet_table
from pipeline.core.stage_cli import start_stage
from pipeline.core.tasks import OBJECT_COLUMNS, SUBTASKS, TASKS
from pipeline.evaluate import baselines as bl
from pipeline.evaluate import indices as mt
from pipeline.evaluate import methods, report
from pipeline.evaluate.errors import EvaluateInputError
from pipeline.evaluate.params import SECTIONS
from pipeline.evaluate.recording import record
from pipeline.planner import executability as ex
from pipeline.planner.build import planner_from_params
from pipeline.planner.params import SECTIONS as PLANNER_SECTIONS
from pipeline.planner.rest import rest_posture_from_params

STAGE = "evaluate"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "subject", "limits", "planner", "executability", "evaluate", "rerun", "paths")
# The subtask timed for the cycle time of each task (one plan call = one subtask).
TIMED_SUBTASKS = ("1-1", "2-1", "3-1")
# Subtasks whose orientation threshold the feasibility sweep checks (the paper's scored
# orientations, eqs 29-30) and the mouth's palm-left of eq. 25 (which the targets do not use).
SWEPT = {"1-1": ("palm", "1-1"), "2-1": ("palm", "2-1"), "3-1": ("thumb", "3-1"),
         "3-2": ("thumb", "3-2"), "1-2 (eq. 25)": ("palm", "1-2")}

log = logging.getLogger(f"pipeline.{STAGE}")


def _read_parquet(path: Path, columns: list[str]) -> pd.DataFrame:
    return read_parquet_table(path, columns, EvaluateInputError)


def _optional(path: Path, columns: list[str]) -> pd.DataFrame | None:
    return _read_parquet(path, columns) if path.is_file() else None


def load_inputs(paths: Paths) -> dict:
    """Every input of the stage, validated at the boundary."""
    scene_dir = paths["recordings"] / "scene"
    scene = read_json_object(scene_dir / "scene.json", EvaluateInputError)
    obj_cols = list(OBJECT_COLUMNS)
    positions = _read_parquet(
        scene_dir / "eval_positions.parquet", ["task", "position_index", *obj_cols]
    )
    subjects = _read_parquet(
        scene_dir / "gca_subjects.parquet", ["subject_id", "upper_arm_m", "forearm_m"]
    )
    basis = _read_parquet(paths["fit"] / "basis.parquet", ["subtask", "joint", "tau"])
    demos = _optional(paths["fit"] / "dmp.parquet",
                      ["trial_id", "task", "position_index", "subtask", "joint", "q0", "g"])
    train_positions = _optional(scene_dir / "train_positions.parquet",
                                ["task", "position_index", *obj_cols])
    truth_dir = paths["recordings"] / "truth"
    truth_joints = _optional(truth_dir / "joints.parquet", ["trial_id", "t", *kin.JOINTS])
    truth_bounds = _optional(truth_dir / "boundaries.parquet",
                             ["trial_id", "subtask", "t_start", "t_end"])
    trials_path = paths["recordings"] / "trials.csv"
    trials = pd.read_csv(trials_path) if trials_path.is_file() else None
    nets_path = paths["models"] / "networks.pt"
    if not nets_path.is_file():
        raise EvaluateInputError(f"{nets_path}: not found (run `train` first)")
    # Anything read from disk is untrusted: tensors and plain containers only, no pickled code.
    networks = torch.load(nets_path, map_location="cpu", weights_only=True)
    return {
        "scene": scene,
        "positions": positions,
        "subjects": subjects,
        "basis": basis,
        "demos": demos,
        "networks": networks,
        "train_positions": train_positions,
        "trials": trials,
        "truth_joints": truth_joints,
        "truth_bounds": truth_bounds,
    }


def _volunteer_arms(params, trial_ids: pd.Series, trials: pd.DataFrame | None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Arm lengths (n,) [m] of the demonstrating volunteer per trial (trials.csv, else params)."""
    ua = np.full(len(trial_ids), params.subject.upper_arm_m)
    fa = np.full(len(trial_ids), params.subject.forearm_m)
    if trials is not None and {"trial_id", "upper_arm_m", "forearm_m"} <= set(trials.columns):
        arms = pd.DataFrame({"trial_id": trial_ids.to_numpy()}).merge(trials, on="trial_id",
                                                                      how="left")
        ua = arms["upper_arm_m"].fillna(params.subject.upper_arm_m).to_numpy(float)
        fa = arms["forearm_m"].fillna(params.subject.forearm_m).to_numpy(float)
    return ua, fa


def _goals(demos: pd.DataFrame, subtask: str) -> pd.DataFrame:
    """The fitted DMP goal posture g of every demonstration of `subtask`, one row per trial."""
    rows = demos[demos["subtask"] == subtask]
    return rows.pivot_table(index=["trial_id", "position_index"], columns="joint",
                            values="g").reset_index()


def bottle_tip(params, inputs: dict) -> tuple[np.ndarray, dict]:
    """The bottle tip in the hand frame (3,) [m]: params, else calibrated on the volunteer's
    demonstrated pours (the DMP goal posture of every 2-2 demonstration and its glass)."""
    ep = params.evaluate
    if ep.bottle_tip_in_hand_m is not None:
        return np.asarray(ep.bottle_tip_in_hand_m, float), {"source": "params"}
    demos, train = inputs["demos"], inputs["train_positions"]
    if demos is None or train is None:
        raise EvaluateInputError(
            "evaluate.bottle_tip_in_hand_m is null and data/fit/dmp.parquet "
            "or <paths.recordings>/scene/train_positions.parquet is missing"
        )
    pours = _goals(demos, "2-2")
    if pours.empty:
        raise EvaluateInputError(
            "data/fit/dmp.parquet: no subtask 2-2 rows to calibrate the bottle tip on"
        )
    glass = pours.merge(train[train["task"] == "pour"], on="position_index", how="left")
    ua, fa = _volunteer_arms(params, pours["trial_id"], inputs["trials"])
    pose = kin.forward_kinematics(pours[list(kin.JOINTS)].to_numpy(float), ua, fa)
    tip, residual = mt.calibrate_bottle_tip(
        pose.wrist, pose.hand, glass[["glass_x", "glass_y", "glass_z"]].to_numpy(float)
    )
    info = {
        "source": "demonstrations",
        "n_pours": len(pours),
        "residual_mm_median": round(1e3 * float(np.median(residual)), 3),
        "residual_mm_max": round(1e3 * float(np.max(residual)), 3),
    }
    return tip, info


def mouth_palm(params, inputs: dict) -> tuple[np.ndarray, dict]:
    """The palm-normal target at the mouth (3,): params, else the mean palm normal of the
    volunteer's demonstrated 1-2 goal postures (with the volunteer's arm)."""
    ep = params.evaluate
    if ep.mouth_palm is not None:
        d = np.asarray(ep.mouth_palm, float)
        return d / np.linalg.norm(d), {"source": "params"}
    demos = inputs["demos"]
    goals = _goals(demos, "1-2") if demos is not None else pd.DataFrame()
    if goals.empty:
        raise EvaluateInputError("evaluate.mouth_palm is null and data/fit/dmp.parquet has no "
                                 "subtask 1-2 goals to take the demonstrated palm from")
    ua, fa = _volunteer_arms(params, goals["trial_id"], inputs["trials"])
    normals = kin.forward_kinematics(goals[list(kin.JOINTS)].to_numpy(float), ua, fa).palm_normal
    d = tg.mean_direction(normals)
    spread = np.rad2deg(tg.angle_between(normals, d))
    info = {"source": "demonstrations", "n": len(goals),
            "deg_from_mean_median": round(float(np.median(spread)), 3),
            "deg_from_mean_max": round(float(np.max(spread)), 3),
            "deg_from_palm_left": round(float(np.rad2deg(tg.angle_between(d, tg.LEFT))), 3)}
    return d, info


def task_objects(positions: pd.DataFrame, task_id: str) -> dict[str, np.ndarray]:
    rows = positions[positions["task"] == task_id].sort_values("position_index")
    return {o: rows[[f"{o}_{a}" for a in "xyz"]].to_numpy(float) for o in TASKS[task_id].objects}


def dmp_subtask_planner(planner, targets: tg.Targets, objects: dict[str, np.ndarray]
                        ) -> mt.SubtaskPlanner:
    """The runtime planner as a `indices.SubtaskPlanner` for the B rows of `targets`.

    The planner adapts to the wrist points of `targets` (passed in, `Planner.plan_subtask`) and
    its fixed hand orientations must be those of `targets`: its own map of the context (what the
    exported planner uses) is checked against the object, so the evaluated and the exported
    planner, the baselines and the scoring cannot have different targets.
    """
    n_pos = len(targets)
    task = TASKS[targets.task]
    ctx = np.zeros((n_pos, 6))
    for j, obj in enumerate(task.objects):
        ctx[:, 3 * j: 3 * j + 3] = objects[obj]
    ctx_t = torch.as_tensor(ctx, dtype=torch.float64)
    arm_t = torch.as_tensor(np.stack([targets.upper_arm, targets.forearm], -1),
                            dtype=torch.float64)
    for sub in task.subtasks:
        if sub.id not in planner.subtasks:
            raise EvaluateInputError(f"data/models/networks.pt: no network for subtask {sub.id}")
        i = planner.subtasks.index(sub.id)
        t = targets[sub.id]
        if float(planner.adapt[i]) > 0:
            own = planner.target(torch.full((n_pos,), i), ctx_t).numpy()
            if not np.allclose(own, t.wrist, atol=1e-9):
                raise EvaluateInputError(f"subtask {sub.id}: the planner's wrist targets differ "
                                         "from the scoring's (scene.json vs core.targets)")
        fixed = tg.fixed_orientation(sub.id)
        if fixed is not None and (float(planner.palm_fix[i]) != 1.0
                                  or not np.allclose(planner.palm_dir[i].numpy(), fixed[1])
                                  or bool(planner.palm_axis[i]) != (fixed[0] == "thumb")
                                  or t.axis != fixed[0]
                                  or not np.allclose(t.direction, fixed[1])):
            raise EvaluateInputError(f"subtask {sub.id}: the planner's orientation target "
                                     "differs from the scoring's")

    def plan(subtask_id: str, q_start: np.ndarray) -> mt.PlannedSubtask:
        i = planner.subtasks.index(subtask_id)
        q0 = torch.as_tensor(q_start, dtype=torch.float64)
        wrist = torch.as_tensor(targets[subtask_id].wrist, dtype=torch.float64)
        with torch.no_grad():
            q = planner.plan_subtask(i, ctx_t, arm_t, q0, target=wrist)
        n = int(planner.n_valid[i])
        return mt.PlannedSubtask(q=q.numpy(), n_valid=np.full(n_pos, n),
                                 failure=np.full(n_pos, "", dtype=str),
                                 dt=1.0 / planner.rate_hz)

    return plan


@contextlib.contextmanager
def adaptation_loops(planner, loops: int | None) -> Iterator[None]:
    """Temporarily plan with `loops` adaptation loops (None: the planner's own)."""
    saved = planner.loops
    if loops is not None:
        planner.loops = int(loops)
    try:
        yield
    finally:
        planner.loops = saved


@dataclass(frozen=True)
class RunResult:
    planned: dict[str, mt.PlannedSubtask]
    per_sub: pd.DataFrame
    per_trial: pd.DataFrame
    wall_s: float


class Context:
    """What every evaluation run shares (built once in `main`)."""

    def __init__(self, params, inputs: dict, planner) -> None:
        ep = params.evaluate
        self.params = params
        self.inputs = inputs
        self.scene = inputs["scene"]
        self.geometry = tg.Geometry.from_scene(self.scene)
        self.positions = inputs["positions"]
        self.planner = planner
        self.physiological = params.limits.physiological_deg.as_array_rad()
        self.mechanical = params.limits.mechanical_deg.as_array_rad()
        th = ep.thresholds
        self.thresholds = mt.SuccessThresholds(
            position_m=th.position_mm / 1e3,
            orientation_rad=float(np.deg2rad(th.orientation_deg)),
            pour_position_m=th.pour_position_mm / 1e3,
            pour_tilt_rad=tuple(float(v) for v in np.deg2rad(th.pour_tilt_deg)),
            phjl_max=th.phjl_max,
        )
        self.settings = bl.BaselineSettings(
            rate_hz=ep.rate_hz,
            gain_position=ep.ik_gain_position,
            gain_orientation=ep.ik_gain_orientation,
            max_condition=ep.ik_max_condition,
            swivel=float(np.deg2rad(ep.swivel_deg)),
            physiological_rad=self.physiological,
        )
        self.pour_pronation = float(np.deg2rad(ep.pour_pronation_deg))
        self.tip_in_hand, self.tip_info = bottle_tip(params, inputs)
        self.mouth_palm, self.mouth_info = mouth_palm(params, inputs)
        self.rest_q = rest_posture_from_params(params, inputs["demos"])
        self.exec_limits = ex.limits_from_params(params)
        self.body = ex.body_from_params(params)
        self.durations = {
            s: (
                ep.duration_s
                if ep.duration_s is not None
                else float(planner.tau[planner.subtasks.index(s)])
            )
            for s in planner.subtasks
        }

    def targets(self, task_id: str, objects: dict[str, np.ndarray], upper_arm: np.ndarray,
                forearm: np.ndarray) -> tg.Targets:
        """The one Targets object of a task at B rows that every planner and the scoring get."""
        return tg.build_targets(task_id, objects, self.geometry, self.rest_q, upper_arm,
                                forearm, self.mouth_palm, self.pour_pronation, self.tip_in_hand)

    def ca_tasks(self, tasks: Iterable[str] = TASKS
                 ) -> Iterator[tuple[str, dict[str, np.ndarray], int, tg.Targets]]:
        """(task, objects, positions, targets) of each task with evaluation positions, on the
        CA subject (paper 2.6.2.1)."""
        ca = self.params.evaluate.ca_subject
        for task_id in tasks:
            objects = task_objects(self.positions, task_id)
            n_pos = len(next(iter(objects.values())))
            if n_pos == 0:
                continue
            yield task_id, objects, n_pos, self.targets(
                task_id, objects, np.full(n_pos, ca.upper_arm_m), np.full(n_pos, ca.forearm_m))

    def planner_for(self, method: str, targets: tg.Targets, objects) -> mt.SubtaskPlanner:
        """The planner of `method` (`methods` table; an unknown name raises) for `targets`."""
        if method == methods.DMP:
            return dmp_subtask_planner(self.planner, targets, objects)
        return methods.subtask_planner(method, targets, self.durations, self.settings)

    def executability(self, planned: dict[str, mt.PlannedSubtask], targets: tg.Targets
                      ) -> dict[str, ex.Executability]:
        """`planner.executability` of every subtask of a chain (start = the previous end)."""
        out = {}
        q_start = targets.rest_q
        for sid, p in planned.items():
            out[sid] = ex.executability(p.q, p.n_valid, p.dt, q_start, targets.upper_arm,
                                        targets.forearm, self.exec_limits, self.body,
                                        self.params.evaluate.torque_stride)
            q_start = mt.last_valid(p.q, p.n_valid)
        return out

    def run(self, method: str, targets: tg.Targets, objects, loops: int | None = None,
            check_execution: bool = True) -> RunResult:
        """Plan, score and (optionally) check the executability of one method on one task."""
        plan = self.planner_for(method, targets, objects)
        start = time.perf_counter()
        with adaptation_loops(self.planner, loops if method == methods.DMP else None):
            planned = mt.run_task_chain(targets.task, plan, targets.rest_q)
        wall = time.perf_counter() - start
        per_sub, per_trial = mt.score_task(planned, targets, self.physiological,
                                           self.mechanical, self.thresholds,
                                           self.params.evaluate.glass_height_m)
        if check_execution:
            per_sub, per_trial = attach_executability(per_sub, per_trial,
                                                      self.executability(planned, targets))
        return RunResult(planned, per_sub, per_trial, wall)


def attach_executability(per_sub: pd.DataFrame, per_trial: pd.DataFrame,
                         results: dict[str, ex.Executability]
                         ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Executability columns per (position, subtask) and per trial (every subtask executable;
    worst torque margin per joint over the chain)."""
    per_sub = per_sub.copy()
    frames = []
    for sid, r in results.items():
        cols = {f"exec_{c}": getattr(r, c) for c in ex.CONDITIONS}
        cols.update({"executable": r.executable, "exec_reason": r.reason,
                     "end_speed_rad_s": r.end_speed, "peak_speed_ratio": r.peak_speed_ratio})
        for j, joint in enumerate(kin.JOINTS):
            cols[f"peak_torque_{joint}_nm"] = r.peak_torque[:, j]
            cols[f"torque_margin_{joint}_nm"] = r.torque_margin[:, j]
        frame = pd.DataFrame(cols)
        frame.insert(0, "subtask", sid)
        frame.insert(0, "position_index", np.arange(len(frame)))
        frames.append(frame)
    table = pd.concat(frames, ignore_index=True)
    per_sub = per_sub.merge(table, on=["position_index", "subtask"], how="left",
                            validate="one_to_one")
    trial = per_trial.copy()
    n = len(trial)
    stacked = np.stack([r.executable for r in results.values()])  # (S, B)
    trial["executable"] = stacked.all(axis=0)
    reasons = [[] for _ in range(n)]
    for sid, r in results.items():
        for i in np.flatnonzero(~r.executable):
            reasons[i].append(f"{sid}: {r.reason[i]}")
    trial["exec_reason"] = ["; ".join(x) for x in reasons]
    for c in ex.CONDITIONS:
        trial[f"exec_{c}"] = np.stack([getattr(r, c) for r in results.values()]).all(axis=0)
    for j, joint in enumerate(kin.JOINTS):
        trial[f"peak_torque_{joint}_nm"] = np.max(
            np.stack([r.peak_torque[:, j] for r in results.values()]), axis=0)
        trial[f"torque_margin_{joint}_nm"] = np.min(
            np.stack([r.torque_margin[:, j] for r in results.values()]), axis=0)
    trial["success_and_executable"] = trial["success"] & trial["executable"]
    return per_sub, trial


def _annotate(df: pd.DataFrame, objects: dict, task_id: str, **cols) -> pd.DataFrame:
    first = objects[TASKS[task_id].objects[0]]
    idx = df["position_index"].to_numpy()
    df = df.copy()
    for k, v in cols.items():
        df.insert(0, k, v)
    df["object_x"] = first[idx, 0]
    df["object_y"] = first[idx, 1]
    return df


def evaluate_ca(ctx: Context) -> tuple[pd.DataFrame, pd.DataFrame, dict, dict]:
    """CA: the three methods on the CA subject at every evaluation position, each task's one
    `Targets` object given to all three planners and the scoring."""
    subs, trials, walls, kept = [], [], {}, {}
    for task_id, objects, n_pos, targets in ctx.ca_tasks(
            progress(TASKS, desc="CA tasks", total=len(TASKS))):
        planned_all, task_trials = {}, []
        for method in methods.names():
            res = ctx.run(method, targets, objects)
            walls[f"{task_id}/{method}"] = res.wall_s
            planned_all[method] = res.planned
            tags = {"method": method, "task": task_id, "subject_id": "ca", "analysis": "ca",
                    "loops": ctx.planner.loops if method == methods.DMP else -1}
            subs.append(_annotate(res.per_sub, objects, task_id, **tags))
            task_trials.append(_annotate(res.per_trial, objects, task_id, **tags))
            log.info("CA %s %s: %d positions, success %.1f %%, executable %.1f %%, %.1f s",
                     task_id, method, n_pos, mt.success_rate(res.per_trial["success"]),
                     mt.success_rate(res.per_trial["executable"]), res.wall_s)
        trials.extend(task_trials)
        # Keep the trajectories of the positions the recording shows, drop the rest.
        picks = _sample_positions(
            pd.concat(task_trials), task_id,
            ctx.params.evaluate.rerun_cases_per_task if ctx.params.rerun.enabled else 0,
        )
        for method, planned in planned_all.items():
            kept[(task_id, method)] = {
                sid: mt.PlannedSubtask(p.q[picks], p.n_valid[picks], p.failure[picks], p.dt)
                for sid, p in planned.items()
            }
        kept[(task_id, "positions")] = picks
        kept[(task_id, "targets")] = targets
    return pd.concat(subs, ignore_index=True), pd.concat(trials, ignore_index=True), walls, kept


def evaluate_ca_loops(ctx: Context) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The DMP planner on the CA subject with each of `evaluate.adaptation_loops` loops other
    than the default (the default's rows come from `evaluate_ca`)."""
    subs, trials = [], []
    for loops in ctx.params.evaluate.adaptation_loops:
        if loops == ctx.planner.loops:
            continue
        for task_id, objects, _, targets in ctx.ca_tasks():
            res = ctx.run(methods.DMP, targets, objects, loops=loops)
            tags = {"method": methods.DMP, "task": task_id, "subject_id": "ca", "analysis": "ca",
                    "loops": loops}
            subs.append(_annotate(res.per_sub, objects, task_id, **tags))
            trials.append(_annotate(res.per_trial, objects, task_id, **tags))
    if not subs:
        return pd.DataFrame(), pd.DataFrame()
    return pd.concat(subs, ignore_index=True), pd.concat(trials, ignore_index=True)


def evaluate_gca(ctx: Context, subjects: pd.DataFrame, loops: int | None = None,
                 check_execution: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """GCA-sim: the DMP planner (with `loops` adaptation loops, default the planner's) for
    every arm size at every position."""
    per_batch = ctx.params.evaluate.gca_subjects_per_batch
    subs, trials = [], []
    batches = [subjects.iloc[i: i + per_batch] for i in range(0, len(subjects), per_batch)]
    n_loops = ctx.planner.loops if loops is None else loops
    for batch in progress(batches, desc=f"GCA-sim subjects ({n_loops} loops)",
                          total=len(batches)):
        for task_id in TASKS:
            objects = task_objects(ctx.positions, task_id)
            n_pos = len(next(iter(objects.values())))
            if n_pos == 0:
                continue
            k = len(batch)
            tiled = {o: np.tile(p, (k, 1)) for o, p in objects.items()}
            ua = np.repeat(batch["upper_arm_m"].to_numpy(float), n_pos)
            fa = np.repeat(batch["forearm_m"].to_numpy(float), n_pos)
            targets = ctx.targets(task_id, tiled, ua, fa)
            res = ctx.run(methods.DMP, targets, tiled, loops=loops, check_execution=check_execution)
            sid = np.repeat(batch["subject_id"].to_numpy(str), n_pos)
            first = objects[TASKS[task_id].objects[0]]
            for df, out in ((res.per_sub, subs), (res.per_trial, trials)):
                # score_task numbers rows 0..k·n_pos−1; map back to (subject, position).
                flat = df["position_index"].to_numpy()
                df = df.assign(
                    position_index=flat % n_pos,
                    object_x=first[flat % n_pos, 0],
                    object_y=first[flat % n_pos, 1],
                    upper_arm_m=ua[flat],
                    forearm_m=fa[flat],
                    subject_id=sid[flat],
                    task=task_id,
                    method=methods.DMP,
                    analysis="gca",
                    loops=n_loops,
                )
                out.append(df)
    return pd.concat(subs, ignore_index=True), pd.concat(trials, ignore_index=True)


# Diagnostic variants of what the baselines are given (never the scoreboard). The variants
# change only unscored wrist points and the hand axes/directions given; eq. 36's conditions use
# the scored wrist points (unchanged) and the paper's literal indices (independent of the axis
# a planner was given), so scoring a variant run against its own targets applies exactly the
# scoreboard's criterion.
VARIANTS = {
    "former_targets": "rest = the scene's rest point with the palm down, mouth palm = +y "
                      "(eq. 25): the targets this project gave the baselines before issue 15",
    "eq24_25_palms": "the palm constraints of eqs 24-25 as printed: palm left for drinking "
                     "(mouth included), palm down for pouring (2-2) and the sphere (3-1, 3-2) "
                     "and at rest",
}


def variant_targets(ctx: Context, targets: tg.Targets, name: str) -> tg.Targets:
    """`targets` with what the baselines are given changed as `VARIANTS[name]` says."""
    subs = dict(targets.subtasks)
    n = len(targets)
    for sid, t in targets.subtasks.items():
        rule = SUBTASKS[sid].orientation
        axis, direction, wrist = t.axis, t.direction, t.wrist
        if name == "former_targets":
            if rule == "rest":
                wrist = np.tile(ctx.geometry.rest_point, (n, 1))
                axis, direction = "palm", np.tile(tg.DOWN, (n, 1))
            elif rule == "mouth":
                axis, direction = "palm", np.tile(tg.LEFT, (n, 1))
        elif name == "eq24_25_palms":
            palm = tg.LEFT if SUBTASKS[sid].task == "drink" and rule != "rest" else tg.DOWN
            axis, direction = "palm", np.tile(palm, (n, 1))
        else:
            raise ValueError(f"unknown variant {name!r}")
        subs[sid] = tg.SubtaskTarget(sid, wrist, axis, direction, t.glass, t.tip_in_hand)
    return tg.Targets(targets.task, targets.upper_arm, targets.forearm, targets.rest_q, subs)


def evaluate_variants(ctx: Context) -> pd.DataFrame:
    """CA success (eq. 36, primary) of both baselines given `VARIANTS`' targets instead: what
    the choice of the targets they are given does to their numbers."""
    rows = []
    for task_id, _, _, targets in ctx.ca_tasks():
        for name in VARIANTS:
            given = variant_targets(ctx, targets, name)
            for method in methods.baseline_names():
                plan = methods.subtask_planner(method, given, ctx.durations, ctx.settings)
                planned = mt.run_task_chain(task_id, plan, targets.rest_q)
                _, trial = mt.score_task(planned, given, ctx.physiological, ctx.mechanical,
                                         ctx.thresholds, ctx.params.evaluate.glass_height_m,
                                         readings=(mt.PRIMARY,))
                rows.append(pd.DataFrame({"variant": name, "method": method, "task": task_id,
                                          "success": trial["success"].to_numpy()}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


def _wrist_points(ctx: Context, targets: tg.Targets, label: str) -> np.ndarray:
    return targets[SWEPT[label][1]].wrist


def feasibility(ctx: Context, subjects: pd.DataFrame) -> pd.DataFrame:
    """Where the printed orientation thresholds can be met at all: for every evaluation
    position, subject (CA and GCA) and swept subtask, the smallest orientation error any
    posture inside (a) the mechanical ∩ physiological ranges and (b) the mechanical ranges
    reaches (`core.targets.orientation_sweep` over swivel angle and wPS), and for the CA
    subject the joint limit that binds. GCA-sim subjects: (a) only, scored orientations only,
    on a grid of a quarter of the swivel steps."""
    ep = ctx.params.evaluate
    both = kin.intersect_ranges(ctx.mechanical, ctx.physiological)
    thr = ctx.thresholds.orientation_rad
    ca = ep.ca_subject
    arms = [("ca", ca.upper_arm_m, ca.forearm_m)] + [
        (str(r.subject_id), float(r.upper_arm_m), float(r.forearm_m))
        for r in subjects.itertuples()]
    rows = []
    for subject_id, ua, fa in progress(arms, desc="feasibility sweep", total=len(arms)):
        for label, (axis, sid) in SWEPT.items():
            if subject_id != "ca" and label != sid:
                continue  # GCA-sim: the scored orientations only
            task_id = SUBTASKS[sid].task
            objects = task_objects(ctx.positions, task_id)
            n_pos = len(next(iter(objects.values())))
            if n_pos == 0:
                continue
            targets = ctx.targets(task_id, objects, np.full(n_pos, ua), np.full(n_pos, fa))
            wrist = _wrist_points(ctx, targets, label)
            grid = ep.feasibility_swivel_grid if subject_id == "ca" else \
                max(36, ep.feasibility_swivel_grid // 4)
            err_both = tg.orientation_sweep(wrist, axis, tg.LEFT, ua, fa, both, grid).best()[0]
            err_mech = (tg.orientation_sweep(wrist, axis, tg.LEFT, ua, fa, ctx.mechanical,
                                             grid).best()[0]
                        if subject_id == "ca" else np.full(n_pos, np.nan))
            frame = pd.DataFrame({"subject_id": subject_id, "upper_arm_m": ua, "forearm_m": fa,
                                  "task": task_id, "subtask": label,
                                  "position_index": np.arange(n_pos),
                                  "min_err_rad": err_both, "min_err_mech_rad": err_mech,
                                  "feasible": err_both <= thr,
                                  "feasible_mech": err_mech <= thr})
            if subject_id == "ca":
                frame["binding"] = tg.binding_joint(wrist, axis, tg.LEFT, ua, fa, both, thr)
            rows.append(frame)
    return pd.concat(rows, ignore_index=True)


def _truth_end_postures(inputs: dict) -> pd.DataFrame | None:
    """The true joints at every subtask's end (truth boundaries, joints interpolated)."""
    joints, bounds = inputs["truth_joints"], inputs["truth_bounds"]
    if joints is None or bounds is None:
        return None
    rows = []
    for trial_id, group in joints.groupby("trial_id", sort=False):
        t = group["t"].to_numpy(float)
        q = group[list(kin.JOINTS)].to_numpy(float)
        b = bounds[bounds["trial_id"] == trial_id]
        for r in b.itertuples():
            end = [np.interp(r.t_end, t, q[:, j]) for j in range(5)]
            rows.append({"trial_id": trial_id, "subtask": r.subtask,
                         **dict(zip(kin.JOINTS, end, strict=True))})
    return pd.DataFrame(rows)


def score_demonstrations(ctx: Context, feasible_train: pd.DataFrame | None) -> dict:
    """The volunteer's demonstrations scored by the same code against the same targets (built
    for the volunteer's arm at the training positions): the simulated demonstrator's true end
    postures (``truth``) and the DMP goals the fit extracted from the recordings (``fitted``);
    per scored subtask the share meeting eq. 36's position and orientation thresholds, overall
    and at the positions where the feasibility sweep says the orientation threshold can be met
    inside the NESM's ranges."""
    inputs = ctx.inputs
    demos, train, trials = inputs["demos"], inputs["train_positions"], inputs["trials"]
    if train is None:
        return {}
    params = ctx.params
    sources = {}
    truth = _truth_end_postures(inputs)
    if truth is not None and trials is not None:
        sources["truth"] = truth.merge(trials[["trial_id", "task", "position_index"]],
                                       on="trial_id", how="inner")
    if demos is not None:
        sources["fitted"] = demos.pivot_table(
            index=["trial_id", "task", "position_index", "subtask"], columns="joint",
            values="g").reset_index()
    th = ctx.thresholds
    out: dict = {}
    for name, table in sources.items():
        out[name] = {}
        for task_id, task in TASKS.items():
            tt = table[table["task"] == task_id][["trial_id", "position_index"]]
            tt = tt.drop_duplicates("trial_id")
            if tt.empty:
                continue
            pos = tt.merge(train[train["task"] == task_id], on="position_index", how="left")
            objects = {o: pos[[f"{o}_{a}" for a in "xyz"]].to_numpy(float)
                       for o in task.objects}
            ua, fa = _volunteer_arms(params, pos["trial_id"], trials)
            targets = ctx.targets(task_id, objects, ua, fa)
            for sub in task.subtasks:
                if not sub.scored:
                    continue
                g = pos[["trial_id", "position_index"]].merge(
                    table[table["subtask"] == sub.id][["trial_id", *kin.JOINTS]],
                    on="trial_id", how="left")
                have = g[list(kin.JOINTS)].notna().all(axis=1).to_numpy()
                if not have.any():
                    continue
                q_end = g[list(kin.JOINTS)].to_numpy(float)[have, None, :]
                sc = mt.score_subtask(q_end, np.ones(int(have.sum()), dtype=int),
                                      targets[sub.id].rows(have), ua[have], fa[have],
                                      ctx.physiological, ctx.mechanical,
                                      params.evaluate.glass_height_m)
                if sub.orientation == "pour":
                    ok = ((np.abs(sc["pour_tilt_rad"]) <= th.pour_tilt_rad[1])
                          & (sc["position_err_mm"] <= 1e3 * th.pour_position_m))
                else:
                    ok = ((sc["orientation_err_rad"] <= th.orientation_rad)
                          & (sc["position_err_mm"] <= 1e3 * th.position_m))
                entry = {
                    "n": int(have.sum()),
                    "position_err_mm_median": round(float(np.nanmedian(sc["position_err_mm"])),
                                                    3),
                    "orientation_err_rad_median": round(
                        float(np.nanmedian(sc["orientation_err_rad"])), 4),
                    "orientation_err_rad_p95": round(
                        float(np.nanpercentile(sc["orientation_err_rad"], 95)), 4),
                    "end_phjl_max": round(float(np.nanmax(sc["phjl"])), 4),
                    "share_meeting_eq36_pct": round(100.0 * float(np.mean(ok)), 2),
                }
                if feasible_train is not None and sub.id in set(feasible_train["subtask"]):
                    f = feasible_train[feasible_train["subtask"] == sub.id].set_index(
                        "position_index")["feasible"]
                    feas = f.reindex(g["position_index"][have]).to_numpy(bool)
                    entry["n_at_feasible_positions"] = int(feas.sum())
                    entry["share_meeting_eq36_at_feasible_pct"] = (
                        round(100.0 * float(np.mean(ok[feas])), 2) if feas.any() else None)
                    entry["n_positions_infeasible"] = int((~f).sum())
                    entry["n_positions"] = len(f)
                out[name][sub.id] = entry
    return out


def feasibility_at_training_positions(ctx: Context) -> pd.DataFrame | None:
    """The feasibility sweep at the training positions for the volunteer's arm."""
    train = ctx.inputs["train_positions"]
    if train is None:
        return None
    both = kin.intersect_ranges(ctx.mechanical, ctx.physiological)
    ua, fa = ctx.params.subject.upper_arm_m, ctx.params.subject.forearm_m
    rows = []
    for label, (axis, sid) in SWEPT.items():
        if label != sid:
            continue
        task_id = SUBTASKS[sid].task
        pos = train[train["task"] == task_id].sort_values("position_index")
        if pos.empty:
            continue
        objects = {o: pos[[f"{o}_{a}" for a in "xyz"]].to_numpy(float)
                   for o in TASKS[task_id].objects}
        targets = ctx.targets(task_id, objects, np.full(len(pos), ua), np.full(len(pos), fa))
        err = tg.orientation_sweep(targets[sid].wrist, axis, tg.LEFT, ua, fa, both,
                                   ctx.params.evaluate.feasibility_swivel_grid).best()[0]
        rows.append(pd.DataFrame({"subtask": sid, "position_index": pos["position_index"],
                                  "min_err_rad": err,
                                  "feasible": err <= ctx.thresholds.orientation_rad}))
    return pd.concat(rows, ignore_index=True) if rows else None


def cycle_times(ctx: Context) -> dict[str, dict[str, float]]:
    """Median wall time of one plan call (one subtask, one position) per method [s]."""
    ca = ctx.params.evaluate.ca_subject
    repeats = ctx.params.evaluate.timing_repeats
    out: dict[str, dict[str, float]] = {m: {} for m in methods.names()}
    ua, fa = np.array([ca.upper_arm_m]), np.array([ca.forearm_m])
    for sub_id in TIMED_SUBTASKS:
        task_id = SUBTASKS[sub_id].task
        objects = {o: p[:1] for o, p in task_objects(ctx.positions, task_id).items()}
        if len(next(iter(objects.values()))) == 0:
            continue
        targets = ctx.targets(task_id, objects, ua, fa)
        for method in methods.names():
            plan = ctx.planner_for(method, targets, objects)
            timing = mt.cycle_time(
                lambda plan=plan, s=sub_id, q0=targets.rest_q: plan(s, q0),
                repeats,
                budget_s=ctx.params.evaluate.timing_budget_s,
            )
            out[method][sub_id] = timing["median_s"]
    return out


def statistics(ca_sub: pd.DataFrame, ca_trial: pd.DataFrame, alpha: float) -> pd.DataFrame:
    """Wilcoxon signed-rank DMP vs each baseline, paired per position, Bonferroni."""
    comparisons = []
    dmp = methods.DMP
    scored = ca_sub[ca_sub["scored"]]
    for (_task, sub_id), group in scored.groupby(["task", "subtask"], sort=False):
        wide = {m: g.sort_values("position_index") for m, g in group.groupby("method")}
        for metric in ("position_err_mm", "orientation_err_rad", "phjl"):
            for base in methods.baseline_names():
                if dmp in wide and base in wide:
                    comparisons.append(
                        (
                            f"{sub_id} {metric}: {dmp} vs {base}",
                            wide[dmp][metric].to_numpy(),
                            wide[base][metric].to_numpy(),
                        )
                    )
    for task_id, group in ca_trial.groupby("task", sort=False):
        wide = {m: g.sort_values("position_index") for m, g in group.groupby("method")}
        for base in methods.baseline_names():
            if dmp in wide and base in wide:
                comparisons.append(
                    (
                        f"{task_id} success: {dmp} vs {base}",
                        wide[dmp]["success"].to_numpy(float),
                        wide[base]["success"].to_numpy(float),
                    )
                )
    return mt.wilcoxon_bonferroni(comparisons, alpha)


# --- rerun ---------------------------------------------------------------------------------


def _sample_positions(ca_trial: pd.DataFrame, task_id: str, n: int) -> list[int]:
    """`n` distinct positions to show: the first failure of each method in turn (one not
    already picked), then positions spread over the rest."""
    rows = ca_trial[ca_trial["task"] == task_id]
    picks: list[int] = []
    for method in methods.names():  # the DMP first, then each baseline
        failed = rows[(rows["method"] == method) & ~rows["success"]]["position_index"]
        new = [int(p) for p in failed if int(p) not in picks]
        if new and len(picks) < n:
            picks.append(new[0])
    all_idx = np.sort(rows["position_index"].unique())
    rest = [int(p) for p in all_idx if int(p) not in picks]
    for i in np.linspace(0, len(rest) - 1, max(n - len(picks), 0)).astype(int):
        picks.append(rest[i])
    return sorted(picks)[:n]


# --- main ----------------------------------------------------------------------------------


def _finite(node):
    """The metrics tree with NaN/inf as null, so the JSON stays valid for every reader."""
    if isinstance(node, dict):
        return {k: _finite(v) for k, v in node.items()}
    if isinstance(node, list | tuple):
        return [_finite(v) for v in node]
    if isinstance(node, float | np.floating) and not np.isfinite(node):
        return None
    if isinstance(node, np.generic):
        return node.item()
    return node


def main(argv: list[str] | None = None) -> int:
    params, args = start_stage(
        STAGE, argv, stage_sections(PARAMS, {**SECTIONS, **PLANNER_SECTIONS}),
        add_arguments=lambda parser: parser.add_argument(
            "--no-gca", action="store_true", help="skip GCA-sim (quick look)"))
    paths = params.paths
    torch.set_num_threads(1)
    started = time.perf_counter()
    inputs = load_inputs(paths)
    planner = planner_from_params(inputs["basis"], inputs["networks"], inputs["scene"], params)
    ctx = Context(params, inputs, planner)
    log.info(
        "rest posture %s deg; bottle tip in hand %s m (%s); mouth palm %s (%s); durations %s",
        np.round(np.rad2deg(ctx.rest_q), 2).tolist(),
        np.round(ctx.tip_in_hand, 4).tolist(),
        ctx.tip_info,
        np.round(ctx.mouth_palm, 4).tolist(),
        ctx.mouth_info,
        {k: round(v, 3) for k, v in ctx.durations.items()},
    )

    phases: dict[str, float] = {"load_and_build": time.perf_counter() - started}
    mark = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal mark
        now = time.perf_counter()
        phases[name] = round(now - mark, 3)
        mark = now

    ca_sub, ca_trial, walls, kept = evaluate_ca(ctx)
    lap("ca")
    loops_sub, loops_trial = evaluate_ca_loops(ctx)
    lap("ca_adaptation_loops")
    subjects = inputs["subjects"]
    if args.no_gca:
        gca_sub, gca_trial = ca_sub.iloc[:0].copy(), ca_trial.iloc[:0].copy()
        gca_loops = []
        subjects = subjects.iloc[:0]
    else:
        gca_sub, gca_trial = evaluate_gca(ctx, subjects)
        gca_loops = [evaluate_gca(ctx, subjects, loops, check_execution=False)
                     for loops in params.evaluate.adaptation_loops if loops != planner.loops]
    lap("gca")
    feas = feasibility(ctx, subjects)
    feas_train = feasibility_at_training_positions(ctx)
    lap("feasibility")
    demonstrations = score_demonstrations(ctx, feas_train)
    lap("demonstrations")
    variants = evaluate_variants(ctx)
    lap("baseline_variants")
    stats = statistics(ca_sub, ca_trial, params.evaluate.alpha)
    lap("statistics")
    cycles = cycle_times(ctx)
    load_average = os.getloadavg()[0]
    lap("cycle_times")

    reports = paths["reports"]
    figures = reports / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    ca_trial_all = pd.concat([ca_trial, loops_trial], ignore_index=True) if len(loops_trial) \
        else ca_trial
    ca_sub_all = pd.concat([ca_sub, loops_sub], ignore_index=True) if len(loops_sub) else ca_sub
    gca_sub_all = pd.concat([gca_sub, *(s for s, _ in gca_loops)], ignore_index=True)
    gca_trial_all = pd.concat([gca_trial, *(t for _, t in gca_loops)], ignore_index=True)
    summary = report.summarise(ca_sub, ca_trial, gca_sub, gca_trial, cycles, stats)
    summary["adaptation"] = report.adaptation_summary(ca_sub_all, ca_trial_all, gca_sub_all,
                                                      gca_trial_all, planner.loops)
    summary["feasibility"] = report.feasibility_summary(feas, ca_trial, gca_trial)
    summary["paper_gaps"] = report.paper_gaps(summary, ca_trial, feas)
    summary["cycle_time_load_average"] = round(load_average, 2)
    summary["cycle_time_cpus"] = os.cpu_count()
    summary["baseline_variants"] = report.variants_summary(variants, VARIANTS)
    summary["bottle_tip_in_hand_m"] = {
        axis: round(float(v), 5)
        for axis, v in zip(("x_H", "y_H", "z_H"), ctx.tip_in_hand, strict=True)
    }
    summary["bottle_tip_calibration"] = ctx.tip_info
    summary["mouth_palm"] = [round(float(v), 5) for v in ctx.mouth_palm]
    summary["mouth_palm_source"] = ctx.mouth_info
    summary["demonstrations"] = demonstrations
    summary["demonstrator_meets_95_pct_at_feasible"] = report.demonstrator_check(demonstrations)
    summary["rest_posture_deg"] = [round(float(v), 3) for v in np.rad2deg(ctx.rest_q)]
    summary["executability_model"] = {
        "body_mass_kg": params.executability.body_mass_kg,
        "exo_inertia": "assumed placeholders (pipeline.core.dynamics.ExoInertia), not NESM data",
        "torque_peaks_nm": [None if not np.isfinite(v) else float(v)
                            for v in ctx.exec_limits.torque_peak],
        "end_speed_rad_s": ctx.exec_limits.end_speed,
        "torque_stride": params.evaluate.torque_stride,
    }
    atomic_write_text(  # export reads it: whole or not at all
        reports / "evaluation.json",
        json.dumps(_finite(summary), indent=2, sort_keys=True, allow_nan=False) + "\n",
    )
    report.positions_table(ca_sub, ca_trial).to_csv(reports / "eval_positions.csv", index=False)
    report.positions_table(gca_sub, gca_trial).to_csv(reports / "gca_positions.csv", index=False)
    stats.to_csv(reports / "evaluate_stats.csv", index=False)
    figs = report.make_figures(ca_sub, ca_trial, gca_sub, gca_trial, figures)
    md = report.markdown(summary, stats, figs, reports, gca_trial, params)
    (reports / "report.md").write_text(md)
    lap("report")
    if params.rerun.enabled:
        record(ctx, kept, ca_trial, task_objects)
    lap("rerun")
    stage_info = {
        "wall_time_s": round(time.perf_counter() - started, 2),
        "phase_wall_time_s": {k: round(v, 3) for k, v in phases.items()},
        "plan_wall_time_s": {k: round(v, 3) for k, v in walls.items()},
        "n_ca_trials": len(ca_trial),
        "n_gca_trials": len(gca_trial),
        "rest_posture_deg": [round(float(v), 3) for v in np.rad2deg(ctx.rest_q)],
    }
    (reports / "evaluate.json").write_text(json.dumps(stage_info, indent=2) + "\n")
    log.info("evaluate done in %.1f s", stage_info["wall_time_s"])
    return 0
