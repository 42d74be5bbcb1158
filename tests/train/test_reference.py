"""The Gaussian-process reference learner of the goal and the floor ratios it is scored by."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.train import networks as nn
from pipeline.train.errors import NNError
from pipeline.train.reference import gp_goal_predictions


def _smooth_world(k=2, positions=30, reps=5, noise=0.01, seed=0):
    """Goals = a smooth map of a 3-D context (metres) + repetition noise; the last third of the
    positions held out."""
    rng = np.random.default_rng(seed)
    ctx = rng.uniform([0.40, -0.15, -0.10], [0.55, 0.15, 0.05], (positions, 3))
    truth = np.stack([np.sin(6 * ctx[:, 0]) + 2 * ctx[:, 1] ** 2 + ctx[:, 2],
                      np.cos(4 * ctx[:, 1]) - ctx[:, 0]])[:k]  # (k, positions)
    x = np.repeat(ctx, reps, 0)[None].repeat(k, 0)  # (k, S, 3)
    clean = np.repeat(truth, reps, 1)
    goal = clean + noise * rng.standard_normal(clean.shape)
    train = np.zeros_like(goal)
    train[:, : (2 * positions // 3) * reps] = 1
    position = np.repeat(np.arange(positions), reps)[None].repeat(k, 0)
    return x, goal, clean, train, np.ones((k, 3)), position


def test_gp_recovers_a_smooth_map_to_within_the_repetition_noise():
    x, goal, clean, train, in_mask, pos = _smooth_world()
    pred = gp_goal_predictions(x, goal, train, in_mask, pos, optimizer_restarts=1)
    held = train == 0
    # Against the noise-free map at held-out positions (20 training positions in 3-D, noise
    # 0.01, so a position mean is good to 0.0045): near that, and far better than the mean.
    rms = np.sqrt(np.mean((pred - clean)[held] ** 2))
    spread = np.sqrt(np.mean((clean - clean[train > 0].mean()) ** 2))
    assert rms < 0.006
    assert rms < spread / 20
    assert np.abs(pred - clean)[held].max() < 0.02


def test_gp_is_deterministic_and_ignores_padding_inputs():
    x, goal, _, train, in_mask, pos = _smooth_world(k=1)
    padded = np.concatenate([x, np.full(x.shape[:2] + (2,), 7.0)], -1)
    mask = np.concatenate([in_mask, np.zeros((1, 2))], -1)
    a = gp_goal_predictions(x, goal, train, in_mask, pos, 1, seed=3)
    b = gp_goal_predictions(padded, goal, train, mask, pos, 1, seed=3)
    np.testing.assert_array_equal(a, b)


def test_constant_inputs_predict_the_training_mean():
    """A rest subtask's network sees one context per position set it ignores: constant inputs
    carry no information, and the GP says so."""
    x, goal, _, train, in_mask, pos = _smooth_world(k=1)
    x[:] = 0.3
    pred = gp_goal_predictions(x, goal, train, in_mask, pos)
    np.testing.assert_allclose(pred, goal[train > 0].mean(), rtol=0, atol=1e-15)


def test_bad_shapes_and_too_few_samples_are_refused():
    x, goal, _, train, in_mask, pos = _smooth_world(k=1)
    with pytest.raises(NNError, match="shapes"):
        gp_goal_predictions(x[..., 0], goal, train, in_mask, pos)
    with pytest.raises(NNError, match="in_mask"):
        gp_goal_predictions(x, goal, train, in_mask[:, :2], pos)
    with pytest.raises(NNError, match="no training samples"):
        gp_goal_predictions(x, goal, np.zeros_like(train), in_mask, pos)


def test_a_single_training_position_predicts_its_mean():
    x, goal, _, train, in_mask, pos = _smooth_world(k=1)
    one = np.zeros_like(train)
    one[0, :5] = 1  # the five repetitions of position 0
    pred = gp_goal_predictions(x, goal, one, in_mask, pos)
    np.testing.assert_allclose(pred, goal[0, :5].mean(), rtol=0, atol=1e-15)


def test_goal_error_vs_floor_ratios_match_the_half_normal_floor():
    se = np.full(400, 0.01)
    err = np.linspace(0.0, 0.04, 400)
    df = pd.DataFrame({"error_vs_position_mean": err, "mean_standard_error": se})
    out = nn.goal_error_vs_floor(df)
    assert out["n"] == 400
    assert out["median_deg"] == pytest.approx(np.rad2deg(np.median(err)))
    assert out["p95_deg"] == pytest.approx(np.rad2deg(np.quantile(err, 0.95)))
    # |N(0, s^2)|: median 0.6745 s, p95 1.96 s.
    assert out["floor_median_deg"] == pytest.approx(np.rad2deg(0.6744898 * 0.01), rel=1e-6)
    assert out["floor_p95_deg"] == pytest.approx(np.rad2deg(1.959964 * 0.01), rel=1e-6)
    assert out["ratio_median"] == pytest.approx(out["median_deg"] / out["floor_median_deg"])
    assert out["ratio_p95"] == pytest.approx(out["p95_deg"] / out["floor_p95_deg"])
