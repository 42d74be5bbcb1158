"""A reference learner for the goal networks: Gaussian-process regression of the goal angle.

Issue 16 asks the networks for a goal error against the position mean within 1.25 x the floor
a predictor that knew each position's true mean goal would make. Whether that is a property of
the networks or of the data (a few dozen training positions of a nonlinear map, each seen
through five noisy repetitions) is answered here by a different, well-understood learner on the
same split, scored by the same code (`networks.goal_errors`): per (subtask, joint) a GP with a
constant x anisotropic RBF kernel plus white noise, hyperparameters by maximum marginal
likelihood (scikit-learn's `GaussianProcessRegressor`). With its hyperparameters fitted, a GP is
close to the best smoother of a smooth map from noisy samples: where it misses the target too,
that is evidence the target is set by the data (how many positions were demonstrated), not by
the networks, and a setting of the networks tuned to pass it would be tuned to one draw.

Only the goal Q is learnt (the DMP weights are not compared); the GP is never part of the
planner.
"""

from __future__ import annotations

import warnings

import numpy as np

from pipeline.train.errors import NNError
from pipeline.train.networks import MIN_INPUT_STD  # constant inputs: left out of the kernel


def gp_goal_predictions(
    x: np.ndarray, goal: np.ndarray, train_mask: np.ndarray, in_mask: np.ndarray,
    position: np.ndarray, optimizer_restarts: int = 2, seed: int = 0,
) -> np.ndarray:
    """Goal predictions of one GP per network, fit on its training positions.

    The GP sees each training position once: its mean context and mean goal, with the known
    variance of that mean (the pooled within-position variance of the goal / its repetition
    count) as the observation noise, plus a white-noise term for what the kernel cannot fit.
    For Gaussian repetition noise at one context the mean is a sufficient statistic, so this
    is the GP of the individual demonstrations (up to the small scatter of the measured object
    positions across repetitions, averaged here) at a cost set by the positions, not by the
    repetitions (a lab's sixteen-fold dataset repeats the same positions).

    Parameters
    ----------
    x : (K, S, I) raw inputs (the networks' context) [m]
    goal : (K, S) demonstrated goal angles [rad]
    train_mask : (K, S) 1 for the training samples of each network
    in_mask : (K, I) 1 for the inputs a network has
    position : (K, S) int, each sample's position index
    optimizer_restarts : restarts of the marginal-likelihood optimiser from random
        hyperparameters (besides the default start)
    seed : seeds those restarts

    Returns
    -------
    (K, S) predicted goal [rad] at every sample's own context (padding rows are meaningless).
    A network whose inputs are all constant on its training samples, or with a single training
    position, predicts their mean goal.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    x, goal = np.asarray(x, float), np.asarray(goal, float)
    train, inputs = np.asarray(train_mask) > 0, np.asarray(in_mask) > 0
    position = np.asarray(position)
    if x.ndim != 3 or goal.shape != x.shape[:2] or train.shape != goal.shape \
            or position.shape != goal.shape:
        raise NNError(f"GP reference: shapes x {x.shape}, goal {goal.shape}, train "
                      f"{train.shape}, position {position.shape} do not match (K, S, I) and "
                      f"(K, S)")
    if inputs.shape != (x.shape[0], x.shape[2]):
        raise NNError(f"GP reference: in_mask {inputs.shape} is not (K, I) = "
                      f"{(x.shape[0], x.shape[2])}")
    pred = np.empty_like(goal)
    for k in range(x.shape[0]):
        rows = train[k]
        if not rows.any():
            raise NNError(f"GP reference: network {k} has no training samples")
        xk = x[k][:, inputs[k]]
        mean, std = xk[rows].mean(0), xk[rows].std(0)
        active = std > MIN_INPUT_STD
        ids, inverse, counts = np.unique(position[k, rows], return_inverse=True,
                                         return_counts=True)
        if not active.any() or len(ids) < 2:
            pred[k] = goal[k, rows].mean()
            continue
        z = (xk[:, active] - mean[active]) / std[active]
        z_mean = np.stack([np.bincount(inverse, z[rows][:, i]) / counts
                           for i in range(z.shape[1])], -1)
        g_mean = np.bincount(inverse, goal[k, rows]) / counts
        within = goal[k, rows] - g_mean[inverse]
        dof = rows.sum() - len(ids)
        var = float(within @ within / dof) if dof > 0 else 0.0
        scale = float(g_mean.std()) or 1.0
        y = (g_mean - g_mean.mean()) / scale
        kernel = (ConstantKernel(1.0, (1e-3, 1e3))
                  * RBF(np.ones(z.shape[1]), (1e-2, 1e3))
                  + WhiteKernel(1e-2, (1e-8, 10.0)))
        gp = GaussianProcessRegressor(kernel, alpha=var / counts / scale**2 + 1e-12,
                                      n_restarts_optimizer=optimizer_restarts,
                                      random_state=seed + k)
        with warnings.catch_warnings():
            # A length scale at its bound means "this input does not matter": an answer.
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(z_mean, y)
        pred[k] = g_mean.mean() + scale * gp.predict(z)
    return pred
