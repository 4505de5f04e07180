"""Scan matcher and improved-proposal Gaussian of grid SLAM (pfslam.slam.gridslam.scanmatch)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.geometry import compose
from pfslam.sim import cast_segments
from pfslam.slam.gridslam import (
    TileMaps,
    gaussian_from_samples,
    hermite_nodes,
    match_scan,
    motion_std,
    proposal_gaussian,
    scan_log_likelihood,
    scan_normals,
)

# a 10 m x 7 m room with a pillar, two boxes and a wall stub: walls as segments (x1, y1, x2, y2)
ROOM = np.array(
    [
        [0, 0, 10, 0], [10, 0, 10, 7], [10, 7, 0, 7], [0, 7, 0, 0],
        [3, 2, 3.6, 2], [3.6, 2, 3.6, 2.5], [3.6, 2.5, 3, 2.5], [3, 2.5, 3, 2],
        [7, 4.5, 7.8, 5.1], [7.8, 5.1, 7.4, 5.6], [7.4, 5.6, 6.6, 5.0], [6.6, 5.0, 7, 4.5],
        [5, 7, 5, 5.5], [1.2, 5.2, 1.5, 5.9],
    ],
    dtype=float,
)  # fmt: skip
ANGLES = np.linspace(-math.pi, math.pi, 360, endpoint=False)


def _scan(pose, rng=None, sigma=0.0):
    r = cast_segments(np.asarray(pose, float)[None], ANGLES, ROOM)[0]
    if rng is not None:
        r = r + rng.normal(0.0, sigma, r.shape)
    return r


def _points(r):
    pts = np.stack([r * np.cos(ANGLES), r * np.sin(ANGLES)], axis=1)
    return pts, scan_normals(pts)


@pytest.fixture(scope="module")
def room_map():
    """A map built from 12 noise-free scans at known poses."""
    m = TileMaps(1, 0.05, radius=4)
    rng = np.random.default_rng(0)
    for _ in range(12):
        pose = np.array([rng.uniform(2, 8), rng.uniform(1.5, 5.5), rng.uniform(-3, 3)])
        m.insert(pose[None], _scan(pose), ANGLES, np.ones(ANGLES.size, bool))
    return m


@pytest.mark.parametrize("use_normals", [True, False])
@pytest.mark.parametrize("offset", [(0.12, -0.08, 0.05), (-0.05, 0.15, -0.08), (0.0, 0.0, 0.12)])
def test_match_recovers_known_offset(room_map, use_normals, offset):
    """A scan taken at a known pose (1 cm range noise), matched from that pose shifted by up to 15 cm and
    7 deg, comes back within 1.5 cm and 0.3 deg (the map holds the walls to a fraction of a 5 cm cell).
    Point-to-point (no normals) converges linearly, so it gets more iterations."""
    rng = np.random.default_rng(1)
    true = np.array([4.6, 3.4, 0.7])
    pts, nrm = _points(_scan(true, rng, 0.01))
    start = true + np.array(offset)
    x, ll, n_in, iters = match_scan(
        room_map, 0, start, pts, nrm if use_normals else None, search_angle=0.2, min_inliers=200,
        iterations=5 if use_normals else 10,
    )  # fmt: skip
    assert math.hypot(x[0] - true[0], x[1] - true[1]) < 0.015
    assert abs(math.degrees(x[2] - true[2])) < 0.3
    assert n_in > 300 and iters >= 1


def test_likelihood_peaks_at_truth(room_map):
    """The scan log-likelihood over a grid of offsets is largest at the true pose."""
    true = np.array([5.5, 2.5, -1.0])
    pts, nrm = _points(_scan(true))
    d = np.array([-0.04, -0.02, 0.0, 0.02, 0.04])
    X, Y, A = np.meshgrid(d, d, d / 4, indexing="ij")
    poses = true + np.stack([X.ravel(), Y.ravel(), A.ravel()], axis=1)
    ll = scan_log_likelihood(room_map, 0, poses, pts, nrm, sigma=0.05)
    k = int(np.argmax(ll))
    np.testing.assert_allclose(poses[k], true, atol=1e-12)


def test_hermite_nodes_moments():
    for rule, K in (("cubature", 6), ("hermite", 27)):
        u, lw = hermite_nodes(rule)
        w = np.exp(lw)
        assert u.shape == (K, 3)
        assert abs(w.sum() - 1) < 1e-12
        np.testing.assert_allclose(w @ u, 0, atol=1e-12)
        np.testing.assert_allclose((u * w[:, None]).T @ u, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(w @ u**4, 3.0, atol=1e-12)
    with pytest.raises(ValueError):
        hermite_nodes("simpson")


def _log_gauss(x, m, C):
    d = x - m
    Ci = np.linalg.inv(C)
    return -0.5 * np.einsum("ki,ij,kj->k", d, Ci, d) - 0.5 * np.log(np.linalg.det(2 * np.pi * C))


def test_proposal_gaussian_is_exact_for_gaussian_likelihood_times_prior():
    """Toy likelihood p(z | x) = N(x; a, A) (times a constant) and motion prior N(x; b, B): the target's
    normaliser, mean and covariance are known in closed form (product of Gaussians).  Placed at the
    analytic mode and covariance, both rules recover them to round-off."""
    a = np.array([1.0, 2.0, 0.3])
    A = np.array([[0.02, 0.005, 0.001], [0.005, 0.01, 0.0], [0.001, 0.0, 0.004]])
    b = np.array([1.1, 1.95, 0.28])
    B = np.diag([0.05, 0.04, 0.01])
    log_c = -3.7

    def log_f(x):
        return log_c + _log_gauss(x, a, A) + _log_gauss(x, b, B)

    Ai, Bi = np.linalg.inv(A), np.linalg.inv(B)
    C = np.linalg.inv(Ai + Bi)
    mu = C @ (Ai @ a + Bi @ b)
    log_eta = log_c + _log_gauss(a[None], b, A + B)[0]  # int N(x; a, A) N(x; b, B) dx
    for rule in ("cubature", "hermite"):
        m, S, le, pts = proposal_gaussian(log_f, mu, C, rule=rule)
        np.testing.assert_allclose(m, mu, atol=1e-12)
        np.testing.assert_allclose(S, C, rtol=1e-9, atol=1e-15)
        assert abs(le - log_eta) < 1e-9
        assert pts.shape == (6 if rule == "cubature" else 27, 3)


def test_proposal_gaussian_corrects_a_rough_laplace_guess():
    """With the Laplace guess off by half a standard deviation and its variances 1.5x too large, the
    27-node rule still gives the mean within 0.05 sd, the variances within 10 % and log eta within 0.02."""
    mu = np.array([0.3, -0.2, 0.05])
    C = np.diag([0.01**2, 0.02**2, 0.004**2])

    def log_f(x):
        return _log_gauss(x, mu, C)

    sd = np.sqrt(np.diag(C))
    m, S, le, _ = proposal_gaussian(log_f, mu + 0.5 * sd, 1.5 * C, rule="hermite")
    assert np.all(np.abs(m - mu) < 0.05 * sd)
    np.testing.assert_allclose(np.diag(S), np.diag(C), rtol=0.1)
    assert abs(le) < 0.02


def test_proposal_gaussian_rejects_bad_input():
    with pytest.raises(ValueError):
        proposal_gaussian(lambda x: np.zeros(len(x)), np.zeros(3), -np.eye(3))
    with pytest.raises(ValueError):
        proposal_gaussian(lambda x: np.zeros(len(x)), np.zeros(2), np.eye(3))


def test_gaussian_from_samples_weighted_moments():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(50, 3)) * [0.1, 0.2, 0.05]
    lw = rng.normal(size=50)
    m, C, lse = gaussian_from_samples(pts, lw)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    rel = pts.copy()
    rel[:, 2] -= pts[0, 2]
    mean = w @ rel
    np.testing.assert_allclose(m[:2], mean[:2], atol=1e-12)
    assert abs(m[2] - (mean[2] + pts[0, 2])) < 1e-12
    np.testing.assert_allclose(C, ((rel - mean) * w[:, None]).T @ (rel - mean), atol=1e-12)
    assert abs(lse - np.log(np.exp(lw).sum())) < 1e-12


def test_scan_normals_on_a_wall_and_a_corner():
    x = np.linspace(0, 2, 41)
    wall = np.stack([x, np.full_like(x, 1.0)], axis=1)
    n = scan_normals(wall)
    np.testing.assert_allclose(np.abs(n[:, 1]), 1.0, atol=1e-9)
    corner = np.concatenate([np.stack([np.full(10, 2.0), np.linspace(0, 0.9, 10)], 1),
                             np.stack([np.linspace(2.0, 1.1, 10), np.full(10, 1.0)], 1)])  # fmt: skip
    nc = scan_normals(corner)
    assert np.all(nc[9:11] == 0.0)  # no line through the corner
    np.testing.assert_allclose(np.abs(nc[2, 0]), 1.0, atol=1e-9)
    far = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]) * 10
    assert np.all(scan_normals(far) == 0.0)  # points too far apart


def test_motion_std_is_gmappings():
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.6, -0.8, 0.1]])
    s = motion_std(d, 0.1, 0.2, 0.1, 0.2)
    np.testing.assert_allclose(s[0], [0.1, 0.03, 0.2])
    np.testing.assert_allclose(s[1], [0.05, 0.05, 0.1])
    np.testing.assert_allclose(s[2], [0.06 + 0.01 + 0.024, 0.08 + 0.01 + 0.018, 0.02 + 0.2])
    with pytest.raises(ValueError):
        motion_std(np.zeros(2), 0.1, 0.2, 0.1, 0.2)


def test_compose_frames_consistent():
    """The matcher's robot-frame points follow pfslam.geometry.compose (laser offset included)."""
    off = np.array([0.2, 0.05, 0.1])
    pose = np.array([1.0, 2.0, 0.4])
    p = compose(compose(pose, off), np.array([1.5, 0.0, 0.0]))
    c, s = math.cos(off[2]), math.sin(off[2])
    pr = np.array([off[0] + c * 1.5, off[1] + s * 1.5])
    cw, sw = math.cos(pose[2]), math.sin(pose[2])
    np.testing.assert_allclose(p[:2], [pose[0] + cw * pr[0] - sw * pr[1], pose[1] + sw * pr[0] + cw * pr[1]])


