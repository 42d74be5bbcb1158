"""The paper's traditional planners (section 2.4): a cubic Cartesian path followed by IK.

Both methods are given the same `pipeline.core.targets.Targets` as the DMP planner — per subtask
a wrist point and a hand axis (palm normal or thumb side) with its target direction — and share
the path of eq. 19: the wrist moves from its start point to the target with zero velocity at both
ends over a duration D; the constrained hand axis turns from its start direction to the target
direction on the great circle between them with the same cubic time law. They differ in how the
path becomes joint angles.

Implementation choices and where they come from
-----------------------------------------------
=============================================  ==========================================
choice                                         source
=============================================  ==========================================
cubic path, zero velocity at both ends         2.4, eq. 19
same D for all three methods (the DMP's τ)     paper silent; `evaluate.duration_s` can fix it
orientation path (great circle, eq. 19 law)    paper silent (eq. 19 is written for "pose")
targets (wrist, hand axis + direction)         2.6.2.4 eqs 27-34 via `core.targets` (the
                                               subtasks the paper does not score: rest =
                                               the rest posture's pose, mouth = the
                                               demonstrated palm; paper silent)
IK-J: q̇ = J_A⁻¹(q)(ẋ_d + K e), Euler steps     2.4.2, eq. 26 (Siciliano et al. 2010)
IK-J task vector: wrist (3) + 2 components      paper silent on the orientation coordinates;
  of the hand axis orthogonal to its target    5 DoF need 5 task rows, and one axis
                                               direction has 2
IK-J K diagonal, 20 s⁻¹, Euler at 1 kHz        2.4.2 ("K ... usually diagonal"); values
                                               paper silent (`evaluate.ik_gain_*`, `rate_hz`)
IK-J singularity: cond(J_A) > 1e6 stops it     paper silent (eq. 26 has no handling)
IK-J no joint limits, no anthropomorphism      2.4.2 and 4 ("does not guarantee
                                               physiological configuration")
IK-S elbow angle from the wrist distance       2.4.1, eq. 20
IK-S swivel γ fixed a priori (30° lateral)     2.4.1 (γ "introduced for guaranteeing
                                               anthropomorphic criteria"; the value is
                                               paper silent: `evaluate.swivel_deg`)
IK-S of the two elbows the one inside the      2.4.1 ("the solution with the four angles
  physiological ranges                         in the physiological range is selected")
IK-S shoulder angles from the elbow point      2.4.1, eqs 21-23 (our chain's analogue)
IK-S wPS from the hand-axis constraint         2.4.1, eqs 24-25, generalised to the
                                               target's axis and direction (eq. 24 palm
                                               down, eq. 25 palm left are two cases)
IK-S first sample = the IK of the start point  2.4.1 (γ is imposed, so it may differ from
                                               the current joints: reported as start jump)
=============================================  ==========================================

- `ik_inverse_jacobian` (2.4.2, eq. 26): nothing keeps the arm anthropomorphic: it may drift
  out of the physiological ranges (reported by PhJL, never corrected here); a near-singular J_A
  stops the motion and is reported as the failure reason.
- `ik_swivel` (2.4.1, eqs 20–25): closed-form IK with a swivel angle γ fixed a priori; of the two
  elbow placements lying in the plane γ defines (γ and γ + π on the elbow circle) the one whose
  whole motion stays in the physiological ranges is chosen, as the paper does. When neither does,
  or the path leaves the arm's reach, that is the reported failure reason.

Everything is batched over B positions: joint arrays (B, T, 5) [rad] on the time grid
`t = linspace(0, D, round(D·rate_hz) + 1)`, like the DMP planner's output. `plan_inverse_jacobian`
and `plan_swivel` are the two as `pipeline.evaluate.methods` registers them (one subtask's target
and the shared `BaselineSettings`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core import kinematics as kin
from pipeline.core.targets import SubtaskTarget

# Margin inside the arm's reach annulus [m] below which a wrist point counts as unreachable.
_REACH_MARGIN_M = 1e-6


@dataclass(frozen=True)
class BaselineResult:
    """Joint trajectories of one subtask planned for B positions.

    Attributes
    ----------
    q : array (B, T, 5)
        Joint angles [rad] on the grid `t`.
    t : array (T,)
        Time from the subtask start [s].
    failure : array (B,) of str
        Why the method itself gave up on a position ("" when it did not), e.g. a singular
        Jacobian or an unreachable path; the performance indices judge the rest.
    """

    q: np.ndarray
    t: np.ndarray
    failure: np.ndarray

    @property
    def n_valid(self) -> np.ndarray:
        return np.full(self.q.shape[0], self.q.shape[1], dtype=np.int64)


def time_grid(duration: float, rate_hz: float) -> np.ndarray:
    """Samples (T,) [s] from 0 to `duration` inclusive, spaced as close to 1/`rate_hz` as an
    integer number of steps allows (the planner's grid: round(D·rate) + 1 samples)."""
    n = round(duration * rate_hz) + 1
    return np.linspace(0.0, duration, max(n, 2))


def cubic_profile(t: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 19 normalised: s(t) = 3 (t/D)² − 2 (t/D)³ ∈ [0, 1] and its derivative ṡ [1/s]."""
    u = np.clip(np.asarray(t, dtype=float) / duration, 0.0, 1.0)
    s = 3.0 * u**2 - 2.0 * u**3  # eq. 19 with z_i = 0, z_f = 1
    s_dot = (6.0 * u - 6.0 * u**2) / duration
    return s, s_dot


def cubic_path(
    x_start: np.ndarray, x_end: np.ndarray, t: np.ndarray, duration: float
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 19: z(t) = −2 (z_f − z_i) t³/D³ + 3 (z_f − z_i) t²/D² + z_i, batched.

    Parameters
    ----------
    x_start, x_end : array (B, d)
    t : array (T,) [s]
    duration : float, D [s]

    Returns
    -------
    x, x_dot : arrays (B, T, d) — position and velocity [unit/s].
    """
    s, s_dot = cubic_profile(t, duration)
    delta = np.asarray(x_end, float) - np.asarray(x_start, float)
    x = np.asarray(x_start, float)[:, None, :] + s[None, :, None] * delta[:, None, :]
    return x, s_dot[None, :, None] * delta[:, None, :]


def palm_path(
    n_start: np.ndarray, n_end: np.ndarray, t: np.ndarray, duration: float
) -> tuple[np.ndarray, np.ndarray]:
    """The palm direction turned from `n_start` to `n_end` (B, 3) on their great circle with the
    cubic time law of eq. 19 (zero angular speed at both ends).

    Returns unit vectors n_d (B, T, 3) and their time derivative (B, T, 3) [1/s]. Opposite
    directions turn about an arbitrary axis orthogonal to both.
    """
    a = np.asarray(n_start, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.asarray(n_end, float)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    cos_total = np.clip(np.sum(a * b, -1), -1.0, 1.0)
    total = np.arccos(cos_total)  # (B,)
    # In-plane unit vector orthogonal to a, towards b (any orthogonal one when b = ±a).
    perp = b - cos_total[:, None] * a
    norm = np.linalg.norm(perp, axis=-1, keepdims=True)
    fallback, _ = kin.tangent_basis(a)
    perp = np.where(norm > 1e-9, perp / np.maximum(norm, 1e-12), fallback)
    s, s_dot = cubic_profile(t, duration)
    angle = s[None, :] * total[:, None]  # (B, T)
    rate = s_dot[None, :] * total[:, None]
    c, sn = np.cos(angle)[..., None], np.sin(angle)[..., None]
    n = c * a[:, None, :] + sn * perp[:, None, :]
    n_dot = rate[..., None] * (-sn * a[:, None, :] + c * perp[:, None, :])
    return n, n_dot


def _start_state(q_start: np.ndarray, upper_arm: np.ndarray, forearm: np.ndarray, axis: str):
    pose = kin.forward_kinematics(q_start, upper_arm, forearm)
    return pose.wrist, pose.hand[..., :, kin.HAND_AXES[axis]]


def ik_inverse_jacobian(
    q_start: np.ndarray,
    wrist_target: np.ndarray,
    palm_target: np.ndarray,
    upper_arm: np.ndarray | float,
    forearm: np.ndarray | float,
    duration: float,
    rate_hz: float,
    gain_position: float,
    gain_orientation: float,
    max_condition: float = 1e6,
    axis: str = "palm",
) -> BaselineResult:
    """IK with the inverse Jacobian (paper 2.4.2, eq. 26) along the eq. 19 path, batched.

    Parameters
    ----------
    q_start : array (B, 5) [rad]
        Configuration at the subtask start (the previous subtask's end).
    wrist_target : array (B, 3) [m]
    palm_target : array (B, 3)
        Desired direction of the hand `axis` at the end (unit vector, base frame).
    upper_arm, forearm : float or array (B,) [m]
    duration : float, D of eq. 19 [s]
    rate_hz : float
        Euler step 1/rate_hz and the output grid.
    gain_position, gain_orientation : float
        Diagonal K of eq. 26 [1/s] for the wrist rows and the two palm rows.
    max_condition : float
        A row whose cond(J_A) exceeds this is stopped at its last good sample and reported as
        a singularity (the paper's method has no singularity handling).
    axis : "palm" | "thumb"
        The hand axis the two orientation rows control (x_H or y_H).

    Returns
    -------
    BaselineResult with q (B, T, 5).
    """
    q_start = np.asarray(q_start, dtype=float)
    n_pos = q_start.shape[0]
    upper_arm = np.broadcast_to(np.asarray(upper_arm, float), (n_pos,))
    forearm = np.broadcast_to(np.asarray(forearm, float), (n_pos,))
    t = time_grid(duration, rate_hz)
    dt = t[1] - t[0]
    wrist0, palm0 = _start_state(q_start, upper_arm, forearm, axis)
    p_d, p_d_dot = cubic_path(wrist0, wrist_target, t, duration)
    n_d, n_d_dot = palm_path(palm0, palm_target, t, duration)
    gain = np.array([gain_position] * 3 + [gain_orientation] * 2)
    # The palm coordinates are the palm normal's components in the plane orthogonal to the
    # desired direction n_d(t): both are 0 on the path, so the palm part of x_d is 0 and that of
    # ẋ_d is ṅ_d projected on the same plane (t1, t2 of `kinematics.tangent_basis`).
    t1, t2 = kin.tangent_basis(n_d)  # (B, T, 3)
    x_d_dot = np.concatenate(
        [p_d_dot, np.sum(n_d_dot * t1, -1, keepdims=True),
         np.sum(n_d_dot * t2, -1, keepdims=True)], -1)

    q = np.empty((n_pos, len(t), 5))
    q[:, 0] = q_start
    stopped = np.zeros(n_pos, dtype=bool)
    failure = np.full(n_pos, "", dtype=object)
    for k in range(len(t) - 1):
        qk = q[:, k]
        x, jac = task_state(qk, upper_arm, forearm, t1[:, k], t2[:, k], axis)
        sv = np.linalg.svd(jac, compute_uv=False)
        singular = (sv[:, -1] * max_condition < sv[:, 0]) & ~stopped
        if np.any(singular):
            for i in np.flatnonzero(singular):
                failure[i] = f"singular Jacobian (cond > {max_condition:.0e}) at t = {t[k]:.3f} s"
            stopped |= singular
        error = -x
        error[:, :3] += p_d[:, k]  # e = x_d − x_e
        v = x_d_dot[:, k] + gain * error  # eq. 26: ẋ_d + K e
        if np.any(stopped):
            q_dot = np.zeros_like(qk)
            ok = ~stopped
            if np.any(ok):
                q_dot[ok] = np.linalg.solve(jac[ok], v[ok][..., None])[..., 0]
        else:
            q_dot = np.linalg.solve(jac, v[..., None])[..., 0]
        q[:, k + 1] = qk + dt * q_dot  # Euler step
    return BaselineResult(q=q, t=t, failure=failure.astype(str))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (3) with broadcasting; np.cross's overhead dominates here."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def task_state(q: np.ndarray, upper_arm: np.ndarray, forearm: np.ndarray, t1: np.ndarray,
               t2: np.ndarray, axis: str = "palm") -> tuple[np.ndarray, np.ndarray]:
    """Task vector x (B, 5) and its Jacobian J_A (B, 5, 5) in one pass over the chain.

    The same quantities as `kinematics.task_coordinates` / `kinematics.analytical_jacobian`
    (for ``axis="palm"``) with the plane orthogonal to the target direction spanned by `t1`,
    `t2` (B, 3) given, computed from one evaluation of the link rotations (the Euler loop of
    eq. 26 calls this once per step). `axis` "thumb" uses y_H instead of the palm normal x_H.
    """
    r01, r02, r03, r04, r05 = kin.link_rotations(q)
    elbow = -r02[..., :, 2] * upper_arm[:, None]
    wrist = elbow - r04[..., :, 2] * forearm[:, None]
    # x_H = R_05 e_y, y_H = R_05 e_x (kinematics.HAND_AT_ZERO)
    normal = r05[..., :, 1] if axis == "palm" else r05[..., :, 0]
    ex = np.zeros_like(wrist)
    ex[:, 0] = 1.0
    axes = np.stack([ex, r01[..., :, 1], -r02[..., :, 2], -r03[..., :, 1], -r04[..., :, 2]], 1)
    lever = np.stack([wrist, wrist, wrist, wrist - elbow, wrist - elbow], 1)
    linear = _cross(axes, lever)  # (B, 5, 3): d wrist / d q_i
    dn = _cross(axes, normal[:, None, :])  # d x_H / d q_i
    jac = np.concatenate([np.swapaxes(linear, 1, 2), (dn @ t1[:, :, None]).swapaxes(1, 2),
                          (dn @ t2[:, :, None]).swapaxes(1, 2)], 1)
    x = np.concatenate([wrist, np.sum(normal * t1, -1, keepdims=True),
                        np.sum(normal * t2, -1, keepdims=True)], -1)
    return x, jac


def _reachable(points: np.ndarray, upper_arm: np.ndarray, forearm: np.ndarray) -> np.ndarray:
    """Mask (B,) of rows whose every wrist point (B, T, 3) lies inside the reach annulus."""
    dist = np.linalg.norm(points, axis=-1)
    lo = np.abs(upper_arm - forearm)[:, None] + _REACH_MARGIN_M
    hi = (upper_arm + forearm)[:, None] - _REACH_MARGIN_M
    return np.all((dist >= lo) & (dist <= hi) & np.isfinite(dist), axis=-1)


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def ik_swivel(
    q_start: np.ndarray,
    wrist_target: np.ndarray,
    palm_target: np.ndarray,
    upper_arm: np.ndarray | float,
    forearm: np.ndarray | float,
    duration: float,
    rate_hz: float,
    swivel: float,
    limits_rad: np.ndarray,
    axis: str = "palm",
) -> BaselineResult:
    """IK with a fixed swivel angle (paper 2.4.1, eqs 20–25) along the eq. 19 path, batched.

    Parameters
    ----------
    q_start : array (B, 5) [rad]
        Start configuration; only its wrist point and palm normal are used (the method imposes
        its own γ, so the first sample may differ from `q_start`).
    wrist_target, palm_target : arrays (B, 3)
    upper_arm, forearm : float or array (B,) [m]
    duration, rate_hz : float
    swivel : float
        γ [rad], fixed a priori (our convention: 0 elbow down, > 0 lateral; `kinematics`).
    limits_rad : array (5, 2)
        Physiological ranges used to choose between the two elbow placements.
    axis : "palm" | "thumb"
        The hand axis wPS turns towards the interpolated target direction (eqs 24-25).

    Returns
    -------
    BaselineResult; `failure` names unreachable paths and motions with no elbow placement
    inside the physiological ranges (the placement with the smaller excursion is returned).
    """
    q_start = np.asarray(q_start, dtype=float)
    n_pos = q_start.shape[0]
    upper_arm = np.broadcast_to(np.asarray(upper_arm, float), (n_pos,))
    forearm = np.broadcast_to(np.asarray(forearm, float), (n_pos,))
    wrist_target = np.broadcast_to(np.asarray(wrist_target, float), (n_pos, 3))
    palm_target = np.broadcast_to(np.asarray(palm_target, float), (n_pos, 3))
    # Every sample is independent: work in chunks of positions whose (2, chunk, T, 5) arrays
    # stay in cache (one big batch is memory-bound and slower than a loop).
    parts = [
        _ik_swivel_batch(q_start[sl], wrist_target[sl], palm_target[sl], upper_arm[sl],
                         forearm[sl], duration, rate_hz, swivel, limits_rad, axis)
        for sl in (slice(lo, lo + _SWIVEL_CHUNK) for lo in range(0, n_pos, _SWIVEL_CHUNK))
    ]
    return BaselineResult(q=np.concatenate([p.q for p in parts]), t=parts[0].t,
                          failure=np.concatenate([p.failure for p in parts]))


_SWIVEL_CHUNK = 16


def _ik_swivel_batch(q_start, wrist_target, palm_target, upper_arm, forearm, duration,
                     rate_hz, swivel, limits_rad, axis) -> BaselineResult:
    n_pos = q_start.shape[0]
    t = time_grid(duration, rate_hz)
    wrist0, palm0 = _start_state(q_start, upper_arm, forearm, axis)
    p_d, _ = cubic_path(wrist0, wrist_target, t, duration)
    n_d, _ = palm_path(palm0, palm_target, t, duration)

    failure = np.full(n_pos, "", dtype=object)
    reach = _reachable(p_d, upper_arm, forearm)
    for i in np.flatnonzero(~reach):
        failure[i] = "unreachable: the path leaves the arm's reach"
    if not np.all(reach):
        # Pull unreachable points just inside the annulus so the rest of the batch is solvable.
        dist = np.linalg.norm(p_d, axis=-1, keepdims=True)
        lo = (np.abs(upper_arm - forearm) + 2 * _REACH_MARGIN_M)[:, None, None]
        hi = (upper_arm + forearm - 2 * _REACH_MARGIN_M)[:, None, None]
        p_d = p_d / np.maximum(dist, 1e-12) * np.clip(dist, lo, hi)

    d3, d5 = upper_arm[:, None], forearm[:, None]
    candidates = []
    for gamma in (swivel, _wrap(swivel + np.pi)):  # the two elbows in the plane γ defines
        q = kin.inverse_kinematics_swivel(p_d, gamma, d3, d5)
        q[..., 4] = kin.wps_for_axis(q, axis, n_d)  # eqs 24-25, the interpolated target
        q[..., 4] = np.unwrap(q[..., 4], axis=-1)
        candidates.append(q)
    cand = np.stack(candidates)  # (2, B, T, 5)
    inside = np.all(kin.within_limits(cand, limits_rad), axis=-1)  # (2, B)
    mid = limits_rad.mean(axis=1)
    half = (limits_rad[:, 1] - limits_rad[:, 0]) / 2
    excursion = np.max(np.abs(cand - mid) / half, axis=(-1, -2))  # (2, B)
    choice = np.where(inside[0], 0, np.where(inside[1], 1, np.argmin(excursion, axis=0)))
    for i in np.flatnonzero(~inside.any(axis=0) & (failure == "")):
        failure[i] = "no elbow placement within the physiological ranges for the fixed swivel"
    q = cand[choice, np.arange(n_pos)]
    return BaselineResult(q=q, t=t, failure=failure.astype(str))


@dataclass(frozen=True)
class BaselineSettings:
    """The knobs of both baselines (params.yaml: evaluate)."""

    rate_hz: float
    gain_position: float
    gain_orientation: float
    max_condition: float
    swivel: float  # [rad]
    physiological_rad: np.ndarray  # (5, 2)


def plan_inverse_jacobian(q_start: np.ndarray, target: SubtaskTarget, upper_arm: np.ndarray,
                          forearm: np.ndarray, duration: float, settings: BaselineSettings
                          ) -> BaselineResult:
    """`ik_inverse_jacobian` on one subtask's target with the settings of `settings` (the
    `pipeline.evaluate.methods.BaselinePlan` signature every registered baseline has)."""
    return ik_inverse_jacobian(q_start, target.wrist, target.direction, upper_arm, forearm,
                               duration, settings.rate_hz, settings.gain_position,
                               settings.gain_orientation, settings.max_condition, target.axis)


def plan_swivel(q_start: np.ndarray, target: SubtaskTarget, upper_arm: np.ndarray,
                forearm: np.ndarray, duration: float, settings: BaselineSettings
                ) -> BaselineResult:
    """`ik_swivel` on one subtask's target with the settings of `settings` (the
    `pipeline.evaluate.methods.BaselinePlan` signature)."""
    return ik_swivel(q_start, target.wrist, target.direction, upper_arm, forearm, duration,
                     settings.rate_hz, settings.swivel, settings.physiological_rad, target.axis)
