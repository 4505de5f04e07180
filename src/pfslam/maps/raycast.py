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
neighbouring cell there; with ``v = 1`` this is one Amanatides-Woo step.  Squares are short
along corridors, where a shallow ray would need many of them, so :func:`free_rectangle_index`
adds, for every cell and quadrant, the largest free rectangle ``4 h x h`` ("wide") and
``h x 4 h`` ("tall") anchored at the cell in the same way (dynamic programmes over runs of free
cells).  A ray takes, at each cell, whichever of the square and the long rectangle along its
major axis it leaves later; in the simulator's office a ray then takes about 3.1 moves (the last
one finds the occupied cell) instead of 5.6.

Every decision compares ray parameters of cell faces computed the same way,
``t = (face - origin) / direction`` (never accumulated), and the cell a jump lands in is settled
by those same comparisons, so any walk across free rectangles visits exactly the cells of the walk
without them, also for rays through cell corners or along cell faces: the results are equal bit
for bit, whatever the index and the batch size.  (The landing cell is first estimated from the
crossing point; the comparisons are skipped only when that point is farther from every cell face
than the rounding error of the comparisons could be.)

Conventions (``docs/design.md``): grid ``(H, W)`` indexed ``[iy, ix]``, ``origin`` the world position
of the outer corner of cell ``(0, 0)``, poses ``(x, y, theta)`` in the world frame, beam angles
relative to the pose heading.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["cast_rays", "free_rectangle_index", "free_square_index"]

#: Below this many rays, :func:`cast_rays` without an index walks cell by cell instead of
#: building the free-square index first (building costs about as much as casting this many rays).
AUTO_INDEX_MIN_RAYS = 32768

#: From this many rays on, :func:`cast_rays` without an index builds the free-rectangle index
#: (three times the cost of the square index, and faster casting).
AUTO_RECT_INDEX_MIN_RAYS = 1 << 19

#: Aspect ratio of the long free rectangles of :func:`free_rectangle_index`.
RECT_ASPECT = 4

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


@njit(cache=True)
def _runs(free, runx, runy):  # pragma: no cover - compiled
    """Runs of free cells from each cell: ``runx[0]`` towards +x, ``runx[1]`` towards -x, ``runy``
    likewise along y (cells outside the grid count as occupied; capped at 65535)."""
    H, W = free.shape
    for iy in range(H):
        run = 0
        for ix in range(W - 1, -1, -1):
            run = min(run + 1, 65535) if free[iy, ix] else 0
            runx[0, iy, ix] = run
        run = 0
        for ix in range(W):
            run = min(run + 1, 65535) if free[iy, ix] else 0
            runx[1, iy, ix] = run
    for ix in range(W):
        runy[0, H - 1, ix] = 1 if free[H - 1, ix] else 0
        runy[1, 0, ix] = 1 if free[0, ix] else 0
    for iy in range(H - 2, -1, -1):
        for ix in range(W):
            runy[0, iy, ix] = min(runy[0, iy + 1, ix] + 1, 65535) if free[iy, ix] else 0
    for iy in range(1, H):
        for ix in range(W):
            runy[1, iy, ix] = min(runy[1, iy - 1, ix] + 1, 65535) if free[iy, ix] else 0


@njit(cache=True)
def _wide_quadrant(sq, run, out, sxn, syn, A):  # pragma: no cover - compiled
    """``out[iy, ix]``: the largest ``h`` (capped at 255) such that the ``A h x h`` rectangle with
    cell ``(ix, iy)`` at its near corner is free, for the quadrant ``(sxn, syn)``.

    ``sq`` is that quadrant's square plane and ``run`` the runs of free cells in its x direction.
    Rows are done from the far side of the quadrant, each from the one beyond it (``h1``): the
    answer is ``run // A`` when that is at most ``h1``, else ``h1`` or ``h1 + 1``; the latter holds
    when the ``A`` squares of side ``h1 + 1`` that tile that rectangle are free.
    """
    H, W = sq.shape
    sx = -1 if sxn else 1
    prev = np.zeros(W, np.int64)
    for jj in range(H):
        iy = jj if syn else H - 1 - jj
        for ix in range(W):
            h = 0
            if sq[iy, ix] != 0:
                r = run[iy, ix] // A
                h1 = prev[ix]
                if r <= h1:
                    h = r
                elif h1 >= 255:
                    h = 255
                else:
                    c = h1 + 1
                    h = c
                    for j in range(A):
                        xx = ix + sx * j * c
                        if xx < 0 or xx >= W or sq[iy, xx] < c:
                            h = h1
                            break
            prev[ix] = h
            out[iy, ix] = h