def _objective_args(m, pts, sigma=0.1, outlier=0.05):
    from pfslam.slam.gridslam.scanmatch import beam_tables

    ell, w = beam_tables(outlier)
    return (pts, np.zeros_like(pts), m.table, 0, m.tx0, m.ty0, m.bits, m.inv_res, m.resolution, m.cells,
            0.5 / sigma**2, ell, w, math.log(outlier))  # fmt: skip


def test_early_exit_keeps_every_decision_against_the_threshold(room_map):
    """The objective with a threshold ``stop`` (the lattice search's early exit) is the exact objective
    whenever that is above ``stop``, and below ``stop`` whenever the exact one is: for 400 random poses
    and thresholds around the exact values (some exits happen), with and without the motion prior."""
    from pfslam.slam.gridslam.scanmatch import _objective

    rng = np.random.default_rng(5)
    true = np.array([4.0, 3.0, 0.3])
    pts, _ = _points(_scan(true))
    args = _objective_args(room_map, pts)
    H0, g0, nocorr = np.zeros((0, 0)), np.zeros(0), np.zeros((0, 3))
    info = 1.0 / np.array([0.1, 0.1, 0.05]) ** 2
    exits = 0
    for k in range(400):
        x = true + rng.normal(0.0, [0.15, 0.15, 0.1])
        use_prior = bool(k % 2)
        gain = (1.0, 0.5)[k % 4 // 2]
        common = (gain, true, info, use_prior, False, H0, g0, nocorr, False)
        exact, _, _ = _objective(x, *args, *common, -np.inf)
        stop = exact + rng.normal(0.0, 20.0)
        got, _, _ = _objective(x, *args, *common, stop)
        assert (got > stop) == (exact > stop)
        if got != exact:
            exits += 1
            assert got < stop and exact < stop
    assert 20 < exits < 400


def test_wide_search_equals_an_unpruned_lattice(room_map):
    """``_search`` (lattice with early exits, then Levenberg-Marquardt from the 3 best) gives bit for bit
    the result of the same search written out with full evaluations."""
    from pfslam.slam.gridslam.scanmatch import _gn, _objective, _search, _wrap

    true = np.array([6.0, 4.0, -0.5])
    pts, _ = _points(_scan(true, np.random.default_rng(2), 0.01))
    args = _objective_args(room_map, pts)
    sig = np.array([0.1, 0.05])
    info = 1.0 / np.array([0.1, 0.1, 0.05]) ** 2
    x0 = true + np.array([0.07, -0.06, 0.09])
    H0, g0, nocorr = np.zeros((0, 0)), np.zeros(0), np.zeros((0, 3))
    got = _search(x0, pts, np.zeros_like(pts), *args[2:10], sig, *args[11:], 1.0, x0, info, True, 4, 6, 0.025,
                  1, 0.1, 3, nocorr)  # fmt: skip
    # the same lattice, every point evaluated in full, the 3 best kept (first come first served on ties)
    lat = []
    for k in range(-6, 7):
        for i in range(-1, 2):
            for j in range(-1, 2):
                xs = np.array([x0[0] + i * 0.1, x0[1] + j * 0.1, _wrap(x0[2] + k * 0.025)])
                o, _, _ = _objective(xs, *args[:10], 0.5 / sig[0] ** 2, *args[11:], 1.0, x0, info, True,
                                     False, H0, g0, nocorr, False, -np.inf)  # fmt: skip
                lat.append((o, len(lat), xs))
    best = sorted(lat, key=lambda e: (-e[0], e[1]))[:3]
    results = []
    for _o, _, xs in best:
        results.append(_gn(xs, pts, np.zeros_like(pts), *args[2:10], sig, *args[11:], 1.0, x0, info, True, 4,
                           0.5 * sig[0] + 0.1, 0.1, nocorr))  # fmt: skip
    want = max(results, key=lambda r: r[1])  # first of equal objectives, as _search
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1] == want[1] and got[2] == want[2] and got[3] == want[3]
    assert got[4] == len(lat) + sum(r[4] for r in results)


