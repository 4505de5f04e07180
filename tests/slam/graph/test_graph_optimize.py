"""Tests of pfslam.slam.graph.optimize: Jacobians, analytic optima, exact recovery, robustness, data."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.datasets.g2o import PoseGraph, read_g2o
from pfslam.geometry import between, compose, inverse, transform_points
from pfslam.slam.graph import (
    edge_errors,
    graph_chi2,
    lago_initial_guess,
    linearize,
    optimize,
    robust_cost,
    robust_weight,
)


def _random_graph(rng, V=60, n_loops=40, M=0, K=0, noise=0.0):
    """A random walk with loop closures (and landmarks); measurements exact unless ``noise``."""
    steps = np.column_stack(
        [rng.uniform(0.5, 1.0, V - 1), rng.normal(0, 0.1, V - 1), rng.normal(0, 0.4, V - 1)]
    )
    P = np.zeros((V, 3))
    for k in range(1, V):
        P[k] = compose(P[k - 1], steps[k - 1])
    edges = [(k, k + 1) for k in range(V - 1)]
    while len(edges) < V - 1 + n_loops:
        i, j = sorted(rng.choice(V, 2, replace=False))
        if j - i > 2:
            edges.append((int(i), int(j)))
    edges = np.asarray(edges, np.int64)
    Z = between(P[edges[:, 0]], P[edges[:, 1]])
    if noise:
        Z = Z + rng.normal(0, noise, Z.shape)
    info = np.tile(np.diag([20.0, 30.0, 100.0]), (len(edges), 1, 1))
    info[:, 0, 1] = info[:, 1, 0] = 5.0
    kw = {}
    if M:
        Lm = rng.uniform(P[:, :2].min(0) - 2, P[:, :2].max(0) + 2, (M, 2))
        le = np.column_stack([rng.integers(0, V, K), rng.integers(0, M, K)])
        le = np.unique(np.vstack([le, np.column_stack([np.arange(M) % V, np.arange(M)])]), axis=0)
        zl = transform_points(inverse(P[le[:, 0]]), Lm[le[:, 1]][:, None, :])[:, 0]  # landmark in pose frame
        kw = dict(
            landmark_ids=np.arange(V, V + M, dtype=np.int64),
            landmarks=Lm,
            landmark_edges=np.column_stack([le[:, 0], le[:, 1] + V]).astype(np.int64),
            landmark_measurements=zl,
            landmark_information=np.tile(np.array([[50.0, 3.0], [3.0, 40.0]]), (len(le), 1, 1)),
        )
    g = PoseGraph(
        pose_ids=np.arange(V, dtype=np.int64), poses=P, edges=edges, measurements=Z, information=info, **kw
    )
    return g


def test_jacobians_match_finite_differences(rng):
    """H = JᵀΩJ and b = JᵀΩe of the analytic Jacobians equal those of central differences (1e-6)."""
    g = _random_graph(rng, V=8, n_loops=5, M=3, K=6)
    P = g.poses + rng.normal(0, 0.3, g.poses.shape)
    L = g.landmarks + rng.normal(0, 0.3, g.landmarks.shape)
    H, b, chi2 = linearize(g, P, L)
    x0 = np.concatenate([P.ravel(), L.ravel()])

    def res(x):
        e, el = edge_errors(g, x[: P.size].reshape(P.shape), x[P.size :].reshape(L.shape))
        return np.concatenate([e.ravel(), el.ravel()])

    h = 1e-6
    J = np.stack([(res(x0 + h * u) - res(x0 - h * u)) / (2 * h) for u in np.eye(x0.size)], axis=1)
    Om = np.zeros((J.shape[0], J.shape[0]))
    n = 3 * g.n_edges
    for k in range(g.n_edges):
        Om[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = g.information[k]
    for k in range(g.n_landmark_edges):
        Om[n + 2 * k : n + 2 * k + 2, n + 2 * k : n + 2 * k + 2] = g.landmark_information[k]
    np.testing.assert_allclose(H.toarray(), J.T @ Om @ J, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(b, J.T @ Om @ res(x0), rtol=1e-6, atol=1e-5)
    assert chi2 == pytest.approx(graph_chi2(g, P, L), rel=1e-12)
    # gradient of chi2 is 2 b
    grad = np.array(
        [
            (graph_chi2(g, *_split(x0 + h * u, P, L)) - graph_chi2(g, *_split(x0 - h * u, P, L))) / (2 * h)
            for u in np.eye(x0.size)
        ]
    )
    np.testing.assert_allclose(grad, 2 * b, rtol=1e-5, atol=1e-4)


def _split(x, P, L):
    return x[: P.size].reshape(P.shape), x[P.size :].reshape(L.shape)


@pytest.mark.parametrize("method", ["gn", "lm"])
def test_analytic_optimum_three_poses(method):
    """Poses on a line, odometry 1 m + 1 m, loop 0->2 says 2.3 m, equal information: the least-squares
    optimum is x1 = 1.1, x2 = 2.2 with χ² = 3 * 0.01 (and with loop information 4x: x2 = 2.2667)."""
    Z = np.array([[1.0, 0, 0], [1.0, 0, 0], [2.3, 0, 0]])
    info = np.tile(np.eye(3), (3, 1, 1))
    g = PoseGraph(
        pose_ids=np.arange(3, dtype=np.int64),
        poses=np.array([[0, 0, 0], [0.9, 0.2, 0.1], [1.7, -0.3, -0.2]]),
        edges=np.array([[0, 1], [1, 2], [0, 2]]),
        measurements=Z,
        information=info,
    )
    r = optimize(g, method=method, tol=1e-14)
    np.testing.assert_allclose(r.poses, [[0, 0, 0], [1.1, 0, 0], [2.2, 0, 0]], atol=1e-9)
    assert r.chi2 == pytest.approx(0.03, rel=1e-9)
    assert r.converged
    info2 = info.copy()
    info2[2] *= 4  # x1: 2x1 - x2 = 0; x2: (x2 - x1 - 1) + 4 (x2 - 2.3) = 0 -> x2 = 10.2 / 4.5
    r2 = optimize(
        PoseGraph(pose_ids=g.pose_ids, poses=g.poses, edges=g.edges, measurements=Z, information=info2),
        method=method,
    )
    np.testing.assert_allclose(r2.poses[2, 0], 10.2 / 4.5, atol=1e-9)
    np.testing.assert_allclose(r2.poses[1, 0], 5.1 / 4.5, atol=1e-9)


@pytest.mark.parametrize("method", ["gn", "lm"])
def test_exact_recovery_noise_free(rng, method):
    """Noise-free pose-landmark graph from a perturbed start: truth recovered to 1e-8, χ² ~ 0."""
    g = _random_graph(rng, V=80, n_loops=50, M=10, K=60)
    start = g.poses + np.column_stack([rng.normal(0, 0.3, (80, 2)), rng.normal(0, 0.15, 80)])
    start[0] = g.poses[0]
    r = optimize(
        g, method=method, initial_poses=start, initial_landmarks=g.landmarks + rng.normal(0, 0.3, (10, 2))
    )
    assert r.converged
    np.testing.assert_allclose(r.poses, g.poses, atol=1e-8)
    np.testing.assert_allclose(r.landmarks, g.landmarks, atol=1e-8)
    assert r.chi2 < 1e-14


def test_lago_exact_on_consistent_graph(rng):
    """On noise-free edges LAGO's two linear steps give the true poses exactly (from values whose
    headings are off by up to 0.3 rad: the 2πk of each loop is still right)."""
    g = _random_graph(rng, V=60, n_loops=40)
    start = g.poses + np.column_stack([rng.normal(0, 1.0, (60, 2)), rng.uniform(-0.3, 0.3, 60)])
    start[0] = g.poses[0]
    P = lago_initial_guess(
        PoseGraph(
            pose_ids=g.pose_ids,
            poses=start,
            edges=g.edges,
            measurements=g.measurements,
            information=g.information,
        )
    )
    np.testing.assert_allclose(P, g.poses, atol=1e-9)


def test_gauge_fixed_pose_and_invariance(rng):
    """The fixed pose does not move; fixing another pose gives the same solution up to a rigid motion."""
    g = _random_graph(rng, V=40, n_loops=20, noise=0.02)
    r0 = optimize(g)
    assert np.array_equal(r0.poses[0], g.poses[0])
    r5 = optimize(g, fixed=[5])
    assert np.array_equal(r5.poses[5], g.poses[5])
    T = compose(r0.poses[0], inverse(r5.poses[0]))  # rigid motion taking r5's pose 0 onto r0's
    moved = compose(T, r5.poses)
    np.testing.assert_allclose(moved, r0.poses, atol=1e-7)
    assert r5.chi2 == pytest.approx(r0.chi2, rel=1e-8)


def _graph_with_wrong_loops(rng):
    """A random graph (100 poses, 60 exact loops), the same graph with its last 5 loops made wrong and
    started from the odometry, and the indices of those 5 edges."""
    g = _random_graph(rng, V=100, n_loops=60)
    bad = np.arange(g.n_edges - 5, g.n_edges)
    Z = g.measurements.copy()
    Z[bad] = np.column_stack([rng.uniform(-5, 5, (5, 2)), rng.uniform(-np.pi, np.pi, 5)])
    gb = PoseGraph(
        pose_ids=g.pose_ids,
        poses=g.odometry_initial_guess().poses,
        edges=g.edges,
        measurements=Z,
        information=g.information,
    )
    return g, gb, bad


def test_robust_kernels_reject_wrong_loops(rng):
    """Five wrong loop closures among 60 correct (noise-free) ones: without a kernel the solution is
    off by metres; with DCS it is the truth to 1e-3 m and the wrong edges get weight < 1e-2.  Cauchy
    (whose weights never vanish) only shrinks the error, below 0.2 m."""
    g, gb, bad = _graph_with_wrong_loops(rng)
    plain = optimize(gb, max_iterations=50)
    assert np.abs(plain.poses[:, :2] - g.poses[:, :2]).max() > 0.5
    r = optimize(gb, robust="dcs", max_iterations=100)
    assert np.abs(r.poses[:, :2] - g.poses[:, :2]).max() < 1e-3
    assert r.weights[bad].max() < 1e-2
    good = np.setdiff1d(np.arange(g.n_edges), bad)
    assert r.weights[good].min() > 0.99
    rc = optimize(gb, robust="cauchy", max_iterations=100)
    assert np.abs(rc.poses[:, :2] - g.poses[:, :2]).max() < 0.2


def test_robust_mask_exempts_the_edges_it_leaves_out(rng):
    """``robust_edges`` as a mask: an all-False mask is the plain solution to 1e-9; the wrong loops of
    the test above exempted from DCS (and the right ones kept under it) pull the solution off by metres
    again, with weight 1 on the exempted edges; a mask of the wrong shape or type is refused."""
    g, gb, bad = _graph_with_wrong_loops(rng)
    plain = optimize(gb, max_iterations=50)
    none = optimize(gb, robust="dcs", robust_edges=np.zeros(g.n_edges, bool), max_iterations=50)
    np.testing.assert_allclose(none.poses, plain.poses, atol=1e-9)
    mask = np.abs(g.edges[:, 0] - g.edges[:, 1]) != 1
    mask[bad] = False
    r = optimize(gb, robust="dcs", robust_edges=mask, max_iterations=100)
    assert np.abs(r.poses[:, :2] - g.poses[:, :2]).max() > 0.5
    np.testing.assert_allclose(r.weights[bad], 1.0)
    with pytest.raises(ValueError, match="mask"):
        optimize(gb, robust="dcs", robust_edges=np.ones(3, bool))
    with pytest.raises(ValueError, match="mask"):
        optimize(gb, robust="dcs", robust_edges=np.ones(g.n_edges))
    with pytest.raises(ValueError, match="robust_edges"):
        optimize(gb, robust="dcs", robust_edges="odometry")


def test_robust_kernel_functions():
    """ρ' is the derivative of ρ (central differences) and ρ(s) = s near 0, for every kernel."""
    s = np.array([0.01, 0.5, 2.0, 7.0, 30.0, 400.0])
    for k in ("huber", "cauchy", "dcs"):
        h = 1e-6
        d = (robust_cost(s + h, k) - robust_cost(s - h, k)) / (2 * h)
        np.testing.assert_allclose(robust_weight(s, k), d, rtol=1e-5)
        assert robust_cost(1e-8, k) == pytest.approx(1e-8, rel=1e-6)
    assert robust_cost(1e9, "dcs") == pytest.approx(3.0, rel=1e-6)  # bounded by 3Φ
    with pytest.raises(ValueError):
        robust_weight(s, "tukey")


