"""Wrist prono-supination (wPS) from a forearm IMU and a hand IMU.

The NESM measures the four shoulder-elbow joints; the fifth, wPS, is the twist of the hand about
the forearm's long axis, seen by two IMUs (forearm, hand), each reporting its own fused
world-from-sensor orientation (gravity-aligned, but heading drifting, with magnetic bursts),
angular velocity and specific force in its sensor frame.

Steps (batched over samples, rotations with `scipy.spatial.transform.Rotation`):

1. Sensor-to-segment alignment. The forearm axis in the hand sensor's frame, ``a_h``: first the
   principal direction of the relative angular velocity ``ω_h - R_rel^T ω_f = wPS_dot a_h``
   (``R_rel = R_f^-1 R_h``, sign from the nominal mounting), then refined on the whole trial:
   the axis whose wPS minimises Wahba's loss (hand angular velocity and "up" in the hand segment
   frame, from the NESM and that wPS, against the sensor's), by Nelder-Mead over its two tilt
   angles (`minimise_on_sphere`). The forearm sensor's mounting comes from its gyro
   against the forearm angular velocity the NESM joints imply. The mounting's twist about the
   axis is not observable from motion: it comes from the initial still pose, where wPS is known
   (the calibration pose: palm down on the table, eq. 24 on the NESM joints).
2. The forearm->hand relative rotation ``R_FH = F^-1 Rz(-ψ) W_h M^-1`` (F: forearm segment from
   the NESM's FK, W_h: hand IMU orientation, M: its mounting), with the hand IMU's heading offset
   ψ re-referenced sample by sample so that the forearm axis it sees lines up with the NESM's:
   heading drift and magnetic bursts never reach wPS. Swing-twist decomposition of ``R_FH``
   about the forearm axis gives the raw wPS, unwrapped over time.
3. A Kalman filter with state [angle, rate, gyro bias]; measurements: the raw angle (its noise
   grows as the forearm turns vertical, where ψ is ill-defined; innovation-gated against
   outliers) and the relative gyro rate about the axis, ``a_h·ω_h - a_f·ω_f`` (rate plus the
   two gyros' bias difference); then, offline, the RTS smoother. filterpy's `KalmanFilter` and
   `rts_smoother` are the reference; the default backend runs the same equations in plain
   Python floats, about 8x faster, and a test holds the two to 1e-9.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from pipeline.ingest.errors import ImuAlignmentError


@dataclass(frozen=True)
class KalmanNoise:
    """Noise levels of the wPS filter (SI units: rad, rad/s, rad/s^2)."""

    angle_meas_std: float
    rate_meas_std: float
    rate_process_std: float  # white angular acceleration density [rad/s^2 / sqrt(Hz)]
    bias_process_std: float  # bias random walk [rad/s / sqrt(s)]
    gate_sigma: float = 4.0


@dataclass(frozen=True)
class ProSupResult:
    """wPS estimates on the input grid (T,) [rad] and the alignment found."""

    raw: np.ndarray
    filtered: np.ndarray
    smoothed: np.ndarray
    rate_smoothed: np.ndarray  # [rad/s]
    bias_smoothed: np.ndarray  # [rad/s]
    axis_hand_sensor: np.ndarray  # (3,) unit forearm axis in the hand sensor frame
    axis_forearm_sensor: np.ndarray  # (3,)
    gated_fraction: float  # share of angle measurements rejected by the gate
    hand_heading: np.ndarray  # (T,) hand IMU heading offset against the base frame [rad]


def twist_angle(rot: Rotation, axis: np.ndarray) -> np.ndarray:
    """Swing-twist decomposition: the twist angle (N,) [rad, (-π, π]] of `rot` about `axis` (3,).

    With q = (v, w), the twist is the quaternion (v·a a, w) normalised, so its angle is
    2 atan2(v·a, w).
    """
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    quat = np.atleast_2d(rot.as_quat())  # x, y, z, w
    angle = 2.0 * np.arctan2(quat[:, :3] @ axis, quat[:, 3])
    return np.angle(np.exp(1j * angle))


def relative_rotation(q_forearm: np.ndarray, q_hand: np.ndarray) -> Rotation:
    """``R_f^-1 R_h`` for world-from-sensor quaternions (N, 4) x, y, z, w."""
    return Rotation.from_quat(q_forearm).inv() * Rotation.from_quat(q_hand)


def estimate_axis(rel: Rotation | np.ndarray, gyro_forearm: np.ndarray, gyro_hand: np.ndarray,
                  nominal: np.ndarray, min_ratio: float = 5.0) -> np.ndarray:
    """Forearm axis (3,) in the hand sensor frame from the relative angular velocity.

    The relative angular velocity in the hand sensor frame is ``wPS_dot a_h``: its dominant
    principal direction is the axis (sign from `nominal`). Falls back to `nominal` (normalised)
    when the motion does not single out one direction (ratio of the two largest eigenvalues below
    `min_ratio`), e.g. a trial without prono-supination. `rel` is ``R_f^-1 R_h``, as rotations
    or as matrices (T, 3, 3).
    """
    nominal = np.asarray(nominal, float) / np.linalg.norm(nominal)
    if isinstance(rel, Rotation):
        w_rel = gyro_hand - rel.inv().apply(gyro_forearm)
    else:
        w_rel = gyro_hand - np.einsum("tji,tj->ti", rel, gyro_forearm)
    scatter = w_rel.T @ w_rel
    vals, vecs = np.linalg.eigh(scatter)
    if vals[-1] <= 0 or vals[-1] < min_ratio * max(vals[-2], 1e-300):
        return nominal
    axis = vecs[:, -1]
    return axis if axis @ nominal >= 0 else -axis


def mean_rotation(rot: Rotation) -> Rotation:
    """Chordal L2 mean of a set of rotations (scipy's `Rotation.mean`)."""
    return rot.mean()


def _transition(h: np.ndarray, noise: KalmanNoise) -> tuple[np.ndarray, np.ndarray]:
    """F and Q (N, 3, 3) of x = [angle, rate, bias] over steps of h (N,) seconds.

    The rate is driven by continuous white angular acceleration (density `rate_process_std`^2),
    the bias is a random walk; both discretised exactly for the constant-velocity model.
    """
    h = np.asarray(h, float)
    qa, qb = noise.rate_process_std**2, noise.bias_process_std**2
    f = np.broadcast_to(np.eye(3), h.shape + (3, 3)).copy()
    f[..., 0, 1] = h
    q = np.zeros(h.shape + (3, 3))
    q[..., 0, 0] = qa * h**3 / 3
    q[..., 0, 1] = q[..., 1, 0] = qa * h**2 / 2
    q[..., 1, 1] = qa * h
    q[..., 2, 2] = qb * h
    return f, q


def _setup(t: np.ndarray, noise: KalmanNoise, angle_std: np.ndarray | None):
    n = t.size
    if angle_std is None:
        angle_std = np.full(n, noise.angle_meas_std)
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0] if n > 1 else 0.01))
    fs, qs = _transition(dt, noise)
    p0 = np.diag([noise.angle_meas_std**2, 0.1**2, np.deg2rad(1.0) ** 2])
    return n, angle_std, fs, qs, p0


