"""One trial from its recordings: clock alignment, uniform grid, gaps, wPS, objects in base frame.

Pure: decoded recordings (`pipeline.ingest.readers`) and the params section in, a table and its
metadata out. No file paths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from pipeline.core import kinematics as kin
from pipeline.ingest import clock, imu
from pipeline.ingest.params import IngestParams
from pipeline.ingest.readers import ImuRecording, NesmRecording, RecordingError, Stream


@dataclass
class Trial:
    """An ingested trial: the grid table (contracts.md `data/interim/data/<trial_id>.parquet`)."""

    table: pd.DataFrame
    events: pd.DataFrame  # t, event
    objects: dict[str, np.ndarray]  # object -> (3,) base frame position at the start [m]
    clock: clock.ClockEstimate
    wps: imu.ProSupResult
    t0_ns: int  # NESM stamp of the trial start
    n_gap_samples: int
    dropped: dict[str, int]  # topic -> messages missing against the stream's nominal rate
    duplicates: dict[str, int]
    reordered: dict[str, int]
    imu_on_grid: dict[str, np.ndarray] = field(default_factory=dict)  # for the recording


def _missing(stream: Stream) -> int:
    """Messages missing against the stream's own median period."""
    if stream.stamp_ns.size < 3:
        return 0
    period = np.median(np.diff(stream.stamp_ns))
    expected = int(np.round((stream.stamp_ns[-1] - stream.stamp_ns[0]) / period)) + 1
    return max(expected - stream.stamp_ns.size, 0)


def gap_mask(t_samples: np.ndarray, grid: np.ndarray, max_gap: float) -> np.ndarray:
    """Grid points (G,) inside an interval between consecutive samples longer than `max_gap`."""
    idx = np.searchsorted(t_samples, grid, side="right")
    inside = (idx > 0) & (idx < t_samples.size)
    gap = np.zeros(grid.size, dtype=bool)
    lo = t_samples[np.clip(idx - 1, 0, t_samples.size - 1)]
    hi = t_samples[np.clip(idx, 0, t_samples.size - 1)]
    on_sample = np.isclose(grid, lo, rtol=0.0, atol=1e-9)
    gap[inside] = ((hi - lo) > max_gap)[inside] & ~on_sample[inside]
    gap |= (grid < t_samples[0] - max_gap) | (grid > t_samples[-1] + max_gap)
    return gap


def _interp(grid: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(grid, t, values[:, k]) for k in range(values.shape[1])], -1)


