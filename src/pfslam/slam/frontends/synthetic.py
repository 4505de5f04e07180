"""Simulated landmark SLAM logs with ground truth.

* :func:`synthetic_log` draws a run whose noise is *exactly* the filters' models: the true
  increment of each step is the odometry increment plus ``N(0, motion_cov)`` (the random-walk noise
  of :class:`~pfslam.slam.frontends.base.MotionNoise`), and each observation is the true range and
  bearing plus ``N(0, R)``.  Consistency tests (NEES, Bar-Shalom et al. 2001, sec. 5.4.2) need such
  a run: a filter whose models match the data must score ``chi2(3)`` on average.
* :func:`log_from_sim` turns a :class:`pfslam.sim.SimResult` (``simulate(..., landmarks=True)``)
  into a log, with the odometry covariance of the simulator's ``(rot1, trans, rot2)`` model
  (Thrun et al. Table 5.6) propagated to the increment to first order.

Landmark positions come from :func:`pfslam.sim.make_landmark_world`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pfslam.geometry import between, compose, wrap_angle
from pfslam.slam.frontends.base import (
    LandmarkLog,
    MotionNoise,
    compose_jacobians,
    log_from_increments,
    log_from_velocities,
)

__all__ = ["log_from_sim", "synthetic_log"]


def synthetic_log(
    seed: int,
    *,
    n_landmarks: int = 30,
    size: float = 20.0,
    n_steps: int = 200,
    dt: float = 0.5,
    speed: float = 1.0,
    noise: MotionNoise | None = None,
    sigma_range: float = 0.1,
    sigma_bearing: float = np.deg2rad(1.0),
    max_range: float = 8.0,
    fov: float = np.pi,
    p_false: float = 0.0,
    known_ids: bool = True,
    odom_per_step: int = 4,
) -> LandmarkLog:
    """A seeded run round a square-ish loop among point landmarks.

    The robot drives at ``speed`` round a circle of radius ``size / 4`` centred in the
    ``size x size`` area (with a slow sinusoidal weave), observing at every ``dt``.

    Parameters
    ----------
    seed : int
        Seeds the landmarks (``make_landmark_world(seed, ...)``) and the noise.
    n_landmarks : int
    size : float
        Side of the area [m] (at least 8).
    n_steps : int
        Observation steps after the start.
    dt : float
        Time between steps [s].
    speed : float
        Forward velocity [m/s].
    noise : MotionNoise, optional
        Increment noise (default ``MotionNoise(4e-3, 1e-3, 2e-3, 2e-3, (1e-6, 1e-6, 1e-6))``).
    sigma_range, sigma_bearing : float
        Observation noise [m], [rad].
    max_range, fov : float
        Landmarks closer than ``max_range`` and within ``+-fov/2`` are seen.
    p_false : float
        Mean number of false detections (ids ``-1``) per step, uniform over the field of view.
    known_ids : bool
        Report the landmark ids (``False``: all ``-1``).
    odom_per_step : int
        Odometry readings per step (the trajectory is reported at these times too).

    Returns
    -------
    LandmarkLog
        With ``gt_times`` / ``gt_poses`` at the steps and the true landmarks (ids ``0 .. L-1``).
    """
    from pfslam.sim import make_landmark_world

    if n_steps < 1 or odom_per_step < 1 or not dt > 0:
        raise ValueError("synthetic_log: need n_steps >= 1, odom_per_step >= 1 and dt > 0")
    noise = noise if noise is not None else MotionNoise(4e-3, 1e-3, 2e-3, 2e-3, (1e-6, 1e-6, 1e-6))
    world = make_landmark_world(seed, n_landmarks, size)
    lm = np.asarray(world.landmarks, dtype=np.float64).reshape(-1, 2)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    radius = size / 4.0
    T = n_steps * odom_per_step
    h = dt / odom_per_step
    t_o = np.arange(T + 1) * h
    w_nom = speed / radius
    v = np.full(T + 1, speed)
    w = w_nom * (1.0 + 0.3 * np.sin(2 * np.pi * t_o / (40.0 * dt)))
    v[-1] = 0.0
    w[-1] = 0.0
    start = np.array([size / 2 + radius, size / 2, np.pi / 2])
    # odometry increments and their covariances (no observations yet)
    empty = log_from_velocities(
        t_o, v, w, np.arange(1, n_steps + 1) * dt, np.zeros((n_steps, 2)), np.eye(2), np.full(n_steps, -1),
        noise=noise,
    )
    motion = empty.motion
    cov = empty.motion_cov
    true = np.empty((n_steps + 1, 3))
    true[0] = start
    for s in range(1, n_steps + 1):
        e = rng.multivariate_normal(np.zeros(3), cov[s], method="cholesky")
        true[s] = compose(true[s - 1], motion[s] + e)
    R = np.diag([sigma_range**2, sigma_bearing**2])
    obs_step, zs, ids = [], [], []
    for s in range(n_steps + 1):
        d = lm - true[s, :2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - true[s, 2])
        vis = np.flatnonzero((r < max_range) & (np.abs(b) < fov / 2) & (r > 0.2))
        e = rng.standard_normal((vis.size, 2))
        z = np.stack([r[vis] + sigma_range * e[:, 0], wrap_angle(b[vis] + sigma_bearing * e[:, 1])], axis=-1)
        nf = int(rng.poisson(p_false)) if p_false > 0 else 0
        uf = rng.random((nf, 2))
        zf = np.stack([0.5 + uf[:, 0] * (max_range - 0.5), (uf[:, 1] - 0.5) * min(fov, 2 * np.pi)], axis=-1)
        obs_step += [s] * (vis.size + nf)
        zs.append(np.concatenate([z, zf], axis=0))
        ids.append(np.concatenate([vis if known_ids else np.full(vis.size, -1), np.full(nf, -1)]))
    z = np.concatenate(zs, axis=0)
    ii = np.concatenate(ids).astype(np.int64)
    base = log_from_increments(
        np.arange(n_steps + 1) * dt,
        motion[1:],
        cov[1:],
        np.asarray(obs_step, dtype=np.int64),
        z,
        R,
        ii,
        initial_pose=start,
        max_range=max_range,
        fov=fov,
        gt_times=np.arange(n_steps + 1) * dt,
        gt_poses=true,
        gt_landmark_ids=np.arange(lm.shape[0], dtype=np.int64),
        gt_landmarks=lm,
        name=f"synthetic-{seed}",
        meta={"seed": int(seed), "noise": noise.as_array().tolist(), "sigma_range": sigma_range,
              "sigma_bearing": float(sigma_bearing), "p_false": p_false},
    )
    # report the trajectory at the odometry times as well
    return replace(base, odom_times=empty.odom_times, odom_step=empty.odom_step, odom_rel=empty.odom_rel)


def _odometry_cov(d: np.ndarray, alpha: np.ndarray, min_var: float) -> np.ndarray:
    """Covariance ``(P, 3, 3)`` of increments ``(dx, dy, dtheta)`` from ``(rot1, trans, rot2)``
    variances (Thrun Table 5.6), to first order."""
    r1 = np.where(np.hypot(d[:, 0], d[:, 1]) > 1e-3, np.arctan2(d[:, 1], d[:, 0]), 0.0)
    back = np.abs(r1) > np.pi / 2
    r1 = np.where(back, wrap_angle(r1 + np.pi), r1)
    tr = np.hypot(d[:, 0], d[:, 1]) * np.where(back, -1.0, 1.0)
    r2 = wrap_angle(d[:, 2] - r1)
    a1, a2, a3, a4 = alpha
    var = np.stack(
        [a1 * r1**2 + a2 * tr**2, a3 * tr**2 + a4 * (r1**2 + r2**2), a1 * r2**2 + a2 * tr**2], axis=-1
    ) + min_var
    J = np.zeros((d.shape[0], 3, 3))
    J[:, 0, 0] = -tr * np.sin(r1)
    J[:, 0, 1] = np.cos(r1)
    J[:, 1, 0] = tr * np.cos(r1)
    J[:, 1, 1] = np.sin(r1)
    J[:, 2, 0] = 1.0
    J[:, 2, 2] = 1.0
    return J @ (var[:, :, None] * np.swapaxes(J, -1, -2))


def log_from_sim(result, *, min_var: float = 1e-8, inflate: float = 1.0) -> LandmarkLog:
    """A log of a landmark run of :func:`pfslam.sim.simulate` (``landmarks=True``).

    Parameters
    ----------
    result : pfslam.sim.SimResult
    min_var : float
        Variance added to each ``(rot1, trans, rot2)`` term (the simulator's model has ``1e-8``).
    inflate : float
        Factor on the odometry covariance (> 1 makes the filters more tolerant).

    Returns
    -------
    LandmarkLog
        Steps at the scan times; the odometry increments of the odometry readings between two scans
        are chained, their covariances propagated.
    """
    if result.landmark_observations is None:
        raise ValueError("log_from_sim: the run has no landmark observations (simulate(..., landmarks=True))")
    t_o = np.array([o.timestamp for o in result.odometry])
    odo = np.stack([o.pose for o in result.odometry])
    inc = between(odo[:-1], odo[1:])
    alpha = np.asarray(result.params["alpha"], dtype=np.float64)
    covs = inflate * _odometry_cov(inc, alpha, min_var)
    # chain increments between scan times
    scan_idx = np.searchsorted(t_o, result.timestamps)
    S = result.timestamps.shape[0]
    motion = np.zeros((S - 1, 3))
    mcov = np.zeros((S - 1, 3, 3))
    odom_step = np.zeros(t_o.shape[0], dtype=np.int64)
    odom_rel = np.zeros((t_o.shape[0], 3))
    for s in range(1, S):
        rel = np.zeros(3)
        C = np.zeros((3, 3))
        for k in range(scan_idx[s - 1], scan_idx[s]):
            odom_step[k] = s - 1
            odom_rel[k] = rel
            Ja, Jb = compose_jacobians(rel, inc[k])
            C = Ja @ C @ Ja.T + Jb @ covs[k] @ Jb.T
            rel = compose(rel, inc[k])
        motion[s - 1] = rel
        mcov[s - 1] = C
    odom_step[scan_idx[-1] :] = S - 1
    odom_rel[scan_idx[-1] :] = between(odo[scan_idx[-1]], odo[scan_idx[-1] :])
    obs = result.landmark_observations
    obs_step = np.concatenate([np.full(len(o.ids), s, dtype=np.int64) for s, o in enumerate(obs)])
    z = np.concatenate([o.z for o in obs], axis=0)
    ids = np.concatenate([o.ids for o in obs]).astype(np.int64)
    rb = result.params["rb_sensor"]
    R = np.diag([rb["sigma_r"] ** 2, rb["sigma_b"] ** 2])
    base = log_from_increments(
        result.timestamps, motion, mcov, obs_step, z, R, ids,
        initial_pose=result.true_poses[0].copy(),
        max_range=float(rb["max_range"]),
        fov=float(rb["fov"]),
        gt_times=result.timestamps.copy(),
        gt_poses=result.true_poses.copy(),
        gt_landmark_ids=np.arange(result.world.landmarks.shape[0], dtype=np.int64),
        gt_landmarks=np.asarray(result.world.landmarks, dtype=np.float64),
        name=f"sim-{result.world.name}-{result.seed}",
        meta={"seed": int(result.seed), "alpha": alpha.tolist(), "inflate": inflate},
    )
    return replace(base, odom_times=t_o, odom_step=odom_step, odom_rel=odom_rel)
