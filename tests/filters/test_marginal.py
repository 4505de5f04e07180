"""Tests of the marginal particle filter against the Kalman filter and the path-space filter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from pfslam.filters import ParticleState
from pfslam.filters.kernels_n2 import CallableKernel, GaussianKernel
from pfslam.filters.marginal import (
    LinearGaussianModel,
    MarginalParticleFilter,
    marginal_log_weights,
    marginal_reweight,
)

F = np.array([[0.9, 0.1], [0.0, 0.8]])
H = np.array([[1.0, 0.0]])
Q = np.diag([0.5, 0.3])
R = np.array([[0.2]])


def lg_model(**kw):
    return LinearGaussianModel(F, H, Q, R, np.zeros(2), np.eye(2), **kw)


@pytest.fixture(scope="module")
def data():
    model = lg_model()
    x, y = model.simulate(25, np.random.default_rng(0))
    kf = model.kalman().filter(model.m0, model.P0, list(y))
    return y, kf


@pytest.mark.parametrize("auxiliary", [False, True])
def test_mpf_matches_kalman(data, auxiliary):
    # Known answer: the filtered means and log p(y_1:T) of the Kalman filter.  Tolerances: the
    # mean error is divided by the Monte Carlo standard error sqrt(P_kk / N); over 25 times x 2
    # components x 8 seeds (400 values, with ESS ~ 0.7 N) |z| < 5.5 holds with probability
    # > 0.99.  The log-likelihood's Monte Carlo sd is ~0.15 at N = 500 (measured over 20 seeds),
    # so the mean over 8 seeds is within 0.2 of the truth (> 3.5 sd).
    y, kf = data
    model = lg_model()
    n = 500
    sd = np.sqrt(np.diagonal(kf.covs, axis1=1, axis2=2) / n)
    lls = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        pf = MarginalParticleFilter(model, auxiliary=auxiliary)
        h = pf.filter(pf.initial_state(n, rng), None, list(y), rng)
        z = (h.mean - kf.means) / sd
        assert np.abs(z).max() < 5.5
        lls.append(h.log_likelihood[-1])
    assert abs(np.mean(lls) - kf.log_likelihood) < 0.2


def test_fully_adapted_auxiliary_mpf_has_uniform_weights(data):
    # Optimal proposal + exact predictive likelihood: the proposal mixture is proportional to
    # the target, so every weight is 1/N and the increment is log sum_j W_j p(y | x_j) exactly.
    y, _ = data
    model = lg_model()
    rng = np.random.default_rng(1)
    pf = MarginalParticleFilter(model, auxiliary=True)
    st = ParticleState.initial(model.initial(300, rng), rng.normal(size=300))
    new = pf.step(st, None, y[0], rng)
    np.testing.assert_allclose(new.logw, -np.log(300), atol=1e-10)
    expected = logsumexp(st.logw + model.log_aux(st.particles, None, y[0]))
    assert abs(new.log_likelihood - expected) < 1e-10


def test_mpf_weight_variance_is_lower():
    # Rao-Blackwell (Klaas et al. sec. 3.1): on one fixed case (same previous particles,
    # observation and seed) the MPF weights vary less than the path-space weights with the
    # same proposal (here the optimal proposal with its variance doubled), and much less than
    # the bootstrap weights.  Over 8 seeds the ratios were 0.28-0.31 and 0.11-0.13; the
    # thresholds leave a wide margin.
    class Inflated(LinearGaussianModel):
        def proposal(self, particles, control, obs):
            k = super().proposal(particles, control, obs)
            return GaussianKernel(k.means, 2.0 * k.cov)

    args = ([[0.9]], [[1.0]], [[1.0]], [[0.5]], [0.0], [[1.0]])
    infl = Inflated(*args)
    boot = LinearGaussianModel(*args, proposal="prior")
    st = ParticleState.initial(infl.initial(2000, np.random.default_rng(2)))
    yy = np.array([1.5])

    def var_w(model, marginal):
        s = MarginalParticleFilter(model, marginal=marginal).step(st, None, yy, np.random.default_rng(3))
        return np.var(np.exp(s.logw) * s.N)

    v_mpf, v_pf, v_boot = var_w(infl, True), var_w(infl, False), var_w(boot, True)
    assert v_mpf < 0.5 * v_pf
    assert v_mpf < 0.25 * v_boot


def test_prior_proposal_mpf_weights_are_likelihoods(data):
    # q = f: the two mixtures cancel; the weights are g(y | x_i) normalized.
    y, _ = data
    model = lg_model(proposal="prior")
    rng = np.random.default_rng(4)
    st = ParticleState.initial(model.initial(100, rng))
    s = MarginalParticleFilter(model).propagate(st, None, y[0], np.random.default_rng(5))
    lg = model.log_likelihood(s.particles, y[0])
    np.testing.assert_allclose(s.logw, lg - logsumexp(lg), atol=1e-12)


def test_fast_mpf_matches_exact_on_same_particles():
    # same seed -> same components and particles; the fast sums change each weight by a
    # relative error <= ~4 rtol (two sums, normalization)
    model = LinearGaussianModel([[0.9]], [[1.0]], [[1.0]], [[0.5]], [0.0], [[2.0]])
    rng = np.random.default_rng(6)
    st = ParticleState.initial(model.initial(5000, rng), rng.normal(size=5000))
    y = np.array([1.3])
    ex = MarginalParticleFilter(model, method="exact").step(st, None, y, np.random.default_rng(7))
    fa = MarginalParticleFilter(model, method="fast", rtol=1e-4).step(st, None, y, np.random.default_rng(7))
    np.testing.assert_array_equal(ex.particles, fa.particles)
    rel = np.abs(np.expm1(fa.logw - ex.logw)).max()
    assert rel <= 1e-3
    assert abs(fa.log_likelihood - ex.log_likelihood) < 1e-3


def test_mpf_deterministic(data):
    y, _ = data
    model = lg_model()
    out = []
    for _ in range(2):
        rng = np.random.default_rng(42)
        pf = MarginalParticleFilter(model, auxiliary=True)
        h = pf.filter(pf.initial_state(200, rng), None, list(y[:5]), rng)
        out.append((h.final.particles.copy(), h.final.logw.copy(), h.log_likelihood.copy()))
    for a, b in zip(out[0], out[1], strict=True):
        np.testing.assert_array_equal(a, b)


def test_prediction_only_step():
    model = lg_model()
    rng = np.random.default_rng(8)
    st = ParticleState.initial(model.initial(50, rng))
    s = MarginalParticleFilter(model).step(st, None, None, rng)
    np.testing.assert_allclose(s.logw, -np.log(50))
    assert s.log_likelihood == 0.0 and s.t == 1


def test_marginal_reweight_general_callables():
    # MCL-style call with broadcasting log densities: compare with a direct double sum.
    rng = np.random.default_rng(9)
    prev = rng.normal(size=(60, 3))
    W = rng.random(60)
    W /= W.sum()
    new = rng.normal(size=(80, 3))
    lg = rng.normal(size=80)

    def f(a, b):
        return -0.5 * ((a - b) ** 2).sum(-1) / 0.4

    def q(a, b):
        return -0.5 * ((a - b) ** 2).sum(-1) / 0.9 - 1.5 * np.log(0.9 / 0.4)

    lw, inc = marginal_reweight(prev, W, new, f, lg, proposal_logpdf=q, block=7)
    num = lg + logsumexp(f(new[:, None], prev[None]) + np.log(W), axis=1)
    den = logsumexp(q(new[:, None], prev[None]) + np.log(W), axis=1)
    ref = num - den
    np.testing.assert_allclose(lw, ref - logsumexp(ref), atol=1e-12)
    assert abs(inc - (logsumexp(ref) - np.log(80))) < 1e-12
    # motion proposal: the weights are the normalized likelihoods
    lw2, _ = marginal_reweight(prev, W, new, f, lambda x: lg)
    np.testing.assert_allclose(lw2, lg - logsumexp(lg), atol=1e-13)
    with pytest.raises(ValueError, match="prev_W"):
        marginal_reweight(prev, W * 2, new, f, lg)
    with pytest.raises(ValueError, match="obs_loglik"):
        marginal_reweight(prev, W, new, f, lg[:5])


def test_mpf_with_callable_kernels_equals_gaussian_kernels():
    # the same model through the generic (NumPy) kernel path gives the same step
    model = LinearGaussianModel([[0.9]], [[1.0]], [[1.0]], [[0.5]], [0.0], [[2.0]])

    class Generic:
        def transition(self, p, u):
            return CallableKernel(
                lambda a, b: -0.5 * ((a - b @ model.F.T) ** 2).sum(-1) / 1.0 - 0.5 * np.log(2 * np.pi),
                p,
                sampler=lambda old, rng: old @ model.F.T + rng.standard_normal(old.shape),
            )

        def proposal(self, p, u, y):
            k = model.proposal(p, u, y)
            s2 = float(k.cov[0, 0])
            A, Bm = float(model._A[0, 0]), float((model._Bm @ y)[0])
            return CallableKernel(
                lambda a, b: -0.5 * ((a - (A * b + Bm)) ** 2).sum(-1) / s2 - 0.5 * np.log(2 * np.pi * s2),
                p,
                sampler=lambda old, rng: A * old + Bm + np.sqrt(s2) * rng.standard_normal(old.shape),
            )

        log_likelihood = staticmethod(model.log_likelihood)

    rng = np.random.default_rng(10)
    st = ParticleState.initial(model.initial(300, rng), rng.normal(size=300))
    y = np.array([0.7])
    a = MarginalParticleFilter(model).step(st, None, y, np.random.default_rng(11))
    b = MarginalParticleFilter(Generic()).step(st, None, y, np.random.default_rng(11))
    np.testing.assert_allclose(a.particles, b.particles, atol=1e-12)
    np.testing.assert_allclose(a.logw, b.logw, atol=1e-9)


def test_marginal_log_weights_and_errors():
    lw, inc = marginal_log_weights([0.0, -np.inf, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(np.exp(lw), [0.5, 0.0, 0.5])
    assert abs(inc - np.log(2 / 3)) < 1e-14
    with pytest.raises(ValueError, match="log_prop"):
        marginal_log_weights([0.0], [0.0], [-np.inf])
    with pytest.raises(TypeError):
        MarginalParticleFilter(object())
    with pytest.raises(ValueError, match="method"):
        MarginalParticleFilter(lg_model(), method="approx")
    with pytest.raises(TypeError, match="log_aux"):

        class NoAux:
            def transition(self, p, u):
                return GaussianKernel(p, 1.0)

            def log_likelihood(self, p, y):
                return np.zeros(len(p))

        MarginalParticleFilter(NoAux(), auxiliary=True)
