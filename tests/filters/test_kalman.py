"""Kalman filter against exact Gaussian conditioning; EKF == KF on a linear model; Jacobians
against finite differences; Joseph form; angle wrapping."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from pfslam.filters import (
    ExtendedKalmanFilter,
    KalmanFilter,
    gaussian_update,
    kf_predict,
    kf_update,
    numerical_jacobian,
)


def test_kf_update_1d_known_answer():
    """Prior N(0, 1), z = 1, R = 1: posterior N(0.5, 0.5), S = 2, NIS = 1/2, log N(1; 0, 2)."""
    r = kf_update([0.0], [[1.0]], [1.0], [[1.0]], [[1.0]])
    np.testing.assert_allclose(r.mean, [0.5], rtol=1e-15)
    np.testing.assert_allclose(r.cov, [[0.5]], rtol=1e-15)
    np.testing.assert_allclose(r.S, [[2.0]])
    np.testing.assert_allclose(r.K, [[0.5]])
    assert r.nis == pytest.approx(0.5, rel=1e-15)
    assert r.log_likelihood == pytest.approx(stats.norm.logpdf(1.0, 0.0, np.sqrt(2.0)), rel=1e-14)
    m, P = kf_predict(
        [1.0, 2.0], np.eye(2), [[1.0, 1.0], [0.0, 1.0]], 0.1 * np.eye(2), B=[[0.5], [1.0]], u=[2.0]
    )
    np.testing.assert_allclose(m, [4.0, 4.0])
    np.testing.assert_allclose(P, [[2.1, 1.0], [1.0, 1.1]])


def _cv_model():
    dt = 0.5
    F = np.array([[1.0, dt, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, dt], [0, 0, 0, 1.0]])
    B = np.array([[0.5 * dt**2, 0], [dt, 0], [0, 0.5 * dt**2], [0, dt]])
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    Q = 0.05 * np.eye(4) + 0.01
    R = np.array([[0.3, 0.05], [0.05, 0.2]])
    return F, B, H, Q, R


def test_kf_equals_batch_gaussian_conditioning():
    """Filtered mean/cov of x_t given y_1..t and log p(y_1..T) from the joint Gaussian of
    (x_0, w_1..T, v_1..T) -- no recursion involved -- agree with the Kalman filter to 1e-9."""
    F, B, H, Q, R = _cv_model()
    n, m, T = 4, 2, 6
    rng = np.random.default_rng(0)
    us = rng.normal(size=(T, 2))
    m0 = np.array([1.0, 0.5, -1.0, 0.2])
    P0 = np.diag([1.0, 0.5, 2.0, 0.3])
    ys = rng.normal(size=(T, m)) * 2.0
    kf = KalmanFilter(F=F, H=H, Q=Q, R=R, B=B)
    res = kf.filter(m0, P0, ys, us)

    # e = (x_0, w_1..w_T, v_1..v_T) ~ N(mu_e, C_e); x_t = L_t e + c_t ; y_t = H x_t + v_t.
    dim = n + T * n + T * m
    mu_e = np.zeros(dim)
    mu_e[:n] = m0
    C_e = np.zeros((dim, dim))
    C_e[:n, :n] = P0
    for t in range(T):
        C_e[n + t * n : n + (t + 1) * n, n + t * n : n + (t + 1) * n] = Q
        o = n + T * n + t * m
        C_e[o : o + m, o : o + m] = R
    Lx, cx = [], []
    L = np.zeros((n, dim))
    L[:, :n] = np.eye(n)
    c = np.zeros(n)
    Ly = np.zeros((T * m, dim))
    for t in range(T):
        L = F @ L
        L[:, n + t * n : n + (t + 1) * n] += np.eye(n)
        c = F @ c + B @ us[t]
        Lx.append(L.copy())
        cx.append(c.copy())
        Ly[t * m : (t + 1) * m] = H @ L
        Ly[t * m : (t + 1) * m, n + T * n + t * m : n + T * n + (t + 1) * m] = np.eye(m)
    cy = np.concatenate([H @ cc for cc in cx])
    y_all = ys.ravel()
    for t in range(T):
        k = (t + 1) * m
        mx, my = Lx[t] @ mu_e + cx[t], Ly[:k] @ mu_e + cy[:k]
        Sxx = Lx[t] @ C_e @ Lx[t].T
        Sxy = Lx[t] @ C_e @ Ly[:k].T
        Syy = Ly[:k] @ C_e @ Ly[:k].T
        G = np.linalg.solve(Syy, Sxy.T).T
        np.testing.assert_allclose(res.means[t], mx + G @ (y_all[:k] - my), rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(res.covs[t], Sxx - G @ Sxy.T, rtol=1e-9, atol=1e-10)
    my = Ly @ mu_e + cy
    Syy = Ly @ C_e @ Ly.T
    exact_ll = stats.multivariate_normal(my, Syy).logpdf(y_all)
    assert res.log_likelihood == pytest.approx(exact_ll, rel=1e-10)


def test_ekf_equals_kf_on_linear_model():
    """EKF with f = F x + B u, h = H x and constant Jacobians reproduces the Kalman filter to
    1e-10 over 100 steps (means, covariances, NIS, per-step log-likelihoods)."""
    F, B, H, Q, R = _cv_model()
    rng = np.random.default_rng(1)
    T = 100
    us = rng.normal(size=(T, 2))
    x = np.zeros(4)
    ys = []
    for t in range(T):
        x = F @ x + B @ us[t] + rng.multivariate_normal(np.zeros(4), Q)
        ys.append(H @ x + rng.multivariate_normal(np.zeros(2), R))
    m0, P0 = np.zeros(4), np.eye(4)
    kf = KalmanFilter(F=F, H=H, Q=Q, R=R, B=B).filter(m0, P0, ys, us)
    ekf = ExtendedKalmanFilter(
        f=lambda x, u: F @ x + B @ u,
        F_jac=lambda x, u: F,
        h=lambda x: H @ x,
        H_jac=lambda x: H,
        Q=lambda x, u: Q,  # callable noise path
        R=R,
    ).filter(m0, P0, ys, us)
    np.testing.assert_allclose(ekf.means, kf.means, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ekf.covs, kf.covs, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ekf.nis, kf.nis, rtol=1e-10)
    np.testing.assert_allclose(ekf.log_likelihoods, kf.log_likelihoods, rtol=1e-10)
    # Filter consistency on data from the model: mean NIS ~ chi2(2) mean = 2 (SE ~ 0.2 at T = 100).
    assert abs(kf.nis.mean() - 2.0) < 0.8


def test_missing_observations_skip_update():
    kf = KalmanFilter(F=[[1.0]], H=[[1.0]], Q=[[1.0]], R=[[1.0]])
    res = kf.filter([0.0], [[1.0]], [None, [2.0], None])
    # P: 1 -> 2 (predict, no update) -> 3 -> 3 * 1 / (3 + 1) = 0.75 -> 1.75; mean 0.75 * 2 = 1.5
    np.testing.assert_allclose(res.covs[:, 0, 0], [2.0, 0.75, 1.75], rtol=1e-15)
    np.testing.assert_allclose(res.means[:, 0], [0.0, 1.5, 1.5], rtol=1e-15)
    assert np.isnan(res.nis[0]) and res.log_likelihoods[0] == 0.0
    with pytest.raises(ValueError, match="controls"):
        kf.filter([0.0], [[1.0]], [[1.0]], controls=[1, 2])


def test_joseph_form():
    """Joseph form equals (I - K H) P for the optimal gain, and stays symmetric PSD when the
    measurement is nearly noise-free (where the short form loses positive definiteness)."""
    rng = np.random.default_rng(2)
    Am = rng.normal(size=(5, 5))
    P = Am @ Am.T + 0.1 * np.eye(5)
    H = rng.normal(size=(3, 5))
    R = np.diag([0.1, 0.2, 0.3])
    r = gaussian_update(np.zeros(5), P, rng.normal(size=3), H, R)
    short = (np.eye(5) - r.K @ H) @ P
    np.testing.assert_allclose(r.cov, short, rtol=1e-9, atol=1e-12)
    P_big = np.diag([1e12, 1.0, 1.0])
    H1, R1 = np.array([[1.0, 1.0, 0.0]]), np.array([[1e-9]])
    r = gaussian_update(np.zeros(3), P_big, [0.0], H1, R1)
    assert np.array_equal(r.cov, r.cov.T)
    # The exact smallest eigenvalue is ~R / 2 = 5e-10 (x_0 + x_1 is measured almost exactly).
    assert np.linalg.eigvalsh(r.cov).min() == pytest.approx(5e-10, rel=1e-3)
    short = (np.eye(3) - r.K @ H1) @ P_big
    assert np.linalg.eigvalsh(0.5 * (short + short.T)).min() < 0.0  # what Joseph form avoids


# Range-bearing measurement of a landmark and velocity motion model (Thrun et al. 5.3, 7.4).
def h_rb(x, lm):
    dx, dy = lm[0] - x[0], lm[1] - x[1]
    return np.array([np.hypot(dx, dy), np.arctan2(dy, dx) - x[2]])


def H_rb(x, lm):
    dx, dy = lm[0] - x[0], lm[1] - x[1]
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / q, -dx / q, -1.0]])


def f_vel(x, u, dt=0.1):
    v, w = u
    th = x[2]
    return np.array(
        [
            x[0] - v / w * np.sin(th) + v / w * np.sin(th + w * dt),
            x[1] + v / w * np.cos(th) - v / w * np.cos(th + w * dt),
            th + w * dt,
        ]
    )


def F_vel(x, u, dt=0.1):
    v, w = u
    th = x[2]
    return np.array(
        [
            [1.0, 0.0, -v / w * np.cos(th) + v / w * np.cos(th + w * dt)],
            [0.0, 1.0, -v / w * np.sin(th) + v / w * np.sin(th + w * dt)],
            [0.0, 0.0, 1.0],
        ]
    )


def test_numerical_jacobian_matches_analytic():
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(size=3)
        lm = x[:2] + rng.uniform(1.0, 5.0, 2) * rng.choice([-1, 1], 2)
        J = numerical_jacobian(h_rb, x, lm)
        assert J.shape == (2, 3)
        np.testing.assert_allclose(J, H_rb(x, lm), atol=1e-7)
        u = (rng.uniform(0.2, 2.0), rng.uniform(0.1, 1.0))
        np.testing.assert_allclose(numerical_jacobian(f_vel, x, u), F_vel(x, u), atol=1e-7)
    # A wrong Jacobian is caught: sign error in the bearing row
    bad = H_rb(x, lm).copy()
    bad[1, 2] = 1.0
    assert np.abs(numerical_jacobian(h_rb, x, lm) - bad).max() > 1.0
    # linear map: exact up to round-off; scalar output -> (1, n)
    Mx = rng.normal(size=(4, 3))
    np.testing.assert_allclose(numerical_jacobian(lambda x: Mx @ x, np.ones(3)), Mx, atol=1e-9)
    assert numerical_jacobian(lambda x: x @ x, np.array([1.0, 2.0])).shape == (1, 2)
    with pytest.raises(ValueError):
        numerical_jacobian(h_rb, np.zeros((3, 1)), lm)


def _wrapping_ekf() -> ExtendedKalmanFilter:
    """Velocity motion and range-bearing measurement, with the heading and the bearing wrapped."""
    return ExtendedKalmanFilter(
        f=f_vel,
        F_jac=F_vel,
        h=h_rb,
        H_jac=H_rb,
        Q=1e-3 * np.eye(3),
        R=np.diag([0.01, 0.001]),
        innovation_angle_dims=(1,),
        state_angle_dims=(2,),
    )


def test_ekf_bearing_and_heading_wrapping():
    ekf = _wrapping_ekf()
    # Heading pi - 0.01 turned by +0.02 rad wraps to -pi + 0.01.
    m, _ = ekf.predict(np.array([0.0, 0.0, np.pi - 0.01]), 0.01 * np.eye(3), (1.0, 0.2))
    assert m[2] == pytest.approx(-np.pi + 0.01, abs=1e-12)
    # Landmark just left of straight behind a robot facing +x: predicted bearing ~ pi - 0.005.
    # A measured bearing of -pi + 0.005 is an innovation of ~ +0.01, not ~ -2 pi + 0.01.
    x = np.array([0.0, 0.0, 0.0])
    lm = np.array([-2.0, 0.01])
    z = np.array([2.0, -np.pi + 0.005])
    pred = h_rb(x, lm)[1]
    r = ekf.update(x, 0.01 * np.eye(3), z, lm)
    assert r.innovation[1] == pytest.approx(np.angle(np.exp(1j * (z[1] - pred))), abs=1e-12)
    assert pred == pytest.approx(np.pi - 0.005, abs=1e-5)
    assert 0.0 < r.innovation[1] < 0.02
    assert r.nis < 1.0  # small innovation -> small NIS; unwrapped it would be ~4e4
    # Without wrapping the innovation is ~2 pi
    raw = ExtendedKalmanFilter(
        f=f_vel, F_jac=F_vel, h=h_rb, H_jac=H_rb, Q=np.eye(3), R=np.diag([0.01, 0.001])
    )
    assert abs(raw.update(x, 0.01 * np.eye(3), z, lm).innovation[1]) > 6.0


def test_gaussian_update_wraps_the_state_heading():
    """State (x, theta) with theta = pi - 0.01, P = I, H = I, R = I: K = I / 2, so an innovation
    (0.2, 0.04) moves the mean by (0.1, 0.02) to theta = pi + 0.01, wrapped to -pi + 0.01 (known
    answer); the non-angle component is not wrapped, and without state_angle_dims nothing is."""
    x0 = np.array([3.0, np.pi - 0.01])
    nu = np.array([0.2, 0.04])
    r = gaussian_update(x0, np.eye(2), nu, np.eye(2), np.eye(2), state_angle_dims=(1,))
    np.testing.assert_allclose(r.mean, [3.1, -np.pi + 0.01], rtol=0, atol=1e-12)
    assert -np.pi <= r.mean[1] < np.pi
    np.testing.assert_allclose(r.K, 0.5 * np.eye(2), atol=1e-15)
    raw = gaussian_update(x0, np.eye(2), nu, np.eye(2), np.eye(2))
    np.testing.assert_allclose(raw.mean, [3.1, np.pi + 0.01], rtol=0, atol=1e-12)
    # The same through the EKF update: heading pi - 0.01, a bearing measurement pulling it past pi.
    ekf = _wrapping_ekf()
    x = np.array([0.0, 0.0, np.pi - 0.01])
    lm = np.array([-2.0, 0.0])  # straight ahead: predicted bearing 0.01
    z = np.array([2.0, -0.05])  # robot turned further left than believed -> heading increases
    e = ekf.update(x, np.diag([1e-4, 1e-4, 0.1]), z, lm)
    unwrapped = x + e.K @ e.innovation
    assert unwrapped[2] > np.pi  # the update pushes the heading past pi ...
    assert -np.pi <= e.mean[2] < np.pi  # ... and the result is wrapped
    assert e.mean[2] == pytest.approx(unwrapped[2] - 2 * np.pi, abs=1e-12)


def test_input_checks():
    with pytest.raises(ValueError, match="not positive definite"):
        gaussian_update([0.0], [[1.0]], [1.0], [[1.0]], [[-2.0]])
    with pytest.raises(ValueError, match="cov must have shape"):
        kf_update([0.0, 0.0], np.eye(3), [1.0], [[1.0, 0.0]], [[1.0]])
    with pytest.raises(ValueError, match="H must have shape"):
        kf_update([0.0, 0.0], np.eye(2), [1.0], [[1.0, 0.0, 0.0]], [[1.0]])
    with pytest.raises(ValueError, match="B given"):
        kf_predict([0.0], [[1.0]], [[1.0]], [[1.0]], B=[[1.0]])
    ekf = ExtendedKalmanFilter(
        f=lambda x, u: x[:1], F_jac=lambda x, u: np.eye(2), h=h_rb, H_jac=H_rb, Q=np.eye(2), R=np.eye(2)
    )
    with pytest.raises(ValueError, match="f returned shape"):
        ekf.predict(np.zeros(2), np.eye(2))
    with pytest.raises(TypeError):
        ExtendedKalmanFilter(f=1, F_jac=F_vel, h=h_rb, H_jac=H_rb, Q=np.eye(3), R=np.eye(2))
