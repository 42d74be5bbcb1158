"""Bayesian regularisation of the LM trainer (MacKay 1992, Foresee & Hagan 1997, trainbr)
against the closed-form linear case, dense inverses and the trainer's invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from scipy import optimize

from pipeline.train import networks as nn
from pipeline.train.params import LMParams, TrainParams

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/train/conftest.py


def _problem(k=3, s=40, i=3, o=5, hidden=3, noise=0.1, seed=0, in_pad=0, s_pad=0, o_pad=0,
             goal_weight=1.0, n_val=0):
    """Train (and, with n_val > 0, validation) problems of one teacher network per k: the
    validation samples are more draws of the same function. Padding as in test_networks."""
    g = torch.Generator().manual_seed(seed)
    total = s + n_val
    in_mask = torch.ones(k, i, dtype=F64)
    if in_pad:
        in_mask[0, i - in_pad:] = 0
    x = torch.randn(k, total, i, generator=g, dtype=F64) * in_mask[:, None]
    teacher = nn.init_nets(k, i, o, hidden, torch.Generator().manual_seed(seed + 100), 1.5,
                           in_mask)
    y = nn.forward(teacher, x) + noise * torch.randn(k, total, o, generator=g, dtype=F64)
    ow = torch.ones(k, o, dtype=F64)
    ow[:, 0] = goal_weight
    if o_pad:
        ow[-1, o - o_pad:] = 0
    sm = torch.zeros(k, total, dtype=F64)
    sm[:, :s] = 1
    if s_pad:
        sm[-1, s - s_pad:s] = 0
    train = nn.Problem(x, y, sm, ow, in_mask)
    if not n_val:
        return train
    vm = torch.zeros(k, total, dtype=F64)
    vm[:, s:] = 1
    return train, nn.Problem(x, y, vm, ow, in_mask)


# --------------------------------------------------------------------------- the linear case


def _linear_case(groups: list[int], seed: int):
    """y = X w + noise, w's groups on different scales (so their α differ)."""
    rng = np.random.default_rng(seed)
    n, p = 80, len(groups)
    x = rng.normal(size=(n, p))
    scale = np.where(np.asarray(groups) == 0, 1.0, 0.3)
    w = rng.normal(size=p) * scale
    y = x @ w + 0.5 * rng.normal(size=n)
    return torch.as_tensor(x), torch.as_tensor(y), torch.as_tensor(groups)


def _map(x, y, groups, alpha, beta):
    """w* = argmin β‖y − Xw‖² + Σ_g α_g ‖w_g‖² and E_D, E_W (G,) there."""
    a_diag = alpha[groups]
    a = beta * x.T @ x + torch.diag(a_diag)
    w = torch.linalg.solve(a, beta * x.T @ y)
    e_d = ((y - x @ w) ** 2).sum()
    e_w = torch.stack([(w[groups == g] ** 2).sum() for g in range(len(nn.BAYES_GROUPS))])
    return w, e_d, e_w, a


def _log_evidence(theta, x, y, groups, n_groups):
    """log p(D | α, β) = Σ_g (N_g/2) log α_g + (n/2) log β − β E_D(w*) − Σ_g α_g E_W,g(w*)
    − ½ log det(βXᵀX + diag α) − (n/2) log 2π, θ = (log α_1..G, log β)."""
    alpha = torch.zeros(len(nn.BAYES_GROUPS), dtype=F64)
    alpha = torch.cat([theta[:n_groups].exp(), alpha[n_groups:]])
    beta = theta[n_groups].exp()
    _, e_d, e_w, a = _map(x, y, groups, alpha, beta)
    n = x.shape[0]
    sizes = torch.stack([(groups == g).sum() for g in range(n_groups)]).to(F64)
    return ((sizes / 2 * theta[:n_groups]).sum() + n / 2 * theta[n_groups] - beta * e_d
            - (alpha * e_w).sum() - 0.5 * torch.logdet(a) - n / 2 * math.log(2 * math.pi))


