"""Beam model of range finders and the learning of its intrinsic parameters.

Implements Thrun, Burgard & Fox, *Probabilistic Robotics* (2005), sec. 6.3: the mixture density
of Table 6.1 (``beam_range_finder_model``) and the EM-style parameter learning of Table 6.2
(``learn_intrinsic_parameters``).

A reading ``z`` of a beam whose expected range (ray cast in the map) is ``z*`` has the density

``p(z) = z_hit p_hit(z) + z_short p_short(z) + z_rand p_rand(z)``  for ``0 <= z < max_range``,

and the probability ``P(z = max_range) = z_max`` (a point mass: all *max-range readings*, i.e.
``z >= max_range`` and ``+inf``, are one outcome).  With the mixing weights summing to one the
continuous part integrates to ``1 - z_max`` over ``[0, max_range)``, so the model is a proper
distribution over readings.  The components:

* ``p_hit``: Gaussian ``N(z; z*, sigma_hit^2)`` truncated to ``[0, max_range]`` and renormalized
  (the normalizer is evaluated with ``erf``);
* ``p_short``: exponential ``lambda_short exp(-lambda_short z)`` truncated to ``[0, z*]`` and
  renormalized by ``1 - exp(-lambda_short z*)``; zero when ``z* = 0``;
* ``p_rand``: uniform ``1 / max_range`` on ``[0, max_range)``.

Readings that are NaN or negative carry no information and are *skipped* (they contribute 0 to
the log-likelihood and are ignored by the fit).  Expected ranges are clipped to
``[0, max_range]``; a NaN or infinite expected range means "nothing within range" and is taken
as ``max_range``.  The likelihood of a scan is the product over its beams (the book's
independence assumption); everything is computed as log densities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr, ndtri

from pfslam.geometry import compose

Array = NDArray[np.float64]

__all__ = ["BeamModel", "fit_beam_model", "fit_from_map"]

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


# --------------------------------------------------------------------------------------------
# kernels.  ``params`` = (z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short, max_range)


@njit(cache=True)
def _clip_expected(e, max_range):  # pragma: no cover - compiled
    if not e < max_range:  # also NaN and +inf
        return max_range
    if e < 0.0:
        return 0.0
    return e


@njit(cache=True)
def _hit_short(e, z, sigma, lam, max_range):  # pragma: no cover - compiled
    """Unweighted p_hit and p_short at a reading 0 <= z < max_range (z* = e in [0, max_range])."""
    a = -e / sigma
    b = (max_range - e) / sigma
    norm = 0.5 * (math.erf(b / _SQRT2) - math.erf(a / _SQRT2))
    u = (z - e) / sigma
    p_hit = _INV_SQRT_2PI * math.exp(-0.5 * u * u) / (sigma * norm)
    p_short = 0.0
    if z <= e and e > 0.0:
        p_short = lam * math.exp(-lam * z) / (-math.expm1(-lam * e))
    return p_hit, p_short, norm


@njit(cache=True)
def _dlog_hit_dsigma(e, z, sigma, max_range, norm):  # pragma: no cover - compiled
    """d log p_hit / d sigma = (u^2 - 1 + (b phi(b) - a phi(a)) / norm) / sigma."""
    a = -e / sigma
    b = (max_range - e) / sigma
    u = (z - e) / sigma
    pa = _INV_SQRT_2PI * math.exp(-0.5 * a * a)
    pb = _INV_SQRT_2PI * math.exp(-0.5 * b * b)
    return (u * u - 1.0 + (b * pb - a * pa) / norm) / sigma


@njit(cache=True)
def _beam_log_density(e, z, params):  # pragma: no cover - compiled
    if not z >= 0.0:  # NaN or negative: skipped
        return 0.0
    max_range = params[6]
    if z >= max_range:
        return math.log(params[2]) if params[2] > 0.0 else -math.inf
    e = _clip_expected(e, max_range)
    p_hit, p_short, _ = _hit_short(e, z, params[4], params[5], max_range)
    return math.log(params[0] * p_hit + params[1] * p_short + params[3] / max_range)


@njit(cache=True)
def _log_densities_kernel(expected, z, params, out):  # pragma: no cover - compiled
    n, nb = expected.shape
    same = z.shape[0] == n
    for i in range(n):
        r = i if same else 0
        for k in range(nb):
            out[i, k] = _beam_log_density(expected[i, k], z[r, k], params)


@njit(cache=True)
def _log_likelihood_kernel(expected, z, params, out):  # pragma: no cover - compiled
    n, nb = expected.shape
    same = z.shape[0] == n
    for i in range(n):
        r = i if same else 0
        acc = 0.0
        for k in range(nb):
            acc += _beam_log_density(expected[i, k], z[r, k], params)
        out[i] = acc


@njit(cache=True)
def _grad_kernel(expected, z, params, out):  # pragma: no cover - compiled
    n, nb = expected.shape
    same = z.shape[0] == n
    max_range = params[6]
    for i in range(n):
        r = i if same else 0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        g3 = 0.0
        g4 = 0.0
        for k in range(nb):
            zk = z[r, k]
            if not zk >= 0.0:
                continue
            if zk >= max_range:
                g2 += 1.0 / params[2] if params[2] > 0.0 else math.inf
                continue
            e = _clip_expected(expected[i, k], max_range)
            p_hit, p_short, norm = _hit_short(e, zk, params[4], params[5], max_range)
            dls = _dlog_hit_dsigma(e, zk, params[4], max_range, norm)
            p = params[0] * p_hit + params[1] * p_short + params[3] / max_range
            g0 += p_hit / p
            g1 += p_short / p
            g3 += 1.0 / (max_range * p)
            g4 += params[0] * p_hit * dls / p
        out[i, 0] = g0
        out[i, 1] = g1
        out[i, 2] = g2
        out[i, 3] = g3
        out[i, 4] = g4


@njit(cache=True)
def _component_arrays(expected, z, sigma, lam, max_range, p_hit, p_short, c_sigma):  # pragma: no cover
    """Flat arrays of continuous readings: p_hit, p_short and the truncation term of sigma's
    stationarity condition, (b phi(b) - a phi(a)) / norm."""
    for i in range(z.shape[0]):
        e = _clip_expected(expected[i], max_range)
        ph, ps, norm = _hit_short(e, z[i], sigma, lam, max_range)
        p_hit[i] = ph
        p_short[i] = ps
        u = (z[i] - e) / sigma
        c_sigma[i] = _dlog_hit_dsigma(e, z[i], sigma, max_range, norm) * sigma - u * u + 1.0


# --------------------------------------------------------------------------------------------
# model


def _as_2d(a: ArrayLike, name: str) -> Array:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"{name}: expected shape (N, B), got {x.shape}")
    return x


@dataclass(frozen=True, kw_only=True)
class BeamModel:
    """Beam range-finder model, Thrun et al. sec. 6.3, Table 6.1 (see the module notes).

    Parameters
    ----------
    z_hit, z_short, z_max, z_rand : float
        Mixing weights, ``>= 0``, summing to one (within 1e-3).
    sigma_hit : float
        Standard deviation of the hit component (m), ``> 0``.
    lambda_short : float
        Rate of the short-reading exponential (1/m), ``> 0``.
    max_range : float
        Sensor maximum range (m), ``> 0``; readings ``>= max_range`` are max-range readings.
    """

    z_hit: float = 0.8
    z_short: float = 0.05
    z_max: float = 0.05
    z_rand: float = 0.1
    sigma_hit: float = 0.1
    lambda_short: float = 0.1
    max_range: float

    def __post_init__(self) -> None:
        w = np.array([self.z_hit, self.z_short, self.z_max, self.z_rand], dtype=np.float64)
        if not np.all(np.isfinite(w)) or np.any(w < 0.0) or abs(w.sum() - 1.0) > 1e-3:
            raise ValueError(f"BeamModel: mixing weights must be >= 0 and sum to 1, got {tuple(w)}")
        for name in ("sigma_hit", "lambda_short", "max_range"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"BeamModel: {name} must be finite and > 0, got {v}")

    @property
    def params(self) -> Array:
        """``(z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short, max_range)`` ``(7,)``."""
        names = ("z_hit", "z_short", "z_max", "z_rand", "sigma_hit", "lambda_short", "max_range")
        return np.array([getattr(self, k) for k in names], dtype=np.float64)

    def _prepare(self, expected: ArrayLike, z: ArrayLike) -> tuple[Array, Array]:
        e = np.ascontiguousarray(_as_2d(expected, "ranges_expected"))
        zz = np.asarray(z, dtype=np.float64)
        if zz.ndim == 1:
            zz = zz[None, :]
        if zz.ndim != 2 or zz.shape[1] != e.shape[1] or zz.shape[0] not in (1, e.shape[0]):
            raise ValueError(f"z: expected shape ({e.shape[1]},) or {e.shape}, got {np.shape(z)}")
        return e, np.ascontiguousarray(zz)

    def log_densities(self, ranges_expected: ArrayLike, z: ArrayLike) -> Array:
        """Per-beam log densities ``(N, B)`` (0 for skipped readings).

        Parameters
        ----------
        ranges_expected : array_like, shape (N, B)
            Ray-cast ranges for every particle and beam.
        z : array_like, shape (B,) or (N, B)
            Measured ranges (one scan for all particles, or one per row).
        """
        e, zz = self._prepare(ranges_expected, z)
        out = np.empty(e.shape)
        _log_densities_kernel(e, zz, self.params, out)
        return out

    def log_likelihood(self, ranges_expected: ArrayLike, z: ArrayLike) -> Array:
        """Log-likelihood of a scan for every particle (sum over beams of Table 6.1).

        Parameters
        ----------
        ranges_expected : array_like, shape (N, B)
        z : array_like, shape (B,) or (N, B)

        Returns
        -------
        ndarray, shape (N,)
        """
        e, zz = self._prepare(ranges_expected, z)
        out = np.empty(e.shape[0])
        _log_likelihood_kernel(e, zz, self.params, out)
        return out

    def log_likelihood_grid(
        self,
        grid: Any,
        poses: ArrayLike,
        z: ArrayLike,
        angles: ArrayLike,
        *,
        laser_offset: ArrayLike | None = None,
    ) -> Array:
        """Cast rays in ``grid`` and score the scan (Table 6.1 with ``z*`` from the map).

        Parameters
        ----------
        grid : pfslam.maps.OccupancyGrid
            Anything with ``cast(poses (N, 3), angles (B,), max_range) -> (N, B)``.
        poses : array_like, shape (N, 3)
            Laser poses (robot poses if ``laser_offset`` is given).
        z, angles : array_like, shape (B,)
            Measured ranges and beam angles in the laser frame.
        laser_offset : array_like, shape (3,), optional
            Laser pose in the robot frame; the laser poses are then ``poses ⊕ laser_offset``.

        Returns
        -------
        ndarray, shape (N,)
        """
        p = _laser_poses(poses, laser_offset)
        a = np.asarray(angles, dtype=np.float64)
        zz = np.asarray(z, dtype=np.float64)
        if a.ndim != 1 or zz.shape != a.shape:
            raise ValueError(f"z {zz.shape} and angles {a.shape} must both have shape (B,)")
        expected = grid.cast(p, a, self.max_range)
        return self.log_likelihood(expected, zz)

    def grad_log_likelihood(self, ranges_expected: ArrayLike, z: ArrayLike) -> Array:
        """Gradient of :meth:`log_likelihood` w.r.t. ``(z_hit, z_short, z_max, z_rand, sigma_hit)``.

        The mixing weights are treated as free variables (partial derivatives, no sum-to-one
        constraint); an estimator that keeps them on the simplex projects this gradient.

        Parameters
        ----------
        ranges_expected : array_like, shape (N, B)
        z : array_like, shape (B,) or (N, B)

        Returns
        -------
        ndarray, shape (N, 5)
        """
        e, zz = self._prepare(ranges_expected, z)
        out = np.empty((e.shape[0], 5))
        _grad_kernel(e, zz, self.params, out)
        return out

    def sample(self, ranges_expected: ArrayLike, rng: np.random.Generator) -> Array:
        """Draw readings from the mixture, one per expected range.

        Parameters
        ----------
        ranges_expected : array_like, any shape
        rng : numpy.random.Generator

        Returns
        -------
        ndarray, same shape
            Readings in ``[0, max_range)`` or exactly ``max_range`` (max-range readings).
        """
        m = self.max_range
        e = np.asarray(ranges_expected, dtype=np.float64)
        e = np.where(np.isnan(e), m, np.clip(e, 0.0, m))
        shape = e.shape
        u_comp, u_hit, u_short, u_rand = (rng.random(shape) for _ in range(4))
        lo = ndtr(-e / self.sigma_hit)
        hi = ndtr((m - e) / self.sigma_hit)
        hit = e + self.sigma_hit * ndtri(lo + u_hit * (hi - lo))
        hit = np.clip(hit, 0.0, np.nextafter(m, 0.0))
        lam = self.lambda_short
        short = -np.log1p(u_short * np.expm1(-lam * e)) / lam
        rand = u_rand * m
        c1 = self.z_hit
        c2 = c1 + self.z_short
        c3 = c2 + self.z_max
        return np.where(u_comp < c1, hit, np.where(u_comp < c2, short, np.where(u_comp < c3, m, rand)))


def _laser_poses(poses: ArrayLike, laser_offset: ArrayLike | None) -> Array:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses: expected shape (N, 3), got {p.shape}")
    if laser_offset is not None:
        off = np.asarray(laser_offset, dtype=np.float64)
        if off.shape != (3,):
            raise ValueError(f"laser_offset: expected shape (3,), got {off.shape}")
        p = compose(p, off)
    return np.ascontiguousarray(p)


# --------------------------------------------------------------------------------------------
# learning (Table 6.2)


def fit_beam_model(
    z: ArrayLike,
    expected: ArrayLike,
    max_range: float,
    *,
    iters: int = 500,
    tol: float = 1e-10,
    init: BeamModel | None = None,
) -> BeamModel:
    """Maximum-likelihood intrinsic parameters of the beam model (Table 6.2, as proper EM).

    E-step: responsibilities of hit, short and random for every continuous reading,
    ``e_k = z_k p_k(z) / sum_j z_j p_j(z)``; every max-range reading belongs to the max
    component.  M-step: ``z_k = sum e_k / |Z|``; ``sigma_hit`` and ``lambda_short`` from the
    stationarity conditions of the *truncated* densities, one fixed-point step per iteration::

        sigma^2 = sum e_hit (z - z*)^2 / sum e_hit (1 - c),   c = (b phi(b) - a phi(a)) / (Phi(b) - Phi(a))
        lambda  = sum e_short / sum e_short (z + z* / (exp(lambda z*) - 1))

    (``a = -z*/sigma``, ``b = (max_range - z*)/sigma``).  Two departures from the book's
    table, both needed for the estimates to be consistent: the book's responsibilities omit the
    mixing weights ``z_k``, and its closed forms for ``sigma_hit`` and ``lambda_short`` ignore the
    truncation (for ``lambda_short`` the bias is large when ``lambda_short z*`` is of order one).

    Parameters
    ----------
    z : array_like, shape (S, B)
        Measured ranges (NaN / negative readings are ignored).
    expected : array_like, shape (S, B)
        Expected ranges ``z*`` (ray casts from the true poses).
    max_range : float
    iters : int
        Maximum number of EM iterations.
    tol : float
        Stop when the log-likelihood changes by less than ``tol * max(1, |log-likelihood|)``.
    init : BeamModel, optional
        Starting parameters (default: ``BeamModel(max_range=max_range)``).

    Returns
    -------
    BeamModel
    """
    zz = np.asarray(z, dtype=np.float64)
    ee = np.asarray(expected, dtype=np.float64)
    if zz.ndim != 2 or zz.shape != ee.shape:
        raise ValueError(f"z {zz.shape} and expected {ee.shape} must have the same shape (S, B)")
    max_range = float(max_range)
    if not (np.isfinite(max_range) and max_range > 0.0):
        raise ValueError(f"max_range must be > 0, got {max_range}")
    if iters < 1:
        raise ValueError(f"iters must be >= 1, got {iters}")
    model = init if init is not None else BeamModel(max_range=max_range)
    valid = ~np.isnan(zz) & (zz >= 0.0)
    n = int(valid.sum())
    if n == 0:
        raise ValueError("fit_beam_model: no valid readings")
    n_max = int((valid & (zz >= max_range)).sum())
    cont = valid & (zz < max_range)
    zc = np.ascontiguousarray(zz[cont])
    ec = np.ascontiguousarray(ee[cont])
    ec = np.where(np.isfinite(ec), np.clip(ec, 0.0, max_range), max_range)
    w_hit, w_short, w_rand = model.z_hit, model.z_short, model.z_rand
    sigma, lam = model.sigma_hit, model.lambda_short
    w_max = n_max / n
    p_hit = np.empty_like(zc)
    p_short = np.empty_like(zc)
    c_sig = np.empty_like(zc)
    ll_prev = -np.inf
    for _ in range(iters):
        _component_arrays(ec, zc, sigma, lam, max_range, p_hit, p_short, c_sig)
        a_hit = w_hit * p_hit
        a_short = w_short * p_short
        a_rand = np.full_like(zc, w_rand / max_range)
        tot = a_hit + a_short + a_rand
        ll = float(np.sum(np.log(tot))) + (n_max * math.log(w_max) if n_max else 0.0)
        e_hit, e_short, e_rand = a_hit / tot, a_short / tot, a_rand / tot
        s_hit, s_short = float(e_hit.sum()), float(e_short.sum())
        w_hit, w_short, w_rand = s_hit / n, s_short / n, float(e_rand.sum()) / n
        if s_hit > 0.0:
            den = max(float(np.sum(e_hit * (1.0 - c_sig))), 1e-12 * s_hit)
            sigma = max(math.sqrt(float(np.sum(e_hit * (zc - ec) ** 2)) / den), 1e-9 * max_range)
        if s_short > 0.0:
            x = lam * ec
            with np.errstate(divide="ignore", invalid="ignore"):
                h = np.where(x > 1e-8, ec / np.expm1(np.maximum(x, 1e-300)), 1.0 / lam - 0.5 * ec)
            lam = max(s_short / float(np.sum(e_short * (zc + h))), 1e-9 / max_range)
        if abs(ll - ll_prev) < tol * max(1.0, abs(ll)):
            break
        ll_prev = ll
    total = w_hit + w_short + w_rand + w_max
    return BeamModel(
        z_hit=w_hit / total,
        z_short=w_short / total,
        z_max=w_max / total,
        z_rand=w_rand / total,
        sigma_hit=sigma,
        lambda_short=lam,
        max_range=max_range,
    )


def fit_from_map(
    grid: Any,
    poses: ArrayLike,
    scans: ArrayLike,
    angles: ArrayLike,
    max_range: float,
    **kwargs: Any,
) -> BeamModel:
    """Cast rays from known laser poses in a map and fit the beam model to the scans.

    Parameters
    ----------
    grid : pfslam.maps.OccupancyGrid
        Anything with ``cast(poses (S, 3), angles (B,), max_range) -> (S, B)``.
    poses : array_like, shape (S, 3)
        Laser poses of the scans.
    scans : array_like, shape (S, B)
        Measured ranges.
    angles : array_like, shape (B,)
        Beam angles in the laser frame.
    max_range : float
    **kwargs
        Passed to :func:`fit_beam_model` (``iters``, ``tol``, ``init``).

    Returns
    -------
    BeamModel
    """
    p = _laser_poses(poses, None)
    s = _as_2d(scans, "scans")
    a = np.asarray(angles, dtype=np.float64)
    if s.shape != (p.shape[0], a.shape[0]) or a.ndim != 1:
        raise ValueError(f"scans {s.shape} must have shape (S, B) for poses {p.shape} and angles {a.shape}")
    expected = grid.cast(p, a, float(max_range))
    return fit_beam_model(s, expected, max_range, **kwargs)
