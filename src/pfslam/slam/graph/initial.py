"""Linear initial guess of a 2-D pose graph: LAGO (Carlone, Aragues, Castellanos & Bona, "A fast and
accurate approximation for planar pose graph optimization", IJRR 33(7), 2014, sec. 4).

Gauss-Newton from the odometry chain can stall far from the optimum when the orientations are poor
(e.g. ``M3500b``, Manhattan with large rotational noise).  LAGO first estimates the orientations alone
by linear least squares on the angle differences -- each loop's ``2πk`` ambiguity resolved by the
orientations of the current (chained) values -- and then the positions by linear least squares with
those orientations held.  The result is a starting point for :func:`.optimize`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from pfslam.datasets.g2o import PoseGraph

Array = NDArray[np.float64]

__all__ = ["lago_initial_guess"]


def _wrap(a: Array) -> Array:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _solve_spd(A: sp.csc_matrix, b: Array) -> Array:
    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return lu.solve(b)


def lago_initial_guess(graph: PoseGraph, *, fixed: int = 0) -> Array:
    """Orientations, then positions, by linear least squares (LAGO).

    Parameters
    ----------
    graph : PoseGraph
        Pose-pose edges are used (pose-landmark edges are ignored).  Its vertex values (or, where
        missing, the odometry chain) fix each edge's ``2πk``: ``k = round((θ_j - θ_i - z_θ) / 2π)`` on
        orientations unwrapped along the pose order.
    fixed : int
        Row of the pose held at its current value.

    Returns
    -------
    ndarray, shape (V, 3)
        The initial guess, theta wrapped to ``[-π, π)``.
    """
    V = graph.n_poses
    P = graph.poses
    if not np.all(np.isfinite(P)):
        P = graph.odometry_initial_guess().poses
    if V < 2 or graph.n_edges == 0:
        return P.copy()
    if not 0 <= fixed < V:
        raise ValueError(f"fixed: expected a row in [0, {V}), got {fixed}")
    ia, ib = graph.pose_index(graph.edges[:, 0]), graph.pose_index(graph.edges[:, 1])
    Z = graph.measurements
    cov = np.linalg.inv(graph.information)  # (E, 3, 3)
    # 1. orientations
    th = P[:, 2].copy()
    th_u = np.concatenate([[th[0]], th[0] + np.cumsum(_wrap(np.diff(th)))])
    k = np.round((th_u[ib] - th_u[ia] - Z[:, 2]) / (2.0 * np.pi))
    w = 1.0 / cov[:, 2, 2]
    rhs_e = Z[:, 2] + 2.0 * np.pi * k  # th_b - th_a = rhs_e
    free = np.ones(V, bool)
    free[fixed] = False
    th_sol = _weighted_ls(ia, ib, w[:, None, None], rhs_e[:, None], free, th_u[:, None])[:, 0]
    # 2. positions with the orientations held: t_b - t_a = R(th_a) z_t, information R Ω_t Rᵀ
    c, s = np.cos(th_sol[ia]), np.sin(th_sol[ia])
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (E, 2, 2)
    d = np.einsum("eij,ej->ei", R, Z[:, :2])
    W = R @ np.linalg.inv(cov[:, :2, :2]) @ R.transpose(0, 2, 1)
    t = _weighted_ls(ia, ib, W, d, free, P[:, :2])
    return np.column_stack([t, _wrap(th_sol)])


def _weighted_ls(ia, ib, W, d, free, x0) -> Array:
    """``argmin Σ_e (x_b - x_a - d_e)ᵀ W_e (x_b - x_a - d_e)`` over the free rows, the others at ``x0``.

    ``W`` (E, k, k), ``d`` (E, k), ``x0`` (V, k); returns (V, k)."""
    E, k = d.shape
    V = x0.shape[0]
    er = np.arange(E)
    r = (k * er[:, None] + np.arange(k)).ravel()
    D = sp.csr_matrix(
        (
            np.concatenate([-np.ones(E * k), np.ones(E * k)]),
            (
                np.concatenate([r, r]),
                np.concatenate(
                    [(k * ia[:, None] + np.arange(k)).ravel(), (k * ib[:, None] + np.arange(k)).ravel()]
                ),
            ),
        ),
        shape=(E * k, V * k),
    )
    br = np.repeat(k * er[:, None] + np.arange(k), k, axis=1).ravel()
    bc = np.tile(k * er[:, None] + np.arange(k), (1, k)).ravel()
    Wb = sp.csr_matrix((W.reshape(E, -1).ravel(), (br, bc)), shape=(E * k, E * k))
    fcols = (k * np.flatnonzero(free)[:, None] + np.arange(k)).ravel()
    xcols = (k * np.flatnonzero(~free)[:, None] + np.arange(k)).ravel()
    Df, Dx = D[:, fcols], D[:, xcols]
    rhs = d.ravel() - Dx @ x0[~free].ravel()
    A = (Df.T @ Wb @ Df).tocsc()
    x = x0.astype(np.float64).copy()
    x[free] = _solve_spd(A, Df.T @ (Wb @ rhs)).reshape(-1, k)
    return x
