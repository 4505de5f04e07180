"""Probabilistic motion models: odometry and velocity.

Implements Thrun, Burgard & Fox, *Probabilistic Robotics* (2005), chapter 5:

* :class:`OdometryMotionModel` -- sec. 5.4, Tables 5.5 (density) and 5.6 (sampling).
* :class:`VelocityMotionModel` -- sec. 5.3, Tables 5.1 (density) and 5.3 (sampling).

Both models say how to *sample* a new pose for every particle and how to *score* a new pose
given an old one.  Poses are float64 arrays ``(..., 3)`` = ``(x, y, theta)`` (``docs/design.md``).

Densities are over pose space
-----------------------------
``log_prob(new, old, u)`` is the log of the density of ``new`` given ``old`` with respect to
``dx dy dtheta`` -- the density of exactly the distribution that ``sample`` draws from, so it
integrates to one over pose space.  The book's Tables 5.1 and 5.5 return the product of the three
Gaussian densities of the *noise variables*; that product is a density over the noise variables,
not over poses.  The two differ by the Jacobian of the map noise -> pose, which is included here
(``|trans|`` for the odometry model, ``dt^3 |chord| |sinc(w dt / 2)| / 2`` for the velocity model),
and by the sum over all noise values that lead to the same pose (driving forwards with heading
``h`` and backwards with heading ``h + pi`` end in the same place).  Where a Jacobian vanishes
(the new position equals the old one) the exact density is infinite; the Jacobian is floored at
``1e-9`` m there so that ``log_prob`` stays finite.  Angles are wrapped: each Gaussian over an
angle is evaluated at the nearest ``2 pi`` image only, which is exact up to terms of order
``exp(-2 pi^2 / var)``.

Variances use the *measured* control
------------------------------------
The book's Table 5.5 evaluates the variances at the hypothesised increments while Table 5.6
samples with variances at the measured ones, so the two tables do not describe the same
distribution.  Here both use the variances of the measured control (the odometry increment or the
commanded ``(v, w)``), so that ``log_prob`` is the exact density of ``sample``.  Each variance has
``min_var`` added, so pure rotations and standstill give proper, finite densities.
"""

from __future__ import annotations

import math
from dataclasses import KW_ONLY, dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import between, wrap_angle
from pfslam.types import Odometry, VelocityCommand

Array = NDArray[np.float64]

__all__ = [
    "OdometryMotionModel",
    "VelocityMotionModel",
    "compose_increment",
    "decompose",
]

_TWO_PI = 2.0 * math.pi
_LOG_2PI = math.log(2.0 * math.pi)
_JAC_FLOOR = 1e-9  # metres; floor of the Jacobian's length factor (see module docstring)


# --------------------------------------------------------------------------------------------
# helpers


