"""A pilot-fitted defensive Gaussian proposal for marginal particle filters.

With the transition as proposal, a likelihood much narrower than the motion noise leaves a few
particles with all the weight: the particle approximation of the filter is poor, and so is every
quantity computed from it (the marginal likelihood and, above all, the score and filter
derivative of :mod:`pfslam.filters.score`, whose bias then shows in online parameter estimates).
The marginal particle filter accepts any proposal whose *mixture* density can be evaluated, so it
can use an adaptive one without knowing the model:

1. *pilot*: draw ``n_pilot`` particles from the predictive mixture ``sum_j W_j f(x | x_j)`` and
   weight them by the likelihood (a bootstrap step that is not kept);
2. fit a Gaussian ``g = N(mu, c^2 Sigma)`` to the weighted pilot (``c`` the inflation);
3. draw the particles from the *defensive mixture* (Hesterberg 1995)
   ``q(x) = (1 - eps) sum_j W_j f(x | x_j) + eps g(x)``: each comes from its ancestor's
   transition with probability ``1 - eps``, else from ``g``;
4. weigh by ``g(y | x) sum_j W_j f(x | x_j) / q(x)``, the marginal filter's ratio.  ``q >= (1 - eps)
   sum_j W_j f`` bounds the weights by ``g(y | x) / (1 - eps)``: never worse than the transition by
   more than that factor, however poor the fit.

The pilot and the final draw are independent given the previous particles, so the weights are
ordinary importance weights for the fitted ``q``.  Angular state components (``angular``) use the
circular mean and wrapped residuals; ``g`` is then a wrapped normal on them (sampled unwrapped and
wrapped to ``(-pi, pi]``; its density sums the images at ``+-2 pi``, exact while the angular
standard deviation is below about ``pi / 2``; larger fits are refused and the step falls back to
the transition).  When the pilot's effective sample size is below ``min_ess`` the fit is not used
either: the step is then the plain marginal filter step.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from .weights import log_normalize

Array = NDArray[np.float64]

__all__ = ["DefensiveMixture", "KernelMixture", "PilotProposal"]

_TWO_PI = 2.0 * math.pi


def _wrap(a: Array) -> Array:
    return (a + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True)
class PilotProposal:
    """Settings of the pilot-fitted defensive proposal (see the module notes).

    Parameters
    ----------
    fraction : float, default 0.5
        ``eps``, the probability of drawing from the fitted Gaussian, in ``(0, 1)``.
    inflate : float, default 1.5
        ``c``: the Gaussian's covariance is ``c^2`` times the pilot's weighted covariance.
    size : int, optional
        Pilot size (default: as many as the particles drawn).
    angular : tuple of int, default ()
        State components that are angles (e.g. ``(2,)`` for an ``(x, y, theta)`` pose).
    min_ess : float, default 3
        Smallest pilot effective sample size for which the fit is used.  Keep it low: the steps
        with the fewest pilot hits are those that need the fit most (refusing them at 10 with
        ``N = 150`` undid the whole gain in the linear-Gaussian test), and the defensive mixture
        bounds the damage of a poor fit.
    """

    fraction: float = 0.5
    inflate: float = 1.5
    size: int | None = None
    angular: tuple[int, ...] = ()
    min_ess: float = 3.0
    stages: int = 1
    stage_ess: float = 50.0
    space: str = "state"
    conditional: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < float(self.fraction) < 1.0:
            raise ValueError(f"PilotProposal: fraction must be in (0, 1), got {self.fraction!r}")
        if not (math.isfinite(float(self.inflate)) and float(self.inflate) > 0.0):
            raise ValueError(f"PilotProposal: inflate must be > 0, got {self.inflate!r}")
        if self.size is not None and (isinstance(self.size, bool) or int(self.size) < 2):
            raise ValueError(f"PilotProposal: size must be >= 2, got {self.size!r}")
        if not float(self.min_ess) >= 1.0:
            raise ValueError(f"PilotProposal: min_ess must be >= 1, got {self.min_ess!r}")
        if self.space not in ("state", "noise"):
            raise ValueError(f"PilotProposal: space must be 'state' or 'noise', got {self.space!r}")
        if isinstance(self.stages, bool) or int(self.stages) < 1:
            raise ValueError(f"PilotProposal: stages must be >= 1, got {self.stages!r}")
        if self.space == "state" and int(self.stages) != 1:
            raise ValueError("PilotProposal: stages > 1 needs space='noise'")
        if not float(self.stage_ess) >= 1.0:
            raise ValueError(f"PilotProposal: stage_ess must be >= 1, got {self.stage_ess!r}")
        if any(isinstance(k, bool) or int(k) < 0 for k in self.angular):
            raise ValueError(f"PilotProposal: angular must be state indices, got {self.angular!r}")

    def fit(
        self,
        transition: Any,
        prev_logw: Array,
        log_likelihood: Any,
        resampler: Any,
        n: int,
        rng: np.random.Generator,
    ) -> DefensiveMixture | None:
        """Run the pilot and return the fitted mixture, or ``None`` when the fit is not usable.

        Parameters
        ----------
        transition : kernel
            ``f(. | x_{t-1}^j)`` of the previous particles (``sample(idx, rng)``, ``log_pdf``).
        prev_logw : ndarray, shape (M,)
            Normalized log weights of the previous particles.
        log_likelihood : callable
            ``particles (n, d) -> (n,)``, ``log g(y_t | x)``.
        resampler : callable
            ``(W, n, rng) -> indices``.
        n : int
            Number of particles the step draws (the default pilot size).
        rng : numpy.random.Generator
        """
        m = int(self.size) if self.size is not None else int(n)
        idx = np.asarray(resampler(np.exp(prev_logw), m, rng), dtype=np.int64)
        if self.space == "noise":
            return self._noise_fit(transition, prev_logw, log_likelihood, resampler, idx, rng)
        xp = np.asarray(transition.sample(idx, rng), dtype=np.float64)
        if xp.ndim == 1:
            xp = xp[:, None]
        d = xp.shape[1]
        ang = tuple(int(k) for k in self.angular)
        if any(k >= d for k in ang):
            raise ValueError(f"PilotProposal: angular index out of range for a {d}-dimensional state: {ang}")
        lg = np.asarray(log_likelihood(xp), dtype=np.float64).reshape(-1)
        if lg.shape != (m,) or not np.isfinite(lg).any():
            return None
        lg = np.where(np.isfinite(lg), lg, -np.inf)
        fit = _gauss_fit(xp, lg, ang, float(self.inflate), float(self.min_ess))
        if fit is None:
            return None
        return DefensiveMixture(transition, fit[0], fit[1], float(self.fraction), ang)

    def _noise_fit(
        self, transition: Any, prev_logw: Array, log_likelihood: Any, resampler: Any, idx: Array,
        rng: np.random.Generator,
    ) -> KernelMixture | None:  # fmt: skip
        """The noise-space fit (``space="noise"``), see the class notes."""
        for hook in ("noise_draw", "noise_log_density", "with_noise"):
            if not callable(getattr(transition, hook, None)):
                raise TypeError(f"PilotProposal(space='noise'): the transition kernel has no {hook}()")
        m = idx.shape[0]
        ang = tuple(int(k) for k in self.angular)
        x, e = transition.noise_draw(idx, rng)
        base = np.zeros(m)
        c2, target = float(self.inflate) ** 2, float(self.stage_ess)
        fit = None
        for stage in range(int(self.stages)):
            lg = np.asarray(log_likelihood(x), dtype=np.float64).reshape(-1)
            if lg.shape != (m,) or not np.isfinite(lg).any():
                break
            lg = np.where(np.isfinite(lg), lg, -np.inf)
            lw, _ = log_normalize(_temper(lg, target, base=base) * lg + base)
            W = np.exp(lw)
            ess = 1.0 / float(W @ W)
            if ess < float(self.min_ess):
                break
            mu, cov = _noise_regression(e, W, ess, transition, idx, ang, self.conditional)
            cov = cov * c2
            cov = 0.5 * (cov + cov.T) + np.eye(3) * 1e-12 * max(float(np.trace(cov)), 1e-12)
            try:
                new = transition.with_noise(mu, cov)
            except ValueError:
                break
            fit = new
            if stage + 1 == int(self.stages):
                break
            # next stage: half from the transition, half from this fit, with the same ancestors
            idx = np.asarray(resampler(np.exp(prev_logw), m, rng), dtype=np.int64)
            xf, ef = transition.noise_draw(idx, rng)
            xq, eq = fit.noise_sample(idx, rng)
            pick = rng.random(m) < 0.5
            x, e = np.where(pick[:, None], xq, xf), np.where(pick[:, None], eq, ef)
            lf = transition.noise_log_density(e)
            base = lf - np.logaddexp(lf, fit.log_noise(e, idx)) + math.log(2.0)
        if fit is None:
            return None
        return KernelMixture(transition, fit, float(self.fraction), prev_logw)


class KernelMixture:
    """``q(. | x_j) = (1 - eps) f(. | x_j) + eps g(. | x_j)``: two kernels of the same sources.

    The proposal of ``PilotProposal(space="noise")``.  Its mixture density over the previous
    particles is ``(1 - eps) sum_j W_j f + eps sum_j W_j g``; :meth:`log_mixture` takes the first sum
    (the marginal filter's predictive) as computed and adds the second (one pass of ``g.log_sum``).

    Parameters
    ----------
    transition, fitted : kernels
        ``f`` and ``g`` (``sample``, ``log_pdf``, ``log_sum``).
    fraction : float
        ``eps``.
    prev_logw : ndarray, shape (M,)
        The normalized log weights ``log W_j`` of the sources (those of the mixture).
    """

    def __init__(self, transition: Any, fitted: Any, fraction: float, prev_logw: Array) -> None:
        self.transition, self.fitted, self.fraction = transition, fitted, float(fraction)
        self.prev_logw = np.asarray(prev_logw, dtype=np.float64)

    def sample(self, idx: Array, rng: np.random.Generator) -> Array:
        """One particle per component index: from ``f(. | x_idx)`` or, with probability eps, ``g``."""
        ii = np.asarray(idx, dtype=np.int64)
        x = np.array(self.transition.sample(ii, rng), dtype=np.float64)
        pick = rng.random(x.shape[0]) < self.fraction
        if pick.any():
            x[pick] = self.fitted.sample(ii[pick], rng)
        return x

    def log_mixture(self, x: Array, log_pred: Array) -> Array:
        """``log q(x)`` over the previous particles, given ``log sum_j W_j f(x | x_j)``."""
        lg = math.log(self.fraction) + self.fitted.log_sum(x, self.prev_logw)
        return np.logaddexp(math.log1p(-self.fraction) + np.asarray(log_pred), lg)

    def log_pdf(self, x: Array, idx: Array) -> Array:
        """``log q(x_i | x_idx_i)`` of each particle's own component (path-space weights)."""
        lf = np.asarray(self.transition.log_pdf(x, idx), dtype=np.float64)
        lg = np.asarray(self.fitted.log_pdf(x, idx), dtype=np.float64)
        return np.logaddexp(math.log1p(-self.fraction) + lf, math.log(self.fraction) + lg)


def _noise_regression(
    e: Array, W: Array, ess: float, transition: Any, idx: Array, ang: tuple[int, ...], conditional: bool
) -> tuple[Array, Array]:
    """Mean (``(3,)`` or one per source ``(M, 3)``) and covariance of the weighted noise ``e``
    (``ess``: that of ``W``)."""
    mu = W @ e
    r = e - mu
    src = getattr(transition, "sources", None)
    if conditional and src is not None and ess >= 10.0 * np.shape(src)[1]:
        xs = np.asarray(src, dtype=np.float64)
        xbar, dx = _circular_moments(xs[idx], W, ang)
        Sxx = (W[:, None] * dx).T @ dx
        Sxe = (W[:, None] * dx).T @ r
        d = Sxx.shape[0]
        Sxx = Sxx + np.eye(d) * 1e-9 * max(float(np.trace(Sxx)), 1e-12)
        try:
            B = np.linalg.solve(Sxx, Sxe)  # (d, 3): E[e | x] = mu + (x - xbar) @ B
        except np.linalg.LinAlgError:
            B = None
        if B is not None and np.all(np.isfinite(B)):
            res = r - dx @ B
            dxs = xs - xbar
            for k in ang:
                dxs[:, k] = _wrap(dxs[:, k])
            return mu + dxs @ B, (W[:, None] * res).T @ res
    return mu, (W[:, None] * r).T @ r


def _temper(lg: Array, target: float, base: Array) -> float:
    """Largest ``tau`` in ``(0, 1]`` with ESS of ``tau * lg + base`` at least ``target`` (bisection)."""

    def ess(tau: float) -> float:
        lw, _ = log_normalize(tau * lg + base)
        W = np.exp(lw)
        return 1.0 / float(W @ W)

    if ess(1.0) >= target:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if ess(mid) >= target:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-6)


