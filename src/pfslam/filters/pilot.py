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

__all__ = ["DefensiveMixture", "PilotProposal"]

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

    def __post_init__(self) -> None:
        if not 0.0 < float(self.fraction) < 1.0:
            raise ValueError(f"PilotProposal: fraction must be in (0, 1), got {self.fraction!r}")
        if not (math.isfinite(float(self.inflate)) and float(self.inflate) > 0.0):
            raise ValueError(f"PilotProposal: inflate must be > 0, got {self.inflate!r}")
        if self.size is not None and (isinstance(self.size, bool) or int(self.size) < 2):
            raise ValueError(f"PilotProposal: size must be >= 2, got {self.size!r}")
        if not float(self.min_ess) >= 1.0:
            raise ValueError(f"PilotProposal: min_ess must be >= 1, got {self.min_ess!r}")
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
        lw, _ = log_normalize(np.where(np.isfinite(lg), lg, -np.inf))
        W = np.exp(lw)
        if 1.0 / float(W @ W) < float(self.min_ess):
            return None
        mu = W @ xp
        for k in ang:
            mu[k] = math.atan2(float(W @ np.sin(xp[:, k])), float(W @ np.cos(xp[:, k])))
        r = xp - mu
        for k in ang:
            r[:, k] = _wrap(r[:, k])
        cov = (W[:, None] * r).T @ r * float(self.inflate) ** 2
        cov = 0.5 * (cov + cov.T) + np.eye(d) * 1e-12 * max(float(np.trace(cov)), 1e-12)
        if any(math.sqrt(cov[k, k]) > 0.5 * math.pi for k in ang):
            return None
        try:
            chol = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            return None
        return DefensiveMixture(transition, mu, chol, float(self.fraction), ang)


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
        d = self.mean.shape[0]
        self._log_norm = -0.5 * d * math.log(_TWO_PI) - float(np.log(np.diag(self.chol)).sum())

    def sample(self, idx: Array, rng: np.random.Generator) -> Array:
        """One particle per component index: from ``f(. | x_idx)`` or, with probability eps, ``g``."""
        x = np.array(self.transition.sample(idx, rng), dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        pick = rng.random(x.shape[0]) < self.fraction
        k = int(pick.sum())
        if k:
            z = self.mean + rng.standard_normal((k, self.mean.shape[0])) @ self.chol.T
            for a in self.angular:
                z[:, a] = _wrap(z[:, a])
            x[pick] = z
        return x

    def log_gauss(self, x: Array) -> Array:
        """``log g(x)`` ``(n,)``: the Gaussian, summed over the ``+-2 pi`` images of angular parts."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.mean.shape[0])
        r = x - self.mean
        for a in self.angular:
            r[:, a] = _wrap(r[:, a])
        terms = []
        for shift in itertools.product((-_TWO_PI, 0.0, _TWO_PI), repeat=len(self.angular)):
            rs = r.copy()
            for a, s in zip(self.angular, shift, strict=True):
                rs[:, a] += s
            z = scipy.linalg.solve_triangular(self.chol, rs.T, lower=True)  # (d, n)
            terms.append(self._log_norm - 0.5 * (z * z).sum(axis=0))
        return np.logaddexp.reduce(np.array(terms), axis=0)

    def log_mixture(self, x: Array, log_pred: Array) -> Array:
        """``log q(x)`` of the mixture over the components, given ``log sum_j W_j f(x | x_j)``."""
        lg = math.log(self.fraction) + self.log_gauss(x)
        return np.logaddexp(math.log1p(-self.fraction) + np.asarray(log_pred), lg)

    def log_pdf(self, x: Array, idx: Array) -> Array:
        """``log q(x_i | x_idx_i)`` of each particle's own component (path-space weights)."""
        lf = np.asarray(self.transition.log_pdf(x, idx), dtype=np.float64)
        return np.logaddexp(math.log1p(-self.fraction) + lf, math.log(self.fraction) + self.log_gauss(x))