@pytest.mark.parametrize("groups", [[0] * 6, [0] * 4 + [1] * 5], ids=["one group", "two groups"])
def test_linear_reestimation_converges_to_the_evidence_maximum(groups):
    """MAP solve + `dense_evidence_update` with JᵀJ = XᵀX exactly, iterated to its fixed point,
    is the (α, β) that scipy finds maximising the log evidence directly; γ is the closed form
    Σ λ_i / (λ_i + α/β) over the eigenvalues of XᵀX (one group)."""
    x, y, g = _linear_case(groups, seed=len(groups))
    n_groups = int(g.max()) + 1
    jtj = (x.T @ x)[None]
    n = torch.tensor([float(x.shape[0])], dtype=F64)
    alpha = torch.zeros(1, 3, dtype=F64)  # Foresee & Hagan's start: α = 0, β = 1
    beta = torch.ones(1, dtype=F64)
    for _ in range(20_000):
        _, e_d, e_w, _ = _map(x, y, g, alpha[0], beta[0])
        new_alpha, new_beta, gamma = nn.dense_evidence_update(jtj, g[None], e_d[None],
                                                              e_w[None], n, alpha, beta)
        change = max(float(((new_alpha - alpha).abs() / new_alpha.clamp_min(1e-300)).max()),
                     float(((new_beta - beta).abs() / new_beta).max()))
        alpha, beta = new_alpha, new_beta
        if change < 1e-14:
            break
    else:
        pytest.fail("the re-estimation did not converge")
    assert torch.all(alpha[0, n_groups:] == 0)  # a group without parameters keeps α = 0

    def negative(theta):
        t = torch.as_tensor(theta, dtype=F64).requires_grad_(True)
        value = -_log_evidence(t, x, y, g, n_groups)
        (grad,) = torch.autograd.grad(value, t)
        return float(value.detach()), grad.numpy()

    def hessian(theta):
        return torch.autograd.functional.hessian(
            lambda t: -_log_evidence(t, x, y, g, n_groups),
            torch.as_tensor(theta, dtype=F64)).numpy()

    res = optimize.minimize(negative, np.zeros(n_groups + 1), jac=True, hess=hessian,
                            method="trust-exact", options={"gtol": 1e-10})
    assert res.success, res.message
    best = np.exp(res.x)
    np.testing.assert_allclose(alpha[0, :n_groups].numpy(), best[:n_groups], rtol=1e-6)
    np.testing.assert_allclose(float(beta[0]), best[n_groups], rtol=1e-6)

    # At the fixed point: α_g = γ_g / 2E_W,g and β = (n − γ) / 2E_D hold with the new estimates.
    _, e_d, e_w, _ = _map(x, y, g, alpha[0], beta[0])
    _, _, gamma = nn.dense_evidence_update(jtj, g[None], e_d[None], e_w[None], n, alpha, beta)
    torch.testing.assert_close(2 * alpha[0, :n_groups] * e_w[:n_groups], gamma[0, :n_groups],
                               rtol=1e-10, atol=0)
    torch.testing.assert_close(2 * beta[0] * e_d, n[0] - gamma.sum(), rtol=1e-10, atol=0)
    if n_groups == 1:
        lam = torch.linalg.eigvalsh(x.T @ x)
        closed = (lam / (lam + alpha[0, 0] / beta[0])).sum()
        torch.testing.assert_close(gamma.sum(), closed, rtol=1e-12, atol=0)
    assert 0 < float(gamma.sum()) < len(groups)


