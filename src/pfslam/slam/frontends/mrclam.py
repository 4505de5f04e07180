"""MRCLAM front end: one robot's odometry and landmark sightings as a :class:`LandmarkLog`.

Leung, Halpern, Barfoot & Liu, "The UTIAS multi-robot cooperative localization and mapping
dataset", IJRR 30(8), 2011.  Each robot logs its forward and angular velocity (held until the next
reading) and range-bearing measurements of barcodes, mapped to subjects by
:func:`pfslam.datasets.mrclam.read_mrclam`.  Here:

* odometry ``(v, w)`` drives the random-walk motion noise of
  :class:`~pfslam.slam.frontends.base.MotionNoise` (:func:`log_from_velocities`);
* measurements of the landmarks (subjects 6-20) are kept with the subject as their id;
  measurements of the *other robots* (subjects 1-5) are dropped and counted;
* a measurement identical in range and bearing to the previous one of the same landmark is the
  camera's previous frame delivered again, with a later time stamp; while the robot turns it is
  wrong by the turn since (0.1-0.2 rad seen), so it is dropped and counted
  (:func:`repeated_measurements`; 1-4 % of the measurements);
* measurement times are only known to the clock's resolution: the 50 Hz copies put them on
  0.02 s ticks and print 5 significant digits, so from 1000 s on they are known to 0.1 s only;
  the error this causes through the robot's motion at that time is added to each measurement's
  covariance (:func:`timing_covariance`; at 0.5 rad/s, 0.1 s is 0.014 rad of bearing, more than
  the camera's own noise);
* measurements taken at the same time are one step;
* the Vicon ground truth of the robot and the landmark survey come along for evaluation, and the
  filters start at the ground-truth pose at the first odometry time (the map frame is the robot's
  first pose; starting there only saves aligning the estimate's first pose to the ground truth).

Default parameters were fitted once on dataset 6 against Vicon (residuals of the measurements seen
from the true poses; 2 s odometry windows) and are used unchanged on datasets 1 and 2.  Range
residuals grow with range (robust spread 0.06 m at 1-2 m, 0.15 m at 3-4 m, 0.2 m beyond; 1-3 %
beyond 0.5 m), bearing residuals are about 0.01 rad with per-robot biases up to 0.014 rad.  The
logged velocities are the robots' commands: the robots achieve about 95 % of them (forward and
angular) about 0.25 s after they are logged (checked on datasets 1 and 2 after the heading repair
of :func:`pfslam.datasets.mrclam.read_mrclam`: lag 0.2-0.25 s, 94-97 % of the commanded turn over
3 s windows).  The camera sees about ``+-0.55`` rad out to 7-9 m.

What the data allow (``benchmarks/landmark_experiments.py``, BENCHMARKS.md): the first sighting of
a landmark is often at the edge of the camera's reach and short by 0.5-1 m (at 5-7 m), or rarely
a misread bearing (0.3 rad); the filters initialize such a landmark again when its next sighting
fails their outlier gate (``reinitialize_seen``).  Per-robot biases fitted from Vicon -- camera
offsets of 2-9 cm from the Vicon centre, range scale 0.97-1.01 and offsets up to +0.13 m (robot
4), bearing offsets up to 0.024 rad -- are *not* applied: they are calibration on ground truth,
not known sensor geometry.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pfslam.slam.frontends.base import LandmarkLog, MotionNoise, interpolate_poses, log_from_velocities

__all__ = ["MRCLAM_NOISE", "mrclam_log", "repeated_measurements", "timing_covariance"]

#: Default motion noise of the MRCLAM robots (see the module docstring).
MRCLAM_NOISE = MotionNoise(
    forward=3e-3, lateral=2e-4, heading=4e-3, heading_per_m=2e-3, per_second=(1e-5, 1e-6, 2e-4)
)


def _printed_resolution(t: np.ndarray, tick: float) -> np.ndarray:
    """Resolution of times printed with 5 significant digits on a ``tick`` grid."""
    mag = np.floor(np.log10(np.maximum(np.abs(t), 1e-300)))
    return np.maximum(tick, 10.0 ** (mag - 4))


def repeated_measurements(subject: np.ndarray, t: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(K,)`` bool: measurements equal, in range and bearing, to the previous one of the same subject.

    Parameters
    ----------
    subject : ndarray of int, shape (K,)
    t : ndarray, shape (K,)
    z : ndarray, shape (K, 2)
    """
    subject = np.asarray(subject).reshape(-1)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    z = np.asarray(z, dtype=np.float64)
    K = subject.shape[0]
    if t.shape != (K,) or z.shape != (K, 2):
        raise ValueError(
            f"repeated_measurements: expected (K,), (K,), (K, 2); got {subject.shape}, {t.shape}, {z.shape}"
        )
    o = np.lexsort((t, subject))
    s, zz = subject[o], z[o]
    same = np.zeros(K, dtype=bool)
    same[1:] = (s[1:] == s[:-1]) & np.all(zz[1:] == zz[:-1], axis=1)
    out = np.zeros(K, dtype=bool)
    out[o] = same
    return out


