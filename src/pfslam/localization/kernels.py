"""Numba kernels for the Monte Carlo localization hot path.

Pure functions compiled with ``numba.njit(cache=True)``; they never draw random numbers (the caller
draws normals/uniforms from its ``numpy.random.Generator`` and passes them in, ``docs/design.md``) and
they write into caller-provided output arrays where that saves an allocation.  The Python wrappers in
:mod:`pfslam.localization.mcl` check shapes and dtypes.

Implemented here:

* :func:`field_loglik_kernel` — likelihood-field weighting (Thrun, Burgard & Fox, *Probabilistic
  Robotics*, Table 6.3) against a precomputed per-cell log-likelihood table, bilinearly
  interpolated at each beam end point.
* :func:`beam_loglik_kernel` — beam model (Table 6.1) from expected ranges (cast exactly by
  :func:`pfslam.maps.cast_rays` with its free-square index).
* :func:`normalize_kernel` — log-sum-exp normalization of log-weights.
* :func:`temper_kernel` — the largest tempering exponent ``beta`` that keeps the effective sample
  size of ``logw + beta ll`` above a target (bisection; annealed importance sampling, Neal 2001).
* :func:`kld_draw_kernel` — the sequential draw of KLD sampling (Fox 2003, Table 1; Thrun et al.
  Table 8.4): i.i.d. draws from the weights (or, with the augmented-MCL probability, from a pool of
  random poses), bins counted as they fill, stop at Fox's chi-square bound.
* :func:`cluster_kernel` — connected components of occupied histogram bins (26-neighbourhood,
  heading wrapped), as AMCL's kd-tree clustering.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi
#: Fast-math flags of the kernels: fused multiply-add and reassociation (vectorized sums).  Not
#: ``fastmath=True``: with it the same input gave results that differed in the last bits between a
#: run that compiled the kernels and a run that loaded them from numba's cache (measured on the
#: likelihood-field kernels; ``tests/test_compile_determinism.py``); with these two flags they agree,
#: at the same speed.
_FM = {"contract", "reassoc"}


@njit(cache=True, inline="always")
def _wrap(a):
    return (a + math.pi) % TWO_PI - math.pi


# ------------------------------------------------------------------------------ likelihood field


@njit(cache=True, fastmath=_FM, inline="always")
def _laser_in_grid(particles, i, offset, ox, oy, inv):  # pragma: no cover - compiled
    """Laser of particle ``i`` (robot pose ``particles[i] (+) offset``) in grid units from the origin
    ``(ox, oy)`` (``inv`` cells per metre), with the cosine and sine of its heading."""
    c = math.cos(particles[i, 2])
    s = math.sin(particles[i, 2])
    lx = particles[i, 0] + c * offset[0] - s * offset[1]
    ly = particles[i, 1] + s * offset[0] + c * offset[1]
    lt = particles[i, 2] + offset[2]
    return (lx - ox) * inv, (ly - oy) * inv, math.cos(lt), math.sin(lt)


@njit(cache=True, fastmath=_FM)
def field_loglik_kernel(particles, offset, ex, ey, table, res, ox, oy, outside, out):
    """Sum of per-beam log-likelihoods read from a per-cell table at the beam end points.

    Parameters
    ----------
    particles : (N, 3) float64
        Robot poses.
    offset : (3,) float64
        Laser pose in the robot frame.
    ex, ey : (B,) float64
        Beam end points in the laser frame (``r cos a``, ``r sin a``) of the beams used.
    table : (H, W) float32
        Log-likelihood of an end point at each cell centre (``[iy, ix]``).
    res, ox, oy : float
        Grid resolution and origin (outer corner of cell (0, 0)).
    outside : float
        Log-likelihood of an end point outside the table (bilinear support).
    out : (N,) float64
        Summed log-likelihoods.
    """
    h, w = table.shape
    inv = 1.0 / res
    nb = ex.shape[0]
    for i in range(particles.shape[0]):
        gx0, gy0, cl, sl = _laser_in_grid(particles, i, offset, ox, oy, inv)
        gx0 -= 0.5  # bilinear: coordinates from the cell centres
        gy0 -= 0.5
        acc = 0.0
        for b in range(nb):
            gx = gx0 + (cl * ex[b] - sl * ey[b]) * inv
            gy = gy0 + (sl * ex[b] + cl * ey[b]) * inv
            fx = math.floor(gx)
            fy = math.floor(gy)
            ix = int(fx)
            iy = int(fy)
            if ix >= 0 and iy >= 0 and ix < w - 1 and iy < h - 1:
                ax = gx - fx
                ay = gy - fy
                v0 = table[iy, ix] + ax * (table[iy, ix + 1] - table[iy, ix])
                v1 = table[iy + 1, ix] + ax * (table[iy + 1, ix + 1] - table[iy + 1, ix])
                acc += v0 + ay * (v1 - v0)
            else:
                acc += outside
        out[i] = acc


@njit(cache=True, fastmath=_FM)
def field_loglik_skip_kernel(
    particles, offset, ex, ey, table, dist, res, ox, oy, outside, d_skip, threshold, error, out, use
):  # pragma: no cover - compiled
    """:func:`field_loglik_kernel` with beam skipping: a beam whose end point lies within ``d_skip`` of
    an obstacle (``dist (H, W)``, nearest cell) for fewer than ``threshold`` of the particles is left
    out for all of them -- most likely it hit something the map does not hold; when more than
    ``error * B`` beams would be left out, all are used (the belief, not the scan, is then in doubt).
    The fraction is counted over at most 256 particles, evenly strided (all of them up to 511).
    Writes ``use (B,)`` (the beams kept) and returns the number of beams left out."""
    h, w = table.shape
    inv = 1.0 / res
    n = particles.shape[0]
    nb = ex.shape[0]
    stride = max(1, n // 256)
    agree = np.zeros(nb, dtype=np.int64)
    counted = 0
    for i in range(0, n, stride):
        counted += 1
        gx0, gy0, cl, sl = _laser_in_grid(particles, i, offset, ox, oy, inv)
        for b in range(nb):
            ix = int(math.floor(gx0 + (cl * ex[b] - sl * ey[b]) * inv))
            iy = int(math.floor(gy0 + (sl * ex[b] + cl * ey[b]) * inv))
            if ix >= 0 and iy >= 0 and ix < w and iy < h and dist[iy, ix] < d_skip:
                agree[b] += 1
    skipped = 0
    for b in range(nb):
        use[b] = agree[b] >= threshold * counted
        if not use[b]:
            skipped += 1
    if skipped > error * nb:
        use[:] = True
        skipped = 0
    if skipped == 0:
        field_loglik_kernel(particles, offset, ex, ey, table, res, ox, oy, outside, out)
        return 0
    k = 0
    ux = np.empty(nb - skipped)
    uy = np.empty(nb - skipped)
    for b in range(nb):
        if use[b]:
            ux[k] = ex[b]
            uy[k] = ey[b]
            k += 1
    field_loglik_kernel(particles, offset, ux, uy, table, res, ox, oy, outside, out)
    return skipped


# ------------------------------------------------------------------------------------ beam model


@njit(cache=True, fastmath=_FM, inline="always")
def _beam_p(z, zs, max_range, c_hit, inv_s, p_rand, e_short, lam, normalize):
    """Density of reading ``z < max_range`` given the expected range ``zs`` (Table 6.1); ``>= p_rand``."""
    e = (z - zs) * inv_s
    ph = c_hit * math.exp(-0.5 * e * e) if abs(e) < 40.0 else 0.0
    if normalize:
        lo = zs * inv_s
        hi = (max_range - zs) * inv_s
        if lo < 6.0 or hi < 6.0:
            eta = 0.5 * (math.erf(hi * 0.7071067811865476) + math.erf(lo * 0.7071067811865476))
            if eta > 1e-12:
                ph /= eta
    p = ph + p_rand
    if z <= zs:
        ps = e_short
        if normalize:
            eta2 = -math.expm1(-lam * zs)
            if eta2 > 1e-12:
                ps /= eta2
            else:
                ps = 0.0
        p += ps
    return p


@njit(cache=True, fastmath=_FM)
def beam_loglik_kernel(expected, ranges, max_range, params, normalize, out, per_beam):
    """Beam-model log-likelihoods ``(N,)`` of one scan given the expected ranges (Table 6.1).

    Parameters
    ----------
    expected : (N, B) float64
        Ray-cast ranges ``z*`` of every beam for every particle (clipped to ``[0, max_range]``).
    ranges : (B,) float64
        Measured ranges (``>= max_range``: a max-range reading).
    max_range : float
    params : (6,) float64
        ``(z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short)``.
    normalize : bool
        Renormalize the hit density on ``[0, max_range]`` and the short one on ``[0, z*]`` (eqs. 6.6,
        6.9); else ``eta = 1`` (as ROS AMCL).
    out : (N,) float64
        Summed log densities.
    per_beam : (N, B) or (0, 0) float64
        Receives the per-beam log densities unless empty.

    Notes
    -----
    Per beam::

        p = z_hit N(z; z*, sigma^2) eta_hit + z_short lambda e^(-lambda z) eta_short [z <= z*]
            + z_rand / max_range                                     for z < max_range
        p = z_max                                                    for z >= max_range

    as :class:`pfslam.models.BeamModel`.
    """
    n, nb = expected.shape
    keep = per_beam.shape[0] == n
    z_short = params[1]
    z_max = params[2]
    sigma = params[4]
    lam = params[5]
    inv_s = 1.0 / sigma
    c_hit = params[0] * inv_s / math.sqrt(TWO_PI)
    p_rand = params[3] / max_range
    e_short = np.empty(nb)
    is_max = np.empty(nb, dtype=np.bool_)
    for b in range(nb):
        is_max[b] = ranges[b] >= max_range
        e_short[b] = z_short * lam * math.exp(-lam * ranges[b])
    log_pmax = math.log(z_max) if z_max > 0 else -690.0
    for i in range(n):
        acc = 0.0
        prod = 1.0  # densities multiplied in groups, one log per group: each is in [p_rand, ~c_hit]
        k = 0
        for b in range(nb):
            if is_max[b]:
                acc += log_pmax
                if keep:
                    per_beam[i, b] = log_pmax
                continue
            zs = min(max(expected[i, b], 0.0), max_range)
            p = _beam_p(ranges[b], zs, max_range, c_hit, inv_s, p_rand, e_short[b], lam, normalize)
            if keep:
                per_beam[i, b] = math.log(p)
            prod *= p
            k += 1
            if k == 8 or prod < 1e-250 or prod > 1e250:
                acc += math.log(prod)
                prod = 1.0
                k = 0
        out[i] = acc + math.log(prod)


# ------------------------------------------------------------------------------------ resampling


@njit(cache=True)
def normalize_kernel(logw, out):
    """Log-sum-exp normalization: writes normalized weights ``(N,)`` to ``out``; returns ``log sum exp``."""
    m = -np.inf
    for i in range(logw.shape[0]):
        if logw[i] > m:
            m = logw[i]
    if not np.isfinite(m):
        v = 1.0 / logw.shape[0]
        for i in range(logw.shape[0]):
            out[i] = v
        return -np.inf
    tot = 0.0
    for i in range(logw.shape[0]):
        out[i] = math.exp(logw[i] - m)
        tot += out[i]
    for i in range(logw.shape[0]):
        out[i] /= tot
    return m + math.log(tot)


@njit(cache=True)
def _ess_tempered(logw, ll, beta):
    m = -np.inf
    for i in range(logw.shape[0]):
        v = logw[i] + beta * ll[i]
        if v > m:
            m = v
    if not math.isfinite(m):
        return 0.0
    s1 = 0.0
    s2 = 0.0
    for i in range(logw.shape[0]):
        e = math.exp(logw[i] + beta * ll[i] - m)
        s1 += e
        s2 += e * e
    return s1 * s1 / s2


@njit(cache=True)
def temper_kernel(logw, ll, target, iters):
    """Largest ``beta`` in ``(0, 1]`` with ``ESS(logw + beta ll) >= target`` (bisection).

    Parameters
    ----------
    logw, ll : (N,) float64
        Log-weights and log-likelihoods, both finite (the caller drops the others).
    target : float
        Minimum effective sample size.
    iters : int
        Bisection steps.

    Returns
    -------
    float
        1 if the untempered update already keeps the ESS, else the bisection's lower end (at least
        ``1e-6``).  The ESS decreases as ``beta`` grows, so the bisection brackets the answer.
    """
    if logw.shape[0] < 2 or _ess_tempered(logw, ll, 1.0) >= target:
        return 1.0
    lo = 0.0
    hi = 1.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if _ess_tempered(logw, ll, mid) >= target:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-6)


@njit(cache=True)
def kld_bound(k, err, z):
    """Fox's KLD sample-size bound (Fox 2003, eq. 12) for ``k`` occupied bins.

    ``n = (k - 1) / (2 err) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3`` (the Wilson-Hilferty
    approximation of ``chi2_{k-1, 1-delta} / (2 err)``); ``0`` for ``k <= 1``.
    """
    if k <= 1:
        return 0.0
    km = k - 1.0
    a = 2.0 / (9.0 * km)
    b = 1.0 - a + math.sqrt(a) * z
    return km / (2.0 * err) * b * b * b


@njit(cache=True)
def kld_draw_kernel(cum, pkeys, rkeys, n_keys, u_pick, u_inject, p_inject, n_min, n_max, err, z, choice):
    """Sequential KLD-sampling draw (Fox 2003, Table 1).

    Parameters
    ----------
    cum : (N,) float64
        Cumulative normalized weights (last entry 1).
    pkeys : (N,) int64
        Dense histogram-bin index (``0 .. n_keys-1``) of each particle.
    rkeys : (R,) int64
        Dense bin index of each pooled random pose (``R >= n_max`` when ``p_inject > 0``, else unused).
    u_pick, u_inject : (n_max,) float64
        Uniform draws: which particle, and whether the draw is a random pose instead.
    p_inject : float
        Probability that a draw is a random pose (augmented MCL).
    n_min, n_max : int
        Bounds on the number of samples.
    err, z : float
        KLD error bound and upper standard normal quantile ``z_{1-delta}``.
    choice : (n_max,) int64
        Output: ``i >= 0`` a copy of particle ``i``; ``-(r + 1)`` random pose ``r``.

    Returns
    -------
    m : int
        Number of samples drawn.
    k : int
        Number of occupied bins among them.
    """
    n = cum.shape[0]
    seen = np.zeros(n_keys, dtype=np.bool_)
    k = 0
    m = 0
    while m < n_max:
        if p_inject > 0.0 and u_inject[m] < p_inject:
            choice[m] = -(m + 1)
            key = rkeys[m]
        else:
            u = u_pick[m]
            lo = 0
            hi = n - 1
            while lo < hi:
                mid = (lo + hi) // 2
                if cum[mid] < u:
                    lo = mid + 1
                else:
                    hi = mid
            choice[m] = lo
            key = pkeys[lo]
        if not seen[key]:
            seen[key] = True
            k += 1
        m += 1
        if m >= n_min and m >= kld_bound(k, err, z):
            break
    return m, k


# ------------------------------------------------------------------------------------ histogram bins


@njit(cache=True)
def bin_index_kernel(poses, bxy, bth, out):
    """Histogram-bin indices ``(N, 3)`` int64 of poses ``(N, 3)`` on a grid of ``bxy`` m and ``bth`` rad.

    ``out[i] = (floor(x / bxy), floor(y / bxy), floor((theta + pi) / bth))``, the heading index in
    ``0 .. nt-1`` with ``nt = ceil(2 pi / bth)``; returns ``nt``.
    """
    nt = int(math.ceil(TWO_PI / bth - 1e-9))
    for i in range(poses.shape[0]):
        out[i, 0] = int(math.floor(poses[i, 0] / bxy))
        out[i, 1] = int(math.floor(poses[i, 1] / bxy))
        it = int(math.floor((_wrap(poses[i, 2]) + math.pi) / bth))
        out[i, 2] = min(max(it, 0), nt - 1)
    return nt


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def cluster_kernel(bx, by, bt, nt, w, labels):
    """Connected components of occupied bins.

    Parameters
    ----------
    bx, by, bt : (N,) int64
        Bin indices of each particle (``0 <= bt < nt``; heading bins wrap around).
    nt : int
        Number of heading bins.
    w : (N,) float64
        Normalized weights.
    labels : (N,) int64
        Output: component of each particle, ``0 .. C-1`` ordered by first appearance in key order.

    Returns
    -------
    comp_w : (C,) float64
        Total weight of each component.
    """
    n = bx.shape[0]
    minx = bx.min()
    miny = by.min()
    ny = by.max() - miny + 3
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = ((bx[i] - minx + 1) * ny + (by[i] - miny + 1)) * nt + bt[i]
    order = np.argsort(keys)
    uniq = np.empty(n, dtype=np.int64)
    ui = np.empty(n, dtype=np.int64)
    k = -1
    last = -1
    for j in range(n):
        key = keys[order[j]]
        if k < 0 or key != last:
            k += 1
            uniq[k] = key
            last = key
        ui[order[j]] = k
    nk = k + 1
    uniq = uniq[:nk]
    parent = np.arange(nk)
    for u in range(nk):
        key = uniq[u]
        t = key % nt
        rest = key // nt
        yy = rest % ny
        xx = rest // ny
        for ddx in range(-1, 2):
            for ddy in range(-1, 2):
                for ddt in range(-1, 2):
                    if ddx == 0 and ddy == 0 and ddt == 0:
                        continue
                    t2 = (t + ddt) % nt
                    k2 = ((xx + ddx) * ny + (yy + ddy)) * nt + t2
                    lo = 0
                    hi = nk - 1
                    found = -1
                    while lo <= hi:
                        mid = (lo + hi) // 2
                        if uniq[mid] < k2:
                            lo = mid + 1
                        elif uniq[mid] > k2:
                            hi = mid - 1
                        else:
                            found = mid
                            break
                    if found >= 0:
                        ra = _find(parent, u)
                        rb = _find(parent, found)
                        if ra != rb:
                            if ra < rb:
                                parent[rb] = ra
                            else:
                                parent[ra] = rb
    root_label = np.full(nk, -1, dtype=np.int64)
    c = 0
    for u in range(nk):
        r = _find(parent, u)
        if root_label[r] < 0:
            root_label[r] = c
            c += 1
    comp_w = np.zeros(c)
    for i in range(n):
        lab = root_label[_find(parent, ui[i])]
        labels[i] = lab
        comp_w[lab] += w[i]
    return comp_w
