"""Data association for landmark SLAM: Mahalanobis gating, nearest neighbour / maximum likelihood,
and joint compatibility branch and bound (JCBB).

* **Gating and ML** (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 7.5.2 and Table 10.2;
  Bar-Shalom & Fortmann 1988): a measurement ``i`` and a landmark ``j`` are *individually
  compatible* when the Mahalanobis distance ``d2_ij = nu_ij^T S_ij^-1 nu_ij`` of the innovation is
  below a chi-square quantile.  :func:`nearest_neighbor` pairs measurements with landmarks greedily
  by increasing cost (``d2``, or ``d2 + log det S`` for maximum likelihood), each landmark used at
  most once per scan.
* **JCBB** (Neira & Tardós, "Data association in stochastic mapping using the joint compatibility
  test", IEEE T-RA 17(6), 2001): among all hypotheses that pair measurements with individually
  compatible landmarks, find the one with the most pairings whose *joint* innovation passes the
  chi-square test with ``m * pairings`` degrees of freedom (ties: the lower joint NIS).  The joint
  innovation covariance accounts for the correlation of all paired landmarks with the pose and with
  each other, which is what rejects the spurious pairings that individual gating accepts in
  clutter.  Depth-first branch and bound over measurements; a branch that leaves a measurement
  unpaired is explored only while it can still beat the best hypothesis.

Conventions: innovations ``nu (K, M, m)`` for ``K`` measurements and ``M`` candidate landmarks,
``m`` the measurement dimension (2 for range-bearing; angle components already wrapped).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["JCBBResult", "chi2_gate", "jcbb", "mahalanobis_sq", "nearest_neighbor"]


def chi2_gate(probability: float, dof: int = 2) -> float:
    """The ``probability`` quantile of ``chi2(dof)``: a gate that keeps that share of true pairings."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"chi2_gate: probability must be in (0, 1), got {probability}")
    return float(chi2.ppf(probability, dof))


def mahalanobis_sq(nu: ArrayLike, S: ArrayLike) -> tuple[Array, Array]:
    """Squared Mahalanobis distances and log-determinants of innovations.

    Parameters
    ----------
    nu : array_like, shape (..., m)
    S : array_like, shape (..., m, m)
        Innovation covariances (positive definite); leading axes broadcast with ``nu``'s.

    Returns
    -------
    d2 : ndarray, shape (...)
        ``nu^T S^-1 nu``.
    logdet : ndarray, shape (...)
        ``log det S``.
    """
    v = np.asarray(nu, dtype=np.float64)
    C = np.asarray(S, dtype=np.float64)
    if v.ndim < 1 or C.shape[-2:] != (v.shape[-1], v.shape[-1]):
        raise ValueError(f"mahalanobis_sq: nu (..., m) and S (..., m, m) do not fit: {v.shape}, {C.shape}")
    L = np.linalg.cholesky(C)
    shape = np.broadcast_shapes(v.shape, C.shape[:-1])
    y = np.linalg.solve(np.broadcast_to(L, shape + (v.shape[-1],)), np.broadcast_to(v, shape)[..., None])
    d2 = np.sum(y[..., 0] ** 2, axis=-1)
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    return d2, np.broadcast_to(logdet, d2.shape).copy()


def nearest_neighbor(cost: ArrayLike, *, exclusive: bool = True) -> IntArray:
    """Greedy assignment of measurements to landmarks by increasing cost.

    Parameters
    ----------
    cost : array_like, shape (K, M)
        Cost of pairing measurement ``i`` with landmark ``j``; ``inf`` (or NaN) where the pair is
        not allowed (outside the gate).  Use ``d2`` for nearest neighbour or ``d2 + log det S`` for
        maximum likelihood.
    exclusive : bool
        Each landmark is paired with at most one measurement (the cheapest); otherwise every
        measurement simply takes its cheapest landmark.

    Returns
    -------
    ndarray of int64, shape (K,)
        Landmark index of each measurement, ``-1`` where none is allowed.
    """
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"nearest_neighbor: cost must have shape (K, M), got {c.shape}")
    K, M = c.shape
    out = np.full(K, -1, dtype=np.int64)
    if K == 0 or M == 0:
        return out
    c = np.where(np.isfinite(c), c, np.inf)
    if not exclusive:
        j = np.argmin(c, axis=1)
        ok = np.isfinite(c[np.arange(K), j])
        out[ok] = j[ok]
        return out
    flat = np.argsort(c, axis=None, kind="stable")
    used_i = np.zeros(K, dtype=bool)
    used_j = np.zeros(M, dtype=bool)
    for f in flat:
        i, j = divmod(int(f), M)
        if not np.isfinite(c[i, j]):
            break
        if used_i[i] or used_j[j]:
            continue
        out[i] = j
        used_i[i] = True
        used_j[j] = True
    return out


