"""Generic particle filter: agreement with the Kalman filter on a linear-Gaussian model,
unbiasedness of the likelihood estimate, determinism, immutability, resampling policy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pfslam.filters import (
    AuxiliaryParticleFilter,
    KalmanFilter,
    ParticleFilter,
    ParticleState,
    bootstrap_filter,
    resample_state,
    reweight_state,
    summarize,
    take_particles,
    weighted_cov,
    weighted_mean,
)

# 1-D linear-Gaussian state-space model:
#   x_0 ~ N(0, 1),  x_t = A x_{t-1} + N(0, Q),  y_t = x_t + N(0, R).
A, Q, R, T = 0.9, 0.5, 1.0, 25


def _simulate(T_=T, seed=2024):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0)
    ys = []
    for _ in range(T_):
        x = A * x + rng.normal(0.0, np.sqrt(Q))
        ys.append(x + rng.normal(0.0, np.sqrt(R)))
    return np.array(ys)


def propose(p, u, rng):
    return A * p + rng.normal(0.0, np.sqrt(Q), size=p.shape)


def log_lik(p, y):
    return -0.5 * ((y - p) ** 2 / R + np.log(2 * np.pi * R))


def log_aux(p, u, y):
    """Exact predictive log-likelihood log p(y_t | x_{t-1}) = log N(y; A x, Q + R)."""
    s = Q + R
    return -0.5 * ((y - A * p) ** 2 / s + np.log(2 * np.pi * s))


def init(n, rng):
    return rng.normal(0.0, 1.0, size=n)


YS = _simulate()
KF = KalmanFilter(F=[[A]], H=[[1.0]], Q=[[Q]], R=[[R]]).filter([0.0], [[1.0]], YS[:, None])


def _make(kind, thr, resampler="systematic"):
    if kind == "apf":
        return AuxiliaryParticleFilter(
            propose=propose,
            log_weight=log_lik,
            log_aux=log_aux,
            ess_threshold=thr,
            init=init,
            resampler=resampler,
        )
    return ParticleFilter(
        propose=propose, log_weight=log_lik, ess_threshold=thr, init=init, resampler=resampler
    )


@pytest.mark.parametrize(("kind", "thr"), [("pf", 0.5), ("pf", 1.0), ("apf", 0.5)])
def test_agrees_with_kalman(kind, thr):
    """N = 20,000, T = 25.

    Posterior mean: the Monte Carlo error of a weighted estimate is about sqrt(P_t / ESS_t)
    (Kong, Liu & Wong 1994); resampling history adds a modest factor for this stable model.  Over
    10 seeds x 25 steps the largest |error| / sqrt(P_t / ESS_t) seen was 3.0; tolerance 5.

    Log-likelihood: over 20 runs the error of log p(y_1:25) had std ~0.03 (max 0.08); tolerance
    0.2 (> 6 std).  The posterior variance is checked to 10% (its relative MC error ~ 3%).
    """
    pf = _make(kind, thr)
    rng = np.random.default_rng(7)
    h = pf.filter(pf.initial_state(20_000, rng), None, YS, rng, angle_dims=(), with_cov=True)
    P = KF.covs[:, 0, 0]
    err = np.abs(h.mean - KF.means[:, 0])
    assert (err <= 5.0 * np.sqrt(P / h.ess)).all()
    np.testing.assert_allclose(h.cov, P, rtol=0.10)
    assert abs(h.log_likelihood[-1] - KF.log_likelihood) < 0.2
    # the running estimate tracks the exact running log-likelihood at every step
    assert np.abs(h.log_likelihood - np.cumsum(KF.log_likelihoods)).max() < 0.2


@pytest.mark.parametrize(("kind", "thr"), [("pf", 0.0), ("pf", 0.5), ("pf", 1.0), ("apf", 0.5)])
def test_likelihood_estimate_unbiased(kind, thr):
    """E[Z_hat] = Z exactly for any N (Del Moral 2004), with or without resampling.

    400 runs with N = 20 particles over 10 steps; the mean of Z_hat / Z is z-tested with its
    empirical standard error, |z| < 4.  The SE is ~0.03 with resampling and ~0.1-0.2 without
    (heavier tail).  Power: a wrong accumulation -- the unweighted mean of the incremental
    weights, which ignores the previous weights -- gives mean ratios of 0.13 (threshold 0) and
    1.21 (threshold 0.5) on this model, i.e. more than 5 SE away.
    """
    ys = YS[:10]
    exact = (
        KalmanFilter(F=[[A]], H=[[1.0]], Q=[[Q]], R=[[R]]).filter([0.0], [[1.0]], ys[:, None]).log_likelihood
    )
    pf = _make(kind, thr)
    rng = np.random.default_rng(100 + int(10 * thr))
    ratios = np.empty(400)
    for k in range(ratios.size):
        s = pf.initial_state(20, rng)
        for y in ys:
            s = pf.step(s, None, y, rng)
        ratios[k] = np.exp(s.log_likelihood - exact)
    se = ratios.std(ddof=1) / np.sqrt(ratios.size)
    assert abs(ratios.mean() - 1.0) < 4 * se
    assert se < 0.25  # the test has power


def test_same_seed_same_output_bit_for_bit():
    pf = _make("pf", 0.5, resampler="multinomial")

    def go(seed):
        rng = np.random.default_rng(seed)
        return list(pf.run(pf.initial_state(500, rng), None, YS, rng))

    a, b, c = go(3), go(3), go(4)
    for sa, sb in zip(a, b):
        assert np.array_equal(sa.particles, sb.particles)
        assert np.array_equal(sa.logw, sb.logw)
        assert sa.log_likelihood == sb.log_likelihood
        assert sa.n_resampled == sb.n_resampled
    assert not np.array_equal(a[-1].particles, c[-1].particles)


def test_step_does_not_mutate_input():
    pf = _make("pf", 1.0)
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=100)
    keep = x0.copy()
    s0 = ParticleState.initial(x0, logw=rng.normal(size=100))
    p_copy, w_copy = np.array(s0.particles), np.array(s0.logw)
    s1 = pf.step(s0, None, 0.3, rng)
    assert s1 is not s0 and s1.t == 1 and s0.t == 0
    np.testing.assert_array_equal(s0.particles, p_copy)
    np.testing.assert_array_equal(s0.logw, w_copy)
    np.testing.assert_array_equal(x0, keep)
    with pytest.raises(ValueError):
        s1.particles[0] = 1.0  # read-only view
    with pytest.raises(ValueError):
        s1.logw[0] = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s1.t = 5


def test_resampling_policy():
    rng = np.random.default_rng(1)
    for thr, expect in ((1.0, "always"), (0.0, "never")):
        pf = _make("pf", thr)
        states = list(pf.run(pf.initial_state(200, rng), None, YS, rng))
        n_res = [s.n_resampled for s in states]
        if expect == "always":
            assert n_res == list(range(1, T + 1))
            assert all(s.ancestors is not None and s.ancestors.shape == (200,) for s in states)
        else:
            assert n_res == [0] * T and all(s.ancestors is None for s in states)
    # threshold 0.5: resample exactly when the incoming ESS < N / 2
    pf = _make("pf", 0.5)
    s = pf.initial_state(200, rng)
    decisions = []
    for y in YS:
        s_new = pf.step(s, None, y, rng)
        decisions.append((s.ess < 100.0, s_new.n_resampled == s.n_resampled + 1))
        s = s_new
    assert all(a == b for a, b in decisions)
    assert any(a for a, _ in decisions) and not all(a for a, _ in decisions)


def test_controls_and_prediction_only_steps():
    """propose receives the controls; observation None keeps weights and log-likelihood."""

    def shift(p, u, rng):
        return p + u

    pf = ParticleFilter(propose=shift, log_weight=log_lik, ess_threshold=0.0)
    x0 = np.linspace(-1, 1, 11)
    lw0 = np.log(np.linspace(1, 2, 11))
    s0 = ParticleState.initial(x0, lw0)
    it = pf.run(s0, [1.0, 2.0, -0.5], None, np.random.default_rng(0))
    s1 = next(it)
    assert s1.t == 1
    np.testing.assert_allclose(s1.particles, x0 + 1.0)
    *_, s3 = it
    np.testing.assert_allclose(s3.particles, x0 + 2.5)
    np.testing.assert_allclose(s3.logw, s0.logw)
    assert s3.log_likelihood == 0.0 and s3.t == 3
    with pytest.raises(ValueError):
        list(pf.run(s0, [1.0, 2.0], [0.0], np.random.default_rng(0)))
    with pytest.raises(ValueError, match="give controls"):
        pf.run(s0, None, None, np.random.default_rng(0))


def test_summarize_history():
    pf = _make("pf", 0.5)
    rng = np.random.default_rng(2)
    states = list(pf.run(pf.initial_state(300, rng), None, YS, rng))
    h = summarize(iter(states), angle_dims=())
    assert h.mean.shape == (T,) and h.ess.shape == (T,) and h.cov is None
    np.testing.assert_array_equal(h.t, np.arange(1, T + 1))
    assert h.final is states[-1]
    assert h.log_likelihood[-1] == states[-1].log_likelihood
    np.testing.assert_array_equal(h.resampled, [s.ancestors is not None for s in states])
    assert h.mean[4] == pytest.approx(np.sum(states[4].W * states[4].particles))
    with pytest.raises(ValueError, match="no states"):
        summarize([])


class _Motion:
    def sample(self, p, u, rng):
        return propose(p, u, rng)


class _Sensor:
    def log_likelihood(self, p, y):
        return log_lik(p, y)


def test_model_adapter_equals_callables():
    def go(pf):
        rng = np.random.default_rng(5)
        return pf.filter(pf.initial_state(100, rng), None, YS, rng, angle_dims=())

    ref = go(ParticleFilter(propose=propose, log_weight=log_lik, init=init))
    for pf in (
        ParticleFilter(propose=_Motion(), log_weight=_Sensor(), init=init),
        bootstrap_filter(motion=_Motion(), sensor=_Sensor(), init=init),
    ):
        h = go(pf)
        np.testing.assert_array_equal(h.mean, ref.mean)
        np.testing.assert_array_equal(h.log_likelihood, ref.log_likelihood)
    with pytest.raises(TypeError):
        bootstrap_filter(motion=object(), sensor=_Sensor())


def test_structured_particles_resampled_together():
    """A dict of arrays (e.g. FastSLAM poses and landmark means) keeps each particle together."""
    N = 50
    poses = np.zeros((N, 3))
    poses[:, 0] = np.arange(N)
    lms = np.repeat(np.arange(N, dtype=float)[:, None, None], 4, axis=1) * np.ones((1, 1, 2))

    def prop(p, u, rng):
        return {"pose": p["pose"], "lm": p["lm"]}

    def lw(p, y):
        return -0.1 * (p["pose"][:, 0] - y) ** 2

    pf = ParticleFilter(propose=prop, log_weight=lw, ess_threshold=1.0, resampler="multinomial")
    s = ParticleState.initial({"pose": poses, "lm": lms})
    rng = np.random.default_rng(0)
    for y in (10.0, 20.0, 30.0):
        s = pf.step(s, None, y, rng)
        np.testing.assert_array_equal(s.particles["pose"][:, 0], s.particles["lm"][:, 0, 0])
    assert s.particles["lm"].shape == (N, 4, 2)
    with pytest.raises(ValueError, match="same leading axis"):
        ParticleState.initial({"pose": poses, "lm": lms[:3]})


def test_resample_and_reweight_state_known_answers():
    s = ParticleState.initial(np.array([1.0, 2.0]))
    r = reweight_state(s, np.log([1.0, 3.0]))
    np.testing.assert_allclose(r.W, [0.25, 0.75])
    assert r.log_likelihood == pytest.approx(np.log(2.0))  # 0.5 * 1 + 0.5 * 3
    r2 = reweight_state(r, np.log([2.0, 2.0]))
    assert r2.log_likelihood == pytest.approx(np.log(2.0) + np.log(2.0))
    one = ParticleState.initial(np.arange(4.0), logw=[-np.inf, -np.inf, 0.0, -np.inf])
    rs = resample_state(one, "stratified", np.random.default_rng(0), M=6)
    np.testing.assert_array_equal(rs.particles, np.full(6, 2.0))
    np.testing.assert_array_equal(rs.ancestors, np.full(6, 2))
    assert rs.n_resampled == 1 and rs.N == 6
    np.testing.assert_allclose(rs.W, 1 / 6)
    with pytest.raises(ValueError, match="lost track"):
        reweight_state(s, [-np.inf, -np.inf])
    np.testing.assert_array_equal(take_particles((np.arange(3), np.arange(3) * 2), [2, 0]), ([2, 0], [4, 0]))


def test_error_checks():
    rng = np.random.default_rng(0)
    s = ParticleState.initial(np.zeros(10))
    with pytest.raises(ValueError, match="propose returned 9"):
        ParticleFilter(propose=lambda p, u, r: p[:9], log_weight=log_lik).step(s, None, 0.0, rng)
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        ParticleFilter(propose=propose, log_weight=lambda p, y: np.zeros(3)).step(s, None, 0.0, rng)
    with pytest.raises(ValueError, match="NaN"):
        ParticleFilter(propose=propose, log_weight=lambda p, y: p * np.nan).step(s, None, 0.0, rng)
    with pytest.raises(ValueError, match="lost track"):
        ParticleFilter(propose=propose, log_weight=lambda p, y: p - np.inf).step(s, None, 0.0, rng)
    with pytest.raises(ValueError, match="ess_threshold"):
        ParticleFilter(propose=propose, log_weight=log_lik, ess_threshold=1.5)
    with pytest.raises(ValueError, match="unknown resampler"):
        ParticleFilter(propose=propose, log_weight=log_lik, resampler="fancy")
    with pytest.raises(ValueError, match="no init"):
        ParticleFilter(propose=propose, log_weight=log_lik).initial_state(10, rng)
    with pytest.raises(TypeError, match="Generator"):
        ParticleFilter(propose=propose, log_weight=log_lik).step(s, None, 0.0, 0)
    with pytest.raises(ValueError, match="normalized"):
        ParticleState(particles=np.zeros(3), logw=np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        ParticleState(particles=np.zeros(3), logw=np.full(2, -np.log(2)))


def test_weighted_mean_and_cov():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(400, 3))
    x[:, 2] = rng.uniform(-0.5, 0.5, 400)
    w = rng.random(400)
    w /= w.sum()
    mu = weighted_mean(x, w)
    np.testing.assert_allclose(mu[:2], w @ x[:, :2], rtol=1e-12)
    np.testing.assert_allclose(mu[2], np.arctan2(w @ np.sin(x[:, 2]), w @ np.cos(x[:, 2])), rtol=1e-12)
    # linear dims: same as numpy's weighted (biased) covariance
    c = weighted_cov(x, w, angle_dims=())
    np.testing.assert_allclose(c, np.cov(x.T, aweights=w, bias=True), rtol=1e-10, atol=1e-14)
    # headings across the +-pi cut: mean pi (not 0), variance 0.1^2
    poses = np.array([[0.0, 0.0, np.pi - 0.1], [2.0, 0.0, -np.pi + 0.1]])
    W = np.array([0.5, 0.5])
    m = weighted_mean(poses, W)
    assert abs(abs(m[2]) - np.pi) < 1e-12 and m[0] == pytest.approx(1.0)
    c = weighted_cov(poses, W)
    assert c[2, 2] == pytest.approx(0.01, rel=1e-9) and c[0, 0] == pytest.approx(1.0)
    # 1-D particles
    assert weighted_mean(np.array([1.0, 3.0]), [0.25, 0.75], angle_dims=()) == pytest.approx(2.5)
    assert weighted_cov(np.array([1.0, 3.0]), [0.25, 0.75], angle_dims=()) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="angle_dims=()"):
        weighted_mean(np.zeros((4, 2)), np.full(4, 0.25))
    with pytest.raises(ValueError, match="W must have shape"):
        weighted_mean(np.zeros((4, 3)), np.full(3, 1 / 3))
