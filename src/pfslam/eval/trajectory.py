"""Trajectory error against a reference: timestamp association, ATE and RPE.

* **Association** pairs estimated and reference poses whose timestamps differ by at most ``tol``
  (one-to-one, closest pairs first, as the ``associate.py`` tool of the TUM RGB-D benchmark,
  Sturm et al., IROS 2012, sec. VI).
* **Absolute trajectory error** (ATE; Sturm et al. 2012, sec. VI-B): the position error of each
  associated pose after an optional rigid alignment of the estimate onto the reference.  The
  alignment is the closed-form least-squares rigid transform of Umeyama (IEEE PAMI 13(4), 1991)
  restricted to SE(2) and without scale: the rotation angle is ``atan2(sum(q x p), sum(q . p))`` of
  the centred positions and the translation maps the centroids onto each other.
* **Relative pose error** (RPE; Sturm et al. 2012, sec. VI-A; Geiger et al., CVPR 2012, for the
  distance-based variant): for pose pairs ``(i, j)`` a fixed distance, time or number of frames apart,
  ``E = (⊖r_i ⊕ r_j)⁻¹ ⊕ (⊖x_i ⊕ x_j)``, reported as translational ``|E_xy|`` and rotational
  ``|E_theta|`` errors.  RPE needs no alignment.

Poses are ``(T, 3)`` float64 arrays ``(x, y, theta)`` (``docs/design.md``); timestamps ``(T,)`` seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import between, compose, inverse, wrap_angle

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "ATEResult",
    "RPEResult",
    "align_se2",
    "associate",
    "ate",
    "nearest_indices",
    "rpe",
]

#: Slack added to every timestamp tolerance: float64 holds a timestamp of ~1e9 s only to ~1.2e-7 s,
#: so a difference of exactly ``tol`` in the files may come out a few 1e-7 s larger.
_TIME_SLACK = 1e-6


def _as_times(t: ArrayLike, name: str) -> Array:
    a = np.asarray(t, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected timestamps of shape (T,), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: timestamps must be finite")
    return a


def _as_poses(p: ArrayLike, name: str, n: int | None = None) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected poses of shape (T, 3), got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name}: {a.shape[0]} poses for {n} timestamps")
    return a


def _check_tol(tol: float) -> float:
    tol = float(tol)
    if not tol >= 0.0:
        raise ValueError(f"tol must be >= 0 seconds, got {tol}")
    return tol


def nearest_indices(timestamps: ArrayLike, query: ArrayLike, tol: float = 1e-3) -> IntArray:
    """Index of the timestamp nearest to each query time, ``-1`` where none is within ``tol``.

    Binary search on the sorted timestamps, ``O((T + Q) log T)``.

    Parameters
    ----------
    timestamps : array_like, shape (T,)
        Need not be sorted.
    query : array_like, shape (Q,)
    tol : float
        Largest accepted ``|timestamps[k] - query[q]|`` in seconds (plus a slack of 1 µs for the
        rounding of large timestamps).

    Returns
    -------
    ndarray of int64, shape (Q,)
        Indices into ``timestamps``; ties go to the earlier timestamp.
    """
    ts = _as_times(timestamps, "timestamps")
    q = _as_times(query, "query")
    tol = _check_tol(tol)
    out = np.full(q.shape[0], -1, dtype=np.int64)
    if ts.shape[0] == 0 or q.shape[0] == 0:
        return out
    order = np.argsort(ts, kind="stable")
    sorted_t = ts[order]
    k = np.searchsorted(sorted_t, q, side="left")
    lo = np.clip(k - 1, 0, ts.shape[0] - 1)
    hi = np.clip(k, 0, ts.shape[0] - 1)
    d_lo = np.abs(q - sorted_t[lo])
    d_hi = np.abs(sorted_t[hi] - q)
    pick = np.where(d_hi < d_lo, hi, lo)
    d = np.minimum(d_lo, d_hi)
    ok = d <= tol + _TIME_SLACK
    out[ok] = order[pick[ok]]
    return out


def associate(t_est: ArrayLike, t_ref: ArrayLike, tol: float = 1e-3) -> tuple[IntArray, IntArray]:
    """One-to-one association of two timestamp sequences.

    Candidate pairs are each estimate time with its two neighbours in the reference times; those
    within ``tol`` are accepted greedily, smallest time difference first, each index used at most
    once (TUM's ``associate.py`` does the same over all pairs within ``tol``; the results agree
    whenever ``tol`` is below half the reference sampling interval).

    Parameters
    ----------
    t_est : array_like, shape (N,)
    t_ref : array_like, shape (M,)
    tol : float
        Largest accepted time difference in seconds (plus 1 µs slack).

    Returns
    -------
    idx_est, idx_ref : ndarray of int64, shape (K,)
        Matched indices, ordered by ``t_est``; ``K <= min(N, M)``.
    """
    te = _as_times(t_est, "t_est")
    tr = _as_times(t_ref, "t_ref")
    tol = _check_tol(tol)
    empty = np.zeros(0, dtype=np.int64)
    if te.shape[0] == 0 or tr.shape[0] == 0:
        return empty, empty.copy()
    order = np.argsort(tr, kind="stable")
    sorted_t = tr[order]
    k = np.searchsorted(sorted_t, te, side="left")
    cand_e = np.concatenate([np.arange(te.shape[0]), np.arange(te.shape[0])])
    cand_r = np.concatenate([np.clip(k - 1, 0, tr.shape[0] - 1), np.clip(k, 0, tr.shape[0] - 1)])
    dt = np.abs(te[cand_e] - sorted_t[cand_r])
    keep = dt <= tol + _TIME_SLACK
    cand_e, cand_r, dt = cand_e[keep], cand_r[keep], dt[keep]
    rank = np.lexsort((cand_r, cand_e, dt))
    used_e = np.zeros(te.shape[0], dtype=bool)
    used_r = np.zeros(tr.shape[0], dtype=bool)
    pairs_e: list[int] = []
    pairs_r: list[int] = []
    for c in rank:
        e, r = cand_e[c], cand_r[c]
        if used_e[e] or used_r[r]:
            continue
        used_e[e] = True
        used_r[r] = True
        pairs_e.append(int(e))
        pairs_r.append(int(r))
    ie = np.asarray(pairs_e, dtype=np.int64)
    ir = order[np.asarray(pairs_r, dtype=np.int64)] if pairs_r else empty.copy()
    s = np.argsort(te[ie], kind="stable") if ie.shape[0] else empty
    return ie[s], ir[s].astype(np.int64)


def align_se2(source: ArrayLike, target: ArrayLike) -> Array:
    """Closed-form least-squares SE(2) transform mapping ``source`` positions onto ``target``.

    Minimizes ``sum_k |R p_k + t - q_k|^2`` (Umeyama 1991 in 2-D, no scale).

    Parameters
    ----------
    source, target : array_like, shape (K, 2) or (K, 3)
        Positions (or poses; only the first two columns are used), ``K >= 2`` (``K == 1`` gives a
        pure translation).

    Returns
    -------
    ndarray, shape (3,)
        The transform ``T = (tx, ty, phi)``; ``compose(T, source_pose)`` is the aligned pose.
    """
    p = np.asarray(source, dtype=np.float64)
    q = np.asarray(target, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"source: expected shape (K, 2) or (K, 3), got {p.shape}")
    if q.ndim != 2 or q.shape[1] not in (2, 3) or q.shape[0] != p.shape[0]:
        raise ValueError(f"target: expected shape ({p.shape[0]}, 2 or 3), got {q.shape}")
    if p.shape[0] == 0:
        raise ValueError("align_se2: need at least one pair of positions")
    p = p[:, :2]
    q = q[:, :2]
    pm = p.mean(axis=0)
    qm = q.mean(axis=0)
    pc = p - pm
    qc = q - qm
    dot = np.sum(pc[:, 0] * qc[:, 0] + pc[:, 1] * qc[:, 1])
    cross = np.sum(pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0])
    phi = float(np.arctan2(cross, dot)) if (dot != 0.0 or cross != 0.0) else 0.0
    c, s = np.cos(phi), np.sin(phi)
    t = qm - np.array([c * pm[0] - s * pm[1], s * pm[0] + c * pm[1]])
    return np.array([t[0], t[1], wrap_angle(phi)])


@dataclass(frozen=True)
class ATEResult:
    """Absolute trajectory error of one estimate.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Timestamps of the associated estimate poses.
    estimate : ndarray, shape (K, 3)
        Associated estimate poses, aligned when ``aligned``.
    reference : ndarray, shape (K, 3)
        Associated reference poses.
    error_xy : ndarray, shape (K,)
        Position errors ``|p_est - p_ref|`` in metres.
    error_theta : ndarray, shape (K,)
        Signed heading errors ``theta_est - theta_ref`` wrapped to ``[-pi, pi)``, radians.
    transform : ndarray, shape (3,)
        The alignment applied to the estimate (zeros without alignment).
    aligned : bool
    unmatched : int
        Estimate poses without a reference pose within the tolerance.
    """

    t: Array
    estimate: Array
    reference: Array
    error_xy: Array
    error_theta: Array
    transform: Array
    aligned: bool
    unmatched: int

    @property
    def n(self) -> int:
        return int(self.error_xy.shape[0])

    def summary(self) -> dict[str, float | int]:
        """``n``, ``unmatched``, ``ate_rmse``, ``ate_mean``, ``ate_median``, ``ate_std``, ``ate_max`` [m],
        ``heading_rmse_deg``, ``heading_mean_deg``, ``heading_max_deg`` [deg] (of ``|error_theta|``)."""
        e = self.error_xy
        h = np.degrees(np.abs(self.error_theta))
        nan = float("nan")
        has = self.n > 0
        return {
            "n": self.n,
            "unmatched": int(self.unmatched),
            "ate_rmse": float(np.sqrt(np.mean(e**2))) if has else nan,
            "ate_mean": float(np.mean(e)) if has else nan,
            "ate_median": float(np.median(e)) if has else nan,
            "ate_std": float(np.std(e)) if has else nan,
            "ate_max": float(np.max(e)) if has else nan,
            "heading_rmse_deg": float(np.sqrt(np.mean(h**2))) if has else nan,
            "heading_mean_deg": float(np.mean(h)) if has else nan,
            "heading_max_deg": float(np.max(h)) if has else nan,
        }


def _matched(t_est, est, t_ref, ref, tol):
    te = _as_times(t_est, "t_est")
    x = _as_poses(est, "est", te.shape[0])
    tr = _as_times(t_ref, "t_ref")
    r = _as_poses(ref, "ref", tr.shape[0])
    ie, ir = associate(te, tr, tol)
    return te, x, r, ie, ir


def ate(
    t_est: ArrayLike,
    est: ArrayLike,
    t_ref: ArrayLike,
    ref: ArrayLike,
    *,
    align: bool = True,
    tol: float = 1e-3,
) -> ATEResult:
    """Absolute trajectory error, with optional SE(2) alignment of the estimate onto the reference.

    Parameters
    ----------
    t_est : array_like, shape (N,)
    est : array_like, shape (N, 3)
        Estimated poses.
    t_ref : array_like, shape (M,)
    ref : array_like, shape (M, 3)
        Reference (ground-truth) poses.
    align : bool
        Align the associated estimate positions onto the reference with :func:`align_se2` first.
    tol : float
        Timestamp tolerance of :func:`associate`, seconds.

    Returns
    -------
    ATEResult
    """
    te, x, r, ie, ir = _matched(t_est, est, t_ref, ref, tol)
    xe = x[ie]
    xr = r[ir]
    transform = np.zeros(3)
    if align and ie.shape[0] > 0:
        transform = align_se2(xe, xr)
        xe = compose(transform, xe)
    err_xy = np.hypot(xe[:, 0] - xr[:, 0], xe[:, 1] - xr[:, 1])
    err_th = wrap_angle(xe[:, 2] - xr[:, 2])
    return ATEResult(
        t=te[ie],
        estimate=xe,
        reference=xr,
        error_xy=err_xy,
        error_theta=err_th,
        transform=transform,
        aligned=bool(align),
        unmatched=int(te.shape[0] - ie.shape[0]),
    )


@dataclass(frozen=True)
class RPEResult:
    """Relative pose error over pairs ``(i, j)`` of associated poses.

    Attributes
    ----------
    i, j : ndarray of int64, shape (P,)
        Pair ends as indices into ``t`` (the associated poses, in time order).
    t : ndarray, shape (K,)
        Timestamps of the associated estimate poses.
    error : ndarray, shape (P, 3)
        ``E = (⊖r_i ⊕ r_j)⁻¹ ⊕ (⊖x_i ⊕ x_j)`` per pair.
    trans : ndarray, shape (P,)
        ``|E_xy|`` in metres.
    rot : ndarray, shape (P,)
        ``|E_theta|`` in radians.
    delta : float
    unit : str
        ``"m"`` (distance travelled along the reference), ``"s"`` or ``"frames"``.
    """

    i: IntArray
    j: IntArray
    t: Array
    error: Array
    trans: Array
    rot: Array
    delta: float
    unit: str

    @property
    def n(self) -> int:
        return int(self.trans.shape[0])

    def summary(self) -> dict[str, float | int | str]:
        """``n``, ``delta``, ``unit``, ``trans_rmse``, ``trans_mean``, ``trans_max`` [m],
        ``rot_rmse_deg``, ``rot_mean_deg``, ``rot_max_deg`` [deg]."""
        nan = float("nan")
        has = self.n > 0
        rd = np.degrees(self.rot)
        return {
            "n": self.n,
            "delta": float(self.delta),
            "unit": self.unit,
            "trans_rmse": float(np.sqrt(np.mean(self.trans**2))) if has else nan,
            "trans_mean": float(np.mean(self.trans)) if has else nan,
            "trans_max": float(np.max(self.trans)) if has else nan,
            "rot_rmse_deg": float(np.sqrt(np.mean(rd**2))) if has else nan,
            "rot_mean_deg": float(np.mean(rd)) if has else nan,
            "rot_max_deg": float(np.max(rd)) if has else nan,
        }


def rpe(
    t_est: ArrayLike,
    est: ArrayLike,
    t_ref: ArrayLike,
    ref: ArrayLike,
    *,
    delta: float,
    unit: str = "m",
    tol: float = 1e-3,
) -> RPEResult:
    """Relative pose error over a fixed distance, time window or number of frames.

    For every associated pose ``i`` the partner ``j`` is the first later associated pose with
    ``s_j - s_i >= delta``, where ``s`` is the path length along the reference (``unit="m"``), the
    time (``unit="s"``) or the index (``unit="frames"``, ``delta`` an integer).  Poses without a
    partner are skipped.

    Parameters
    ----------
    t_est : array_like, shape (N,)
    est : array_like, shape (N, 3)
    t_ref : array_like, shape (M,)
    ref : array_like, shape (M, 3)
    delta : float
        Window length, > 0, in ``unit``.
    unit : {"m", "s", "frames"}
    tol : float
        Timestamp tolerance of :func:`associate`, seconds.

    Returns
    -------
    RPEResult
    """
    if unit not in ("m", "s", "frames"):
        raise ValueError(f"unit must be 'm', 's' or 'frames', got {unit!r}")
    delta = float(delta)
    if not delta > 0.0:
        raise ValueError(f"delta must be > 0, got {delta}")
    if unit == "frames" and delta != int(delta):
        raise ValueError(f"delta must be an integer number of frames, got {delta}")
    te, x, r, ie, ir = _matched(t_est, est, t_ref, ref, tol)
    xe = x[ie]
    xr = r[ir]
    t = te[ie]
    k = xe.shape[0]
    if unit == "m":
        steps = np.hypot(np.diff(xr[:, 0]), np.diff(xr[:, 1]))
        s = np.concatenate([[0.0], np.cumsum(steps)])
    elif unit == "s":
        s = t - (t[0] if k else 0.0)
    else:
        s = np.arange(k, dtype=np.float64)
    i = np.arange(k, dtype=np.int64)
    # a hair of slack so that e.g. exactly 1.0 m (summed in floating point) counts as 1.0 m
    j = np.searchsorted(s, s + delta - 1e-9 * max(1.0, delta), side="left").astype(np.int64)
    ok = j < k
    i, j = i[ok], j[ok]
    d_est = between(xe[i], xe[j])
    d_ref = between(xr[i], xr[j])
    err = compose(inverse(d_ref), d_est) if i.shape[0] else np.zeros((0, 3))
    return RPEResult(
        i=i,
        j=j,
        t=t,
        error=err,
        trans=np.hypot(err[:, 0], err[:, 1]),
        rot=np.abs(err[:, 2]),
        delta=delta,
        unit=unit,
    )
