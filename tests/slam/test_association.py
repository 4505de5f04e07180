"""Tests of pfslam.slam.association: gates, nearest neighbour, JCBB (known answers)."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.slam.association import chi2_gate, jcbb, mahalanobis_sq, nearest_neighbor


def test_chi2_gate_known_quantiles():
    # chi2(2) has cdf 1 - exp(-x/2): the p-quantile is -2 log(1 - p)
    for p in (0.5, 0.95, 0.99, 0.9999):
        assert chi2_gate(p, 2) == pytest.approx(-2.0 * np.log(1.0 - p), rel=1e-10)
    assert chi2_gate(0.95, 1) == pytest.approx(3.841458820694124, rel=1e-10)
    with pytest.raises(ValueError):
        chi2_gate(1.0)


def test_mahalanobis_matches_explicit_formula(rng):
    A = rng.normal(size=(4, 3, 2, 2))
    S = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(2)
    nu = rng.normal(size=(4, 3, 2))
    d2, logdet = mahalanobis_sq(nu, S)
    want = np.einsum("...i,...ij,...j->...", nu, np.linalg.inv(S), nu)
    np.testing.assert_allclose(d2, want, rtol=1e-10)
    np.testing.assert_allclose(logdet, np.log(np.linalg.det(S)), rtol=1e-10)
    # broadcasting one S over many innovations
    d2b, _ = mahalanobis_sq(nu[:, 0], S[0, 0])
    np.testing.assert_allclose(d2b, np.einsum("ki,ij,kj->k", nu[:, 0], np.linalg.inv(S[0, 0]), nu[:, 0]))
    with pytest.raises(ValueError):
        mahalanobis_sq(np.zeros(3), np.eye(2))


def test_nearest_neighbor_greedy_exclusive():
    inf = np.inf
    cost = np.array(
        [
            [1.0, 0.5, inf],  # measurement 0 prefers landmark 1 ...
            [2.0, 0.2, 3.0],  # ... but measurement 1 is closer to it, so 0 falls back to landmark 0
            [inf, inf, inf],  # outside every gate
        ]
    )
    np.testing.assert_array_equal(nearest_neighbor(cost), [0, 1, -1])
    np.testing.assert_array_equal(nearest_neighbor(cost, exclusive=False), [1, 1, -1])
    assert nearest_neighbor(np.zeros((0, 3))).shape == (0,)
    np.testing.assert_array_equal(nearest_neighbor(np.full((2, 0), 1.0)), [-1, -1])


def _linear_problem(z, m, sigma_p=1.0, sigma=0.1):
    """Pose = 2-D translation with covariance sigma_p^2 I, landmarks exactly known:
    z_i = m_j - p + noise, so nu_ij = z_i - (m_j - p_hat) with p_hat = 0."""
    K, M = z.shape[0], m.shape[0]
    nu = z[:, None, :] - m[None, :, :]
    Hp = np.broadcast_to(-np.eye(2), (K, M, 2, 2))
    Hl = np.broadcast_to(np.eye(2), (K, M, 2, 2))
    return dict(
        nu=nu,
        H_pose=Hp,
        H_landmark=Hl,
        P_pose=sigma_p**2 * np.eye(2),
        P_pose_landmark=np.zeros((M, 2, 2)),
        P_landmark=np.zeros((M, M, 2, 2)),
        R=np.broadcast_to(sigma**2 * np.eye(2), (K, 2, 2)),
    )


def test_jcbb_rejects_jointly_incompatible_pairing():
    # Two landmarks; the pose is off by 0.6 m.  Measurement 1 is of landmark 0 and measurement 0
    # of landmark 1 would need opposite pose errors: individually fine, jointly impossible.
    m = np.array([[0.0, 0.0], [1.0, 0.0]])
    e = np.array([0.6, 0.0])
    z = np.array([m[0] + e, m[1] + e])
    prob = _linear_problem(z, m)
    d2, _ = mahalanobis_sq(prob["nu"], 1.01 * np.eye(2))
    assert np.all(d2 < 9.21)  # every pair individually compatible
    np.testing.assert_array_equal(nearest_neighbor(d2), [1, 0])  # NN takes the crossed pairing
    res = jcbb(**prob, individual_gate=9.21)
    np.testing.assert_array_equal(res.assignment, [0, 1])
    # its joint NIS: both innovations are the common shift 0.6 m
    assert res.nis == pytest.approx(2 * 0.36 / 2.01, rel=1e-6)
    # a clutter measurement far from both landmarks' shifted positions stays unpaired
    z3 = np.vstack([z, [[0.5, 2.5]]])
    prob3 = _linear_problem(z3, m)
    d2_3, _ = mahalanobis_sq(prob3["nu"], 1.01 * np.eye(2))
    assert np.all(d2_3[2] < 9.21)  # the clutter is individually compatible with both landmarks
    res3 = jcbb(**prob3, individual_gate=9.21)
    np.testing.assert_array_equal(res3.assignment, [0, 1, -1])
    assert not res3.truncated


def test_jcbb_shapes_and_budget():
    m = np.array([[0.0, 0.0], [1.0, 0.0]])
    prob = _linear_problem(np.zeros((0, 2)), m)
    assert jcbb(**prob).pairings == 0
    prob = _linear_problem(np.array([[0.0, 0.0], [1.0, 0.0]]), m)
    res = jcbb(**prob, individual_gate=9.21, max_nodes=1)
    assert res.truncated and res.nodes == 1
    bad = dict(prob, nu=prob["nu"][0])
    with pytest.raises(ValueError):
        jcbb(**bad)
