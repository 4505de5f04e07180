"""Copy-on-write tiled occupancy maps shared between the particles of a Rao-Blackwellized filter.

Every particle of grid SLAM carries its own map (Grisetti, Stachniss & Burgard, IEEE T-RO 23(1), 2007,
sec. III), but after resampling most of those maps are identical: the children of one parent differ
only in the cells seen since.  GMapping keeps each map as a two-level array of reference-counted
patches (``HierarchicalArray2D`` with ``autoptr`` cells); this module does the same with flat arrays
that numba kernels can work on:

* a **tile pool** ``cells (C, T, T, 4)`` of ``int16``: ``C`` tiles of ``T x T`` cells (``T = 2**bits``,
  64 by default, 32 KiB a tile), each cell holding ``hits`` and ``visits`` counts (the occupancy
  frequency ``hits / visits`` of the counting / "reflection" model used by GMapping), the mean of the
  beam end points that hit it (``mean``: two ``int8`` in units of ``resolution / 256`` from the cell
  centre, packed in one ``int16``, as GMapping's ``PointAccumulator``), and ``near``, the offset to the
  nearest occupied cell within ``radius`` cells (two packed ``int8``, :data:`NEAR_NONE_PACKED` when
  there is none) -- a truncated nearest-neighbour field that gives the scan matcher its
  correspondence in O(1).  The four values of a cell share a cache line;
* per particle a **tile table** ``(N, TY, TX)`` of tile ids into the pool (``-1``: never observed);
* **reference counts** per tile.  Resampling copies tables only (:meth:`TileMaps.resample`, a few
  kilobytes per particle); the first write of a particle into a tile whose count is above one copies
  that tile (copy on write), so a scan costs each particle only the tiles it touches.

Cells live on one global lattice: cell ``(ix, iy) = (floor(x / res), floor(y / res))``, tile
``(ix >> bits, iy >> bits)``; a table covers the tiles ``[tx0, tx0 + TX) x [ty0, ty0 + TY)`` and grows
(:meth:`TileMaps.ensure_extent`) when the robot reaches beyond it.

A cell is **occupied** when ``hits > 0`` and ``hits >= occ_thresh * visits``, **free** when it has been
visited otherwise, **unknown** while ``visits == 0``.  Scan insertion (:func:`_insert_scan`) traces
each beam with Bresenham's line algorithm: every cell before the end point gets a visit, the end cell
of a hit a visit and a hit (and moves its mean); cells whose state flips update the ``near`` field
around them (a new occupied cell lowers ``near`` within ``radius``; a cell that became free makes the
cells that pointed at it search again).

Memory: the pool is allocated once with ``np.zeros``, whose pages the operating system commits only
when first written, and freed tiles are reused last-in first-out, so the resident size follows the
number of live tiles.  When the pool runs out it grows by half.

Kernels are numba-compiled pure functions over the arrays; they never draw random numbers.
"""

from __future__ import annotations

import math
import mmap
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["NEAR_NONE", "MapStats", "TileMaps"]

#: ``near[..., 0]`` of a cell with no occupied cell within the radius.
NEAR_NONE = -128
#: Sub-cell mean units per cell.
MEAN_SCALE = 256.0


# ------------------------------------------------------------------------------------------------
# cell layout: cells[t, ly, lx, :] = (hits, visits, mean, near), int16; mean and near pack two int8
# ------------------------------------------------------------------------------------------------

HITS, VISITS, MEAN, NEAR = 0, 1, 2, 3


@njit(cache=True, error_model="numpy", inline="always")
def pack2(a, b):  # pragma: no cover - compiled
    """Two int8 values in one int16 (``a`` high byte, ``b`` low byte)."""
    v = ((a & 0xFF) << 8) | (b & 0xFF)
    return np.int16(v - 65536 if v >= 32768 else v)


@njit(cache=True, error_model="numpy", inline="always")
def unpack2(v):  # pragma: no cover - compiled
    """Inverse of :func:`pack2`."""
    v = int(v)
    a = v >> 8
    b = ((v & 0xFF) ^ 0x80) - 0x80
    return a, b


#: packed ``near`` of a cell with no occupied cell within the radius (``dx = NEAR_NONE``, ``dy = 0``)
NEAR_NONE_PACKED = -32768
_INT16_MAX = 32767


# ------------------------------------------------------------------------------------------------
# kernels: pool management
# ------------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy", inline="always")
def _alloc(refs, free, meta):  # pragma: no cover - compiled
    """Pop a free tile id (or take a fresh one); its count is set to 1.  The caller checked capacity."""
    if meta[0] > 0:
        meta[0] -= 1
        t = free[meta[0]]
    else:
        t = meta[1]
        meta[1] += 1
    refs[t] = 1
    meta[3] += 1
    return t


@njit(cache=True, error_model="numpy", inline="always")
def _release(t, refs, free, meta):  # pragma: no cover - compiled
    refs[t] -= 1
    if refs[t] == 0:
        free[meta[0]] = t
        meta[0] += 1


