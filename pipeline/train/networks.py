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

Bayesian regularisation (params ``train.lm.regularisation: bayesian``)
---------------------------------------------------------------------
MacKay (1992) / Foresee & Hagan (1997), as MATLAB ``trainbr``: each network minimises
β E_D + Σ_g α_g E_W,g, E_D = Σ ε² (= 2 · cost), E_W,g = Σ p² over the parameter groups
`BAYES_GROUPS` — the hidden layer [W1 | b1], the goal's output row, the DMP-weight rows — with
α, β re-estimated from the evidence after every accepted step (`evidence_update`). Divided by 2β
it is the cost above plus a ridge λ_g = α_g/β per group, so the step is the same Schur solve
with a per-parameter ridge on the hidden block and a per-output one on D_o (which keeps ÃᵀÃ's
eigenvectors), and tr_g((JᵀJ + Λ)⁻¹), the evidence's traces, come from the same pieces
(`_inverse_traces`). No early stopping on validation; stop when γ, E_D and E_W have settled.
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


def _schur_pieces(ne: _Normal, mu: torch.Tensor, ridge_v: torch.Tensor | None = None,
                  ridge_u: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The output blocks' eigen-decomposition and the Schur complement of μI + Λ + JᵀJ.

    D_o = c_o ÃᵀÃ + (μ + ridge_u,o) I shares the eigenvectors V of ÃᵀÃ for every output o (a
    per-output ridge keeps that: it only shifts the eigenvalues), so
    D_o⁻¹ = V diag(d_o) Vᵀ with d_o = 1 / (c_o λ + μ + ridge_u,o), and the Schur complement
    S = A − Σ_o H_uv,oᵀ D_o⁻¹ H_uv,o of the output block reduces to small einsums.

    Parameters
    ----------
    ne : the normal equations of K networks
    mu : (K,) damping
    ridge_v : (K, M(I+1)) per-parameter ridge on the hidden block (None: 0)
    ridge_u : (K, O) per-output ridge on the output rows (None: 0)

    Returns
    -------
    vec (K, M+1, M+1) eigenvectors V, d (K, O, M+1), f = VᵀE (K, M+1, M, I+1), S (K, Pv, Pv)
    """
    k, _, hidden, n_i1 = ne.e.shape
    pv = hidden * n_i1
    lam, vec = torch.linalg.eigh(ne.gram)  # (K, M+1), (K, M+1, M+1)
    shift = mu[:, None, None] if ridge_u is None else mu[:, None, None] + ridge_u[..., None]
    d = 1.0 / (ne.c[..., None] * lam[:, None, :].clamp_min(0) + shift)  # (K, O, L)
    f = torch.einsum("kgl,kghi->klhi", vec, ne.e)  # Vᵀ E
    wl = torch.einsum("ko,kol,koh,kog->klhg", ne.c**2, d, ne.w2, ne.w2)
    corr = torch.einsum("klhi,klhg,klgj->khigj", f, wl, f).reshape(k, pv, pv)
    if ridge_v is None:
        schur = ne.h_vv - corr + mu[:, None, None] * torch.eye(pv, dtype=DTYPE)
    else:
        schur = ne.h_vv - corr + torch.diag_embed(mu[:, None] + ridge_v)
    return vec, d, f, schur


def _solve_damped(ne: _Normal, mu: torch.Tensor, ridge_v: torch.Tensor | None = None,
                  ridge_u: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """δ (K, P) solving (μI + Λ + JᵀJ) δ = −Jᵀε (eqs 17–18) by the Schur complement.

    Λ is diagonal: ``ridge_v`` (K, M(I+1)) on the hidden block and ``ridge_u`` (K, O), one
    value per output row (the Bayesian prior's α_g/β, `train_lm`); None is 0 (the plain step,
    the same operations as before the ridge existed, so early stopping is bit for bit).
    Returns δ and whether each network's solve succeeded (K,) bool.
    """
    k, _, hidden, n_i1 = ne.e.shape
    pv = hidden * n_i1
    vec, d, _, schur = _schur_pieces(ne, mu, ridge_v, ridge_u)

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


def _inverse_traces(ne: _Normal, ridge_v: torch.Tensor, ridge_u: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Block traces of H⁻¹, H = JᵀJ + Λ (undamped), from the Schur pieces, never forming H.

    For H = [[A, B], [Bᵀ, D]] with D = blockdiag(D_o) and S = A − B D⁻¹ Bᵀ, the hidden block
    of H⁻¹ is S⁻¹ and the o-th output block is D_o⁻¹ + D_o⁻¹ B_oᵀ S⁻¹ B_o D_o⁻¹, whose trace
    is tr(D_o⁻¹) + tr(S⁻¹ B_o D_o⁻² B_oᵀ). In the eigenbasis of ÃᵀÃ,
    (B_o V)[(h, i), l] = c_o W2[o, h] f[l, h, i] (f = VᵀE), so the second term is
    c_o² Σ_l d_ol² Σ_hg W2[o, h] W2[o, g] q[l, h, g] with q[l] = f[l] S⁻¹ f[l]ᵀ over (i, j).

    Parameters
    ----------
    ne : the normal equations of K networks
    ridge_v : (K, M(I+1)), ridge_u : (K, O) the diagonal Λ; it must make H positive definite
        (padded parameters, whose JᵀJ rows are zero, need a positive ridge; they decouple, so
        its value never changes a real parameter's numbers)

    Returns
    -------
    diag_v : (K, M(I+1)) the diagonal of S⁻¹ (the hidden block of H⁻¹)
    trace_u : (K, O) tr of each output row's block of H⁻¹
    ok : (K,) bool, the Cholesky factorisation of S succeeded
    """
    k, _, hidden, n_i1 = ne.e.shape
    pv = hidden * n_i1
    _, d, f, schur = _schur_pieces(ne, torch.zeros_like(ne.cost), ridge_v, ridge_u)
    chol, info = torch.linalg.cholesky_ex(schur)
    ok = info == 0
    chol = torch.where(ok[:, None, None], chol, torch.eye(pv, dtype=DTYPE))
    s_inv = torch.cholesky_inverse(chol)
    q = torch.einsum("klhi,khigj,klgj->klhg", f, s_inv.reshape(k, hidden, n_i1, hidden, n_i1),
                     f)
    extra = torch.einsum("ko,kol,koh,kog,klhg->ko", ne.c**2, d**2, ne.w2, ne.w2, q)
    return torch.diagonal(s_inv, dim1=1, dim2=2), d.sum(-1) + extra, ok


def lm_step(nets: Nets, problem: Problem, mu: torch.Tensor, sample_block: int = SAMPLE_BLOCK
            ) -> tuple[Nets, torch.Tensor]:
    """One undamped-acceptance LM step: the proposed networks and the step δ (K, P)."""
    ne = _normal_equations(nets, problem, sample_block)
    delta, _ = _solve_damped(ne, mu)
    hidden, n_in, n_out = nets.W1.shape[1], nets.W1.shape[2], nets.W2.shape[1]
    return _unflatten(_flatten(nets) + delta, hidden, n_in, n_out), delta


def dense_jacobian(nets: Nets, problem: Problem) -> tuple[torch.Tensor, torch.Tensor]:
    """J (K, S·O, P) and ε (K, S·O) from ``torch.func.jacrev`` (reference for the tests, slow).

    Columns in `_flatten` order; padded inputs give zero columns."""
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
    return vmap(jacrev(residual))(p, *args), vmap(residual)(p, *args)


def dense_lm_step(nets: Nets, problem: Problem, mu: torch.Tensor) -> torch.Tensor:
    """The same step δ (K, P) from explicit ``torch.func.jacrev`` Jacobians (reference, slow)."""
    jac, eps = dense_jacobian(nets, problem)  # (K, S*O, P), (K, S*O)
    eye = torch.eye(jac.shape[2], dtype=DTYPE)
    jtj = jac.transpose(1, 2) @ jac
    # Padded inputs give zero columns of J; μI keeps N regular there (δ = 0).
    rhs = -(jac.transpose(1, 2) @ eps[..., None])
    return torch.linalg.solve(jtj + mu[:, None, None] * eye, rhs)[..., 0]


# --------------------------------------------------------------------------- Bayesian evidence

# The prior's parameter groups, one α each (MacKay 1992 §6 "multiple regularisers"): the goal
# output and the DMP-weight outputs live on different scales and smoothness, so one α for all
# would let the 20 DMP rows set the goal row's prior.
BAYES_GROUPS = ("hidden", "goal", "dmp")
REGULARISATION_MODES = ("early_stopping", "bayesian")
# Relative change of γ, E_D and E_W per accepted step below which the evidence has settled, and
# how many consecutive accepted steps it must stay below (params train.lm.bayes_tolerance).
BAYES_TOLERANCE = 1e-4
BAYES_SETTLE_STEPS = 5
_TINY = 1e-300


def parameter_groups(in_mask: torch.Tensor, out_weight: torch.Tensor, hidden: int
                     ) -> torch.Tensor:
    """The prior group of every parameter (K, P) long, in `_flatten` order.

    0: the hidden layer [W1 | b1] (the real inputs' weights and the biases), 1: the goal's
    output row [W2 | b2][0] (output 0 is Q, `NetworkData`), 2: the DMP-weight rows; −1: padding
    (the weights of padded inputs, in_mask 0, and the rows of padded outputs, out_weight 0),
    never a parameter of the prior: they count in no N_g and no E_W,g.

    Parameters
    ----------
    in_mask : (K, I) 1/0; out_weight : (K, O) ≥ 0; hidden : M
    """
    k, n_in = in_mask.shape
    n_out = out_weight.shape[1]
    real_v = torch.cat([in_mask > 0, torch.ones(k, 1, dtype=torch.bool)], -1)  # (K, I+1)
    v = torch.where(real_v, 0, -1)[:, None, :].expand(k, hidden, n_in + 1)
    rows = torch.full((k, n_out), 2, dtype=torch.long)
    rows[:, 0] = 1
    rows = torch.where(out_weight > 0, rows, -1)
    u = rows[:, :, None].expand(k, n_out, hidden + 1)
    return torch.cat([v.reshape(k, -1), u.reshape(k, -1)], -1)


def _one_hot(groups: torch.Tensor) -> torch.Tensor:
    """(K, P, G) float: parameter p in group g (padding, −1, in none)."""
    return (groups[..., None] == torch.arange(len(BAYES_GROUPS))).to(DTYPE)


def evidence_update(trace: torch.Tensor, e_d: torch.Tensor, e_w: torch.Tensor, n: torch.Tensor,
                    n_params: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """MacKay's re-estimation of the hyperparameters (Foresee & Hagan 1997, MATLAB trainbr).

    For F = β E_D + Σ_g α_g E_W,g with E_D = Σ ε², E_W,g = Σ_{p ∈ g} p² and the Gauss–Newton
    Hessian A = β JᵀJ + Σ_g α_g I_g (both without ½: the stationary point of the log evidence
    (N_g/2) log α_g + (n/2) log β − F(p*) − ½ log det A in α_g and β is the fixed point below):

        γ_g = N_g − α_g tr_g(A⁻¹),  α_g = γ_g / (2 E_W,g),  β = (n − γ) / (2 E_D),  γ = Σ_g γ_g.

    A pure function of the traces, so the closed-form linear case (JᵀJ = XᵀX) can call it
    (`dense_evidence_update`) as the trainer does with the Schur-complement traces.

    Parameters
    ----------
    trace : (K, G) tr_g(A⁻¹) over each group's diagonal block (unused where α_g = 0)
    e_d : (K,) Σ ε²; e_w : (K, G) Σ_g p²
    n : (K,) number of residual terms; n_params : (K, G) N_g
    alpha : (K, G), beta : (K,) the hyperparameters A was formed with

    Returns
    -------
    alpha (K, G), beta (K,), gamma (K, G) the new estimates and the effective parameters γ_g.
    With α_g = 0 (the start, plain least squares) γ_g = N_g, trainbr's first guess. A group
    without parameters keeps α_g = 0; where n ≤ γ (more effective parameters than residuals) β
    falls back to 1, as in trainbr.
    """
    gamma = torch.where(alpha > 0, n_params - alpha * trace, n_params)
    # 0 ≤ γ_g ≤ N_g exactly (A ⪰ diag α); the clamp only removes rounding.
    gamma = torch.minimum(gamma.clamp_min(0.0), n_params)
    alpha_new = torch.where(n_params > 0, gamma / (2 * e_w.clamp_min(_TINY)),
                            torch.zeros_like(gamma))
    excess = n - gamma.sum(1)
    beta_new = torch.where(excess > 0, excess / (2 * e_d.clamp_min(_TINY)),
                           torch.ones_like(beta))
    return alpha_new, beta_new, gamma


def dense_evidence_update(jtj: torch.Tensor, groups: torch.Tensor, e_d: torch.Tensor,
                          e_w: torch.Tensor, n: torch.Tensor, alpha: torch.Tensor,
                          beta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`evidence_update` from a dense Gauss–Newton matrix JᵀJ (K, P, P) and the parameter
    groups (K, P) (`parameter_groups`; −1 padding, which gets a unit diagonal: its rows of JᵀJ
    are zero, so it decouples). The reference of the Schur-complement traces, and the linear
    case's exact solver (JᵀJ = XᵀX)."""
    onehot = _one_hot(groups)
    diag = torch.einsum("kpg,kg->kp", onehot, alpha) + (groups < 0).to(DTYPE)
    a = beta[:, None, None] * jtj + torch.diag_embed(diag)
    a_inv = torch.cholesky_inverse(torch.linalg.cholesky(a))
    trace = torch.einsum("kp,kpg->kg", torch.diagonal(a_inv, dim1=1, dim2=2), onehot)
    return evidence_update(trace, e_d, e_w, n, onehot.sum(1), alpha, beta)


@dataclass
class _Evidence:
    """Per-network state of the Bayesian regularisation in `train_lm` (R·K networks).

    The trainer minimises F/(2β) = ½ Σ ε² + ½ Σ_g λ_g E_W,g with λ_g = α_g / β: the existing
    cost with a per-group ridge, so the LM step is the Schur-complement solve with
    Λ = diag(λ) and the gain ratio is unchanged in form. E_D = 2 · `_Normal.cost`.
    """

    groups: torch.Tensor  # (KK, P) long, `parameter_groups`
    onehot: torch.Tensor  # (KK, P, G)
    n_params: torch.Tensor  # (KK, G) N_g, real parameters only
    n_res: torch.Tensor  # (KK,) n, real residual terms
    alpha: torch.Tensor  # (KK, G)
    beta: torch.Tensor  # (KK,)
    gamma: torch.Tensor  # (KK, G) effective parameters of the last re-estimation
    last: torch.Tensor  # (KK, 3) γ, E_D, E_W at the previous re-estimation (NaN: none yet)
    settled: torch.Tensor  # (KK,) long, consecutive accepted steps with every change < tol

    @classmethod
    def start(cls, train: Problem, rows: torch.Tensor, hidden: int) -> _Evidence:
        """α = 0, β = 1, γ = N: the state `reestimate` turns into MATLAB trainbr's start
        (α_g = N_g / 2E_W,g, β = (n − N) / 2E_D at the initial parameters, `train_lm`)."""
        groups = parameter_groups(train.in_mask, train.out_weight, hidden)[rows]
        onehot = _one_hot(groups)
        n_params = onehot.sum(1)
        # n counts the residual terms (real samples x real outputs), not Σ c_o: c_o is a known
        # relative precision of output o (the noise precision of output o is 2βc_o), and the
        # likelihood's normaliser Σ ½ log(βc_o) has the β-derivative n/(2β) whatever c_o is.
        n_res = (train.sample_mask.sum(1) * (train.out_weight > 0).sum(1).to(DTYPE))[rows]
        kk, g = n_params.shape
        return cls(groups, onehot, n_params, n_res, torch.zeros(kk, g, dtype=DTYPE),
                   torch.ones(kk, dtype=DTYPE), n_params.clone(),
                   torch.full((kk, 3), math.nan, dtype=DTYPE),
                   torch.zeros(kk, dtype=torch.long))

    def ridge(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        """λ per parameter (K, P): α_g / β of its group, 0 on padding."""
        onehot, alpha, beta = ((self.onehot, self.alpha, self.beta) if idx is None else
                               (self.onehot[idx], self.alpha[idx], self.beta[idx]))
        return torch.einsum("kpg,kg->kp", onehot, alpha / beta[:, None])

    def regularised(self, ne: _Normal, nets: Nets, idx: torch.Tensor | None = None) -> _Normal:
        """The normal equations of ½ Σ ε² + ½ Σ λ p² (the prior's JᵀJ part, Λ, is added to
        the damping by the solver)."""
        ridge = self.ridge(idx)
        p = _flatten(nets)
        g = ridge * p
        pv = ne.g_v[0].numel()
        return _Normal(ne.g_v + g[:, :pv].reshape(ne.g_v.shape),
                       ne.g_u + g[:, pv:].reshape(ne.g_u.shape), ne.h_vv, ne.gram, ne.e, ne.w2,
                       ne.c, ne.cost + 0.5 * (g * p).sum(1))

    def objective(self, scaled_cost: torch.Tensor, idx: torch.Tensor | None = None
                  ) -> torch.Tensor:
        """β E_D + Σ α_g E_W,g from the scaled cost F / (2β) the solver minimises."""
        return 2 * (self.beta if idx is None else self.beta[idx]) * scaled_cost

    def reestimate(self, idx: torch.Tensor, ne: _Normal, nets: Nets, tolerance: float) -> None:
        """Re-estimate α, β, γ of the networks `idx` at their (accepted) parameters `nets`
        from their unregularised normal equations `ne`, and count whether they settled."""
        ridge = self.ridge(idx)
        groups, onehot = self.groups[idx], self.onehot[idx]
        # Padding gets a unit ridge so H is regular; its rows of JᵀJ are zero, so it decouples.
        ridge = ridge + (groups < 0).to(DTYPE)
        trace_h, ok = group_traces(ne, groups, ridge)
        # tr_g((βJᵀJ + Σ α I)⁻¹) = tr_g((JᵀJ + Λ)⁻¹) / β.
        beta = self.beta[idx]
        trace = trace_h / beta[:, None]
        p2 = _flatten(nets) ** 2
        e_w = torch.einsum("kp,kpg->kg", p2, onehot)
        e_d = 2 * ne.cost
        alpha_old = self.alpha[idx]
        alpha, beta_new, gamma = evidence_update(trace, e_d, e_w, self.n_res[idx],
                                                 self.n_params[idx], alpha_old, beta)
        # A failed factorisation (never expected: Λ > 0 makes H definite) keeps the old values;
        # at α = 0 the trace is not used.
        ok = ok | (alpha_old == 0).all(1)
        ok = ok & torch.isfinite(alpha).all(1) & torch.isfinite(beta_new)
        self.alpha[idx] = torch.where(ok[:, None], alpha, alpha_old)
        self.beta[idx] = torch.where(ok, beta_new, beta)
        self.gamma[idx] = torch.where(ok[:, None], gamma, self.gamma[idx])
        stats = torch.stack([self.gamma[idx].sum(1), e_d, e_w.sum(1)], 1)
        last = self.last[idx]
        change = ((stats - last).abs() / torch.maximum(stats.abs(), last.abs()).clamp_min(_TINY))
        small = (change < tolerance).all(1)  # NaN (no previous estimate) is not small
        self.settled[idx] = torch.where(small, self.settled[idx] + 1,
                                        torch.zeros_like(self.settled[idx]))
        self.last[idx] = stats


def group_traces(ne: _Normal, groups: torch.Tensor, ridge: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """tr_g((JᵀJ + Λ)⁻¹) (K, G) per prior group from the Schur pieces (`_inverse_traces`).

    Parameters
    ----------
    ne : the unregularised normal equations of K networks
    groups : (K, P) `parameter_groups`
    ridge : (K, P) the diagonal Λ, constant along each output row, positive on padding

    Returns
    -------
    traces (K, G) and whether each network's factorisation succeeded (K,) bool
    """
    pv = ne.h_vv.shape[1]
    diag_v, trace_u, ok = _inverse_traces(ne, ridge[:, :pv],
                                          ridge[:, pv:].reshape(ne.g_u.shape)[..., 0])
    onehot = _one_hot(groups)
    # Every parameter of an output row is in the row's group: read it off the row's bias.
    rows = onehot[:, pv:].reshape(groups.shape[0], ne.c.shape[1], -1, onehot.shape[2])[:, :, -1]
    traces = (torch.einsum("kp,kpg->kg", diag_v, onehot[:, :pv])
              + torch.einsum("ko,kog->kg", trace_u, rows))
    return traces, ok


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
    # regularisation "bayesian" only (None otherwise), of the restart best on validation like
    # `iterations`: γ = Σ_g γ_g the effective parameters (K,), N the real parameters (K,),
    # α_g (K, G) and β (K,) of the last re-estimation, groups in `BAYES_GROUPS` order.
    gamma: torch.Tensor | None = None
    n_params: torch.Tensor | None = None
    alpha: torch.Tensor | None = None
    beta: torch.Tensor | None = None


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
    regularisation: str = "early_stopping",
    bayes_tolerance: float = BAYES_TOLERANCE,
) -> TrainResult:
    """Train K networks by Levenberg–Marquardt, `restarts` seeded inits each, each restart
    early-stopped on validation (or regularised by the Bayesian evidence); keep the restart best
    on validation (``combine="best"``) or the average of all restarts (``combine="average"``,
    see `average_restarts`).

    With ``weight_decay`` λ > 0 the cost is F + ½λ‖p‖² (ridge on every parameter): its
    Gauss–Newton matrix is JᵀJ + λI and its gradient Jᵀε + λp, so each damped step solves
    ((μ + λ)I + JᵀJ) δ = −(Jᵀε + λp) with the same Schur-complement solver.

    With ``regularisation="bayesian"`` (MacKay 1992; Foresee & Hagan 1997; MATLAB ``trainbr``)
    each network minimises β E_D + Σ_g α_g E_W,g (E_D = Σ ε², E_W,g = Σ p² over the prior group
    g of `BAYES_GROUPS`: hidden layer, goal row, DMP-weight rows; padding is in no group).
    Divided by 2β it is the cost ½ Σ ε² plus a per-group ridge λ_g = α_g/β, so each damped
    step solves (JᵀJ + Λ + μI) δ = −(Jᵀε + Λp). α, β start as in trainbr (γ = N at the
    initial parameters: α_g = N_g / 2E_W,g, β = (n − N) / 2E_D, or 1 if n ≤ N); after every
    accepted step α, β, γ are re-estimated at the new parameters (`evidence_update`, traces of
    (JᵀJ + Λ)⁻¹ from the Schur pieces), and the next step's gain ratio compares costs under
    those. A network stops when γ, E_D and E_W
    all changed by less than ``bayes_tolerance`` (relative) over `BAYES_SETTLE_STEPS`
    consecutive accepted steps ("settled"), or on the gradient, step, damping and max_iter
    criteria; never on validation (``patience`` is unused): the networks returned are the last
    accepted, their validation MSE is reported, and ``combine="best"`` still picks the restart
    best on validation.

    Parameters
    ----------
    train, val : Problem
        Normalised data; the same K networks, any sample counts.
    seed : int
        Restart r starts from ``torch.Generator().manual_seed(seed + r)``.
    weight_decay : float
        λ of the ridge term (0: the paper's plain least squares). Must be 0 with
        ``regularisation="bayesian"``, whose evidence sets the ridge.
    callback : callable(iteration, cost (R*K,), accepted (R*K,)), optional
        Called after every iteration (tests check monotone cost on accepted steps). With
        ``regularisation="bayesian"`` it is called as ``callback(iteration, cost, accepted,
        step_cost)``: ``cost`` is β E_D + Σ α_g E_W,g at the current networks under the
        hyperparameters re-estimated there (those the next step uses), ``step_cost`` the same
        objective under the hyperparameters of the step just taken, so
        ``step_cost[t] <= cost[t - 1]`` on accepted steps (equal on rejected ones).
    combine : "best" | "average"
        With few training positions the restart chosen on a small validation set is partly
        chosen for that set's noise; the average of the restarts has lower variance (its
        squared error is never above the restarts' mean squared error, by convexity).
        ``iterations`` and ``stop_reason`` are those of the restart best on validation.
    sample_block : int
        Samples per block of the normal-equation sums (memory, not results: blocks only
        reorder a floating-point sum).
    regularisation : "early_stopping" | "bayesian"
        See above; "early_stopping" is the trainer as before the option existed, bit for bit.
    bayes_tolerance : float
        Relative change of γ, E_D and E_W under which the evidence has settled.
    """
    if combine not in COMBINE_MODES:
        raise NNError(f"combine must be one of {COMBINE_MODES}, got {combine!r}")
    if regularisation not in REGULARISATION_MODES:
        raise NNError(f"regularisation must be one of {REGULARISATION_MODES}, "
                      f"got {regularisation!r}")
    bayes = regularisation == "bayesian"
    if bayes and weight_decay != 0.0:
        raise NNError("weight_decay must be 0 with regularisation='bayesian' (the evidence "
                      f"sets the ridge per group), got {weight_decay}")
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
    if bayes:
        evidence = _Evidence.start(train, rows, hidden)
        pv = hidden * (n_in + 1)
        # The unregularised sums: the prior's terms change with α, β, so they are added anew.
        raw = _normal_equations(nets, train, sb, rows)
        # trainbr's start: γ = N at the initial parameters (α = 0 makes the update use no
        # trace), so the first prior is the initialisation's own scale (α_g = N_g / 2E_W,g:
        # prior variance = the mean square of the drawn weights). Not Foresee & Hagan's α = 0
        # first step: an unregularised Gauss–Newton step from a random start can land in a
        # large-weight basin (repetitions of a position differ only by tracker noise in the
        # inputs) whose E_W the evidence then keeps (small α), measured on the committed data.
        evidence.reestimate(torch.arange(kk), raw, nets, bayes_tolerance)
        ne = evidence.regularised(raw, nets)
    else:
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
        if bayes:
            ridge_a = evidence.ridge(act)
            delta, solved = _solve_damped(ne_a, mu_a, ridge_a[:, :pv],
                                          ridge_a[:, pv:].reshape(ne_a.g_u.shape)[..., 0])
        else:
            delta, solved = _solve_damped(ne_a, mu_a + lam)
        p = _flatten(nets_a)
        small_step = solved & (delta.norm(dim=1) < eps_step * (p.norm(dim=1) + eps_step))
        candidate = _unflatten(p + delta, hidden, n_in, n_out)
        if bayes:
            raw_new = _normal_equations(candidate, train, sb, rows_a)
            ne_new = evidence.regularised(raw_new, candidate, act)
            # L(0) − L(δ) of the quadratic model with Hessian JᵀJ + Λ: ½ δᵀ(μδ − g).
            predicted = 0.5 * (delta * (mu_a[:, None] * delta - ne_a.gradient())).sum(1)
        else:
            ne_new = _regularised(_normal_equations(candidate, train, sb, rows_a), candidate,
                                  lam)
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
        if bayes:
            raw = raw.put(act, raw_new.where(accept_a, raw.take(act)))
            step_cost = evidence.objective(ne.cost)
            moved = act[accept_a]
            if len(moved):
                evidence.reestimate(moved, raw.take(moved), _take(nets, moved), bayes_tolerance)
            # The cost and gradient under the new α, β (deterministic: unchanged networks
            # get the same numbers back).
            ne = evidence.regularised(raw, nets)
        stepped = torch.zeros(kk, dtype=torch.bool)
        stepped[act] = small_step
        for i in torch.nonzero(stepped).flatten().tolist():
            reason[i] = "step"
        blown = (mu > 1e30) & ~done & ~stepped
        for i in torch.nonzero(blown).flatten().tolist():
            reason[i] = "damping"
        if callback is not None:
            if bayes:
                callback(it, evidence.objective(ne.cost), accept.clone(), step_cost)
            else:
                callback(it, ne.cost.clone(), accept.clone())
        v = best_val.clone()
        v[act] = mse(_take(nets, act), val, rows_a, sb)
        if bayes:
            # No early stopping: the current networks are the result; validation is reported.
            best_val, best_nets = v, nets
            best_iter = torch.where(accept, torch.full_like(best_iter, it), best_iter)
            settled = (evidence.settled >= BAYES_SETTLE_STEPS) & ~done & ~stepped & ~blown
            for i in torch.nonzero(settled).flatten().tolist():
                reason[i] = "settled"
            done |= stepped | blown | settled
        else:
            better = accept & (v < best_val)
            best_val = torch.where(better, v, best_val)
            best_nets = _select(better, nets, best_nets)
            best_iter = torch.where(better, torch.full_like(best_iter, it), best_iter)
            since_best = torch.where(better, torch.zeros_like(since_best),
                                     since_best + accept.long())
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
    chosen = idx * k + torch.arange(k)  # the restart best on validation, per network
    return TrainResult(
        nets=out,
        train_mse=mse(out, train, sample_block=sb),
        val_mse=val_best,
        iterations=best_iter.reshape(restarts, k)[idx, torch.arange(k)],
        stop_reason=[reason[int(idx[j]) * k + j] for j in range(k)],
        wall_s=time.perf_counter() - t0,
        history=history,
        best_restart=idx,
        gamma=evidence.gamma.sum(1)[chosen] if bayes else None,
        n_params=evidence.n_params.sum(1)[chosen] if bayes else None,
        alpha=evidence.alpha[chosen] if bayes else None,
        beta=evidence.beta[chosen] if bayes else None,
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

