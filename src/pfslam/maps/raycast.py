"""Exact ray casting in an occupancy grid (expected ranges for beam models).

Implements the ray casting that the beam range-finder model needs (Thrun, Burgard & Fox,
*Probabilistic Robotics*, sec. 6.3: the "true" range ``z*`` of each beam, found by ray casting in
the map).  The traversal is exact: a ray visits the same cells, in the same order, as the
voxel traversal of Amanatides & Woo, "A fast voxel traversal algorithm for ray tracing"
(Eurographics 1987), and the returned range is the distance from the ray origin to the boundary
of the first occupied cell it enters (0 when it starts in one).

Speed comes from skipping free space without giving up exactness.  :func:`free_square_index`
stores, for every cell and for each of the four quadrants of ray directions, the side ``v`` of
the largest free square that has the cell at its near corner (a dynamic programme over the grid
as in the maximal-square problem).  A ray in that quadrant cannot leave the square except
through its two far faces, so it jumps straight to the far face it crosses first and enters the
neighbouring cell there; with ``v = 1`` it takes one Amanatides-Woo step.  Every decision compares
ray parameters of cell faces computed the same way, ``t = (face - origin) / direction`` (never
accumulated), and the cell a jump lands in is settled by those same comparisons, so the walk with
the index visits exactly the cells of the walk without it, also for rays through cell corners or
along cell faces: the results are equal bit for bit, whatever the batch size.

Conventions (``docs/design.md``): grid ``(H, W)`` indexed ``[iy, ix]``, ``origin`` the world position
of the outer corner of cell ``(0, 0)``, poses ``(x, y, theta)`` in the world frame, beam angles
relative to the pose heading.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["cast_rays", "free_square_index"]

#: Below this many rays, :func:`cast_rays` without an index walks cell by cell instead of
#: building the free-square index first (building costs about as much as casting this many rays).
AUTO_INDEX_MIN_RAYS = 32768

_INF = math.inf


# ---------------------------------------------------------------------------------------------
# Index construction
# ---------------------------------------------------------------------------------------------


@njit(cache=True)
def _squares_quadrant(free, out, q, sxn, syn):  # pragma: no cover - compiled
    """Largest free square with cell ``(ix, iy)`` at its near corner, for one quadrant.

    ``sxn``/``syn`` are 1 when the quadrant's x/y direction is negative.  Cells outside the grid
    count as occupied, so squares never extend beyond it.
    """
    H, W = free.shape
    # row buffers with one cell of zero padding on each side
    prev = np.zeros(W + 2, np.int64)
    cur = np.zeros(W + 2, np.int64)
    sx = -1 if sxn else 1
    for jj in range(H):
        iy = jj if syn else H - 1 - jj
        for ii in range(W):
            ix = ii if sxn else W - 1 - ii
            if free[iy, ix]:
                a = cur[ix + 1 + sx]
                b = prev[ix + 1]
                c = prev[ix + 1 + sx]
                m = a if a < b else b
                m = m if m < c else c
                m += 1
                if m > 255:
                    m = 255
            else:
                m = 0
            cur[ix + 1] = m
            out[q, iy, ix] = m
        tmp = prev
        prev = cur
        cur = tmp
    return out


@njit(cache=True)
def _build_index(free):  # pragma: no cover - compiled
    H, W = free.shape
    out = np.empty((4, H, W), np.uint8)
    for q in range(4):
        _squares_quadrant(free, out, q, q & 1, q >> 1)
    return out


def _free_u8(occupied: NDArray) -> NDArray[np.uint8]:
    """``1`` where free, ``0`` where occupied, as a C-contiguous uint8 array."""
    return np.ascontiguousarray(np.logical_not(occupied)).view(np.uint8)


def _check_grid(occupied: ArrayLike) -> NDArray:
    occ = np.asarray(occupied)
    if occ.ndim != 2 or occ.shape[0] < 1 or occ.shape[1] < 1:
        raise ValueError(f"occupied: expected a non-empty 2-D grid (H, W), got shape {occ.shape}")
    if occ.dtype != np.bool_ and not np.issubdtype(occ.dtype, np.integer):
        raise ValueError(f"occupied: expected a bool or integer grid, got dtype {occ.dtype}")
    return occ


def free_square_index(occupied: ArrayLike) -> NDArray[np.uint8]:
    """Free-space index that lets :func:`cast_rays` skip empty regions exactly.

    Parameters
    ----------
    occupied : array_like of bool or integer, shape (H, W)
        Non-zero cells are obstacles.

    Returns
    -------
    ndarray of uint8, shape (4, H, W)
        ``index[q, iy, ix]`` is the side (in cells, capped at 255) of the largest square of free
        cells having ``(ix, iy)`` at its near corner for rays in quadrant ``q``
        (``q = (dx < 0) + 2 (dy < 0)``); 0 for occupied cells.  Building it costs a few
        milliseconds for a 800 x 600 grid; reuse it for as long as the grid does not change.
    """
    occ = _check_grid(occupied)
    if max(occ.shape) > 2**31 - 2:
        raise ValueError(f"occupied: grid {occ.shape} too large")
    return _build_index(_free_u8(occ))


# ---------------------------------------------------------------------------------------------
# Casting kernel
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _advance(v, W, H, gx, gy, dx, dy, px, py, idx, idy, tl, ix, iy, tmx, tmy, t):  # pragma: no cover
    """One move of a ray out of the free square of side ``v`` anchored at its cell ``(ix, iy)``.

    ``v`` is the cell's index entry (0: occupied), read by the caller (an inlined function taking
    the array may pay for reference counting on every call).  ``tmx``/``tmy`` are the ray
    parameters of the current cell's exit faces (Amanatides-Woo's tMaxX/tMaxY) and ``t`` the one
    at which the ray entered it.  Returns ``(state, ix, iy, tmx, tmy, t)``: state 0 = moved into
    cell ``(ix, iy)``, entered at ``t``; 1 = the current cell is occupied; 2 = the ray ends (range
    or grid) before it reaches another cell.

    Face parameters are always computed as ``(face - g) / d`` (never accumulated), and entry
    parameters never decrease (a ray running within rounding error of a cell face may be placed
    on either side of it; it then enters the next cell no earlier than the current one).
    """
    if v == 0:
        return 1, ix, iy, tmx, tmy, t
    if v == 1:  # an Amanatides-Woo step
        if tmx < tmy:
            if tmx >= tl:
                return 2, ix, iy, tmx, tmy, t
            ix += 1 if px else -1
            if ix < 0 or ix >= W:
                return 2, ix, iy, tmx, tmy, t
            return 0, ix, iy, ((ix + 1 if px else ix) - gx) * idx, tmy, (tmx if tmx > t else t)
        if tmy >= tl:
            return 2, ix, iy, tmx, tmy, t
        iy += 1 if py else -1
        if iy < 0 or iy >= H:
            return 2, ix, iy, tmx, tmy, t
        return 0, ix, iy, tmx, ((iy + 1 if py else iy) - gy) * idy, (tmy if tmy > t else t)
    # jump across the free square of side v to the first of its two far faces
    fx = 0 if px else 1
    fy = 0 if py else 1
    nx = ix + v if px else ix - v
    ny = iy + v if py else iy - v
    tx = (nx + fx - gx) * idx
    ty = (ny + fy - gy) * idy
    if tx < ty:
        if tx >= tl:
            return 2, ix, iy, tmx, tmy, t
        # the row in which the ray crosses the far x face: estimated from the crossing point, then
        # settled with the same comparisons of face parameters as cell-by-cell steps would make
        # (a y face is crossed first when its parameter is <= that of the x face)
        j = int(gy + tx * dy)
        if py:
            j = iy if j < iy else (ny - 1 if j >= ny else j)
            while j > iy and (j - gy) * idy > tx:
                j -= 1
            while j < ny - 1 and (j + 1 - gy) * idy <= tx:
                j += 1
        else:
            j = ny + 1 if j <= ny else (iy if j > iy else j)
            while j < iy and (j + 1 - gy) * idy > tx:
                j += 1
            while j > ny + 1 and (j - gy) * idy <= tx:
                j -= 1
        return 0, nx, j, (nx + 1 - fx - gx) * idx, (j + 1 - fy - gy) * idy, (tx if tx > t else t)
    if ty >= tl:
        return 2, ix, iy, tmx, tmy, t
    # the column in which the ray crosses the far y face (an x face first when its parameter is <)
    j = int(gx + ty * dx)
    if px:
        j = ix if j < ix else (nx - 1 if j >= nx else j)
        while j > ix and (j - gx) * idx >= ty:
            j -= 1
        while j < nx - 1 and (j + 1 - gx) * idx < ty:
            j += 1
    else:
        j = nx + 1 if j <= nx else (ix if j > ix else j)
        while j < ix and (j + 1 - gx) * idx >= ty:
            j += 1
        while j > nx + 1 and (j - gx) * idx < ty:
            j -= 1
    return 0, j, ny, (j + 1 - fx - gx) * idx, (ny + 1 - fy - gy) * idy, (ty if ty > t else t)


@njit(inline="always")
def _inv(d):  # pragma: no cover - compiled
    # +inf for a zero component (also for -0.0), so that the ray never crosses that axis' faces
    return 1.0 / d if d != 0.0 else _INF


@njit(inline="always")
def _exit_t(g, d, idv, n):  # pragma: no cover - compiled
    # parameter at which the ray leaves [0, n) along one axis, from inside
    return ((n if d >= 0.0 else 0) - g) * idv


@njit(inline="always")
def _exit_face_t(i, g, forward, idv):  # pragma: no cover - compiled
    # parameter at which the ray leaves cell i through its face on the far side
    return ((i + 1 if forward else i) - g) * idv


@njit(cache=True, error_model="numpy")
def _cast_one(flat, plane_stride, H, W, gx, gy, dx, dy, R):  # pragma: no cover - compiled
    """Cast one ray from any start point (inside or outside the grid); returns t or -1 (miss)."""
    idx = _inv(dx)
    idy = _inv(dy)
    px = dx >= 0.0
    py = dy >= 0.0
    if 0.0 <= gx < W and 0.0 <= gy < H:
        t = 0.0
        ix = int(gx)
        iy = int(gy)
        tl = min(R, _exit_t(gx, dx, idx, W), _exit_t(gy, dy, idy, H))
    else:
        # slab intersection of the ray with the box [0, W] x [0, H]
        if dx > 0.0:
            ax = (0.0 - gx) * idx
            bx = (W - gx) * idx
        elif dx < 0.0:
            ax = (W - gx) * idx
            bx = (0.0 - gx) * idx
        elif 0.0 <= gx < W:
            ax = -_INF
            bx = _INF
        else:
            return -1.0
        if dy > 0.0:
            ay = (0.0 - gy) * idy
            by = (H - gy) * idy
        elif dy < 0.0:
            ay = (H - gy) * idy
            by = (0.0 - gy) * idy
        elif 0.0 <= gy < H:
            ay = -_INF
            by = _INF
        else:
            return -1.0
        t = max(0.0, ax, ay)
        if t >= min(bx, by) or t >= R:
            return -1.0
        tl = min(R, bx, by)
        if ax >= ay:  # entered through an x face
            ix = 0 if px else W - 1
            iy = min(max(int(math.floor(gy + t * dy)), 0), H - 1)
        else:
            iy = 0 if py else H - 1
            ix = min(max(int(math.floor(gx + t * dx)), 0), W - 1)
    tmx = _exit_face_t(ix, gx, px, idx)
    tmy = _exit_face_t(iy, gy, py, idy)
    base = ((0 if px else 1) + (0 if py else 2)) * plane_stride
    while True:
        state, ix, iy, tmx, tmy, t = _advance(flat[base + iy * W + ix], W, H, gx, gy, dx, dy, px, py,
                                              idx, idy, tl, ix, iy, tmx, tmy, t)
        if state == 1:
            return t
        if state == 2:
            return -1.0


@njit(cache=True, error_model="numpy")
def _cast_kernel(flat, plane_stride, H, W, ox, oy, res, poses, ca, sa, max_range, out):  # pragma: no cover
    R = max_range / res
    inv = 1.0 / res
    B = ca.shape[0]
    for n in range(poses.shape[0]):
        gx = (poses[n, 0] - ox) * inv
        gy = (poses[n, 1] - oy) * inv
        ct = math.cos(poses[n, 2])
        st = math.sin(poses[n, 2])
        b = 0
        if 0.0 <= gx < W and 0.0 <= gy < H:
            ix0 = int(gx)
            iy0 = int(gy)
            # two rays at a time: their dependency chains interleave (instruction-level parallelism)
            while b + 1 < B:
                dxa = ct * ca[b] - st * sa[b]
                dya = st * ca[b] + ct * sa[b]
                dxb = ct * ca[b + 1] - st * sa[b + 1]
                dyb = st * ca[b + 1] + ct * sa[b + 1]
                idxa = _inv(dxa)
                idya = _inv(dya)
                idxb = _inv(dxb)
                idyb = _inv(dyb)
                tla = min(R, _exit_t(gx, dxa, idxa, W), _exit_t(gy, dya, idya, H))
                tlb = min(R, _exit_t(gx, dxb, idxb, W), _exit_t(gy, dyb, idyb, H))
                pxa = dxa >= 0.0
                pya = dya >= 0.0
                pxb = dxb >= 0.0
                pyb = dyb >= 0.0
                basea = ((0 if pxa else 1) + (0 if pya else 2)) * plane_stride
                baseb = ((0 if pxb else 1) + (0 if pyb else 2)) * plane_stride
                ixa = ix0
                iya = iy0
                ixb = ix0
                iyb = iy0
                tmxa = _exit_face_t(ix0, gx, pxa, idxa)
                tmya = _exit_face_t(iy0, gy, pya, idya)
                tmxb = _exit_face_t(ix0, gx, pxb, idxb)
                tmyb = _exit_face_t(iy0, gy, pyb, idyb)
                ta = 0.0
                tb = 0.0
                sta = 0
                stb = 0
                while sta == 0 and stb == 0:
                    sta, ixa, iya, tmxa, tmya, ta = _advance(
                        flat[basea + iya * W + ixa], W, H, gx, gy, dxa, dya, pxa, pya, idxa, idya, tla,
                        ixa, iya, tmxa, tmya, ta)
                    stb, ixb, iyb, tmxb, tmyb, tb = _advance(
                        flat[baseb + iyb * W + ixb], W, H, gx, gy, dxb, dyb, pxb, pyb, idxb, idyb, tlb,
                        ixb, iyb, tmxb, tmyb, tb)
                while sta == 0:
                    sta, ixa, iya, tmxa, tmya, ta = _advance(
                        flat[basea + iya * W + ixa], W, H, gx, gy, dxa, dya, pxa, pya, idxa, idya, tla,
                        ixa, iya, tmxa, tmya, ta)
                while stb == 0:
                    stb, ixb, iyb, tmxb, tmyb, tb = _advance(
                        flat[baseb + iyb * W + ixb], W, H, gx, gy, dxb, dyb, pxb, pyb, idxb, idyb, tlb,
                        ixb, iyb, tmxb, tmyb, tb)
                out[n, b] = ta * res if sta == 1 else max_range
                out[n, b + 1] = tb * res if stb == 1 else max_range
                b += 2
        while b < B:
            dx = ct * ca[b] - st * sa[b]
            dy = st * ca[b] + ct * sa[b]
            t = _cast_one(flat, plane_stride, H, W, gx, gy, dx, dy, R)
            out[n, b] = t * res if t >= 0.0 else max_range
            b += 1
    return out


# ---------------------------------------------------------------------------------------------
# Public wrapper
# ---------------------------------------------------------------------------------------------


def _check_positive(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}: expected a finite positive number, got {value!r}")
    return v


def cast_rays(
    occupied: ArrayLike,
    origin: ArrayLike,
    resolution: float,
    poses: ArrayLike,
    angles: ArrayLike,
    max_range: float,
    *,
    index: NDArray[np.uint8] | None = None,
) -> NDArray[np.float64]:
    """Expected range along each beam from each pose (exact grid traversal).

    Parameters
    ----------
    occupied : array_like of bool or integer, shape (H, W)
        Obstacle cells (non-zero), indexed ``[iy, ix]``.
    origin : array_like, shape (2,)
        World position ``(x0, y0)`` of the outer corner of cell ``(0, 0)``.
    resolution : float
        Cell side in metres.
    poses : array_like, shape (N, 3)
        Sensor poses ``(x, y, theta)`` in the world frame.
    angles : array_like, shape (B,)
        Beam angles relative to the pose heading, radians.
    max_range : float
        Sensor maximum range in metres.
    index : ndarray of uint8, shape (4, H, W), optional
        :func:`free_square_index` of ``occupied``, to reuse across calls.  It must have been built
        from this very grid (this is not checked).  Without it, calls with at least
        :data:`AUTO_INDEX_MIN_RAYS` rays build one and smaller calls walk cell by cell; the
        results are identical in all cases.

    Returns
    -------
    ndarray of float64, shape (N, B)
        Distance from the pose to the boundary of the first occupied cell the beam enters (0 if the
        pose lies in an occupied cell).  ``max_range`` when there is no such cell within
        ``max_range`` or the beam leaves the grid first.  A pose outside the grid casts from where
        its beam enters the grid (the range is still measured from the pose).
    """
    occ = _check_grid(occupied)
    H, W = occ.shape
    org = np.asarray(origin, dtype=np.float64)
    if org.shape != (2,) or not np.all(np.isfinite(org)):
        raise ValueError(f"origin: expected 2 finite numbers (x0, y0), got {origin!r}")
    res = _check_positive(resolution, "resolution")
    rmax = _check_positive(max_range, "max_range")
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"poses: expected shape (N, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("poses: contains NaN or infinite values")
    A = np.asarray(angles, dtype=np.float64)
    if A.ndim != 1:
        raise ValueError(f"angles: expected shape (B,), got {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError("angles: contains NaN or infinite values")
    n_rays = P.shape[0] * A.shape[0]
    out = np.empty((P.shape[0], A.shape[0]), dtype=np.float64)
    if n_rays == 0:
        return out
    if index is None and n_rays >= AUTO_INDEX_MIN_RAYS:
        index = _build_index(_free_u8(occ))
    if index is not None:
        if not isinstance(index, np.ndarray) or index.shape != (4, H, W) or index.dtype != np.uint8:
            got = getattr(index, "shape", type(index).__name__)
            raise ValueError(f"index: expected a uint8 array of shape (4, {H}, {W}), got {got}")
        flat = np.ascontiguousarray(index).reshape(-1)
        stride = H * W
    else:
        flat = _free_u8(occ).reshape(-1)
        stride = 0
    P = np.ascontiguousarray(P)
    return _cast_kernel(flat, stride, H, W, float(org[0]), float(org[1]), res, P, np.cos(A), np.sin(A),
                        rmax, out)