@njit(cache=True, error_model="numpy")
def _clear_tile(t, cells):  # pragma: no cover - compiled
    """Reset tile ``t`` (zero counts and mean, no near cell): one flat loop over its cells (numba's
    strided slice assignment runs about 5x slower)."""
    c = cells[t].reshape(-1)
    for i in range(0, c.shape[0], 4):
        c[i] = 0
        c[i + 1] = 0
        c[i + 2] = 0
        c[i + 3] = NEAR_NONE_PACKED


@njit(cache=True, error_model="numpy")
def _copy_tile(src, dst, cells):  # pragma: no cover - compiled
    """``cells[dst] = cells[src]`` as one flat loop (vectorised; numba's sub-array assignment is about
    5x slower)."""
    a = cells[dst].reshape(-1)
    b = cells[src].reshape(-1)
    for i in range(a.shape[0]):
        a[i] = b[i]


@njit(cache=True, error_model="numpy", inline="always")
def _lookup(table, p, ix, iy, tx0, ty0, bits):  # pragma: no cover - compiled
    """Tile id holding cell ``(ix, iy)`` in particle ``p``'s map, -1 if none (or outside the table)."""
    ty = (iy >> bits) - ty0
    tx = (ix >> bits) - tx0
    if ty < 0 or tx < 0 or ty >= table.shape[1] or tx >= table.shape[2]:
        return -1
    return table[p, ty, tx]


@njit(cache=True, error_model="numpy", inline="always")
def _writable(table, p, ix, iy, tx0, ty0, bits, cells, refs, free, meta):  # pragma: no cover - compiled
    """Tile id of cell ``(ix, iy)`` that particle ``p`` may write: allocated if missing, copied if shared.

    Returns -1 when the cell is outside the table (the caller skips it)."""
    ty = (iy >> bits) - ty0
    tx = (ix >> bits) - tx0
    if ty < 0 or tx < 0 or ty >= table.shape[1] or tx >= table.shape[2]:
        return -1
    t = table[p, ty, tx]
    if t < 0:
        t = _alloc(refs, free, meta)
        _clear_tile(t, cells)
        table[p, ty, tx] = t
    elif refs[t] > 1:
        n = _alloc(refs, free, meta)
        _copy_tile(t, n, cells)
        refs[t] -= 1
        table[p, ty, tx] = n
        meta[2] += 1
        t = n
    return t


@njit(cache=True, error_model="numpy")
def _make_writable(table, p, ix, iy, tx0, ty0, bits, cells, refs, free, meta):  # pragma: no cover - compiled
    """:func:`_writable` as a real call, for the slow path (tile missing or shared) of the hot loops.

    The hot loops read ``table`` and ``refs`` themselves and call this only when the tile must be
    allocated or copied: every inlined use of a helper that takes arrays costs numba a pair of atomic
    reference-count updates per array (``NRT_incref`` / ``NRT_decref``), which took about a third of the
    map-update time when the tile look-up of every traced cell went through the inlined :func:`_writable`."""
    return _writable(table, p, ix, iy, tx0, ty0, bits, cells, refs, free, meta)


@njit(cache=True, error_model="numpy", inline="always")
def _occupied_at(table, p, ix, iy, tx0, ty0, bits, cells, occ_thresh):  # pragma: no cover - compiled
    t = _lookup(table, p, ix, iy, tx0, ty0, bits)
    if t < 0:
        return False
    m = (1 << bits) - 1
    h = cells[t, iy & m, ix & m, HITS]
    return h > 0 and h >= occ_thresh * cells[t, iy & m, ix & m, VISITS]


# ------------------------------------------------------------------------------------------------
# kernels: scan insertion and the nearest-occupied field
# ------------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _nearest_search(table, p, qx, qy, tx0, ty0, bits, cells, occ_thresh, radius):  # pragma: no cover
    """Offset ``(dx, dy)`` to the nearest occupied cell within ``radius`` of ``(qx, qy)`` (exhaustive;
    ties go to the first in row order); ``(NEAR_NONE, 0)`` if none."""
    best = radius * radius + 1
    bx = NEAR_NONE
    by = 0
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            d2 = dx * dx + dy * dy
            if d2 < best and _occupied_at(table, p, qx + dx, qy + dy, tx0, ty0, bits, cells, occ_thresh):
                best = d2
                bx = dx
                by = dy
    return bx, by


