"""Tests of the pilot-fitted defensive proposal: exact mixture density (also wrapped on angles),
unbiased marginal likelihood against the Kalman filter, and the lower variance that is its point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.filters.marginal import LinearGaussianModel, MarginalParticleFilter
from pfslam.filters.pilot import DefensiveMixture, PilotProposal
from pfslam.filters.score import LinearGaussianAR1, MarginalScore

F = np.array([[0.9, 0.1], [0.0, 0.8]])
H = np.array([[1.0, 0.0]])
Q = np.diag([0.5, 0.3])
R_SHARP = np.array([[0.01]])  # observation sd 0.1 against a motion sd of 0.7: few particles hit


class _Shift:
    """Transition kernel ``x + N(0, s^2 I)`` of fixed previous particles, wrapped on ``angular``."""

    def __init__(self, prev, s, angular=()):
        self.prev, self.s, self.angular = np.asarray(prev, dtype=np.float64), float(s), angular

    def sample(self, idx, rng):
        x = self.prev[idx] + rng.normal(size=(len(idx), self.prev.shape[1])) * self.s
        for a in self.angular:
            x[:, a] = (x[:, a] + math.pi) % (2 * math.pi) - math.pi
        return x

    def log_pdf(self, x, idx):
        r = x - self.prev[idx]
        return (-0.5 * (r / self.s) ** 2 - math.log(self.s * math.sqrt(2 * math.pi))).sum(axis=1)


def test_wrapped_gaussian_density_integrates_to_one_and_matches_its_samples():
    # Known answer: a density on (-pi, pi] integrates to 1 (trapezoid on 20,001 points, error
    # ~1e-8); the samples' histogram matches the density: 40 bins, 200,000 draws, every bin
    # within 5 binomial standard errors.
    sd = 1.2  # wide: the +-2 pi images matter (mass beyond pi of N(2.5, 1.2^2) is ~35 %)
    f = _Shift(np.zeros((1, 1)), 1.0, angular=(0,))
    mix = DefensiveMixture(f, np.array([2.5]), np.array([[sd]]), 0.5, (0,))
    grid = np.linspace(-math.pi, math.pi, 20001)
    dens = np.exp(mix.log_gauss(grid[:, None]))
    assert abs(np.trapezoid(dens, grid) - 1.0) < 1e-6
    rng = np.random.default_rng(3)
    z = mix.sample(np.zeros(200_000, dtype=np.int64), rng)[:, 0]
    assert z.min() >= -math.pi and z.max() <= math.pi
    # half the draws from the Gaussian, half from the (wrapped) N(0, 1) transition
    edges = np.linspace(-math.pi, math.pi, 41)
    counts, _ = np.histogram(z, edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    width = edges[1] - edges[0]
    images = mid + 2 * math.pi * np.arange(-1, 2)[:, None]
    p_trans = np.exp(-0.5 * images**2).sum(axis=0) / math.sqrt(2 * math.pi)
    p = width * (0.5 * np.exp(mix.log_gauss(mid[:, None])) + 0.5 * p_trans)
    se = np.sqrt(200_000 * p * (1 - p))
    assert np.all(np.abs(counts - 200_000 * p) < 5 * se)


def test_fit_uses_the_circular_mean_across_the_wrap():
    # Pilot particles around theta = pi (half of them just below -pi + ...): the fitted mean is
    # near pi, not near 0, and the fitted sd near the true 0.05 (times the inflation).
    prev = np.array([[0.0, math.pi - 0.01]])
    f = _Shift(prev, 0.05, angular=(1,))
    pp = PilotProposal(inflate=1.0, size=4000, angular=(1,))
    mix = pp.fit(f, np.zeros(1), lambda x: np.zeros(len(x)), lambda W, n, rng: np.zeros(n, dtype=np.int64),
                 4000, np.random.default_rng(0))  # fmt: skip
    assert mix is not None
    assert abs(((mix.mean[1] - (math.pi - 0.01)) + math.pi) % (2 * math.pi) - math.pi) < 0.01
    sd = np.sqrt(np.diag(mix.chol @ mix.chol.T))
    np.testing.assert_allclose(sd, [0.05, 0.05], rtol=0.05)


def test_fit_refuses_a_degenerate_pilot():
    f = _Shift(np.zeros((3, 2)), 1.0)
    pp = PilotProposal()
    # one particle carries all the weight: ESS 1 < 3
    def lg(x):
        out = np.full(len(x), -np.inf)
        out[0] = 0.0
        return out

    mix = pp.fit(f, np.log(np.full(3, 1 / 3)), lg, lambda W, n, rng: np.zeros(n, dtype=np.int64),
                 50, np.random.default_rng(1))  # fmt: skip
    assert mix is None


def _ll_runs(model, y, pilot, seeds, n):
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        pf = MarginalParticleFilter(model, pilot=pilot)
        h = pf.filter(pf.initial_state(n, rng), None, list(y), rng)
        out.append(h.log_likelihood[-1])
    return np.array(out)


def test_pilot_mpf_is_unbiased_and_lowers_the_variance():
    # Known answer: p(y_1:T) of the Kalman filter.  A sharp observation (sd 0.1, motion sd 0.7),
    # N = 150, 40 seeds; pilot of 600.  Measured: sd of log p_hat 1.17 with the transition as
    # proposal, 0.45 with the pilot (variance 6.8x lower); log mean p_hat / p = -0.05 (the
    # estimate of p, not of log p, is unbiased).  Asserted: variance >= 3x lower, and
    # |log mean p_hat / p| < 0.25 (the sd of that mean is ~0.08 here).
    model = LinearGaussianModel(F, H, Q, R_SHARP, np.zeros(2), np.eye(2), proposal="prior")
    _, y = model.simulate(25, np.random.default_rng(0))
    exact = model.kalman().filter(model.m0, model.P0, list(y)).log_likelihood
    seeds = range(40)
    plain = _ll_runs(model, y, None, seeds, 150)
    piloted = _ll_runs(model, y, PilotProposal(size=600), seeds, 150)
    assert abs(np.log(np.mean(np.exp(piloted - exact)))) < 0.25, (piloted.mean(), exact)
    assert piloted.var(ddof=1) * 3 < plain.var(ddof=1), (piloted.std(ddof=1), plain.std(ddof=1))


def test_pilot_marginal_score_matches_kalman_score():
    # Known answer: the exact score (finite differences of the Kalman log-likelihood) of an AR(1)
    # model with a sharp observation (r = 0.02 against q = 1).  8 seeds, N = 150; with the pilot
    # the mean over seeds is within 4 standard errors (+ the O(T/N) bias allowance 0.1) of it.
    m = LinearGaussianAR1(phi=0.8, q=1.0, r=0.02, proposal_kind="prior")
    _, y = m.simulate(40, np.random.default_rng(2))
    exact = m.exact_score(y)
    S = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        sf = MarginalScore(m, pilot=PilotProposal())
        st = list(sf.run(sf.initial(150, rng), None, y, rng))[-1]
        S.append(st.score)
    S = np.array(S)
    se = S.std(axis=0, ddof=1) / math.sqrt(len(S))
    assert np.all(np.abs(S.mean(axis=0) - exact) < 4 * se + 0.1), (S.mean(axis=0), exact, se)


def test_pilot_settings_are_checked():
    with pytest.raises(ValueError, match="fraction"):
        PilotProposal(fraction=1.0)
    with pytest.raises(ValueError, match="inflate"):
        PilotProposal(inflate=0.0)
    with pytest.raises(ValueError, match="size"):
        PilotProposal(size=1)
    model = LinearGaussianModel(F, H, Q, R_SHARP, np.zeros(2), np.eye(2), proposal="prior")
    with pytest.raises(ValueError, match="auxiliary"):
        MarginalParticleFilter(model, auxiliary=True, pilot=PilotProposal())
    with pytest.raises(TypeError, match="PilotProposal"):
        MarginalParticleFilter(model, pilot={"fraction": 0.5})


class _PoseModel:
    """Odometry transition (:class:`OdometryKernel`) and a sharp Gaussian pose measurement."""

    def __init__(self, sd=(0.02, 0.02, 0.01)):
        from pfslam.models import OdometryMotionModel

        self.mm, self.sd = OdometryMotionModel((0.1, 0.02, 0.1, 0.02)), np.asarray(sd)

    def transition(self, particles, u):
        from pfslam.models.odometry_kernel import OdometryKernel

        return OdometryKernel(self.mm, particles, u)

    def log_likelihood(self, particles, y):
        r = np.asarray(particles) - y
        r[:, 2] = (r[:, 2] + math.pi) % (2 * math.pi) - math.pi
        return (-0.5 * (r / self.sd) ** 2 - np.log(self.sd * math.sqrt(2 * math.pi))).sum(axis=1)


def _one_step(model, prev, u, y, pilot, seed, n=200):
    from pfslam.filters import ParticleState

    rng = np.random.default_rng(seed)
    pf = MarginalParticleFilter(model, pilot=pilot)
    st = pf.step(ParticleState.initial(prev), u, y, rng)
    w = np.exp(st.logw - st.logw.max())
    w /= w.sum()
    return math.exp(st.log_likelihood), 1.0 / float(w @ w)


def test_noise_pilot_is_unbiased_and_keeps_the_ess_of_turns_on_the_spot():
    # A turn on the spot (0.7 rad): each transition density is a needle in the plane (no noise on
    # the direction of the translation), and a pose measurement of sd 2 cm / 0.01 rad.  Known
    # answer: p(y | previous particles) from 2,000,000 bootstrap draws (relative sd 0.9 %).
    # 60 seeds of one MPF step, N = 200, pilots of 1600: the mean likelihood estimate of the
    # noise-space pilot is within 4 standard errors of it; against the state-space pilot its mean
    # ESS is >= 5x and the variance of the estimate >= 5x lower (measured: ESS 23.7 against 1.9,
    # standard error 0.82 against 5.3 on a likelihood of 33.9).
    model = _PoseModel()
    rng = np.random.default_rng(11)
    prev = rng.normal(size=(100, 3)) * [0.01, 0.01, 0.004]
    u = np.array([0.0, 0.0, 0.7])
    k = model.transition(prev, u)
    truth = k.sample(np.array([0]), rng)[0]
    y = truth + rng.normal(size=3) * model.sd
    big = k.sample(rng.integers(0, 100, 2_000_000), rng)
    g = np.exp(model.log_likelihood(big, y))
    p_ref, se_ref = g.mean(), g.std() / math.sqrt(len(g))
    noise = PilotProposal(size=1600, stages=2, space="noise", angular=(2,))
    state = PilotProposal(size=1600, angular=(2,))
    pn, en = np.array([_one_step(model, prev, u, y, noise, s) for s in range(60)]).T
    ps, es = np.array([_one_step(model, prev, u, y, state, s) for s in range(60)]).T
    se = math.hypot(pn.std(ddof=1) / math.sqrt(len(pn)), se_ref)
    assert abs(pn.mean() - p_ref) < 4 * se, (pn.mean(), p_ref, se)
    assert en.mean() > 5 * es.mean(), (en.mean(), es.mean())
    assert pn.var(ddof=1) * 5 < ps.var(ddof=1), (pn.std(ddof=1), ps.std(ddof=1))


def test_noise_pilot_needs_the_kernel_hooks():
    pp = PilotProposal(space="noise")
    f = _Shift(np.zeros((3, 2)), 1.0)
    with pytest.raises(TypeError, match="noise_draw"):
        pp.fit(f, np.log(np.full(3, 1 / 3)), lambda x: np.zeros(len(x)),
               lambda W, n, rng: np.zeros(n, dtype=np.int64), 10, np.random.default_rng(0))  # fmt: skip
    with pytest.raises(ValueError, match="space"):
        PilotProposal(space="pose")
    with pytest.raises(ValueError, match="stages"):
        PilotProposal(stages=0)
    with pytest.raises(ValueError, match="space='noise'"):
        PilotProposal(stages=2)
