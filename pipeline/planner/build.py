"""Building the runtime `Planner` from the pipeline's tables: the fit's bases, the trained
networks (``networks.pt``), the scene, and the planner's params.

`build_planner` integrates each subtask's DMP into its rollout maps on the controller grid
(`rollout_maps_for`, `base_maps_eq1`), stacks the networks and their scaling over subtask and
joint, and stores the reach targets; `planner_from_params` is the same from validated params,
the one place train, evaluate and export build it, so they cannot differ in their settings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.core import dmp
from pipeline.core.kinematics import JOINTS, within_limits
from pipeline.core.targets import fixed_orientation
from pipeline.core.tasks import SUBTASK_IDS, SUBTASKS, TASKS
from pipeline.planner.errors import PlannerError
from pipeline.planner.runtime import _BASE_ROWS, CONTEXT_SIZE, DTYPE, Planner
from pipeline.planner.scene import scene_points, target_map

NETWORKS_FORMAT = "exo-lbd-networks/1"
# networks.pt: the rest posture (5,) [rad] train took (`rest_posture_from_params`).
REST_KEY = "rest_posture_rad"
# networks.pt: {subtask: c >= 1}, the subtask runs c times slower (pipeline.train.time_scale)
TIME_SCALE_KEY = "time_scale"


def _basis_row(basis_df: pd.DataFrame, subtask: str, joint: str) -> pd.Series:
    rows = basis_df[(basis_df["subtask"] == subtask) & (basis_df["joint"] == joint)]
    if len(rows) != 1:
        raise PlannerError(f"basis.parquet: expected one row for ({subtask}, {joint}), "
                           f"found {len(rows)}")
    return rows.iloc[0]


def planner_input_slots(subtask: str, columns: Sequence[str] | None = None) -> list[int]:
    """Where the network inputs `columns` of `subtask` (default `Subtask.input_columns()`) sit
    in the planner's context vector (its task's `context_columns()` order)."""
    task_cols = TASKS[SUBTASKS[subtask].task].context_columns()
    columns = list(SUBTASKS[subtask].input_columns() if columns is None else columns)
    missing = [c for c in columns if c not in task_cols]
    if missing:
        raise PlannerError(f"subtask {subtask}: inputs {missing} are not in its task's context "
                           f"{task_cols}")
    return [task_cols.index(c) for c in columns]


def rollout_maps_for(basis_df: pd.DataFrame, subtask: str, s: np.ndarray,
                     zero_start_acceleration: bool = False) -> list[dmp.RolloutMaps]:
    """`pipeline.core.dmp` rollout maps of each joint of `subtask` on the normalised grid `s`
    (which may run past s = 1: the forcing term is off there, the settle tail);
    `zero_start_acceleration`: see `dmp.linear_rollout_maps`.

    Joints with the same kernel count and constants share one integration (the maps' lead axis).
    """
    rows = [_basis_row(basis_df, subtask, joint) for joint in JOINTS]
    groups: dict[tuple, list[int]] = {}
    for j, row in enumerate(rows):
        key = (len(row["centres"]), float(row["alpha_q"]), float(row["beta_q"]),
               float(row["alpha_x"]))
        groups.setdefault(key, []).append(j)
    out: list[dmp.RolloutMaps | None] = [None] * len(JOINTS)
    for (_, alpha_q, beta_q, alpha_x), js in groups.items():
        basis = dmp.Basis(np.stack([np.asarray(rows[j]["centres"], float) for j in js]),
                          np.stack([np.asarray(rows[j]["widths"], float) for j in js]),
                          dmp.DMPConstants(alpha_q, beta_q, alpha_x))
        maps = dmp.linear_rollout_maps(basis, s, substeps=2, forcing_end=1.0,
                                       zero_start_acceleration=zero_start_acceleration)
        for i, j in enumerate(js):
            out[j] = dmp.RolloutMaps.from_responses(maps.s, maps.A, maps.B, maps.C[i: i + 1],
                                                    maps.dA, maps.dB, maps.dC[i: i + 1],
                                                    E=maps.E, dE=maps.dE)
    return out  # type: ignore[return-value]


def base_maps_eq1(basis_df: pd.DataFrame, subtask: str, s: np.ndarray) -> list[np.ndarray]:
    """Per joint of `subtask`, the base rows [A; B; E] (3, 2 T) (positions then velocities) of eq. 1
    as printed, without the zero-start term, on the grid `s`. They depend on the grid and on
    alpha_q, beta_q only (not on the kernels: one dummy kernel integrates them), so joints with
    the same constants share one integration."""
    done: dict[tuple[float, float], np.ndarray] = {}
    out = []
    for joint in JOINTS:
        row = _basis_row(basis_df, subtask, joint)
        key = (float(row["alpha_q"]), float(row["beta_q"]))
        if key not in done:
            basis = dmp.Basis(np.array([[0.5]]), np.array([[1.0]]),
                              dmp.DMPConstants(key[0], key[1], float(row["alpha_x"])))
            m = dmp.linear_rollout_maps(basis, s, substeps=2, forcing_end=1.0)
            done[key] = np.stack([np.concatenate([m.A, m.dA]), np.concatenate([m.B, m.dB]),
                                  np.concatenate([m.E, m.dE])])
        out.append(done[key])
    return out


def build_planner(basis_df: pd.DataFrame, networks: Mapping[str, Any], scene: Mapping[str, Any],
                  rate_hz: float = 1000.0, loops: int = 2, mode: str = "swivel",
                  damping_m: float = 1e-4, limits_rad: np.ndarray | None = None,
                  rest_rad: np.ndarray | None = None, reach_tolerance_m: float = 0.010,
                  swivel: Sequence[int] = (180, 3, 21), range_guard: bool = True,
                  maps_dtype: torch.dtype = DTYPE, settle_fraction: float = 0.0,
                  zero_start_acceleration: bool = False,
                  time_scale: Mapping[str, float] | None = None,
                  velocity_rad_s: np.ndarray | None = None) -> Planner:
    """The runtime planner from `data/fit/basis.parquet`, `networks.pt` (loaded) and scene.json.

    Parameters
    ----------
    basis_df : one row per (subtask, joint) (contracts.md "data/fit/")
    networks : the dict `train` saves (`NETWORKS_FORMAT`)
    scene : the parsed ``scene.json``
    rate_hz : controller grid [Hz]; subtask k has round(τ_k (1 + settle_fraction) rate) + 1
        samples
    loops, mode, damping_m : anthropometry adaptation (`params.yaml: planner.adaptation`)
    limits_rad : (5, 2) joint ranges the output correction keeps the goals in (the mechanical
        ranges, `params.limits.mechanical_deg`); None: unbounded
    rest_rad : (5,) [rad] the rest posture the rest subtasks end at (`rest_posture`; it must
        lie inside `limits_rad`); None: the networks' rest goal, clipped into the ranges
    reach_tolerance_m, swivel : a row is 'unreachable' when its adapted wrist misses the target
        by more than this [m]; the swivel search's (grid, levels, points)
    range_guard : shrink the learnt shape (the forcing term) of a joint whose plan would leave
        `limits_rad` just enough to keep it inside (`adaptation.range_scale`)
    maps_dtype : storage dtype of the rollout maps (float64, or float32 for the artifact);
        the arithmetic is float64 either way (the range guard's included)
    settle_fraction : the settle tail, as a fraction of τ: after the DMP's phase ends (t = τ)
        the plan goes on with the forcing term off, the critically damped spring-damper bringing
        every joint to rest at its goal (`planner.settle_fraction`; 0: the plan ends at t = τ)
    zero_start_acceleration : plans from rest start with zero acceleration for any start, goal
        and weights (`planner.zero_start_acceleration`, `dmp.linear_rollout_maps`); off: eq. 1
        as printed, whose start acceleration is (α β (g − q0) + f(1)) / τ²
    velocity_rad_s : (5,) [rad/s] the velocity limits the range guard keeps a replan inside
        (a plan from a moving state; plans from rest are kept inside them by `time_scale`);
        None: unbounded
    time_scale : {subtask: c ≥ 1}: the subtask's DMP runs over c·τ instead of its demonstrated
        τ, the same path with speeds / c and accelerations / c² (`pipeline.train.time_scale`,
        calibrated by `train` and stored in `networks.pt`); None: the demonstrated durations
    """
    if networks.get("format") != NETWORKS_FORMAT:
        raise PlannerError(f"networks: format {networks.get('format')!r}, "
                           f"expected {NETWORKS_FORMAT!r}")
    nets = networks["subtasks"]
    subtasks = [s for s in SUBTASK_IDS if s in nets]
    if not subtasks:
        raise PlannerError("networks: no subtasks")
    points = scene_points(scene)
    hidden = int(networks["hidden"])
    n_out = max(int(nets[s]["W2"].shape[1]) for s in subtasks)
    for s in subtasks:  # every row first: a missing one fails before the slow maps
        for joint in JOINTS:
            _basis_row(basis_df, s, joint)
    taus = scaled_taus([float(_basis_row(basis_df, s, JOINTS[0])["tau"]) for s in subtasks],
                       subtasks, time_scale)
    if not 0.0 <= settle_fraction <= 4.0:
        raise PlannerError(f"settle_fraction must be in [0, 4], got {settle_fraction}")
    n_valid = [round(t * (1.0 + settle_fraction) * rate_hz) + 1 for t in taus]
    # Blocks of 2 n_valid columns, the longest subtask last: `Planner.rollout` reads T_max
    # columns from each block's start, which then never runs past the end of `maps`.
    order = sorted(range(len(n_valid)), key=lambda i: (n_valid[i], i))
    starts = np.concatenate([[0], np.cumsum([2 * n_valid[i] for i in order])])
    offsets = np.zeros(len(n_valid) + 1, dtype=np.int64)
    offsets[order] = starts[:-1]
    offsets[-1] = starts[-1]  # total columns
    n, nj = len(subtasks), len(JOINTS)
    buf = {
        "W1": torch.zeros(n, nj, hidden, CONTEXT_SIZE, dtype=DTYPE),
        "b1": torch.zeros(n, nj, hidden, dtype=DTYPE),
        "W2": torch.zeros(n, nj, n_out, hidden, dtype=DTYPE),
        "b2": torch.zeros(n, nj, n_out, dtype=DTYPE),
        "x_mean": torch.zeros(n, CONTEXT_SIZE, dtype=DTYPE),
        "x_std": torch.ones(n, CONTEXT_SIZE, dtype=DTYPE),
        "y_mean": torch.zeros(n, nj, n_out, dtype=DTYPE),
        "y_std": torch.ones(n, nj, n_out, dtype=DTYPE),
        "target_sel": torch.zeros(n, 3, CONTEXT_SIZE, dtype=DTYPE),
        "target_off": torch.zeros(n, 3, dtype=DTYPE),
        "adapt": torch.ones(n, dtype=DTYPE),
        "palm_dir": torch.zeros(n, 3, dtype=DTYPE),
        "palm_fix": torch.zeros(n, dtype=DTYPE),
        "palm_axis": torch.zeros(n, dtype=DTYPE),
        "shift_input": torch.zeros(n, dtype=DTYPE),
        "goal_mode": torch.zeros(n, nj, dtype=DTYPE),
        "amplitude": torch.zeros(n, nj, dtype=DTYPE),
        "tau": torch.tensor(taus, dtype=DTYPE),
        "n_valid": torch.tensor(n_valid, dtype=torch.long),
        "maps": torch.zeros(nj, n_out + 2, int(offsets[-1]), dtype=DTYPE),
        # [A; B; E] of eq. 1 as printed (no zero-start term), same columns: the start-velocity
        # guard scales the zero-start term between these and the maps' own base rows.
        "base_eq1": torch.zeros(nj, _BASE_ROWS, int(offsets[-1]), dtype=DTYPE),
        "map_offset": torch.as_tensor(offsets[:-1]),
        "limits": torch.tensor([[-math.inf, math.inf]] * nj, dtype=DTYPE)
        if limits_rad is None else torch.tensor(np.array(limits_rad, float), dtype=DTYPE),
        "rest_q": torch.zeros(nj, dtype=DTYPE),
        "velocity_limits": torch.full((nj,), math.inf, dtype=DTYPE) if velocity_rad_s is None
        else torch.as_tensor(np.asarray(velocity_rad_s, float), dtype=DTYPE).clone(),
        "has_rest": torch.tensor(0.0, dtype=DTYPE),
    }
    if rest_rad is not None:
        rest = np.asarray(rest_rad, dtype=float)
        lim = buf["limits"].numpy()
        if rest.shape != (nj,) or not np.all(np.isfinite(rest)):
            raise PlannerError(f"rest posture must be {nj} finite angles, got {rest_rad!r}")
        if not within_limits(rest, lim):
            raise PlannerError(f"rest posture {np.rad2deg(rest).round(2).tolist()} deg is outside "
                               f"the joint ranges the planner keeps")
        buf["rest_q"] = torch.as_tensor(rest, dtype=DTYPE)
        buf["has_rest"] = torch.tensor(1.0, dtype=DTYPE)
    for i, s in enumerate(subtasks):
        net = nets[s]
        n_in = int(net["W1"].shape[2])
        columns = net.get("context_columns")
        if columns is None:
            raise PlannerError(f"networks of {s}: no context_columns (networks format "
                               f"{NETWORKS_FORMAT} names the inputs of every network)")
        slots = planner_input_slots(s, columns)
        if len(slots) != n_in:
            raise PlannerError(f"networks of {s}: {int(net['W1'].shape[2])} inputs but "
                               f"context_columns {net.get('context_columns')}")
        o = int(net["W2"].shape[1])
        # A subtask's inputs sit at their place in the task's context; the other entries meet
        # zero input weights (and unit scaling), so the network ignores them.
        buf["W1"][i, :, :, slots] = net["W1"]
        buf["b1"][i] = net["b1"]
        buf["W2"][i, :, :o] = net["W2"]
        buf["b2"][i, :, :o] = net["b2"]
        buf["x_mean"][i, slots] = net["x_mean"]
        buf["x_std"][i, slots] = net["x_std"]
        buf["y_mean"][i, :, :o] = net["y_mean"]
        buf["y_std"][i, :, :o] = net["y_std"]
        sel, off = target_map(s, points)
        buf["target_sel"][i] = torch.as_tensor(sel)
        buf["target_off"][i] = torch.as_tensor(off)
        buf["shift_input"][i] = float(SUBTASKS[s].target not in ("mouth", "rest"))
        # Rest is a joint posture (see `rest_posture`): its goal is not pulled to a wrist point.
        buf["adapt"][i] = float(SUBTASKS[s].target != "rest")
        fixed = fixed_orientation(s)
        if fixed is not None:
            buf["palm_dir"][i] = torch.as_tensor(fixed[1], dtype=DTYPE)
            buf["palm_fix"][i] = 1.0
            buf["palm_axis"][i] = float(fixed[0] == "thumb")
        # s = t / τ on the controller grid: 0 to 1 (the phase), then the settle tail.
        grid = np.arange(n_valid[i]) / (taus[i] * rate_hz)
        joint_maps = rollout_maps_for(basis_df, s, grid, zero_start_acceleration)
        eq1 = base_maps_eq1(basis_df, s, grid)
        for j, (joint, maps) in enumerate(zip(JOINTS, joint_maps, strict=True)):
            row = _basis_row(basis_df, s, joint)
            buf["goal_mode"][i, j] = float(row["mode"] == "goal")
            buf["amplitude"][i, j] = float(row["amplitude"])
            st = maps.stacked[0]  # (N + 2, 2 T_i): [A; B; C] positions then velocities
            nk = st.shape[0] - 2
            if nk + 1 > n_out:
                raise PlannerError(f"basis ({s}, {joint}) has {nk} kernels but its network "
                                   f"has {n_out - 1} weight outputs")
            e = np.concatenate([maps.E, maps.dE])[None]  # the start-velocity response
            rows = np.concatenate([st[:2], e, st[2:]])  # [A; B; E; C]
            cols = slice(int(offsets[i]), int(offsets[i]) + 2 * n_valid[i])
            buf["maps"][j, : nk + 3, cols] = torch.as_tensor(rows)
            buf["base_eq1"][j, :, cols] = torch.as_tensor(eq1[j])
    buf["maps"] = buf["maps"].to(maps_dtype)
    return Planner(buf, subtasks, loops, mode, damping_m, rate_hz, reach_tolerance_m, swivel,
                   range_guard)


def planner_from_params(basis_df: pd.DataFrame, networks: Mapping[str, Any],
                        scene: Mapping[str, Any], params: Any,
                        maps_dtype: torch.dtype = DTYPE) -> Planner:
    """The one way the stages (train, evaluate, export) build the planner from validated params,
    so the evaluated planner and the exported one cannot differ in their settings (`export`
    describes it, and checks the runtime against it)."""
    tp = params.planner
    ap = tp.adaptation
    limits = params.limits.mechanical_deg.as_array_rad() if ap.respect_limits else None
    rest = networks.get(REST_KEY)
    return build_planner(basis_df, networks, scene, tp.rate_hz, ap.loops, ap.mode, ap.damping_m,
                         limits, None if rest is None else np.asarray(rest, float),
                         ap.reach_tolerance_m, (ap.swivel.grid, ap.swivel.levels,
                                                ap.swivel.points), ap.range_guard,
                         maps_dtype=maps_dtype, settle_fraction=tp.settle_fraction,
                         zero_start_acceleration=tp.zero_start_acceleration,
                         velocity_rad_s=params.limits.velocity_deg_s.as_array_rad(),
                         time_scale=networks.get(TIME_SCALE_KEY) if tp.time_scale.enabled
                         else None)


def scaled_taus(taus: Sequence[float], subtasks: Sequence[str],
                time_scale: Mapping[str, float] | None) -> list[float]:
    """τ_k · c_k for each subtask (c = 1 where `time_scale` has none)."""
    if time_scale is None:
        return [float(t) for t in taus]
    bad = {s: c for s, c in time_scale.items() if not (np.isfinite(c) and 1.0 <= c <= 10.0)}
    if bad:
        raise PlannerError(f"networks: time_scale must be in [1, 10], got {bad}")
    return [float(t) * float(time_scale.get(s, 1.0)) for t, s in zip(taus, subtasks, strict=True)]
