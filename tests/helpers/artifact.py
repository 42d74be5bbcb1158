"""Shared pieces of the envelope tests: a stand-in planner behind a test envelope.

The stand-in has the runtime planner's signature and shape (stacked per-subtask networks -> DMP-
like weights and goals -> trajectories on a fixed grid) but is small and analytic, so the
envelope's checks can be driven to each refusal on purpose. No tests live here. (The artifact
tests use a real planner exported by the real stage: `tests.helpers.small_artifact`.)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pipeline.cli import load_all_params
from pipeline.core.tasks import SUBTASK_IDS, SUBTASKS, TASKS
from pipeline.planner import envelope

REPO = Path(__file__).resolve().parents[2]
MECH_DEG = np.rad2deg(load_all_params(REPO / "params.yaml").limits.mechanical_deg.as_array_rad())
VEL_DEG_S = np.array([180, 180, 180, 240, 300], dtype=float)
REST = np.deg2rad([-10.0, -15.0, -5.0, 30.0, 0.0])


class StandInPlanner(nn.Module):
    """q(t) = q0 + (g - q0) h(s) + Phi(s) w + qd0 e(s), with (w, g) from a tiny MLP per subtask.

    s = t / T_i the subtask's normalised time (held at 1 past n_valid); h the minimum-jerk blend,
    Phi bumps s^2 (1 - s)^2 exp(...), e(s) = T_i s (1 - s)^3 the start-velocity term: q(0) = q0,
    qd(0) = qd0, and q, qd, the bumps and e all come to rest at s = 1 (qd = 0 from n_valid - 1
    on). Velocities are analytic.

    forward(index (B,), context (B, 6), arm (B, 2), q_start (B, 5), qd_start (B, 5))
    -> q, qd (B, T, 5), n_valid (B,).
    """

    def __init__(self, n_steps: int = 120, dt: float = 0.01, n_kernels: int = 4,
                 hidden: int = 5, seed: int = 0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        n_sub, n_in, n_out = len(SUBTASK_IDS), envelope.CONTEXT_WIDTH + 2, 5 * (n_kernels + 1)
        f64 = torch.float64
        self.subtask_ids = SUBTASK_IDS
        self.dt_s = dt
        self.rate_hz = 1.0 / dt
        self.n_kernels = n_kernels
        self.register_buffer("W1", torch.randn(n_sub, hidden, n_in, generator=gen, dtype=f64))
        self.register_buffer("b1", torch.randn(n_sub, hidden, generator=gen, dtype=f64) * 0.1)
        self.register_buffer("W2", torch.randn(n_sub, n_out, hidden, generator=gen, dtype=f64))
        self.register_buffer("b2", torch.zeros(n_sub, n_out, dtype=f64))
        # Per-subtask durations: n_valid varies, later samples hold the goal at rest.
        n_valid = torch.tensor([n_steps - 7 * (s % 4) for s in range(n_sub)], dtype=torch.int64)
        self.register_buffer("n_valid_table", n_valid)
        dur = ((n_valid - 1) * dt).to(f64)[:, None]  # T_i (S, 1) [s]
        t = torch.arange(n_steps, dtype=f64)[None, :]
        s = (t * dt / dur).clamp(max=1.0)  # (S, T)
        h = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum-jerk blend start -> goal
        dh = (30 * s**2 - 60 * s**3 + 30 * s**4) / dur
        centres = torch.linspace(0.1, 0.9, n_kernels, dtype=f64)
        g = torch.exp(-((s[..., None] - centres) ** 2) / 0.02)
        dg = -2 * (s[..., None] - centres) / 0.02 * g
        env_s = (s * s * (1 - s) ** 2)[..., None]
        denv = (2 * s * (1 - s) ** 2 - 2 * s * s * (1 - s))[..., None]
        self.register_buffer("h", h)
        self.register_buffer("dh", dh)
        self.register_buffer("phi", g * env_s)
        self.register_buffer("dphi", (dg * env_s + g * denv) / dur[..., None])
        self.register_buffer("e", dur * s * (1 - s) ** 3)
        self.register_buffer("de", (1 - s) ** 3 - 3 * s * (1 - s) ** 2)
        self.register_buffer("centre", torch.as_tensor(REST, dtype=f64))

    def forward(self, index: torch.Tensor, context: torch.Tensor, arm: torch.Tensor,
                q_start: torch.Tensor, qd_start: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        qd_start = torch.zeros_like(q_start) if qd_start is None else qd_start
        x = torch.cat([context, (arm - 0.34) * 10], -1)
        hid = torch.tanh(torch.einsum("bhi,bi->bh", self.W1[index], x) + self.b1[index])
        y = torch.einsum("boh,bh->bo", self.W2[index], hid) + self.b2[index]
        w = 0.02 * y[:, : 5 * self.n_kernels].reshape(-1, 5, self.n_kernels)
        goal = self.centre + 0.15 * torch.tanh(y[:, 5 * self.n_kernels:])
        h, dh = self.h[index][..., None], self.dh[index][..., None]
        e, de = self.e[index][..., None], self.de[index][..., None]
        q = q_start[:, None, :] + (goal - q_start)[:, None, :] * h + qd_start[:, None, :] * e
        q = q + torch.einsum("btk,bjk->btj", self.phi[index], w)
        qd = ((goal - q_start)[:, None, :] * dh + qd_start[:, None, :] * de
              + torch.einsum("btk,bjk->btj", self.dphi[index], w))
        return q, qd, self.n_valid_table[index]


def training_contexts(seed: int = 1) -> list[np.ndarray]:
    """Synthetic training positions per subtask: objects on a table plane z = -0.25 m."""
    rng = np.random.default_rng(seed)
    out = []
    for sid in SUBTASK_IDS:
        n_obj = len(TASKS[SUBTASKS[sid].task].objects)
        xy = rng.uniform([0.25, -0.25], [0.45, 0.05], (30, n_obj, 2))
        pts = np.concatenate([xy, np.full((30, n_obj, 1), -0.25)], -1)
        out.append(pts.reshape(30, 3 * n_obj))
    return out


def training_starts(seed: int = 2) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [REST + rng.normal(0, 0.02, (20, 5)) for _ in SUBTASK_IDS]


ACC_RAD_S2 = np.full(5, 100.0)
SEA_NM = np.array([60.0, 60.0, 30.0, 30.0, np.inf])


def make_envelope(**overrides) -> envelope.Envelope:
    kw = dict(workspace_margin_m=0.03, max_start_deviation_rad=0.2, tolerance=1e-9,
              acceleration_rad_s2=ACC_RAD_S2, torque_nm=SEA_NM, end_speed_rad_s=0.01,
              start_tolerance=1e-9, body_mass_kg=75.0)
    kw.update(overrides)
    return envelope.build_envelope(
        training_contexts(), training_starts(), np.array([[0.30, 0.38], [0.30, 0.38]]),
        np.deg2rad(MECH_DEG), np.deg2rad(VEL_DEG_S), **kw)


def safe_planner(planner: nn.Module | None = None, env: envelope.Envelope | None = None
                 ) -> envelope.SafePlanner:
    """The stand-in (or `planner`) behind the test envelope (or `env`), on the stand-in's grid."""
    planner = StandInPlanner() if planner is None else planner
    return envelope.SafePlanner(planner, make_envelope() if env is None else env,
                                planner.dt_s).eval()


