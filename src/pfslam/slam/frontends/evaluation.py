"""Accuracy of landmark SLAM runs against ground truth.

* :func:`first_pose_alignment` -- the SE(2) transform that puts the estimate's first pose (inside
  the ground truth's time span) on the ground truth at that time.  This is how a SLAM map is
  anchored: by the robot's first pose, not by a fit to the whole ground truth, so drift shows.
* :func:`trajectory_error` -- position errors of the aligned trajectory at its own times, the
  ground truth interpolated there (ATE as in Sturm et al., IROS 2012, sec. VI-B, without the
  least-squares alignment unless asked).
* :func:`landmark_error` -- each estimated landmark paired with the nearest true landmark after the
  alignment (one estimate per true landmark, the closest; the rest and the true landmarks left
  without an estimate are reported as unmatched).
* :func:`gps_error` -- RMS distance to GPS fixes after the least-squares SE(2) alignment
  (:func:`pfslam.eval.align_se2`, Umeyama 1991) at the GPS times, fixes farther than a threshold
  from the median offset treated as dropouts (iterated to a fixed point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.eval import align_se2
from pfslam.geometry import compose, inverse, transform_points, wrap_angle
from pfslam.slam.frontends.base import interpolate_poses

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "GPSError",
    "LandmarkError",
    "TrajectoryError",
    "first_pose_alignment",
    "gps_error",
    "landmark_error",
    "trajectory_error",
]


def _covered(t: Array, gt_t: Array) -> NDArray[np.bool_]:
    return (t >= gt_t[0]) & (t <= gt_t[-1])


def first_pose_alignment(t_est: ArrayLike, est: ArrayLike, gt_t: ArrayLike, gt: ArrayLike) -> Array:
    """Transform ``T (3,)`` with ``compose(T, est[k]) = gt(t_est[k])`` at the first ``k`` the ground
    truth covers.

    Parameters
    ----------
    t_est : array_like, shape (T,)
    est : array_like, shape (T, 3)
    gt_t : array_like, shape (G,)
    gt : array_like, shape (G, 3)

    Raises
    ------
    ValueError
        If no estimate time lies within the ground truth's span.
    """
    t = np.asarray(t_est, dtype=np.float64)
    e = np.asarray(est, dtype=np.float64)
    gt_t = np.asarray(gt_t, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if e.shape != (t.shape[0], 3) or g.shape != (gt_t.shape[0], 3):
        raise ValueError(
            f"first_pose_alignment: expected (T,), (T, 3), (G,), (G, 3); got {t.shape}, {e.shape}, "
            f"{gt_t.shape}, {g.shape}"
        )
    inside = np.flatnonzero(_covered(t, gt_t))
    if inside.size == 0:
        raise ValueError("first_pose_alignment: the ground truth does not cover the estimate")
    k = int(inside[0])
    gk = interpolate_poses(t[k : k + 1], gt_t, g)[0]
    # T ⊕ e_k = g_k  =>  T = g_k ⊕ ⊖e_k
    return compose(gk, inverse(e[k]))


@dataclass(frozen=True)
class TrajectoryError:
    """Position errors of an aligned trajectory.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Times compared (the estimate's, inside the ground truth's span).
    error_xy : ndarray, shape (K,)
    error_theta : ndarray, shape (K,)
    transform : ndarray, shape (3,)
        The alignment applied to the estimate.
    """

    t: Array
    error_xy: Array
    error_theta: Array
    transform: Array

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.error_xy**2))) if self.error_xy.size else float("nan")

    def summary(self) -> dict:
        e = self.error_xy
        h = np.degrees(np.abs(self.error_theta))
        has = e.size > 0
        nan = float("nan")
        return {
            "n": int(e.size),
            "ate_rmse": self.rmse,
            "ate_mean": float(e.mean()) if has else nan,
            "ate_max": float(e.max()) if has else nan,
            "heading_rmse_deg": float(np.sqrt(np.mean(h**2))) if has else nan,
            "transform": self.transform.tolist(),
        }


def trajectory_error(
    t_est: ArrayLike,
    est: ArrayLike,
    gt_t: ArrayLike,
    gt: ArrayLike,
    *,
    align: str = "first",
) -> TrajectoryError:
    """Errors of a trajectory against an interpolated ground truth.

    Parameters
    ----------
    t_est, est : array_like, shape (T,), (T, 3)
    gt_t, gt : array_like, shape (G,), (G, 3)
    align : {"first", "lsq", "none"}
        First-pose alignment (:func:`first_pose_alignment`), least-squares SE(2) alignment of all
        positions, or none.

    Returns
    -------
    TrajectoryError
    """
    t = np.asarray(t_est, dtype=np.float64)
    e = np.asarray(est, dtype=np.float64)
    gt_t = np.asarray(gt_t, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    inside = _covered(t, gt_t)
    ref = interpolate_poses(t[inside], gt_t, g)
    if align == "first":
        T = first_pose_alignment(t, e, gt_t, g)
    elif align == "lsq":
        T = align_se2(e[inside], ref) if inside.any() else np.zeros(3)
    elif align == "none":
        T = np.zeros(3)
    else:
        raise ValueError(f"trajectory_error: align must be 'first', 'lsq' or 'none', got {align!r}")
    a = compose(T, e[inside])
    return TrajectoryError(
        t=t[inside],
        error_xy=np.hypot(a[:, 0] - ref[:, 0], a[:, 1] - ref[:, 1]),
        error_theta=wrap_angle(a[:, 2] - ref[:, 2]),
        transform=T,
    )


@dataclass(frozen=True)
class LandmarkError:
    """Estimated landmarks paired with true ones.

    Attributes
    ----------
    pairs : ndarray of int64, shape (P, 2)
        ``(estimate index, true index)``.
    error : ndarray, shape (P,)
        Distances of the pairs [m].
    unmatched_estimates : ndarray of int64
        Estimates not paired (a closer estimate took their nearest true landmark, or farther than
        ``max_distance``).
    unmatched_truth : ndarray of int64
        True landmarks without an estimate.
    id_agreement : float
        Fraction of pairs whose estimate id equals the true id (NaN without ids).
    aligned : ndarray, shape (L, 2)
        The estimated landmarks after the alignment.
    """

    pairs: IntArray
    error: Array
    unmatched_estimates: IntArray
    unmatched_truth: IntArray
    id_agreement: float
    aligned: Array

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.error**2))) if self.error.size else float("nan")

    def summary(self) -> dict:
        return {
            "matched": int(self.pairs.shape[0]),
            "rmse": self.rmse,
            "max": float(self.error.max()) if self.error.size else float("nan"),
            "unmatched_estimates": int(self.unmatched_estimates.size),
            "unmatched_truth": int(self.unmatched_truth.size),
            "id_agreement": self.id_agreement,
        }


def landmark_error(
    landmarks: ArrayLike,
    truth: ArrayLike,
    *,
    transform: ArrayLike = (0.0, 0.0, 0.0),
    ids: ArrayLike | None = None,
    truth_ids: ArrayLike | None = None,
    max_distance: float = np.inf,
) -> LandmarkError:
    """Pair estimated landmarks ``(L, 2)`` with true ones ``(M, 2)`` by nearest neighbour.

    Parameters
    ----------
    landmarks : array_like, shape (L, 2)
    truth : array_like, shape (M, 2)
    transform : array_like, shape (3,)
        Applied to the estimates first (e.g. :func:`first_pose_alignment`).
    ids, truth_ids : array_like, shape (L,), (M,), optional
        Identities, to report how many pairs agree.
    max_distance : float
        Pairs farther apart are not made.
    """
    m = np.asarray(landmarks, dtype=np.float64).reshape(-1, 2)
    g = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    a = transform_points(np.asarray(transform, dtype=np.float64), m) if m.size else m.copy()
    L, M = a.shape[0], g.shape[0]
    if L == 0 or M == 0:
        none = np.zeros((0, 2), dtype=np.int64)
        return LandmarkError(none, np.zeros(0), np.arange(L), np.arange(M), float("nan"), a)
    d = np.hypot(a[:, None, 0] - g[None, :, 0], a[:, None, 1] - g[None, :, 1])
    nearest = np.argmin(d, axis=1)
    dist = d[np.arange(L), nearest]
    pairs = []
    taken = np.zeros(M, dtype=bool)
    for i in np.argsort(dist, kind="stable"):
        j = nearest[i]
        if taken[j] or dist[i] > max_distance:
            continue
        taken[j] = True
        pairs.append((int(i), int(j)))
    pairs_a = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    paired = np.zeros(L, dtype=bool)
    paired[pairs_a[:, 0]] = True
    agree = float("nan")
    if ids is not None and truth_ids is not None and pairs_a.size:
        ie = np.asarray(ids).reshape(-1)
        it = np.asarray(truth_ids).reshape(-1)
        agree = float(np.mean(ie[pairs_a[:, 0]] == it[pairs_a[:, 1]]))
    e = d[pairs_a[:, 0], pairs_a[:, 1]]
    return LandmarkError(pairs_a, e, np.flatnonzero(~paired), np.flatnonzero(~taken), agree, a)


@dataclass(frozen=True)
class GPSError:
    """Distances to GPS fixes after the least-squares alignment.

    Attributes
    ----------
    t : ndarray, shape (G,)
        GPS times compared.
    error : ndarray, shape (G,)
        Distance of each fix to the aligned estimate [m].
    inlier : ndarray of bool, shape (G,)
        Fixes used (not dropouts).
    transform : ndarray, shape (3,)
    aligned : ndarray, shape (G, 2)
        Estimated positions at the GPS times, aligned.
    """

    t: Array
    error: Array
    inlier: NDArray[np.bool_]
    transform: Array
    aligned: Array

    @property
    def rms(self) -> float:
        e = self.error[self.inlier]
        return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")

    def summary(self) -> dict:
        return {
            "fixes": int(self.t.size),
            "dropouts": int(np.sum(~self.inlier)),
            "rms": self.rms,
            "median": float(np.median(self.error[self.inlier])) if self.inlier.any() else float("nan"),
            "transform": self.transform.tolist(),
        }


def gps_error(
    t_est: ArrayLike,
    est: ArrayLike,
    gps_t: ArrayLike,
    gps_xy: ArrayLike,
    *,
    dropout: float = 5.0,
    iterations: int = 10,
) -> GPSError:
    """RMS distance to GPS after a least-squares SE(2) alignment, with dropouts.

    The estimate is interpolated at the GPS times (inside its span).  Alignment, then the fixes
    farther than ``dropout`` metres from the median offset (the componentwise median of ``gps -
    aligned``) are dropouts; the alignment is redone without them until the set is stable.

    Parameters
    ----------
    t_est, est : array_like, shape (T,), (T, 3)
    gps_t, gps_xy : array_like, shape (G,), (G, 2)
    dropout : float
    iterations : int
    """
    t = np.asarray(t_est, dtype=np.float64)
    e = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gps_t, dtype=np.float64)
    gx = np.asarray(gps_xy, dtype=np.float64)
    if gx.shape != (gt.shape[0], 2):
        raise ValueError(f"gps_error: gps_xy must have shape ({gt.shape[0]}, 2), got {gx.shape}")
    inside = (gt >= t[0]) & (gt <= t[-1])
    gt, gx = gt[inside], gx[inside]
    p = interpolate_poses(gt, t, e)[:, :2]
    inl = np.ones(gt.shape[0], dtype=bool)
    T = np.zeros(3)
    for _ in range(max(int(iterations), 1)):
        T = align_se2(p[inl], gx[inl])
        a = transform_points(T, p)
        off = gx - a
        med = np.median(off[inl], axis=0)
        new = np.hypot(off[:, 0] - med[0], off[:, 1] - med[1]) <= dropout
        if np.array_equal(new, inl) or new.sum() < 2:
            break
        inl = new
    a = transform_points(T, p)
    err = np.hypot(gx[:, 0] - a[:, 0], gx[:, 1] - a[:, 1])
    return GPSError(gt, err, inl, T, a)
