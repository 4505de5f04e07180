"""Motion models (Thrun et al. ch. 5): known answers, sample/density agreement, gradients.

Statistical tests use fixed seeds.  Densities are checked by quadrature in polar coordinates
around the old pose (``dx dy = rho drho dphi``): Gauss-Legendre in ``rho`` and the trapezoid rule
in the angles, which is spectrally accurate for smooth periodic or rapidly decaying integrands,
so normalization is checked to 1e-6.  Sample moments are compared with the quadrature moments of
``exp(log_prob)`` within 5 standard errors of the Monte Carlo mean.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import stats

from pfslam.geometry import angle_diff, between, compose
from pfslam.models.motion import (
    OdometryMotionModel,
    VelocityMotionModel,
    _sm_word,
    compose_increment,
    decompose,
    fast_standard_normal,
)
from pfslam.types import Odometry, VelocityCommand

# --------------------------------------------------------------------------------------------
# quadrature over pose space around the origin pose


def polar_grid(rho_lo, rho_hi, n_rho, n_phi, th_lo, th_hi, n_th):
    """Nodes ``(..., 3)`` (poses relative to the origin) and weights of a pose-space quadrature."""
    xg, wg = np.polynomial.legendre.leggauss(n_rho)
    rho = 0.5 * (rho_hi - rho_lo) * xg + 0.5 * (rho_hi + rho_lo)
    w_rho = 0.5 * (rho_hi - rho_lo) * wg
    phi = np.linspace(-np.pi, np.pi, n_phi, endpoint=False)
    if th_hi - th_lo >= 2 * np.pi:  # the density is periodic in theta: one period only
        th = np.linspace(-np.pi, np.pi, n_th, endpoint=False)
        w_th = np.full(n_th, 2 * np.pi / n_th)
    else:
        th = np.linspace(th_lo, th_hi, n_th)
        w_th = np.full(n_th, (th_hi - th_lo) / (n_th - 1))
        w_th[[0, -1]] *= 0.5
    r, p, t = np.meshgrid(rho, phi, th, indexing="ij")
    nodes = np.stack([r * np.cos(p), r * np.sin(p), t], axis=-1)
    weights = r * w_rho[:, None, None] * (2 * np.pi / n_phi) * w_th[None, None, :]
    return nodes, weights


def odometry_grid(model, u, n_rho=48):
    """Quadrature nodes covering +-8 sigma of the odometry density (relative to the old pose)."""
    d = model.decompose(u)
    s = np.sqrt(model.variances(u))
    s_th = math.hypot(s[0], s[2])
    mu_th = d[0] + d[2]
    return polar_grid(
        max(0.0, abs(d[1]) - 8 * s[1]),
        abs(d[1]) + 8 * s[1],
        n_rho,
        int(2 * np.pi / (min(s[0], s[2]) / 1.5)) + 1,  # direction: width ~ min(s_rot1, s_rot2)
        mu_th - 8 * s_th,
        mu_th + 8 * s_th,
        int(16 * s_th / (s[2] / 1.5)) + 2,  # heading given the direction: width s_rot2
    )


def velocity_grid(model, u, dt):
    """Quadrature nodes covering +-8 sigma of the velocity-model density."""
    v, w = u
    s = np.sqrt(model.variances(u))
    chord = abs(v * dt * np.sinc(w * dt / (2 * np.pi)))
    s_c = s[0] * dt + abs(v) * s[1] * dt * dt
    s_th = math.hypot(s[1] * dt, s[2] * dt)
    return polar_grid(
        max(0.0, chord - 8 * s_c),
        chord + 8 * s_c,
        64,
        int(2 * np.pi / (min(s[1], s[2]) * dt / 3.0)) + 1,  # chord direction w dt / 2 + ...
        w * dt - 8 * s_th,
        w * dt + 8 * s_th,
        int(16 * s_th / (s[2] * dt / 1.5)) + 2,  # heading given the chord direction: s_gamma dt
    )


ODO = OdometryMotionModel((0.05, 0.02, 0.03, 0.02), min_var=1e-2)
ODO_CONTROLS = {
    "forward": np.array([2.0, 0.3, 0.4]),
    "backward": np.array([-1.5, 0.2, -0.3]),
    "pure_rotation": np.array([0.0, 0.0, 0.8]),
    "standstill": np.array([0.0, 0.0, 0.0]),
    "sideways": np.array([0.1, 1.0, 0.5]),
}


# --------------------------------------------------------------------------------------------
# decomposition


def test_decompose_known_answers():
    z = np.zeros(3)
    assert np.allclose(decompose(z, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])
    assert np.allclose(decompose(z, [1.0, 1.0, np.pi / 2]), [np.pi / 4, np.sqrt(2), np.pi / 4])
    # backward: rot1 relative to the reversed heading, negative translation
    assert np.allclose(decompose(z, [-1.0, 0.0, 0.0]), [0.0, -1.0, 0.0])
    assert np.allclose(decompose(z, [-1.0, -1.0, 0.0]), [np.pi / 4, -np.sqrt(2), -np.pi / 4])
    # pure rotation and a translation below trans_eps: rot1 = 0, whole rotation in rot2
    assert np.allclose(decompose(z, [0.0, 0.0, 1.0]), [0.0, 0.0, 1.0])
    assert np.allclose(decompose(z, [1e-4, 2e-4, 0.5]), [0.0, 1e-4, 0.5])
    assert np.allclose(decompose(z, [-1e-4, 2e-4, 0.5]), [0.0, -1e-4, 0.5])
    # the same relative motion seen from a rotated, shifted start pose
    prev = np.array([3.0, -2.0, 2.5])
    cur = compose(prev, [1.0, 1.0, np.pi / 2])
    assert np.allclose(decompose(prev, cur), [np.pi / 4, np.sqrt(2), np.pi / 4])
    # broadcasting
    out = decompose(np.zeros((4, 3)), np.array([[1.0, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 1, 0]]))
    assert out.shape == (4, 3)
    assert np.allclose(out[3], [np.pi / 2, 1.0, -np.pi / 2])


coord = st.floats(-5, 5, allow_nan=False)
ang = st.floats(-np.pi, np.pi, allow_nan=False)
tiny = st.floats(-2e-3, 2e-3, allow_nan=False)
pose_st = st.tuples(coord, coord, ang).map(np.array)
increment_st = st.one_of(
    st.tuples(coord, coord, ang),  # general
    st.tuples(st.floats(-3, -0.01), st.floats(-0.5, 0.5), ang),  # backward
    st.tuples(st.just(0.0), st.just(0.0), ang),  # exact pure rotation
    st.tuples(tiny, tiny, ang),  # rotation with round-off translation
).map(np.array)


@settings(max_examples=200, deadline=None)
@given(pose_st, increment_st)
@example(np.array([0.0, 0.0, 0.015625]), np.array([0.0, 0.001, 0.0]))  # |inc| = trans_eps after round-off
def test_decompose_compose_roundtrip(prev, inc):
    cur = compose(prev, inc)
    d = decompose(prev, cur)
    assert -np.pi / 2 <= d[0] <= np.pi / 2
    back = compose_increment(prev, d)
    # exact, except that a lateral offset below trans_eps is dropped; decompose sees the translation
    # after compose and between, a few ulps from |inc| (0.001 can arrive as 0.0009999999999999998)
    tol = 1e-9 if np.hypot(inc[0], inc[1]) >= 1e-3 * (1 + 1e-9) else 1e-3
    assert np.hypot(*(back[:2] - cur[:2])) <= tol
    assert abs(angle_diff(back[2], cur[2])) < 1e-9


def test_control_forms_agree():
    prev = np.array([1.0, 2.0, 0.3])
    cur = np.array([1.5, 2.7, 0.9])
    m = OdometryMotionModel((0.1, 0.01, 0.02, 0.03))
    ref = m.decompose((prev, cur))
    assert np.allclose(m.decompose(np.stack([prev, cur])), ref)
    assert np.allclose(m.decompose(between(prev, cur)), ref)
    assert np.allclose(m.decompose([Odometry(0.0, prev), Odometry(1.0, cur)]), ref)
    with pytest.raises(ValueError, match="u"):
        m.decompose(np.zeros(4))
    with pytest.raises(ValueError, match="u\\[1\\]"):
        m.decompose((prev, np.zeros(2)))


def test_validation():
    with pytest.raises(ValueError, match="4 entries"):
        OdometryMotionModel((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match=">= 0"):
        OdometryMotionModel((0.1, -0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="min_var"):
        OdometryMotionModel((0.1, 0.1, 0.1, 0.1), min_var=0.0)
    with pytest.raises(ValueError, match="6 entries"):
        VelocityMotionModel((0.1,) * 4)
    m = OdometryMotionModel((0.1, 0.1, 0.1, 0.1))
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="poses"):
        m.sample(np.zeros(3), np.zeros(3), rng)
    with pytest.raises(ValueError, match="noise"):
        m.apply_noise(np.zeros((5, 3)), np.zeros(3), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="new"):
        m.log_prob(np.zeros((5, 2)), np.zeros((5, 3)), np.zeros(3))
    vm = VelocityMotionModel((0.1,) * 6)
    with pytest.raises(ValueError, match="dt"):
        vm.sample(np.zeros((2, 3)), (1.0, 0.0), 0.0, rng)
    with pytest.raises(ValueError, match="velocity pair"):
        vm.sample(np.zeros((2, 3)), (1.0, 0.0, 3.0), 1.0, rng)


# --------------------------------------------------------------------------------------------
# odometry: variances, sampling, density


def test_variances_known_answer_and_backward_motion():
    m = OdometryMotionModel((0.1, 0.2, 0.3, 0.4), min_var=1e-6)
    # forward 2 m then turn 0.5: rot1 = 0, trans = 2, rot2 = 0.5
    assert np.allclose(
        m.variances(np.array([2.0, 0.0, 0.5])),
        [0.2 * 4 + 1e-6, 0.3 * 4 + 0.4 * 0.25 + 1e-6, 0.1 * 0.25 + 0.2 * 4 + 1e-6],
    )
    # driving backwards gets the same small rotation noise as driving forwards
    assert np.allclose(m.variances(np.array([-2.0, 0.0, 0.5])), m.variances(np.array([2.0, 0.0, 0.5])))
    # pure rotation: no rot1 noise but the floor
    assert np.allclose(m.variances(np.array([0.0, 0.0, 1.0])), [1e-6, 0.4 + 1e-6, 0.1 + 1e-6])


def test_apply_noise_zero_noise_is_the_increment_and_sample_is_reproducible():
    m = OdometryMotionModel((0.1, 0.01, 0.02, 0.03))
    poses = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 3.0], [5.0, 5.0, -3.1]])
    u = (np.array([0.2, 0.1, 0.3]), np.array([1.0, 0.6, 0.1]))
    out = m.apply_noise(poses, u, np.zeros((3, 3)))
    assert np.allclose(out, compose(poses, between(*u)))
    assert np.all((out[:, 2] >= -np.pi) & (out[:, 2] < np.pi))
    a = m.sample(poses, u, np.random.default_rng(7))
    b = m.sample(poses, u, np.random.default_rng(7))
    assert np.array_equal(a, b)


def nearest_decomposition(d_hat, d):
    """Of the two decompositions of each motion, (r1, t, r2) and (r1 + pi, -t, r2 - pi), the one
    nearest to ``d`` (the sampled noise may carry rot1 across +-pi/2)."""
    flip = np.abs(angle_diff(d_hat[:, 0], d[0])) > np.pi / 2
    out = d_hat.copy()
    out[flip, 0] = d_hat[flip, 0] + np.pi
    out[flip, 1] = -d_hat[flip, 1]
    out[flip, 2] = d_hat[flip, 2] - np.pi
    return out


def test_sampling_kernels_match_numpy():
    """The compiled kernels (own sin/cos) agree with a NumPy evaluation of the same formulas."""
    rng = np.random.default_rng(2)
    n = 2000
    poses = np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    noise = rng.standard_normal((3, n))
    m = OdometryMotionModel((0.5, 0.3, 0.4, 0.5))  # large noise: headings far outside [-pi, pi)
    u = np.array([0.7, -0.2, 2.5])
    d, s = m.decompose(u), np.sqrt(m.variances(u))
    ref = compose_increment(poses, d[None, :] + s[None, :] * noise.T)
    got = m.apply_noise(poses, u, noise)
    assert np.allclose(got[:, :2], ref[:, :2], rtol=0, atol=1e-12)
    assert np.all(np.abs(angle_diff(got[:, 2], ref[:, 2])) < 1e-12)
    vm = VelocityMotionModel((0.5, 0.3, 0.4, 0.5, 0.2, 0.2))
    got = vm.sample(poses, (1.0, 2.0), 0.7, np.random.default_rng(3))
    z = fast_standard_normal(np.random.default_rng(3), (3, n))
    sv = np.sqrt(vm.variances((1.0, 2.0)))
    v, w, g = 1.0 + sv[0] * z[0], 2.0 + sv[1] * z[1], sv[2] * z[2]
    t = poses[:, 2]
    ref = np.column_stack(  # Eq. (5.9) with the book's -v/w sin(theta) + v/w sin(theta + w dt)
        [
            poses[:, 0] - v / w * np.sin(t) + v / w * np.sin(t + w * 0.7),
            poses[:, 1] + v / w * np.cos(t) - v / w * np.cos(t + w * 0.7),
            t + w * 0.7 + g * 0.7,
        ]
    )
    assert np.allclose(got[:, :2], ref[:, :2], rtol=0, atol=1e-9)
    assert np.all(np.abs(angle_diff(got[:, 2], ref[:, 2])) < 1e-12)


@pytest.mark.parametrize("name", ["forward", "backward", "sideways"])
def test_odometry_sampled_noise_is_gaussian(name):
    """Decompose the sampled motions back: each of rot1, trans, rot2 ~ N(measured, var) (KS)."""
    u = ODO_CONTROLS[name]
    m = OdometryMotionModel((0.01, 0.005, 0.01, 0.005), min_var=1e-6)
    old = np.array([1.0, -1.0, 0.7])
    new = m.sample(np.tile(old, (20000, 1)), u, np.random.default_rng(1))
    d, var = m.decompose(u), m.variances(u)
    d_hat = nearest_decomposition(decompose(old, new, trans_eps=0.0), d)
    for k in range(3):
        res = d_hat[:, k] - d[k]
        if k != 1:
            res = angle_diff(d_hat[:, k], d[k])
        p = stats.kstest(res / np.sqrt(var[k]), "norm").pvalue
        assert p > 1e-3, (name, k, p)


@pytest.mark.parametrize("name", list(ODO_CONTROLS))
def test_odometry_log_prob_integrates_to_one(name):
    u = ODO_CONTROLS[name]
    nodes, weights = odometry_grid(ODO, u)
    integral = np.sum(np.exp(ODO.log_prob(nodes, np.zeros(3), u)) * weights)
    assert abs(integral - 1.0) < 1e-6


@pytest.mark.parametrize("name", ["forward", "backward", "pure_rotation", "sideways"])
def test_odometry_samples_match_density(name):
    """Moments of the samples equal the moments of exp(log_prob) (quadrature), within 5 s.e."""
    u = ODO_CONTROLS[name]
    old = np.array([0.5, -0.3, 2.0])
    nodes, weights = odometry_grid(ODO, u)
    dens = np.exp(ODO.log_prob(nodes, np.zeros(3), u)) * weights
    new = ODO.sample(np.tile(old, (40000, 1)), u, np.random.default_rng(3))
    rel = between(old, new)
    feats = [
        lambda p: p[..., 0],
        lambda p: p[..., 1],
        lambda p: np.cos(p[..., 2]),
        lambda p: np.sin(p[..., 2]),
        lambda p: p[..., 0] ** 2,
        lambda p: p[..., 0] * p[..., 1],
        lambda p: p[..., 1] ** 2,
    ]
    for f in feats:
        expect = np.sum(f(nodes) * dens)
        vals = f(rel)
        se = vals.std() / np.sqrt(len(vals))
        assert abs(vals.mean() - expect) < 5 * se + 1e-9, (name, vals.mean(), expect, se)


@settings(max_examples=10, deadline=None)
@given(pose_st, increment_st)
def test_odometry_property_mean_and_normalization(old, inc):
    """For any control (incl. backward and pure rotation): samples centre on the increment and
    log_prob integrates to one."""
    m = OdometryMotionModel((0.02, 0.01, 0.02, 0.01), min_var=1e-2)
    odo_prev = np.array([0.3, 0.1, 0.2])
    u = (odo_prev, compose(odo_prev, inc))
    d = m.decompose(u)
    new = m.sample(np.tile(old, (4000, 1)), u, np.random.default_rng(0))
    rel = between(old, new)
    d_hat = decompose(np.zeros(3), rel, trans_eps=0.0)
    var = m.variances(u)
    # mean rotation and translation of the samples match the measured increment (5 s.e.; the
    # circular mean of N(mu, s2) has s.e. ~ sqrt(s2 / n) * exp(s2 / 2))
    s2 = var[0] + var[2]
    mean_rot = np.arctan2(np.sin(rel[:, 2]).mean(), np.cos(rel[:, 2]).mean())
    assert abs(angle_diff(mean_rot, d[0] + d[2])) < 5 * np.sqrt(s2 / 4000) * np.exp(s2 / 2)
    if abs(d[1]) > 8 * np.sqrt(var[1]):
        assert abs(d_hat[:, 1].mean() - d[1]) < 5 * np.sqrt(var[1] / 4000)
    nodes, weights = odometry_grid(m, u)
    integral = np.sum(np.exp(m.log_prob(nodes, np.zeros(3), u)) * weights)
    assert abs(integral - 1.0) < 1e-5


def test_odometry_log_prob_finite_and_broadcasts():
    m = OdometryMotionModel((0.1, 0.01, 0.02, 0.03))  # default min_var 1e-8
    old = np.array([1.0, 2.0, 0.5])
    for inc in ([0.0, 0.0, 0.7], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]):
        u = np.array(inc)
        lp = m.log_prob(np.stack([old, compose(old, u), compose(old, [0.3, -0.2, 1.0])]), old, u)
        assert np.all(np.isfinite(lp))
    news = m.sample(np.tile(old, (5, 1)), np.array([1.0, 0.0, 0.1]), np.random.default_rng(0))
    olds = np.tile(old, (4, 1)) + np.linspace(0, 0.1, 4)[:, None]
    pair = m.log_prob(news[:, None, :], olds[None, :, :], np.array([1.0, 0.0, 0.1]))
    assert pair.shape == (5, 4)
    assert np.allclose(pair[:, 2], m.log_prob(news, olds[2], np.array([1.0, 0.0, 0.1])))


def test_odometry_log_prob_known_value():
    """Forward 2 m, no rotation; the hypothesis is 2.1 m straight ahead, rotated 0.05."""
    m = OdometryMotionModel((0.1, 0.01, 0.02, 0.03), min_var=1e-8)
    v = m.variances(np.array([2.0, 0.0, 0.0]))  # (0.04, 0.08, 0.04) + 1e-8
    lp = m.log_prob(np.array([2.1, 0.0, 0.05]), np.zeros(3), np.array([2.0, 0.0, 0.0]))
    ref = (
        stats.norm.logpdf(0.0, scale=np.sqrt(v[0]))
        + stats.norm.logpdf(0.1, scale=np.sqrt(v[1]))
        + stats.norm.logpdf(0.05, scale=np.sqrt(v[2]))
        - np.log(2.1)
    )
    # the backward preimage (rot1 = pi) adds exp(-pi^2 / 0.08) relative: negligible
    assert lp == pytest.approx(ref, abs=1e-12)


@pytest.mark.parametrize("name", ["forward", "backward", "pure_rotation", "sideways"])
def test_grad_log_prob_alpha_matches_finite_differences(name):
    u = ODO_CONTROLS[name]
    m = OdometryMotionModel((0.05, 0.02, 0.03, 0.02), min_var=1e-4)
    old = np.array([0.2, 0.1, -0.4])
    rng = np.random.default_rng(5)
    new = m.sample(np.tile(old, (50, 1)), u, rng)
    new[:5] = compose(old, [0.0, 0.0, 0.3])  # includes the backward-preimage mixture regime
    g = m.grad_log_prob_alpha(new, old, u)
    assert g.shape == (50, 4)
    h = 1e-6
    for j in range(4):
        a_hi = list(m.alpha)
        a_lo = list(m.alpha)
        a_hi[j] += h
        a_lo[j] -= h
        fd = (
            dataclasses.replace(m, alpha=tuple(a_hi)).log_prob(new, old, u)
            - dataclasses.replace(m, alpha=tuple(a_lo)).log_prob(new, old, u)
        ) / (2 * h)
        assert np.allclose(g[:, j], fd, rtol=1e-5, atol=1e-4 * (1 + np.abs(fd).max())), (j, g[:, j], fd)


@pytest.mark.parametrize("name", list(ODO_CONTROLS))
def test_odometry_log_prob_pairs_equals_broadcast(name):
    """The numba all-pairs pass gives the broadcast log_prob / grad_log_prob_alpha values."""
    u = ODO_CONTROLS[name]
    m = OdometryMotionModel((0.05, 0.02, 0.03, 0.02), min_var=1e-4)
    rng = np.random.default_rng(11)
    old = rng.normal(size=(37, 3)) * np.array([0.3, 0.3, 2.0])
    new = m.sample(old[rng.integers(37, size=23)], u, rng)
    new[:3] = old[:3]  # zero displacement: the Jacobian floor
    lp, g = m.log_prob_pairs(new, old, u, grad=True)
    ref = m.log_prob(new[:, None], old[None, :], u)
    gref = m.grad_log_prob_alpha(new[:, None], old[None, :], u)
    assert lp.shape == (23, 37) and g.shape == (23, 37, 4)
    np.testing.assert_allclose(lp, ref, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(g, gref, rtol=1e-9, atol=1e-9 * np.abs(gref).max())
    np.testing.assert_array_equal(m.log_prob_pairs(new, old, u), lp)
    with pytest.raises(ValueError, match="log_prob_pairs"):
        m.log_prob_pairs(new[:, None], old, u)


@pytest.mark.parametrize("name", list(ODO_CONTROLS))
def test_odometry_score_sums_pairs_equals_dense_sums(name):
    """The fused pass equals the log-sum-exp and the omega-weighted sums of the dense pairs."""
    u = ODO_CONTROLS[name]
    m = OdometryMotionModel((0.05, 0.02, 0.03, 0.02), min_var=1e-4)
    rng = np.random.default_rng(12)
    old = rng.normal(size=(31, 3)) * np.array([0.3, 0.3, 2.0])
    new = m.sample(old[rng.integers(31, size=19)], u, rng)
    logw = rng.normal(size=31) - 5.0  # unnormalized: log_pred carries the offset
    beta = rng.normal(size=(31, 6))
    jac = rng.normal(size=(4, 6))
    lp, g = m.log_prob_pairs(new, old, u, grad=True)
    a = lp + logw[None, :]
    ref_pred = np.logaddexp.reduce(a, axis=1)
    om = np.exp(a - ref_pred[:, None])
    ref_ubar = np.einsum("ij,ijp->ip", om, g @ jac + beta[None])
    log_pred, ubar = m.score_sums_pairs(new, old, u, logw, beta, jac)
    np.testing.assert_allclose(log_pred, ref_pred, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(ubar, ref_ubar, rtol=1e-9, atol=1e-10 * np.abs(ref_ubar).max())
    with pytest.raises(ValueError, match="score_sums_pairs"):
        m.score_sums_pairs(new, old, u, logw[:-1], beta, jac)


# --------------------------------------------------------------------------------------------
# velocity model

VEL = VelocityMotionModel((0.05, 0.02, 0.03, 0.05, 0.02, 0.02), min_var=1e-3)
VEL_CONTROLS = {
    "arc": ((1.0, 0.5), 1.0),
    "backward_arc": ((-1.0, 0.5), 1.0),
    "straight": ((1.0, 0.0), 1.0),
    "turn_in_place": ((0.0, 1.0), 1.0),
    "fast_turn": ((2.0, -1.0), 0.5),
}


def test_velocity_predict_mean_known_answers():
    m = VelocityMotionModel((0.0,) * 6)
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, np.pi / 2]])
    # straight line
    assert np.allclose(m.predict_mean(p, (1.0, 0.0), 2.0), [[2.0, 0.0, 0.0], [1.0, 4.0, np.pi / 2]])
    # quarter circle of radius 1 to the left
    q = m.predict_mean(p[:1], (np.pi / 2, np.pi / 2), 1.0)
    assert np.allclose(q, [[1.0, 1.0, np.pi / 2]])
    # backwards on the same circle
    q = m.predict_mean(p[:1], (-np.pi / 2, -np.pi / 2), 1.0)
    assert np.allclose(q, [[-1.0, 1.0, -np.pi / 2]])
    # continuity as w -> 0
    a = m.predict_mean(p, (1.0, 1e-9), 2.0)
    assert np.allclose(a, m.predict_mean(p, (1.0, 0.0), 2.0), atol=1e-8)
    # VelocityCommand accepted; zero noise sampling equals the mean
    r = m.sample(p, VelocityCommand(0.0, 0.7, 0.3), 1.5, np.random.default_rng(0))
    assert np.allclose(r, m.predict_mean(p, (0.7, 0.3), 1.5), atol=1e-3)


@pytest.mark.parametrize("name", list(VEL_CONTROLS))
def test_velocity_log_prob_integrates_to_one(name):
    u, dt = VEL_CONTROLS[name]
    nodes, weights = velocity_grid(VEL, u, dt)
    integral = np.sum(np.exp(VEL.log_prob(nodes, np.zeros(3), u, dt)) * weights)
    assert abs(integral - 1.0) < 1e-6


def test_velocity_log_prob_integrates_to_one_half_circle_per_step():
    """w dt near pi with large noise: several arcs reach the same pose; all are counted."""
    u, dt = (1.0, 3.0), 1.0
    nodes, weights = velocity_grid(VEL, u, dt)
    integral = np.sum(np.exp(VEL.log_prob(nodes, np.zeros(3), u, dt)) * weights)
    assert abs(integral - 1.0) < 1e-4  # arcs 2 turns away (k0 +- 2) are dropped


@pytest.mark.parametrize("name", ["arc", "backward_arc", "straight", "turn_in_place"])
def test_velocity_samples_match_density(name):
    u, dt = VEL_CONTROLS[name]
    old = np.array([-1.0, 0.4, -2.5])
    nodes, weights = velocity_grid(VEL, u, dt)
    dens = np.exp(VEL.log_prob(nodes, np.zeros(3), u, dt)) * weights
    rel = between(old, VEL.sample(np.tile(old, (40000, 1)), u, dt, np.random.default_rng(4)))
    for f in (
        lambda p: p[..., 0],
        lambda p: p[..., 1],
        lambda p: np.cos(p[..., 2]),
        lambda p: np.sin(p[..., 2]),
        lambda p: p[..., 0] * p[..., 1],
    ):
        expect = np.sum(f(nodes) * dens)
        vals = f(rel)
        se = vals.std() / np.sqrt(len(vals))
        assert abs(vals.mean() - expect) < 5 * se + 1e-9, (name, vals.mean(), expect, se)


def book_velocity_inverse(old, new, dt):
    """Table 5.1 literally: circle centre, radius, swept angle (forward arcs, w != 0).

    The book writes ``v_hat = w_hat r*``, which has the sign of ``w_hat``; for forward arcs
    (the only ones this construction is used for here) the speed is ``|w_hat| r*``.
    """
    x, y, t = old
    xp, yp, tp = new
    mu = 0.5 * ((x - xp) * np.cos(t) + (y - yp) * np.sin(t)) / ((y - yp) * np.cos(t) - (x - xp) * np.sin(t))
    xs = 0.5 * (x + xp) + mu * (y - yp)
    ys = 0.5 * (y + yp) + mu * (xp - x)
    rs = np.hypot(x - xs, y - ys)
    dth = angle_diff(np.arctan2(yp - ys, xp - xs), np.arctan2(y - ys, x - xs))
    w_hat = dth / dt
    v_hat = abs(w_hat) * rs
    g_hat = angle_diff(tp, t) / dt - w_hat
    return v_hat, w_hat, g_hat


def test_velocity_log_prob_equals_book_construction_over_jacobian():
    """For forward arcs, log_prob = log(p1 p2 p3) of Table 5.1 - log|J|, J by finite differences."""
    m = VelocityMotionModel((0.01, 0.005, 0.01, 0.01, 0.005, 0.005), min_var=1e-6)
    rng = np.random.default_rng(11)
    for _ in range(20):
        v, w, dt = rng.uniform(0.3, 2.0), rng.uniform(-1.5, 1.5), rng.uniform(0.2, 1.0)
        old = np.array([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)])
        new = m.sample(old[None], (v, w), dt, rng)[0]
        vh, wh, gh = book_velocity_inverse(old, new, dt)
        var = m.variances((v, w))
        book = (
            stats.norm.logpdf(v - vh, scale=np.sqrt(var[0]))
            + stats.norm.logpdf(w - wh, scale=np.sqrt(var[1]))
            + stats.norm.logpdf(gh, scale=np.sqrt(var[2]))
        )

        def fwd(q, old=old, dt=dt):
            p = VelocityMotionModel((0.0,) * 6).predict_mean(old[None], (q[0], q[1]), dt)[0]
            return np.array([p[0], p[1], p[2] + q[2] * dt])

        q0 = np.array([vh, wh, gh])
        jac = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6
            a, b = fwd(q0 + e), fwd(q0 - e)
            diff = b - a
            diff[2] = angle_diff(b[2], a[2])
            jac[:, k] = -diff / 2e-6
        ref = book - np.log(abs(np.linalg.det(jac)))
        assert m.log_prob(new, old, (v, w), dt) == pytest.approx(ref, abs=1e-5)


def test_velocity_log_prob_continuous_through_straight_motion():
    m = VelocityMotionModel((0.05, 0.02, 0.03, 0.05, 0.02, 0.02))
    old = np.array([0.0, 0.0, 0.3])
    new = np.array([[1.0 * np.cos(0.3), 1.0 * np.sin(0.3), 0.3], [0.9, 0.4, 0.25]])
    ref = m.log_prob(new, old, (1.0, 0.0), 1.0)
    assert np.all(np.isfinite(ref))
    for w in (1e-10, -1e-10, 1e-7):
        assert np.allclose(m.log_prob(new, old, (1.0, w), 1.0), ref, atol=1e-4)
    # a standstill command: finite everywhere, including at the old pose itself
    lp = m.log_prob(np.stack([old, new[1]]), old, (0.0, 0.0), 1.0)
    assert np.all(np.isfinite(lp))


@settings(max_examples=8, deadline=None)
@given(
    st.one_of(st.floats(-2, 2), st.just(0.0)),
    st.one_of(st.floats(-2, 2), st.just(0.0), st.floats(-1e-9, 1e-9)),
    st.floats(0.2, 1.5),
)
def test_velocity_property_mean_heading_and_normalization(v, w, dt):
    """For any command (incl. backward, straight, turning in place): log_prob integrates to one and
    the mean final heading of the samples is w dt."""
    m = VelocityMotionModel((0.05, 0.02, 0.03, 0.05, 0.02, 0.02), min_var=2e-2)
    nodes, weights = velocity_grid(m, (v, w), dt)
    integral = np.sum(np.exp(m.log_prob(nodes, np.zeros(3), (v, w), dt)) * weights)
    assert abs(integral - 1.0) < 1e-5
    rel = m.sample(np.zeros((4000, 3)), (v, w), dt, np.random.default_rng(0))
    var = m.variances((v, w))
    s2 = (var[1] + var[2]) * dt * dt
    mean_rot = np.arctan2(np.sin(rel[:, 2]).mean(), np.cos(rel[:, 2]).mean())
    assert abs(angle_diff(mean_rot, w * dt)) < 5 * np.sqrt(s2 / 4000) * np.exp(s2 / 2)


# --------------------------------------------------------------------------------------------
# the normals of OdometryMotionModel.sample


def test_fast_standard_normal_is_standard_normal():
    """10^6 draws (fixed seed): KS and chi-square (100 equiprobable bins) p-values above 1e-3; mean,
    variance, third and fourth moments, the frequency beyond the ziggurat's base strip (|z| > r, the
    tail algorithm) and beyond 4.5, and the lag-1 correlation within 5 standard errors of their
    values under N(0, 1) (for a correct generator each check fails with probability < 1e-6)."""
    n = 1_000_000
    z = fast_standard_normal(np.random.default_rng(20), (n,))
    assert stats.kstest(z, "norm").pvalue > 1e-3
    counts, _ = np.histogram(z, stats.norm.ppf(np.linspace(0, 1, 101)))
    assert stats.chisquare(counts).pvalue > 1e-3
    assert abs(z.mean()) < 5 * np.sqrt(1 / n)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / n)
    assert abs(np.mean(z**3)) < 5 * np.sqrt(15 / n)
    assert abs(np.mean(z**4) - 3) < 5 * np.sqrt(96 / n)
    for c in (3.6541528853610088, 4.5):
        p = 2 * stats.norm.sf(c)
        assert abs(np.mean(np.abs(z) > c) - p) < 5 * np.sqrt(p / n), c
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 5 / np.sqrt(n)


def test_fast_standard_normal_is_reproducible_and_takes_one_draw():
    assert int(_sm_word(np.uint64(0), np.uint64(0))) == 0xE220A8397B1DCDAF  # SplitMix64's first word
    a = fast_standard_normal(np.random.default_rng(3), (4, 5000))
    assert a.shape == (4, 5000)
    assert np.array_equal(a, fast_standard_normal(np.random.default_rng(3), (4, 5000)))
    # value k depends on k only: a shorter draw is a prefix (also across the internal blocks)
    assert np.array_equal(fast_standard_normal(np.random.default_rng(3), (7001,)), a.ravel()[:7001])
    assert not np.array_equal(a, fast_standard_normal(np.random.default_rng(4), (4, 5000)))
    rng, ref = np.random.default_rng(9), np.random.default_rng(9)
    fast_standard_normal(rng, (100,))
    ref.integers(0, 2**64, dtype=np.uint64)
    assert rng.bit_generator.state == ref.bit_generator.state
    with pytest.raises(TypeError, match="Generator"):
        fast_standard_normal(np.random.RandomState(0), (3,))


def test_sample_is_apply_noise_of_the_documented_draw():
    m = OdometryMotionModel((0.1, 0.01, 0.02, 0.03))
    rng = np.random.default_rng(5)
    poses = np.column_stack([rng.uniform(-5, 5, (1234, 2)), rng.uniform(-np.pi, np.pi, 1234)])
    u = (np.array([0.2, 0.1, 0.3]), np.array([1.0, 0.6, 0.1]))
    a = m.sample(poses, u, np.random.default_rng(11))
    b = m.apply_noise(poses, u, fast_standard_normal(np.random.default_rng(11), (1234, 3)).T)
    assert np.array_equal(a, b)
    assert np.all((a[:, 2] >= -np.pi) & (a[:, 2] < np.pi))
