"""Tests of the particle score, filter derivative and observed information, and of the
estimators built on them, against the exact Kalman answers of a linear-Gaussian AR(1) model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from pfslam.filters.kalman import numerical_jacobian
from pfslam.filters.score import (
    ConstantStep,
    LinearGaussianAR1,
    MarginalScore,
    PathScore,
    PowerStep,
    batch_estimate,
    recursive_mle,
)


@pytest.fixture(scope="module")
def ar1_data():
    m = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0, proposal_kind="optimal")
    _, y = m.simulate(50, np.random.default_rng(0))
    return m, y


def run_score(cls, model, y, seeds, n, hessian=False):
    S, I = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        sf = cls(model, hessian=hessian)
        st = sf.initial(n, rng)
        for new in sf.run(st, None, y, rng):
            st = new
        S.append(st.score)
        I.append(st.info)
    return np.array(S), (np.array(I) if hessian else None)


def test_ar1_gradients_and_hessians_match_finite_differences():
    m = LinearGaussianAR1(phi=0.7, q=0.8, r=1.3)
    rng = np.random.default_rng(1)
    new, old = rng.normal(size=(6, 1)), rng.normal(size=(6, 1))
    y = np.array([0.4])
    th = m.theta

    def lf(t):
        return m.with_theta(t).log_transition(new, old)

    def lg(t):
        return m.with_theta(t).log_likelihood(new, y)

    np.testing.assert_allclose(m.grad_log_transition(new, old), numerical_jacobian(lf, th), atol=1e-7)
    np.testing.assert_allclose(m.grad_log_likelihood(new, y), numerical_jacobian(lg, th), atol=1e-7)

    def gf(t):
        return m.with_theta(t).grad_log_transition(new, old).reshape(-1)

    def gg(t):
        return m.with_theta(t).grad_log_likelihood(new, y).reshape(-1)

    np.testing.assert_allclose(
        m.hess_log_transition(new, old).reshape(-1, 3), numerical_jacobian(gf, th), atol=1e-6
    )
    np.testing.assert_allclose(
        m.hess_log_likelihood(new, y).reshape(-1, 3), numerical_jacobian(gg, th), atol=1e-6
    )
    # a subset of free parameters selects the matching entries
    sub = LinearGaussianAR1(phi=0.7, q=0.8, r=1.3, free=("r", "phi"))
    np.testing.assert_allclose(sub.grad_log_transition(new, old), m.grad_log_transition(new, old)[:, [2, 0]])
    np.testing.assert_allclose(
        sub.hess_log_likelihood(new, y), m.hess_log_likelihood(new, y)[:, [2, 0]][:, :, [2, 0]]
    )


def test_marginal_score_and_information_match_kalman(ar1_data):
    # Known answer: finite differences of the exact Kalman log-likelihood.  6 seeds, N = 150:
    # the marginal estimate's sd was ~0.45 per component (measured over 8 seeds at N = 200), so
    # 4 standard errors of the mean is ~0.75; the O(T / N) bias is ~0.05 here.  The observed
    # information is within 5% (Frobenius) of the exact one (measured error 0.3%).
    m, y = ar1_data
    S, I = run_score(MarginalScore, m, y, range(6), 150, hessian=True)
    exact = m.exact_score(y)
    sd = S.std(axis=0, ddof=1)
    assert np.all(sd < 1.0)
    assert np.all(np.abs(S.mean(axis=0) - exact) < 4 * sd / np.sqrt(6) + 0.05)
    ei = m.exact_information(y)
    assert np.linalg.norm(I.mean(axis=0) - ei) < 0.05 * np.linalg.norm(ei)
    # a state satisfies sum_i W_i beta_i = 0 (the filter derivative integrates to zero)
    rng = np.random.default_rng(9)
    sf = MarginalScore(m, hessian=True)
    st = sf.step(sf.initial(100, rng), None, y[0], rng)
    np.testing.assert_allclose(st.filter_derivative.sum(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.tensordot(st.W, st.gamma, axes=(0, 0)), 0.0, atol=1e-10)


def test_path_score_consistent_but_noisier(ar1_data):
    # The path-space score is also centred on the exact score at small T, but its Monte Carlo
    # variance is larger (path degeneracy); the ratio was ~5-7 here, the test asks for 2.
    m, y = ar1_data
    Sm, _ = run_score(MarginalScore, m, y, range(10, 18), 100)
    Sp, _ = run_score(PathScore, m, y, range(10, 18), 100)
    exact = m.exact_score(y)
    sdp = Sp.std(axis=0, ddof=1)
    assert np.all(np.abs(Sp.mean(axis=0) - exact) < 4 * sdp / np.sqrt(8) + 0.1)
    assert Sp.var(axis=0).sum() > 2 * Sm.var(axis=0).sum()


def test_path_score_information_louis(ar1_data):
    m, y = ar1_data
    _, I = run_score(PathScore, m, y[:20], range(4), 500, hessian=True)
    ei = m.exact_information(y[:20])
    assert np.linalg.norm(I.mean(axis=0) - ei) < 0.15 * np.linalg.norm(ei)


def test_recursive_mle_recovers_phi():
    # Online estimation from phi = 0.4 (q, r known); after 2000 steps the Newton-type
    # recursions are within 0.03 of the batch MLE (0.799 on this data; its own sd ~0.015).
    true = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0, free=("phi",))
    _, y = true.simulate(2000, np.random.default_rng(1))
    mle = minimize_scalar(
        lambda p: -true.exact_log_likelihood(y, [p]), bounds=(-0.99, 0.99), method="bounded"
    ).x
    res = recursive_mle(
        true, [0.4], None, y, np.random.default_rng(2), N=100,
        step=PowerStep(1 / 50, 1.0, 50), direction="fisher", burn_in=50,
    )  # fmt: skip
    assert abs(res.theta[0] - mle) < 0.03
    assert res.path.shape == (2001, 1) and res.path[0, 0] == 0.4
    np.testing.assert_allclose(res.theta_avg, res.path[1001:].mean(axis=0))
    assert abs(res.theta_avg[0] - mle) < 0.05
    # plain gradient ascent gets there too, more slowly
    res_g = recursive_mle(
        true, [0.4], None, y[:1000], np.random.default_rng(3), N=100, step=PowerStep(0.1, 0.7, 10),
    )  # fmt: skip
    assert abs(res_g.theta[0] - 0.8) < 0.1


def test_recursive_mle_windowed_centred_fisher():
    # Stochastic Newton (gamma_t = 2 / (20 + t)) with the windowed covariance of the score
    # increments as the direction matrix: from phi = 0.4, q = 2.5 (truth 0.8, 1.0) the final
    # iterate is within 0.05 / 0.15 of the batch MLE after 2000 steps (its own sd ~0.015 / 0.06).
    import scipy.optimize

    true = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0, free=("phi", "q"))
    _, y = true.simulate(2000, np.random.default_rng(4))
    mle = scipy.optimize.minimize(
        lambda p: -true.exact_log_likelihood(y, p), [0.8, 1.0], method="Nelder-Mead",
        options={"xatol": 1e-5, "fatol": 1e-7},
    ).x  # fmt: skip

    def project(th):
        return np.array([np.clip(th[0], -0.95, 0.95), max(th[1], 0.05)])

    kw = dict(N=100, step=PowerStep(2 / 20, 1.0, 20), direction="fisher", burn_in=20, project=project,
              max_step=0.1)  # fmt: skip
    res = recursive_mle(true, [0.4, 2.5], None, y, np.random.default_rng(5), window=200, center=True, **kw)
    assert np.all(np.abs(res.theta - mle) < [0.05, 0.15]), (res.theta, mle)
    # a window at least as long as the run is the plain running mean, bit for bit
    a = recursive_mle(true, [0.4, 2.5], None, y[:100], np.random.default_rng(6), window=100, **kw)
    b = recursive_mle(true, [0.4, 2.5], None, y[:100], np.random.default_rng(6), **kw)
    np.testing.assert_array_equal(a.path, b.path)
    with pytest.raises(ValueError, match="center"):
        recursive_mle(true, [0.4, 2.5], None, y[:10], np.random.default_rng(0), N=10, center=True)
    with pytest.raises(ValueError, match="window"):
        recursive_mle(true, [0.4, 2.5], None, y[:10], np.random.default_rng(0), N=10, window=0)


def test_batch_newton_reaches_mle():
    true = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0, free=("phi",))
    _, y = true.simulate(300, np.random.default_rng(1))
    mle = minimize_scalar(
        lambda p: -true.exact_log_likelihood(y, [p]), bounds=(-0.99, 0.99), method="bounded"
    ).x
    res = batch_estimate(true, [0.4], None, y, np.random.default_rng(3), N=100, n_iter=4, direction="newton")
    assert abs(res.theta[0] - mle) < 0.02
    assert res.path.shape == (5, 1)
    # gradient steps (scaled by 1/T) with a constant step size move towards the MLE
    res_g = batch_estimate(
        true,
        [0.4],
        None,
        y,
        np.random.default_rng(3),
        N=100,
        n_iter=3,
        direction="gradient",
        step=ConstantStep(0.3),
    )
    assert res_g.theta[0] > 0.5


def test_score_deterministic(ar1_data):
    m, y = ar1_data
    a, _ = run_score(MarginalScore, m, y[:10], [5, 5], 50)
    np.testing.assert_array_equal(a[0], a[1])


def test_score_errors(ar1_data):
    m, y = ar1_data

    class NoGrad:
        theta = np.zeros(1)

        def transition(self, p, u):
            return m.transition(p, u)

        def log_likelihood(self, p, y):
            return m.log_likelihood(p, y)

    with pytest.raises(TypeError, match="grad_log_transition"):
        MarginalScore(NoGrad())
    with pytest.raises(ValueError, match="observation"):
        sf = MarginalScore(m)
        sf.step(sf.initial(10, np.random.default_rng(0)), None, None, np.random.default_rng(0))
    with pytest.raises(ValueError, match="direction"):
        recursive_mle(m, m.theta, None, y, np.random.default_rng(0), N=10, direction="bfgs")
    with pytest.raises(ValueError, match="kappa"):
        PowerStep(1.0, kappa=2.0)


class _FusedAR1:
    """LinearGaussianAR1 with the optional fused ``transition_score_sums`` hook (dense numpy)."""

    def __init__(self, m, bad_shape=False):
        self.m, self.bad_shape = m, bad_shape

    def __getattr__(self, k):
        return getattr(self.m, k)

    def transition_score_sums(self, new, old, control, logw_old, beta):
        a = self.m.log_transition(new[:, None], old[None, :], control) + logw_old[None, :]
        log_pred = np.logaddexp.reduce(a, axis=1)
        om = np.exp(a - log_pred[:, None])
        G = self.m.grad_log_transition(new[:, None], old[None, :], control)
        ubar = np.einsum("ij,ijp->ip", om, G + beta[None])
        return (log_pred[:-1] if self.bad_shape else log_pred), ubar


def test_marginal_score_fused_hook_gives_the_same_score(ar1_data):
    """A model's fused pairwise sums replace the blocked ones: same score, same weights."""
    m, y = ar1_data
    out = []
    for model in (m, _FusedAR1(m)):
        rng = np.random.default_rng(4)
        sf = MarginalScore(model)
        states = list(sf.run(sf.initial(60, rng), None, y[:20], rng))
        out.append(states[-1])
    np.testing.assert_allclose(out[1].score, out[0].score, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out[1].logw, out[0].logw, rtol=1e-10, atol=1e-12)
    assert np.abs(out[0].score).max() > 0.1  # not a trivially zero score
    rng = np.random.default_rng(4)
    sf = MarginalScore(_FusedAR1(m, bad_shape=True))
    with pytest.raises(ValueError, match="transition_score_sums"):
        sf.step(sf.initial(10, rng), None, y[0], rng)
