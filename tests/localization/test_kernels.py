"""Numba kernels of the MCL hot path against independent implementations and known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.localization.kernels import (
    beam_loglik_kernel,
    field_loglik_kernel,
    normalize_kernel,
    temper_kernel,
)
from pfslam.maps import OccupancyGrid, cast_rays
from pfslam.models import BeamModel, LikelihoodFieldModel


def _random_grid(seed, shape=(80, 120), p=0.03):
    rng = np.random.default_rng(seed)
    occ = rng.random(shape) < p
    occ[20:60, 40] = True  # a long wall
    occ[10, 10:100] = True
    return occ


def _free_poses(occ, res, origin, n, rng):
    iy, ix = np.nonzero(~occ)
    k = rng.integers(0, ix.size, n)
    u = rng.random((n, 2))
    return np.c_[
        origin[0] + (ix[k] + u[:, 0]) * res,
        origin[1] + (iy[k] + u[:, 1]) * res,
        rng.uniform(-np.pi, np.pi, n),
    ]


def test_field_kernel_matches_model_at_cell_centres():
    """At cell centres the bilinear lookup is the table value, i.e. LikelihoodFieldModel's nearest cell."""
    res, origin = 0.1, np.array([0.0, 0.0])
    occ = np.zeros((50, 60), dtype=bool)
    occ[30, 10:50] = True
    occ[5:40, 45] = True
    grid = OccupancyGrid.from_occupancy(occ, res, origin)
    model = LikelihoodFieldModel(sigma_hit=0.2, z_hit=0.9, z_rand=0.1, max_range=10.0)
    field = model.precompute(grid)
    rng = np.random.default_rng(0)
    # poses at cell centres, headings multiples of 90 deg, beams at multiples of 90 deg with ranges
    # that are whole numbers of cells: every end point is a cell centre
    ix = rng.integers(5, 40, 50)
    iy = rng.integers(5, 25, 50)
    poses = np.c_[(ix + 0.5) * res, (iy + 0.5) * res, rng.integers(0, 4, 50) * (np.pi / 2)]
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    ranges = np.array([0.3, 1.2, 0.7, 2.0])
    ref = model.log_likelihood(field, poses, ranges, angles)
    out = np.empty(50)
    field_loglik_kernel(
        poses,
        np.zeros(3),
        ranges * np.cos(angles),
        ranges * np.sin(angles),
        field.log_p,
        res,
        0.0,
        0.0,
        field.floor,
        out,
    )
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-4)


def test_field_kernel_bilinear_known_answer():
    # a table linear in x and y is reproduced exactly between cell centres
    h, w, res = 10, 12, 0.5
    yy, xx = np.mgrid[0:h, 0:w]
    table = (0.3 * xx - 0.2 * yy).astype(np.float32)
    poses = np.array([[2.0, 2.0, 0.0], [3.1, 1.7, 0.4]])
    ex = np.array([0.0, 0.37, 1.11])
    ey = np.array([0.0, -0.21, 0.5])
    out = np.empty(2)
    field_loglik_kernel(poses, np.zeros(3), ex, ey, table, res, 0.0, 0.0, -99.0, out)
    expect = []
    for p in poses:
        c, s = math.cos(p[2]), math.sin(p[2])
        x = p[0] + c * ex - s * ey
        y = p[1] + s * ex + c * ey
        gx, gy = x / res - 0.5, y / res - 0.5
        expect.append(float(np.sum(0.3 * gx - 0.2 * gy)))
    np.testing.assert_allclose(out, expect, atol=1e-5)
    # an end point off the table gets the outside value
    field_loglik_kernel(
        poses[:1], np.zeros(3), np.array([100.0]), np.array([0.0]), table, res, 0.0, 0.0, -99.0, out[:1]
    )
    assert out[0] == -99.0


def test_beam_kernel_matches_beam_model():
    """The fused mixture density equals BeamModel's on the same expected ranges (cast exactly)."""
    res, origin = 0.05, np.array([-2.0, 1.0])
    occ = _random_grid(3)
    grid = OccupancyGrid.from_occupancy(occ, res, origin)
    model = BeamModel(
        z_hit=0.7, z_short=0.1, z_max=0.1, z_rand=0.1, sigma_hit=0.1, lambda_short=0.5, max_range=6.0
    )
    rng = np.random.default_rng(4)
    poses = _free_poses(occ, res, origin, 200, rng)
    angles = np.linspace(-1.5, 1.5, 25)
    z = rng.uniform(0.0, 7.0, 25)
    z[3] = 6.0  # a max-range reading
    z[4] = 0.0  # a reading at zero range
    expected = cast_rays(occ, origin, res, poses, angles, 6.0)
    expected[0, :5] = 0.0  # z* = 0: no short component
    ref = model.log_likelihood(expected, z)
    out = np.empty(200)
    pb = np.empty((200, 25))
    params = np.array([0.7, 0.1, 0.1, 0.1, 0.1, 0.5])
    beam_loglik_kernel(expected, np.minimum(z, 6.0), 6.0, params, True, out, pb)
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(pb, model.log_densities(expected, z), rtol=1e-9, atol=1e-8)
    # and through the grid: BeamModel.log_likelihood_grid casts the same rays
    np.testing.assert_allclose(
        out[1:], model.log_likelihood_grid(grid, poses, z, angles)[1:], rtol=1e-9, atol=1e-8
    )


def test_normalize_kernel():
    lw = np.array([-1000.0, -1001.0, -np.inf, -999.5])
    w = np.empty(4)
    lse = normalize_kernel(lw, w)
    ref = np.logaddexp.reduce(lw)
    assert lse == pytest.approx(ref)
    np.testing.assert_allclose(w, np.exp(lw - ref))
    assert normalize_kernel(np.full(3, -np.inf), w[:3]) == -np.inf
    np.testing.assert_allclose(w[:3], 1 / 3)


def test_temper_kernel_known_answer():
    """Two groups of N/2 particles whose log-likelihoods differ by L: with r = exp(-beta L) the ESS is
    N (1 + r)^2 / (2 (1 + r^2)); the kernel's beta must give the target ESS (bisection tolerance)."""
    n, big = 1000, 40.0
    logw = np.full(n, -math.log(n))
    ll = np.where(np.arange(n) < n // 2, 0.0, -big)
    for target in (520.0, 600.0, 900.0):
        # solve N (1 + r)^2 = 2 T (1 + r^2) for r in (0, 1): (N - 2T) r^2 + 2N r + (N - 2T) = 0
        a = n - 2 * target
        r = (-2 * n + math.sqrt(4 * n * n - 4 * a * a)) / (2 * a)
        beta_true = -math.log(r) / big
        beta = temper_kernel(logw, ll, target, 40)
        assert beta == pytest.approx(beta_true, rel=1e-9)
        assert beta < 1.0
    # already above the target: no tempering; fewer than 2 particles: 1
    assert temper_kernel(logw, 0.0 * ll, 900.0, 40) == 1.0
    assert temper_kernel(logw[:1], ll[:1], 0.5, 40) == 1.0
    # a target that cannot be met (ESS <= N): the smallest beta the bisection reaches, floored at 1e-6
    assert temper_kernel(logw, ll, 2.0 * n, 10) == pytest.approx(1e-6)
