"""Range-bearing landmark model: known answers, Jacobians vs finite differences, inverse model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from pfslam.geometry import angle_diff
from pfslam.models.range_bearing import RangeBearingModel

RB = RangeBearingModel(sigma_range=0.2, sigma_bearing=0.05)


def test_predict_known_answers_and_shapes():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, np.pi / 2]])
    lms = np.array([[3.0, 4.0], [1.0, 3.0], [-1.0, 1.0]])
    z = RB.predict(poses, lms)
    assert z.shape == (2, 3, 2)
    assert np.allclose(z[0, 0], [5.0, math.atan2(4, 3)])
    assert np.allclose(z[1, 1], [2.0, 0.0])  # straight ahead of a robot facing +y
    assert np.allclose(z[1, 2], [2.0, np.pi / 2])  # to its left
    assert np.all((z[..., 1] >= -np.pi) & (z[..., 1] < np.pi))
    per_particle = np.stack([lms, lms + 1.0])
    z2 = RB.predict(poses, per_particle)
    assert z2.shape == (2, 3, 2)
    assert np.allclose(z2[1], RB.predict(poses[1], lms + 1.0))
    assert RB.predict(poses[0], lms).shape == (3, 2)
    assert np.allclose(RB.R, np.diag([0.04, 0.0025]))
    with pytest.raises(ValueError, match="landmarks"):
        RB.predict(poses, np.zeros(2))
    with pytest.raises(ValueError, match="sigma_range"):
        RangeBearingModel(0.0, 0.1)


def random_pairs(rng, n):
    poses = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    lms = poses[:, :2] + rng.uniform(0.3, 6, n)[:, None] * np.stack(
        [np.cos(a := rng.uniform(-np.pi, np.pi, n)), np.sin(a)], axis=-1
    )
    return poses, lms


def fd_jacobian(f, x, h=1e-6, angle_rows=()):
    """Central differences of f: (..., k) -> (..., m), returning (..., m, k)."""
    cols = []
    for j in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[j] = h
        a, b = f(x + e), f(x - e)
        d = a - b
        for r in angle_rows:
            d[..., r] = angle_diff(a[..., r], b[..., r])
        cols.append(d / (2 * h))
    return np.stack(cols, axis=-1)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    poses, lms = random_pairs(rng, 500)
    h = lambda p, m: np.stack([RB.predict(p[i], m[i : i + 1])[0] for i in range(len(p))])  # noqa: E731
    jp = RB.jacobian_pose(poses, lms)
    jl = RB.jacobian_landmark(poses, lms)
    assert jp.shape == (500, 2, 3) and jl.shape == (500, 2, 2)
    assert np.allclose(jp, fd_jacobian(lambda p: h(p, lms), poses, angle_rows=(1,)), atol=1e-6)
    assert np.allclose(jl, fd_jacobian(lambda m: h(poses, m), lms, angle_rows=(1,)), atol=1e-6)
    # (N, L) landmarks against poses[:, None]
    lm2 = lms[:, None, :] + np.array([[0.0, 0.0], [1.0, 2.0]])
    assert RB.jacobian_pose(poses[:, None], lm2).shape == (500, 2, 2, 3)
    assert np.allclose(RB.jacobian_pose(poses[:, None], lm2)[:, 0], jp)


def test_inverse_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    poses, lms = random_pairs(rng, 500)
    z = RB.predict(poses, lms[:, None])[:, 0]  # one landmark per pose: (N, 1, 2)
    gp = RB.inverse_jacobian_pose(poses, z)
    gz = RB.inverse_jacobian_z(poses, z)
    assert gp.shape == (500, 2, 3) and gz.shape == (500, 2, 2)
    assert np.allclose(gp, fd_jacobian(lambda p: RB.inverse(p, z), poses), atol=1e-6)
    assert np.allclose(gz, fd_jacobian(lambda q: RB.inverse(poses, q), z), atol=1e-6)
    # the measurement Jacobian w.r.t. the landmark inverts the inverse model's Jacobian
    assert np.allclose(RB.jacobian_landmark(poses, lms) @ gz, np.eye(2), atol=1e-9)


coord = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(coord, coord, st.floats(-10, 10), st.floats(0.01, 40), st.floats(-10, 10))
def test_inverse_and_predict_are_inverse(x, y, t, r, b):
    pose = np.array([x, y, t])
    m = RB.inverse(pose, [r, b])
    z = RB.predict(pose, m[None])[0]
    assert z[0] == pytest.approx(r, rel=1e-9, abs=1e-9)
    assert abs(angle_diff(z[1], b)) < 1e-8
    assert np.allclose(RB.inverse(pose, z), m, atol=1e-9)


def test_log_prob_known_values_and_wrapping():
    ref = stats.norm.logpdf(0.1, scale=0.2) + stats.norm.logpdf(0.02, scale=0.05)
    assert RB.log_prob([5.1, 0.5], [5.0, 0.48]) == pytest.approx(ref)
    # bearings on either side of +-pi differ by 0.02, not 2 pi - 0.02
    assert RB.log_prob([5.1, np.pi - 0.01], [5.0, -np.pi + 0.01]) == pytest.approx(ref)
    assert RB.log_prob(np.zeros((4, 3, 2)), np.zeros((3, 2))).shape == (4, 3)


def test_sample_mean_and_covariance():
    """200,000 draws: mean within 5 s.e. of the prediction, covariance within 2 % of R (the
    s.e. of a variance is 0.3 %; of the covariance sigma_r sigma_b / sqrt(n) = 2.2e-5)."""
    pose = np.array([[1.0, -1.0, 0.3]])
    lm = np.array([[4.0, 3.0], [1.0, 5.0]])
    pred = RB.predict(pose, lm)
    s = RB.sample(np.repeat(pose, 100_000, axis=0), lm, np.random.default_rng(3))
    assert s.shape == (100_000, 2, 2)
    err = s - pred
    err[..., 1] = angle_diff(s[..., 1], pred[..., 1])
    err = err.reshape(-1, 2)
    se = np.sqrt(np.diag(RB.R) / len(err))
    assert np.all(np.abs(err.mean(axis=0)) < 5 * se)
    assert np.allclose(np.cov(err.T), RB.R, rtol=0.02, atol=1.1e-4)
    a = RB.sample(pose, lm, np.random.default_rng(9))
    assert np.array_equal(a, RB.sample(pose, lm, np.random.default_rng(9)))
