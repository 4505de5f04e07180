"""Histogram (grid) Bayes filter: the door world by hand, and Gaussian beliefs against the
closed form (1-D) and the Kalman filter (2-D)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from pfslam.filters import HistogramFilter, kf_update

# -- door world (Thrun et al., sec. 2.4.2, on a 5-cell ring) -----------------------------------
# Doors in cells 0 and 2.  p(see door | door) = 0.6, p(see door | wall) = 0.2.
# Motion one cell to the right: 0.8; stay: 0.1; two cells: 0.1 (cyclic).
DOOR = np.array([True, False, True, False, False])
SEE_DOOR = np.log(np.where(DOOR, 0.6, 0.2))
SEE_WALL = np.log(np.where(DOOR, 0.4, 0.8))
MOVE_KERNEL = np.array([0.0, 0.0, 0.1, 0.8, 0.1])  # displacements -2..2


def test_door_world_by_hand():
    """Worked by hand:
    sense door:  bel ∝ [.6,.2,.6,.2,.2] / 1.8 = [1/3, 1/9, 1/3, 1/9, 1/9], evidence 1.8 / 5 = 0.36;
    move:        bel'_j = .1 b_j + .8 b_{j-1} + .1 b_{j-2} = [1.2, 2.6, 1.4, 2.6, 1.2] / 9;
    sense wall:  ∝ [.4*1.2, .8*2.6, .4*1.4, .8*2.6, .8*1.2] / 9 = [.48, 2.08, .56, 2.08, .96] / 9,
                 sum 6.16 / 9 = 154/225 (the evidence), posterior [6, 26, 7, 26, 12] / 77.
    """
    hf = HistogramFilter(shape=5, periodic=(0,))
    b = hf.uniform()
    b, ev1 = hf.update(b, SEE_DOOR, return_evidence=True)
    np.testing.assert_allclose(np.exp(b), [1 / 3, 1 / 9, 1 / 3, 1 / 9, 1 / 9], rtol=1e-14)
    assert np.exp(ev1) == pytest.approx(0.36, rel=1e-14)
    b = hf.predict(b, MOVE_KERNEL)
    np.testing.assert_allclose(np.exp(b), np.array([1.2, 2.6, 1.4, 2.6, 1.2]) / 9, rtol=1e-13)
    b, ev2 = hf.update(b, SEE_WALL, return_evidence=True)
    np.testing.assert_allclose(np.exp(b), np.array([6, 26, 7, 26, 12]) / 77, rtol=1e-13)
    assert np.exp(ev2) == pytest.approx(154 / 225, rel=1e-13)
    np.testing.assert_allclose(hf.argmax(b), [1.5])  # cell 1 (tie with 3: first)


def test_door_world_transition_callable_equals_kernel():
    hf = HistogramFilter(shape=5, periodic=(0,))

    def log_T(points):  # logT[j, i] = log p(cell j | cell i), from cell indices of the centres
        i = np.floor(points[:, 0]).astype(int)
        d = (i[:, None] - i[None, :]) % 5
        with np.errstate(divide="ignore"):
            return np.log(np.select([d == 0, d == 1, d == 2], [0.1, 0.8, 0.1], 0.0))

    b = hf.update(hf.uniform(), SEE_DOOR)
    np.testing.assert_allclose(np.exp(hf.predict(b, log_T)), np.exp(hf.predict(b, MOVE_KERNEL)), rtol=1e-13)


def test_non_periodic_edges_lose_mass():
    hf = HistogramFilter(shape=3)
    b = np.array([np.log(0.5), -np.inf, np.log(0.5)])
    # +1 cell: the mass in cell 2 leaves the grid, the rest is renormalized
    np.testing.assert_allclose(np.exp(hf.predict(b, [0.0, 0.0, 1.0])), [0.0, 1.0, 0.0], atol=1e-300)
    with pytest.raises(ValueError, match="no mass"):
        hf.predict(np.array([-np.inf, -np.inf, 0.0]), [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="no mass"):
        hf.update(np.array([-np.inf, -np.inf, 0.0]), np.array([0.0, 0.0, -np.inf]))


def test_gaussian_1d_update_matches_closed_form():
    """Prior N(1, 2^2), z = 3 with R = 1: posterior N(2.6, 0.8), evidence N(3; 1, 5).

    The grid (cell 0.01 on [-20, 20]) samples smooth Gaussians; by Poisson summation the
    discrete mean and variance differ from the continuous ones by ~exp(-2 pi^2 sigma^2 / h^2),
    nil here, and the truncation at 9 sigma is below 1e-18: tolerance 1e-9.
    """
    hf = HistogramFilter(shape=4000, origin=-20.0, resolution=0.01)
    prior = hf.from_log_density(lambda p: stats.norm.logpdf(p[:, 0], 1.0, 2.0))
    post, ev = hf.update(prior, lambda p: stats.norm.logpdf(3.0, p[:, 0], 1.0), return_evidence=True)
    assert hf.mean(post)[0] == pytest.approx(2.6, abs=1e-9)
    assert hf.cov(post)[0, 0] == pytest.approx(0.8, abs=1e-9)
    assert ev == pytest.approx(stats.norm.logpdf(3.0, 1.0, np.sqrt(5.0)), abs=1e-9)


def test_gaussian_1d_predict_matches_closed_form():
    """N(1, 4) moved by N(2.5, 0.5): N(3.5, 4.5).  The kernel is truncated at 5 sigma
    (tail mass 6e-7, variance deficit < 1e-5 relative): tolerance 1e-5."""
    hf = HistogramFilter(shape=4000, origin=-20.0, resolution=0.01)
    prior = hf.from_log_density(lambda p: stats.norm.logpdf(p[:, 0], 1.0, 2.0))
    k = hf.gaussian_kernel([2.5], [[0.5]])
    assert k.ndim == 1 and k.shape[0] % 2 == 1
    pred = hf.predict(prior, k)
    assert hf.mean(pred)[0] == pytest.approx(3.5, abs=1e-5)
    assert hf.cov(pred)[0, 0] == pytest.approx(4.5, rel=1e-5)
    # The same motion as a dense transition (callable) on a coarser grid agrees away from the edges.
    hc = HistogramFilter(shape=400, origin=-20.0, resolution=0.1)
    pc = hc.from_log_density(lambda p: stats.norm.logpdf(p[:, 0], 1.0, 2.0))
    by_kernel = hc.predict(pc, hc.gaussian_kernel([2.5], [[0.5]], n_sigma=8.0))
    by_matrix = hc.predict(pc, lambda p: stats.norm.logpdf(p[:, None, 0], p[None, :, 0] + 2.5, np.sqrt(0.5)))
    np.testing.assert_allclose(np.exp(by_matrix), np.exp(by_kernel), atol=1e-12)


def test_gaussian_2d_update_equals_kalman():
    """2-D Gaussian prior, measurement of x + y with noise 0.5: same posterior as the Kalman update."""
    hf = HistogramFilter(shape=(240, 240), origin=(-6.0, -6.0), resolution=0.05)
    mu = np.array([0.5, -0.3])
    P = np.array([[1.0, 0.4], [0.4, 0.6]])
    prior = hf.from_log_density(lambda p: stats.multivariate_normal(mu, P).logpdf(p))
    H, R, z = np.array([[1.0, 1.0]]), np.array([[0.5]]), np.array([1.2])
    post = hf.update(prior, lambda p: stats.norm.logpdf(z[0], p @ H[0], np.sqrt(R[0, 0])))
    ref = kf_update(mu, P, z, H, R)
    np.testing.assert_allclose(hf.mean(post), ref.mean, atol=1e-7)
    np.testing.assert_allclose(hf.cov(post), ref.cov, atol=1e-7)


def test_3d_pose_grid_periodic_heading():
    """(x, y, theta) grid: a motion kernel shifts x by +1 cell, y by -1 cell and theta by -1 cell;
    theta wraps from the first to the last cell.  Circular mean across the -pi/pi cut."""
    n_th = 8
    hf = HistogramFilter(
        shape=(6, 5, n_th), origin=(0.0, 0.0, -np.pi), resolution=(1.0, 1.0, 2 * np.pi / n_th), periodic=(2,)
    )
    b = np.full(hf.shape, -np.inf)
    b[2, 3, 0] = 0.0
    k = np.zeros((3, 3, 3))
    k[2, 0, 0] = 1.0
    moved = hf.predict(b, k)
    assert np.unravel_index(np.argmax(moved), hf.shape) == (3, 2, n_th - 1)
    assert np.exp(moved).sum() == pytest.approx(1.0)
    two = np.full(hf.shape, -np.inf)
    two[1, 1, 0] = two[1, 1, n_th - 1] = np.log(0.5)
    m = hf.mean(two)
    np.testing.assert_allclose(m[:2], [1.5, 1.5])
    assert abs(np.angle(np.exp(1j * (m[2] + np.pi)))) < 1e-12  # the mean is +-pi, not 0
    c = hf.cov(two)
    assert c[2, 2] == pytest.approx((np.pi / n_th) ** 2, rel=1e-12)


def test_input_checks():
    hf = HistogramFilter(shape=(4, 4))
    b = hf.uniform()
    with pytest.raises(ValueError, match="grid shape"):
        hf.update(np.zeros(4), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="odd size"):
        hf.predict(b, np.ones((2, 3)))
    with pytest.raises(ValueError, match="odd size"):
        hf.predict(b, np.ones(3))
    with pytest.raises(ValueError, match="non-negative"):
        hf.predict(b, -np.ones((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        hf.update(b, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="shape"):
        hf.predict_matrix(b, np.zeros((4, 4)))
    with pytest.raises(ValueError, match="1 to 3"):
        HistogramFilter(shape=(2, 2, 2, 2))
    with pytest.raises(ValueError, match="periodic"):
        HistogramFilter(shape=(2, 2), periodic=(2,))
    with pytest.raises(ValueError, match="resolution"):
        HistogramFilter(shape=3, resolution=0.0)