def kalman_wps(t: np.ndarray, angle: np.ndarray, rate: np.ndarray, noise: KalmanNoise,
               angle0: float, angle_std: np.ndarray | None = None, backend: str = "numpy"
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Kalman filter + RTS smoother for x = [angle, rate, bias].

    Measurements: the orientation-derived angle (noise `angle_std`, gated at
    `noise.gate_sigma` against outliers) and the relative gyro rate, which reads rate + bias.

    Parameters
    ----------
    t : (T,) s, strictly increasing.
    angle : (T,) rad, orientation-derived wPS (unwrapped).
    rate : (T,) rad/s, relative gyro rate about the axis (true rate + bias).
    angle0 : initial angle estimate [rad].
    angle_std : (T,) rad, per-sample angle measurement noise (default: `noise.angle_meas_std`).
    backend : ``"filterpy"`` (filterpy's `KalmanFilter` and `rts_smoother`, the reference) or
        ``"numpy"`` (the same equations with the per-step overhead removed: about 8x faster;
        tests check it against filterpy).

    Returns
    -------
    filtered (T, 3), smoothed (T, 3), and the share of gated angle measurements.
    """
    if backend == "filterpy":
        return _kalman_filterpy(t, angle, rate, noise, angle0, angle_std)
    if backend != "numpy":
        raise ValueError(f"unknown Kalman backend {backend!r}")
    n, angle_std, fs, qs, p0 = _setup(t, noise, angle_std)
    # The forward pass in Python floats: F and H are sparse and fixed in form, and per-step
    # numpy calls on 3x3 arrays cost more than the arithmetic. P is kept as its 6 entries.
    xs = np.empty((n, 3))
    pv = np.empty((n, 6))  # p00, p01, p02, p11, p12, p22
    a, w, b = float(angle0), 0.0, 0.0
    p00, p01, p02, p11, p12, p22 = (float(p0[0, 0]), 0.0, 0.0, float(p0[1, 1]), 0.0,
                                    float(p0[2, 2]))
    r = noise.rate_meas_std**2
    gate2 = noise.gate_sigma**2
    hs = fs[:, 0, 1].tolist()
    q00s, q01s, q11s, q22s = (qs[:, 0, 0].tolist(), qs[:, 0, 1].tolist(), qs[:, 1, 1].tolist(),
                              qs[:, 2, 2].tolist())
    var_angles = (np.asarray(angle_std, float) ** 2).tolist()
    angles, rates = np.asarray(angle, float).tolist(), np.asarray(rate, float).tolist()
    gated = 0
    for k in range(n):
        if k:  # predict: x = F x, P = F P F^T + Q
            h = hs[k]
            a += h * w
            p00 += 2 * h * p01 + h * h * p11 + q00s[k]
            p01 += h * p11 + q01s[k]
            p02 += h * p12
            p11 += q11s[k]
            p22 += q22s[k]
        # H = [[1, 0, 0], [0, 1, 1]]: the angle, and rate + bias.
        var_angle = var_angles[k]
        y0 = angles[k] - a
        y1 = rates[k] - w - b
        h0, h1, h2 = p01 + p02, p11 + p12, p12 + p22  # P H^T, second column
        s11 = h1 + h2 + r
        if y0 * y0 > gate2 * (p00 + var_angle):
            gated += 1  # an outlier (disturbance): trust the gyros here
            g0, g1, g2 = h0 / s11, h1 / s11, h2 / s11
            a += g0 * y1
            w += g1 * y1
            b += g2 * y1
            p00 -= g0 * h0
            p01 -= g0 * h1
            p02 -= g0 * h2
            p11 -= g1 * h1
            p12 -= g1 * h2
            p22 -= g2 * h2
        else:
            c0, c1, c2 = p00, p01, p02  # P H^T, first column
            s00 = c0 + var_angle
            s01 = h0
            det = s00 * s11 - s01 * s01
            # K = P H^T S^-1, the 2x2 inverse written out; P -= K (P H^T)^T.
            k00, k10, k20 = ((c0 * s11 - h0 * s01) / det, (c1 * s11 - h1 * s01) / det,
                             (c2 * s11 - h2 * s01) / det)
            k01, k11, k21 = ((h0 * s00 - c0 * s01) / det, (h1 * s00 - c1 * s01) / det,
                             (h2 * s00 - c2 * s01) / det)
            a += k00 * y0 + k01 * y1
            w += k10 * y0 + k11 * y1
            b += k20 * y0 + k21 * y1
            p00 -= k00 * c0 + k01 * h0
            p01 -= k00 * c1 + k01 * h1
            p02 -= k00 * c2 + k01 * h2
            p11 -= k10 * c1 + k11 * h1
            p12 -= k10 * c2 + k11 * h2
            p22 -= k20 * c2 + k21 * h2
        xs[k] = (a, w, b)
        pv[k] = (p00, p01, p02, p11, p12, p22)
    ps = pv[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(n, 3, 3)
    # RTS: predicted covariances and smoother gains in one batch, then the backward pass.
    f_next, q_next = fs[1:], qs[1:]
    p_pred = f_next @ ps[:-1] @ np.swapaxes(f_next, 1, 2) + q_next
    gains = ps[:-1] @ np.swapaxes(f_next, 1, 2) @ np.linalg.inv(p_pred)
    smoothed = xs.copy()
    g = gains.reshape(-1, 9).tolist()
    xl = xs.tolist()
    sa, sw, sb = xl[-1]
    for k in range(n - 2, -1, -1):
        a, w, b = xl[k]
        da, dw, db = sa - (a + hs[k + 1] * w), sw - w, sb - b  # smoothed - F x (filtered)
        gk = g[k]
        sa = a + gk[0] * da + gk[1] * dw + gk[2] * db
        sw = w + gk[3] * da + gk[4] * dw + gk[5] * db
        sb = b + gk[6] * da + gk[7] * dw + gk[8] * db
        smoothed[k] = (sa, sw, sb)
    return xs, smoothed, gated / max(n, 1)


def _kalman_filterpy(t: np.ndarray, angle: np.ndarray, rate: np.ndarray, noise: KalmanNoise,
                     angle0: float, angle_std: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    n, angle_std, fs, qs, p0 = _setup(t, noise, angle_std)
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.x = np.array([angle0, 0.0, 0.0])
    kf.P = p0
    kf.H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    h_rate = np.array([[0.0, 1.0, 1.0]])
    r_rate = np.array([[noise.rate_meas_std**2]])
    r_both = np.diag([noise.angle_meas_std**2, noise.rate_meas_std**2])
    xs = np.empty((n, 3))
    ps = np.empty((n, 3, 3))
    gated = 0
    for k in range(n):
        if k:
            kf.predict(F=fs[k], Q=qs[k])
        var_angle = angle_std[k] ** 2
        innovation = angle[k] - kf.x[0]
        if innovation**2 > noise.gate_sigma**2 * (kf.P[0, 0] + var_angle):
            gated += 1
            kf.update(np.array([rate[k]]), R=r_rate, H=h_rate)
        else:
            r_both[0, 0] = var_angle
            kf.update(np.array([angle[k], rate[k]]), R=r_both)
        xs[k], ps[k] = kf.x, kf.P
    smoothed, _, _, _ = kf.rts_smoother(xs, ps, Fs=fs, Qs=qs)
    return xs, smoothed, gated / max(n, 1)


def forearm_mount(omega_segment: np.ndarray, gyro: np.ndarray) -> Rotation:
    """Segment-from-sensor rotation of the forearm IMU (Wahba's problem, `align_vectors`).

    `omega_segment` (T, 3): the forearm's angular velocity in its segment frame from the NESM
    joints; `gyro` (T, 3): the same in the sensor frame (bias is small against the motion).
    """
    rot, _ = Rotation.align_vectors(omega_segment, gyro)
    return rot


def minimise_on_sphere(loss: Callable[[np.ndarray], float], start: np.ndarray,
                       step_rad: float = 0.02, tol_rad: float = 1e-6,
                       max_evals: int = 400) -> np.ndarray:
    """The unit vector (3,) near `start` minimising `loss` (Nelder-Mead over the two tangent
    coordinates of a gnomonic chart at `start`; `step_rad` sizes the first simplex).

    Stops when the simplex spans at most `tol_rad` (about the axis error left, in radians) or
    after `max_evals`; the loss value is no criterion (its scale depends on the trial's length
    and motion): asking for equal loss values at the vertices as well took ~210 evaluations a
    trial instead of ~70 and moved wPS by < 4e-7 rad (8 default-world trials)."""
    a0 = np.asarray(start, float) / np.linalg.norm(start)
    u = np.cross(a0, [1.0, 0.0, 0.0] if abs(a0[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(a0, u)

    def point(x: np.ndarray) -> np.ndarray:
        p = a0 + x[0] * u + x[1] * v
        return p / np.linalg.norm(p)

    simplex = np.array([[0.0, 0.0], [step_rad, 0.0], [0.0, step_rad]])
    sol = minimize(lambda x: loss(point(x)), np.zeros(2), method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": tol_rad, "fatol": np.inf,
                            "maxfev": max_evals})
    return point(sol.x)


def _rot_z(angle: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate vectors (T, 3) about e_z by `angle` (T,) [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = vectors[:, 0], vectors[:, 1]
    return np.stack([c * x - s * y, s * x + c * y, vectors[:, 2]], axis=1)


def hand_heading_and_twist(forearm_segment: np.ndarray, hand_world: np.ndarray,
                           axis_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Swing-twist of the forearm->hand rotation with the hand IMU's heading re-referenced.

    The hand IMU's world frame shares gravity with the base frame but not the heading (drift,
    magnetic bursts). The forearm->hand rotation is a pure twist about the forearm axis, so the
    hand sensor's heading offset ψ is the one that maps the forearm axis seen by the hand sensor,
    ``W_h a_h``, onto the NESM's forearm axis ``d = F e_z`` about the vertical. With it,
    ``R_FH = F^-1 Rz(-ψ) W_h M^-1`` (M: tilt part of the hand mounting, M a_h = e_z) and its twist
    about e_z is wPS plus a constant (the mounting's own twist, removed at the still pose).

    Parameters
    ----------
    forearm_segment : (T, 3, 3) base-from-forearm-segment (R_04 H0; e_z distal), from the NESM.
    hand_world : (T, 3, 3) world-from-hand-sensor rotation matrices.
    axis_hand : (3,) forearm axis in the hand sensor frame.

    Returns
    -------
    twist (T,) [rad, wrapped], heading offset ψ (T,) [rad], and the weight (T,) in [0, 1]: the
    horizontal share of the forearm axis (ψ is undefined for a vertical forearm).
    """
    seen = hand_world @ axis_hand  # forearm axis in the hand IMU's world
    d = forearm_segment[:, :, 2]  # forearm axis in the base frame (NESM)
    psi = np.arctan2(seen[:, 1], seen[:, 0]) - np.arctan2(d[:, 1], d[:, 0])
    weight = np.hypot(d[:, 0], d[:, 1])
    tilt, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [axis_hand])
    # R_FH = F^T Rz(-ψ) W_h M^T, as matrices (batched products are cheaper than Rotation's).
    w_m = hand_world @ tilt.as_matrix().T
    c, s = np.cos(psi), np.sin(psi)
    rotated = w_m.copy()
    rotated[:, 0, :] = c[:, None] * w_m[:, 0, :] + s[:, None] * w_m[:, 1, :]
    rotated[:, 1, :] = -s[:, None] * w_m[:, 0, :] + c[:, None] * w_m[:, 1, :]
    r_fh = np.swapaxes(forearm_segment, 1, 2) @ rotated
    # Swing-twist about e_z: the twist angle is 2 atan2(q_z, q_w) = atan2(R10 - R01, R00 + R11).
    twist = np.arctan2(r_fh[:, 1, 0] - r_fh[:, 0, 1], r_fh[:, 0, 0] + r_fh[:, 1, 1])
    return twist, np.angle(np.exp(1j * psi)), weight


def prono_supination(
    t: np.ndarray,
    quat_forearm: np.ndarray,
    quat_hand: np.ndarray,
    gyro_forearm: np.ndarray,
    gyro_hand: np.ndarray,
    forearm_segment: Rotation,
    omega_forearm_segment: np.ndarray,
    still: np.ndarray,
    wps_still: float,
    nominal_axis_hand: np.ndarray,
    noise: KalmanNoise,
    backend: str = "numpy",
) -> ProSupResult:
    """wPS raw, filtered and smoothed from the two IMUs and the NESM on a common time grid.

    Parameters
    ----------
    t : (T,) s on the NESM clock.
    quat_forearm, quat_hand : (T, 4) world-from-sensor quaternions x, y, z, w.
    gyro_forearm, gyro_hand : (T, 3) rad/s in each sensor's frame.
    forearm_segment : T rotations base-from-forearm-segment from the NESM joints (R_04 H0).
    omega_forearm_segment : (T, 3) the forearm's angular velocity in its segment frame [rad/s].
    still : (T,) bool, samples of the initial still pose.
    wps_still : wPS at the still pose [rad] (the calibration pose).
    nominal_axis_hand : (3,) forearm distal axis in the hand sensor frame (sign reference).
    noise : filter noise levels.
    backend : Kalman implementation, see `kalman_wps`.

    Raises
    ------
    ImuAlignmentError
        Fewer than 3 still samples, non-finite inputs, or a vertical forearm at the still pose.
    """
    if int(np.sum(still)) < 3:
        raise ImuAlignmentError(f"only {int(np.sum(still))} samples in the initial still pose")
    for name, arr in (("forearm orientation", quat_forearm), ("hand orientation", quat_hand),
                      ("forearm gyro", gyro_forearm), ("hand gyro", gyro_hand)):
        if not np.all(np.isfinite(arr)):
            raise ImuAlignmentError(f"{name} has NaN/inf samples")
    # The still pose holds both segments: what the gyros read there is their bias.
    gyro_forearm = gyro_forearm - gyro_forearm[still].mean(axis=0)
    gyro_hand = gyro_hand - gyro_hand[still].mean(axis=0)
    hand_world = Rotation.from_quat(quat_hand).as_matrix()
    rel = np.swapaxes(Rotation.from_quat(quat_forearm).as_matrix(), 1, 2) @ hand_world
    axis_h = estimate_axis(rel, gyro_forearm, gyro_hand, nominal_axis_hand)
    axis_f = forearm_mount(omega_forearm_segment, gyro_forearm).inv().apply([0.0, 0.0, 1.0])
    forearm_m = forearm_segment.as_matrix()
    up_hand_sensor = hand_world[:, 2, :]  # W_h^T e_z: "up" in the hand sensor, heading-free
    up_forearm_seg = forearm_m[:, 2, :]  # F^T e_z

    def raw_wps(axis_h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw wPS (T,) for a hand-sensor axis, the heading offset ψ (T,) and its weight (T,)."""
        twist, psi, weight = hand_heading_and_twist(forearm_m, hand_world, axis_h)
        # Sensor-to-segment alignment, last step: the mounting's twist from the calibration pose.
        mount_twist = np.angle(np.mean(np.exp(1j * (twist[still] - wps_still))))
        raw = np.unwrap(twist - mount_twist)
        raw += 2 * np.pi * np.round((wps_still - np.mean(raw[still])) / (2 * np.pi))
        return raw, psi, weight

    def wahba_residual(axis_h: np.ndarray) -> float:
        """Wahba's loss of the best hand mounting given the axis: in the hand segment frame
        the hand's angular velocity is Rot(z, wPS)^T ω_F + wPS_dot e_z, and "up" is
        Rot(z, wPS)^T F^T e_z (gravity adds the directions a planar motion leaves out); both
        against what the hand sensor reads. A constant error of wPS only turns the mounting
        about e_z, which leaves the loss unchanged."""
        raw, _, _ = raw_wps(axis_h)
        omega_hand_seg = _rot_z(-raw, omega_forearm_segment)
        omega_hand_seg[:, 2] += gyro_hand @ axis_h - gyro_forearm @ axis_f
        up_hand_seg = _rot_z(-raw, up_forearm_seg)
        _, loss = Rotation.align_vectors(np.vstack([omega_hand_seg, up_hand_seg]),
                                         np.vstack([gyro_hand, up_hand_sensor]))
        return float(loss)

    _, _, weight = raw_wps(axis_h)
    if np.mean(weight[still]) < 0.2:
        raise ImuAlignmentError("forearm near vertical in the still pose: the hand IMU's "
                                "heading cannot be referenced")
    # Refine the axis on the whole motion: the one whose wPS makes the hand sensor's readings
    # most consistent with the NESM (Wahba's loss, minimised over the axis's two tilt angles).
    # The alternating refinement this replaces (axis -> wPS -> best mounting -> axis) creeps at
    # 2-3 % per step where wPS moves little (the SHAP task): five steps left the axis 9-12 deg
    # off and wPS off by up to 4 deg, posture-correlated.
    axis_h = minimise_on_sphere(wahba_residual, axis_h, step_rad=0.02, tol_rad=1e-6)
    raw, psi, weight = raw_wps(axis_h)
    rate = gyro_hand @ axis_h - gyro_forearm @ axis_f
    # The angle is as good as the heading reference: a steep forearm weakens it.
    angle_std = noise.angle_meas_std / np.maximum(weight, 0.1)
    filt, smooth, gated = kalman_wps(t, raw, rate, noise, wps_still, angle_std, backend)
    return ProSupResult(raw=raw, filtered=filt[:, 0], smoothed=smooth[:, 0],
                        rate_smoothed=smooth[:, 1], bias_smoothed=smooth[:, 2],
                        axis_hand_sensor=axis_h, axis_forearm_sensor=axis_f,
                        gated_fraction=gated, hand_heading=psi)