@dataclass(frozen=True)
class JCBBResult:
    """Outcome of :func:`jcbb`.

    Attributes
    ----------
    assignment : ndarray of int64, shape (K,)
        Candidate landmark index per measurement, ``-1`` unpaired.
    pairings : int
    nis : float
        Joint NIS of the hypothesis (0 for the empty one).
    nodes : int
        Hypotheses tested.
    truncated : bool
        The node budget ran out; the best hypothesis found so far is returned.
    """

    assignment: IntArray
    pairings: int
    nis: float
    nodes: int
    truncated: bool


def jcbb(
    nu: ArrayLike,
    H_pose: ArrayLike,
    H_landmark: ArrayLike,
    P_pose: ArrayLike,
    P_pose_landmark: ArrayLike,
    P_landmark: ArrayLike,
    R: ArrayLike,
    *,
    compatible: ArrayLike | None = None,
    individual_gate: float | None = None,
    alpha: float = 0.01,
    max_nodes: int = 20000,
) -> JCBBResult:
    """Joint compatibility branch and bound (Neira & Tardós 2001).

    The state shared by the hypotheses is the pose (dimension ``d``) and ``M`` candidate landmarks
    (dimension ``l`` each); measurement ``i`` of landmark ``j`` has innovation ``nu[i, j]`` and
    Jacobians ``H_pose[i, j]`` (w.r.t. the pose) and ``H_landmark[i, j]`` (w.r.t. landmark ``j``).

    Parameters
    ----------
    nu : array_like, shape (K, M, m)
    H_pose : array_like, shape (K, M, m, d)
    H_landmark : array_like, shape (K, M, m, l)
    P_pose : array_like, shape (d, d)
    P_pose_landmark : array_like, shape (M, d, l)
        Cross covariances of the pose with each candidate landmark.
    P_landmark : array_like, shape (M, M, l, l)
        Covariances between candidate landmarks (``[j, j]`` their own).
    R : array_like, shape (K, m, m)
        Measurement noise covariances.
    compatible : array_like of bool, shape (K, M), optional
        Individually compatible pairs.  Default: ``d2 < individual_gate``.
    individual_gate : float, optional
        Gate of the individual test (default ``chi2_gate(1 - alpha, m)``).
    alpha : float
        Significance of the joint test: a hypothesis of ``p`` pairings is jointly compatible when its
        NIS is below ``chi2.ppf(1 - alpha, m p)``.
    max_nodes : int
        Budget of hypotheses tested (the search is exponential in the worst case).

    Returns
    -------
    JCBBResult
    """
    v = np.asarray(nu, dtype=np.float64)
    if v.ndim != 3:
        raise ValueError(f"jcbb: nu must have shape (K, M, m), got {v.shape}")
    K, M, m = v.shape
    Hp = np.asarray(H_pose, dtype=np.float64)
    Hl = np.asarray(H_landmark, dtype=np.float64)
    Pp = np.asarray(P_pose, dtype=np.float64)
    d = Pp.shape[0]
    if Hp.ndim != 4 or Hp.shape[:3] != (K, M, m) or Pp.shape != (d, d) or Hp.shape[3] != d:
        raise ValueError(f"jcbb: H_pose must be (K, M, m, d) = ({K}, {M}, {m}, {d}), got {Hp.shape}")
    lsz = Hl.shape[-1] if Hl.ndim == 4 else -1
    if Hl.shape != (K, M, m, lsz):
        raise ValueError(f"jcbb: H_landmark must be (K, M, m, l), got {Hl.shape}")
    Ppl = np.asarray(P_pose_landmark, dtype=np.float64)
    Pll = np.asarray(P_landmark, dtype=np.float64)
    if Ppl.shape != (M, d, lsz) or Pll.shape != (M, M, lsz, lsz):
        raise ValueError(
            f"jcbb: P_pose_landmark must be ({M}, {d}, {lsz}) and P_landmark ({M}, {M}, {lsz}, {lsz}); "
            f"got {Ppl.shape}, {Pll.shape}"
        )
    RR = np.asarray(R, dtype=np.float64)
    if RR.shape != (K, m, m):
        raise ValueError(f"jcbb: R must have shape ({K}, {m}, {m}), got {RR.shape}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"jcbb: alpha must be in (0, 1), got {alpha}")
    empty = JCBBResult(np.full(K, -1, dtype=np.int64), 0, 0.0, 0, False)
    if K == 0 or M == 0:
        return empty

    # Covariance of the stacked (pose, landmark 0, ..., landmark M-1).
    n = d + lsz * M
    P = np.empty((n, n))
    P[:d, :d] = Pp
    P[:d, d:] = Ppl.transpose(1, 0, 2).reshape(d, lsz * M)
    P[d:, :d] = P[:d, d:].T
    P[d:, d:] = Pll.transpose(0, 2, 1, 3).reshape(lsz * M, lsz * M)
    # Full Jacobian rows of each pair: (K, M, m, n).
    if compatible is None:
        S_ind = (
            Hp @ Pp @ np.swapaxes(Hp, -1, -2)
            + Hp @ Ppl[None] @ np.swapaxes(Hl, -1, -2)
            + Hl @ np.swapaxes(Ppl, -1, -2)[None] @ np.swapaxes(Hp, -1, -2)
            + Hl @ Pll[np.arange(M), np.arange(M)][None] @ np.swapaxes(Hl, -1, -2)
            + RR[:, None]
        )
        d2, _ = mahalanobis_sq(v, S_ind)
        gate = chi2_gate(1.0 - alpha, m) if individual_gate is None else float(individual_gate)
        comp = d2 < gate
        order_key = d2
    else:
        comp = np.asarray(compatible, dtype=bool)
        if comp.shape != (K, M):
            raise ValueError(f"jcbb: compatible must have shape ({K}, {M}), got {comp.shape}")
        order_key = np.zeros((K, M))
    cand = [[int(j) for j in np.argsort(order_key[i], kind="stable") if comp[i, j]] for i in range(K)]
    thresholds = chi2.ppf(1.0 - alpha, m * np.arange(1, K + 1))

    def joint_nis(pairs: list[tuple[int, int]]) -> float:
        p = len(pairs)
        Hj = np.zeros((m * p, n))
        nuj = np.empty(m * p)
        Rj = np.zeros((m * p, m * p))
        for k, (i, j) in enumerate(pairs):
            r = slice(m * k, m * (k + 1))
            Hj[r, :d] = Hp[i, j]
            Hj[r, d + lsz * j : d + lsz * (j + 1)] = Hl[i, j]
            nuj[r] = v[i, j]
            Rj[r, r] = RR[i]
        S = Hj @ P @ Hj.T + Rj
        try:
            c = np.linalg.cholesky(0.5 * (S + S.T))
        except np.linalg.LinAlgError:
            return np.inf
        y = np.linalg.solve(c, nuj)
        return float(y @ y)

    best: dict = {"pairs": [], "nis": 0.0, "count": 0}
    state = {"nodes": 0, "truncated": False}
    used = np.zeros(M, dtype=bool)

    def rec(i: int, pairs: list[tuple[int, int]], nis_now: float) -> None:
        if state["nodes"] >= max_nodes:
            state["truncated"] = True
            return
        if i == K:
            c = len(pairs)
            if c > best["count"] or (c == best["count"] and c > 0 and nis_now < best["nis"]):
                best.update(pairs=list(pairs), nis=nis_now, count=c)
            return
        if len(pairs) + (K - i) < best["count"]:
            return
        for j in cand[i]:
            if used[j]:
                continue
            state["nodes"] += 1
            trial = [*pairs, (i, j)]
            nis_t = joint_nis(trial)
            if nis_t < thresholds[len(trial) - 1]:
                used[j] = True
                rec(i + 1, trial, nis_t)
                used[j] = False
            if state["truncated"]:
                return
        if len(pairs) + (K - i - 1) > best["count"]:
            rec(i + 1, pairs, nis_now)

    rec(0, [], 0.0)
    out = np.full(K, -1, dtype=np.int64)
    for i, j in best["pairs"]:
        out[i] = j
    return JCBBResult(
        out, int(best["count"]), float(best["nis"]), int(state["nodes"]), bool(state["truncated"])
    )