def timing_covariance(
    z: np.ndarray, t: np.ndarray, resolution: np.ndarray, odom_t: np.ndarray, v: np.ndarray, w: np.ndarray
) -> np.ndarray:
    """Range-bearing covariance ``(K, 2, 2)`` caused by measurement times known to ``resolution``.

    A time off by ``e`` (uniform over the resolution, variance ``resolution^2 / 12``) moves the
    robot by ``v e`` and turns it by ``w e``; for a landmark at range ``r`` and bearing ``b`` this
    changes the measurement by ``J e`` with ``J = (-v cos b, v sin b / r - w)``.  ``(v, w)`` are the
    velocities held at each time.

    Parameters
    ----------
    z : ndarray, shape (K, 2)
    t, resolution : ndarray, shape (K,)
    odom_t, v, w : ndarray, shape (T,)
        Velocity readings held from each time to the next.
    """
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    K = z.shape[0]
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    res = np.broadcast_to(np.asarray(resolution, dtype=np.float64), (K,))
    shapes = {np.shape(odom_t), np.shape(v), np.shape(w)}
    if t.shape != (K,) or len(shapes) != 1 or len(np.shape(odom_t)) != 1:
        raise ValueError("timing_covariance: z (K, 2), t (K,), and odom_t, v, w (T,) expected")
    out = np.zeros((K, 2, 2))
    if K == 0 or np.asarray(odom_t).size == 0:
        return out
    k = np.clip(np.searchsorted(odom_t, t, side="right") - 1, 0, len(odom_t) - 1)
    vv, ww = np.asarray(v)[k], np.asarray(w)[k]
    r = np.maximum(z[:, 0], 1e-3)
    j0 = -vv * np.cos(z[:, 1])
    j1 = vv * np.sin(z[:, 1]) / r - ww
    var = res**2 / 12.0
    out[:, 0, 0] = j0 * j0 * var
    out[:, 0, 1] = out[:, 1, 0] = j0 * j1 * var
    out[:, 1, 1] = j1 * j1 * var
    return out


