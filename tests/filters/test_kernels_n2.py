"""Tests of pfslam.filters.kernels_n2: exact kernel sums against brute force, the fast sums
against their stated a-priori bound and relative tolerance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit
from scipy.special import logsumexp

from pfslam.filters.kernels_n2 import (
    CallableKernel,
    GaussianKernel,
    NjitKernel,
    ScalarGaussianKernel,
    _exp_array,
    callable_log_kernel_sum,
    fast_gauss_error_bound,
    fast_gauss_sum,
    gaussian_log_kernel_sum,
    log_kernel_matrix_sum,
    njit_log_kernel_sum,
    quantize_variances,
    scalar_gaussian_log_kernel_sum,
)


def brute_gauss(x, mu, cov, lw):
    """log sum_j exp(lw_j) N(x_i; mu_j, cov) with NumPy/SciPy (no whitening tricks)."""
    d = mu.shape[1]
    P = np.linalg.inv(cov)
    r = x[:, None, :] - mu[None, :, :]
    q = np.einsum("nmi,ij,nmj->nm", r, P, r)
    _, logdet = np.linalg.slogdet(cov)
    return logsumexp(lw[None, :] - 0.5 * q, axis=1) - 0.5 * d * math.log(2 * math.pi) - 0.5 * logdet


def random_cov(rng, d):
    A = rng.normal(size=(d, d))
    return A @ A.T + 0.3 * np.eye(d)


def test_exp_kernel_accuracy():
    # the vectorizable exponential: relative error < 1e-14 on [-708, 1], exactly 0 below -708
    x = np.concatenate([-np.linspace(0.0, 707.99, 400_001), np.linspace(0, 1, 1001)])
    e = _exp_array(x)
    assert np.max(np.abs(e / np.exp(x) - 1.0)) < 1e-14
    assert np.all(_exp_array(np.array([-708.5, -1000.0, -np.inf])) == 0.0)


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_gaussian_exact_matches_brute_force(d):
    rng = np.random.default_rng(d)
    n, m = 157, 301  # not multiples of the block size
    x = rng.normal(size=(n, d)) * 2
    mu = rng.normal(size=(m, d)) * 2
    cov = random_cov(rng, d)
    lw = rng.normal(size=m) * 3
    lw[::7] = -np.inf  # zero-weight components
    got = gaussian_log_kernel_sum(x, mu, cov, lw, block=64)
    ref = brute_gauss(x, mu, cov, lw)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11)


def test_gaussian_exact_far_targets_use_fallback():
    # targets 60 sigma away: every term underflows with the fixed shift; the per-target
    # shift must still give the right answer (~ -1800)
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(50, 2))
    x = np.array([[60.0, 0.0], [0.0, -61.0], [0.1, 0.2]])
    lw = rng.normal(size=50)
    got = gaussian_log_kernel_sum(x, mu, np.eye(2), lw)
    ref = brute_gauss(x, mu, np.eye(2), lw)
    assert got[0] < -1500
    np.testing.assert_allclose(got, ref, rtol=1e-13)


def test_gaussian_one_dimensional_input_and_defaults():
    rng = np.random.default_rng(1)
    x = rng.normal(size=20)
    mu = rng.normal(size=30)
    got = gaussian_log_kernel_sum(x, mu, 0.5)
    ref = brute_gauss(x[:, None], mu[:, None], np.array([[0.5]]), np.full(30, -math.log(30)))
    np.testing.assert_allclose(got, ref, atol=1e-12)
    # all weights zero -> -inf
    assert np.all(np.isneginf(gaussian_log_kernel_sum(x, mu, 0.5, np.full(30, -np.inf))))


def test_gaussian_input_errors():
    x = np.zeros((3, 2))
    with pytest.raises(ValueError, match="cov"):
        gaussian_log_kernel_sum(x, x, np.eye(3))
    with pytest.raises(ValueError, match="positive definite"):
        gaussian_log_kernel_sum(x, x, -np.eye(2))
    with pytest.raises(ValueError, match="columns"):
        gaussian_log_kernel_sum(np.zeros((3, 1)), x, np.eye(2))
    with pytest.raises(ValueError, match="log_w"):
        gaussian_log_kernel_sum(x, x, np.eye(2), np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        gaussian_log_kernel_sum(np.full((3, 2), np.nan), x, np.eye(2))
    with pytest.raises(ValueError, match="method"):
        gaussian_log_kernel_sum(x, x, np.eye(2), method="fmm")


def test_scalar_gaussian_varying_variances():
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.normal(size=200) * 3, [80.0]])  # one far target (fallback path)
    m = rng.normal(size=333) * 3
    v = rng.random(333) * 2 + 0.05
    lw = rng.normal(size=333)
    lk = -0.5 * (np.log(2 * np.pi * v)[None, :] + (x[:, None] - m[None, :]) ** 2 / v[None, :])
    ref = logsumexp(lk + lw[None, :], axis=1)
    got = scalar_gaussian_log_kernel_sum(x, m, v, lw, block=100)
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-11)
    k = ScalarGaussianKernel(m, v)
    np.testing.assert_allclose(k.log_pdf_pairs(x[:4]), lk[:4], atol=1e-12)
    np.testing.assert_allclose(k.log_sum(x, lw), ref, rtol=1e-13, atol=1e-11)
    with pytest.raises(ValueError, match="variances"):
        scalar_gaussian_log_kernel_sum(x, m, -v)


@njit(cache=True)
def _laplace_logk(x, s, p):
    # log of a Laplace kernel exp(-|x - s|_1 / b) / (2b)^d, b = p[0]
    acc = 0.0
    for k in range(x.shape[0]):
        acc -= abs(x[k] - s[k]) / p[0]
    return acc - x.shape[0] * math.log(2.0 * p[0])


def test_njit_kernel_matches_brute_force():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(40, 3))
    s = rng.normal(size=(70, 3))
    lw = rng.normal(size=70)
    lw[3] = -np.inf
    b = 0.7
    got = njit_log_kernel_sum(_laplace_logk, x, s, [b], lw)
    lk = -np.abs(x[:, None, :] - s[None, :, :]).sum(-1) / b - 3 * math.log(2 * b)
    np.testing.assert_allclose(got, logsumexp(lk + lw[None, :], axis=1), atol=1e-12)
    k = NjitKernel(_laplace_logk, s, [b])
    np.testing.assert_allclose(k.log_sum(x, lw), got, atol=1e-14)
    np.testing.assert_allclose(k.log_pdf_pairs(x[:5]), lk[:5], atol=1e-12)
    with pytest.raises(TypeError):
        njit_log_kernel_sum(lambda a, b, c: 0.0, x, s)


def test_callable_kernel_blocks_match_matrix():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(33, 2))
    s = rng.normal(size=(17, 2))
    lw = rng.normal(size=17)

    def logpdf(new, old):
        return -0.5 * ((new - old) ** 2).sum(-1) / 0.3

    full = log_kernel_matrix_sum(logpdf(x[:, None], s[None, :]), lw)
    for block in (1, 5, 100):
        np.testing.assert_allclose(callable_log_kernel_sum(logpdf, x, s, lw, block=block), full, atol=1e-13)
    k = CallableKernel(logpdf, s, sampler=lambda old, rng: old + rng.normal(size=old.shape))
    np.testing.assert_allclose(k.log_sum(x, lw), full, atol=1e-13)
    np.testing.assert_allclose(k.log_pdf(x[:17], np.arange(17)), logpdf(x[:17], s), atol=0)
    with pytest.raises(ValueError, match="exact"):
        k.log_sum(x, lw, method="fast")
    with pytest.raises(ValueError, match="shape"):
        callable_log_kernel_sum(lambda a, b: np.zeros(3), x, s, lw)


def test_gaussian_kernel_object():
    rng = np.random.default_rng(4)
    mu = rng.normal(size=(25, 2))
    cov = random_cov(rng, 2)
    k = GaussianKernel(mu, cov)
    x = rng.normal(size=(10, 2))
    pairs = k.log_pdf_pairs(x)
    from scipy.stats import multivariate_normal

    ref = np.array([[multivariate_normal(mu[j], cov).logpdf(x[i]) for j in range(25)] for i in range(10)])
    np.testing.assert_allclose(pairs, ref, atol=1e-12)
    idx = np.arange(10) * 2
    np.testing.assert_allclose(k.log_pdf(x, idx), ref[np.arange(10), idx], atol=1e-12)
    lw = rng.normal(size=25)
    np.testing.assert_allclose(k.log_sum(x, lw), logsumexp(ref + lw, axis=1), atol=1e-12)
    # samples of one component have its mean and covariance (5 standard errors, 20000 draws)
    z = k.sample(np.full(20000, 3), np.random.default_rng(5))
    se = np.sqrt(np.diag(cov) / 20000)
    assert np.all(np.abs(z.mean(0) - mu[3]) < 5 * se)
    np.testing.assert_allclose(np.cov(z.T), cov, rtol=0.05, atol=0.05)


# ---------------------------------------------------------------------------------------------
# fast sums


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("order", [6, 8, 10])
def test_fast_sum_within_a_priori_bound(d, order):
    rng = np.random.default_rng(10 + d)
    m, n = 400, 300
    v = rng.normal(size=(m, d)) * 1.5
    u = np.concatenate([rng.normal(size=(n - 10, d)) * 1.5, rng.normal(size=(10, d)) * 4])
    w = rng.random(m)
    exact = np.exp(-0.5 * ((u[:, None, :] - v[None, :, :]) ** 2).sum(-1)) @ w
    for bound in (1e-3, 1e-6):
        s, info = fast_gauss_sum(u, v, w, bound=bound, order=order)
        assert info.bound <= bound
        err = np.abs(s - exact).max() / w.sum()
        assert err <= info.bound
    # the bound is not vacuous: at the loose setting the true error is within 1e4 of it
    s, info = fast_gauss_sum(u, v, w, bound=1e-3, order=order)
    assert np.abs(s - exact).max() / w.sum() > info.bound * 1e-4


def test_conv3_equals_scipy_separable_convolution():
    import scipy.ndimage

    from pfslam.filters.kernels_n2 import _conv3

    rng = np.random.default_rng(4)
    # a grid thinner than the kernel along one axis (taps past both edges) and one wider
    for shape, m in (((9, 23, 5), 7), ((30, 12, 41), 4)):
        g = rng.random(shape)
        taps = np.exp(-0.5 * (0.4 * np.arange(-m, m + 1)) ** 2)
        ref = g
        for k in range(3):
            ref = scipy.ndimage.convolve1d(ref, taps, axis=k, mode="constant", cval=0.0)
        np.testing.assert_allclose(_conv3(g, taps), ref, rtol=1e-12, atol=1e-12)


def test_fast_sum_does_not_depend_on_point_order():
    # sources and targets are visited in grid order inside; the result is in the caller's order
    rng = np.random.default_rng(8)
    v = rng.normal(size=(500, 3)) * 1.2
    u = rng.normal(size=(400, 3)) * 1.2
    w = rng.random(500)
    s, _ = fast_gauss_sum(u, v, w, bound=1e-6)
    pu, pv = rng.permutation(400), rng.permutation(500)
    s2, _ = fast_gauss_sum(u[pu], v[pv], w[pv], bound=1e-6)
    np.testing.assert_allclose(s2, s[pu], rtol=1e-12)


def test_fast_bound_formula_monotone():
    b = [fast_gauss_error_bound(h, 8, 2, 60) for h in (0.5, 0.25, 0.125)]
    assert b[0] > b[1] > b[2]
    # truncation term: too few taps dominate
    assert fast_gauss_error_bound(0.25, 8, 1, 2) > 1e-3 > fast_gauss_error_bound(0.25, 8, 1, 40)
    # coarse grid: the actual interpolation error exceeds the fine-grid bound (the bound matters)
    rng = np.random.default_rng(0)
    v = rng.normal(size=(100, 1))
    u = rng.normal(size=(100, 1))
    w = np.ones(100)
    exact = np.exp(-0.5 * (u - v.T) ** 2) @ w
    s, info = fast_gauss_sum(u, v, w, bound=0.5, order=4)
    assert info.h == 1.0
    assert np.abs(s - exact).max() / 100 > 1e-6


@pytest.mark.parametrize("d", [1, 2, 3])
def test_fast_log_sum_relative_tolerance(d):
    rng = np.random.default_rng(20 + d)
    n = 2000
    mu = rng.normal(size=(n, d)) * 2
    x = np.concatenate([rng.normal(size=(n - 5, d)) * 2, np.full((5, d), 9.0)])  # 5 far targets
    cov = random_cov(rng, d)
    lw = rng.normal(size=n)
    ex = gaussian_log_kernel_sum(x, mu, cov, lw)
    for rtol in (1e-3, 1e-5):
        fa = gaussian_log_kernel_sum(x, mu, cov, lw, method="fast", rtol=rtol)
        assert np.abs(fa - ex).max() <= -math.log(1 - rtol)


def test_fast_sum_far_targets_are_summed_exactly():
    from pfslam.filters.kernels_n2 import _fast_log_sum

    rng = np.random.default_rng(7)
    v = rng.normal(size=(300, 1))
    u = np.concatenate([rng.normal(size=(50, 1)), [[12.0], [-15.0]]])
    a = np.zeros(300)
    out, info = _fast_log_sum(u, v, a, rtol=1e-4, order=8, block=128)
    assert info.n_exact >= 2  # the two far targets at least
    ref = logsumexp(-0.5 * (u - v.T) ** 2, axis=1)
    np.testing.assert_allclose(out, ref, atol=2e-4)


def test_fast_errors():
    with pytest.raises(ValueError, match="dimension"):
        fast_gauss_sum(np.zeros((3, 5)), np.zeros((3, 5)), np.ones(3))
    with pytest.raises(ValueError, match="order"):
        fast_gauss_sum(np.zeros((3, 1)), np.zeros((3, 1)), np.ones(3), order=7)
    with pytest.raises(ValueError, match="weights"):
        fast_gauss_sum(np.zeros((3, 1)), np.zeros((3, 1)), -np.ones(3))
    with pytest.raises(ValueError, match="too wide"):
        fast_gauss_sum(np.array([[0.0, 0, 0], [1e4, 1e4, 1e4]]), np.zeros((1, 3)), np.ones(1))


def test_quantize_variances_grid():
    v = np.array([0.1, 0.3, 1.0, 2.9, 10.0])
    q = quantize_variances(v, 1.5)
    k = np.log(q) / np.log(1.5)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)  # on the grid
    assert (np.abs(np.log(q / v)) <= 0.5 * np.log(1.5) + 1e-12).all()  # nearest in log space
    u = quantize_variances(v, 1.5, mode="up")
    ku = np.log(u) / np.log(1.5)
    np.testing.assert_allclose(ku, np.round(ku), atol=1e-9)
    assert (u >= v).all() and (u < 1.5 * v * (1 + 1e-12)).all()  # never narrower, within one step
    np.testing.assert_allclose(quantize_variances(u, 1.5, mode="up"), u)  # grid values stay
    with pytest.raises(ValueError, match="ratio"):
        quantize_variances(v, 1.0)
    with pytest.raises(ValueError, match="mode"):
        quantize_variances(v, 1.5, mode="down")


def test_scalar_fast_sum_relative_tolerance():
    # grouped fast sum (one grid per distinct variance) within rtol of the exact sum on every target,
    # including a far target (exact fallback); a bimodal cloud like Kitagawa's with 9 variance levels
    rng = np.random.default_rng(11)
    m = np.concatenate([rng.normal(-10, 2, 1500), rng.normal(12, 3, 1500)])
    v = quantize_variances(rng.uniform(0.15, 10.0, 3000), 1.5)
    lw = rng.normal(size=3000)
    x = np.concatenate([m[:2000] + rng.normal(size=2000), [60.0, -45.0]])
    ref = scalar_gaussian_log_kernel_sum(x, m, v, lw)
    for rtol in (1e-3, 1e-5):
        got = scalar_gaussian_log_kernel_sum(x, m, v, lw, method="fast", rtol=rtol)
        err = np.abs(np.expm1(got - ref))
        assert err.max() <= rtol
        assert err.max() > rtol * 1e-7  # really approximate (not silently exact)
    k = ScalarGaussianKernel(m, v)
    assert k.has_fast_sum
    np.testing.assert_allclose(k.log_sum(x, lw, method="fast", rtol=1e-6), ref, atol=2e-6)
    k2 = ScalarGaussianKernel(m, rng.uniform(0.15, 10.0, 3000))  # 3000 distinct variances
    assert not k2.has_fast_sum
    with pytest.raises(ValueError, match="distinct variances"):
        k2.log_sum(x, lw, method="fast")
