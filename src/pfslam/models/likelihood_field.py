"""Likelihood-field model of range finders.

Implements Thrun, Burgard & Fox, *Probabilistic Robotics* (2005), sec. 6.4, Table 6.3
(``likelihood_field_range_finder_model``).  The end point of every beam, transformed by the
particle's laser pose, is scored by its distance ``d`` to the nearest occupied cell::

    log p(z_k) = log(z_hit N(d; 0, sigma_hit^2) + z_rand / max_range)

The per-cell values are precomputed once per map (:meth:`LikelihoodFieldModel.precompute`) into a
:class:`LikelihoodField` table, so the inner loop over particles x beams is a lookup
(a numba kernel: this is the hot loop of Monte Carlo localization).

Conventions
-----------
* The table is indexed like the occupancy grid, ``[iy, ix]``; the cell of a point is
  ``ix = floor((x - x0) / res)``, ``iy = floor((y - y0) / res)`` (``docs/design.md``).
* End points **outside the grid** get the ``z_rand`` floor, ``log(z_rand / max_range)``: the
  distance to the nearest obstacle is taken as infinite there.
* **Max-range readings** (``z >= max_range``, ``+inf``) are governed by ``max_policy``:
  ``"skip"`` (the book's policy) ignores them; ``"uniform"`` scores each with the constant
  ``log(z_rand / max_range)``.  Both leave the *normalized* particle weights unchanged; they
  differ in the absolute log-likelihood of a scan, which matters where likelihoods of different
  scans are compared (e.g. the short/long-term averages of augmented MCL).
* NaN and negative readings are skipped.
* Unknown cells are free for the distance field (it only knows occupied cells).
* The model is not a normalized density over readings (the book's heuristic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import compose

Array = NDArray[np.float64]

__all__ = ["LikelihoodField", "LikelihoodFieldModel", "subsample_beams"]

_POLICIES = ("skip", "uniform")


@dataclass(frozen=True)
class LikelihoodField:
    """Precomputed per-cell beam log-likelihoods of one map.

    Attributes
    ----------
    log_p : ndarray, shape (H, W), float32
        ``log(z_hit N(d; 0, sigma_hit^2) + z_rand / max_range)`` at every cell, ``[iy, ix]``.
    origin : ndarray, shape (2,)
        World position of the outer corner of cell ``(0, 0)``.
    resolution : float
        Cell size (m).
    floor : float
        Log-likelihood of an end point outside the grid (and of a max-range reading under the
        ``"uniform"`` policy): ``log(z_rand / max_range)``.
    """

    log_p: NDArray[np.float32]
    origin: Array
    resolution: float
    floor: float


@njit(cache=True)
def _lf_kernel(table, x0, y0, inv_res, floor, poses, bx, by, use, out):  # pragma: no cover - compiled
    h, w = table.shape
    n = poses.shape[0]
    nb = bx.shape[0]
    for i in range(n):
        c = math.cos(poses[i, 2])
        s = math.sin(poses[i, 2])
        px = poses[i, 0]
        py = poses[i, 1]
        acc = 0.0
        for k in range(nb):
            u = use[k]
            if u == 0:
                continue
            if u == 2:
                acc += floor
                continue
            fx = (px + c * bx[k] - s * by[k] - x0) * inv_res
            fy = (py + s * bx[k] + c * by[k] - y0) * inv_res
            if fx >= 0.0 and fy >= 0.0 and fx < w and fy < h:
                acc += table[int(fy), int(fx)]
            else:
                acc += floor
        out[i] = acc


@dataclass(frozen=True, kw_only=True)
class LikelihoodFieldModel:
    """Likelihood-field range-finder model, Thrun et al. sec. 6.4, Table 6.3.

    Parameters
    ----------
    z_hit, z_rand : float
        Weights of the Gaussian hit term and of the uniform random term, ``>= 0``, not both 0.
    sigma_hit : float
        Standard deviation (m) of the distance of an end point to the nearest obstacle, ``> 0``.
    max_range : float
        Sensor maximum range (m), ``> 0``.
    max_policy : {"skip", "uniform"}
        Treatment of max-range readings (see the module notes); ``"skip"`` is the book's.
    """

    z_hit: float = 0.9
    z_rand: float = 0.1
    sigma_hit: float = 0.2
    max_range: float
    max_policy: str = "skip"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.z_hit) and np.isfinite(self.z_rand)) or self.z_hit < 0 or self.z_rand < 0:
            raise ValueError(
                f"LikelihoodFieldModel: z_hit, z_rand must be >= 0, got {self.z_hit}, {self.z_rand}"
            )
        if self.z_hit + self.z_rand <= 0.0:
            raise ValueError("LikelihoodFieldModel: z_hit and z_rand cannot both be 0")
        for name in ("sigma_hit", "max_range"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"LikelihoodFieldModel: {name} must be finite and > 0, got {v}")
        if self.max_policy not in _POLICIES:
            raise ValueError(
                f"LikelihoodFieldModel: max_policy must be one of {_POLICIES}, got {self.max_policy!r}"
            )

    @property
    def floor(self) -> float:
        """``log(z_rand / max_range)`` (``-inf`` when ``z_rand == 0``)."""
        return math.log(self.z_rand / self.max_range) if self.z_rand > 0.0 else -math.inf

    def log_p_of_distance(self, d: ArrayLike) -> Array:
        """Per-beam log-likelihood of an end point at distance ``d`` (any shape) from an obstacle."""
        d = np.asarray(d, dtype=np.float64)
        s = self.sigma_hit
        hit = np.exp(-0.5 * (d / s) ** 2) / (s * math.sqrt(2.0 * math.pi))
        with np.errstate(divide="ignore"):
            return np.log(self.z_hit * hit + self.z_rand / self.max_range)

    def precompute(
        self,
        grid_or_distance: Any,
        *,
        origin: ArrayLike | None = None,
        resolution: float | None = None,
    ) -> LikelihoodField:
        """Build the lookup table of a map.

        Parameters
        ----------
        grid_or_distance : pfslam.maps.OccupancyGrid or array_like (H, W)
            A grid (its ``distance_field()``, ``origin`` and ``resolution`` are used) or a
            distance field in metres, indexed ``[iy, ix]``; ``inf`` means no obstacle.
        origin : array_like, shape (2,), optional
            Required with a distance array.
        resolution : float, optional
            Required with a distance array.

        Returns
        -------
        LikelihoodField
        """
        if hasattr(grid_or_distance, "distance_field"):
            dist = np.asarray(grid_or_distance.distance_field(), dtype=np.float64)
            origin = grid_or_distance.origin
            resolution = grid_or_distance.resolution
        else:
            dist = np.asarray(grid_or_distance, dtype=np.float64)
            if origin is None or resolution is None:
                raise ValueError("precompute: a distance array needs origin= and resolution=")
        if dist.ndim != 2:
            raise ValueError(f"precompute: distance field must have shape (H, W), got {dist.shape}")
        org = np.asarray(origin, dtype=np.float64).reshape(-1)
        if org.shape != (2,):
            raise ValueError(f"precompute: origin must have shape (2,), got {np.shape(origin)}")
        res = float(resolution)
        if not (np.isfinite(res) and res > 0.0):
            raise ValueError(f"precompute: resolution must be > 0, got {resolution}")
        table = np.ascontiguousarray(self.log_p_of_distance(dist), dtype=np.float32)
        return LikelihoodField(log_p=table, origin=org, resolution=res, floor=self.floor)

    def log_likelihood(
        self,
        grid_or_field: Any,
        poses: ArrayLike,
        z: ArrayLike,
        angles: ArrayLike,
        *,
        laser_offset: ArrayLike | None = None,
    ) -> Array:
        """Log-likelihood of one scan for every particle.

        Parameters
        ----------
        grid_or_field : LikelihoodField or pfslam.maps.OccupancyGrid
            A table from :meth:`precompute` (pass this in loops) or a grid (the table is then
            rebuilt on every call).
        poses : array_like, shape (N, 3)
            Laser poses (robot poses if ``laser_offset`` is given).
        z, angles : array_like, shape (B,)
            Measured ranges and beam angles in the laser frame.
        laser_offset : array_like, shape (3,), optional
            Laser pose in the robot frame.

        Returns
        -------
        ndarray, shape (N,)
            Sum over the used beams of the per-beam log-likelihoods.
        """
        field = grid_or_field
        if not isinstance(field, LikelihoodField):
            field = self.precompute(grid_or_field)
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"poses: expected shape (N, 3), got {p.shape}")
        if laser_offset is not None:
            off = np.asarray(laser_offset, dtype=np.float64)
            if off.shape != (3,):
                raise ValueError(f"laser_offset: expected shape (3,), got {off.shape}")
            p = compose(p, off)
        zz = np.asarray(z, dtype=np.float64)
        a = np.asarray(angles, dtype=np.float64)
        if a.ndim != 1 or zz.shape != a.shape:
            raise ValueError(f"z {zz.shape} and angles {a.shape} must both have shape (B,)")
        is_max = zz >= self.max_range
        ok = zz >= 0.0  # False for NaN
        use = np.where(ok & ~is_max, 1, 0).astype(np.int8)
        if self.max_policy == "uniform":
            use[is_max] = 2
        zf = np.where(use == 1, zz, 0.0)
        bx = np.ascontiguousarray(zf * np.cos(a))
        by = np.ascontiguousarray(zf * np.sin(a))
        out = np.empty(p.shape[0])
        _lf_kernel(
            field.log_p,
            float(field.origin[0]),
            float(field.origin[1]),
            1.0 / field.resolution,
            float(field.floor),
            np.ascontiguousarray(p),
            bx,
            by,
            use,
            out,
        )
        return out


def subsample_beams(ranges: ArrayLike, angles: ArrayLike, n: int) -> tuple[Array, Array]:
    """Keep ``n`` evenly spaced beams of a scan (the first and the last included).

    Parameters
    ----------
    ranges : array_like, shape (..., B)
    angles : array_like, shape (B,)
    n : int
        Number of beams to keep, ``1 <= n``; all beams are kept when ``n >= B``.

    Returns
    -------
    ranges : ndarray, shape (..., n)
    angles : ndarray, shape (n,)
    """
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if a.ndim != 1 or r.ndim == 0 or r.shape[-1] != a.shape[0]:
        raise ValueError(f"ranges {r.shape} must end with the {a.shape} beams of angles (B,)")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    b = a.shape[0]
    if n >= b:
        return r.copy(), a.copy()
    idx = np.unique(np.round(np.linspace(0, b - 1, n)).astype(np.int64))
    return r[..., idx], a[idx]
