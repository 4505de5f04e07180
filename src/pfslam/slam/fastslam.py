"""FastSLAM 1.0 and 2.0: Rao-Blackwellized particle filters over paths with per-particle landmark EKFs.

* **FastSLAM 1.0** (Montemerlo, Thrun, Koller & Wegbreit, AAAI 2002; Thrun, Burgard & Fox,
  *Probabilistic Robotics*, sec. 13.3-13.5, Tables 13.1 and 13.2): each particle samples its pose
  from the motion model, then updates the 2-D EKF of every observed landmark; its weight is the
  predictive likelihood ``N(z; h(x, mu), H Sigma H^T + R)``.
* **FastSLAM 2.0** (Montemerlo, Thrun, Koller & Wegbreit, IJCAI 2003, sec. 3; Thrun et al.
  sec. 13.6-13.7): the pose is sampled from the proposal that includes the current observations.
  Starting from the motion prediction ``N(mu_x, Sigma_x)``, each paired observation in turn updates
  it with the Kalman step of ``z = h(x, m)`` linearized at ``mu_x``, with noise
  ``Q_j = R + H_m Sigma_j H_m^T``::

      S = H_x Sigma_x H_x^T + Q_j,   K = Sigma_x H_x^T S^-1,   mu_x += K nu,
      Sigma_x <- (I - K H_x) Sigma_x (I - K H_x)^T + K Q_j K^T   (Joseph form)

  and the weight gains ``log N(nu; 0, S)``, the likelihood of the observation under the proposal
  built from the ones before it (the chain rule over the observations of the step).  The pose is
  drawn once from the final ``N(mu_x, Sigma_x)``; the landmark EKFs are then updated at it.
* **Data association** per particle (Thrun et al. Table 13.2, Montemerlo et al. 2003 sec. 4): the
  maximum-likelihood landmark among those within the Mahalanobis gate ``new_landmark`` (a
  chi-square quantile, with the particle's own innovation covariance), or a new landmark when none
  is; each landmark takes at most one observation per scan.  A new landmark weighs ``p0``, the
  density of a match at that gate under the observation noise alone.  With known association an
  observation beyond the ``outlier`` gate counts as clutter (no update) and weighs the density at
  the gate, so rejecting it never pays (a bounded, Huber-like penalty).  A landmark seen only once
  whose next observation fails that gate is started again from it (``reinitialize_seen``): a
  landmark initialized from one bad sighting would otherwise reject every later one.  Deciding by Mahalanobis
  distance rather than by comparing densities with ``p0`` keeps a particle whose pose has become
  uncertain (after a stretch without landmarks) from declaring every sighting clutter.
* **Existence counters** (Thrun et al. sec. 13.8.5, Table 13.3): ``+1`` when a landmark is observed,
  ``-1`` when it lies in the sensor's range and field of view and is not; below 0 it is removed.
* **Resampling** only when the effective sample size falls below ``resample_threshold * N``
  (systematic by default; Doucet, Godsill & Andrieu 2000).

Map storage and the cost of resampling
--------------------------------------
Landmark estimates are arrays over particles and landmarks -- means ``(N, L, 2)``, covariances
``(N, L, 2, 2)``, counters ``(N, L)`` (``docs/design.md``) -- but stored in *blocks* of ``B``
consecutive landmark slots in a shared pool, each particle holding a table ``(N, L/B)`` of block
numbers with reference counts (a two-level version of Montemerlo's balanced landmark tree).
Resampling copies the table and recounts references, ``O(N L / B)``; the landmark data are not
copied.  A particle that writes to a shared block copies that block first (copy-on-write, ``O(B)``),
so a step costs ``O(N (K + V) B)`` copying for ``K`` observations and ``V`` landmarks in view,
instead of the ``O(N L)`` of deep-copying maps.  Blocks whose bounding box is farther than the
sensor's reach (plus ``cull_margin``) are skipped by association and negative evidence.  The dense
``(N, L, 2)`` views are gathered on demand (:attr:`FastSLAMState.means`).

All random numbers are drawn from the ``rng`` passed in (one ``(N, 3)`` standard normal array per
step, one uniform per resampling) and handed to compiled kernels, so a seed fixes the run.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.filters.resampling import get_resampler
from pfslam.filters.weights import log_normalize
from pfslam.geometry import wrap_angle
from pfslam.slam.association import chi2_gate
from pfslam.slam.frontends.base import (
    LandmarkLog,
    LandmarkSLAMResult,
    finished_steps,
    run_steps,
    trajectory_at_odometry,
)

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["FastSLAM", "FastSLAMConfig", "FastSLAMState", "LandmarkPool", "resample_state"]

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class FastSLAMConfig:
    """Parameters of :class:`FastSLAM`.

    Parameters
    ----------
    version : {1, 2}
        FastSLAM 1.0 (motion proposal) or 2.0 (proposal including the observations).
    n_particles : int
    unknown_association : bool
        Ignore the observations' ids; associate per particle by maximum likelihood.
    new_landmark : float
        Unknown association: chi-square quantile of the gate beyond which a measurement starts a
        landmark; it also sets the new-landmark density ``p0`` (module docstring).
    robust : bool
        Known association: treat observations beyond the ``outlier`` gate as clutter.
    outlier : float
        Chi-square quantile of that gate.
    reinitialize_seen : int
        Known association: a landmark observed at most this many times whose next observation
        fails the ``outlier`` gate is initialized again from that observation (weighing the
        new-landmark density): a landmark started from one bad sighting (a misread bearing, a
        short range at the edge of the camera's reach) would otherwise reject every later
        sighting.  0 turns this off.
    prune : bool or None
        Existence counters; default: on with unknown association, off with known.
    existence_hit : int
        Existence counters: the increment for an observation, and the start value of a new
        landmark (the decrement for a miss is 1).  With
        a detection probability ``p_D`` per step in view a real landmark's counter drifts by
        ``existence_hit * p_D - (1 - p_D)``, so 1 keeps only landmarks seen in more than half of the
        steps they are in view; larger values keep rarely detected ones.
    resample_threshold : float
        Resample when ``ESS < resample_threshold * n_particles`` (1 resamples every step).
    resampler : str
        A name of :data:`pfslam.filters.RESAMPLERS`.
    block_size : int
        Landmark slots per copy-on-write block.
    cull_margin : float
        Metres added to the sensor range when culling blocks by their bounding box.
    """

    version: Literal[1, 2] = 2
    n_particles: int = 100
    unknown_association: bool = False
    new_landmark: float = 0.999
    robust: bool = True
    outlier: float = 0.9999
    reinitialize_seen: int = 1
    prune: bool | None = None
    existence_hit: int = 1
    resample_threshold: float = 0.5
    resampler: str = "systematic"
    block_size: int = 8
    cull_margin: float = 5.0

    def __post_init__(self) -> None:
        if self.version not in (1, 2):
            raise ValueError(f"FastSLAMConfig: version must be 1 or 2, got {self.version!r}")
        if int(self.n_particles) < 1:
            raise ValueError(f"FastSLAMConfig: n_particles must be >= 1, got {self.n_particles}")
        for name in ("new_landmark", "outlier"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"FastSLAMConfig: {name} must be in (0, 1), got {v}")
        if not 0.0 <= self.resample_threshold <= 1.0:
            raise ValueError(
                f"FastSLAMConfig: resample_threshold must be in [0, 1], got {self.resample_threshold}"
            )
        if int(self.block_size) < 1:
            raise ValueError(f"FastSLAMConfig: block_size must be >= 1, got {self.block_size}")
        if int(self.existence_hit) < 1:
            raise ValueError(f"FastSLAMConfig: existence_hit must be >= 1, got {self.existence_hit}")
        if int(self.reinitialize_seen) < 0:
            raise ValueError(f"FastSLAMConfig: reinitialize_seen must be >= 0, got {self.reinitialize_seen}")
        if not self.cull_margin >= 0:
            raise ValueError(f"FastSLAMConfig: cull_margin must be >= 0, got {self.cull_margin}")
        get_resampler(self.resampler)

    @property
    def pruning(self) -> bool:
        return bool(self.unknown_association if self.prune is None else self.prune)


class LandmarkPool:
    """Shared storage of landmark blocks (see the module docstring).

    Attributes
    ----------
    mean : ndarray, shape (P, B, 2)
    cov : ndarray, shape (P, B, 2, 2)
    counter : ndarray of int64, shape (P, B)
        Existence counters.
    seen : ndarray of int64, shape (P, B)
        Observation counts.
    active : ndarray of bool, shape (P, B)
    box : ndarray, shape (P, 4)
        Bounding box ``(xmin, ymin, xmax, ymax)`` of each block's active landmarks.
    refcount : ndarray of int64, shape (P,)
        Particles whose table names each block.
    free : ndarray of int64, shape (P,)
        Stack of unused blocks; ``free[:n_free[0]]``.
    n_free : ndarray of int64, shape (1,)
    """

    __slots__ = ("mean", "cov", "counter", "seen", "active", "box", "refcount", "free", "n_free", "B")

    def __init__(self, capacity: int, block_size: int) -> None:
        P = max(int(capacity), 1)
        B = int(block_size)
        self.B = B
        self.mean = np.zeros((P, B, 2))
        self.cov = np.zeros((P, B, 2, 2))
        self.counter = np.zeros((P, B), dtype=np.int64)
        self.seen = np.zeros((P, B), dtype=np.int64)
        self.active = np.zeros((P, B), dtype=np.bool_)
        self.box = np.zeros((P, 4))
        self.refcount = np.zeros(P, dtype=np.int64)
        self.free = np.arange(P - 1, -1, -1, dtype=np.int64)
        self.n_free = np.array([P], dtype=np.int64)

    @property
    def capacity(self) -> int:
        return int(self.refcount.shape[0])

    def grow(self, capacity: int) -> None:
        """Enlarge to ``capacity`` blocks (amortized: called with at least twice the old size)."""
        P0 = self.capacity
        P = int(capacity)
        if P <= P0:
            return
        for name in ("mean", "cov", "counter", "seen", "active", "box", "refcount"):
            old = getattr(self, name)
            new = np.zeros((P,) + old.shape[1:], dtype=old.dtype)
            new[:P0] = old
            setattr(self, name, new)
        nf = int(self.n_free[0])
        free = np.empty(P, dtype=np.int64)
        added = np.arange(P - 1, P0 - 1, -1, dtype=np.int64)
        free[: added.size] = added
        free[added.size : added.size + nf] = self.free[:nf]
        self.free = free
        self.n_free = np.array([nf + added.size], dtype=np.int64)

    def recount(self, table: IntArray) -> None:
        """Recompute reference counts from the particles' block tables ``(N, NB)`` and refill the free
        stack (blocks no particle names)."""
        t = table[table >= 0]
        self.refcount[:] = np.bincount(t, minlength=self.capacity)[: self.capacity]
        unused = np.flatnonzero(self.refcount == 0)[::-1]
        self.free[: unused.size] = unused
        self.n_free[0] = unused.size


class FastSLAMState:
    """Particles: poses, log-weights and their landmark maps.

    Attributes
    ----------
    poses : ndarray, shape (N, 3)
    logw : ndarray, shape (N,)
        Log-weights (normalized after every step).
    table : ndarray of int64, shape (N, NB)
        Block of each particle's slots ``b * B .. b * B + B - 1`` (``-1``: none yet).
    n_slots : ndarray of int64, shape (N,)
        Landmark slots used by each particle (active or pruned).
    pool : LandmarkPool
    slot_of : dict
        Known association: landmark id -> slot (the same for every particle).
    id_of_slot : list of int
    """

    __slots__ = ("poses", "logw", "table", "n_slots", "pool", "slot_of", "id_of_slot")

    def __init__(self, poses: Array, pool: LandmarkPool, n_blocks: int = 4) -> None:
        N = poses.shape[0]
        self.poses = poses
        self.logw = np.full(N, -math.log(N))
        self.table = np.full((N, max(int(n_blocks), 1)), -1, dtype=np.int64)
        self.n_slots = np.zeros(N, dtype=np.int64)
        self.pool = pool
        self.slot_of: dict[int, int] = {}
        self.id_of_slot: list[int] = []

    @property
    def n_particles(self) -> int:
        return int(self.poses.shape[0])

    @property
    def weights(self) -> Array:
        """``(N,)`` normalized weights."""
        lw, _ = log_normalize(self.logw)
        return np.exp(lw)

    @property
    def max_slots(self) -> int:
        return int(self.n_slots.max()) if self.n_slots.size else 0

    def _gather(self, arr: np.ndarray, fill) -> np.ndarray:
        N = self.n_particles
        B = self.pool.B
        L = self.max_slots
        nb = (L + B - 1) // B
        out = np.full((N, nb * B) + arr.shape[2:], fill, dtype=arr.dtype)
        t = self.table[:, :nb]
        ok = t >= 0
        blocks = arr[np.where(ok, t, 0)]  # (N, nb, B, ...)
        blocks = np.where(ok.reshape(ok.shape + (1,) * (blocks.ndim - 2)), blocks, fill)
        out[:] = blocks.reshape((N, nb * B) + arr.shape[2:])
        return out[:, :L]

    @property
    def active(self) -> NDArray[np.bool_]:
        """``(N, L)`` whether each particle's slot holds a landmark."""
        return self._gather(self.pool.active, False)

    @property
    def means(self) -> Array:
        """``(N, L, 2)`` landmark means (NaN where a slot is empty), gathered from the pool."""
        m = self._gather(self.pool.mean, np.nan)
        m[~self.active] = np.nan
        return m

    @property
    def covs(self) -> Array:
        """``(N, L, 2, 2)`` landmark covariances (NaN where empty)."""
        c = self._gather(self.pool.cov, np.nan)
        c[~self.active] = np.nan
        return c

    @property
    def counters(self) -> IntArray:
        """``(N, L)`` existence counters (0 where empty)."""
        return self._gather(self.pool.counter, 0)

    @property
    def seen(self) -> IntArray:
        """``(N, L)`` observation counts (0 where empty)."""
        return self._gather(self.pool.seen, 0)

    def particle_map(self, i: int) -> tuple[IntArray, Array, Array, IntArray]:
        """Slots ``(L_i,)``, means ``(L_i, 2)``, covariances ``(L_i, 2, 2)`` and observation counts of
        particle ``i``'s active landmarks."""
        if not 0 <= int(i) < self.n_particles:
            raise ValueError(f"particle_map: particle {i} not in [0, {self.n_particles})")
        B = self.pool.B
        L = int(self.n_slots[i])
        slots = np.arange(L)
        blk = self.table[i, slots // B]
        ok = blk >= 0
        off = slots % B
        act = np.zeros(L, dtype=bool)
        act[ok] = self.pool.active[blk[ok], off[ok]]
        s = slots[act]
        b, o = blk[act], off[act]
        return s, self.pool.mean[b, o].copy(), self.pool.cov[b, o].copy(), self.pool.seen[b, o].copy()


def resample_state(state: FastSLAMState, indices: ArrayLike) -> FastSLAMState:
    """Replace the particles by ``indices (N,)`` of their ancestors (in place; returns ``state``).

    Only the poses and the block tables are copied (``O(N L / B)``); landmark blocks are shared
    and copied on the next write.  Weights become uniform.
    """
    idx = np.asarray(indices, dtype=np.int64)
    if idx.shape != (state.n_particles,):
        raise ValueError(f"resample_state: indices must have shape ({state.n_particles},), got {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= state.n_particles):
        raise ValueError("resample_state: index out of range")
    state.poses = state.poses[idx]
    state.table = state.table[idx]
    state.n_slots = state.n_slots[idx]
    state.logw = np.full(state.n_particles, -math.log(state.n_particles))
    state.pool.recount(state.table)
    return state


# ---------------------------------------------------------------------------------------------
# kernels


@njit(cache=True)
def _pop(pool_free, n_free):  # pragma: no cover - compiled
    n = n_free[0]
    if n <= 0:
        return -1
    n_free[0] = n - 1
    return pool_free[n - 1]


@njit(cache=True)
def _writable(i, b, table, pm, pc, pcnt, pseen, pact, pbox, refc, pfree, n_free):  # pragma: no cover
    """Block of particle ``i``'s block slot ``b`` that it may write (allocated / copied as needed)."""
    blk = table[i, b]
    if blk >= 0 and refc[blk] == 1:
        return blk
    new = _pop(pfree, n_free)
    if new < 0:
        return -1
    if blk < 0:
        pact[new, :] = False
        pcnt[new, :] = 0
        pseen[new, :] = 0
        pbox[new, 0] = np.inf
        pbox[new, 1] = np.inf
        pbox[new, 2] = -np.inf
        pbox[new, 3] = -np.inf
    else:
        pm[new] = pm[blk]
        pc[new] = pc[blk]
        pcnt[new] = pcnt[blk]
        pseen[new] = pseen[blk]
        pact[new] = pact[blk]
        pbox[new] = pbox[blk]
        refc[blk] -= 1
    refc[new] = 1
    table[i, b] = new
    return new


@njit(cache=True)
def _expand_box(pbox, blk, x, y):  # pragma: no cover - compiled
    if x < pbox[blk, 0]:
        pbox[blk, 0] = x
    if y < pbox[blk, 1]:
        pbox[blk, 1] = y
    if x > pbox[blk, 2]:
        pbox[blk, 2] = x
    if y > pbox[blk, 3]:
        pbox[blk, 3] = y


@njit(cache=True)
def _box_dist(pbox, blk, x, y):  # pragma: no cover - compiled
    dx = max(pbox[blk, 0] - x, 0.0, x - pbox[blk, 2])
    dy = max(pbox[blk, 1] - y, 0.0, y - pbox[blk, 3])
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _predict_h(px, py, pt, mx, my, zr, zb):  # pragma: no cover - compiled
    """Innovation and Jacobians of ``h`` at pose ``p`` and landmark ``m``."""
    dx = mx - px
    dy = my - py
    q = dx * dx + dy * dy
    if q < 1e-12:
        q = 1e-12
    r = math.sqrt(q)
    nb = zb - (math.atan2(dy, dx) - pt)
    nb = (nb + math.pi) % (2.0 * math.pi) - math.pi
    nr = zr - r
    # H_m = [[dx/r, dy/r], [-dy/q, dx/q]]; H_x = [[-dx/r, -dy/r, 0], [dy/q, -dx/q, -1]]
    return nr, nb, dx / r, dy / r, -dy / q, dx / q


@njit(cache=True)
def _init_landmark(px, py, pt, zr, zb, R, out_m, out_c):  # pragma: no cover - compiled
    a = pt + zb
    c = math.cos(a)
    s = math.sin(a)
    out_m[0] = px + zr * c
    out_m[1] = py + zr * s
    g00, g01, g10, g11 = c, -zr * s, s, zr * c
    # G R G^T
    t00 = g00 * R[0, 0] + g01 * R[1, 0]
    t01 = g00 * R[0, 1] + g01 * R[1, 1]
    t10 = g10 * R[0, 0] + g11 * R[1, 0]
    t11 = g10 * R[0, 1] + g11 * R[1, 1]
    out_c[0, 0] = t00 * g00 + t01 * g01
    out_c[0, 1] = t00 * g10 + t01 * g11
    out_c[1, 0] = out_c[0, 1]
    out_c[1, 1] = t10 * g10 + t11 * g11


@njit(cache=True)
def _ekf2(m, C, nr, nb, h00, h01, h10, h11, R):  # pragma: no cover - compiled
    """2-D landmark EKF update in place (Joseph form)."""
    # S = H C H^T + R
    a00 = h00 * C[0, 0] + h01 * C[1, 0]
    a01 = h00 * C[0, 1] + h01 * C[1, 1]
    a10 = h10 * C[0, 0] + h11 * C[1, 0]
    a11 = h10 * C[0, 1] + h11 * C[1, 1]
    s00 = a00 * h00 + a01 * h01 + R[0, 0]
    s01 = a00 * h10 + a01 * h11 + R[0, 1]
    s11 = a10 * h10 + a11 * h11 + R[1, 1]
    det = s00 * s11 - s01 * s01
    i00 = s11 / det
    i01 = -s01 / det
    i11 = s00 / det
    # K = C H^T S^-1 ; C H^T = [[a00, a10], [a01, a11]]
    k00 = a00 * i00 + a10 * i01
    k01 = a00 * i01 + a10 * i11
    k10 = a01 * i00 + a11 * i01
    k11 = a01 * i01 + a11 * i11
    m[0] += k00 * nr + k01 * nb
    m[1] += k10 * nr + k11 * nb
    # Joseph: (I - K H) C (I - K H)^T + K R K^T
    b00 = 1.0 - (k00 * h00 + k01 * h10)
    b01 = -(k00 * h01 + k01 * h11)
    b10 = -(k10 * h00 + k11 * h10)
    b11 = 1.0 - (k10 * h01 + k11 * h11)
    c00 = b00 * C[0, 0] + b01 * C[1, 0]
    c01 = b00 * C[0, 1] + b01 * C[1, 1]
    c10 = b10 * C[0, 0] + b11 * C[1, 0]
    c11 = b10 * C[0, 1] + b11 * C[1, 1]
    n00 = c00 * b00 + c01 * b01
    n01 = c00 * b10 + c01 * b11
    n11 = c10 * b10 + c11 * b11
    r00 = k00 * R[0, 0] + k01 * R[1, 0]
    r01 = k00 * R[0, 1] + k01 * R[1, 1]
    r10 = k10 * R[0, 0] + k11 * R[1, 0]
    r11 = k10 * R[0, 1] + k11 * R[1, 1]
    n00 += r00 * k00 + r01 * k01
    n01 += r00 * k10 + r01 * k11
    n11 += r10 * k10 + r11 * k11
    C[0, 0] = n00
    C[0, 1] = n01
    C[1, 0] = n01
    C[1, 1] = n11


@njit(cache=True)
def _score(px, py, pt, Sx, mx, my, Cm, zr, zb, R, version):  # pragma: no cover - compiled
    """Innovation, landmark Jacobian and innovation covariance of one pairing.

    Returns ``(nr, nb, h00, h01, h10, h11, s00, s01, s11, d2, loglik)``: ``S = H_m C H_m^T + R``
    (+ ``H_x Sigma_x H_x^T`` for version 2).
    """
    nr, nb, h00, h01, h10, h11 = _predict_h(px, py, pt, mx, my, zr, zb)
    a00 = h00 * Cm[0, 0] + h01 * Cm[1, 0]
    a01 = h00 * Cm[0, 1] + h01 * Cm[1, 1]
    a10 = h10 * Cm[0, 0] + h11 * Cm[1, 0]
    a11 = h10 * Cm[0, 1] + h11 * Cm[1, 1]
    s00 = a00 * h00 + a01 * h01 + R[0, 0]
    s01 = a00 * h10 + a01 * h11 + R[0, 1]
    s11 = a10 * h10 + a11 * h11 + R[1, 1]
    if version == 2:
        # H_x = [[-h00, -h01, 0], [-h10, -h11, -1]]
        x0, x1, x2 = -h00, -h01, 0.0
        y0, y1, y2 = -h10, -h11, -1.0
        u0 = Sx[0, 0] * x0 + Sx[0, 1] * x1 + Sx[0, 2] * x2
        u1 = Sx[1, 0] * x0 + Sx[1, 1] * x1 + Sx[1, 2] * x2
        u2 = Sx[2, 0] * x0 + Sx[2, 1] * x1 + Sx[2, 2] * x2
        w0 = Sx[0, 0] * y0 + Sx[0, 1] * y1 + Sx[0, 2] * y2
        w1 = Sx[1, 0] * y0 + Sx[1, 1] * y1 + Sx[1, 2] * y2
        w2 = Sx[2, 0] * y0 + Sx[2, 1] * y1 + Sx[2, 2] * y2
        s00 += x0 * u0 + x1 * u1 + x2 * u2
        s01 += y0 * u0 + y1 * u1 + y2 * u2
        s11 += y0 * w0 + y1 * w1 + y2 * w2
    det = s00 * s11 - s01 * s01
    if det <= 0.0:
        return nr, nb, h00, h01, h10, h11, s00, s01, s11, np.inf, -np.inf
    d2 = (s11 * nr * nr - 2.0 * s01 * nr * nb + s00 * nb * nb) / det
    ll = -0.5 * d2 - 0.5 * math.log(det) - math.log(2.0 * math.pi)
    return nr, nb, h00, h01, h10, h11, s00, s01, s11, d2, ll


@njit(cache=True)
def _step_kernel(  # pragma: no cover - compiled
    version,
    poses,
    logw,
    table,
    n_slots,
    pm,
    pc,
    pcnt,
    pseen,
    pact,
    pbox,
    refc,
    pfree,
    n_free,
    delta,
    Lq,
    Q,
    z,
    R,
    logp0,
    slots,
    unknown,
    robust,
    gate_d2,
    reinit_seen,
    prune,
    hit,
    max_range,
    half_fov,
    reach,
    eps,
    assoc,
):
    N = poses.shape[0]
    K = z.shape[0]
    B = pm.shape[1]
    Sx = np.zeros((3, 3))
    Sn = np.zeros((3, 3))
    used = np.full(K, -1, dtype=np.int64)
    kind = np.zeros(K, dtype=np.int64)  # 0 discarded, 1 update, 2 new
    m_tmp = np.zeros(2)
    c_tmp = np.zeros((2, 2))
    Cm = np.zeros((2, 2))
    hx = np.zeros((2, 3))
    kg = np.zeros((3, 2))
    ikh = np.zeros((3, 3))
    tmp = np.zeros((3, 3))
    g = np.zeros((3, 3))
    for i in range(N):
        x0 = poses[i, 0]
        y0 = poses[i, 1]
        t0 = poses[i, 2]
        c = math.cos(t0)
        s = math.sin(t0)
        mx_ = x0 + c * delta[0] - s * delta[1]
        my_ = y0 + s * delta[0] + c * delta[1]
        mt_ = t0 + delta[2]
        if version == 1:
            e0 = Lq[0, 0] * eps[i, 0]
            e1 = Lq[1, 0] * eps[i, 0] + Lq[1, 1] * eps[i, 1]
            e2 = Lq[2, 0] * eps[i, 0] + Lq[2, 1] * eps[i, 1] + Lq[2, 2] * eps[i, 2]
            px = x0 + c * (delta[0] + e0) - s * (delta[1] + e1)
            py = y0 + s * (delta[0] + e0) + c * (delta[1] + e1)
            pt = t0 + delta[2] + e2
        else:
            px = mx_
            py = my_
            pt = mt_
            # Sigma_x = G Q G^T, G = rot(t0) on (x, y), 1 on theta
            g[0, 0] = c
            g[0, 1] = -s
            g[1, 0] = s
            g[1, 1] = c
            g[2, 2] = 1.0
            for a in range(3):
                for b in range(3):
                    acc = 0.0
                    for u in range(3):
                        for v in range(3):
                            acc += g[a, u] * Q[u, v] * g[b, v]
                    Sx[a, b] = acc
        lw = 0.0
        for k in range(K):
            used[k] = -1
            kind[k] = 0
        # association (and, for 2.0, the proposal), observation by observation
        for k in range(K):
            zr = z[k, 0]
            zb = z[k, 1]
            j = -1
            best = -np.inf
            if not unknown:
                j = slots[k]
                if j < 0:
                    continue
                if j >= n_slots[i] or table[i, j // B] < 0 or not pact[table[i, j // B], j % B]:
                    kind[k] = 2
                    used[k] = j
                    continue
                blk = table[i, j // B]
                o = j % B
                Cm[:, :] = pc[blk, o]
                res = _score(px, py, pt, Sx, pm[blk, o, 0], pm[blk, o, 1], Cm, zr, zb, R[k], version)
                best = res[10]
                if not np.isfinite(best):
                    lw += logp0[k]
                    continue
                if robust and res[9] > gate_d2:
                    if pseen[blk, o] <= reinit_seen:  # started from one bad sighting: start again
                        kind[k] = 2
                        used[k] = j
                        lw += logp0[k]
                        continue
                    lw += best + 0.5 * (res[9] - gate_d2)  # the density at the gate
                    continue
            else:
                nb_used = (n_slots[i] + B - 1) // B
                for b in range(nb_used):
                    blk = table[i, b]
                    if blk < 0:
                        continue
                    if _box_dist(pbox, blk, px, py) > zr + reach:
                        continue
                    for o in range(B):
                        if not pact[blk, o]:
                            continue
                        jj = b * B + o
                        taken = False
                        for q in range(k):
                            if used[q] == jj and kind[q] == 1:
                                taken = True
                        if taken:
                            continue
                        Cm[:, :] = pc[blk, o]
                        res = _score(px, py, pt, Sx, pm[blk, o, 0], pm[blk, o, 1], Cm, zr, zb, R[k], version)
                        if res[9] < gate_d2 and res[10] > best:
                            best = res[10]
                            j = jj
                if j < 0:
                    kind[k] = 2
                    used[k] = -1
                    lw += logp0[k]
                    continue
            kind[k] = 1
            used[k] = j
            lw += best
            if version == 2:
                blk = table[i, j // B]
                o = j % B
                Cm[:, :] = pc[blk, o]
                res = _score(px, py, pt, Sx, pm[blk, o, 0], pm[blk, o, 1], Cm, zr, zb, R[k], version)
                nr, nb = res[0], res[1]
                h00, h01, h10, h11 = res[2], res[3], res[4], res[5]
                s00, s01, s11 = res[6], res[7], res[8]
                det = s00 * s11 - s01 * s01
                i00 = s11 / det
                i01 = -s01 / det
                i11 = s00 / det
                hx[0, 0] = -h00
                hx[0, 1] = -h01
                hx[0, 2] = 0.0
                hx[1, 0] = -h10
                hx[1, 1] = -h11
                hx[1, 2] = -1.0
                # K = Sx Hx^T S^-1  (3x2)
                for a in range(3):
                    p0 = Sx[a, 0] * hx[0, 0] + Sx[a, 1] * hx[0, 1] + Sx[a, 2] * hx[0, 2]
                    p1 = Sx[a, 0] * hx[1, 0] + Sx[a, 1] * hx[1, 1] + Sx[a, 2] * hx[1, 2]
                    kg[a, 0] = p0 * i00 + p1 * i01
                    kg[a, 1] = p0 * i01 + p1 * i11
                px += kg[0, 0] * nr + kg[0, 1] * nb
                py += kg[1, 0] * nr + kg[1, 1] * nb
                pt += kg[2, 0] * nr + kg[2, 1] * nb
                # Joseph form with Q_j = S - H_x Sigma_x H_x^T = H_m C H_m^T + R
                q00 = Cm[0, 0] * h00 * h00 + 2.0 * Cm[0, 1] * h00 * h01 + Cm[1, 1] * h01 * h01 + R[k, 0, 0]
                q01 = (
                    Cm[0, 0] * h00 * h10
                    + Cm[0, 1] * (h00 * h11 + h01 * h10)
                    + Cm[1, 1] * h01 * h11
                    + R[k, 0, 1]
                )
                q11 = Cm[0, 0] * h10 * h10 + 2.0 * Cm[0, 1] * h10 * h11 + Cm[1, 1] * h11 * h11 + R[k, 1, 1]
                for a in range(3):
                    for b in range(3):
                        ikh[a, b] = (1.0 if a == b else 0.0) - (kg[a, 0] * hx[0, b] + kg[a, 1] * hx[1, b])
                for a in range(3):
                    for b in range(3):
                        acc = 0.0
                        for u in range(3):
                            acc += ikh[a, u] * Sx[u, b]
                        tmp[a, b] = acc
                for a in range(3):
                    for b in range(3):
                        acc = 0.0
                        for u in range(3):
                            acc += tmp[a, u] * ikh[b, u]
                        ka0 = kg[a, 0] * q00 + kg[a, 1] * q01
                        ka1 = kg[a, 0] * q01 + kg[a, 1] * q11
                        Sn[a, b] = acc + ka0 * kg[b, 0] + ka1 * kg[b, 1]
                for a in range(3):
                    for b in range(3):
                        Sx[a, b] = 0.5 * (Sn[a, b] + Sn[b, a])
        if version == 2:
            # draw the pose from N(mu_x, Sigma_x): robust Cholesky of the 3x3 covariance
            l00 = math.sqrt(max(Sx[0, 0], 0.0))
            l10 = Sx[1, 0] / l00 if l00 > 0 else 0.0
            l20 = Sx[2, 0] / l00 if l00 > 0 else 0.0
            l11 = math.sqrt(max(Sx[1, 1] - l10 * l10, 0.0))
            l21 = (Sx[2, 1] - l20 * l10) / l11 if l11 > 0 else 0.0
            l22 = math.sqrt(max(Sx[2, 2] - l20 * l20 - l21 * l21, 0.0))
            px += l00 * eps[i, 0]
            py += l10 * eps[i, 0] + l11 * eps[i, 1]
            pt += l20 * eps[i, 0] + l21 * eps[i, 1] + l22 * eps[i, 2]
        pt = (pt + math.pi) % (2.0 * math.pi) - math.pi
        poses[i, 0] = px
        poses[i, 1] = py
        poses[i, 2] = pt
        logw[i] += lw
        # landmark updates at the sampled pose, then new landmarks
        for k in range(K):
            if kind[k] == 1:
                j = used[k]
                blk = _writable(i, j // B, table, pm, pc, pcnt, pseen, pact, pbox, refc, pfree, n_free)
                if blk < 0:
                    return -1
                o = j % B
                nr, nb, h00, h01, h10, h11 = _predict_h(
                    px, py, pt, pm[blk, o, 0], pm[blk, o, 1], z[k, 0], z[k, 1]
                )
                _ekf2(pm[blk, o], pc[blk, o], nr, nb, h00, h01, h10, h11, R[k])
                pcnt[blk, o] += hit
                pseen[blk, o] += 1
                _expand_box(pbox, blk, pm[blk, o, 0], pm[blk, o, 1])
                assoc[i, k] = j
            elif kind[k] == 2:
                j = used[k] if not unknown else n_slots[i]
                if j // B >= table.shape[1]:
                    return -2
                blk = _writable(i, j // B, table, pm, pc, pcnt, pseen, pact, pbox, refc, pfree, n_free)
                if blk < 0:
                    return -1
                o = j % B
                _init_landmark(px, py, pt, z[k, 0], z[k, 1], R[k], m_tmp, c_tmp)
                pm[blk, o] = m_tmp
                pc[blk, o] = c_tmp
                pcnt[blk, o] = hit
                pseen[blk, o] = 1
                pact[blk, o] = True
                _expand_box(pbox, blk, m_tmp[0], m_tmp[1])
                if j >= n_slots[i]:
                    n_slots[i] = j + 1
                used[k] = j
                assoc[i, k] = j
            else:
                assoc[i, k] = -1
        # negative evidence
        if prune:
            nb_used = (n_slots[i] + B - 1) // B
            for b in range(nb_used):
                blk = table[i, b]
                if blk < 0 or _box_dist(pbox, blk, px, py) > max_range:
                    continue
                for o in range(B):
                    if not pact[blk, o]:
                        continue
                    jj = b * B + o
                    seen_now = False
                    for k in range(K):
                        if kind[k] > 0 and used[k] == jj:
                            seen_now = True
                    if seen_now:
                        continue
                    dx = pm[blk, o, 0] - px
                    dy = pm[blk, o, 1] - py
                    r = math.sqrt(dx * dx + dy * dy)
                    if r >= max_range:
                        continue
                    bb = math.atan2(dy, dx) - pt
                    bb = (bb + math.pi) % (2.0 * math.pi) - math.pi
                    if abs(bb) >= half_fov:
                        continue
                    wb = _writable(i, b, table, pm, pc, pcnt, pseen, pact, pbox, refc, pfree, n_free)
                    if wb < 0:
                        return -1
                    blk = wb
                    pcnt[blk, o] -= 1
                    if pcnt[blk, o] < 0:
                        pact[blk, o] = False
    return 0


# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FastSLAMStepInfo:
    """What one step did: ``ess`` after the update, whether it ``resampled``, and the slot each
    particle paired each observation with, ``associations (N, k)`` (``-1``: discarded)."""

    ess: float
    resampled: bool
    associations: IntArray
    ancestors: IntArray


class FastSLAM:
    """FastSLAM 1.0 / 2.0 over the steps of a :class:`LandmarkLog` (module docstring).

    Parameters
    ----------
    config : FastSLAMConfig, optional
    **overrides
        Fields of :class:`FastSLAMConfig` (``version=1``, ``n_particles=50``, ...).
    """

    def __init__(self, config: FastSLAMConfig | None = None, **overrides) -> None:
        base = config if config is not None else FastSLAMConfig()
        self.config = FastSLAMConfig(**{**asdict(base), **overrides})
        self._resample = get_resampler(self.config.resampler)
        self._d2_new = chi2_gate(self.config.new_landmark, 2)
        self._d2_outlier = chi2_gate(self.config.outlier, 2)

    def initial_state(self, pose: ArrayLike = (0.0, 0.0, 0.0), *, capacity: int = 64) -> FastSLAMState:
        """``N`` particles at ``pose (3,)`` with empty maps."""
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (3,):
            raise ValueError(f"initial_state: pose must have shape (3,), got {p.shape}")
        N = int(self.config.n_particles)
        poses = np.tile(p, (N, 1))
        poses[:, 2] = wrap_angle(poses[:, 2])
        B = int(self.config.block_size)
        pool = LandmarkPool(max(capacity, 2 * N), B)
        return FastSLAMState(poses, pool, n_blocks=max(1, (capacity + B - 1) // B))

    def _reserve(self, state: FastSLAMState, k: int) -> None:
        """Room for one step with ``k`` observations: table columns and free pool blocks."""
        B = state.pool.B
        need_slots = max(state.max_slots, len(state.id_of_slot)) + k
        nb = (need_slots + B - 1) // B + 1
        if nb > state.table.shape[1]:
            NB = max(nb, 2 * state.table.shape[1])
            t = np.full((state.n_particles, NB), -1, dtype=np.int64)
            t[:, : state.table.shape[1]] = state.table
            state.table = t
        allocated = int(np.count_nonzero(state.table >= 0))
        bound = allocated + state.n_particles * ((k + B - 1) // B + 1)
        if int(state.pool.n_free[0]) < bound:
            used = state.pool.capacity - int(state.pool.n_free[0])
            state.pool.grow(max(2 * state.pool.capacity, used + bound))

    def step(
        self,
        state: FastSLAMState,
        motion: ArrayLike,
        motion_cov: ArrayLike,
        z: ArrayLike,
        R: ArrayLike,
        ids: ArrayLike,
        rng: np.random.Generator,
        *,
        max_range: float = np.inf,
        fov: float = 2.0 * np.pi,
    ) -> tuple[FastSLAMState, FastSLAMStepInfo]:
        """One motion + observation step for all particles (in place).

        Parameters
        ----------
        state : FastSLAMState
        motion : array_like, shape (3,)
            Odometry increment in the frame of the previous pose.
        motion_cov : array_like, shape (3, 3)
        z : array_like, shape (k, 2)
        R : array_like, shape (k, 2, 2)
        ids : array_like, shape (k,)
            Landmark identities (known association; ``-1`` observations are ignored).
        rng : numpy.random.Generator
            Draws ``(N, 3)`` standard normals and, when resampling, the resampler's uniforms.
        max_range, fov : float
            Sensor range and field of view (negative evidence).

        Returns
        -------
        state, FastSLAMStepInfo
        """
        cfg = self.config
        u = np.ascontiguousarray(motion, dtype=np.float64)
        Q = np.ascontiguousarray(motion_cov, dtype=np.float64)
        if u.shape != (3,) or Q.shape != (3, 3):
            raise ValueError(f"step: motion must be (3,) and motion_cov (3, 3), got {u.shape}, {Q.shape}")
        zz = np.ascontiguousarray(np.asarray(z, dtype=np.float64).reshape(-1, 2))
        k = zz.shape[0]
        RR = np.ascontiguousarray(np.asarray(R, dtype=np.float64).reshape(-1, 2, 2))
        ii = np.asarray(ids, dtype=np.int64).reshape(-1)
        if RR.shape[0] != k or ii.shape[0] != k:
            raise ValueError(f"step: z {zz.shape}, R {RR.shape} and ids {ii.shape} must have k = {k} rows")
        N = state.n_particles
        slots = np.full(k, -1, dtype=np.int64)
        if not cfg.unknown_association:
            for q in range(k):
                if ii[q] < 0:
                    continue
                sl = state.slot_of.get(int(ii[q]))
                if sl is None:
                    sl = len(state.id_of_slot)
                    state.slot_of[int(ii[q])] = sl
                    state.id_of_slot.append(int(ii[q]))
                slots[q] = sl
            # the same landmark twice in one step: keep the first
            seen: set[int] = set()
            for q in range(k):
                if slots[q] >= 0:
                    if int(slots[q]) in seen:
                        slots[q] = -1
                    seen.add(int(slots[q]))
        # new-landmark / clutter density: a match at the chi-square quantile with S = R
        d2_new = self._d2_new
        det = RR[:, 0, 0] * RR[:, 1, 1] - RR[:, 0, 1] * RR[:, 1, 0]
        logp0 = -0.5 * d2_new - 0.5 * np.log(np.maximum(det, 1e-300)) - _LOG_2PI
        Lq = _chol3(Q)
        eps = rng.standard_normal((N, 3))
        assoc = np.full((N, k), -1, dtype=np.int64)
        self._reserve(state, k)
        pool = state.pool
        code = _step_kernel(
            int(cfg.version),
            state.poses,
            state.logw,
            state.table,
            state.n_slots,
            pool.mean,
            pool.cov,
            pool.counter,
            pool.seen,
            pool.active,
            pool.box,
            pool.refcount,
            pool.free,
            pool.n_free,
            u,
            Lq,
            Q,
            zz,
            RR,
            logp0,
            slots,
            bool(cfg.unknown_association),
            bool(cfg.robust),
            self._d2_new if cfg.unknown_association else self._d2_outlier,
            int(cfg.reinitialize_seen) if not cfg.unknown_association else 0,
            bool(cfg.pruning),
            int(cfg.existence_hit),
            float(max_range),
            0.5 * float(fov),
            float(cfg.cull_margin),
            eps,
            assoc,
        )
        if code != 0:  # pragma: no cover - _reserve sizes the pool and table for the worst case
            raise RuntimeError(f"FastSLAM: landmark pool exhausted (code {code})")
        lw, _ = log_normalize(state.logw, all_zero="uniform")
        state.logw = lw
        W = np.exp(lw)
        ess = float(1.0 / np.dot(W, W))
        resampled = ess < cfg.resample_threshold * N
        anc = np.arange(N, dtype=np.int64)
        if resampled:
            anc = np.asarray(self._resample(W, N, rng), dtype=np.int64)
            resample_state(state, anc)
            assoc = assoc[anc]
        return state, FastSLAMStepInfo(ess, bool(resampled), assoc, anc)

    def run(
        self,
        log: LandmarkLog,
        rng: np.random.Generator | int = 0,
        *,
        progress=None,
        callback=None,
    ) -> LandmarkSLAMResult:
        """Run over every step of ``log``.

        Parameters
        ----------
        log : LandmarkLog
        rng : numpy.random.Generator or int
            Generator, or a seed for ``numpy.random.default_rng``.
        progress : tqdm-like, optional
        callback : callable, optional
            ``callback(s, state, info)`` after each step.

        Returns
        -------
        LandmarkSLAMResult
            ``poses``: the path of the most probable particle at the end, traced through its
            ancestors; ``filtered_poses`` / ``pose_covs``: weighted mean and covariance per step;
            the map of that particle; ``associations``: its pairings (landmark ids).  On Ctrl-C
            after the first step, the result of the steps done (``stats["interrupted"]``), the same
            as that of a run over ``log.slice_steps`` of them.

        Notes
        -----
        Interrupts as in :func:`pfslam.slam.frontends.base.finished_steps`.
        """
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        t0 = time.perf_counter()
        S = log.n_steps
        N = int(self.config.n_particles)
        state = self.initial_state(log.initial_pose, capacity=max(len(log.known_ids), 16))
        hist = np.empty((S, N, 3))
        anc = np.empty((S, N), dtype=np.int64)
        fmean = np.empty((S, 3))
        fcov = np.empty((S, 3, 3))
        ess = np.empty(S)
        res = np.zeros(S, dtype=bool)
        assoc_hist: list[IntArray] = []
        zero = np.zeros(3)
        zero_cov = np.zeros((3, 3))

        def step(s: int) -> None:
            z, R, ids = log.observations(s)
            mot = log.motion[s] if s > 0 else zero
            mcov = log.motion_cov[s] if s > 0 else zero_cov
            _, info = self.step(state, mot, mcov, z, R, ids, gen, max_range=log.max_range, fov=log.fov)
            # weighted estimate before resampling = after (resampling keeps the distribution)
            W = state.weights
            fmean[s], fcov[s] = _weighted_pose(state.poses, W)
            hist[s] = state.poses
            anc[s] = info.ancestors
            ess[s] = info.ess
            res[s] = info.resampled
            assoc_hist.append(info.associations)
            if callback is not None:
                callback(s, state, info)
            if progress is not None:
                progress.update(1)

        done, interrupted, kept = run_steps(
            S, step, lambda: _best_map(state), with_callback=callback is not None
        )
        if done < S:
            log, S = finished_steps(log, done), done
            hist, anc, fmean, fcov, ess, res = hist[:S], anc[:S], fmean[:S], fcov[:S], ess[:S], res[:S]
            assoc_hist = assoc_hist[:S]
        best, slots_b, means_b, covs_b, seen_b, n_slots_b, pool_blocks, pool_used = kept
        path = np.empty((S, 3))
        lineage = np.empty(S, dtype=np.int64)
        b = best
        for s in range(S - 1, -1, -1):
            path[s] = hist[s, b]
            lineage[s] = b
            b = int(anc[s, b])
        # associations of the best particle's lineage (slot -> id)
        assoc = np.full(log.n_observations, -1, dtype=np.int64)
        id_of = np.asarray(state.id_of_slot, dtype=np.int64)
        for s in range(S):
            a = int(log.obs_offsets[s])
            sl = assoc_hist[s][lineage[s]]
            if sl.size:
                if self.config.unknown_association:
                    assoc[a : a + sl.size] = sl
                else:
                    named = id_of[np.maximum(sl, 0)] if id_of.size else np.full(sl.size, -1)
                    assoc[a : a + sl.size] = np.where(sl >= 0, named, -1)
        ids_b = slots_b.copy() if self.config.unknown_association else id_of[slots_b]
        elapsed = time.perf_counter() - t0
        return LandmarkSLAMResult(
            algorithm=f"fastslam{self.config.version}",
            times=log.times.copy(),
            poses=path,
            filtered_poses=fmean,
            pose_covs=fcov,
            landmarks=means_b,
            landmark_covs=covs_b,
            landmark_ids=ids_b.astype(np.int64),
            landmark_seen=seen_b,
            associations=assoc,
            odom_times=log.odom_times.copy(),
            trajectory=trajectory_at_odometry(log, path),
            ess=ess,
            resampled=res,
            timings={"total": elapsed, "per_step": elapsed / max(S, 1)},
            params={**asdict(self.config), "pruning": self.config.pruning},
            stats={
                "steps": S,
                "observations": int(log.n_observations),
                "resamplings": int(res.sum()),
                "landmarks_best": int(slots_b.size),
                "slots_best": n_slots_b,
                "discarded": int(np.sum(assoc < 0)),
                "pool_blocks": pool_blocks,
                "pool_blocks_used": pool_used,
                "interrupted": interrupted,
            },
        )


def _best_map(state: FastSLAMState) -> tuple:
    """What a run's result takes from the state: the most probable particle, its map
    (:meth:`FastSLAMState.particle_map`), its slot count and the pool's blocks (all, used)."""
    best = int(np.argmax(state.logw))
    slots, means, covs, seen = state.particle_map(best)
    return (
        best, slots, means, covs, seen, int(state.n_slots[best]),
        int(state.pool.capacity), int(np.count_nonzero(state.pool.refcount)),
    )  # fmt: skip


def _chol3(Q: Array) -> Array:
    """Lower Cholesky factor of a 3x3 covariance, tolerating semi-definite ones."""
    L = np.zeros((3, 3))
    L[0, 0] = math.sqrt(max(Q[0, 0], 0.0))
    L[1, 0] = Q[1, 0] / L[0, 0] if L[0, 0] > 0 else 0.0
    L[2, 0] = Q[2, 0] / L[0, 0] if L[0, 0] > 0 else 0.0
    L[1, 1] = math.sqrt(max(Q[1, 1] - L[1, 0] ** 2, 0.0))
    L[2, 1] = (Q[2, 1] - L[2, 0] * L[1, 0]) / L[1, 1] if L[1, 1] > 0 else 0.0
    L[2, 2] = math.sqrt(max(Q[2, 2] - L[2, 0] ** 2 - L[2, 1] ** 2, 0.0))
    return L


def _weighted_pose(poses: Array, W: Array) -> tuple[Array, Array]:
    """Weighted mean (circular for the heading) and covariance ``(3,), (3, 3)`` of particles."""
    m = np.empty(3)
    m[:2] = W @ poses[:, :2]
    m[2] = math.atan2(float(W @ np.sin(poses[:, 2])), float(W @ np.cos(poses[:, 2])))
    d = poses - m
    d[:, 2] = wrap_angle(d[:, 2])
    return m, (d * W[:, None]).T @ d
