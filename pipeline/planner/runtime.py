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

Where the rest lives: `pipeline.planner.build` makes a `Planner` from the fit's bases, the
networks and the scene (`build_planner`, `planner_from_params`); `pipeline.planner.adaptation`
holds the corrections' maths; `pipeline.planner.scene` the reach targets;
`pipeline.planner.rest` the rest posture.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.planner.adaptation import (
    output_correction,
    palm_correction,
    range_scale,
    reach_error,
    reach_status,
    swivel_search,
)
from pipeline.planner.errors import PlannerError

CONTEXT_SIZE = 6
DTYPE = torch.float64
# Rollout map rows [A; B; E] (the base) before the kernels' rows C (the forcing term).
_BASE_ROWS = 3
MODES = ("swivel", "output", "input")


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
        """e = P_d − FK_patient(Q) (B, 3) [m] (`adaptation.reach_error`)."""
        return reach_error(goals, target, arm_lengths)

    def _output_correction(self, goals: torch.Tensor, err: torch.Tensor,
                           arm_lengths: torch.Tensor) -> torch.Tensor:
        return output_correction(goals, err, arm_lengths, self.limits, self.damping_m)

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
        return palm_correction(goals, self.palm_dir[idx], self.palm_axis[idx],
                               self.palm_fix[idx], self.limits)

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
        a broadcast product and sum, not a matmul (see `adaptation._matvec`), in two parts: the
        base (rows [A; B; E]) and the forcing term (rows C), which the range guard scales by λ
        (5, B)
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


# --------------------------------------------------------------------------- helpers

def _one_subtask(idx: torch.Tensor) -> bool:
    """True when eager code plans a single subtask in every row of `idx` (never while
    `torch.export` or `torch.compile` trace: the exported graph always gathers per row)."""
    if torch.compiler.is_compiling() or torch.compiler.is_exporting() or len(idx) == 0:
        return False
    return bool((idx == idx[0]).all())
