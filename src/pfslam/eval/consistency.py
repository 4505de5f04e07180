"""Filter consistency: NEES and NIS with chi-square bounds (Bar-Shalom, Li & Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, 2001, sec. 5.4.2; Thrun et al.,
*Probabilistic Robotics*, sec. 3.3 for the Gaussian filters it applies to).

* Normalized estimation error squared, ``ε_k = (x_k - x̂_k)ᵀ P_k⁻¹ (x_k - x̂_k)``, needs the truth.
* Normalized innovation squared, ``ε_ν,k = ν_kᵀ S_k⁻¹ ν_k``, needs only the filter's own innovations.

For a consistent filter ``ε_k ~ χ²(d)``.  Averaged over ``M`` independent Monte Carlo runs,
``M · ε̄_k ~ χ²(M d)``, so the two-sided ``1 - α`` acceptance interval of the average is
``[χ²_{M d}(α/2), χ²_{M d}(1 - α/2)] / M``; about ``1 - α`` of the steps of a consistent filter fall
inside it.  Angles (heading, bearing) are compared with wrapping on the dimensions named in
``angle_dims``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import wrap_angle

Array = NDArray[np.float64]

__all__ = ["ConsistencyResult", "chi2_bounds", "consistency", "nees", "nis", "normalized_error_squared"]


def _wrap_dims(e: Array, angle_dims: Sequence[int], name: str) -> Array:
    d = e.shape[-1]
    dims = [int(k) for k in angle_dims]
    for k in dims:
        if not -d <= k < d:
            raise ValueError(f"{name}: angle dimension {k} out of range for state dimension {d}")
    if dims:
        e = e.copy()
        e[..., dims] = wrap_angle(e[..., dims])
    return e


def normalized_error_squared(error: ArrayLike, cov: ArrayLike, *, angle_dims: Sequence[int] = ()) -> Array:
    """``eᵀ C⁻¹ e`` over leading axes, after wrapping the ``angle_dims`` components of ``e``.

    Parameters
    ----------
    error : array_like, shape (..., d)
    cov : array_like, shape (..., d, d)
        Symmetric positive definite; leading axes broadcast against those of ``error``.
    angle_dims : sequence of int
        Components of ``error`` wrapped to ``[-pi, pi)`` first.

    Returns
    -------
    ndarray, shape (...)
    """
    e = np.asarray(error, dtype=np.float64)
    c = np.asarray(cov, dtype=np.float64)
    if e.ndim < 1 or e.shape[-1] < 1:
        raise ValueError(f"error: expected shape (..., d), got {e.shape}")
    d = e.shape[-1]
    if c.ndim < 2 or c.shape[-2:] != (d, d):
        raise ValueError(f"cov: expected shape (..., {d}, {d}) for errors {e.shape}, got {c.shape}")
    e = _wrap_dims(e, angle_dims, "error")
    try:
        shape = np.broadcast_shapes(e.shape[:-1], c.shape[:-2])
    except ValueError:
        raise ValueError(f"error {e.shape} and cov {c.shape}: leading axes do not broadcast") from None
    e = np.broadcast_to(e, shape + (d,))
    c = np.broadcast_to(c, shape + (d, d))
    try:
        sol = np.linalg.solve(c, e[..., None])[..., 0]
    except np.linalg.LinAlgError:
        raise ValueError("cov: a covariance matrix is singular") from None
    return np.einsum("...i,...i->...", e, sol)


def nees(x_est: ArrayLike, x_true: ArrayLike, cov: ArrayLike, *, angle_dims: Sequence[int] = ()) -> Array:
    """Normalized estimation error squared.

    Parameters
    ----------
    x_est : array_like, shape (..., d)
        Estimates, e.g. ``(M runs, T steps, d)``.
    x_true : array_like, shape (..., d)
        True states, broadcast against ``x_est``.
    cov : array_like, shape (..., d, d)
        Estimate covariances.
    angle_dims : sequence of int
        State components that are angles (``(2,)`` for a pose ``(x, y, theta)``).

    Returns
    -------
    ndarray, shape (...)
        ``ε = (x̂ - x)ᵀ P⁻¹ (x̂ - x)``, ``χ²(d)``-distributed for a consistent estimator.
    """
    xe = np.asarray(x_est, dtype=np.float64)
    xt = np.asarray(x_true, dtype=np.float64)
    if xe.ndim < 1 or xt.ndim < 1 or xe.shape[-1] != xt.shape[-1]:
        raise ValueError(f"x_est {xe.shape} and x_true {xt.shape} must have the same last dimension d")
    return normalized_error_squared(xe - xt, cov, angle_dims=angle_dims)


def nis(innovation: ArrayLike, cov: ArrayLike, *, angle_dims: Sequence[int] = ()) -> Array:
    """Normalized innovation squared.

    Parameters
    ----------
    innovation : array_like, shape (..., k)
        ``ν = z - ẑ``, e.g. ``(M, T, 2)`` for range-bearing measurements.
    cov : array_like, shape (..., k, k)
        Innovation covariances ``S``.
    angle_dims : sequence of int
        Components that are angles (``(1,)`` for ``(range, bearing)``).

    Returns
    -------
    ndarray, shape (...)
        ``ν^T S⁻¹ ν``, ``χ²(k)``-distributed for a consistent filter.
    """
    return normalized_error_squared(innovation, cov, angle_dims=angle_dims)


def chi2_bounds(dof: ArrayLike, n_runs: ArrayLike = 1, alpha: float = 0.05) -> tuple[Array, Array]:
    """Two-sided ``1 - alpha`` interval of the average of ``n_runs`` independent ``χ²(dof)`` values.

    Parameters
    ----------
    dof : array_like
        Degrees of freedom of one value (the state or measurement dimension).
    n_runs : array_like
        Number ``M`` of values averaged; broadcasts with ``dof``.
    alpha : float
        In ``(0, 1)``.

    Returns
    -------
    lower, upper : ndarray
        ``chi2.ppf(alpha/2, M dof) / M`` and ``chi2.ppf(1 - alpha/2, M dof) / M``.
    """
    from scipy.stats import chi2

    if not 0.0 < float(alpha) < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    dof = np.asarray(dof, dtype=np.float64)
    m = np.asarray(n_runs, dtype=np.float64)
    if np.any(dof <= 0) or np.any(m <= 0):
        raise ValueError("dof and n_runs must be > 0")
    lo = chi2.ppf(alpha / 2.0, m * dof) / m
    hi = chi2.ppf(1.0 - alpha / 2.0, m * dof) / m
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


@dataclass(frozen=True)
class ConsistencyResult:
    """Average of a normalized error over runs, with its chi-square acceptance interval per step.

    Attributes
    ----------
    values : ndarray, shape (M, T)
        Per-run, per-step values (NaN where a run has none at that step).
    mean : ndarray, shape (T,)
        Average over the runs that have a value at each step.
    runs : ndarray of int64, shape (T,)
        Number of runs averaged at each step.
    lower, upper : ndarray, shape (T,)
        ``1 - alpha`` bounds of the average of ``runs`` values ``χ²(dof)`` (NaN where ``runs == 0``).
    dof : float
    alpha : float
    """

    values: Array
    mean: Array
    runs: NDArray[np.int64]
    lower: Array
    upper: Array
    dof: float
    alpha: float

    @property
    def inside(self) -> NDArray[np.bool_]:
        """``(T,)`` steps whose average lies within the bounds."""
        with np.errstate(invalid="ignore"):
            return (self.mean >= self.lower) & (self.mean <= self.upper)

    @property
    def fraction_inside(self) -> float:
        """Fraction of the steps with at least one run whose average lies within the bounds."""
        has = self.runs > 0
        return float(np.mean(self.inside[has])) if np.any(has) else float("nan")

    def summary(self) -> dict[str, float | int]:
        """``steps``, ``runs`` (max), ``dof``, ``alpha``, ``mean`` (over all values), ``fraction_inside``."""
        finite = np.isfinite(self.values)
        return {
            "steps": int(self.mean.shape[0]),
            "runs": int(self.runs.max()) if self.runs.size else 0,
            "dof": float(self.dof),
            "alpha": float(self.alpha),
            "mean": float(np.mean(self.values[finite])) if np.any(finite) else float("nan"),
            "fraction_inside": self.fraction_inside,
        }


def consistency(values: ArrayLike, dof: float, alpha: float = 0.05) -> ConsistencyResult:
    """Average NEES/NIS values over Monte Carlo runs and test them against chi-square bounds.

    Parameters
    ----------
    values : array_like, shape (M, T) or (T,)
        NEES or NIS of ``M`` runs at ``T`` steps; NaN marks a step a run does not have (e.g. no
        measurement).  A 1-D array is one run.
    dof : float
        Degrees of freedom of one value (state dimension for NEES, measurement dimension for NIS).
    alpha : float
        Two-sided significance level; the bounds hold ``1 - alpha`` of a consistent filter's averages.

    Returns
    -------
    ConsistencyResult
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[None, :]
    if v.ndim != 2:
        raise ValueError(f"values: expected shape (M, T) or (T,), got {v.shape}")
    if np.any(v[np.isfinite(v)] < 0) or np.any(np.isinf(v)):
        raise ValueError("values: normalized errors squared must be finite and >= 0 (NaN marks missing)")
    finite = np.isfinite(v)
    runs = finite.sum(axis=0).astype(np.int64)
    total = np.where(finite, v, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(runs > 0, total / np.maximum(runs, 1), np.nan)
    lower = np.full(v.shape[1], np.nan)
    upper = np.full(v.shape[1], np.nan)
    has = runs > 0
    if np.any(has):
        lo, hi = chi2_bounds(dof, runs[has], alpha)
        lower[has] = lo
        upper[has] = hi
    elif not float(dof) > 0:
        raise ValueError(f"dof must be > 0, got {dof}")
    return ConsistencyResult(
        values=v, mean=mean, runs=runs, lower=lower, upper=upper, dof=float(dof), alpha=float(alpha)
    )
