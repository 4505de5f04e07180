"""Occupancy grid maps in log-odds form.

Implements occupancy grid mapping with known poses (Thrun, Burgard & Fox, *Probabilistic
Robotics*, ch. 9): every cell holds the log odds ``l = log(p / (1 - p))`` of being occupied, updated
by the binary Bayes filter of Table 9.1, ``l <- l + inverse_sensor_model - l0`` with prior
``l0 = 0`` (p = 0.5), and the inverse range sensor model of Table 9.2 in its usual discrete form:
the cell in which a beam ends is occupied (``l_occ``), the cells the beam passes through before it
are free (``l_free``), and all other cells are left alone.  A max-range reading (no return) clears
the cells it passes through and marks no obstacle.

Details of the model, fixed here:

* The cells a beam passes through are found by exact grid traversal (Amanatides & Woo 1987), the
  same walk as in :mod:`pfslam.maps.raycast`.
* As in Table 9.1, each cell is updated at most once per scan.  A cell in which some beam of the
  scan ends is updated as occupied even if other beams of that scan pass through it (so that a wall
  seen at a grazing angle is not erased by its neighbouring beams).
* Readings that are NaN, infinite, negative or ``>= max_range`` are max-range readings; they clear
  free space up to ``min(max_range, max_insert_range)``.
* Log odds are clamped to ``[l_min, l_max]`` after each update, so that the map can still change
  when the world does.

Layout (``docs/design.md``): ``log_odds`` float32 ``(H, W)`` indexed ``[iy, ix]``; ``origin`` is the
world position of the outer corner of cell ``(0, 0)``; the cell of a point is
``floor((xy - origin) / resolution)``; a cell is *unknown* while its log odds are exactly 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, special

from .raycast import RECT_ASPECT, _build_rect_index, _free_u8, _slab_entry, cast_rays

__all__ = ["GROW_CHUNK", "MAP_L_FREE", "MAP_L_OCC", "MAX_CELLS", "OccupancyGrid"]

#: Log odds given to occupied / free cells of a map that is known rather than estimated
#: (:meth:`OccupancyGrid.from_occupancy`, :func:`pfslam.maps.load_map`).  Equal to the default clamp
#: limits of :meth:`OccupancyGrid.insert_scan`, i.e. "as certain as an estimated map gets".
MAP_L_OCC = 5.0
MAP_L_FREE = -5.0

#: Growing maps add whole chunks of this many cells on the side(s) where a scan reaches out.
GROW_CHUNK = 64

#: A grid never grows beyond this many cells (2**28: 1 GiB of log odds); such a scan is an error.
MAX_CELLS = 2**28

_INF = math.inf


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _check_prob(thresh: float, name: str) -> float:
    t = float(thresh)
    if not 0.0 < t < 1.0:
        raise ValueError(f"{name}: expected a probability strictly between 0 and 1, got {thresh!r}")
    return t


def _check_positive(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}: expected a finite positive number, got {value!r}")
    return v


def _check_finite(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return v


def _check_origin(origin: ArrayLike) -> NDArray[np.float64]:
    org = np.array(origin, dtype=np.float64)
    if org.shape != (2,) or not np.all(np.isfinite(org)):
        raise ValueError(f"origin: expected 2 finite numbers (x0, y0), got {origin!r}")
    return org


def _insert_params(max_range, max_insert_range, l_occ, l_free, l_min, l_max) -> tuple[float, ...]:
    """Checked ``(max_range, clear_len, l_occ, l_free, l_min, l_max)`` of a scan insertion."""
    rmax = _check_positive(max_range, "max_range")
    if max_insert_range is None:
        clear = rmax
    else:
        cap = float(max_insert_range)
        if not cap >= 0.0:
            raise ValueError(f"max_insert_range: expected a non-negative number, got {max_insert_range!r}")
        clear = min(rmax, cap)
    lmin = _check_finite(l_min, "l_min")
    lmax = _check_finite(l_max, "l_max")
    if not lmin < lmax:
        raise ValueError(f"l_min ({l_min!r}) must be smaller than l_max ({l_max!r})")
    return rmax, clear, _check_finite(l_occ, "l_occ"), _check_finite(l_free, "l_free"), lmin, lmax


# ---------------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _inv(d):  # pragma: no cover - compiled
    return 1.0 / d if d != 0.0 else _INF


@njit(inline="always")
def _walk_start(W, H, gx, gy, dx, dy, L):  # pragma: no cover - compiled
    """Start of the walk along ``g + t d, 0 <= t < L`` (clipped to the grid).

    Returns ``(ok, ix, iy, tmx, tmy, tdx, tdy, sx, sy)``: ``ok`` is False when the segment is empty
    or misses the grid; ``(ix, iy)`` is the first cell, ``tmx``/``tmy`` the ray parameters of its
    exit faces (Amanatides-Woo's tMaxX/tMaxY), ``tdx``/``tdy`` their increments per cell and
    ``sx``/``sy`` the step directions.
    """
    idx = _inv(dx)
    idy = _inv(dy)
    px = dx >= 0.0
    py = dy >= 0.0
    ok = L > 0.0
    ix = 0
    iy = 0
    if ok:
        if 0.0 <= gx < W and 0.0 <= gy < H:
            ix = int(gx)
            iy = int(gy)
        else:
            ok, _, _, ix, iy = _slab_entry(W, H, gx, gy, dx, dy, idx, idy, L)
    tmx = ((ix + 1 if px else ix) - gx) * idx
    tmy = ((iy + 1 if py else iy) - gy) * idy
    return ok, ix, iy, tmx, tmy, abs(idx), abs(idy), (1 if px else -1), (1 if py else -1)


@njit(cache=True, error_model="numpy")
def _insert_kernel(lo2, stamp, sid0, ox, oy, res, poses, ranges, ca, sa, max_range, clear_len,
                   l_occ, l_free, l_min, l_max, check_extent, extent):  # pragma: no cover - compiled
    """Insert scans ``s = 0..S-1`` into ``lo2`` (H, W) float32, C-contiguous.

    ``stamp`` (uint8, at least ``H * W`` entries, all ``<= sid0``) marks the cells already updated
    by the scan in progress: scan ``s`` uses the id ``sid0 + s + 1``, wrapping round to 1 (with the
    whole buffer zeroed) after 255.  With ``check_extent``, first computes the cell bounding box
    ``extent = (ix0, iy0, ix1, iy1)`` of all laser positions and beam end points and returns -1
    without touching the grid if it is not inside the grid.  Returns the last id used.

    The walk along a beam is Amanatides-Woo's, written without data-dependent branches (the
    choice of axis is a select), so that the processor runs ahead along the beam and overlaps its
    cache misses; each cell is visited exactly as by the step-by-step loop of the reference.
    """
    H, W = lo2.shape
    S = poses.shape[0]
    B = ca.shape[0]
    inv = 1.0 / res
    lo = lo2.reshape(-1)
    if check_extent:
        x0 = 1 << 62
        y0 = 1 << 62
        x1 = -(1 << 62)
        y1 = -(1 << 62)
        for s in range(S):
            gx = (poses[s, 0] - ox) * inv
            gy = (poses[s, 1] - oy) * inv
            ct = math.cos(poses[s, 2])
            st = math.sin(poses[s, 2])
            cx = int(math.floor(gx))
            cy = int(math.floor(gy))
            x0 = min(x0, cx)
            x1 = max(x1, cx)
            y0 = min(y0, cy)
            y1 = max(y1, cy)
            for b in range(B):
                r = ranges[s, b]
                if 0.0 <= r < max_range:
                    L = r * inv
                elif clear_len > 0.0:
                    L = clear_len * inv
                else:
                    continue
                dx = ct * ca[b] - st * sa[b]
                dy = st * ca[b] + ct * sa[b]
                cx = int(math.floor(gx + L * dx))
                cy = int(math.floor(gy + L * dy))
                x0 = min(x0, cx)
                x1 = max(x1, cx)
                y0 = min(y0, cy)
                y1 = max(y1, cy)
        extent[0] = x0
        extent[1] = y0
        extent[2] = x1
        extent[3] = y1
        if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
            return -1
    uw = np.uint64(W)
    uh = np.uint64(H)
    sid = sid0
    for s in range(S):
        sid += 1
        if sid > 255:
            stamp[:] = 0
            sid = 1
        gx = (poses[s, 0] - ox) * inv
        gy = (poses[s, 1] - oy) * inv
        ct = math.cos(poses[s, 2])
        st = math.sin(poses[s, 2])
        # end points first: occupied wins over free within one scan
        for b in range(B):
            r = ranges[s, b]
            if 0.0 <= r < max_range:
                L = r * inv
                dx = ct * ca[b] - st * sa[b]
                dy = st * ca[b] + ct * sa[b]
                ex = gx + L * dx
                ey = gy + L * dy
                if 0.0 <= ex < W and 0.0 <= ey < H:
                    c = int(ey) * W + int(ex)
                    if stamp[c] != sid:
                        stamp[c] = sid
                        v = lo[c] + l_occ
                        lo[c] = l_min if v < l_min else (l_max if v > l_max else v)
        # then the cells before the end points (max-range readings: up to clear_len, all of them)
        for b in range(B):
            r = ranges[s, b]
            if 0.0 <= r < max_range:
                L = r * inv  # r == 0: nothing to clear (L > 0 fails below)
                excl = True
            elif clear_len > 0.0:
                L = clear_len * inv
                excl = False
            else:
                continue
            dx = ct * ca[b] - st * sa[b]
            dy = st * ca[b] + ct * sa[b]
            alive, ix, iy, tmx, tmy, tdx, tdy, sx, sy = _walk_start(W, H, gx, gy, dx, dy, L)
            c = iy * W + ix
            sw = sy * W
            # (written out: an inlined helper taking the arrays costs reference counting per cell)
            while alive:
                last = (tmx if tmx < tmy else tmy) >= L
                upd = not (last and excl)
                old_id = stamp[c]
                fresh = upd and old_id != sid
                stamp[c] = sid if upd else old_id
                w = lo[c]
                v = w + l_free
                v = l_min if v < l_min else v
                v = l_max if v > l_max else v
                lo[c] = v if fresh else w
                xs = tmx < tmy
                ix = ix + sx if xs else ix
                iy = iy if xs else iy + sy
                tmx = tmx + tdx if xs else tmx
                tmy = tmy if xs else tmy + tdy
                c += sx if xs else sw
                alive = (not last) & (np.uint64(ix) < uw) & (np.uint64(iy) < uh)
    return sid


# ---------------------------------------------------------------------------------------------
# The grid
# ---------------------------------------------------------------------------------------------


class OccupancyGrid:
    """A 2-D occupancy grid in log-odds form.

    Parameters
    ----------
    log_odds : array_like, shape (H, W)
        Log odds of occupancy, indexed ``[iy, ix]`` (row = y).  Stored as C-contiguous float32
        (no copy when it already is one; use :meth:`copy` for an independent grid).
    resolution : float
        Cell side in metres.
    origin : array_like, shape (2,)
        World position ``(x0, y0)`` of the outer corner of cell ``(0, 0)``.

    Attributes
    ----------
    log_odds : ndarray of float32, shape (H, W)
        Replaced by a larger array when the grid grows.  After changing it in place, call
        :meth:`invalidate` so that cached masks, distance fields and ray-casting indices are rebuilt.
    resolution : float
    origin : ndarray of float64, shape (2,)
    """

    def __init__(self, log_odds: ArrayLike, resolution: float, origin: ArrayLike) -> None:
        lo = np.ascontiguousarray(log_odds, dtype=np.float32)
        if lo.ndim != 2 or lo.shape[0] < 1 or lo.shape[1] < 1:
            raise ValueError(f"log_odds: expected a non-empty 2-D array (H, W), got shape {lo.shape}")
        self.log_odds = lo
        self.resolution = _check_positive(resolution, "resolution")
        self.origin = _check_origin(origin)
        self._cache: dict = {}
        self._stamp: NDArray[np.uint8] | None = None
        self._sid = 0
        self._trig: tuple = (None, None, None)  # beam angles (bytes), their cos and sin
        self._params: tuple = (None, None)  # insertion parameters as given, and checked

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def empty(
        cls, width_m: float, height_m: float, resolution: float, origin: ArrayLike | None = None
    ) -> OccupancyGrid:
        """An all-unknown grid covering at least ``width_m x height_m`` metres.

        Parameters
        ----------
        width_m, height_m : float
            Extent in x and y, rounded up to whole cells.
        resolution : float
            Cell side in metres.
        origin : array_like, shape (2,), optional
            World position of the outer corner of cell ``(0, 0)``; by default the grid is centred
            on the world origin.
        """
        res = _check_positive(resolution, "resolution")
        w = _check_positive(width_m, "width_m")
        h = _check_positive(height_m, "height_m")
        W = max(1, math.ceil(w / res - 1e-9))
        H = max(1, math.ceil(h / res - 1e-9))
        org = (-0.5 * W * res, -0.5 * H * res) if origin is None else origin
        return cls(np.zeros((H, W), np.float32), res, org)

    @classmethod
    def from_occupancy(
        cls,
        occupied: ArrayLike,
        resolution: float,
        origin: ArrayLike,
        free: ArrayLike | None = None,
        l_occ: float = MAP_L_OCC,
        l_free: float = MAP_L_FREE,
    ) -> OccupancyGrid:
        """A grid from known occupancy.

        Parameters
        ----------
        occupied : array_like of bool, shape (H, W)
        resolution : float
        origin : array_like, shape (2,)
        free : array_like of bool, shape (H, W), optional
            Known free cells; cells neither occupied nor free are unknown (log odds 0).  By default
            every cell that is not occupied is free.  Occupied wins where both are set.
        l_occ, l_free : float
            Log odds given to occupied and free cells.
        """
        occ = np.asarray(occupied)
        if occ.ndim != 2:
            raise ValueError(f"occupied: expected a 2-D array (H, W), got shape {occ.shape}")
        occ = occ.astype(bool)
        lo = np.zeros(occ.shape, np.float32)
        if free is None:
            lo[:] = _check_finite(l_free, "l_free")
        else:
            fr = np.asarray(free)
            if fr.shape != occ.shape:
                raise ValueError(f"free: expected shape {occ.shape} like occupied, got {fr.shape}")
            lo[fr.astype(bool)] = _check_finite(l_free, "l_free")
        lo[occ] = _check_finite(l_occ, "l_occ")
        return cls(lo, resolution, origin)

    def copy(self) -> OccupancyGrid:
        """An independent copy (same cells, resolution and origin)."""
        return OccupancyGrid(self.log_odds.copy(), self.resolution, self.origin.copy())

    def crop_to_known(self, margin_cells: int = 0) -> OccupancyGrid:
        """A new grid cropped to the bounding box of the known cells (log odds != 0).

        Parameters
        ----------
        margin_cells : int
            Unknown margin kept around the known cells (limited by the grid's own extent).

        Returns
        -------
        OccupancyGrid
            Cells keep their world positions (the origin moves by whole cells).  A grid without
            known cells is returned as a copy.
        """
        m = int(margin_cells)
        if m < 0:
            raise ValueError(f"margin_cells: expected a non-negative integer, got {margin_cells!r}")
        known = self.log_odds != 0
        rows = np.flatnonzero(known.any(axis=1))
        if rows.size == 0:
            return self.copy()
        cols = np.flatnonzero(known.any(axis=0))
        H, W = self.shape
        r0, r1 = max(0, rows[0] - m), min(H, rows[-1] + 1 + m)
        c0, c1 = max(0, cols[0] - m), min(W, cols[-1] + 1 + m)
        org = self.origin + np.array([c0, r0], dtype=np.float64) * self.resolution
        return OccupancyGrid(self.log_odds[r0:r1, c0:c1].copy(), self.resolution, org)

    # -- geometry ---------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: rows (y) and columns (x)."""
        return (int(self.log_odds.shape[0]), int(self.log_odds.shape[1]))

    @property
    def width_m(self) -> float:
        """Extent in x, metres."""
        return self.log_odds.shape[1] * self.resolution

    @property
    def height_m(self) -> float:
        """Extent in y, metres."""
        return self.log_odds.shape[0] * self.resolution

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the area covered, metres."""
        x0, y0 = float(self.origin[0]), float(self.origin[1])
        return (x0, y0, x0 + self.width_m, y0 + self.height_m)

    def world_to_cell(self, xy: ArrayLike) -> NDArray[np.int64]:
        """Cell indices ``(ix, iy)`` of world points; ``(..., 2) -> (..., 2)`` int64.

        Points outside the grid give indices outside ``[0, W) x [0, H)``; see :meth:`contains`.
        """
        p = np.asarray(xy, dtype=np.float64)
        if p.ndim < 1 or p.shape[-1] != 2:
            raise ValueError(f"xy: expected shape (..., 2), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("xy: contains NaN or infinite values")
        return np.floor((p - self.origin) / self.resolution).astype(np.int64)

    def cell_to_world(self, ixy: ArrayLike) -> NDArray[np.float64]:
        """World positions of cell centres; ``(..., 2)`` indices ``(ix, iy)`` -> ``(..., 2)`` metres."""
        c = np.asarray(ixy)
        if c.ndim < 1 or c.shape[-1] != 2:
            raise ValueError(f"ixy: expected shape (..., 2), got {c.shape}")
        return self.origin + (c.astype(np.float64) + 0.5) * self.resolution

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether world points lie in the grid; ``(..., 2) -> (...)`` bool (NaN -> False)."""
        p = np.asarray(xy, dtype=np.float64)
        if p.ndim < 1 or p.shape[-1] != 2:
            raise ValueError(f"xy: expected shape (..., 2), got {p.shape}")
        f = (p - self.origin) / self.resolution
        H, W = self.shape
        return (f[..., 0] >= 0) & (f[..., 0] < W) & (f[..., 1] >= 0) & (f[..., 1] < H)

    # -- reading the map --------------------------------------------------------------------

    def probability(self) -> NDArray[np.float64]:
        """Occupancy probability ``p = 1 - 1 / (1 + exp(l))``, shape (H, W) float64."""
        return special.expit(self.log_odds.astype(np.float64))

    def occupied_mask(self, thresh: float = 0.65) -> NDArray[np.bool_]:
        """Cells with ``p > thresh`` (evaluated as ``l > logit(thresh)``), shape (H, W) bool."""
        return self.log_odds > _logit(_check_prob(thresh, "thresh"))

    def free_mask(self, thresh: float = 0.196) -> NDArray[np.bool_]:
        """Cells with ``p < thresh`` (evaluated as ``l < logit(thresh)``), shape (H, W) bool."""
        return self.log_odds < _logit(_check_prob(thresh, "thresh"))

    def unknown_mask(self) -> NDArray[np.bool_]:
        """Cells never updated (log odds exactly 0), shape (H, W) bool.

        Cells with small non-zero log odds are neither unknown nor, with the default thresholds,
        occupied or free.
        """
        return self.log_odds == 0

    def invalidate(self) -> None:
        """Drop cached masks, distance fields and ray-casting indices (after editing ``log_odds``)."""
        self._cache.clear()

    def _occ_u8(self, thresh: float) -> NDArray[np.uint8]:
        key = ("occ", float(thresh))
        m = self._cache.get(key)
        if m is None:
            m = self.occupied_mask(thresh).view(np.uint8)
            m.flags.writeable = False
            self._cache[key] = m
        return m

    def distance_field(self, max_dist: float | None = None, *, thresh: float = 0.65) -> NDArray[np.float64]:
        """Distance in metres from each cell centre to the centre of the nearest occupied cell.

        The likelihood-field model's lookup table (Probabilistic Robotics, sec. 6.4), computed with
        an exact Euclidean distance transform.  Occupied means ``p > thresh``; unknown cells count as
        free here (they are not obstacles), so the field says nothing about unexplored space.

        Parameters
        ----------
        max_dist : float, optional
            Distances are clipped to this value.  Without it, a grid without occupied cells gives
            ``inf`` everywhere.
        thresh : float
            Occupancy threshold.

        Returns
        -------
        ndarray of float64, shape (H, W)
            Read-only; cached until the grid changes.  0 in occupied cells.
        """
        if max_dist is not None:
            max_dist = _check_positive(max_dist, "max_dist")
        key = ("dist", float(thresh), max_dist)
        d = self._cache.get(key)
        if d is not None:
            return d
        base_key = ("dist", float(thresh), None)
        base = self._cache.get(base_key)
        if base is None:
            occ = self._occ_u8(thresh)
            if occ.any():
                base = ndimage.distance_transform_edt(occ == 0, sampling=self.resolution)
            else:
                base = np.full(self.shape, np.inf)
            base.flags.writeable = False
            self._cache[base_key] = base
        if max_dist is None:
            return base
        d = np.minimum(base, max_dist)
        d.flags.writeable = False
        self._cache[key] = d
        return d

    def cast(
        self, poses: ArrayLike, angles: ArrayLike, max_range: float, thresh: float = 0.65
    ) -> NDArray[np.float64]:
        """Expected ranges in this map: :func:`pfslam.maps.cast_rays` on ``occupied_mask(thresh)``.

        The occupancy mask and the free-rectangle index of the ray caster
        (:func:`pfslam.maps.raycast.free_rectangle_index`) are built on the first call (about 20 ms for an
        800 x 600 grid) and cached until the grid changes.

        Parameters
        ----------
        poses : array_like, shape (N, 3)
            Sensor poses in the world frame.
        angles : array_like, shape (B,)
            Beam angles relative to the pose heading.
        max_range : float
        thresh : float
            Occupancy threshold.

        Returns
        -------
        ndarray of float64, shape (N, B)
        """
        occ = self._occ_u8(thresh)
        key = ("index", float(thresh))
        index = self._cache.get(key)
        if index is None:
            index = _build_rect_index(_free_u8(occ), RECT_ASPECT)
            index.flags.writeable = False
            self._cache[key] = index
        return cast_rays(occ, self.origin, self.resolution, poses, angles, max_range, index=index)

    # -- updating the map -------------------------------------------------------------------

    def insert_scan(
        self,
        laser_pose: ArrayLike,
        ranges: ArrayLike,
        angles: ArrayLike,
        max_range: float,
        *,
        l_occ: float = 0.85,
        l_free: float = -0.4,
        l_min: float = -5.0,
        l_max: float = 5.0,
        max_insert_range: float | None = None,
        grow: bool = True,
    ) -> None:
        """Update the map with one scan taken from a known pose (Table 9.1 / 9.2).

        Parameters
        ----------
        laser_pose : array_like, shape (3,)
            Pose of the laser in the map (world) frame.
        ranges : array_like, shape (B,)
            Measured ranges in metres.  NaN, inf, negative and ``>= max_range`` readings are
            max-range readings.
        angles : array_like, shape (B,)
            Beam angles in the laser frame.
        max_range : float
            Sensor maximum range.
        l_occ, l_free : float
            Log-odds increments for the end-point cell and for the cells before it.
        l_min, l_max : float
            Clamp limits of the log odds.
        max_insert_range : float, optional
            Max-range readings clear free space only up to ``min(max_range, max_insert_range)``
            (0 disables clearing by them).  Readings with a return are inserted in full.
        grow : bool
            Grow the grid (by whole chunks of :data:`GROW_CHUNK` cells, moving ``origin``) when the
            scan reaches outside it; otherwise cells outside are ignored.
        """
        pose = np.asarray(laser_pose, dtype=np.float64)
        if pose.shape != (3,):
            raise ValueError(f"laser_pose: expected shape (3,), got {pose.shape}")
        r = np.asarray(ranges, dtype=np.float64)
        if r.ndim != 1:
            raise ValueError(f"ranges: expected shape (B,), got {r.shape}")
        self._insert(pose[None, :], r[None, :], angles, max_range, l_occ, l_free, l_min, l_max,
                     max_insert_range, grow)

    def insert_scans(
        self,
        poses: ArrayLike,
        ranges: ArrayLike,
        angles: ArrayLike,
        max_range: float,
        *,
        l_occ: float = 0.85,
        l_free: float = -0.4,
        l_min: float = -5.0,
        l_max: float = 5.0,
        max_insert_range: float | None = None,
        grow: bool = True,
    ) -> None:
        """Insert ``S`` scans in order, as :meth:`insert_scan` would one by one.

        Parameters
        ----------
        poses : array_like, shape (S, 3)
            Laser poses in the world frame.
        ranges : array_like, shape (S, B)
        angles : array_like, shape (B,)
            Beam angles, shared by all scans.
        max_range, l_occ, l_free, l_min, l_max, max_insert_range, grow
            As in :meth:`insert_scan`; the grid grows at most once, before the first scan.
        """
        P = np.asarray(poses, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"poses: expected shape (S, 3), got {P.shape}")
        r = np.asarray(ranges, dtype=np.float64)
        if r.ndim != 2 or r.shape[0] != P.shape[0]:
            raise ValueError(f"ranges: expected shape (S, B) with S = {P.shape[0]}, got {r.shape}")
        self._insert(P, r, angles, max_range, l_occ, l_free, l_min, l_max, max_insert_range, grow)

    def _insert(self, P, r, angles, max_range, l_occ, l_free, l_min, l_max, max_insert_range, grow) -> None:
        A = np.asarray(angles, dtype=np.float64)
        if A.ndim != 1 or A.shape[0] != r.shape[1]:
            raise ValueError(f"angles: expected shape ({r.shape[1]},) like the ranges, got {A.shape}")
        ca, sa = self._beam_directions(A)
        if not np.isfinite(P).all():
            raise ValueError("poses/angles: contain NaN or infinite values")
        key = (float(max_range), None if max_insert_range is None else float(max_insert_range), float(l_occ),
               float(l_free), float(l_min), float(l_max))
        if key != self._params[0]:  # (NaN never compares equal: such a key is checked, and refused)
            self._params = (key, _insert_params(*key))
        rmax, clear, locc, lfree, lmin, lmax = self._params[1]
        lo = self.log_odds
        if lo.dtype != np.float32 or not lo.flags.c_contiguous:  # replaced by the user
            lo = self.log_odds = np.ascontiguousarray(lo, dtype=np.float32)
        stamp = self._stamp_buffer(lo.size)
        if not P.flags.c_contiguous:
            P = np.ascontiguousarray(P)
        if not r.flags.c_contiguous:
            r = np.ascontiguousarray(r)
        extent = np.empty(4, np.int64)
        res = self.resolution
        self._cache.clear()
        sid = _insert_kernel(lo, stamp, self._sid, float(self.origin[0]), float(self.origin[1]), res, P, r,
                             ca, sa, rmax, clear, locc, lfree, lmin, lmax, bool(grow), extent)
        if sid < 0:
            self._grow(*(int(e) for e in extent))
            stamp = self._stamp_buffer(self.log_odds.size)
            ox, oy = float(self.origin[0]), float(self.origin[1])
            sid = _insert_kernel(self.log_odds, stamp, self._sid, ox, oy, res, P, r, ca, sa, rmax, clear,
                                 locc, lfree, lmin, lmax, False, extent)
        self._sid = sid

    def _beam_directions(self, A: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``cos``/``sin`` of the beam angles, kept for the next scan with the same angles."""
        key = A.tobytes()
        if key != self._trig[0]:
            if not np.isfinite(A).all():
                raise ValueError("poses/angles: contain NaN or infinite values")
            self._trig = (key, np.cos(A), np.sin(A))
        return self._trig[1], self._trig[2]

    def _stamp_buffer(self, n: int) -> NDArray[np.uint8]:
        """The scratch marks of :func:`_insert_kernel`, at least ``n`` entries, all ``<= self._sid``.

        Entries left over from earlier scans (or from before the grid grew) are all smaller than
        the ids of the scans to come, so the buffer survives growth; it is reallocated only when
        too small, with room to spare for the next few growth steps.
        """
        st = self._stamp
        if st is None or st.size < n:
            cap = n if st is None else max(n, st.size + st.size // 2)
            st = self._stamp = np.zeros(cap, np.uint8)
            self._sid = 0
        return st

    def _grow(self, ix0: int, iy0: int, ix1: int, iy1: int) -> None:
        """Enlarge the grid so that cells ``[ix0, ix1] x [iy0, iy1]`` (current indices) exist."""
        H, W = self.shape
        c = GROW_CHUNK
        left = -(ix0 // c) * c if ix0 < 0 else 0  # ceil(-ix0 / c) * c
        bottom = -(iy0 // c) * c if iy0 < 0 else 0
        right = -((W - 1 - ix1) // c) * c if ix1 >= W else 0
        top = -((H - 1 - iy1) // c) * c if iy1 >= H else 0
        if left == right == bottom == top == 0:
            return
        if (H + bottom + top) * (W + left + right) > MAX_CELLS:
            raise ValueError(f"insert_scan: the scan reaches cells {ix0}..{ix1} x {iy0}..{iy1}; growing the "
                             f"{H} x {W} grid to cover them would exceed {MAX_CELLS} cells (check the poses "
                             f"and max_range / max_insert_range)")
        # each cell written once: the old cells copied, only the new margins zeroed
        lo = np.empty((H + bottom + top, W + left + right), np.float32)
        lo[:bottom] = 0.0
        lo[bottom + H:] = 0.0
        mid = lo[bottom:bottom + H]
        mid[:, :left] = 0.0
        mid[:, left + W:] = 0.0
        mid[:, left:left + W] = self.log_odds
        self.log_odds = lo
        self.origin = self.origin - np.array([left, bottom], dtype=np.float64) * self.resolution
        self._cache.clear()

    def __repr__(self) -> str:
        H, W = self.shape
        x0, y0, x1, y1 = self.bounds
        return (f"OccupancyGrid({H}x{W} cells, resolution={self.resolution:g} m, "
                f"x=[{x0:g}, {x1:g}], y=[{y0:g}, {y1:g}])")
