"""Anthropometry adaptation over the arm's redundancy: the swivel search (paper 2.3.2.3, 2.4.1).

The networks give the volunteer's goal posture Q for a context. For a patient with other arm
lengths the wrist must still reach the target P_d, with every joint inside the NESM's mechanical
ranges. Four joints place the wrist (three coordinates): the posture that reaches P_d is one
free parameter away from unique, the swivel angle γ (the elbow's angle on its circle about the
shoulder-wrist axis, `pipeline.core.kinematics`). eFE follows from |P_d| alone (eq. 20); sAA,
sFE, sIE follow from γ in closed form (`kinematics.swivel_postures`).

`swivel_search` sweeps that redundancy instead of assuming it:

1. |P_d| is clipped into the shell the eFE range allows (`kinematics.reach_shell`); a target
   outside it is then unreachable by any posture and will be flagged as such;
2. the postures at `grid` swivel angles over (−π, π] are scored lexicographically: first the
   distance outside the sAA/sFE/sIE ranges (`kinematics.limit_violation`, 0 inside), then —
   where the subtask fixes the hand orientation (`core.targets.fixed_orientation`: the palm
   normal or the thumb side to +y_B, eqs 29–30; eqs 24–25's construction) — the angle that
   remains between that hand axis and its direction with the best wPS inside its range, beyond
   `ORIENTATION_SLACK_RAD` (what the range cuts off and what no wPS can turn), then the squared
   joint distance to the reference posture (the networks' Q, i.e. the learnt, anthropomorphic
   posture; the smallest change of the learnt output);
3. `levels` times, `points` swivel angles spanning ± one step of the previous level around
   the best one are scored the same way (the step shrinks by (points − 1) / 2 per level: with
   the defaults 2° → 0.2° → 0.02° → 0.002°);
4. the best posture is clipped into the ranges (a no-op wherever a feasible posture exists).

Fixed shapes and iteration counts, no Python branching on values, no matmul or linear solve:
it traces with ``torch.export`` and compiles with AOTInductor like the rest of the planner.
Where a posture inside the ranges reaches P_d, the result reaches it up to the final step
(≲ 4e-5 rad of γ, micrometres at the wrist); where none does, the result is the posture with
the least violation, clipped, and its wrist misses P_d: `reach_status` turns that miss into the
planner's 'unreachable' flag.
"""

from __future__ import annotations

import math

import torch

from pipeline.core.kinematics import (
    forward_kinematics,
    limit_violation,
    link_rotations,
    reach_shell,
    swivel_postures,
)

# Scores within this of the best are ties at a level of the lexicographic order [rad].
_TIE_RAD = 1e-12
# Hand-orientation errors up to this do not move the posture away from the learnt one (the
# third score decides among them); above it the search turns the arm to reduce the error. A
# third of eq. 36's π/12 threshold: the learnt posture is kept wherever it already meets the
# threshold with margin.
ORIENTATION_SLACK_RAD = math.radians(5.0)
# First-level swivel angles packed around the shoulder singularity, per side, geometrically
# from the first to the second offset [rad]; each cell at least the floor wide [rad].
_SINGULAR_STEPS = 12
_SINGULAR_SPAN_RAD = (1e-6, 0.3)
_SINGULAR_CELL_FLOOR_RAD = 1e-7


def search_constants() -> dict[str, float | int]:
    """The swivel search's fixed constants, for the planner description (the C++ runtime reads
    them from there rather than writing them a second time)."""
    return {"tie_rad": _TIE_RAD, "orientation_slack_rad": ORIENTATION_SLACK_RAD,
            "singular_steps": _SINGULAR_STEPS, "singular_first_rad": _SINGULAR_SPAN_RAD[0],
            "singular_last_rad": _SINGULAR_SPAN_RAD[1],
            "singular_cell_floor_rad": _SINGULAR_CELL_FLOOR_RAD}


def _pick(first: torch.Tensor, second: torch.Tensor, third: torch.Tensor) -> torch.Tensor:
    """Index (B,) of the lexicographic minimum of three (B, K) scores."""
    inf = torch.full_like(first, math.inf)
    keep = first <= first.amin(-1, keepdim=True) + _TIE_RAD
    second = torch.where(keep, second, inf)
    keep = keep & (second <= second.amin(-1, keepdim=True) + _TIE_RAD)
    return torch.where(keep, third, inf).argmin(-1)


