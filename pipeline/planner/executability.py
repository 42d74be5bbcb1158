"""Executable on the NESM: the one definition `evaluate` scores with (and export will enforce).

A planned joint trajectory q (T, 5) on a uniform grid (step dt) is *executable* when all of

1. ``in_range``: every sample lies inside the mechanical ranges (paper 2.1.1: sAA, sFE 0..−90°,
   sIE −75..25°, eFE 0..120°; wPS the wrist module's range, ``limits.mechanical_deg``);
2. ``within_velocity``: every sample's joint speed is within the velocity limits
   (``limits.velocity_deg_s``);
3. ``within_acceleration``: every sample's joint acceleration is within the acceleration
   limits (``executability.acceleration_deg_s2``; the artifact's envelope refuses the same);
4. ``starts_at_current``: the first sample equals the current joints (within a rounding
   tolerance) — a controller cannot jump;
5. ``ends_at_rest``: every joint is slower than ``end_speed_rad_s`` (0.01 rad/s) at the last
   sample — the next subtask starts from rest, so a plan that ends moving asks for a velocity
   step;
6. ``within_torque``: the torque every actuator needs for *completely passive mobilisation*
   (paper 2.1.1: the NESM in position control moves a passive arm) stays within the SEA peaks
   (sAA, sFE 60 Nm; sIE, eFE 30 Nm; paper 2.1.1) at every sample: inverse dynamics of human arm
   + exoskeleton (`pipeline.core.dynamics`, torch RNEA; Pinocchio is its tested reference)
   along q, q̇, q̈. The wrist module's peak is not in the paper (unbounded unless given).

Velocities and accelerations are finite differences of q on its grid (central inside, one-sided
at the ends), the same for every planner, so a planner's own velocity output is not trusted.
The exoskeleton's inertias are `ExoInertia` — stated placeholder assumptions, not NESM data (see
`pipeline.core.dynamics`); the human arm is de Leva (1996) scaled by body mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.core import dynamics as dyn

CONDITIONS: tuple[str, ...] = ("in_range", "within_velocity", "within_acceleration",
                               "starts_at_current", "ends_at_rest", "within_torque")


@dataclass(frozen=True, eq=False)
class ExecutabilityLimits:
    """What the NESM + wrist module can do (SI units, `JOINTS` order).

    Attributes
    ----------
    q_low, q_high : (5,) [rad]
        Mechanical ranges.
    qd_max : (5,) [rad/s]
        Velocity limits.
    torque_peak : (5,) [Nm]
        Actuator peak torques (inf: unconstrained).
    end_speed : float [rad/s]
        Largest joint speed at the last sample that counts as "at rest".
    start_tolerance : float [rad]
        Largest |first sample − current joints| that counts as equal.
    limit_tolerance : float
        Slack on the range, velocity and torque checks (rounding only) [rad, rad/s, Nm].
    qdd_max : (5,) [rad/s²] or None
        Acceleration limits (None: unconstrained).
    """

    q_low: np.ndarray
    q_high: np.ndarray
    qd_max: np.ndarray
    torque_peak: np.ndarray
    # No defaults: `limits_from_params` fills them from params (limits, executability).
    end_speed: float
    start_tolerance: float
    limit_tolerance: float
    qdd_max: np.ndarray | None


@dataclass(frozen=True, eq=False)
class BodyModel:
    """Inertial model of the mobilised arm: body mass (de Leva segments) and exoskeleton links."""

    body_mass_kg: float = dyn.DEFAULT_BODY_MASS_KG
    exo: dyn.ExoInertia = dyn.DEFAULT_EXO
    arm: dyn.ArmInertia = dyn.DE_LEVA_MALE


@dataclass(frozen=True, eq=False)
class Executability:
    """Per trajectory (B rows): each condition, the verdict and the figures behind them.

    Attributes
    ----------
    in_range, within_velocity, starts_at_current, ends_at_rest, within_torque, executable,
    within_acceleration : bool (B,)
    start_jump : (B,) [rad]  max_j |q[0] − q_start|
    end_speed : (B,) [rad/s]  max_j |q̇| at the last sample
    peak_speed_ratio : (B,)  max over samples and joints of |q̇_j| / qd_max_j
    peak_torque : (B, 5) [Nm]  max over samples of |τ_j|
    torque_margin : (B, 5) [Nm]  torque_peak − peak_torque (inf for an unbounded joint)
    reason : (B,) str  the failed conditions joined by ", " ("" when executable)
    """

    in_range: np.ndarray
    within_velocity: np.ndarray
    starts_at_current: np.ndarray
    ends_at_rest: np.ndarray
    within_torque: np.ndarray
    executable: np.ndarray
    start_jump: np.ndarray
    end_speed: np.ndarray
    peak_speed_ratio: np.ndarray
    peak_torque: np.ndarray
    torque_margin: np.ndarray
    reason: np.ndarray
    within_acceleration: np.ndarray | None = None


def finite_differences(q: np.ndarray, n_valid: np.ndarray, dt: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """q̇ and q̈ (B, T, 5) of padded trajectories q (B, T, 5) on a grid of step `dt` [s].

    Central differences inside each trajectory's valid samples, one-sided at its first and last
    valid sample (so padding never enters); zero beyond `n_valid`.
    """
    q = np.asarray(q, float)
    n_valid = np.asarray(n_valid, dtype=np.int64)
    n_rows, n_t, _ = q.shape
    if n_t < 3 or np.any(n_valid < 3):
        raise ValueError("executability needs trajectories of at least 3 samples")
    qd = np.zeros_like(q)
    qdd = np.zeros_like(q)
    qd[:, 1:-1] = (q[:, 2:] - q[:, :-2]) / (2 * dt)
    qdd[:, 1:-1] = (q[:, 2:] - 2 * q[:, 1:-1] + q[:, :-2]) / dt**2
    rows = np.arange(n_rows)
    last = n_valid - 1
    qd[:, 0] = (q[:, 1] - q[:, 0]) / dt
    qdd[:, 0] = (q[:, 2] - 2 * q[:, 1] + q[:, 0]) / dt**2
    qd[rows, last] = (q[rows, last] - q[rows, last - 1]) / dt
    qdd[rows, last] = (q[rows, last] - 2 * q[rows, last - 1] + q[rows, last - 2]) / dt**2
    beyond = np.arange(n_t)[None, :] > last[:, None]
    qd[beyond] = 0.0
    qdd[beyond] = 0.0
    return qd, qdd


def passive_torques(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, upper_arm: np.ndarray,
                    forearm: np.ndarray, body: BodyModel, max_samples: int = 200_000
                    ) -> np.ndarray:
    """Joint torques (B, T, 5) [Nm] to move the passive arm + exoskeleton along (q, q̇, q̈),
    gravity included: torch RNEA (`core.dynamics.inverse_dynamics_torch`), in row chunks of at
    most `max_samples` samples. `upper_arm`, `forearm` (B,) [m]."""
    import torch

    q = np.asarray(q, float)
    n_rows, n_t, _ = q.shape
    ua = np.broadcast_to(np.asarray(upper_arm, float), (n_rows,)).copy()
    fa = np.broadcast_to(np.asarray(forearm, float), (n_rows,)).copy()
    step = max(1, max_samples // max(n_t, 1))
    out = np.empty_like(q)
    with torch.no_grad():
        for lo in range(0, n_rows, step):
            sl = slice(lo, lo + step)
            params = dyn.link_components_torch(ua[sl, None], fa[sl, None], body.body_mass_kg,
                                               body.exo, body.arm)
            tau = dyn.inverse_dynamics_torch(torch.as_tensor(q[sl]), torch.as_tensor(qd[sl]),
                                             torch.as_tensor(qdd[sl]), params)
            out[sl] = tau.numpy()
    return out


def executability(
    q: np.ndarray,
    n_valid: np.ndarray,
    dt: float,
    q_start: np.ndarray,
    upper_arm: np.ndarray,
    forearm: np.ndarray,
    limits: ExecutabilityLimits,
    body: BodyModel,
    torque_stride: int = 1,
) -> Executability:
    """Whether each of B planned trajectories is executable on the NESM (module docstring).

    Parameters
    ----------
    q : (B, T, 5) [rad]
        Trajectories, padded past `n_valid` (padding is ignored).
    n_valid : (B,) int
        Samples each trajectory really has.
    dt : float [s]
        Grid step.
    q_start : (B, 5) [rad]
        The current joints the plan must start from.
    upper_arm, forearm : (B,) [m]
        The subject's arm (link lengths and segment inertias).
    limits : ExecutabilityLimits
    body : BodyModel
    torque_stride : int
        Inverse dynamics at every `torque_stride`-th sample and each trajectory's last one
        (1: every sample); velocities and accelerations always come from the full grid.

    Returns
    -------
    Executability
    """
    q = np.asarray(q, float)
    n_rows, n_t, _ = q.shape
    n_valid = np.broadcast_to(np.asarray(n_valid, dtype=np.int64), (n_rows,))
    mask = (np.arange(n_t)[None, :] < n_valid[:, None])[..., None]  # (B, T, 1)
    tol = limits.limit_tolerance
    inside = (q >= limits.q_low - tol) & (q <= limits.q_high + tol)
    in_range = np.all(inside | ~mask, axis=(1, 2))
    qd, qdd = finite_differences(q, n_valid, dt)
    speed_ratio = np.abs(qd) / np.asarray(limits.qd_max, float)
    peak_speed_ratio = np.max(np.where(mask, speed_ratio, 0.0), axis=(1, 2))
    within_velocity = np.all((np.abs(qd) <= limits.qd_max + tol) | ~mask, axis=(1, 2))
    if limits.qdd_max is None:
        within_acceleration = np.ones(n_rows, dtype=bool)
    else:
        within_acceleration = np.all((np.abs(qdd) <= np.asarray(limits.qdd_max, float) + tol)
                                     | ~mask, axis=(1, 2))
    start_jump = np.max(np.abs(q[:, 0] - np.asarray(q_start, float)), axis=-1)
    starts = start_jump <= limits.start_tolerance
    end_speed = np.max(np.abs(qd[np.arange(n_rows), n_valid - 1]), axis=-1)
    ends = end_speed <= limits.end_speed
    cols = np.union1d(np.arange(0, n_t, max(int(torque_stride), 1)), n_valid - 1)
    tau = passive_torques(q[:, cols], qd[:, cols], qdd[:, cols], upper_arm, forearm, body)
    peak_torque = np.max(np.where(mask[:, cols], np.abs(tau), 0.0), axis=1)
    peaks = np.asarray(limits.torque_peak, float)
    margin = peaks - peak_torque
    within_torque = np.all(peak_torque <= peaks + tol, axis=-1)
    verdicts = {"in_range": in_range, "within_velocity": within_velocity,
                "within_acceleration": within_acceleration, "starts_at_current": starts,
                "ends_at_rest": ends, "within_torque": within_torque}
    executable = np.logical_and.reduce(list(verdicts.values()))
    reason = np.array([", ".join(c for c in CONDITIONS if not verdicts[c][i])
                       for i in range(n_rows)], dtype=object).astype(str)
    return Executability(in_range, within_velocity, starts, ends, within_torque, executable,
                         start_jump, end_speed, peak_speed_ratio, peak_torque, margin, reason,
                         within_acceleration)


def limits_from_params(params) -> ExecutabilityLimits:
    """`ExecutabilityLimits` from validated params (``limits`` and ``executability``)."""
    ex = params.executability
    mech = params.limits.mechanical_deg.as_array_rad()
    peaks = np.array([*ex.sea_peak_nm, math.inf if ex.wps_peak_nm is None else ex.wps_peak_nm],
                     dtype=float)
    return ExecutabilityLimits(q_low=mech[:, 0], q_high=mech[:, 1],
                               qd_max=params.limits.velocity_deg_s.as_array_rad(),
                               torque_peak=peaks, end_speed=ex.end_speed_rad_s,
                               start_tolerance=ex.start_tolerance_rad,
                               limit_tolerance=ex.limit_tolerance,
                               qdd_max=None if ex.acceleration_deg_s2 is None
                               else np.deg2rad(np.asarray(ex.acceleration_deg_s2, float)))


def body_from_params(params) -> BodyModel:
    """`BodyModel` from validated params (``executability``)."""
    ex = params.executability
    e = ex.exo
    exo = dyn.ExoInertia(mass=tuple(e.mass_kg), com_offset=tuple(map(tuple, e.com_offset_m)),
                         com_fraction=tuple(e.com_fraction),
                         inertia_diag=tuple(map(tuple, e.inertia_diag_kg_m2)))
    return BodyModel(body_mass_kg=ex.body_mass_kg, exo=exo)

