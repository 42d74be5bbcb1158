"""Dynamic Movement Primitives (paper 2.3.1, eqs 1–12): kernels, critical points, LWR, rollouts.

The one DMP form of the project
-------------------------------
Eq. 1 as printed, ``τ q̈ = α_q(β_q(g − q) − q̇) + f``, scales the acceleration by τ but leaves the
damping term unscaled, so a slower execution (larger τ) would also change the damping ratio and
the shape. We use the consistent Ijspeert et al. (2013) form::

    τ² q̈ = α_q (β_q (g − q) − τ q̇) + f(x)          # eq. 1 (consistent form)
    τ ẋ  = −α_x x                                   # eq. 3
    f(x) = Σ ψ_i(x) w_i / Σ ψ_i(x) · x · k          # eq. 2
    ψ_i(x) = exp(−(x − c_i)² / (2 σ_i²))            # eq. 4

with ``k = g − q0`` in ``goal`` mode (the paper's eq. 2/12) and ``k = amplitude`` (a fixed
per-(subtask, joint) constant) in ``amplitude`` mode. In normalised time ``s = t / τ`` (′ = d/ds)
the system reads ``q″ = α_q(β_q(g − q) − q′) + f(x)``, ``x = exp(−α_x s)``: the solution does
not depend on τ, so everything here (fits, allocation, rollout maps) works in ``s`` and τ only
converts derivatives back to seconds (``q̇ = q′/τ``, ``q̈ = q″/τ²``).

A subtask runs from ``s = 0`` to ``s = 1`` (``t = τ``). At ``s = 1`` the phase is
``exp(−α_x)`` (0.01 for α_x = 4.6), so the forcing term has not quite vanished: the residual
``q(1) − g`` of a fitted DMP is its reconstruction error at the end; for arbitrary weights it is
bounded by the forcing term's size there. Both integrators converge to g as s → ∞ (the spring
is critically damped for β_q = α_q / 4 and the forcing term decays with x).

Where kernels live
------------------
Centres ``c_i`` and widths ``σ_i`` are stored in the phase variable x, as eq. 4 uses them. Both
allocations are designed in normalised time and mapped to phase with ``x = exp(−α_x s)``:
a kernel centred at time ``u_i`` has ``c_i = exp(−α_x u_i)`` and a time width ``σ_s`` becomes
``σ_i = σ_s · |dx/ds| = σ_s α_x c_i`` (so a kernel covers the same stretch of time wherever it is).

- ``uniform``: Ijspeert placement, ``u_i = i / (N − 1)``, i = 0..N−1 (equally spaced in time,
  exponentially spaced in phase), widths from the spacing so that neighbouring kernels overlap
  at a given level.
- ``critical``: the paper's eqs 5–9 with z = normalised time (the paper's "normalised time instant
  of each critical point"). Eq. 6 lost its square in text extraction; we use
  ``V_c(z) = 1 − α_z Σ_k exp(−β_z (z − z_k)²)`` (a Gaussian dip at each critical point), clipped
  below at ``v_floor`` so that overlapping dips cannot make it negative. ``c(u)`` (eq. 5) is the
  normalised integral of V_c, so its slope is small near a critical point and the centres
  ``c_i = c(i/N)`` (eq. 8) are dense there, while ``σ_i = γ_z V_c(i/N)/N + δ_z`` (eqs 7, 9) makes
  the same kernels narrow. Eqs 8–9 evaluate c and σ at the same argument i/N, as printed; so
  the dense, narrow kernels sit at c(z_k), which differs from z_k by at most half a dip's area
  (α_z √(π/β_z) / 2, 0.05 for the defaults) — towards the middle of the movement.

Derivatives for the fit
-----------------------
q̇ and q̈ of a demonstration come from a Savitzky–Golay filter (local cubic fit, window
``window_s``), evaluated analytically on the fitted polynomials: this both smooths encoder noise
and differentiates, without the phase lag of a causal filter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.signal import find_peaks, savgol_filter

from pipeline.core.errors import DMPError

Mode = Literal["goal", "amplitude"]

# LWR denominators below this are kernels that see no data (eq. 11 is then undetermined).
_LWR_EPS = 1e-12


@dataclass(frozen=True)
class DMPConstants:
    """Constants of the transformation and canonical systems (eqs 1, 3).

    ``beta_q = alpha_q / 4`` makes the spring-damper critically damped.
    """

    alpha_q: float = 25.0
    beta_q: float = 6.25
    alpha_x: float = 4.6


@dataclass(frozen=True)
class Basis:
    """Kernel basis of one or more joints (leading axes), in phase x.

    Attributes
    ----------
    centres, widths : array (..., N)
        Kernel centres c_i and widths σ_i in phase x (eq. 4).
    constants : DMPConstants
    """

    centres: np.ndarray
    widths: np.ndarray
    constants: DMPConstants = DMPConstants()

    def __post_init__(self) -> None:
        if self.centres.shape != self.widths.shape:
            raise DMPError(f"centres {self.centres.shape} and widths {self.widths.shape} differ")
        if np.any(self.widths <= 0):
            raise DMPError("kernel widths must be positive")

    @property
    def n_kernels(self) -> int:
        return int(self.centres.shape[-1])


# ----------------------------------------------------------------------------------------------
# Canonical system, kernels and allocation (eqs 2–9)


def phase(s: np.ndarray, alpha_x: float) -> np.ndarray:
    """Phase x(s) = exp(−α_x s) of the canonical system (eq. 3 solved, s = t/τ)."""
    return np.exp(-alpha_x * np.asarray(s, dtype=float))


def time_of_phase(x: np.ndarray, alpha_x: float) -> np.ndarray:
    """Normalised time s of a phase value x (inverse of `phase`)."""
    return -np.log(np.asarray(x, dtype=float)) / alpha_x


def kernels(x: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Gaussian kernels ψ_i(x) (eq. 4).

    Parameters
    ----------
    x : array (T,) or (..., T)
    centres, widths : array (..., N)

    Returns
    -------
    array (..., T, N)
    """
    x = np.asarray(x, dtype=float)[..., :, None]
    return np.exp(-0.5 * ((x - centres[..., None, :]) / widths[..., None, :]) ** 2)


