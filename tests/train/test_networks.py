"""Networks and the Levenberg–Marquardt trainer (paper eqs 13–18) against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.train import networks as nn

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/train/conftest.py


def _problem(k=3, s=40, i=3, o=5, hidden=4, noise=0.01, seed=0, in_pad=0, s_pad=0, o_pad=0):
    g = torch.Generator().manual_seed(seed)
    in_mask = torch.ones(k, i, dtype=F64)
    if in_pad:
        in_mask[0, i - in_pad:] = 0
    x = torch.randn(k, s, i, generator=g, dtype=F64) * in_mask[:, None]
    teacher = nn.init_nets(k, i, o, hidden, torch.Generator().manual_seed(seed + 100), 1.5,
                           in_mask)
    y = nn.forward(teacher, x) + noise * torch.randn(k, s, o, generator=g, dtype=F64)
    sm = torch.ones(k, s, dtype=F64)
    if s_pad:
        sm[-1, s - s_pad:] = 0
    ow = torch.ones(k, o, dtype=F64)
    if o_pad:
        ow[-1, o - o_pad:] = 0
    return nn.Problem(x, y, sm, ow, in_mask), teacher


def test_forward_is_the_two_layer_network_of_figure_4():
    nets = nn.init_nets(2, 3, 4, 5, torch.Generator().manual_seed(1), 1.0)
    x = torch.randn(2, 7, 3, dtype=F64)
    for k in range(2):
        manual = torch.sigmoid(x[k] @ nets.W1[k].T + nets.b1[k]) @ nets.W2[k].T + nets.b2[k]
        torch.testing.assert_close(nn.forward(nets, x)[k], manual, rtol=0, atol=1e-14)


@settings(max_examples=15, deadline=None)
@given(mu=st.floats(1e-4, 1e2), seed=st.integers(0, 1000), in_pad=st.integers(0, 2),
       s_pad=st.integers(0, 10), o_pad=st.integers(0, 3), goal_w=st.floats(0.5, 5.0))
def test_schur_step_equals_dense_jacobian_normal_equations(mu, seed, in_pad, s_pad, o_pad,
                                                           goal_w):
    """Eqs 17–18 solved through the Schur complement = the dense jacrev solve."""
    pb, _ = _problem(seed=seed, in_pad=in_pad, s_pad=s_pad, o_pad=o_pad)
    ow = pb.out_weight.clone()
    ow[:, 0] *= goal_w
    pb = nn.Problem(pb.x, pb.y, pb.sample_mask, ow, pb.in_mask)
    nets = nn.init_nets(3, 3, 5, 4, torch.Generator().manual_seed(seed + 1), 0.7, pb.in_mask)
    mu_t = torch.full((3,), mu, dtype=F64)
    _, fast = nn.lm_step(nets, pb, mu_t)
    dense = nn.dense_lm_step(nets, pb, mu_t)
    scale = dense.abs().max().item()
    # Two exact solves differ by roundoff times cond(J^T J + mu I), which grows like 1/mu.
    assert (fast - dense).abs().max().item() <= 1e-7 * max(scale, 1.0) * max(1.0, 1e-2 / mu)


def test_lm_recovers_a_noise_free_sigmoid_fit_exactly():
    """Zero-residual least squares: y = a σ(w x + b) + c from nearby parameters."""
    x = torch.linspace(-2, 2, 50, dtype=F64).reshape(1, 50, 1)
    true = nn.Nets(torch.tensor([[[1.7]]], dtype=F64), torch.tensor([[0.3]], dtype=F64),
                   torch.tensor([[[2.5]]], dtype=F64), torch.tensor([[-0.4]], dtype=F64))
    y = nn.forward(true, x)
    pb = nn.Problem(x, y, torch.ones(1, 50, dtype=F64), torch.ones(1, 1, dtype=F64),
                    torch.ones(1, 1, dtype=F64))
    res = nn.train_lm(pb, pb, hidden=1, seed=4, restarts=4, max_iter=500, patience=500,
                      init_scale=1.0)
    assert float(res.train_mse[0]) < 1e-20
    # A 1-unit network is identifiable up to the sigmoid's symmetry σ(−z) = 1 − σ(z).
    w1, b1, w2, b2 = (float(t.flatten()[0]) for t in res.nets)
    if w1 < 0:
        w1, b1, w2, b2 = -w1, -b1, -w2, b2 + w2
    np.testing.assert_allclose([w1, b1, w2, b2], [1.7, 0.3, 2.5, -0.4], atol=1e-7)


def test_lm_reaches_a_least_squares_optimum():
    """At the optimum the output layer is the linear least-squares solution given the hidden
    layer, the gradient Jᵀε vanishes, and the cost is no worse than the generating network's."""
    pb, teacher = _problem(k=2, s=60, hidden=3, noise=0.05, seed=3)
    res = nn.train_lm(pb, pb, hidden=3, seed=11, restarts=4, max_iter=2000, patience=2000,
                      eps_grad=1e-12, eps_step=1e-14)
    teacher_mse = nn.mse(teacher, pb)
    assert torch.all(res.train_mse <= teacher_mse * (1 + 1e-9))
    a = nn.hidden_activations(res.nets, pb.x)
    a_t = torch.cat([a, torch.ones_like(a[..., :1])], -1)
    for k in range(2):
        u = torch.linalg.lstsq(a_t[k], pb.y[k]).solution.T  # (O, M+1)
        torch.testing.assert_close(res.nets.W2[k], u[:, :-1], rtol=0, atol=1e-6)
        torch.testing.assert_close(res.nets.b2[k], u[:, -1], rtol=0, atol=1e-6)
    eps = nn.weighted_residuals(res.nets, pb)
    assert float(eps.pow(2).sum()) > 0  # noisy data: a genuine least-squares problem