@njit(cache=True, error_model="numpy")
def _update_near(
    table, p, buf, n, tx0, ty0, bits, cells, refs, free, meta, occ_thresh, radius
):  # pragma: no cover
    """Repair the ``near`` field after the cells in ``buf[:n]`` changed state.

    ``buf`` rows are ``(ix, iy, kind)`` in the order the changes happened (kind 0: became free, 1: became
    occupied); a cell may appear several times.  Only cells whose state at the end differs from the
    state before the first change count.  Cells that became free go first: the cells whose ``near``
    pointed at them search the occupied cells within ``2 radius`` again; then the new occupied cells
    lower ``near`` within ``radius``."""
    if n == 0:
        return
    m = (1 << bits) - 1
    TY = table.shape[1]
    TX = table.shape[2]
    r2 = radius * radius
    off = np.int64(1) << 30
    key = np.empty(n, dtype=np.int64)
    for k in range(n):
        key[k] = (buf[k, 0] + off) * (off * 2) + (buf[k, 1] + off)
    order = np.argsort(key, kind="mergesort")  # stable: the first change of each cell comes first
    change = np.empty((n, 2), dtype=np.int64)
    kinds = np.empty(n, dtype=np.int64)
    nc = 0
    k = 0
    while k < n:
        first = order[k]
        j = k + 1
        while j < n and key[order[j]] == key[first]:
            j += 1
        cx = buf[first, 0]
        cy = buf[first, 1]
        was = buf[first, 2] == 0  # the first change was to free: it was occupied before
        now = False
        ty = (cy >> bits) - ty0
        tx = (cx >> bits) - tx0
        if ty >= 0 and tx >= 0 and ty < TY and tx < TX:
            t = table[p, ty, tx]
            if t >= 0:
                h = cells[t, cy & m, cx & m, HITS]
                now = h > 0 and h >= occ_thresh * cells[t, cy & m, cx & m, VISITS]
        if was != now:
            change[nc, 0] = cx
            change[nc, 1] = cy
            kinds[nc] = 1 if now else 0
            meta[4 if now else 5] += 1
            nc += 1
        k = j
    # cells that became free: re-search their dependants among the occupied cells near them
    R2 = 2 * radius
    cand = np.empty(((2 * R2 + 1) * (2 * R2 + 1), 2), dtype=np.int64)
    for k in range(nc):
        if kinds[k] != 0:
            continue
        cx = change[k, 0]
        cy = change[k, 1]
        nd = -1  # candidates gathered lazily, once a dependant is found
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                if dx * dx + dy * dy > r2:
                    continue
                qx = cx + dx
                qy = cy + dy
                ty = (qy >> bits) - ty0
                tx = (qx >> bits) - tx0
                if ty < 0 or tx < 0 or ty >= TY or tx >= TX:
                    continue
                t = table[p, ty, tx]
                if t < 0 or cells[t, qy & m, qx & m, NEAR] != pack2(-dx, -dy):
                    continue
                if nd < 0:
                    nd = _gather_occupied(table, p, cx, cy, R2, tx0, ty0, bits, cells, occ_thresh, cand)
                best = r2 + 1
                packed = NEAR_NONE_PACKED
                for i in range(nd):
                    ox = cand[i, 0] - qx
                    oy = cand[i, 1] - qy
                    d2 = ox * ox + oy * oy
                    if d2 < best:
                        best = d2
                        packed = pack2(ox, oy)
                # set near(q) = packed if it differs (t is q's tile, observed)
                if cells[t, qy & m, qx & m, NEAR] != packed:
                    if refs[t] > 1:
                        t = _make_writable(table, p, qx, qy, tx0, ty0, bits, cells, refs, free, meta)
                    cells[t, qy & m, qx & m, NEAR] = packed
    for k in range(nc):
        if kinds[k] != 1:
            continue
        _propagate(table, p, change[k, 0], change[k, 1], tx0, ty0, bits, cells, refs, free, meta, radius)


@njit(cache=True, error_model="numpy")
def _gather_occupied(
    table, p, cx, cy, r, tx0, ty0, bits, cells, occ_thresh, out
):  # pragma: no cover - compiled
    """Write the occupied cells of the square ``|dx|, |dy| <= r`` around ``(cx, cy)`` to ``out``; count."""
    m = (1 << bits) - 1
    T = 1 << bits
    TY = table.shape[1]
    TX = table.shape[2]
    nd = 0
    for qy in range(cy - r, cy + r + 1):
        ty = (qy >> bits) - ty0
        if ty < 0 or ty >= TY:
            continue
        ly = qy & m
        qx = cx - r
        while qx <= cx + r:
            seg_end = min(cx + r, ((qx >> bits) + 1) * T - 1)
            tx = (qx >> bits) - tx0
            if tx >= 0 and tx < TX:
                t = table[p, ty, tx]
                if t >= 0:
                    for x in range(qx, seg_end + 1):
                        h = cells[t, ly, x & m, HITS]
                        if h > 0 and h >= occ_thresh * cells[t, ly, x & m, VISITS]:
                            out[nd, 0] = x
                            out[nd, 1] = qy
                            nd += 1
            qx = seg_end + 1
    return nd


