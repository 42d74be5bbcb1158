"""IMU logger clock -> NESM clock, estimated from the data.

Model (contracts.md): ``t_imu = t_nesm (1 + drift) + offset``. The forearm IMU's gyro and the
NESM's joint velocities see the same motion: the forearm's angular velocity is
``ω = Σ_{i<=4} a_i(q) q̇_i`` (``pipeline.core.kinematics.joint_axes``), and its magnitude does not
depend on the sensor's mounting or its drifting heading. So the lag between ``|ω_gyro|`` (IMU clock)
and ``|ω_nesm|`` (NESM clock) is the clock offset; the lag measured in windows along the trial
grows linearly with time at the drift rate.

1. Coarse lag: correlation of the two magnitudes, each on a uniform grid of its own clock, at
   every lag at which the logs overlap (FFT; within ``±max_offset_s`` only when that is set),
   parabolic sub-sample refinement of the peak. The loggers are separate devices started by
   hand: their clocks may be seconds, minutes or a wrong epoch apart, so no window is guessed.
   A best lag on the bound of the search, and one at which the IMU log leaves part of the trial
   uncovered, are refused as such, naming the key that bounds the decision.
2. Local lags: in windows of ``window_s`` the lag is searched finely (the denser log's samples
   against a cubic spline of the other, ``0.1/grid_hz`` steps over ``±max_local_lag_s`` around
   the coarse lag), refined parabolically; windows with too little motion or low correlation
   are left out.
3. Offset and drift: weighted linear fit of local lag against window centre time; the slope is
   kept only when it earns its parameter (BIC) — over a trial of seconds a drift of tens of ppm
   moves the lag by less than the local lags scatter, and a noisy slope extrapolates badly.

Times here are float seconds; the caller chooses the epoch (e.g. the first NESM stamp) so that
float64 keeps sub-microsecond resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline

from pipeline.core.kinematics import joint_axes
from pipeline.ingest.errors import ClockAlignmentError


@dataclass(frozen=True)
class ClockEstimate:
    """``t_imu = offset_s + (1 + drift) t_nesm`` on the caller's epoch."""

    offset_s: float
    drift: float  # dimensionless (ppm = drift * 1e6)
    coarse_lag_s: float
    peak_correlation: float
    n_windows: int  # local windows used for the fit
    residual_s: float  # RMS of the local lags about the fit

    @property
    def drift_ppm(self) -> float:
        return self.drift * 1e6

    def to_imu(self, t_nesm: np.ndarray) -> np.ndarray:
        return self.offset_s + (1.0 + self.drift) * np.asarray(t_nesm, float)

    def to_nesm(self, t_imu: np.ndarray) -> np.ndarray:
        return (np.asarray(t_imu, float) - self.offset_s) / (1.0 + self.drift)


