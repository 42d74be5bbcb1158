"""The safety envelope inside the frozen planner: what it accepts and how it refuses.

An exported graph cannot raise on data, so the envelope returns a status word beside the
trajectory: 0 when the plan may be used, else the `STATUS` bits of every failed check plus a
detail naming the joint and sample of the earliest failing sample (`decode_status`). On a
non-zero status the trajectory rows are NaN and ``n_valid`` is 0, so a caller that ignores
the status cannot move an arm with it; `pipeline.planner.artifact.FrozenPlanner.plan` (Python) and
``controller/`` (C++) turn it into an error naming the reasons, the joint and the sample.

What an accepted plan satisfies (every sample j < n_valid, every joint; `Envelope` holds the
thresholds, `params.yaml: limits` and ``export``):

- inside the mechanical ranges, |qd| within the velocity limits, |qdd| within the acceleration
  limits (qdd by central differences of qd on the controller grid, one-sided at the ends);
- q[0] = q_start and qd[0] = qd_start (to `start_tolerance`);
- at rest at the end: |qd[n_valid − 1]| <= `end_speed` and qd = 0 on every sample past n_valid
  (the positions there hold q[n_valid − 1]);
- SEA torque within the peaks: |tau| <= `torque_max` with tau the inverse dynamics of the worn
  arm (`pipeline.core.dynamics.inverse_dynamics_torch`: de Leva human segments for the request's
  arm lengths and `body_mass_kg`, plus the exoskeleton links of `pipeline.core.dynamics
  .DEFAULT_EXO`) along (q, qd, qdd), gravity included;
- reachable: where the planner flags its rows (`Planner.plan_with_status`), a row whose target
  no posture inside the mechanical ranges reaches is refused as 'unreachable'.

Status word (int64)
-------------------
bits 0-15: the `STATUS` reasons (OR-ed); bits 16-19: the joint (0-4, `JOINTS` order) of the
detail, 15 = none; bits 20-51: the detail's sample index + 1 (0 = none). The detail is the
earliest sample (then the lowest joint) at which a per-sample check fails (position, velocity,
acceleration, torque, start, rest); if only the start box fails, its first joint outside the box
at sample 0. ``status & 0xFFFF`` are the reasons; ``status != 0`` means refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from pipeline.core.dynamics import inverse_dynamics_torch, link_components_torch
from pipeline.core.kinematics import JOINTS
from pipeline.planner.outputs import PlanOutputs
from pipeline.planner.runtime import CONTEXT_SIZE

CONTEXT_WIDTH = CONTEXT_SIZE  # planner context (B, 6): one task's object positions, zero-padded

# Status bits: distinct per reason, OR-ed when several checks fail on one row.
STATUS: dict[int, tuple[str, str]] = {
    1: ("non_finite_input",
        "an input (context, arm lengths, start joints or start velocities) holds NaN or inf"),
    2: ("unknown_subtask", "the subtask index is not one the planner was trained for"),
    4: ("object_outside_workspace", "an object lies outside the trained workspace (+ margin)"),
    8: ("context_padding_not_zero", "context entries beyond the subtask's objects are not 0"),
    16: ("arm_length_out_of_range", "upper arm or forearm length outside the trained range"),
    32: ("start_far_from_trajectory_start",
         "start joints farther than max_start_deviation_rad from the trained states"),
    64: ("position_out_of_range", "a planned sample leaves the mechanical joint ranges"),
    128: ("velocity_over_limit", "a planned sample exceeds the joint velocity limits"),
    256: ("start_mismatch", "the plan does not start at q_start with velocity qd_start"),
    512: ("not_at_rest_at_end",
          "the last planned sample moves faster than end_speed, or a sample past n_valid moves"),
    1024: ("acceleration_over_limit", "a planned sample exceeds the joint acceleration limits"),
    2048: ("torque_over_limit",
           "the inverse-dynamics torque of a planned sample exceeds the SEA peak torque"),
    4096: ("unreachable",
           "no posture inside the mechanical ranges puts the patient's wrist on the target"),
}
STATUS_BIT = {name: bit for bit, (name, _) in STATUS.items()}
REASON_MASK = 0xFFFF
JOINT_SHIFT, JOINT_MASK, NO_JOINT = 16, 0xF, 15
SAMPLE_SHIFT = 20
# Once the inputs themselves are unusable the downstream checks say nothing: report only these.
_INPUT_BITS = STATUS_BIT["non_finite_input"] | STATUS_BIT["unknown_subtask"]


class StatusDetail(NamedTuple):
    """A decoded status word: reason names, and the joint/sample of the earliest failure."""

    reasons: list[str]
    joint: str | None
    sample: int | None


def status_reasons(code: int) -> list[str]:
    """Names of the `STATUS` bits set in `code` (empty for 0); the detail bits are ignored."""
    code = int(code) & REASON_MASK
    names = [name for bit, (name, _) in STATUS.items() if code & bit]
    unknown = code & ~sum(STATUS)
    if unknown:
        names.append(f"unknown_status_bits_{unknown:#x}")
    return names


def decode_status(code: int) -> StatusDetail:
    """Reasons, joint name (or None) and sample index (or None) of a status word."""
    code = int(code)
    joint = (code >> JOINT_SHIFT) & JOINT_MASK
    sample = code >> SAMPLE_SHIFT
    return StatusDetail(status_reasons(code),
                        JOINTS[joint] if joint < len(JOINTS) else None,
                        sample - 1 if sample > 0 else None)


def describe_status(code: int) -> str:
    """One line: ``reason, reason (joint sFE, sample 412)``."""
    d = decode_status(code)
    where = []
    if d.joint is not None:
        where.append(f"joint {d.joint}")
    if d.sample is not None:
        where.append(f"sample {d.sample}")
    return ", ".join(d.reasons) + (f" ({', '.join(where)})" if where else "")


# --------------------------------------------------------------------------------------------
# The envelope
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Envelope:
    """What the frozen planner accepts, computed at export time from the training data.

    Shapes: S subtasks, F hull facets (padded), W = `CONTEXT_WIDTH`.

    Attributes
    ----------
    context_low, context_high : (S, W) [m]
        Axis-aligned box of the training contexts, widened by the workspace margin.
    context_used : (S, W) bool
        Which context entries a subtask reads; the others must be exactly 0 (padding).
    facet_normals : (S, F, W), facet_offsets : (S, F)
        Convex-hull half-spaces ``n . c + o <= 0`` per object (unit normals, offsets already
        shifted by the margin); padding facets are ``0 . c - 1 <= 0``.
    arm_low, arm_high : (2,) [m]
        Upper arm and forearm length range.
    start_low, start_high : (S, 5) [rad]
        Box of the training start joints per subtask, widened by max_start_deviation_rad.
    q_low, q_high : (5,) [rad]
        Mechanical joint ranges.
    qd_max : (5,) [rad/s]
        Velocity limits.
    qdd_max : (5,) [rad/s^2]
        Acceleration limits.
    torque_max : (5,) [Nm]
        SEA peak torques (inf: unchecked joint).
    end_speed : float [rad/s]
        Largest joint speed of the last planned sample ("at rest").
    start_tolerance : float [rad, rad/s]
        How far q[0], qd[0] may be from q_start, qd_start.
    body_mass_kg : float
        Body mass of the inverse dynamics' human segments.
    tolerance : float
        Slack on the output limit checks (float rounding only).
    """

    context_low: np.ndarray
    context_high: np.ndarray
    context_used: np.ndarray
    facet_normals: np.ndarray
    facet_offsets: np.ndarray
    arm_low: np.ndarray
    arm_high: np.ndarray
    start_low: np.ndarray
    start_high: np.ndarray
    q_low: np.ndarray
    q_high: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray
    torque_max: np.ndarray
    # No defaults: each comes from params (limits, executability) through `build_envelope`.
    end_speed: float
    start_tolerance: float
    body_mass_kg: float
    tolerance: float

    @property
    def n_subtasks(self) -> int:
        return self.context_low.shape[0]

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form for the manifest (lists, radians and metres)."""
        out: dict[str, Any] = {}
        for name, value in self.__dict__.items():
            value = value.tolist() if isinstance(value, np.ndarray) else value
            out[name] = _json_inf(value)
        return out