def _as_poses(p: ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected poses of shape (N, 3), got shape {a.shape}")
    return a


def _as_pose_array(p: ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected poses of shape (..., 3), got shape {a.shape}")
    return a


def _pose_of(p: Any, name: str) -> Array:
    if isinstance(p, Odometry):
        p = p.pose
    a = np.asarray(p, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected a pose of shape (3,), got shape {a.shape}")
    return a


def _odometry_increment(u: Any) -> Array:
    """The relative motion ``(3,)`` (in the frame of the previous odometry pose) of a control."""
    if isinstance(u, tuple | list) and len(u) == 2:
        prev = _pose_of(u[0], "u[0] (previous odometry pose)")
        cur = _pose_of(u[1], "u[1] (current odometry pose)")
        return between(prev, cur)
    a = np.asarray(u, dtype=np.float64)
    if a.shape == (2, 3):
        return between(a[0], a[1])
    if a.shape == (3,):
        return np.array([a[0], a[1], wrap_angle(a[2])])
    raise ValueError(
        "u: expected a pair of odometry poses (prev (3,), cur (3,)), an array (2, 3) or a relative "
        f"increment (3,), got shape {a.shape}"
    )


def _decompose_delta(delta: Array, trans_eps: float) -> Array:
    dx = delta[..., 0]
    dy = delta[..., 1]
    trans = np.hypot(dx, dy)
    rot1 = np.arctan2(dy, dx)
    back = np.abs(rot1) > 0.5 * np.pi
    rot1 = np.where(back, wrap_angle(rot1 + np.pi), rot1)
    trans = np.where(back, -trans, trans)
    small = np.abs(trans) < trans_eps
    rot1 = np.where(small, 0.0, rot1)
    trans = np.where(small, dx, trans)
    rot2 = wrap_angle(delta[..., 2] - rot1)
    return np.stack([rot1, trans, rot2], axis=-1)


def decompose(prev: ArrayLike, cur: ArrayLike, *, trans_eps: float = 1e-3) -> Array:
    """Split the motion from ``prev`` to ``cur`` into ``(rot1, trans, rot2)`` (sec. 5.4.1).

    The robot first turns by ``rot1``, then drives ``trans`` along its new heading, then turns by
    ``rot2``.  Two conventions keep the rotations small:

    * **Backward motion.**  When the displacement points behind the robot (``|atan2| > pi/2``),
      ``rot1`` is taken relative to the *reversed* heading and ``trans`` is negative, so driving
      backwards 1 m gives ``(0, -1, 0)`` rather than ``(pi, 1, -pi)``.  Hence
      ``rot1`` is always in ``[-pi/2, pi/2]``.
    * **Pure rotation.**  When ``|trans| < trans_eps`` the direction of the displacement is
      meaningless (``atan2`` of two round-off errors), so ``rot1 = 0``, ``trans`` is the signed
      displacement along the initial heading and ``rot2`` the whole rotation.  The lateral part of
      such a displacement (less than ``trans_eps``) is dropped.

    Parameters
    ----------
    prev, cur : array_like, shape (..., 3)
        Poses (e.g. two consecutive odometry readings); leading axes broadcast.
    trans_eps : float, optional
        Translation (metres) below which the motion counts as a pure rotation.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(rot1 [rad], trans [m], rot2 [rad])``.  ``compose_increment(prev, d)`` gives back
        ``cur`` (exactly, except for the dropped lateral part below ``trans_eps``).
    """
    if not trans_eps >= 0.0:
        raise ValueError(f"trans_eps must be >= 0, got {trans_eps}")
    return _decompose_delta(between(prev, cur), float(trans_eps))


def compose_increment(poses: ArrayLike, d: ArrayLike) -> Array:
    """Apply a decomposed motion ``(rot1, trans, rot2)`` to poses.

    Parameters
    ----------
    poses : array_like, shape (..., 3)
    d : array_like, shape (..., 3)
        ``(rot1, trans, rot2)``; leading axes broadcast against those of ``poses``.
        ``compose_increment(np.zeros(3), d)`` is the relative increment as a pose.

    Returns
    -------
    ndarray, shape (broadcast(...), 3)
        ``(x + trans cos(theta + rot1), y + trans sin(theta + rot1), theta + rot1 + rot2)``.
    """
    p = _as_pose_array(poses, "poses")
    d = np.asarray(d, dtype=np.float64)
    if d.ndim == 0 or d.shape[-1] != 3:
        raise ValueError(f"d: expected (rot1, trans, rot2) of shape (..., 3), got shape {d.shape}")
    h = p[..., 2] + d[..., 0]
    x = p[..., 0] + d[..., 1] * np.cos(h)
    y = p[..., 1] + d[..., 1] * np.sin(h)
    t = wrap_angle(h + d[..., 2])
    return np.stack(np.broadcast_arrays(x, y, t), axis=-1)


def _check_alpha(alpha: Any, n: int, name: str) -> tuple[float, ...]:
    a = np.asarray(alpha, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name}: alpha must have {n} entries, got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0.0):
        raise ValueError(f"{name}: alpha must be finite and >= 0, got {tuple(a)}")
    return tuple(float(v) for v in a)


def _log_normal(e: Array, var: Array | float) -> Array:
    return -0.5 * (_LOG_2PI + np.log(var) + e * e / var)


# Sine and cosine for the sampling kernels.  libm's scalar sin/cos dominate the cost of moving
# 10^6 particles; this version (Cody-Waite reduction by pi/2 in three parts, then the Taylor series
# to x^17 / x^18 on [-pi/4, pi/4], where their remainders are below 1e-19) needs no table or
# call, lets LLVM use fused multiply-adds, and is within 2.3e-16 of sin/cos for |x| < 1e5.
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = ((-1) ** k / math.factorial(2 * k + 1) for k in range(1, 9))
_C4, _C6, _C8, _C10, _C12, _C14, _C16, _C18 = ((-1) ** k / math.factorial(2 * k) for k in range(2, 10))
_FASTMATH = {"contract"}  # fused multiply-add only: no reassociation, NaN/inf semantics kept


@njit(cache=True, inline="always", fastmath=_FASTMATH)
def _sincos(x: float) -> tuple[float, float]:  # pragma: no cover - compiled
    k = math.floor(x * (2.0 / math.pi) + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * (
        _S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * (_S11 + z * (_S13 + z * (_S15 + z * _S17))))))
    )
    c = (
        1.0
        - 0.5 * z
        + z * z * (_C4 + z * (_C6 + z * (_C8 + z * (_C10 + z * (_C12 + z * (_C14 + z * (_C16 + z * _C18)))))))
    )
    q = int(k) & 3
    sn = c if q & 1 else s
    cs = s if q & 1 else c
    if q & 2:
        sn = -sn
    if (q + 1) & 2:
        cs = -cs
    return sn, cs


@njit(cache=True, inline="always")
def _wrap(t: float) -> float:  # pragma: no cover - compiled
    w = t - _TWO_PI * math.floor((t + math.pi) / _TWO_PI)
    if w >= math.pi:
        w -= _TWO_PI
    return w


@njit(cache=True, inline="always", fastmath=_FASTMATH)
def _sinc(a: float) -> float:  # pragma: no cover - compiled
    if abs(a) < 1e-4:
        return 1.0 - a * a / 6.0
    return _sincos(a)[0] / a


# --------------------------------------------------------------------------------------------
# fast standard normals: SplitMix64 words and a 256-layer ziggurat
#
# SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014)
# is counter-based: word k of the stream with key s is mix(s + (k + 1) gamma), so a block of words
# is computed in one vectorized loop.  The ziggurat is Marsaglia & Tsang's ("The ziggurat method
# for generating random variables", J. Stat. Softw. 5(8), 2000) with 256 layers, taking the layer
# from the low 8 bits of a word and the signed uniform from its top 53 bits, so that the two are
# independent (Doornik, "An improved ziggurat method to generate normal random samples", 2005).
# A first try that is not accepted at once (about 1.5% of them) is completed -- edge test, tail
# (Marsaglia 1964) or a new try -- with words of a second SplitMix64 stream, in the order of the
# values, so the numbers do not depend on how the work is split into blocks.

_SM_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_SM_SECOND = np.uint64(0x5851F42D4C957F2D)  # the second stream's key is mix(key ^ this)


def _ziggurat_tables(n: int = 256, r: float = 3.6541528853610088, v: float = 4.92867323399e-3):
    """Layer edges ``x (n + 1,)``, ``f(x) = exp(-x^2 / 2)`` at them, and ``x[i + 1] / x[i]``.

    Layer 0 is the base strip of width ``v / f(r)`` (the rectangle under ``f(r)`` plus the tail
    beyond ``r``); layer ``i >= 1`` is the rectangle of width ``x[i]`` between ``f(x[i])`` and
    ``f(x[i + 1])``; all have area ``v`` (Marsaglia & Tsang's constants for 256 layers).
    """
    x = np.zeros(n + 1)
    x[0] = v / math.exp(-0.5 * r * r)
    x[1] = r
    for i in range(1, n - 1):
        x[i + 1] = math.sqrt(-2.0 * math.log(v / x[i] + math.exp(-0.5 * x[i] * x[i])))
    f = np.exp(-0.5 * x * x)
    k = x[1:] / x[:-1]
    for a in (x, f, k):
        a.flags.writeable = False
    return x, f, k


