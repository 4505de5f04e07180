"""MPF-MCL (``pfslam.localization.marginal_mcl``): the motion density, the O(N^2) sums against brute
force, the weights of a step against a brute-force recomputation, the posterior of a linear-Gaussian
case against its exact answer, and tracking on the simulated world (``conftest.scenario``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import logsumexp

from pfslam.geometry import between, compose, wrap_angle
from pfslam.localization import MCL, MCLState
from pfslam.localization.marginal_mcl import GaussianOdometryModel, MarginalMCL
from pfslam.models.likelihood_field import LikelihoodFieldModel
from pfslam.types import LaserScan

EXTRA = ((0.5, 0.05, 0.03), (0.1, 0.3, 0.1))
ALPHA = (0.05, 0.005, 0.02, 0.005)


class GaussPoseSensor:
    """A "laser" that measures the pose itself: ranges ``(x, y, theta + 10)``, Gaussian noise ``R``.

    The log-likelihood is ``log N(z; x, R)`` (heading difference wrapped), so a linear-Gaussian
    localization problem runs through the ordinary MCL code path (generic sensor back end).
    """

    def __init__(self, std):
        self.std = np.asarray(std, dtype=np.float64)

    def log_likelihood(self, grid, poses, z, angles):
        zz = np.array([z[0], z[1], z[2] - 10.0])
        d = poses - zz
        d[:, 2] = wrap_angle(d[:, 2])
        return (
            -0.5 * np.sum((d / self.std) ** 2, axis=1) - np.log(self.std).sum() - 1.5 * math.log(2 * math.pi)
        )


def pose_scan(z, odom, max_range=100.0):
    r = np.array([z[0], z[1], z[2] + 10.0])
    return LaserScan(
        timestamp=0.0,
        ranges=r,
        angles=np.zeros(3),
        max_range=max_range,
        laser_pose=np.asarray(odom, dtype=np.float64),
        odom_pose=np.asarray(odom, dtype=np.float64),
    )


def converged_state(particles, logw, odom, est):
    return MCLState(
        particles=np.ascontiguousarray(particles),
        logw=np.asarray(logw, dtype=np.float64),
        last_odom=np.asarray(odom, dtype=np.float64),
        est_pose=np.asarray(est, dtype=np.float64),
        est_cov=np.diag([0.01, 0.01, 0.003]),
        converged=True,
        n_updates=1,
        n_steps=1,
    )


# ------------------------------------------------------------------------------ motion density


def test_gaussian_odometry_moments_match_the_mixture():
    """Sample mean / variance per coordinate = ``x (+) u`` / ``sum_c pi_c s_c^2`` (200k draws; 4 sigma)."""
    m = GaussianOdometryModel(ALPHA, extra_noise=EXTRA)
    rel = np.array([0.3, 0.05, 0.2])
    x0 = np.array([[1.0, 2.0, 0.7]])
    rng = np.random.default_rng(3)
    x = m.sample(np.repeat(x0, 200_000, axis=0), rel, rng)
    logf, std = m.components(rel)
    var = (np.exp(logf)[:, None] * std**2).sum(axis=0)
    d = x - compose(x0, rel)
    d[:, 2] = wrap_angle(d[:, 2])
    assert np.all(np.abs(d.mean(axis=0)) <= 4 * np.sqrt(var / 200_000))
    # the scale mixture has kurtosis ~30: the sample variance errs by ~sqrt(29 / 2e5) = 1.2 %
    np.testing.assert_allclose(d.var(axis=0), var, rtol=0.05)


def test_gaussian_odometry_density_integrates_to_one():
    """Riemann sum of ``exp(log_prob)`` over a box of +-6 sigma of the widest component: 1 within 1e-3."""
    m = GaussianOdometryModel(ALPHA, extra_noise=((0.3, 0.02, 0.01),))
    rel = np.array([0.2, 0.0, 0.1])
    old = np.array([0.5, -0.3, 0.4])
    logf, std = m.components(rel)
    mu = compose(old, rel)
    s = std.max(axis=0)
    axes = [np.linspace(mu[k] - 6 * s[k], mu[k] + 6 * s[k], 81) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    vol = np.prod([a[1] - a[0] for a in axes])
    total = np.exp(m.log_prob(g, old, rel)).sum() * vol
    assert abs(total - 1.0) < 1e-3


def test_gaussian_odometry_rejects_bad_parameters():
    with pytest.raises(ValueError, match="alpha"):
        GaussianOdometryModel((0.1, -0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="sum to more than 1"):
        GaussianOdometryModel(ALPHA, extra_noise=((0.7, 0.1, 0.1), (0.5, 0.1, 0.1)))
    with pytest.raises(ValueError, match="shape"):
        GaussianOdometryModel(ALPHA).sample(np.zeros((4, 2)), np.zeros(3), np.random.default_rng(0))


# ------------------------------------------------------------------------------ O(N^2) sums


@pytest.fixture(scope="module")
def mpf(scenario):
    sensor = LikelihoodFieldModel(sigma_hit=0.05, z_hit=0.95, z_rand=0.05, max_range=10.0)
    motion = GaussianOdometryModel(ALPHA, extra_noise=EXTRA)
    return MarginalMCL(
        scenario.view,
        motion,
        sensor,
        n_particles=300,
        max_beams=60,
        update_min_d=0.0,
        update_min_a=0.0,
        laser_offset=(0.0, 0.0, 0.0),
    )


def brute_log_pred(model, x, prev, W, rel):
    lk = model.log_prob(x[:, None, :], prev[None, :, :], rel)
    return logsumexp(lk + np.log(W)[None, :], axis=1)


@pytest.mark.parametrize("theta0", [0.4, math.pi - 0.02])
def test_log_predictive_matches_brute_force(mpf, theta0):
    """Exact sums (streaming and blocked) to 1e-9; fast sums within ``-log(1 - rtol)`` (the module's
    guarantee); headings near +-pi (the images across the cut)."""
    rng = np.random.default_rng(11)
    prev = np.c_[
        rng.normal(3.0, 0.1, 400), rng.normal(2.0, 0.1, 400), wrap_angle(rng.normal(theta0, 0.05, 400))
    ]
    W = rng.random(400)
    W /= W.sum()
    rel = np.array([0.15, 0.01, 0.05])
    x = mpf.motion_model.sample(prev[rng.integers(0, 400, 250)], rel, rng)
    ref = brute_log_pred(mpf.motion_model, x, prev, W, rel)
    ex = mpf.log_predictive(x, prev, W, rel, method="exact")  # streaming mixture kernel (small sum)
    np.testing.assert_allclose(ex, ref, rtol=0, atol=1e-9)
    blocked = MarginalMCL(mpf.view, mpf.motion_model, mpf.sensor_model, stream_pairs=0)
    ex = blocked.log_predictive(x, prev, W, rel, method="exact")  # blocked Gaussian sums
    np.testing.assert_allclose(ex, ref, rtol=0, atol=1e-9)
    fa = mpf.log_predictive(x, prev, W, rel, method="fast")
    assert np.max(np.abs(fa - ref)) <= -math.log(1 - mpf.rtol) + 1e-12


def test_log_predictive_checks_shapes(mpf):
    with pytest.raises(ValueError, match="need x"):
        mpf.log_predictive(np.zeros((3, 2)), np.zeros((4, 3)), np.full(4, 0.25), np.zeros(3))


# ------------------------------------------------------------------------------ weights of a step


def test_marginal_step_weights_match_brute_force(mpf, scenario):
    """The step's log-weights = ``log p(z|x) + log P(x) - log((1-phi) P(x) + phi h(x))`` with every
    sum taken in full (no pruning), to 1e-8."""
    rng = np.random.default_rng(5)
    k = 40
    prev = np.c_[
        rng.normal(scenario.true[k - 1, 0], 0.03, 300),
        rng.normal(scenario.true[k - 1, 1], 0.03, 300),
        rng.normal(scenario.true[k - 1, 2], 0.02, 300),
    ]
    lw = rng.normal(0, 0.5, 300)
    lw -= logsumexp(lw)
    odom_prev, odom = scenario.scans[k - 1].odom_pose, scenario.scans[k].odom_pose
    st = converged_state(prev, lw, odom_prev, scenario.true[k - 1])
    new, est = mpf.step(st, scenario.scans[k], odom, rng)
    assert est.extra["marginal"] and est.extra["n_proposal"] == 150
    assert est.extra["n_summed"] < 300  # pruning skipped some motion samples
    x = new.particles
    rel = between(odom_prev, odom)
    W = np.exp(lw)
    ll = mpf.loglik(x, scenario.scans[k])
    lp = brute_log_pred(mpf.motion_model, x, prev, W, rel)
    lh = est.extra["proposal"].log_pdf(x)
    phi = mpf.proposal_fraction
    ref = ll + lp - np.logaddexp(math.log(1 - phi) + lp, math.log(phi) + lh)
    ref -= logsumexp(ref)
    np.testing.assert_allclose(new.logw, ref, rtol=0, atol=1e-8)


def test_scan_proposal_is_the_laplace_fit_of_a_gaussian_likelihood(scenario):
    """For a Gaussian likelihood the matcher finds its centre (within the final step) and the
    finite-difference Laplace covariance is ``R`` exactly (times ``proposal_scale^2``)."""
    std = np.array([0.05, 0.04, 0.03])
    f = MarginalMCL(
        scenario.view,
        GaussianOdometryModel(ALPHA),
        GaussPoseSensor(std),
        proposal_scale=1.5,
        alpha_fast=0.0,
        laser_offset=(0.0, 0.0, 0.0),
    )
    z = np.array([5.0, 4.0, 0.3])
    prop = f.scan_proposal(z + [0.12, -0.07, 0.05], pose_scan(z, z))
    assert np.all(np.abs(prop.mean - z) <= np.array([0.004, 0.004, 0.002]))
    np.testing.assert_allclose(prop.cov, 1.5**2 * np.diag(std**2), rtol=1e-6, atol=1e-12)


# ------------------------------------------------------------------------------ known posterior


def exact_posterior(prev, W, motion, rel, z, R):
    """Posterior mean / covariance of ``sum_j W_j N(x; mu_j, Q) N(z; x, R)`` (one Gaussian component)."""
    logf, std = motion.components(rel)
    assert len(logf) == 1
    Q = std[0] ** 2
    mu = compose(prev, rel)
    S = 1.0 / (1.0 / Q + 1.0 / R)
    m = S * (mu / Q + z / R)
    lc = -0.5 * np.sum((z - mu) ** 2 / (Q + R), axis=1)
    c = np.exp(lc - lc.max()) * W
    c /= c.sum()
    mean = c @ m
    cov = np.diag(S) + (m - mean).T @ (c[:, None] * (m - mean))
    return mean, cov


@pytest.mark.parametrize("weights", ["marginal", "path"])
def test_linear_gaussian_posterior_is_right(scenario, weights):
    """Prior particles, a pure rotation (so ``x (+) u`` is linear) and a Gaussian pose measurement:
    the weighted mean and covariance of one step equal the exact posterior of the mixture prior.
    Tolerances: 5 Monte Carlo standard errors of the mean (``sd / sqrt(ESS)``) and 20 % on the
    variances (``sqrt(2 / ESS)`` is about 4 %)."""
    rng = np.random.default_rng(21)
    n = 4000
    m0 = np.array([5.0, 4.0, 0.3])
    prev = m0 + rng.standard_normal((n, 3)) * [0.1, 0.1, 0.05]
    W = np.full(n, 1.0 / n)
    R = np.array([0.05, 0.05, 0.03]) ** 2
    motion = GaussianOdometryModel((0.1, 0.0, 0.0, 0.1), min_xy=0.02, min_theta=0.02)
    f = MarginalMCL(
        scenario.view,
        motion,
        GaussPoseSensor(np.sqrt(R)),
        n_particles=n,
        alpha_fast=0.0,
        weights=weights,
        update_min_d=0.0,
        update_min_a=0.0,
        laser_offset=(0.0, 0.0, 0.0),
        converged_xy=1.0,
    )
    rel = np.array([0.0, 0.0, 0.1])
    odom0 = np.zeros(3)
    z = np.array([5.06, 3.95, 0.43])
    st = converged_state(prev, np.log(W), odom0, m0)
    new, est = f.step(st, pose_scan(z, compose(odom0, rel)), None, rng)
    assert est.extra["marginal"]
    w = new.weights
    x = new.particles
    mean = w @ x
    cov = (x - mean).T @ (w[:, None] * (x - mean))
    ref_mean, ref_cov = exact_posterior(prev, W, motion, rel, z, R)
    ess = 1.0 / np.sum(w * w)
    assert ess > 0.1 * n
    se = np.sqrt(np.diag(ref_cov) / ess)
    assert np.all(np.abs(mean - ref_mean) <= 5 * se), (mean, ref_mean, se)
    np.testing.assert_allclose(np.diag(cov), np.diag(ref_cov), rtol=0.2)


def test_marginal_weights_beat_the_bootstrap_ess(scenario):
    """Same linear-Gaussian step: the scan-driven mixture gives an ESS at least 3x that of the motion
    proposal (``proposal_fraction = 0``, bootstrap: ESS ~ N sqrt(det R / det(R + P)))."""
    rng = np.random.default_rng(22)
    n = 2000
    m0 = np.array([5.0, 4.0, 0.3])
    prev = m0 + rng.standard_normal((n, 3)) * [0.1, 0.1, 0.05]
    R = np.array([0.03, 0.03, 0.02])
    motion = GaussianOdometryModel((0.1, 0.0, 0.0, 0.1), min_xy=0.02, min_theta=0.02)
    ess = {}
    for phi in (0.0, 0.5):
        f = MarginalMCL(
            scenario.view,
            motion,
            GaussPoseSensor(R),
            n_particles=n,
            alpha_fast=0.0,
            proposal_fraction=phi,
            update_min_d=0.0,
            update_min_a=0.0,
            laser_offset=(0.0, 0.0, 0.0),
            converged_xy=1.0,
        )
        st = converged_state(prev, np.full(n, -math.log(n)), np.zeros(3), m0)
        new, est = f.step(st, pose_scan([5.03, 4.02, 0.41], [0.0, 0.0, 0.1]), None, np.random.default_rng(1))
        ess[phi] = est.extra["ess"]
    assert ess[0.5] > 3 * ess[0.0], ess


# ------------------------------------------------------------------------------ tracking, hand-over


def test_tracks_the_simulated_drive_better_than_bootstrap_at_equal_n(scenario):
    """80 updates on the simulated world, N = 200, both filters with the same transition:
    MPF-MCL's error stays below 3 cm (max) and 1 cm (median), and its median ESS is at least 3x
    that of standard MCL."""
    sensor = LikelihoodFieldModel(sigma_hit=0.05, z_hit=0.95, z_rand=0.05, max_range=10.0)
    motion = GaussianOdometryModel(ALPHA, extra_noise=EXTRA)
    kw = dict(n_particles=200, max_beams=60, update_min_d=0.0, update_min_a=0.0, laser_offset=(0, 0, 0))
    out = {}
    for name, f in (
        ("mpf", MarginalMCL(scenario.view, motion, sensor, **kw)),
        ("std", MCL(scenario.view, motion, sensor, **kw)),
    ):
        rng = np.random.default_rng(2)
        st = f.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-4), rng)
        err, ess, marg = [], [], 0
        for i in range(80):
            st, est = f.step(st, scenario.scans[i], None, rng)
            d = between(scenario.true[i], est.pose)
            err.append(math.hypot(d[0], d[1]))
            ess.append(est.extra["ess"] / est.n_particles)
            marg += bool(est.extra.get("marginal"))
        out[name] = (np.array(err), np.median(ess), marg)
    err, ess_m, marg = out["mpf"]
    assert marg == 79  # every update but the first
    assert np.median(err) < 0.01 and err.max() < 0.03
    assert out["std"][2] == 0
    assert ess_m > 3 * out["std"][1], (ess_m, out["std"][1])


def test_global_belief_hands_over_to_mcl(mpf, scenario):
    """An unconverged belief (global localization) is updated by MCL.step, not by the marginal step."""
    rng = np.random.default_rng(0)
    st = mpf.init_global(rng, n=500)
    checked = 0
    for i in range(3):
        was_converged = st.converged
        st, est = mpf.step(st, scenario.scans[i], None, rng)
        if not was_converged:
            assert "marginal" not in est.extra and "coarse" in est.extra  # MCL.step ran
            checked += 1
    assert checked >= 2


def test_constructor_checks(scenario):
    sensor = LikelihoodFieldModel(sigma_hit=0.05, max_range=10.0)
    from pfslam.models.motion import OdometryMotionModel

    with pytest.raises(TypeError, match="GaussianOdometryModel"):
        MarginalMCL(scenario.view, OdometryMotionModel(ALPHA), sensor)
    g = GaussianOdometryModel(ALPHA)
    with pytest.raises(ValueError, match="extra noise"):
        MarginalMCL(scenario.view, g, sensor, extra_noise=[(0.5, 0.1, 0.1)])
    with pytest.raises(ValueError, match="proposal_fraction"):
        MarginalMCL(scenario.view, g, sensor, proposal_fraction=1.0)
    with pytest.raises(ValueError, match="weights"):
        MarginalMCL(scenario.view, g, sensor, weights="both")
    with pytest.raises(ValueError, match="proposal_std_min"):
        MarginalMCL(scenario.view, g, sensor, proposal_std_min=(0.5, 0.5), proposal_std_max=(0.1, 0.1))


def test_kld_count_of_a_marginal_update(scenario):
    """With KLD sampling a marginal update draws Fox's bound for the bins of the previous particles:
    ``n_min`` for a cloud inside one bin, the bound itself (``kld_bound``) for a cloud over many."""
    from pfslam.localization import KLDConfig, kld_bound, occupied_bins

    kld = KLDConfig(n_min=120, n_max=5000, err=0.05)
    f = MarginalMCL(
        scenario.view,
        GaussianOdometryModel(ALPHA),
        LikelihoodFieldModel(sigma_hit=0.05, max_range=10.0),
        kld=kld,
        max_beams=30,
        update_min_d=0.0,
        update_min_a=0.0,
        laser_offset=(0.0, 0.0, 0.0),
        converged_xy=5.0,
        converged_theta=3.0,
    )
    rng = np.random.default_rng(4)
    k = 30
    centre = scenario.true[k - 1]
    for spread, expect in ((0.001, None), (0.8, "bound")):
        prev = centre + rng.standard_normal((600, 3)) * [spread, spread, spread / 4]
        st = converged_state(prev, np.full(600, -math.log(600)), scenario.scans[k - 1].odom_pose, centre)
        new, est = f.step(st, scenario.scans[k], None, rng)
        assert est.extra["marginal"]
        if expect is None:
            assert new.n == 120
        else:
            want = math.ceil(float(kld_bound(occupied_bins(prev, kld.bin_xy, kld.bin_theta), kld.err, kld.z)))
            assert new.n == min(max(want, 120), 5000) and new.n > 120
