"""Initial and injected particle sets for Monte Carlo localization.

* :func:`uniform_free_poses` — poses uniform over the free cells of an occupancy grid (optionally
  restricted to a region), headings uniform: the initial belief of global localization and the
  random particles of augmented MCL (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 8.3.5,
  Table 8.3).
* :func:`gaussian_poses` — poses drawn from ``N(pose, cov)`` (heading wrapped): position tracking
  from a known start.

:class:`MapView` is the read-only view of a grid that the localization kernels use (occupied mask,
free cells, Euclidean distance field); it is built once per map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import wrap_angle

Array = NDArray[np.float64]

__all__ = ["MapView", "gaussian_poses", "uniform_free_poses"]


@dataclass(frozen=True, eq=False)
class MapView:
    """Arrays of an occupancy grid as the localization kernels need them.

    Attributes
    ----------
    resolution : float
        Cell size [m].
    origin : ndarray, shape (2,)
        World position of the outer corner of cell ``(0, 0)``.
    occupied : ndarray of uint8, shape (H, W)
        1 where the cell is an obstacle.
    free : ndarray of bool, shape (H, W)
        Known free cells.
    distance : ndarray of float32, shape (H, W)
        Distance [m] from each cell centre to the nearest occupied cell centre (large where the map
        has no obstacle at all).
    free_cells : ndarray of int64, shape (F,)
        Flat indices ``iy * W + ix`` of the free cells.
    """

    resolution: float
    origin: Array
    occupied: NDArray[np.uint8]
    free: NDArray[np.bool_]
    distance: NDArray[np.float32]
    free_cells: NDArray[np.int64]

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # type: ignore[return-value]

    @classmethod
    def from_grid(
        cls, grid, *, occupied_thresh: float | None = None, free_thresh: float | None = None
    ) -> MapView:
        """Build the view of a :class:`pfslam.maps.OccupancyGrid` (or any object with ``resolution``,
        ``origin``, ``occupied_mask()``, ``free_mask()`` and optionally ``distance_field()``).

        ``occupied_thresh`` / ``free_thresh`` are passed to ``occupied_mask`` / ``free_mask`` (and the
        distance field) when given; the grid's defaults otherwise.
        """
        for name in ("resolution", "origin", "occupied_mask", "free_mask"):
            if not hasattr(grid, name):
                raise TypeError(f"MapView.from_grid: the grid has no attribute {name!r}")
        okw = {} if occupied_thresh is None else {"thresh": float(occupied_thresh)}
        fkw = {} if free_thresh is None else {"thresh": float(free_thresh)}
        occ = np.ascontiguousarray(np.asarray(grid.occupied_mask(**okw), dtype=bool))
        free = np.ascontiguousarray(np.asarray(grid.free_mask(**fkw), dtype=bool))
        if occ.ndim != 2 or free.shape != occ.shape:
            raise ValueError(
                f"MapView.from_grid: masks must be (H, W) of one shape, got {occ.shape}, {free.shape}"
            )
        dist = None
        if hasattr(grid, "distance_field"):
            dist = np.asarray(grid.distance_field(**okw), dtype=np.float32)
            if dist.shape != occ.shape:
                dist = None
        res = float(grid.resolution)
        if dist is None:
            dist = distance_field(occ, res)
        return cls.from_arrays(occ, free, res, grid.origin, distance=dist)

    @classmethod
    def from_arrays(
        cls, occupied: ArrayLike, free: ArrayLike, resolution: float, origin: ArrayLike, *, distance=None
    ) -> MapView:
        """Build the view from masks ``(H, W)`` (``[iy, ix]``), resolution and origin ``(2,)``."""
        occ = np.ascontiguousarray(np.asarray(occupied, dtype=bool))
        fr = np.ascontiguousarray(np.asarray(free, dtype=bool) & ~occ)
        if occ.ndim != 2 or fr.shape != occ.shape:
            raise ValueError(f"MapView: masks must be (H, W) of one shape, got {occ.shape}, {fr.shape}")
        if not resolution > 0:
            raise ValueError(f"MapView: resolution must be > 0, got {resolution}")
        org = np.asarray(origin, dtype=np.float64).reshape(-1)[:2]
        if org.shape != (2,):
            raise ValueError(f"MapView: origin must have at least 2 values, got {origin!r}")
        if distance is None:
            distance = distance_field(occ, float(resolution))
        dist = np.ascontiguousarray(np.asarray(distance, dtype=np.float32))
        if dist.shape != occ.shape:
            raise ValueError(f"MapView: distance field {dist.shape} does not match the masks {occ.shape}")
        return cls(
            resolution=float(resolution),
            origin=org.copy(),
            occupied=occ.astype(np.uint8),
            free=fr,
            distance=dist,
            free_cells=np.flatnonzero(fr.reshape(-1)).astype(np.int64),
        )

    def cells_of(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """Cell indices ``(ix, iy)`` of points ``(..., 2)`` and whether they are inside the grid."""
        p = np.asarray(xy, dtype=np.float64)
        ix = np.floor((p[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((p[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        h, w = self.shape
        inside = (ix >= 0) & (iy >= 0) & (ix < w) & (iy < h)
        return ix, iy, inside

    def is_free(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether points ``(..., 2)`` lie in free cells."""
        ix, iy, inside = self.cells_of(xy)
        out = np.zeros(inside.shape, dtype=bool)
        out[inside] = self.free[iy[inside], ix[inside]]
        return out


