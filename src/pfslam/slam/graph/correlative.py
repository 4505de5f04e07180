"""Multi-resolution correlative scan matching (Olson, "Real-time correlative scan matching", ICRA 2009).

A scan is matched against a *look-up table*: a grid over the reference points (a local submap) whose
cells hold ``exp(-d² / 2σ²)``, ``d`` the distance from the cell centre to the nearest reference point
(an end-point model, Thrun et al., *Probabilistic Robotics*, sec. 6.4), zero beyond ``3σ``.  The score
of a pose is the mean of the table over the scan's end points placed by that pose, in ``[0, 1]``.

Every pose of a window ``(θ, x, y)`` is searched (angles ``δθ`` apart, translations one cell apart)
exactly by branch and bound over a pyramid of tables: level ``h`` holds, in cell ``(i, j)``, the
largest fine value of the ``2^h × 2^h`` block starting there, so a level-``h`` score bounds the score of
every translation of that block (Olson 2009, sec. IV, with his two levels generalized to several as in
Hess, Kohler, Rapp & Andor, "Real-time loop closure in 2D LIDAR SLAM", ICRA 2016, sec. V.C).  The
top-level nodes are scored and sorted, and a depth-first search splits the best node first into its
four children, pruning every node whose bound is no better than the best full-resolution score found.

The same search gives a uniqueness test: the best score among poses farther than a given distance
(or angle) from the best one, found by the same bound; a match whose second mode scores nearly as high
(a corridor, a symmetric room) is ambiguous.  (:func:`_bnb` is Olson's plain two-level search, kept as
a reference for the tests.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["LookupTable", "MatchResult", "build_lookup_table", "correlative_match"]


@dataclass(frozen=True)
class LookupTable:
    """Fine and low-resolution score tables of a set of reference points.

    Attributes
    ----------
    fine : ndarray of float32, shape (H, W)
        ``exp(-d² / 2σ²)`` per cell (0 beyond ``3σ``), ``[iy, ix]`` as :class:`pfslam.maps.OccupancyGrid`.
    coarse : ndarray of float32, shape (H, W)
        ``coarse[iy, ix] = max fine[iy : iy + step, ix : ix + step]`` (the top of ``pyramid``).
    origin : ndarray, shape (2,)
        World position of the outer corner of cell ``(0, 0)``.
    resolution : float
        Cell size [m].
    step : int
        Block size of the low-resolution table (cells, a power of two).
    pyramid : ndarray of float32, shape (L + 1, H, W)
        ``pyramid[h][iy, ix] = max fine[iy : iy + 2**h, ix : ix + 2**h]`` for ``h = 0 .. L``,
        ``2**L`` the largest power of two ``<= step`` (the tables of the multi-level search).
    """

    fine: NDArray[np.float32]
    coarse: NDArray[np.float32]
    origin: Array
    resolution: float
    step: int
    pyramid: NDArray[np.float32]


@dataclass(frozen=True)
class MatchResult:
    """Outcome of :func:`correlative_match`.

    Attributes
    ----------
    pose : ndarray, shape (3,)
        Best pose of the scan in the table's frame.
    score : float
        Its score (mean table value over the scan's points, ``[0, 1]``).
    second : float
        Best score at least ``unique_distance`` (or ``unique_angle``) away from ``pose``; 0 if none.
    evaluated : int
        Fine poses scored.
    """

    pose: Array
    score: float
    second: float
    evaluated: int


def build_lookup_table(
    points: ArrayLike,
    *,
    resolution: float,
    sigma: float,
    step: int = 8,
    margin: float = 0.0,
    bounds: ArrayLike | None = None,
) -> LookupTable:
    """The score tables of reference points.

    Parameters
    ----------
    points : array_like, shape (P, 2)
        Reference end points (world frame).
    resolution : float
        Cell size [m].
    sigma : float
        Width of the end-point kernel [m].
    step : int
        Low-resolution block size in cells (>= 1; rounded down to a power of two).
    margin : float
        Extra border around the points' bounding box [m].
    bounds : array_like, shape (4,), optional
        ``(xmin, ymin, xmax, ymax)`` to cover as well (e.g. where the scan may land).

    Returns
    -------
    LookupTable
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise ValueError(f"points: expected shape (P, 2) with P > 0, got {pts.shape}")
    if not (resolution > 0 and sigma > 0 and int(step) >= 1):
        raise ValueError("resolution and sigma must be positive, step >= 1")
    lo = pts.min(axis=0) - margin
    hi = pts.max(axis=0) + margin
    if bounds is not None:
        b = np.asarray(bounds, dtype=np.float64)
        if b.shape != (4,):
            raise ValueError(f"bounds: expected shape (4,), got {b.shape}")
        lo = np.minimum(lo, b[:2])
        hi = np.maximum(hi, b[2:])
    lo = lo - 3.0 * sigma
    hi = hi + 3.0 * sigma
    W = int(math.ceil((hi[0] - lo[0]) / resolution)) + 1
    H = int(math.ceil((hi[1] - lo[1]) / resolution)) + 1
    fine = np.zeros((H, W), np.float32)
    reach = int(math.ceil(3.0 * sigma / resolution))
    _splat(fine, np.ascontiguousarray((pts - lo) / resolution), reach, float(sigma / resolution))
    pyr = _pyramid(fine, int(step))
    return LookupTable(fine, pyr[-1], lo, float(resolution), 1 << (pyr.shape[0] - 1), pyr)


def _pyramid(fine: NDArray[np.float32], step: int) -> NDArray[np.float32]:
    L = int(math.floor(math.log2(step))) if step > 1 else 0
    H, W = fine.shape
    out = np.zeros((L + 1, H, W), np.float32)
    out[0] = fine
    for h in range(1, L + 1):
        o = 1 << (h - 1)
        prev = out[h - 1]
        cur = out[h]
        cur[:] = prev
        np.maximum(cur[:, : W - o], prev[:, o:], out=cur[:, : W - o])
        tmp = cur.copy()
        np.maximum(cur[: H - o], tmp[o:], out=cur[: H - o])
    return out


@njit(cache=True)
def _splat(fine, q, reach, s):  # pragma: no cover - compiled
    """``fine[cell] = max over points of exp(-d² / 2 s²)`` (cell units), for cells within ``reach``."""
    H, W = fine.shape
    inv = 0.5 / (s * s)
    for n in range(q.shape[0]):
        cx = int(math.floor(q[n, 0]))
        cy = int(math.floor(q[n, 1]))
        for iy in range(max(0, cy - reach), min(H, cy + reach + 1)):
            dy = iy + 0.5 - q[n, 1]
            for ix in range(max(0, cx - reach), min(W, cx + reach + 1)):
                dx = ix + 0.5 - q[n, 0]
                v = math.exp(-(dx * dx + dy * dy) * inv)
                if v > fine[iy, ix]:
                    fine[iy, ix] = v


@njit(cache=True)
def _bnb(fine, coarse, step, ix, iy, tx_lo, tx_hi, ty_lo, ty_hi, uniq_cells, uniq_angles):  # pragma: no cover
    A = ix.shape[0]
    ncx = (tx_hi - tx_lo) // step + 1
    ncy = (ty_hi - ty_lo) // step + 1
    nc = A * ncx * ncy
    cs = np.empty(nc)
    for a in range(A):
        for cx in range(ncx):
            tx = tx_lo + cx * step
            for cy in range(ncy):
                ty = ty_lo + cy * step
                s = _score(coarse, ix, iy, a, tx, ty)
                cs[(a * ncx + cx) * ncy + cy] = s
    order = np.argsort(-cs)
    best = -1.0
    ba, bx, by = 0, 0, 0
    evaluated = 0
    for k in order:
        if cs[k] <= best:
            break
        a = k // (ncx * ncy)
        r = k % (ncx * ncy)
        tx0 = tx_lo + (r // ncy) * step
        ty0 = ty_lo + (r % ncy) * step
        for tx in range(tx0, min(tx0 + step, tx_hi + 1)):
            for ty in range(ty0, min(ty0 + step, ty_hi + 1)):
                s = _score(fine, ix, iy, a, tx, ty)
                evaluated += 1
                if s > best:
                    best = s
                    ba, bx, by = a, tx, ty
    second = 0.0
    for k in order:
        if cs[k] <= second:
            break
        a = k // (ncx * ncy)
        r = k % (ncx * ncy)
        tx0 = tx_lo + (r // ncy) * step
        ty0 = ty_lo + (r % ncy) * step
        far_a = abs(a - ba) > uniq_angles
        if not far_a:
            # the whole block within uniq_cells of the best translation: nothing far in it
            if (
                tx0 >= bx - uniq_cells
                and tx0 + step - 1 <= bx + uniq_cells
                and ty0 >= by - uniq_cells
                and ty0 + step - 1 <= by + uniq_cells
            ):
                continue
        for tx in range(tx0, min(tx0 + step, tx_hi + 1)):
            for ty in range(ty0, min(ty0 + step, ty_hi + 1)):
                if not far_a and (tx - bx) ** 2 + (ty - by) ** 2 <= uniq_cells * uniq_cells:
                    continue
                s = _score(fine, ix, iy, a, tx, ty)
                evaluated += 1
                if s > second:
                    second = s
    return best, ba, bx, by, second, evaluated


@njit(cache=True)
def _score(table, ix, iy, a, tx, ty):  # pragma: no cover - compiled
    H, W = table.shape
    s = 0.0
    for n in range(ix.shape[1]):
        x = ix[a, n] + tx
        y = iy[a, n] + ty
        if 0 <= x < W and 0 <= y < H:
            s += table[y, x]
    return s


@njit(cache=True)
def _dfs(pyr, ix, iy, tx_hi, ty_hi, top_a, top_x, top_y, top_s, L, threshold,
         exclude, ba, bx, by, uc, ua):  # fmt: skip  # pragma: no cover - compiled
    """Depth-first branch and bound from the sorted top-level nodes; returns the best leaf above
    ``threshold`` (with ``exclude``: only leaves away from ``(ba, bx, by)``) and the leaves scored."""
    n_top = top_a.shape[0]
    cap = n_top + 4 * (L + 1) + 8
    sa = np.empty(cap, np.int64)
    sx = np.empty(cap, np.int64)
    sy = np.empty(cap, np.int64)
    sh = np.empty(cap, np.int64)
    ss = np.empty(cap)
    sp_ = 0
    for k in range(n_top - 1, -1, -1):  # ascending, so the best is popped first
        sa[sp_], sx[sp_], sy[sp_], sh[sp_], ss[sp_] = top_a[k], top_x[k], top_y[k], L, top_s[k]
        sp_ += 1
    best = threshold
    ra, rx, ry = -1, 0, 0
    evaluated = 0
    box = int(uc / 1.4143)
    cs = np.empty(4)
    cx = np.empty(4, np.int64)
    cy = np.empty(4, np.int64)
    while sp_ > 0:
        sp_ -= 1
        a, tx, ty, h, sc = sa[sp_], sx[sp_], sy[sp_], sh[sp_], ss[sp_]
        if sc <= best:
            continue
        size = 1 << h
        if exclude and abs(a - ba) <= ua:
            if h == 0:
                if (tx - bx) ** 2 + (ty - by) ** 2 <= uc * uc:
                    continue
            elif (
                tx >= bx - box and tx + size - 1 <= bx + box and ty >= by - box and ty + size - 1 <= by + box
            ):
                continue
        if h == 0:
            best = sc
            ra, rx, ry = a, tx, ty
            continue
        half = size >> 1
        m = 0
        for dx in range(2):
            x = tx + dx * half
            if x > tx_hi:
                continue
            for dy in range(2):
                y = ty + dy * half
                if y > ty_hi:
                    continue
                v = _score(pyr[h - 1], ix, iy, a, x, y)
                if h - 1 == 0:
                    evaluated += 1
                if v > best:
                    cs[m] = v
                    cx[m] = x
                    cy[m] = y
                    m += 1
        # push ascending by score so that the best child is popped next
        for i in range(m):
            for j in range(i + 1, m):
                if cs[j] < cs[i]:
                    cs[i], cs[j] = cs[j], cs[i]
                    cx[i], cx[j] = cx[j], cx[i]
                    cy[i], cy[j] = cy[j], cy[i]
        for i in range(m):
            sa[sp_], sx[sp_], sy[sp_], sh[sp_], ss[sp_] = a, cx[i], cy[i], h - 1, cs[i]
            sp_ += 1
    return best, ra, rx, ry, evaluated


@njit(cache=True)
def _bnb_multi(pyr, ix, iy, tx_lo, tx_hi, ty_lo, ty_hi, uc, ua, floor):  # pragma: no cover - compiled
    L = pyr.shape[0] - 1
    step = 1 << L
    A = ix.shape[0]
    ncx = (tx_hi - tx_lo) // step + 1
    ncy = (ty_hi - ty_lo) // step + 1
    n = A * ncx * ncy
    ta = np.empty(n, np.int64)
    tx = np.empty(n, np.int64)
    ty = np.empty(n, np.int64)
    ts = np.empty(n)
    k = 0
    for a in range(A):
        for cx in range(ncx):
            for cy in range(ncy):
                ta[k], tx[k], ty[k] = a, tx_lo + cx * step, ty_lo + cy * step
                ts[k] = _score(pyr[L], ix, iy, a, tx[k], ty[k])
                k += 1
    order = np.argsort(-ts)
    ta, tx, ty, ts = ta[order], tx[order], ty[order], ts[order]
    best, ba, bx, by, ev1 = _dfs(pyr, ix, iy, tx_hi, ty_hi, ta, tx, ty, ts, L, -1.0, False, 0, 0, 0, uc, ua)
    thr = floor * best
    second, _, _, _, ev2 = _dfs(pyr, ix, iy, tx_hi, ty_hi, ta, tx, ty, ts, L, thr, True, ba, bx, by, uc, ua)
    if second <= thr:
        second = 0.0
    return best, ba, bx, by, second, ev1 + ev2


def correlative_match(
    table: LookupTable,
    points: ArrayLike,
    guess: ArrayLike,
    *,
    window_xy: float,
    window_theta: float,
    angle_step: float | None = None,
    unique_distance: float = 0.5,
    unique_angle: float = 0.2,
    second_floor: float = 0.0,
    subcell: bool = True,
) -> MatchResult:
    """Exhaustive (branch-and-bound) search of a scan's pose in a window around a guess.

    Parameters
    ----------
    table : LookupTable
    points : array_like, shape (N, 2)
        Scan end points in the scan's own frame.
    guess : array_like, shape (3,)
        Centre of the search window (table frame).
    window_xy : float
        Half-width of the translation window [m].
    window_theta : float
        Half-width of the rotation window [rad].
    angle_step : float, optional
        Rotation step; default ``resolution / r``, ``r`` the 95th percentile of the points' ranges
        (a rotation step moves those points by about one cell), at most 0.05 rad.
    unique_distance, unique_angle : float
        How far from the best pose (metres, or radians) a pose must be to count as a second mode.
    second_floor : float
        Second modes are searched only above ``second_floor`` times the best score (``second`` is 0
        when there is none): a caller that only tests ``second > ratio * score`` passes ``ratio`` and
        saves most of the second search.
    subcell : bool
        Refine the best pose below the search grid: a parabola through the scores one cell (one
        angle step) either side, per axis, gives its peak (at most half a step away).

    Returns
    -------
    MatchResult
    """
    pts = np.asarray(points, dtype=np.float64)
    g = np.asarray(guess, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise ValueError(f"points: expected shape (N, 2) with N > 0, got {pts.shape}")
    if g.shape != (3,):
        raise ValueError(f"guess: expected shape (3,), got {g.shape}")
    if not (window_xy >= 0 and window_theta >= 0):
        raise ValueError("window_xy and window_theta must be >= 0")
    res = table.resolution
    if angle_step is None:
        r = float(np.percentile(np.hypot(pts[:, 0], pts[:, 1]), 95))
        angle_step = min(0.05, res / max(r, res))
    na = int(math.floor(window_theta / angle_step))
    thetas = g[2] + angle_step * np.arange(-na, na + 1)
    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    wx = c * pts[:, 0] - s * pts[:, 1] + g[0]
    wy = s * pts[:, 0] + c * pts[:, 1] + g[1]
    fx = (wx - table.origin[0]) / res
    fy = (wy - table.origin[1]) / res
    ix = np.floor(fx).astype(np.int64)
    iy = np.floor(fy).astype(np.int64)
    nw = int(math.floor(window_xy / res))
    uc = int(math.ceil(unique_distance / res))
    ua = int(math.ceil(unique_angle / angle_step))
    best, ba, bx, by, second, ev = _bnb_multi(
        table.pyramid, ix, iy, -nw, nw, -nw, nw, uc, ua, float(second_floor)
    )
    N = pts.shape[0]
    ox = oy = oa = 0.0
    if subcell:
        fine = table.fine
        s0 = best

        def peak(sm: float, sp: float) -> float:
            den = sm - 2.0 * s0 + sp
            return float(np.clip(0.5 * (sm - sp) / den, -0.5, 0.5)) if den < 0 else 0.0

        ox = peak(_score(fine, ix, iy, ba, bx - 1, by), _score(fine, ix, iy, ba, bx + 1, by))
        oy = peak(_score(fine, ix, iy, ba, bx, by - 1), _score(fine, ix, iy, ba, bx, by + 1))
        if 0 < ba < thetas.shape[0] - 1:
            oa = peak(_score(fine, ix, iy, ba - 1, bx, by), _score(fine, ix, iy, ba + 1, bx, by))
    pose = np.array([g[0] + (bx + ox) * res, g[1] + (by + oy) * res, thetas[ba] + oa * angle_step])
    pose[2] = (pose[2] + np.pi) % (2 * np.pi) - np.pi
    return MatchResult(pose, float(best) / N, float(second) / N, int(ev))
