"""KLD sampling (Fox 2003): the sample-size bound, bin counting, the sequential draw, adaptation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from pfslam.localization import MCL, FieldParams, KLDConfig, kld_bound, kld_bound_exact, occupied_bins
from pfslam.localization.kernels import kld_draw_kernel
from pfslam.localization.kld import dense_bin_keys
from pfslam.models import OdometryMotionModel


def test_bound_numpy_equals_kernel():
    from pfslam.localization.kernels import kld_bound as kernel

    for k in (0, 1, 2, 3, 10, 77, 5000):
        assert kld_bound(k, 0.03, 1.7) == pytest.approx(kernel(float(k), 0.03, 1.7), rel=1e-12, abs=0)


def test_bound_hand_computed():
    # k = 2, err = 0.05, z = 2.326: (1 / 0.1) * (1 - 2/9 + sqrt(2/9) * 2.326)^3
    a = 2.0 / 9.0
    expected = 10.0 * (1.0 - a + math.sqrt(a) * 2.326) ** 3
    assert kld_bound(2, 0.05, 2.326) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(65.84, abs=0.01)
    # k <= 1: one bin needs no samples beyond the minimum
    assert kld_bound(1, 0.05, 2.326) == 0.0
    assert kld_bound(0, 0.05, 2.326) == 0.0


def test_bound_is_fox_chi_square_quantile():
    """Wilson-Hilferty against the exact chi-square quantile: within 0.6 % (k >= 3), 0.1 % (k >= 30)."""
    k = np.arange(2, 2001)
    delta = 0.01
    z = float(-__import__("scipy").stats.norm.ppf(delta))  # z_{1-delta} = 2.3263
    approx = kld_bound(k, 0.02, z)
    exact = chi2.ppf(1 - delta, k - 1) / (2 * 0.02)
    rel = np.abs(approx / exact - 1)
    assert rel[k >= 3].max() < 6e-3
    assert rel[k >= 30].max() < 1e-3
    np.testing.assert_allclose(kld_bound_exact(k, 0.02, delta), exact, rtol=1e-12)


def test_bound_scaling():
    # inversely proportional to err, increasing in k and z
    assert kld_bound(50, 0.01, 2.0) == pytest.approx(5 * kld_bound(50, 0.05, 2.0))
    b = kld_bound(np.arange(2, 100), 0.05, 2.326)
    assert np.all(np.diff(b) > 0)
    assert kld_bound(50, 0.05, 3.0) > kld_bound(50, 0.05, 2.0)
    with pytest.raises(ValueError, match="err"):
        kld_bound(10, 0.0, 2.0)


def test_occupied_bins_known_answer():
    p = np.array(
        [
            [0.1, 0.1, 0.0],
            [0.4, 0.2, 0.05],  # same 0.5 m x 10 deg bin as the first
            [0.6, 0.1, 0.0],  # next bin in x
            [0.1, 0.1, math.radians(15)],  # next bin in heading
            [-0.1, 0.1, 0.0],  # negative x: bin -1
        ]
    )
    assert occupied_bins(p, 0.5, math.radians(10)) == 4
    (keys,), k = dense_bin_keys(p, bin_xy=0.5, bin_theta=math.radians(10))
    assert k == 4 and keys[0] == keys[1] and len(set(keys.tolist())) == 4


def _draw(n_part, n_bins_used, n_min, n_max, err, z, seed):
    rng = np.random.default_rng(seed)
    keys = (np.arange(n_part) % n_bins_used).astype(np.int64)
    w = np.full(n_part, 1.0 / n_part)
    cum = np.cumsum(w)
    cum[-1] = 1.0
    choice = np.empty(n_max, dtype=np.int64)
    m, k = kld_draw_kernel(
        cum,
        keys,
        np.zeros(1, dtype=np.int64),
        n_bins_used,
        rng.random(n_max),
        np.zeros(1),
        0.0,
        n_min,
        n_max,
        err,
        z,
        choice,
    )
    return m, k, keys[choice[:m]]


def test_sequential_draw_stops_at_the_bound():
    """The draw stops at the first m with m >= n_min and m >= bound(k_m), k_m the bins among the first m."""
    for seed in range(5):
        m, k, drawn_keys = _draw(5000, 200, 10, 100000, 0.05, 2.326, seed)
        ks = np.array([len(set(drawn_keys[:j].tolist())) for j in range(1, m + 1)])
        assert ks[-1] == k
        assert m >= kld_bound(k, 0.05, 2.326) and m >= 10
        stop = (np.arange(1, m + 1) >= 10) & (np.arange(1, m + 1) >= kld_bound(ks, 0.05, 2.326))
        assert stop[-1] and not stop[:-1].any()


def test_sequential_draw_limits():
    # one bin: exactly n_min samples
    m, k, _ = _draw(1000, 1, 37, 5000, 0.05, 2.326, 0)
    assert (m, k) == (37, 1)
    # so many bins that the bound is never met: n_max samples
    m, k, _ = _draw(100000, 100000, 10, 3000, 0.001, 2.326, 0)
    assert m == 3000


def test_config_validation_and_parse():
    assert KLDConfig.parse("100:5000") == KLDConfig(n_min=100, n_max=5000)
    for bad in ("100", "a:b", "1:2:3"):
        with pytest.raises(ValueError, match="MIN:MAX"):
            KLDConfig.parse(bad)
    with pytest.raises(ValueError, match="n_min <= n_max"):
        KLDConfig(n_min=10, n_max=5)
    with pytest.raises(ValueError, match="err"):
        KLDConfig(err=0)


def test_particle_count_adapts(scenario):
    """More particles for a spread belief, fewer for a concentrated one (same filter, same scan)."""
    kld = KLDConfig(n_min=200, n_max=20000, err=0.05)
    mcl = MCL(
        scenario.grid,
        OdometryMotionModel((0.01, 0.001, 0.01, 0.001)),
        FieldParams(sigma_hit=0.2),
        kld=kld,
        update_min_d=0.0,
        update_min_a=0.0,
        resample_interval=1,
        alpha_fast=0.0,
        max_beams=30,
        resampler="multinomial",
    )
    rng = np.random.default_rng(3)
    spread = mcl.init_global(rng, n=20000)
    concentrated = mcl.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-5), rng, n=20000)
    # a flat measurement (every beam max-range) leaves the weights as they are, so the resampled
    # count reflects only the spread of the belief
    flat = scenario.scans[0].__class__(
        timestamp=0.0,
        ranges=np.full(scenario.scans[0].n_beams, 10.0),
        angles=scenario.scans[0].angles,
        max_range=10.0,
        laser_pose=np.zeros(3),
        odom_pose=np.zeros(3),
    )
    s1, _ = mcl.step(spread, flat, np.zeros(3), rng)
    s2, _ = mcl.step(concentrated, flat, np.zeros(3), rng)
    assert s2.n == 200  # all particles in one or two bins: n_min
    assert s1.n > 10000  # thousands of bins: close to n_max
    # with multinomial resampling the new set is the sequence of KLD draws: it meets the bound
    k = occupied_bins(s1.particles, kld.bin_xy, kld.bin_theta)
    assert s1.n == kld.n_max or s1.n >= kld_bound(k, kld.err, kld.z)