@pytest.mark.parametrize("min_inliers", [0, 10_000])
def test_match_correspondences_equal_a_fresh_search(room_map, min_inliers):
    """The correspondences ``_match`` hands back (``cout``) are those of the pose it returns: the
    objective, Hessian and gradient evaluated from them (another kernel width, with normals) equal bit
    for bit a fresh evaluation that searches the map -- also when the rotation search (forced by an
    unreachable ``min_inliers``) provides the result."""
    from pfslam.slam.gridslam.scanmatch import _match, _objective

    true = np.array([3.5, 4.2, 2.0])
    pts, nrm = _points(_scan(true, np.random.default_rng(4), 0.01))
    args = _objective_args(room_map, pts)
    sig = np.array([0.1, 0.05])
    info = 1.0 / np.array([0.1, 0.1, 0.05]) ** 2
    x0 = true + np.array([0.04, 0.05, -0.03])
    cout = np.full((pts.shape[0] + 1, 3), np.nan)
    x, _ll, n_in, _it = _match(x0, pts, np.zeros_like(pts), *args[2:10], sig, *args[11:], 1.0, x0, info, True,
                               4, min_inliers, 6, 0.025, cout)  # fmt: skip
    assert n_in > 200 and np.all(np.isfinite(cout[:-1]))
    res = []
    for corr in (cout[:-1], np.zeros((0, 3))):
        H, g = np.zeros((3, 3)), np.zeros(3)
        o = _objective(x, pts, nrm, *args[2:10], 0.5 / 0.075**2, *args[11:], 1.0, x0, info, True, True, H, g,
                       corr, True, -np.inf)  # fmt: skip
        res.append((o, H, g))
    assert res[0][0] == res[1][0]
    np.testing.assert_array_equal(res[0][1], res[1][1])
    np.testing.assert_array_equal(res[0][2], res[1][2])