@njit(cache=True, error_model="numpy")
def _propagate(
    table, p, cx, cy, tx0, ty0, bits, cells, refs, free, meta, radius
):  # pragma: no cover - compiled
    """The occupied cell ``(cx, cy)`` lowers ``near`` of the cells within ``radius``: row by row, one
    tile look-up per run of cells in a tile, the tile made writable only when a value changes."""
    m = (1 << bits) - 1
    T = 1 << bits
    r2 = radius * radius
    TY = table.shape[1]
    TX = table.shape[2]
    for dy in range(-radius, radius + 1):
        qy = cy + dy
        ty = (qy >> bits) - ty0
        if ty < 0 or ty >= TY:
            continue
        w = int(math.sqrt(r2 - dy * dy))
        qx = cx - w
        x_end = cx + w
        ly = qy & m
        while qx <= x_end:
            tx = (qx >> bits) - tx0
            seg_end = min(x_end, ((qx >> bits) + 1) * T - 1)
            if tx < 0 or tx >= TX:
                qx = seg_end + 1
                continue
            t = table[p, ty, tx]
            writable = t >= 0 and refs[t] == 1
            for x in range(qx, seg_end + 1):
                dx = x - cx
                d2 = dx * dx + dy * dy
                if t >= 0:
                    v = np.int64(cells[t, ly, x & m, NEAR])
                    if v != NEAR_NONE_PACKED:
                        ox = v >> 8
                        oy = ((v & 0xFF) ^ 0x80) - 0x80
                        if ox * ox + oy * oy <= d2:
                            continue
                if not writable:
                    t = _make_writable(table, p, x, qy, tx0, ty0, bits, cells, refs, free, meta)
                    writable = True
                cells[t, ly, x & m, NEAR] = pack2(-dx, -dy)
            qx = seg_end + 1


@njit(cache=True, error_model="numpy")
def _insert_scan(
    table,
    p,
    tx0,
    ty0,
    bits,
    inv_res,
    cells,
    refs,
    free,
    meta,
    lx0,
    ly0,
    ex,
    ey,
    is_hit,
    occ_thresh,
    radius,
    buf,
):  # pragma: no cover - compiled
    """Insert one scan into particle ``p``'s map.

    ``(lx0, ly0)`` is the laser position in the world, ``ex, ey (B,)`` the beam end points in the world,
    ``is_hit (B,)`` whether a beam ends on an obstacle (else it only clears free space up to its end).
    Returns the change buffer (grown if it was too small)."""
    m = (1 << bits) - 1
    x0 = int(math.floor(lx0 * inv_res))
    y0 = int(math.floor(ly0 * inv_res))
    # every traversed cell may change state once: size the change buffer before tracing
    total = 0
    for b in range(ex.shape[0]):
        total += (
            max(abs(int(math.floor(ex[b] * inv_res)) - x0), abs(int(math.floor(ey[b] * inv_res)) - y0)) + 1
        )
    if buf.shape[0] < total:
        buf = np.empty((max(total, 2 * buf.shape[0]), 3), dtype=np.int64)
    n = 0
    TY = table.shape[1]
    TX = table.shape[2]
    for b in range(ex.shape[0]):
        fx = ex[b] * inv_res
        fy = ey[b] * inv_res
        x1 = int(math.floor(fx))
        y1 = int(math.floor(fy))
        # Bresenham from (x0, y0) to (x1, y1); every cell but the last is passed through
        dx = abs(x1 - x0)
        dy = -abs(y1 - y0)
        sx = 1 if x0 < x1 else -1
        sy = 1 if y0 < y1 else -1
        err = dx + dy
        x = x0
        y = y0
        ctx = -(1 << 62)
        cty = 0
        t = -1
        while x != x1 or y != y1:
            if (x >> bits) != ctx or (y >> bits) != cty:
                ctx = x >> bits
                cty = y >> bits
                t = -1
                tyy = cty - ty0
                txx = ctx - tx0
                if tyy >= 0 and txx >= 0 and tyy < TY and txx < TX:
                    t = table[p, tyy, txx]
                    if t < 0 or refs[t] > 1:
                        t = _make_writable(table, p, x, y, tx0, ty0, bits, cells, refs, free, meta)
            if t >= 0:
                lx = x & m
                ly = y & m
                h = cells[t, ly, lx, HITS]
                v = cells[t, ly, lx, VISITS]
                if v == _INT16_MAX:
                    h = h // 2
                    v = v // 2
                    cells[t, ly, lx, HITS] = h
                v += 1
                cells[t, ly, lx, VISITS] = v
                if h > 0 and h >= occ_thresh * (v - 1) and h < occ_thresh * v:
                    buf[n, 0] = x
                    buf[n, 1] = y
                    buf[n, 2] = 0
                    n += 1
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += sx
            if e2 <= dx:
                err += dx
                y += sy
        t = -1
        tyy = (y1 >> bits) - ty0
        txx = (x1 >> bits) - tx0
        if tyy >= 0 and txx >= 0 and tyy < TY and txx < TX:
            t = table[p, tyy, txx]
            if t < 0 or refs[t] > 1:
                t = _make_writable(table, p, x1, y1, tx0, ty0, bits, cells, refs, free, meta)
        if t < 0:
            continue
        lx = x1 & m
        ly = y1 & m
        h = cells[t, ly, lx, HITS]
        v = cells[t, ly, lx, VISITS]
        was = h > 0 and h >= occ_thresh * v
        if v == _INT16_MAX:
            h = h // 2
            v = v // 2
        v += 1
        if is_hit[b]:
            h += 1
            ox = min(max((fx - x1 - 0.5) * MEAN_SCALE, -128.0), 127.0)
            oy = min(max((fy - y1 - 0.5) * MEAN_SCALE, -128.0), 127.0)
            mx, my = unpack2(cells[t, ly, lx, MEAN])
            nx = int(min(max(round(mx + (ox - mx) / h), -128.0), 127.0))
            ny = int(min(max(round(my + (oy - my) / h), -128.0), 127.0))
            cells[t, ly, lx, MEAN] = pack2(nx, ny)
        cells[t, ly, lx, HITS] = h
        cells[t, ly, lx, VISITS] = v
        now = h > 0 and h >= occ_thresh * v
        if was != now:
            buf[n, 0] = x1
            buf[n, 1] = y1
            buf[n, 2] = 1 if now else 0
            n += 1
    _update_near(table, p, buf, n, tx0, ty0, bits, cells, refs, free, meta, occ_thresh, radius)
    return buf


