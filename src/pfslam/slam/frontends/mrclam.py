"""MRCLAM front end: one robot's odometry and landmark sightings as a :class:`LandmarkLog`.

Leung, Halpern, Barfoot & Liu, "The UTIAS multi-robot cooperative localization and mapping
dataset", IJRR 30(8), 2011.  Each robot logs its forward and angular velocity (held until the next
reading) and range-bearing measurements of barcodes, mapped to subjects by
:func:`pfslam.datasets.mrclam.read_mrclam`.  Here:

* odometry ``(v, w)`` drives the random-walk motion noise of
  :class:`~pfslam.slam.frontends.base.MotionNoise` (:func:`log_from_velocities`);
* measurements of the landmarks (subjects 6-20) are kept with the subject as their id;
  measurements of the *other robots* (subjects 1-5) are dropped and counted;
* measurements taken at the same time are one step;
* the Vicon ground truth of the robot and the landmark survey come along for evaluation, and the
  filters start at the ground-truth pose at the first odometry time (the map frame is the robot's
  first pose; starting there only saves aligning the estimate's first pose to the ground truth).

Default parameters were fitted once on dataset 6 against Vicon (residuals of the measurements seen
from the true poses; 2 s odometry windows) and are used unchanged on datasets 1 and 2.  Range
residuals grow with range (robust spread 0.06 m at 1-2 m, 0.15 m at 3-4 m, 0.2 m beyond; 1-3 %
beyond 0.5 m), bearing residuals are about 0.01 rad with per-robot biases up to 0.014 rad.  The
logged velocities are the robots' commands: the robots achieve about 95 % of them (forward and
angular) about 0.25 s after they are logged.  The camera sees about ``+-0.55`` rad out to 7-9 m.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pfslam.slam.frontends.base import LandmarkLog, MotionNoise, interpolate_poses, log_from_velocities

__all__ = ["MRCLAM_NOISE", "mrclam_log"]

#: Default motion noise of the MRCLAM robots (see the module docstring).
MRCLAM_NOISE = MotionNoise(
    forward=3e-3, lateral=2e-4, heading=4e-3, heading_per_m=2e-3, per_second=(1e-5, 1e-6, 2e-4)
)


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
        "sigma_range": list(sigma_range),
        "sigma_bearing": sigma_bearing,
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
