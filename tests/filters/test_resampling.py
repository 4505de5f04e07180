"""Resamplers: unbiasedness, variance properties, known answers, input checks.

Statistical tests use fixed seeds, so they are deterministic; their tolerances are chosen so that
a *correct* resampler would fail them with probability below ~1e-3 over a fresh seed (stated at
each test), while a biased one fails them by a wide margin (checked by ``test_z_test_detects_bias``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from pfslam.filters import resampling as rs
from pfslam.filters.resampling import RESAMPLERS, get_resampler

NAMES = sorted(RESAMPLERS)

# Weights with zeros at the start, in the middle and at the end, one integer M*W for M = 8
# (0.125 * 8 = 1) and otherwise fractional counts.
W_TEST = np.array([0.0, 0.3, 0.05, 0.0, 0.2, 0.125, 0.3, 0.025, 0.0])


def _counts(resampler, W, M, R, seed):
    rng = np.random.default_rng(seed)
    out = np.empty((R, W.shape[0]), dtype=np.int64)
    for r in range(R):
        idx = resampler(W, M, rng)
        out[r] = np.bincount(idx, minlength=W.shape[0])
    return out


def _max_abs_z(counts, expected):
    """Largest |z| of the mean count against its expectation, with the empirical standard error.

    Where a count never varies (systematic with integer M W_i) the mean must be exact: that
    component gets z = 0 if it matches to 1e-9 and z = inf otherwise.
    """
    R = counts.shape[0]
    mean = counts.mean(axis=0)
    se = counts.std(axis=0, ddof=1) / np.sqrt(R)
    z = np.zeros_like(mean)
    var = se > 0
    z[var] = (mean[var] - expected[var]) / se[var]
    z[~var] = np.where(np.abs(mean[~var] - expected[~var]) < 1e-9, 0.0, np.inf)
    return float(np.max(np.abs(z)))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("M", [9, 13])
def test_unbiased(name, M):
    """E[#copies of i] = M W_i.

    R = 3000 repeats; each particle's mean count is z-tested with its empirical standard error
    (counts are bounded, so the CLT applies).  |z| < 4.5 for all 9 particles: for a correct
    resampler P(any |z| > 4.5) < 9 * 6.8e-6 ~ 6e-5 per case, 6e-4 over all 10 cases.
    """
    counts = _counts(RESAMPLERS[name], W_TEST, M, R=3000, seed=100 * NAMES.index(name) + M)
    assert (counts.sum(axis=1) == M).all()
    assert _max_abs_z(counts, M * W_TEST) < 4.5


def test_z_test_detects_bias():
    """The unbiasedness test is not vacuous: two biased resamplers fail it by far."""

    def squared(W, M, rng):  # resamples from W^2: biased towards heavy particles
        w2 = W**2
        return rs.multinomial(w2 / w2.sum(), M, rng)

    def fixed_offset(W, M, rng):  # systematic with U = 0.5: deterministic rounding
        w = np.asarray(W)
        return rs._systematic_kernel(w, M, 0.5, float(w.sum()), int(np.flatnonzero(w)[-1]))

    for bad in (squared, fixed_offset):
        counts = _counts(bad, W_TEST, 13, R=3000, seed=1)
        assert _max_abs_z(counts, 13 * W_TEST) > 10.0


def test_multinomial_chi_square():
    """Pooled multinomial counts over R repeats are Multinomial(R M, W) exactly.

    Chi-square goodness of fit on the 6 positive-weight categories (5 dof); the test fails for a
    correct sampler with probability 1e-3 (p-value threshold), and the seed is fixed.
    """
    M, R = 13, 2000
    counts = _counts(rs.multinomial, W_TEST, M, R, seed=7).sum(axis=0)
    pos = W_TEST > 0
    assert (counts[~pos] == 0).all()
    res = stats.chisquare(counts[pos], R * M * W_TEST[pos])
    assert res.pvalue > 1e-3


def test_multinomial_counts_are_binomial_variance():
    """Multinomial: Var(#copies of i) = M W_i (1 - W_i).  Relative tolerance 0.15: the sample
    variance of R = 3000 draws has relative standard error ~ sqrt(2 / R) = 0.026 (so 0.15 is ~6 SE).
    """
    M = 13
    counts = _counts(rs.multinomial, W_TEST, M, R=3000, seed=3)
    pos = W_TEST > 0
    v = counts.var(axis=0, ddof=1)[pos]
    expected = M * W_TEST[pos] * (1 - W_TEST[pos])
    np.testing.assert_allclose(v, expected, rtol=0.15)


@pytest.mark.parametrize("name", ["stratified", "systematic", "residual", "residual_systematic"])
def test_variance_not_above_multinomial(name):
    """Douc & Cappé (2005): residual, stratified and systematic resampling have a per-particle count
    variance no larger than multinomial, M W_i (1 - W_i).  Slack 15% for the sample variance
    (relative SE ~ 0.026 at R = 3000, and far smaller where the true variance is smaller)."""
    M = 13
    counts = _counts(RESAMPLERS[name], W_TEST, M, R=3000, seed=11)
    v = counts.var(axis=0, ddof=1)
    assert (v <= 1.15 * M * W_TEST * (1 - W_TEST) + 1e-12).all()


@pytest.mark.parametrize("M", [4, 9, 13, 100])
def test_systematic_counts_floor_ceil(M):
    """Systematic: every count is floor(M W_i) or ceil(M W_i), in every repeat (exact property)."""
    counts = _counts(rs.systematic, W_TEST, M, R=500, seed=5)
    mw = M * W_TEST
    assert ((counts >= np.floor(mw)) & (counts <= np.ceil(mw))).all()
    assert (counts.var(axis=0) <= 0.25 + 1e-12).all()


def test_systematic_integer_counts_are_exact():
    W = np.array([0.5, 0.25, 0.25])
    for seed in range(50):
        idx = rs.systematic(W, 4, np.random.default_rng(seed))
        np.testing.assert_array_equal(idx, [0, 0, 1, 2])


def test_stratified_within_two_of_expected():
    """Stratified: |count_i - M W_i| < 2 always (each stratum holds exactly one point).
    Multinomial violates it on the same weights (so the check discriminates)."""
    M = 13
    mw = M * W_TEST
    strat = _counts(rs.stratified, W_TEST, M, R=1000, seed=9)
    assert (np.abs(strat - mw) < 2).all()
    multi = _counts(rs.multinomial, W_TEST, M, R=1000, seed=9)
    assert (np.abs(multi - mw) >= 2).any()


@pytest.mark.parametrize("name", ["residual", "residual_systematic"])
def test_residual_deterministic_part(name):
    """Residual: at least floor(M W_i) copies always; the remaining R = M - sum floor are random.
    With the systematic residual part, counts are floor or floor + 1 (R r_i < 1)."""
    M = 13
    fl = np.floor(M * W_TEST)
    counts = _counts(RESAMPLERS[name], W_TEST, M, R=500, seed=13)
    assert (counts >= fl).all()
    assert ((counts - fl).sum(axis=1) == M - fl.sum()).all()
    if name == "residual_systematic":
        assert (counts <= fl + 1).all()
    # Not all randomness removed: the residual part varies.
    assert counts.var(axis=0).max() > 0


def test_residual_leftover_draws_are_multinomial():
    """Residual with a multinomial leftover: Var(#copies of i) = R r_i (1 - r_i) with R = M - sum
    floor(M W_i) leftover draws and r_i = (M W_i - floor(M W_i)) / R.  Here M = 13, R = 4, so the
    variances are 0.30 - 0.70.  Relative tolerance 0.15: the sample variance of 4000 repeats has
    relative SE ~ sqrt((2 + excess kurtosis) / 4000) < 0.03, so 0.15 is > 5 SE.
    With the leftover drawn systematically (residual_systematic) each count is floor or floor + 1,
    so Var = f_i (1 - f_i) <= 0.25 (f_i = M W_i - floor): every count variance at most 0.25 + 1e-12,
    in total (1.13 here) under half the multinomial total (3.27), and each f_i (1 - f_i) to 25 %
    (Bernoulli(0.9) sample variances are heavy-tailed: relative SE < 0.045 at 4000 repeats; over
    seeds 0-19 the errors were at most 8 % (residual) and 12 % (residual_systematic))."""
    M = 13
    mw = M * W_TEST
    fl = np.floor(mw)
    f = mw - fl
    R = int(M - fl.sum())
    assert R == 4
    r = f / R
    frac = f > 0
    expected = R * r * (1 - r)
    multi = _counts(rs.residual, W_TEST, M, R=4000, seed=21).var(axis=0, ddof=1)
    np.testing.assert_allclose(multi[frac], expected[frac], rtol=0.15)
    np.testing.assert_array_equal(multi[~frac], 0.0)  # zero weights and integer M W_i never vary
    syst = _counts(rs.residual_systematic, W_TEST, M, R=4000, seed=21).var(axis=0, ddof=1)
    assert (syst <= 0.25 + 1e-12).all()
    np.testing.assert_allclose(syst[frac], (f * (1 - f))[frac], rtol=0.25)
    assert syst.sum() < 0.5 * expected.sum()


def test_residual_no_remainder_is_deterministic():
    W = np.array([0.5, 0.25, 0.25])
    for seed in range(20):
        np.testing.assert_array_equal(
            rs.residual(W, 8, np.random.default_rng(seed)), [0, 0, 0, 0, 1, 1, 2, 2]
        )


def _ref_inverse_cdf(W, u):
    return np.searchsorted(np.cumsum(W), u, side="right")


def test_known_answers_against_reference():
    """Each resampler equals the inverse CDF (np.searchsorted) at the same uniforms."""
    W = np.random.default_rng(0).random(50)
    W /= W.sum()
    M = 37
    for seed in range(5):
        U = np.random.default_rng(seed).random()
        np.testing.assert_array_equal(
            rs.systematic(W, M, np.random.default_rng(seed)), _ref_inverse_cdf(W, (np.arange(M) + U) / M)
        )
        U = np.random.default_rng(seed).random(M)
        np.testing.assert_array_equal(
            rs.stratified(W, M, np.random.default_rng(seed)), _ref_inverse_cdf(W, (np.arange(M) + U) / M)
        )
        cs = np.cumsum(np.random.default_rng(seed).standard_exponential(M + 1))
        np.testing.assert_array_equal(
            rs.multinomial(W, M, np.random.default_rng(seed)), _ref_inverse_cdf(W, cs[:-1] / cs[-1])
        )


@pytest.mark.parametrize("name", NAMES)
def test_zero_weights_never_chosen(name):
    res = RESAMPLERS[name]
    for W in ([0.0, 0.0, 1.0], [0.5, 0.5, 0.0, 0.0], [0.0, 1e-300, 0.0, 1.0 - 1e-300, 0.0]):
        W = np.asarray(W)
        for seed in range(200):
            idx = res(W, 7, np.random.default_rng(seed))
            assert (W[idx] > 0).all()
    one_hot = np.zeros(10)
    one_hot[6] = 1.0
    np.testing.assert_array_equal(res(one_hot, 5, np.random.default_rng(0)), [6] * 5)


@pytest.mark.parametrize("name", NAMES)
def test_output_type_sorted_and_deterministic(name):
    res = RESAMPLERS[name]
    W = np.random.default_rng(1).random(100)
    W /= W.sum()
    a = res(W, 150, np.random.default_rng(42))
    b = res(W, 150, np.random.default_rng(42))
    assert a.dtype == np.int64 and a.shape == (150,)
    assert (np.diff(a) >= 0).all()
    np.testing.assert_array_equal(a, b)
    assert res(W, 0, np.random.default_rng(0)).shape == (0,)


@pytest.mark.parametrize("name", NAMES)
def test_input_checks(name):
    res = RESAMPLERS[name]
    rng = np.random.default_rng(0)
    ok = np.array([0.25, 0.75])
    with pytest.raises(ValueError, match="negative"):
        res(np.array([1.5, -0.5]), 2, rng)
    with pytest.raises(ValueError, match="finite"):
        res(np.array([np.nan, 1.0]), 2, rng)
    with pytest.raises(ValueError, match="finite"):
        res(np.array([np.inf, 1.0]), 2, rng)
    with pytest.raises(ValueError, match="normalized"):
        res(np.array([0.25, 0.25]), 2, rng)
    with pytest.raises(ValueError, match="shape"):
        res(np.ones((2, 2)) / 4, 2, rng)
    with pytest.raises(ValueError, match="shape"):
        res(np.array([]), 2, rng)
    for bad_m in (-1, 2.5, True, "3"):
        with pytest.raises(ValueError, match="M must"):
            res(ok, bad_m, rng)
    with pytest.raises(TypeError, match="Generator"):
        res(ok, 2, np.random.RandomState(0))
    # Small deviations from sum 1 are accepted (and absorbed by rescaling).
    assert res(np.array([0.25, 0.75 + 1e-9]), 2, rng).shape == (2,)


def test_registry():
    assert set(RESAMPLERS) == {"multinomial", "stratified", "systematic", "residual", "residual_systematic"}
    assert get_resampler("systematic") is rs.systematic
    f = lambda W, M, rng: np.zeros(M, dtype=np.int64)  # noqa: E731
    assert get_resampler(f) is f
    with pytest.raises(ValueError, match="unknown resampler 'sytematic'.*systematic"):
        get_resampler("sytematic")


def test_check_weights():
    np.testing.assert_array_equal(rs.check_weights([0.5, 0.5]), [0.5, 0.5])
    with pytest.raises(ValueError):
        rs.check_weights([0.5, 0.6])