@njit(cache=True, error_model="numpy")
def _insert_many(
    table,
    particles,
    start,
    tx0,
    ty0,
    bits,
    inv_res,
    cells,
    refs,
    free,
    meta,
    laser_xy,
    ex,
    ey,
    is_hit,
    occ_thresh,
    radius,
    need,
):  # pragma: no cover - compiled
    """Insert a scan into the maps of ``particles[start:]``; ``laser_xy (P, 2)``, ``ex, ey (P, B)``.

    Before each particle checks that ``need`` tiles are available; if not, returns the position to
    resume from (the caller grows the pool), else -1."""
    cap = refs.shape[0]
    buf = np.empty((4096, 3), dtype=np.int64)
    for k in range(start, particles.shape[0]):
        if meta[0] + cap - meta[1] < need:
            return k
        buf = _insert_scan(
            table,
            particles[k],
            tx0,
            ty0,
            bits,
            inv_res,
            cells,
            refs,
            free,
            meta,
            laser_xy[k, 0],
            laser_xy[k, 1],
            ex[k],
            ey[k],
            is_hit,
            occ_thresh,
            radius,
            buf,
        )
    return -1


@njit(cache=True, error_model="numpy")
def _resample_tables(table, idx, refs, free, meta):  # pragma: no cover - compiled
    """New tables ``table[idx]`` with the reference counts moved accordingly."""
    n_new = idx.shape[0]
    TY = table.shape[1]
    TX = table.shape[2]
    out = np.empty((n_new, TY, TX), dtype=np.int32)
    for i in range(n_new):
        src = idx[i]
        for y in range(TY):
            for x in range(TX):
                t = table[src, y, x]
                out[i, y, x] = t
                if t >= 0:
                    refs[t] += 1
    for j in range(table.shape[0]):
        for y in range(TY):
            for x in range(TX):
                t = table[j, y, x]
                if t >= 0:
                    _release(t, refs, free, meta)
    return out


@njit(cache=True, error_model="numpy")
def _dense(table, p, bits, cells, y_lo, y_hi, x_lo, x_hi):  # pragma: no cover - compiled
    """Cells ``(H, W, 4)`` of the tile rectangle ``[y_lo, y_hi) x [x_lo, x_hi)`` of table ``p``
    (unobserved tiles: zeros, near ``NEAR_NONE_PACKED``)."""
    T = 1 << bits
    H = (y_hi - y_lo) * T
    W = (x_hi - x_lo) * T
    out = np.zeros((H, W, 4), dtype=np.int16)
    out[:, :, NEAR] = NEAR_NONE_PACKED
    for ty in range(y_lo, y_hi):
        for tx in range(x_lo, x_hi):
            t = table[p, ty, tx]
            if t < 0:
                continue
            r0 = (ty - y_lo) * T
            c0 = (tx - x_lo) * T
            out[r0 : r0 + T, c0 : c0 + T] = cells[t]
    return out


# ------------------------------------------------------------------------------------------------
# Python side
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapStats:
    """Memory statistics of a :class:`TileMaps`.

    Attributes
    ----------
    live_tiles : int
        Tiles with a positive reference count.
    table_refs : int
        Tile references summed over all particles' tables (what unshared maps would hold).
    shared_tiles : int
        Live tiles referenced by more than one particle.
    capacity : int
        Tiles the pool can hold without growing.
    high_water : int
        Tiles ever touched (resident pool pages are about ``high_water * tile_bytes``).
    tile_bytes : int
        Bytes per tile.
    copies : int
        Copy-on-write tile copies so far.
    allocations : int
        Tile allocations (new or copied) so far.
    """

    live_tiles: int
    table_refs: int
    shared_tiles: int
    capacity: int
    high_water: int
    tile_bytes: int
    copies: int
    allocations: int

    @property
    def live_bytes(self) -> int:
        return self.live_tiles * self.tile_bytes

    @property
    def sharing(self) -> float:
        """``table_refs / live_tiles``: how many particles share a tile on average."""
        return self.table_refs / self.live_tiles if self.live_tiles else 0.0