def test_lm_cost_decreases_monotonically_on_accepted_steps():
    pb, _ = _problem(k=2, s=50, hidden=4, noise=0.05, seed=7)
    costs: list[torch.Tensor] = []
    accepted: list[torch.Tensor] = []

    def cb(it, cost, acc):
        costs.append(cost)
        accepted.append(acc)

    nn.train_lm(pb, pb, hidden=4, seed=2, restarts=1, max_iter=80, patience=1000, callback=cb)
    c = torch.stack(costs)  # (iterations, K), after each iteration
    acc = torch.stack(accepted)
    cur, prev, acc = c[1:], c[:-1], acc[1:]
    assert bool(acc.any(0).all())
    assert torch.all(cur[acc] < prev[acc])
    assert torch.all(cur[~acc] == prev[~acc])  # a rejected step leaves the network unchanged
    assert torch.all(c[-1] < 0.2 * c[0])


def test_retraining_reproduces_the_weights_bit_for_bit():
    pb, _ = _problem(seed=5)
    a = nn.train_lm(pb, pb, hidden=4, seed=9, restarts=2, max_iter=40)
    b = nn.train_lm(pb, pb, hidden=4, seed=9, restarts=2, max_iter=40)
    assert all(torch.equal(x, y) for x, y in zip(a.nets, b.nets, strict=True))
    c = nn.train_lm(pb, pb, hidden=4, seed=10, restarts=2, max_iter=40)
    assert not torch.equal(a.nets.W1, c.nets.W1)


def test_early_stopping_keeps_the_best_validation_parameters():
    pb, _ = _problem(k=2, s=12, hidden=2, noise=0.3, seed=1)  # few noisy samples: overfits
    val, _ = _problem(k=2, s=200, hidden=2, noise=0.0, seed=1)
    res = nn.train_lm(pb, val, hidden=8, seed=0, restarts=1, max_iter=300, patience=5)
    torch.testing.assert_close(nn.mse(res.nets, val), res.val_mse)
    assert min(h[3] for h in res.history) == pytest.approx(float(res.val_mse.mean()))
    assert "early_stop" in res.stop_reason


def test_padding_does_not_change_a_network():
    pb, _ = _problem(k=2, s=30, i=3, o=4, seed=2)
    wide = nn.Problem(torch.cat([pb.x, torch.zeros(2, 30, 2, dtype=F64)], -1),
                      torch.cat([pb.y, torch.randn(2, 30, 1, dtype=F64)], -1),
                      pb.sample_mask, torch.cat([pb.out_weight, torch.zeros(2, 1, dtype=F64)], -1),
                      torch.cat([pb.in_mask, torch.zeros(2, 2, dtype=F64)], -1))
    narrow = nn.train_lm(pb, pb, hidden=3, seed=1, restarts=1, max_iter=30)
    padded = nn.train_lm(wide, wide, hidden=3, seed=1, restarts=1, max_iter=30)
    # Different random draws (shapes differ) -> compare the fitted function, not the weights.
    assert torch.all(padded.nets.W1[:, :, 3:] == 0)
    assert torch.all(padded.train_mse < 2 * narrow.train_mse + 1e-3)