def test_evidence_update_starts_from_gamma_equal_n_and_falls_back_to_beta_one():
    """α = 0: γ_g = N_g whatever the trace (trainbr's first guess); n ≤ γ: β = 1."""
    trace = torch.tensor([[math.inf, math.nan, 0.0]], dtype=F64)
    n_params = torch.tensor([[10.0, 4.0, 0.0]], dtype=F64)
    e_w = torch.tensor([[2.0, 0.5, 0.0]], dtype=F64)
    alpha, beta, gamma = nn.evidence_update(trace, torch.tensor([3.0], dtype=F64), e_w,
                                            torch.tensor([20.0], dtype=F64), n_params,
                                            torch.zeros(1, 3, dtype=F64),
                                            torch.ones(1, dtype=F64))
    assert gamma.tolist() == [[10.0, 4.0, 0.0]]
    assert alpha.tolist() == [[2.5, 4.0, 0.0]]
    assert beta.tolist() == [1.0]  # (20 − 14) / 6
    _, beta, _ = nn.evidence_update(trace, torch.tensor([3.0], dtype=F64), e_w,
                                    torch.tensor([12.0], dtype=F64), n_params,
                                    torch.zeros(1, 3, dtype=F64), torch.ones(1, dtype=F64))
    assert beta.tolist() == [1.0]  # n − γ = −2: the fallback


# --------------------------------------------------------------------------- traces


@pytest.mark.parametrize("seed,in_pad,s_pad,o_pad,goal_weight",
                         [(0, 0, 0, 0, 1.0), (1, 1, 7, 2, 50.0), (2, 2, 3, 4, 3.0)])