def distance_field(occupied: ArrayLike, resolution: float) -> NDArray[np.float32]:
    """Euclidean distance [m] from each cell centre to the nearest occupied cell centre ``(H, W)``.

    With no occupied cell at all every entry is ``1e6``.  ``resolution = 1`` gives distances in cells.
    """
    from scipy.ndimage import distance_transform_edt

    occ = np.asarray(occupied, dtype=bool)
    if not occ.any():
        return np.full(occ.shape, 1e6, dtype=np.float32)
    return (distance_transform_edt(~occ) * resolution).astype(np.float32)


def _region_mask(view: MapView, region) -> NDArray[np.bool_]:
    h, w = view.shape
    if region is None:
        return view.free
    reg = np.asarray(region)
    if reg.dtype == bool:
        if reg.shape != (h, w):
            raise ValueError(f"region mask must have the grid's shape {(h, w)}, got {reg.shape}")
        return view.free & reg
    reg = reg.astype(np.float64).reshape(-1)
    if reg.shape != (4,):
        raise ValueError(f"region must be (xmin, ymin, xmax, ymax) or an (H, W) mask, got {region!r}")
    xmin, ymin, xmax, ymax = reg
    if not (xmax > xmin and ymax > ymin):
        raise ValueError(f"region (xmin, ymin, xmax, ymax) is empty: {tuple(reg)}")
    xs = view.origin[0] + (np.arange(w) + 0.5) * view.resolution
    ys = view.origin[1] + (np.arange(h) + 0.5) * view.resolution
    box = ((ys >= ymin) & (ys <= ymax))[:, None] & ((xs >= xmin) & (xs <= xmax))[None, :]
    return view.free & box


def uniform_free_poses(
    view: MapView, n: int, rng: np.random.Generator, *, region=None, cells: NDArray[np.int64] | None = None
) -> Array:
    """``n`` poses ``(n, 3)`` uniform over free space (a uniform cell, a uniform point in it, a uniform
    heading in ``[-pi, pi)``).

    Parameters
    ----------
    view : MapView
    n : int
        Number of poses (``>= 0``).
    rng : numpy.random.Generator
    region : None, (xmin, ymin, xmax, ymax) or bool (H, W) mask, optional
        Restrict to free cells whose centres lie in the box / mask.
    cells : ndarray of int64, optional
        Precomputed flat free-cell indices (overrides ``region``).

    Raises
    ------
    ValueError
        If there is no free cell (in the region).
    """
    if n < 0:
        raise ValueError(f"uniform_free_poses: n must be >= 0, got {n}")
    if cells is None:
        cells = view.free_cells if region is None else np.flatnonzero(_region_mask(view, region).reshape(-1))
    if cells.shape[0] == 0:
        raise ValueError(
            "uniform_free_poses: the map has no free cell" + (" in the region" if region is not None else "")
        )
    w = view.shape[1]
    pick = cells[rng.integers(0, cells.shape[0], size=n)]
    off = rng.random((n, 2))
    out = np.empty((n, 3))
    out[:, 0] = view.origin[0] + ((pick % w) + off[:, 0]) * view.resolution
    out[:, 1] = view.origin[1] + ((pick // w) + off[:, 1]) * view.resolution
    out[:, 2] = rng.uniform(-np.pi, np.pi, size=n)
    return out


def gaussian_poses(pose: ArrayLike, cov: ArrayLike, n: int, rng: np.random.Generator) -> Array:
    """``n`` poses ``(n, 3)`` from ``N(pose, cov)``, heading wrapped.

    Parameters
    ----------
    pose : array_like, shape (3,)
    cov : array_like, shape (3, 3) or (3,)
        Covariance matrix, or its diagonal (variances).
    n : int
    rng : numpy.random.Generator
    """
    mu = np.asarray(pose, dtype=np.float64)
    if mu.shape != (3,) or not np.isfinite(mu).all():
        raise ValueError(f"gaussian_poses: pose must be 3 finite numbers, got {pose!r}")
    c = np.asarray(cov, dtype=np.float64)
    if c.shape == (3,):
        c = np.diag(c)
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise ValueError(f"gaussian_poses: cov must be (3, 3) or its diagonal (3,), got shape {c.shape}")
    c = 0.5 * (c + c.T)
    lam, vec = np.linalg.eigh(c)
    if lam.min() < -1e-12 * max(1.0, abs(lam).max()):
        raise ValueError("gaussian_poses: cov is not positive semi-definite")
    a = vec * np.sqrt(np.clip(lam, 0.0, None))
    out = mu + rng.standard_normal((n, 3)) @ a.T
    out[:, 2] = wrap_angle(out[:, 2])
    return out