def test_bad_arguments(rng):
    g = _random_graph(rng, V=5, n_loops=1)
    with pytest.raises(ValueError, match="method"):
        optimize(g, method="cg")
    with pytest.raises(ValueError, match="initial_poses|poses"):
        optimize(g, initial_poses=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="robust_scale"):
        optimize(g, robust="huber", robust_scale=-1.0)
    # two disconnected halves: the second is not tied to the fixed pose
    g2 = PoseGraph(
        pose_ids=g.pose_ids,
        poses=g.poses,
        edges=np.array([[0, 1], [2, 3], [3, 4]]),
        measurements=g.measurements[:3],
        information=g.information[:3],
    )
    with pytest.raises(ValueError, match="singular"):
        optimize(g2, method="gn")


# ----------------------------------------------------------------------------------------------
# shared graphs


def _grad_norm(g, r):
    _, b, _ = linearize(g, r.poses, r.landmarks)
    return float(np.abs(b[3:]).max())


def test_m3500_converges_to_known_optimum(dataset_path):
    """Olson's Manhattan 3500 (TORO file; its vertices are the odometry chain): GN and LM from the
    odometry, and GN from LAGO's linear estimate, all reach χ² = 137.913 with a vanishing gradient
    (the data README gives no published optimum; the literature's ~1.4e2 agrees), in a few seconds."""
    g = read_g2o(dataset_path("posegraphs/other/M3500.toro"))
    gn = optimize(g, method="gn")
    assert gn.converged and gn.chi2 == pytest.approx(137.913, abs=0.01)
    assert gn.seconds < 20.0
    assert _grad_norm(g, gn) < 1e-4
    lm = optimize(g, method="lm")
    assert lm.chi2 == pytest.approx(gn.chi2, rel=1e-6)
    la = optimize(g, initial_poses=lago_initial_guess(g))
    assert la.chi2 == pytest.approx(gn.chi2, rel=1e-6)


def test_intel_reaches_same_optimum_as_solution(dataset_path):
    """SE-Sync's Intel: from the odometry chain, GN reaches the same minimum (χ² = 45.005) as from the
    file's vertex values (an optimized solution), and the poses agree."""
    g = read_g2o(dataset_path("posegraphs/se-sync/intel.g2o.gz"))
    from_sol = optimize(g)
    from_odo = optimize(g.odometry_initial_guess())
    assert from_odo.chi2 == pytest.approx(45.0047, abs=1e-3)
    assert from_sol.chi2 == pytest.approx(from_odo.chi2, rel=1e-6)
    np.testing.assert_allclose(from_odo.poses[:, :2], from_sol.poses[:, :2], atol=1e-4)


def test_manhattan_ground_truth_edges_recovered(dataset_path):
    """iSAM's noise-free Manhattan edges: the optimum is χ² ~ 0 (only the 6 decimals of the file)."""
    g = read_g2o(dataset_path("posegraphs/isam/groundtruth/manhattanOlson3500_groundtruth.txt.gz"))
    r = optimize(g)
    assert r.chi2 < 1e-3