def _circular_moments(x: Array, W: Array, ang: tuple[int, ...]) -> tuple[Array, Array]:
    """Weighted mean of ``x (n, d)`` (circular on ``ang``) and the residuals (wrapped on ``ang``)."""
    mu = W @ x
    for k in ang:
        mu[k] = math.atan2(float(W @ np.sin(x[:, k])), float(W @ np.cos(x[:, k])))
    r = x - mu
    for k in ang:
        r[:, k] = _wrap(r[:, k])
    return mu, r


def _gauss_fit(
    x: Array, lw: Array, ang: tuple[int, ...], inflate: float, min_ess: float
) -> tuple[Array, Array] | None:
    """``(mean, chol)`` of the Gaussian fitted to ``x`` with log weights ``lw`` (circular on ``ang``),
    covariance times ``inflate^2``; ``None`` when the ESS is below ``min_ess``, an angular sd above
    ``pi / 2`` or the covariance not positive definite."""
    lw, _ = log_normalize(np.asarray(lw, dtype=np.float64))
    W = np.exp(lw)
    if 1.0 / float(W @ W) < min_ess:
        return None
    d = x.shape[1]
    mu, r = _circular_moments(x, W, ang)
    cov = (W[:, None] * r).T @ r * inflate**2
    cov = 0.5 * (cov + cov.T) + np.eye(d) * 1e-12 * max(float(np.trace(cov)), 1e-12)
    if any(math.sqrt(cov[k, k]) > 0.5 * math.pi for k in ang):
        return None
    try:
        return mu, np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return None


