"""O(N^2) kernel sums in log space, exact and fast, for the marginal particle filter.

The marginal particle filter (Klaas, de Freitas & Doucet, UAI 2005, sec. 3-4) and the marginal
particle score (Poyiadjis, Doucet & Singh, Biometrika 2011, sec. 3.2) need, for every new particle
``x_i``, mixture densities over all ``M`` previous particles::

    out_i = log sum_j exp(log_w_j) k(x_i | s_j)          (i = 1..N, j = 1..M)

This module computes them

* **exactly**, in numba, for Gaussian kernels ``k(x | s_j) = N(x; m_j, Sigma)`` with a shared
  covariance (:func:`gaussian_log_kernel_sum`, :class:`GaussianKernel`), for 1-D Gaussian kernels
  with a variance per source (:func:`scalar_gaussian_log_kernel_sum`,
  :class:`ScalarGaussianKernel`, e.g. a proposal linearized at each particle), for any kernel given as a
  numba-compiled function ``logk(x (d,), s (e,), params (p,)) -> float``
  (:func:`njit_log_kernel_sum`, :class:`NjitKernel`), and for any NumPy function that broadcasts
  over pairs (:func:`callable_log_kernel_sum`, :class:`CallableKernel`; a motion model's
  ``log_prob(new, old, u)`` is one);
* **fast**, in ``O(N + M + G log G)`` for Gaussian kernels in up to 4 dimensions, with an
  a-priori error bound (:func:`fast_gauss_sum`, below), and per-target *relative* error at most
  ``rtol`` guaranteed by an exact fallback where the a-priori bound is not enough.

Exact Gaussian sums
-------------------
Targets and means are whitened with the Cholesky factor of ``Sigma`` (``u = L^-1 x``), so each
term is ``exp(a_j - |u_i - v_j|^2 / 2)`` with ``a_j = log_w_j - max(log_w) <= 0``: every exponent
is ``<= 0`` and the sums are accumulated with a *fixed* shift, block by block of sources (so a block
of means stays in the L1/L2 cache while all targets stream past it), in a branch-free loop that
LLVM vectorizes.  The exponential is evaluated by :func:`_exp_le0` (Cody-Waite reduction, a degree
11 Taylor polynomial on ``|r| <= ln 2 / 2``, the power of two built from its exponent bits; relative
error below 1e-14, see the tests).  Exponents below ``-708`` count as 0; a target whose scaled sum
falls below ``1e-250`` (a target far from every mean) is recomputed with its own maximum, so the
result is accurate to round-off for every target.

Fast Gaussian sums: grid interpolation with an a-priori bound
------------------------------------------------------------
In whitened coordinates the sum is ``S(u) = sum_j w_j K(u - v_j)``, ``K(r) = exp(-|r|^2 / 2)``,
a smooth function.  On a regular grid of spacing ``h`` (``h`` in units of the kernel's standard
deviation) and with tensor-product Lagrange interpolation of even order ``p`` (the ``p`` nodes
nearest the point, which lies in their central cell):

1. *anterpolation*: each source spreads its weight onto its ``p^d`` grid nodes,
   ``W_g = sum_j w_j l_g(v_j)``  (interpolating ``v -> K(u - v)``);
2. *grid convolution*: ``T_g = sum_g' K(g - g') W_g'``, separable, taps beyond ``m_c h`` dropped;
3. *interpolation* at each target: ``S_hat(u) = sum_g l_g(u) T_g``.

A 1-D Lagrange interpolant of a function ``f`` errs by at most ``max |f^(p)| / p! * h^p * Omega_p``,
``Omega_p = max_{0<=t<=1} prod_o |t - o|`` over the node offsets ``o``; for ``K`` Cramer's inequality
gives ``|d^p/dr^p exp(-r^2/2)| = |He_p(r)| exp(-r^2/2) <= 1.0865 sqrt(p!)``.  Let
``e_1 = 1.0865 sqrt(p!) / p! * h^p * Omega_p`` and ``Lambda_p`` the Lebesgue constant on the central
cell.  A tensor-product interpolant of a product of ``d`` such factors errs by at most
``G_d e_1``, ``G_d = 1 + Lambda + ... + Lambda^(d-1)``, and ``sum_g |W_g| <= Lambda^d sum_j w_j``;
so, for every target (:func:`fast_gauss_error_bound`)::

    |S_hat(u) - S(u)| <= B sum_j w_j,
    B = G_d e_1 (1 + Lambda^d) + d Lambda^(2d) exp(-((m_c + 1) h)^2 / 2)

``B`` is relative to the kernel's peak (``S <= sum_j w_j``).  :func:`fast_gauss_sum` picks ``h``
and ``m_c`` from the requested ``B`` (default ``rtol * 1e-3``).  The *relative* error of target
``i`` is then at most ``B sum w / (S_hat_i - B sum w)``; targets where that exceeds ``rtol`` (those
in the far tails of the mixture, typically a few per mille or none) are summed exactly.  The
whole sum costs ``O((N + M) p^d d + G d m_c)`` for ``G`` grid nodes, linear in ``N`` for a fixed
spread of the particles (in units of the kernel width), and the returned log-sums satisfy
``|out_i - exact_i| <= -log(1 - rtol)`` for every ``i``.

Randomness: nothing here draws, except the ``sample`` methods of the kernel objects, which take an
``rng``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.ndimage
from llvmlite import ir
from numba import njit
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "CallableKernel",
    "FastSumInfo",
    "MAX_FAST_LEVELS",
    "GaussianKernel",
    "NjitKernel",
    "ScalarGaussianKernel",
    "callable_log_kernel_sum",
    "fast_gauss_error_bound",
    "default_fast_order",
    "fast_gauss_sum",
    "gaussian_log_kernel_sum",
    "log_kernel_matrix_sum",
    "njit_log_kernel_sum",
    "quantize_variances",
    "scalar_gaussian_log_kernel_sum",
]

_LOG_2PI = math.log(2.0 * math.pi)
#: Scaled sums below this are recomputed with a per-target shift (see module notes).
_TINY = 1e-250
#: Cramer's constant: |He_n(x)| exp(-x^2/4) <= _CRAMER sqrt(n!) (rounded up from 1.086435).
_CRAMER = 1.0865
#: Largest number of grid nodes the fast method allocates.
_MAX_GRID = 20_000_000


# --------------------------------------------------------------------------------------------
# the exponential used in the hot loops
# --------------------------------------------------------------------------------------------


@intrinsic
def _bits_to_f64(typingctx, x):  # pragma: no cover - compiled
    """Reinterpret the bits of an int64 as a float64 (an LLVM bitcast)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.0 / math.log(2.0)
_E3, _E4, _E5, _E6, _E7, _E8, _E9, _E10, _E11 = (1.0 / math.factorial(k) for k in range(3, 12))


@njit(cache=True, inline="always", fastmath={"contract"})
def _exp_le0(x):  # pragma: no cover - compiled
    """``exp(x)`` for ``x <= 709``; 0 for ``x <= -708`` (and ``-inf``).  Relative error < 1e-14.

    ``x = k ln2 + r`` with ``|r| <= ln2 / 2`` (two-part ln 2), ``exp(r)`` by its Taylor polynomial
    of degree 11 (remainder < 2e-17), ``2^k`` from the exponent bits.  Branch-free, so loops
    over it vectorize.
    """
    xc = max(x, -708.0)
    kf = math.floor(xc * _INV_LN2 + 0.5)
    r = (xc - kf * _LN2_HI) - kf * _LN2_LO
    p = 1.0 + r * (
        1.0
        + r
        * (
            0.5
            + r
            * (
                _E3
                + r
                * (_E4 + r * (_E5 + r * (_E6 + r * (_E7 + r * (_E8 + r * (_E9 + r * (_E10 + r * _E11)))))))
            )
        )
    )
    v = p * _bits_to_f64((np.int64(kf) + 1023) << 52)
    return v if x > -708.0 else 0.0


