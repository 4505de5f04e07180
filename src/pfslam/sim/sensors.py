"""Simulated sensors: a 2-D lidar, people walking through the world, a range-bearing sensor.

* :class:`Lidar` -- exact ray/segment (and ray/circle, for people) intersection, then the beam
  model's mixture of Thrun et al., *Probabilistic Robotics*, sec. 6.3 (Table 6.1): a Gaussian hit
  around the true range, unexpected short readings (exponential truncated at the true range),
  max-range dropouts and uniform random readings.
* :class:`People` -- discs walking at constant speed between random goals along A* paths, pausing
  a while at each goal; seen by the lidar but absent from the map (dynamic obstacles, sec. 6.3.3).
* :class:`RangeBearingSensor` -- point-landmark detections ``(range, bearing)`` with Gaussian noise,
  a limited field of view, occlusion by walls and false detections (sec. 6.6, eq. 6.40).

Randomness comes from the ``rng`` passed to each call; the compiled ray casting draws nothing.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import compose, wrap_angle
from pfslam.types import LandmarkObservations

from .robot import GridPlanner
from .world import World

Array = NDArray[np.float64]

__all__ = ["Lidar", "People", "RangeBearingSensor", "cast_segments"]


@numba.njit(cache=True)
def _cast(poses, angles, segs, circles, out):  # pragma: no cover - compiled
    """Distance along each beam to the first wall or circle; ``inf`` where nothing is hit.

    poses (T, 3) sensor poses; angles (B,) in the sensor frame; segs (S, 4); circles (T, C, 3)
    ``(cx, cy, r)`` per pose (circles that contain the sensor are ignored); out (T, B).
    """
    n_t = poses.shape[0]
    n_b = angles.shape[0]
    n_s = segs.shape[0]
    n_c = circles.shape[1]
    for k in range(n_t):
        px = poses[k, 0]
        py = poses[k, 1]
        th = poses[k, 2]
        for b in range(n_b):
            a = th + angles[b]
            dx = math.cos(a)
            dy = math.sin(a)
            best = np.inf
            for s in range(n_s):
                ax = segs[s, 0]
                ay = segs[s, 1]
                ex = segs[s, 2] - ax
                ey = segs[s, 3] - ay
                den = dx * ey - dy * ex
                if den == 0.0:
                    continue
                wx = ax - px
                wy = ay - py
                t = (wx * ey - wy * ex) / den
                if t < 0.0 or t >= best:
                    continue
                u = (wx * dy - wy * dx) / den
                if 0.0 <= u <= 1.0:
                    best = t
            for c in range(n_c):
                wx = px - circles[k, c, 0]
                wy = py - circles[k, c, 1]
                r = circles[k, c, 2]
                cq = wx * wx + wy * wy - r * r
                if cq <= 0.0:
                    continue
                bq = dx * wx + dy * wy
                disc = bq * bq - cq
                if disc < 0.0:
                    continue
                t = -bq - math.sqrt(disc)
                if 0.0 <= t < best:
                    best = t
            out[k, b] = best


def cast_segments(
    poses: ArrayLike, angles: ArrayLike, segments: ArrayLike, circles: ArrayLike | None = None
) -> Array:
    """Exact distance along beams to the nearest segment or circle.

    Parameters
    ----------
    poses : array_like, shape (T, 3)
        Sensor poses in the world frame.
    angles : array_like, shape (B,)
        Beam angles in the sensor frame.
    segments : array_like, shape (S, 4)
        ``(x1, y1, x2, y2)``.
    circles : array_like, shape (T, C, 3) or (C, 3), optional
        ``(cx, cy, r)`` (per pose, or shared); circles containing the sensor are ignored.

    Returns
    -------
    ndarray, shape (T, B)
        Ranges; ``inf`` where a beam hits nothing.
    """
    p = np.ascontiguousarray(poses, dtype=np.float64)
    a = np.ascontiguousarray(angles, dtype=np.float64)
    s = np.ascontiguousarray(segments, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"cast_segments: poses must have shape (T, 3), got {p.shape}")
    if a.ndim != 1:
        raise ValueError(f"cast_segments: angles must have shape (B,), got {a.shape}")
    if s.ndim != 2 or s.shape[1] != 4:
        s = s.reshape(-1, 4) if s.size == 0 else s
        if s.ndim != 2 or s.shape[1] != 4:
            raise ValueError(f"cast_segments: segments must have shape (S, 4), got {s.shape}")
    if circles is None:
        c = np.zeros((p.shape[0], 0, 3))
    else:
        c = np.asarray(circles, dtype=np.float64)
        if c.ndim == 2:
            c = np.broadcast_to(c, (p.shape[0],) + c.shape)
        if c.ndim != 3 or c.shape[0] != p.shape[0] or c.shape[2] != 3:
            raise ValueError(f"cast_segments: circles must have shape (T, C, 3) or (C, 3), got {c.shape}")
        c = np.ascontiguousarray(c)
    out = np.empty((p.shape[0], a.shape[0]))
    _cast(p, a, s, c, out)
    return out


# ----------------------------------------------------------------------------------------------
# people


class People:
    """People walking through the free space of a world, as discs of radius ``radius``.

    Each person starts at a random free point, walks at a constant speed (``speed`` +-20 %, drawn
    once per person) along A* paths to random goals in the same connected free space, and pauses
    at each goal for a time uniform in ``pause``.  Walks are generated on demand, each person's from
    a private generator seeded from ``rng`` at construction, so positions at given times depend only
    on that seed, not on the order or range of queries.

    Parameters
    ----------
    n : int
        Number of people.
    world : World
    rng : numpy.random.Generator
        Consumed once (one integer) at construction.
    speed : float
        Mean walking speed in m/s.
    radius : float
        Disc radius in metres.
    pause : (float, float)
        Range of the pause at each goal in seconds.
    planner : GridPlanner, optional
        Planner for the walks (default: clearance ``radius + 0.1`` at 0.1 m).
    """

    def __init__(
        self,
        n: int,
        world: World,
        rng: np.random.Generator,
        speed: float = 0.6,
        *,
        radius: float = 0.25,
        pause: tuple[float, float] = (0.0, 4.0),
        planner: GridPlanner | None = None,
    ) -> None:
        from scipy.ndimage import label

        if n < 0 or not speed > 0 or not radius > 0 or not 0 <= pause[0] <= pause[1]:
            raise ValueError("People: need n >= 0, speed > 0, radius > 0 and 0 <= pause[0] <= pause[1]")
        self.n = int(n)
        self.radius = float(radius)
        self.pause = (float(pause[0]), float(pause[1]))
        seq = np.random.SeedSequence(int(rng.integers(0, 2**63 - 1)))
        setup, *walks = (np.random.default_rng(s) for s in seq.spawn(self.n + 1))
        self._rngs = walks  # one stream per person: a walk does not depend on how far others went
        if self.n == 0:
            return
        self.planner = planner or GridPlanner(world, clearance=radius + 0.1, resolution=0.1, comfort=0.6)
        labels, n_lab = label(self.planner.valid)
        sizes = np.bincount(labels.ravel(), minlength=n_lab + 1)
        sizes[0] = 0
        biggest = int(np.argmax(sizes))
        self._cells = np.flatnonzero(labels.ravel() == biggest)
        self.speeds = speed * setup.uniform(0.8, 1.2, size=self.n)
        start = self.planner.cell_centres(self._cells[setup.integers(0, self._cells.size, size=self.n)])
        self._times: list[list[Array]] = [[np.zeros(1)] for _ in range(self.n)]
        self._points: list[list[Array]] = [[start[i][None]] for i in range(self.n)]
        self._t_end = np.zeros(self.n)
        self._last = start.copy()
        self._cache: list[tuple[Array, Array]] | None = None

    def _extend(self, i: int, t: float) -> None:
        while self._t_end[i] < t:
            rng = self._rngs[i]
            goal = self.planner.cell_centres(self._cells[rng.integers(0, self._cells.size, size=1)])[0]
            leg = self.planner.plan(self._last[i], goal)
            leg[0] = self._last[i]
            seg = np.hypot(*np.diff(leg, axis=0).T)
            times = self._t_end[i] + np.concatenate([[0.0], np.cumsum(seg)]) / self.speeds[i]
            wait = rng.uniform(*self.pause)
            if times[-1] == self._t_end[i] and wait == 0.0:
                wait = 1.0  # the goal was where the person stood: stand a second rather than loop
            self._times[i].append(np.append(times[1:], times[-1] + wait))
            self._points[i].append(np.vstack([leg[1:], leg[-1:]]))
            self._t_end[i] = times[-1] + wait
            self._last[i] = leg[-1]
        self._cache = None

    def positions(self, t: float | ArrayLike) -> Array:
        """Centres of the people at time(s) ``t``.

        Parameters
        ----------
        t : float or array_like, shape (T,)
            Seconds since the start (>= 0).

        Returns
        -------
        ndarray, shape (n, 2) for scalar ``t``, else (T, n, 2)
        """
        ts = np.asarray(t, dtype=np.float64)
        scalar = ts.ndim == 0
        ts = np.atleast_1d(ts)
        if ts.ndim != 1:
            raise ValueError(f"People.positions: t must be a scalar or shape (T,), got {ts.shape}")
        out = np.zeros((ts.shape[0], self.n, 2))
        if self.n == 0:
            return out[0] if scalar else out
        t_max = float(ts.max())
        for i in range(self.n):
            if self._t_end[i] < t_max:
                self._extend(i, t_max)
        if self._cache is None:
            self._cache = [
                (np.concatenate(self._times[i]), np.concatenate(self._points[i], axis=0))
                for i in range(self.n)
            ]
        for i, (tt, pp) in enumerate(self._cache):
            out[:, i, 0] = np.interp(ts, tt, pp[:, 0])
            out[:, i, 1] = np.interp(ts, tt, pp[:, 1])
        return out[0] if scalar else out

    def circles(self, t: float | ArrayLike) -> Array:
        """``(cx, cy, r)`` of the people at time(s) ``t``: ``(n, 3)`` or ``(T, n, 3)``."""
        p = self.positions(t)
        r = np.full(p.shape[:-1] + (1,), self.radius)
        return np.concatenate([p, r], axis=-1)


# ----------------------------------------------------------------------------------------------
# lidar


class Lidar:
    """A 2-D scanning lidar in a :class:`World`, optionally with :class:`People`.

    Parameters
    ----------
    world : World
        Its walls are what the beams hit.
    n_beams : int
        Number of beams.
    fov : float
        Field of view in radians.  ``2 pi``: beams at ``-pi + 2 pi i / n``; otherwise
        ``linspace(-fov/2, fov/2, n)``.
    max_range : float
        Maximum range in metres; beams with nothing nearer read ``max_range`` ("no return").
    sigma : float
        Standard deviation of the Gaussian range noise of a hit, metres.
    p_short : float
        Probability of an unexpected short reading, exponential with rate ``lambda_short``
        truncated to ``[0, true range]``.
    p_dropout : float
        Probability of a max-range dropout (reading ``max_range``).
    p_rand : float
        Probability of a reading uniform in ``[0, max_range)``.
    lambda_short : float
        Rate of the short-reading exponential, 1/m.
    offset : array_like, shape (3,)
        Pose of the lidar in the robot frame.
    people : People, optional
        Moving discs the beams also hit (not part of the world's map).
    """

    def __init__(
        self,
        world: World,
        n_beams: int = 360,
        fov: float = 2 * np.pi,
        max_range: float = 30.0,
        sigma: float = 0.01,
        p_short: float = 0.0,
        p_dropout: float = 0.0,
        p_rand: float = 0.0,
        *,
        lambda_short: float = 1.0,
        offset: ArrayLike = (0.0, 0.0, 0.0),
        people: People | None = None,
    ) -> None:
        if n_beams < 1:
            raise ValueError(f"Lidar: n_beams must be >= 1, got {n_beams}")
        if not 0 < fov <= 2 * np.pi + 1e-12:
            raise ValueError(f"Lidar: fov must be in (0, 2 pi], got {fov}")
        if not max_range > 0 or not sigma >= 0 or not lambda_short > 0:
            raise ValueError("Lidar: need max_range > 0, sigma >= 0, lambda_short > 0")
        ps = (p_short, p_dropout, p_rand)
        if min(ps) < 0 or sum(ps) > 1:
            raise ValueError(f"Lidar: p_short, p_dropout, p_rand must be >= 0 with sum <= 1, got {ps}")
        off = np.asarray(offset, dtype=np.float64)
        if off.shape != (3,):
            raise ValueError(f"Lidar: offset must have shape (3,), got {off.shape}")
        self.world = world
        self.n_beams = int(n_beams)
        self.fov = float(fov)
        self.max_range = float(max_range)
        self.sigma = float(sigma)
        self.p_short = float(p_short)
        self.p_dropout = float(p_dropout)
        self.p_rand = float(p_rand)
        self.lambda_short = float(lambda_short)
        self.offset = off
        self.people = people
        if abs(self.fov - 2 * np.pi) < 1e-12:
            self.angles = -np.pi + 2 * np.pi * np.arange(self.n_beams) / self.n_beams
        elif self.n_beams == 1:
            self.angles = np.zeros(1)
        else:
            self.angles = np.linspace(-self.fov / 2, self.fov / 2, self.n_beams)

    def params(self) -> dict:
        """The sensor parameters as a plain dict (for logs and summaries)."""
        return {
            "n_beams": self.n_beams,
            "fov": self.fov,
            "max_range": self.max_range,
            "sigma": self.sigma,
            "p_short": self.p_short,
            "p_dropout": self.p_dropout,
            "p_rand": self.p_rand,
            "lambda_short": self.lambda_short,
            "offset": self.offset.tolist(),
        }

    def sensor_poses(self, true_poses: ArrayLike) -> Array:
        """Lidar poses in the world, ``robot ⊕ offset``: ``(T, 3) -> (T, 3)``."""
        return compose(np.asarray(true_poses, dtype=np.float64), self.offset)

    def true_ranges(self, true_poses: ArrayLike, t: float | ArrayLike = 0.0) -> Array:
        """Noise-free ranges (``inf`` where nothing is hit) for robot poses ``(T, 3)`` at times ``t``.

        Returns
        -------
        ndarray, shape (T, B)
        """
        p = np.asarray(true_poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"Lidar: true_poses must have shape (T, 3), got {p.shape}")
        ts = np.broadcast_to(np.asarray(t, dtype=np.float64), (p.shape[0],))
        circles = None
        if self.people is not None and self.people.n > 0:
            circles = self.people.circles(ts)
        return cast_segments(self.sensor_poses(p), self.angles, self.world.walls, circles)

    def corrupt(self, true_ranges: ArrayLike, rng: np.random.Generator) -> Array:
        """Apply the beam-model noise to true ranges ``(..., B)`` (``inf`` = no return) -> ``(..., B)``.

        Draws ``3 * size`` uniforms then ``size`` normals from ``rng``.
        """
        z_true = np.minimum(np.asarray(true_ranges, dtype=np.float64), self.max_range)
        u = rng.random((3,) + z_true.shape)
        noise = rng.standard_normal(z_true.shape)
        z_max = self.max_range
        hit = np.where(z_true >= z_max, z_max, np.clip(z_true + self.sigma * noise, 0.0, z_max))
        # short: inverse CDF of the exponential truncated to [0, z_true]
        short = -np.log1p(-u[1] * (-np.expm1(-self.lambda_short * z_true))) / self.lambda_short
        rand = u[2] * z_max
        kind = u[0]
        c1 = self.p_dropout
        c2 = c1 + self.p_rand
        c3 = c2 + self.p_short
        return np.where(kind < c1, z_max, np.where(kind < c2, rand, np.where(kind < c3, short, hit)))

    def scan(self, true_pose: ArrayLike, t: float, rng: np.random.Generator) -> Array:
        """One noisy scan from the robot pose ``(3,)`` at time ``t`` -> ranges ``(B,)``."""
        p = np.asarray(true_pose, dtype=np.float64)
        if p.shape != (3,):
            raise ValueError(f"Lidar.scan: true_pose must have shape (3,), got {p.shape}")
        return self.corrupt(self.true_ranges(p[None], t)[0], rng)

    def scan_many(self, true_poses: ArrayLike, times: ArrayLike, rng: np.random.Generator) -> Array:
        """Noisy scans from robot poses ``(T, 3)`` at ``times (T,)`` -> ranges ``(T, B)``."""
        p = np.asarray(true_poses, dtype=np.float64)
        ts = np.asarray(times, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or ts.shape != (p.shape[0],):
            raise ValueError(f"Lidar.scan_many: need poses (T, 3) and times (T,), got {p.shape}, {ts.shape}")
        return self.corrupt(self.true_ranges(p, ts), rng)


# ----------------------------------------------------------------------------------------------
# range-bearing


class RangeBearingSensor:
    """Detections of point landmarks as ``(range, bearing)`` in the robot frame.

    A landmark is detected with probability ``p_detect`` when it lies within ``[min_range,
    max_range]``, within ``+-fov/2`` of the heading and (if walls are given) is not hidden behind a
    wall.  Detections get Gaussian noise ``(sigma_r, sigma_b)``.  False detections are added, their
    number Poisson with mean ``p_false`` per observation, uniform in range and bearing over the
    field of view, with id ``-1``.

    Parameters
    ----------
    max_range : float
    fov : float
        Field of view in radians (``2 pi`` = all round).
    sigma_r : float
        Range noise standard deviation, metres.
    sigma_b : float
        Bearing noise standard deviation, radians.
    p_false : float
        Mean number of false detections per observation.
    p_detect : float
        Probability of detecting a visible landmark.
    min_range : float
    known_ids : bool
        Report the landmark ids (true detections); ``False`` reports ``-1`` for all.
    """

    def __init__(
        self,
        max_range: float = 10.0,
        fov: float = np.pi,
        sigma_r: float = 0.1,
        sigma_b: float = np.deg2rad(2.0),
        p_false: float = 0.0,
        *,
        p_detect: float = 1.0,
        min_range: float = 0.1,
        known_ids: bool = True,
    ) -> None:
        if not max_range > min_range >= 0:
            raise ValueError(
                f"RangeBearingSensor: need max_range > min_range >= 0, got {max_range}, {min_range}"
            )
        if not 0 < fov <= 2 * np.pi + 1e-12:
            raise ValueError(f"RangeBearingSensor: fov must be in (0, 2 pi], got {fov}")
        if sigma_r < 0 or sigma_b < 0 or p_false < 0 or not 0 <= p_detect <= 1:
            raise ValueError("RangeBearingSensor: need sigma_r, sigma_b, p_false >= 0 and p_detect in [0, 1]")
        self.max_range = float(max_range)
        self.fov = float(fov)
        self.sigma_r = float(sigma_r)
        self.sigma_b = float(sigma_b)
        self.p_false = float(p_false)
        self.p_detect = float(p_detect)
        self.min_range = float(min_range)
        self.known_ids = bool(known_ids)

    def params(self) -> dict:
        """The sensor parameters as a plain dict."""
        return {
            "max_range": self.max_range,
            "fov": self.fov,
            "sigma_r": self.sigma_r,
            "sigma_b": self.sigma_b,
            "p_false": self.p_false,
            "p_detect": self.p_detect,
            "min_range": self.min_range,
            "known_ids": self.known_ids,
        }

    def visible(
        self, pose: ArrayLike, landmarks: ArrayLike, walls: ArrayLike | None = None
    ) -> NDArray[np.bool_]:
        """Which landmarks ``(L, 2)`` are in view from ``pose (3,)`` -> ``(L,)`` bool."""
        pose = np.asarray(pose, dtype=np.float64)
        lm = np.asarray(landmarks, dtype=np.float64).reshape(-1, 2)
        if pose.shape != (3,):
            raise ValueError(f"RangeBearingSensor: pose must have shape (3,), got {pose.shape}")
        d = lm - pose[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
        ok = (r >= self.min_range) & (r <= self.max_range) & (np.abs(b) <= self.fov / 2 + 1e-12)
        if walls is not None and np.any(ok):
            w = np.asarray(walls, dtype=np.float64).reshape(-1, 4)
            hit = cast_segments(pose[None], b[ok], w)[0]
            ok[np.flatnonzero(ok)] = hit >= r[ok] - 1e-9
        return ok

    def observe(
        self,
        pose: ArrayLike,
        landmarks: ArrayLike,
        t: float,
        rng: np.random.Generator,
        walls: ArrayLike | None = None,
    ) -> LandmarkObservations:
        """One observation from the true robot pose ``(3,)``.

        Parameters
        ----------
        pose : array_like, shape (3,)
        landmarks : array_like, shape (L, 2)
            True landmark positions; landmark ``i`` has id ``i``.
        t : float
            Timestamp recorded with the observation.
        rng : numpy.random.Generator
            Draws ``L`` uniforms, ``2 L`` normals, one Poisson count ``F`` and ``2 F`` uniforms.
        walls : array_like, shape (S, 4), optional
            Occluding walls.

        Returns
        -------
        LandmarkObservations
            ``z (K, 2)``: true detections (by increasing id) then false ones; ``ids (K,)``.
        """
        pose = np.asarray(pose, dtype=np.float64)
        lm = np.asarray(landmarks, dtype=np.float64).reshape(-1, 2)
        n = lm.shape[0]
        vis = self.visible(pose, lm, walls)
        u = rng.random(n)
        e = rng.standard_normal((n, 2))
        n_false = int(rng.poisson(self.p_false)) if self.p_false > 0 else 0
        uf = rng.random((n_false, 2))
        det = vis & (u < self.p_detect)
        d = lm[det] - pose[:2]
        r = np.hypot(d[:, 0], d[:, 1]) + self.sigma_r * e[det, 0]
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2] + self.sigma_b * e[det, 1])
        rf = self.min_range + uf[:, 0] * (self.max_range - self.min_range)
        bf = wrap_angle((uf[:, 1] - 0.5) * self.fov)
        z = np.concatenate([np.stack([np.maximum(r, 0.0), b], axis=1), np.stack([rf, bf], axis=1)], axis=0)
        ids = np.concatenate([np.flatnonzero(det), np.full(n_false, -1)]).astype(np.int64)
        if not self.known_ids:
            ids[:] = -1
        return LandmarkObservations(timestamp=float(t), z=z.reshape(-1, 2), ids=ids)