def nesm_angular_speed(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """|ω| (T,) [rad/s] of the forearm from the four NESM joints (T, 4) and their rates (T, 4).

    ``ω = Σ a_i q̇_i`` over sAA, sFE, sIE, eFE; wPS turns only the hand.
    """
    axes = joint_axes(q)[..., :4, :]  # (T, 4, 3)
    with np.errstate(over="ignore", invalid="ignore"):  # corrupt rates: inf, refused later
        omega = np.einsum("tij,ti->tj", axes, qdot[..., :4])
        return np.linalg.norm(omega, axis=-1)


def _parabolic(y: np.ndarray, k: int) -> float:
    """Sub-sample offset of the peak at index k from its two neighbours."""
    if k <= 0 or k >= y.size - 1:
        return 0.0
    denom = y[k - 1] - 2 * y[k] + y[k + 1]
    return 0.0 if denom >= 0 else 0.5 * (y[k - 1] - y[k + 1]) / denom


def _zscore(x: np.ndarray) -> np.ndarray:
    s = x.std()
    return (x - x.mean()) / s if s > 0 else x * 0.0


@dataclass(frozen=True)
class CoarseLag:
    """The coarse search's answer at its best lag."""

    lag_s: float
    peak: float  # Pearson correlation over the part of the NESM log the IMU log covers there
    covered_s: tuple[float, float]  # that part, NESM clock [s]
    lo_s: float  # the lags searched: [lo_s, hi_s]
    hi_s: float
    on_bound: bool  # the best lag is +-max_lag_s


def _sums(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sums of x and x^2 over the index ranges [lo, hi) (vectorised over the ranges)."""
    c1 = np.concatenate([[0.0], np.cumsum(x)])
    c2 = np.concatenate([[0.0], np.cumsum(x * x)])
    return c1[hi] - c1[lo], c2[hi] - c2[lo]


def coarse_lag(t_n: np.ndarray, m_n: np.ndarray, t_i: np.ndarray, m_i: np.ndarray,
               grid_hz: float, max_lag_s: float | None = None) -> CoarseLag:
    """Lag L [s] at which m_i(t + L) (IMU clock) best matches m_n(t) (NESM clock), searched over
    every lag at which the two logs overlap by at least a quarter of the NESM log (within
    ``|L| <= max_lag_s`` when that is given).

    Each log is put on a grid of its own clock, so the cost depends on the logs' lengths, not on
    the offset between their clocks: an IMU logger a minute or a wrong epoch away costs the same
    as one started with the NESM. A lag is scored by the Pearson correlation over the overlap
    times the share of the NESM log the overlap covers, so a partial overlap wins only on a
    much better match; the correlation reported is the Pearson one. Where the best lag leaves
    part of the NESM log uncovered, `CoarseLag.covered_s` says which part (the caller refuses it
    as a coverage failure, not as a mismatch of the motion).

    Raises
    ------
    ClockAlignmentError
        No lag within `max_lag_s` lets the logs overlap (``rule="clock_search_bound"``).
    """
    dt = 1.0 / grid_hz
    grid_n = t_n[0] + np.arange(int(np.floor((t_n[-1] - t_n[0]) / dt)) + 1) * dt
    grid_i = t_i[0] + np.arange(int(np.floor((t_i[-1] - t_i[0]) / dt)) + 1) * dt
    a = _zscore(np.interp(grid_n, t_n, m_n))
    b = np.interp(grid_i, t_i, m_i)
    b = (b - b.mean()) / (b.std() or 1.0)  # conditioning only: Pearson is shift/scale-free
    n, m = a.size, b.size
    # Shift s: IMU grid sample k + s meets NESM grid sample k; lag = base + s dt.
    shifts = np.arange(-(n - 1), m)
    lags = (t_i[0] - t_n[0]) + shifts * dt
    k_lo = np.maximum(0, -shifts)  # NESM samples k_lo..k_hi-1 overlap the IMU log
    k_hi = np.minimum(n, m - shifts)
    count = k_hi - k_lo
    allowed = count >= max(10, n // 4)
    if max_lag_s is not None:
        allowed &= np.abs(lags) <= max_lag_s
    if not allowed.any():
        overlap = lags[count >= max(10, n // 4)]
        raise ClockAlignmentError(
            f"no lag within ingest.clock.max_offset_s = {max_lag_s:g} s lets the IMU log "
            f"overlap the NESM log (the lags that do span {overlap[0]:+.3f}.."
            f"{overlap[-1]:+.3f} s): raise the key, or set it to null to search every lag",
            side="imu", rule="clock_search_bound")
    cross = signal.correlate(b, a, mode="full", method="fft")  # index j: shift j - (n - 1)
    sa, saa = _sums(a, k_lo, k_hi)
    sb, sbb = _sums(b, k_lo + shifts, k_hi + shifts)
    c = np.maximum(count, 1)
    cov = cross - sa * sb / c
    var = np.maximum(saa - sa**2 / c, 0.0) * np.maximum(sbb - sb**2 / c, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pearson = np.where(var > 0, cov / np.sqrt(var), 0.0)
    score = np.where(allowed, pearson * count / n, -np.inf)
    j = int(np.argmax(score))
    valid = np.flatnonzero(allowed)
    on_bound = (max_lag_s is not None and j in (valid[0], valid[-1])
                and abs(abs(lags[j]) - max_lag_s) <= dt)
    frac = 0.0 if on_bound else _parabolic(np.where(allowed, score, 0.0), j)
    covered = (float(grid_n[k_lo[j]]), float(grid_n[k_hi[j] - 1]))
    return CoarseLag(float(lags[j] + frac * dt), float(pearson[j]), covered,
                     float(lags[valid[0]]), float(lags[valid[-1]]), bool(on_bound))


def local_lag(t_at: np.ndarray, m_at: np.ndarray, other: CubicSpline, at_imu: bool,
              centre_lag: float, half_range: float, step: float) -> tuple[float, float]:
    """Fine lag search on one window: (lag [s], Pearson correlation).

    One log's samples (`t_at`, `m_at`; the IMU's when `at_imu`) are compared with a cubic spline
    of the other log's speed: the profile is smooth, and a spline does not bias the lag where it
    is asymmetric the way linear interpolation of 100 Hz samples does (~1 ms).
    """
    a = _zscore(m_at)

    def correlate(lags: np.ndarray) -> np.ndarray:
        # lag = t_imu - t_nesm: IMU samples meet the NESM at t - lag, NESM ones the IMU at t + lag
        shift = -lags if at_imu else lags
        b = other((t_at[None, :] + shift[:, None]).ravel()).reshape(lags.size, -1)
        b = b - b.mean(axis=1, keepdims=True)
        sd = b.std(axis=1)
        return (b @ a) / (a.size * np.where(sd > 0, sd, np.inf))

    # Coarse-to-fine: the correlation is smooth in the lag, a 5x coarser pass finds the peak.
    coarse = centre_lag + np.arange(-half_range, half_range + step / 2, 5 * step)
    best = coarse[int(np.argmax(correlate(coarse)))]
    lags = best + np.arange(-5 * step, 5.5 * step, step)
    corr = correlate(lags)
    k = int(np.argmax(corr))
    return float(lags[k] + _parabolic(corr, k) * step), float(corr[k])


def estimate_clock(
    t_nesm: np.ndarray,
    speed_nesm: np.ndarray,
    t_imu: np.ndarray,
    speed_imu: np.ndarray,
    grid_hz: float = 200.0,
    max_offset_s: float | None = None,
    max_drift_ppm: float = 500.0,
    window_s: float = 4.0,
    max_local_lag_s: float = 0.02,
    min_correlation: float = 0.6,
    coverage_slack_s: float = 0.1,
) -> ClockEstimate:
    """Offset and drift of the IMU clock against the NESM clock from angular speeds.

    Parameters
    ----------
    t_nesm, speed_nesm : (N,) s, rad/s — NESM stamps and |ω| from the joints.
    t_imu, speed_imu : (M,) s, rad/s — IMU stamps and |ω_gyro| of the forearm sensor.
    max_offset_s : the largest |offset| searched; None: every offset at which the IMU log
        covers the NESM log (`coarse_lag`).
    coverage_slack_s : how much of either end of the NESM log the IMU log may miss.

    Raises
    ------
    ClockAlignmentError
        Too little data or motion, an IMU log that cannot cover the NESM log, a correlation
        peak below `min_correlation` or on a bound of the search; ``rule`` says which, and the
        message names the ``ingest.clock`` key that bounds the decision.
    """
    for name, t, m in (("NESM", t_nesm, speed_nesm), ("IMU", t_imu, speed_imu)):
        with np.errstate(over="ignore", invalid="ignore"):
            spread = m.std() if m.size else 0.0
        if t.size < 10 or not np.all(np.isfinite(m)) or not np.isfinite(spread) or spread == 0:
            raise ClockAlignmentError(f"{name} angular speed: too few samples, no motion or "
                                      "non-finite values", side=name.lower(), rule="clock_motion")
    coarse = coarse_lag(t_nesm, speed_nesm, t_imu, speed_imu, grid_hz, max_offset_s)
    lag0, peak = coarse.lag_s, coarse.peak
    searched = f"lags {coarse.lo_s:+.3f}..{coarse.hi_s:+.3f} s searched"
    if max_offset_s is not None and (coarse.on_bound or peak < min_correlation):
        # Is the match beyond the bound? Then the bound, not the motion, is the reason.
        free = coarse_lag(t_nesm, speed_nesm, t_imu, speed_imu, grid_hz, None)
        if free.peak >= min_correlation and abs(free.lag_s) > max_offset_s:
            raise ClockAlignmentError(
                f"the logs match at lag {free.lag_s:+.3f} s (correlation {free.peak:.2f}), "
                f"beyond the search bound ingest.clock.max_offset_s = {max_offset_s:g} s (best "
                f"lag inside it {lag0:+.3f} s, correlation {peak:.2f}): raise the key, or set "
                "it to null to search every lag at which the logs overlap", side="imu",
                rule="clock_search_bound")
    if coarse.on_bound and peak >= min_correlation:
        raise ClockAlignmentError(
            f"the best lag {lag0:+.3f} s (correlation {peak:.2f}) sits on the search bound "
            f"ingest.clock.max_offset_s = {max_offset_s:g} s: the IMU clock may lie further "
            "off; raise the key, or set it to null to search every lag at which the logs "
            "overlap", side="imu", rule="clock_search_bound")
    if peak < min_correlation:
        where = ("every lag at which the logs overlap" if max_offset_s is None else
                 f"limited by ingest.clock.max_offset_s = {max_offset_s:g} s; null searches "
                 "every lag at which the logs overlap")
        bound = ", on the search bound" if coarse.on_bound else ""
        raise ClockAlignmentError(
            f"angular-speed cross-correlation peak {peak:.2f} < ingest.clock.min_correlation = "
            f"{min_correlation:g} (best lag {lag0:+.3f} s{bound}; {searched}, {where}): the "
            "logs do not show the same motion", rule="clock_correlation")
    lo, hi = coarse.covered_s
    if lo > t_nesm[0] + coverage_slack_s or hi < t_nesm[-1] - coverage_slack_s:
        raise ClockAlignmentError(
            f"at the best lag {lag0:+.3f} s (correlation {peak:.2f}) the IMU log covers only "
            f"{lo - t_nesm[0]:.2f}..{hi - t_nesm[0]:.2f} s of the NESM log's "
            f"0..{t_nesm[-1] - t_nesm[0]:.2f} s (more than ingest.max_gap_s = "
            f"{coverage_slack_s:g} s missing): the IMU logger started late or stopped early",
            side="imu", rule="imu_coverage")
    # Windows fully covered by both logs after the coarse shift.
    start = max(t_nesm[0], t_imu[0] - lag0)
    stop = min(t_nesm[-1], t_imu[-1] - lag0)
    if stop - start < window_s:
        raise ClockAlignmentError(
            f"the logs overlap for {stop - start:.2f} s only after the coarse lag {lag0:+.3f} s "
            f"(the fine alignment needs ingest.clock.window_s = {window_s:g} s)",
            side="imu", rule="clock_overlap")
    n_win = max(1, int((stop - start) // (window_s / 2)) - 1)  # half-overlapping windows
    centres, lags, weights = [], [], []
    step = 0.1 / grid_hz
    # Compare at the denser log's samples (more of them), against a spline of the other log.
    at_imu = np.median(np.diff(t_imu)) < np.median(np.diff(t_nesm))
    if at_imu:
        other = CubicSpline(t_nesm, speed_nesm, extrapolate=False)
    else:
        other = CubicSpline(t_imu, speed_imu, extrapolate=False)
    for w in range(n_win):
        lo = start + w * window_s / 2
        sel = (t_nesm >= lo) & (t_nesm < lo + window_s)
        m = speed_nesm[sel]
        if sel.sum() < 20 or m.std() < 0.05 * speed_nesm.std():
            continue  # a still part carries no timing
        if at_imu:
            # Keep a margin so that every shifted sample stays inside the NESM log.
            pick = ((t_imu - lag0 >= max(lo, t_nesm[0] + max_local_lag_s))
                    & (t_imu - lag0 < min(lo + window_s, t_nesm[-1] - max_local_lag_s)))
            t_s, m_s = t_imu[pick], speed_imu[pick]
        else:
            pick = sel & (t_nesm + lag0 > t_imu[0] + max_local_lag_s) & (
                t_nesm + lag0 < t_imu[-1] - max_local_lag_s)
            t_s, m_s = t_nesm[pick], speed_nesm[pick]
        if t_s.size < 10:
            continue
        lag, corr = local_lag(t_s, m_s, other, at_imu, lag0, max_local_lag_s, step)
        if not np.isfinite(corr) or corr < min_correlation \
                or abs(lag - lag0) >= max_local_lag_s - step:
            continue
        centres.append(float(np.mean(t_nesm[sel])))
        lags.append(lag)
        weights.append(m.std() ** 2 * corr)
    if not lags:
        return ClockEstimate(lag0, 0.0, lag0, peak, 0, float("nan"))
    c, y, wts = np.array(centres), np.array(lags), np.array(weights)
    offset, drift = float(np.average(y, weights=wts)), 0.0
    if c.size >= 3 and np.ptp(c) > window_s / 2:
        # lag(t) = t_imu - t_nesm = offset + drift t, weighted least squares.
        sw = np.sqrt(wts)
        design = np.stack([np.ones_like(c), c], axis=1) * sw[:, None]
        line = np.linalg.lstsq(design, y * sw, rcond=None)[0]
        rss_line = float(np.sum((sw * (y - design @ line / sw)) ** 2))
        rss_flat = float(np.sum((sw * (y - offset)) ** 2))
        # Over one trial the drift moves the lag by about as much as the local lags scatter:
        # keep the slope only when it earns its parameter (BIC) and is physically plausible.
        earns = c.size * np.log(max(rss_flat, 1e-30) / max(rss_line, 1e-30)) > np.log(c.size)
        if earns and abs(line[1]) * 1e6 <= max_drift_ppm:
            offset, drift = float(line[0]), float(line[1])
    resid = y - (offset + drift * c)
    return ClockEstimate(float(offset), float(drift), lag0, peak, int(c.size),
                         float(np.sqrt(np.mean(resid**2))))