def test_adam_trains_the_same_networks():
    pb, _ = _problem(k=2, s=40, hidden=3, noise=0.01, seed=4)
    res = nn.train_adam(pb, pb, hidden=4, seed=0, lr=0.02, max_epochs=400, patience=400)
    start = nn.mse(nn.init_nets(2, 3, 5, 4, torch.Generator().manual_seed(0), 0.5, pb.in_mask),
                   pb)
    assert torch.all(res.val_mse < 0.5 * start)


def test_scaling_is_masked_and_floors_constant_inputs():
    x = torch.tensor([[[0.0, -0.32], [2.0, -0.32], [4.0, -0.3201], [100.0, 5.0]]], dtype=F64)
    y = torch.tensor([[[1.0], [3.0], [5.0], [99.0]]], dtype=F64)
    sm = torch.tensor([[1.0, 1.0, 1.0, 0.0]], dtype=F64)  # the outlier is padding
    sc = nn.fit_scaling(x, y, sm, torch.ones(1, 2, dtype=F64), torch.ones(1, 1, dtype=F64))
    torch.testing.assert_close(sc.x_mean[0, 0], torch.tensor(2.0, dtype=F64))
    torch.testing.assert_close(sc.x_std[0, 0], torch.tensor(np.sqrt(8 / 3), dtype=F64))
    assert float(sc.x_std[0, 1]) == 1.0  # table height: spread < MIN_INPUT_STD
    torch.testing.assert_close(sc.y_inverse(sc.y(y)), y)


def test_problem_rejects_non_finite_and_mismatched_data():
    pb, _ = _problem()
    bad = pb.x.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(nn.NNError, match="NaN"):
        nn.Problem(bad, pb.y, pb.sample_mask, pb.out_weight, pb.in_mask)
    with pytest.raises(nn.NNError, match="sample_mask"):
        nn.Problem(pb.x, pb.y, pb.sample_mask[:, :5], pb.out_weight, pb.in_mask)


# --------------------------------------------------------------------------- restart averaging


def _random_nets(n, hidden, i, o, seed):
    return nn.init_nets(n, i, o, hidden, torch.Generator().manual_seed(seed), 1.0,
                        torch.ones(n, i, dtype=F64))


@settings(max_examples=25, deadline=None)
@given(r=st.integers(1, 5), k=st.integers(1, 4), hidden=st.integers(1, 6),
       i=st.integers(1, 4), o=st.integers(1, 5), seed=st.integers(0, 10_000))