def _draw_gauss(mean: Array, chol: Array, ang: tuple[int, ...], k: int, rng: np.random.Generator) -> Array:
    z = mean + rng.standard_normal((k, mean.shape[0])) @ chol.T
    for a in ang:
        z[:, a] = _wrap(z[:, a])
    return z


def _log_gauss(x: Array, mean: Array, chol: Array, ang: tuple[int, ...]) -> Array:
    """Log density ``(n,)`` of ``N(mean, chol chol^T)``, summed over the ``+-2 pi`` images of ``ang``."""
    d = mean.shape[0]
    x = np.asarray(x, dtype=np.float64).reshape(-1, d)
    log_norm = -0.5 * d * math.log(_TWO_PI) - float(np.log(np.diag(chol)).sum())
    r = x - mean
    for a in ang:
        r[:, a] = _wrap(r[:, a])
    terms = []
    for shift in itertools.product((-_TWO_PI, 0.0, _TWO_PI), repeat=len(ang)):
        rs = r.copy()
        for a, sh in zip(ang, shift, strict=True):
            rs[:, a] += sh
        z = scipy.linalg.solve_triangular(chol, rs.T, lower=True)  # (d, n)
        terms.append(log_norm - 0.5 * (z * z).sum(axis=0))
    return np.logaddexp.reduce(np.array(terms), axis=0)


