"""NEES / NIS and chi-square bounds: analytic values and seeded statistical tests."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.eval.consistency import chi2_bounds, consistency, nees, nis, normalized_error_squared


def _random_spd(rng, shape, scale):
    """Random covariances ``S (A Aᵀ / d + 0.2 I) S`` with ``S = diag(scale)``."""
    d = len(scale)
    a = rng.normal(size=shape + (d, d))
    c = a @ np.swapaxes(a, -1, -2) / d + 0.2 * np.eye(d)
    s = np.diag(scale)
    return s @ c @ s


def test_normalized_error_squared_known_values():
    p = np.diag([4.0, 1.0, 0.25])
    e = np.array([2.0, -1.0, 0.5])
    assert normalized_error_squared(e, p) == pytest.approx(1.0 + 1.0 + 1.0)
    # broadcasting one covariance over (M, T)
    es = np.broadcast_to(e, (4, 5, 3))
    np.testing.assert_allclose(normalized_error_squared(es, p), 3.0)


def test_nees_wraps_angle_dimensions():
    x_true = np.array([0.0, 0.0, np.pi - 0.05])
    x_est = np.array([0.0, 0.0, -np.pi + 0.05])  # 0.1 rad apart across the cut
    p = np.eye(3)
    assert nees(x_est, x_true, p, angle_dims=(2,)) == pytest.approx(0.01, abs=1e-12)
    assert nees(x_est, x_true, p) == pytest.approx((2 * np.pi - 0.1) ** 2, abs=1e-9)


def test_nis_wraps_bearing():
    nu = np.array([0.2, 2 * np.pi - 0.3])
    s = np.diag([0.04, 0.09])
    assert nis(nu, s, angle_dims=(1,)) == pytest.approx(1.0 + 1.0)


def test_shape_errors():
    with pytest.raises(ValueError, match="cov"):
        normalized_error_squared(np.zeros(3), np.eye(2))
    with pytest.raises(ValueError, match="x_est"):
        nees(np.zeros(3), np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match="angle dimension"):
        nees(np.zeros(3), np.zeros(3), np.eye(3), angle_dims=(3,))
    with pytest.raises(ValueError, match="broadcast"):
        normalized_error_squared(np.zeros((4, 3)), np.broadcast_to(np.eye(3), (5, 3, 3)))
    with pytest.raises(ValueError, match="values"):
        consistency(np.zeros((2, 3, 4)), dof=3)


def test_chi2_bounds_analytic_for_two_dof():
    # chi2(2) is exponential with mean 2: ppf(q) = -2 ln(1 - q)
    lo, hi = chi2_bounds(2, 1, alpha=0.05)
    assert lo == pytest.approx(-2 * np.log(0.975), rel=1e-10)
    assert hi == pytest.approx(-2 * np.log(0.025), rel=1e-10)
    # bounds of an average shrink towards the dof
    lo50, hi50 = chi2_bounds(3, 50)
    assert lo < lo50 < 3 < hi50 < hi
    with pytest.raises(ValueError, match="alpha"):
        chi2_bounds(3, 1, alpha=1.5)


def test_chi2_bounds_cover_simulated_averages():
    # 40000 averages of M = 10 chi2(3) values: 2.5 % should fall below and 2.5 % above.
    # binomial sd = sqrt(.025 * .975 / 40000) = 0.00078; tolerance 0.004 is 5 sd.
    rng = np.random.default_rng(2024)
    avg = rng.chisquare(3, size=(40000, 10)).mean(axis=1)
    lo, hi = chi2_bounds(3, 10, alpha=0.05)
    assert np.mean(avg < lo) == pytest.approx(0.025, abs=0.004)
    assert np.mean(avg > hi) == pytest.approx(0.025, abs=0.004)


def test_nees_of_correct_gaussian_sampler_averages_to_state_dimension():
    # errors drawn from N(0, P_k) with the very P_k the "filter" reports: NEES ~ chi2(3)
    rng = np.random.default_rng(12345)
    m, t, d = 40, 200, 3
    # heading sd ~0.1 rad, so wrapping the error changes nothing of its Gaussian distribution
    p = _random_spd(rng, (t,), (0.5, 0.5, 0.1))
    chol = np.linalg.cholesky(p)
    truth = rng.normal(size=(m, t, d))
    truth[..., 2] = rng.uniform(-np.pi, np.pi, (m, t))
    err = np.einsum("tij,mtj->mti", chol, rng.normal(size=(m, t, d)))
    est = truth + err
    est[..., 2] = (est[..., 2] + np.pi) % (2 * np.pi) - np.pi  # headings wrapped as the filters keep them
    v = nees(est, truth, p[None], angle_dims=(2,))
    assert v.shape == (m, t)
    res = consistency(v, dof=d, alpha=0.05)
    # the grand mean of M*T = 8000 chi2(3) values lies inside its own 99.9 % interval
    lo, hi = chi2_bounds(d, m * t, alpha=0.001)
    assert lo < v.mean() < hi
    # each step's average is inside its 95 % bounds with probability 0.95: over 200 steps the
    # fraction has sd 0.015; accept 0.90..1.0 (more than 3 sd below)
    assert 0.90 <= res.fraction_inside <= 1.0
    np.testing.assert_array_equal(res.runs, m)
    # the same filter reporting a covariance 4 times too small is flagged: NEES averages ~12
    bad = consistency(nees(est, truth, p[None] / 4.0, angle_dims=(2,)), dof=d)
    assert bad.fraction_inside < 0.05
    # without angle wrapping a wrapped heading gives huge errors: the test must catch that too
    unwrapped = consistency(nees(est, truth, p[None]), dof=d)
    assert unwrapped.summary()["mean"] > 2 * d


def test_consistency_with_missing_steps():
    v = np.array([[1.0, np.nan, 3.0], [3.0, np.nan, np.nan]])
    res = consistency(v, dof=2)
    np.testing.assert_array_equal(res.runs, [2, 0, 1])
    np.testing.assert_allclose(res.mean[[0, 2]], [2.0, 3.0])
    assert np.isnan(res.mean[1]) and np.isnan(res.lower[1])
    lo2, hi2 = chi2_bounds(2, 2)
    assert res.lower[0] == pytest.approx(lo2) and res.upper[0] == pytest.approx(hi2)
    assert res.fraction_inside == 1.0  # of the two steps that have values
    assert consistency(np.array([1.0, 2.0]), dof=1).runs.tolist() == [1, 1]
    with pytest.raises(ValueError, match=">= 0"):
        consistency(np.array([-1.0]), dof=1)