def test_average_of_restarts_is_one_two_layer_network_of_their_mean(r, k, hidden, i, o, seed):
    nets = _random_nets(r * k, hidden, i, o, seed)
    x = torch.randn(k, 7, i, generator=torch.Generator().manual_seed(seed + 1), dtype=F64)
    avg = nn.average_restarts(nets, r)
    assert avg.W1.shape == (k, r * hidden, i) and avg.W2.shape == (k, o, r * hidden)
    per_restart = nn.forward(nets, x.repeat(r, 1, 1)).reshape(r, k, 7, o)
    torch.testing.assert_close(nn.forward(avg, x), per_restart.mean(0), rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(r=st.integers(2, 5), seed=st.integers(0, 10_000))
def test_averaged_restarts_never_score_worse_than_the_restarts_mean(r, seed):
    pb, _ = _problem(k=3, s=30, seed=seed % 50)
    nets = _random_nets(r * 3, 4, 3, 5, seed)
    individual = nn.mse(nets, pb.repeat(r)).reshape(r, 3)
    # Squared error is convex in the prediction: the mean prediction's error is at most the
    # mean of the errors (Jensen).
    assert torch.all(nn.mse(nn.average_restarts(nets, r), pb) <= individual.mean(0) + 1e-12)


def test_lm_average_combine_keeps_every_restart_and_reports_its_validation_loss():
    pb, _ = _problem(k=2, s=16, hidden=2, noise=0.3, seed=3)
    val, _ = _problem(k=2, s=200, hidden=2, noise=0.0, seed=3)
    best = nn.train_lm(pb, val, hidden=4, seed=0, restarts=3, max_iter=60, patience=5)
    avg = nn.train_lm(pb, val, hidden=4, seed=0, restarts=3, max_iter=60, patience=5,
                      combine="average")
    assert best.nets.W1.shape[1] == 4 and avg.nets.W1.shape[1] == 12
    torch.testing.assert_close(nn.mse(avg.nets, val), avg.val_mse)
    assert avg.history[-1][3] == pytest.approx(float(avg.val_mse.mean()))
    again = nn.train_lm(pb, val, hidden=4, seed=0, restarts=3, max_iter=60, patience=5,
                        combine="average")
    assert all(torch.equal(a, b) for a, b in zip(avg.nets, again.nets, strict=True))
    with pytest.raises(nn.NNError, match="combine"):
        nn.train_lm(pb, val, hidden=4, seed=0, restarts=1, max_iter=1, combine="median")
    with pytest.raises(nn.NNError, match="restarts"):
        nn.average_restarts(avg.nets, 5)


# --------------------------------------------------------------------------- goal-error floors


def test_half_normal_quantile_matches_the_closed_form_and_a_sampled_mixture():
    for q, z in ((0.5, 0.6744897501960817), (0.95, 1.959963984540054)):
        assert nn.half_normal_quantile(np.array([0.3]), q) == pytest.approx(z * 0.3, rel=1e-9)
    scales = np.array([0.1, 0.1, 0.5, 2.0, np.nan])
    sample = np.abs(np.random.default_rng(0).normal(size=(400_000, 4)) * scales[:4]).ravel()
    assert nn.half_normal_quantile(scales, 0.95) == pytest.approx(np.quantile(sample, 0.95),
                                                                 rel=0.01)
    assert np.isnan(nn.half_normal_quantile(np.array([np.nan]), 0.5))
    assert nn.half_normal_quantile(np.zeros(3), 0.95) == 0.0
    with pytest.raises(nn.NNError, match="quantile"):
        nn.half_normal_quantile(scales, 1.0)


def test_goal_errors_against_demonstrations_position_means_and_the_noise_floors():
    g = torch.tensor([0.10, 0.13, 0.16, 0.50, 0.50, 0.53], dtype=F64)  # 2 positions x 3 reps
    pred = torch.tensor([0.12] * 3 + [0.55] * 3, dtype=F64)
    s = len(g)
    y = torch.zeros(1, s, 2, dtype=F64)
    y[0, :, 0] = g
    data = nn.NetworkData(
        keys=[("1-1", "sAA")], x=torch.zeros(1, s, 1, dtype=F64), y=y,
        in_mask=torch.ones(1, 1, dtype=F64), out_mask=torch.ones(1, 2, dtype=F64),
        sample_mask=torch.ones(1, s, dtype=F64), part=torch.full((1, s), 2),
        trial_ids=[[f"t{j}" for j in range(s)]], q0=torch.zeros(1, s, dtype=F64),
        scale=torch.ones(1, s, dtype=F64), n_in=[1], n_out=[2],
        position=torch.tensor([[0, 0, 0, 1, 1, 1]]))
    p = torch.zeros(1, s, 2, dtype=F64)
    p[0, :, 0] = pred
    df = nn.goal_errors(data, p, part=2)
    np.testing.assert_allclose(df["error"], (pred - g).abs().numpy(), atol=1e-15)
    np.testing.assert_allclose(df["error_vs_position_mean"], [0.01] * 3 + [0.04] * 3, atol=1e-12)
    # Leave-one-out: sample 0 against the mean of 0.13 and 0.16.
    assert df["repetition_floor"][0] == pytest.approx(0.045)
    np.testing.assert_allclose(df["noise_floor"], df["repetition_floor"] * np.sqrt(2 / 3))
    np.testing.assert_allclose(df["mean_standard_error"][:3], [0.03 / np.sqrt(3)] * 3)


@settings(max_examples=20, deadline=None)
@given(s=st.integers(1, 90), block=st.integers(1, 40), seed=st.integers(0, 1000),
       s_pad=st.integers(0, 10))
def test_blocked_normal_equations_are_the_single_pass_sums(s, block, seed, s_pad):
    """Summing JᵀJ and Jᵀε over sample blocks is the same sum, only reordered; one block is
    the single pass bit for bit."""
    pb, _ = _problem(s=s, seed=seed, s_pad=min(s_pad, s - 1))
    nets = nn.init_nets(3, 3, 5, 4, torch.Generator().manual_seed(seed + 7), 0.7, pb.in_mask)
    whole = nn._normal_equations(nets, pb, sample_block=s)
    blocked = nn._normal_equations(nets, pb, sample_block=block)
    for name in nn._Normal._FIELDS:
        a, b = getattr(whole, name), getattr(blocked, name)
        torch.testing.assert_close(b, a, rtol=1e-12, atol=1e-12 * max(a.abs().max().item(), 1))
    once = nn._normal_equations(nets, pb, sample_block=s + block)
    for name in nn._Normal._FIELDS:
        assert torch.equal(getattr(once, name), getattr(whole, name)), name


def test_normal_equations_never_hold_more_samples_than_a_block(monkeypatch):
    """Memory is flat in the dataset size: every per-sample intermediate spans one block."""
    pb, _ = _problem(s=1000)
    nets = nn.init_nets(3, 3, 5, 4, torch.Generator().manual_seed(3), 0.7, pb.in_mask)
    spans = []
    real = nn._sample_sums

    def spy(nets_, problem, rows, start, stop):
        spans.append(stop - start)
        return real(nets_, problem, rows, start, stop)

    monkeypatch.setattr(nn, "_sample_sums", spy)
    nn._normal_equations(nets, pb, sample_block=128)
    assert max(spans) == 128 and sum(spans) == 1000 and len(spans) == 8


def test_training_with_small_blocks_reaches_the_same_networks():
    """Blocks reorder float sums only: 40 LM iterations agree to rounding."""
    pb, _ = _problem(s=60, seed=5)
    val, _ = _problem(s=20, seed=6)
    a = nn.train_lm(pb, val, hidden=4, seed=9, restarts=2, max_iter=40, patience=1000)
    b = nn.train_lm(pb, val, hidden=4, seed=9, restarts=2, max_iter=40, patience=1000,
                    sample_block=16)
    torch.testing.assert_close(b.val_mse, a.val_mse, rtol=1e-6, atol=1e-12)
    for ta, tb in zip(a.nets, b.nets, strict=True):
        torch.testing.assert_close(tb, ta, rtol=1e-5, atol=1e-7)


def test_sample_block_must_be_positive():
    pb, _ = _problem(s=10)
    nets = nn.init_nets(3, 3, 5, 4, torch.Generator().manual_seed(3), 0.7, pb.in_mask)
    with pytest.raises(nn.NNError, match="sample_block"):
        nn._normal_equations(nets, pb, sample_block=0)


def test_rows_share_one_copy_of_the_data_bit_for_bit():
    """Restarts read their network's row instead of a repeated copy: the same numbers."""
    pb, _ = _problem(s=50, seed=8, s_pad=5)
    r, k = 3, pb.x.shape[0]
    nets = nn.init_nets(r * k, 3, 5, 4, torch.Generator().manual_seed(8), 0.7,
                        pb.in_mask.repeat(r, 1))
    rows = torch.arange(r * k) % k
    copied = nn._normal_equations(nets, pb.repeat(r), 16)
    shared = nn._normal_equations(nets, pb, 16, rows)
    for name in nn._Normal._FIELDS:
        assert torch.equal(getattr(shared, name), getattr(copied, name)), name
    assert torch.equal(nn.mse(nets, pb, rows), nn.mse(nets, pb.repeat(r)))
    torch.testing.assert_close(nn.mse(nets, pb, rows, 7), nn.mse(nets, pb.repeat(r)),
                               rtol=1e-13, atol=0)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 1000), drop=st.floats(0.0, 0.9))