class TileMaps:
    """The maps of ``N`` particles as copy-on-write tiles in one pool.

    Parameters
    ----------
    n_particles : int
    resolution : float
        Cell size in metres.
    bits : int
        Tiles are ``2**bits`` cells square (4..8).
    radius : int
        Radius in cells of the nearest-occupied field (1..16).
    occ_thresh : float
        A cell is occupied when ``hits >= occ_thresh * visits`` (and ``hits > 0``), in (0, 1].
    capacity : int, optional
        Initial pool size in tiles (default: 1 GiB of address space; pages are committed on first
        write, and the pool grows by half when full).

    Attributes
    ----------
    table : ndarray of int32, shape (N, TY, TX)
        Tile ids per particle (``-1``: unobserved).
    tx0, ty0 : int
        Global tile coordinates of ``table[:, 0, 0]``.
    """

    def __init__(
        self,
        n_particles: int,
        resolution: float,
        *,
        bits: int = 6,
        radius: int = 4,
        occ_thresh: float = 0.25,
        capacity: int | None = None,
    ) -> None:
        if isinstance(n_particles, bool) or not isinstance(n_particles, int | np.integer) or n_particles < 1:
            raise ValueError(f"n_particles: expected a positive integer, got {n_particles!r}")
        if not (isinstance(resolution, int | float) and math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution: expected a positive number of metres, got {resolution!r}")
        if not isinstance(bits, int | np.integer) or not 4 <= bits <= 8:
            raise ValueError(f"bits: expected an integer in 4..8, got {bits!r}")
        if not isinstance(radius, int | np.integer) or not 1 <= radius <= 16:
            raise ValueError(f"radius: expected an integer in 1..16, got {radius!r}")
        if not 0.0 < occ_thresh <= 1.0:
            raise ValueError(f"occ_thresh: expected a number in (0, 1], got {occ_thresh!r}")
        self.n = int(n_particles)
        self.resolution = float(resolution)
        self.inv_res = 1.0 / self.resolution
        self.bits = int(bits)
        self.T = 1 << self.bits
        self.radius = int(radius)
        self.occ_thresh = float(occ_thresh)
        self.tile_bytes = self.T * self.T * 8  # four int16 per cell
        if capacity is None:
            capacity = max(64, (1 << 30) // self.tile_bytes)
        if capacity < 1:
            raise ValueError(f"capacity: expected a positive number of tiles, got {capacity!r}")
        self._alloc_pool(int(capacity))
        self.table = np.full((self.n, 1, 1), -1, dtype=np.int32)
        self.tx0 = 0
        self.ty0 = 0
        self._has_extent = False

    # -------------------------------------------------------------------------------- pool
    def _alloc_pool(self, capacity: int) -> None:
        #: the pool: ``cells[t, ly, lx] = (hits, visits, mean, near)``, int16, mean/near two packed int8
        self.cells = _zeros_lazy((capacity, self.T, self.T, 4), np.int16)
        self.refs = np.zeros(capacity, dtype=np.int32)
        self.free = np.zeros(capacity, dtype=np.int32)
        #: [free count, high water, copies, allocations, cells that became occupied, ... free]
        self.meta = np.zeros(6, dtype=np.int64)

    @property
    def capacity(self) -> int:
        return int(self.refs.shape[0])

    def _grow_pool(self, need: int) -> None:
        old = self.capacity
        new = max(old + need, old + old // 2)
        hw = int(self.meta[1])
        for name in ("cells", "refs", "free"):
            a = getattr(self, name)
            b = _zeros_lazy((new,) + a.shape[1:], a.dtype)
            if name == "free":
                b[: int(self.meta[0])] = a[: int(self.meta[0])]
            else:
                b[:hw] = a[:hw]
            setattr(self, name, b)

    # -------------------------------------------------------------------------------- extent
    def ensure_extent(self, xmin: float, ymin: float, xmax: float, ymax: float) -> None:
        """Grow the tables so that the world box ``[xmin, xmax] x [ymin, ymax]`` (metres) is covered,
        with the nearest-field radius as margin.  Growth adds at least a quarter of the size."""
        for v, name in ((xmin, "xmin"), (ymin, "ymin"), (xmax, "xmax"), (ymax, "ymax")):
            if not math.isfinite(v):
                raise ValueError(f"ensure_extent: {name} must be finite, got {v}")
        if xmax < xmin or ymax < ymin:
            raise ValueError(f"ensure_extent: empty box [{xmin}, {xmax}] x [{ymin}, {ymax}]")
        margin = (self.radius + 2) * self.resolution
        need_x0 = math.floor((xmin - margin) * self.inv_res) >> self.bits
        need_y0 = math.floor((ymin - margin) * self.inv_res) >> self.bits
        need_x1 = (math.floor((xmax + margin) * self.inv_res) >> self.bits) + 1
        need_y1 = (math.floor((ymax + margin) * self.inv_res) >> self.bits) + 1
        _, TY, TX = self.table.shape
        cur_x1 = self.tx0 + TX
        cur_y1 = self.ty0 + TY
        empty = not self._has_extent
        if empty:
            x0, y0, x1, y1 = need_x0, need_y0, need_x1, need_y1
        else:
            if need_x0 >= self.tx0 and need_y0 >= self.ty0 and need_x1 <= cur_x1 and need_y1 <= cur_y1:
                return
            gx = max(TX // 4, 2)
            gy = max(TY // 4, 2)
            x0 = min(self.tx0, need_x0 - (gx if need_x0 < self.tx0 else 0))
            y0 = min(self.ty0, need_y0 - (gy if need_y0 < self.ty0 else 0))
            x1 = max(cur_x1, need_x1 + (gx if need_x1 > cur_x1 else 0))
            y1 = max(cur_y1, need_y1 + (gy if need_y1 > cur_y1 else 0))
        new = np.full((self.n, y1 - y0, x1 - x0), -1, dtype=np.int32)
        if not empty:
            new[:, self.ty0 - y0 : self.ty0 - y0 + TY, self.tx0 - x0 : self.tx0 - x0 + TX] = self.table
        self.table = new
        self.tx0, self.ty0 = int(x0), int(y0)
        self._has_extent = True

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """World box ``(xmin, ymin, xmax, ymax)`` covered by the tables."""
        s = self.T * self.resolution
        _, TY, TX = self.table.shape
        return (self.tx0 * s, self.ty0 * s, (self.tx0 + TX) * s, (self.ty0 + TY) * s)

    # -------------------------------------------------------------------------------- updates
    def insert(
        self,
        laser_poses: ArrayLike,
        ranges: ArrayLike,
        angles: ArrayLike,
        is_hit: ArrayLike,
        particles: ArrayLike | None = None,
    ) -> None:
        """Insert one scan into the maps of some particles.

        Parameters
        ----------
        laser_poses : array_like, shape (P, 3)
            Laser pose in the world for each particle in ``particles``.
        ranges : array_like, shape (B,)
            Beam lengths to trace (already capped at the usable range).
        angles : array_like, shape (B,)
            Beam angles in the laser frame.
        is_hit : array_like of bool, shape (B,)
            Whether a beam ends on an obstacle; otherwise it only clears the cells up to its end.
        particles : array_like of int, shape (P,), optional
            Which particles (default all, ``P = N``).
        """
        lp = np.ascontiguousarray(laser_poses, dtype=np.float64)
        r = np.ascontiguousarray(ranges, dtype=np.float64)
        a = np.ascontiguousarray(angles, dtype=np.float64)
        hit = np.ascontiguousarray(is_hit, dtype=np.bool_)
        idx = (
            np.arange(self.n, dtype=np.int64)
            if particles is None
            else np.ascontiguousarray(particles, dtype=np.int64)
        )
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= self.n)):
            raise ValueError(f"particles: expected indices in [0, {self.n}), got {idx}")
        if lp.shape != (idx.shape[0], 3):
            raise ValueError(f"laser_poses: expected shape ({idx.shape[0]}, 3), got {lp.shape}")
        if r.ndim != 1 or a.shape != r.shape or hit.shape != r.shape:
            raise ValueError(
                f"ranges {r.shape}, angles {a.shape} and is_hit {hit.shape} must all have shape (B,)"
            )
        if not (np.all(np.isfinite(r)) and np.all(r >= 0) and np.all(np.isfinite(lp))):
            raise ValueError("ranges must be finite and >= 0, laser_poses finite")
        th = lp[:, 2:3] + a[None, :]
        ex = lp[:, 0:1] + r[None, :] * np.cos(th)
        ey = lp[:, 1:2] + r[None, :] * np.sin(th)
        if ex.size:
            self.ensure_extent(
                float(min(ex.min(), lp[:, 0].min())),
                float(min(ey.min(), lp[:, 1].min())),
                float(max(ex.max(), lp[:, 0].max())),
                float(max(ey.max(), lp[:, 1].max())),
            )
        # tiles one particle may need: those of the scan's bounding box (plus the field margin)
        span = (self.radius + 2) * self.resolution
        w = (ex.max(axis=1) - ex.min(axis=1)).max(initial=0.0) + 2 * span if ex.size else 0.0
        h = (ey.max(axis=1) - ey.min(axis=1)).max(initial=0.0) + 2 * span if ey.size else 0.0
        ts = self.T * self.resolution
        need = int((math.ceil(w / ts) + 1) * (math.ceil(h / ts) + 1))
        start = 0
        while True:
            start = _insert_many(
                self.table, idx, start, self.tx0, self.ty0, self.bits, self.inv_res, self.cells, self.refs,
                self.free, self.meta, np.ascontiguousarray(lp[:, :2]), ex, ey, hit, self.occ_thresh,
                self.radius, need,
            )  # fmt: skip
            if start < 0:
                break
            self._grow_pool(need)

    def resample(self, indices: ArrayLike) -> None:
        """Replace the maps by those of ``indices (N,)`` (ancestors after resampling); no tile is copied."""
        idx = np.ascontiguousarray(indices, dtype=np.int64)
        if idx.shape != (self.n,):
            raise ValueError(f"indices: expected shape ({self.n},), got {idx.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise ValueError(f"indices: expected values in [0, {self.n})")
        if np.array_equal(idx, np.arange(self.n)):
            return
        self.table = _resample_tables(self.table, idx, self.refs, self.free, self.meta)

    # -------------------------------------------------------------------------------- reading
    def stats(self) -> MapStats:
        """Tile counts (live, shared, referenced) and pool figures."""
        refs_t = self.table[self.table >= 0]
        live = int(np.count_nonzero(self.refs[: int(self.meta[1])] > 0))
        shared = int(np.count_nonzero(self.refs[: int(self.meta[1])] > 1))
        return MapStats(
            live_tiles=live,
            table_refs=int(refs_t.size),
            shared_tiles=shared,
            capacity=self.capacity,
            high_water=int(self.meta[1]),
            tile_bytes=self.tile_bytes,
            copies=int(self.meta[2]),
            allocations=int(self.meta[3]),
        )

    def tile_ids(self, particle: int) -> NDArray[np.int32]:
        """Tile ids of one particle's map, ``(TY, TX)`` (-1 where unobserved); a copy."""
        self._check_particle(particle)
        return self.table[particle].copy()

    def _check_particle(self, particle: int) -> int:
        if (
            isinstance(particle, bool)
            or not isinstance(particle, int | np.integer)
            or not 0 <= particle < self.n
        ):
            raise ValueError(f"particle: expected an integer in [0, {self.n}), got {particle!r}")
        return int(particle)

    def cells_dense(self, particle: int) -> tuple[NDArray[np.int16], tuple[float, float]]:
        """The raw cells ``(H, W, 4)`` (``hits, visits, mean, near``; row = y) of the bounding box of one
        particle's observed tiles, and the world position of the outer corner of cell ``[0, 0]``."""
        p = self._check_particle(particle)
        tab = self.table[p]
        ys, xs = np.nonzero(tab >= 0)
        s = self.T * self.resolution
        if ys.size == 0:
            return np.zeros((0, 0, 4), dtype=np.int16), (self.tx0 * s, self.ty0 * s)
        y_lo, y_hi, x_lo, x_hi = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
        out = _dense(self.table, p, self.bits, self.cells, y_lo, y_hi, x_lo, x_hi)
        return out, ((self.tx0 + x_lo) * s, (self.ty0 + y_lo) * s)

    def counts(self, particle: int) -> tuple[NDArray[np.int16], NDArray[np.int16], tuple[float, float]]:
        """Dense ``hits`` and ``visits`` ``(H, W)`` (row = y) of one particle's observed tiles.

        Returns
        -------
        hits, visits : ndarray of int16, shape (H, W)
        origin : (float, float)
            World position of the outer corner of cell ``[0, 0]``.
        """
        c, origin = self.cells_dense(particle)
        return c[..., HITS].copy(), c[..., VISITS].copy(), origin

    def probability(self, particle: int) -> tuple[NDArray[np.float32], tuple[float, float]]:
        """Occupancy frequency ``hits / visits`` ``(H, W)`` of one particle's map (NaN where unknown)."""
        h, v, origin = self.counts(particle)
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.where(v > 0, h.astype(np.float32) / np.maximum(v, 1).astype(np.float32), np.nan)
        return p.astype(np.float32), origin

    def occupied(self, particle: int) -> tuple[NDArray[np.bool_], tuple[float, float]]:
        """Occupied cells ``(H, W)`` of one particle's map (the matcher's definition)."""
        h, v, origin = self.counts(particle)
        occ = (h > 0) & (h.astype(np.float64) >= self.occ_thresh * v.astype(np.float64))
        return occ, origin

    def hit_points(self, particle: int) -> NDArray[np.float64]:
        """Mean hit points ``(K, 2)`` of the occupied cells of one particle's map (world frame)."""
        c, origin = self.cells_dense(particle)
        h = c[..., HITS].astype(np.float64)
        occ = (h > 0) & (h >= self.occ_thresh * c[..., VISITS])
        iy, ix = np.nonzero(occ)
        mx, my = _unpack_np(c[iy, ix, MEAN])
        x = origin[0] + (ix + 0.5 + mx / MEAN_SCALE) * self.resolution
        y = origin[1] + (iy + 0.5 + my / MEAN_SCALE) * self.resolution
        return np.stack([x, y], axis=1)

    def near_field(self, particle: int) -> tuple[NDArray[np.int64], tuple[float, float]]:
        """The nearest-occupied offsets ``(H, W, 2)`` of one particle's observed tiles (``NEAR_NONE`` in
        ``[..., 0]`` where none is within the radius or the tile is unobserved)."""
        c, origin = self.cells_dense(particle)
        dx, dy = _unpack_np(c[..., NEAR])
        none = c[..., NEAR] == NEAR_NONE_PACKED
        dx[none] = NEAR_NONE
        dy[none] = 0
        return np.stack([dx, dy], axis=-1), origin


def _zeros_lazy(shape: tuple[int, ...], dtype) -> NDArray:
    """Zeros whose pages are committed on first write (anonymous ``mmap``), as transparent huge pages
    where the system offers them (fewer page faults and TLB misses for the tile pool)."""
    nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if nbytes < (1 << 21):
        return np.zeros(shape, dtype=dtype)
    buf = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    advice = getattr(mmap, "MADV_HUGEPAGE", None)
    if advice is not None:
        try:
            buf.madvise(advice)
        except OSError:  # pragma: no cover - kernels without THP
            pass
    return np.frombuffer(buf, dtype=dtype).reshape(shape)


def _unpack_np(v: NDArray[np.int16]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    v = v.astype(np.int64)
    return v >> 8, ((v & 0xFF) ^ 0x80) - 0x80