_ZIG_X, _ZIG_F, _ZIG_K = _ziggurat_tables()


@njit(inline="always")
def _sm_mix(z):  # pragma: no cover - compiled
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(inline="always")
def _sm_word(key, k):  # pragma: no cover - compiled
    return _sm_mix(key + (k + np.uint64(1)) * _SM_GAMMA)


@njit(inline="always")
def _signed_uniform(w):  # pragma: no cover - compiled
    # (2 j + 1 - 2^53) / 2^53 for the top 53 bits j: exact, symmetric, in (-1, 1), never 0
    return (2 * np.int64(w >> np.uint64(11)) + 1 - (1 << 53)) * 1.1102230246251565e-16


@njit(inline="always")
def _open_uniform(w):  # pragma: no cover - compiled
    # (2 j + 1) / 2^53 for the top 52 bits j: exact, in (0, 1)
    return (2 * np.int64(w >> np.uint64(12)) + 1) * 1.1102230246251565e-16


@njit(cache=True)
def _ziggurat_rest(i, u, key2, c2):  # pragma: no cover - compiled
    """Complete a ziggurat draw whose first try (layer ``i``, signed uniform ``u``) missed the fast
    path, with words ``c2, c2 + 1, ...`` of the stream ``key2``.  Returns ``(z, c2)``."""
    while True:
        if i == 0:  # beyond r: Marsaglia's tail method
            r = _ZIG_X[1]
            while True:
                a = _open_uniform(_sm_word(key2, c2))
                b = _open_uniform(_sm_word(key2, c2 + np.uint64(1)))
                c2 += np.uint64(2)
                x = -math.log(a) / r
                if -2.0 * math.log(b) > x * x:
                    return (r + x if u > 0.0 else -r - x), c2
        x = u * _ZIG_X[i]
        y = _ZIG_F[i] + _open_uniform(_sm_word(key2, c2)) * (_ZIG_F[i + 1] - _ZIG_F[i])
        c2 += np.uint64(1)
        if y < math.exp(-0.5 * x * x):
            return x, c2
        w = _sm_word(key2, c2)  # rejected: a new try
        c2 += np.uint64(1)
        i = np.intp(w & np.uint64(255))
        u = _signed_uniform(w)
        if abs(u) < _ZIG_K[i]:
            return u * _ZIG_X[i], c2


@njit(inline="always")
def _ziggurat_block(key, k0, m, z):  # pragma: no cover - compiled
    """``z[:m]`` = fast-path values of words ``k0 .. k0 + m - 1`` of the stream ``key``, NaN where
    the first try is not accepted at once (a vectorized loop; :func:`_ziggurat_fix` completes them)."""
    for k in range(m):
        w = _sm_word(key, k0 + np.uint64(k))
        i = np.intp(w & np.uint64(255))
        u = _signed_uniform(w)
        z[k] = u * _ZIG_X[i] if abs(u) < _ZIG_K[i] else math.nan


@njit(inline="always")
def _ziggurat_fix(key, k, key2, c2):  # pragma: no cover - compiled
    # the draw of word k of the stream key, completed from the second stream: returns (z, c2)
    w = _sm_word(key, k)
    return _ziggurat_rest(np.intp(w & np.uint64(255)), _signed_uniform(w), key2, c2)


@njit(cache=True)
def _fill_fast_normal(key, out):  # pragma: no cover - compiled
    """Fill ``out`` (1-D) with the normals of :func:`fast_standard_normal` for ``key``."""
    n = out.shape[0]
    key2 = _sm_mix(key ^ _SM_SECOND)
    c2 = np.uint64(0)
    blk = 1536
    for k0 in range(0, n, blk):
        m = min(blk, n - k0)
        z = out[k0:k0 + m]
        _ziggurat_block(key, np.uint64(k0), m, z)
        for k in range(m):
            if z[k] != z[k]:
                z[k], c2 = _ziggurat_fix(key, np.uint64(k0 + k), key2, c2)


def _normal_key(rng: np.random.Generator) -> np.uint64:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return np.uint64(rng.integers(0, 2**64, dtype=np.uint64))


def fast_standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> Array:
    """Standard normal draws, seeded by one draw of ``rng`` (4x faster than ``rng.standard_normal``).

    Draws ``key = rng.integers(0, 2**64, dtype=np.uint64)`` (``rng`` advances by that one draw), then
    fills the array in C order: value ``k`` is a 256-layer ziggurat draw (Marsaglia & Tsang 2000)
    from word ``k`` of the SplitMix64 stream with state ``key``, completed when needed from a
    second SplitMix64 stream (see the comment above the implementation).  The same state of ``rng``
    gives the same numbers, bit for bit, on every machine; they are not those of
    ``rng.standard_normal``.

    Parameters
    ----------
    rng : numpy.random.Generator
    shape : tuple of int

    Returns
    -------
    ndarray of float64, shape ``shape``
    """
    key = _normal_key(rng)
    out = np.empty(shape, dtype=np.float64)
    _fill_fast_normal(key, out.reshape(-1))
    return out


# --------------------------------------------------------------------------------------------
# odometry model

_ODO_BLOCK = 256  # particles per block of the sampling kernel (its buffers stay in the L1 cache)
_NO_NOISE = np.zeros((3, 0))  # the ``noise`` argument of _odometry_kernel when it draws