def good_inputs(batch: int = 11, seed: int = 3) -> tuple[torch.Tensor, ...]:
    """Requests every check accepts: training-like contexts, GCA arms, starts near REST at
    rest (qd_start = 0)."""
    rng = np.random.default_rng(seed)
    ctxs = training_contexts()
    index = np.arange(batch) % len(SUBTASK_IDS)
    ctx = np.zeros((batch, envelope.CONTEXT_WIDTH))
    for b, s in enumerate(index):
        row = ctxs[s][rng.integers(len(ctxs[s]))]
        ctx[b, : len(row)] = row
    arm = rng.uniform(0.305, 0.375, (batch, 2))
    q0 = REST + rng.normal(0, 0.01, (batch, 5))
    return tuple(torch.tensor(a) for a in (index, ctx, arm, q0, np.zeros((batch, 5))))


def refusal_cases() -> dict[str, tuple[torch.Tensor, ...]]:
    """One batch-1 request per status reason, every other check passing."""
    base = [t[:1].clone() for t in good_inputs(1)]  # subtask 1-1, context width 3
    env = make_envelope()
    cases: dict[str, tuple[torch.Tensor, ...]] = {}

    def case(name: str, **edit: torch.Tensor) -> None:
        row = dict(zip(("index", "ctx", "arm", "q0", "qd0"), [t.clone() for t in base],
                       strict=True))
        row.update(edit)
        cases[name] = (row["index"], row["ctx"], row["arm"], row["q0"], row["qd0"])

    ctx_nan = base[1].clone()
    ctx_nan[0, 1] = math.nan
    case("non_finite_input", ctx=ctx_nan)
    q0_inf = base[3].clone()
    q0_inf[0, 2] = math.inf
    case("non_finite_input_q0", q0=q0_inf)
    qd0_nan = base[4].clone()
    qd0_nan[0, 1] = math.nan
    case("non_finite_input_qd0", qd0=qd0_nan)
    case("unknown_subtask", index=torch.tensor([len(SUBTASK_IDS)]))
    case("unknown_subtask_negative", index=torch.tensor([-1]))
    far = base[1].clone()
    far[0, 0] = env.context_high[0, 0] + 0.01
    case("object_outside_workspace", ctx=far)
    # Inside the box but outside the hull: the box corner the sampled (x, y) never reach.
    lo, hi = env.context_low[0, :2] + 0.005, env.context_high[0, :2] - 0.005
    corners = np.array([[x, y, -0.25, 0, 0, 0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    outside = (corners @ env.facet_normals[0].T + env.facet_offsets[0]).max(1)
    corner = torch.tensor(corners[int(np.argmax(outside))]).reshape(1, 6)
    case("object_outside_hull_inside_box", ctx=corner)
    padded = base[1].clone()
    padded[0, 4] = 0.1
    case("context_padding_not_zero", ctx=padded)
    case("arm_length_out_of_range", arm=torch.tensor([[0.40, 0.33]], dtype=torch.float64))
    start = base[3].clone()
    start[0, 3] = env.start_high[0, 3] + 0.05
    case("start_far_from_trajectory_start", q0=start)
    # Inside the start box but above the 0 deg mechanical top of sAA.
    above = base[3].clone()
    above[0, 0] = env.start_high[0, 0] - 0.01  # sAA: REST -10 deg + 0.2 rad slack > 0 deg
    case("position_out_of_range", q0=above)
    fast = base[4].clone()
    fast[0, 4] = np.deg2rad(VEL_DEG_S[4]) + 0.1  # wPS starts faster than its limit
    case("velocity_over_limit_at_start", qd0=fast)
    return cases


# The reason each `refusal_cases` case must give (the case name where it is the reason itself).
REFUSAL_REASON = {"non_finite_input_q0": "non_finite_input",
                  "non_finite_input_qd0": "non_finite_input",
                  "unknown_subtask_negative": "unknown_subtask",
                  "object_outside_hull_inside_box": "object_outside_workspace",
                  "velocity_over_limit_at_start": "velocity_over_limit"}


def velocity_case(planner: StandInPlanner) -> tuple[envelope.Envelope, tuple[torch.Tensor, ...]]:
    """An envelope whose velocity limit lies between the speeds of two accepted requests."""
    inputs = good_inputs(2, seed=5)
    with torch.no_grad():
        _, qd, _ = planner(*inputs)
    peak = qd.abs().amax(1)  # (2, 5)
    joint = int(torch.argmax((peak[0] - peak[1]).abs()))
    fast = int(torch.argmax(peak[:, joint]))
    limit = np.deg2rad(VEL_DEG_S).copy()
    limit[joint] = float(peak[:, joint].mean())
    env = envelope.build_envelope(
        training_contexts(), training_starts(), np.array([[0.30, 0.38], [0.30, 0.38]]),
        np.deg2rad(MECH_DEG), limit, 0.03, 0.2, tolerance=1e-9, acceleration_rad_s2=ACC_RAD_S2,
        torque_nm=SEA_NM, end_speed_rad_s=0.01, start_tolerance=1e-9, body_mass_kg=75.0)
    row = tuple(t[fast:fast + 1].clone() for t in inputs)
    return env, row


def dump_json(path: Path, value: object) -> None:
    path.write_text(json.dumps(value, indent=2))