def mrclam_log(
    source,
    robot: int = 1,
    *,
    noise: MotionNoise | None = None,
    sigma_range: tuple[float, float] = (0.02, 0.035),
    sigma_bearing: float = 0.015,
    odometry_lag: float = 0.25,
    velocity_scale: tuple[float, float] = (0.95, 0.95),
    max_range: float = 8.0,
    fov: float = 1.15,
    clock_resolution: float | None = None,
    drop_repeats: bool = True,
    start_at_groundtruth: bool = True,
    t_start: float | None = None,
    t_end: float | None = None,
) -> LandmarkLog:
    """The log of one MRCLAM robot.

    Parameters
    ----------
    source : str, PathLike or pfslam.datasets.mrclam.MRCLAM
        A dataset folder (``MRCLAM_Dataset6``), or one already read.
    robot : int
        Robot number, from 1.
    noise : MotionNoise, optional
        Default :data:`MRCLAM_NOISE`.
    sigma_range : (float, float)
        Range noise ``a + b r`` [m] (it grows with the range of these camera measurements).
    sigma_bearing : float
        Bearing noise [rad].
    odometry_lag : float
        Seconds added to the odometry clock: the logged velocities take effect about 0.25 s later
        (module docstring).
    velocity_scale : (float, float)
        Factors on the logged forward and angular velocity.
    max_range, fov : float
        Sensor range [m] and field of view [rad] recorded in the log (negative evidence).
    clock_resolution : float, optional
        Resolution [s] of the measurement times, added to the measurement noise through the motion
        at that time (:func:`timing_covariance`).  By default: for the 50 Hz copies the larger of
        the 0.02 s tick and the printed resolution (5 significant digits: 0.1 s from 1000 s on),
        for the released files 1 ms.
    drop_repeats : bool
        Drop a measurement identical (range and bearing) to the previous one of the same landmark:
        the camera delivered the same frame again, and its time stamp is not when it was taken
        (:func:`repeated_measurements`).
    start_at_groundtruth : bool
        Start at the Vicon pose at the first odometry time (where Vicon covers it).
    t_start, t_end : float, optional
        Keep only this time window (same clock as the files).

    Returns
    -------
    LandmarkLog
        ``meta`` holds the counts of dropped measurements (other robots, unknown barcodes, outside
        the odometry).
    """
    from pfslam.datasets.mrclam import MRCLAM, read_mrclam

    data = source if isinstance(source, MRCLAM) else read_mrclam(Path(os.fspath(source)))
    r = data.robot(int(robot))
    landmarks, robots = r.split_measurements()
    repeats = repeated_measurements(landmarks.subject, landmarks.time, landmarks.z)
    if drop_repeats:
        landmarks = landmarks.select(~repeats)
    t_o = r.odometry_time + float(odometry_lag)
    v = r.odometry[:, 0] * float(velocity_scale[0])
    w = r.odometry[:, 1] * float(velocity_scale[1])
    keep_o = np.ones(t_o.size, dtype=bool)
    if t_start is not None:
        keep_o &= t_o >= t_start
    if t_end is not None:
        keep_o &= t_o <= t_end
    if not keep_o.any():
        raise ValueError(f"mrclam_log: no odometry of robot {robot} in [{t_start}, {t_end}]")
    t_o, v, w = t_o[keep_o], v[keep_o], w[keep_o]
    sr = float(sigma_range[0]) + float(sigma_range[1]) * landmarks.z[:, 0]
    R = np.zeros((len(landmarks), 2, 2))
    R[:, 0, 0] = sr**2
    R[:, 1, 1] = float(sigma_bearing) ** 2
    if clock_resolution is None:
        res = _printed_resolution(landmarks.time, 0.02) if data.synced else np.full(len(landmarks), 1e-3)
    else:
        res = np.full(len(landmarks), float(clock_resolution))
    R += timing_covariance(landmarks.z, landmarks.time, res, t_o, v, w)
    gt_t, gt_p = r.groundtruth_time, r.groundtruth
    init = np.zeros(3)
    covered = gt_t.size > 0 and gt_t[0] <= t_o[0] <= gt_t[-1]
    if start_at_groundtruth and covered:
        init = interpolate_poses(t_o[:1], gt_t, gt_p)[0]
    noise = noise if noise is not None else MRCLAM_NOISE
    meta = {
        "dataset": data.path,
        "synced": data.synced,
        "robot": int(robot),
        "other_robot_measurements_dropped": int(len(robots)),
        "unknown_barcodes_dropped": int(sum(r.skipped_barcodes.values())),
        "repeated_measurements": int(repeats.sum()),
        "repeated_measurements_dropped": bool(drop_repeats),
        "sigma_range": list(sigma_range),
        "sigma_bearing": sigma_bearing,
        "clock_resolution": clock_resolution,
        "odometry_lag": odometry_lag,
        "velocity_scale": list(velocity_scale),
        "noise": noise.as_array().tolist(),
        "started_at_groundtruth": bool(start_at_groundtruth and covered),
    }
    return log_from_velocities(
        t_o,
        v,
        w,
        landmarks.time,
        landmarks.z,
        R,
        landmarks.subject,
        noise=noise,
        initial_pose=init,
        max_range=max_range,
        fov=fov,
        gt_times=gt_t.copy(),
        gt_poses=gt_p.copy(),
        gt_landmark_ids=data.landmark_subjects.copy(),
        gt_landmarks=data.landmarks.copy(),
        name=f"{Path(data.path).name}/robot{int(robot)}",
        meta=meta,
    )
