"""Importance weights in log space: normalization, effective sample size, log-mean-exp.

Particle weights are kept as log-weights and normalized with the log-sum-exp trick, so that
likelihoods of hundreds of laser beams never under- or overflow (Thrun, Burgard & Fox,
*Probabilistic Robotics*, sec. 4.3; Chopin & Papaspiliopoulos 2020, *An Introduction to
Sequential Monte Carlo*, ch. 8, for the effective sample size ``ESS = 1 / sum W_i^2``,
Kong, Liu & Wong 1994).

:class:`Weights` is an immutable record in the manner of Chopin's ``particles`` library: it
holds the log-weights as given together with the derived normalized weights, the log of their
mean and the ESS; :meth:`Weights.add` returns a new record.

A log-weight of ``-inf`` is a particle of weight zero.  NaN and ``+inf`` log-weights are errors.
When *every* log-weight is ``-inf`` the weights cannot be normalized: :func:`log_normalize`
raises ``ValueError`` unless ``all_zero="uniform"`` is asked for (then it returns uniform
weights and a log-sum of ``-inf``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["Weights", "ess", "log_mean_exp", "log_normalize", "log_sum_exp"]


def _as_logw(logw: ArrayLike, name: str) -> Array:
    lw = np.asarray(logw, dtype=np.float64)
    if lw.ndim != 1 or lw.shape[0] == 0:
        raise ValueError(f"{name}: log-weights must have shape (N,) with N >= 1, got shape {lw.shape}")
    if np.isnan(lw).any():
        raise ValueError(f"{name}: log-weights contain NaN")
    if np.isposinf(lw).any():
        raise ValueError(f"{name}: log-weights contain +inf")
    return lw


def log_sum_exp(logw: ArrayLike) -> float:
    """``log(sum(exp(logw)))`` computed stably; ``-inf`` when every entry is ``-inf``.

    Parameters
    ----------
    logw : array_like, shape (N,)
        Log-weights (``-inf`` allowed, NaN and ``+inf`` not).
    """
    lw = _as_logw(logw, "log_sum_exp")
    m = lw.max()
    if m == -np.inf:
        return -np.inf
    return float(m + np.log(np.exp(lw - m).sum()))


def log_normalize(logw: ArrayLike, *, all_zero: Literal["raise", "uniform"] = "raise") -> tuple[Array, float]:
    """Normalize log-weights with the log-sum-exp trick.

    Parameters
    ----------
    logw : array_like, shape (N,)
        Unnormalized log-weights.  ``-inf`` entries are weight zero.
    all_zero : {"raise", "uniform"}, default "raise"
        What to do when every log-weight is ``-inf``: raise ``ValueError`` (the filter has
        lost track), or return uniform log-weights ``-log N`` with a log-sum of ``-inf``.

    Returns
    -------
    lw : ndarray, shape (N,)
        Normalized log-weights: ``logsumexp(lw) == 0``.  Computed as
        ``(logw - max) - log(sum(exp(logw - max)))``, so even ``|logw| ~ 1e300`` keeps its
        relative information.
    log_sum : float
        ``log(sum(exp(logw)))``.

    Raises
    ------
    ValueError
        On a wrong shape, NaN or ``+inf``, or all ``-inf`` with ``all_zero="raise"``.
    """
    if all_zero not in ("raise", "uniform"):
        raise ValueError(f"log_normalize: all_zero must be 'raise' or 'uniform', got {all_zero!r}")
    lw = _as_logw(logw, "log_normalize")
    m = lw.max()
    if m == -np.inf:
        if all_zero == "raise":
            raise ValueError(
                "log_normalize: every log-weight is -inf (all particles have zero weight); "
                "the filter has lost track of the state"
            )
        n = lw.shape[0]
        return np.full(n, -np.log(n)), -np.inf
    d = lw - m
    s = np.log(np.exp(d).sum())
    return d - s, float(m + s)


def ess(logw: ArrayLike | None = None, *, W: ArrayLike | None = None) -> float:
    """Effective sample size ``(sum w)^2 / sum w^2`` (``= 1 / sum W^2`` for normalized ``W``).

    Give either log-weights (positionally) or weights (``W=``); neither needs to be normalized.

    Parameters
    ----------
    logw : array_like, shape (N,), optional
        Log-weights.
    W : array_like, shape (N,), optional
        Non-negative weights.

    Returns
    -------
    float
        In ``[1, N]``: ``N`` for uniform weights, 1 when one particle has all the weight.

    Raises
    ------
    ValueError
        If both or neither are given, on a wrong shape, NaN/inf/negative weights, or all zero.
    """
    if (logw is None) == (W is None):
        raise ValueError("ess: give exactly one of logw (positional) or W= (keyword)")
    if logw is not None:
        lw, _ = log_normalize(logw)
        w = np.exp(lw)
        return float(1.0 / np.dot(w, w))
    w = np.asarray(W, dtype=np.float64)
    if w.ndim != 1 or w.shape[0] == 0:
        raise ValueError(f"ess: W must have shape (N,) with N >= 1, got shape {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any():
        raise ValueError("ess: W must be finite and non-negative")
    m = w.max()
    if m == 0.0:
        raise ValueError("ess: all weights are zero")
    w = w / m
    return float(w.sum() ** 2 / np.dot(w, w))


def log_mean_exp(logv: ArrayLike, W: ArrayLike | None = None) -> float:
    """``log(mean(exp(logv)))``, or ``log(sum(W * exp(logv)))`` with weights, computed stably.

    Parameters
    ----------
    logv : array_like, shape (N,)
        Log-values (``-inf`` allowed).
    W : array_like, shape (N,), optional
        Normalized non-negative weights; default uniform ``1/N``.

    Returns
    -------
    float
        ``-inf`` if every term with positive weight is ``-inf``.
    """
    lv = _as_logw(logv, "log_mean_exp")
    if W is None:
        return log_sum_exp(lv) - float(np.log(lv.shape[0]))
    w = np.asarray(W, dtype=np.float64)
    if w.shape != lv.shape:
        raise ValueError(f"log_mean_exp: W must have shape {lv.shape}, got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any():
        raise ValueError("log_mean_exp: W must be finite and non-negative")
    pos = w > 0
    if not pos.any():
        raise ValueError("log_mean_exp: all weights are zero")
    m = lv[pos].max()
    if m == -np.inf:
        return -np.inf
    with np.errstate(invalid="ignore"):
        terms = np.where(pos, w * np.exp(lv - m), 0.0)
    return float(m + np.log(terms.sum()))


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)
    return v


@dataclass(frozen=True, eq=False)
class Weights:
    """Immutable importance weights (after Chopin's ``particles.resampling.Weights``).

    Parameters
    ----------
    lw : array_like, shape (N,)
        Log-weights, not necessarily normalized (``-inf`` = weight zero).

    Attributes
    ----------
    lw : ndarray, shape (N,)
        The log-weights as given (read-only copy).
    log_W : ndarray, shape (N,)
        Normalized log-weights (read-only).
    W : ndarray, shape (N,)
        Normalized weights, summing to 1 (read-only).
    log_mean : float
        ``log(mean(exp(lw)))``.  For incremental weights this is the log of the incremental
        likelihood estimate.
    ess : float
        Effective sample size ``1 / sum W^2``.
    """

    lw: Array
    log_W: Array = field(init=False, repr=False)
    W: Array = field(init=False, repr=False)
    log_mean: float = field(init=False)
    ess: float = field(init=False)

    def __post_init__(self) -> None:
        lw = _as_logw(self.lw, "Weights").copy()
        log_W, log_sum = log_normalize(lw)
        W = np.exp(log_W)
        object.__setattr__(self, "lw", _readonly(lw))
        object.__setattr__(self, "log_W", _readonly(log_W))
        object.__setattr__(self, "W", _readonly(W))
        object.__setattr__(self, "log_mean", log_sum - float(np.log(lw.shape[0])))
        object.__setattr__(self, "ess", float(1.0 / np.dot(W, W)))

    @property
    def N(self) -> int:
        """Number of particles."""
        return int(self.lw.shape[0])

    @classmethod
    def uniform(cls, N: int) -> Weights:
        """Uniform weights of ``N >= 1`` particles."""
        if N < 1:
            raise ValueError(f"Weights.uniform: N must be >= 1, got {N}")
        return cls(np.zeros(N))

    def add(self, delta: ArrayLike) -> Weights:
        """New weights with log-weights ``lw + delta``; ``delta`` has shape (N,)."""
        d = np.asarray(delta, dtype=np.float64)
        if d.shape != self.lw.shape:
            raise ValueError(f"Weights.add: delta must have shape {self.lw.shape}, got {d.shape}")
        return Weights(self.lw + d)