class DefensiveMixture:
    """``q(. | x_j) = (1 - eps) f(. | x_j) + eps N(mu, L L^T)`` (wrapped on ``angular``).

    Parameters
    ----------
    transition : kernel
        ``f`` of the previous particles.
    mean : ndarray, shape (d,)
    chol : ndarray, shape (d, d)
        Lower Cholesky factor of the Gaussian's covariance.
    fraction : float
        ``eps``.
    angular : tuple of int
    """

    def __init__(
        self, transition: Any, mean: Array, chol: Array, fraction: float, angular: tuple[int, ...]
    ) -> None:
        self.transition = transition
        self.mean = np.asarray(mean, dtype=np.float64)
        self.chol = np.asarray(chol, dtype=np.float64)
        self.fraction = float(fraction)
        self.angular = tuple(angular)

    def sample(self, idx: Array, rng: np.random.Generator) -> Array:
        """One particle per component index: from ``f(. | x_idx)`` or, with probability eps, ``g``."""
        x = np.array(self.transition.sample(idx, rng), dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        pick = rng.random(x.shape[0]) < self.fraction
        k = int(pick.sum())
        if k:
            x[pick] = _draw_gauss(self.mean, self.chol, self.angular, k, rng)
        return x

    def log_gauss(self, x: Array) -> Array:
        """``log g(x)`` ``(n,)``: the Gaussian, summed over the ``+-2 pi`` images of angular parts."""
        return _log_gauss(x, self.mean, self.chol, self.angular)

    def log_mixture(self, x: Array, log_pred: Array) -> Array:
        """``log q(x)`` of the mixture over the components, given ``log sum_j W_j f(x | x_j)``."""
        lg = math.log(self.fraction) + self.log_gauss(x)
        return np.logaddexp(math.log1p(-self.fraction) + np.asarray(log_pred), lg)

    def log_pdf(self, x: Array, idx: Array) -> Array:
        """``log q(x_i | x_idx_i)`` of each particle's own component (path-space weights)."""
        lf = np.asarray(self.transition.log_pdf(x, idx), dtype=np.float64)
        return np.logaddexp(math.log1p(-self.fraction) + lf, math.log(self.fraction) + self.log_gauss(x))