def assemble_trial(nesm: NesmRecording, imu_rec: ImuRecording, cfg: IngestParams) -> Trial:
    """Align the IMU log to the NESM clock, put everything on the grid, estimate wPS.

    Raises
    ------
    RecordingError
        The IMU log cannot be aligned, does not cover the trial, or wPS cannot be estimated.
    """
    js = nesm.joints
    t0 = int(js.stamp_ns[0])
    t_js = (js.stamp_ns - t0) / 1e9
    duration = float(t_js[-1])
    dt = 1.0 / cfg.rate_hz
    grid = np.arange(0.0, duration + dt / 2, dt)
    grid = grid[grid <= duration + 1e-9]
    position = _interp(grid, t_js, js.fields["position"])
    velocity = _interp(grid, t_js, js.fields["velocity"])
    gap = gap_mask(t_js, grid, cfg.max_gap_s)

    # Clock: the forearm's angular speed from the joints (NESM clock) vs the forearm gyro.
    fa = imu_rec.streams["forearm"]
    hand = imu_rec.streams["hand"]
    speed_nesm = clock.nesm_angular_speed(js.fields["position"], js.fields["velocity"])
    t_fa = (fa.stamp_ns - t0) / 1e9
    c = cfg.clock
    gyro = fa.fields["angular_velocity"]
    try:
        est = clock.estimate_clock(t_js, speed_nesm, t_fa, np.linalg.norm(gyro, axis=1),
                                   c.grid_hz, c.max_offset_s, c.max_drift_ppm, c.window_s,
                                   c.max_local_lag_s, c.min_correlation, cfg.max_gap_s)
        # Second pass without the gyro bias, read off the still pose the first pass located:
        # a bias distorts |ω| most where the motion is slow, which shifts the local lags.
        t_still = est.to_nesm(t_fa)
        still = (t_still > 0.1 * cfg.imu.still_s) & (t_still < 0.9 * cfg.imu.still_s)
        if still.sum() >= 3:
            unbiased = np.linalg.norm(gyro - gyro[still].mean(axis=0), axis=1)
            est = clock.estimate_clock(t_js, speed_nesm, t_fa, unbiased, c.grid_hz,
                                       c.max_offset_s, c.max_drift_ppm, c.window_s,
                                       c.max_local_lag_s, c.min_correlation, cfg.max_gap_s)
    except clock.ClockAlignmentError as exc:
        # Blame the log the failure lies in: a NESM stream without usable speed is not the IMU's.
        file, topic = (nesm.path, js.topic) if exc.side == "nesm" else (imu_rec.path, fa.topic)
        raise RecordingError(file, f"IMU log cannot be aligned to the NESM log: {exc}",
                             topic, rule=exc.rule) from None

    on_grid: dict[str, dict[str, np.ndarray]] = {}
    for seg, stream in (("forearm", fa), ("hand", hand)):
        t_seg = est.to_nesm((stream.stamp_ns - t0) / 1e9)
        if t_seg[0] > grid[0] + cfg.max_gap_s or t_seg[-1] < grid[-1] - cfg.max_gap_s:
            raise RecordingError(imu_rec.path, f"IMU log covers {t_seg[0]:.2f}..{t_seg[-1]:.2f} s "
                                 f"of the NESM trial 0..{grid[-1]:.2f} s after the clock "
                                 f"alignment (offset {est.offset_s:+.3f} s): more than "
                                 f"ingest.max_gap_s = {cfg.max_gap_s:g} s of the trial has no "
                                 "IMU data", stream.topic, rule="imu_coverage")
        inside = np.clip(grid, t_seg[0], t_seg[-1])
        quat = stream.fields["orientation"]
        norms = np.linalg.norm(quat, axis=1)
        tol = cfg.plausibility.quaternion_norm_tolerance
        if np.any(np.abs(norms - 1.0) > tol):
            k = int(np.argmax(np.abs(norms - 1.0)))
            raise RecordingError(imu_rec.path, f"orientation quaternion of norm {norms[k]:.4f} "
                                 f"(ingest.plausibility.quaternion_norm_tolerance = {tol:g})",
                                 stream.topic, int(stream.stamp_ns[k]), rule="quaternion_norm")
        rot = Slerp(t_seg, Rotation.from_quat(quat))(inside)
        on_grid[seg] = {
            "quat": rot.as_quat(),
            "gyro": _interp(inside, t_seg, stream.fields["angular_velocity"]),
        }
        gap |= gap_mask(t_seg, grid, cfg.max_gap_s)

    # Forearm segment frame (R_04 H0) and its angular velocity from the encoders.
    q4 = np.concatenate([position, np.zeros((grid.size, 1))], axis=1)
    rots = kin.link_rotations(q4)
    forearm_seg = Rotation.from_matrix(rots[3] @ kin.HAND_AT_ZERO)
    axes = kin.joint_axes(q4)[:, :4, :]
    omega_base = np.einsum("tij,ti->tj", axes, velocity)
    omega_seg = forearm_seg.inv().apply(omega_base)
    still = grid < cfg.imu.still_s
    if cfg.imu.still_pose_wps == "palm_down":
        wps_still = float(kin.wps_for_palm(position[still].mean(axis=0), kin.PALM_DOWN))  # eq. 24
    else:
        wps_still = 0.0
    noise = imu.KalmanNoise(
        angle_meas_std=np.deg2rad(cfg.imu.angle_meas_std_deg),
        rate_meas_std=np.deg2rad(cfg.imu.rate_meas_std_deg_s),
        rate_process_std=np.deg2rad(cfg.imu.rate_process_std_deg_s2),
        bias_process_std=np.deg2rad(cfg.imu.bias_process_std_deg_s),
        gate_sigma=cfg.imu.innovation_gate_sigma,
    )
    try:
        wps = imu.prono_supination(
            grid, on_grid["forearm"]["quat"], on_grid["hand"]["quat"],
            on_grid["forearm"]["gyro"], on_grid["hand"]["gyro"], forearm_seg, omega_seg, still,
            wps_still, np.asarray(cfg.imu.forearm_axis_in_hand_sensor), noise,
            cfg.imu.kalman_backend)
    except imu.ImuAlignmentError as exc:
        raise RecordingError(imu_rec.path, f"prono-supination: {exc} (the still pose is the "
                             f"trial's first ingest.imu.still_s = {cfg.imu.still_s:g} s)",
                             hand.topic, rule="wps_estimate") from None

    cols: dict[str, np.ndarray] = {"t": grid}
    for k, name in enumerate(kin.NESM_JOINTS):
        cols[name] = position[:, k]
    cols["wPS"] = wps.smoothed
    for k, name in enumerate(kin.NESM_JOINTS):
        cols[f"{name}_vel"] = velocity[:, k]
    cols["wPS_vel"] = wps.rate_smoothed
    cols["wPS_raw"] = wps.raw
    cols["wPS_filt"] = wps.filtered
    cols["gap"] = gap
    table = pd.DataFrame(cols)

    events = pd.DataFrame({"t": [(t - t0) / 1e9 for t, _ in nesm.events],
                           "event": [text for _, text in nesm.events]})
    objects = {}
    for obj, stream in nesm.poses.items():
        t_obj = (stream.stamp_ns - t0) / 1e9
        first = t_obj < max(cfg.imu.still_s, t_obj[min(4, t_obj.size - 1)])
        objects[obj] = cfg.tracker_to_base.apply(np.median(stream.fields["position"][first], 0))

    streams = {js.topic: js, **{s.topic: s for s in nesm.poses.values()},
               fa.topic: fa, hand.topic: hand}
    return Trial(
        table=table, events=events, objects=objects, clock=est, wps=wps, t0_ns=t0,
        n_gap_samples=int(gap.sum()),
        dropped={k: _missing(s) for k, s in streams.items()},
        duplicates={k: s.n_duplicates for k, s in streams.items()},
        reordered={k: s.n_reordered for k, s in streams.items()},
        imu_on_grid={f"{seg}_quat": v["quat"] for seg, v in on_grid.items()},
    )