def forcing_features(x: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """φ_i(x) = ψ_i(x) x / Σ_j ψ_j(x): f = k Σ_i φ_i w_i (eq. 2), shape (..., T, N)."""
    psi = kernels(x, centres, widths)
    total = psi.sum(axis=-1, keepdims=True)
    # Far outside every kernel the normalised mixture is 0/0; the nearest kernel takes over.
    total = np.maximum(total, 1e-300)
    return psi / total * np.asarray(x, dtype=float)[..., :, None]


def uniform_basis(n_kernels: int, constants: DMPConstants, overlap: float = 0.5) -> Basis:
    """Ijspeert allocation: centres equally spaced in time, ``c_i = exp(−α_x i/(N−1))``.

    Widths: the kernel's value at its neighbour's centre is `overlap` (in phase, using the
    spacing to the next centre; the last kernel reuses its left spacing).
    """
    if n_kernels < 2:
        raise DMPError(f"need at least 2 kernels, got {n_kernels}")
    if not 0.0 < overlap < 1.0:
        raise DMPError(f"overlap must be in (0, 1), got {overlap}")
    u = np.linspace(0.0, 1.0, n_kernels)
    c = phase(u, constants.alpha_x)
    spacing = np.abs(np.diff(c))
    spacing = np.append(spacing, spacing[-1])
    widths = spacing / np.sqrt(-2.0 * np.log(overlap))
    return Basis(c, widths, constants)


def allocation_curves(
    z: np.ndarray,
    critical_points: np.ndarray,
    n_kernels: int,
    alpha_z: float,
    beta_z: float,
    gamma_z: float,
    delta_z: float,
    v_floor: float = 0.05,
    n_grid: int = 4001,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """V_c, c and σ of eqs 5–7 at normalised times `z` (T,).

    Returns
    -------
    v : array (T,)   V_c(z) (eq. 6, squared exponent, clipped below at `v_floor`)
    c : array (T,)   c(z) (eq. 5), normalised time, c(0) = 0, c(1) = 1
    sigma : array (T,)   σ(z) (eq. 7), normalised time
    """
    zk = np.asarray(critical_points, dtype=float).reshape(-1)

    def v_of(u: np.ndarray) -> np.ndarray:
        dips = np.exp(-beta_z * (u[:, None] - zk[None, :]) ** 2).sum(axis=1)  # eq. 6
        return np.maximum(1.0 - alpha_z * dips, v_floor)

    grid = np.linspace(0.0, 1.0, n_grid)
    vg = v_of(grid)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (vg[1:] + vg[:-1]) * np.diff(grid))])
    z = np.asarray(z, dtype=float)
    c = np.interp(z, grid, integral) / abs(integral[-1])  # eq. 5
    v = v_of(z)
    sigma = gamma_z * v / n_kernels + delta_z  # eq. 7
    return v, c, sigma


