"""Deterministic local search on a pose objective, and the scan-matched refinement of MCL's estimate.

Why refine the estimate
    MCL's pose estimate is the weighted mean of the dominant cluster: the mean of a few thousand
    samples, weighted by a subsampled scan (60-90 beams), each sample off the likelihood's peak by the
    motion noise it was drawn with.  While tracking, the peak of the *whole* scan's likelihood near
    that mean is a more precise point estimate (the cloud is centimetres wide, the full-scan
    likelihood millimetres).  :meth:`MCL.step` with ``refine=True`` therefore reports, once the
    belief has converged, the pose that maximises the fine sensor model's log-likelihood of all the
    scan's usable beams plus a weak Gaussian prior centred on the cloud's mean (standard deviations
    ``refine_prior``: it keeps the search local, e.g. along a corridor where the scan has no
    information and the likelihood is flat).  The particles are not touched: the filter's belief,
    resampling and recovery are those of the unrefined filter; only the reported pose (and the pose
    the odometry chains from between updates) changes.  Measured in ``BENCHMARKS.md``, MCL,
    session 10 -- the practice of production localizers that follow the particle filter with a scan
    match against the map.

:func:`pattern_search` is the compass search (3 x 3 x 3 stencil, step halving) that the refinement
and MPF-MCL's scan proposal share; it draws nothing.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import wrap_angle

Array = NDArray[np.float64]

__all__ = ["STENCIL", "pattern_search", "prior_objective"]

#: Offsets of the 3 x 3 x 3 stencil (centre first).
STENCIL = np.array(
    [(0, 0, 0)]
    + [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
    dtype=np.float64,
)


def pattern_search(
    f: Callable[[Array], Array],
    x0: ArrayLike,
    step: tuple[float, float],
    tol: tuple[float, float],
    max_iter: int,
) -> tuple[Array, float, int]:
    """Maximise ``f`` over poses by compass search on the 3 x 3 x 3 stencil.

    Parameters
    ----------
    f : callable
        ``f(P (27, 3)) -> (27,)`` objective values (``-inf`` allowed).
    x0 : array_like, shape (3,)
        Start pose.
    step, tol : (float, float)
        Initial and final step in x-y [m] and heading [rad]: the search moves to the best stencil pose
        while that improves on the centre, else halves the step (not below half of ``tol``), and stops
        once the centre is best at a step within ``tol``.
    max_iter : int
        Stencil evaluations at most.

    Returns
    -------
    pose : ndarray, shape (3,)
        Heading wrapped.
    value : float
        ``f`` at the last stencil's best pose.
    iterations : int
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    sxy, sth = float(step[0]), float(step[1])
    it = 0
    best = -np.inf
    while it < max_iter:
        P = x + STENCIL * np.array([sxy, sxy, sth])
        v = f(P)
        it += 1
        k = int(np.argmax(v))
        best = float(v[k])
        if k == 0 or not v[k] > v[0]:
            if sxy <= tol[0] and sth <= tol[1]:
                break
            sxy = max(0.5 * sxy, 0.5 * tol[0])
            sth = max(0.5 * sth, 0.5 * tol[1])
        else:
            x = P[k].copy()
    x[2] = wrap_angle(x[2])
    return x, best, it


def prior_objective(
    loglik: Callable[[Array], Array], centre: ArrayLike, std: tuple[float, float]
) -> Callable[[Array], Array]:
    """``P -> loglik(P) - |P - centre|^2_Sigma / 2`` with ``Sigma = diag(sxy^2, sxy^2, sth^2)`` (heading
    difference wrapped; NaN log-likelihoods count as ``-inf``)."""
    c = np.asarray(centre, dtype=np.float64).copy()
    inv = 1.0 / np.square(np.array([std[0], std[0], std[1]], dtype=np.float64))

    def f(P: Array) -> Array:
        ll = loglik(P)
        d = P - c
        d[:, 2] = wrap_angle(d[:, 2])
        return np.where(np.isnan(ll), -np.inf, ll) - 0.5 * (d * d * inv).sum(axis=1)

    return f
