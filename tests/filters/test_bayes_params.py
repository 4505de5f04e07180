"""Tests of SMC^2 against the exact posterior of an AR(1) parameter computed on a grid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from pfslam.filters.bayes_params import SMC2, BatchedAR1, _row_resample
from pfslam.filters.score import LinearGaussianAR1


@pytest.fixture(scope="module")
def exact_posterior():
    ar = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0, free=("phi",))
    _, y = ar.simulate(100, np.random.default_rng(0))
    grid = np.linspace(-0.9995, 0.9995, 2000)
    ll = np.array([ar.exact_log_likelihood(y, [g]) for g in grid])
    p = np.exp(ll - logsumexp(ll))
    mean = float(p @ grid)
    sd = float(np.sqrt(p @ (grid - mean) ** 2))
    evidence = float(logsumexp(ll) + np.log(grid[1] - grid[0]) - np.log(2.0))  # uniform prior on (-1, 1)
    return y, mean, sd, evidence


def test_smc2_matches_exact_posterior(exact_posterior):
    # Known answer: the posterior of phi (uniform prior) from Kalman likelihoods on a grid.
    # SMC^2 with K = 300, N_x = 50: the posterior mean's Monte Carlo error is ~sd / sqrt(ESS)
    # ~0.005 plus PMMH correlation; over 3 seeds of a 150-step run the errors were <= 0.004 in
    # the mean, <= 0.008 in the sd and <= 0.25 in the log-evidence.  Tolerances: 0.02, 0.02, 0.6.
    y, mean, sd, evidence = exact_posterior
    h = SMC2(BatchedAR1(free=("phi",)), n_theta=300, n_x=50).run(y, np.random.default_rng(1))
    assert abs(h.mean[-1, 0] - mean) < 0.02
    assert abs(h.sd[-1, 0] - sd) < 0.02
    assert abs(h.log_evidence[-1] - evidence) < 0.6
    assert h.final.n_rejuvenations >= 3
    assert all(0.02 < a < 0.9 for a in h.final.acceptance)
    # the posterior concentrates as data come in
    assert h.sd[-1, 0] < 0.5 * h.sd[9, 0]


def test_smc2_two_parameters_and_state_mean(exact_posterior):
    # (phi, r) jointly: the posterior mean of r lies near the truth (1.0) within 3 posterior sd,
    # and the filtered state mean is a finite number of the right size.
    y, *_ = exact_posterior
    h = SMC2(BatchedAR1(free=("phi", "r")), n_theta=200, n_x=40).run(y[:60], np.random.default_rng(2))
    m, s = h.mean[-1], h.sd[-1]
    assert abs(m[1] - 1.0) < 3 * s[1] + 0.1
    assert abs(m[0] - 0.8) < 3 * s[0] + 0.1
    assert abs(h.final.state_mean()[0] - y[59]) < 3.0


def test_smc2_deterministic(exact_posterior):
    y, *_ = exact_posterior
    a = SMC2(BatchedAR1(), n_theta=50, n_x=20).run(y[:30], np.random.default_rng(3))
    b = SMC2(BatchedAR1(), n_theta=50, n_x=20).run(y[:30], np.random.default_rng(3))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.final.theta, b.final.theta)


def test_row_resample_counts():
    # stratified per row: each index occurs floor or ceil(N W) times, up to one more
    rng = np.random.default_rng(4)
    W = rng.random((5, 40))
    W /= W.sum(axis=1, keepdims=True)
    idx = _row_resample(np.log(W), rng)
    for k in range(5):
        counts = np.bincount(idx[k], minlength=40)
        assert counts.sum() == 40
        assert np.all(np.abs(counts - 40 * W[k]) < 2)


def test_smc2_errors():
    with pytest.raises(TypeError):
        SMC2(object(), n_theta=10, n_x=10)
    with pytest.raises(ValueError, match="n_x"):
        SMC2(BatchedAR1(), n_theta=10, n_x=0)
    with pytest.raises(ValueError, match="free"):
        BatchedAR1(free=("sigma",))
    with pytest.raises(ValueError, match="controls"):
        SMC2(BatchedAR1(), n_theta=10, n_x=10).run([0.0, 1.0], np.random.default_rng(0), controls=[None])
