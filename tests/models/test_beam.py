"""Beam model (Thrun et al. sec. 6.3): normalization, known values, gradients, sampling, EM fit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from pfslam.geometry import compose
from pfslam.models.beam import BeamModel, fit_beam_model, fit_from_map

M = BeamModel(
    z_hit=0.7, z_short=0.1, z_max=0.05, z_rand=0.15, sigma_hit=0.3, lambda_short=0.8, max_range=10.0
)


class SquareRoom:
    """Stand-in for an occupancy grid: the walls of the square [-h, h]^2, cast analytically."""

    def __init__(self, half: float = 4.0):
        self.half = half

    def cast(self, poses, angles, max_range):
        poses = np.asarray(poses)
        a = poses[:, 2:3] + np.asarray(angles)[None, :]
        c, s = np.cos(a), np.sin(a)
        x, y = poses[:, 0:1], poses[:, 1:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(c > 0, (self.half - x) / c, np.where(c < 0, (-self.half - x) / c, np.inf))
            ty = np.where(s > 0, (self.half - y) / s, np.where(s < 0, (-self.half - y) / s, np.inf))
        return np.minimum(np.minimum(tx, ty), max_range)


def integrate(f, lo, hi, n=100_000):
    """Midpoint rule (f smooth on [lo, hi])."""
    if hi <= lo:
        return 0.0
    h = (hi - lo) / n
    return float(np.sum(f(lo + h * (np.arange(n) + 0.5))) * h)


def density(model, e):
    return lambda zs: np.exp(model.log_densities(np.full((1, zs.size), e), zs)[0])


@pytest.mark.parametrize("e", [0.05, 1.0, 5.0, 9.99, 10.0, 15.0, np.nan, np.inf])
def test_density_integrates_to_one_with_point_mass(e):
    """Continuous part over [0, max_range) plus the point mass z_max at max_range = 1 (to 1e-7).

    The density jumps at z* (end of p_short), so the integral is split there."""
    m = M.max_range
    cut = min(e, m) if np.isfinite(e) else m
    total = integrate(density(M, e), 0.0, cut) + integrate(density(M, e), cut, m) + M.z_max
    assert abs(total - 1.0) < 1e-7


def test_density_inside_an_obstacle_loses_the_short_component():
    """z* = 0: the truncated exponential on [0, 0] is degenerate and is dropped (documented)."""
    total = integrate(density(M, 0.0), 0.0, M.max_range) + M.z_max
    assert total == pytest.approx(1.0 - M.z_short, abs=1e-7)


def test_known_values():
    e, m = 5.0, M.max_range
    lo, hi = (0 - e) / M.sigma_hit, (m - e) / M.sigma_hit
    for z in (4.0, 5.1, 7.0):
        p_hit = stats.truncnorm.pdf(z, lo, hi, loc=e, scale=M.sigma_hit)
        p_short = stats.truncexpon.pdf(z, M.lambda_short * e, scale=1 / M.lambda_short) if z <= e else 0.0
        ref = np.log(M.z_hit * p_hit + M.z_short * p_short + M.z_rand / m)
        assert M.log_densities([[e]], [z])[0, 0] == pytest.approx(ref, rel=1e-12)
    # max-range readings: the point mass; NaN and negative readings: skipped
    ld = M.log_densities([[e, e, e, e, e]], [10.0, 12.0, np.inf, np.nan, -1.0])
    assert np.allclose(ld, [np.log(0.05)] * 3 + [0.0, 0.0])
    # expected ranges beyond max_range, NaN or +inf all mean "nothing in range"
    ld = M.log_densities([[10.0, 30.0, np.nan, np.inf]], [9.9] * 4)
    assert np.allclose(ld, ld[0, 0])


def test_log_likelihood_is_sum_of_beams_and_shapes():
    rng = np.random.default_rng(0)
    e = rng.uniform(0, 12, (7, 13))
    z = M.sample(e[0], rng)
    z[[2, 5]] = [np.nan, 10.0]
    assert np.allclose(M.log_likelihood(e, z), M.log_densities(e, z).sum(axis=1))
    zz = M.sample(e, rng)
    assert np.allclose(M.log_likelihood(e, zz), M.log_densities(e, zz).sum(axis=1))
    assert np.allclose(M.log_likelihood(e, zz)[3], M.log_likelihood(e[3:4], zz[3])[0])
    with pytest.raises(ValueError, match="z"):
        M.log_likelihood(e, z[:5])
    with pytest.raises(ValueError, match="ranges_expected"):
        M.log_likelihood(e[0], z)


def test_validation():
    with pytest.raises(ValueError, match="sum to 1"):
        BeamModel(z_hit=0.9, max_range=5.0)
    with pytest.raises(ValueError, match="sigma_hit"):
        BeamModel(sigma_hit=0.0, max_range=5.0)
    with pytest.raises(ValueError, match="max_range"):
        BeamModel(max_range=-1.0)
    with pytest.raises(TypeError):
        BeamModel()  # max_range is required


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    e = rng.uniform(0, 11, (40, 30))
    e[:, 0] = 0.1
    z = M.sample(e[0], rng)
    z[:4] = [10.0, np.inf, np.nan, 0.05]  # max readings, a skipped one, a short one
    g = M.grad_log_likelihood(e, z)
    assert g.shape == (40, 5)
    h = 1e-6
    for j, name in enumerate(["z_hit", "z_short", "z_max", "z_rand", "sigma_hit"]):
        hi = dataclasses.replace(M, **{name: getattr(M, name) + h})
        lo = dataclasses.replace(M, **{name: getattr(M, name) - h})
        fd = (hi.log_likelihood(e, z) - lo.log_likelihood(e, z)) / (2 * h)
        assert np.allclose(g[:, j], fd, rtol=1e-6, atol=1e-5), name
    assert np.allclose(g[:, 2], 2 / M.z_max)  # two max-range readings


@pytest.mark.parametrize("e", [2.0, 9.9])
def test_samples_follow_the_density(e):
    """KS test of the continuous samples against the CDF of exp(log_densities); the fraction of
    max-range readings is z_max within 5 binomial standard errors."""
    rng = np.random.default_rng(2)
    n = 40_000
    z = M.sample(np.full(n, e), rng)
    assert np.all((z >= 0) & (z <= M.max_range))
    is_max = z >= M.max_range
    assert abs(is_max.mean() - M.z_max) < 5 * np.sqrt(M.z_max * (1 - M.z_max) / n)
    grid = np.linspace(0, M.max_range, 200_001)
    pdf = density(M, e)(grid)
    pdf[grid == e] = density(M, e)(np.array([e - 1e-12]))  # left limit at the jump
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(grid))]) / (1 - M.z_max)
    p = stats.kstest(z[~is_max], lambda q: np.interp(q, grid, cdf)).pvalue
    assert p > 1e-3


TRUTH = BeamModel(
    z_hit=0.7, z_short=0.1, z_max=0.05, z_rand=0.15, sigma_hit=0.15, lambda_short=0.8, max_range=10.0
)


def check_recovered(fit, truth, *, tol_z=0.02, tol_sigma=0.05, tol_lambda=0.2):
    for name in ("z_hit", "z_short", "z_max", "z_rand"):
        assert abs(getattr(fit, name) - getattr(truth, name)) < tol_z, (name, fit)
    assert abs(fit.sigma_hit / truth.sigma_hit - 1) < tol_sigma, fit
    assert abs(fit.lambda_short / truth.lambda_short - 1) < tol_lambda, fit
    assert fit.max_range == truth.max_range


def test_fit_recovers_parameters_of_sampled_data():
    """24,000 readings from a known model.  Over seeds 0-4 the errors were at most 0.007 (weights),
    0.8 % (sigma_hit) and 6.5 % (lambda_short); the tolerances are 0.02, 5 % and 20 %."""
    rng = np.random.default_rng(0)
    expected = rng.uniform(0.5, 10.0, (400, 60))
    expected[:, :5] = 10.0  # some beams see nothing
    z = TRUTH.sample(expected, rng)
    z[0, :3] = [np.nan, -1.0, np.inf]  # ignored, ignored, max reading
    check_recovered(fit_beam_model(z, expected, 10.0), TRUTH)
    # from a poor start
    init = BeamModel(
        z_hit=0.25, z_short=0.25, z_max=0.25, z_rand=0.25, sigma_hit=1.0, lambda_short=3.0, max_range=10.0
    )
    check_recovered(fit_beam_model(z, expected, 10.0, init=init), TRUTH)


def test_fit_needs_the_truncation_corrections():
    """With lambda_short z* of order one the book's closed form sum(e) / sum(e z) is biased high;
    the fit must not be.  Data: short readings only (z_short = 1)."""
    truth = BeamModel(
        z_hit=0.0, z_short=1.0, z_max=0.0, z_rand=0.0, sigma_hit=0.2, lambda_short=0.3, max_range=8.0
    )
    rng = np.random.default_rng(3)
    expected = rng.uniform(2.0, 6.0, (200, 50))
    z = truth.sample(expected, rng)
    naive = 1.0 / z.mean()
    assert naive > 1.5 * truth.lambda_short  # the bias the correction removes
    init = BeamModel(z_hit=0.05, z_short=0.9, z_max=0.0, z_rand=0.05, max_range=8.0)
    fit = fit_beam_model(z, expected, 8.0, init=init)
    assert fit.z_short > 0.97
    assert abs(fit.lambda_short / truth.lambda_short - 1) < 0.1


def test_fit_corrects_sigma_hit_for_truncation_at_zero():
    """Near field: z* ~ U(0, 0.3) m with sigma_hit = 0.3 m, so a large part of each hit Gaussian
    falls below 0 and is cut off; the plain sum e (z - z*)^2 / sum e underestimates sigma_hit by
    ~15 %.  40,000 readings; over seeds 0-4 the error of the fit was at most 0.9 %; tolerance 3 %.
    (lambda_short is not identifiable from short readings in [0, 0.3] and is not checked.)"""
    truth = dataclasses.replace(TRUTH, sigma_hit=0.3)
    rng = np.random.default_rng(0)
    expected = rng.uniform(0.0, 0.3, (400, 100))
    z = truth.sample(expected, rng)
    fit = fit_beam_model(z, expected, 10.0)
    assert abs(fit.sigma_hit / truth.sigma_hit - 1) < 0.03, fit
    for name in ("z_hit", "z_short", "z_max", "z_rand"):
        assert abs(getattr(fit, name) - getattr(truth, name)) < 0.02, (name, fit)
    # the data really are truncated: a crude moment estimate from readings near z* is > 10 % low
    hit = np.abs(z - expected) < 3 * truth.sigma_hit
    assert np.sqrt(np.mean((z - expected)[hit] ** 2)) < 0.9 * truth.sigma_hit


def test_fit_validation():
    with pytest.raises(ValueError, match="same shape"):
        fit_beam_model(np.ones((3, 4)), np.ones((3, 5)), 10.0)
    with pytest.raises(ValueError, match="no valid"):
        fit_beam_model(np.full((2, 2), np.nan), np.ones((2, 2)), 10.0)


def test_grid_scoring_and_fit_from_map():
    room = SquareRoom(4.0)
    rng = np.random.default_rng(4)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 61)
    poses = np.column_stack([rng.uniform(-3, 3, (300, 2)), rng.uniform(-np.pi, np.pi, 300)])
    truth = dataclasses.replace(TRUTH, max_range=6.0)
    scans = truth.sample(room.cast(poses, angles, 6.0), rng)
    # log_likelihood_grid = cast then score, with and without a laser offset
    ll = truth.log_likelihood_grid(room, poses[:50], scans[0], angles)
    assert np.allclose(ll, truth.log_likelihood(room.cast(poses[:50], angles, 6.0), scans[0]))
    off = np.array([0.2, 0.0, 0.1])
    ll = truth.log_likelihood_grid(room, poses[:50], scans[0], angles, laser_offset=off)
    assert np.allclose(ll, truth.log_likelihood(room.cast(compose(poses[:50], off), angles, 6.0), scans[0]))
    # the pose the scan was taken from scores best among perturbed ones (sanity of the pipeline)
    cand = poses[0] + np.vstack([np.zeros(3), rng.normal(0, 0.3, (20, 3))])
    assert np.argmax(truth.log_likelihood_grid(room, cand, scans[0], angles)) == 0
    fit = fit_from_map(room, poses, scans, angles, 6.0)
    check_recovered(fit, truth, tol_z=0.03, tol_sigma=0.05, tol_lambda=0.3)
    with pytest.raises(ValueError, match="scans"):
        fit_from_map(room, poses, scans[:, :10], angles, 6.0)


def test_with_an_occupancy_grid():
    """Real ray casting: a wall whose near face is at x = 2.0 m; beams along +-x and +y."""
    from pfslam.maps import OccupancyGrid

    occ = np.zeros((30, 40), dtype=bool)
    occ[:, 20] = True  # cells [2.0, 2.1) in x
    grid = OccupancyGrid.from_occupancy(occ, 0.1, (0.0, 0.0))
    model = dataclasses.replace(M, max_range=5.0)
    poses = np.array([[0.55, 0.55, 0.0], [1.0, 1.5, np.pi / 4]])
    angles = np.array([0.0, np.pi, np.pi / 2])
    # expected ranges: to the wall face (x = 2), to the grid edge (max_range: leaves the grid),
    # along +y to the grid edge; from the second pose at 45 degrees: sqrt(2) to the face
    expected = np.array([[1.45, 5.0, 5.0], [np.sqrt(2.0), 5.0, 5.0]])
    assert np.allclose(grid.cast(poses, angles, 5.0), expected)
    z = np.array([1.5, 5.0, 0.8])
    assert np.allclose(model.log_likelihood_grid(grid, poses, z, angles), model.log_likelihood(expected, z))
    # fit from the map: scans simulated from the model on the grid's own expected ranges
    rng = np.random.default_rng(6)
    p = np.column_stack([rng.uniform(0.2, 1.8, 300), rng.uniform(0.2, 2.8, 300), rng.uniform(-1, 1, 300)])
    a = np.linspace(-np.pi / 2, np.pi / 2, 41)
    truth = dataclasses.replace(TRUTH, max_range=5.0)
    scans = truth.sample(grid.cast(p, a, 5.0), rng)
    check_recovered(fit_from_map(grid, p, scans, a, 5.0), truth, tol_z=0.03, tol_sigma=0.05, tol_lambda=0.3)
