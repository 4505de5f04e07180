"""Sparse nonlinear least squares on SE(2) pose(-landmark) graphs: Gauss-Newton and Levenberg-Marquardt.

Implements the back end of graph-based SLAM as in Grisetti, Kümmerle, Stachniss & Burgard, "A tutorial
on graph-based SLAM", IEEE ITS Magazine 2010, sec. IV (the error of an edge, its Jacobians, the sparse
normal equations ``H Δx = -b`` and fixing the gauge by holding one pose), with

* the pose-pose error ``e_ij = t2v(Z_ij⁻¹ (X_i⁻¹ X_j))`` and the pose-landmark error
  ``e_ik = R_iᵀ (l_k - t_i) - z_ik``, both with analytic Jacobians (eqs. 30-32 of the tutorial);
* Levenberg-Marquardt damping ``(H + λ diag H) Δ = -b`` with Nielsen's update of ``λ``
  (Madsen, Nielsen & Tingleff, "Methods for non-linear least squares problems", 2004, sec. 3.2);
* robust kernels applied by iteratively reweighted least squares (each edge's information scaled by
  ``ρ'(s)`` at ``s = eᵀ Ω e``): Huber, Cauchy, and dynamic covariance scaling (DCS, Agarwal, Tipaldi,
  Spinello, Stachniss & Burgard, "Robust map optimization using dynamic covariance scaling", ICRA
  2013), whose scale ``min(1, 2Φ / (Φ + s))`` squared is the IRLS weight of the bounded cost
  ``ρ(s) = s`` for ``s ≤ Φ``, ``3Φ - 4Φ² / (Φ + s)`` above.

Linear solver.  CHOLMOD is not available, so the reduced system (fixed vertices removed) is factored
by SuperLU (``scipy.sparse.linalg.splu``) in its symmetric mode: a symmetric fill-reducing ordering
(minimum degree on ``Hᵀ + H``, which equals ``H``) and no pivoting off the diagonal
(``diag_pivot_thresh=0``).  For a symmetric positive definite ``H`` that is an LDLᵀ-like ``LU`` with
the same fill as a sparse Cholesky factor under that ordering, at about twice its memory.

Angles are updated additively and wrapped to ``[-π, π)``; in SE(2) this is an exact parameterization
of the rotation, so no manifold retraction is needed.  ``EQUIV`` records of a graph are not used.
A poor start (large rotational noise: ``M3500b``) can leave Gauss-Newton short of the optimum;
:func:`pfslam.slam.graph.lago_initial_guess` gives a linear starting point.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from pfslam.datasets.g2o import PoseGraph

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "OptimizeResult",
    "edge_errors",
    "graph_chi2",
    "linearize",
    "optimize",
    "robust_weight",
    "robust_cost",
    "ROBUST_KERNELS",
]

ROBUST_KERNELS = ("huber", "cauchy", "dcs")
#: default kernel widths: Huber and Cauchy on ``sqrt(s)`` at the 95 % point of chi² with 3 dof
#: (``sqrt(7.815)``), DCS ``Φ = 1`` (Agarwal et al. 2013).
DEFAULT_ROBUST_SCALE = {"huber": math.sqrt(7.815), "cauchy": math.sqrt(7.815), "dcs": 1.0}


def _wrap(a: Array) -> Array:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


# ----------------------------------------------------------------------------------------------
# errors and Jacobians


def _pose_edge_terms(P: Array, ia: IntArray, ib: IntArray, Z: Array, jac: bool):
    """Errors ``(E, 3)`` of pose-pose edges and, with ``jac``, Jacobians ``A, B`` ``(E, 3, 3)``."""
    xi, xj = P[ia], P[ib]
    ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
    dx, dy = xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]
    q0 = ci * dx + si * dy  # R_iᵀ (t_j - t_i)
    q1 = -si * dx + ci * dy
    cz, sz = np.cos(Z[:, 2]), np.sin(Z[:, 2])
    u0, u1 = q0 - Z[:, 0], q1 - Z[:, 1]
    e = np.empty((Z.shape[0], 3))
    e[:, 0] = cz * u0 + sz * u1
    e[:, 1] = -sz * u0 + cz * u1
    e[:, 2] = _wrap(xj[:, 2] - xi[:, 2] - Z[:, 2])
    if not jac:
        return e, None, None
    c = np.cos(xi[:, 2] + Z[:, 2])  # R_zᵀ R_iᵀ = R(-(θ_i + θ_z))
    s = np.sin(xi[:, 2] + Z[:, 2])
    E = Z.shape[0]
    A = np.zeros((E, 3, 3))
    B = np.zeros((E, 3, 3))
    B[:, 0, 0], B[:, 0, 1] = c, s
    B[:, 1, 0], B[:, 1, 1] = -s, c
    B[:, 2, 2] = 1.0
    A[:, :2, :2] = -B[:, :2, :2]
    # d e_xy / d θ_i = R_zᵀ (q1, -q0)
    A[:, 0, 2] = cz * q1 - sz * q0
    A[:, 1, 2] = -sz * q1 - cz * q0
    A[:, 2, 2] = -1.0
    return e, A, B


def _landmark_edge_terms(P: Array, L: Array, ia: IntArray, il: IntArray, Z: Array, jac: bool):
    """Errors ``(K, 2)`` of pose-landmark edges and Jacobians ``A (K, 2, 3)``, ``B (K, 2, 2)``."""
    xi, lk = P[ia], L[il]
    ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
    dx, dy = lk[:, 0] - xi[:, 0], lk[:, 1] - xi[:, 1]
    q0 = ci * dx + si * dy
    q1 = -si * dx + ci * dy
    e = np.stack([q0 - Z[:, 0], q1 - Z[:, 1]], axis=1)
    if not jac:
        return e, None, None
    K = Z.shape[0]
    B = np.empty((K, 2, 2))
    B[:, 0, 0], B[:, 0, 1] = ci, si
    B[:, 1, 0], B[:, 1, 1] = -si, ci
    A = np.empty((K, 2, 3))
    A[:, :, :2] = -B
    A[:, 0, 2] = q1
    A[:, 1, 2] = -q0
    return e, A, B


def _check_values(
    graph: PoseGraph, poses: ArrayLike | None, landmarks: ArrayLike | None
) -> tuple[Array, Array]:
    P = graph.poses if poses is None else np.asarray(poses, dtype=np.float64)
    L = graph.landmarks if landmarks is None else np.asarray(landmarks, dtype=np.float64)
    if P.shape != (graph.n_poses, 3):
        raise ValueError(f"poses: expected shape ({graph.n_poses}, 3), got {P.shape}")
    if L.shape != (graph.n_landmarks, 2):
        raise ValueError(f"landmarks: expected shape ({graph.n_landmarks}, 2), got {L.shape}")
    return P, L


def edge_errors(
    graph: PoseGraph, poses: ArrayLike | None = None, landmarks: ArrayLike | None = None
) -> tuple[Array, Array]:
    """Errors of every edge at the given vertex values.

    Parameters
    ----------
    graph : PoseGraph
    poses : array_like, shape (V, 3), optional
        Pose values (default: ``graph.poses``).
    landmarks : array_like, shape (M, 2), optional
        Landmark values (default: ``graph.landmarks``).

    Returns
    -------
    e : ndarray, shape (E, 3)
        ``t2v(Z⁻¹ X_i⁻¹ X_j)`` per pose-pose edge (angle wrapped).
    e_landmark : ndarray, shape (K, 2)
        ``R_iᵀ (l_k - t_i) - z`` per pose-landmark edge.
    """
    P, L = _check_values(graph, poses, landmarks)
    ia, ib = graph.pose_index(graph.edges[:, 0]), graph.pose_index(graph.edges[:, 1])
    e, _, _ = _pose_edge_terms(P, ia, ib, graph.measurements, False)
    if graph.n_landmark_edges:
        ip = graph.pose_index(graph.landmark_edges[:, 0])
        il = graph.landmark_index(graph.landmark_edges[:, 1])
        el, _, _ = _landmark_edge_terms(P, L, ip, il, graph.landmark_measurements, False)
    else:
        el = np.zeros((0, 2))
    return e, el


def graph_chi2(graph: PoseGraph, poses: ArrayLike | None = None, landmarks: ArrayLike | None = None) -> float:
    """``χ² = Σ eᵀ Ω e`` over all edges (pose-pose and pose-landmark), without robust kernels."""
    e, el = edge_errors(graph, poses, landmarks)
    s = np.einsum("ei,eij,ej->e", e, graph.information, e).sum()
    if el.shape[0]:
        s += np.einsum("ei,eij,ej->e", el, graph.landmark_information, el).sum()
    return float(s)


# ----------------------------------------------------------------------------------------------
# robust kernels


def _check_kernel(robust: str | None, scale: float | None) -> float:
    if robust is None:
        return 0.0
    if robust not in ROBUST_KERNELS:
        raise ValueError(f"robust: expected None or one of {ROBUST_KERNELS}, got {robust!r}")
    c = DEFAULT_ROBUST_SCALE[robust] if scale is None else float(scale)
    if not (c > 0 and math.isfinite(c)):
        raise ValueError(f"robust_scale must be positive and finite, got {scale}")
    return c


def robust_cost(s: ArrayLike, robust: str | None, scale: float | None = None) -> Array:
    """``ρ(s)`` of squared Mahalanobis errors ``s`` (any shape); ``ρ(s) = s`` without a kernel.

    Huber (width ``δ`` on ``sqrt(s)``): ``s`` for ``s ≤ δ²``, else ``2 δ sqrt(s) - δ²``.
    Cauchy: ``δ² log(1 + s / δ²)``.  DCS (``Φ``): ``s`` for ``s ≤ Φ``, else ``3Φ - 4Φ² / (Φ + s)``.
    """
    s = np.asarray(s, dtype=np.float64)
    c = _check_kernel(robust, scale)
    if robust is None:
        return s.copy()
    if robust == "huber":
        return np.where(s <= c * c, s, 2.0 * c * np.sqrt(s) - c * c)
    if robust == "cauchy":
        return c * c * np.log1p(s / (c * c))
    return np.where(s <= c, s, 3.0 * c - 4.0 * c * c / (c + s))


def robust_weight(s: ArrayLike, robust: str | None, scale: float | None = None) -> Array:
    """IRLS weights ``ρ'(s)`` (any shape, in ``(0, 1]``); ones without a kernel.

    For DCS this is the square of the scaling factor ``min(1, 2Φ / (Φ + s))`` of Agarwal et al.
    """
    s = np.asarray(s, dtype=np.float64)
    c = _check_kernel(robust, scale)
    if robust is None:
        return np.ones_like(s)
    if robust == "huber":
        return np.where(s <= c * c, 1.0, c / np.sqrt(np.maximum(s, c * c)))
    if robust == "cauchy":
        return 1.0 / (1.0 + s / (c * c))
    return np.minimum(1.0, 2.0 * c / (c + s)) ** 2


# ----------------------------------------------------------------------------------------------
# the normal equations


@dataclass(frozen=True)
class _Problem:
    ia: IntArray
    ib: IntArray
    ip: IntArray
    il: IntArray
    robust_pose: NDArray[np.bool_]  # (E,) which pose edges carry the kernel
    robust_lm: NDArray[np.bool_]  # (K,)
    var_index: IntArray  # (3V + 2M,) -> reduced column, -1 for fixed
    n_free: int


def _problem(graph: PoseGraph, fixed_rows: IntArray, robust_edges: str | NDArray[np.bool_]) -> _Problem:
    V, M = graph.n_poses, graph.n_landmarks
    ia, ib = graph.pose_index(graph.edges[:, 0]), graph.pose_index(graph.edges[:, 1])
    if graph.n_landmark_edges:
        ip = graph.pose_index(graph.landmark_edges[:, 0])
        il = graph.landmark_index(graph.landmark_edges[:, 1])
    else:
        ip = il = np.zeros(0, np.int64)
    if not isinstance(robust_edges, str):
        rp = np.asarray(robust_edges, bool).copy()
    elif robust_edges == "all":
        rp = np.ones(graph.n_edges, bool)
    else:
        rp = np.abs(ia - ib) != 1
    rl = np.ones(ip.shape[0], bool)
    free = np.ones(3 * V + 2 * M, bool)
    for r in fixed_rows:
        free[3 * r : 3 * r + 3] = False
    var_index = np.full(free.shape[0], -1, np.int64)
    var_index[free] = np.arange(int(free.sum()))
    return _Problem(ia, ib, ip, il, rp, rl, var_index, int(free.sum()))


def _costs(graph: PoseGraph, pb: _Problem, P: Array, L: Array, robust: str | None, scale: float | None):
    """Per-edge squared errors ``s`` and the total robust cost."""
    e, _, _ = _pose_edge_terms(P, pb.ia, pb.ib, graph.measurements, False)
    s = np.einsum("ei,eij,ej->e", e, graph.information, e)
    if pb.ip.shape[0]:
        el, _, _ = _landmark_edge_terms(P, L, pb.ip, pb.il, graph.landmark_measurements, False)
        sl = np.einsum("ei,eij,ej->e", el, graph.landmark_information, el)
    else:
        sl = np.zeros(0)
    cost = _total_cost(s, sl, pb, robust, scale)
    return s, sl, cost


def _total_cost(s: Array, sl: Array, pb: _Problem, robust: str | None, scale: float | None) -> float:
    if robust is None:
        return float(s.sum() + sl.sum())
    rs = np.where(pb.robust_pose, robust_cost(s, robust, scale), s)
    rl = np.where(pb.robust_lm, robust_cost(sl, robust, scale), sl)
    return float(rs.sum() + rl.sum())


def linearize(
    graph: PoseGraph,
    poses: ArrayLike | None = None,
    landmarks: ArrayLike | None = None,
    *,
    weights: ArrayLike | None = None,
    landmark_weights: ArrayLike | None = None,
) -> tuple[sp.csc_matrix, Array, float]:
    """The normal equations of the whole graph (no vertex fixed) at the given values.

    Parameters
    ----------
    graph : PoseGraph
    poses : array_like, shape (V, 3), optional
    landmarks : array_like, shape (M, 2), optional
    weights : array_like, shape (E,), optional
        Scale of each pose-pose edge's information (IRLS weights); default ones.
    landmark_weights : array_like, shape (K,), optional

    Returns
    -------
    H : scipy.sparse.csc_matrix, shape (3V + 2M, 3V + 2M)
        ``Σ Jᵀ W Ω J``; state order: poses ``(x, y, θ)`` by row of ``graph.poses``, then landmarks.
    b : ndarray, shape (3V + 2M,)
        ``Σ Jᵀ W Ω e`` (the gradient of ``χ²`` is ``2 b``).
    chi2 : float
        ``Σ w eᵀ Ω e``.
    """
    P, L = _check_values(graph, poses, landmarks)
    pb = _problem(graph, np.zeros(0, np.int64), "all")
    pb = replace(
        pb,
        var_index=np.arange(3 * graph.n_poses + 2 * graph.n_landmarks),
        n_free=3 * graph.n_poses + 2 * graph.n_landmarks,
    )
    w = np.ones(graph.n_edges) if weights is None else np.asarray(weights, np.float64)
    wl = (
        np.ones(graph.n_landmark_edges)
        if landmark_weights is None
        else np.asarray(landmark_weights, np.float64)
    )
    if w.shape != (graph.n_edges,) or wl.shape != (graph.n_landmark_edges,):
        raise ValueError(
            f"weights: expected shapes ({graph.n_edges},) and ({graph.n_landmark_edges},), "
            f"got {w.shape}, {wl.shape}"
        )
    H, b, chi2 = _assemble(graph, pb, P, L, w, wl)
    return H, b, chi2


def _assemble(graph: PoseGraph, pb: _Problem, P: Array, L: Array, w: Array, wl: Array):
    """Reduced ``H`` (csc, n_free²), ``b`` and weighted χ² at ``P, L`` with IRLS weights ``w, wl``."""
    V = graph.n_poses
    e, A, B = _pose_edge_terms(P, pb.ia, pb.ib, graph.measurements, True)
    Om = graph.information * w[:, None, None]
    OA = Om @ A
    OB = Om @ B
    At = A.transpose(0, 2, 1)
    Bt = B.transpose(0, 2, 1)
    blocks = [At @ OA, At @ OB, Bt @ OB]  # (E, 3, 3): aa, ab, bb
    vi = pb.var_index
    da = 3 * pb.ia[:, None] + np.arange(3)  # (E, 3) state indices
    db = 3 * pb.ib[:, None] + np.arange(3)
    rows, cols, vals = [], [], []

    def add(blk: Array, r: IntArray, c: IntArray, sym: bool) -> None:
        rr = np.broadcast_to(vi[r][:, :, None], blk.shape)
        cc = np.broadcast_to(vi[c][:, None, :], blk.shape)
        m = (rr >= 0) & (cc >= 0)
        rows.append(rr[m])
        cols.append(cc[m])
        vals.append(blk[m])
        if sym:
            rows.append(cc[m])
            cols.append(rr[m])
            vals.append(blk[m])

    add(blocks[0], da, da, False)
    add(blocks[1], da, db, True)
    add(blocks[2], db, db, False)
    n_state = vi.shape[0]
    g = np.zeros(n_state)
    np.add.at(g, da, np.einsum("eji,ej->ei", OA, e))
    np.add.at(g, db, np.einsum("eji,ej->ei", OB, e))
    chi2 = float(np.einsum("ei,eij,ej->", e, Om, e))
    if pb.ip.shape[0]:
        el, Al, Bl = _landmark_edge_terms(P, L, pb.ip, pb.il, graph.landmark_measurements, True)
        Oml = graph.landmark_information * wl[:, None, None]
        OAl = Oml @ Al
        OBl = Oml @ Bl
        dl_a = 3 * pb.ip[:, None] + np.arange(3)
        dl_b = 3 * V + 2 * pb.il[:, None] + np.arange(2)
        add(Al.transpose(0, 2, 1) @ OAl, dl_a, dl_a, False)
        add(Al.transpose(0, 2, 1) @ OBl, dl_a, dl_b, True)
        add(Bl.transpose(0, 2, 1) @ OBl, dl_b, dl_b, False)
        np.add.at(g, dl_a, np.einsum("eji,ej->ei", OAl, el))
        np.add.at(g, dl_b, np.einsum("eji,ej->ei", OBl, el))
        chi2 += float(np.einsum("ei,eij,ej->", el, Oml, el))
    n = pb.n_free
    H = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsc()
    H.sum_duplicates()
    bvec = np.zeros(n)
    free = vi >= 0
    bvec[vi[free]] = g[free]
    return H, bvec, chi2


def _solve(H: sp.csc_matrix, rhs: Array) -> Array | None:
    """Solve the symmetric positive (semi)definite system; None when it is singular."""
    try:
        lu = spla.splu(H, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        return None
    x = lu.solve(rhs)
    if not np.all(np.isfinite(x)):
        return None
    return x


# ----------------------------------------------------------------------------------------------
# the optimizer


@dataclass(frozen=True)
class OptimizeResult:
    """Result of :func:`optimize`.

    Attributes
    ----------
    poses : ndarray, shape (V, 3)
        Optimized poses (rows as ``graph.poses``), theta wrapped to ``[-π, π)``.
    landmarks : ndarray, shape (M, 2)
        Optimized landmarks.
    chi2 : float
        Final ``Σ eᵀ Ω e`` over all edges, without kernel.
    cost : float
        Final objective: ``Σ ρ(eᵀ Ω e)`` (equals ``chi2`` without a robust kernel).
    initial_chi2, initial_cost : float
        The same at the initial values.
    iterations : int
        Accepted steps.
    converged : bool
        Whether the relative cost decrease (or step) fell below ``tol``.
    history : ndarray, shape (iterations + 1,)
        Cost after each accepted step, starting with the initial cost.
    weights : ndarray, shape (E,)
        Final IRLS weight of each pose-pose edge (ones without a kernel); small for rejected loops.
    landmark_weights : ndarray, shape (K,)
    seconds : float
        Wall time; ``cpu_seconds`` the thread CPU time of the run.
    """

    poses: Array
    landmarks: Array
    chi2: float
    cost: float
    initial_chi2: float
    initial_cost: float
    iterations: int
    converged: bool
    history: Array
    weights: Array
    landmark_weights: Array
    seconds: float
    cpu_seconds: float
    method: str = "gn"
    robust: str | None = None
    message: str = ""
    fixed: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))

    def graph(self, graph: PoseGraph) -> PoseGraph:
        """``graph`` with its vertex values replaced by the optimized ones."""
        return replace(graph, poses=self.poses.copy(), landmarks=self.landmarks.copy())


def _initial_values(graph: PoseGraph) -> tuple[Array, Array]:
    P, L = graph.poses, graph.landmarks
    if not np.all(np.isfinite(P)) or not np.all(np.isfinite(L)):
        guess = graph.odometry_initial_guess()
        P = np.where(np.isfinite(P).all(axis=1, keepdims=True), P, guess.poses)
        L = np.where(np.isfinite(L).all(axis=1, keepdims=True), L, guess.landmarks)
    if not np.all(np.isfinite(L)):
        raise ValueError("optimize: a landmark is seen by no edge and has no value")
    P = P.astype(np.float64, copy=True)
    P[:, 2] = _wrap(P[:, 2])
    return P, L.astype(np.float64, copy=True)


def _fixed_rows(graph: PoseGraph, fixed: ArrayLike | str | None) -> IntArray:
    if fixed is None:
        ids = graph.fixed if graph.fixed.size else graph.pose_ids[:1]
        ids = ids[np.isin(ids, graph.pose_ids)]
        return graph.pose_index(ids).ravel() if ids.size else np.zeros(0, np.int64)
    if isinstance(fixed, str):
        if fixed == "first":
            return np.zeros(min(1, graph.n_poses), np.int64)
        if fixed == "none":
            return np.zeros(0, np.int64)
        raise ValueError(f"fixed: expected None, 'first', 'none' or pose ids, got {fixed!r}")
    ids = np.atleast_1d(np.asarray(fixed, dtype=np.int64))
    if ids.ndim != 1:
        raise ValueError(f"fixed: expected a 1-D array of pose ids, got shape {ids.shape}")
    return np.unique(graph.pose_index(ids))


def optimize(
    graph: PoseGraph,
    *,
    method: Literal["gn", "lm"] = "gn",
    robust: Literal["huber", "cauchy", "dcs"] | None = None,
    robust_scale: float | None = None,
    robust_edges: Literal["loops", "all"] | ArrayLike = "loops",
    max_iterations: int = 100,
    tol: float = 1e-9,
    fixed: ArrayLike | str | None = None,
    initial_poses: ArrayLike | None = None,
    initial_landmarks: ArrayLike | None = None,
    lambda_init: float = 1e-8,
) -> OptimizeResult:
    """Optimize the vertex values of a 2-D pose(-landmark) graph.

    Parameters
    ----------
    graph : PoseGraph
        Edges, information matrices and the initial vertex values.  Vertices without values (NaN, as in
        edge-only files) start from :meth:`PoseGraph.odometry_initial_guess`.
    method : {"gn", "lm"}
        Gauss-Newton (every step taken) or Levenberg-Marquardt (damped, steps that raise the cost
        are rejected).
    robust : {None, "huber", "cauchy", "dcs"}
        Robust kernel, applied by IRLS to the edges chosen by ``robust_edges``.
    robust_scale : float, optional
        Kernel width: ``δ`` on ``sqrt(eᵀΩe)`` for Huber and Cauchy (default ``sqrt(7.815)``, the 95 %
        point of χ²(3)), ``Φ`` for DCS (default 1).
    robust_edges : {"loops", "all"} or array_like of bool, shape (E,)
        ``"loops"``: the kernel acts on every edge but those joining poses adjacent in id order (the
        odometry) -- loop closures and pose-landmark edges; ``"all"``: on every edge; a mask: on the
        pose-pose edges where it is True (and on every pose-landmark edge).
    max_iterations : int
        Most linear solves (GN) or accepted steps (LM).
    tol : float
        Stop when the cost decreases by less than ``tol`` times itself in two steps in a row, or the
        largest step component is below ``tol``.
    fixed : None, "first", "none" or array_like of pose ids
        Poses held at their initial value (the gauge).  Default: the ``FIX`` ids of the graph, else
        the first pose.
    initial_poses : array_like, shape (V, 3), optional
        Start values overriding ``graph.poses``.
    initial_landmarks : array_like, shape (M, 2), optional
    lambda_init : float
        LM: initial damping ``λ`` (dimensionless: the system solved is ``(H + λ diag H) Δ = -b``).

    Returns
    -------
    OptimizeResult

    Raises
    ------
    ValueError
        On bad arguments, or when the system is singular (a part of the graph not tied to a fixed
        vertex) under Gauss-Newton.
    """
    if method not in ("gn", "lm"):
        raise ValueError(f"method: expected 'gn' or 'lm', got {method!r}")
    if isinstance(robust_edges, str):
        if robust_edges not in ("loops", "all"):
            raise ValueError(f"robust_edges: expected 'loops', 'all' or a mask, got {robust_edges!r}")
    else:
        robust_edges = np.asarray(robust_edges)
        if robust_edges.dtype != np.bool_ or robust_edges.shape != (graph.n_edges,):
            raise ValueError(
                f"robust_edges: a mask must be bool of shape ({graph.n_edges},), got {robust_edges.dtype} "
                f"{robust_edges.shape}"
            )
    _check_kernel(robust, robust_scale)
    if int(max_iterations) < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    if not (tol >= 0):
        raise ValueError(f"tol must be >= 0, got {tol}")
    t0, c0 = time.perf_counter(), time.thread_time()
    P, L = _initial_values(graph)
    if initial_poses is not None or initial_landmarks is not None:
        P, L = _check_values(
            graph,
            P if initial_poses is None else np.array(initial_poses, dtype=np.float64),
            L if initial_landmarks is None else np.array(initial_landmarks, dtype=np.float64),
        )
        P, L = P.copy(), L.copy()
        P[:, 2] = _wrap(P[:, 2])
    V = graph.n_poses
    rows = _fixed_rows(graph, fixed)
    pb = _problem(graph, rows, robust_edges)
    s, sl, cost = _costs(graph, pb, P, L, robust, robust_scale)
    init_chi2, init_cost = float(s.sum() + sl.sum()), cost
    history = [cost]
    free = pb.var_index >= 0
    lam, nu = -1.0, 2.0
    converged, message, it = False, "max_iterations reached", 0
    n_solves = 0
    small_before = False
    while it < max_iterations and pb.n_free > 0:
        w = (
            np.where(pb.robust_pose, robust_weight(s, robust, robust_scale), 1.0)
            if robust
            else np.ones_like(s)
        )
        wl = (
            np.where(pb.robust_lm, robust_weight(sl, robust, robust_scale), 1.0)
            if robust
            else np.ones_like(sl)
        )
        H, b, _ = _assemble(graph, pb, P, L, w, wl)
        diag = H.diagonal()
        if method == "lm" and lam < 0:
            lam = float(lambda_init)
        accepted = False
        while True:
            if method == "lm":
                Hd = H + sp.diags(lam * np.maximum(diag, 1e-12 * diag.max(initial=1.0)), format="csc")
            else:
                Hd = H
            dx = _solve(Hd, -b)
            n_solves += 1
            if dx is None:
                if method == "gn":
                    raise ValueError(
                        "optimize: the linear system is singular (a vertex not tied to a fixed one?); "
                        "try method='lm'"
                    )
                lam *= nu
                nu *= 2.0
                if n_solves > 4 * max_iterations + 50:
                    break
                continue
            step = np.zeros(pb.var_index.shape[0])
            step[free] = dx[pb.var_index[free]]
            Pn = P + step[: 3 * V].reshape(V, 3)
            Pn[:, 2] = _wrap(Pn[:, 2])
            Ln = L + step[3 * V :].reshape(-1, 2)
            sn, sln, cost_n = _costs(graph, pb, Pn, Ln, robust, robust_scale)
            if method == "gn":
                accepted = True
                break
            pred = float(dx @ (H @ dx) + 2.0 * lam * dx @ (np.maximum(diag, 0) * dx))
            rho = (cost - cost_n) / pred if pred > 0 else -1.0
            if cost_n < cost and rho > 0:
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                accepted = True
                break
            lam *= nu
            nu *= 2.0
            if lam > 1e12 or np.max(np.abs(dx)) < tol:
                break
        if not accepted:
            converged, message = True, "no step lowers the cost (at a minimum)"
            break
        it += 1
        decrease = cost - cost_n
        P, L, s, sl, cost = Pn, Ln, sn, sln, cost_n
        history.append(cost)
        small = abs(decrease) <= tol * max(cost, 1e-300)
        if (small and small_before) or float(np.max(np.abs(dx))) < tol:
            converged, message = True, "converged"
            break
        small_before = small
    if pb.n_free == 0:
        converged, message = True, "nothing to optimize"
    w = np.where(pb.robust_pose, robust_weight(s, robust, robust_scale), 1.0) if robust else np.ones_like(s)
    wl = np.where(pb.robust_lm, robust_weight(sl, robust, robust_scale), 1.0) if robust else np.ones_like(sl)
    return OptimizeResult(
        poses=P,
        landmarks=L,
        chi2=float(s.sum() + sl.sum()),
        cost=cost,
        initial_chi2=init_chi2,
        initial_cost=init_cost,
        iterations=it,
        converged=converged,
        history=np.asarray(history),
        weights=w,
        landmark_weights=wl,
        seconds=time.perf_counter() - t0,
        cpu_seconds=time.thread_time() - c0,
        method=method,
        robust=robust,
        message=message,
        fixed=graph.pose_ids[rows],
    )
