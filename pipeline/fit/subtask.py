"""Fitting all demonstrations of one subtask with one basis per joint (paper eqs 2–12).

The fit stage's driver of the DMP maths in `pipeline.core.dmp`: a demonstration cut and
smoothed (`prepare_demo`), its critical points (`demo_critical_points`), the subtask's basis and
scaling modes pooled over its demonstrations (`subtask_model`), and each demonstration's LWR
weights and reconstruction error (`fit_demo`); `fit_subtask` runs the whole chain at once. Only
the fit stage uses it, so it lives here: an edit reruns fit and what follows, not segment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.core.dmp import (
    Basis,
    DMPConstants,
    RolloutMaps,
    critical_point_basis,
    critical_points,
    fit_weights,
    linear_rollout_maps,
    pool_critical_points,
    reconstruct,
    scale_factor,
    select_mode,
    smooth_derivatives,
    uniform_basis,
)
from pipeline.core.errors import DMPError


@dataclass(frozen=True)
class Demo:
    """One demonstration of a subtask, in normalised time.

    Attributes
    ----------
    s : (T,) normalised time of the samples (0 at the onset, 1 at the offset)
    q : (J, T) demonstrated positions [rad] (as recorded)
    qs, dq, ddq : (J, T) smoothed positions and derivatives w.r.t. s
    tau : duration [s]
    """

    s: np.ndarray
    q: np.ndarray
    qs: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: float

    @property
    def q0(self) -> np.ndarray:
        return self.qs[:, 0]

    @property
    def g(self) -> np.ndarray:
        return self.qs[:, -1]


def prepare_demo(
    t: np.ndarray, q: np.ndarray, window_s: float = 0.11, polyorder: int = 3
) -> Demo:
    """A `Demo` from samples `t` (T,) [s, from the subtask onset to its offset] and `q` (T, J)."""
    t = np.asarray(t, dtype=float)
    if len(t) < polyorder + 3:
        raise DMPError(f"demonstration of {len(t)} samples is too short to fit")
    tau = float(t[-1] - t[0])
    dt = float(np.median(np.diff(t)))
    qs, qd, qdd = smooth_derivatives(np.asarray(q, dtype=float).T, dt, window_s, polyorder)
    return Demo((t - t[0]) / tau, np.asarray(q, dtype=float).T, qs, qd * tau, qdd * tau**2, tau)


@dataclass(frozen=True)
class AllocationSettings:
    """How kernels are allocated (see the module docstring)."""

    # No defaults here or below: `FitParams.allocation_settings` fills them from params.yaml.
    method: Literal["critical", "uniform", "uniform_eq7"]
    alpha_z: float
    beta_z: float
    gamma_z: float
    delta_z: float
    v_floor: float
    uniform_overlap: float


@dataclass(frozen=True)
class CriticalSettings:
    """Critical-point detection and pooling (see `critical_points`, `pool_critical_points`)."""

    hysteresis: float
    min_prominence: float  # [rad]
    rest_fraction: float
    acc_prominence: float
    kinds: tuple[str, ...]
    pool_bandwidth: float
    pool_min_support: float


@dataclass(frozen=True)
class SubtaskFit:
    """One subtask's fit: the basis per joint and every demonstration's parameters.

    Shapes: J joints, D demonstrations, N kernels.
    """

    basis: Basis  # centres, widths (J, N)
    tau: float  # median demonstrated duration [s]
    modes: tuple[str, ...]  # (J,)
    amplitude: np.ndarray  # (J,)
    critical_points: tuple[np.ndarray, ...]  # (J,) pooled, normalised time
    demo_critical_points: tuple[tuple[np.ndarray, ...], ...]  # (D, J)
    q0: np.ndarray  # (D, J)
    g: np.ndarray  # (D, J)
    scale: np.ndarray  # (D, J) k of eq. 2
    weights: np.ndarray  # (D, J, N)
    rmse: np.ndarray  # (D, J) [rad]
    end_residual: np.ndarray  # (D, J) |q(s=1) − g| of the reconstruction [rad]


def make_basis(
    n_kernels: int,
    pooled: Sequence[np.ndarray],
    constants: DMPConstants,
    alloc: AllocationSettings,
) -> Basis:
    """Stack one basis per joint (J, N) from the joints' pooled critical points."""
    bases = []
    for cp in pooled:
        if alloc.method == "uniform":
            bases.append(uniform_basis(n_kernels, constants, alloc.uniform_overlap))
        else:
            points = cp if alloc.method == "critical" else np.empty(0)
            bases.append(critical_point_basis(
                n_kernels, points, constants, alloc.alpha_z, alloc.beta_z, alloc.gamma_z,
                alloc.delta_z, alloc.v_floor,
            ))
    return Basis(
        np.stack([b.centres for b in bases]), np.stack([b.widths for b in bases]), constants
    )


def demo_critical_points(demo: Demo, crit: CriticalSettings) -> tuple[np.ndarray, ...]:
    """Critical points (normalised time) of each joint of one demonstration."""
    return tuple(
        critical_points(
            demo.s, demo.qs[j], demo.dq[j], demo.ddq[j], crit.hysteresis, crit.min_prominence,
            crit.rest_fraction, crit.acc_prominence, crit.kinds,
        )
        for j in range(demo.qs.shape[0])
    )


