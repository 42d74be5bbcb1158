"""Batched two-layer networks (paper Figure 4) and their Levenberg–Marquardt trainer (eqs 13–18).

One network per (subtask, joint): M sigmoid hidden neurons, N + 1 linear outputs (the goal angle
Q and the N DMP weights), inputs = the subtask's context (object positions), normalised. All the
networks of a training run live in one batch: every tensor carries a leading network axis K and
the maths is written per network with ``einsum`` over that axis (float64 throughout).

Padding
-------
Networks with fewer inputs, samples or outputs than the batch's widest share its tensors:
``in_mask`` (K, I) zeroes unused inputs (and their first-layer weights), ``sample_mask`` (K, S)
drops padded samples from every sum, ``out_weight`` (K, O) weights each output's squared residual
(0 for padded outputs). A padded entry never changes a real network's numbers.

Levenberg–Marquardt
-------------------
Residuals ε = sqrt(c_o) m_s (f(x_s) − y_s) per sample s and output o; cost F = ½ Σ ε².
The damped normal equations (eqs 17–18) are solved as N δ = −Jᵀε with N = μI + JᵀJ: the plain
identity damping of eq. 18 (no Marquardt diag(JᵀJ) scaling), μ₀ = τ · max diag(JᵀJ) and Nielsen's
update (Lourakis 2005, levmar): after an accepted step μ ← μ · max(1/3, 1 − (2ρ − 1)³), after a
rejected one μ ← μν, ν ← 2ν, where ρ is the gain ratio. JᵀJ and Jᵀε are formed analytically
without building J: the output layer is linear, so its block of JᵀJ is block-diagonal over the
outputs (c_o · ÃᵀÃ, Ã = [hidden activations, 1]); the normal equations are solved through the
Schur complement on the hidden-layer block (M(I + 1) unknowns; ~70 for M = 10, I = 6), one
batched Cholesky per network. `dense_lm_step` solves the same step with ``torch.func.jacrev``
Jacobians, for the tests.

Memory and work do not grow with copies of the data: each part's problem is compacted to its
own samples (`Problem.compact`), the restarts read their network's row of one copy, and every
sum over samples (JᵀJ, Jᵀε, the MSE) runs in blocks of `SAMPLE_BLOCK` samples (params
``train.lm.sample_block``), so the (K, block, M(I + 1)) intermediates are the same size at any
dataset size (issue 18).

Stopping per network (Lourakis): ‖Jᵀε‖∞ < ε₁, ‖δ‖ < ε₂ ‖p‖, N_MAX iterations, or no better
validation loss in `patience` accepted steps (early stopping); the parameters with the best
validation loss are returned. Seeded restarts run side by side in the same batch.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch

from pipeline.train.errors import NNError

DTYPE = torch.float64
# Inputs whose training spread is below this [m] (e.g. the table height, constant up to tracker
# noise) are centred but not scaled up, so the networks cannot learn from the noise.
MIN_INPUT_STD = 0.005
_MIN_OUTPUT_STD = 1e-9
# Samples per block of the normal-equation sums (params train.lm.sample_block): bounds the
# (K, block, M(I+1)) intermediates whatever the dataset size.
SAMPLE_BLOCK = 64


class Nets(NamedTuple):
    """A batch of K two-layer networks.

    W1 (K, M, I), b1 (K, M): sigmoid hidden layer; W2 (K, O, M), b2 (K, O): linear outputs.
    """

    W1: torch.Tensor
    b1: torch.Tensor
    W2: torch.Tensor
    b2: torch.Tensor

    @property
    def n_params(self) -> int:
        return sum(int(t[0].numel()) for t in self)


@dataclass(frozen=True)
class Problem:
    """Normalised training data for K networks.

    x : (K, S, I) inputs, y : (K, S, O) targets, sample_mask : (K, S) 1/0,
    out_weight : (K, O) ≥ 0 per-output weight (0 for padded outputs), in_mask : (K, I) 1/0.
    """

    x: torch.Tensor
    y: torch.Tensor
    sample_mask: torch.Tensor
    out_weight: torch.Tensor
    in_mask: torch.Tensor

    def __post_init__(self) -> None:
        k, s, i = self.x.shape
        if self.y.shape[:2] != (k, s):
            raise NNError(f"y has shape {tuple(self.y.shape)}, x has {tuple(self.x.shape)}")
        o = self.y.shape[2]
        if self.sample_mask.shape != (k, s):
            raise NNError(f"sample_mask must be {(k, s)}, got {tuple(self.sample_mask.shape)}")
        if self.out_weight.shape != (k, o):
            raise NNError(f"out_weight must be {(k, o)}, got {tuple(self.out_weight.shape)}")
        if self.in_mask.shape != (k, i):
            raise NNError(f"in_mask must be {(k, i)}, got {tuple(self.in_mask.shape)}")
        for name in ("x", "y"):
            t = getattr(self, name)
            if not torch.isfinite(t).all():
                raise NNError(f"{name} contains NaN or inf")

    def take(self, idx: torch.Tensor) -> Problem:
        """The networks `idx` of the batch."""
        return Problem(self.x[idx], self.y[idx], self.sample_mask[idx], self.out_weight[idx],
                       self.in_mask[idx])

    def compact(self) -> Problem:
        """The same problem without its masked-out samples.

        Each network's real samples come first, in their order, padded (mask 0) to the
        largest count. A part's problem carries every sample of the dataset under its mask
        (70 % train, 15 % val), so the trainers compact it: the sums are the same, less the
        zero terms, in a fraction of the work.
        """
        keep = self.sample_mask > 0
        width = max(int(keep.sum(1).max()), 1)
        order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)[:, :width]

        def gather(t: torch.Tensor) -> torch.Tensor:
            return torch.gather(t, 1, order[..., None].expand(-1, -1, t.shape[2]))

        return Problem(gather(self.x), gather(self.y), torch.gather(self.sample_mask, 1, order),
                       self.out_weight, self.in_mask)

    def repeat(self, r: int) -> Problem:
        """The same problem for r restarts stacked along the network axis (restart-major)."""
        return Problem(*(t.repeat((r,) + (1,) * (t.dim() - 1)) for t in
                         (self.x, self.y, self.sample_mask, self.out_weight, self.in_mask)))


# --------------------------------------------------------------------------- networks


def init_nets(
    k: int, n_in: int, n_out: int, hidden: int, generator: torch.Generator, scale: float = 0.5,
    in_mask: torch.Tensor | None = None,
) -> Nets:
    """Random networks: N(0, scale²) hidden weights and biases, N(0, scale²/M) output weights."""
    w1 = torch.randn(k, hidden, n_in, generator=generator, dtype=DTYPE) * scale
    if in_mask is not None:
        w1 = w1 * in_mask[:, None, :]
    b1 = torch.randn(k, hidden, generator=generator, dtype=DTYPE) * scale
    w2 = torch.randn(k, n_out, hidden, generator=generator, dtype=DTYPE)
    w2 = w2 * (scale / math.sqrt(hidden))
    b2 = torch.zeros(k, n_out, dtype=DTYPE)
    return Nets(w1, b1, w2, b2)


def hidden_activations(nets: Nets, x: torch.Tensor) -> torch.Tensor:
    """Sigmoid hidden layer (K, S, M) for inputs x (K, S, I)."""
    return torch.sigmoid(torch.einsum("kmi,ksi->ksm", nets.W1, x) + nets.b1[:, None, :])


def forward(nets: Nets, x: torch.Tensor) -> torch.Tensor:
    """Network outputs (K, S, O) for inputs x (K, S, I)."""
    a = hidden_activations(nets, x)
    return torch.einsum("kom,ksm->kso", nets.W2, a) + nets.b2[:, None, :]


def _flatten(nets: Nets) -> torch.Tensor:
    """Parameters per network (K, P) in the order [W1 | b1] (hidden rows), [W2 | b2] (outputs)."""
    v = torch.cat([nets.W1, nets.b1[..., None]], -1)
    u = torch.cat([nets.W2, nets.b2[..., None]], -1)
    return torch.cat([v.flatten(1), u.flatten(1)], -1)


def _unflatten(p: torch.Tensor, hidden: int, n_in: int, n_out: int) -> Nets:
    k = p.shape[0]
    nv = hidden * (n_in + 1)
    v = p[:, :nv].reshape(k, hidden, n_in + 1)
    u = p[:, nv:].reshape(k, n_out, hidden + 1)
    return Nets(v[..., :n_in], v[..., n_in], u[..., :hidden], u[..., hidden])


def weighted_residuals(nets: Nets, problem: Problem) -> torch.Tensor:
    """ε (K, S, O) = sqrt(c_o) m_s (f(x_s) − y_s)."""
    return _residuals(nets, problem.x, problem.y, problem.sample_mask, problem.out_weight)


def _residuals(nets: Nets, x: torch.Tensor, y: torch.Tensor, m: torch.Tensor, c: torch.Tensor
               ) -> torch.Tensor:
    return (forward(nets, x) - y) * m[..., None] * c.sqrt()[:, None, :]


def _block(problem: Problem, rows: torch.Tensor | None, start: int, stop: int
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """x, y, sample_mask of samples [start, stop) and out_weight, in_mask, for the problem rows
    `rows` (K,) (None: every row, in order). Only the block is copied, never the whole data."""
    if rows is None:
        return (problem.x[:, start:stop], problem.y[:, start:stop],
                problem.sample_mask[:, start:stop], problem.out_weight, problem.in_mask)
    return (problem.x[rows, start:stop], problem.y[rows, start:stop],
            problem.sample_mask[rows, start:stop], problem.out_weight[rows],
            problem.in_mask[rows])


def mse(nets: Nets, problem: Problem, rows: torch.Tensor | None = None,
        sample_block: int | None = None) -> torch.Tensor:
    """Weighted mean squared residual per network (K,): Σ ε² / (Σ m_s · Σ c_o).

    Network k is scored on problem row ``rows[k]`` (default k), so restarts share one copy of
    the data; samples are summed in blocks of `sample_block` (default: all at once).
    """
    def squares(start: int, stop: int) -> tuple[torch.Tensor]:
        x, y, m, c, _ = _block(problem, rows, start, stop)
        return ((_residuals(nets, x, y, m, c) ** 2).sum((1, 2)),)

    (total,) = _sum_over_blocks(problem.x.shape[1], sample_block, squares)
    denom = problem.sample_mask.sum(1) * problem.out_weight.sum(1)
    return total / (denom if rows is None else denom[rows]).clamp_min(1e-300)


def _sum_over_blocks(n_samples: int, block: int | None, part: Callable[[int, int], tuple]
                     ) -> list[torch.Tensor]:
    """Σ over the blocks [start, start + block) of the tensors `part(start, stop)` returns
    (block None: one block of all samples). With one block, exactly `part(0, n_samples)`."""
    block = max(n_samples, 1) if block is None else block
    if block < 1:
        raise NNError(f"sample_block must be >= 1, got {block}")
    sums = list(part(0, min(block, n_samples)))
    for start in range(block, n_samples, block):
        sums = [acc + p for acc, p in zip(sums, part(start, min(start + block, n_samples)),
                                          strict=True)]
    return sums


def _take(nets: Nets, idx: torch.Tensor) -> Nets:
    return Nets(*(t[idx] for t in nets))


def _put(nets: Nets, idx: torch.Tensor, part: Nets) -> Nets:
    out = []
    for t, p in zip(nets, part, strict=True):
        t = t.clone()
        t[idx] = p
        out.append(t)
    return Nets(*out)


def _select(mask: torch.Tensor, new: Nets, old: Nets) -> Nets:
    """Per network: `new` where mask (K,) is True, else `old`."""
    out = []
    for a, b in zip(new, old, strict=True):
        m = mask.reshape((-1,) + (1,) * (a.dim() - 1))
        out.append(torch.where(m, a, b))
    return Nets(*out)


# --------------------------------------------------------------------------- LM maths


@dataclass
class _Normal:
    """The pieces of JᵀJ and Jᵀε for one batch (see the module docstring).

    The output-layer/hidden-layer block of JᵀJ is H_uv[o][g, (h, i)] = c_o W2[o, h] E[g, h, i];
    it is never formed.
    """

    g_v: torch.Tensor  # (K, M, I+1)   gradient w.r.t. [W1 | b1]
    g_u: torch.Tensor  # (K, O, M+1)   gradient w.r.t. [W2 | b2]
    h_vv: torch.Tensor  # (K, Pv, Pv)  hidden block of JᵀJ
    gram: torch.Tensor  # (K, M+1, M+1) Ãᵀ diag(m) Ã
    e: torch.Tensor  # (K, M+1, M, I+1)  Σ_s Ã[s, g] ∂a_h/∂V[h, i]
    w2: torch.Tensor  # (K, O, M)
    c: torch.Tensor  # (K, O)
    cost: torch.Tensor  # (K,) ½ Σ ε²

    def diag(self) -> torch.Tensor:
        """diag(JᵀJ) per network (K, P)."""
        dv = torch.diagonal(self.h_vv, dim1=1, dim2=2)
        du = self.c[..., None] * torch.diagonal(self.gram, dim1=1, dim2=2)[:, None, :]
        return torch.cat([dv, du.flatten(1)], -1)

    def gradient(self) -> torch.Tensor:
        return torch.cat([self.g_v.flatten(1), self.g_u.flatten(1)], -1)

    _FIELDS = ("g_v", "g_u", "h_vv", "gram", "e", "w2", "c", "cost")

    def take(self, idx: torch.Tensor) -> _Normal:
        return _Normal(**{n: getattr(self, n)[idx] for n in self._FIELDS})

    def put(self, idx: torch.Tensor, part: _Normal) -> _Normal:
        out = {}
        for n in self._FIELDS:
            t = getattr(self, n).clone()
            t[idx] = getattr(part, n)
            out[n] = t
        return _Normal(**out)

    def where(self, mask: torch.Tensor, other: _Normal) -> _Normal:
        """Per network: self where mask (K,) is True, else `other`."""
        out = {}
        for n in self._FIELDS:
            a, b = getattr(self, n), getattr(other, n)
            out[n] = torch.where(mask.reshape((-1,) + (1,) * (a.dim() - 1)), a, b)
        return _Normal(**out)


def _sample_sums(nets: Nets, problem: Problem, rows: torch.Tensor | None, start: int, stop: int
                 ) -> tuple[torch.Tensor, ...]:
    """The sample sums of `_normal_equations` over samples [start, stop): g_v, g_u, BᵀB (before
    the output-weight factor), gram, e, cost."""
    x, y, m, c, in_mask = _block(problem, rows, start, stop)
    k, n_s, _ = x.shape
    hidden = nets.W1.shape[1]
    a = hidden_activations(nets, x)  # (K, S, M)
    a_t = torch.cat([a, torch.ones_like(a[..., :1])], -1)  # Ã (K, S, M+1)
    x_t = torch.cat([x, torch.ones_like(x[..., :1])], -1)  # X̃ (K, S, I+1)
    x_t = x_t * torch.cat([in_mask, torch.ones_like(in_mask[:, :1])], -1)[:, None]
    resid = torch.baddbmm(nets.b2[:, None, :], a, nets.W2.transpose(1, 2))
    resid = (resid - y) * m[..., None]  # R: masked, unweighted
    dsig = a * (1 - a) * m[..., None]  # σ' on real samples
    bmat = (dsig[..., :, None] * x_t[..., None, :]).reshape(k, n_s, -1)  # ∂a_h/∂V[h,i]
    g_u = c[..., None] * torch.bmm(resid.transpose(1, 2), a_t)
    rcu = torch.bmm(resid * c[:, None, :], nets.W2)  # (K, S, M)
    g_v = (bmat.reshape(k, n_s, hidden, -1) * rcu[..., None]).sum(1)
    btb = torch.bmm(bmat.transpose(1, 2), bmat)
    gram = torch.bmm((a_t * m[..., None]).transpose(1, 2), a_t)
    e = torch.bmm(a_t.transpose(1, 2), bmat)
    cost = 0.5 * ((resid**2) * c[:, None, :]).sum((1, 2))
    return g_v, g_u, btb, gram, e, cost


def _normal_equations(nets: Nets, problem: Problem, sample_block: int = SAMPLE_BLOCK,
                      rows: torch.Tensor | None = None) -> _Normal:
    """JᵀJ's pieces and Jᵀε, summed over blocks of `sample_block` samples.

    Network k uses problem row ``rows[k]`` (default k): restarts share one copy of the data.
    Every intermediate is (K, block, ·), so memory stays flat as the dataset grows (issue 18);
    with one block (S ≤ `sample_block`) the numbers are those of a single pass, bit for bit.
    """
    g_v, g_u, btb, gram, e, cost = _sum_over_blocks(
        problem.x.shape[1], sample_block,
        lambda start, stop: _sample_sums(nets, problem, rows, start, stop))
    k, hidden, n_i1 = nets.W1.shape[0], nets.W1.shape[1], nets.W1.shape[2] + 1
    c = problem.out_weight if rows is None else problem.out_weight[rows]
    wc = torch.einsum("koh,ko,kog->khg", nets.W2, c, nets.W2)  # Uᵀ diag(c) U, hidden part
    wc_big = wc.repeat_interleave(n_i1, 1).repeat_interleave(n_i1, 2)  # over (h, i), (g, j)
    h_vv = btb * wc_big
    e = e.reshape(k, hidden + 1, hidden, n_i1)
    return _Normal(g_v, g_u, h_vv, gram, e, nets.W2, c, cost)


def _regularised(ne: _Normal, nets: Nets, lam: float) -> _Normal:
    """Add the ridge term ½λ‖p‖² to the cost and λp to the gradient (JᵀJ's λI is added to the
    damping by the caller)."""
    if lam == 0.0:
        return ne
    v = torch.cat([nets.W1, nets.b1[..., None]], -1)
    u = torch.cat([nets.W2, nets.b2[..., None]], -1)
    cost = ne.cost + 0.5 * lam * ((v**2).sum((1, 2)) + (u**2).sum((1, 2)))
    return _Normal(ne.g_v + lam * v, ne.g_u + lam * u, ne.h_vv, ne.gram, ne.e, ne.w2, ne.c,
                   cost)


def _solve_damped(ne: _Normal, mu: torch.Tensor) -> torch.Tensor:
    """δ (K, P) solving (μI + JᵀJ) δ = −Jᵀε (eqs 17–18) by the Schur complement.

    D_o = c_o ÃᵀÃ + μI shares the eigenvectors V of ÃᵀÃ for every output, so
    D_o⁻¹ = V diag(1 / (c_o λ + μ)) Vᵀ and the Schur complement of the output block,
    Σ_o H_uv,oᵀ D_o⁻¹ H_uv,o, reduces to small einsums.
    """
    k, _, hidden, n_i1 = ne.e.shape
    pv = hidden * n_i1
    lam, vec = torch.linalg.eigh(ne.gram)  # (K, M+1), (K, M+1, M+1)
    d = 1.0 / (ne.c[..., None] * lam[:, None, :].clamp_min(0) + mu[:, None, None])  # (K, O, L)
    f = torch.einsum("kgl,kghi->klhi", vec, ne.e)  # Vᵀ E
    wl = torch.einsum("ko,kol,koh,kog->klhg", ne.c**2, d, ne.w2, ne.w2)
    corr = torch.einsum("klhi,klhg,klgj->khigj", f, wl, f).reshape(k, pv, pv)
    schur = ne.h_vv - corr + mu[:, None, None] * torch.eye(pv, dtype=DTYPE)

    def dinv(v: torch.Tensor) -> torch.Tensor:  # D_o⁻¹ v_o for v (K, O, M+1)
        return torch.einsum("kgl,kol,khl,koh->kog", vec, d, vec, v)

    z = dinv(ne.g_u)
    rhs = -ne.g_v + torch.einsum("kghi,kgh->khi", ne.e,
                                 torch.einsum("ko,koh,kog->kgh", ne.c, ne.w2, z))
    chol, info = torch.linalg.cholesky_ex(schur)
    ok = info == 0
    # A Schur complement that rounding made indefinite (μ → 0 near the optimum) is a failed
    # step: the caller raises μ, which restores positive definiteness.
    chol = torch.where(ok[:, None, None], chol, torch.eye(pv, dtype=DTYPE))
    dv = torch.cholesky_solve(rhs.reshape(k, pv, 1), chol)[..., 0]
    ev = torch.einsum("kghi,khi->kgh", ne.e, dv.reshape(k, hidden, n_i1))
    du = -z - dinv(ne.c[..., None] * torch.einsum("koh,kgh->kog", ne.w2, ev))
    delta = torch.cat([dv, du.flatten(1)], -1)
    ok = ok & torch.isfinite(delta).all(1)
    return torch.where(ok[:, None], delta, torch.zeros_like(delta)), ok


def lm_step(nets: Nets, problem: Problem, mu: torch.Tensor, sample_block: int = SAMPLE_BLOCK
            ) -> tuple[Nets, torch.Tensor]:
    """One undamped-acceptance LM step: the proposed networks and the step δ (K, P)."""
    ne = _normal_equations(nets, problem, sample_block)
    delta, _ = _solve_damped(ne, mu)
    hidden, n_in, n_out = nets.W1.shape[1], nets.W1.shape[2], nets.W2.shape[1]
    return _unflatten(_flatten(nets) + delta, hidden, n_in, n_out), delta


def dense_lm_step(nets: Nets, problem: Problem, mu: torch.Tensor) -> torch.Tensor:
    """The same step δ (K, P) from explicit ``torch.func.jacrev`` Jacobians (reference, slow)."""
    from torch.func import jacrev, vmap

    hidden, n_in, n_out = nets.W1.shape[1], nets.W1.shape[2], nets.W2.shape[1]
    p = _flatten(nets)
    im = torch.cat([problem.in_mask, torch.ones_like(problem.in_mask[:, :1])], -1)

    def residual(pk, x, y, m, c, imk):
        n = _unflatten(pk[None], hidden, n_in, n_out)
        n = Nets(n.W1 * imk[None, None, :-1], n.b1, n.W2, n.b2)
        r = forward(n, x[None])[0] - y
        return (r * m[:, None] * c.sqrt()[None, :]).flatten()

    args = (problem.x, problem.y, problem.sample_mask, problem.out_weight, im)
    jac = vmap(jacrev(residual))(p, *args)  # (K, S*O, P)
    eps = vmap(residual)(p, *args)
    eye = torch.eye(p.shape[1], dtype=DTYPE)
    jtj = jac.transpose(1, 2) @ jac
    # Padded inputs give zero columns of J; μI keeps N regular there (δ = 0).
    rhs = -(jac.transpose(1, 2) @ eps[..., None])
    return torch.linalg.solve(jtj + mu[:, None, None] * eye, rhs)[..., 0]


# --------------------------------------------------------------------------- trainers


@dataclass
class TrainResult:
    """The trained networks (the restart best on validation, or the restarts' average) and
    the training history.

    history rows: (iteration, elapsed_s, train_mse, val_mse) — means over networks of the
    best-over-restarts values at that iteration.
    """

    nets: Nets
    train_mse: torch.Tensor  # (K,)
    val_mse: torch.Tensor  # (K,)
    iterations: torch.Tensor  # (K,) iterations used (best restart)
    stop_reason: list[str]
    wall_s: float
    history: list[tuple[int, float, float, float]] = field(default_factory=list)
    best_restart: torch.Tensor | None = None


def _best_over_restarts(r: int, k: int, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    v = values.reshape(r, k)
    best, idx = v.min(0)
    return best, idx


def _gather_restart(nets: Nets, idx: torch.Tensor, r: int, k: int) -> Nets:
    out = []
    for t in nets:
        t = t.reshape((r, k) + t.shape[1:])
        out.append(t[idx, torch.arange(k)])
    return Nets(*out)


def average_restarts(nets: Nets, restarts: int) -> Nets:
    """The mean of `restarts` trained copies of K networks, as K two-layer networks.

    ŷ = (1/R) Σ_r (W2_r σ(W1_r x + b1_r) + b2_r) is itself a two-layer network of R·M sigmoid
    hidden units: the R hidden layers stacked, the output weights divided by R and the output
    biases averaged. So the averaged ensemble is the paper's network shape (Figure 4) with a
    wider hidden layer, and the planner and the frozen artifact run it unchanged.

    Parameters
    ----------
    nets : R·K networks, restart-major (restart r of network k at index r·K + k)
    restarts : R

    Returns
    -------
    Nets of K networks: W1 (K, R·M, I), b1 (K, R·M), W2 (K, O, R·M), b2 (K, O)
    """
    total = nets.W1.shape[0]
    if restarts < 1 or total % restarts:
        raise NNError(f"{total} networks are not {restarts} restarts of the same batch")
    k = total // restarts

    def per_restart(t: torch.Tensor) -> torch.Tensor:
        return t.reshape(restarts, k, *t.shape[1:])

    w1, b1, w2, b2 = (per_restart(t) for t in nets)
    return Nets(torch.cat(tuple(w1), 1), torch.cat(tuple(b1), 1),
                torch.cat(tuple(w2 / restarts), 2), b2.mean(0))


COMBINE_MODES = ("best", "average")


def train_lm(
    train: Problem,
    val: Problem,
    hidden: int,
    seed: int,
    restarts: int = 3,
    max_iter: int = 300,
    eps_grad: float = 1e-9,
    eps_step: float = 1e-10,
    mu_init: float = 1e-3,
    patience: int = 25,
    init_scale: float = 0.5,
    weight_decay: float = 0.0,
    callback=None,
    combine: str = "best",
    sample_block: int = SAMPLE_BLOCK,
) -> TrainResult:
    """Train K networks by Levenberg–Marquardt, `restarts` seeded inits each, each restart
    early-stopped on validation; keep the restart best on validation (``combine="best"``) or
    the average of all restarts (``combine="average"``, see `average_restarts`).

    With ``weight_decay`` λ > 0 the cost is F + ½λ‖p‖² (ridge on every parameter): its
    Gauss–Newton matrix is JᵀJ + λI and its gradient Jᵀε + λp, so each damped step solves
    ((μ + λ)I + JᵀJ) δ = −(Jᵀε + λp) with the same Schur-complement solver.

    Parameters
    ----------
    train, val : Problem
        Normalised data; the same K networks, any sample counts.
    seed : int
        Restart r starts from ``torch.Generator().manual_seed(seed + r)``.
    weight_decay : float
        λ of the ridge term (0: the paper's plain least squares).
    callback : callable(iteration, cost (R*K,), accepted (R*K,)), optional
        Called after every iteration (tests check monotone cost on accepted steps).
    combine : "best" | "average"
        With few training positions the restart chosen on a small validation set is partly
        chosen for that set's noise; the average of the restarts has lower variance (its
        squared error is never above the restarts' mean squared error, by convexity).
        ``iterations`` and ``stop_reason`` are those of the restart best on validation.
    sample_block : int
        Samples per block of the normal-equation sums (memory, not results: blocks only
        reorder a floating-point sum).
    """
    if combine not in COMBINE_MODES:
        raise NNError(f"combine must be one of {COMBINE_MODES}, got {combine!r}")
    t0 = time.perf_counter()
    train, val = train.compact(), val.compact()
    k, _, n_in = train.x.shape
    n_out = train.y.shape[2]
    inits = [
        init_nets(k, n_in, n_out, hidden, torch.Generator().manual_seed(seed + r), init_scale,
                  train.in_mask)
        for r in range(restarts)
    ]
    nets = Nets(*(torch.cat(parts, 0) for parts in zip(*inits, strict=True)))
    kk = k * restarts
    # Restart r of network j reads problem row j: the data is never copied per restart.
    rows = torch.arange(kk) % k
    sb = sample_block  # short name: it goes to every sum below
    lam = float(weight_decay)
    ne = _regularised(_normal_equations(nets, train, sb, rows), nets, lam)
    mu = mu_init * ne.diag().max(1).values
    nu = torch.full((kk,), 2.0, dtype=DTYPE)
    best_val = mse(nets, val, rows, sb)
    best_nets = nets
    best_iter = torch.zeros(kk, dtype=torch.long)
    since_best = torch.zeros(kk, dtype=torch.long)
    done = torch.zeros(kk, dtype=torch.bool)
    reason = ["max_iter"] * kk
    history: list[tuple[int, float, float, float]] = []
    for it in range(1, max_iter + 1):
        small_grad = (ne.gradient().abs().max(1).values < eps_grad) & ~done
        for i in torch.nonzero(small_grad).flatten().tolist():
            reason[i] = "gradient"
        done |= small_grad
        if bool(done.all()):
            break
        # Only the networks still running are computed (gathered, then scattered back).
        act = torch.nonzero(~done).flatten()
        ne_a, mu_a, nets_a, rows_a = ne.take(act), mu[act], _take(nets, act), rows[act]
        delta, solved = _solve_damped(ne_a, mu_a + lam)
        p = _flatten(nets_a)
        small_step = solved & (delta.norm(dim=1) < eps_step * (p.norm(dim=1) + eps_step))
        candidate = _unflatten(p + delta, hidden, n_in, n_out)
        ne_new = _regularised(_normal_equations(candidate, train, sb, rows_a), candidate, lam)
        predicted = 0.5 * (delta * ((mu_a[:, None] + lam) * delta - ne_a.gradient())).sum(1)
        rho = (ne_a.cost - ne_new.cost) / predicted.clamp_min(1e-300)
        accept_a = (rho > 0) & torch.isfinite(ne_new.cost) & solved & ~small_step
        # Nielsen's damping update (Lourakis 2005).
        factor = torch.clamp(1 - (2 * rho - 1) ** 3, min=1 / 3)
        nu_a = nu[act]
        mu[act] = torch.where(accept_a, mu_a * factor, mu_a * nu_a)
        nu[act] = torch.where(accept_a, torch.full_like(nu_a, 2.0), 2 * nu_a)
        ne = ne.put(act, ne_new.where(accept_a, ne_a))
        nets = _put(nets, act, _select(accept_a, candidate, nets_a))
        accept = torch.zeros(kk, dtype=torch.bool)
        accept[act] = accept_a
        stepped = torch.zeros(kk, dtype=torch.bool)
        stepped[act] = small_step
        for i in torch.nonzero(stepped).flatten().tolist():
            reason[i] = "step"
        blown = (mu > 1e30) & ~done & ~stepped
        for i in torch.nonzero(blown).flatten().tolist():
            reason[i] = "damping"
        if callback is not None:
            callback(it, ne.cost.clone(), accept.clone())
        v = best_val.clone()
        v[act] = mse(_take(nets, act), val, rows_a, sb)
        better = accept & (v < best_val)
        best_val = torch.where(better, v, best_val)
        best_nets = _select(better, nets, best_nets)
        best_iter = torch.where(better, torch.full_like(best_iter, it), best_iter)
        since_best = torch.where(better, torch.zeros_like(since_best), since_best + accept.long())
        early = (since_best >= patience) & ~done & ~stepped & ~blown
        for i in torch.nonzero(early).flatten().tolist():
            reason[i] = "early_stop"
        done |= stepped | blown | early
        if combine == "average":
            train_now = mse(average_restarts(nets, restarts), train, sample_block=sb)
            val_now = mse(average_restarts(best_nets, restarts), val, sample_block=sb)
        else:
            train_now, _ = _best_over_restarts(restarts, k, mse(nets, train, rows, sb))
            val_now, _ = _best_over_restarts(restarts, k, best_val)
        history.append((it, time.perf_counter() - t0, float(train_now.mean()),
                        float(val_now.mean())))
        if bool(done.all()):
            break
    val_best, idx = _best_over_restarts(restarts, k, best_val)
    if combine == "average":
        out = average_restarts(best_nets, restarts)
        val_best = mse(out, val, sample_block=sb)
    else:
        out = _gather_restart(best_nets, idx, restarts, k)
    return TrainResult(
        nets=out,
        train_mse=mse(out, train, sample_block=sb),
        val_mse=val_best,
        iterations=best_iter.reshape(restarts, k)[idx, torch.arange(k)],
        stop_reason=[reason[int(idx[j]) * k + j] for j in range(k)],
        wall_s=time.perf_counter() - t0,
        history=history,
        best_restart=idx,
    )


def train_adam(
    train: Problem,
    val: Problem,
    hidden: int,
    seed: int,
    lr: float = 0.01,
    max_epochs: int = 3000,
    patience: int = 300,
    init_scale: float = 0.5,
) -> TrainResult:
    """The same networks (restart 0's initialisation) trained full-batch with ``torch.optim.Adam``.

    The summed loss separates over networks and Adam is element-wise, so this is K independent
    Adam runs; early stopping per network keeps the best validation parameters.
    """
    t0 = time.perf_counter()
    train, val = train.compact(), val.compact()
    k, _, n_in = train.x.shape
    n_out = train.y.shape[2]
    init = init_nets(k, n_in, n_out, hidden, torch.Generator().manual_seed(seed), init_scale,
                     train.in_mask)
    params = [t.clone().requires_grad_(True) for t in init]
    opt = torch.optim.Adam(params, lr=lr)
    best_val = torch.full((k,), math.inf, dtype=DTYPE)
    best = Nets(*(t.detach().clone() for t in params))
    best_iter = torch.zeros(k, dtype=torch.long)
    since = torch.zeros(k, dtype=torch.long)
    history: list[tuple[int, float, float, float]] = []
    reason = ["max_iter"] * k
    for epoch in range(1, max_epochs + 1):
        opt.zero_grad()
        nets = Nets(params[0] * train.in_mask[:, None, :], *params[1:])
        loss_k = mse(nets, train)
        loss_k.sum().backward()
        opt.step()
        with torch.no_grad():
            cur = Nets(params[0] * train.in_mask[:, None, :], *params[1:])
            v = mse(cur, val)
            better = v < best_val
            best_val = torch.where(better, v, best_val)
            best = _select(better, Nets(*(t.detach().clone() for t in cur)), best)
            best_iter = torch.where(better, torch.full_like(best_iter, epoch), best_iter)
            since = torch.where(better, torch.zeros_like(since), since + 1)
            history.append((epoch, time.perf_counter() - t0, float(loss_k.mean()),
                            float(best_val.mean())))
            if bool((since >= patience).all()):
                reason = ["early_stop" if int(s) >= patience else "max_iter" for s in since]
                break
    return TrainResult(
        nets=best,
        train_mse=mse(best, train).detach(),
        val_mse=best_val,
        iterations=best_iter,
        stop_reason=reason,
        wall_s=time.perf_counter() - t0,
        history=history,
    )


# --------------------------------------------------------------------------- scaling


@dataclass(frozen=True)
class Scaling:
    """Per-network input/output standardisation, stored with the model.

    x_mean, x_std : (K, I); y_mean, y_std : (K, O). Normalised = (raw − mean) / std.
    """

    x_mean: torch.Tensor
    x_std: torch.Tensor
    y_mean: torch.Tensor
    y_std: torch.Tensor

    def x(self, raw: torch.Tensor) -> torch.Tensor:
        return (raw - self.x_mean[:, None, :]) / self.x_std[:, None, :]

    def y(self, raw: torch.Tensor) -> torch.Tensor:
        return (raw - self.y_mean[:, None, :]) / self.y_std[:, None, :]

    def y_inverse(self, normalised: torch.Tensor) -> torch.Tensor:
        return normalised * self.y_std[:, None, :] + self.y_mean[:, None, :]


def fit_scaling(
    x: torch.Tensor, y: torch.Tensor, sample_mask: torch.Tensor, in_mask: torch.Tensor,
    out_mask: torch.Tensor,
) -> Scaling:
    """Masked means and standard deviations over the training samples of each network.

    Inputs with a spread below `MIN_INPUT_STD` keep unit scale; padded inputs/outputs get
    mean 0 and std 1.
    """
    w = sample_mask[..., None]
    n = w.sum(1).clamp_min(1.0)

    def stats(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean = (t * w).sum(1) / n
        var = (((t - mean[:, None]) ** 2) * w).sum(1) / n
        return mean, var.sqrt()

    x_mean, x_std = stats(x)
    x_std = torch.where(x_std < MIN_INPUT_STD, torch.ones_like(x_std), x_std)
    x_mean, x_std = x_mean * in_mask, torch.where(in_mask > 0, x_std, torch.ones_like(x_std))
    y_mean, y_std = stats(y)
    y_std = torch.where(y_std < _MIN_OUTPUT_STD, torch.ones_like(y_std), y_std)
    y_mean, y_std = y_mean * out_mask, torch.where(out_mask > 0, y_std, torch.ones_like(y_std))
    return Scaling(x_mean, x_std, y_mean, y_std)


# --------------------------------------------------------------------------- project data


@dataclass
class NetworkData:
    """Raw (unnormalised) training data of one network per (subtask, joint), padded.

    Attributes
    ----------
    keys : [(subtask, joint)] of the K networks
    x : (K, S, I) context [m]; y : (K, S, O) targets ``[Q, w_1 .. w_N]`` [rad, -]
    in_mask : (K, I), out_mask : (K, O), sample_mask : (K, S) 1/0
    part : (K, S) int, index into `pipeline.train.split.PARTS` (−1 for padding)
    trial_ids : per network, the trial id of each sample (S,) ('' for padding)
    q0, scale : (K, S) the demonstration's start angle and fitted scale factor k
    n_in, n_out : per network
    position : (K, S) int, the sample's position_index (−1 for padding)
    """

    keys: list[tuple[str, str]]
    x: torch.Tensor
    y: torch.Tensor
    in_mask: torch.Tensor
    out_mask: torch.Tensor
    sample_mask: torch.Tensor
    part: torch.Tensor
    trial_ids: list[list[str]]
    q0: torch.Tensor
    scale: torch.Tensor
    n_in: list[int]
    n_out: list[int]
    position: torch.Tensor

    def problem(self, scaling: Scaling, part: int, goal_weight: float = 1.0) -> Problem:
        """Normalised `Problem` of one part (0 train, 1 val, 2 test)."""
        mask = self.sample_mask * (self.part == part).to(DTYPE)
        weight = self.out_mask.clone()
        weight[:, 0] = weight[:, 0] * goal_weight
        return Problem(scaling.x(self.x) * self.in_mask[:, None, :],
                       scaling.y(self.y) * self.out_mask[:, None, :], mask, weight, self.in_mask)


def assemble_network_data(dmp_df, context_df, part_of_trial: dict[str, int],
                          keys: list[tuple[str, str]], context_columns: dict[str, list[str]]
                          ) -> NetworkData:
    """Gather each network's samples: one per demonstration (trial) of its subtask.

    Parameters
    ----------
    dmp_df : `data/fit/dmp.parquet` rows (trial_id, subtask, joint, g, q0, scale, weights)
    context_df : indexed by trial_id, holding every task's context columns [m]
    part_of_trial : trial_id -> part index (0 train, 1 val, 2 test)
    keys : the (subtask, joint) networks to build, in order
    context_columns : subtask -> its context columns
    """
    groups = {key: g.sort_values("trial_id") for key, g in dmp_df.groupby(["subtask", "joint"])}
    missing = [k for k in keys if k not in groups]
    if missing:
        raise NNError(f"dmp.parquet has no rows for networks {missing}")
    n_s = max(len(groups[k]) for k in keys)
    n_i = max(len(context_columns[k[0]]) for k in keys)
    n_o = max(len(groups[k]["weights"].iloc[0]) for k in keys) + 1
    kk = len(keys)
    x = torch.zeros(kk, n_s, n_i, dtype=DTYPE)
    y = torch.zeros(kk, n_s, n_o, dtype=DTYPE)
    in_mask = torch.zeros(kk, n_i, dtype=DTYPE)
    out_mask = torch.zeros(kk, n_o, dtype=DTYPE)
    sample_mask = torch.zeros(kk, n_s, dtype=DTYPE)
    part = torch.full((kk, n_s), -1, dtype=torch.long)
    q0 = torch.zeros(kk, n_s, dtype=DTYPE)
    scale = torch.zeros(kk, n_s, dtype=DTYPE)
    position = torch.full((kk, n_s), -1, dtype=torch.long)
    trial_ids: list[list[str]] = []
    n_in, n_out = [], []
    for k, key in enumerate(keys):
        g = groups[key]
        cols = context_columns[key[0]]
        ids = g["trial_id"].astype(str).tolist()
        unknown = [t for t in ids if t not in context_df.index or t not in part_of_trial]
        if unknown:
            raise NNError(f"network {key}: trials without context or split part: {unknown[:5]}")
        weights = [np.asarray(w, dtype=float) for w in g["weights"]]
        lengths = {len(w) for w in weights}
        if len(lengths) != 1:
            raise NNError(f"network {key}: weight vectors of different lengths {sorted(lengths)}")
        w = np.stack(weights)
        if not (np.isfinite(w).all() and np.isfinite(g["g"].to_numpy(float)).all()):
            raise NNError(f"network {key}: non-finite goal or weights in dmp.parquet")
        n = len(ids)
        ctx = context_df.loc[ids, cols].to_numpy(float, copy=True)
        x[k, :n, : len(cols)] = torch.as_tensor(ctx)
        y[k, :n, 0] = torch.as_tensor(g["g"].to_numpy(float, copy=True))
        y[k, :n, 1: 1 + w.shape[1]] = torch.as_tensor(w)
        in_mask[k, : len(cols)] = 1
        out_mask[k, : 1 + w.shape[1]] = 1
        sample_mask[k, :n] = 1
        part[k, :n] = torch.as_tensor([part_of_trial[t] for t in ids])
        q0[k, :n] = torch.as_tensor(g["q0"].to_numpy(float, copy=True))
        scale[k, :n] = torch.as_tensor(g["scale"].to_numpy(float, copy=True))
        position[k, :n] = torch.as_tensor(g["position_index"].to_numpy(int, copy=True))
        trial_ids.append(ids + [""] * (n_s - n))
        n_in.append(len(cols))
        n_out.append(1 + w.shape[1])
    if not torch.isfinite(x).all():
        raise NNError("context columns contain NaN or inf for some trials")
    return NetworkData(keys, x, y, in_mask, out_mask, sample_mask, part, trial_ids, q0, scale,
                       n_in, n_out, position)


def r_squared(pred: torch.Tensor, target: torch.Tensor, sample_mask: torch.Tensor,
              out_mask: torch.Tensor) -> torch.Tensor:
    """Coefficient of determination per network (K,), pooled over the masked outputs."""
    m = sample_mask[..., None] * out_mask[:, None, :]
    n = m.sum(1).clamp_min(1.0)
    mean = (target * m).sum(1) / n
    ss_res = (((pred - target) ** 2) * m).sum((1, 2))
    ss_tot = (((target - mean[:, None]) ** 2) * m).sum((1, 2))
    return 1 - ss_res / ss_tot.clamp_min(1e-300)


def half_normal_quantile(scales: np.ndarray, q: float) -> float:
    """q-quantile of |e| for e drawn from an equal-weight mixture of N(0, scale_i²).

    The floor of an error measured against a noisy reference: a perfect predictor's error
    against a mean with standard error s_i is |N(0, s_i²)|. Solves
    mean_i (2Φ(x / s_i) − 1) = q; NaN scales (one repetition) are left out.
    """
    from scipy import optimize, stats

    s = np.asarray(scales, float)
    s = s[np.isfinite(s)]
    if not 0 < q < 1:
        raise NNError(f"quantile must be in (0, 1), got {q}")
    if s.size == 0:
        return math.nan
    if not np.any(s > 0):
        return 0.0
    s = np.maximum(s, 1e-300)

    def excess(x: float) -> float:
        return float(np.mean(2 * stats.norm.cdf(x / s) - 1)) - q

    return float(optimize.brentq(excess, 0.0, 40.0 * float(s.max())))


def goal_errors(data: NetworkData, pred: torch.Tensor, part: int = 2):
    """Goal-angle errors [rad] of every sample of one part, as a DataFrame with columns
    ``subtask, joint, trial_id, position_index`` and

    - ``error``: |Q̂ − g| against the sample's own demonstration;
    - ``error_vs_position_mean``: |Q̂ − mean g of that position's demonstrations in the part|,
      the context → goal map the networks learn, without the repetition-to-repetition scatter;
    - ``repetition_floor``: |mean g of the *other* repetitions of the position − g|: what even a
      predictor that knew the held-out position's other demonstrations would miss (a floor);
    - ``noise_floor``: ``repetition_floor`` · √((n − 1)/n), n repetitions: the mean of the other
      n − 1 is itself noisy (variance σ²·n/(n − 1) about g instead of σ²), so this is the error,
      in distribution, of a predictor that knew the position's true mean goal;
    - ``mean_standard_error``: s/√n, s the repetitions' standard deviation: the scatter of the
      position mean itself, the floor of ``error_vs_position_mean`` (`half_normal_quantile`).
    """
    import pandas as pd

    rows = []
    for k, (subtask, joint) in enumerate(data.keys):
        sel = ((data.part[k] == part) & (data.sample_mask[k] > 0)).numpy()
        if not sel.any():
            continue
        g = data.y[k, sel, 0].numpy()
        pos = data.position[k, sel].numpy()
        df = pd.DataFrame({"subtask": subtask, "joint": joint,
                           "trial_id": np.asarray(data.trial_ids[k])[sel], "position_index": pos,
                           "g": g, "pred": pred[k, sel, 0].numpy()})
        grp = df.groupby("position_index")["g"]
        total, count = grp.transform("sum"), grp.transform("count")
        df["error"] = (df["pred"] - df["g"]).abs()
        df["error_vs_position_mean"] = (df["pred"] - total / count).abs()
        others = (total - df["g"]) / (count - 1).where(count > 1)
        df["repetition_floor"] = (others - df["g"]).abs()
        df["noise_floor"] = df["repetition_floor"] * np.sqrt((count - 1) / count)
        df["mean_standard_error"] = grp.transform("std") / np.sqrt(count)
        rows.append(df.drop(columns=["g", "pred"]))
    if not rows:
        raise NNError(f"goal errors: no samples in part {part} of any network")
    return pd.concat(rows, ignore_index=True)


def goal_error_vs_floor(errors) -> dict[str, float]:
    """Median and p95 of ``error_vs_position_mean`` of a `goal_errors` frame [deg], the floor of
    each (`half_normal_quantile` of ``mean_standard_error``) and their ratios: the figures issue
    16 holds to 1.25 x the floor."""
    e = np.rad2deg(errors["error_vs_position_mean"].to_numpy(float))
    se = errors["mean_standard_error"].to_numpy(float)
    out: dict[str, float] = {"n": len(e)}
    for name, q in (("median", 0.5), ("p95", 0.95)):
        value = float(np.quantile(e, q))
        floor = float(np.rad2deg(half_normal_quantile(se, q)))
        out[f"{name}_deg"] = value
        out[f"floor_{name}_deg"] = floor
        out[f"ratio_{name}"] = value / floor if floor > 0 else math.nan
    return out