def critical_point_basis(
    n_kernels: int,
    critical_points: np.ndarray,
    constants: DMPConstants,
    alpha_z: float,
    beta_z: float,
    gamma_z: float,
    delta_z: float,
    v_floor: float = 0.05,
) -> Basis:
    """The paper's allocation (eqs 5–9): centres c(i/N), widths σ(i/N), i = 1..N, mapped to phase.

    `critical_points` are normalised times in [0, 1]; with none, V_c ≡ 1 and the centres are
    equally spaced in time.
    """
    if n_kernels < 2:
        raise DMPError(f"need at least 2 kernels, got {n_kernels}")
    i_over_n = np.arange(1, n_kernels + 1) / n_kernels
    _, u, sigma_s = allocation_curves(
        i_over_n, critical_points, n_kernels, alpha_z, beta_z, gamma_z, delta_z, v_floor
    )  # eqs 8, 9
    c = phase(u, constants.alpha_x)
    widths = sigma_s * constants.alpha_x * c  # σ_x = σ_s |dx/ds|
    return Basis(c, widths, constants)


# ----------------------------------------------------------------------------------------------
# Demonstrations: derivatives, critical points, mode


def smooth_derivatives(
    q: np.ndarray, dt: float, window_s: float = 0.11, polyorder: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Savitzky–Golay smoothed q, q̇ [rad/s], q̈ [rad/s²] along the last axis (samples dt apart)."""
    q = np.asarray(q, dtype=float)
    n = q.shape[-1]
    window = max(polyorder + 2, round(window_s / dt) | 1)
    if window > n:
        window = n if n % 2 else n - 1
    if window <= polyorder:
        raise DMPError(f"{n} samples are too few for a Savitzky–Golay fit of order {polyorder}")
    kw = {"window_length": window, "polyorder": polyorder, "axis": -1, "mode": "interp"}
    qs = savgol_filter(q, deriv=0, **kw)
    qd = savgol_filter(q, deriv=1, delta=dt, **kw)
    qdd = savgol_filter(q, deriv=2, delta=dt, **kw)
    return qs, qd, qdd


def critical_points(
    s: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    hysteresis: float = 0.1,
    min_prominence: float = 0.01,
    rest_fraction: float = 0.02,
    acc_prominence: float = 0.3,
    kinds: Sequence[str] = ("velocity_zero", "motion_ends"),
) -> np.ndarray:
    """Critical points of one smoothed joint trajectory, as normalised times (sorted).

    - ``velocity_zero``: motion reversals. A reversal counts only when the velocity has exceeded
      ``hysteresis × max|q′|`` with one sign and then with the other (noise around a still joint
      never flips the state), and the excursions on both sides are at least `min_prominence`
      [rad]. The point is the sample of the extremum of q between the two runs.
    - ``motion_ends``: the velocity zeros where the joint's own motion starts and stops: the last
      sample before the first above-hysteresis run, and the first after the last one, with
      ``|q′| ≤ rest_fraction × max|q′|``. The forcing term changes fastest there (it must cancel
      the spring's pull at the start and bring the joint to rest at the end).
    - ``acceleration_peak``: peaks of |q″| with prominence ≥ ``acc_prominence × max|q″|``.

    A joint whose total range is below `min_prominence` has no critical points (its motion is
    noise). `dq`, `ddq` may be in any time unit (only relative thresholds are used).
    """
    s, q, dq, ddq = (np.asarray(a, dtype=float) for a in (s, q, dq, ddq))
    if np.ptp(q) < min_prominence:
        return np.empty(0)
    found: list[float] = []
    v_max = np.max(np.abs(dq))
    v_h = hysteresis * v_max
    state = np.where(dq > v_h, 1, np.where(dq < -v_h, -1, 0))
    idx = np.flatnonzero(state)
    if "velocity_zero" in kinds and idx.size:
        runs_sign = state[idx]
        for f in np.flatnonzero(np.diff(runs_sign) != 0):
            a, b = idx[f], idx[f + 1]
            seg = q[a : b + 1]
            k = a + int(np.argmax(seg) if runs_sign[f] > 0 else np.argmin(seg))
            if min(np.ptp(q[: k + 1]), np.ptp(q[k:])) >= min_prominence:
                found.append(s[k])
    if "motion_ends" in kinds and idx.size:
        still = np.abs(dq) <= rest_fraction * v_max
        before = np.flatnonzero(still[: idx[0]])
        after = np.flatnonzero(still[idx[-1] :])
        found.append(s[before[-1]] if before.size else s[0])
        found.append(s[idx[-1] + after[0]] if after.size else s[-1])
    if "acceleration_peak" in kinds:
        acc = np.abs(ddq)
        if acc.max() > 0:
            peaks, _ = find_peaks(acc, prominence=acc_prominence * acc.max())
            found.extend(s[peaks].tolist())
    return np.sort(np.asarray(found, dtype=float))


def pool_critical_points(
    per_demo: Sequence[np.ndarray], bandwidth: float = 0.03, min_support: float = 0.3
) -> np.ndarray:
    """Critical points shared by a subtask's demonstrations (normalised time, sorted).

    The pooled points of all demonstrations are smoothed with a Gaussian kernel density
    (`bandwidth`, normalised time); its peaks holding at least `min_support` points per
    demonstration are kept. This gives one basis for the whole (subtask, joint).
    """
    if not per_demo:
        return np.empty(0)
    pts = np.concatenate([np.asarray(p, dtype=float).reshape(-1) for p in per_demo])
    if pts.size == 0:
        return np.empty(0)
    grid = np.linspace(0.0, 1.0, 1001)
    # Density in "points per demonstration per Gaussian": a peak of 1 = every demo has one here.
    density = np.exp(-0.5 * ((grid[:, None] - pts[None, :]) / bandwidth) ** 2).sum(1)
    density /= len(per_demo)
    padded = np.concatenate([[0.0], density, [0.0]])  # peaks at the ends count too
    peaks, _ = find_peaks(padded, height=min_support)
    return grid[peaks - 1]


def select_mode(
    q0: np.ndarray, g: np.ndarray, ranges: np.ndarray, threshold: float = 0.2
) -> tuple[Mode, float]:
    """Scaling mode of one (subtask, joint) from its demonstrations (arrays over demos).

    ``amplitude`` when any demonstration has ``|g − q0| < threshold × range`` (range = max − min
    of q over the demonstration): the x·(g − q0) scaling would blow its weights up as
    1/(g − q0) and mirror the motion when a new goal crosses q0. The fixed amplitude is the
    median demonstrated range. Returns (mode, amplitude [rad]).
    """
    q0, g, ranges = (np.asarray(a, dtype=float) for a in (q0, g, ranges))
    amplitude = float(np.median(ranges))
    if amplitude <= 0:
        return "amplitude", 1.0
    degenerate = np.abs(g - q0) < threshold * np.maximum(ranges, 1e-12)
    return ("amplitude" if degenerate.any() else "goal"), amplitude


def scale_factor(q0: Any, g: Any, mode: Mode | Sequence[str], amplitude: Any) -> Any:
    """k of eq. 2: ``g − q0`` in goal mode, the fixed `amplitude` in amplitude mode (broadcast)."""
    q0 = np.asarray(q0, dtype=float)
    g = np.asarray(g, dtype=float)
    is_goal = np.asarray(mode) == "goal"
    return np.where(is_goal, g - q0, np.asarray(amplitude, dtype=float) + 0.0 * q0)


# ----------------------------------------------------------------------------------------------
# LWR (eqs 10–12)


def fit_weights(
    s: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    q0: np.ndarray,
    g: np.ndarray,
    k: np.ndarray,
    basis: Basis,
    ridge: float = 1e-10,
) -> np.ndarray:
    """LWR weights (eqs 10–12) of demonstrations in normalised time.

    Parameters
    ----------
    s : array (T,)           normalised time of the samples
    q, dq, ddq : array (..., T)   position [rad] and derivatives w.r.t. s (q′ = τ q̇, q″ = τ² q̈)
    q0, g, k : array (...)   start, goal, scale factor (see `scale_factor`)
    basis : Basis with centres (..., N) (or (N,), shared)

    Returns
    -------
    w : array (..., N), per kernel ``w_i = Σ ψ_i ε f / Σ ψ_i ε²`` (the minimiser of eq. 11).
    """
    c = basis.constants
    q0, g, k = (np.asarray(a, dtype=float)[..., None] for a in (q0, g, k))
    f_target = ddq - c.alpha_q * (c.beta_q * (g - q) - dq)  # eq. 10 (consistent form)
    x = phase(s, c.alpha_x)
    eps = x * k  # eq. 12, shape (..., T)
    psi = kernels(x, basis.centres, basis.widths)  # (..., T, N)
    num = np.einsum("...tn,...t->...n", psi, eps * f_target)
    den = np.einsum("...tn,...t->...n", psi, eps * eps)
    return num / (den + ridge + _LWR_EPS)


# ----------------------------------------------------------------------------------------------
# Rollouts


def rollout_reference(
    q0: np.ndarray,
    g: np.ndarray,
    k: np.ndarray,
    w: np.ndarray,
    basis: Basis,
    tau: float,
    t: np.ndarray,
    substeps: int = 10,
    qd0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Reference integrator: classical RK4 of (q, q̇, x) in real time (eqs 1–4), from rest
    (or from the initial velocity `qd0` (J,) [rad/s]).

    Parameters
    ----------
    q0, g, k : array (J,)
    w : array (J, N)
    basis : Basis with centres (J, N) or (N,)
    tau : float [s]
    t : array (T,)  output times [s], t[0] = 0, equally spaced
    substeps : RK4 steps per output interval

    Returns
    -------
    q [rad], qd [rad/s] : arrays (T, J)
    """
    c = basis.constants
    q0, g, k = (np.asarray(a, dtype=float) for a in (q0, g, k))
    w = np.asarray(w, dtype=float)
    centres = np.broadcast_to(basis.centres, w.shape)
    widths = np.broadcast_to(basis.widths, w.shape)
    t = np.asarray(t, dtype=float)
    h = (t[1] - t[0]) / substeps if len(t) > 1 else 0.0

    def deriv(q: np.ndarray, v: np.ndarray, x: float) -> tuple[np.ndarray, np.ndarray, float]:
        psi = np.exp(-0.5 * ((x - centres) / widths) ** 2)
        f = (psi * w).sum(-1) / np.maximum(psi.sum(-1), 1e-300) * x * k  # eq. 2
        a = (c.alpha_q * (c.beta_q * (g - q) - tau * v) + f) / tau**2  # eq. 1
        return v, a, -c.alpha_x * x / tau  # eq. 3

    v0 = np.zeros_like(q0) if qd0 is None else np.asarray(qd0, dtype=float).copy()
    q, v, x = q0.copy(), v0, 1.0
    out_q = np.empty((len(t), len(q0)))
    out_v = np.empty_like(out_q)
    out_q[0], out_v[0] = q, v
    for j in range(1, len(t)):
        for _ in range(substeps):
            k1 = deriv(q, v, x)
            k2 = deriv(q + 0.5 * h * k1[0], v + 0.5 * h * k1[1], x + 0.5 * h * k1[2])
            k3 = deriv(q + 0.5 * h * k2[0], v + 0.5 * h * k2[1], x + 0.5 * h * k2[2])
            k4 = deriv(q + h * k3[0], v + h * k3[1], x + h * k3[2])
            q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            x = x + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        out_q[j], out_v[j] = q, v
    return out_q, out_v


@dataclass(frozen=True)
class RolloutMaps:
    """Linear maps of a rollout from rest on a fixed normalised-time grid `s` (T,).

    ``q(s_j) = A_j q0 + B_j g + Σ_i C_ji (k w_i)``, ``q′(s_j) = dA_j q0 + dB_j g + Σ dC_ji k w_i``
    (′ = d/ds; divide by τ for rad/s). C, dC have one (T, N) block per joint: shape (J, T, N).
    `stacked` (J, N + 2, 2T) holds ``[A; B; C]`` then ``[dA; dB; dC]`` per joint, so a rollout
    is one batched matrix product ``[q0, g, k·w] @ stacked``.

    ``E``, ``dE`` (T,) are the response to a unit initial velocity q′(0) = 1 (q(0) = 0): a
    rollout from a moving state adds ``E_j q′0`` (q′0 = τ q̇0), so a replan mid-motion starts
    with the current position *and* velocity. Not part of `stacked` (its layout is the rest-start
    form every fit uses); None when the maps were built without it.
    """

    s: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    dC: np.ndarray
    stacked: np.ndarray
    E: np.ndarray | None = None
    dE: np.ndarray | None = None

    @classmethod
    def from_responses(
        cls, s: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray,
        dA: np.ndarray, dB: np.ndarray, dC: np.ndarray, dtype: Any = np.float64,
        E: np.ndarray | None = None, dE: np.ndarray | None = None,
    ) -> RolloutMaps:
        if C.ndim == 2:
            C, dC = C[None], dC[None]
        n_j, n_t, _ = C.shape
        ab = np.broadcast_to(np.stack([A, B]), (n_j, 2, n_t))
        dab = np.broadcast_to(np.stack([dA, dB]), (n_j, 2, n_t))
        pos = np.concatenate([ab, np.swapaxes(C, 1, 2)], axis=1)
        vel = np.concatenate([dab, np.swapaxes(dC, 1, 2)], axis=1)
        stacked = np.ascontiguousarray(np.concatenate([pos, vel], axis=2), dtype=dtype)
        return cls(s, A, B, C, dA, dB, dC, stacked, E, dE)


def linear_rollout_maps(
    basis: Basis, s: np.ndarray, substeps: int = 8, dtype: Any = np.float64,
    forcing_end: float = np.inf, zero_start_acceleration: bool = False,
) -> RolloutMaps:
    """Precompute the responses of the transformation system to q0, g and each kernel.

    The system ``y′ = M y + (0, α_q β_q g + k Σ φ_i(x(s)) w_i)`` is linear in (q0, g, k·w) for a
    fixed grid, so its trajectory is the superposition of 2 + N responses, computed once here by
    RK4 on the grid `s` (equally spaced, s[0] = 0) with `substeps` steps per interval, the phase
    evaluated in closed form. Truncation error is ~(h·12.5)^4 relative: < 1e-10 for h ≤ 1e-3.

    Parameters
    ----------
    basis : centres (..., N)
    s : array (T,)
    dtype : dtype of `stacked`, the matrix the fast rollout multiplies. float32 keeps a 5-joint,
        20-kernel, 1.5 s / 1 kHz rollout (1.3 MB) inside a core's L2 cache — 3–4× faster than
        float64 here — at ~3e-7 rad from float64; the responses themselves stay float64.
    forcing_end : phase s after which the forcing term is off (default: never). The runtime
        planner passes 1 and extends the grid past s = 1: the plain spring-damper then brings
        the joint to rest at g. At s = 1 the phase is only down to x = exp(-alpha_x), so a
        plan cut there still moves (median 0.014 rad/s on the default data); continuing the
        forcing past s = 1 is no remedy, as the normalised kernels far from every centre
        switch between underflow and one kernel, which jolts the velocity.
    zero_start_acceleration : add the decaying term ``-exp(-α_q s / 2) (α_q β_q (g - q0)
        - α_q q′0 + f(x=1))`` to the forcing (off with it past `forcing_end`), so that every
        plan starts with zero acceleration whatever q0, q′0, g and k·w are. Without it the
        start acceleration is ``(α_q β_q (g - q0) - α_q q′0 + f(1)) / τ²``, which vanishes only
        where the weights and the goal match a demonstration that started at rest: a new start
        or goal (an adapted goal, the rest posture, a joint whose forcing is scaled by a fixed
        amplitude) jerks the arm at t = 0, and a replan from a moving state brakes at once
        (the damping: ``α_q q̇0 / τ``, 31 rad/s² at 1 rad/s for τ = 0.8 s, which the envelope's
        acceleration check could refuse). The idea is Hoffmann, Pastor, Park & Schaal's
        (ICRA 2009) ``-K (g - x0) s``, here also cancelling f(1), and decaying at the
        transformation system's own rate α_q / 2 rather than the phase's α_x: with the phase
        (x(1) = e^{-α_x} = 0.01) the term's slow response was still moving after the settle
        tail. It is linear in (q0, q′0, g, k·w), so the maps keep their shape.

    Returns
    -------
    RolloutMaps with A, B, E, dA, dB, dE (T,) and C, dC (..., T, N)
    """
    c = basis.constants
    s = np.asarray(s, dtype=float)
    if s.ndim != 1 or len(s) < 2 or s[0] != 0.0:
        raise DMPError("s must be a 1-D grid starting at 0 with at least 2 samples")
    h = (s[1] - s[0]) / substeps
    lead = basis.centres.shape[:-1]
    n = basis.n_kernels
    m = int(np.prod(lead, dtype=int)) * n
    cen = basis.centres.reshape(-1, n)
    wid = basis.widths.reshape(-1, n)
    # Columns: [q0 response, g response, q′0 response, kernel responses (flattened over
    # lead, N)].
    ncol = 3 + m
    gain = np.zeros(ncol)
    gain[1] = c.alpha_q * c.beta_q  # the constant input α_q β_q g, per unit g
    off = np.concatenate([gain[:3], np.zeros(m)])  # the inputs with the forcing term off

    def kernels(x: float) -> np.ndarray:
        psi = np.exp(-0.5 * ((x - cen) / wid) ** 2)
        return (psi / np.maximum(psi.sum(-1, keepdims=True), 1e-300) * x).reshape(-1)

    phi_start = kernels(1.0)  # the kernels at s = 0, x = 1

    def inputs(si: float) -> np.ndarray:
        if si > forcing_end:
            return off
        x = np.exp(-c.alpha_x * si)
        if not zero_start_acceleration:
            return np.concatenate([gain[:3], kernels(x)])
        ab, fade = c.alpha_q * c.beta_q, np.exp(-0.5 * c.alpha_q * si)
        return np.concatenate([[ab * fade, ab * (1.0 - fade), c.alpha_q * fade],
                               kernels(x) - fade * phi_start])

    def deriv(pos: np.ndarray, vel: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return vel, -c.alpha_q * c.beta_q * pos - c.alpha_q * vel + u

    pos = np.zeros(ncol)
    vel = np.zeros(ncol)
    pos[0] = 1.0  # unit q0, at rest
    vel[2] = 1.0  # unit initial velocity q′0, from q = 0
    out_p = np.empty((len(s), ncol))
    out_v = np.empty((len(s), ncol))
    out_p[0], out_v[0] = pos, vel
    for j in range(1, len(s)):
        base = s[j - 1]
        for step in range(substeps):
            s0 = base + step * h
            u0, um, u1 = inputs(s0), inputs(s0 + 0.5 * h), inputs(s0 + h)
            k1 = deriv(pos, vel, u0)
            k2 = deriv(pos + 0.5 * h * k1[0], vel + 0.5 * h * k1[1], um)
            k3 = deriv(pos + 0.5 * h * k2[0], vel + 0.5 * h * k2[1], um)
            k4 = deriv(pos + h * k3[0], vel + h * k3[1], u1)
            pos = pos + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            vel = vel + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out_p[j], out_v[j] = pos, vel
    shape = (len(s), *lead, n)
    C = np.moveaxis(out_p[:, 3:].reshape(shape), 0, -2)
    dC = np.moveaxis(out_v[:, 3:].reshape(shape), 0, -2)
    return RolloutMaps.from_responses(
        s, out_p[:, 0], out_p[:, 1], C, out_v[:, 0], out_v[:, 1], dC, dtype,
        E=out_p[:, 2], dE=out_v[:, 2],
    )


def apply_rollout(
    maps: RolloutMaps, q0: np.ndarray, g: np.ndarray, kw: np.ndarray, tau: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Fast rollout: one batched matrix product.

    Parameters
    ----------
    maps : RolloutMaps of J joints (a basis with centres (J, N))
    q0, g : array (..., J)   (leading axes are a batch)
    kw : array (..., J, N)   k · w
    tau : [s], scalar or (..., J)

    Returns
    -------
    q [rad], qd [rad/s] : arrays (..., T, J) (views)
    """
    # The maps' dtype rules (float32 maps halve the memory traffic; ~1e-7 rad off float64).
    dtype = maps.stacked.dtype
    coeffs = np.concatenate(
        [np.asarray(q0, dtype=dtype)[..., None], np.asarray(g, dtype=dtype)[..., None],
         np.asarray(kw, dtype=dtype)], -1
    )
    out = np.matmul(coeffs[..., None, :], maps.stacked)[..., 0, :]  # (..., J, 2T)
    n_t = maps.stacked.shape[-1] // 2
    q = np.swapaxes(out[..., :n_t], -1, -2)
    tau = np.asarray(tau, dtype=dtype)
    v = np.swapaxes(out[..., n_t:], -1, -2) / (tau[..., None, :] if tau.ndim else tau)
    return q, v


def apply_rollout_torch(
    maps: dict[str, Any], q0: Any, g: Any, kw: Any, tau: Any
) -> tuple[Any, Any]:
    """Torch version of `apply_rollout` (same shapes); `maps` from `maps_to_torch`."""
    import torch

    coeffs = torch.cat([q0[..., None], g[..., None], kw], dim=-1)
    out = torch.matmul(coeffs[..., None, :], maps["stacked"])[..., 0, :]
    n_t = maps["stacked"].shape[-1] // 2
    q = out[..., :n_t].transpose(-1, -2)
    tau = torch.as_tensor(tau, dtype=out.dtype)
    v = out[..., n_t:].transpose(-1, -2) / (tau[..., None, :] if tau.ndim else tau)
    return q, v


def maps_to_torch(maps: RolloutMaps, dtype: Any = None) -> dict[str, Any]:
    """The maps as a dict of torch tensors (float64 unless `dtype` says otherwise)."""
    import torch

    dtype = dtype or torch.float64
    return {
        name: torch.as_tensor(np.ascontiguousarray(getattr(maps, name)), dtype=dtype)
        for name in ("s", "A", "B", "C", "dA", "dB", "dC", "stacked")
    }


def reconstruct(
    maps: RolloutMaps, s: np.ndarray, q0: np.ndarray, g: np.ndarray, kw: np.ndarray
) -> np.ndarray:
    """Fast rollout resampled at normalised times `s` (T',) by linear interpolation, (T', J)."""
    q, _ = apply_rollout(maps, q0, g, kw, 1.0)
    return np.stack([np.interp(s, maps.s, q[:, j]) for j in range(q.shape[-1])], axis=-1)
