"""Log-weights: log-sum-exp normalization, ESS, log-mean-exp, the immutable Weights record."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pfslam.filters.weights import Weights, ess, log_mean_exp, log_normalize, log_sum_exp


def test_log_normalize_known_answer():
    lw, s = log_normalize([0.0, np.log(3.0)])
    np.testing.assert_allclose(np.exp(lw), [0.25, 0.75], rtol=1e-15)
    assert s == pytest.approx(np.log(4.0), rel=1e-15)


@pytest.mark.parametrize("offset", [1e300, -1e300, 1e5, -1e5, 745.0, -745.0])
def test_log_normalize_huge_and_tiny(offset):
    """A common offset, however large, must not change the normalized weights: log(1/4), log(3/4).
    exp(offset) itself would overflow or underflow to 0 for every one of these."""
    lw, s = log_normalize(np.array([0.0, np.log(3.0)]) + offset)
    if abs(offset) < 1e10:  # below that, the offset is exactly representable next to log 3
        np.testing.assert_allclose(np.exp(lw), [0.25, 0.75], rtol=1e-10)
        assert s == pytest.approx(offset + np.log(4.0), rel=1e-14)
    else:  # log 3 is lost next to 1e300 in float64: equal weights, but still finite and normalized
        np.testing.assert_allclose(np.exp(lw), [0.5, 0.5], rtol=1e-15)
        assert s == offset
    assert np.isfinite(lw).all()


def test_log_normalize_extreme_spread():
    """Weights spanning 1e-300 .. 1: the tiny one is kept exactly in log space."""
    lw, _ = log_normalize(np.array([0.0, -690.0, -1e4]))
    assert lw[2] == pytest.approx(-1e4, rel=1e-12)
    assert lw[1] == pytest.approx(-690.0, rel=1e-12)
    assert np.exp(lw).sum() == pytest.approx(1.0, rel=1e-15)


def test_log_normalize_neg_inf():
    lw, s = log_normalize([-np.inf, 0.0, -np.inf, 0.0])
    assert np.isneginf(lw[[0, 2]]).all()
    np.testing.assert_allclose(lw[[1, 3]], np.log(0.5))
    assert s == pytest.approx(np.log(2.0))


def test_log_normalize_all_neg_inf():
    with pytest.raises(ValueError, match="lost track"):
        log_normalize(np.full(4, -np.inf))
    lw, s = log_normalize(np.full(4, -np.inf), all_zero="uniform")
    np.testing.assert_allclose(lw, np.log(0.25))
    assert s == -np.inf
    with pytest.raises(ValueError, match="all_zero"):
        log_normalize([0.0], all_zero="zero")


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [np.inf, 0.0], [], [[0.0, 1.0]]])
def test_log_normalize_rejects(bad):
    with pytest.raises(ValueError):
        log_normalize(np.asarray(bad, dtype=float))


def test_log_sum_exp():
    assert log_sum_exp([1000.0, 1000.0]) == pytest.approx(1000.0 + np.log(2.0), rel=1e-15)
    assert log_sum_exp([-np.inf, -np.inf]) == -np.inf


def test_ess_known_answers():
    assert ess(np.zeros(10)) == pytest.approx(10.0, rel=1e-14)  # uniform
    assert ess([0.0, -np.inf, -np.inf]) == pytest.approx(1.0)  # one particle holds everything
    assert ess(W=[0.5, 0.5, 0.0, 0.0]) == pytest.approx(2.0)
    # 1 / (0.01 + 0.04 + 0.09 + 0.16) = 1 / 0.3
    assert ess(W=[0.1, 0.2, 0.3, 0.4]) == pytest.approx(1.0 / 0.3, rel=1e-14)
    assert ess(np.log([0.1, 0.2, 0.3, 0.4])) == pytest.approx(1.0 / 0.3, rel=1e-14)


def test_ess_scale_invariant_and_stable():
    w = np.array([1.0, 2.0, 3.0, 4.0])
    assert ess(W=w) == pytest.approx(ess(W=w / w.sum()), rel=1e-14)
    assert ess(np.log(w) + 1e5) == pytest.approx(1.0 / 0.3, rel=1e-9)
    assert ess(np.log(w) - 1e5) == pytest.approx(1.0 / 0.3, rel=1e-9)


def test_ess_argument_checks():
    with pytest.raises(ValueError, match="exactly one"):
        ess()
    with pytest.raises(ValueError, match="exactly one"):
        ess([0.0], W=[1.0])
    with pytest.raises(ValueError):
        ess(W=[0.5, -0.5])
    with pytest.raises(ValueError, match="zero"):
        ess(W=[0.0, 0.0])


def test_log_mean_exp():
    assert log_mean_exp([0.0, np.log(3.0)]) == pytest.approx(np.log(2.0), rel=1e-15)
    # With weights: log(0.25 * 1 + 0.75 * 3) = log(2.5)
    assert log_mean_exp([0.0, np.log(3.0)], W=[0.25, 0.75]) == pytest.approx(np.log(2.5), rel=1e-15)
    # Stable far from 0
    assert log_mean_exp(np.array([0.0, np.log(3.0)]) - 2000.0) == pytest.approx(
        np.log(2.0) - 2000.0, rel=1e-15
    )
    # A -inf term with zero weight is ignored, with positive weight it counts as 0
    assert log_mean_exp([-np.inf, 1.0], W=[0.0, 1.0]) == pytest.approx(1.0)
    assert log_mean_exp([-np.inf, 0.0], W=[0.5, 0.5]) == pytest.approx(np.log(0.5))
    assert log_mean_exp([-np.inf, -np.inf]) == -np.inf
    with pytest.raises(ValueError, match="shape"):
        log_mean_exp([0.0, 1.0], W=[1.0])


def test_weights_record():
    w = Weights(np.log([1.0, 2.0, 3.0, 4.0]) + 50.0)
    np.testing.assert_allclose(w.W, [0.1, 0.2, 0.3, 0.4], rtol=1e-14)
    np.testing.assert_allclose(w.log_W, np.log([0.1, 0.2, 0.3, 0.4]), rtol=1e-14)
    assert w.log_mean == pytest.approx(50.0 + np.log(2.5), rel=1e-15)
    assert w.ess == pytest.approx(1.0 / 0.3, rel=1e-14)
    assert w.N == 4
    w2 = w.add(-np.log([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(w2.W, 0.25)
    np.testing.assert_allclose(w.W, [0.1, 0.2, 0.3, 0.4])  # unchanged
    u = Weights.uniform(5)
    assert u.ess == pytest.approx(5.0) and u.log_mean == 0.0


def test_weights_immutable():
    src = np.zeros(3)
    w = Weights(src)
    src[0] = 5.0  # the record holds a copy
    assert w.lw[0] == 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.ess = 1.0
    for a in (w.lw, w.W, w.log_W):
        with pytest.raises(ValueError):
            a[0] = 1.0
    with pytest.raises(ValueError, match="shape"):
        w.add(np.zeros(2))
    with pytest.raises(ValueError):
        Weights(np.full(3, -np.inf))
