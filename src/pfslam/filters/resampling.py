"""Resampling schemes for particle filters.

Each resampler is a pure function ``(W, M, rng) -> indices``: given normalized weights ``W`` of
``N`` particles it returns ``M`` ancestor indices (``int64``) such that the expected number of
copies of particle ``i`` is ``M * W[i]`` (all schemes here are unbiased).  They differ in the
variance of the number of copies:

* ``multinomial`` -- ``M`` independent draws from ``W`` (Gordon, Salmond & Smith 1993).
* ``stratified`` -- one uniform in each of the ``M`` strata ``[n/M, (n+1)/M)`` (Kitagawa 1996).
* ``systematic`` -- one uniform shared by all strata (Carpenter, Clifford & Fearnhead 1999;
  Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 4.3.4, "low variance sampler", Table 4.4).
  The number of copies of particle ``i`` is always ``floor(M W_i)`` or ``ceil(M W_i)``.
* ``residual`` -- ``floor(M W_i)`` copies deterministically, the remaining ``R = M - sum floor``
  drawn from the residual weights, multinomially or systematically (Liu & Chen 1998).

See Douc & Cappé (2005), "Comparison of resampling schemes for particle filtering", for the
variance ordering, and Chopin & Papaspiliopoulos (2020), *An Introduction to Sequential Monte
Carlo*, ch. 9, for the inverse-CDF formulation used here: all schemes produce *sorted* uniforms
``u_1 <= ... <= u_M`` and map them through the inverse CDF of ``W`` in ``O(N + M)``: a merge
for multinomial, and for stratified/systematic a branch-free count of the points below each
cumulative weight (see :func:`_systematic_kernel`).

Randomness: the uniforms (or exponential spacings) are drawn from ``rng`` in Python and passed
into the numba kernels, which never draw (``docs/design.md``).  The returned indices are sorted
in increasing order.

The registry :data:`RESAMPLERS` maps names to functions; :func:`get_resampler` looks one up.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RESAMPLERS",
    "Resampler",
    "check_weights",
    "get_resampler",
    "multinomial",
    "residual",
    "residual_systematic",
    "stratified",
    "systematic",
]

Resampler = Callable[[NDArray[np.float64], int, np.random.Generator], NDArray[np.int64]]

#: Tolerance on ``|sum(W) - 1|`` accepted by the resamplers.  The weights are rescaled by their
#: actual sum inside the kernels, so a small deviation introduces no bias.
SUM_TOL = 1e-6


# --------------------------------------------------------------------------------------------
# kernels (pure, no drawing)
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _last_positive(W):  # pragma: no cover - compiled
    """Index of the last positive weight (-1 if none); scans only the trailing zeros."""
    for i in range(W.shape[0] - 1, -1, -1):
        if W[i] > 0.0:
            return i
    return -1


@njit(cache=True)
def _inverse_cdf_sorted(su, W, total, last):  # pragma: no cover - compiled
    """Map sorted uniforms ``su`` in [0, 1) through the inverse CDF of ``W / total``.

    Particle ``j`` owns the interval ``[C_{j-1}, C_j)`` of the (unnormalized) cumulative sum,
    so zero-weight particles are never chosen; ``last`` (the last positive-weight index) guards
    against round-off at the top end.
    """
    M = su.shape[0]
    out = np.empty(M, dtype=np.int64)
    j = 0
    s = W[0]
    for n in range(M):
        u = su[n] * total
        while u >= s and j < last:
            j += 1
            s += W[j]
        out[n] = j
    return out


@njit(cache=True)
def _marks_to_indices(out, M):  # pragma: no cover - compiled
    """In place: ``out[n] = sum(out[:n+1])``, turning marks at ``c_j`` into owner indices."""
    acc = 0
    for n in range(M):
        acc += out[n]
        out[n] = acc
    return out


@njit(cache=True)
def _counts_to_indices(counts, M):  # pragma: no cover - compiled
    """``repeat(arange(N), counts)`` for counts summing to ``M``, branch-free via marks."""
    out = np.zeros(M, dtype=np.int64)
    c = 0
    for j in range(counts.shape[0] - 1):
        c += counts[j]
        if c < M:
            out[c] += 1
    return _marks_to_indices(out, M)


@njit(cache=True)
def _residual_split(W, M, total):  # pragma: no cover - compiled
    """One pass: ``det = floor(M W / total)``, residual ``r = M W / total - det``, ``R = M - sum det``,
    ``sum r`` and the last index with ``r > 0``."""
    n = W.shape[0]
    det = np.empty(n, dtype=np.int64)
    r = np.empty(n)
    scale = M / total
    n_det = 0
    rtotal = 0.0
    rlast = -1
    for i in range(n):
        x = W[i] * scale
        k = int(x)  # floor, as x >= 0
        f = x - k
        det[i] = k
        r[i] = f
        n_det += k
        rtotal += f
        if f > 0.0:
            rlast = i
    return det, r, M - n_det, rtotal, rlast


@njit(cache=True)
def _add_draws(counts, extra):  # pragma: no cover - compiled
    """In place: ``counts[i] += #{k : extra[k] == i}``."""
    for k in range(extra.shape[0]):
        counts[extra[k]] += 1
    return counts


