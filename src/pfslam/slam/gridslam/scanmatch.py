"""Scan matching against a particle's tiled map, and the improved proposal of Grisetti et al. (2007).

Observation model
    An end-point ("likelihood field") model (Thrun et al., *Probabilistic Robotics*, sec. 6.4) in the
    form GMapping uses: every beam end point ``p_b`` is paired with a mean hit point ``m_b`` of the map
    -- that of the occupied cell nearest to ``p_b``'s cell (the map's ``near`` field, :mod:`.tiles`), or
    of one of its 8 neighbours if that one is occupied and closer -- and scores

    .. math::  \\ell_b = \\log\big((1-\alpha)\\, e^{-d_b^2 / 2 s^2} + \alpha\big),

    ``alpha`` the weight of unexplained readings (no occupied cell within the field radius, unknown
    space, people).  ``d_b = |p_b - m_b|`` (point to point, as GMapping); optionally (``normals``) the
    point-to-line distance ``n_b^T (p_b - m_b)`` for end points to which the scan gives a surface normal
    ``n_b`` (a line fitted to their neighbours, :func:`scan_normals`).  The point-to-line metric ignores
    where along a wall a point lies; on the logs measured that lets the pose drift along corridors,
    where the point-to-point metric keeps it, so it is not the default.  The scan's log-likelihood is
    ``L = sum_b ell_b`` (tabulated in ``d^2 / 2 s^2``, :func:`beam_tables`).

Scan matcher
    A Gauss-Newton / Levenberg-Marquardt maximisation (iteratively reweighted least squares with the
    responsibilities of the mixture above) of ``L`` plus the log motion prior, from the odometry
    prediction, with correspondences re-read from the map at every iteration (ICP-like).  The kernel
    width anneals over ``levels`` from ``2**(levels-1) * sigma`` to ``sigma`` so that the basin reaches
    the field radius.  If too few beams agree with the map at the end, the matcher also starts from the
    best of a fan of rotations (:func:`_search`) and keeps the better result.  Gauss-Newton needs one
    near-field look-up per beam and iteration (GMapping's hill climbing evaluates a 3x3 window per beam
    for each of 6 trial moves per step) and converges in a handful of iterations; like GMapping's
    matcher it finds a local optimum.  Why not a correlative / branch-and-bound matcher: their cost
    is per candidate pose (thousands), paid by every particle at every update; the particles' own
    predictions are good to a few centimetres once the shared odometry error is removed (see
    :func:`_propose_many`), which is what a local matcher needs.

Improved proposal (Grisetti, Stachniss & Burgard, IEEE T-RO 23(1), 2007, sec. IV, eqs. 9-18)
    The target is ``f(x) = L(x)^{1/pgain} p(x | x_{t-1}, u)``.  At the match ``x^`` its Laplace
    approximation ``N(x^, H^-1)`` (``H`` the Gauss-Newton negative Hessian) places ``K`` sample points
    (the 6 nodes of the cubature rule, or the 27 of the Gauss-Hermite rule, :func:`hermite_nodes`);
    ``f`` evaluated there gives, by importance-weighted quadrature, the mean and covariance of the
    Gaussian the new pose is drawn from (eqs. 14-15) and the normaliser ``eta ~ int f`` (eq. 18), an
    estimate of ``p(z_t | m, x_{t-1}, u)`` that multiplies the particle's weight
    (:func:`proposal_gaussian`).  Where the scan constrains the pose the Gaussian is as narrow as the
    scan allows; along directions it does not constrain (a corridor) it is as wide as the motion model,
    which is what keeps the particles diverse for closing loops -- provided the Laplace approximation
    knows it: the point-to-point Gauss-Newton Hessian gives every matched end point information in both
    translations, also along a featureless corridor, and would put the nodes millimetres from the match
    there, pinning the pose.  The kernel therefore takes the Hessian with point-to-line residuals where
    the scan gives an end point a surface normal (``nrm_cov``; ``GridSLAMParams.proposal_cov``), which
    leaves the along-wall direction to the motion prior.  If the match fails (few beams agree),
    the pose is drawn from the motion prior and weighted by the likelihood there, the standard proposal
    (eq. 6 of the paper).

All kernels are pure (numba); normal deviates are drawn by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .tiles import MEAN, MEAN_SCALE, NEAR, NEAR_NONE_PACKED, TileMaps, _lookup, unpack2

Array = NDArray[np.float64]

INV_MEAN_SCALE = 1.0 / MEAN_SCALE

__all__ = [
    "gaussian_from_samples",
    "hermite_nodes",
    "match_scan",
    "proposal_gaussian",
    "scan_log_likelihood",
    "scan_normals",
]

#: ``info`` columns written by the proposal kernel.
INFO_INLIERS, INFO_ITERS, INFO_FAILED, INFO_LOGLIK = 0, 1, 2, 3


# ------------------------------------------------------------------------------------------------
# scan geometry
# ------------------------------------------------------------------------------------------------


def scan_normals(
    points: ArrayLike,
    *,
    window: int = 2,
    max_gap: float = 0.3,
    max_ratio: float = 0.1,
    max_resid: float = 0.025,
) -> Array:
    """Surface normals of the end points of one scan, from a line fitted to their neighbours.

    Parameters
    ----------
    points : array_like, shape (M, 2)
        End points in beam order (any frame).
    window : int
        Neighbours on each side used for the fit.
    max_gap : float
        Neighbours farther than ``max_gap + 2 * range step`` (metres) from their predecessor break the
        surface.
    max_ratio : float
        The fit is a line when the smaller eigenvalue of the points' scatter is below ``max_ratio``
        times the larger ...
    max_resid : float
        ... and the points' RMS distance to the line (the square root of the smaller eigenvalue) is
        below ``max_resid`` metres.

    Returns
    -------
    ndarray, shape (M, 2)
        Unit normals, ``(0, 0)`` where no line fits (fewer than 3 points, corners, clutter).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points: expected shape (M, 2), got {pts.shape}")
    if window < 1:
        raise ValueError(f"window: expected >= 1, got {window}")
    return _normals_kernel(np.ascontiguousarray(pts), int(window), float(max_gap), float(max_ratio),
                           float(max_resid) ** 2)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _normals_kernel(pts, window, max_gap, max_ratio, max_var):  # pragma: no cover - compiled
    M = pts.shape[0]
    out = np.zeros((M, 2))
    for i in range(M):
        # grow the window while neighbours are close to each other
        lo = i
        while lo > 0 and i - lo < window:
            step = math.hypot(pts[lo, 0] - pts[lo - 1, 0], pts[lo, 1] - pts[lo - 1, 1])
            if step > max_gap:
                break
            lo -= 1
        hi = i
        while hi < M - 1 and hi - i < window:
            step = math.hypot(pts[hi + 1, 0] - pts[hi, 0], pts[hi + 1, 1] - pts[hi, 1])
            if step > max_gap:
                break
            hi += 1
        n = hi - lo + 1
        if n < 3:
            continue
        mx = 0.0
        my = 0.0
        for k in range(lo, hi + 1):
            mx += pts[k, 0]
            my += pts[k, 1]
        mx /= n
        my /= n
        sxx = 0.0
        sxy = 0.0
        syy = 0.0
        for k in range(lo, hi + 1):
            dx = pts[k, 0] - mx
            dy = pts[k, 1] - my
            sxx += dx * dx
            sxy += dx * dy
            syy += dy * dy
        tr = sxx + syy
        det = sxx * syy - sxy * sxy
        disc = math.sqrt(max(0.25 * tr * tr - det, 0.0))
        l1 = 0.5 * tr + disc
        l2 = 0.5 * tr - disc
        if l1 <= 0.0 or l2 > max_ratio * l1 or l2 > max_var * n:
            continue
        # normal = eigenvector of the small eigenvalue l2
        if abs(sxy) > 1e-12:
            nx = sxy
            ny = l2 - sxx
        elif sxx < syy:
            nx = 1.0
            ny = 0.0
        else:
            nx = 0.0
            ny = 1.0
        nn = math.hypot(nx, ny)
        out[i, 0] = nx / nn
        out[i, 1] = ny / nn
    return out