@dataclass(frozen=True)
class SubtaskModel:
    """What one subtask's demonstrations share: the basis per joint, the scaling mode and fixed
    amplitude per joint, the pooled critical points and the median duration.

    Built from per-demonstration summaries only (`subtask_model`), so a stage can stream the
    demonstrations: summaries first, then each demonstration fitted on its own (`fit_demo`).
    """

    basis: Basis  # centres, widths (J, N)
    tau: float  # median demonstrated duration [s]
    modes: tuple[str, ...]  # (J,)
    amplitude: np.ndarray  # (J,)
    critical_points: tuple[np.ndarray, ...]  # (J,) pooled, normalised time


def subtask_model(
    demo_points: Sequence[tuple[np.ndarray, ...]],
    q0: np.ndarray,
    g: np.ndarray,
    ranges: np.ndarray,
    taus: Sequence[float],
    n_kernels: int,
    constants: DMPConstants,
    alloc: AllocationSettings,
    crit: CriticalSettings,
    mode_threshold: float,
) -> SubtaskModel:
    """The shared part of a subtask's fit from its demonstrations' summaries.

    Parameters
    ----------
    demo_points : (D,) per demonstration, per joint its critical points (`demo_critical_points`)
    q0, g, ranges : (D, J) start, goal and range (max - min of the smoothed q) per demonstration
    taus : (D,) durations [s]
    """
    if len(demo_points) == 0:
        raise DMPError("no demonstrations to fit")
    n_j = np.asarray(q0).shape[1]
    pooled = tuple(
        pool_critical_points([p[j] for p in demo_points], crit.pool_bandwidth,
                             crit.pool_min_support)
        for j in range(n_j)
    )
    basis = make_basis(n_kernels, pooled, constants, alloc)
    modes, amplitude = zip(
        *(select_mode(q0[:, j], g[:, j], ranges[:, j], mode_threshold) for j in range(n_j)),
        strict=True,
    )
    return SubtaskModel(basis, float(np.median(taus)), tuple(modes), np.asarray(amplitude),
                        pooled)


def demo_summary(demo: Demo) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(q0, g, range, tau) of one demonstration: what `subtask_model` needs besides its points."""
    return demo.q0, demo.g, np.ptp(demo.qs, axis=1), demo.tau


def fit_demo(
    demo: Demo, model: SubtaskModel, maps: RolloutMaps
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One demonstration fitted with its subtask's `model`: LWR weights (J, N), the scale k
    (J,), the RMSE (J,) [rad] of its reconstruction by `maps` (`linear_rollout_maps` of
    `model.basis` on the reconstruction grid) and the end residual |q(s=1) - g| (J,) [rad]."""
    q0, g = demo.q0, demo.g
    scale = scale_factor(q0, g, np.asarray(model.modes), model.amplitude)
    weights = fit_weights(demo.s, demo.qs, demo.dq, demo.ddq, q0, g, scale, model.basis)
    rec = reconstruct(maps, demo.s, q0, g, scale[:, None] * weights)
    rmse = np.sqrt(np.mean((rec - demo.q.T) ** 2, axis=0))
    return weights, scale, rmse, np.abs(rec[-1] - g)


def model_maps(model: SubtaskModel, grid_samples: int) -> RolloutMaps:
    """The rollout maps `fit_demo` reconstructs with: `grid_samples` points over s in [0, 1]."""
    return linear_rollout_maps(model.basis, np.linspace(0.0, 1.0, grid_samples), substeps=2)


def fit_subtask(
    demos: Sequence[Demo],
    n_kernels: int,
    constants: DMPConstants,
    alloc: AllocationSettings,
    crit: CriticalSettings,
    mode_threshold: float,
    grid_samples: int,
    demo_points: Sequence[tuple[np.ndarray, ...]] | None = None,
) -> SubtaskFit:
    """Fit all demonstrations of one subtask with one basis per joint (eqs 2–12).

    Critical points are pooled over the demonstrations per joint, the scaling mode is chosen per
    joint over the demonstrations (`select_mode`), LWR weights are fitted per demonstration, and
    every demonstration is reconstructed with the fast rollout on a `grid_samples` grid over
    s ∈ [0, 1] (interpolated to its samples) to give its RMSE. The same as `subtask_model` on
    the demonstrations' summaries followed by `fit_demo` on each (which a stage can stream).
    """
    if not demos:
        raise DMPError("no demonstrations to fit")
    if demo_points is None:
        demo_points = [demo_critical_points(d, crit) for d in demos]
    q0, g, ranges, taus = (np.stack(a) if k < 3 else list(a)
                           for k, a in enumerate(zip(*map(demo_summary, demos), strict=True)))
    model = subtask_model(demo_points, q0, g, ranges, taus, n_kernels, constants, alloc, crit,
                          mode_threshold)
    maps = model_maps(model, grid_samples)
    weights, scale, rmse, residual = (
        np.stack(a) for a in zip(*(fit_demo(d, model, maps) for d in demos), strict=True))
    return SubtaskFit(
        model.basis, model.tau, model.modes, model.amplitude, model.critical_points,
        tuple(tuple(p) for p in demo_points), q0, g, scale, weights, rmse, residual,
    )