def _json_inf(value: Any) -> Any:
    """inf as the string "inf" (JSON has no infinity)."""
    if isinstance(value, list):
        return [_json_inf(v) for v in value]
    if isinstance(value, float) and np.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def object_halfspaces(points: np.ndarray, margin: float, eps: float = 1e-6) -> np.ndarray:
    """Half-spaces (K, D + 1) ``[n, o]`` with ``n . p + o <= 0`` around `points` (N, D) + margin.

    The convex hull is taken over the dimensions the points actually span (objects on a table
    share z: their hull is 2-D, the box handles the flat dimension); with fewer than D' + 1
    points in general position there is no hull and only the box applies (K = 0).
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, dtype=float)
    n_dims = points.shape[1]
    spread = np.ptp(points, axis=0) > eps
    dims = np.flatnonzero(spread)
    if dims.size < 2 or len(points) < dims.size + 1:
        return np.zeros((0, n_dims + 1))
    try:
        hull = ConvexHull(points[:, dims])
    except QhullError:
        return np.zeros((0, n_dims + 1))
    eq = np.unique(np.round(hull.equations, 12), axis=0)  # coplanar simplices repeat facets
    out = np.zeros((len(eq), n_dims + 1))
    out[:, dims] = eq[:, :-1]
    out[:, -1] = eq[:, -1] - margin  # unit normals: the facet moves outwards by `margin`
    return out


def workspace_envelope(
    contexts: Sequence[np.ndarray], margin: float, width: int = CONTEXT_WIDTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Box, used-mask and hull facets of the training contexts, one entry per subtask.

    Parameters
    ----------
    contexts : sequence of S arrays (N_s, C_s) [m]
        Training contexts of each subtask (C_s = 3 per object, C_s <= width), NaN-free.
    margin : float [m]
        How far outside the training positions an object may be.

    Returns
    -------
    low, high : (S, width); used : (S, width) bool; normals : (S, F, width); offsets : (S, F)
    """
    n_sub = len(contexts)
    low = np.zeros((n_sub, width))
    high = np.zeros((n_sub, width))
    used = np.zeros((n_sub, width), dtype=bool)
    facets: list[np.ndarray] = []
    for s, ctx in enumerate(contexts):
        ctx = np.asarray(ctx, dtype=float)
        if ctx.ndim != 2 or ctx.shape[1] > width or ctx.shape[1] % 3 or len(ctx) == 0:
            raise ValueError(f"subtask {s}: training contexts must be (N>0, 3k<= {width}), "
                             f"got {ctx.shape}")
        if not np.all(np.isfinite(ctx)):
            raise ValueError(f"subtask {s}: training contexts hold NaN/inf")
        c = ctx.shape[1]
        used[s, :c] = True
        low[s, :c] = ctx.min(0) - margin
        high[s, :c] = ctx.max(0) + margin
        rows = []
        for k in range(0, c, 3):
            hs = object_halfspaces(ctx[:, k:k + 3], margin)
            full = np.zeros((len(hs), width + 1))
            full[:, k:k + 3] = hs[:, :3]
            full[:, -1] = hs[:, -1]
            rows.append(full)
        facets.append(np.concatenate(rows) if rows else np.zeros((0, width + 1)))
    n_facets = max(1, max(len(f) for f in facets))
    normals = np.zeros((n_sub, n_facets, width))
    offsets = np.full((n_sub, n_facets), -1.0)  # padding facet: 0 . c - 1 <= 0 always holds
    for s, f in enumerate(facets):
        normals[s, : len(f)] = f[:, :-1]
        offsets[s, : len(f)] = f[:, -1]
    return low, high, used, normals, offsets


