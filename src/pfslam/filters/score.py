"""Particle approximations of the score, the filter derivative and the observed information,
and parameter estimation built on them.

Poyiadjis, Doucet & Singh, "Particle approximations of the score and observed information matrix
in state space models with application to parameter estimation", Biometrika 98(1), 2011:

* :class:`MarginalScore` -- sec. 3.2, the ``O(N^2)`` method.  The filter derivative
  ``grad p(x_t | y_{1:t})`` is approximated by the signed measure ``sum_i W_t^i beta_t^i
  delta(x_t^i)`` on the particles of a marginal particle filter
  (:mod:`pfslam.filters.marginal`).  With ``f_ij = f(x_t^i | x_{t-1}^j)``, ``g_i = g(y_t|x_t^i)``
  and ``omega_ij = W_{t-1}^j f_ij / sum_k W_{t-1}^k f_ik``::

      rho_i  = grad log g_i + sum_j omega_ij (grad log f_ij + beta_{t-1}^j)
      beta_i = rho_i - sum_k W_t^k rho_k
      grad log p(y_t | y_{1:t-1}) ~ sum_i W_t^i rho_i

  Its variance grows linearly in ``t`` (Poyiadjis et al., sec. 3.3, Fig. 1).
  The second derivative is carried the same way (``Gamma_i ~ grad^2 p / p``; derivation in
  ``docs/marginal.md``); it needs the Hessians of the log densities and gives the observed
  information ``-grad^2 log p(y_{1:t})``.
* :class:`PathScore` -- sec. 3.1, the ``O(N)`` path-space method: every particle carries the sum
  ``alpha_i`` of ``grad log f + grad log g`` along its ancestral path; Fisher's identity gives the
  score ``sum_i W_i alpha_i`` and Louis' identity the observed information.  Path degeneracy
  makes its variance grow at least quadratically in ``t``.
* :func:`recursive_mle` -- sec. 5, online (recursive) maximum likelihood
  ``theta_t = theta_{t-1} + gamma_t D_t grad log p(y_t | y_{1:t-1})``, the filter derivative being
  carried on while ``theta`` changes; ``D_t`` is the identity (gradient ascent), the inverse of
  the running mean of the observed-information increments (Newton-Raphson), or of the score
  increments' outer products (empirical Fisher).  :class:`PowerStep` gives step sizes
  ``gamma_t = gamma_0 (t_0 / (t_0 + t))^kappa``, ``1/2 < kappa <= 1``.
* :func:`batch_estimate` -- offline: Newton-Raphson or gradient steps on ``log p(y_{1:T})``, each
  iteration running the score filter over all the data.

Model interface (added to the marginal filter's, see :mod:`pfslam.filters.marginal`)
------------------------------------------------------------------------------------
``theta`` : ndarray ``(P,)``, and ``with_theta(theta) -> model`` (estimation only);
``grad_log_transition(new (..., d), old (..., d), control) -> (..., P)``, broadcasting like a motion
model's ``log_prob`` (pairs ``new[:, None]``, ``old[None, :]``);
``grad_log_likelihood(particles (N, d), observation) -> (N, P)``;
optional ``grad_log_initial(particles) -> (N, P)`` (``theta`` in the prior of ``x_0``); and for the
observed information ``hess_log_transition -> (..., P, P)``, ``hess_log_likelihood -> (N, P, P)``,
``hess_log_initial -> (N, P, P)``.  The transition kernel must provide ``log_pdf_pairs`` (all
kernels of :mod:`pfslam.filters.kernels_n2` do).  The proposal may depend on ``theta``: it is not
differentiated (the particles are importance samples from whatever proposal was used).
Optionally, ``transition_score_sums(new (N, d), old (M, d), control, logw_old (M,), beta (M, P))
-> (log_pred (N,), ubar (N, P))`` computes the two pairwise sums of :class:`MarginalScore` (see
``_pairs``) in one fused pass; it is used when present and no Hessians are carried (e.g.
:meth:`~pfslam.models.OdometryMotionModel.score_sums_pairs`).

:class:`LinearGaussianAR1` is a reference model with analytic gradients and Hessians and an exact
Kalman log-likelihood.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .kernels_n2 import GaussianKernel
from .marginal import MarginalParticleFilter
from .particle import ParticleState
from .pilot import PilotProposal
from .resampling import Resampler

Array = NDArray[np.float64]

__all__ = [
    "ConstantStep",
    "EstimationResult",
    "LinearGaussianAR1",
    "MarginalScore",
    "PathScore",
    "PowerStep",
    "ScoreState",
    "batch_estimate",
    "recursive_mle",
]


# --------------------------------------------------------------------------------------------
# state
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScoreState:
    """Belief of a score filter: particles, weights and derivative weights (plain data).

    Attributes
    ----------
    particles : ndarray, shape (N, d)
    logw : ndarray, shape (N,)
        Normalized log-weights.
    beta : ndarray, shape (N, P)
        :class:`MarginalScore`: derivative weights (``sum_i W_i beta_i = 0``);
        :class:`PathScore`: path sums ``alpha_i`` of ``grad log f + grad log g``.
    gamma : ndarray, shape (N, P, P), or None
        Second-order weights (marginal) / path sums of Hessians (path); ``None`` without Hessians.
    score : ndarray, shape (P,)
        Estimate of ``grad log p(y_{1:t})``.
    info : ndarray, shape (P, P), or None
        Estimate of the observed information ``-grad^2 log p(y_{1:t})``.
    incr_score : ndarray, shape (P,)
        Last increment, estimate of ``grad log p(y_t | y_{1:t-1})``.
    incr_info : ndarray, shape (P, P), or None
        Last increment of ``info``.
    log_likelihood : float
        Estimate of ``log p(y_{1:t})``.
    t : int
    """

    particles: Array
    logw: Array
    beta: Array
    gamma: Array | None
    score: Array
    info: Array | None
    incr_score: Array
    incr_info: Array | None
    log_likelihood: float = 0.0
    t: int = 0

    @property
    def N(self) -> int:
        """Number of particles."""
        return int(self.logw.shape[0])

    @property
    def W(self) -> Array:
        """Normalized weights ``(N,)``."""
        return np.exp(self.logw)

    @property
    def filter_derivative(self) -> Array:
        """``(N, P)``: the signed weights ``W_i beta_i`` of ``grad p(x_t | y_{1:t})`` (marginal)."""
        return self.W[:, None] * self.beta


def _particles2(p: Any, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"{name}: particles must have shape (N, d), got {np.shape(p)}")
    return a


def _grad(a: Any, shape: tuple[int, ...], name: str) -> Array:
    g = np.asarray(a, dtype=np.float64)
    if g.shape != shape:
        raise ValueError(f"{name} must return shape {shape}, got {g.shape}")
    if not np.isfinite(g).all():
        raise ValueError(f"{name} returned NaN or inf")
    return g


def _n_params(model: Any) -> int:
    th = getattr(model, "theta", None)
    if th is None:
        raise TypeError("score filters need model.theta (the parameter vector, shape (P,))")
    th = np.atleast_1d(np.asarray(th, dtype=np.float64))
    if th.ndim != 1 or th.shape[0] == 0:
        raise ValueError(f"model.theta must have shape (P,), got {th.shape}")
    return int(th.shape[0])


def _wmean(W: Array, a: Array) -> Array:
    return np.tensordot(W, a, axes=(0, 0))


class _ScoreBase:
    """Shared construction of the score filters."""

    def __init__(
        self,
        model: Any,
        *,
        hessian: bool = False,
        auxiliary: bool = False,
        resampler: str | Resampler = "systematic",
        method: str = "exact",
        rtol: float = 1e-4,
        marginal: bool = True,
        pilot: PilotProposal | None = None,
    ) -> None:
        for name in ("grad_log_transition", "grad_log_likelihood"):
            if not callable(getattr(model, name, None)):
                raise TypeError(f"score filter: model needs {name}()")
        if hessian:
            for name in ("hess_log_transition", "hess_log_likelihood"):
                if not callable(getattr(model, name, None)):
                    raise TypeError(f"score filter: hessian=True needs model.{name}()")
        self.P = _n_params(model)
        self.model = model
        self.hessian = bool(hessian)
        self.mpf = MarginalParticleFilter(
            model, auxiliary=auxiliary, method=method, rtol=rtol, resampler=resampler, marginal=marginal,
            pilot=pilot,
        )

    def initial_state(self, particles: ArrayLike, *, model: Any = None) -> ScoreState:
        """State at ``t = 0`` from draws of ``p(x_0)`` (uniform weights).

        ``beta_i`` is ``grad log p(x_0^i)`` (centred for the marginal method), zero when the model
        has no ``grad_log_initial`` (``theta`` not in the prior).
        """
        model = self.model if model is None else model
        x = _particles2(particles, "initial_state")
        n, P = x.shape[0], self.P
        g = np.zeros((n, P))
        h = np.zeros((n, P, P)) if self.hessian else None
        if callable(getattr(model, "grad_log_initial", None)):
            g = _grad(model.grad_log_initial(x), (n, P), "grad_log_initial")
            if self.hessian and callable(getattr(model, "hess_log_initial", None)):
                h = _grad(model.hess_log_initial(x), (n, P, P), "hess_log_initial")
        return self._init(x, g, h)

    def _init(self, x: Array, g: Array, h: Array | None) -> ScoreState:  # pragma: no cover - abstract
        raise NotImplementedError

    def initial(self, N: int, rng: np.random.Generator, *, model: Any = None) -> ScoreState:
        """``N`` particles from ``model.initial(N, rng)`` and :meth:`initial_state`."""
        model = self.model if model is None else model
        if not callable(getattr(model, "initial", None)):
            raise ValueError("initial: the model has no initial(N, rng); use initial_state(particles)")
        return self.initial_state(model.initial(int(N), rng), model=model)

    def run(
        self,
        state: ScoreState,
        controls: Iterable[Any] | None,
        observations: Iterable[Any],
        rng: np.random.Generator,
    ) -> Iterator[ScoreState]:
        """Iterate ``step``; yields the state after each step."""
        ctl = itertools.repeat(None) if controls is None else controls
        pairs = zip(ctl, observations) if controls is None else zip(ctl, observations, strict=True)
        for u, y in pairs:
            state = self.step(state, u, y, rng)  # type: ignore[attr-defined]
            yield state


# --------------------------------------------------------------------------------------------
# the O(N^2) marginal score
# --------------------------------------------------------------------------------------------


class MarginalScore(_ScoreBase):
    """``O(N^2)`` particle score and filter derivative on a marginal particle filter.

    Parameters
    ----------
    model : object
        Marginal-filter model with the gradients of the module notes.
    hessian : bool, default False
        Carry the second-order weights and estimate the observed information (needs Hessians).
    auxiliary, resampler, method, rtol, pilot
        As :class:`~pfslam.filters.marginal.MarginalParticleFilter` (``method`` applies to the
        proposal mixture only; the predictive sums come from the pairwise matrix).
    block_bytes : int, default 2**24
        Memory per block of the pairwise computation (rows of ``(n, M, P)`` arrays).
    """

    def __init__(self, model: Any, *, block_bytes: int = 1 << 24, **kw: Any) -> None:
        super().__init__(model, **kw)
        self.block_bytes = int(block_bytes)

    def _init(self, x: Array, g: Array, h: Array | None) -> ScoreState:
        n, P = x.shape[0], self.P
        logw = np.full(n, -np.log(n))
        W = np.full(n, 1.0 / n)
        beta = g - _wmean(W, g)
        gamma = None
        if self.hessian:
            R = (h if h is not None else 0.0) + g[:, :, None] * g[:, None, :]
            gamma = R - _wmean(W, R)
        return ScoreState(
            particles=x, logw=logw, beta=beta, gamma=gamma, score=np.zeros(P),
            info=np.zeros((P, P)) if self.hessian else None, incr_score=np.zeros(P),
            incr_info=np.zeros((P, P)) if self.hessian else None,
        )  # fmt: skip

    def _pairs(self, model: Any, s: Any, control: Any, beta: Array, gamma: Array | None):
        """Row blocks of the pairwise sums: log_pred (N,), ubar (N, P), C (N, P, P) or None."""
        x, prev, f = s.particles, s.prev, s.transition
        n, m, P = x.shape[0], prev.shape[0], self.P
        lw = s.prev_logw
        fused = getattr(model, "transition_score_sums", None)
        if fused is not None and not self.hessian:
            log_pred, ubar = fused(x, prev, control, lw, beta)
            log_pred = np.asarray(log_pred, dtype=np.float64)
            ubar = np.asarray(ubar, dtype=np.float64)
            if log_pred.shape != (n,) or ubar.shape != (n, P):
                raise ValueError(
                    f"transition_score_sums returned {log_pred.shape} and {ubar.shape}, "
                    f"expected {(n,)} and {(n, P)}"
                )
            if not np.isfinite(log_pred).all():
                raise ValueError("MarginalScore: a particle has zero predictive density under every ancestor")
            return log_pred, ubar, None
        per_row = m * (P * P if self.hessian else P) * 8 * 3
        nb = max(1, self.block_bytes // max(per_row, 1))
        log_pred = np.empty(n)
        ubar = np.empty((n, P))
        C = np.empty((n, P, P)) if self.hessian else None
        if self.hessian:
            assert gamma is not None
            D = (gamma - beta[:, :, None] * beta[:, None, :]).reshape(m, P * P)
        for i0 in range(0, n, nb):
            i1 = min(n, i0 + nb)
            xb = x[i0:i1]
            L = np.asarray(f.log_pdf_pairs(xb), dtype=np.float64)
            if L.shape != (i1 - i0, m):
                raise ValueError(f"transition.log_pdf_pairs returned {L.shape}, expected {(i1 - i0, m)}")
            a = L + lw[None, :]
            mx = a.max(axis=1)
            if not np.isfinite(mx).all():
                raise ValueError("MarginalScore: a particle has zero predictive density under every ancestor")
            E = np.exp(a - mx[:, None])
            S = E.sum(axis=1)
            log_pred[i0:i1] = mx + np.log(S)
            om = E / S[:, None]
            G = _grad(model.grad_log_transition(xb[:, None], prev[None, :], control), (i1 - i0, m, P),
                      "grad_log_transition")  # fmt: skip
            U = G + beta[None, :, :]
            omU = om[:, :, None] * U
            ubar[i0:i1] = omU.sum(axis=1)
            if self.hessian:
                Hf = _grad(model.hess_log_transition(xb[:, None], prev[None, :], control), (i1 - i0, m, P, P),
                           "hess_log_transition")  # fmt: skip
                C[i0:i1] = (
                    np.matmul(omU.transpose(0, 2, 1), U)
                    + (om @ D).reshape(i1 - i0, P, P)
                    + np.matmul(om[:, None, :], Hf.reshape(i1 - i0, m, P * P)).reshape(i1 - i0, P, P)
                )
        return log_pred, ubar, C

    def step(
        self,
        state: ScoreState,
        control: Any,
        observation: Any,
        rng: np.random.Generator,
        *,
        model: Any = None,
    ) -> ScoreState:
        """One step ``t-1 -> t`` (``model`` overrides the filter's model for this step).

        Parameters
        ----------
        state : ScoreState
        control : any
        observation : any
            ``y_t`` (``None`` is not allowed: the score needs an observation).
        rng : numpy.random.Generator

        Returns
        -------
        ScoreState
        """
        if observation is None:
            raise ValueError("MarginalScore.step: an observation is required")
        model = self.model if model is None else model
        P = self.P
        ps = ParticleState(particles=state.particles, logw=state.logw, t=state.t)
        s = self.mpf.draw(ps, control, observation, rng, model=model)
        x = s.particles
        n = x.shape[0]
        log_pred, ubar, C = self._pairs(model, s, control, state.beta, state.gamma)
        self.mpf.weigh(s, observation, model=model, log_pred=log_pred)
        W = np.exp(s.logw)
        gam = _grad(model.grad_log_likelihood(x, observation), (n, P), "grad_log_likelihood")
        rho = gam + ubar
        rbar = W @ rho
        beta = rho - rbar
        gamma = info = incr_info = None
        if self.hessian:
            Hg = _grad(model.hess_log_likelihood(x, observation), (n, P, P), "hess_log_likelihood")
            R = (
                gam[:, :, None] * gam[:, None, :]
                + gam[:, :, None] * ubar[:, None, :]
                + ubar[:, :, None] * gam[:, None, :]
                + C
                + Hg
            )
            hess_logZ = _wmean(W, R) - np.outer(rbar, rbar)
            # Gamma_i = R_i - rho_i rho_i^T - (sum W R - rbar rbar^T) + beta_i beta_i^T
            gamma = (
                R - rho[:, :, None] * rho[:, None, :] - hess_logZ[None] + beta[:, :, None] * beta[:, None, :]
            )
            incr_info = -0.5 * (hess_logZ + hess_logZ.T)
            info = state.info + incr_info
        return ScoreState(
            particles=x, logw=s.logw, beta=beta, gamma=gamma, score=state.score + rbar, info=info,
            incr_score=rbar, incr_info=incr_info, log_likelihood=state.log_likelihood + s.log_incr,
            t=state.t + 1,
        )  # fmt: skip


# --------------------------------------------------------------------------------------------
# the O(N) path-space score
# --------------------------------------------------------------------------------------------


class PathScore(_ScoreBase):
    """``O(N)`` path-space particle score (Fisher's identity) and observed information (Louis).

    The particles are drawn exactly as by :class:`MarginalScore` (components from the weights,
    every step), but weighted along their own path (``marginal=False`` filter), and each carries
    ``alpha_i = alpha_{a_i} + grad log f(x_i | x_{a_i}) + grad log g(y | x_i)``.

    Parameters
    ----------
    model : object
    hessian : bool, default False
    auxiliary, resampler
        As :class:`~pfslam.filters.marginal.MarginalParticleFilter`.
    """

    def __init__(self, model: Any, **kw: Any) -> None:
        kw.pop("marginal", None)
        super().__init__(model, marginal=False, **kw)

    def _init(self, x: Array, g: Array, h: Array | None) -> ScoreState:
        n, P = x.shape[0], self.P
        W = np.full(n, 1.0 / n)
        sc = W @ g
        B = None
        info = None
        if self.hessian:
            B = np.zeros((n, P, P)) if h is None else h
            info = -(_wmean(W, B + g[:, :, None] * g[:, None, :]) - np.outer(sc, sc))
        return ScoreState(
            particles=x, logw=np.full(n, -np.log(n)), beta=g, gamma=B, score=sc, info=info,
            incr_score=np.zeros(P), incr_info=None if info is None else np.zeros((P, P)),
        )  # fmt: skip

    def step(
        self,
        state: ScoreState,
        control: Any,
        observation: Any,
        rng: np.random.Generator,
        *,
        model: Any = None,
    ) -> ScoreState:
        """One step ``t-1 -> t`` (see :meth:`MarginalScore.step`)."""
        if observation is None:
            raise ValueError("PathScore.step: an observation is required")
        model = self.model if model is None else model
        P = self.P
        ps = ParticleState(particles=state.particles, logw=state.logw, t=state.t)
        s = self.mpf.draw(ps, control, observation, rng, model=model)
        self.mpf.weigh(s, observation, model=model)
        x, idx = s.particles, s.idx
        n = x.shape[0]
        old = s.prev[idx]
        gf = _grad(model.grad_log_transition(x, old, control), (n, P), "grad_log_transition")
        gg = _grad(model.grad_log_likelihood(x, observation), (n, P), "grad_log_likelihood")
        alpha = state.beta[idx] + gf + gg
        W = np.exp(s.logw)
        sc = W @ alpha
        B = info = incr_info = None
        if self.hessian:
            hf = _grad(model.hess_log_transition(x, old, control), (n, P, P), "hess_log_transition")
            hg = _grad(model.hess_log_likelihood(x, observation), (n, P, P), "hess_log_likelihood")
            B = state.gamma[idx] + hf + hg
            info = -(_wmean(W, B + alpha[:, :, None] * alpha[:, None, :]) - np.outer(sc, sc))
            info = 0.5 * (info + info.T)
            incr_info = info - state.info
        return ScoreState(
            particles=x, logw=s.logw, beta=alpha, gamma=B, score=sc, info=info, incr_score=sc - state.score,
            incr_info=incr_info, log_likelihood=state.log_likelihood + s.log_incr, t=state.t + 1,
        )  # fmt: skip


# --------------------------------------------------------------------------------------------
# step sizes and estimation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PowerStep:
    """Step sizes ``gamma_t = gamma0 * (t0 / (t0 + t))^kappa`` (``t = 0, 1, ...``).

    With ``1/2 < kappa <= 1``, ``sum gamma_t = inf`` and ``sum gamma_t^2 < inf`` (Robbins-Monro).

    Parameters
    ----------
    gamma0 : float or array_like (P,)
        Initial step (per parameter if an array).
    kappa : float, default 0.6
    t0 : float, default 1.0
    """

    gamma0: float | tuple[float, ...] = 1.0
    kappa: float = 0.6
    t0: float = 1.0

    def __post_init__(self) -> None:
        g = np.asarray(self.gamma0, dtype=np.float64)
        if not np.all(np.isfinite(g)) or np.any(g <= 0):
            raise ValueError(f"PowerStep: gamma0 must be > 0, got {self.gamma0}")
        if not 0.0 <= self.kappa <= 1.0 or not self.t0 > 0:
            raise ValueError(f"PowerStep: need 0 <= kappa <= 1 and t0 > 0, got {self.kappa}, {self.t0}")

    def __call__(self, t: int) -> Array:
        return np.asarray(self.gamma0, dtype=np.float64) * (self.t0 / (self.t0 + t)) ** self.kappa


def ConstantStep(gamma: float | tuple[float, ...]) -> PowerStep:  # noqa: N802 - a schedule "class"
    """Constant step size ``gamma`` (a :class:`PowerStep` with ``kappa = 0``)."""
    return PowerStep(gamma0=gamma, kappa=0.0)


@dataclass(frozen=True, eq=False)
class EstimationResult:
    """Output of :func:`recursive_mle` / :func:`batch_estimate`.

    Attributes
    ----------
    theta : ndarray, shape (P,)
        Final estimate.
    path : ndarray, shape (K + 1, P)
        Estimates after each step (online: each time step; batch: each iteration), from ``theta0``.
    log_likelihood : ndarray, shape (K,)
        Online: ``log p_hat(y_t | y_{1:t-1})`` per step; batch: ``log p_hat(y_{1:T})`` per iteration.
    score : ndarray, shape (K, P)
        The score estimates used in each update.
    theta_avg : ndarray, shape (P,)
        Online: the Polyak-Ruppert average of the iterates from ``average_from`` on (variance
        reduction for step sizes with ``kappa < 1``); batch: equal to ``theta``.
    """

    theta: Array
    path: Array
    log_likelihood: Array
    score: Array
    theta_avg: Array | None = None


def _direction(kind: str, g: Array, M: Array | None, ridge: float) -> Array:
    if kind == "gradient" or M is None:
        return g
    # symmetric matrix -> positive definite: |eigenvalues| floored at ridge * max |eigenvalue|
    # (a negative curvature is used as positive, "saddle-free" Newton)
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    aw = np.abs(w)
    top = float(aw.max())
    if top == 0.0:
        return g
    w = np.maximum(aw, ridge * top)
    return V @ ((V.T @ g) / w)


def _check_direction(direction: str) -> str:
    if direction not in ("gradient", "newton", "fisher"):
        raise ValueError(f"direction must be 'gradient', 'newton' or 'fisher', got {direction!r}")
    return direction


def recursive_mle(
    model: Any,
    theta0: ArrayLike,
    controls: Iterable[Any] | None,
    observations: Iterable[Any],
    rng: np.random.Generator,
    *,
    N: int,
    step: Callable[[int], ArrayLike] = PowerStep(),
    direction: str = "gradient",
    estimator: str = "marginal",
    project: Callable[[Array], ArrayLike] | None = None,
    burn_in: int = 0,
    ridge: float = 1e-2,
    max_step: float | None = None,
    average_from: int | None = None,
    window: int | None = None,
    center: bool = False,
    **filter_kw: Any,
) -> EstimationResult:
    """Online (recursive) maximum likelihood (Poyiadjis et al. 2011, sec. 5).

    ``theta_t = project(theta_{t-1} + gamma_t D_t s_t)`` with ``s_t`` the particle estimate of
    ``grad log p(y_t | y_{1:t-1})`` computed with ``theta_{t-1}`` (the derivative weights are
    carried on across parameter changes, as in the paper).

    Parameters
    ----------
    model : object
        Score-filter model with ``theta`` and ``with_theta(theta)``.
    theta0 : array_like, shape (P,)
        Starting value.
    controls : iterable or None
    observations : iterable
    rng : numpy.random.Generator
    N : int
        Number of particles.
    step : callable
        ``step(t) -> gamma_t`` (scalar or ``(P,)``), e.g. :class:`PowerStep`.
    direction : {"gradient", "newton", "fisher"}
        ``D_t``: identity; inverse of the running mean of the observed-information increments
        (needs Hessians); inverse of the running mean of ``s_t s_t^T``.  Matrices are made
        positive definite by taking their eigenvalues' absolute values, floored at
        ``ridge * max |eig|``.
    estimator : {"marginal", "path"}
        Score filter (:class:`MarginalScore` or :class:`PathScore`).
    project : callable, optional
        Maps an updated ``theta`` back into the parameter space.
    burn_in : int
        Steps of filtering before the first update (the matrices are still averaged).
    ridge : float
    max_step : float, optional
        Clip each component of ``gamma_t D_t s_t`` to ``[-max_step, max_step]``.
    average_from : int, optional
        First step of the Polyak-Ruppert average ``theta_avg`` (default: half the steps).
    window : int, optional
        Forgetting of the direction matrix: step ``k`` (from 0) enters the running mean with
        weight ``max(1/(k+1), 1/window)``, an exponential window of about ``window`` steps once
        ``k >= window`` (default: the plain mean of all steps).  The matrix then describes the
        neighbourhood of the current iterate, not the starting values.
    center : bool
        With ``direction="fisher"``: use the (windowed) covariance of the score increments instead
        of their second moment.  Far from the estimate the increments have a large mean ``m``, and the
        second moment ``C + m m^T`` shrinks the step along ``m`` to about ``1/|m|`` (the empirical
        Fisher's slow start); the covariance approximates the local information there, so the step
        is Newton-like from the start (bound it with ``max_step``).  At the estimate ``m = 0`` and
        both are the same.  With ``window``, the mean is windowed the same way.
    **filter_kw
        Passed to the score filter (``auxiliary``, ``resampler``, ``method``, ``rtol``).

    Returns
    -------
    EstimationResult
        ``path`` has one row per time step.

    Notes
    -----
    ``direction="fisher", center=True, window=W`` with ``step = PowerStep(c / t0, kappa=1, t0)``
    (``gamma_t = c / (t0 + t)``) is a stochastic Newton recursion; with ``c >= 1`` its final iterate
    has asymptotically ``c^2 / (2c - 1)`` times the variance of the maximum-likelihood estimate (no
    averaging needed), while a ``kappa < 1`` schedule needs the Polyak average of ``theta`` for that.
    """
    direction = _check_direction(direction)
    if estimator not in ("marginal", "path"):
        raise ValueError(f"recursive_mle: estimator must be 'marginal' or 'path', got {estimator!r}")
    if not callable(getattr(model, "with_theta", None)):
        raise TypeError("recursive_mle: the model needs with_theta(theta)")
    theta = np.atleast_1d(np.asarray(theta0, dtype=np.float64)).copy()
    cls = MarginalScore if estimator == "marginal" else PathScore
    hess = direction == "newton"
    cur = model.with_theta(theta)
    sf = cls(cur, hessian=hess, **filter_kw)
    if theta.shape != (sf.P,):
        raise ValueError(f"recursive_mle: theta0 must have shape ({sf.P},), got {theta.shape}")
    st = sf.initial(N, rng, model=cur)
    P = sf.P
    if window is not None and not int(window) >= 1:
        raise ValueError(f"recursive_mle: window must be >= 1, got {window}")
    if center and direction != "fisher":
        raise ValueError("recursive_mle: center=True needs direction='fisher'")
    Mbar, gbar = np.zeros((P, P)), np.zeros(P)
    path, lls, scores = [theta.copy()], [], []
    ctl = itertools.repeat(None) if controls is None else controls
    pairs = zip(ctl, observations) if controls is None else zip(ctl, observations, strict=True)
    for k, (u, y) in enumerate(pairs):
        ll0 = st.log_likelihood
        st = sf.step(st, u, y, rng, model=cur)
        g = st.incr_score
        lam = 1.0 / (k + 1) if window is None else max(1.0 / (k + 1), 1.0 / int(window))
        if direction == "newton":
            Mbar += lam * (st.incr_info - Mbar)
        elif direction == "fisher" and center:
            # exponentially weighted covariance (West's update): the deviation from the old mean
            dev = g - gbar
            gbar += lam * dev
            Mbar += lam * ((1.0 - lam) * np.outer(dev, dev) - Mbar)
        elif direction == "fisher":
            Mbar += lam * (np.outer(g, g) - Mbar)
        if k >= burn_in:
            d = np.asarray(step(k - burn_in), dtype=np.float64) * _direction(
                direction, g, None if direction == "gradient" else Mbar, ridge
            )
            if max_step is not None:
                d = np.clip(d, -max_step, max_step)
            theta = theta + d
            if project is not None:
                theta = np.asarray(project(theta), dtype=np.float64)
            cur = model.with_theta(theta)
        path.append(theta.copy())
        lls.append(st.log_likelihood - ll0)
        scores.append(g.copy())
    arr = np.asarray(path)
    k0 = (arr.shape[0] - 1) // 2 if average_from is None else int(average_from)
    k0 = min(max(k0, 0), arr.shape[0] - 1)
    return EstimationResult(
        theta=theta, path=arr, log_likelihood=np.asarray(lls), score=np.asarray(scores),
        theta_avg=arr[k0 + 1 :].mean(axis=0) if k0 + 1 < arr.shape[0] else theta.copy(),
    )  # fmt: skip


def batch_estimate(
    model: Any,
    theta0: ArrayLike,
    controls: Iterable[Any] | None,
    observations: Iterable[Any],
    rng: np.random.Generator,
    *,
    N: int,
    n_iter: int = 10,
    direction: str = "newton",
    step: Callable[[int], ArrayLike] = PowerStep(gamma0=1.0, kappa=0.0),
    estimator: str = "marginal",
    project: Callable[[Array], ArrayLike] | None = None,
    ridge: float = 1e-2,
    **filter_kw: Any,
) -> EstimationResult:
    """Offline estimation: Newton-Raphson or gradient ascent on ``log p(y_{1:T})``.

    Each iteration ``k`` runs the score filter over all observations with ``theta_k`` and sets
    ``theta_{k+1} = project(theta_k + gamma_k D s)``: ``D`` the inverse observed information
    (``"newton"``), the identity divided by ``T`` (``"gradient"``), or the inverse of
    ``sum_t s_t s_t^T`` (``"fisher"``).

    Parameters
    ----------
    model, theta0, controls, observations, rng, N, direction, step, estimator, project, ridge
        As :func:`recursive_mle`; ``step(k)`` is the step of iteration ``k`` (default 1).
    n_iter : int
        Iterations.
    **filter_kw
        Passed to the score filter.

    Returns
    -------
    EstimationResult
        ``path`` has one row per iteration, ``log_likelihood`` the log-likelihood estimate at
        each iterate.
    """
    direction = _check_direction(direction)
    obs = list(observations)
    ctl = None if controls is None else list(controls)
    if ctl is not None and len(ctl) != len(obs):
        raise ValueError(f"batch_estimate: {len(ctl)} controls but {len(obs)} observations")
    if not callable(getattr(model, "with_theta", None)):
        raise TypeError("batch_estimate: the model needs with_theta(theta)")
    theta = np.atleast_1d(np.asarray(theta0, dtype=np.float64)).copy()
    cls = MarginalScore if estimator == "marginal" else PathScore
    path, lls, scores = [theta.copy()], [], []
    for k in range(int(n_iter)):
        cur = model.with_theta(theta)
        sf = cls(cur, hessian=direction == "newton", **filter_kw)
        st = sf.initial(N, rng)
        outer = np.zeros((sf.P, sf.P))
        for new in sf.run(st, ctl, obs, rng):
            outer += np.outer(new.incr_score, new.incr_score)
            st = new
        g = st.score
        if direction == "newton":
            d = _direction("newton", g, st.info, ridge)
        elif direction == "fisher":
            d = _direction("fisher", g, outer, ridge)
        else:
            d = g / len(obs)
        theta = theta + np.asarray(step(k), dtype=np.float64) * d
        if project is not None:
            theta = np.asarray(project(theta), dtype=np.float64)
        path.append(theta.copy())
        lls.append(st.log_likelihood)
        scores.append(g.copy())
    return EstimationResult(
        theta=theta, path=np.asarray(path), log_likelihood=np.asarray(lls), score=np.asarray(scores),
        theta_avg=theta.copy(),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# reference model
# --------------------------------------------------------------------------------------------

_AR1_NAMES = ("phi", "q", "r")


@dataclass(frozen=True)
class LinearGaussianAR1:
    """``x_t = phi x_{t-1} + N(0, q)``, ``y_t = x_t + N(0, r)``, ``x_0 ~ N(m0, p0)``.

    Parameters
    ----------
    phi, q, r : float
        Autoregression coefficient and the two noise variances (``q, r > 0``).
    m0, p0 : float
        Prior of ``x_0`` (not parameters).
    proposal_kind : {"prior", "optimal"}
        Proposal of the filters: the transition, or ``p(x_t | y_t, x_{t-1})``.
    free : tuple of str
        The parameters in ``theta``, a subset of ``("phi", "q", "r")`` in any order (the others
        stay fixed).
    """

    phi: float = 0.8
    q: float = 1.0
    r: float = 1.0
    m0: float = 0.0
    p0: float = 1.0
    proposal_kind: str = "prior"
    free: tuple[str, ...] = ("phi", "q", "r")

    def __post_init__(self) -> None:
        if not (self.q > 0 and self.r > 0 and self.p0 > 0):
            raise ValueError(f"LinearGaussianAR1: q, r, p0 must be > 0, got {self.q}, {self.r}, {self.p0}")
        if (
            not self.free
            or any(k not in _AR1_NAMES for k in self.free)
            or len(set(self.free)) != len(self.free)
        ):
            raise ValueError(
                f"LinearGaussianAR1: free must be distinct names of {_AR1_NAMES}, got {self.free}"
            )
        object.__setattr__(self, "free", tuple(self.free))
        if self.proposal_kind not in ("prior", "optimal"):
            raise ValueError(
                f"LinearGaussianAR1: proposal_kind must be 'prior' or 'optimal', got {self.proposal_kind!r}"
            )

    @property
    def _sel(self) -> list[int]:
        return [_AR1_NAMES.index(k) for k in self.free]

    @property
    def theta(self) -> Array:
        """The free parameters, in the order of ``free`` (default ``(phi, q, r)``)."""
        return np.array([getattr(self, k) for k in self.free], dtype=np.float64)

    def with_theta(self, theta: ArrayLike) -> LinearGaussianAR1:
        """The same model with new values of the free parameters."""
        t = np.atleast_1d(np.asarray(theta, dtype=np.float64))
        if t.shape != (len(self.free),):
            raise ValueError(
                f"LinearGaussianAR1.with_theta: theta must have shape ({len(self.free)},), got {t.shape}"
            )
        return replace(self, **{k: float(v) for k, v in zip(self.free, t, strict=True)})

    def _g(self, g: Array) -> Array:
        return g if len(self.free) == 3 else g[..., self._sel]

    def _h(self, h: Array) -> Array:
        if len(self.free) == 3:
            return h
        sel = self._sel
        return h[..., sel, :][..., :, sel]

    # -- filter model --------------------------------------------------------------------------

    def initial(self, N: int, rng: np.random.Generator) -> Array:
        """``(N, 1)`` draws of ``x_0``."""
        return self.m0 + np.sqrt(self.p0) * rng.standard_normal((N, 1))

    def transition(self, particles: ArrayLike, control: Any = None) -> GaussianKernel:
        """``GaussianKernel(phi x, q)``."""
        return GaussianKernel(self.phi * _particles2(particles, "transition"), self.q)

    def proposal(self, particles: ArrayLike, control: Any, y: ArrayLike) -> GaussianKernel | None:
        """``None`` (the transition), or the optimal proposal.

        The optimal proposal is ``N(s (phi x / q + y / r), s)``, ``s = 1 / (1/q + 1/r)``.
        """
        x = _particles2(particles, "proposal")
        if self.proposal_kind == "prior":
            return None
        s = 1.0 / (1.0 / self.q + 1.0 / self.r)
        yy = float(np.asarray(y).reshape(-1)[0])
        return GaussianKernel(s * (self.phi * x / self.q + yy / self.r), s)

    def log_likelihood(self, particles: ArrayLike, y: ArrayLike) -> Array:
        """``log N(y; x, r)``: ``(N,)``."""
        x = _particles2(particles, "log_likelihood")[:, 0]
        e = float(np.asarray(y).reshape(-1)[0]) - x
        return -0.5 * (np.log(2 * np.pi * self.r) + e * e / self.r)

    def log_transition(self, new: ArrayLike, old: ArrayLike, control: Any = None) -> Array:
        """``log f(new | old)`` broadcasting over leading axes of ``(..., 1)`` arrays."""
        e = np.asarray(new, dtype=np.float64)[..., 0] - self.phi * np.asarray(old, dtype=np.float64)[..., 0]
        return -0.5 * (np.log(2 * np.pi * self.q) + e * e / self.q)

    # -- derivatives ---------------------------------------------------------------------------

    def grad_log_transition(self, new: ArrayLike, old: ArrayLike, control: Any = None) -> Array:
        """``d log f / d (phi, q, r)``: ``(..., 3)``."""
        xo = np.asarray(old, dtype=np.float64)[..., 0]
        e = np.asarray(new, dtype=np.float64)[..., 0] - self.phi * xo
        e, xo = np.broadcast_arrays(e, xo)
        q = self.q
        return self._g(np.stack([e * xo / q, 0.5 * (e * e / q - 1.0) / q, np.zeros_like(e)], axis=-1))

    def hess_log_transition(self, new: ArrayLike, old: ArrayLike, control: Any = None) -> Array:
        """``(..., 3, 3)``."""
        xo = np.asarray(old, dtype=np.float64)[..., 0]
        e = np.asarray(new, dtype=np.float64)[..., 0] - self.phi * xo
        e, xo = np.broadcast_arrays(e, xo)
        q = self.q
        h = np.zeros(e.shape + (3, 3))
        h[..., 0, 0] = -xo * xo / q
        h[..., 0, 1] = h[..., 1, 0] = -e * xo / (q * q)
        h[..., 1, 1] = 0.5 / (q * q) - e * e / q**3
        return self._h(h)

    def grad_log_likelihood(self, particles: ArrayLike, y: ArrayLike) -> Array:
        """``d log g / d (phi, q, r)``: ``(N, 3)``."""
        x = _particles2(particles, "grad_log_likelihood")[:, 0]
        e = float(np.asarray(y).reshape(-1)[0]) - x
        z = np.zeros_like(e)
        return self._g(np.stack([z, z, 0.5 * (e * e / self.r - 1.0) / self.r], axis=-1))

    def hess_log_likelihood(self, particles: ArrayLike, y: ArrayLike) -> Array:
        """``(N, 3, 3)``."""
        x = _particles2(particles, "hess_log_likelihood")[:, 0]
        e = float(np.asarray(y).reshape(-1)[0]) - x
        h = np.zeros(e.shape + (3, 3))
        h[:, 2, 2] = 0.5 / self.r**2 - e * e / self.r**3
        return self._h(h)

    # -- known answers -------------------------------------------------------------------------

    def simulate(self, T: int, rng: np.random.Generator) -> tuple[Array, Array]:
        """States ``(T + 1,)`` from ``x_0`` and observations ``(T,)``."""
        x = np.empty(T + 1)
        x[0] = self.m0 + np.sqrt(self.p0) * rng.standard_normal()
        v = rng.standard_normal(T) * np.sqrt(self.q)
        w = rng.standard_normal(T) * np.sqrt(self.r)
        for t in range(1, T + 1):
            x[t] = self.phi * x[t - 1] + v[t - 1]
        return x, x[1:] + w

    def exact_log_likelihood(self, y: ArrayLike, theta: ArrayLike | None = None) -> float:
        """``log p(y_{1:T})`` by the Kalman filter (at the free parameters ``theta`` if given)."""
        m = self if theta is None else self.with_theta(theta)
        phi, q, r = m.phi, m.q, m.r
        m, P, ll = self.m0, self.p0, 0.0
        for yt in np.asarray(y, dtype=np.float64).reshape(-1):
            m, P = phi * m, phi * phi * P + q
            S = P + r
            e = yt - m
            ll += -0.5 * (np.log(2 * np.pi * S) + e * e / S)
            K = P / S
            m, P = m + K * e, (1 - K) * P
        return float(ll)

    def exact_score(self, y: ArrayLike, eps: float = 1e-6) -> Array:
        """Central finite differences of :meth:`exact_log_likelihood`: ``(P,)``."""
        th = self.theta
        P = th.shape[0]
        out = np.empty(P)
        for k in range(P):
            h = eps * max(1.0, abs(th[k]))
            e = np.zeros(P)
            e[k] = h
            out[k] = (self.exact_log_likelihood(y, th + e) - self.exact_log_likelihood(y, th - e)) / (2 * h)
        return out

    def exact_information(self, y: ArrayLike, eps: float = 1e-4) -> Array:
        """Observed information ``-grad^2 log p(y_{1:T})`` by central differences: ``(P, P)``."""
        th = self.theta
        P = th.shape[0]
        out = np.empty((P, P))
        for a in range(P):
            for b in range(P):
                ha = eps * max(1.0, abs(th[a]))
                hb = eps * max(1.0, abs(th[b]))
                ea = np.zeros(P)
                eb = np.zeros(P)
                ea[a] = ha
                eb[b] = hb
                f = self.exact_log_likelihood
                out[a, b] = -(
                    f(y, th + ea + eb) - f(y, th + ea - eb) - f(y, th - ea + eb) + f(y, th - ea - eb)
                ) / (4 * ha * hb)
        return 0.5 * (out + out.T)
