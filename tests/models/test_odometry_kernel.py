"""The odometry transition as a marginal-filter kernel and its noise-space proposal kernels: the
mixture sums equal the model's pairwise densities, the proposal kernel with the model's own noise is
the transition, and a fitted kernel's density is that of its sampler."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from pfslam.models import OdometryMotionModel, compose_increment
from pfslam.models.odometry_kernel import OdometryKernel, OdometryNoiseKernel

ALPHA = (0.1, 0.02, 0.1, 0.02)
STRAIGHT = np.array([0.3, 0.01, 0.02])  # increment (dx, dy, dtheta) in the robot frame
TURN = np.array([0.0, 0.0, 0.7])  # a turn on the spot: the translation noise has no direction noise


def _cloud(m, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(m, 3)) * [0.05, 0.05, 0.02], np.log(rng.dirichlet(np.ones(m)))


@pytest.mark.parametrize("u", [STRAIGHT, TURN])
def test_log_sum_is_the_mixture_of_the_model_densities(u):
    mm = OdometryMotionModel(ALPHA)
    old, lw = _cloud(60, 0)
    k = OdometryKernel(mm, old, u)
    rng = np.random.default_rng(1)
    x = k.sample(rng.integers(0, 60, 50), rng)
    ref = logsumexp(mm.log_prob(x[:, None], old[None], u) + lw, axis=1)
    np.testing.assert_allclose(k.log_sum(x, lw), ref, rtol=0, atol=1e-9)
    # the same draws as the model's sampler
    idx = np.arange(50) % 60
    np.testing.assert_array_equal(k.sample(idx, np.random.default_rng(5)),
                                  mm.sample(old[idx], u, np.random.default_rng(5)))  # fmt: skip
    # the noise kernel with the model's own noise is the transition
    d, std = mm._increment_and_std(u)
    q = k.with_noise(d, np.diag(std**2))
    np.testing.assert_allclose(q.log_sum(x, lw), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(q.log_pdf(x, idx), mm.log_prob(x, old[idx], u), rtol=1e-9, atol=1e-6)


def test_noise_draw_returns_the_noise_of_each_pose():
    mm = OdometryMotionModel(ALPHA)
    old, _ = _cloud(30, 2)
    k = OdometryKernel(mm, old, STRAIGHT)
    idx = np.arange(200_000) % 30
    x, e = k.noise_draw(idx, np.random.default_rng(3))
    np.testing.assert_allclose(x[:100], compose_increment(old[idx[:100]], e[:100]), atol=1e-12)
    # e ~ N(d, diag(var)): mean within 5 standard errors, variance within 2 %
    d, std = mm._increment_and_std(STRAIGHT)
    assert np.all(np.abs(e.mean(axis=0) - d) < 5 * std / np.sqrt(len(e)))
    np.testing.assert_allclose(e.var(axis=0), std**2, rtol=0.02)
    np.testing.assert_allclose(k.noise_log_density(e[:5]), q_log_normal(e[:5], d, std), atol=1e-12)


def q_log_normal(e, d, std):
    r = (e - d) / std
    return (-0.5 * r * r - np.log(std) - 0.5 * np.log(2 * np.pi)).sum(axis=1)


@pytest.mark.parametrize("u", [STRAIGHT, TURN])
def test_fitted_kernel_density_is_that_of_its_sampler(u):
    # Importance-sampling identity: for x ~ q(. | x_j), E[f(x | x_j) / q(x | x_j)] = 1 exactly when
    # q's density is the density of its samples (f the transition, narrower than q here).  200,000
    # draws, per-source means, a correlated covariance; within 5 standard errors of 1.
    mm = OdometryMotionModel(ALPHA)
    old, _ = _cloud(40, 4)
    k = OdometryKernel(mm, old, u)
    d, std = mm._increment_and_std(u)
    rng = np.random.default_rng(6)
    means = d + rng.normal(size=(40, 3)) * std * 0.3
    C = np.diag((1.6 * std) ** 2)
    C[0, 2] = C[2, 0] = -0.3 * C[0, 0] ** 0.5 * C[2, 2] ** 0.5
    q = OdometryNoiseKernel(old, means, C)
    idx = np.arange(200_000) % 40
    x, e = q.noise_sample(idx, rng)
    np.testing.assert_allclose(x[:50], compose_increment(old[idx[:50]], e[:50]), atol=1e-12)
    ratio = np.exp(k.log_pdf(x, idx) - q.log_pdf(x, idx))
    assert abs(ratio.mean() - 1.0) < 5 * ratio.std() / np.sqrt(len(ratio)), (ratio.mean(), ratio.std())
    # its noise density agrees with the pose density up to the Jacobian |trans|
    j = np.log(np.abs(e[:20, 1]))
    np.testing.assert_allclose(q.log_pdf(x[:20], idx[:20]), q.log_noise(e[:20], idx[:20]) - j, atol=1e-6)


def test_kernel_inputs_are_checked():
    mm = OdometryMotionModel(ALPHA)
    with pytest.raises(TypeError, match="OdometryMotionModel"):
        OdometryKernel(object(), np.zeros((3, 3)), STRAIGHT)
    with pytest.raises(ValueError, match="sources"):
        OdometryKernel(mm, np.zeros((0, 3)), STRAIGHT)
    k = OdometryKernel(mm, np.zeros((3, 3)), STRAIGHT)
    with pytest.raises(ValueError, match="log weights"):
        k.log_sum(np.zeros((2, 3)), np.zeros(4))
    with pytest.raises(ValueError, match="exact"):
        k.log_sum(np.zeros((2, 3)), np.zeros(3), method="fast")
    with pytest.raises(ValueError, match="mean"):
        OdometryNoiseKernel(np.zeros((3, 3)), np.zeros((2, 3)), np.eye(3))
    with pytest.raises(ValueError, match="positive definite"):
        OdometryNoiseKernel(np.zeros((3, 3)), np.zeros(3), -np.eye(3))
