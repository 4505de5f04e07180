"""Relation-based error of a SLAM trajectory (Kümmerle et al., "On measuring the accuracy of SLAM
algorithms", Autonomous Robots 27(4), 2009, sec. 3 and 4).

The metric compares *relative* motions instead of absolute poses, so it needs no global alignment and
does not punish an early rotational error for the rest of the run.  A relation
``(t1, t2, δ*)`` holds the true pose at ``t2`` in the frame of the true pose at ``t1``.  With the
estimated poses ``x(t1)`` and ``x(t2)``

.. math::

    δ = x(t_1)^{-1} ⊕ x(t_2), \\qquad e = δ^{*-1} ⊕ δ,

and the translational error is ``|e_xy|`` (metres), the rotational error ``|e_θ|`` (``e_θ`` wrapped to
``[-π, π)``).  The paper's ``ε(δ) = 1/N Σ trans(δ ⊖ δ*)² + rot(δ ⊖ δ*)²`` is reported as its two
parts, ``trans_sq_mean`` [m²] and ``rot_sq_mean`` [deg²], beside the mean, standard deviation and
maximum of the absolute errors.  The norms do not depend on the order in which ``δ`` and ``δ*`` are
composed (``|δ*⁻¹ ⊕ δ|_xy = |t - t*|`` in the frame of ``x(t1)``).

Matching.  Each relation end is matched to the trajectory timestamp nearest to it, within ``tol``
(1 ms by default, the rule of the data sets in ``../shared/datasets/README.md``), by binary search
on the sorted timestamps.  Relations with an unmatched end are counted in ``unmatched`` and left
out of the statistics.

Trajectories passed to eval must carry a pose for **every scan** of the log (the relation ends are
scan timestamps).  SLAM and localization outputs do so by chaining the poses between filter updates
by odometry from the last corrected pose (``docs/design.md``, "Files"); a trajectory with poses only
at the updates leaves most relations unmatched and is not comparable with the published figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.eval.trajectory import nearest_indices
from pfslam.geometry import between, compose, inverse

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["RelationError", "relation_error"]


@dataclass(frozen=True)
class RelationError:
    """Per-relation errors of one trajectory and their statistics.

    Attributes
    ----------
    index : ndarray of int64, shape (R,)
        Positions of the matched relations in the input relations.
    t1, t2 : ndarray, shape (R,)
        Timestamps of the matched relations (as given in the relations).
    i1, i2 : ndarray of int64, shape (R,)
        Indices of the matched trajectory poses.
    error : ndarray, shape (R, 3)
        ``e = δ*⁻¹ ⊕ δ`` per matched relation.
    trans : ndarray, shape (R,)
        ``|e_xy|`` in metres.
    rot : ndarray, shape (R,)
        ``|e_θ|`` in radians.
    unmatched : int
        Relations with at least one end not within ``tol`` of a trajectory timestamp.
    tol : float
        The matching tolerance used, seconds.
    """

    index: IntArray
    t1: Array
    t2: Array
    i1: IntArray
    i2: IntArray
    error: Array
    trans: Array
    rot: Array
    unmatched: int
    tol: float

    @property
    def n(self) -> int:
        """Number of matched relations."""
        return int(self.trans.shape[0])

    def summary(self) -> dict[str, float | int]:
        """Statistics of the matched relations.

        Returns
        -------
        dict
            ``n``, ``unmatched`` (counts); ``trans_mean``, ``trans_std``, ``trans_max`` [m] and
            ``trans_sq_mean`` [m²] of ``|e_xy|``; ``rot_mean_deg``, ``rot_std_deg``, ``rot_max_deg``
            [deg] and ``rot_sq_mean`` [deg²] of ``|e_θ|``.  Standard deviations are population ones
            (``ddof=0``).  With no matched relation the statistics are NaN.
        """
        nan = float("nan")
        has = self.n > 0
        tr = self.trans
        rd = np.degrees(self.rot)
        return {
            "n": self.n,
            "unmatched": int(self.unmatched),
            "trans_mean": float(np.mean(tr)) if has else nan,
            "trans_std": float(np.std(tr)) if has else nan,
            "trans_max": float(np.max(tr)) if has else nan,
            "trans_sq_mean": float(np.mean(tr**2)) if has else nan,
            "rot_mean_deg": float(np.mean(rd)) if has else nan,
            "rot_std_deg": float(np.std(rd)) if has else nan,
            "rot_max_deg": float(np.max(rd)) if has else nan,
            "rot_sq_mean": float(np.mean(rd**2)) if has else nan,
        }


def _relation_arrays(relations: Any) -> tuple[Array, Array, Array]:
    if hasattr(relations, "t1") and hasattr(relations, "t2") and hasattr(relations, "delta"):
        t1, t2, delta = relations.t1, relations.t2, relations.delta
    else:
        try:
            t1, t2, delta = relations
        except (TypeError, ValueError):
            raise ValueError(
                "relations: expected an object with t1, t2, delta (pfslam.datasets.relations.Relations) "
                "or a tuple (t1, t2, delta)"
            ) from None
    t1 = np.asarray(t1, dtype=np.float64)
    t2 = np.asarray(t2, dtype=np.float64)
    delta = np.asarray(delta, dtype=np.float64)
    if t1.ndim != 1 or t2.shape != t1.shape:
        raise ValueError(f"relations: t1 {t1.shape} and t2 {t2.shape} must both have shape (R,)")
    if delta.shape != (t1.shape[0], 3):
        raise ValueError(f"relations: delta must have shape ({t1.shape[0]}, 3), got {delta.shape}")
    return t1, t2, delta


def relation_error(
    timestamps: ArrayLike,
    poses: ArrayLike,
    relations: Any,
    tol: float = 1e-3,
) -> RelationError:
    """Relation error of a trajectory (Kümmerle et al. 2009).

    Parameters
    ----------
    timestamps : array_like, shape (T,)
        Trajectory timestamps in seconds (need not be sorted).  One per scan of the log.
    poses : array_like, shape (T, 3)
        Trajectory poses ``(x, y, theta)``.
    relations : Relations or tuple
        ``pfslam.datasets.relations.Relations`` (attributes ``t1 (R,)``, ``t2 (R,)``, ``delta (R, 3)``)
        or a tuple ``(t1, t2, delta)`` of arrays of those shapes.
    tol : float
        A relation end matches the nearest trajectory timestamp within ``tol`` seconds.

    Returns
    -------
    RelationError
    """
    ts = np.asarray(timestamps, dtype=np.float64)
    x = np.asarray(poses, dtype=np.float64)
    if ts.ndim != 1:
        raise ValueError(f"timestamps: expected shape (T,), got {ts.shape}")
    if x.shape != (ts.shape[0], 3):
        raise ValueError(f"poses: expected shape ({ts.shape[0]}, 3), got {x.shape}")
    t1, t2, delta_star = _relation_arrays(relations)
    i1 = nearest_indices(ts, t1, tol)
    i2 = nearest_indices(ts, t2, tol)
    ok = (i1 >= 0) & (i2 >= 0)
    index = np.flatnonzero(ok).astype(np.int64)
    i1, i2 = i1[ok], i2[ok]
    if index.shape[0]:
        delta = between(x[i1], x[i2])
        err = compose(inverse(delta_star[ok]), delta)
    else:
        err = np.zeros((0, 3))
    return RelationError(
        index=index,
        t1=t1[ok],
        t2=t2[ok],
        i1=i1,
        i2=i2,
        error=err,
        trans=np.hypot(err[:, 0], err[:, 1]),
        rot=np.abs(err[:, 2]),
        unmatched=int(t1.shape[0] - index.shape[0]),
        tol=float(tol),
    )