# ------------------------------------------------------------------------------------------------
# kernels
# ------------------------------------------------------------------------------------------------


#: the beam log-likelihood and responsibility are tabulated in ``q = d^2 / 2 s^2`` on [0, Q_MAX]
Q_MAX = 16.0
Q_STEPS = 128.0


def beam_tables(outlier: float) -> tuple[Array, Array]:
    """Tables of ``ell(q) = log((1 - a) e^-q + a)`` and ``w(q) = (1 - a) e^-q / exp(ell(q))`` on
    ``q = k / Q_STEPS``, ``k = 0 .. Q_MAX * Q_STEPS + 1`` (linear interpolation in between; beyond
    ``Q_MAX`` the kernels use ``log a`` and 0)."""
    q = np.arange(int(Q_MAX * Q_STEPS) + 2) / Q_STEPS
    a1 = math.log1p(-outlier) - q
    ell = np.logaddexp(a1, math.log(outlier))
    return ell, np.exp(a1 - ell)


@njit(cache=True, error_model="numpy", inline="always")
def _beam(q, ell_t, w_t, log_a):  # pragma: no cover - compiled
    """``(ell(q), w(q))`` by linear interpolation in the tables."""
    if q >= Q_MAX:
        return log_a, 0.0
    u = q * Q_STEPS
    i = int(u)
    f = u - i
    return ell_t[i] + f * (ell_t[i + 1] - ell_t[i]), w_t[i] + f * (w_t[i + 1] - w_t[i])


@njit(cache=True, error_model="numpy", inline="always")
def _corr(wx, wy, table, p, tx0, ty0, bits, inv_res, res, cells):  # pragma: no cover - compiled
    """Mean hit point ``(mx, my)`` of the occupied cell nearest to the world point ``(wx, wy)``
    (from the ``near`` field); ``found`` False when there is none within the radius."""
    msk = (1 << bits) - 1
    ix = int(math.floor(wx * inv_res))
    iy = int(math.floor(wy * inv_res))
    t = _lookup(table, p, ix, iy, tx0, ty0, bits)
    if t < 0:
        return False, 0.0, 0.0
    v = cells[t, iy & msk, ix & msk, NEAR]
    if v == NEAR_NONE_PACKED:
        return False, 0.0, 0.0
    ox, oy = unpack2(v)
    cx = ix + ox
    cy = iy + oy
    if (cx >> bits) != (ix >> bits) or (cy >> bits) != (iy >> bits):
        t = _lookup(table, p, cx, cy, tx0, ty0, bits)
        if t < 0:  # pragma: no cover - an occupied cell always has its tile
            return False, 0.0, 0.0
    mx, my = unpack2(cells[t, cy & msk, cx & msk, MEAN])
    return True, (cx + 0.5 + mx / MEAN_SCALE) * res, (cy + 0.5 + my / MEAN_SCALE) * res