@njit(cache=True, fastmath=_FASTMATH)
def _odometry_kernel(poses, d, std, noise, key, draw, out):  # pragma: no cover - compiled
    """Move ``poses (N, 3)`` by ``d + std * z`` into ``out``.

    ``z`` for particle ``i`` is ``noise[:, i]`` (``draw`` False), or the normals ``3 i .. 3 i + 2``
    of :func:`fast_standard_normal` for ``key`` (``draw`` True: generated here, block by block).
    Both ways run the same arithmetic, so ``sample`` equals ``apply_noise`` of those normals bit
    for bit.  Per block: the normals (a vectorized loop, then the few slow draws in order), the
    headings and translations (scalar: the poses are interleaved), sine, cosine and wrapping
    (vectorized), and the new poses.
    """
    n = poses.shape[0]
    BL = _ODO_BLOCK
    z = np.empty(3 * BL)
    hb = np.empty(BL)
    tb = np.empty(BL)
    rb = np.empty(BL)
    sb = np.empty(BL)
    cb = np.empty(BL)
    wb = np.empty(BL)
    d0, d1, d2 = d[0], d[1], d[2]
    s0, s1, s2 = std[0], std[1], std[2]
    key2 = _sm_mix(key ^ _SM_SECOND)
    c2 = np.uint64(0)
    for i0 in range(0, n, BL):
        m = min(BL, n - i0)
        if draw:
            _ziggurat_block(key, np.uint64(3 * i0), 3 * m, z)
        else:
            for j in range(m):
                z[3 * j] = noise[0, i0 + j]
                z[3 * j + 1] = noise[1, i0 + j]
                z[3 * j + 2] = noise[2, i0 + j]
        for j in range(m):
            z0 = z[3 * j]
            z1 = z[3 * j + 1]
            z2 = z[3 * j + 2]
            if draw and (z0 != z0 or z1 != z1 or z2 != z2):
                for c in range(3):
                    k = 3 * j + c
                    if z[k] != z[k]:
                        z[k], c2 = _ziggurat_fix(key, np.uint64(3 * i0 + k), key2, c2)
                z0 = z[3 * j]
                z1 = z[3 * j + 1]
                z2 = z[3 * j + 2]
            hb[j] = poses[i0 + j, 2] + (d0 + s0 * z0)
            tb[j] = d1 + s1 * z1
            rb[j] = d2 + s2 * z2
        for j in range(m):
            sn, cs = _sincos(hb[j])
            sb[j] = sn
            cb[j] = cs
            wb[j] = _wrap(hb[j] + rb[j])
        for j in range(m):
            i = i0 + j
            out[i, 0] = poses[i, 0] + tb[j] * cb[j]
            out[i, 1] = poses[i, 1] + tb[j] * sb[j]
            out[i, 2] = wb[j]
    return out