@njit(cache=True)
def _systematic_kernel(W, M, U, total, last):  # pragma: no cover - compiled
    """Inverse CDF at ``u_n = (n + U) total / M``, ``n = 0..M-1``, without data-dependent branches.

    Particle ``j`` owns the points in ``[C_{j-1}, C_j)`` (``C`` the cumulative sum of ``W``).  The
    number of points below ``C_j`` is ``c_j = ceil(y_j)``, ``y_j = C_j M / total - U``, computed as
    ``M - floor(M - y_j)`` (``y_j`` in ``(-1, M]``); the owner of point ``n`` is
    ``#{j < last : c_j <= n}``: mark every ``c_j``, then take a running sum.  This replaces the
    usual merge loop, whose unpredictable branches cost about 3x more for large ``N``.
    Zero-weight particles have ``c_j = c_{j-1}`` and get no point.
    """
    out = np.zeros(M, dtype=np.int64)
    scale = M / total
    s = 0.0
    for j in range(last):
        s += W[j]
        c = M - int(M - (s * scale - U))
        if c < M:
            out[c] += 1
    return _marks_to_indices(out, M)


@njit(cache=True)
def _stratified_kernel(W, U, total, last):  # pragma: no cover - compiled
    """Inverse CDF at ``u_n = (n + U_n) total / M`` with one uniform ``U_n`` per stratum.

    As :func:`_systematic_kernel`, with ``c_j = #{n : n + U_n < y_j} = k + [U_k < y_j - k]``,
    ``y_j = C_j M / total``, ``k = floor(y_j)`` (strata below ``k`` lie wholly below ``y_j``).
    """
    M = U.shape[0]
    out = np.zeros(M, dtype=np.int64)
    scale = M / total
    s = 0.0
    for j in range(last):
        s += W[j]
        y = s * scale
        k = int(y)
        if k < M:
            c = k + (1 if U[k] < y - k else 0)
            if c < M:
                out[c] += 1
    return _marks_to_indices(out, M)


# --------------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------------


def _check_rng(rng: Any, name: str) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"{name}: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def _check_m(M: Any, name: str) -> int:
    if isinstance(M, bool) or not isinstance(M, int | np.integer):
        raise ValueError(f"{name}: M must be a non-negative integer, got {M!r}")
    if M < 0:
        raise ValueError(f"{name}: M must be a non-negative integer, got {M}")
    return int(M)


def _prepare(W: ArrayLike, name: str) -> tuple[NDArray[np.float64], float, int]:
    """Validate weights; return (contiguous float64 W, sum, last positive index)."""
    w = np.ascontiguousarray(W, dtype=np.float64)
    if w.ndim != 1 or w.shape[0] == 0:
        raise ValueError(f"{name}: weights must have shape (N,) with N >= 1, got shape {w.shape}")
    # A NaN or inf anywhere makes the sum non-finite, so the common case costs two passes.
    total = float(w.sum())
    if not np.isfinite(total):
        raise ValueError(f"{name}: weights must be finite (found NaN or inf)")
    if w.min() < 0.0:
        raise ValueError(f"{name}: weights must be non-negative (found a negative weight)")
    if abs(total - 1.0) > SUM_TOL:
        raise ValueError(
            f"{name}: weights must be normalized (sum 1 within {SUM_TOL:g}), got sum {total!r}; "
            "use pfslam.filters.log_normalize on log-weights first"
        )
    last = _last_positive(w)
    return w, float(total), int(last)


def check_weights(W: ArrayLike) -> NDArray[np.float64]:
    """Validate normalized weights and return them as a contiguous float64 array.

    Parameters
    ----------
    W : array_like, shape (N,)
        Non-negative, finite, summing to 1 within :data:`SUM_TOL`.

    Returns
    -------
    ndarray, shape (N,)

    Raises
    ------
    ValueError
        On a wrong shape, a NaN/inf or negative weight, or a sum away from 1.
    """
    return _prepare(W, "check_weights")[0]


# --------------------------------------------------------------------------------------------
# resamplers
# --------------------------------------------------------------------------------------------


