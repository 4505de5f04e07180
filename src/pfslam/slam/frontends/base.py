"""The input of landmark SLAM: motion between observation times, and the observations.

Every front end (MRCLAM, Victoria Park, DLR, the simulators) turns its log into one
:class:`LandmarkLog`, which EKF SLAM and FastSLAM read the same way.  A log is a sequence of
``S`` *steps* at the times of the observations (Thrun, Burgard & Fox, *Probabilistic Robotics*,
ch. 10 and 13, where each filter step is one control ``u_t`` followed by one set of measurements
``z_t``):

* ``motion[s]`` is the robot's pose at step ``s`` in the frame of its pose at step ``s - 1`` (the
  odometry increment), with covariance ``motion_cov[s]`` in that frame, so the motion model is
  ``x_s = x_{s-1} ⊕ (motion[s] + e)``, ``e ~ N(0, motion_cov[s])``.  Step 0 is the start: its
  motion is zero.
* ``z[obs_offsets[s]:obs_offsets[s + 1]]`` are the range-bearing observations ``(r, phi)`` of step
  ``s`` in the robot frame, with covariances ``R`` and landmark identities ``ids`` (``-1`` unknown).

The log also says how to chain the odometry between steps, so that a trajectory can be written at
every odometry time (``docs/design.md``, section Files): the pose at odometry time ``t_k`` is
``x_{odom_step[k]} ⊕ odom_rel[k]``.

Motion noise of velocity-driven robots (:func:`log_from_velocities`) is a random walk in the
increment: over a sub-interval of duration ``dt`` in which the robot moves ``d`` metres and turns
``a`` radians, the increment has variances ``k_f d + q_x dt`` along its chord, ``k_l d + q_y dt``
across it and ``k_r a + k_rd d + q_t dt`` in heading (:class:`MotionNoise`); the variances of
consecutive sub-intervals are added through the Jacobians of the composition ``a ⊕ b`` (Lu & Milios
1997; Smith, Self & Cheeseman 1990), so the covariance of an increment does not depend on how finely
the odometry was sampled.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import compose, wrap_angle
from pfslam.interrupt import deferred_interrupt

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "LandmarkLog",
    "LandmarkSLAMResult",
    "MotionNoise",
    "compose_jacobians",
    "interpolate_poses",
    "log_from_increments",
    "log_from_velocities",
    "polar_covariance",
    "trajectory_at_odometry",
]


@dataclass(frozen=True)
class MotionNoise:
    """Random-walk noise of an odometry increment (see the module docstring).

    Parameters
    ----------
    forward : float
        ``k_f``, variance along the motion per metre travelled [m^2/m].
    lateral : float
        ``k_l``, variance across the motion per metre travelled [m^2/m].
    heading : float
        ``k_r``, heading variance per radian turned [rad^2/rad].
    heading_per_m : float
        ``k_rd``, heading variance per metre travelled [rad^2/m].
    per_second : tuple of 3 floats
        ``(q_x, q_y, q_t)`` variances added per second, moving or not [m^2/s, m^2/s, rad^2/s].
    """

    forward: float = 1e-3
    lateral: float = 1e-4
    heading: float = 1e-3
    heading_per_m: float = 1e-3
    per_second: tuple[float, float, float] = (1e-6, 1e-6, 1e-6)

    def __post_init__(self) -> None:
        vals = (self.forward, self.lateral, self.heading, self.heading_per_m, *self.per_second)
        if len(self.per_second) != 3 or not all(np.isfinite(v) and v >= 0 for v in vals):
            raise ValueError(f"MotionNoise: all coefficients must be finite and >= 0, got {self}")

    def as_array(self) -> Array:
        """``(7,)`` = ``(k_f, k_l, k_r, k_rd, q_x, q_y, q_t)``."""
        return np.array([self.forward, self.lateral, self.heading, self.heading_per_m, *self.per_second])


@dataclass(frozen=True, eq=False)
class LandmarkLog:
    """Steps of landmark SLAM (see the module docstring).

    Attributes
    ----------
    times : ndarray, shape (S,)
        Step times [s]; ``times[0]`` is the start.
    motion : ndarray, shape (S, 3)
        Pose at step ``s`` in the frame of the pose at step ``s - 1``; ``motion[0] = 0``.
    motion_cov : ndarray, shape (S, 3, 3)
        Covariance of ``motion[s]`` (in the frame of the pose at step ``s - 1``).
    obs_offsets : ndarray, shape (S + 1,), int64
        Observations of step ``s`` are rows ``obs_offsets[s]:obs_offsets[s + 1]``.
    z : ndarray, shape (K, 2)
        ``(range [m], bearing [rad])`` in the robot frame.
    R : ndarray, shape (K, 2, 2)
        Observation covariances.
    ids : ndarray, shape (K,), int64
        Landmark identities, ``-1`` where unknown.
    odom_times : ndarray, shape (T,)
        Times at which a trajectory is reported (every odometry reading).
    odom_step : ndarray, shape (T,), int64
        The last step at or before each odometry time.
    odom_rel : ndarray, shape (T, 3)
        Odometry pose at ``odom_times[k]`` in the frame of the pose at step ``odom_step[k]``.
    initial_pose : ndarray, shape (3,)
        Pose the filters start at (the ground truth at ``times[0]`` where known, else zero).
    max_range : float
        Sensor range [m] (negative evidence: a landmark closer than this and inside the field of
        view should have been seen).
    fov : float
        Sensor field of view [rad], centred on the robot's x axis.
    gt_times, gt_poses : ndarray, shape (G,), (G, 3), optional
        Ground-truth trajectory.
    gt_landmark_ids, gt_landmarks : ndarray, shape (L,), (L, 2), optional
        Ground-truth landmarks.
    name : str
    meta : dict
        Front-end details (parameters, counts of dropped readings, ...).
    """

    times: Array
    motion: Array
    motion_cov: Array
    obs_offsets: IntArray
    z: Array
    R: Array
    ids: IntArray
    odom_times: Array
    odom_step: IntArray
    odom_rel: Array
    initial_pose: Array = field(default_factory=lambda: np.zeros(3))
    max_range: float = np.inf
    fov: float = 2.0 * np.pi
    gt_times: Array | None = None
    gt_poses: Array | None = None
    gt_landmark_ids: IntArray | None = None
    gt_landmarks: Array | None = None
    name: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        S = self.times.shape[0]
        K = self.z.shape[0]
        T = self.odom_times.shape[0]
        checks = [
            (self.times.shape, (S,), "times"),
            (self.motion.shape, (S, 3), "motion"),
            (self.motion_cov.shape, (S, 3, 3), "motion_cov"),
            (self.obs_offsets.shape, (S + 1,), "obs_offsets"),
            (self.z.shape, (K, 2), "z"),
            (self.R.shape, (K, 2, 2), "R"),
            (self.ids.shape, (K,), "ids"),
            (self.odom_step.shape, (T,), "odom_step"),
            (self.odom_rel.shape, (T, 3), "odom_rel"),
            (self.initial_pose.shape, (3,), "initial_pose"),
        ]
        for got, want, name in checks:
            if got != want:
                raise ValueError(f"LandmarkLog: {name} must have shape {want}, got {got}")
        if S < 1:
            raise ValueError("LandmarkLog: need at least one step")
        if self.obs_offsets[0] != 0 or self.obs_offsets[-1] != K or np.any(np.diff(self.obs_offsets) < 0):
            raise ValueError("LandmarkLog: obs_offsets must rise from 0 to K")
        if T and (self.odom_step.min() < 0 or self.odom_step.max() >= S):
            raise ValueError("LandmarkLog: odom_step out of range")

    @property
    def n_steps(self) -> int:
        return int(self.times.shape[0])

    @property
    def n_observations(self) -> int:
        return int(self.z.shape[0])

    def observations(self, s: int) -> tuple[Array, Array, IntArray]:
        """``(z (k, 2), R (k, 2, 2), ids (k,))`` of step ``s``."""
        a, b = int(self.obs_offsets[s]), int(self.obs_offsets[s + 1])
        return self.z[a:b], self.R[a:b], self.ids[a:b]

    @property
    def known_ids(self) -> IntArray:
        """Sorted distinct identities ``>= 0`` seen in the log."""
        return np.unique(self.ids[self.ids >= 0])

    def dead_reckoning(self) -> Array:
        """Poses ``(S, 3)`` at the steps from chaining the motion from :attr:`initial_pose`."""
        return _chain(self.initial_pose, self.motion)

    def slice_steps(self, stop: int) -> LandmarkLog:
        """The first ``stop`` steps (and the odometry times they cover)."""
        stop = int(min(max(stop, 1), self.n_steps))
        keep = self.odom_step < stop
        if stop < self.n_steps:
            t_end = self.times[stop]
            keep &= self.odom_times < t_end
        return LandmarkLog(
            times=self.times[:stop],
            motion=self.motion[:stop],
            motion_cov=self.motion_cov[:stop],
            obs_offsets=self.obs_offsets[: stop + 1],
            z=self.z[: self.obs_offsets[stop]],
            R=self.R[: self.obs_offsets[stop]],
            ids=self.ids[: self.obs_offsets[stop]],
            odom_times=self.odom_times[keep],
            odom_step=self.odom_step[keep],
            odom_rel=self.odom_rel[keep],
            initial_pose=self.initial_pose,
            max_range=self.max_range,
            fov=self.fov,
            gt_times=self.gt_times,
            gt_poses=self.gt_poses,
            gt_landmark_ids=self.gt_landmark_ids,
            gt_landmarks=self.gt_landmarks,
            name=self.name,
            meta=dict(self.meta),
        )


def _chain(start: Array, motion: Array) -> Array:
    out = np.empty((motion.shape[0], 3))
    x = np.asarray(start, dtype=np.float64)
    for s in range(motion.shape[0]):
        x = compose(x, motion[s]) if s > 0 else x.copy()
        out[s] = x
    return out


def trajectory_at_odometry(log: LandmarkLog, step_poses: ArrayLike) -> Array:
    """Poses ``(T, 3)`` at every odometry time, chained by odometry from the step poses.

    Parameters
    ----------
    log : LandmarkLog
    step_poses : array_like, shape (S, 3)
        Estimated (corrected) poses at the steps.
    """
    p = np.asarray(step_poses, dtype=np.float64)
    if p.shape != (log.n_steps, 3):
        raise ValueError(f"step_poses: expected shape ({log.n_steps}, 3), got {p.shape}")
    return compose(p[log.odom_step], log.odom_rel)


def finished_steps(log: LandmarkLog, done: int) -> LandmarkLog:
    """``log`` cut to the ``done`` steps an interrupted run finished (``KeyboardInterrupt`` again when it
    finished none: there is nothing to return).

    How the landmark filters' ``run`` loops (EKF SLAM, FastSLAM) treat interrupts: in the main thread a
    Ctrl-C is deferred to the end of the step (callback included) being run
    (:func:`pfslam.interrupt.deferred_interrupt`).  A ``KeyboardInterrupt`` raised as an exception
    during step ``s`` (by ``callback``, or outside the main thread) drops that step: the state is
    changed in place, so the part of it the result needs is kept from before each step -- only when
    such an exception can happen, i.e. with a ``callback`` or without the deferral.  A second Ctrl-C
    inside a step (the deferral's escape hatch) otherwise propagates: there is no consistent result
    to return then.
    """
    if done == 0:
        raise KeyboardInterrupt
    return log.slice_steps(done)


def run_steps(
    n_steps: int, step: Callable[[int], None], snapshot: Callable[[], Any], *, with_callback: bool
) -> tuple[int, bool, Any]:
    """Run ``step(s)`` for ``s = 0 .. n_steps - 1`` under the interrupt rules of :func:`finished_steps`.

    ``step`` runs one whole step (the filter's update, its records, the callback and progress);
    ``snapshot()`` returns the part of the state a result needs (taken before each step when an
    interrupt can land inside one: ``with_callback``, or without the deferral).  Returns ``(done,
    interrupted, kept)``: the steps finished, whether the run was interrupted, and the snapshot of the
    state after those steps.
    """
    done = 0
    kept = None  # (steps, snapshot of the state after them)
    interrupted = False
    with deferred_interrupt() as stop:
        # a KeyboardInterrupt can land inside a step only from the callback or without the deferral
        snap = with_callback or not stop.active
        try:
            for s in range(n_steps):
                if stop.requested:
                    break
                if s > 0 and snap:
                    kept = (s, snapshot())
                step(s)
                done = s + 1
        except KeyboardInterrupt:  # keep what was done (docs/design.md, section CLI)
            if not snap:
                raise  # a second Ctrl-C inside a step: the state is half-updated
            interrupted = True
        interrupted = interrupted or stop.requested
    if kept is None or kept[0] != done:  # the state is between steps (not caught in one)
        kept = (done, snapshot())
    return done, interrupted, kept[1]


def compose_jacobians(a: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Jacobians of ``a ⊕ b`` with respect to ``a`` and ``b``.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)

    Returns
    -------
    Ja, Jb : ndarray, shape (..., 3, 3)
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
        raise ValueError(f"compose_jacobians: expected poses (..., 3), got {a.shape}, {b.shape}")
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    c = np.cos(a[..., 2])
    s = np.sin(a[..., 2])
    Ja = np.zeros(shape + (3, 3))
    Ja[..., 0, 0] = 1.0
    Ja[..., 1, 1] = 1.0
    Ja[..., 2, 2] = 1.0
    Ja[..., 0, 2] = -s * b[..., 0] - c * b[..., 1]
    Ja[..., 1, 2] = c * b[..., 0] - s * b[..., 1]
    Jb = np.zeros(shape + (3, 3))
    Jb[..., 0, 0] = c
    Jb[..., 0, 1] = -s
    Jb[..., 1, 0] = s
    Jb[..., 1, 1] = c
    Jb[..., 2, 2] = 1.0
    return Ja, Jb


def polar_covariance(xy: ArrayLike, cov_xy: ArrayLike) -> tuple[Array, Array]:
    """Range-bearing ``(K, 2)`` and covariances ``(K, 2, 2)`` of Cartesian points ``(K, 2)`` with
    covariances ``(K, 2, 2)`` (first-order propagation through ``(hypot, atan2)``)."""
    p = np.asarray(xy, dtype=np.float64)
    C = np.asarray(cov_xy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or C.shape != (p.shape[0], 2, 2):
        raise ValueError(f"polar_covariance: expected (K, 2) and (K, 2, 2), got {p.shape}, {C.shape}")
    r = np.hypot(p[:, 0], p[:, 1])
    if np.any(r <= 0):
        raise ValueError("polar_covariance: a point at the sensor has no bearing")
    J = np.empty((p.shape[0], 2, 2))
    J[:, 0, 0] = p[:, 0] / r
    J[:, 0, 1] = p[:, 1] / r
    J[:, 1, 0] = -p[:, 1] / r**2
    J[:, 1, 1] = p[:, 0] / r**2
    z = np.stack([r, np.arctan2(p[:, 1], p[:, 0])], axis=-1)
    return z, J @ C @ np.swapaxes(J, -1, -2)


# ---------------------------------------------------------------------------------------------
# builders


@njit(cache=True)
def _integrate_kernel(bp, ctrl, is_step, odom_of_bp, noise, motion, motion_cov, odom_step, odom_rel):
    """Walk the breakpoints ``bp (E,)``; ``ctrl (E, 2)`` is the (v, w) held from ``bp[e]`` on."""
    E = bp.shape[0]
    rx = 0.0
    ry = 0.0
    rt = 0.0
    C = np.zeros((3, 3))
    s = -1
    for e in range(E):
        if is_step[e]:
            if s >= 0:
                motion[s + 1, 0] = rx
                motion[s + 1, 1] = ry
                motion[s + 1, 2] = rt
                motion_cov[s + 1] = C
            s += 1
            rx = 0.0
            ry = 0.0
            rt = 0.0
            C[:, :] = 0.0
        k = odom_of_bp[e]
        if k >= 0:
            odom_step[k] = s
            odom_rel[k, 0] = rx
            odom_rel[k, 1] = ry
            odom_rel[k, 2] = rt
        if e + 1 < E:
            dt = bp[e + 1] - bp[e]
            v = ctrl[e, 0]
            w = ctrl[e, 1]
            a = w * dt
            half = 0.5 * a
            sinc = 1.0 if abs(half) < 1e-9 else np.sin(half) / half
            chord = v * dt * sinc
            ix = chord * np.cos(half)
            iy = chord * np.sin(half)
            d = abs(v) * dt
            q0 = noise[0] * d + noise[4] * dt
            q1 = noise[1] * d + noise[5] * dt
            q2 = noise[2] * abs(a) + noise[3] * d + noise[6] * dt
            c = np.cos(rt)
            sn = np.sin(rt)
            # Ja = [[1,0,j02],[0,1,j12],[0,0,1]] (heading error swings the increment)
            j02 = -sn * ix - c * iy
            j12 = c * ix - sn * iy
            # the sub-interval's noise is along and across its chord, at heading rt + a / 2
            cm = np.cos(rt + half)
            sm = np.sin(rt + half)
            c00 = C[0, 0] + 2 * j02 * C[0, 2] + j02 * j02 * C[2, 2]
            c01 = C[0, 1] + j02 * C[1, 2] + j12 * C[0, 2] + j02 * j12 * C[2, 2]
            c11 = C[1, 1] + 2 * j12 * C[1, 2] + j12 * j12 * C[2, 2]
            c02 = C[0, 2] + j02 * C[2, 2]
            c12 = C[1, 2] + j12 * C[2, 2]
            c22 = C[2, 2]
            # + rot(rt + a/2) diag(q0, q1) rot^T on (x, y), q2 on the heading
            c00 += cm * cm * q0 + sm * sm * q1
            c01 += cm * sm * (q0 - q1)
            c11 += sm * sm * q0 + cm * cm * q1
            c22 += q2
            # heading noise building up along the sub-interval swings its own chord: lateral
            # variance q2 chord^2 / 3, covariance with the heading q2 chord / 2 (integrated random walk)
            lev = q2 * chord * chord / 3.0
            c00 += lev * sm * sm
            c01 -= lev * sm * cm
            c11 += lev * cm * cm
            c02 -= 0.5 * q2 * chord * sm
            c12 += 0.5 * q2 * chord * cm
            C[0, 0] = c00
            C[0, 1] = c01
            C[1, 0] = c01
            C[1, 1] = c11
            C[0, 2] = c02
            C[2, 0] = c02
            C[1, 2] = c12
            C[2, 1] = c12
            C[2, 2] = c22
            rx += c * ix - sn * iy
            ry += sn * ix + c * iy
            rt += a
    return s + 1


def _group_observations(obs_times: Array, t_start: float, t_end: float, tol: float):
    """Unique observation times in ``[t_start, t_end]`` (within ``tol``) and each row's group."""
    order = np.argsort(obs_times, kind="stable")
    t = obs_times[order]
    inside = (t >= t_start - tol) & (t <= t_end + tol)
    order = order[inside]
    t = t[inside]
    if t.size == 0:
        return np.zeros(0), order, np.zeros(0, dtype=np.int64)
    new = np.concatenate([[True], np.diff(t) > tol])
    group = np.cumsum(new) - 1
    times = t[new]
    return np.clip(times, t_start, t_end), order, group


def log_from_velocities(
    odom_times: ArrayLike,
    v: ArrayLike,
    w: ArrayLike,
    obs_times: ArrayLike,
    z: ArrayLike,
    R: ArrayLike,
    ids: ArrayLike,
    *,
    noise: MotionNoise,
    time_tol: float = 1e-6,
    **kw: Any,
) -> LandmarkLog:
    """Build a log from velocity odometry (held from each reading to the next) and timed observations.

    Steps are the start (``odom_times[0]``) and every distinct observation time (observations less
    than ``time_tol`` apart are one step).  Observations outside the odometry's time span are dropped
    and counted in ``meta["dropped_outside_odometry"]``.

    Parameters
    ----------
    odom_times : array_like, shape (T,)
        Increasing times of the odometry readings.
    v, w : array_like, shape (T,)
        Forward [m/s] and angular [rad/s] velocity held from ``odom_times[k]`` to ``odom_times[k+1]``.
    obs_times : array_like, shape (K,)
    z : array_like, shape (K, 2)
        ``(range, bearing)`` in the robot frame.
    R : array_like, shape (K, 2, 2) or (2, 2)
    ids : array_like, shape (K,)
        Landmark identities (``-1`` unknown).
    noise : MotionNoise
    time_tol : float
    **kw
        Further :class:`LandmarkLog` fields (``initial_pose``, ``max_range``, ``fov``, ``gt_*``,
        ``name``, ``meta``).

    Returns
    -------
    LandmarkLog
    """
    t_o = np.asarray(odom_times, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if t_o.ndim != 1 or t_o.size < 1 or v.shape != t_o.shape or w.shape != t_o.shape:
        raise ValueError(f"odom_times, v, w must be (T,) with T >= 1; got {t_o.shape}, {v.shape}, {w.shape}")
    if np.any(np.diff(t_o) < 0):
        raise ValueError("odom_times must be non-decreasing")
    t_obs = np.asarray(obs_times, dtype=np.float64).reshape(-1)
    zz = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    K = t_obs.shape[0]
    RR = _obs_cov(R, K)
    ii = np.asarray(ids, dtype=np.int64).reshape(-1)
    if zz.shape[0] != K or ii.shape[0] != K:
        raise ValueError(f"obs_times ({K},), z {zz.shape}, ids {ii.shape} do not match")
    step_t, order, group = _group_observations(t_obs, float(t_o[0]), float(t_o[-1]), time_tol)
    dropped = K - order.size
    if step_t.size and step_t[0] <= t_o[0]:
        has_start_obs = True
        step_times = step_t
        obs_step = group
    else:
        has_start_obs = False
        step_times = np.concatenate([[t_o[0]], step_t])
        obs_step = group + 1
    S = step_times.shape[0]
    # breakpoints: odometry times and step times, a step before an odometry reading at equal times
    bp = np.concatenate([step_times, t_o])
    is_step = np.concatenate([np.ones(S, dtype=np.bool_), np.zeros(t_o.size, dtype=np.bool_)])
    odom_of = np.concatenate([np.full(S, -1, dtype=np.int64), np.arange(t_o.size, dtype=np.int64)])
    o = np.lexsort((~is_step, bp))
    bp, is_step, odom_of = bp[o], is_step[o], odom_of[o]
    ci = np.clip(np.searchsorted(t_o, bp, side="right") - 1, 0, t_o.size - 1)
    ctrl = np.stack([v[ci], w[ci]], axis=-1)
    ctrl[bp >= t_o[-1]] = 0.0
    motion = np.zeros((S, 3))
    motion_cov = np.zeros((S, 3, 3))
    odom_step = np.zeros(t_o.size, dtype=np.int64)
    odom_rel = np.zeros((t_o.size, 3))
    n = _integrate_kernel(
        bp, ctrl, is_step, odom_of, noise.as_array(), motion, motion_cov, odom_step, odom_rel
    )
    assert n == S
    motion[:, 2] = wrap_angle(motion[:, 2])
    odom_rel[:, 2] = wrap_angle(odom_rel[:, 2])
    counts = np.bincount(obs_step, minlength=S)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    meta = dict(kw.pop("meta", {}) or {})
    meta.setdefault("dropped_outside_odometry", int(dropped))
    meta.setdefault("observation_at_start", bool(has_start_obs))
    return LandmarkLog(
        times=step_times,
        motion=motion,
        motion_cov=motion_cov,
        obs_offsets=offsets,
        z=zz[order],
        R=RR[order],
        ids=ii[order],
        odom_times=t_o.copy(),
        odom_step=odom_step,
        odom_rel=odom_rel,
        meta=meta,
        **kw,
    )


def _obs_cov(R: ArrayLike, K: int) -> Array:
    RR = np.asarray(R, dtype=np.float64)
    if RR.shape == (2, 2):
        RR = np.broadcast_to(RR, (K, 2, 2)).copy()
    if RR.shape != (K, 2, 2):
        raise ValueError(f"R must have shape (2, 2) or ({K}, 2, 2), got {RR.shape}")
    return RR


def log_from_increments(
    times: ArrayLike,
    increments: ArrayLike,
    increment_covs: ArrayLike,
    obs_step: ArrayLike,
    z: ArrayLike,
    R: ArrayLike,
    ids: ArrayLike,
    **kw: Any,
) -> LandmarkLog:
    """Build a log from pose increments with covariances and observations made at the poses.

    Parameters
    ----------
    times : array_like, shape (P,)
        Times of the poses ``0 .. P-1`` (pose 0 is the start).
    increments : array_like, shape (P - 1, 3)
        Pose ``p`` in the frame of pose ``p - 1`` (``p = 1 .. P-1``).
    increment_covs : array_like, shape (P - 1, 3, 3)
    obs_step : array_like, shape (K,), int
        Pose index at which each observation was made.
    z, R, ids : observations (see :func:`log_from_velocities`)
    **kw
        Further :class:`LandmarkLog` fields.

    Returns
    -------
    LandmarkLog
        One step per pose (a pose without observations is still a step); ``odom_times = times``.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    P = t.shape[0]
    inc = np.asarray(increments, dtype=np.float64)
    cov = np.asarray(increment_covs, dtype=np.float64)
    if inc.shape != (P - 1, 3) or cov.shape != (P - 1, 3, 3):
        raise ValueError(
            f"increments must be ({P - 1}, 3) and covs ({P - 1}, 3, 3), got {inc.shape}, {cov.shape}"
        )
    st = np.asarray(obs_step, dtype=np.int64).reshape(-1)
    zz = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    K = st.shape[0]
    RR = _obs_cov(R, K)
    ii = np.asarray(ids, dtype=np.int64).reshape(-1)
    if zz.shape[0] != K or ii.shape[0] != K:
        raise ValueError(f"obs_step ({K},), z {zz.shape}, ids {ii.shape} do not match")
    if K and (st.min() < 0 or st.max() >= P):
        raise ValueError(f"obs_step must lie in [0, {P})")
    order = np.argsort(st, kind="stable")
    counts = np.bincount(st, minlength=P)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    motion = np.concatenate([np.zeros((1, 3)), inc], axis=0)
    motion[:, 2] = wrap_angle(motion[:, 2])
    mcov = np.concatenate([np.zeros((1, 3, 3)), cov], axis=0)
    return LandmarkLog(
        times=t.copy(),
        motion=motion,
        motion_cov=mcov,
        obs_offsets=offsets,
        z=zz[order],
        R=RR[order],
        ids=ii[order],
        odom_times=t.copy(),
        odom_step=np.arange(P, dtype=np.int64),
        odom_rel=np.zeros((P, 3)),
        **kw,
    )


def interpolate_poses(t_query: ArrayLike, t: ArrayLike, poses: ArrayLike) -> Array:
    """Linear interpolation of poses ``(G, 3)`` at times ``t (G,)`` (headings unwrapped first).

    Queries outside ``[t[0], t[-1]]`` get the end poses.  Returns ``(Q, 3)``.
    """
    tq = np.asarray(t_query, dtype=np.float64).reshape(-1)
    tt = np.asarray(t, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    if p.shape != (tt.shape[0], 3) or tt.shape[0] == 0:
        raise ValueError(f"interpolate_poses: expected t (G,) and poses (G, 3), got {tt.shape}, {p.shape}")
    th = np.unwrap(p[:, 2])
    return np.stack(
        [np.interp(tq, tt, p[:, 0]), np.interp(tq, tt, p[:, 1]), wrap_angle(np.interp(tq, tt, th))], axis=-1
    )


@dataclass(frozen=True, eq=False)
class LandmarkSLAMResult:
    """Output of a landmark SLAM run over a :class:`LandmarkLog`.

    Attributes
    ----------
    algorithm : str
        ``"ekf"``, ``"fastslam1"`` or ``"fastslam2"``.
    times : ndarray, shape (S,)
        Step times.
    poses : ndarray, shape (S, 3)
        The reported path: the EKF's filtered means; for FastSLAM the path of the most probable
        particle at the end (its ancestors' poses, Montemerlo et al. 2002, sec. 4).
    filtered_poses : ndarray, shape (S, 3)
        Filtered estimate after each step (EKF mean; FastSLAM weighted particle mean).
    pose_covs : ndarray, shape (S, 3, 3)
        Filtered pose covariance after each step (EKF block; FastSLAM weighted particle covariance).
    landmarks : ndarray, shape (L, 2)
        Final landmark means (FastSLAM: of the most probable particle).
    landmark_covs : ndarray, shape (L, 2, 2)
    landmark_ids : ndarray of int64, shape (L,)
        Identity of each landmark (the log's id with known association, a running label otherwise).
    landmark_seen : ndarray of int64, shape (L,)
        How often each landmark was observed (paired with a measurement, its first sighting included).
    associations : ndarray of int64, shape (K,)
        Landmark id each observation of the log was paired with (``-1``: discarded).
    odom_times : ndarray, shape (T,)
    trajectory : ndarray, shape (T, 3)
        :attr:`poses` chained by odometry to every odometry time.
    ess : ndarray, shape (S,)
        Effective sample size after each step (FastSLAM; ones for the EKF).
    resampled : ndarray of bool, shape (S,)
    timings : dict
        Seconds (``total``, ``per_step``).
    params : dict
        The configuration used.
    stats : dict
        Counters (new landmarks, pruned landmarks, discarded observations, ...).
    """

    algorithm: str
    times: Array
    poses: Array
    filtered_poses: Array
    pose_covs: Array
    landmarks: Array
    landmark_covs: Array
    landmark_ids: IntArray
    landmark_seen: IntArray
    associations: IntArray
    odom_times: Array
    trajectory: Array
    ess: Array
    resampled: NDArray[np.bool_]
    timings: dict[str, float] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
