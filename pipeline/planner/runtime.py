"""The runtime planner: context → networks → (anthropometry adaptation) → DMP rollout.

One ``torch.nn.Module`` holds every subtask's networks (stacked over subtask and joint), their
input/output scaling, the reach target of each subtask and the DMP rollout maps on the
controller grid. `Planner.forward` has fixed shapes, no numpy and no Python branching on tensor
values, so `export` can freeze it with ``torch.export``.

Steps of `Planner.forward` (float64)
------------------------------------
1. normalise the context (object positions, zero-padded to 6) with the subtask's training scaling;
2. the subtask's five networks (paper Figure 4): goal angles Q (B, 5) and DMP weights w (B, 5, N);
3. anthropometry adaptation (paper 2.3.2.3, Figure 5), `loops` times, for the patient's arm
   lengths: the target point is P_d = object + grasp offset (the pour point for 2-2, the scene's
   mouth point for 1-2); the rest subtasks' goal is the rest posture (a joint target, the same
   for every arm: ``rest_q``); the 'reachable' flag of each row (`plan_with_status`);
4. k = Q − q_start (goal mode) or the fixed amplitude; the rollout is the linear map of
   `pipeline.core.dmp` on the grid s_j = j / (τ · rate):
   q(s_j) = A_j q_start + B_j Q + E_j τ qd_start + λ Σ_i C_ji k w_i, where E is the response
   to the start velocity (zero when planning from rest), so a replan mid-motion continues the
   current position and velocity, and λ (per row and joint) = 1 unless the plan would leave the
   mechanical ranges (the range guard, `adaptation.range_scale`: base = the [A; B; E] part,
   forcing = the C part, both in float64);
5. samples past a subtask's own τ·rate + 1 hold the last position with zero velocity (`n_valid`
   says how many are its).

Rollout maps: stored without padding, optionally float32
--------------------------------------------------------
`maps` (5, N_max + 3, L) holds, per joint, the rows [A; B; E; C_1..C_N] of every subtask one
after the other along its last axis (subtask i: positions at columns ``map_offset[i] + j``, then
velocities at ``map_offset[i] + n_valid[i] + j``, j < n_valid[i]), so no sample past a subtask's
end is stored; a request gathers its columns with the sample index held at n_valid − 1. The maps
may be stored as float32 (`maps_dtype`) while every product and sum runs in float64: the rollout
is then within ~2e-7 rad of the float64 maps unless the range guard binds, which amplifies that
rounding. The stages use float64. (What leaves the project is not these maps but the
description of `pipeline.planner.description`, whose runtime integrates the same DMP by the
exact recurrence of its integrator: docs/artifact.md.)

Adaptation: the swivel search is the default
--------------------------------------------
Three corrections are implemented (`adaptation.mode`; docs/generalisation.md has the figures):

- ``swivel`` (default, `pipeline.planner.adaptation`): the posture inside the mechanical ranges
  that puts the patient's wrist on P_d and is nearest Q, found by a sweep over the arm's
  redundancy (the swivel angle; eFE from |P_d|, eq. 20) with the wrist's palm constraint
  (eqs 24–25) kept inside the wPS range where a swivel allows. One loop reaches P_d wherever an
  in-range posture does; the second (the paper's two loops) is a fixed point. Where no in-range
  posture is within `reach_tolerance_m` of P_d the row is flagged unreachable.
- ``output``: Q ← Q + J⁺(Q) e on the four NESM joints, J the patient's 3×4 wrist position
  Jacobian and J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ the damped minimum-norm pseudo-inverse: a Newton step
  that leaves the swivel (J's null space) alone. With joint limits a joint the step would push
  out of its range is held at the limit and the others take up the error. It converges
  quadratically inside the ranges but stalls where a limit blocks the minimum-norm direction:
  where the swivel search still reaches (docs/generalisation.md has the measured cases).
- ``input``: the paper's Figure 5 reading, P_in ← P_in + e for the target object's coordinates,
  then the volunteer's networks are evaluated again (subtasks with a fixed scene target have no
  object input to shift and use the output correction). All training objects lie on the table
  plane, so a z shift is an input the networks never saw; it converges only linearly, if at all.

`train` scores every mode (and the unbounded output correction) for the GCA subjects at every
evaluation position (`pipeline.train.adaptation_scores`, `reports/train.json: adaptation`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.core import dmp
from pipeline.core.kinematics import JOINTS, forward_kinematics, link_rotations, within_limits
from pipeline.core.targets import Geometry, fixed_orientation, wrist_target_map
from pipeline.core.tasks import OBJECTS, SUBTASK_IDS, SUBTASKS, TASKS
from pipeline.planner.adaptation import range_scale, reach_status, swivel_search
from pipeline.planner.errors import PlannerError

CONTEXT_SIZE = 6
DTYPE = torch.float64
NETWORKS_FORMAT = "exo-lbd-networks/1"
# Rollout map rows [A; B; E] (the base) before the kernels' rows C (the forcing term).
_BASE_ROWS = 3
MODES = ("swivel", "output", "input")
# networks.pt: the rest posture (5,) [rad] train took (`rest_posture_from_params`).
REST_KEY = "rest_posture_rad"
# networks.pt: {subtask: c >= 1}, the subtask runs c times slower (pipeline.train.time_scale)
TIME_SCALE_KEY = "time_scale"


def _solve_spd3(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """x = a⁻¹ b for (B, 3, 3) symmetric positive-definite `a` by the adjugate (closed form).

    `torch.linalg.solve` has no AOTInductor C shim (it falls back to a slow path that can raise
    inside the compiled graph); with the damping the matrix is well conditioned, and the
    closed form agrees with it to ~1e-17.
    """
    a00, a01, a02 = a[:, 0, 0], a[:, 0, 1], a[:, 0, 2]
    a11, a12, a22 = a[:, 1, 1], a[:, 1, 2], a[:, 2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    adj = torch.stack([torch.stack([c00, c01, c02], -1), torch.stack([c01, c11, c12], -1),
                       torch.stack([c02, c12, c22], -1)], -2)
    return _matvec(adj, b) / det[:, None]


def _matvec(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """a v for (B, m, n) `a` and (B, n) `v` as a broadcast product and sum.

    Not ``a @ v``: a matmul is an extern (BLAS) kernel in the AOTInductor graph, and a single
    extern kernel turns off the stack allocation of every intermediate buffer (`pipeline.export
    .compile_aoti`); the product and sum fuse into the generated kernel instead.
    """
    return (a * v[..., None, :]).sum(-1)


# --------------------------------------------------------------------------- kinematics (torch)


def wrist_position_jacobian(q: torch.Tensor, upper_arm: torch.Tensor, forearm: torch.Tensor
                            ) -> torch.Tensor:
    """Wrist position Jacobian (..., 3, 4) w.r.t. the four NESM joints, torch.

    Column i is a_i × (p − o_i): the joint axes a_i as in `kinematics.joint_axes` (sAA, sFE, sIE
    through the shoulder, eFE through the elbow); wPS does not move the wrist centre.
    """
    r01, r02, r03, _, _ = link_rotations(q)
    pose = forward_kinematics(q, upper_arm, forearm)
    ex = torch.zeros_like(pose.wrist) + torch.tensor([1.0, 0.0, 0.0], dtype=pose.wrist.dtype)
    axes = [ex, r01[..., :, 1], -r02[..., :, 2], -r03[..., :, 1]]
    levers = [pose.wrist, pose.wrist, pose.wrist, pose.wrist - pose.elbow]
    cols = [torch.cross(a, r, dim=-1) for a, r in zip(axes, levers, strict=True)]
    return torch.stack(cols, dim=-1)


# --------------------------------------------------------------------------- scene targets


def scene_points(scene: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Reach geometry from ``scene.json``: mouth and rest points, grasp offsets, pour offset [m].

    Raises `PlannerError` naming the missing key.
    """

    def vec(value: Any, key: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.isfinite(arr).all():
            raise PlannerError(f"scene.json: '{key}' must be 3 finite numbers, got {value!r}")
        return arr

    def get(path: str) -> Any:
        node: Any = scene
        for part in path.split("."):
            if not isinstance(node, Mapping) or part not in node:
                raise PlannerError(f"scene.json: missing key '{path}'")
            node = node[part]
        return node

    out = {"mouth": vec(get("mouth"), "mouth"), "rest": vec(get("rest"), "rest"),
           "pour_offset": vec(get("pour_offset"), "pour_offset")}
    for obj in OBJECTS:
        out[f"grasp_{obj}"] = vec(get(f"grasp_offset.{obj}"), f"grasp_offset.{obj}")
    return out


def target_map(subtask: str, points: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The reach target of a subtask as P_d = S · context + o: S (3, 6), o (3,).

    From the one definition of `pipeline.core.targets.wrist_target_map`: an object target
    selects that object's columns of the (zero-padded) context and adds its grasp offset; the
    pour point is the glass plus the pour offset; the mouth is fixed. Rest has no wrist point
    (a posture: `adapt` is 0 there) and maps to S = 0, o = the scene's rest point.
    """
    st = SUBTASKS[subtask]
    task = TASKS[st.task]
    geometry = Geometry(mouth=points["mouth"], rest_point=points["rest"],
                        grasp_offset={o: points[f"grasp_{o}"] for o in OBJECTS},
                        pour_offset=points["pour_offset"])
    sel = np.zeros((3, CONTEXT_SIZE))
    mapping = wrist_target_map(subtask, geometry)
    if mapping is None:
        return sel, points["rest"].copy()
    obj, offset = mapping
    if obj is None:
        return sel, offset
    if obj not in task.objects:
        raise PlannerError(f"subtask {subtask}: target object '{obj}' is not in its context")
    j = task.objects.index(obj)
    sel[:, 3 * j: 3 * j + 3] = np.eye(3)
    return sel, offset


# --------------------------------------------------------------------------- the module


class Planner(torch.nn.Module):
    """All subtasks' networks + adaptation + DMP rollout, stacked; see the module docstring.

    Buffers (n = number of subtasks, O = N_max + 1 outputs, T = max samples):
    W1 (n, 5, M, 6), b1 (n, 5, M), W2 (n, 5, O, M), b2 (n, 5, O), x_mean/x_std (n, 6),
    y_mean/y_std (n, 5, O), target_sel (n, 3, 6), target_off (n, 3), shift_input (n,) 1 where the
    input correction applies, goal_mode (n, 5) 1/0, amplitude (n, 5), tau (n,), n_valid (n,),
    maps (5, N_max + 3, L) the [A; B; E; C] rows of `pipeline.core.dmp` of every subtask (positions
    then velocities, no padding; see the module docstring) with map_offset (n,) the first column
    of each subtask, limits (5, 2) [rad] the ranges the output correction respects.
    """

    def __init__(self, buffers: Mapping[str, torch.Tensor], subtasks: Sequence[str],
                 loops: int, mode: str, damping_m: float, rate_hz: float,
                 reach_tolerance_m: float = 0.010, swivel: Sequence[int] = (180, 3, 21),
                 range_guard: bool = True) -> None:
        super().__init__()
        if mode not in MODES:
            raise PlannerError(f"adaptation mode must be one of {MODES}, got {mode!r}")
        for name, value in buffers.items():
            keep = name == "maps" or not value.is_floating_point()  # maps keep their dtype
            self.register_buffer(name, value if keep else value.to(DTYPE))
        self.subtasks = tuple(subtasks)
        self.loops = int(loops)
        self.mode = mode
        self.damping_m = float(damping_m)
        self.rate_hz = float(rate_hz)
        self.reach_tolerance_m = float(reach_tolerance_m)
        self.swivel_grid, self.swivel_levels, self.swivel_points = (int(v) for v in swivel)
        self.range_guard = bool(range_guard)
        self.n_samples = int(self.n_valid.max())

    def subtask_maps(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Subtask `i`'s position and velocity rows (5, N_max + 3, T) in float64, positions held
        at their last sample and velocities zero past n_valid (offline use; not traced)."""
        off, nv = int(self.map_offset[i]), int(self.n_valid[i])
        block = self.maps[:, :, off: off + 2 * nv].to(DTYPE)
        pad = self.n_samples - nv
        pos = torch.cat([block[..., :nv], block[..., nv - 1: nv].expand(-1, -1, pad)], -1)
        vel = torch.cat([block[..., nv:], torch.zeros_like(block[..., :pad])], -1)
        return pos, vel

    # -- pieces, usable on their own ------------------------------------------------------

    def networks(self, idx: torch.Tensor, context: torch.Tensor, subtask: int | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw network outputs: goals Q (B, 5) [rad] and DMP weights (B, 5, N_max).

        `subtask`: every row plans that subtask (offline evaluation), so its weights are used
        as they are instead of gathered per row — the gather copies B x 5 x M x (6 + N_max + 1)
        weights, which dominates at thousands of rows. Same numbers either way (tested).
        """
        def rows(buf: torch.Tensor) -> torch.Tensor:  # (B, ...), or (1, ...) broadcast
            return buf[idx] if subtask is None else buf[subtask][None]

        x = (context - rows(self.x_mean)) / rows(self.x_std)  # (B, 6)
        h = torch.sigmoid(torch.einsum("bjmi,bi->bjm", rows(self.W1), x) + rows(self.b1))
        y = torch.einsum("bjom,bjm->bjo", rows(self.W2), h) + rows(self.b2)
        y = y * rows(self.y_std) + rows(self.y_mean)
        return y[..., 0], y[..., 1:]

    def target(self, idx: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """P_d (B, 3) [m] per request."""
        return torch.einsum("bki,bi->bk", self.target_sel[idx], context) + self.target_off[idx]

    def reach_error(self, goals: torch.Tensor, target: torch.Tensor,
                    arm_lengths: torch.Tensor) -> torch.Tensor:
        """e = P_d − FK_patient(Q) (B, 3) [m]."""
        wrist = forward_kinematics(goals, arm_lengths[:, 0], arm_lengths[:, 1]).wrist
        return target - wrist

    def _min_norm_step(self, jac: torch.Tensor, err: torch.Tensor) -> torch.Tensor:
        """Jᵀ(JJᵀ + λ²I)⁻¹ e (B, 4): the damped minimum-norm joint step for a wrist error."""
        jjt = ((jac[:, :, None, :] * jac[:, None, :, :]).sum(-1)
               + (self.damping_m**2) * torch.eye(3, dtype=jac.dtype))
        return _matvec(jac.transpose(1, 2), _solve_spd3(jjt, err))

    def _output_correction(self, goals: torch.Tensor, err: torch.Tensor,
                           arm_lengths: torch.Tensor) -> torch.Tensor:
        """Q ← Q + J⁺e on the NESM joints, kept inside `limits` (buffer (5, 2)).

        A joint that the minimum-norm step would push past its range is held at the limit and
        the step is solved again with the other joints (the columns of the held ones zeroed);
        the result is clamped once more. Fixed operations, no branching: export-friendly.
        """
        jac = wrist_position_jacobian(goals, arm_lengths[:, 0], arm_lengths[:, 1])  # (B, 3, 4)
        q4 = goals[:, :4]
        lo, hi = self.limits[:4, 0], self.limits[:4, 1]
        first = q4 + self._min_norm_step(jac, err)
        held = torch.minimum(torch.maximum(first, lo), hi)
        free = (held == first).to(goals.dtype)  # (B, 4)
        residual = err - _matvec(jac, held - q4)  # linearised error left
        second = held + self._min_norm_step(jac * free[:, None, :], residual)
        second = torch.minimum(torch.maximum(second, lo), hi)
        # The re-solve can be ill-conditioned (the free joints near a singular set) and a target
        # may be out of reach inside the ranges: keep, per request, whichever of the unchanged
        # goal and the two clamped candidates puts the wrist nearest the target, so a loop never
        # increases the reach error.
        target = forward_kinematics(goals, arm_lengths[:, 0], arm_lengths[:, 1]).wrist + err
        best = torch.cat([torch.minimum(torch.maximum(q4, lo), hi), goals[:, 4:]], dim=1)
        best_err = self.reach_error(best, target, arm_lengths).norm(dim=1)
        for cand4 in (held, second):
            cand = torch.cat([cand4, goals[:, 4:]], dim=1)
            cand_err = self.reach_error(cand, target, arm_lengths).norm(dim=1)
            better = cand_err < best_err
            best = torch.where(better[:, None], cand, best)
            best_err = torch.where(better, cand_err, best_err)
        return best

    def _swivel_correction(self, idx: torch.Tensor, goals: torch.Tensor, target: torch.Tensor,
                           arm_lengths: torch.Tensor, sweep: bool = True) -> torch.Tensor:
        """One loop of the ``swivel`` mode: the in-range posture reaching `target` nearest the
        current goals over the swivel angle (`pipeline.planner.adaptation.swivel_search`; the
        whole sweep in the first loop, a refinement around the current swivel in the later
        ones). Where the subtask fixes the hand orientation (`core.targets.fixed_orientation`,
        buffers ``palm_fix``, ``palm_dir``, ``palm_axis``: palm normal or thumb side to +y_B)
        the search prefers swivels whose wPS for it lies inside the wPS range; wPS itself is
        carried over (`_palm_correction` sets it afterwards, by the same formulas)."""
        q4 = swivel_search(goals, target, arm_lengths, self.limits, self.palm_dir[idx],
                           self.palm_fix[idx], self.swivel_grid, self.swivel_levels,
                           self.swivel_points, sweep, palm_axis=self.palm_axis[idx])
        return torch.cat([q4, goals[:, 4:]], dim=1)

    def adapted_status(self, idx: torch.Tensor, context: torch.Tensor,
                       arm_lengths: torch.Tensor, subtask: int | None = None,
                       history: list | None = None, target: torch.Tensor | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Goals Q (B, 5), weights (B, 5, N_max) after `loops` adaptation loops (Figure 5), and
        the 'reachable' flag (B,) bool (`pipeline.planner.adaptation.reach_status`).

        Reach subtasks: Q from the networks, then `loops` corrections towards the patient's
        P_d (the mode's). Rest subtasks: Q = the rest posture (buffer ``rest_q``), a joint
        target the same for every arm, when the planner holds one (``has_rest`` 1), else the
        networks' rest goal clipped into the ranges. A row is 'unreachable' (False) when its
        goal misses P_d by more than `reach_tolerance_m` or lies outside `limits`; its goals are
        then the best the mode found (inside the ranges in ``swivel`` mode) — the envelope must
        refuse the row, the numbers are for diagnosis only.

        `subtask`: every row plans that subtask (see `networks`). `history` (offline only): a
        list that receives (goals, reachable) after 0, 1, .., `loops` loops, as a planner with
        that many loops would return them. `target` (B, 3) [m]: the wrist points P_d to adapt
        to, given by the caller (offline evaluation passes the scoring's `core.targets.Targets`);
        default the planner's own map of the context (`target`)."""
        goals, weights = self.networks(idx, context, subtask)
        learnt = goals
        target = self.target(idx, context) if target is None else target
        shift = self.shift_input[idx][:, None]  # (B, 1)
        ctx = context
        # Offline, a rest subtask's loops are skipped (its goal is the rest posture anyway).
        loops = self.loops if subtask is None or bool(self.adapt[subtask] > 0) else 0
        if history is not None:
            history.append(self._finish(idx, goals, learnt, target, arm_lengths, 0))
        for done in range(1, loops + 1):
            if self.mode == "swivel":
                goals = self._swivel_correction(idx, goals, target, arm_lengths, done == 1)
            else:
                err = self.reach_error(goals, target, arm_lengths)
                corrected = self._output_correction(goals, err, arm_lengths)
                if self.mode == "input":
                    # P_in <- P_in + e on the target object's coordinates (Sᵀ e).
                    ctx = ctx + torch.einsum("bki,bk->bi", self.target_sel[idx], err) * shift
                    g_in, w_in = self.networks(idx, ctx, subtask)
                    goals = shift * g_in + (1 - shift) * corrected
                    weights = shift[..., None] * w_in + (1 - shift[..., None]) * weights
                else:
                    goals = corrected
            if history is not None:
                history.append(self._finish(idx, goals, learnt, target, arm_lengths, done))
        for _ in range(self.loops - loops):  # the skipped loops of a rest subtask
            if history is not None:
                history.append(history[-1])
        goals, reachable = self._finish(idx, goals, learnt, target, arm_lengths, loops)
        return goals, weights, reachable

    def _finish(self, idx: torch.Tensor, goals: torch.Tensor, learnt: torch.Tensor,
                target: torch.Tensor, arm_lengths: torch.Tensor, loops_done: int
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Goals after `loops_done` loops as the planner returns them: the palm constraint
        (``output``/``swivel`` modes, after at least one loop), the rest posture on the rest
        subtasks; and their 'reachable' flag."""
        if self.mode in ("output", "swivel") and loops_done > 0:
            goals = self._palm_correction(idx, goals)
        adapt = self.adapt[idx][:, None]
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        rest = (self.has_rest * self.rest_q
                + (1 - self.has_rest) * torch.minimum(torch.maximum(learnt, lo), hi))
        goals = adapt * goals + (1 - adapt) * rest
        _, reachable = reach_status(goals, target, arm_lengths, self.limits,
                                    self.reach_tolerance_m, adapt[:, 0])
        return goals, reachable

    def adapted(self, idx: torch.Tensor, context: torch.Tensor, arm_lengths: torch.Tensor,
                subtask: int | None = None, target: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Goals Q (B, 5) and weights (B, 5, N_max) of `adapted_status` (`target`: the wrist
        points P_d (B, 3) [m] to adapt to; default the planner's own map of the context)."""
        goals, weights, _ = self.adapted_status(idx, context, arm_lengths, subtask,
                                                target=target)
        return goals, weights

    def _palm_correction(self, idx: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """wPS of the goal from the subtask's fixed orientation target on the adapted NESM
        joints (`core.targets.fixed_orientation`: palm normal or thumb side to +y_B, eqs 29-30;
        eqs 24-25's construction): the adaptation moved the arm, so the demonstrated wPS no
        longer turns the hand where the task needs it. Kept in the wPS range; subtasks without
        a fixed orientation (pouring, the mouth, rest) keep the learnt wPS."""
        nesm = torch.cat([goals[:, :4], torch.zeros_like(goals[:, :1])], -1)
        r04 = link_rotations(nesm)[3]
        d = self.palm_dir[idx]
        da, db = (r04[:, :, 0] * d).sum(-1), (r04[:, :, 1] * d).sum(-1)
        thumb = self.palm_axis[idx]  # 1: the thumb side y_H, 0: the palm normal x_H
        wps = (1 - thumb) * torch.atan2(da, db) + thumb * torch.atan2(-db, da)
        wps = torch.minimum(torch.maximum(wps, self.limits[4, 0]), self.limits[4, 1])
        fix = self.palm_fix[idx]
        return torch.cat([goals[:, :4], (fix * wps + (1 - fix) * goals[:, 4])[:, None]], -1)

    def _coefficients(self, idx: torch.Tensor, q_start: torch.Tensor, qd_start: torch.Tensor,
                      goals: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """[q_start, Q, τ qd_start, k w] (B, 5, N_max + 3): what multiplies the map rows (the
        first `_BASE_ROWS` multiply [A; B; E], the base; the others C, the forcing term)."""
        gm = self.goal_mode[idx]
        k = gm * (goals - q_start) + (1 - gm) * self.amplitude[idx]  # eq. 2's scale factor
        v0 = qd_start * self.tau[idx][:, None]  # q′(0) = τ q̇(0) in normalised time
        return torch.cat([q_start[..., None], goals[..., None], v0[..., None],
                          k[..., None] * weights], -1)

    def _start_guard(self, base: torch.Tensor, eq1: torch.Tensor, mu: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """The base part behind the start-velocity guard, and μ (5, B, 1).

        The zero-start term (`dmp.linear_rollout_maps`) cancels the spring and the damping at the
        start, so a moving start coasts before it brakes; where that carries a joint past its
        range, μ ∈ [0, 1] scales the term down, towards eq. 1 as printed (which brakes at once):
        base = eq1 + μ (base − eq1), μ the largest that keeps it inside (`range_scale`); μ = 1
        (the base as it is, bit for bit) wherever the plan stays inside, so plans from rest and
        replans that do not overshoot are unchanged. `mu` given: apply that μ (the velocities
        take the positions' μ). Off with the range guard."""
        if mu is None:
            if not self.range_guard:
                return base, torch.ones_like(base[..., :1])
            mu = range_scale(eq1, base - eq1, self.limits, joint_axis=0)[..., None]
        return torch.where(mu == 1.0, base, eq1 + mu * (base - eq1)), mu

    def _velocity_guard(self, base_v: torch.Tensor, force_v: torch.Tensor,
                        qd_start: torch.Tensor, idx: torch.Tensor, planned: torch.Tensor
                        ) -> torch.Tensor:
        """λ (5, B, 1) that keeps a replan's velocities inside `velocity_limits`: for rows that
        start moving (any qd_start ≠ 0), the largest λ ∈ [0, 1] with |base′ + λ forcing′| ≤
        v_max τ at every planned sample (normalised time: q′ = τ q̇); 1 for plans from rest,
        which the time scale keeps inside (`pipeline.train.time_scale`)."""
        vmax = self.velocity_limits[:, None, None] * self.tau[idx][None, :, None]  # (5, B, 1)
        room = torch.where(force_v > 0, vmax - base_v, -vmax - base_v)
        ratio = torch.where((force_v != 0) & planned, room / force_v, math.inf)
        lam = ratio.amin(-1, keepdim=True).clamp(0.0, 1.0)
        moving = (qd_start != 0).any(-1)[None, :, None]
        return torch.where(moving, lam, torch.ones_like(lam))

    def _guard(self, base: torch.Tensor, forcing: torch.Tensor) -> torch.Tensor:
        """The range guard's λ (5, B) of joint-major (5, B, T) float64 position parts
        (`adaptation.range_scale`: base = rows [A; B; E], forcing = rows C), or 1 where
        `range_guard` is off."""
        if not self.range_guard:
            return torch.ones_like(base[..., 0])
        return range_scale(base, forcing, self.limits, joint_axis=0)

    def plan_subtask(self, i: int, context: torch.Tensor, arm_lengths: torch.Tensor,
                     q_start: torch.Tensor, qd_start: torch.Tensor | None = None,
                     target: torch.Tensor | None = None) -> torch.Tensor:
        """`forward`'s q (B, T, 5) when every row plans subtask `i` (offline evaluation).

        `forward` gathers each row's rollout maps (B x 5 x (N+3) x 2T floats), which dominates at
        hundreds of rows; here all rows share subtask `i`'s map. Same numbers (a test holds it to
        `forward` at 1e-12); not used by the exported graph, which plans one row at a time.
        The range guard's λ is 1 exactly for a plan inside the ranges, so it is computed only for
        the rows that leave them (`forward` computes it for every row).
        `target`: the wrist points P_d (B, 3) to adapt to (see `adapted`).
        """
        idx = torch.full((len(q_start),), i, dtype=torch.long)
        qd_start = torch.zeros_like(q_start) if qd_start is None else qd_start
        goals, weights = self.adapted(idx, context, arm_lengths, subtask=i, target=target)
        coeffs = self._coefficients(idx, q_start, qd_start, goals, weights)
        pos, vel = self.subtask_maps(i)  # (5, R, T) float64
        nb = _BASE_ROWS
        base = torch.einsum("bjn,jnt->jbt", coeffs[..., :nb], pos[:, :nb])  # (5, B, T)
        forcing = torch.einsum("bjn,jnt->jbt", coeffs[..., nb:], pos[:, nb:])
        q = base + forcing
        if self.range_guard:
            lo, hi = self.limits[:, 0, None], self.limits[:, 1, None]  # (5, 1)
            out = ((q.amin(-1) < lo) | (q.amax(-1) > hi)).any(0)  # (B,)
            # Rows the guards may change: those leaving a range, and moving starts (whose
            # velocities the guard keeps inside, `_velocity_guard`).
            out |= (qd_start != 0).any(-1) & bool(torch.isfinite(self.velocity_limits).any())
            rows = torch.nonzero(out)[:, 0]
            if len(rows):
                off, nv = int(self.map_offset[i]), int(self.n_valid[i])
                pad = self.n_samples - nv

                def held(block: torch.Tensor) -> torch.Tensor:  # (5, 3, n_valid) -> (5, 3, T)
                    return torch.cat([block, block[..., -1:].expand(-1, -1, pad)], -1)

                c = coeffs[rows]
                eq1 = torch.einsum("bjn,jnt->jbt", c[..., :nb],
                                   held(self.base_eq1[:, :, off:off + nv]))
                b, mu = self._start_guard(base[:, rows], eq1)
                lam = self._guard(b, forcing[:, rows])[..., None]  # (5, b, 1)
                eq1_v = self.base_eq1[:, :, off + nv: off + 2 * nv]
                planned = torch.arange(self.n_samples)[None, None, :] < nv
                zero = torch.zeros(5, nb, pad, dtype=DTYPE)
                eq1_v = torch.einsum("bjn,jnt->jbt", c[..., :nb], torch.cat([eq1_v, zero], -1))
                base_v, _ = self._start_guard(
                    torch.einsum("bjn,jnt->jbt", c[..., :nb], vel[:, :nb]), eq1_v, mu)
                force_v = torch.einsum("bjn,jnt->jbt", c[..., nb:], vel[:, nb:])
                lam = torch.minimum(lam, self._velocity_guard(
                    base_v, force_v, qd_start[rows], torch.full((len(rows),), i), planned))
                q[:, rows] = b + forcing[:, rows] * lam
        return q.permute(1, 2, 0)

    def rollout(self, idx: torch.Tensor, q_start: torch.Tensor, qd_start: torch.Tensor,
                goals: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """DMP rollout by the linear maps: q [rad], qd [rad/s], each (B, T, 5).

        Both are joint-major underneath (views of (5, B, T) tensors: each joint's samples are
        contiguous, which the compiled envelope checks vectorise over). Row b reads the columns
        ``map_offset + t`` of `maps` for every t < T, a contiguous read that also runs past its
        subtask's own samples (in bounds: the longest subtask is stored last); samples from
        n_valid on are then replaced, positions by the last one and velocities by 0 (the plan
        ends at rest and stays there). The rows times the coefficients are summed in float64,
        a broadcast product and sum, not a matmul (see `_matvec`), in two parts: the base (rows
        [A; B; E]) and the forcing term (rows C), which the range guard scales by λ (5, B)
        (`_guard`, from the positions; the velocities take the same λ).
        """
        coeffs = self._coefficients(idx, q_start, qd_start, goals, weights)  # (B, 5, R)
        n_valid = self.n_valid[idx]  # (B,)
        steps = torch.arange(self.n_samples, device=q_start.device)
        # windows[j, r, c] = maps[j, r, c : c + T] (a view): one index per row, so the compiled
        # kernel reads each row's T columns as contiguous vectors instead of gathering them.
        windows = self.maps.unfold(2, self.n_samples, 1)
        pos_col = self.map_offset[idx]  # (B,)
        c = coeffs.permute(1, 2, 0)  # (5, R, B)
        if _one_subtask(idx):
            # Offline batches (evaluate, export's parity) plan one subtask in every row: its
            # window is read once and broadcast over the rows. The products and sums below are
            # the same, in the same order, so the plan is bitwise that of the gather.
            shape = (-1, -1, len(idx), -1)
            pos = windows[:, :, pos_col[:1]].expand(shape)
            vel = windows[:, :, (pos_col + n_valid)[:1]].expand(shape)
        else:
            pos, vel = windows[:, :, pos_col], windows[:, :, pos_col + n_valid]  # (5, R, B, T)
        nb, n_rows = _BASE_ROWS, c.shape[1]

        # The sums over the rows written out: the compiled kernel then loops over (joint,
        # sample) once and reads the rows' columns there, instead of a reduction loop over R
        # that redoes the row's index arithmetic for every row.
        def rows_sum(m: torch.Tensor, first: int, stop: int) -> torch.Tensor:
            return sum(c[:, r, :, None] * m[:, r].to(DTYPE) for r in range(first, stop))

        planned = steps[None, None, :] < n_valid[None, :, None]
        end = (n_valid - 1)[None, :, None].expand(c.shape[0], -1, 1)

        def held(part: torch.Tensor) -> torch.Tensor:  # (5, B, T), its sample n_valid - 1 on
            return torch.where(planned, part, part.gather(2, end))

        windows0 = self.base_eq1.unfold(2, self.n_samples, 1)
        if _one_subtask(idx):
            # One window for every row: a batched matrix product over the joints (BLAS), the
            # same sums as `rows_sum` in another order (~1e-16 apart).
            def parts(m: torch.Tensor, first: int, stop: int) -> torch.Tensor:
                m = m[:, first:stop, 0].to(DTYPE)  # (5, R, T)
                return torch.einsum("jrb,jrt->jbt", c[:, first:stop], m)

            p0 = windows0[:, :, pos_col[:1]]
            v0 = windows0[:, :, (pos_col + n_valid)[:1]]
            base_q, force_q = parts(pos, 0, nb), parts(pos, nb, n_rows)
            base_v, force_v = parts(vel, 0, nb), parts(vel, nb, n_rows)
            eq1_q, eq1_v = parts(p0, 0, nb), parts(v0, 0, nb)
        else:
            base_q, force_q = rows_sum(pos, 0, nb), rows_sum(pos, nb, n_rows)
            base_v, force_v = rows_sum(vel, 0, nb), rows_sum(vel, nb, n_rows)
            p0, v0 = windows0[:, :, pos_col], windows0[:, :, pos_col + n_valid]
            eq1_q, eq1_v = rows_sum(p0, 0, nb), rows_sum(v0, 0, nb)
        # Both parts hold their own last planned sample, so q does too, bit for bit, and the
        # guard sees the held samples as they are planned.
        base, mu = self._start_guard(held(base_q), held(eq1_q))
        base_v, _ = self._start_guard(base_v, eq1_v, mu)
        forcing = held(force_q)
        lam = self._guard(base, forcing)[..., None]  # (5, B, 1)
        if self.range_guard:
            lam = torch.minimum(lam, self._velocity_guard(base_v, force_v, qd_start, idx,
                                                          planned))
        q = base + forcing * lam
        qd_raw = base_v + force_v * lam
        qd = torch.where(planned, qd_raw / self.tau[idx][None, :, None], 0.0)
        return q.permute(1, 2, 0), qd.permute(1, 2, 0)

    def forward(self, subtask_index: torch.Tensor, context: torch.Tensor,
                arm_lengths: torch.Tensor, q_start: torch.Tensor,
                qd_start: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Plan a batch of subtasks.

        Parameters
        ----------
        subtask_index : (B,) int64, position in `self.subtasks`
        context : (B, 6) float64 object positions [m] in the task's context order, zero-padded
        arm_lengths : (B, 2) upper arm, forearm [m]
        q_start : (B, 5) current joints [rad]
        qd_start : (B, 5) current joint velocities [rad/s]; None = at rest

        Returns
        -------
        q (B, T, 5) [rad], qd (B, T, 5) [rad/s], n_valid (B,) int64
        """
        q, qd, n_valid, _ = self.plan_with_status(subtask_index, context, arm_lengths, q_start,
                                                  qd_start)
        return q, qd, n_valid

    def plan_with_status(self, subtask_index: torch.Tensor, context: torch.Tensor,
                         arm_lengths: torch.Tensor, q_start: torch.Tensor,
                         qd_start: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """`forward` plus the 'reachable' flag (B,) bool of `adapted_status`: False where no
        posture inside the mechanical ranges puts the patient's wrist within
        `reach_tolerance_m` of the target (the safety envelope maps it to its 'unreachable'
        status and refuses the row)."""
        if qd_start is None:
            qd_start = torch.zeros_like(q_start)
        goals, weights, reachable = self.adapted_status(subtask_index, context, arm_lengths)
        q, qd = self.rollout(subtask_index, q_start, qd_start, goals, weights)
        return q, qd, self.n_valid[subtask_index], reachable

    # -- convenience -----------------------------------------------------------------------

    def context_vector(self, task: str, objects: Mapping[str, Sequence[float]]) -> np.ndarray:
        """The zero-padded context (6,) of `task` from ``{object: (x, y, z)}`` [m]."""
        if task not in TASKS:
            raise PlannerError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
        ctx = np.zeros(CONTEXT_SIZE)
        for j, obj in enumerate(TASKS[task].objects):
            if obj not in objects:
                raise PlannerError(f"task {task}: missing object '{obj}' in {sorted(objects)}")
            ctx[3 * j: 3 * j + 3] = np.asarray(objects[obj], dtype=float)
        return ctx

    def plan(self, task: str, subtask: str, objects: Mapping[str, Sequence[float]],
             arm: Sequence[float], q_start: Sequence[float]) -> dict[str, np.ndarray]:
        """One subtask's trajectory as numpy: ``t`` (T,) [s], ``q``, ``qd`` (T, 5)."""
        if subtask not in self.subtasks or SUBTASKS[subtask].task != task:
            raise PlannerError(f"subtask {subtask!r} of task {task!r} is not in this planner")
        idx = torch.tensor([self.subtasks.index(subtask)])
        ctx = torch.as_tensor(self.context_vector(task, objects), dtype=DTYPE)[None]
        arm_t = torch.as_tensor(np.asarray(arm, dtype=float), dtype=DTYPE).reshape(1, 2)
        q0 = torch.as_tensor(np.asarray(q_start, dtype=float), dtype=DTYPE).reshape(1, 5)
        with torch.no_grad():
            q, qd, n = self(idx, ctx, arm_t, q0)
        n = int(n[0])
        return {"t": np.arange(n) / self.rate_hz, "q": q[0, :n].numpy(), "qd": qd[0, :n].numpy()}


# --------------------------------------------------------------------------- building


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


def _one_subtask(idx: torch.Tensor) -> bool:
    """True when eager code plans a single subtask in every row of `idx` (never while
    `torch.export` or `torch.compile` trace: the exported graph always gathers per row)."""
    if torch.compiler.is_compiling() or torch.compiler.is_exporting() or len(idx) == 0:
        return False
    return bool((idx == idx[0]).all())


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


def rest_posture(demos: pd.DataFrame, fixed_deg: Sequence[float] | None = None) -> np.ndarray:
    """The rest posture (5,) [rad] every task starts from and the rest subtasks return to.

    Rest is a posture, not a point: a patient sits with the forearm on the table and the upper
    arm hanging whatever the arm lengths, so the volunteer's demonstrated rest joints (the median
    start of each task's first subtask, `demos` = ``data/fit/dmp.parquet``) serve every subject.
    A fixed wrist point instead pushes long forearms into shoulder extension (sFE > 0, outside
    the NESM's range). `fixed_deg` (params) overrides the demonstrations.
    """
    if fixed_deg is not None:
        return np.deg2rad(np.asarray(fixed_deg, dtype=float))
    firsts = [t.subtasks[0].id for t in TASKS.values()]
    starts = demos[demos["subtask"].isin(firsts)].pivot_table(
        index=["trial_id", "subtask"], columns="joint", values="q0")
    if starts.empty:
        raise PlannerError("no demonstrated task starts to take the rest posture from")
    return np.median(starts[list(JOINTS)].to_numpy(float), axis=0)


def rest_posture_from_params(params: Any, demos: pd.DataFrame | None) -> np.ndarray:
    """The rest posture (5,) [rad] the stages (evaluate, export) start every task from:
    ``planner.rest_posture_deg`` if set, else the volunteer's demonstrated rest joints."""
    fixed = params.planner.rest_posture_deg
    if fixed is None and demos is None:
        raise PlannerError("data/fit/dmp.parquet: not found, and planner.rest_posture_deg is "
                           "null (set it, or run `fit`)")
    return rest_posture(demos, fixed)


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