def wps_rmse(table: pd.DataFrame, t_true: np.ndarray, wps_true: np.ndarray,
             squared_sum: bool = False) -> dict[str, float]:
    """wPS error against the truth (interpolated to the grid): RMSE [rad] per column raw /
    filtered / smoothed, or with `squared_sum` the sums of squares and the count ``n``."""
    t = table["t"].to_numpy()
    inside = (t >= t_true[0]) & (t <= t_true[-1])
    ref = np.interp(t[inside], t_true, wps_true)
    out: dict[str, float] = {}
    for key, col in (("raw", "wPS_raw"), ("filtered", "wPS_filt"), ("smoothed", "wPS")):
        sq = float(np.sum((table[col].to_numpy()[inside] - ref) ** 2))
        out[key] = sq if squared_sum else float(np.sqrt(sq / max(inside.sum(), 1)))
    if squared_sum:
        out["n"] = int(inside.sum())
    return out


def clock_error_s(trial: Trial, offset_s: float, drift_ppm: float, truth_t0_ns: int) -> float:
    """Worst |estimated - true| IMU time [s] over the trial's grid.

    The truth maps ``t_imu = t (1 + drift) + offset`` with t from `truth_t0_ns`; the estimate
    uses the trial's own start (first NESM stamp), so both are put on the same absolute clock.
    """
    t = trial.table["t"].to_numpy()
    shift = (trial.t0_ns - truth_t0_ns) / 1e9
    true_imu = offset_s + (1.0 + drift_ppm * 1e-6) * (t + shift) - shift
    return float(np.max(np.abs(trial.clock.to_imu(t) - true_imu)))