def _hand_components(q4: torch.Tensor, palm_dir: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """(R_04 e_x · d, R_04 e_y · d) of `palm_dir` d on NESM joints `q4` (see `palm_wps`)."""
    c1, s1 = torch.cos(q4[..., 0]), torch.sin(q4[..., 0])
    c2, s2 = torch.cos(q4[..., 1]), torch.sin(q4[..., 1])
    c3, s3 = torch.cos(q4[..., 2]), -torch.sin(q4[..., 2])
    c4, s4 = torch.cos(q4[..., 3]), -torch.sin(q4[..., 3])
    dx, dy, dz = palm_dir[..., 0], palm_dir[..., 1], palm_dir[..., 2]
    a0 = c2 * dx + s1 * s2 * dy - c1 * s2 * dz  # R_02 columns . d
    a1 = c1 * dy + s1 * dz
    a2 = s2 * dx - s1 * c2 * dy + c1 * c2 * dz
    b0 = c3 * a0 + s3 * a1  # R_03
    b1 = c3 * a1 - s3 * a0
    return c4 * b0 - s4 * a2, b1


def _wps_from_components(da: torch.Tensor, db: torch.Tensor,
                         palm_axis: torch.Tensor | None) -> torch.Tensor:
    palm = torch.atan2(da, db)  # x_H(q5) . d = sin q5 da + cos q5 db
    if palm_axis is None:
        return palm
    thumb = torch.atan2(-db, da)  # y_H(q5) . d = cos q5 da − sin q5 db
    return (1 - palm_axis) * palm + palm_axis * thumb


def palm_wps(q4: torch.Tensor, palm_dir: torch.Tensor, palm_axis: torch.Tensor | None = None
             ) -> torch.Tensor:
    """Eqs 24–25: the wPS (...) [rad] turning the hand axis closest to `palm_dir` (..., 3) on
    NESM joints `q4` (..., 4): the palm normal x_H where `palm_axis` (...) is 0 (or None), the
    thumb side y_H where it is 1 (`core.targets.fixed_orientation`). The same as
    `kinematics.wps_for_palm` / `kinematics.wps_phase` (tested), with the columns of R_04 =
    R_x(q1) R_y(q2) R_z(−q3) R_y(−q4) dotted with the direction written out (no 3 × 3 products
    over the swivel grid); `palm_correction` uses the same two formulas."""
    da, db = _hand_components(q4, palm_dir)
    return _wps_from_components(da, db, palm_axis)


def _scores(target: torch.Tensor, gamma: torch.Tensor, d3: torch.Tensor, d5: torch.Tensor,
            q_ref: torch.Tensor, limits: torch.Tensor, palm_dir: torch.Tensor,
            palm_fix: torch.Tensor, palm_axis: torch.Tensor | None
            ) -> tuple[torch.Tensor, ...]:
    """Postures (B, K, 4) at swivel angles `gamma` (B, K) and their three scores (B, K).

    The second score is the orientation error that remains with the best wPS inside its range
    (the angle between the constrained hand axis and its direction), less
    `ORIENTATION_SLACK_RAD`: it counts both what the wPS range cuts off and what no wPS can
    turn (the direction's component along the forearm axis, which wPS turns about)."""
    q = swivel_postures(target[:, None, :], gamma, d3[:, None], d5[:, None])
    nesm_out = limit_violation(q[..., :3], limits[:3])
    axis = None if palm_axis is None else palm_axis[:, None]
    da, db = _hand_components(q, palm_dir[:, None, :])
    wps = _wps_from_components(da, db, axis)
    wps = torch.minimum(torch.maximum(wps, limits[4, 0]), limits[4, 1])
    palm_dot = torch.sin(wps) * da + torch.cos(wps) * db  # x_H(wPS) . d
    thumb_dot = torch.cos(wps) * da - torch.sin(wps) * db  # y_H(wPS) . d
    dot = palm_dot if axis is None else (1 - axis) * palm_dot + axis * thumb_dot
    err = torch.acos(torch.clamp(dot, -1.0, 1.0))
    orient_out = torch.clamp(err - ORIENTATION_SLACK_RAD, min=0.0) * palm_fix[:, None]
    dist = ((q[..., :3] - q_ref[:, None, :3]) ** 2).sum(-1)
    return q, nesm_out, orient_out, dist


def _circle_frame(p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The shoulder-wrist axis n and the elbow circle's basis u (elbow-down), v = u × n, each
    (B, 3), as `kinematics.swivel_postures` builds them."""
    n = p / p.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    zero = torch.zeros_like(n[:, 0])
    u_down = torch.stack([zero, zero, zero - 1.0], -1) + n[:, 2:3] * n
    u_fwd = torch.stack([zero + 1.0, zero, zero], -1) - n[:, 0:1] * n
    norm_down = u_down.norm(dim=-1, keepdim=True)
    u = torch.where(norm_down > 1e-9, u_down / norm_down.clamp_min(1e-12),
                    u_fwd / u_fwd.norm(dim=-1, keepdim=True).clamp_min(1e-12))
    return n, u, torch.cross(u, n, dim=-1)


def _candidates(p: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """First-level swivel angles (B, K) and each one's spacing to its neighbours (B, K) [rad]:
    the first refinement spans ± that spacing, so it reaches into both neighbouring cells (a
    feasible interval's edge between an infeasible and a feasible grid angle is found).

    A uniform grid of `grid` angles over (−π, π], plus angles packed geometrically (1e-6 ..
    0.3 rad, `_SINGULAR_STEPS` per side) around γ_s, the swivel that brings the elbow nearest
    the sAA axis (+x, sFE = −90°): there sAA and sIE align, the swivel chart is singular and
    sAA, sIE turn through up to 180° over a sliver of γ, so a feasible interval there can be
    far narrower than the uniform step.
    """
    step = 2 * math.pi / grid
    uniform = (torch.arange(grid, dtype=p.dtype, device=p.device) + 0.5) * step - math.pi
    # gamma_s = argmax of the elbow's x over its circle: atan2(v_x, u_x) in the circle's basis,
    # i.e. the swivel of the posture whose elbow direction is nearest +x.
    _, u, v = _circle_frame(p)
    g_s = torch.atan2(v[:, 0], u[:, 0])  # (B,)
    first, last = _SINGULAR_SPAN_RAD
    h = torch.logspace(math.log10(first), math.log10(last), _SINGULAR_STEPS, dtype=p.dtype,
                       device=p.device)
    ratio = (last / first) ** (1 / (_SINGULAR_STEPS - 1))
    near = torch.cat([-h.flip(0), torch.zeros_like(h[:1]), h])
    near_cell = torch.cat([h.flip(0), h[:1], h]) * (ratio - 1) + _SINGULAR_CELL_FLOOR_RAD
    rows = torch.zeros_like(g_s)[:, None]  # broadcasts to the batch (no size read off it)
    gamma = torch.cat([uniform[None, :] + rows, g_s[:, None] + near[None, :]], -1)
    gamma = torch.remainder(gamma + math.pi, 2 * math.pi) - math.pi
    cells = torch.cat([torch.full((grid,), step, dtype=p.dtype, device=p.device),
                       near_cell])[None, :] + rows
    return gamma, cells


def _reference_swivel(q_ref: torch.Tensor, p: torch.Tensor, d3: torch.Tensor, d5: torch.Tensor
                      ) -> torch.Tensor:
    """Swivel (B,) [rad] of the reference posture's elbow (patient's arm) on the circle of the
    target `p`: the angle of its projection in the circle's plane."""
    elbow = forward_kinematics(q_ref, d3, d5).elbow
    n, u, v = _circle_frame(p)
    rel = elbow - (elbow * n).sum(-1, keepdim=True) * n
    return torch.atan2((rel * v).sum(-1), (rel * u).sum(-1))


def swivel_search(q_ref: torch.Tensor, target: torch.Tensor, arm_lengths: torch.Tensor,
                  limits: torch.Tensor, palm_dir: torch.Tensor, palm_fix: torch.Tensor,
                  grid: int = 180, levels: int = 3, points: int = 21, sweep: bool = True,
                  palm_axis: torch.Tensor | None = None) -> torch.Tensor:
    """NESM goal joints (B, 4) [rad]: the posture reaching `target` inside `limits` nearest
    `q_ref` over the swivel angle (see the module docstring).

    Parameters
    ----------
    q_ref : (B, 5) [rad] reference posture (the networks' goal, or the last loop's)
    target : (B, 3) [m] wrist target P_d in the shoulder frame
    arm_lengths : (B, 2) [m] upper arm, forearm of the patient
    limits : (5, 2) [rad] joint ranges (±inf: unbounded)
    palm_dir : (B, 3) the direction the constrained hand axis must point along; palm_fix :
        (B,) 1 where the subtask fixes the hand orientation; palm_axis : (B,) 0 = the palm
        normal (None: every row), 1 = the thumb side (the planner's buffers of
        `core.targets.fixed_orientation`)
    grid, levels, points : the sweep (`params.yaml: planner.adaptation.swivel`)
    sweep : False: skip the first level and refine around `q_ref`'s own swivel (± one grid
        step) — the later loops of the planner, whose reference is the first loop's result
    """
    d3, d5 = arm_lengths[:, 0], arm_lengths[:, 1]
    r_min, r_max = reach_shell(d3, d5, (limits[3, 0], limits[3, 1]))
    dist = target.norm(dim=-1)
    scale = torch.minimum(torch.maximum(dist, r_min), r_max) / dist.clamp_min(1e-9)
    p = target * scale[:, None]  # inside the eFE shell: eq. 20 then has an in-range elbow
    if sweep:
        gamma, spacing = _candidates(p, grid)
        _, v1, v2, dd = _scores(p, gamma, d3, d5, q_ref, limits, palm_dir, palm_fix, palm_axis)
        pick = _pick(v1, v2, dd)[:, None]
        best, step = gamma.gather(1, pick), spacing.gather(1, pick)  # (B, 1)
    else:
        best = _reference_swivel(q_ref, p, d3, d5)[:, None]
        step = torch.full_like(best, 2 * math.pi / grid)
    half = (points - 1) // 2
    offsets = torch.arange(-half, half + 1, dtype=target.dtype, device=target.device) / half
    for _ in range(levels):
        gamma = best + step * offsets[None, :]
        _, v1, v2, dd = _scores(p, gamma, d3, d5, q_ref, limits, palm_dir, palm_fix, palm_axis)
        best = gamma.gather(1, _pick(v1, v2, dd)[:, None])
        step = step / half
    q = swivel_postures(p, best[:, 0], d3, d5)
    return torch.minimum(torch.maximum(q, limits[:4, 0]), limits[:4, 1])


def reach_status(goals: torch.Tensor, target: torch.Tensor, arm_lengths: torch.Tensor,
                 limits: torch.Tensor, tolerance_m: float, point_target: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Reach error (B,) [m] and the 'reachable' flag (B,) bool of adapted goals (B, 5).

    A row is reachable when its goal lies inside `limits` (5, 2) [rad] (1e-9 rad slack) and,
    where the subtask's target is a wrist point (`point_target` (B,) 1), its wrist is within
    `tolerance_m` of `target`. Rest subtasks (`point_target` 0) end at the rest posture, a
    joint target: only the ranges apply.
    """
    wrist = forward_kinematics(goals, arm_lengths[:, 0], arm_lengths[:, 1]).wrist
    error = (target - wrist).norm(dim=-1)
    inside = ((goals >= limits[:, 0] - 1e-9) & (goals <= limits[:, 1] + 1e-9)).all(-1)
    near = (error <= tolerance_m) | (point_target < 0.5)
    return error, inside & near


def range_scale(base: torch.Tensor, forcing: torch.Tensor, limits: torch.Tensor,
                joint_axis: int = 1) -> torch.Tensor:
    """Largest λ in [0, 1] per row and joint ((B, 5), or (5, B) joint-major) with
    base + λ · forcing inside `limits` at every sample.

    The DMP rollout is linear in its parts: q(t) = base(t) + forcing(t) with base = A q_start +
    B Q (+ the start-velocity response) and forcing = C k w (eq. 2). From rest, base is the
    critically damped response from q_start to Q (no overshoot; eq. 1 with f = 0), so where
    q_start and Q are inside the ranges λ = 0 is always inside, and the λ returned is the least
    shrinking of the learnt shape (per joint) that keeps the whole plan inside; 1 where the plan
    already is. Samples past a subtask's end repeat its last one and change nothing.

    Parameters
    ----------
    base, forcing : (B, 5, T) [rad] the two parts of the planned positions, time last; the
        joints on axis `joint_axis` (1; 0 for the planner's joint-major (5, B, T) rollout)
    limits : (5, 2) [rad] (±inf: unbounded, λ = 1)
    """
    shape = [1] * base.dim()
    shape[joint_axis] = limits.shape[0]
    lo, hi = limits[:, 0].reshape(shape), limits[:, 1].reshape(shape)
    # The edge the forcing pushes towards, and the λ that reaches it (inf where f = 0).
    room = torch.where(forcing > 0, hi - base, lo - base)
    ratio = torch.where(forcing != 0, room / forcing, math.inf)
    return ratio.amin(-1).clamp(0.0, 1.0)


# ------------------------------------------------------------------- the output mode, the palm


def reach_error(goals: torch.Tensor, target: torch.Tensor, arm_lengths: torch.Tensor
                ) -> torch.Tensor:
    """e = P_d − FK_patient(Q) (B, 3) [m]: the wrist's miss for arm lengths (B, 2)."""
    wrist = forward_kinematics(goals, arm_lengths[:, 0], arm_lengths[:, 1]).wrist
    return target - wrist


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


def min_norm_step(jac: torch.Tensor, err: torch.Tensor, damping_m: float) -> torch.Tensor:
    """Jᵀ(JJᵀ + λ²I)⁻¹ e (B, 4): the damped minimum-norm joint step for a wrist error."""
    jjt = ((jac[:, :, None, :] * jac[:, None, :, :]).sum(-1)
           + (damping_m**2) * torch.eye(3, dtype=jac.dtype))
    return _matvec(jac.transpose(1, 2), _solve_spd3(jjt, err))


def output_correction(goals: torch.Tensor, err: torch.Tensor, arm_lengths: torch.Tensor,
                      limits: torch.Tensor, damping_m: float) -> torch.Tensor:
    """Q ← Q + J⁺e on the NESM joints (the ``output`` mode), kept inside `limits` (5, 2).

    A joint that the minimum-norm step would push past its range is held at the limit and
    the step is solved again with the other joints (the columns of the held ones zeroed);
    the result is clamped once more. Fixed operations, no branching: export-friendly.
    """
    jac = wrist_position_jacobian(goals, arm_lengths[:, 0], arm_lengths[:, 1])  # (B, 3, 4)
    q4 = goals[:, :4]
    lo, hi = limits[:4, 0], limits[:4, 1]
    first = q4 + min_norm_step(jac, err, damping_m)
    held = torch.minimum(torch.maximum(first, lo), hi)
    free = (held == first).to(goals.dtype)  # (B, 4)
    residual = err - _matvec(jac, held - q4)  # linearised error left
    second = held + min_norm_step(jac * free[:, None, :], residual, damping_m)
    second = torch.minimum(torch.maximum(second, lo), hi)
    # The re-solve can be ill-conditioned (the free joints near a singular set) and a target
    # may be out of reach inside the ranges: keep, per request, whichever of the unchanged
    # goal and the two clamped candidates puts the wrist nearest the target, so a loop never
    # increases the reach error.
    target = forward_kinematics(goals, arm_lengths[:, 0], arm_lengths[:, 1]).wrist + err
    best = torch.cat([torch.minimum(torch.maximum(q4, lo), hi), goals[:, 4:]], dim=1)
    best_err = reach_error(best, target, arm_lengths).norm(dim=1)
    for cand4 in (held, second):
        cand = torch.cat([cand4, goals[:, 4:]], dim=1)
        cand_err = reach_error(cand, target, arm_lengths).norm(dim=1)
        better = cand_err < best_err
        best = torch.where(better[:, None], cand, best)
        best_err = torch.where(better, cand_err, best_err)
    return best


def palm_correction(goals: torch.Tensor, palm_dir: torch.Tensor, palm_axis: torch.Tensor,
                    palm_fix: torch.Tensor, limits: torch.Tensor) -> torch.Tensor:
    """wPS of the goal from the subtask's fixed orientation target on the adapted NESM
    joints (`core.targets.fixed_orientation`: palm normal or thumb side to +y_B, eqs 29-30;
    eqs 24-25's construction): the adaptation moved the arm, so the demonstrated wPS no
    longer turns the hand where the task needs it. Kept in the wPS range; subtasks without
    a fixed orientation (pouring, the mouth, rest) keep the learnt wPS."""
    nesm = torch.cat([goals[:, :4], torch.zeros_like(goals[:, :1])], -1)
    r04 = link_rotations(nesm)[3]
    d = palm_dir
    da, db = (r04[:, :, 0] * d).sum(-1), (r04[:, :, 1] * d).sum(-1)
    thumb = palm_axis  # 1: the thumb side y_H, 0: the palm normal x_H
    wps = (1 - thumb) * torch.atan2(da, db) + thumb * torch.atan2(-db, da)
    wps = torch.minimum(torch.maximum(wps, limits[4, 0]), limits[4, 1])
    fix = palm_fix
    return torch.cat([goals[:, :4], (fix * wps + (1 - fix) * goals[:, 4])[:, None]], -1)