@njit(cache=True, error_model="numpy")
def _eval(
    x,
    y,
    th,
    pts,
    nrm,
    table,
    p,
    tx0,
    ty0,
    bits,
    inv_res,
    res,
    cells,
    inv2s2,
    ell_t,
    w_t,
    log_a,
    want,
    H,
    g,
    corr,
    refine,
    stop,
    sgain,
    slp,
):  # pragma: no cover - compiled
    """Log-likelihood ``sum_b ell_b`` of robot pose ``(x, y, th)``; with ``want`` also the Gauss-Newton
    sums ``H = sum w J^T J`` and ``g = sum w J^T e`` (``e`` the residuals, ``w`` the responsibilities).

    Correspondences are read from the map when ``corr`` is empty, else taken from ``corr (M, 3)``
    (``found, mx, my``) -- and written there when ``corr`` has ``M + 1`` rows (row ``M`` unused).
    With ``refine`` the 8 neighbours of the near field's cell are searched for a closer mean point.
    Returns ``(loglik, inliers)`` (inliers: beams with responsibility > 0.5).

    Early exit: with ``stop > -inf`` the sum stops (and the partial ``loglik`` is returned) once
    ``sgain * loglik + slp`` falls below ``stop`` by more than a margin.  Every ``ell_b`` is at most
    the largest table value (``log 1 = 0`` up to rounding, below ``1e-15`` for any ``alpha``) and
    rounding is monotone, so the remaining beams can raise the partial sum by less than ``M * 1e-11``
    (for ``|loglik| < 2**15``); the margin ``1e-6 (1 + |stop|) + sgain M 1e-11`` covers that, so an
    evaluation that stops would have ended below ``stop`` too, and a caller that only keeps values
    above ``stop`` (the lattice of :func:`_search`) takes the same decisions as without it."""
    c = math.cos(th)
    s = math.sin(th)
    msk = (1 << bits) - 1
    ll = 0.0
    n_in = 0
    M = pts.shape[0]
    read_map = corr.shape[0] != M
    store = corr.shape[0] == M + 1
    if want:
        for i in range(3):
            g[i] = 0.0
            for j in range(3):
                H[i, j] = 0.0
    pruning = stop > -np.inf
    stop_m = stop - (1e-6 * (1.0 + abs(stop)) + sgain * M * 1e-11) if pruning else stop
    for b in range(M):
        if pruning and (b & 7) == 0 and sgain * ll + slp < stop_m:
            return ll, n_in
        prx = pts[b, 0]
        pry = pts[b, 1]
        wx = x + c * prx - s * pry
        wy = y + s * prx + c * pry
        if read_map:
            # the correspondence, inline (see _corr): near field at the end point's cell, then the
            # mean hit point of the cell it points at
            found = False
            mx = 0.0
            my = 0.0
            ix = int(math.floor(wx * inv_res))
            iy = int(math.floor(wy * inv_res))
            ty = (iy >> bits) - ty0
            tx = (ix >> bits) - tx0
            if ty >= 0 and tx >= 0 and ty < table.shape[1] and tx < table.shape[2]:
                t = table[p, ty, tx]
                if t >= 0:
                    v = np.int64(cells[t, iy & msk, ix & msk, NEAR])
                    if v != NEAR_NONE_PACKED:
                        cx = ix + (v >> 8)
                        cy = iy + (((v & 0xFF) ^ 0x80) - 0x80)
                        if (cx >> bits) != (ix >> bits) or (cy >> bits) != (iy >> bits):
                            t = table[p, (cy >> bits) - ty0, (cx >> bits) - tx0]
                        mv = np.int64(cells[t, cy & msk, cx & msk, MEAN])
                        mx = (cx + 0.5 + (mv >> 8) * INV_MEAN_SCALE) * res
                        my = (cy + 0.5 + (((mv & 0xFF) ^ 0x80) - 0x80) * INV_MEAN_SCALE) * res
                        found = True
                        # a closer mean hit point among the occupied 8 neighbours of that cell
                        # (occupied cells are their own nearest: near == 0); not at coarse widths
                        best = (wx - mx) * (wx - mx) + (wy - my) * (wy - my)
                        lo = cy - 1 if refine else cy + 2
                        for ny_ in range(lo, cy + 2):
                            for nx_ in range(cx - 1, cx + 2):
                                if nx_ == cx and ny_ == cy:
                                    continue
                                t3 = t
                                if (nx_ >> bits) != (cx >> bits) or (ny_ >> bits) != (cy >> bits):
                                    ty3 = (ny_ >> bits) - ty0
                                    tx3 = (nx_ >> bits) - tx0
                                    if ty3 < 0 or tx3 < 0 or ty3 >= table.shape[1] or tx3 >= table.shape[2]:
                                        continue
                                    t3 = table[p, ty3, tx3]
                                    if t3 < 0:
                                        continue
                                if cells[t3, ny_ & msk, nx_ & msk, NEAR] != 0:
                                    continue
                                mv = np.int64(cells[t3, ny_ & msk, nx_ & msk, MEAN])
                                qx = (nx_ + 0.5 + (mv >> 8) * INV_MEAN_SCALE) * res
                                qy = (ny_ + 0.5 + (((mv & 0xFF) ^ 0x80) - 0x80) * INV_MEAN_SCALE) * res
                                dd = (wx - qx) * (wx - qx) + (wy - qy) * (wy - qy)
                                if dd < best:
                                    best = dd
                                    mx = qx
                                    my = qy
            if store:
                corr[b, 0] = 1.0 if found else 0.0
                corr[b, 1] = mx
                corr[b, 2] = my
        else:
            found = corr[b, 0] != 0.0
            mx = corr[b, 1]
            my = corr[b, 2]
        if not found:
            ll += log_a
            continue
        ex = wx - mx
        ey = wy - my
        nrx = nrm[b, 0]
        nry = nrm[b, 1]
        has_n = nrx != 0.0 or nry != 0.0
        if has_n:
            nx = c * nrx - s * nry
            ny = s * nrx + c * nry
            e = nx * ex + ny * ey
            d2 = e * e
        else:
            d2 = ex * ex + ey * ey
        q = d2 * inv2s2
        if q >= Q_MAX:
            ll += log_a
            continue
        u = q * Q_STEPS
        i = int(u)
        f = u - i
        lb = ell_t[i] + f * (ell_t[i + 1] - ell_t[i])
        w = w_t[i] + f * (w_t[i + 1] - w_t[i])
        ll += lb
        if w > 0.5:
            n_in += 1
        if want:
            dpx = -s * prx - c * pry
            dpy = c * prx - s * pry
            if has_n:
                dnx = -s * nrx - c * nry
                dny = c * nrx - s * nry
                j0 = nx
                j1 = ny
                j2 = nx * dpx + ny * dpy + dnx * ex + dny * ey
                H[0, 0] += w * j0 * j0
                H[0, 1] += w * j0 * j1
                H[0, 2] += w * j0 * j2
                H[1, 1] += w * j1 * j1
                H[1, 2] += w * j1 * j2
                H[2, 2] += w * j2 * j2
                g[0] += w * j0 * e
                g[1] += w * j1 * e
                g[2] += w * j2 * e
            else:
                H[0, 0] += w
                H[1, 1] += w
                H[0, 2] += w * dpx
                H[1, 2] += w * dpy
                H[2, 2] += w * (dpx * dpx + dpy * dpy)
                g[0] += w * ex
                g[1] += w * ey
                g[2] += w * (dpx * ex + dpy * ey)
    if want:
        H[1, 0] = H[0, 1]
        H[2, 0] = H[0, 2]
        H[2, 1] = H[1, 2]
    return ll, n_in


@njit(cache=True, error_model="numpy", inline="always")
def _wrap(a):  # pragma: no cover - compiled
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, error_model="numpy")
def _prior_terms(x, mu, info, want, H, g):  # pragma: no cover - compiled
    """Log density (up to a constant) of the Gaussian prior ``N(mu, diag(1/info))`` in the frame of
    ``mu`` at ``x``; with ``want`` adds its negative Hessian to ``H`` and its gradient to ``g``."""
    c = math.cos(mu[2])
    s = math.sin(mu[2])
    dx = x[0] - mu[0]
    dy = x[1] - mu[1]
    r0 = c * dx + s * dy
    r1 = -s * dx + c * dy
    r2 = _wrap(x[2] - mu[2])
    lp = -0.5 * (info[0] * r0 * r0 + info[1] * r1 * r1 + info[2] * r2 * r2)
    if want:
        # r = R^T (x - mu): d r / d x = R^T; -d^2 lp = R diag(info) R^T, d lp = -R diag(info) r
        a = info[0]
        b = info[1]
        H[0, 0] += a * c * c + b * s * s
        H[0, 1] += (a - b) * c * s
        H[1, 0] += (a - b) * c * s
        H[1, 1] += a * s * s + b * c * c
        H[2, 2] += info[2]
        g[0] += -(c * a * r0 - s * b * r1)
        g[1] += -(s * a * r0 + c * b * r1)
        g[2] += -info[2] * r2
    return lp