@njit(cache=True)
def _fill_standard_normal(rng, out):  # pragma: no cover - compiled
    """Fill ``out`` (C order) with ``rng.standard_normal()`` draws.  Numba runs NumPy's own algorithm on
    the caller's bit generator, so this equals ``rng.standard_normal(out.shape)`` bit for bit and
    advances ``rng`` the same way, but runs about 1.5x faster here than NumPy's call (BENCHMARKS.md)."""
    flat = out.ravel()
    for i in range(flat.shape[0]):
        flat[i] = rng.standard_normal()


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> Array:
    """``rng.standard_normal(shape)`` (same numbers, same state afterwards), drawn in a numba kernel.

    :func:`fast_standard_normal` is faster still, with other numbers (it is what
    :meth:`OdometryMotionModel.sample` draws).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    out = np.empty(shape, dtype=np.float64)
    _fill_standard_normal(rng, out)
    return out


@dataclass(frozen=True)
class OdometryMotionModel:
    """Odometry motion model, Thrun et al. sec. 5.4 (Tables 5.5, 5.6).

    The odometry increment between two readings is decomposed into ``(rot1, trans, rot2)``
    (:func:`decompose`, with the backward-motion and pure-rotation conventions described there).
    The true increment is modelled as the measured one plus independent zero-mean Gaussian noise
    with **variances**::

        var_rot1  = a1 rot1^2 + a2 trans^2                + min_var
        var_trans = a3 trans^2 + a4 (rot1^2 + rot2^2)      + min_var
        var_rot2  = a1 rot2^2 + a2 trans^2                + min_var

    where ``(rot1, trans, rot2)`` is the *measured* decomposition (the book's Table 5.6 form; the
    same variances are used for sampling and for the density).

    Parameters
    ----------
    alpha : sequence of 4 floats
        ``(a1, a2, a3, a4)``, all ``>= 0``; units ``a1`` rad^2/rad^2, ``a2`` rad^2/m^2,
        ``a3`` m^2/m^2, ``a4`` m^2/rad^2 (variance coefficients, not standard deviations).
    min_var : float, keyword-only
        Variance added to each of the three noise terms (default ``1e-8``).  Must be ``> 0``.
    trans_eps : float, keyword-only
        Pure-rotation threshold of :func:`decompose` (metres, default ``1e-3``).

    Notes
    -----
    A control ``u`` is a pair of odometry poses ``(prev (3,), cur (3,))`` (arrays or
    :class:`pfslam.types.Odometry` records), an array ``(2, 3)`` holding that pair, or the relative
    increment ``between(prev, cur)`` as an array ``(3,)``.
    """

    alpha: tuple[float, float, float, float]
    _: KW_ONLY
    min_var: float = 1e-8
    trans_eps: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", _check_alpha(self.alpha, 4, "OdometryMotionModel"))
        if not (np.isfinite(self.min_var) and self.min_var > 0.0):
            raise ValueError(f"OdometryMotionModel: min_var must be > 0, got {self.min_var}")
        if not (np.isfinite(self.trans_eps) and self.trans_eps >= 0.0):
            raise ValueError(f"OdometryMotionModel: trans_eps must be >= 0, got {self.trans_eps}")

    # -- control ------------------------------------------------------------------------------

    def decompose(self, u: Any) -> Array:
        """``(rot1, trans, rot2)`` ``(3,)`` of a control (see the class notes for ``u``)."""
        return _decompose_delta(_odometry_increment(u), self.trans_eps)

    def features(self, d: ArrayLike) -> Array:
        """Derivatives ``(3, 4)`` of the three variances w.r.t. ``alpha`` at decomposition ``d``.

        ``variances(d) = features(d) @ alpha + min_var``.
        """
        r1, t, r2 = (float(v) for v in np.asarray(d, dtype=np.float64).reshape(3))
        return np.array(
            [
                [r1 * r1, t * t, 0.0, 0.0],
                [0.0, 0.0, t * t, r1 * r1 + r2 * r2],
                [r2 * r2, t * t, 0.0, 0.0],
            ]
        )

    def variances(self, u: Any) -> Array:
        """Noise variances ``(var_rot1, var_trans, var_rot2)`` ``(3,)`` of a control."""
        return self.features(self.decompose(u)) @ np.asarray(self.alpha) + self.min_var

    # -- sampling -----------------------------------------------------------------------------

    def apply_noise(self, poses: ArrayLike, u: Any, noise: ArrayLike) -> Array:
        """The deterministic part of :meth:`sample`: move poses with given standard normals.

        Parameters
        ----------
        poses : array_like, shape (N, 3)
        u : control (see class notes)
        noise : array_like, shape (3, N)
            Standard normal draws for ``(rot1, trans, rot2)`` of every particle.

        Returns
        -------
        ndarray, shape (N, 3)
        """
        p = np.ascontiguousarray(_as_poses(poses, "poses"))
        z = np.ascontiguousarray(noise, dtype=np.float64)
        if z.shape != (3, p.shape[0]):
            raise ValueError(f"noise: expected shape (3, {p.shape[0]}), got {z.shape}")
        out = np.empty_like(p)
        _odometry_kernel(p, *self._increment_and_std(u), z, np.uint64(0), False, out)
        return out

    def sample(self, poses: ArrayLike, u: Any, rng: np.random.Generator) -> Array:
        """Draw new poses (Table 5.6), one per particle.

        Parameters
        ----------
        poses : array_like, shape (N, 3)
            Particle poses before the motion.
        u : control
            Odometry pair or increment (see class notes).
        rng : numpy.random.Generator
            Source of the noise: ``sample`` takes one draw from it and equals, bit for bit,
            ``apply_noise(poses, u, fast_standard_normal(rng, (N, 3)).T)`` (the normals of particle
            ``i`` are values ``3 i, 3 i + 1, 3 i + 2`` of :func:`fast_standard_normal`), drawn
            inside the kernel without a ``(3, N)`` array.

        Returns
        -------
        ndarray, shape (N, 3)
        """
        p = np.ascontiguousarray(_as_poses(poses, "poses"))
        d, std = self._increment_and_std(u)
        key = _normal_key(rng)
        out = np.empty_like(p)
        _odometry_kernel(p, d, std, _NO_NOISE, key, True, out)
        return out

    def _increment_and_std(self, u: Any) -> tuple[Array, Array]:
        d = self.decompose(u)
        return d, np.sqrt(self.features(d) @ np.asarray(self.alpha) + self.min_var)

    # -- density ------------------------------------------------------------------------------

    def _terms(self, new: ArrayLike, old: ArrayLike, u: Any):
        new = _as_pose_array(new, "new")
        old = _as_pose_array(old, "old")
        d = self.decompose(u)
        feat = self.features(d)
        var = feat @ np.asarray(self.alpha) + self.min_var
        h = between(old, new)
        th = np.hypot(h[..., 0], h[..., 1])
        r1h = np.arctan2(h[..., 1], h[..., 0])
        r2h = h[..., 2] - r1h
        # the two noise values that reach ``new``: (r1h, th, r2h) and (r1h + pi, -th, r2h - pi)
        e_a = (wrap_angle(r1h - d[0]), th - d[1], wrap_angle(r2h - d[2]))
        e_b = (wrap_angle(r1h + np.pi - d[0]), -th - d[1], wrap_angle(r2h - np.pi - d[2]))
        log_jac = np.log(np.maximum(th, _JAC_FLOOR))
        return e_a, e_b, var, feat, log_jac

    def log_prob(self, new: ArrayLike, old: ArrayLike, u: Any) -> Array:
        """Log density of ``new`` given ``old`` and the control, over pose space (Table 5.5).

        Parameters
        ----------
        new, old : array_like, shape (..., 3)
            Poses after and before the motion; leading axes broadcast (e.g. ``new[:, None]``
            against ``old[None, :]`` scores all pairs).
        u : control
            Odometry pair or increment (see class notes).

        Returns
        -------
        ndarray, shape (broadcast(...),)
            ``log p(new | old, u)`` w.r.t. ``dx dy dtheta``: the log of the Gaussian densities of
            the noise that turns the measured increment into ``between(old, new)``, summed over
            the forward and backward decompositions, minus ``log |trans|`` (see module notes).
        """
        e_a, e_b, var, _, log_jac = self._terms(new, old, u)
        ta = sum(_log_normal(e, v) for e, v in zip(e_a, var, strict=True))
        tb = sum(_log_normal(e, v) for e, v in zip(e_b, var, strict=True))
        return np.logaddexp(ta, tb) - log_jac

    def log_prob_pairs(
        self, new: ArrayLike, old: ArrayLike, u: Any, *, grad: bool = False
    ) -> Array | tuple[Array, Array]:
        """:meth:`log_prob` (and :meth:`grad_log_prob_alpha`) for all pairs, in one numba pass.

        The O(N M) sums of the marginal particle filter and of the marginal score need the
        density of every new particle under every previous one; this computes the same values as
        ``log_prob(new[:, None], old[None, :], u)`` (to round-off, tested) without the ``(N, M)``
        temporaries of the broadcast version.

        Parameters
        ----------
        new : array_like, shape (N, 3)
        old : array_like, shape (M, 3)
        u : control
        grad : bool
            Also return the gradient with respect to ``alpha``.

        Returns
        -------
        logp : ndarray, shape (N, M)
        dlogp : ndarray, shape (N, M, 4)
            Only with ``grad=True``.
        """
        a = _as_pose_array(new, "new")
        b = _as_pose_array(old, "old")
        if a.ndim != 2 or b.ndim != 2:
            raise ValueError(
                f"log_prob_pairs: new and old must be (N, 3) and (M, 3), got {a.shape}, {b.shape}"
            )
        d = self.decompose(u)
        feat = self.features(d)
        var = feat @ np.asarray(self.alpha, dtype=np.float64) + self.min_var
        logp = np.empty((a.shape[0], b.shape[0]))
        g = np.empty((a.shape[0], b.shape[0], 4) if grad else (0, 0, 4))
        _odometry_pairs_kernel(
            np.ascontiguousarray(a), np.ascontiguousarray(b), d, var, feat, bool(grad), logp, g
        )
        return (logp, g) if grad else logp

    def score_sums_pairs(
        self, new: ArrayLike, old: ArrayLike, u: Any, logw_old: ArrayLike, beta: ArrayLike, jac: ArrayLike
    ) -> tuple[Array, Array]:
        """The pairwise sums of the marginal score filter, fused into one numba pass.

        With ``om_ij = W_j p(new_i | old_j, u) / sum_k W_k p(new_i | old_k, u)`` (``W = exp(logw_old)``)
        this returns the predictive log densities ``log sum_j W_j p(new_i | old_j, u)`` and
        ``ubar_i = sum_j om_ij (d log p(new_i | old_j, u) / d alpha @ jac + beta_j)``: what
        :class:`~pfslam.filters.score.MarginalScore` computes from :meth:`log_prob_pairs`, without
        the ``(N, M)`` and ``(N, M, P)`` temporaries.  ``jac`` maps the gradient with respect to
        ``alpha`` to the estimator's parameters (e.g. ``diag(alpha)`` for ``log alpha``, padded with
        zero columns for parameters the motion does not depend on).

        Parameters
        ----------
        new : array_like, shape (N, 3)
        old : array_like, shape (M, 3)
        u : control
        logw_old : array_like, shape (M,)
            Log weights of ``old`` (normalized or not: ``log_pred`` then carries the same offset).
        beta : array_like, shape (M, P)
            Derivative weights of ``old``.
        jac : array_like, shape (4, P)
            ``d alpha / d parameters``.

        Returns
        -------
        log_pred : ndarray, shape (N,)
        ubar : ndarray, shape (N, P)
        """
        a = _as_pose_array(new, "new")
        b = _as_pose_array(old, "old")
        if a.ndim != 2 or b.ndim != 2:
            raise ValueError(
                f"score_sums_pairs: new and old must be (N, 3) and (M, 3), got {a.shape}, {b.shape}"
            )
        m = b.shape[0]
        lw = np.ascontiguousarray(logw_old, dtype=np.float64)
        be = np.ascontiguousarray(beta, dtype=np.float64)
        J = np.ascontiguousarray(jac, dtype=np.float64)
        if lw.shape != (m,) or be.ndim != 2 or be.shape[0] != m or J.shape != (4, be.shape[1]):
            raise ValueError(
                f"score_sums_pairs: expected logw_old ({m},), beta ({m}, P) and jac (4, P), "
                f"got {lw.shape}, {be.shape}, {J.shape}"
            )
        d = self.decompose(u)
        feat = self.features(d)
        var = feat @ np.asarray(self.alpha, dtype=np.float64) + self.min_var
        log_pred = np.empty(a.shape[0])
        ubar = np.empty((a.shape[0], be.shape[1]))
        _odometry_score_sums_kernel(
            np.ascontiguousarray(a), np.ascontiguousarray(b), d, var, feat, lw, be, J, log_pred, ubar
        )
        return log_pred, ubar

    def grad_log_prob_alpha(self, new: ArrayLike, old: ArrayLike, u: Any) -> Array:
        """Gradient of :meth:`log_prob` with respect to ``alpha``.

        Parameters
        ----------
        new, old : array_like, shape (..., 3)
        u : control

        Returns
        -------
        ndarray, shape (broadcast(...), 4)
            ``d log p(new | old, u) / d (a1, a2, a3, a4)``.
        """
        e_a, e_b, var, feat, _ = self._terms(new, old, u)
        ta = sum(_log_normal(e, v) for e, v in zip(e_a, var, strict=True))
        tb = sum(_log_normal(e, v) for e, v in zip(e_b, var, strict=True))
        lse = np.logaddexp(ta, tb)
        wa = np.exp(ta - lse)[..., None]
        wb = np.exp(tb - lse)[..., None]

        def grad(errs):
            # d/dalpha of sum_k log N(e_k; 0, v_k), v_k = feat_k . alpha + min_var
            terms = zip(errs, var, feat, strict=True)
            return sum((0.5 * (e * e / v - 1.0) / v)[..., None] * f for e, v, f in terms)

        return wa * grad(e_a) + wb * grad(e_b)


@njit(cache=True, inline="always")
def _pair_noise(nx, ny, nt, ox, oy, ot, c, s, d):  # pragma: no cover - compiled
    """The two noise values ``e_a``, ``e_b`` that move ``old`` to ``new`` (see ``_terms``) and ``|trans|``.

    ``c, s``: cosine and sine of ``old``'s heading; ``d``: the decomposed control ``(rot1, trans, rot2)``.
    """
    dx = nx - ox
    dy = ny - oy
    hx = c * dx + s * dy
    hy = -s * dx + c * dy
    ht = _wrap(nt - ot)
    th = math.hypot(hx, hy)
    r1h = math.atan2(hy, hx)
    r2h = ht - r1h
    return (
        _wrap(r1h - d[0]), th - d[1], _wrap(r2h - d[2]),
        _wrap(r1h + math.pi - d[0]), -th - d[1], _wrap(r2h - math.pi - d[2]), th,
    )  # fmt: skip


@njit(cache=True)
def _pair_term(nx, ny, nt, ox, oy, ot, c, s, d, var, lv, feat, want_grad, g):  # pragma: no cover - compiled
    """``log p(new | old, u)`` of one pair (see ``log_prob``); its alpha-gradient into ``g (4,)``."""
    ea0, ea1, ea2, eb0, eb1, eb2, th = _pair_noise(nx, ny, nt, ox, oy, ot, c, s, d)
    ta = -0.5 * (_LOG_2PI + lv[0] + ea0 * ea0 / var[0])
    tb = -0.5 * (_LOG_2PI + lv[0] + eb0 * eb0 / var[0])
    ta += -0.5 * (_LOG_2PI + lv[1] + ea1 * ea1 / var[1])
    tb += -0.5 * (_LOG_2PI + lv[1] + eb1 * eb1 / var[1])
    ta += -0.5 * (_LOG_2PI + lv[2] + ea2 * ea2 / var[2])
    tb += -0.5 * (_LOG_2PI + lv[2] + eb2 * eb2 / var[2])
    hi = max(ta, tb)
    lse = hi + math.log1p(math.exp(min(ta, tb) - hi))
    if want_grad:
        wa = math.exp(ta - lse)
        wb = math.exp(tb - lse)
        dv0 = wa * 0.5 * (ea0 * ea0 / var[0] - 1.0) / var[0] + wb * 0.5 * (eb0 * eb0 / var[0] - 1.0) / var[0]
        dv1 = wa * 0.5 * (ea1 * ea1 / var[1] - 1.0) / var[1] + wb * 0.5 * (eb1 * eb1 / var[1] - 1.0) / var[1]
        dv2 = wa * 0.5 * (ea2 * ea2 / var[2] - 1.0) / var[2] + wb * 0.5 * (eb2 * eb2 / var[2] - 1.0) / var[2]
        for q in range(4):
            g[q] = dv0 * feat[0, q] + dv1 * feat[1, q] + dv2 * feat[2, q]
    return lse - math.log(max(th, _JAC_FLOOR))


@njit(cache=True)
def _odometry_pairs_kernel(new, old, d, var, feat, want_grad, logp, grad):  # pragma: no cover - compiled
    """``logp[i, j] = log p(new_i | old_j, u)`` and its alpha-gradient (see ``log_prob``)."""
    n, m = new.shape[0], old.shape[0]
    lv = np.log(var)
    cs = np.cos(old[:, 2])
    sn = np.sin(old[:, 2])
    g = np.zeros(4)
    for i in range(n):
        for j in range(m):
            logp[i, j] = _pair_term(
                new[i, 0], new[i, 1], new[i, 2], old[j, 0], old[j, 1], old[j, 2], cs[j], sn[j],
                d, var, lv, feat, want_grad, g,
            )  # fmt: skip
            if want_grad:
                for q in range(4):
                    grad[i, j, q] = g[q]


@njit(cache=True)
def _odometry_score_sums_kernel(new, old, d, var, feat, logw_old, beta, jac, log_pred, ubar):  # noqa: E501  # pragma: no cover
    """Row sums of the marginal score: ``log_pred[i]`` and ``ubar[i] = sum_j om_ij (g_ij jac + beta_j)``.

    ``om_ij = W_j p(new_i | old_j) / sum_k W_k p(new_i | old_k)``, ``g_ij`` the alpha-gradient of
    ``log p(new_i | old_j)``; one pass over the pairs, nothing of size ``(N, M)`` stored.
    """
    n, m = new.shape[0], old.shape[0]
    P = beta.shape[1]
    lv = np.log(var)
    cs = np.cos(old[:, 2])
    sn = np.sin(old[:, 2])
    a = np.empty(m)
    G = np.empty((m, 4))
    g = np.zeros(4)
    for i in range(n):
        mx = -np.inf
        for j in range(m):
            v = logw_old[j] + _pair_term(
                new[i, 0], new[i, 1], new[i, 2], old[j, 0], old[j, 1], old[j, 2], cs[j], sn[j],
                d, var, lv, feat, True, g,
            )  # fmt: skip
            a[j] = v
            for q in range(4):
                G[j, q] = g[q]
            if v > mx:
                mx = v
        for p in range(P):
            ubar[i, p] = 0.0
        if not math.isfinite(mx):
            log_pred[i] = mx
            continue
        S = 0.0
        for j in range(m):
            e = math.exp(a[j] - mx)
            S += e
            for p in range(P):
                acc = beta[j, p]
                for q in range(4):
                    acc += G[j, q] * jac[q, p]
                ubar[i, p] += e * acc
        for p in range(P):
            ubar[i, p] /= S
        log_pred[i] = mx + math.log(S)


# --------------------------------------------------------------------------------------------
# velocity model


def _velocity_control(u: Any) -> tuple[float, float]:
    if isinstance(u, VelocityCommand):
        return float(u.v), float(u.w)
    a = np.asarray(u, dtype=np.float64)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"u: expected a finite velocity pair (v, w), got {u!r}")
    return float(a[0]), float(a[1])


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite positive duration, got {dt}")
    return dt


@njit(cache=True, fastmath=_FASTMATH)
def _velocity_kernel(poses, mean, std, dt, noise, out):  # pragma: no cover - compiled
    n = poses.shape[0]
    for i in range(n):
        v = mean[0] + std[0] * noise[0, i]
        w = mean[1] + std[1] * noise[1, i]
        g = std[2] * noise[2, i]
        phi = w * dt
        chord = v * dt * _sinc(0.5 * phi)
        sn, cs = _sincos(poses[i, 2] + 0.5 * phi)
        out[i, 0] = poses[i, 0] + chord * cs
        out[i, 1] = poses[i, 1] + chord * sn
        out[i, 2] = _wrap(poses[i, 2] + phi + g * dt)


def _np_sinc(a: Array) -> Array:
    small = np.abs(a) < 1e-4
    safe = np.where(small, 1.0, a)
    return np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)


@dataclass(frozen=True)
class VelocityMotionModel:
    """Velocity motion model, Thrun et al. sec. 5.3 (Tables 5.1, 5.3).

    The robot executes ``(v_hat, w_hat)`` for ``dt`` seconds on a circular arc and then turns by
    a final rotation ``gamma_hat dt`` (the book's third noise term, which makes the final heading
    a free variable).  With the commanded ``(v, w)``::

        v_hat     = v + N(0, a1 v^2 + a2 w^2 + min_var)
        w_hat     = w + N(0, a3 v^2 + a4 w^2 + min_var)
        gamma_hat =     N(0, a5 v^2 + a6 w^2 + min_var)

    The arc is evaluated through its chord, ``x' = x + v dt sinc(w dt / 2) cos(theta + w dt / 2)``
    (same for ``y`` with ``sin``), which equals Eq. (5.9) and needs no special case for
    ``w -> 0`` (straight motion).

    Parameters
    ----------
    alpha : sequence of 6 floats
        ``(a1, ..., a6)``, all ``>= 0``.
    min_var : float, keyword-only
        Variance added to each noise term (default ``1e-8``), ``> 0``.

    Notes
    -----
    A control ``u`` is ``(v [m/s], w [rad/s])`` or a :class:`pfslam.types.VelocityCommand`.
    """

    alpha: tuple[float, float, float, float, float, float]
    _: KW_ONLY
    min_var: float = 1e-8

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", _check_alpha(self.alpha, 6, "VelocityMotionModel"))
        if not (np.isfinite(self.min_var) and self.min_var > 0.0):
            raise ValueError(f"VelocityMotionModel: min_var must be > 0, got {self.min_var}")

    def variances(self, u: Any) -> Array:
        """Variances ``(var_v, var_w, var_gamma)`` ``(3,)`` of the three noise terms."""
        v, w = _velocity_control(u)
        a = self.alpha
        return (
            np.array(
                [
                    a[0] * v * v + a[1] * w * w,
                    a[2] * v * v + a[3] * w * w,
                    a[4] * v * v + a[5] * w * w,
                ]
            )
            + self.min_var
        )

    def predict_mean(self, poses: ArrayLike, u: Any, dt: float) -> Array:
        """Noise-free motion (Eq. 5.9): poses ``(N, 3)`` -> ``(N, 3)``.

        This is the pose reached with the commanded ``(v, w)``; it is the mode of the motion in
        noise space, not the mean of the sampled poses (the arc is nonlinear in ``w``).
        """
        p = _as_poses(poses, "poses")
        v, w = _velocity_control(u)
        dt = _check_dt(dt)
        phi = w * dt
        chord = v * dt * float(_np_sinc(np.array(0.5 * phi)))
        psi = p[:, 2] + 0.5 * phi
        return np.stack(
            [p[:, 0] + chord * np.cos(psi), p[:, 1] + chord * np.sin(psi), wrap_angle(p[:, 2] + phi)], axis=-1
        )

    def sample(self, poses: ArrayLike, u: Any, dt: float, rng: np.random.Generator) -> Array:
        """Draw new poses (Table 5.3), one per particle.

        Parameters
        ----------
        poses : array_like, shape (N, 3)
        u : (v, w) or VelocityCommand
        dt : float
            Duration (s), ``> 0``.
        rng : numpy.random.Generator
            Source of the ``(3, N)`` standard normals for ``(v, w, gamma)``: they are
            ``fast_standard_normal(rng, (3, N))`` (one draw of ``rng``).

        Returns
        -------
        ndarray, shape (N, 3)
        """
        p = np.ascontiguousarray(_as_poses(poses, "poses"))
        v, w = _velocity_control(u)
        dt = _check_dt(dt)
        std = np.sqrt(self.variances((v, w)))
        noise = fast_standard_normal(rng, (3, p.shape[0]))
        out = np.empty_like(p)
        _velocity_kernel(p, np.array([v, w]), std, dt, noise, out)
        return out

    def log_prob(self, new: ArrayLike, old: ArrayLike, u: Any, dt: float) -> Array:
        """Log density of ``new`` given ``old`` over pose space (Table 5.1).

        The book's circle-centre construction finds the arc that starts at ``old``, tangent to its
        heading, and passes through the new position: its centre ``(x*, y*)``, radius ``r*`` and
        swept angle ``dtheta`` give ``w_hat = dtheta / dt``, ``v_hat = w_hat r*`` and
        ``gamma_hat = (theta' - theta) / dt - w_hat``.  The same arc is found here from its chord:
        if the new position lies at distance ``c`` in direction ``psi`` (relative to the old
        heading), the swept angle is ``phi = 2 psi`` (mod ``2 pi``), ``w_hat = phi / dt`` and
        ``v_hat = +-c / (dt sinc(phi / 2))``.  This has no division by zero for straight motion
        (``w_hat -> 0``, where the circle's centre is at infinity), gives ``v_hat < 0`` for
        backward arcs (the book's ``v_hat = w_hat r*`` cannot), and sums over the three arcs whose
        swept angles (``phi + 2 pi k``) lie nearest the commanded ``w dt``.  The product of the
        three Gaussians is divided by the Jacobian ``dt^3 |c| |sinc(phi / 2)| / 2`` of the map
        ``(v_hat, w_hat, gamma_hat) -> (x', y', theta')``.

        Parameters
        ----------
        new, old : array_like, shape (..., 3)
            Leading axes broadcast.
        u : (v, w) or VelocityCommand
        dt : float

        Returns
        -------
        ndarray, shape (broadcast(...),)
        """
        new = _as_pose_array(new, "new")
        old = _as_pose_array(old, "old")
        v, w = _velocity_control(u)
        dt = _check_dt(dt)
        var = self.variances((v, w))
        h = between(old, new)
        c = np.hypot(h[..., 0], h[..., 1])
        psi = np.arctan2(h[..., 1], h[..., 0])
        phi0 = 2.0 * psi
        k0 = np.round((w * dt - phi0) / _TWO_PI)
        log_c = np.log(np.maximum(c, _JAC_FLOOR))
        terms = []
        for j in (-1.0, 0.0, 1.0):
            k = k0 + j
            phi = phi0 + _TWO_PI * k
            sign = 1.0 - 2.0 * np.mod(k, 2.0)  # (-1)^k: the chord points along +-(phi / 2)
            s = _np_sinc(0.5 * phi)
            ok = np.abs(s) > 1e-300
            s_safe = np.where(ok, s, 1.0)
            v_hat = sign * c / (dt * s_safe)
            w_hat = phi / dt
            g_hat = wrap_angle(h[..., 2] - phi) / dt
            t = (
                _log_normal(v_hat - v, var[0])
                + _log_normal(w_hat - w, var[1])
                + _log_normal(g_hat, var[2])
                - (3.0 * math.log(dt) + log_c + np.log(np.abs(s_safe)) - math.log(2.0))
            )
            terms.append(np.where(ok, t, -np.inf))
        return np.logaddexp(np.logaddexp(terms[0], terms[1]), terms[2])
