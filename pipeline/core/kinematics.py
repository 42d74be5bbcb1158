"""The NESM shoulder-elbow chain plus the wrist prono-supination module (paper Figure 6).

The one place in the project that knows the arm's geometry. Every function is batched: joint
arrays have shape ``(..., 5)`` (or ``(..., 4)`` for the NESM joints, wPS taken as 0), arm lengths
broadcast against ``q[..., 0]``. The forward kinematics runs on numpy arrays and on torch tensors
with the same code (the exported planner uses the torch path).

Frames (full description in ``docs/kinematics.md``)
----------------------------------------------------
Base frame B at the right shoulder's centre of rotation: x forward, y left, z up.
Zero configuration: the arm hangs along the trunk, elbow straight, palm facing the thigh.

========  ==========================  ======================  ==============================
joint     axis (in the parent frame)  origin                  positive direction
========  ==========================  ======================  ==============================
sAA (q1)  +x                          shoulder                adduction (abduction is < 0)
sFE (q2)  +y                          shoulder                extension (flexion is < 0)
sIE (q3)  -z (distal, upper arm)      shoulder                external (internal is < 0)
eFE (q4)  -y                          elbow, (0, 0, -d3)      flexion
wPS (q5)  -z (distal, forearm)        elbow, (0, 0, -d5) on   supination (right arm)
========  ==========================  ======================  ==============================

Hand frame H at the wrist: z_H distal along the forearm, x_H the palm normal, y_H = z_H x x_H
(thumb side); at zero configuration x_H = +y_B, y_H = +x_B, z_H = -z_B.
End-effector = the wrist centre, as in eq. 20 (|p| is the shoulder-wrist distance).

Swivel angle gamma: the elbow's angle on its circle about the shoulder-wrist axis n, measured from
the lowest point of the circle (elbow down, gamma = 0), positive when the elbow moves laterally
(towards -y for a forward reach), i.e. about the axis -n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.core.errors import JointLimitError, KinematicsError, UnreachableError

JOINTS: tuple[str, ...] = ("sAA", "sFE", "sIE", "eFE", "wPS")
NESM_JOINTS: tuple[str, ...] = JOINTS[:4]

# Hand frame at zero configuration, columns x_H, y_H, z_H in the base frame.
HAND_AT_ZERO = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

PALM_LEFT = np.array([0.0, 1.0, 0.0])
PALM_DOWN = np.array([0.0, 0.0, -1.0])
# Hand axes a target can constrain: the column of `ArmPose.hand` (x_H palm normal, y_H thumb).
HAND_AXES: dict[str, int] = {"palm": 0, "thumb": 1}

# Below this elbow flexion the swivel angle and sIE are undefined (straight arm).
_STRAIGHT_ARM_RAD = 1e-6


@dataclass(frozen=True)
class ArmPose:
    """Forward kinematics of a batch of configurations.

    Attributes
    ----------
    elbow, wrist : array (..., 3)
        Positions in the base frame [m].
    hand : array (..., 3, 3)
        Hand frame orientation; columns are x_H (palm normal), y_H (thumb side), z_H (distal).
    """

    elbow: Any
    wrist: Any
    hand: Any

    @property
    def palm_normal(self) -> Any:
        return self.hand[..., :, 0]


def _xp(x: Any) -> Any:
    if isinstance(x, np.ndarray | float | int | np.floating):
        return np
    import torch

    if isinstance(x, torch.Tensor):
        return torch
    return np


def _stack(xp: Any, items: list[Any], axis: int) -> Any:
    if xp is np:
        return np.stack(items, axis=axis)
    return xp.stack(items, dim=axis)


def _rot(xp: Any, axis: str, angle: Any) -> Any:
    """Rotation matrices (..., 3, 3) about a principal axis by `angle` (...)."""
    c, s = xp.cos(angle), xp.sin(angle)
    one, zero = xp.ones_like(angle), xp.zeros_like(angle)
    if axis == "x":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return _stack(xp, [_stack(xp, r, -1) for r in rows], -2)


def _pad5(q: Any) -> Any:
    xp = _xp(q)
    if q.shape[-1] == 5:
        return q
    if q.shape[-1] != 4:
        raise KinematicsError(f"joint array must end in 4 or 5 joints, got shape {tuple(q.shape)}")
    zero = xp.zeros_like(q[..., :1])
    return xp.concatenate([q, zero], -1) if xp is np else xp.cat([q, zero], -1)


def _post_multiply(cols: list[Any], axis: str, angle: Any) -> list[Any]:
    """Columns of R @ R_axis(angle), given the columns (..., 3) of R.

    A rotation about a principal axis mixes only two columns, so the chain is a few vector
    operations per joint instead of 3x3 products (this is what makes batched FK fast).
    """
    c, s = _xp(angle).cos(angle)[..., None], _xp(angle).sin(angle)[..., None]
    x, y, z = cols
    if axis == "x":
        return [x, c * y + s * z, c * z - s * y]
    if axis == "y":
        return [c * x - s * z, y, s * x + c * z]
    return [c * x + s * y, c * y - s * x, z]


def _chain_columns(q: Any) -> list[list[Any]]:
    """Columns of R_01 .. R_05 (each a list of three (..., 3) arrays)."""
    q = _pad5(q)
    xp = _xp(q)
    zero, one = xp.zeros_like(q[..., 0]), xp.ones_like(q[..., 0])
    c1, s1 = xp.cos(q[..., 0]), xp.sin(q[..., 0])
    r01 = [
        _stack(xp, [one, zero, zero], -1),
        _stack(xp, [zero, c1, s1], -1),
        _stack(xp, [zero, -s1, c1], -1),
    ]
    r02 = _post_multiply(r01, "y", q[..., 1])
    r03 = _post_multiply(r02, "z", -q[..., 2])
    r04 = _post_multiply(r03, "y", -q[..., 3])
    r05 = _post_multiply(r04, "z", -q[..., 4])
    return [r01, r02, r03, r04, r05]


def link_rotations(q: Any) -> list[Any]:
    """Cumulative rotations R_01 .. R_05 of the joint frames, each (..., 3, 3).

    Local rotations: R_x(q1), R_y(q2), R_z(-q3), R_y(-q4), R_z(-q5) (axes of the table above).
    """
    xp = _xp(q)
    return [_stack(xp, cols, -1) for cols in _chain_columns(q)]


def forward_kinematics(q: Any, upper_arm: Any, forearm: Any) -> ArmPose:
    """Elbow, wrist and hand frame for joint angles `q` (..., 5) [rad] and arm lengths [m]."""
    q = _pad5(q)
    xp = _xp(q)
    _, r02, _, r04, r05 = _chain_columns(q)
    d3 = upper_arm if xp is np else xp.as_tensor(upper_arm, dtype=q.dtype)
    d5 = forearm if xp is np else xp.as_tensor(forearm, dtype=q.dtype)
    d3 = xp.zeros_like(q[..., 0]) + d3
    d5 = xp.zeros_like(q[..., 0]) + d5
    elbow = -r02[2] * d3[..., None]
    wrist = elbow - r04[2] * d5[..., None]
    # Hand frame = R_05 @ HAND_AT_ZERO: x_H = R_05 e_y, y_H = R_05 e_x, z_H = -R_05 e_z.
    hand = _stack(xp, [r05[1], r05[0], -r05[2]], -1)
    return ArmPose(elbow=elbow, wrist=wrist, hand=hand)


def wrist_position(q: Any, upper_arm: Any, forearm: Any) -> Any:
    """The end-effector (wrist centre) position (..., 3) [m]."""
    return forward_kinematics(q, upper_arm, forearm).wrist


def joint_axes(q: np.ndarray) -> np.ndarray:
    """Joint axes (..., 5, 3) in the base frame (numpy)."""
    q = _pad5(np.asarray(q, dtype=float))
    r01, r02, r03, r04, _ = link_rotations(q)
    ex = np.broadcast_to(np.array([1.0, 0.0, 0.0]), q.shape[:-1] + (3,))
    return np.stack([ex, r01[..., :, 1], -r02[..., :, 2], -r03[..., :, 1], -r04[..., :, 2]], -2)


def geometric_jacobian(q: np.ndarray, upper_arm: Any, forearm: Any) -> np.ndarray:
    """Geometric Jacobian (..., 6, 5): rows 0-2 wrist linear velocity, 3-5 hand angular velocity."""
    q = _pad5(np.asarray(q, dtype=float))
    pose = forward_kinematics(q, upper_arm, forearm)
    axes = joint_axes(q)
    origins = np.stack(
        [np.zeros_like(pose.elbow)] * 3 + [pose.elbow, pose.elbow], axis=-2
    )  # sAA/sFE/sIE at the shoulder; eFE and wPS axes pass through the elbow
    lever = pose.wrist[..., None, :] - origins
    linear = np.cross(axes, lever)
    return np.concatenate([np.swapaxes(linear, -1, -2), np.swapaxes(axes, -1, -2)], axis=-2)


def tangent_basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (..., 3) orthogonal to `direction` and to each other."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    helper = np.where(np.abs(d[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t1 = np.cross(d, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(d, t1)


def task_coordinates(
    q: np.ndarray, upper_arm: Any, forearm: Any, palm_target: np.ndarray
) -> np.ndarray:
    """Task vector (..., 5) for eq. 26: wrist position (3) and the palm normal's two components
    in the plane orthogonal to the desired palm direction (both 0 when the palm is on target)."""
    pose = forward_kinematics(q, upper_arm, forearm)
    t1, t2 = tangent_basis(palm_target)
    n = pose.palm_normal
    return np.concatenate(
        [pose.wrist, np.sum(n * t1, -1, keepdims=True), np.sum(n * t2, -1, keepdims=True)], -1
    )


def analytical_jacobian(
    q: np.ndarray, upper_arm: Any, forearm: Any, palm_target: np.ndarray
) -> np.ndarray:
    """Jacobian (..., 5, 5) of `task_coordinates` with respect to the five joints (eq. 26's J_A).

    The orientation rows follow from dn/dq_i = a_i x n for the palm normal n.
    """
    q = _pad5(np.asarray(q, dtype=float))
    jac = geometric_jacobian(q, upper_arm, forearm)
    n = forward_kinematics(q, upper_arm, forearm).palm_normal
    axes = joint_axes(q)
    dn = np.cross(axes, n[..., None, :])  # (..., 5, 3)
    t1, t2 = tangent_basis(palm_target)
    rows_o = np.stack([dn @ t1[..., :, None], dn @ t2[..., :, None]], -2)[..., 0]  # (...,5,2)
    return np.concatenate([jac[..., :3, :], np.swapaxes(rows_o, -1, -2)], -2)


def _swivel_circle(wrist: np.ndarray, d3: np.ndarray, d5: np.ndarray):
    """Centre, radius and in-plane basis (u: elbow-down, v: lateral) of the elbow circle."""
    dist = np.linalg.norm(wrist, axis=-1)
    n = wrist / dist[..., None]
    cos_a = (d3**2 + dist**2 - d5**2) / (2 * d3 * dist)
    centre = (d3 * cos_a)[..., None] * n
    radius = d3 * np.sqrt(np.clip(1 - cos_a**2, 0.0, None))
    down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), n.shape)
    u = down - np.sum(down * n, -1, keepdims=True) * n
    norm_u = np.linalg.norm(u, axis=-1, keepdims=True)
    # Wrist straight below the shoulder: "down" is the axis itself; fall back to "forward".
    forward = np.broadcast_to(np.array([1.0, 0.0, 0.0]), n.shape)
    u_alt = forward - np.sum(forward * n, -1, keepdims=True) * n
    u = np.where(norm_u > 1e-9, u / np.maximum(norm_u, 1e-12), u_alt)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(u, n)
    return centre, radius, u, v


def swivel_angle(q: np.ndarray, upper_arm: Any, forearm: Any) -> np.ndarray:
    """Swivel angle gamma (...) [rad] of configurations `q`."""
    pose = forward_kinematics(np.asarray(q, dtype=float), upper_arm, forearm)
    d3 = np.broadcast_to(np.asarray(upper_arm, float), pose.wrist.shape[:-1])
    d5 = np.broadcast_to(np.asarray(forearm, float), pose.wrist.shape[:-1])
    centre, _, u, v = _swivel_circle(pose.wrist, d3, d5)
    rel = pose.elbow - centre
    return np.arctan2(np.sum(rel * v, -1), np.sum(rel * u, -1))


def elbow_flexion_for_reach(distance: np.ndarray, upper_arm: Any, forearm: Any) -> np.ndarray:
    """Eq. 20: q4 = pi - acos((d3^2 + d5^2 - |p|^2) / (2 d3 d5)); raises when unreachable."""
    distance = np.asarray(distance, dtype=float)
    d3 = np.asarray(upper_arm, dtype=float)
    d5 = np.asarray(forearm, dtype=float)
    cos_inner = (d3**2 + d5**2 - distance**2) / (2 * d3 * d5)
    bad = ~np.isfinite(cos_inner) | (cos_inner > 1 + 1e-12) | (cos_inner < -1 - 1e-12)
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        raise UnreachableError(
            f"target at {np.atleast_1d(distance)[tuple(idx)]:.4f} m from the shoulder is out of "
            f"reach for upper arm {np.max(d3):.3f} m / forearm {np.max(d5):.3f} m "
            f"(reach {np.min(np.abs(d3 - d5)):.3f}..{np.max(d3 + d5):.3f} m); "
            f"{int(np.sum(bad))} of {bad.size} targets"
        )
    return np.pi - np.arccos(np.clip(cos_inner, -1.0, 1.0))  # eq. 20


def wps_for_palm(q: np.ndarray, palm_direction: np.ndarray) -> np.ndarray:
    """Eqs. 24-25: the wPS angle (...) that turns the palm normal closest to `palm_direction`.

    `q` holds at least the four NESM joints; only they are used. With n(q5) = sin q5 R04 e_x +
    cos q5 R04 e_y the best q5 is atan2(d . R04 e_x, d . R04 e_y); palm down (eq. 24) is
    d = (0, 0, -1), palm left (eq. 25) is d = (0, 1, 0).
    """
    q = np.asarray(q, dtype=float)
    q4 = np.concatenate([q[..., :4], np.zeros_like(q[..., :1])], -1)
    r04 = link_rotations(q4)[3]
    d = np.asarray(palm_direction, dtype=float)
    return np.arctan2(np.sum(r04[..., :, 0] * d, -1), np.sum(r04[..., :, 1] * d, -1))


def wps_phase(q: np.ndarray, axis: str, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The wPS angle q5* (...) that turns hand `axis` closest to `direction` (..., 3), and the
    largest cosine R (...) it reaches: d . axis(q5) = R cos(q5 - q5*) for every q5.

    Only the four NESM joints of `q` are used. With a = R04 e_x, b = R04 e_y the palm normal is
    x_H(q5) = sin q5 a + cos q5 b and the thumb side y_H(q5) = cos q5 a - sin q5 b (R05 =
    R04 R_z(-q5), `HAND_AT_ZERO`), so both trace a circle in the plane orthogonal to the
    forearm and R = |d projected on that plane| / |d|.
    """
    if axis not in HAND_AXES:
        raise KinematicsError(f"hand axis must be one of {sorted(HAND_AXES)}, got {axis!r}")
    q = np.asarray(q, dtype=float)
    q4 = np.concatenate([q[..., :4], np.zeros_like(q[..., :1])], -1)
    r04 = link_rotations(q4)[3]
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    da, db = np.sum(r04[..., :, 0] * d, -1), np.sum(r04[..., :, 1] * d, -1)
    if axis == "palm":
        return np.arctan2(da, db), np.hypot(da, db)
    return np.arctan2(-db, da), np.hypot(da, db)


def wps_for_axis(q: np.ndarray, axis: str, direction: np.ndarray) -> np.ndarray:
    """The wPS angle (...) that turns hand `axis` ("palm" x_H or "thumb" y_H) closest to
    `direction`; ``wps_for_axis(q, "palm", d) == wps_for_palm(q, d)`` (eqs 24-25)."""
    return wps_phase(q, axis, direction)[0]


def inverse_kinematics_swivel(
    wrist: np.ndarray,
    gamma: Any,
    upper_arm: Any,
    forearm: Any,
    palm_direction: np.ndarray | None = None,
) -> np.ndarray:
    """Analytic IK (section 2.4.1): joint angles (..., 5) for wrist targets (..., 3) [m].

    Eq. 20 gives the elbow angle from the shoulder-wrist distance; the swivel angle `gamma`
    [rad, within (-pi, pi]] places the elbow on its circle; the shoulder angles follow from the
    elbow position (the analogue of eqs. 21-22 for this chain: e = d3 (-sin q2, sin q1 cos q2,
    -cos q1 cos q2)) and sIE from the forearm direction (eq. 23's role); wPS from the palm
    constraint (eqs. 24-25), or 0 when `palm_direction` is None.

    Raises
    ------
    UnreachableError
        A target is farther than d3 + d5 or closer than |d3 - d5|, or not finite.
    KinematicsError
        `gamma` is not finite or outside [-pi, pi].
    """
    wrist = np.asarray(wrist, dtype=float)
    if not np.all(np.isfinite(wrist)):
        raise UnreachableError("wrist target contains NaN or inf")
    gamma = np.asarray(gamma, dtype=float)
    if not np.all(np.isfinite(gamma)) or np.any(np.abs(gamma) > np.pi + 1e-12):
        raise KinematicsError(f"swivel angle must be finite and within [-pi, pi], got {gamma}")
    shape = np.broadcast_shapes(
        wrist.shape[:-1], gamma.shape, np.shape(upper_arm), np.shape(forearm)
    )
    wrist = np.broadcast_to(wrist, shape + (3,))
    gamma = np.broadcast_to(gamma, shape)
    d3 = np.broadcast_to(np.asarray(upper_arm, float), shape)
    d5 = np.broadcast_to(np.asarray(forearm, float), shape)
    dist = np.linalg.norm(wrist, axis=-1)
    q4 = elbow_flexion_for_reach(dist, d3, d5)
    centre, radius, u, v = _swivel_circle(wrist, d3, d5)
    elbow = centre + radius[..., None] * (
        np.cos(gamma)[..., None] * u + np.sin(gamma)[..., None] * v
    )
    ex, ey, ez = elbow[..., 0] / d3, elbow[..., 1] / d3, elbow[..., 2] / d3
    q2 = -np.arcsin(np.clip(ex, -1.0, 1.0))
    q1 = np.arctan2(ey, -ez)
    zeros = np.zeros_like(q1)
    r02 = link_rotations(np.stack([q1, q2, zeros, zeros, zeros], -1))[1]
    forearm_dir = (wrist - elbow) / d5[..., None]
    local = np.einsum("...ji,...j->...i", r02, forearm_dir)
    q3 = np.where(np.sin(q4) > _STRAIGHT_ARM_RAD, np.arctan2(-local[..., 1], local[..., 0]), 0.0)
    q = np.stack([q1, q2, q3, q4, zeros], -1)
    if palm_direction is not None:
        q[..., 4] = wps_for_palm(q, palm_direction)
    return q


def intersect_ranges(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Joint ranges (J, 2) inside both tables `a` and `b` (J, 2), e.g. the NESM's mechanical
    ranges and a volunteer's physiological ones: what both allow."""
    return np.stack([np.maximum(a[:, 0], b[:, 0]), np.minimum(a[:, 1], b[:, 1])], -1)


def within_limits(q: np.ndarray, limits_rad: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Mask (...) of configurations inside `limits_rad` (5, 2) for every joint."""
    q = _pad5(np.asarray(q, dtype=float))
    return np.all((q >= limits_rad[:, 0] - tol) & (q <= limits_rad[:, 1] + tol), axis=-1)


def check_limits(q: np.ndarray, limits_rad: np.ndarray, what: str = "configuration") -> None:
    """Raise `JointLimitError` naming the first joint and sample outside `limits_rad` (5, 2)."""
    q = _pad5(np.asarray(q, dtype=float))
    low = q < limits_rad[:, 0] - 1e-9
    high = q > limits_rad[:, 1] + 1e-9
    bad = low | high
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        joint = JOINTS[idx[-1]]
        lo, hi = np.rad2deg(limits_rad[idx[-1]])
        raise JointLimitError(
            f"{what}: {joint} = {math.degrees(q[idx]):.2f} deg at sample {idx[:-1]} is outside "
            f"[{lo:.1f}, {hi:.1f}] deg ({int(bad.sum())} violations)"
        )


# Standard Denavit-Hartenberg parameters of the same chain (docs/kinematics.md), with
# T_{i-1,i} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i). The DH base frame 0 has
# x0 = z_B, y0 = -y_B, z0 = x_B (the sAA axis); the hand frame is Rz(-pi/2) after frame 5.
DH_BASE = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
DH_THETA_OFFSET = np.array([0.0, -np.pi / 2, 0.0, np.pi, 0.0])
DH_ALPHA = np.array([np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, 0.0])
DH_HAND = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # Rz(-pi/2)


def dh_table(upper_arm: float, forearm: float) -> np.ndarray:
    """DH rows (5, 4): theta offset [rad], d [m], a [m], alpha [rad]; theta_i = q_i + offset."""
    d = np.array([0.0, 0.0, upper_arm, 0.0, forearm])
    return np.stack([DH_THETA_OFFSET, d, np.zeros(5), DH_ALPHA], -1)


def forward_kinematics_dh(q: np.ndarray, upper_arm: float, forearm: float) -> np.ndarray:
    """Hand pose (..., 4, 4) in the base frame B from the DH table (an independent FK)."""
    q = _pad5(np.asarray(q, dtype=float))
    table = dh_table(upper_arm, forearm)
    pose = np.zeros(q.shape[:-1] + (4, 4))
    pose[..., :3, :3] = DH_BASE
    pose[..., 3, 3] = 1.0
    for i in range(5):
        theta = q[..., i] + table[i, 0]
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = np.cos(table[i, 3]), np.sin(table[i, 3])
        step = np.zeros(q.shape[:-1] + (4, 4))
        step[..., 0, :] = np.stack([ct, -st * ca, st * sa, table[i, 2] * ct], -1)
        step[..., 1, :] = np.stack([st, ct * ca, -ct * sa, table[i, 2] * st], -1)
        step[..., 2, :] = [0.0, sa, ca, table[i, 1]]
        step[..., 3, 3] = 1.0
        pose = pose @ step
    pose[..., :3, :3] = pose[..., :3, :3] @ DH_HAND
    return pose


# --------------------------------------------------------------------------------------------
# The arm's redundancy: postures over the swivel angle, branch-free (numpy or torch)
# --------------------------------------------------------------------------------------------


def reach_shell(upper_arm: Any, forearm: Any, elbow_range: Any) -> tuple[Any, Any]:
    """Shoulder-wrist distances [m] reachable with eFE inside `elbow_range` = (lo, hi) [rad].

    Eq. 20 inverted: |p|² = d3² + d5² + 2 d3 d5 cos q4, decreasing in q4 on [0, π], so the
    shell is r(hi) .. r(lo) with both ends clipped to [0, π] (an unbounded range gives the
    geometric shell |d3 − d5| .. d3 + d5). Works on numpy arrays and torch tensors.

    Returns
    -------
    r_min, r_max : like `upper_arm` broadcast with `forearm` [m]
    """
    xp = _xp(upper_arm + 0.0 * forearm)
    lo, hi = elbow_range
    lo = xp.clip(lo + 0.0 * upper_arm, 0.0, math.pi)
    hi = xp.clip(hi + 0.0 * upper_arm, 0.0, math.pi)

    def radius(q4: Any) -> Any:
        return xp.sqrt(xp.clip(upper_arm**2 + forearm**2 + 2 * upper_arm * forearm * xp.cos(q4),
                               0.0, None))

    return radius(hi), radius(lo)


def swivel_postures(wrist: Any, gamma: Any, upper_arm: Any, forearm: Any) -> Any:
    """NESM joints (..., 4) [rad] that put the wrist at `wrist` (..., 3) [m] with swivel `gamma`.

    The closed form of `inverse_kinematics_swivel` (eq. 20 for eFE; the elbow on its circle at
    `gamma`; sAA, sFE from the elbow; sIE from the forearm direction), without its checks and
    branch-free, so it runs on numpy arrays and torch tensors alike and traces with
    ``torch.export``: a distance outside the geometric reach gives the nearest shell posture
    (the cosine of eq. 20 clipped; the wrist is then not at the target), sIE is 0 on a straight
    arm. Of the two shoulder solutions the one with sFE in [−90°, 90°] is returned (the other
    has sFE beyond ±90°, outside every range of `params.yaml`). Shapes broadcast: `wrist`
    (..., 3) with `gamma` (...) and the arm lengths (...).
    """
    xp = _xp(wrist)
    # Per wrist target (the swivel grid broadcasts in only at the elbow).
    d3 = upper_arm + 0.0 * wrist[..., 0]
    d5 = forearm + 0.0 * wrist[..., 0]
    dist = xp.sqrt((wrist * wrist).sum(-1))
    safe = xp.clip(dist, 1e-9, None)
    n = wrist / safe[..., None]
    cos_inner = xp.clip((d3**2 + d5**2 - dist**2) / (2 * d3 * d5), -1.0, 1.0)
    q4 = math.pi - xp.arccos(cos_inner)  # eq. 20
    cos_a = xp.clip((d3**2 + dist**2 - d5**2) / (2 * d3 * safe), -1.0, 1.0)
    centre = (d3 * cos_a)[..., None] * n
    radius = d3 * xp.sqrt(xp.clip(1 - cos_a**2, 0.0, None))
    # In-plane basis of the elbow circle: u elbow-down, v = u x n (as `_swivel_circle`).
    zero = 0.0 * n[..., 0]
    down = _stack(xp, [zero, zero, zero - 1.0], -1)
    fwd = _stack(xp, [zero + 1.0, zero, zero], -1)
    u_down = down + n[..., 2:3] * n
    u_fwd = fwd - n[..., 0:1] * n
    norm_down = xp.sqrt((u_down * u_down).sum(-1))[..., None]
    norm_fwd = xp.sqrt((u_fwd * u_fwd).sum(-1))[..., None]
    u = xp.where(norm_down > 1e-9, u_down / xp.clip(norm_down, 1e-12, None),
                 u_fwd / xp.clip(norm_fwd, 1e-12, None))
    v = _stack(xp, [u[..., 1] * n[..., 2] - u[..., 2] * n[..., 1],
                    u[..., 2] * n[..., 0] - u[..., 0] * n[..., 2],
                    u[..., 0] * n[..., 1] - u[..., 1] * n[..., 0]], -1)
    elbow = centre + radius[..., None] * (xp.cos(gamma)[..., None] * u
                                          + xp.sin(gamma)[..., None] * v)
    q4 = q4 + 0.0 * gamma
    d3 = d3 + 0.0 * gamma
    d5 = d5 + 0.0 * gamma
    e = elbow / d3[..., None]
    q2 = -xp.arcsin(xp.clip(e[..., 0], -1.0, 1.0))
    q1 = xp.arctan2(e[..., 1], -e[..., 2])
    # The forearm in frame 2 (R_02 = R_x(q1) R_y(q2), columns written out): sIE turns it.
    f = (wrist - elbow) / d5[..., None]
    c1, s1, c2, s2 = xp.cos(q1), xp.sin(q1), xp.cos(q2), xp.sin(q2)
    local_x = c2 * f[..., 0] + s1 * s2 * f[..., 1] - c1 * s2 * f[..., 2]
    local_y = c1 * f[..., 1] + s1 * f[..., 2]
    q3 = xp.where(xp.sin(q4) > _STRAIGHT_ARM_RAD, xp.arctan2(-local_y, local_x), 0.0 * q1)
    return _stack(xp, [q1, q2, q3, q4], -1)


def limit_violation(q: Any, limits_rad: Any) -> Any:
    """Distance (...) [rad] of joint arrays `q` (..., J) outside `limits_rad` (J, 2), summed
    over the joints (0 inside every range); numpy or torch."""
    xp = _xp(q)
    below = xp.clip(limits_rad[..., 0] - q, 0.0, None)
    above = xp.clip(q - limits_rad[..., 1], 0.0, None)
    return (below + above).sum(-1)


def reachable_in_limits(wrist: np.ndarray, upper_arm: Any, forearm: Any,
                        limits_rad: np.ndarray, n_swivel: int = 1440,
                        slack_rad: float = 2e-3, chunk: int = 2048) -> np.ndarray:
    """Reference reachability (numpy): can some posture inside `limits_rad` put the wrist at
    `wrist` (..., 3) [m]?

    True where the shoulder-wrist distance gives an eFE inside its range (eq. 20) and, at some
    swivel angle of a uniform grid of `n_swivel` values over (−π, π], sAA, sFE and sIE are
    inside their ranges widened by `slack_rad` (the slack covers feasible swivel intervals
    narrower than the grid step: 2e-3 rad moves the wrist < 1.5 mm on a 0.76 m arm). wPS does
    not move the wrist and is free. The sweep is dense and plain: it is the reference the
    planner's own search is tested against, not fast.
    """
    wrist = np.asarray(wrist, dtype=float)
    shape = np.broadcast_shapes(wrist.shape[:-1], np.shape(upper_arm), np.shape(forearm))
    p = np.broadcast_to(wrist, shape + (3,)).reshape(-1, 3)
    d3 = np.broadcast_to(np.asarray(upper_arm, float), shape).reshape(-1)
    d5 = np.broadcast_to(np.asarray(forearm, float), shape).reshape(-1)
    lim = np.asarray(limits_rad, dtype=float)
    dist = np.linalg.norm(p, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_inner = (d3**2 + d5**2 - dist**2) / (2 * d3 * d5)
    in_shell = np.isfinite(cos_inner) & (np.abs(cos_inner) <= 1.0 + 1e-12)
    q4 = np.pi - np.arccos(np.clip(cos_inner, -1.0, 1.0))
    elbow_ok = in_shell & (q4 >= lim[3, 0] - slack_rad) & (q4 <= lim[3, 1] + slack_rad)
    gamma = np.linspace(-np.pi, np.pi, n_swivel, endpoint=False) + np.pi / n_swivel
    out = np.zeros(len(p), dtype=bool)
    rows = np.flatnonzero(elbow_ok)
    for start in range(0, len(rows), chunk):
        r = rows[start: start + chunk]
        q = swivel_postures(p[r, None, :], gamma[None, :], d3[r, None], d5[r, None])
        viol = np.max(np.maximum(lim[:3, 0] - q[..., :3], q[..., :3] - lim[:3, 1]), axis=-1)
        out[r] = np.any(viol <= slack_rad, axis=-1)
    return out.reshape(shape)
