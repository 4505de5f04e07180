"""The marginal particle filter (MPF) and its auxiliary variant.

Klaas, de Freitas & Doucet, "Toward practical N^2 Monte Carlo: the marginal particle filter",
UAI 2005, sec. 3 (MPF) and sec. 4 (auxiliary MPF).

A standard particle filter samples *paths*: it importance-samples ``x_t`` given one ancestor
``x_{t-1}^{a_i}`` and weights by ``g(y_t|x_t) f(x_t|x_{t-1}^{a_i}) / q(x_t|y_t, x_{t-1}^{a_i})``,
a ratio that involves only that one ancestor.  The MPF importance-samples the *marginal*
filtering density directly.  With the previous approximation ``sum_j W_j delta(x_{t-1}^j)``, the
target is ``p(x_t|y_{1:t}) ~ g(y_t|x_t) sum_j W_j f(x_t|x_{t-1}^j)``; the MPF draws from the
mixture proposal

    q(x_t | y_t) = sum_j lambda_j q(x_t | y_t, x_{t-1}^j),         lambda_j = W_j  (MPF)

and weights by the ratio of the two mixtures (sec. 3, eq. 4):

    w_t^i = g(y_t|x_t^i) sum_j W_j f(x_t^i|x_{t-1}^j) / sum_j lambda_j q(x_t^i|y_t, x_{t-1}^j).

The *auxiliary* MPF (sec. 4) uses first-stage weights ``lambda_j ~ W_j p_hat(y_t|x_{t-1}^j)``
(``p_hat`` an approximation of the predictive likelihood) in the proposal mixture only; the
numerator is unchanged.  Both sums run over all ``N`` previous particles for every new one, so a
step costs ``O(N^2)`` kernel evaluations: exact in numba, or fast (``O(N)``, bounded relative
error) for Gaussian kernels (:mod:`pfslam.filters.kernels_n2`).  The weights never depend on
which component a particle came from, and their variance is at most that of the path-space
weights with the same proposal (sec. 3.1) -- the reason to pay ``N^2``.

``(1/N) sum_i w_t^i`` estimates ``p(y_t | y_{1:t-1})``; the running sum of its logarithm is the
state's ``log_likelihood``.  The component indices are drawn with a resampler (default
systematic), whose counts have the same expectation ``N lambda_j`` as multinomial draws.

Model interface (duck-typed; all methods vectorized over the leading particle axis)
------------------------------------------------------------------------------------
``transition(particles (M, d), control) -> kernel``
    The transition ``f(. | x_{t-1}^j)`` of every previous particle, as a kernel object of
    :mod:`~pfslam.filters.kernels_n2` (:class:`GaussianKernel` for ``x_t = a(x_{t-1}) + N(0, Q)``,
    :class:`CallableKernel` for a motion model's ``log_prob``/``sample``, :class:`NjitKernel`).
``log_likelihood(particles (N, d), observation) -> (N,)``
    ``log g(y_t | x_t)``.
``proposal(particles (M, d), control, observation) -> kernel or None`` (optional)
    ``q(. | y_t, x_{t-1}^j)``; default (or ``None``) the transition (then the two sums cancel and
    the MPF weights are the likelihoods).
``log_aux(particles (M, d), control, observation) -> (M,)`` (optional, auxiliary variant)
    ``log p_hat(y_t | x_{t-1}^j)``.
``initial(N, rng) -> particles (N, d)`` (optional)
    Draws from ``p(x_0)``.

:func:`marginal_reweight` is the same weight computation as a plain function of arrays and
callables, for filters that keep their own state (Monte Carlo localization).

:class:`LinearGaussianModel` is a reference model with the optimal proposal and the exact
predictive likelihood (the fully adapted auxiliary MPF), and a Kalman filter for known answers.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .kalman import KalmanFilter
from .kernels_n2 import GaussianKernel, callable_log_kernel_sum
from .particle import FilterHistory, ParticleState, summarize
from .pilot import PilotProposal
from .resampling import Resampler, get_resampler
from .weights import log_normalize

Array = NDArray[np.float64]

__all__ = [
    "LinearGaussianModel",
    "MarginalParticleFilter",
    "MarginalStep",
    "marginal_log_weights",
    "marginal_reweight",
]

_METHODS = ("exact", "fast", "auto")


def _kernel_method(kernel: Any, method: str) -> str:
    """``"auto"``: fast where the kernel has a fast sum (Gaussian kernels), exact elsewhere."""
    if method != "auto":
        return method
    return "fast" if getattr(kernel, "has_fast_sum", False) else "exact"


# --------------------------------------------------------------------------------------------
# weights as a function
# --------------------------------------------------------------------------------------------


def _finite_logw(a: Any, n: int, name: str) -> Array:
    x = np.asarray(a, dtype=np.float64)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {x.shape}")
    if np.isnan(x).any() or np.isposinf(x).any():
        raise ValueError(f"{name} contains NaN or +inf")
    return x


def _sum_minus(a: Array, b: Array) -> Array:
    """``a - b`` with ``-inf - anything = -inf`` (a zero numerator is a zero weight)."""
    with np.errstate(invalid="ignore"):
        d = a - b
    return np.where(np.isneginf(a), -np.inf, d)


def marginal_log_weights(log_lik: ArrayLike, log_pred: ArrayLike, log_prop: ArrayLike) -> tuple[Array, float]:
    """MPF log-weights ``log g + log sum W f - log sum lambda q``, normalized.

    Parameters
    ----------
    log_lik, log_pred, log_prop : array_like, shape (N,)
        ``log g(y|x_i)``, ``log sum_j W_j f(x_i|x_j)`` and ``log sum_j lambda_j q(x_i|x_j)``.

    Returns
    -------
    logw : ndarray, shape (N,)
        Normalized log-weights.
    log_incr : float
        ``log((1/N) sum_i w_i)``, the estimate of ``log p(y_t | y_{1:t-1})``.
    """
    lg = np.asarray(log_lik, dtype=np.float64)
    n = lg.shape[0] if lg.ndim == 1 else -1
    if n < 1:
        raise ValueError(f"marginal_log_weights: log_lik must have shape (N,), got {lg.shape}")
    lg = _finite_logw(lg, n, "marginal_log_weights: log_lik")
    lp = _finite_logw(log_pred, n, "marginal_log_weights: log_pred")
    lq = np.asarray(log_prop, dtype=np.float64)
    if lq.shape != (n,) or np.isnan(lq).any() or np.isinf(lq).any():
        raise ValueError(
            f"marginal_log_weights: log_prop must be finite with shape ({n},) (the particles were drawn "
            "from the proposal, so its density there is positive)"
        )
    lw = _sum_minus(lg, -lp)
    lw = _sum_minus(lw, lq)
    logw, log_s = log_normalize(lw)
    return logw, log_s - float(np.log(n))


def marginal_reweight(
    prev_particles: ArrayLike,
    prev_W: ArrayLike,
    new_particles: ArrayLike,
    motion_logpdf: Callable[[Array, Array], ArrayLike],
    obs_loglik: ArrayLike | Callable[[Array], ArrayLike],
    *,
    proposal_logpdf: Callable[[Array, Array], ArrayLike] | None = None,
    proposal_W: ArrayLike | None = None,
    block: int | None = None,
) -> tuple[Array, float]:
    """Marginal weights of new particles drawn from a mixture proposal (for MCL and others).

    The new particles must have been drawn as ``x_i ~ q(. | x_{j_i})`` with component indices
    ``j_i`` drawn (by any resampler) from ``proposal_W`` (default ``prev_W``).  The weights are

    ``w_i = g(y|x_i) sum_j W_j f(x_i|x_j) / sum_j lambda_j q(x_i|x_j)``.

    Parameters
    ----------
    prev_particles : array_like, shape (M, ...)
        Particles at ``t-1`` (poses ``(M, 3)``).
    prev_W : array_like, shape (M,)
        Their normalized weights.
    new_particles : array_like, shape (N, ...)
    motion_logpdf : callable
        ``motion_logpdf(new (n, 1, ...), old (1, M, ...)) -> (n, M)``, the log transition density
        broadcasting over pairs, e.g. ``lambda new, old: motion.log_prob(new, old, u)``.
    obs_loglik : array_like (N,) or callable
        ``log g(y_t | x_i)`` of the new particles, or ``obs_loglik(new_particles) -> (N,)``.
    proposal_logpdf : callable, optional
        As ``motion_logpdf`` for the proposal ``q``.  Default: the particles were drawn from the
        motion model itself; then the two mixtures cancel and the weights are the likelihoods.
    proposal_W : array_like, shape (M,), optional
        Normalized mixture weights ``lambda`` of the proposal (auxiliary variant); default
        ``prev_W``.
    block : int, optional
        Rows per call of the log densities (memory ``block * M`` doubles).

    Returns
    -------
    logw : ndarray, shape (N,)
        Normalized log-weights of the new particles.
    log_incr : float
        Estimate of ``log p(y_t | y_{1:t-1})``.
    """
    prev = np.asarray(prev_particles, dtype=np.float64)
    new = np.asarray(new_particles, dtype=np.float64)
    if prev.ndim < 1 or new.ndim < 1 or prev.shape[0] == 0 or new.shape[0] == 0:
        raise ValueError(
            f"marginal_reweight: need particle arrays (M, ...), (N, ...); got {prev.shape}, {new.shape}"
        )
    if prev.shape[1:] != new.shape[1:]:
        raise ValueError(f"marginal_reweight: particle shapes differ: {prev.shape} vs {new.shape}")
    m, n = prev.shape[0], new.shape[0]
    W = np.asarray(prev_W, dtype=np.float64)
    if W.shape != (m,) or not np.isfinite(W).all() or (W < 0).any() or abs(W.sum() - 1.0) > 1e-6:
        raise ValueError(f"marginal_reweight: prev_W must be normalized weights of shape ({m},)")
    lg = obs_loglik(new) if callable(obs_loglik) else obs_loglik
    lg = _finite_logw(lg, n, "marginal_reweight: obs_loglik")
    with np.errstate(divide="ignore"):
        lW = np.log(W)
    if proposal_logpdf is None and proposal_W is None:
        logw, log_s = log_normalize(lg)
        return logw, log_s - float(np.log(n))
    lam = lW
    if proposal_W is not None:
        lamW = np.asarray(proposal_W, dtype=np.float64)
        if (
            lamW.shape != (m,)
            or not np.isfinite(lamW).all()
            or (lamW < 0).any()
            or abs(lamW.sum() - 1) > 1e-6
        ):
            raise ValueError(f"marginal_reweight: proposal_W must be normalized weights of shape ({m},)")
        with np.errstate(divide="ignore"):
            lam = np.log(lamW)
    qpdf = motion_logpdf if proposal_logpdf is None else proposal_logpdf
    lp = callable_log_kernel_sum(motion_logpdf, new, prev, lW, block=block)
    lq = callable_log_kernel_sum(qpdf, new, prev, lam, block=block)
    return marginal_log_weights(lg, lp, lq)


# --------------------------------------------------------------------------------------------
# the filter
# --------------------------------------------------------------------------------------------


class MarginalStep:
    """Intermediate quantities of one MPF step (what the score recursion needs as well).

    Attributes
    ----------
    prev : ndarray (M, d)
        Particles at ``t-1``.
    prev_logw : ndarray (M,)
        Their normalized log-weights.
    particles : ndarray (N, d)
        New particles.
    idx : ndarray of int64 (N,)
        Mixture components the new particles were drawn from.
    transition, proposal : kernel objects
    log_lam : ndarray (M,)
        Normalized log mixture weights of the proposal.
    log_lik : ndarray (N,)
        ``log g(y_t | x_t^i)`` (zeros when there is no observation).
    log_pred, log_prop : ndarray (N,) or None
        ``log sum_j W_j f`` and ``log sum_j lambda_j q`` (``None`` when they cancel).
    logw : ndarray (N,)
        Normalized log-weights.
    log_incr : float
        Estimate of ``log p(y_t | y_{1:t-1})`` (0 without observation).
    """

    __slots__ = (
        "idx",
        "log_incr",
        "log_lam",
        "log_lik",
        "log_pred",
        "log_prop",
        "logw",
        "particles",
        "prev",
        "prev_logw",
        "proposal",
        "transition",
    )

    def __init__(self, **kw: Any) -> None:
        for k in self.__slots__:
            setattr(self, k, kw.get(k))


def _as_state_particles(p: Any, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"{name}: particles must have shape (N, d), got {np.shape(p)}")
    return a


class MarginalParticleFilter:
    """Marginal particle filter (Klaas et al. 2005), plain or auxiliary, exact or fast.

    Parameters
    ----------
    model : object
        See the module notes (``transition``, ``log_likelihood``, optional ``proposal``,
        ``log_aux``, ``initial``).
    auxiliary : bool, default False
        Use the first-stage weights ``W_j exp(log_aux_j)`` in the proposal mixture (sec. 4).
    method : {"exact", "fast", "auto"}
        How the mixture sums are computed; ``"fast"`` needs Gaussian kernels (``d <= 4``),
        ``"auto"`` uses the fast sum for kernels that have one and the exact sum for the others.
    rtol : float
        Relative error bound of each fast sum on every particle (normalized weights then err by
        at most about ``4 rtol``).
    marginal : bool, default True
        ``False`` gives the ordinary path-space filter with the same proposal and component
        draws (weight ``g f / q`` of the particle's own component, times ``W_j / lambda_j``): the
        baseline of Klaas et al., ``O(N)``.
    resampler : str or callable, default "systematic"
        Draws the mixture components (``(W, N, rng) -> indices``).
    n_particles : int, optional
        Number of new particles per step (default: as many as before).
    pilot : PilotProposal, optional
        Draw from a defensive mixture of the transition and a Gaussian fitted to a pilot
        bootstrap step (:mod:`pfslam.filters.pilot`) at the steps where the model gives no
        proposal of its own; not with ``auxiliary``.

    Notes
    -----
    The state is a :class:`~pfslam.filters.particle.ParticleState` with ``(N, d)`` particles;
    ``ancestors`` holds the component indices of the last step.
    """

    def __init__(
        self,
        model: Any,
        *,
        auxiliary: bool = False,
        method: str = "exact",
        rtol: float = 1e-4,
        marginal: bool = True,
        resampler: str | Resampler = "systematic",
        n_particles: int | None = None,
        pilot: PilotProposal | None = None,
    ) -> None:
        for name in ("transition", "log_likelihood"):
            if not callable(getattr(model, name, None)):
                raise TypeError(f"MarginalParticleFilter: model needs a {name}() method")
        if auxiliary and not callable(getattr(model, "log_aux", None)):
            raise TypeError(
                "MarginalParticleFilter: auxiliary=True needs model.log_aux(particles, control, y)"
            )
        if method not in _METHODS:
            raise ValueError(f"MarginalParticleFilter: method must be one of {_METHODS}, got {method!r}")
        if not 0.0 < float(rtol) < 0.1:
            raise ValueError(f"MarginalParticleFilter: rtol must be in (0, 0.1), got {rtol!r}")
        if n_particles is not None and (isinstance(n_particles, bool) or int(n_particles) < 1):
            raise ValueError(f"MarginalParticleFilter: n_particles must be >= 1, got {n_particles!r}")
        self.model = model
        self.auxiliary = bool(auxiliary)
        self.method = method
        self.rtol = float(rtol)
        self.marginal = bool(marginal)
        self.resampler = get_resampler(resampler)
        self.n_particles = None if n_particles is None else int(n_particles)
        if pilot is not None:
            if not isinstance(pilot, PilotProposal):
                raise TypeError(
                    f"MarginalParticleFilter: pilot must be a PilotProposal, got {type(pilot).__name__}"
                )
            if self.auxiliary:
                raise ValueError("MarginalParticleFilter: pilot cannot be combined with auxiliary=True")
        self.pilot = pilot

    # -- construction ---------------------------------------------------------------------

    def initial_state(self, N: int, rng: np.random.Generator) -> ParticleState:
        """``N`` particles from ``model.initial(N, rng)``, uniform weights, ``t = 0``."""
        if not callable(getattr(self.model, "initial", None)):
            raise ValueError("initial_state: the model has no initial(N, rng); use ParticleState.initial")
        if isinstance(N, bool) or not isinstance(N, int | np.integer) or N < 1:
            raise ValueError(f"initial_state: N must be a positive integer, got {N!r}")
        x = _as_state_particles(self.model.initial(int(N), rng), "initial")
        if x.shape[0] != N:
            raise ValueError(f"initial returned {x.shape[0]} particles, expected {N}")
        return ParticleState.initial(x)

    # -- one step -------------------------------------------------------------------------

    def draw(
        self,
        state: ParticleState,
        control: Any,
        observation: Any,
        rng: np.random.Generator,
        *,
        model: Any = None,
    ) -> MarginalStep:
        """First half of a step: draw the components and the new particles (no weights yet).

        ``model`` overrides the filter's model for this step (online parameter estimation
        changes it at every step).  Returns a :class:`MarginalStep` with ``log_lik``,
        ``log_pred``, ``log_prop``, ``logw`` and ``log_incr`` still ``None``.
        """
        if not isinstance(state, ParticleState):
            raise TypeError(f"step: state must be a ParticleState, got {type(state).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"step: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        model = self.model if model is None else model
        prev = _as_state_particles(state.particles, "state")
        m = prev.shape[0]
        n = m if self.n_particles is None else self.n_particles
        prev_lw = np.asarray(state.logw)
        f = model.transition(prev, control)
        has_obs = observation is not None
        q = f
        if has_obs and callable(getattr(model, "proposal", None)):
            qq = model.proposal(prev, control, observation)
            q = f if qq is None else qq
        log_lam = prev_lw
        if has_obs and self.auxiliary:
            aux = _finite_logw(model.log_aux(prev, control, observation), m, "log_aux")
            log_lam, _ = log_normalize(_sum_minus(prev_lw, -aux))
        if has_obs and self.pilot is not None and q is f:  # only where the model has no proposal
            fitted = self.pilot.fit(
                f, prev_lw, lambda p: model.log_likelihood(p, observation), self.resampler, n, rng
            )
            q = f if fitted is None else fitted
        idx = np.asarray(self.resampler(np.exp(log_lam), n, rng), dtype=np.int64)
        if idx.shape != (n,):
            raise ValueError(f"resampler returned shape {idx.shape}, expected ({n},)")
        x = np.asarray(q.sample(idx, rng), dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        if x.shape != (n, prev.shape[1]):
            raise ValueError(f"proposal sample returned shape {x.shape}, expected {(n, prev.shape[1])}")
        return MarginalStep(
            prev=prev, prev_logw=prev_lw, particles=x, idx=idx, transition=f, proposal=q, log_lam=log_lam,
        )  # fmt: skip

    def weigh(
        self,
        s: MarginalStep,
        observation: Any,
        *,
        model: Any = None,
        log_pred: ArrayLike | None = None,
    ) -> MarginalStep:
        """Second half of a step: the weights of the particles drawn by :meth:`draw` (in place).

        ``log_pred`` may be given when the caller has computed ``log sum_j W_j f(x_i | x_j)``
        already (the score recursion does).
        """
        model = self.model if model is None else model
        n = s.particles.shape[0]
        if observation is None:
            s.log_lik = np.zeros(n)
            s.logw = np.full(n, -np.log(n))
            s.log_incr = 0.0
            return s
        x, f, q, idx = s.particles, s.transition, s.proposal, s.idx
        lg = _finite_logw(model.log_likelihood(x, observation), n, "log_likelihood")
        same = q is f and s.log_lam is s.prev_logw
        lp = lq = None
        if self.marginal:
            if same:
                logw, log_incr = marginal_log_weights(lg, np.zeros(n), np.zeros(n))
            else:
                if log_pred is None:
                    lp = f.log_sum(x, s.prev_logw, method=_kernel_method(f, self.method), rtol=self.rtol)
                else:
                    lp = _finite_logw(log_pred, n, "log_pred")
                if callable(getattr(q, "log_mixture", None)):  # pilot mixtures: lambda = W, reuse log_pred
                    lq = q.log_mixture(x, lp)
                else:
                    lq = q.log_sum(x, s.log_lam, method=_kernel_method(q, self.method), rtol=self.rtol)
                logw, log_incr = marginal_log_weights(lg, lp, lq)
        else:
            corr = np.zeros(n) if same else f.log_pdf(x, idx) - q.log_pdf(x, idx)
            if s.log_lam is not s.prev_logw:
                corr = corr + _sum_minus(s.prev_logw[idx], s.log_lam[idx])
            logw, log_incr = marginal_log_weights(_sum_minus(lg, -corr), np.zeros(n), np.zeros(n))
        s.log_lik, s.log_pred, s.log_prop, s.logw, s.log_incr = lg, lp, lq, logw, log_incr
        return s

    def propagate(
        self, state: ParticleState, control: Any, observation: Any, rng: np.random.Generator
    ) -> MarginalStep:
        """One step with all intermediate quantities (see :class:`MarginalStep`)."""
        return self.weigh(self.draw(state, control, observation, rng), observation)

    def step(
        self, state: ParticleState, control: Any, observation: Any, rng: np.random.Generator
    ) -> ParticleState:
        """One MPF step ``t-1 -> t``; the input state is not modified.

        Parameters
        ----------
        state : ParticleState
            Particles ``(M, d)`` and log-weights at ``t-1``.
        control : any
            Passed to ``model.transition`` / ``proposal`` / ``log_aux`` (a time index, a control).
        observation : any or None
            ``y_t``; ``None`` predicts only (particles from the transition mixture, uniform weights).
        rng : numpy.random.Generator

        Returns
        -------
        ParticleState
            At ``t``; ``ancestors`` are the mixture components drawn.
        """
        s = self.propagate(state, control, observation, rng)
        return ParticleState(
            particles=s.particles,
            logw=s.logw,
            log_likelihood=state.log_likelihood + s.log_incr,
            t=state.t + 1,
            n_resampled=state.n_resampled + 1,
            ancestors=s.idx,
        )

    # -- many steps -----------------------------------------------------------------------

    def run(
        self,
        state: ParticleState,
        controls: Iterable[Any] | None,
        observations: Iterable[Any] | None,
        rng: np.random.Generator,
    ) -> Iterator[ParticleState]:
        """Iterate :meth:`step`; yields the state after each step (``controls`` and
        ``observations`` in lockstep, either may be ``None``)."""
        if controls is None and observations is None:
            raise ValueError("run: give controls, observations or both")
        if controls is None:
            pairs: Iterable[tuple[Any, Any]] = zip(itertools.repeat(None), observations)  # type: ignore[arg-type]
        elif observations is None:
            pairs = zip(controls, itertools.repeat(None))
        else:
            pairs = zip(controls, observations, strict=True)
        for u, y in pairs:
            state = self.step(state, u, y, rng)
            yield state

    def filter(
        self,
        state: ParticleState,
        controls: Iterable[Any] | None,
        observations: Iterable[Any] | None,
        rng: np.random.Generator,
        *,
        with_cov: bool = False,
    ) -> FilterHistory:
        """Run over a sequence and collect means, ESS and log-likelihood (no angle dimensions)."""
        return summarize(self.run(state, controls, observations, rng), angle_dims=(), with_cov=with_cov)


# --------------------------------------------------------------------------------------------
# reference model
# --------------------------------------------------------------------------------------------


def _mat(a: ArrayLike, name: str, shape: tuple[int, int] | None = None) -> Array:
    m = np.atleast_2d(np.asarray(a, dtype=np.float64))
    if m.ndim != 2 or (shape is not None and m.shape != shape):
        raise ValueError(f"LinearGaussianModel: {name} must have shape {shape}, got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"LinearGaussianModel: {name} must be finite")
    return m


class LinearGaussianModel:
    """``x_t = F x_{t-1} + N(0, Q)``, ``y_t = H x_t + N(0, R)``, ``x_0 ~ N(m0, P0)``.

    Parameters
    ----------
    F : array_like, shape (d, d)
    H : array_like, shape (k, d)
    Q : array_like, shape (d, d)
    R : array_like, shape (k, k)
    m0 : array_like, shape (d,)
    P0 : array_like, shape (d, d)
    proposal : {"optimal", "prior"}, default "optimal"
        ``"optimal"``: ``q(x_t|y_t, x_{t-1}) = p(x_t|y_t, x_{t-1})`` (Gaussian with covariance
        ``(Q^-1 + H^T R^-1 H)^-1``); ``"prior"``: the transition.

    Notes
    -----
    :meth:`log_aux` is the exact predictive likelihood ``log N(y; H F x, H Q H^T + R)``, so the
    auxiliary MPF with the optimal proposal is fully adapted (uniform weights).
    """

    def __init__(
        self,
        F: ArrayLike,
        H: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        m0: ArrayLike,
        P0: ArrayLike,
        *,
        proposal: str = "optimal",
    ) -> None:
        self.F = _mat(F, "F")
        d = self.F.shape[0]
        if self.F.shape != (d, d):
            raise ValueError(f"LinearGaussianModel: F must be square, got {self.F.shape}")
        self.H = _mat(H, "H")
        if self.H.shape[1] != d:
            raise ValueError(f"LinearGaussianModel: H must have {d} columns, got {self.H.shape}")
        k = self.H.shape[0]
        self.Q = _mat(Q, "Q", (d, d))
        self.R = _mat(R, "R", (k, k))
        self.m0 = np.atleast_1d(np.asarray(m0, dtype=np.float64))
        if self.m0.shape != (d,):
            raise ValueError(f"LinearGaussianModel: m0 must have shape ({d},), got {self.m0.shape}")
        self.P0 = _mat(P0, "P0", (d, d))
        if proposal not in ("optimal", "prior"):
            raise ValueError(f"LinearGaussianModel: proposal must be 'optimal' or 'prior', got {proposal!r}")
        self.proposal_kind = proposal
        Qi = np.linalg.inv(self.Q)
        Ri = np.linalg.inv(self.R)
        self._S = np.linalg.inv(Qi + self.H.T @ Ri @ self.H)  # optimal proposal covariance
        self._S = 0.5 * (self._S + self._S.T)
        self._A = self._S @ Qi @ self.F  # mean = A x_{t-1} + Bm y
        self._Bm = self._S @ self.H.T @ Ri
        self._Sy = self.H @ self.Q @ self.H.T + self.R  # predictive covariance of y given x_{t-1}
        self._Lr = np.linalg.cholesky(self.R)
        self._Ly = np.linalg.cholesky(self._Sy)
        self.dim = d
        self.obs_dim = k

    # -- model interface --------------------------------------------------------------------

    def initial(self, N: int, rng: np.random.Generator) -> Array:
        """``N`` draws from ``N(m0, P0)``: ``(N, d)``."""
        return self.m0 + rng.standard_normal((N, self.dim)) @ np.linalg.cholesky(self.P0).T

    def transition(self, particles: ArrayLike, control: Any = None) -> GaussianKernel:
        """``GaussianKernel(F x_j, Q)``."""
        x = _as_state_particles(particles, "transition")
        return GaussianKernel(x @ self.F.T, self.Q)

    def _y(self, y: ArrayLike) -> Array:
        yy = np.atleast_1d(np.asarray(y, dtype=np.float64))
        if yy.shape != (self.obs_dim,):
            raise ValueError(
                f"LinearGaussianModel: observation must have shape ({self.obs_dim},), got {yy.shape}"
            )
        return yy

    @staticmethod
    def _log_gauss(r: Array, L: Array) -> Array:
        z = scipy.linalg.solve_triangular(L, r.T, lower=True)
        k = L.shape[0]
        return -0.5 * (z * z).sum(axis=0) - 0.5 * k * np.log(2 * np.pi) - np.log(np.diag(L)).sum()

    def log_likelihood(self, particles: ArrayLike, y: ArrayLike) -> Array:
        """``log N(y; H x_i, R)``: ``(N,)``."""
        x = _as_state_particles(particles, "log_likelihood")
        return self._log_gauss(self._y(y)[None, :] - x @ self.H.T, self._Lr)

    def proposal(self, particles: ArrayLike, control: Any, y: ArrayLike) -> GaussianKernel | None:
        """The optimal proposal ``p(x_t | y_t, x_{t-1}^j)`` (``None``, the transition, if ``"prior"``)."""
        x = _as_state_particles(particles, "proposal")
        if self.proposal_kind == "prior":
            return None
        return GaussianKernel(x @ self._A.T + self._Bm @ self._y(y), self._S)

    def log_aux(self, particles: ArrayLike, control: Any, y: ArrayLike) -> Array:
        """Exact predictive likelihood ``log N(y; H F x_j, H Q H^T + R)``: ``(M,)``."""
        x = _as_state_particles(particles, "log_aux")
        return self._log_gauss(self._y(y)[None, :] - x @ (self.H @ self.F).T, self._Ly)

    # -- known answers ------------------------------------------------------------------------

    def kalman(self) -> KalmanFilter:
        """The Kalman filter of this model (start it from ``(m0, P0)``)."""
        return KalmanFilter(F=self.F, H=self.H, Q=self.Q, R=self.R)

    def simulate(self, T: int, rng: np.random.Generator) -> tuple[Array, Array]:
        """States ``(T + 1, d)`` (from ``x_0``) and observations ``(T, k)``."""
        x = np.empty((T + 1, self.dim))
        x[0] = self.initial(1, rng)[0]
        Lq = np.linalg.cholesky(self.Q)
        y = np.empty((T, self.obs_dim))
        for t in range(1, T + 1):
            x[t] = self.F @ x[t - 1] + Lq @ rng.standard_normal(self.dim)
            y[t - 1] = self.H @ x[t] + self._Lr @ rng.standard_normal(self.obs_dim)
        return x, y