def test_compact_problem_has_the_same_losses_without_the_masked_samples(seed, drop):
    """A part's problem, compacted: each network keeps exactly its real samples, in order,
    and every loss and normal-equation sum is the same up to rounding."""
    pb, _ = _problem(s=40, seed=seed)
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(pb.sample_mask.shape, generator=g, dtype=F64) >= drop).to(F64)
    mask[:, 0] = 1
    pb = nn.Problem(pb.x, pb.y, mask, pb.out_weight, pb.in_mask)
    small = pb.compact()
    assert small.x.shape[1] == int(mask.sum(1).max())
    for k in range(mask.shape[0]):
        real = mask[k] > 0
        n = int(real.sum())
        assert torch.equal(small.x[k, :n], pb.x[k, real])
        assert torch.equal(small.y[k, :n], pb.y[k, real])
        assert small.sample_mask[k, :n].eq(1).all() and small.sample_mask[k, n:].eq(0).all()
    nets = nn.init_nets(3, 3, 5, 4, torch.Generator().manual_seed(seed), 0.7, pb.in_mask)
    torch.testing.assert_close(nn.mse(nets, small), nn.mse(nets, pb), rtol=1e-13, atol=0)
    a, b = nn._normal_equations(nets, pb), nn._normal_equations(nets, small)
    for name in nn._Normal._FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        torch.testing.assert_close(y, x, rtol=1e-12, atol=1e-12 * max(x.abs().max().item(), 1))