@njit(cache=True)
def _tall_quadrant(sq, run, out, sxn, syn, A):  # pragma: no cover - compiled
    """As :func:`_wide_quadrant` for ``h x A h`` rectangles (``run``: runs in the y direction);
    within each row the cells are done from the far side of the quadrant's x direction."""
    H, W = sq.shape
    sy = -1 if syn else 1
    for iy in range(H):
        h1 = 0
        for ii in range(W):
            ix = ii if sxn else W - 1 - ii
            h = 0
            if sq[iy, ix] != 0:
                r = run[iy, ix] // A
                if r <= h1:
                    h = r
                elif h1 >= 255:
                    h = 255
                else:
                    c = h1 + 1
                    h = c
                    for j in range(A):
                        yy = iy + sy * j * c
                        if yy < 0 or yy >= H or sq[yy, ix] < c:
                            h = h1
                            break
            h1 = h
            out[iy, ix] = h


@njit(cache=True)
def _build_rect_index(free, A):  # pragma: no cover - compiled
    H, W = free.shape
    out = np.empty((12, H, W), np.uint8)
    for q in range(4):
        _squares_quadrant(free, out, q, q & 1, q >> 1)
    runx = np.empty((2, H, W), np.uint16)
    runy = np.empty((2, H, W), np.uint16)
    _runs(free, runx, runy)
    for q in range(4):
        sxn = q & 1
        syn = q >> 1
        _wide_quadrant(out[q], runx[sxn], out[4 + q], sxn, syn, A)
        _tall_quadrant(out[q], runy[syn], out[8 + q], sxn, syn, A)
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
    if max(occ.shape) > 2**31 - 2:
        raise ValueError(f"occupied: grid {occ.shape} too large")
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
        :func:`free_rectangle_index` is a larger index that casts faster.
    """
    return _build_index(_free_u8(_check_grid(occupied)))


def free_rectangle_index(occupied: ArrayLike) -> NDArray[np.uint8]:
    """The free squares of :func:`free_square_index` and long free rectangles, for :func:`cast_rays`.

    Parameters
    ----------
    occupied : array_like of bool or integer, shape (H, W)
        Non-zero cells are obstacles.

    Returns
    -------
    ndarray of uint8, shape (12, H, W)
        For the quadrant ``q = (dx < 0) + 2 (dy < 0)`` of ray directions and the cell
        ``(ix, iy)`` at the near corner (all values in cells, capped at 255, 0 for occupied cells):
        ``index[q]`` is :func:`free_square_index`; ``index[4 + q]`` the largest ``h`` such that the
        ``A h x h`` rectangle (``A =`` :data:`RECT_ASPECT`, long along x) is free; ``index[8 + q]``
        the same for the ``h x A h`` rectangle (long along y).  Building it costs about 15 ms for
        an 800 x 600 grid (three times the square index); reuse it while the grid does not change.
    """
    return _build_rect_index(_free_u8(_check_grid(occupied)), RECT_ASPECT)


# ---------------------------------------------------------------------------------------------
# Casting kernel
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _inv(d):  # pragma: no cover - compiled
    # +inf for a zero component (also for -0.0), so that the ray never crosses that axis' faces
    return 1.0 / d if d != 0.0 else _INF


@njit(inline="always")
def _exit_t(g, d, idv, n):  # pragma: no cover - compiled
    # parameter at which the ray leaves [0, n) along one axis, from inside
    return ((n if d >= 0.0 else 0) - g) * idv


@njit(inline="always")
def _slab_axis(g, d, idv, n):  # pragma: no cover - compiled
    """Parameters ``(a, b, ok)`` at which the ray ``g + t d`` enters and leaves the slab
    ``[0, n)`` of one axis; ``ok`` False when it runs parallel to the slab outside it."""
    if d > 0.0:
        return (0.0 - g) * idv, (n - g) * idv, True
    if d < 0.0:
        return (n - g) * idv, (0.0 - g) * idv, True
    if 0.0 <= g < n:
        return -_INF, _INF, True
    return 0.0, 0.0, False


@njit(inline="always")
def _slab_entry(W, H, gx, gy, dx, dy, idx, idy, R):  # pragma: no cover - compiled
    """Entry of the ray ``g + t d, 0 <= t < R`` from outside into the box ``[0, W) x [0, H)``.

    Returns ``(ok, t, tl, ix, iy)``: the parameters where it enters and leaves (``tl <= R``) and
    the first cell; ``ok`` False when it misses the box within ``R``.
    """
    ax, bx, okx = _slab_axis(gx, dx, idx, W)
    ay, by, oky = _slab_axis(gy, dy, idy, H)
    if not (okx and oky):
        return False, 0.0, 0.0, 0, 0
    t = max(0.0, ax, ay)
    if t >= min(bx, by) or t >= R:
        return False, 0.0, 0.0, 0, 0
    if ax >= ay:  # entered through an x face
        ix = 0 if dx >= 0.0 else W - 1
        iy = min(max(int(math.floor(gy + t * dy)), 0), H - 1)
    else:
        iy = 0 if dy >= 0.0 else H - 1
        ix = min(max(int(math.floor(gx + t * dx)), 0), W - 1)
    return True, t, min(R, bx, by), ix, iy


@njit(inline="always")
def _exit_face_t(i, g, forward, idv):  # pragma: no cover - compiled
    # parameter at which the ray leaves cell i through its face on the far side
    return ((i + 1 if forward else i) - g) * idv


@njit(inline="always")
def _land(vx, vy, tx, ty, gx, gy, dx, dy, px, py, idx, idy, tl, ix, iy, tmx, tmy, t,
          e):  # pragma: no cover - compiled
    """Jump across the free ``vx x vy`` rectangle anchored at cell ``(ix, iy)``.

    ``tx``/``ty`` are the parameters of its far x/y faces.  Returns ``(state, ix, iy, tmx, tmy, t)``:
    state 0 = moved into cell ``(ix, iy)``, entered at ``t``, whose exit faces are at ``tmx``/``tmy``;
    2 = the ray ends (range or grid) before it gets there.  A y face is crossed first when its
    parameter is ``<=`` that of the x face, an x face first when ``<`` (as in a cell-by-cell walk).

    The cell is estimated from the crossing point and settled with the comparisons of face
    parameters a cell-by-cell walk would make, unless the crossing point lies inside that cell by
    more than ``e`` cells: ``e = 1e-12 (|gx| + |gy| + W + H + 1)`` is far more than the rounding error
    of those comparisons (a few units of 2**-52 of the magnitudes of the ray origin and the crossing
    point, which lies in the grid), so that they could not differ.
    Entry parameters never decrease (a ray running within rounding error of a cell face may be
    placed on either side of it; it then enters the next cell no earlier than the current one).
    """
    fx = 0 if px else 1
    fy = 0 if py else 1
    nx = ix + vx if px else ix - vx
    ny = iy + vy if py else iy - vy
    if tx < ty:
        if tx >= tl:
            return 2, ix, iy, tmx, tmy, t
        # the row in which the ray crosses the far x face
        yv = gy + tx * dy
        j = int(yv)
        fr = yv - j
        if not ((iy <= j < ny if py else ny < j <= iy) and e < fr < 1.0 - e):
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
    # the column in which the ray crosses the far y face
    xv = gx + ty * dx
    j = int(xv)
    fr = xv - j
    if not ((ix <= j < nx if px else nx < j <= ix) and e < fr < 1.0 - e):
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
def _advance(v, r, long_x, A, gx, gy, dx, dy, px, py, idx, idy, tl, ix, iy, tmx, tmy, t,
             e):  # pragma: no cover - compiled
    """One move of a ray out of its cell ``(ix, iy)``: ``v`` is the cell's free square (0: occupied)
    and ``r`` its long rectangle along the ray's major axis (``A r x r`` when ``long_x``, else
    ``r x A r``), both read by the caller (an inlined function taking the array may pay for
    reference counting on every call).  The ray crosses whichever of the two it leaves later.
    Returns ``(state, ix, iy, tmx, tmy, t)`` as :func:`_land` (``e`` is its tolerance), with state 1 =
    the cell is occupied.
    """
    if v == 0:
        return 1, ix, iy, tmx, tmy, t
    if A == 1 and v == 1:  # (square index or none) an Amanatides-Woo step; tl ends it in the grid
        if tmx < tmy:
            if tmx >= tl:
                return 2, ix, iy, tmx, tmy, t
            ix += 1 if px else -1
            return 0, ix, iy, ((ix + 1 if px else ix) - gx) * idx, tmy, (tmx if tmx > t else t)
        if tmy >= tl:
            return 2, ix, iy, tmx, tmy, t
        iy += 1 if py else -1
        return 0, ix, iy, tmx, ((iy + 1 if py else iy) - gy) * idy, (tmy if tmy > t else t)
    fx = 0 if px else 1
    fy = 0 if py else 1
    rx = A * r if long_x else r
    ry = r if long_x else A * r
    txs = ((ix + v if px else ix - v) + fx - gx) * idx
    tys = ((iy + v if py else iy - v) + fy - gy) * idy
    txr = ((ix + rx if px else ix - rx) + fx - gx) * idx
    tyr = ((iy + ry if py else iy - ry) + fy - gy) * idy
    c = min(txr, tyr) > min(txs, tys)
    return _land(rx if c else v, ry if c else v, txr if c else txs, tyr if c else tys,
                 gx, gy, dx, dy, px, py, idx, idy, tl, ix, iy, tmx, tmy, t, e)


@njit(inline="always")
def _planes(dx, dy, ps, wide_off, tall_off):  # pragma: no cover - compiled
    # offsets of the square plane and of the long-rectangle plane of a ray's quadrant and major axis
    q = (0 if dx >= 0.0 else 1) + (0 if dy >= 0.0 else 2)
    long_x = abs(dx) >= abs(dy)
    return q * ps, (wide_off if long_x else tall_off) + q * ps, long_x


@njit(cache=True, error_model="numpy")
def _cast_one(flat, ps, wide_off, tall_off, A, H, W, gx, gy, dx, dy, R):  # pragma: no cover - compiled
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
        ok, t, tl, ix, iy = _slab_entry(W, H, gx, gy, dx, dy, idx, idy, R)
        if not ok:
            return -1.0
    tmx = _exit_face_t(ix, gx, px, idx)
    tmy = _exit_face_t(iy, gy, py, idy)
    base, lbase, long_x = _planes(dx, dy, ps, wide_off, tall_off)
    e = 1e-12 * (abs(gx) + abs(gy) + W + H + 1.0)
    while True:
        c = iy * W + ix
        state, ix, iy, tmx, tmy, t = _advance(flat[base + c], flat[lbase + c], long_x, A, gx, gy, dx, dy,
                                              px, py, idx, idy, tl, ix, iy, tmx, tmy, t, e)
        if state == 1:
            return t
        if state == 2:
            return -1.0


@njit(cache=True, error_model="numpy")
def _cast_kernel(flat, ps, wide_off, tall_off, A, H, W, ox, oy, res, poses, ca, sa, max_range,
                 out):  # pragma: no cover - compiled
    """Ranges ``out (N, B)``.  ``flat`` holds the index planes of ``ps`` cells each: the four
    square planes from 0, the wide and tall ones from ``wide_off`` / ``tall_off`` (both 0 with
    ``A = 1`` for a square index: the "long" rectangle is then the square itself)."""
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
            e = 1e-12 * (abs(gx) + abs(gy) + W + H + 1.0)  # tolerance of _land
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
                basea, lbasea, lxa = _planes(dxa, dya, ps, wide_off, tall_off)
                baseb, lbaseb, lxb = _planes(dxb, dyb, ps, wide_off, tall_off)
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
                # (one loop for both, so that the step is compiled twice, not four times)
                while sta == 0 or stb == 0:
                    if sta == 0:
                        ka = iya * W + ixa
                        sta, ixa, iya, tmxa, tmya, ta = _advance(
                            flat[basea + ka], flat[lbasea + ka], lxa, A, gx, gy, dxa, dya, pxa, pya, idxa,
                            idya, tla, ixa, iya, tmxa, tmya, ta, e)
                    if stb == 0:
                        kb = iyb * W + ixb
                        stb, ixb, iyb, tmxb, tmyb, tb = _advance(
                            flat[baseb + kb], flat[lbaseb + kb], lxb, A, gx, gy, dxb, dyb, pxb, pyb, idxb,
                            idyb, tlb, ixb, iyb, tmxb, tmyb, tb, e)
                out[n, b] = ta * res if sta == 1 else max_range
                out[n, b + 1] = tb * res if stb == 1 else max_range
                b += 2
        while b < B:
            dx = ct * ca[b] - st * sa[b]
            dy = st * ca[b] + ct * sa[b]
            t = _cast_one(flat, ps, wide_off, tall_off, A, H, W, gx, gy, dx, dy, R)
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
    index : ndarray of uint8, shape (12, H, W) or (4, H, W), optional
        :func:`free_rectangle_index` (faster) or :func:`free_square_index` of ``occupied``, to reuse
        across calls.  It must have been built from this very grid (this is not checked).  Without
        it, calls with at least :data:`AUTO_RECT_INDEX_MIN_RAYS` rays build a rectangle index, calls with
        at least :data:`AUTO_INDEX_MIN_RAYS` a square index, and smaller calls walk cell by cell; the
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
    if not np.isfinite(P).all():
        raise ValueError("poses: contains NaN or infinite values")
    A = np.asarray(angles, dtype=np.float64)
    if A.ndim != 1:
        raise ValueError(f"angles: expected shape (B,), got {A.shape}")
    if not np.isfinite(A).all():
        raise ValueError("angles: contains NaN or infinite values")
    n_rays = P.shape[0] * A.shape[0]
    out = np.empty((P.shape[0], A.shape[0]), dtype=np.float64)
    if n_rays == 0:
        return out
    if index is None and n_rays >= AUTO_RECT_INDEX_MIN_RAYS:
        index = _build_rect_index(_free_u8(occ), RECT_ASPECT)
    elif index is None and n_rays >= AUTO_INDEX_MIN_RAYS:
        index = _build_index(_free_u8(occ))
    if index is not None:
        if (not isinstance(index, np.ndarray) or index.dtype != np.uint8
                or index.shape not in ((12, H, W), (4, H, W))):
            got = getattr(index, "shape", type(index).__name__)
            raise ValueError(f"index: expected a uint8 array of shape (12, {H}, {W}) or (4, {H}, {W}), "
                             f"got {got}")
        flat = np.ascontiguousarray(index).reshape(-1)
        stride = H * W
        if index.shape[0] == 12:
            wide_off, tall_off, aspect = 4 * stride, 8 * stride, RECT_ASPECT
        else:
            wide_off, tall_off, aspect = 0, 0, 1
    else:
        flat = _free_u8(occ).reshape(-1)
        stride = wide_off = tall_off = 0
        aspect = 1
    P = np.ascontiguousarray(P)
    return _cast_kernel(flat, stride, wide_off, tall_off, aspect, H, W, float(org[0]), float(org[1]), res, P,
                        np.cos(A), np.sin(A), rmax, out)
