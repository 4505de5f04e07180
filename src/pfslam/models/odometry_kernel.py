"""The odometry transition of a particle set as a kernel of the marginal filters, and its noise-space
proposals.

The marginal particle filter and the marginal score (:mod:`pfslam.filters.marginal`,
:mod:`pfslam.filters.score`) see a motion model through a *kernel*: the transition densities
``f(. | x_j)`` of the previous particles ``x_j``, with ``sample(idx, rng)``, ``log_pdf(x, idx)`` and
the mixture sums ``log_sum(x, logw) = log sum_j W_j f(x_i | x_j)``.  :class:`OdometryKernel` is that
kernel for :class:`~pfslam.models.OdometryMotionModel`, with the sums in one numba pass.

**Why noise space.**  On a turn on the spot the odometry model puts no noise on the direction of the
translation (``rot1 = 0``: its variance is ``min_var``), so each ``f(. | x_j)`` is a needle in the
plane: translation noise along the old heading only.  A particle set of ``N`` such needles makes the
predictive density ``sum_j W_j f(x | x_j)`` spiky, and a proposal that is smooth in pose space (a
Gaussian fitted to a pilot, :class:`~pfslam.filters.pilot.PilotProposal`'s default) puts its draws
between the needles, where the marginal weights vanish: on such steps the effective sample size falls
to a handful.  A proposal of the same *form* as the transition -- the odometry kernel with its noise
``(rot1, trans, rot2)`` drawn from a fitted Gaussian instead of the model's -- shares the needles, and
the weights ``f / q`` along them are smooth.  :meth:`OdometryKernel.noise_draw` gives the pilot draws
with their noise values, :meth:`OdometryKernel.with_noise` the kernel of a fitted noise Gaussian
(:class:`OdometryNoiseKernel`); the filters fit and mix them (``PilotProposal(space="noise")``).

Conventions: the noise ``e = (rot1, trans, rot2)`` moves a pose by :func:`compose_increment`; the
density of a pose ``x`` under ``x_j`` sums the two decompositions of ``between(x_j, x)``
(``(r1, t, r2)`` and ``(r1 + pi, -t, r2 - pi)``) and divides by the Jacobian ``|t|``, exactly as
:meth:`OdometryMotionModel.log_prob` does.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .motion import (
    _JAC_FLOOR,
    _LOG_2PI,
    OdometryMotionModel,
    _as_pose_array,
    _pair_noise,
    _pair_term,
    compose_increment,
)

Array = NDArray[np.float64]

__all__ = ["OdometryKernel", "OdometryNoiseKernel"]


@njit(cache=True, inline="always")
def _lse(t, mx):  # pragma: no cover - compiled
    """``log sum exp(t)`` given its maximum ``mx``."""
    if mx == -np.inf:
        return -np.inf
    acc = 0.0
    for j in range(t.shape[0]):
        acc += math.exp(t[j] - mx)
    return mx + math.log(acc)


@njit(cache=True)
def _log_sum_kernel(new, old, logw, d, var, out):  # pragma: no cover - compiled
    """``out[i] = log sum_j exp(logw_j) p(new_i | old_j)`` of the odometry model (streaming)."""
    n, m = new.shape[0], old.shape[0]
    lv = np.log(var)
    cs = np.cos(old[:, 2])
    sn = np.sin(old[:, 2])
    feat = np.zeros((3, 4))
    g = np.zeros(4)
    t = np.empty(m)
    for i in range(n):
        mx = -np.inf
        for j in range(m):
            v = logw[j] + _pair_term(
                new[i, 0], new[i, 1], new[i, 2], old[j, 0], old[j, 1], old[j, 2], cs[j], sn[j],
                d, var, lv, feat, False, g,
            )  # fmt: skip
            t[j] = v
            if v > mx:
                mx = v
        out[i] = _lse(t, mx)


@njit(cache=True, inline="always")
def _quad3(prec, a0, a1, a2):  # pragma: no cover - compiled
    """``a^T prec a`` for a symmetric ``(3, 3)`` ``prec``."""
    return (
        prec[0, 0] * a0 * a0 + prec[1, 1] * a1 * a1 + prec[2, 2] * a2 * a2
        + 2.0 * (prec[0, 1] * a0 * a1 + prec[0, 2] * a0 * a2 + prec[1, 2] * a1 * a2)
    )  # fmt: skip


@njit(cache=True, inline="always")
def _noise_term(nx, ny, nt, ox, oy, ot, c, s, mu, prec, lnorm):  # pragma: no cover - compiled
    """``log q(new | old)`` of one pair: Gaussian noise ``N(mu, prec^-1)`` on ``(rot1, trans, rot2)``."""
    a0, a1, a2, b0, b1, b2, th = _pair_noise(nx, ny, nt, ox, oy, ot, c, s, mu)
    ta = lnorm - 0.5 * _quad3(prec, a0, a1, a2)
    tb = lnorm - 0.5 * _quad3(prec, b0, b1, b2)
    hi = max(ta, tb)
    return hi + math.log1p(math.exp(min(ta, tb) - hi)) - math.log(max(th, _JAC_FLOOR))


@njit(cache=True)
def _noise_log_sum_kernel(new, old, logw, mus, prec, lnorm, out):  # pragma: no cover - compiled
    n, m = new.shape[0], old.shape[0]
    cs = np.cos(old[:, 2])
    sn = np.sin(old[:, 2])
    t = np.empty(m)
    for i in range(n):
        mx = -np.inf
        for j in range(m):
            v = logw[j] + _noise_term(
                new[i, 0], new[i, 1], new[i, 2], old[j, 0], old[j, 1], old[j, 2], cs[j], sn[j],
                mus[j], prec, lnorm,
            )  # fmt: skip
            t[j] = v
            if v > mx:
                mx = v
        out[i] = _lse(t, mx)


@njit(cache=True)
def _noise_aligned_kernel(new, old, mus, prec, lnorm, out):  # pragma: no cover - compiled
    for i in range(new.shape[0]):
        c = math.cos(old[i, 2])
        s = math.sin(old[i, 2])
        out[i] = _noise_term(
            new[i, 0], new[i, 1], new[i, 2], old[i, 0], old[i, 1], old[i, 2], c, s, mus[i], prec, lnorm
        )


def _check_logw(logw: ArrayLike, m: int, name: str) -> Array:
    lw = np.ascontiguousarray(logw, dtype=np.float64)
    if lw.shape != (m,):
        raise ValueError(f"{name}: log weights must have shape ({m},), got {lw.shape}")
    return lw


def _check_targets(x: ArrayLike, name: str) -> Array:
    a = _as_pose_array(x, "x")
    if a.ndim != 2:
        raise ValueError(f"{name}: x must have shape (N, 3), got {a.shape}")
    return np.ascontiguousarray(a)


class OdometryKernel:
    """``f(x | x_j) = p(x | x_j, u)`` of :class:`OdometryMotionModel` for the poses ``sources``.

    Parameters
    ----------
    model : OdometryMotionModel
    sources : array_like, shape (M, 3)
        The previous particles ``x_j``.
    u : control
        The odometry control of the step (pair or increment, see :class:`OdometryMotionModel`).
    """

    def __init__(self, model: OdometryMotionModel, sources: ArrayLike, u: Any) -> None:
        if not isinstance(model, OdometryMotionModel):
            raise TypeError(f"OdometryKernel: needs an OdometryMotionModel, got {type(model).__name__}")
        src = _as_pose_array(sources, "sources")
        if src.ndim != 2 or src.shape[0] == 0:
            raise ValueError(f"OdometryKernel: sources must have shape (M, 3), M > 0, got {src.shape}")
        self.model, self.sources, self.u = model, np.ascontiguousarray(src), u
        self._d, self._std = model._increment_and_std(u)

    @property
    def M(self) -> int:
        """Number of sources."""
        return int(self.sources.shape[0])

    def sample(self, idx: ArrayLike, rng: np.random.Generator) -> Array:
        """``x_i ~ f(. | x_{idx_i})``: :meth:`OdometryMotionModel.sample` of the chosen sources."""
        return self.model.sample(self.sources[np.asarray(idx, dtype=np.int64)], self.u, rng)

    def log_pdf(self, x: ArrayLike, idx: ArrayLike) -> Array:
        """``log f(x_i | x_{idx_i})``: ``(N,)``."""
        return self.model.log_prob(x, self.sources[np.asarray(idx, dtype=np.int64)], self.u)

    def log_sum(self, x: ArrayLike, log_w: ArrayLike, *, method: str = "exact", rtol: float = 1e-4) -> Array:
        """``log sum_j exp(log_w_j) f(x_i | x_j)``: ``(N,)``, exact, one numba pass (no ``(N, M)`` array)."""
        if method != "exact":
            raise ValueError("OdometryKernel.log_sum: only method='exact' is available")
        xx = _check_targets(x, "OdometryKernel.log_sum")
        var = self._std**2
        out = np.empty(xx.shape[0])
        lw = _check_logw(log_w, self.M, "OdometryKernel.log_sum")
        _log_sum_kernel(xx, self.sources, lw, self._d, var, out)
        return out

    def noise_draw(self, idx: ArrayLike, rng: np.random.Generator) -> tuple[Array, Array]:
        """Draws from ``f(. | x_{idx_i})`` with their noise values.

        Returns
        -------
        x : ndarray, shape (n, 3)
            The drawn poses.
        e : ndarray, shape (n, 3)
            Their ``(rot1, trans, rot2)``: ``x = compose_increment(sources[idx], e)``, ``e`` Gaussian
            with the model's mean and (diagonal) variances.
        """
        ii = np.asarray(idx, dtype=np.int64)
        e = self._d + rng.standard_normal((ii.shape[0], 3)) * self._std
        return compose_increment(self.sources[ii], e), e

    def noise_log_density(self, e: ArrayLike) -> Array:
        """``log N(e; d, diag(var))`` ``(n,)`` of noise values (``e`` as from :meth:`noise_draw`)."""
        r = (np.asarray(e, dtype=np.float64) - self._d) / self._std
        return -0.5 * (r * r).sum(axis=1) - float(np.log(self._std).sum()) - 1.5 * _LOG_2PI

    def with_noise(self, mean: ArrayLike, cov: ArrayLike) -> OdometryNoiseKernel:
        """The kernel of the same sources whose noise is ``N(mean, cov)`` instead of the model's."""
        return OdometryNoiseKernel(self.sources, mean, cov)