@njit(cache=True, error_model="numpy")
def _solve3(A, b, out):  # pragma: no cover - compiled
    """Solve the symmetric 3x3 system ``A out = b`` (Cramer); False if singular."""
    a00, a01, a02 = A[0, 0], A[0, 1], A[0, 2]
    a11, a12, a22 = A[1, 1], A[1, 2], A[2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not abs(det) > 1e-300:
        return False
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    out[0] = (c00 * b[0] + c01 * b[1] + c02 * b[2]) / det
    out[1] = (c01 * b[0] + c11 * b[1] + c12 * b[2]) / det
    out[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det
    return True


@njit(cache=True, error_model="numpy")
def _objective(
    x,
    pts,
    nrm,
    table,
    p,
    tx0,
    ty0,
    bits,
    inv_res,
    res,
    cells,
    inv2s2,
    ell_t,
    w_t,
    log_a,
    gain,
    mu,
    info,
    use_prior,
    want,
    H,
    g,
    corr,
    refine,
    stop,
):  # pragma: no cover - compiled
    """``gain * loglik + log prior`` at ``x``; with ``want``: ``H`` (negative Hessian, GN) and ``g``
    (gradient) of it.  Returns ``(objective, loglik, inliers)``.  ``stop``: see :func:`_eval` (-inf: off;
    a value that stopped early is below ``stop`` and an upper bound of the objective, not its value)."""
    lp0 = 0.0
    if use_prior and stop > -np.inf:
        lp0 = _prior_terms(x, mu, info, False, H, g)
    ll, n_in = _eval(
        x[0],
        x[1],
        x[2],
        pts,
        nrm,
        table,
        p,
        tx0,
        ty0,
        bits,
        inv_res,
        res,
        cells,
        inv2s2,
        ell_t,
        w_t,
        log_a,
        want,
        H,
        g,
        corr,
        refine,
        stop,
        gain,
        lp0,
    )
    obj = gain * ll
    if want:
        k = 2.0 * inv2s2 * gain  # d ell_b / d e = -w e / s^2
        for i in range(3):
            g[i] = -k * g[i]
            for j in range(3):
                H[i, j] = k * H[i, j]
    if use_prior:
        obj += _prior_terms(x, mu, info, want, H, g)
    return obj, ll, n_in


@njit(cache=True, error_model="numpy")
def _gn(
    x,
    pts,
    nrm,
    table,
    p,
    tx0,
    ty0,
    bits,
    inv_res,
    res,
    cells,
    sigmas,
    ell_t,
    w_t,
    log_a,
    gain,
    mu,
    info,
    use_prior,
    max_iter,
    max_step,
    max_rot,
    cout,
):  # pragma: no cover - compiled
    """Levenberg-Marquardt from ``x`` with the kernel widths ``sigmas`` (coarse to fine).  Returns the
    pose ``(3,)``, the objective, the log-likelihood and inliers at the last width, and the iterations.

    ``cout`` of ``M + 1`` rows (else ``(0, 3)``) receives the correspondences ``(found, mx, my)`` of
    the returned pose at the last width (those of its evaluation there), so that a later evaluation
    at that pose can take them instead of searching the map again (:func:`_eval`, ``corr``)."""
    H = np.zeros((3, 3))
    g = np.zeros(3)
    Hn = np.zeros((3, 3))
    gn = np.zeros(3)
    A = np.zeros((3, 3))
    d = np.zeros(3)
    xn = np.zeros(3)
    nocorr = np.zeros((0, 3))
    keep = cout.shape[0] == pts.shape[0] + 1
    ctmp = np.empty((pts.shape[0] + 1 if keep else 0, 3))
    x = x.copy()
    iters = 0
    obj = 0.0
    ll = 0.0
    n_in = 0
    for level in range(sigmas.shape[0]):
        inv2s2 = 0.5 / (sigmas[level] * sigmas[level])
        last = level == sigmas.shape[0] - 1
        c_at = cout if (keep and last) else nocorr
        c_try = ctmp if (keep and last) else nocorr
        obj, ll, n_in = _objective(
            x,
            pts,
            nrm,
            table,
            p,
            tx0,
            ty0,
            bits,
            inv_res,
            res,
            cells,
            inv2s2,
            ell_t,
            w_t,
            log_a,
            gain,
            mu,
            info,
            use_prior,
            True,
            H,
            g,
            c_at,
            level == sigmas.shape[0] - 1,
            -np.inf,
        )
        lam = 1e-4
        for _ in range(max_iter):
            iters += 1
            for i in range(3):
                for j in range(3):
                    A[i, j] = H[i, j]
                A[i, i] = H[i, i] * (1.0 + lam) + 1e-9
            if not _solve3(A, g, d):
                break
            # limit the step (the linearisation holds within the field radius)
            sc = 1.0
            nt = math.hypot(d[0], d[1])
            if nt > max_step:
                sc = max_step / nt
            if abs(d[2]) * sc > max_rot:
                sc = max_rot / abs(d[2])
            for i in range(3):
                xn[i] = x[i] + sc * d[i]
            xn[2] = _wrap(xn[2])
            on, lln, nin = _objective(
                xn,
                pts,
                nrm,
                table,
                p,
                tx0,
                ty0,
                bits,
                inv_res,
                res,
                cells,
                inv2s2,
                ell_t,
                w_t,
                log_a,
                gain,
                mu,
                info,
                use_prior,
                True,
                Hn,
                gn,
                c_try,
                level == sigmas.shape[0] - 1,
                -np.inf,
            )
            if on >= obj:
                small = sc * nt < 1e-4 and abs(sc * d[2]) < 1e-4
                x[:] = xn
                obj = on
                ll = lln
                n_in = nin
                H[:] = Hn
                g[:] = gn
                if keep and last:
                    cout[: pts.shape[0]] = ctmp[: pts.shape[0]]
                lam = max(lam * 0.3, 1e-7)
                if small:
                    break
            else:
                lam *= 10.0
                if lam > 1e4:
                    break
    return x, obj, ll, n_in, iters


@njit(cache=True, error_model="numpy")
def _search(
    x0,
    pts,
    nrm,
    table,
    p,
    tx0,
    ty0,
    bits,
    inv_res,
    res,
    cells,
    sigmas,
    ell_t,
    w_t,
    log_a,
    gain,
    mu,
    info,
    use_prior,
    max_iter,
    n_rot,
    rot_step,
    n_xy,
    xy_step,
    top,
    cout,
):  # pragma: no cover - compiled
    """Wide match: the objective at the coarsest width on the lattice ``x0 + (i xy_step, j xy_step,
    k rot_step)``, ``|i|, |j| <= n_xy``, ``|k| <= n_rot``; Levenberg-Marquardt from the ``top`` best
    lattice points.  Returns the best ``(pose, objective, loglik, inliers, evaluations)``; ``cout``:
    see :func:`_gn` (for the pose returned)."""
    H0 = np.zeros((0, 0))
    g0 = np.zeros(0)
    nocorr = np.zeros((0, 3))
    inv2s2 = 0.5 / (sigmas[0] * sigmas[0])
    cand = np.empty((top, 3))
    cval = np.full(top, -np.inf)
    xs = np.empty(3)
    evals = 0
    for k in range(-n_rot, n_rot + 1):
        for i in range(-n_xy, n_xy + 1):
            for j in range(-n_xy, n_xy + 1):
                xs[0] = x0[0] + i * xy_step
                xs[1] = x0[1] + j * xy_step
                xs[2] = _wrap(x0[2] + k * rot_step)
                o, _l, _n = _objective(
                    xs,
                    pts,
                    nrm,
                    table,
                    p,
                    tx0,
                    ty0,
                    bits,
                    inv_res,
                    res,
                    cells,
                    inv2s2,
                    ell_t,
                    w_t,
                    log_a,
                    gain,
                    mu,
                    info,
                    use_prior,
                    False,
                    H0,
                    g0,
                    nocorr,
                    False,
                    cval[top - 1],
                )
                evals += 1
                if o > cval[top - 1]:
                    q = top - 1
                    while q > 0 and cval[q - 1] < o:
                        cval[q] = cval[q - 1]
                        cand[q] = cand[q - 1]
                        q -= 1
                    cval[q] = o
                    cand[q] = xs
    max_step = 0.5 * sigmas[0] + xy_step
    cq = np.empty((cout.shape[0], 3))
    bx = x0.copy()
    bo = -np.inf
    bl = 0.0
    bn = 0
    for q in range(top):
        if cval[q] == -np.inf:
            break
        x, obj, ll, n_in, it = _gn(
            cand[q],
            pts,
            nrm,
            table,
            p,
            tx0,
            ty0,
            bits,
            inv_res,
            res,
            cells,
            sigmas,
            ell_t,
            w_t,
            log_a,
            gain,
            mu,
            info,
            use_prior,
            max_iter,
            max_step,
            0.1,
            cq,
        )
        evals += it
        if obj > bo:
            bo = obj
            bx = x
            bl = ll
            bn = n_in
            cout[:] = cq
    return bx, bo, bl, bn, evals


@njit(cache=True, error_model="numpy")
def _match(
    x0,
    pts,
    nrm,
    table,
    p,
    tx0,
    ty0,
    bits,
    inv_res,
    res,
    cells,
    sigmas,
    ell_t,
    w_t,
    log_a,
    gain,
    mu,
    info,
    use_prior,
    max_iter,
    min_inliers,
    n_rot,
    rot_step,
    cout,
):  # pragma: no cover - compiled
    """Scan match from ``x0``; if fewer than ``min_inliers`` beams agree, also from the best rotations
    ``x0 + k rot_step``, ``|k| <= n_rot`` (:func:`_search`), keeping the better result; ``cout``: see
    :func:`_gn` (for the pose returned)."""
    max_step = 0.5 * sigmas[0] + 0.05
    x, obj, ll, n_in, iters = _gn(
        x0,
        pts,
        nrm,
        table,
        p,
        tx0,
        ty0,
        bits,
        inv_res,
        res,
        cells,
        sigmas,
        ell_t,
        w_t,
        log_a,
        gain,
        mu,
        info,
        use_prior,
        max_iter,
        max_step,
        0.1,
        cout,
    )
    if n_in >= min_inliers or n_rot <= 0:
        return x, ll, n_in, iters
    c2 = np.empty((cout.shape[0], 3))
    x2, obj2, ll2, n2, it2 = _search(
        x0,
        pts,
        nrm,
        table,
        p,
        tx0,
        ty0,
        bits,
        inv_res,
        res,
        cells,
        sigmas,
        ell_t,
        w_t,
        log_a,
        gain,
        mu,
        info,
        use_prior,
        max_iter,
        n_rot,
        rot_step,
        0,
        0.0,
        2,
        c2,
    )
    iters += it2
    if obj2 > obj:
        cout[:] = c2
        return x2, ll2, n2, iters
    return x, ll, n_in, iters


@njit(cache=True, error_model="numpy")
def _between(a, b, out):  # pragma: no cover - compiled
    c = math.cos(a[2])
    s = math.sin(a[2])
    dx = b[0] - a[0]
    dy = b[1] - a[1]
    out[0] = c * dx + s * dy
    out[1] = -s * dx + c * dy
    out[2] = _wrap(b[2] - a[2])


@njit(cache=True, error_model="numpy")
def _compose(a, b, out):  # pragma: no cover - compiled
    c = math.cos(a[2])
    s = math.sin(a[2])
    out[0] = a[0] + c * b[0] - s * b[1]
    out[1] = a[1] + s * b[0] + c * b[1]
    out[2] = _wrap(a[2] + b[2])


@njit(cache=True, error_model="numpy")
def _gaussian_fit(pts, logw, out_mean, out_cov):  # pragma: no cover - compiled
    """Weighted mean ``(3,)`` and covariance ``(3, 3)`` of ``pts (K, 3)`` with log-weights ``logw``
    (angles taken relative to ``pts[0, 2]``); returns ``log sum exp(logw)``."""
    K = pts.shape[0]
    mx = -np.inf
    for j in range(K):
        if logw[j] > mx:
            mx = logw[j]
    tot = 0.0
    for j in range(K):
        tot += math.exp(logw[j] - mx)
    a0 = pts[0, 2]
    for i in range(3):
        out_mean[i] = 0.0
        for k in range(3):
            out_cov[i, k] = 0.0
    for j in range(K):
        w = math.exp(logw[j] - mx) / tot
        out_mean[0] += w * pts[j, 0]
        out_mean[1] += w * pts[j, 1]
        out_mean[2] += w * _wrap(pts[j, 2] - a0)
    for j in range(K):
        w = math.exp(logw[j] - mx) / tot
        d0 = pts[j, 0] - out_mean[0]
        d1 = pts[j, 1] - out_mean[1]
        d2 = _wrap(pts[j, 2] - a0) - out_mean[2]
        out_cov[0, 0] += w * d0 * d0
        out_cov[0, 1] += w * d0 * d1
        out_cov[0, 2] += w * d0 * d2
        out_cov[1, 1] += w * d1 * d1
        out_cov[1, 2] += w * d1 * d2
        out_cov[2, 2] += w * d2 * d2
    out_cov[1, 0] = out_cov[0, 1]
    out_cov[2, 0] = out_cov[0, 2]
    out_cov[2, 1] = out_cov[1, 2]
    out_mean[2] = _wrap(out_mean[2] + a0)
    return mx + math.log(tot)


@njit(cache=True, error_model="numpy")
def _chol3(A, L):  # pragma: no cover - compiled
    """Lower Cholesky factor of the symmetric 3x3 ``A``; False unless positive definite."""
    a00 = A[0, 0]
    if not a00 > 0.0:
        return False
    l00 = math.sqrt(a00)
    l10 = A[1, 0] / l00
    l20 = A[2, 0] / l00
    a11 = A[1, 1] - l10 * l10
    if not a11 > 0.0:
        return False
    l11 = math.sqrt(a11)
    l21 = (A[2, 1] - l20 * l10) / l11
    a22 = A[2, 2] - l20 * l20 - l21 * l21
    if not a22 > 0.0:
        return False
    L[0, 0] = l00
    L[0, 1] = 0.0
    L[0, 2] = 0.0
    L[1, 0] = l10
    L[1, 1] = l11
    L[1, 2] = 0.0
    L[2, 0] = l20
    L[2, 1] = l21
    L[2, 2] = math.sqrt(a22)
    return True


@njit(cache=True, error_model="numpy")
def _inv3(A, out):  # pragma: no cover - compiled
    """Inverse of the symmetric 3x3 ``A``; False if singular."""
    a00, a01, a02 = A[0, 0], A[0, 1], A[0, 2]
    a11, a12, a22 = A[1, 1], A[1, 2], A[2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not abs(det) > 1e-300:
        return False
    out[0, 0] = c00 / det
    out[0, 1] = out[1, 0] = c01 / det
    out[0, 2] = out[2, 0] = c02 / det
    out[1, 1] = (a00 * a22 - a02 * a02) / det
    out[1, 2] = out[2, 1] = (a01 * a02 - a00 * a12) / det
    out[2, 2] = (a00 * a11 - a01 * a01) / det
    return True


@njit(cache=True, error_model="numpy")
def _hermite_points(mode, L, u, out):  # pragma: no cover - compiled
    """``out[j] = mode + L u[j]`` (angle wrapped)."""
    for j in range(u.shape[0]):
        for i in range(3):
            out[j, i] = mode[i] + L[i, 0] * u[j, 0] + L[i, 1] * u[j, 1] + L[i, 2] * u[j, 2]
        out[j, 2] = _wrap(out[j, 2])


@njit(cache=True, error_model="numpy")
def _hermite_moments(pts, logf, u, logw_gh, L, out_mean, out_cov, lr):  # pragma: no cover - compiled
    """Moments of ``f`` from its values at the Gauss-Hermite nodes ``pts = mode + L u`` of
    ``g = N(mode, L L^T)``: importance ratios ``r_j = w_j f(x_j) / g(x_j)`` (``w_j`` the quadrature
    weights, ``logw_gh``) give ``eta = sum r_j`` (estimate of ``int f``), the mean ``sum r_j x_j / eta``
    and the covariance.  Writes mean and covariance; returns ``log eta``.  Exact when ``f`` is
    proportional to ``g``; ``lr`` is scratch ``(K,)``."""
    logdet = math.log(L[0, 0]) + math.log(L[1, 1]) + math.log(L[2, 2])
    c = 1.5 * math.log(2.0 * math.pi) + logdet
    for j in range(u.shape[0]):
        uu = u[j, 0] * u[j, 0] + u[j, 1] * u[j, 1] + u[j, 2] * u[j, 2]
        lr[j] = logf[j] + c + 0.5 * uu + logw_gh[j]
    return _gaussian_fit(pts, lr, out_mean, out_cov)


@njit(cache=True, error_model="numpy")
def _sample_gaussian(mean, cov, z, floor, out):  # pragma: no cover - compiled
    """``out = mean + L z`` with ``L L^T = cov + diag(floor)`` (Cholesky, 3x3)."""
    a00 = cov[0, 0] + floor[0]
    a11 = cov[1, 1] + floor[1]
    a22 = cov[2, 2] + floor[2]
    l00 = math.sqrt(a00)
    l10 = cov[1, 0] / l00
    l11 = math.sqrt(max(a11 - l10 * l10, floor[1]))
    l20 = cov[2, 0] / l00
    l21 = (cov[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(max(a22 - l20 * l20 - l21 * l21, floor[2]))
    out[0] = mean[0] + l00 * z[0]
    out[1] = mean[1] + l10 * z[0] + l11 * z[1]
    out[2] = _wrap(mean[2] + l20 * z[0] + l21 * z[1] + l22 * z[2])


@njit(cache=True, error_model="numpy")
def _propose_many(
    table,
    tx0,
    ty0,
    bits,
    inv_res,
    res,
    cells,
    pts,
    nrm,
    nrm_cov,
    pred,
    prior_std,
    z,
    kind,
    sigmas,
    lsigma,
    ell_t,
    w_t,
    log_a,
    gain,
    wgain,
    max_iter,
    min_inliers,
    n_rot,
    rot_step,
    guide,
    n_rot_guide,
    n_xy_guide,
    xy_step_guide,
    gh_u,
    gh_logw,
    out_pose,
    out_logw,
    out_info,
):  # pragma: no cover - compiled
    """Draw each particle's new pose from the improved (``kind`` 1) or the odometry (0) proposal.

    ``pred (N, 3)`` odometry predictions, ``prior_std (3,)`` motion noise in the frame of the prediction,
    ``z (N, 3)`` standard normal deviates, ``gh_u (K, 3)`` / ``gh_logw (K,)`` the quadrature nodes and
    log weights of a standard normal (:func:`hermite_nodes`).  The particle ``guide`` (if >= 0) is
    matched first with the wide search (``n_rot_guide`` rotations of ``rot_step``, ``n_xy_guide``
    translations of ``xy_step_guide`` each side); every particle's matcher
    starts from its prediction corrected by what the guide found, and falls back to a rotation search
    (``n_rot``) when few beams agree.  The target is ``L^gain x prior`` (``L`` the scan likelihood); the
    log weight increments are ``wgain`` times the log of its normalizer.  ``nrm`` are the normals of the
    likelihood, ``nrm_cov`` those of the Laplace approximation that places the nodes (point to line
    where a normal exists: flat along a wall, so the nodes reach along a corridor; see
    ``GridSLAMParams.proposal_cov``).  Writes ``out_pose (N, 3)``,
    ``out_logw (N,)`` (log weight increments) and ``out_info (N, 4)``.

    Proposal of a matched particle: the Laplace approximation ``N(x^, H^-1)`` of the target (``H`` the
    Gauss-Newton negative Hessian of tempered log-likelihood + log prior at the match ``x^``) places
    the ``K`` quadrature nodes; the target evaluated there gives mean, covariance and normalizer
    (:func:`_hermite_moments`); the pose is drawn from that Gaussian."""
    N = pred.shape[0]
    info = np.empty(3)
    floor = np.empty(3)
    log_norm = 0.0
    for i in range(3):
        v = max(prior_std[i], 1e-6)
        info[i] = 1.0 / (v * v)
        log_norm += -0.5 * math.log(2.0 * math.pi * v * v)
        floor[i] = 1e-12
    K = gh_u.shape[0]
    # correspondences of each particle's match, reused by the Laplace approximation at the same pose
    cmatch = np.empty((pts.shape[0] + 1, 3))
    cread = cmatch[: pts.shape[0]]
    lat = np.empty((K, 3))
    lw = np.empty(K)
    lr = np.empty(K)
    Hm = np.empty((3, 3))
    gv = np.empty(3)
    Sg = np.empty((3, 3))
    Lc = np.empty((3, 3))
    xs = np.empty(3)
    gm = np.empty(3)
    gc = np.empty((3, 3))
    H0 = np.zeros((0, 0))
    g0 = np.zeros(0)
    nocorr = np.zeros((0, 3))
    inv2l = 0.5 / (lsigma * lsigma)
    # one wide match of the guide particle: the odometry error it finds is common to all particles
    # (it is the error of the shared increment), so every particle's matcher starts from it
    corr_d = np.zeros(3)
    guide_ok = False
    improved = kind != 0
    if improved and guide >= 0 and n_rot_guide > 0:
        xg, _og, _lg, ng, eg = _search(
            pred[guide],
            pts,
            nrm,
            table,
            guide,
            tx0,
            ty0,
            bits,
            inv_res,
            res,
            cells,
            sigmas,
            ell_t,
            w_t,
            log_a,
            gain,
            pred[guide],
            info,
            True,
            max_iter,
            n_rot_guide,
            rot_step,
            n_xy_guide,
            xy_step_guide,
            3,
            nocorr,
        )
        if ng >= min_inliers:
            _between(pred[guide], xg, corr_d)
            guide_ok = True
    x0 = np.empty(3)
    for n in range(N):
        mu = pred[n]
        failed = True
        x = mu
        iters = 0
        n_in = 0
        if improved:
            if guide_ok:
                _compose(mu, corr_d, x0)
            else:
                x0[:] = mu
            x, _ll, n_in, iters = _match(
                x0,
                pts,
                nrm,
                table,
                n,
                tx0,
                ty0,
                bits,
                inv_res,
                res,
                cells,
                sigmas,
                ell_t,
                w_t,
                log_a,
                gain,
                mu,
                info,
                True,
                max_iter,
                min_inliers,
                n_rot,
                rot_step,
                cmatch,
            )
            failed = n_in < min_inliers
        if not failed:
            # Laplace approximation at the match (likelihood width lsigma), then the Hermite nodes;
            # its Hessian is taken with the normals ``nrm_cov`` (point to line where a wall is seen),
            # from the correspondences the matcher found at that pose (the same map search)
            _objective(
                x,
                pts,
                nrm_cov,
                table,
                n,
                tx0,
                ty0,
                bits,
                inv_res,
                res,
                cells,
                inv2l,
                ell_t,
                w_t,
                log_a,
                gain,
                mu,
                info,
                True,
                True,
                Hm,
                gv,
                cread,
                True,
                -np.inf,
            )
            if not (_inv3(Hm, Sg) and _chol3(Sg, Lc)):
                for i in range(3):
                    for j in range(3):
                        Lc[i, j] = 0.0
                    Lc[i, i] = max(prior_std[i], 1e-6)
            _hermite_points(x, Lc, gh_u, lat)
            for j in range(K):
                o, _l, _n = _objective(
                    lat[j],
                    pts,
                    nrm,
                    table,
                    n,
                    tx0,
                    ty0,
                    bits,
                    inv_res,
                    res,
                    cells,
                    inv2l,
                    ell_t,
                    w_t,
                    log_a,
                    gain,
                    mu,
                    info,
                    True,
                    False,
                    H0,
                    g0,
                    nocorr,
                    True,
                    -np.inf,
                )
                lw[j] = o + log_norm
            lse = _hermite_moments(lat, lw, gh_u, gh_logw, Lc, gm, gc, lr)
            _sample_gaussian(gm, gc, z[n], floor, xs)
            out_logw[n] = wgain * lse
        else:
            # the prior as proposal: mu + noise in the frame of mu
            c = math.cos(mu[2])
            s = math.sin(mu[2])
            a = prior_std[0] * z[n, 0]
            b = prior_std[1] * z[n, 1]
            xs[0] = mu[0] + c * a - s * b
            xs[1] = mu[1] + s * a + c * b
            xs[2] = _wrap(mu[2] + prior_std[2] * z[n, 2])
            ll, n_in = _eval(
                xs[0],
                xs[1],
                xs[2],
                pts,
                nrm,
                table,
                n,
                tx0,
                ty0,
                bits,
                inv_res,
                res,
                cells,
                inv2l,
                ell_t,
                w_t,
                log_a,
                False,
                H0,
                g0,
                nocorr,
                True,
                -np.inf,
                1.0,
                0.0,
            )
            out_logw[n] = wgain * gain * ll
        out_pose[n, 0] = xs[0]
        out_pose[n, 1] = xs[1]
        out_pose[n, 2] = xs[2]
        out_info[n, INFO_INLIERS] = n_in
        out_info[n, INFO_ITERS] = iters
        out_info[n, INFO_FAILED] = 1.0 if (failed and improved) else 0.0
        out_info[n, INFO_LOGLIK] = out_logw[n]


# ------------------------------------------------------------------------------------------------
# public wrappers
# ------------------------------------------------------------------------------------------------


def hermite_nodes(rule: str = "cubature") -> tuple[Array, Array]:
    """Nodes and log weights of a quadrature rule for a standard normal in 3 dimensions.

    Parameters
    ----------
    rule : {"cubature", "hermite"}
        ``"cubature"``: the third-degree spherical-radial rule of the cubature Kalman filter (Arasaratnam
        & Haykin 2009), 6 nodes ``+-sqrt(3) e_i`` of weight 1/6; exact for all polynomials of degree 3
        and for ``u_i^4``.  ``"hermite"``: the product Gauss-Hermite rule with 3 nodes per axis (27
        nodes ``{0, +-sqrt(3)}^3``, weights products of ``2/3, 1/6``); exact up to degree 5 in each
        coordinate.

    Returns
    -------
    u : ndarray, shape (K, 3)
        Nodes.
    log_w : ndarray, shape (K,)
        Log weights (the weights sum to 1).
    """
    if rule == "cubature":
        r = math.sqrt(3.0)
        U = np.concatenate([r * np.eye(3), -r * np.eye(3)])
        return np.ascontiguousarray(U), np.full(6, math.log(1.0 / 6.0))
    if rule == "hermite":
        x, w = np.polynomial.hermite_e.hermegauss(3)
        w = w / w.sum()
        U = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=-1).reshape(-1, 3)
        W = np.einsum("i,j,k->ijk", w, w, w).ravel()
        return np.ascontiguousarray(U), np.log(W)
    raise ValueError(f"rule: expected 'cubature' or 'hermite', got {rule!r}")


def proposal_gaussian(
    log_f: Callable[[Array], Array], mode: ArrayLike, cov: ArrayLike, *, rule: str = "cubature"
) -> tuple[Array, Array, float, Array]:
    """The Gaussian of the improved proposal, fitted to a function at Gauss-Hermite nodes.

    ``f`` is the target ``p(z | m, x) p(x | x_{t-1}, u)`` (up to a constant), ``N(mode, cov)`` its Laplace
    approximation.  With the nodes ``x_j = mode + L u_j`` (``L L^T = cov``) and weights ``w_j``, the
    ratios ``r_j = w_j f(x_j) / N(x_j; mode, cov)`` give (Grisetti et al. 2007, eqs. 14-16, 18, with the
    sample points and weights of a quadrature rule)

    * ``eta = sum_j r_j``, an estimate of ``int f(x) dx`` (the weight factor of the particle),
    * ``mean = sum_j r_j x_j / eta``, ``cov' = sum_j r_j (x_j - mean)(x_j - mean)^T / eta``.

    They are exact when ``f`` is proportional to ``N(mode, cov)``; with the 27-node rule also when ``f``
    is any Gaussian whose covariance is diagonal in the frame of ``L``.

    Parameters
    ----------
    log_f : callable
        ``(K, 3) -> (K,)`` log of the target at poses.
    mode : array_like, shape (3,)
    cov : array_like, shape (3, 3)
        Positive definite.
    rule : {"cubature", "hermite"}
        Quadrature rule (:func:`hermite_nodes`).

    Returns
    -------
    mean : ndarray, shape (3,)
    cov : ndarray, shape (3, 3)
    log_eta : float
    points : ndarray, shape (K, 3)
        The nodes.
    """
    m = np.ascontiguousarray(mode, dtype=np.float64)
    c = np.asarray(cov, dtype=np.float64)
    if m.shape != (3,):
        raise ValueError(f"mode: expected shape (3,), got {m.shape}")
    if c.shape != (3, 3) or not np.allclose(c, c.T):
        raise ValueError(f"cov: expected a symmetric (3, 3) matrix, got shape {c.shape}")
    L = np.empty((3, 3))
    if not _chol3(np.ascontiguousarray(c), L):
        raise ValueError("cov: not positive definite")
    u, lw = hermite_nodes(rule)
    pts = np.empty((u.shape[0], 3))
    _hermite_points(m, L, u, pts)
    vals = np.ascontiguousarray(log_f(pts.copy()), dtype=np.float64)
    if vals.shape != (u.shape[0],) or not np.all(np.isfinite(vals)):
        raise ValueError(f"log_f: expected {u.shape[0]} finite values, got shape {vals.shape}")
    mean = np.empty(3)
    cv = np.empty((3, 3))
    lse = _hermite_moments(pts, vals, u, lw, L, mean, cv, np.empty(u.shape[0]))
    return mean, cv, float(lse), pts


def gaussian_from_samples(points: ArrayLike, log_values: ArrayLike) -> tuple[Array, Array, float]:
    """Gaussian fitted to a function known at sample points (eqs. 14-16 of Grisetti et al. 2007).

    Parameters
    ----------
    points : array_like, shape (K, 3)
        Poses ``x_j``.
    log_values : array_like, shape (K,)
        ``log(p(z | m, x_j) p(x_j | x_{t-1}, u))``.

    Returns
    -------
    mean : ndarray, shape (3,)
        ``sum_j x_j tau_j / eta`` (angles averaged relative to ``points[0]``, wrapped).
    cov : ndarray, shape (3, 3)
        ``sum_j (x_j - mean)(x_j - mean)^T tau_j / eta``.
    log_eta : float
        ``log sum_j tau_j``, ``tau_j = exp(log_values[j])``.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    lw = np.ascontiguousarray(log_values, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise ValueError(f"points: expected shape (K, 3) with K >= 1, got {p.shape}")
    if lw.shape != (p.shape[0],):
        raise ValueError(f"log_values: expected shape ({p.shape[0]},), got {lw.shape}")
    if not np.all(np.isfinite(lw)) or not np.all(np.isfinite(p)):
        raise ValueError("points and log_values must be finite")
    m = np.empty(3)
    c = np.empty((3, 3))
    lse = _gaussian_fit(p, lw, m, c)
    return m, c, float(lse)


def _scan_arrays(points: ArrayLike, normals: ArrayLike | None) -> tuple[Array, Array]:
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points: expected shape (M, 2), got {pts.shape}")
    if normals is None:
        nrm = np.zeros_like(pts)
    else:
        nrm = np.ascontiguousarray(normals, dtype=np.float64)
        if nrm.shape != pts.shape:
            raise ValueError(f"normals: expected shape {pts.shape}, got {nrm.shape}")
    return pts, nrm


def scan_log_likelihood(
    maps: TileMaps,
    particle: int,
    poses: ArrayLike,
    points: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    sigma: float = 0.075,
    outlier: float = 0.05,
) -> Array:
    """``sum_b ell_b`` (see the module docstring) of robot poses against one particle's map.

    Parameters
    ----------
    maps : TileMaps
    particle : int
    poses : array_like, shape (P, 3)
        Robot poses in the world.
    points : array_like, shape (M, 2)
        Beam end points in the robot frame.
    normals : array_like, shape (M, 2), optional
        Their normals in the robot frame (``(0, 0)``: point-to-point); default none.
    sigma : float
        Kernel width ``s`` (metres).
    outlier : float
        ``alpha``, in (0, 1).

    Returns
    -------
    ndarray, shape (P,)
    """
    p = maps._check_particle(particle)
    x = np.asarray(poses, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"poses: expected shape (P, 3), got {x.shape}")
    pts, nrm = _scan_arrays(points, normals)
    _check_kernel(sigma, outlier)
    ell_t, w_t = beam_tables(outlier)
    H = np.zeros((0, 0))
    g = np.zeros(0)
    nocorr = np.zeros((0, 3))
    out = np.empty(x.shape[0])
    for k in range(x.shape[0]):
        out[k], _ = _eval(
            x[k, 0], x[k, 1], x[k, 2], pts, nrm, maps.table, p, maps.tx0, maps.ty0, maps.bits, maps.inv_res,
            maps.resolution, maps.cells, 0.5 / sigma**2, ell_t, w_t, math.log(outlier), False, H, g, nocorr,
            True, -np.inf, 1.0, 0.0,
        )  # fmt: skip
    return out


def _check_kernel(sigma: float, outlier: float) -> None:
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma: expected a positive number of metres, got {sigma!r}")
    if not 0.0 < outlier < 1.0:
        raise ValueError(f"outlier: expected a number in (0, 1), got {outlier!r}")


def match_scan(
    maps: TileMaps,
    particle: int,
    initial: ArrayLike,
    points: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    sigma: float = 0.05,
    levels: int = 3,
    iterations: int = 5,
    outlier: float = 0.05,
    gain: float = 1.0,
    prior_std: ArrayLike | None = None,
    min_inliers: int = 0,
    search_angle: float = 0.0,
    astep: float = 0.05,
) -> tuple[Array, float, int, int]:
    """Match one scan against one particle's map (see the module docstring).

    Parameters
    ----------
    maps : TileMaps
    particle : int
    initial : array_like, shape (3,)
        Start pose (robot frame in the world), e.g. the odometry prediction.
    points : array_like, shape (M, 2)
        End points of the beams in the robot frame.
    normals : array_like, shape (M, 2), optional
        Their normals (robot frame); default point-to-point.
    sigma : float
        Final kernel width; the matcher starts at ``2**(levels-1) * sigma``.
    levels : int
        Kernel widths.
    iterations : int
        Levenberg-Marquardt iterations per width at most.
    outlier : float
        ``alpha``.
    gain : float
        Factor of the log-likelihood (``1 / ogain``).
    prior_std : array_like, shape (3,), optional
        Standard deviations of a Gaussian prior centred on ``initial`` in its frame; none by default.
    min_inliers : int
        Below this many agreeing beams the matcher also starts from the best rotations of ``initial``
        within ``search_angle`` (steps of ``astep / 2``) and keeps the better result.
    search_angle, astep : float
        Radians.

    Returns
    -------
    pose : ndarray, shape (3,)
    loglik : float
        ``sum_b ell_b`` at ``pose`` with width ``sigma``.
    inliers : int
        Beams with responsibility above one half.
    iterations : int
        Iterations used.
    """
    p = maps._check_particle(particle)
    x0 = np.ascontiguousarray(initial, dtype=np.float64)
    if x0.shape != (3,):
        raise ValueError(f"initial: expected shape (3,), got {x0.shape}")
    pts, nrm = _scan_arrays(points, normals)
    _check_kernel(sigma, outlier)
    if levels < 1 or iterations < 1:
        raise ValueError(f"levels and iterations must be >= 1, got {levels}, {iterations}")
    use_prior = prior_std is not None
    if use_prior:
        ps = np.asarray(prior_std, dtype=np.float64)
        if ps.shape != (3,) or not np.all(ps > 0):
            raise ValueError(f"prior_std: expected 3 positive numbers, got {prior_std!r}")
        info = 1.0 / ps**2
    else:
        info = np.ones(3)
    sigmas = sigma * 2.0 ** np.arange(levels - 1, -1, -1, dtype=np.float64)
    ell_t, w_t = beam_tables(outlier)
    x, ll, n_in, iters = _match(
        x0, pts, nrm, maps.table, p, maps.tx0, maps.ty0, maps.bits, maps.inv_res, maps.resolution, maps.cells,
        sigmas, ell_t, w_t, math.log(outlier), float(gain), x0.copy(), info, use_prior, int(iterations),
        int(min_inliers), int(round(search_angle / (0.5 * astep))), 0.5 * astep, np.zeros((0, 3)),
    )  # fmt: skip
    return x, float(ll), int(n_in), int(iters)