def test_schur_traces_equal_the_dense_inverse_block_traces(seed, in_pad, s_pad, o_pad,
                                                           goal_weight):
    """tr_g((JᵀJ + Λ)⁻¹) from the Schur pieces = the block traces of the dense inverse from
    ``torch.func.jacrev`` Jacobians, per hidden parameter, per output row and per group, on a
    padded batch; and the γ the trainer derives from them is the dense `evidence_update`'s."""
    hidden = 4
    pb = _problem(k=3, s=30, seed=seed, in_pad=in_pad, s_pad=s_pad, o_pad=o_pad,
                  goal_weight=goal_weight)
    nets = nn.init_nets(3, 3, 5, hidden, torch.Generator().manual_seed(seed + 1), 0.7,
                        pb.in_mask)
    g = torch.Generator().manual_seed(seed + 2)
    alpha = 0.05 + torch.rand(3, 3, generator=g, dtype=F64)
    beta = 0.5 + torch.rand(3, generator=g, dtype=F64)
    groups = nn.parameter_groups(pb.in_mask, pb.out_weight, hidden)
    onehot = (groups[..., None] == torch.arange(3)).to(F64)
    pad = (groups < 0).to(F64)
    ridge = torch.einsum("kpg,kg->kp", onehot, alpha / beta[:, None]) + pad
    ne = nn._normal_equations(nets, pb)
    pv = hidden * 4
    diag_v, trace_u, ok = nn._inverse_traces(ne, ridge[:, :pv], ridge[:, pv:].reshape(3, 5, -1)[
        ..., 0])
    assert bool(ok.all())

    jac, _ = nn.dense_jacobian(nets, pb)
    jtj = jac.transpose(1, 2) @ jac
    h_inv = torch.linalg.inv(jtj + torch.diag_embed(ridge))
    dense_diag = torch.diagonal(h_inv, dim1=1, dim2=2)
    torch.testing.assert_close(diag_v, dense_diag[:, :pv], rtol=1e-9, atol=1e-12)
    dense_u = dense_diag[:, pv:].reshape(3, 5, hidden + 1).sum(-1)
    torch.testing.assert_close(trace_u, dense_u, rtol=1e-9, atol=1e-12)
    traces, ok = nn.group_traces(ne, groups, ridge)
    torch.testing.assert_close(traces, torch.einsum("kp,kpg->kg", dense_diag, onehot),
                               rtol=1e-9, atol=1e-12)

    # The count of real parameters: padded inputs' weights and padded outputs' rows are out.
    n_in = pb.in_mask.sum(1)
    n_out = (pb.out_weight > 0).sum(1).to(F64)
    np.testing.assert_array_equal(onehot.sum(1).numpy(), torch.stack(
        [hidden * (n_in + 1), torch.full((3,), hidden + 1.0, dtype=F64),
         (hidden + 1) * (n_out - 1)], 1).numpy())

    e_d = 2 * ne.cost
    e_w = torch.einsum("kp,kpg->kg", nn._flatten(nets) ** 2, onehot)
    n = pb.sample_mask.sum(1) * n_out
    fast = nn.evidence_update(traces / beta[:, None], e_d, e_w, n, onehot.sum(1), alpha, beta)
    dense = nn.dense_evidence_update(jtj, groups, e_d, e_w, n, alpha, beta)
    for a, b in zip(fast, dense, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- the trainer


def test_bayesian_training_settles_with_gamma_inside_the_parameter_count():
    """γ ∈ (0, N]; within one α, β the objective never rises on an accepted step (and a
    rejected one leaves it); after every re-estimation β E_D + Σ α_g E_W,g = n/2 exactly (the
    updates make β E_D = (n − γ)/2 and α_g E_W,g = γ_g/2), so that is all "overall" can say;
    no network stops on validation."""
    train, val = _problem(k=3, s=60, noise=0.1, seed=3, n_val=200, o_pad=2, s_pad=10)
    records: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def cb(it, cost, accepted, step_cost):
        records.append((cost, accepted, step_cost))

    res = nn.train_lm(train, val, hidden=6, seed=1, restarts=1, max_iter=400,
                      regularisation="bayesian", callback=cb)
    cost = torch.stack([r[0] for r in records])
    acc = torch.stack([r[1] for r in records])
    step = torch.stack([r[2] for r in records])
    assert bool(acc.any(0).all())
    assert torch.all(step[1:][acc[1:]] <= cost[:-1][acc[1:]])
    assert torch.all(step[1:][~acc[1:]] == cost[:-1][~acc[1:]])
    n = train.sample_mask.sum(1) * (train.out_weight > 0).sum(1)
    reestimated = acc.cumsum(0) > 0
    torch.testing.assert_close(cost[reestimated],
                               (n / 2).expand_as(cost)[reestimated], rtol=1e-10, atol=0)

    n_real = torch.tensor([6 * 4 + 7 * 5, 6 * 4 + 7 * 5, 6 * 4 + 7 * 3], dtype=F64)
    assert torch.equal(res.n_params, n_real)
    assert torch.all(res.gamma > 0) and torch.all(res.gamma <= res.n_params)
    assert torch.all(res.alpha > 0) and torch.all(res.beta > 0)
    assert res.alpha.shape == (3, 3)
    assert set(res.stop_reason) <= {"settled", "gradient", "step", "damping", "max_iter"}
    assert "settled" in res.stop_reason
    torch.testing.assert_close(nn.mse(res.nets, val), res.val_mse)
    # The effective noise precision 2β of the normalised targets is about 1/σ² (σ = 0.1).
    assert torch.all((2 * res.beta > 0.5 / 0.1**2) & (2 * res.beta < 2 / 0.1**2))


def test_a_settled_network_is_a_fixed_point_of_the_dense_evidence_update():
    """The trainer's wiring: at the returned parameters, one more re-estimation from a dense
    ``jacrev`` JᵀJ with the returned α, β gives back α, β, γ within the settling tolerance,
    and the regularised gradient Jᵀε + Λp is ~0 there (the MAP of the settled prior)."""
    hidden, tol = 5, 1e-6
    train, val = _problem(k=2, s=50, noise=0.1, seed=8, n_val=100, goal_weight=20.0, in_pad=1)
    res = nn.train_lm(train, val, hidden=hidden, seed=0, restarts=1, max_iter=1000,
                      regularisation="bayesian", bayes_tolerance=tol)
    assert res.stop_reason == ["settled", "settled"]
    pb = train.compact()
    jac, eps = nn.dense_jacobian(res.nets, pb)
    groups = nn.parameter_groups(pb.in_mask, pb.out_weight, hidden)
    onehot = (groups[..., None] == torch.arange(3)).to(F64)
    p = nn._flatten(res.nets)
    e_w = torch.einsum("kp,kpg->kg", p**2, onehot)
    n = pb.sample_mask.sum(1) * (pb.out_weight > 0).sum(1)
    alpha, beta, gamma = nn.dense_evidence_update(jac.transpose(1, 2) @ jac, groups,
                                                  (eps**2).sum(1), e_w, n, res.alpha, res.beta)
    torch.testing.assert_close(gamma.sum(1), res.gamma, rtol=50 * tol, atol=0)
    torch.testing.assert_close(alpha, res.alpha, rtol=50 * tol, atol=0)
    torch.testing.assert_close(beta, res.beta, rtol=50 * tol, atol=0)
    ridge = torch.einsum("kpg,kg->kp", onehot, res.alpha / res.beta[:, None])
    grad = (jac.transpose(1, 2) @ eps[..., None])[..., 0] + ridge * p
    assert float(grad.abs().max()) < 1e-3 * float((jac.transpose(1, 2) @ eps[..., None]).abs()
                                                   .max().clamp_min(1.0))


def test_padding_never_changes_a_bayesian_network(monkeypatch):
    """The same networks, started from the same real parameters, with padded inputs, outputs
    and samples added: the same fit, γ, α and β (padding is in no prior group and in no n)."""
    train, val = _problem(k=2, s=40, i=3, o=4, noise=0.1, seed=2, n_val=60)
    g = torch.Generator().manual_seed(7)

    def pad(pb: nn.Problem) -> nn.Problem:
        k, s, _ = pb.x.shape
        extra = 5  # padded samples, with garbage under the zero mask
        x = torch.cat([pb.x, torch.randn(k, s, 2, generator=g, dtype=F64)], -1)
        x = torch.cat([x, torch.randn(k, extra, 5, generator=g, dtype=F64)], 1)
        y = torch.cat([pb.y, torch.randn(k, s, 1, generator=g, dtype=F64)], -1)
        y = torch.cat([y, torch.randn(k, extra, 5, generator=g, dtype=F64)], 1)
        sm = torch.cat([pb.sample_mask, torch.zeros(k, extra, dtype=F64)], 1)
        return nn.Problem(x * torch.cat([pb.in_mask, torch.zeros(k, 2, dtype=F64)], -1)[:, None],
                          y, sm, torch.cat([pb.out_weight, torch.zeros(k, 1, dtype=F64)], -1),
                          torch.cat([pb.in_mask, torch.zeros(k, 2, dtype=F64)], -1))

    real_init = nn.init_nets

    def same_real_init(k, n_in, n_out, hidden, generator, scale=0.5, in_mask=None):
        """The narrow networks' draw, zero-padded to the wide shape."""
        w1, b1, w2, b2 = real_init(k, 3, 4, hidden, generator, scale, None)
        return nn.Nets(torch.nn.functional.pad(w1, (0, n_in - 3)), b1,
                       torch.nn.functional.pad(w2, (0, 0, 0, n_out - 4)),
                       torch.nn.functional.pad(b2, (0, n_out - 4)))

    monkeypatch.setattr(nn, "init_nets", same_real_init)
    args = dict(hidden=3, seed=4, restarts=2, max_iter=150, regularisation="bayesian")
    narrow = nn.train_lm(train, val, **args)
    wide = nn.train_lm(pad(train), pad(val), **args)
    torch.testing.assert_close(wide.nets.W1[..., :3], narrow.nets.W1, rtol=1e-7, atol=1e-9)
    assert torch.all(wide.nets.W1[..., 3:] == 0)
    torch.testing.assert_close(wide.nets.W2[:, :4], narrow.nets.W2, rtol=1e-7, atol=1e-9)
    for name in ("val_mse", "train_mse", "gamma", "n_params", "alpha", "beta"):
        torch.testing.assert_close(getattr(wide, name), getattr(narrow, name), rtol=1e-7,
                                   atol=0, msg=name)
    assert wide.stop_reason == narrow.stop_reason


def test_bayesian_training_is_deterministic_and_keeps_both_combine_modes():
    """Bit for bit for a seed; ``best`` keeps the restart best on validation, ``average`` the
    mean of the same final restarts (``combine`` changes only what is returned)."""
    train, val = _problem(k=2, s=30, noise=0.2, seed=5, n_val=100)
    args = dict(hidden=4, max_iter=120, regularisation="bayesian")
    a = nn.train_lm(train, val, seed=9, restarts=3, **args)
    b = nn.train_lm(train, val, seed=9, restarts=3, **args)
    assert all(torch.equal(x, y) for x, y in zip(a.nets, b.nets, strict=True))
    assert torch.equal(a.gamma, b.gamma) and torch.equal(a.alpha, b.alpha)
    c = nn.train_lm(train, val, seed=10, restarts=3, **args)
    assert not torch.equal(a.nets.W1, c.nets.W1)

    # Each restart trained alone is the same run up to rounding (a batch of 3 sums in another
    # order), so the restart kept is the one best on validation.
    singles = [nn.train_lm(train, val, seed=9 + r, restarts=1, **args) for r in range(3)]
    single_val = torch.stack([s.val_mse for s in singles])  # (R, K)
    torch.testing.assert_close(a.val_mse, single_val.min(0).values, rtol=1e-4, atol=0)
    assert torch.equal(a.best_restart, single_val.argmin(0))
    torch.testing.assert_close(nn.mse(a.nets, val), a.val_mse)

    avg = nn.train_lm(train, val, seed=9, restarts=3, combine="average", **args)
    torch.testing.assert_close(nn.mse(avg.nets, val), avg.val_mse)
    m = 4
    for j in range(2):  # the best restart is one block of the average's hidden units
        r = int(a.best_restart[j])
        assert torch.equal(avg.nets.W1[j, r * m:(r + 1) * m], a.nets.W1[j])
        assert torch.equal(avg.nets.b1[j, r * m:(r + 1) * m], a.nets.b1[j])
        torch.testing.assert_close(3 * avg.nets.W2[j, :, r * m:(r + 1) * m], a.nets.W2[j],
                                   rtol=1e-14, atol=1e-15)
    assert torch.equal(avg.gamma, a.gamma)  # γ, α, β: the restart best on validation


def test_early_stopping_is_the_default_and_unchanged():
    train, val = _problem(k=2, s=30, noise=0.2, seed=6, n_val=60, o_pad=1)
    default = nn.train_lm(train, val, hidden=4, seed=0, restarts=2, max_iter=60, patience=5)
    explicit = nn.train_lm(train, val, hidden=4, seed=0, restarts=2, max_iter=60, patience=5,
                           regularisation="early_stopping", bayes_tolerance=0.5)
    assert all(torch.equal(x, y) for x, y in zip(default.nets, explicit.nets, strict=True))
    assert torch.equal(default.val_mse, explicit.val_mse)
    assert default.stop_reason == explicit.stop_reason
    assert default.gamma is None and default.alpha is None and default.beta is None


def test_the_trainer_refuses_unknown_modes_and_a_second_regulariser():
    train = _problem(k=1, s=10)
    with pytest.raises(nn.NNError, match="regularisation"):
        nn.train_lm(train, train, hidden=2, seed=0, max_iter=1, regularisation="dropout")
    with pytest.raises(nn.NNError, match="weight_decay"):
        nn.train_lm(train, train, hidden=2, seed=0, max_iter=1, regularisation="bayesian",
                    weight_decay=0.1)


# --------------------------------------------------------------------------- params


def test_params_regularisation_is_validated():
    assert LMParams().regularisation == "early_stopping"
    assert LMParams(regularisation="bayesian").regularisation == "bayesian"
    with pytest.raises(ValidationError, match="regularisation"):
        TrainParams.model_validate({"lm": {"regularisation": "bogus"}})
    with pytest.raises(ValidationError, match="weight_decay"):
        LMParams(regularisation="bayesian", weight_decay=0.1)
    with pytest.raises(ValidationError, match="bayes_tolerance"):
        LMParams(bayes_tolerance=0.0)


def test_committed_params_keep_early_stopping():
    from pipeline.cli import load_all_params
    from tests.helpers.repo import ROOT

    lm = load_all_params(ROOT / "params.yaml").train.lm
    assert lm.regularisation == "early_stopping"