class OdometryNoiseKernel:
    """``q(x | x_j)``: poses ``x_j`` moved by ``compose_increment`` with noise ``e ~ N(mean_j, cov)``.

    Parameters
    ----------
    sources : array_like, shape (M, 3)
    mean : array_like, shape (3,) or (M, 3)
        Mean of ``(rot1, trans, rot2)``, common or one per source (a noise that depends on where
        the source is, e.g. the linear regression of a pilot's noise on its ancestors).
    cov : array_like, shape (3, 3)
        Covariance (symmetric positive definite).
    """

    def __init__(self, sources: ArrayLike, mean: ArrayLike, cov: ArrayLike) -> None:
        src = _as_pose_array(sources, "sources")
        if src.ndim != 2 or src.shape[0] == 0:
            raise ValueError(f"OdometryNoiseKernel: sources must have shape (M, 3), M > 0, got {src.shape}")
        mu = np.asarray(mean, dtype=np.float64)
        C = np.asarray(cov, dtype=np.float64)
        if mu.shape not in ((3,), (src.shape[0], 3)) or C.shape != (3, 3) or not (
            np.all(np.isfinite(mu)) and np.all(np.isfinite(C))
        ):
            raise ValueError(
                f"OdometryNoiseKernel: need a finite mean (3,) or ({src.shape[0]}, 3) and cov (3, 3), "
                f"got {mu.shape}, {C.shape}"
            )
        C = 0.5 * (C + C.T)
        try:
            L = np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            raise ValueError("OdometryNoiseKernel: cov must be positive definite") from None
        self.sources, self.chol = np.ascontiguousarray(src), L
        self.means = np.ascontiguousarray(np.broadcast_to(mu, src.shape), dtype=np.float64)
        Li = np.linalg.inv(L)
        self._prec = np.ascontiguousarray(Li.T @ Li)
        self._lnorm = -1.5 * _LOG_2PI - float(np.log(np.diag(L)).sum())

    @property
    def M(self) -> int:
        return int(self.sources.shape[0])

    def sample(self, idx: ArrayLike, rng: np.random.Generator) -> Array:
        """``x_i ~ q(. | x_{idx_i})``."""
        return self.noise_sample(idx, rng)[0]

    def noise_sample(self, idx: ArrayLike, rng: np.random.Generator) -> tuple[Array, Array]:
        """Like :meth:`sample`, also returning the noise values ``e (n, 3)``."""
        ii = np.asarray(idx, dtype=np.int64)
        e = self.means[ii] + rng.standard_normal((ii.shape[0], 3)) @ self.chol.T
        return compose_increment(self.sources[ii], e), e

    def log_noise(self, e: ArrayLike, idx: ArrayLike) -> Array:
        """``log N(e_i; mean_{idx_i}, cov)`` ``(n,)``."""
        r = np.asarray(e, dtype=np.float64) - self.means[np.asarray(idx, dtype=np.int64)]
        return self._lnorm - 0.5 * np.einsum("ni,ij,nj->n", r, self._prec, r)

    def log_pdf(self, x: ArrayLike, idx: ArrayLike) -> Array:
        """``log q(x_i | x_{idx_i})`` over pose space: ``(N,)``."""
        xx = _check_targets(x, "OdometryNoiseKernel.log_pdf")
        ii = np.asarray(idx, dtype=np.int64)
        old = np.ascontiguousarray(self.sources[ii])
        if old.shape != xx.shape:
            raise ValueError(f"OdometryNoiseKernel.log_pdf: x {xx.shape} and idx {old.shape[:1]} disagree")
        out = np.empty(xx.shape[0])
        _noise_aligned_kernel(xx, old, np.ascontiguousarray(self.means[ii]), self._prec, self._lnorm, out)
        return out

    def log_sum(self, x: ArrayLike, log_w: ArrayLike, *, method: str = "exact", rtol: float = 1e-4) -> Array:
        """``log sum_j exp(log_w_j) q(x_i | x_j)``: ``(N,)``, one numba pass."""
        if method != "exact":
            raise ValueError("OdometryNoiseKernel.log_sum: only method='exact' is available")
        xx = _check_targets(x, "OdometryNoiseKernel.log_sum")
        out = np.empty(xx.shape[0])
        lw = _check_logw(log_w, self.M, "OdometryNoiseKernel.log_sum")
        _noise_log_sum_kernel(xx, self.sources, lw, self.means, self._prec, self._lnorm, out)
        return out