def build_envelope(
    contexts: Sequence[np.ndarray],
    start_joints: Sequence[np.ndarray],
    arm_range: np.ndarray,
    mechanical_rad: np.ndarray,
    velocity_rad_s: np.ndarray,
    workspace_margin_m: float,
    max_start_deviation_rad: float,
    *,
    tolerance: float,
    acceleration_rad_s2: np.ndarray | None,
    torque_nm: np.ndarray | None,
    end_speed_rad_s: float,
    start_tolerance: float,
    body_mass_kg: float,
) -> Envelope:
    """The envelope from the training data and the limits.

    Parameters
    ----------
    contexts : S arrays (N_s, C_s) [m]
        Training contexts per subtask, in the planner's subtask order.
    start_joints : S arrays (M_s, 5) [rad]
        Joint states a request of each subtask may start from: the demonstrated starts and the
        states along the trained plans (a replan starts mid-motion).
    arm_range : (2, 2) [m]
        Rows upper arm, forearm; columns min, max.
    mechanical_rad : (5, 2) [rad]; velocity_rad_s : (5,) [rad/s]
    acceleration_rad_s2 : (5,) [rad/s^2], None = unlimited
    torque_nm : (5,) [Nm] SEA peaks, None = unchecked (inf entries: that joint unchecked)
    end_speed_rad_s : the "at rest" speed of the last sample
    start_tolerance : |q[0] − q_start|, |qd[0] − qd_start| allowed (rounding)
    body_mass_kg : body mass of the torque check's human segments
    """
    if len(start_joints) != len(contexts):
        raise ValueError(f"{len(contexts)} subtasks of contexts but {len(start_joints)} of starts")
    low, high, used, normals, offsets = workspace_envelope(contexts, workspace_margin_m)
    start_low = np.zeros((len(contexts), len(JOINTS)))
    start_high = np.zeros_like(start_low)
    for s, q0 in enumerate(start_joints):
        q0 = np.asarray(q0, dtype=float).reshape(-1, len(JOINTS))
        if len(q0) == 0 or not np.all(np.isfinite(q0)):
            raise ValueError(f"subtask {s}: no finite demonstrated start joints")
        start_low[s] = q0.min(0) - max_start_deviation_rad
        start_high[s] = q0.max(0) + max_start_deviation_rad
    arm_range = np.asarray(arm_range, dtype=float)
    mech = np.asarray(mechanical_rad, dtype=float)
    return Envelope(
        context_low=low, context_high=high, context_used=used,
        facet_normals=normals, facet_offsets=offsets,
        arm_low=arm_range[:, 0].copy(), arm_high=arm_range[:, 1].copy(),
        start_low=start_low, start_high=start_high,
        q_low=mech[:, 0].copy(), q_high=mech[:, 1].copy(),
        qd_max=np.asarray(velocity_rad_s, dtype=float).copy(),
        qdd_max=(np.full(len(JOINTS), np.inf) if acceleration_rad_s2 is None
                 else np.asarray(acceleration_rad_s2, dtype=float).copy()),
        torque_max=(np.full(len(JOINTS), np.inf) if torque_nm is None
                    else np.asarray(torque_nm, dtype=float).copy()),
        end_speed=float(end_speed_rad_s), start_tolerance=float(start_tolerance),
        body_mass_kg=float(body_mass_kg), tolerance=float(tolerance),
    )


