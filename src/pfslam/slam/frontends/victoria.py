"""Victoria Park front end: tree trunks detected in the laser scans, and the car's kinematic model.

Guivant & Nebot, "Optimization of the simultaneous localization and map-building algorithm for
real-time implementation", IEEE T-RA 17(3), 2001 (the data set, the vehicle model of sec. II and the
tree detector its release ships as ``DetecTrees.m``, described there in words only: trunks are
short runs of returns standing out in front of their surroundings, their diameter read off the
angular width).

Tree detection (:func:`detect_trees`), per scan of 361 beams 0.5 deg apart:

1. returns beyond ``max_range`` (and the release's "no reflection" values above 80 m) and closer than
   ``min_range`` (the car's own body) are invalid;
2. valid beams are cut into *segments* where consecutive ranges differ by more than
   ``jump + jump_rel * r`` (a range discontinuity);
3. a segment is a trunk when it stands in front of both neighbours (each neighbouring beam invalid
   or farther by the same margin -- a trunk partly hidden by something closer has a wrong width and
   centre and is dropped) and its width ``d = n * 0.5 deg * r_mean`` (``n`` beams, the chord of the
   visible half of a cylinder) lies in ``[min_diameter, max_diameter]``;
4. its centre lies ``d / 2`` behind the nearest point, on the bisector of the segment: range
   ``r_min + d / 2``, bearing the middle of the segment.

Each trunk gives a range-bearing observation in the frame of the *rear-axle centre* (the laser sits
``(laser_x, laser_y)`` from it; the observation is transformed there, its covariance propagated), so
the filters need no sensor offset.

Vehicle model (Guivant & Nebot 2001, sec. II): the rear-axle centre moves as a unicycle with speed
``v_c = v_e / (1 - tan(alpha) H / L)`` (``v_e`` the speed measured at the rear-left wheel, ``H`` its
offset from the centre line) and yaw rate ``v_c tan(alpha) / L`` (``alpha`` the steering angle,
``L`` the wheelbase): :func:`vehicle_twist`.  ``info.txt`` gives ``a = 0.95 m`` and ``b = 0.5 m`` for the
laser; the model of the paper measures ``a`` from the *front* axle, so the laser is ``L + a =
3.78 m`` ahead of the rear axle and ``b`` to its left (the value the release's own examples use).

GPS is used only to evaluate (:func:`pfslam.slam.frontends.evaluation.gps_error`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.slam.frontends.base import LandmarkLog, MotionNoise, log_from_velocities, polar_covariance

Array = NDArray[np.float64]

__all__ = ["TreeDetections", "VICTORIA_NOISE", "detect_trees", "vehicle_twist", "victoria_log"]

#: Default motion noise of the car (random walk per metre, per radian turned, per second).
VICTORIA_NOISE = MotionNoise(
    forward=2e-3, lateral=1e-3, heading=1e-3, heading_per_m=2e-4, per_second=(1e-4, 1e-4, 1e-5)
)


@dataclass(frozen=True)
class TreeDetections:
    """Trunks found in a set of scans.

    Attributes
    ----------
    scan : ndarray of int64, shape (K,)
        Scan index of each detection.
    range, bearing : ndarray, shape (K,)
        Centre of the trunk in the laser frame [m], [rad].
    diameter : ndarray, shape (K,)
        Estimated trunk diameter [m].
    n_beams : ndarray of int64, shape (K,)
        Beams on the trunk.
    """

    scan: NDArray[np.int64]
    range: Array
    bearing: Array
    diameter: Array
    n_beams: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.scan.shape[0])


@njit(cache=True)
def _detect_kernel(ranges, angles, min_range, max_range, jump, jump_rel, dmin, dmax, max_beams, out):
    S, Bm = ranges.shape
    step = angles[1] - angles[0]
    n = 0
    for s in range(S):
        k = 0
        while k < Bm:
            r = ranges[s, k]
            if not (min_range <= r <= max_range):
                k += 1
                continue
            a = k
            rmin = r
            rsum = r
            while k + 1 < Bm:
                r1 = ranges[s, k + 1]
                if not (min_range <= r1 <= max_range):
                    break
                if abs(r1 - ranges[s, k]) > jump + jump_rel * min(r1, ranges[s, k]):
                    break
                k += 1
                rsum += r1
                if r1 < rmin:
                    rmin = r1
            b = k
            k += 1
            cnt = b - a + 1
            if cnt > max_beams:
                continue
            rmean = rsum / cnt
            margin = jump + jump_rel * rmean
            # both neighbours must be invalid or farther (the segment stands in front)
            ok = True
            if a > 0:
                rl = ranges[s, a - 1]
                if (min_range <= rl <= max_range) and rl < ranges[s, a] + margin:
                    ok = False
            else:
                ok = False
            if b < Bm - 1:
                rr = ranges[s, b + 1]
                if (min_range <= rr <= max_range) and rr < ranges[s, b] + margin:
                    ok = False
            else:
                ok = False
            if not ok:
                continue
            d = cnt * step * rmean
            if d < dmin or d > dmax:
                continue
            if n < out.shape[0]:
                out[n, 0] = s
                out[n, 1] = rmin + 0.5 * d
                out[n, 2] = 0.5 * (angles[a] + angles[b])
                out[n, 3] = d
                out[n, 4] = cnt
            n += 1
    return n


def detect_trees(
    ranges: ArrayLike,
    angles: ArrayLike,
    *,
    min_range: float = 1.5,
    max_range: float = 40.0,
    jump: float = 1.0,
    jump_rel: float = 0.03,
    min_diameter: float = 0.1,
    max_diameter: float = 1.2,
    max_beams: int = 40,
) -> TreeDetections:
    """Find tree trunks in laser scans (module docstring, steps 1-4).

    Parameters
    ----------
    ranges : array_like, shape (S, B)
        Scans [m].
    angles : array_like, shape (B,)
        Beam angles in the laser frame, evenly spaced, increasing [rad].
    min_range, max_range : float
        Valid returns [m].
    jump, jump_rel : float
        A range discontinuity is a change larger than ``jump + jump_rel * r`` [m].
    min_diameter, max_diameter : float
        Accepted trunk widths [m].
    max_beams : int
        Longer segments (walls, bushes) are not trunks.

    Returns
    -------
    TreeDetections
    """
    r = np.ascontiguousarray(ranges, dtype=np.float64)
    a = np.ascontiguousarray(angles, dtype=np.float64)
    if r.ndim != 2 or a.shape != (r.shape[1],) or a.shape[0] < 2:
        raise ValueError(f"detect_trees: ranges must be (S, B) and angles (B,), got {r.shape}, {a.shape}")
    if np.any(np.diff(a) <= 0):
        raise ValueError("detect_trees: angles must increase")
    cap = max(16, r.shape[0] * 8)
    while True:
        out = np.zeros((cap, 5))
        n = _detect_kernel(
            r, a, min_range, max_range, jump, jump_rel, min_diameter, max_diameter, max_beams, out
        )
        if n <= cap:
            break
        cap = n
    out = out[:n]
    return TreeDetections(
        scan=out[:, 0].astype(np.int64),
        range=out[:, 1].copy(),
        bearing=out[:, 2].copy(),
        diameter=out[:, 3].copy(),
        n_beams=out[:, 4].astype(np.int64),
    )


def vehicle_twist(speed: ArrayLike, steering: ArrayLike, *, H: float, L: float) -> tuple[Array, Array]:
    """Forward speed and yaw rate ``(D,), (D,)`` of the rear-axle centre (Guivant & Nebot 2001, sec. II).

    Parameters
    ----------
    speed : array_like, shape (D,)
        Encoder speed of the rear-left wheel [m/s].
    steering : array_like, shape (D,)
        Steering angle [rad].
    H : float
        Lateral offset of the encoder from the centre line [m].
    L : float
        Wheelbase [m].
    """
    v = np.asarray(speed, dtype=np.float64)
    a = np.asarray(steering, dtype=np.float64)
    if v.shape != a.shape:
        raise ValueError(f"vehicle_twist: speed {v.shape} and steering {a.shape} must match")
    t = np.tan(a)
    vc = v / (1.0 - t * H / L)
    return vc, vc * t / L


def victoria_log(
    source,
    *,
    noise: MotionNoise | None = None,
    sigma_range: float = 0.25,
    sigma_bearing: float = np.deg2rad(1.0),
    laser_offset: tuple[float, float] | None = None,
    detector: dict | None = None,
    max_scans: int | None = None,
) -> LandmarkLog:
    """The Victoria Park run as a :class:`LandmarkLog` of detected trunks.

    Parameters
    ----------
    source : str or PathLike
        The ``victoria-park`` folder (or the zip).
    noise : MotionNoise, optional
        Default :data:`VICTORIA_NOISE`.
    sigma_range, sigma_bearing : float
        Noise of a trunk centre in the laser frame.
    laser_offset : (float, float), optional
        Laser position in the rear-axle frame; default ``(L + a, b)`` from the vehicle parameters.
    detector : dict, optional
        Keyword arguments of :func:`detect_trees`.
    max_scans : int, optional
        Use only the first scans (quick runs).

    Returns
    -------
    LandmarkLog
        Ids are ``-1`` (no association is given); ``meta`` holds the detection counts, and
        ``meta["gps"]`` the GPS fixes ``(time, east, north)`` for evaluation.
    """
    from pfslam.datasets.victoria import read_victoria_park

    vp = read_victoria_park(Path(os.fspath(source)))
    veh = vp.vehicle
    if laser_offset is None:
        lx, ly = float(veh.laser_offset[0]), float(veh.laser_offset[1])
    else:
        lx, ly = float(laser_offset[0]), float(laser_offset[1])
    scans = vp.laser.ranges
    t_scan = vp.laser.time
    if max_scans is not None:
        scans = scans[:max_scans]
        t_scan = t_scan[:max_scans]
    det = detect_trees(scans, vp.laser.angles, **(detector or {}))
    # trunk centres: laser frame -> rear-axle frame, with covariance
    c = np.cos(det.bearing)
    s = np.sin(det.bearing)
    xl = det.range * c
    yl = det.range * s
    J = np.empty((len(det), 2, 2))
    J[:, 0, 0] = c
    J[:, 0, 1] = -det.range * s
    J[:, 1, 0] = s
    J[:, 1, 1] = det.range * c
    Rl = np.diag([sigma_range**2, sigma_bearing**2])
    Cxy = J @ Rl @ np.swapaxes(J, -1, -2)
    z, R = polar_covariance(np.stack([xl + lx, yl + ly], axis=-1), Cxy)
    vc, w = vehicle_twist(vp.drs.speed, vp.drs.steering, H=veh.H, L=veh.L)
    t_d = vp.drs.time
    if max_scans is not None and t_scan.size:
        keep = t_d <= t_scan[-1] + 1.0
        t_d, vc, w = t_d[keep], vc[keep], w[keep]
    noise = noise if noise is not None else VICTORIA_NOISE
    gps = np.stack([vp.gps.time, vp.gps.xy[:, 0], vp.gps.xy[:, 1]], axis=-1)
    meta = {
        "scans": int(t_scan.size),
        "detections": int(len(det)),
        "scans_with_trees": int(np.unique(det.scan).size),
        "laser_offset": [lx, ly],
        "vehicle": {"a": veh.a, "b": veh.b, "H": veh.H, "L": veh.L},
        "sigma_range": sigma_range,
        "sigma_bearing": float(sigma_bearing),
        "noise": noise.as_array().tolist(),
        "detector": dict(detector or {}),
        "gps": gps,
    }
    return log_from_velocities(
        t_d,
        vc,
        w,
        t_scan[det.scan],
        z,
        R,
        np.full(len(det), -1, dtype=np.int64),
        noise=noise,
        max_range=float((detector or {}).get("max_range", 40.0)) + np.hypot(lx, ly),
        fov=np.pi,
        name="victoria-park",
        meta=meta,
    )
