"""DLR Spatial Cognition front end: odometry steps and circle observations as a :class:`LandmarkLog`.

U. Frese, "Treemap: An O(log n) algorithm for indoor simultaneous localization and mapping",
Autonomous Robots 21(2), 2006 (the data set).  :func:`pfslam.datasets.dlr.read_dlr` gives the
odometry of each step with its covariance and the circles seen in the image after it (position in
the robot frame with covariance, detector quality, identities), already in the pfslam frame (x
forward, y left).  Here each step becomes a filter step (times are the step numbers: the file has
no clock), each circle a range-bearing observation whose covariance is the Cartesian one propagated
through ``(hypot, atan2)``, and its id the file's (``-1`` when unknown or when the detector listed
several ids).  There is no ground truth.
"""

from __future__ import annotations

import os

import numpy as np

from pfslam.slam.frontends.base import LandmarkLog, log_from_increments, polar_covariance

__all__ = ["dlr_log"]


def dlr_log(
    source,
    *,
    min_quality: float = 0.0,
    odometry_inflation: float = 1.0,
    observation_inflation: float = 1.0,
    max_steps: int | None = None,
    max_range: float = 6.0,
    fov: float = np.deg2rad(60.0),
) -> LandmarkLog:
    """The DLR log.

    Parameters
    ----------
    source : str, PathLike or pfslam.datasets.dlr.DLRLog
        ``map.circles[.gz]`` or a log already read.
    min_quality : float
        Drop circles the detector was less sure of.
    odometry_inflation, observation_inflation : float
        Factors on the file's covariances.
    max_steps : int, optional
        Use only the first steps.
    max_range, fov : float
        Sensor range [m] and field of view [rad] for negative evidence.

    Returns
    -------
    LandmarkLog
    """
    from pfslam.datasets.dlr import DLRLog, read_dlr

    d = source if isinstance(source, DLRLog) else read_dlr(os.fspath(source))
    S = d.n_steps if max_steps is None else min(int(max_steps), d.n_steps)
    keep = (d.obs_step < S) & (d.obs_quality >= min_quality)
    r = np.hypot(d.obs_xy[:, 0], d.obs_xy[:, 1])
    keep &= r > 1e-6
    ids = d.obs_id.copy()
    for k in d.obs_extra_ids:
        ids[k] = -1
    z, R = polar_covariance(d.obs_xy[keep], d.obs_cov[keep] * observation_inflation)
    # pose p (p = 0 .. S) follows step p - 1; observations after step s are made at pose s + 1
    return log_from_increments(
        np.arange(S + 1, dtype=np.float64),
        d.odometry[:S],
        d.odometry_cov[:S] * odometry_inflation,
        d.obs_step[keep] + 1,
        z,
        R,
        ids[keep],
        max_range=max_range,
        fov=fov,
        name="dlr",
        meta={
            "steps": int(S),
            "observations": int(keep.sum()),
            "dropped_low_quality": int(np.sum((d.obs_step < S) & (d.obs_quality < min_quality))),
            "ambiguous_ids": int(len(d.obs_extra_ids)),
            "unknown_ids": int(np.sum(ids[keep] < 0)),
        },
    )
