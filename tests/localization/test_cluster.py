"""Dominant-cluster pose estimate on synthetic particle clouds with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.localization import dominant_cluster, weighted_pose_stats


def _blob(rng, mean, sd, n):
    p = rng.normal(mean, sd, size=(n, 3))
    p[:, 2] = (p[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return p


def test_bimodal_cloud_picks_the_heavier_mode():
    rng = np.random.default_rng(0)
    a = _blob(rng, [1.0, 2.0, 0.3], [0.05, 0.05, 0.02], 3000)
    b = _blob(rng, [6.0, -1.0, -2.0], [0.05, 0.05, 0.02], 3000)
    p = np.concatenate([a, b])
    # mode b holds 70 % of the weight
    logw = np.concatenate([np.full(3000, math.log(0.3 / 3000)), np.full(3000, math.log(0.7 / 3000))])
    est, labels = dominant_cluster(p, logw)
    assert est.n_clusters == 2
    assert est.weight == pytest.approx(0.7, abs=1e-9)
    # the weighted mean of b, not the mean of the whole cloud (which lies between the modes)
    np.testing.assert_allclose(est.pose, [b[:, 0].mean(), b[:, 1].mean(), b[:, 2].mean()], atol=1e-9)
    assert not est.converged  # 70 % < 90 %
    assert len(set(labels[3000:].tolist())) == 1 and labels[0] != labels[3000]
    # standard errors: sd / sqrt(n) = 0.05 / 55 ~ 1 mm -> the estimate is within 5 mm of the true mode
    assert np.hypot(*(est.pose[:2] - [6.0, -1.0])) < 5e-3


def test_converged_when_one_compact_mode_dominates():
    rng = np.random.default_rng(1)
    a = _blob(rng, [1.0, 2.0, 0.3], [0.05, 0.05, 0.02], 950)
    b = _blob(rng, [6.0, -1.0, -2.0], [0.05, 0.05, 0.02], 50)
    est, _ = dominant_cluster(np.concatenate([a, b]), np.zeros(1000))
    assert est.weight == pytest.approx(0.95)
    assert est.converged
    # a wide mode is not converged even if it holds all the weight
    wide = _blob(rng, [0.0, 0.0, 0.0], [1.0, 1.0, 0.02], 2000)
    est2, _ = dominant_cluster(wide, np.zeros(2000))
    assert not est2.converged


def test_heading_wraps_around_pi():
    rng = np.random.default_rng(2)
    p = _blob(rng, [0.0, 0.0, math.pi], [0.02, 0.02, 0.05], 2000)  # half at +pi, half at -pi
    est, _ = dominant_cluster(p, np.zeros(2000))
    assert est.n_clusters == 1
    assert abs(((est.pose[2] - math.pi) + math.pi) % (2 * math.pi) - math.pi) < 0.01
    assert math.sqrt(est.cov[2, 2]) == pytest.approx(0.05, rel=0.1)


def test_weighted_pose_stats_against_direct_formula():
    rng = np.random.default_rng(3)
    p = _blob(rng, [0.5, -0.5, 1.0], [0.3, 0.1, 0.2], 500)
    w = rng.random(500)
    mean, cov = weighted_pose_stats(p, w)
    wn = w / w.sum()
    mx, my = wn @ p[:, 0], wn @ p[:, 1]
    mt = math.atan2(wn @ np.sin(p[:, 2]), wn @ np.cos(p[:, 2]))
    np.testing.assert_allclose(mean, [mx, my, mt], atol=1e-12)
    d = np.c_[p[:, 0] - mx, p[:, 1] - my, p[:, 2] - mt]
    np.testing.assert_allclose(cov, (d * wn[:, None]).T @ d, atol=1e-12)


def test_bad_input():
    with pytest.raises(ValueError, match="poses"):
        dominant_cluster(np.zeros((5, 2)), np.zeros(5))
    with pytest.raises(ValueError, match="logw"):
        dominant_cluster(np.zeros((5, 3)), np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        dominant_cluster(np.zeros((2, 3)), np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="sum to zero"):
        weighted_pose_stats(np.zeros((2, 3)), np.zeros(2))
