"""Pose estimate of a particle set: weighted mean of its dominant cluster.

A multi-modal particle set (global localization, a symmetric building, the moments after a kidnap)
has a weighted mean that can lie in a wall between the modes.  As ROS AMCL does (its kd-tree
clustering, ``pf_cluster_stats``), particles are binned on a coarse ``x, y, theta`` grid, the
occupied bins are grouped into connected components (26-neighbourhood, heading wrapped around), and
the estimate is the weighted mean and covariance of the component with the largest total weight.
The heading mean is the circular mean, and heading deviations are wrapped before the covariance is
formed.  Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 4.3 / 8.3 (extracting a pose from
particles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import wrap_angle

from .kernels import bin_index_kernel, cluster_kernel, normalize_kernel

Array = NDArray[np.float64]

__all__ = ["PoseEstimate", "dominant_cluster", "weighted_pose_stats"]


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """A pose estimate extracted from a particle set.

    Attributes
    ----------
    pose : ndarray, shape (3,)
        Weighted mean ``(x, y, theta)`` of the dominant cluster (circular mean in theta).
    cov : ndarray, shape (3, 3)
        Its weighted covariance (heading deviations wrapped).
    weight : float
        Fraction of the total weight in the dominant cluster.
    n_clusters : int
        Number of clusters found.
    converged : bool
        The dominant cluster holds at least ``converged_weight`` of the weight and is compact (its
        largest position standard deviation and its heading standard deviation are within limits).
    updated : bool
        Whether the filter ran a measurement update at this step (``False``: pose chained by odometry
        from the last update).
    n_particles : int
        Number of particles at this step.
    """

    pose: Array
    cov: Array
    weight: float = 1.0
    n_clusters: int = 1
    converged: bool = False
    updated: bool = True
    n_particles: int = 0
    extra: dict = field(default_factory=dict)


def weighted_pose_stats(poses: ArrayLike, w: ArrayLike) -> tuple[Array, Array]:
    """Weighted mean ``(3,)`` and covariance ``(3, 3)`` of poses ``(N, 3)`` with weights ``(N,)``.

    The heading mean is ``atan2(sum w sin, sum w cos)``; the covariance uses heading deviations
    wrapped to ``[-pi, pi)``.  Weights need not be normalized (they are divided by their sum).
    """
    p = np.asarray(poses, dtype=np.float64)
    ww = np.asarray(w, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or ww.shape != (p.shape[0],):
        raise ValueError(f"weighted_pose_stats: expected poses (N, 3) and w (N,), got {p.shape}, {ww.shape}")
    tot = ww.sum()
    if not tot > 0:
        raise ValueError("weighted_pose_stats: weights sum to zero")
    ww = ww / tot
    mx = float(ww @ p[:, 0])
    my = float(ww @ p[:, 1])
    mt = math.atan2(float(ww @ np.sin(p[:, 2])), float(ww @ np.cos(p[:, 2])))
    d = np.empty_like(p)
    d[:, 0] = p[:, 0] - mx
    d[:, 1] = p[:, 1] - my
    d[:, 2] = wrap_angle(p[:, 2] - mt)
    cov = (d * ww[:, None]).T @ d
    return np.array([mx, my, float(wrap_angle(mt))]), 0.5 * (cov + cov.T)


def dominant_cluster(
    poses: ArrayLike,
    logw: ArrayLike,
    *,
    bin_xy: float = 0.5,
    bin_theta: float = math.radians(30.0),
    converged_weight: float = 0.9,
    converged_xy: float = 0.5,
    converged_theta: float = math.radians(15.0),
) -> tuple[PoseEstimate, NDArray[np.int64]]:
    """Weighted mean and covariance of the heaviest connected cluster of particles.

    Parameters
    ----------
    poses : array_like, shape (N, 3)
        Particles.
    logw : array_like, shape (N,)
        Log-weights (not necessarily normalized).
    bin_xy, bin_theta : float
        Cluster grid cell size [m] and [rad].  Particles in bins that touch (26-neighbourhood) are one
        cluster.
    converged_weight : float
        Minimum weight fraction of the dominant cluster for ``converged``.
    converged_xy : float
        Maximum position standard deviation (square root of the largest eigenvalue of the x-y
        covariance) [m] for ``converged``.
    converged_theta : float
        Maximum heading standard deviation [rad] for ``converged``.

    Returns
    -------
    estimate : PoseEstimate
    labels : ndarray of int64, shape (N,)
        Cluster of each particle (``labels == labels_dominant`` for the dominant one is
        ``estimate.extra["label"]``).
    """
    p = np.ascontiguousarray(poses, dtype=np.float64)
    lw = np.ascontiguousarray(logw, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ValueError(f"dominant_cluster: poses must have shape (N, 3) with N >= 1, got {p.shape}")
    if lw.shape != (p.shape[0],):
        raise ValueError(f"dominant_cluster: logw must have shape ({p.shape[0]},), got {lw.shape}")
    if np.isnan(lw).any() or np.isposinf(lw).any():
        raise ValueError("dominant_cluster: logw contains NaN or +inf")
    if not (bin_xy > 0 and bin_theta > 0):
        raise ValueError(f"dominant_cluster: bin sizes must be > 0, got {bin_xy}, {bin_theta}")
    w = np.empty_like(lw)
    normalize_kernel(lw, w)
    b = np.empty((p.shape[0], 3), dtype=np.int64)
    nt = bin_index_kernel(p, float(bin_xy), float(bin_theta), b)
    labels = np.empty(p.shape[0], dtype=np.int64)
    comp_w = cluster_kernel(b[:, 0].copy(), b[:, 1].copy(), b[:, 2].copy(), nt, w, labels)
    dom = int(np.argmax(comp_w))
    mask = labels == dom
    mean, cov = weighted_pose_stats(p[mask], w[mask])
    wdom = float(comp_w[dom])
    lam = float(np.linalg.eigvalsh(cov[:2, :2]).max())
    compact = math.sqrt(max(lam, 0.0)) <= converged_xy and math.sqrt(max(cov[2, 2], 0.0)) <= converged_theta
    est = PoseEstimate(
        pose=mean,
        cov=cov,
        weight=wdom,
        n_clusters=int(comp_w.shape[0]),
        converged=bool(wdom >= converged_weight and compact),
        n_particles=int(p.shape[0]),
        extra={"label": dom},
    )
    return est, labels