@njit(cache=True)
def _exp_array(x):  # pragma: no cover - compiled
    """:func:`_exp_le0` over an array (for tests)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = _exp_le0(x[i])
    return out


# --------------------------------------------------------------------------------------------
# exact Gaussian sums (whitened): s_i += sum_j exp(a_j - |u_i - v_j|^2 / 2)
# --------------------------------------------------------------------------------------------

_FM = {"contract", "reassoc"}  # reassociation lets LLVM vectorize the reductions


@njit(cache=True, fastmath=_FM)
def _gsum_d1(U, V, a, out, j0, j1):  # pragma: no cover - compiled
    v0 = V[0]
    for i in range(U.shape[0]):
        u0 = U[i, 0]
        s = 0.0
        for j in range(j0, j1):
            d0 = u0 - v0[j]
            s += _exp_le0(a[j] - 0.5 * (d0 * d0))
        out[i] += s


@njit(cache=True, fastmath=_FM)
def _gsum_d2(U, V, a, out, j0, j1):  # pragma: no cover - compiled
    v0 = V[0]
    v1 = V[1]
    for i in range(U.shape[0]):
        u0 = U[i, 0]
        u1 = U[i, 1]
        s = 0.0
        for j in range(j0, j1):
            d0 = u0 - v0[j]
            d1 = u1 - v1[j]
            s += _exp_le0(a[j] - 0.5 * (d0 * d0 + d1 * d1))
        out[i] += s


@njit(cache=True, fastmath=_FM)
def _gsum_d3(U, V, a, out, j0, j1):  # pragma: no cover - compiled
    v0 = V[0]
    v1 = V[1]
    v2 = V[2]
    for i in range(U.shape[0]):
        u0 = U[i, 0]
        u1 = U[i, 1]
        u2 = U[i, 2]
        s = 0.0
        for j in range(j0, j1):
            d0 = u0 - v0[j]
            d1 = u1 - v1[j]
            d2 = u2 - v2[j]
            s += _exp_le0(a[j] - 0.5 * (d0 * d0 + d1 * d1 + d2 * d2))
        out[i] += s


@njit(cache=True, fastmath=_FM)
def _gsum_dn(U, V, a, out, j0, j1):  # pragma: no cover - compiled
    """Any dimension: the squared distances of a block first, then the exponentials."""
    d = U.shape[1]
    nb = j1 - j0
    q = np.empty(nb)
    for i in range(U.shape[0]):
        for j in range(nb):
            q[j] = 0.0
        for k in range(d):
            uk = U[i, k]
            vk = V[k]
            for j in range(nb):
                t = uk - vk[j0 + j]
                q[j] += t * t
        s = 0.0
        for j in range(nb):
            s += _exp_le0(a[j0 + j] - 0.5 * q[j])
        out[i] += s


@njit(cache=True)
def _gsum_blocked(U, V, a, block):  # pragma: no cover - compiled
    """``out_i = sum_j exp(a_j - |U_i - V_j|^2 / 2)`` over source blocks of ``block``."""
    n = U.shape[0]
    m = V.shape[1]
    d = U.shape[1]
    out = np.zeros(n)
    for j0 in range(0, m, block):
        j1 = min(m, j0 + block)
        if d == 1:
            _gsum_d1(U, V, a, out, j0, j1)
        elif d == 2:
            _gsum_d2(U, V, a, out, j0, j1)
        elif d == 3:
            _gsum_d3(U, V, a, out, j0, j1)
        else:
            _gsum_dn(U, V, a, out, j0, j1)
    return out


@njit(cache=True, fastmath=_FM)
def _hsum_1d(x, m, prec, a, out, j0, j1):  # pragma: no cover - compiled
    """``out_i += sum_j exp(a_j - prec_j (x_i - m_j)^2 / 2)`` (per-source precisions, 1-D)."""
    for i in range(x.shape[0]):
        xi = x[i]
        s = 0.0
        for j in range(j0, j1):
            d = xi - m[j]
            s += _exp_le0(a[j] - 0.5 * prec[j] * (d * d))
        out[i] += s


@njit(cache=True)
def _hsum_blocked(x, m, prec, a, block):  # pragma: no cover - compiled
    out = np.zeros(x.shape[0])
    for j0 in range(0, m.shape[0], block):
        _hsum_1d(x, m, prec, a, out, j0, min(m.shape[0], j0 + block))
    return out


@njit(cache=True)
def _hsum_shifted(x, m, prec, a, idx, out_log):  # pragma: no cover - compiled
    for t in range(idx.shape[0]):
        i = idx[t]
        mx = -np.inf
        for j in range(m.shape[0]):
            d = x[i] - m[j]
            e = a[j] - 0.5 * prec[j] * d * d
            if e > mx:
                mx = e
        if mx == -np.inf:
            out_log[i] = -np.inf
            continue
        s = 0.0
        for j in range(m.shape[0]):
            d = x[i] - m[j]
            s += math.exp(a[j] - 0.5 * prec[j] * d * d - mx)
        out_log[i] = mx + math.log(s)


@njit(cache=True)
def _gsum_shifted(U, V, a, idx, out_log):  # pragma: no cover - compiled
    """For targets ``idx``: ``log sum_j exp(a_j - |U_i - V_j|^2 / 2)`` with a per-target maximum."""
    d = U.shape[1]
    m = V.shape[1]
    for t in range(idx.shape[0]):
        i = idx[t]
        mx = -np.inf
        for j in range(m):
            q = 0.0
            for k in range(d):
                r = U[i, k] - V[k, j]
                q += r * r
            e = a[j] - 0.5 * q
            if e > mx:
                mx = e
        if mx == -np.inf:
            out_log[i] = -np.inf
            continue
        s = 0.0
        for j in range(m):
            q = 0.0
            for k in range(d):
                r = U[i, k] - V[k, j]
                q += r * r
            s += math.exp(a[j] - 0.5 * q - mx)
        out_log[i] = mx + math.log(s)


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------


def _as_points(x: ArrayLike, name: str, d: int | None = None) -> Array:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1 and d == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"{name}: expected shape (N, d) with N >= 1, got {np.shape(x)}")
    if d is not None and a.shape[1] != d:
        raise ValueError(f"{name}: expected {d} columns, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _as_log_w(log_w: ArrayLike | None, m: int, name: str) -> Array:
    if log_w is None:
        return np.full(m, -math.log(m))
    lw = np.asarray(log_w, dtype=np.float64)
    if lw.shape != (m,):
        raise ValueError(f"{name}: log_w must have shape ({m},), got {lw.shape}")
    if np.isnan(lw).any() or np.isposinf(lw).any():
        raise ValueError(f"{name}: log_w contains NaN or +inf")
    return lw


def _chol(cov: ArrayLike, d: int, name: str) -> Array:
    c = np.asarray(cov, dtype=np.float64)
    if c.ndim == 0 and d == 1:
        c = c.reshape(1, 1)
    if c.shape != (d, d):
        raise ValueError(f"{name}: cov must have shape ({d}, {d}), got {c.shape}")
    if not np.isfinite(c).all() or not np.allclose(c, c.T, rtol=1e-10, atol=0.0):
        raise ValueError(f"{name}: cov must be finite and symmetric")
    try:
        return np.linalg.cholesky(c)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"{name}: cov must be positive definite") from exc


def _whiten(x: Array, L: Array, centre: Array) -> Array:
    if L.shape[0] == 1:
        return (x - centre) / L[0, 0]
    Li = np.linalg.inv(L)  # 3x3 at most: NumPy is ~4x quicker than a BLAS triangular solve here
    return (x - centre) @ Li.T


# --------------------------------------------------------------------------------------------
# public: exact Gaussian sums
# --------------------------------------------------------------------------------------------


def _gauss_exact_whitened(U: Array, Vt: Array, a: Array, block: int) -> Array:
    """``log sum_j exp(a_j - |U_i - V_j|^2 / 2)`` for ``a <= 0`` (``Vt`` is ``(d, M)``)."""
    s = _gsum_blocked(U, Vt, a, int(block))
    with np.errstate(divide="ignore"):
        out = np.log(s)
    bad = np.flatnonzero(~(s >= _TINY))
    if bad.size:
        _gsum_shifted(U, Vt, a, bad.astype(np.int64), out)
    return out


def gaussian_log_kernel_sum(
    targets: ArrayLike,
    means: ArrayLike,
    cov: ArrayLike,
    log_w: ArrayLike | None = None,
    *,
    method: str = "exact",
    rtol: float = 1e-4,
    order: int | None = None,
    block: int = 2048,
) -> Array:
    """``log sum_j exp(log_w_j) N(x_i; m_j, Sigma)`` for every target, exact or fast.

    Parameters
    ----------
    targets : array_like, shape (N, d) (or (N,) for d = 1)
    means : array_like, shape (M, d) (or (M,))
    cov : array_like, shape (d, d)
        Shared covariance ``Sigma`` (positive definite).
    log_w : array_like, shape (M,), optional
        Log-weights of the components (need not be normalized; ``-inf`` allowed).  Default
        uniform ``-log M``.
    method : {"exact", "fast"}
        ``"exact"``: all ``N M`` terms (numba, blocked).  ``"fast"``: grid interpolation with
        relative error at most ``rtol`` on every target (:func:`fast_gauss_sum`, ``d <= 4``).
    rtol : float
        Relative error bound of the fast method (ignored for ``"exact"``).
    order : int, optional
        Interpolation order of the fast method (even, 4..16); default by dimension
        (:func:`default_fast_order`: 8 in 1-2 dimensions, 10 in 3-4, where the coarser grid of
        the higher order costs less than its larger stencil).
    block : int
        Number of sources per cache block of the exact method.

    Returns
    -------
    ndarray, shape (N,)
        Log mixture densities (``-inf`` if every weight is zero).
    """
    mu = np.asarray(means, dtype=np.float64)
    d = 1 if mu.ndim == 1 else (mu.shape[1] if mu.ndim == 2 else -1)
    if d < 1:
        raise ValueError(f"gaussian_log_kernel_sum: means must have shape (M, d), got {mu.shape}")
    mu = _as_points(mu, "gaussian_log_kernel_sum: means", d)
    x = _as_points(targets, "gaussian_log_kernel_sum: targets", d)
    lw = _as_log_w(log_w, mu.shape[0], "gaussian_log_kernel_sum")
    L = _chol(cov, d, "gaussian_log_kernel_sum")
    if method not in ("exact", "fast"):
        raise ValueError(f"gaussian_log_kernel_sum: method must be 'exact' or 'fast', got {method!r}")
    if isinstance(block, bool) or not isinstance(block, int | np.integer) or block < 1:
        raise ValueError(f"gaussian_log_kernel_sum: block must be a positive integer, got {block!r}")
    mx = lw.max()
    log_c = -0.5 * d * _LOG_2PI - float(np.log(np.diag(L)).sum())
    if mx == -np.inf:
        return np.full(x.shape[0], -np.inf)
    centre = mu.mean(axis=0)
    U = np.ascontiguousarray(_whiten(x, L, centre))
    V = _whiten(mu, L, centre)
    a = np.ascontiguousarray(lw - mx)
    if method == "exact":
        ls = _gauss_exact_whitened(U, np.ascontiguousarray(V.T), a, block)
    else:
        ls, _ = _fast_log_sum(U, V, a, rtol=rtol, order=order, block=block)
    return ls + mx + log_c


# --------------------------------------------------------------------------------------------
# fast Gaussian sums
# --------------------------------------------------------------------------------------------


def _offsets(p: int) -> Array:
    return np.arange(-p // 2 + 1, p // 2 + 1, dtype=np.float64)


def _lagrange_basis(t: Array, p: int) -> Array:
    """Lagrange basis on nodes ``-p/2+1 .. p/2`` at points ``t``: ``(len(t), p)``."""
    o = _offsets(p)
    out = np.ones((t.shape[0], p))
    for a in range(p):
        for b in range(p):
            if a != b:
                out[:, a] *= (t - o[b]) / (o[a] - o[b])
    return out


@functools.lru_cache(maxsize=16)
def _interp_constants(p: int) -> tuple[float, float]:
    """``(Omega_p, Lambda_p)``: max of ``prod |t - o|`` and the Lebesgue constant on ``[0, 1]``.

    Evaluated on 20001 points of the cell and rounded up by 1e-3 (relative); both functions are
    smooth polynomials in ``t`` whose maxima are interior, so the grid maximum is within far less.
    """
    t = np.linspace(0.0, 1.0, 20001)
    o = _offsets(p)
    omega = np.abs(np.prod(t[:, None] - o[None, :], axis=1)).max()
    lam = np.abs(_lagrange_basis(t, p)).sum(axis=1).max()
    return float(omega * (1 + 1e-3)), float(lam * (1 + 1e-3))


def default_fast_order(d: int) -> int:
    """Default interpolation order of the fast sums in ``d`` dimensions.

    Measured on ``N = M = 100,000`` Gaussian clouds at the default bound: in 3-D order 10 takes
    0.37 s against 0.6-0.75 s for order 8 (a 3x smaller grid, a 4x cheaper convolution, a 2x
    larger stencil).  In 1-D the grid is tiny and the stencil dominates, so order 8 is kept; 2-D
    keeps order 8 too (not re-measured).
    """
    return 8 if d <= 2 else 10


def _check_order(order: Any, name: str) -> int:
    if (
        isinstance(order, bool)
        or not isinstance(order, int | np.integer)
        or order % 2
        or not 4 <= order <= 16
    ):
        raise ValueError(f"{name}: order must be an even integer in [4, 16], got {order!r}")
    return int(order)


def fast_gauss_error_bound(h: float, order: int, d: int, m_cut: int) -> float:
    """A-priori error bound ``B`` of :func:`fast_gauss_sum` (see the module notes).

    For every target, ``|S_hat(u) - S(u)| <= B * sum_j w_j`` where
    ``S(u) = sum_j w_j exp(-|u - v_j|^2 / 2)`` in whitened coordinates.

    Parameters
    ----------
    h : float
        Grid spacing in units of the kernel standard deviation.
    order : int
        Interpolation order ``p`` (even).
    d : int
        Dimension.
    m_cut : int
        Convolution taps kept on each side (``|offset| <= m_cut``).

    Returns
    -------
    float
    """
    p = _check_order(order, "fast_gauss_error_bound")
    if not h > 0 or d < 1 or m_cut < 0:
        raise ValueError(f"fast_gauss_error_bound: need h > 0, d >= 1, m_cut >= 0; got {h}, {d}, {m_cut}")
    omega, lam = _interp_constants(p)
    e1 = _CRAMER * math.sqrt(math.factorial(p)) / math.factorial(p) * h**p * omega
    gd = float(sum(lam**k for k in range(d)))
    trunc = d * lam ** (2 * d) * math.exp(-0.5 * ((m_cut + 1) * h) ** 2)
    return gd * e1 * (1.0 + lam**d) + trunc


def _choose_grid(bound: float, p: int, d: int) -> tuple[float, int]:
    """Grid spacing and cut-off meeting an a-priori bound ``bound``."""
    omega, lam = _interp_constants(p)
    gd = float(sum(lam**k for k in range(d)))
    e1_target = 0.99 * bound / (gd * (1.0 + lam**d))
    c = _CRAMER * math.sqrt(math.factorial(p)) / math.factorial(p) * omega
    h = min(1.0, (e1_target / c) ** (1.0 / p))
    trunc_target = 0.01 * bound / (d * lam ** (2 * d))
    r = math.sqrt(-2.0 * math.log(trunc_target))
    m_cut = max(1, math.ceil(r / h) - 1)
    return h, m_cut


@njit(cache=True)
def _stencil(x, lo, h, p, G, cell, wts):  # pragma: no cover - compiled
    """Cell index (first stencil node) and Lagrange weights of one coordinate."""
    s = (x - lo) / h
    c = int(math.floor(s))
    if c > G - 1 - p // 2:  # round-off at the upper edge
        c = G - 1 - p // 2
    t = s - c
    # l_a(t) = prod_{b != a} (t - o_b) / (o_a - o_b): prefix and suffix products, O(p) per point
    left = 1.0
    for a in range(p):
        wts[a] = left
        left *= t - (a - p // 2 + 1)
    right = 1.0
    for a in range(p - 1, -1, -1):
        # prod_{b != a} (o_a - o_b) = (-1)^(p-1-a) a! (p-1-a)!  for consecutive integer nodes
        den = 1.0
        for b in range(1, a + 1):
            den *= b
        for b in range(1, p - a):
            den *= b
        if (p - 1 - a) % 2:
            den = -den
        wts[a] *= right / den
        right *= t - (a - p // 2 + 1)
    cell[0] = c - p // 2 + 1


@njit(cache=True)
def _spread(V, w, lo, h, p, shape, strides, grid):  # pragma: no cover - compiled
    """Anterpolation: ``grid[g] += w_j l_g(V_j)`` over the ``p^d`` stencil of each source."""
    m, d = V.shape
    wts = np.empty((d, p))
    first = np.empty(d, dtype=np.int64)
    cell = np.empty(1, dtype=np.int64)
    row = np.empty(p)
    cnt = np.zeros(d, dtype=np.int64)
    npts = p**d
    for j in range(m):
        for k in range(d):
            _stencil(V[j, k], lo[k], h, p, shape[k], cell, row)
            first[k] = cell[0]
            for a in range(p):
                wts[k, a] = row[a]
        for k in range(d):
            cnt[k] = 0
        for _ in range(npts):
            off = 0
            val = w[j]
            for k in range(d):
                off += (first[k] + cnt[k]) * strides[k]
                val *= wts[k, cnt[k]]
            grid[off] += val
            k = d - 1
            while k >= 0:
                cnt[k] += 1
                if cnt[k] < p:
                    break
                cnt[k] = 0
                k -= 1


@njit(cache=True)
def _gather(U, lo, h, p, shape, strides, grid, out):  # pragma: no cover - compiled
    """Interpolation: ``out_i = sum_g l_g(U_i) grid[g]``."""
    n, d = U.shape
    wts = np.empty((d, p))
    first = np.empty(d, dtype=np.int64)
    cell = np.empty(1, dtype=np.int64)
    row = np.empty(p)
    cnt = np.zeros(d, dtype=np.int64)
    npts = p**d
    for i in range(n):
        for k in range(d):
            _stencil(U[i, k], lo[k], h, p, shape[k], cell, row)
            first[k] = cell[0]
            for a in range(p):
                wts[k, a] = row[a]
        for k in range(d):
            cnt[k] = 0
        s = 0.0
        for _ in range(npts):
            off = 0
            val = 1.0
            for k in range(d):
                off += (first[k] + cnt[k]) * strides[k]
                val *= wts[k, cnt[k]]
            s += val * grid[off]
            k = d - 1
            while k >= 0:
                cnt[k] += 1
                if cnt[k] < p:
                    break
                cnt[k] = 0
                k -= 1
        out[i] = s


@njit(cache=True)
def _weights1(x, lo, h, p, G, inv_den, wts):  # pragma: no cover - compiled
    """1-D stencil: first node and Lagrange weights (prefix/suffix products, no divisions)."""
    s = (x - lo) / h
    c = int(math.floor(s))
    if c > G - 1 - p // 2:
        c = G - 1 - p // 2
    t = s - c
    left = 1.0
    for a in range(p):
        wts[a] = left
        left *= t - (a - p // 2 + 1)
    right = 1.0
    for a in range(p - 1, -1, -1):
        wts[a] *= right * inv_den[a]
        right *= t - (a - p // 2 + 1)
    return c - p // 2 + 1


@njit(cache=True)
def _spread1(v, w, lo, h, p, G, inv_den, grid):  # pragma: no cover - compiled
    """:func:`_spread` for d = 1."""
    wts = np.empty(p)
    for j in range(v.shape[0]):
        f = _weights1(v[j], lo, h, p, G, inv_den, wts)
        wj = w[j]
        for a in range(p):
            grid[f + a] += wj * wts[a]


@njit(cache=True)
def _gather1(u, lo, h, p, G, inv_den, grid, out):  # pragma: no cover - compiled
    """:func:`_gather` for d = 1."""
    wts = np.empty(p)
    for i in range(u.shape[0]):
        f = _weights1(u[i], lo, h, p, G, inv_den, wts)
        acc = 0.0
        for a in range(p):
            acc += wts[a] * grid[f + a]
        out[i] = acc


def _inv_den(p: int) -> Array:
    """``1 / prod_{b != a} (o_a - o_b)`` for the consecutive integer nodes ``o``."""
    o = _offsets(p)
    return np.array([1.0 / np.prod([o[a] - o[b] for b in range(p) if b != a]) for a in range(p)])


@njit(cache=True)
def _weights3(x, lo, h, p, shape, wts, first):  # pragma: no cover - compiled
    cell = np.empty(1, dtype=np.int64)
    row = np.empty(p)
    for k in range(3):
        _stencil(x[k], lo[k], h, p, shape[k], cell, row)
        first[k] = cell[0]
        for a in range(p):
            wts[k, a] = row[a]


@njit(cache=True)
def _spread3(V, w, lo, h, p, shape, grid3):  # pragma: no cover - compiled
    """:func:`_spread` for d = 3 with the innermost stencil axis contiguous."""
    wts = np.empty((3, p))
    first = np.empty(3, dtype=np.int64)
    for j in range(V.shape[0]):
        _weights3(V[j], lo, h, p, shape, wts, first)
        for a in range(p):
            wa = w[j] * wts[0, a]
            for b in range(p):
                wab = wa * wts[1, b]
                row = grid3[first[0] + a, first[1] + b]
                f2 = first[2]
                for c in range(p):
                    row[f2 + c] += wab * wts[2, c]


@njit(cache=True)
def _gather3(U, lo, h, p, shape, grid3, out):  # pragma: no cover - compiled
    """:func:`_gather` for d = 3."""
    wts = np.empty((3, p))
    first = np.empty(3, dtype=np.int64)
    for i in range(U.shape[0]):
        _weights3(U[i], lo, h, p, shape, wts, first)
        s = 0.0
        for a in range(p):
            for b in range(p):
                row = grid3[first[0] + a, first[1] + b]
                f2 = first[2]
                acc = 0.0
                for c in range(p):
                    acc += wts[2, c] * row[f2 + c]
                s += wts[0, a] * wts[1, b] * acc
        out[i] = s


@njit(cache=True, fastmath=_FM)
def _conv3(g, taps):  # pragma: no cover - compiled
    """Separable convolution of a 3-D grid with symmetric ``taps`` (length ``2 m + 1``), zero outside.

    Each pass keeps the innermost loop on the contiguous axis (vectorized) and uses the symmetry
    ``taps[m + t] == taps[m - t]``; the pass over axis 0 runs one ``(S0, S2)`` slab at a time, so its
    working set stays in cache.  Same sums as three ``scipy.ndimage.convolve1d`` passes with
    ``mode="constant"`` (round-off aside).
    """
    S0, S1, S2 = g.shape
    m = (taps.shape[0] - 1) // 2
    c0 = taps[m]
    # axis 2 (contiguous)
    a = np.empty_like(g)
    for i in range(S0):
        for j in range(S1):
            row = g[i, j]
            out = a[i, j]
            for k in range(S2):
                out[k] = c0 * row[k]
            for t in range(1, min(m, S2 - 1) + 1):
                ct = taps[m + t]
                for k in range(S2 - t):
                    out[k] += ct * row[k + t]
                for k in range(t, S2):
                    out[k] += ct * row[k - t]
    # axis 1
    b = np.empty_like(g)
    for i in range(S0):
        for j in range(S1):
            out = b[i, j]
            src = a[i, j]
            for k in range(S2):
                out[k] = c0 * src[k]
            for t in range(1, m + 1):
                ct = taps[m + t]
                if j - t >= 0:
                    lo_row = a[i, j - t]
                    for k in range(S2):
                        out[k] += ct * lo_row[k]
                if j + t < S1:
                    hi_row = a[i, j + t]
                    for k in range(S2):
                        out[k] += ct * hi_row[k]
    # axis 0, one j-slab at a time
    for j in range(S1):
        for i in range(S0):
            out = a[i, j]
            src = b[i, j]
            for k in range(S2):
                out[k] = c0 * src[k]
            for t in range(1, m + 1):
                ct = taps[m + t]
                if i - t >= 0:
                    lo_row = b[i - t, j]
                    for k in range(S2):
                        out[k] += ct * lo_row[k]
                if i + t < S0:
                    hi_row = b[i + t, j]
                    for k in range(S2):
                        out[k] += ct * hi_row[k]
    return a


def _cell_order(P: Array, lo: Array, h: float, shape: tuple[int, ...]) -> Array:
    """Permutation sorting points by their grid cell (row-major), for cache-friendly spreading."""
    c = np.floor((P - lo) / h).astype(np.int64)
    key = c[:, 0]
    for k in range(1, P.shape[1]):
        key = key * shape[k] + c[:, k]
    return np.argsort(key, kind="stable")


@dataclass(frozen=True)
class FastSumInfo:
    """Diagnostics of one fast Gaussian sum.

    Attributes
    ----------
    h : float
        Grid spacing (kernel standard deviations).
    order : int
        Interpolation order.
    m_cut : int
        Convolution taps on each side.
    grid_shape : tuple of int
    bound : float
        A-priori bound ``B`` (:func:`fast_gauss_error_bound`) relative to ``sum_j w_j``.
    n_exact : int
        Targets summed exactly because ``B`` did not guarantee ``rtol`` there.
    """

    h: float
    order: int
    m_cut: int
    grid_shape: tuple[int, ...] = field(default=())
    bound: float = 0.0
    n_exact: int = 0


def _grid_sum(U: Array, V: Array, w: Array, h: float, p: int, m_cut: int) -> tuple[Array, tuple[int, ...]]:
    """Steps 1-3 of the fast method: ``S_hat`` at every target (whitened, unnormalized)."""
    d = U.shape[1]
    lo = np.minimum(U.min(axis=0), V.min(axis=0)) - (p // 2) * h
    hi = np.maximum(U.max(axis=0), V.max(axis=0))
    shape = tuple(int(math.ceil((hi[k] - lo[k]) / h)) + p // 2 + 2 for k in range(d))
    total = int(np.prod(shape, dtype=np.float64))
    if total > _MAX_GRID:
        raise ValueError(
            f"fast Gaussian sum: the particles span a grid of {shape} nodes (> {_MAX_GRID}); "
            "the particle cloud is too wide relative to the kernel -- use method='exact'"
        )
    strides = np.array([int(np.prod(shape[k + 1 :], dtype=np.int64)) for k in range(d)], dtype=np.int64)
    shp = np.array(shape, dtype=np.int64)
    grid = np.zeros(total)
    Vc, Uc = np.ascontiguousarray(V), np.ascontiguousarray(U)
    if d == 1:
        inv_den = _inv_den(p)
        _spread1(Vc[:, 0].copy(), np.ascontiguousarray(w), float(lo[0]), float(h), p, shape[0], inv_den, grid)
    else:
        # sources and targets visited in grid order: their stencils then overlap in cache
        ov = _cell_order(Vc, lo, h, shape)
        Vc, ws = np.ascontiguousarray(Vc[ov]), np.ascontiguousarray(w[ov])
        if d == 3:
            _spread3(Vc, ws, lo, float(h), p, shp, grid.reshape(shape))
        else:
            _spread(Vc, ws, lo, float(h), p, shp, strides, grid)
    taps = np.exp(-0.5 * (h * np.arange(-m_cut, m_cut + 1)) ** 2)
    g = grid.reshape(shape)
    if d == 3:
        g = _conv3(g, taps)
    else:
        for k in range(d):
            g = scipy.ndimage.convolve1d(g, taps, axis=k, mode="constant", cval=0.0)
        g = np.ascontiguousarray(g)
    out = np.empty(U.shape[0])
    if d == 1:
        _gather1(Uc[:, 0].copy(), float(lo[0]), float(h), p, shape[0], inv_den, g, out)
    else:
        ou = _cell_order(Uc, lo, h, shape)
        Us = np.ascontiguousarray(Uc[ou])
        sorted_out = np.empty(U.shape[0])
        if d == 3:
            _gather3(Us, lo, float(h), p, shp, g, sorted_out)
        else:
            _gather(Us, lo, float(h), p, shp, strides, g.reshape(-1), sorted_out)
        out[ou] = sorted_out
    return out, shape


def fast_gauss_sum(
    targets: ArrayLike,
    sources: ArrayLike,
    weights: ArrayLike,
    *,
    bound: float = 1e-7,
    order: int | None = None,
) -> tuple[Array, FastSumInfo]:
    """Fast ``S_i = sum_j w_j exp(-|u_i - v_j|^2 / 2)`` in whitened coordinates, with a bound.

    Parameters
    ----------
    targets : array_like, shape (N, d)
        Whitened targets ``u_i`` (``d <= 4``).
    sources : array_like, shape (M, d)
        Whitened sources ``v_j``.
    weights : array_like, shape (M,)
        Non-negative weights ``w_j``.
    bound : float
        Requested a-priori bound ``B``: ``|S_hat_i - S_i| <= B sum_j w_j`` for every ``i``.
    order : int, optional
        Interpolation order (even, 4..16); default :func:`default_fast_order` of ``d``.

    Returns
    -------
    S_hat : ndarray, shape (N,)
    info : FastSumInfo
        Grid used and the bound actually achieved (``<= bound``).
    """
    u = _as_points(targets, "fast_gauss_sum: targets")
    d = u.shape[1]
    v = _as_points(sources, "fast_gauss_sum: sources", d)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (v.shape[0],) or not np.isfinite(w).all() or (w < 0).any():
        raise ValueError(f"fast_gauss_sum: weights must be finite, >= 0, shape ({v.shape[0]},)")
    if d > 4:
        raise ValueError(f"fast_gauss_sum: dimension {d} > 4 is not supported; use the exact sum")
    p = _check_order(default_fast_order(d) if order is None else order, "fast_gauss_sum")
    if not 0 < bound < 1:
        raise ValueError(f"fast_gauss_sum: bound must be in (0, 1), got {bound}")
    h, m_cut = _choose_grid(bound, p, d)
    s, shape = _grid_sum(u, v, w, h, p, m_cut)
    b = fast_gauss_error_bound(h, p, d, m_cut)
    return s, FastSumInfo(h=h, order=p, m_cut=m_cut, grid_shape=shape, bound=b)


def _fast_log_sum(
    U: Array, V: Array, a: Array, *, rtol: float, order: int | None, block: int
) -> tuple[Array, FastSumInfo]:
    """Log of the whitened sum with relative error <= rtol everywhere (exact fallback)."""
    if not 0 < rtol < 0.1:
        raise ValueError(f"fast Gaussian sum: rtol must be in (0, 0.1), got {rtol}")
    w = np.exp(a)
    s, info = fast_gauss_sum(U, V, w, bound=rtol * 1e-3, order=order)
    eb = info.bound * float(w.sum())
    # relative error <= eb / (S - eb) <= rtol  <=>  S_hat >= eb (1 + 1/rtol) + eb
    need = np.flatnonzero(~(s >= eb * (2.0 + 1.0 / rtol)))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log(s)
    if need.size:
        out[need] = _gauss_exact_whitened(np.ascontiguousarray(U[need]), np.ascontiguousarray(V.T), a, block)
    return out, FastSumInfo(info.h, info.order, info.m_cut, info.grid_shape, info.bound, int(need.size))


# --------------------------------------------------------------------------------------------
# general kernels
# --------------------------------------------------------------------------------------------


@njit
def _njit_lse(logk, X, Y, params, lw):  # pragma: no cover - compiled
    """Streaming log-sum-exp of ``lw_j + logk(X_i, Y_j, params)`` (one pass, running maximum)."""
    n = X.shape[0]
    m = Y.shape[0]
    out = np.empty(n)
    for i in range(n):
        mx = -np.inf
        s = 0.0
        xi = X[i]
        for j in range(m):
            if lw[j] == -np.inf:
                continue
            v = lw[j] + logk(xi, Y[j], params)
            if v > mx:
                s = s * math.exp(mx - v) + 1.0
                mx = v
            elif v > -np.inf:
                s += math.exp(v - mx)
        out[i] = mx + math.log(s) if s > 0.0 else -np.inf
    return out


def njit_log_kernel_sum(
    logk: Any, targets: ArrayLike, sources: ArrayLike, params: ArrayLike = (), log_w: ArrayLike | None = None
) -> Array:
    """``log sum_j exp(log_w_j + logk(x_i, s_j, params))`` with a numba-compiled kernel.

    Parameters
    ----------
    logk : numba dispatcher
        ``@njit`` function ``logk(x (d,), s (e,), params (p,)) -> float``, the log kernel (it may
        return ``-inf``; not NaN).
    targets : array_like, shape (N, d)
    sources : array_like, shape (M, e)
    params : array_like, shape (p,)
        Passed through to ``logk``.
    log_w : array_like, shape (M,), optional
        Default uniform.

    Returns
    -------
    ndarray, shape (N,)
    """
    if not hasattr(logk, "py_func"):
        raise TypeError("njit_log_kernel_sum: logk must be a numba @njit function")
    x = np.ascontiguousarray(_as_points(targets, "njit_log_kernel_sum: targets"))
    s = np.ascontiguousarray(_as_points(sources, "njit_log_kernel_sum: sources"))
    lw = np.ascontiguousarray(_as_log_w(log_w, s.shape[0], "njit_log_kernel_sum"))
    prm = np.ascontiguousarray(np.atleast_1d(np.asarray(params, dtype=np.float64)))
    if prm.ndim != 1:
        raise ValueError(f"njit_log_kernel_sum: params must have shape (p,), got {prm.shape}")
    out = _njit_lse(logk, x, s, prm, lw)
    if np.isnan(out).any():
        raise ValueError("njit_log_kernel_sum: logk returned NaN")
    return out


def log_kernel_matrix_sum(log_k: ArrayLike, log_w: ArrayLike) -> Array:
    """``log sum_j exp(log_w_j + log_k[i, j])`` for a given ``(n, M)`` matrix, row by row."""
    lk = np.asarray(log_k, dtype=np.float64)
    lw = np.asarray(log_w, dtype=np.float64)
    if lk.ndim != 2 or lw.shape != (lk.shape[1],):
        raise ValueError(
            f"log_kernel_matrix_sum: need log_k (n, M) and log_w (M,), got {lk.shape}, {lw.shape}"
        )
    a = lk + lw[None, :]
    if np.isnan(a).any():
        raise ValueError("log_kernel_matrix_sum: NaN in log_k + log_w")
    mx = a.max(axis=1)
    fin = np.isfinite(mx)
    out = np.full(lk.shape[0], -np.inf)
    if fin.any():
        out[fin] = mx[fin] + np.log(np.exp(a[fin] - mx[fin, None]).sum(axis=1))
    return out


def callable_log_kernel_sum(
    logpdf: Callable[[Array, Array], ArrayLike],
    targets: ArrayLike,
    sources: ArrayLike,
    log_w: ArrayLike | None = None,
    *,
    block: int | None = None,
) -> Array:
    """``log sum_j exp(log_w_j + logpdf(x_i, s_j))`` with a NumPy function broadcasting over pairs.

    Parameters
    ----------
    logpdf : callable
        ``logpdf(new (n, 1, ...), old (1, M, ...)) -> (n, M)``, e.g.
        ``lambda new, old: motion.log_prob(new, old, u)``.
    targets : array_like, shape (N, ...)
    sources : array_like, shape (M, ...)
    log_w : array_like, shape (M,), optional
        Default uniform.
    block : int, optional
        Targets per call of ``logpdf`` (bounds the memory to ``block * M`` doubles per
        temporary); default ``max(1, 2^20 // M)``.

    Returns
    -------
    ndarray, shape (N,)
    """
    if not callable(logpdf):
        raise TypeError("callable_log_kernel_sum: logpdf must be callable (new, old) -> (n, M)")
    x = np.asarray(targets, dtype=np.float64)
    s = np.asarray(sources, dtype=np.float64)
    if x.ndim < 1 or s.ndim < 1 or x.shape[0] == 0 or s.shape[0] == 0:
        raise ValueError(f"callable_log_kernel_sum: targets {x.shape} and sources {s.shape} need N, M >= 1")
    m = s.shape[0]
    lw = _as_log_w(log_w, m, "callable_log_kernel_sum")
    nb = max(1, (1 << 20) // m) if block is None else int(block)
    if nb < 1:
        raise ValueError(f"callable_log_kernel_sum: block must be >= 1, got {block}")
    src = s[None, :]
    out = np.empty(x.shape[0])
    for i0 in range(0, x.shape[0], nb):
        i1 = min(x.shape[0], i0 + nb)
        lk = np.asarray(logpdf(x[i0:i1, None], src), dtype=np.float64)
        if lk.shape != (i1 - i0, m):
            raise ValueError(
                f"callable_log_kernel_sum: logpdf returned shape {lk.shape}, expected {(i1 - i0, m)}"
            )
        out[i0:i1] = log_kernel_matrix_sum(lk, lw)
    return out


# --------------------------------------------------------------------------------------------
# kernel objects (what a model's ``transition`` / ``proposal`` returns)
# --------------------------------------------------------------------------------------------


class GaussianKernel:
    """Gaussian kernels ``k(x | j) = N(x; m_j, Sigma)`` over ``M`` sources with a shared covariance.

    Parameters
    ----------
    means : array_like, shape (M, d) (or (M,) for d = 1)
    cov : array_like, shape (d, d) (or scalar for d = 1)

    Notes
    -----
    The transition of ``x_t = f(x_{t-1}) + v_t``, ``v_t ~ N(0, Q)`` is ``GaussianKernel(f(X), Q)``.
    """

    #: :meth:`log_sum` accepts ``method="fast"``.
    has_fast_sum = True

    def __init__(self, means: ArrayLike, cov: ArrayLike) -> None:
        mu = np.asarray(means, dtype=np.float64)
        d = 1 if mu.ndim == 1 else (mu.shape[1] if mu.ndim == 2 else -1)
        if d < 1:
            raise ValueError(f"GaussianKernel: means must have shape (M, d), got {mu.shape}")
        self.means = _as_points(mu, "GaussianKernel: means", d)
        c = np.asarray(cov, dtype=np.float64)
        self.cov = c.reshape(1, 1) if c.ndim == 0 else c
        self.chol = _chol(self.cov, d, "GaussianKernel")
        self.log_norm = -0.5 * d * _LOG_2PI - float(np.log(np.diag(self.chol)).sum())
        self._chol_inv = np.linalg.inv(self.chol)

    @property
    def M(self) -> int:
        """Number of sources."""
        return int(self.means.shape[0])

    @property
    def dim(self) -> int:
        """Dimension ``d``."""
        return int(self.means.shape[1])

    def sample(self, idx: ArrayLike, rng: np.random.Generator) -> Array:
        """Draw ``x_i ~ k(. | idx_i)``: ``idx (N,) -> (N, d)``."""
        ii = np.asarray(idx, dtype=np.int64)
        z = rng.standard_normal((ii.shape[0], self.dim))
        return self.means[ii] + z @ self.chol.T

    def _maha(self, r: Array) -> Array:
        if self.dim == 1:
            z = r[..., 0] * self._chol_inv[0, 0]
            return z * z
        z = r @ self._chol_inv.T
        return (z * z).sum(axis=-1)

    def log_pdf(self, x: ArrayLike, idx: ArrayLike) -> Array:
        """``log k(x_i | idx_i)``: ``x (N, d), idx (N,) -> (N,)``."""
        xx = _as_points(x, "GaussianKernel.log_pdf: x", self.dim)
        ii = np.asarray(idx, dtype=np.int64)
        if ii.shape != (xx.shape[0],):
            raise ValueError(f"GaussianKernel.log_pdf: idx must have shape ({xx.shape[0]},), got {ii.shape}")
        return self.log_norm - 0.5 * self._maha(xx - self.means[ii])

    def log_pdf_pairs(self, x: ArrayLike) -> Array:
        """``log k(x_i | j)`` for all pairs: ``x (n, d) -> (n, M)``."""
        xx = _as_points(x, "GaussianKernel.log_pdf_pairs: x", self.dim)
        return self.log_norm - 0.5 * self._maha(xx[:, None, :] - self.means[None, :, :])

    def log_sum(self, x: ArrayLike, log_w: ArrayLike, *, method: str = "exact", rtol: float = 1e-4) -> Array:
        """``log sum_j exp(log_w_j) k(x_i | j)``: ``x (N, d), log_w (M,) -> (N,)``."""
        xx = _as_points(x, "GaussianKernel.log_sum: x", self.dim)
        return gaussian_log_kernel_sum(xx, self.means, self.cov, log_w, method=method, rtol=rtol)


def scalar_gaussian_log_kernel_sum(
    targets: ArrayLike,
    means: ArrayLike,
    variances: ArrayLike,
    log_w: ArrayLike | None = None,
    *,
    block: int = 2048,
    method: str = "exact",
    rtol: float = 1e-4,
    order: int | None = None,
) -> Array:
    """``log sum_j exp(log_w_j) N(x_i; m_j, v_j)`` in 1-D with a variance per component.

    The heteroscedastic case of :func:`gaussian_log_kernel_sum` (e.g. a proposal linearized at
    each particle); same blocked, vectorized loop and fallback.  ``method="fast"`` needs few
    distinct variances (at most :data:`MAX_FAST_LEVELS`, e.g. after :func:`quantize_variances`):
    one fast grid sum per distinct variance, each with the a-priori bound ``B`` relative to its
    weight, so the total errs by at most ``B`` times the total weight; targets where that does not
    guarantee relative error ``rtol`` are summed exactly (the guarantee of :func:`fast_gauss_sum`).

    Parameters
    ----------
    targets : array_like, shape (N,) or (N, 1)
    means : array_like, shape (M,) or (M, 1)
    variances : array_like, shape (M,)
        Positive.
    log_w : array_like, shape (M,), optional
        Default uniform.
    block : int
        Sources per cache block.
    method : {"exact", "fast"}
    rtol : float
        Relative error bound of the fast method, every target.
    order : int
        Interpolation order of the fast method.

    Returns
    -------
    ndarray, shape (N,)
    """
    if method not in ("exact", "fast"):
        raise ValueError(f"scalar_gaussian_log_kernel_sum: method must be 'exact' or 'fast', got {method!r}")
    x = _as_points(targets, "scalar_gaussian_log_kernel_sum: targets", 1)[:, 0]
    m = _as_points(means, "scalar_gaussian_log_kernel_sum: means", 1)[:, 0]
    v = np.asarray(variances, dtype=np.float64)
    if v.shape != m.shape or not np.isfinite(v).all() or (v <= 0).any():
        raise ValueError(f"scalar_gaussian_log_kernel_sum: variances must be positive with shape {m.shape}")
    lw = _as_log_w(log_w, m.shape[0], "scalar_gaussian_log_kernel_sum")
    b = lw - 0.5 * np.log(v)
    mx = b.max()
    if mx == -np.inf:
        return np.full(x.shape[0], -np.inf)
    a = np.ascontiguousarray(b - mx)
    prec = np.ascontiguousarray(1.0 / v)
    x = np.ascontiguousarray(x)
    m = np.ascontiguousarray(m)
    if method == "fast":
        return _scalar_fast(x, m, v, a, rtol=rtol, order=order, block=block) + mx - 0.5 * _LOG_2PI
    s = _hsum_blocked(x, m, prec, a, int(block))
    with np.errstate(divide="ignore"):
        out = np.log(s)
    bad = np.flatnonzero(~(s >= _TINY))
    if bad.size:
        _hsum_shifted(x, m, prec, a, bad.astype(np.int64), out)
    return out + mx - 0.5 * _LOG_2PI


#: Most distinct variances :func:`scalar_gaussian_log_kernel_sum` sums with ``method="fast"``.
MAX_FAST_LEVELS = 64


def quantize_variances(variances: ArrayLike, ratio: float = 1.5, *, mode: str = "nearest") -> Array:
    """Round positive variances to the geometric grid ``ratio^k``.

    A proposal whose variances are rounded this way is still a valid proposal (it is sampled
    with the rounded variances), and its mixture density has a fast sum
    (:func:`scalar_gaussian_log_kernel_sum`).

    Parameters
    ----------
    variances : array_like, shape (M,)
        Positive, finite.
    ratio : float
        Grid ratio, > 1.
    mode : {"nearest", "up"}
        ``"nearest"`` in log space (within a factor ``sqrt(ratio)``), or ``"up"``: the smallest
        grid value ``>=`` the variance (within a factor ``ratio``), so that a rounded proposal is
        never narrower than the original one -- an importance-sampling proposal narrower than the
        target gives heavy-tailed weights.

    Returns
    -------
    ndarray, shape (M,)
    """
    if mode not in ("nearest", "up"):
        raise ValueError(f"quantize_variances: mode must be 'nearest' or 'up', got {mode!r}")
    v = np.asarray(variances, dtype=np.float64)
    if v.ndim != 1 or not np.isfinite(v).all() or (v <= 0).any():
        raise ValueError(
            f"quantize_variances: variances must be positive and finite, shape (M,), got {v.shape}"
        )
    if not ratio > 1.0:
        raise ValueError(f"quantize_variances: ratio must be > 1, got {ratio}")
    lr = math.log(ratio)
    k = np.log(v) / lr
    # "up": ceil, with a tolerance so that values already on the grid stay there
    k = np.round(k) if mode == "nearest" else np.ceil(k - 1e-9)
    return np.maximum(np.exp(k * lr), v) if mode == "up" else np.exp(k * lr)


def _scalar_fast(
    x: Array, m: Array, v: Array, a: Array, *, rtol: float, order: int | None, block: int
) -> Array:
    """Fast scaled sum ``log sum_j exp(a_j - (x_i - m_j)^2 / (2 v_j))`` (``a`` includes ``-log sd``)."""
    if not 0 < rtol < 0.1:
        raise ValueError(f"fast Gaussian sum: rtol must be in (0, 0.1), got {rtol}")
    levels, inv = np.unique(v, return_inverse=True)
    if levels.shape[0] > MAX_FAST_LEVELS:
        raise ValueError(
            f"scalar_gaussian_log_kernel_sum: {levels.shape[0]} distinct variances > {MAX_FAST_LEVELS}; "
            "use method='exact' or quantize_variances"
        )
    w = np.exp(a)
    total = np.zeros(x.shape[0])
    eb = 0.0
    for k, lv in enumerate(levels):
        sel = inv == k
        sd = math.sqrt(float(lv))
        wk = w[sel]
        sk, info = fast_gauss_sum(
            (x / sd)[:, None], (m[sel] / sd)[:, None], wk, bound=rtol * 1e-3, order=order
        )
        total += sk
        eb += info.bound * float(wk.sum())
    need = np.flatnonzero(~(total >= eb * (2.0 + 1.0 / rtol)))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log(total)
    if need.size:
        prec = np.ascontiguousarray(1.0 / v)
        xs = np.ascontiguousarray(x[need])
        sx = _hsum_blocked(xs, m, prec, a, int(block))
        with np.errstate(divide="ignore"):
            ox = np.log(sx)
        bad = np.flatnonzero(~(sx >= _TINY))
        if bad.size:
            _hsum_shifted(xs, m, prec, a, bad.astype(np.int64), ox)
        out[need] = ox
    return out


class ScalarGaussianKernel:
    """1-D Gaussian kernels ``N(x; m_j, v_j)`` with one variance per source.

    Exact sums always; fast sums (``has_fast_sum``) when the variances take at most
    :data:`MAX_FAST_LEVELS` distinct values (see :func:`quantize_variances`).

    Parameters
    ----------
    means : array_like, shape (M,) or (M, 1)
    variances : array_like, shape (M,)
    """

    def __init__(self, means: ArrayLike, variances: ArrayLike) -> None:
        self.means = _as_points(means, "ScalarGaussianKernel: means", 1)
        self.variances = np.asarray(variances, dtype=np.float64)
        if self.variances.shape != (self.means.shape[0],) or not (self.variances > 0).all():
            raise ValueError("ScalarGaussianKernel: variances must be positive, one per mean")
        self._n_levels: int | None = None

    @property
    def has_fast_sum(self) -> bool:
        """Whether :meth:`log_sum` accepts ``method="fast"`` (few distinct variances)."""
        if self._n_levels is None:
            self._n_levels = int(np.unique(self.variances).shape[0])
        return self._n_levels <= MAX_FAST_LEVELS

    @property
    def M(self) -> int:
        """Number of sources."""
        return int(self.means.shape[0])

    dim = 1

    def sample(self, idx: ArrayLike, rng: np.random.Generator) -> Array:
        """Draw ``x_i ~ N(m_{idx_i}, v_{idx_i})``: ``(N, 1)``."""
        ii = np.asarray(idx, dtype=np.int64)
        return self.means[ii] + np.sqrt(self.variances[ii])[:, None] * rng.standard_normal((ii.shape[0], 1))

    def log_pdf(self, x: ArrayLike, idx: ArrayLike) -> Array:
        """``log k(x_i | idx_i)``: ``(N,)``."""
        xx = _as_points(x, "ScalarGaussianKernel.log_pdf: x", 1)[:, 0]
        ii = np.asarray(idx, dtype=np.int64)
        v = self.variances[ii]
        e = xx - self.means[ii, 0]
        return -0.5 * (_LOG_2PI + np.log(v) + e * e / v)

    def log_pdf_pairs(self, x: ArrayLike) -> Array:
        """``(n, M)``."""
        xx = _as_points(x, "ScalarGaussianKernel.log_pdf_pairs: x", 1)[:, 0]
        e = xx[:, None] - self.means[None, :, 0]
        return -0.5 * (_LOG_2PI + np.log(self.variances)[None, :] + e * e / self.variances[None, :])

    def log_sum(self, x: ArrayLike, log_w: ArrayLike, *, method: str = "exact", rtol: float = 1e-4) -> Array:
        """``log sum_j exp(log_w_j) k(x_i | j)``; ``method="fast"`` needs :attr:`has_fast_sum`."""
        if method == "fast" and not self.has_fast_sum:
            raise ValueError(
                "ScalarGaussianKernel.log_sum: method='fast' needs at most "
                f"{MAX_FAST_LEVELS} distinct variances (see quantize_variances)"
            )
        return scalar_gaussian_log_kernel_sum(x, self.means, self.variances, log_w, method=method, rtol=rtol)


class CallableKernel:
    """Kernels given by a NumPy log density broadcasting over pairs (exact sums only).

    Parameters
    ----------
    logpdf : callable
        ``logpdf(new (..., d), old (..., e)) -> (...)``, broadcasting over leading axes (a motion
        model's ``lambda new, old: model.log_prob(new, old, u)``).
    sources : array_like, shape (M, e)
    sampler : callable, optional
        ``sampler(old (N, e), rng) -> new (N, d)`` draws from the kernel (``motion.sample``
        bound to its control); needed by :meth:`sample`.
    block : int, optional
        Targets per call in :meth:`log_sum` (see :func:`callable_log_kernel_sum`).
    """

    def __init__(
        self,
        logpdf: Callable[[Array, Array], ArrayLike],
        sources: ArrayLike,
        *,
        sampler: Callable[[Array, np.random.Generator], ArrayLike] | None = None,
        block: int | None = None,
    ) -> None:
        if not callable(logpdf):
            raise TypeError("CallableKernel: logpdf must be callable")
        self.logpdf = logpdf
        self.sources = np.asarray(sources, dtype=np.float64)
        if self.sources.ndim < 1 or self.sources.shape[0] == 0:
            raise ValueError(f"CallableKernel: sources must have shape (M, ...), got {self.sources.shape}")
        self.sampler = sampler
        self.block = block

    @property
    def M(self) -> int:
        """Number of sources."""
        return int(self.sources.shape[0])

    def sample(self, idx: ArrayLike, rng: np.random.Generator) -> Array:
        """Draw ``x_i ~ k(. | idx_i)`` with the sampler."""
        if self.sampler is None:
            raise ValueError("CallableKernel.sample: no sampler was given")
        ii = np.asarray(idx, dtype=np.int64)
        return np.asarray(self.sampler(self.sources[ii], rng), dtype=np.float64)

    def log_pdf(self, x: ArrayLike, idx: ArrayLike) -> Array:
        """``log k(x_i | idx_i)``: ``(N,)``."""
        ii = np.asarray(idx, dtype=np.int64)
        return np.asarray(self.logpdf(np.asarray(x, dtype=np.float64), self.sources[ii]), dtype=np.float64)

    def log_pdf_pairs(self, x: ArrayLike) -> Array:
        """``log k(x_i | j)`` for all pairs: ``(n, M)``."""
        xx = np.asarray(x, dtype=np.float64)
        return np.asarray(self.logpdf(xx[:, None], self.sources[None, :]), dtype=np.float64)

    def log_sum(self, x: ArrayLike, log_w: ArrayLike, *, method: str = "exact", rtol: float = 1e-4) -> Array:
        """``log sum_j exp(log_w_j) k(x_i | j)`` (always exact; ``method`` must be ``"exact"``)."""
        if method != "exact":
            raise ValueError("CallableKernel.log_sum: only method='exact' is available for general kernels")
        return callable_log_kernel_sum(self.logpdf, x, self.sources, log_w, block=self.block)


class NjitKernel:
    """Kernels given by a numba function ``logk(x (d,), s (e,), params (p,)) -> float`` (exact sums).

    Parameters
    ----------
    logk : numba dispatcher
    sources : array_like, shape (M, e)
    params : array_like, shape (p,)
    sampler : callable, optional
        ``sampler(old (N, e), rng) -> new (N, d)``.
    """

    def __init__(
        self,
        logk: Any,
        sources: ArrayLike,
        params: ArrayLike = (),
        *,
        sampler: Callable[[Array, np.random.Generator], ArrayLike] | None = None,
    ) -> None:
        if not hasattr(logk, "py_func"):
            raise TypeError("NjitKernel: logk must be a numba @njit function")
        self.logk = logk
        self.sources = np.ascontiguousarray(_as_points(sources, "NjitKernel: sources"))
        self.params = np.ascontiguousarray(np.atleast_1d(np.asarray(params, dtype=np.float64)))
        self.sampler = sampler

    @property
    def M(self) -> int:
        """Number of sources."""
        return int(self.sources.shape[0])

    def sample(self, idx: ArrayLike, rng: np.random.Generator) -> Array:
        """Draw ``x_i ~ k(. | idx_i)`` with the sampler."""
        if self.sampler is None:
            raise ValueError("NjitKernel.sample: no sampler was given")
        ii = np.asarray(idx, dtype=np.int64)
        return np.asarray(self.sampler(self.sources[ii], rng), dtype=np.float64)

    def log_pdf(self, x: ArrayLike, idx: ArrayLike) -> Array:
        """``log k(x_i | idx_i)``: ``(N,)``."""
        xx = _as_points(x, "NjitKernel.log_pdf: x")
        ii = np.asarray(idx, dtype=np.int64)
        return np.array(
            [self.logk.py_func(xx[i], self.sources[ii[i]], self.params) for i in range(xx.shape[0])]
        )

    def log_pdf_pairs(self, x: ArrayLike) -> Array:
        """``log k(x_i | j)`` for all pairs: ``(n, M)`` (slow: Python loop; for tests and small sets)."""
        xx = _as_points(x, "NjitKernel.log_pdf_pairs: x")
        f = self.logk.py_func
        return np.array([[f(xi, s, self.params) for s in self.sources] for xi in xx])

    def log_sum(self, x: ArrayLike, log_w: ArrayLike, *, method: str = "exact", rtol: float = 1e-4) -> Array:
        """``log sum_j exp(log_w_j) k(x_i | j)`` (exact)."""
        if method != "exact":
            raise ValueError("NjitKernel.log_sum: only method='exact' is available for general kernels")
        return njit_log_kernel_sum(self.logk, x, self.sources, self.params, log_w)