def _sorted_uniforms(M: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``M`` sorted iid U(0, 1) variates in O(M) from exponential spacings.

    If ``E_1..E_{M+1}`` are iid Exp(1) and ``S_k = E_1 + ... + E_k``, then
    ``(S_1, ..., S_M) / S_{M+1}`` are the order statistics of ``M`` uniforms.
    """
    cs = np.cumsum(rng.standard_exponential(M + 1))
    return cs[:-1] / cs[-1]


def multinomial(W: ArrayLike, M: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Multinomial resampling: ``M`` independent draws from the categorical law ``W``.

    Parameters
    ----------
    W : array_like, shape (N,)
        Normalized weights.
    M : int
        Number of indices to draw (``M >= 0``).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray of int64, shape (M,)
        Ancestor indices in ``[0, N)``, sorted; index ``i`` occurs ``Binomial(M, W_i)`` times.
    """
    w, total, last = _prepare(W, "multinomial")
    M = _check_m(M, "multinomial")
    rng = _check_rng(rng, "multinomial")
    return _inverse_cdf_sorted(_sorted_uniforms(M, rng), w, total, last)


def stratified(W: ArrayLike, M: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Stratified resampling: one uniform in each stratum ``[n/M, (n+1)/M)``.

    Parameters
    ----------
    W : array_like, shape (N,)
        Normalized weights.
    M : int
        Number of indices (``M >= 0``).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray of int64, shape (M,)
        Sorted ancestor indices; the count of index ``i`` differs from ``M W_i`` by less than 2.
    """
    w, total, last = _prepare(W, "stratified")
    M = _check_m(M, "stratified")
    rng = _check_rng(rng, "stratified")
    return _stratified_kernel(w, rng.random(M), total, last)


def systematic(W: ArrayLike, M: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Systematic (low-variance) resampling: ``u_n = (n + U) / M`` with a single ``U ~ U(0, 1)``.

    Thrun et al., sec. 4.3.4, Table 4.4.

    Parameters
    ----------
    W : array_like, shape (N,)
        Normalized weights.
    M : int
        Number of indices (``M >= 0``).
    rng : numpy.random.Generator
        One uniform is drawn.

    Returns
    -------
    ndarray of int64, shape (M,)
        Sorted ancestor indices; index ``i`` occurs ``floor(M W_i)`` or ``ceil(M W_i)`` times.
    """
    w, total, last = _prepare(W, "systematic")
    M = _check_m(M, "systematic")
    rng = _check_rng(rng, "systematic")
    return _systematic_kernel(w, M, float(rng.random()), total, last)


def residual(
    W: ArrayLike, M: int, rng: np.random.Generator, *, systematic: bool = False
) -> NDArray[np.int64]:
    """Residual resampling.

    Particle ``i`` first gets ``floor(M W_i)`` copies; the remaining
    ``R = M - sum_i floor(M W_i)`` indices are drawn from the residual weights
    ``r_i = (M W_i - floor(M W_i)) / R``, multinomially (default) or systematically.

    Parameters
    ----------
    W : array_like, shape (N,)
        Normalized weights.
    M : int
        Number of indices (``M >= 0``).
    rng : numpy.random.Generator
    systematic : bool, default False
        Draw the residual part systematically instead of multinomially.

    Returns
    -------
    ndarray of int64, shape (M,)
        Sorted ancestor indices; index ``i`` occurs at least ``floor(M W_i)`` times.
    """
    w, total, _ = _prepare(W, "residual")
    M = _check_m(M, "residual")
    rng = _check_rng(rng, "residual")
    det, r, R, rtotal, rlast = _residual_split(w, M, total)
    # sum(det) <= sum(M W / total) <= M (1 + N eps) < M + 1 while N M < 4e15, so R >= 0.
    if R < 0:  # pragma: no cover
        raise ValueError("residual: deterministic counts exceed M (N * M too large for float64)")
    if R == 0:
        return _counts_to_indices(det, M)
    if rlast < 0 or rtotal <= 0.0:  # pragma: no cover - R > 0 implies positive residual mass
        raise ValueError("residual: no residual mass although R > 0")
    if systematic:
        extra = _systematic_kernel(r, R, float(rng.random()), rtotal, rlast)
    else:
        extra = _inverse_cdf_sorted(_sorted_uniforms(R, rng), r, rtotal, rlast)
    return _counts_to_indices(_add_draws(det, extra), M)


def residual_systematic(W: ArrayLike, M: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Residual resampling with the residual part drawn systematically (see :func:`residual`)."""
    return residual(W, M, rng, systematic=True)


#: Resamplers by name.  Each is ``(W (N,), M, rng) -> indices (M,) int64``.
RESAMPLERS: dict[str, Resampler] = {
    "multinomial": multinomial,
    "stratified": stratified,
    "systematic": systematic,
    "residual": residual,
    "residual_systematic": residual_systematic,
}


def get_resampler(name: str | Resampler) -> Resampler:
    """Look up a resampler by name (a callable is returned unchanged).

    Parameters
    ----------
    name : str or callable
        One of ``RESAMPLERS`` (``"multinomial"``, ``"stratified"``, ``"systematic"``,
        ``"residual"``, ``"residual_systematic"``), or a function ``(W, M, rng) -> indices``.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones).
    """
    if callable(name):
        return name
    try:
        return RESAMPLERS[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(RESAMPLERS))
        raise ValueError(f"unknown resampler {name!r}; known resamplers: {known}") from None