def central_acceleration(qd: torch.Tensor, dt: float) -> torch.Tensor:
    """qdd [rad/s^2] of velocities qd (..., T) sampled every `dt` along the last axis: central
    differences inside, one-sided at both ends (T >= 2)."""
    first = (qd[..., 1:2] - qd[..., 0:1]) / dt
    inner = (qd[..., 2:] - qd[..., :-2]) / (2.0 * dt)
    last = (qd[..., -1:] - qd[..., -2:-1]) / dt
    return torch.cat([first, inner, last], -1)


class SafePlanner(nn.Module):
    """The planner behind its safety envelope; exported as one graph.

    forward(subtask_index (B,) int64, context (B, 6) float64, arm_lengths (B, 2) float64,
    q_start (B, 5) float64, qd_start (B, 5) float64) -> `PlanOutputs`: q (B, T, 5) [rad], qd
    (B, T, 5) [rad/s], n_valid (B,) int64, status (B,) int64 (see the module docstring). Rows with
    status != 0 have q = qd = NaN and n_valid = 0. q and qd are row-major (contiguous).

    The wrapped planner only ever sees sanitised inputs (a clamped index, finite numbers), so an
    out-of-range request cannot index outside its tables, in Python or in the AOTI kernels.
    The checks run joint-major, (5, B, T), so each joint's samples are contiguous. A planner
    with `plan_with_status` (the runtime planner) also flags rows it cannot reach: those are
    refused as 'unreachable'.
    """

    def __init__(self, planner: nn.Module, envelope: Envelope, dt_s: float,
                 body: Any = None) -> None:
        super().__init__()
        from pipeline.core.dynamics import DE_LEVA_MALE, DEFAULT_EXO, device_model_arrays

        # The torque check's inertias: the device model's (`executability.body_from_params`);
        # None = the library's assumed exoskeleton and de Leva's table.
        self.exo = DEFAULT_EXO if body is None else body.exo
        self.arm = DE_LEVA_MALE if body is None else body.arm
        self.device_arrays = device_model_arrays(self.exo, self.arm,
                                                 body_mass_kg=envelope.body_mass_kg)
        self.planner = planner
        self.flags_reach = callable(getattr(planner, "plan_with_status", None))
        self.n_subtasks = envelope.n_subtasks
        self.tolerance = envelope.tolerance
        self.end_speed = envelope.end_speed
        self.start_tolerance = envelope.start_tolerance
        self.body_mass_kg = envelope.body_mass_kg
        self.dt_s = float(dt_s)
        f64 = torch.float64
        for name in ("context_low", "context_high", "facet_normals", "facet_offsets", "arm_low",
                     "arm_high", "start_low", "start_high"):
            self.register_buffer(name, torch.as_tensor(getattr(envelope, name), dtype=f64).clone())
        tol = envelope.tolerance
        # Per-joint limits as (5, 1, 1) columns of the joint-major checks, slack included.
        for name, value in (("q_low", envelope.q_low - tol), ("q_high", envelope.q_high + tol),
                            ("qd_max", envelope.qd_max + tol), ("qdd_max", envelope.qdd_max + tol),
                            ("torque_max", envelope.torque_max + tol)):
            self.register_buffer(name, torch.as_tensor(value, dtype=f64).reshape(-1, 1, 1).clone())
        self.register_buffer("context_pad", torch.as_tensor(~envelope.context_used).clone())

    def forward(
        self,
        subtask_index: torch.Tensor,
        context: torch.Tensor,
        arm_lengths: torch.Tensor,
        q_start: torch.Tensor,
        qd_start: torch.Tensor,
    ) -> PlanOutputs[torch.Tensor]:
        finite_ctx = torch.isfinite(context)
        finite_arm = torch.isfinite(arm_lengths)
        finite_q0 = torch.isfinite(q_start)
        finite_qd0 = torch.isfinite(qd_start)
        finite = (finite_ctx.all(-1) & finite_arm.all(-1) & finite_q0.all(-1)
                  & finite_qd0.all(-1))
        known = (subtask_index >= 0) & (subtask_index < self.n_subtasks)
        index = subtask_index.clamp(0, self.n_subtasks - 1)
        context = torch.where(finite_ctx, context, 0.0)
        arm_lengths = torch.where(finite_arm, arm_lengths, self.arm_low)
        q_start = torch.where(finite_q0, q_start, 0.0)
        qd_start = torch.where(finite_qd0, qd_start, 0.0)

        pad = self.context_pad[index]
        padding_ok = (torch.where(pad, context, 0.0) == 0.0).all(-1)
        in_box = (pad | ((context >= self.context_low[index])
                         & (context <= self.context_high[index]))).all(-1)
        facet = torch.einsum("bfw,bw->bf", self.facet_normals[index], context)
        in_hull = (facet + self.facet_offsets[index] <= self.tolerance).all(-1)
        arm_ok = ((arm_lengths >= self.arm_low) & (arm_lengths <= self.arm_high)).all(-1)
        start_in = (q_start >= self.start_low[index]) & (q_start <= self.start_high[index])
        start_ok = start_in.all(-1)

        if self.flags_reach:
            q_out, qd_out, n_valid, reachable = self.planner.plan_with_status(
                index, context, arm_lengths, q_start, qd_start)
        else:
            q_out, qd_out, n_valid = self.planner(index, context, arm_lengths, q_start, qd_start)
            reachable = torch.ones_like(known)
        q, qd = q_out.permute(2, 0, 1), qd_out.permute(2, 0, 1)  # (5, B, T) joint-major
        n_j, n_t = q.shape[0], q.shape[2]
        steps = torch.arange(n_t, device=q.device)[None, None, :]  # (1, 1, T)
        nv = n_valid[None, :, None]
        planned = steps < nv  # the plan's own samples
        qdd = central_acceleration(qd, self.dt_s)
        params = link_components_torch(arm_lengths[:, 0:1], arm_lengths[:, 1:2],
                                       self.body_mass_kg, exo=self.exo, arm=self.arm)
        tau = inverse_dynamics_torch(q, qd, qdd, params, joint_axis=0)  # (5, B, T)

        # Per-sample failures (5, B, T), written as "not inside" so that NaN fails every check.
        bad_pos = ~((q >= self.q_low) & (q <= self.q_high)) & planned
        bad_vel = ~(qd.abs() <= self.qd_max) & planned
        bad_acc = ~(qdd.abs() <= self.qdd_max) & planned
        bad_tau = ~(tau.abs() <= self.torque_max) & planned
        start_err = torch.maximum((q - q_start.T[..., None]).abs(),
                                  (qd - qd_start.T[..., None]).abs())
        bad_start = (steps == 0) & ~(start_err <= self.start_tolerance)
        moving = ~(qd.abs() <= self.end_speed)
        bad_rest = ((steps == nv - 1) & moving) | (~planned & ~(qd == 0.0))

        def bit(fail: torch.Tensor, name: str) -> torch.Tensor:
            return torch.where(fail, STATUS_BIT[name], 0)

        # One int32 code per sample (the OR of its failed checks), read by every reduction below
        # (so the compiled graph computes the checks, the dynamics included, once).
        sample_bits = ("position_out_of_range", "velocity_over_limit", "start_mismatch",
                       "not_at_rest_at_end", "acceleration_over_limit", "torque_over_limit")
        code = (bit(bad_pos, sample_bits[0]) | bit(bad_vel, sample_bits[1])
                | bit(bad_start, sample_bits[2]) | bit(bad_rest, sample_bits[3])
                | bit(bad_acc, sample_bits[4]) | bit(bad_tau, sample_bits[5])).to(torch.int32)
        from_samples = sum((code & STATUS_BIT[n]).amax(2).amax(0) for n in sample_bits)
        inputs = bit(~finite, "non_finite_input") | bit(~known, "unknown_subtask")
        checks = (bit(~(in_box & in_hull), "object_outside_workspace")
                  | bit(~padding_ok, "context_padding_not_zero")
                  | bit(~arm_ok, "arm_length_out_of_range")
                  | bit(~start_ok, "start_far_from_trajectory_start")
                  | bit(~reachable, "unreachable")
                  | from_samples.to(torch.int64))
        # Detail: the earliest failing sample (time-major, then joint), else the start box.
        joints = torch.arange(n_j, device=q.device)[:, None, None]
        order = torch.where(code != 0, steps * n_j + joints, n_t * n_j)  # (5, B, T)
        where = order.amin(2).amin(0)  # (B,)
        any_sample = where < n_t * n_j
        box_joint = torch.argmax((~start_in).to(torch.int32), -1)
        joint = torch.where(any_sample, where % n_j, torch.where(start_ok, NO_JOINT, box_joint))
        sample = torch.where(any_sample, where // n_j + 1, torch.where(start_ok, 0, 1))
        detail = (joint << JOINT_SHIFT) | (sample << SAMPLE_SHIFT)
        reasons = torch.where(inputs != 0, inputs, checks)
        no_detail = NO_JOINT << JOINT_SHIFT  # input refusals name no joint and no sample
        status = torch.where(reasons == 0, 0,
                             reasons | torch.where(inputs != 0, no_detail, detail))
        status = status.to(torch.int64)
        ok = status == 0
        q_out = torch.where(ok[:, None, None], q_out, float("nan")).contiguous()
        qd_out = torch.where(ok[:, None, None], qd_out, float("nan")).contiguous()
        n_valid = torch.where(ok, n_valid, 0).to(torch.int64)
        return PlanOutputs(q=q_out, qd=qd_out, n_valid=n_valid, status=status)


def rest_postures(rest_q: np.ndarray, arms: np.ndarray) -> np.ndarray:
    """Start joints (A, 5) of every task for arms (A, 2): the rest posture (5,) [rad] of
    `pipeline.planner.rest.rest_posture`, the same for every arm, as `evaluate` starts its
    chains."""
    return np.tile(np.asarray(rest_q, dtype=float), (len(np.asarray(arms)), 1))

