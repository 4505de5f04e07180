"""Generic particle filters: sequential importance resampling, bootstrap and auxiliary.

The filter is generic over its models (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 4.3,
Table 4.3; Doucet, de Freitas & Gordon 2001; Chopin & Papaspiliopoulos 2020, *An Introduction
to Sequential Monte Carlo*, ch. 10): it is given

* ``propose(particles, control, rng) -> particles`` -- draws new particles (a motion model's
  ``sample``; with the transition law this is the *bootstrap* filter of Gordon et al. 1993),
* ``log_weight(particles, observation) -> (N,)`` -- log-likelihood of the observation for each
  particle (a sensor model's ``log_likelihood``),

and keeps its belief in a :class:`ParticleState`, plain data that is never mutated.

One :meth:`ParticleFilter.step` from ``t-1`` to ``t`` (Chopin & Papaspiliopoulos, ch. 10, with
adaptive resampling):

1. if ``ESS(W_{t-1}) < ess_threshold * N`` resample: ancestors ``A ~ resampler(W_{t-1})``,
   weights become uniform; otherwise ``A`` is the identity and the weights are kept;
2. ``X_t = propose(X_{t-1}^{A}, u_t)``;
3. ``log w_t = log W_{t-1}^{A} + log_weight(X_t, y_t)``, normalized;
4. ``log p(y_t | y_{1:t-1})`` is estimated by ``log sum_n W_{t-1}^{A_n} g(y_t | X_t^n)``
   (the log of the mean of the incremental weights under the previous normalized weights),
   which is unbiased for ``p(y_t | y_{1:t-1})`` in either branch; the running sum is
   ``state.log_likelihood``.

Resampling *before* propagation (rather than after weighting, as in Thrun's Table 4.3) decides
on the weights of the previous step; the weighted particles returned by ``step`` estimate the
filtering distribution at ``t`` without the extra noise of a resampling after weighting.

:class:`AuxiliaryParticleFilter` (Pitt & Shephard 1999) adds a first-stage log-weight
``log_aux(particles, control, observation) -> (N,)``, an approximation of the predictive
likelihood ``log p(y_t | x_{t-1})``: resampling uses ``W_{t-1} * aux`` and the second-stage
weight is ``g(y_t | X_t) / aux(X_{t-1}^{A})``.

The state, :func:`resample_state` and :func:`reweight_state` are public so that other filters
(for example a marginal particle filter, whose weights sum over all previous particles) can
reuse them.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .resampling import Resampler, get_resampler
from .weights import Weights, log_normalize

Array = NDArray[np.float64]

__all__ = [
    "AuxiliaryParticleFilter",
    "FilterHistory",
    "ParticleFilter",
    "ParticleState",
    "bootstrap_filter",
    "resample_state",
    "reweight_state",
    "summarize",
    "take_particles",
    "weighted_cov",
    "weighted_mean",
]

#: Tolerance on ``|logsumexp(logw)|`` for a state's log-weights to count as normalized.
_NORM_TOL = 1e-8


# --------------------------------------------------------------------------------------------
# particle containers
# --------------------------------------------------------------------------------------------


def _leaves(particles: Any) -> list[np.ndarray]:
    if isinstance(particles, np.ndarray):
        return [particles]
    if isinstance(particles, tuple | list):
        return [a for p in particles for a in _leaves(p)]
    if isinstance(particles, dict):
        return [a for p in particles.values() for a in _leaves(p)]
    raise TypeError(
        "particles must be an ndarray with a leading particle axis, or a tuple/list/dict of such "
        f"arrays; got {type(particles).__name__}"
    )


def _n_particles(particles: Any, name: str) -> int:
    leaves = _leaves(particles)
    if not leaves:
        raise ValueError(f"{name}: particles hold no array")
    ns = {a.shape[0] if a.ndim >= 1 else None for a in leaves}
    if None in ns or len(ns) != 1:
        shapes = [a.shape for a in leaves]
        raise ValueError(f"{name}: every particle array needs the same leading axis N, got shapes {shapes}")
    n = ns.pop()
    if n == 0:
        raise ValueError(f"{name}: no particles (N = 0)")
    return int(n)


def _map_particles(particles: Any, fn: Callable[[np.ndarray], np.ndarray]) -> Any:
    if isinstance(particles, np.ndarray):
        return fn(particles)
    if isinstance(particles, tuple) and hasattr(particles, "_fields"):  # namedtuple
        return type(particles)(*(_map_particles(p, fn) for p in particles))
    if isinstance(particles, tuple | list):
        return type(particles)(_map_particles(p, fn) for p in particles)
    if isinstance(particles, dict):
        return {k: _map_particles(v, fn) for k, v in particles.items()}
    raise TypeError(f"unsupported particle container {type(particles).__name__}")


def take_particles(particles: Any, indices: ArrayLike) -> Any:
    """Select particles along the leading axis: ``particles[indices]`` for every array.

    Parameters
    ----------
    particles : ndarray (N, ...) or tuple/list/dict of such arrays
    indices : array_like of int, shape (M,)

    Returns
    -------
    Same container with arrays of leading size ``M`` (new arrays, never views).
    """
    idx = np.asarray(indices, dtype=np.int64)
    return _map_particles(particles, lambda a: a[idx])


def _readonly(particles: Any) -> Any:
    def ro(a: np.ndarray) -> np.ndarray:
        v = a.view()
        v.setflags(write=False)
        return v

    return _map_particles(particles, ro)


# --------------------------------------------------------------------------------------------
# state
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ParticleState:
    """The belief of a particle filter at one time: plain, immutable data.

    Parameters / Attributes
    -----------------------
    particles : ndarray, shape (N, ...), or tuple/list/dict of such arrays
        The particles (poses ``(N, 3)``, or any state with a leading particle axis).  Stored as
        read-only views.
    logw : ndarray, shape (N,)
        Normalized log-weights (``logsumexp(logw) == 0``).
    log_likelihood : float, default 0
        Running estimate of ``log p(y_{1:t})``.
    t : int, default 0
        Number of steps taken.
    n_resampled : int, default 0
        Number of steps at which the particles were resampled.
    ancestors : ndarray of int64, shape (N,), or None
        Indices (into the previous state's particles) of the parents of the current particles
        when the last step resampled; ``None`` when it did not (the parent of ``i`` is ``i``).
    """

    particles: Any
    logw: Array
    log_likelihood: float = 0.0
    t: int = 0
    n_resampled: int = 0
    ancestors: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        n = _n_particles(self.particles, "ParticleState")
        lw = np.asarray(self.logw, dtype=np.float64)
        if lw.shape != (n,):
            raise ValueError(f"ParticleState: logw must have shape ({n},), got {lw.shape}")
        if np.isnan(lw).any() or np.isposinf(lw).any():
            raise ValueError("ParticleState: logw contains NaN or +inf")
        m = lw.max()
        lse = -np.inf if m == -np.inf else m + np.log(np.exp(lw - m).sum())
        if not abs(lse) <= _NORM_TOL:
            raise ValueError(
                f"ParticleState: logw must be normalized (logsumexp 0), got logsumexp {lse!r}; "
                "use ParticleState.initial or log_normalize"
            )
        anc = self.ancestors
        if anc is not None:
            anc = np.asarray(anc, dtype=np.int64)
            if anc.shape != (n,):
                raise ValueError(f"ParticleState: ancestors must have shape ({n},), got {anc.shape}")
            anc = _readonly(anc)
        object.__setattr__(self, "particles", _readonly(self.particles))
        object.__setattr__(self, "logw", _readonly(lw))
        object.__setattr__(self, "ancestors", anc)
        object.__setattr__(self, "log_likelihood", float(self.log_likelihood))
        object.__setattr__(self, "t", int(self.t))
        object.__setattr__(self, "n_resampled", int(self.n_resampled))

    @classmethod
    def initial(cls, particles: Any, logw: ArrayLike | None = None) -> ParticleState:
        """State at ``t = 0`` from particles and optional unnormalized log-weights (default uniform)."""
        n = _n_particles(particles, "ParticleState.initial")
        lw = np.full(n, -np.log(n)) if logw is None else log_normalize(logw)[0]
        return cls(particles=particles, logw=lw)

    @property
    def N(self) -> int:
        """Number of particles."""
        return int(self.logw.shape[0])

    @property
    def W(self) -> Array:
        """Normalized weights ``(N,)``."""
        return np.exp(self.logw)

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum W^2``."""
        w = self.W
        return float(1.0 / np.dot(w, w))

    @property
    def weights(self) -> Weights:
        """The weights as an immutable :class:`~pfslam.filters.weights.Weights` record."""
        return Weights(self.logw)

    def replace(self, **changes: Any) -> ParticleState:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def resample_state(
    state: ParticleState, resampler: str | Resampler, rng: np.random.Generator, *, M: int | None = None
) -> ParticleState:
    """Resample a state: ``M`` (default ``N``) particles drawn by ``resampler``, uniform weights.

    ``t`` and ``log_likelihood`` are unchanged, ``n_resampled`` grows by one and
    ``ancestors`` holds the drawn indices.

    Parameters
    ----------
    state : ParticleState
    resampler : str or callable
        Name in :data:`~pfslam.filters.resampling.RESAMPLERS` or ``(W, M, rng) -> indices``.
    rng : numpy.random.Generator
    M : int, optional
        Number of particles after resampling.
    """
    res = get_resampler(resampler)
    m = state.N if M is None else int(M)
    idx = np.asarray(res(state.W, m, rng), dtype=np.int64)
    if idx.shape != (m,):
        raise ValueError(f"resample_state: resampler returned shape {idx.shape}, expected ({m},)")
    return ParticleState(
        particles=take_particles(state.particles, idx),
        logw=np.full(m, -np.log(m)),
        log_likelihood=state.log_likelihood,
        t=state.t,
        n_resampled=state.n_resampled + 1,
        ancestors=idx,
    )


def _check_logw_out(lw: Any, n: int, name: str) -> Array:
    a = np.asarray(lw, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name} must return log-weights of shape ({n},), got shape {a.shape}")
    if np.isnan(a).any() or np.isposinf(a).any():
        raise ValueError(f"{name} returned NaN or +inf log-weights")
    return a


def reweight_state(state: ParticleState, log_incr: ArrayLike) -> ParticleState:
    """Multiply the weights by incremental weights and update the log-likelihood estimate.

    ``logw' = normalize(logw + log_incr)`` and
    ``log_likelihood' = log_likelihood + log sum_i W_i exp(log_incr_i)``.

    Parameters
    ----------
    state : ParticleState
    log_incr : array_like, shape (N,)
        Incremental log-weights (``-inf`` allowed).

    Raises
    ------
    ValueError
        If every new weight is zero.
    """
    incr = _check_logw_out(log_incr, state.N, "reweight_state: log_incr")
    lw, log_s = log_normalize(_add_logw(state.logw, incr))
    return state.replace(logw=lw, log_likelihood=state.log_likelihood + log_s)


def _add_logw(a: Array, b: Array) -> Array:
    """``a + b`` with ``-inf + anything = -inf`` (avoids ``-inf - -inf = NaN``)."""
    with np.errstate(invalid="ignore"):
        s = a + b
    return np.where(np.isneginf(a) | np.isneginf(b), -np.inf, s)


# --------------------------------------------------------------------------------------------
# model adapters
# --------------------------------------------------------------------------------------------


def _as_propose(obj: Any) -> Callable[[Any, Any, np.random.Generator], Any]:
    if hasattr(obj, "sample") and callable(obj.sample):
        return obj.sample
    if callable(obj):
        return obj
    raise TypeError("propose must be a callable (particles, control, rng) -> particles or have .sample")


def _as_log_weight(obj: Any) -> Callable[[Any, Any], Array]:
    if hasattr(obj, "log_likelihood") and callable(obj.log_likelihood):
        return obj.log_likelihood
    if callable(obj):
        return obj
    raise TypeError("log_weight must be a callable (particles, observation) -> (N,) or have .log_likelihood")


# --------------------------------------------------------------------------------------------
# filters
# --------------------------------------------------------------------------------------------


class ParticleFilter:
    """Sequential importance resampling particle filter, generic over its models.

    Parameters
    ----------
    propose : callable or model
        ``propose(particles, control, rng) -> particles`` with the same leading axis ``N``;
        an object with a ``sample(particles, control, rng)`` method is accepted (motion model).
    log_weight : callable or model
        ``log_weight(particles, observation) -> (N,)`` log-likelihoods (``-inf`` allowed); an
        object with a ``log_likelihood(particles, observation)`` method is accepted.  Bind any
        extra arguments (a map, a sensor pose) with ``functools.partial`` or a lambda.
    resampler : str or callable, default "systematic"
        Name in :data:`~pfslam.filters.resampling.RESAMPLERS` or ``(W, M, rng) -> indices``.
    ess_threshold : float, default 0.5
        Resample when ``ESS < ess_threshold * N``; ``>= 1`` resamples at every step, ``0`` never.
    init : callable, optional
        ``init(N, rng) -> particles``, used by :meth:`initial_state`.

    Notes
    -----
    With ``propose`` sampling the transition law ``p(x_t | x_{t-1}, u_t)`` this is the
    bootstrap filter.  The filter object holds no belief; :meth:`step` maps a state to a new one.
    """

    def __init__(
        self,
        *,
        propose: Any,
        log_weight: Any,
        resampler: str | Resampler = "systematic",
        ess_threshold: float = 0.5,
        init: Callable[[int, np.random.Generator], Any] | None = None,
    ) -> None:
        self.propose = _as_propose(propose)
        self.log_weight = _as_log_weight(log_weight)
        self.resampler = get_resampler(resampler)
        thr = float(ess_threshold)
        if not 0.0 <= thr <= 1.0:
            raise ValueError(f"ess_threshold must be in [0, 1], got {ess_threshold!r}")
        self.ess_threshold = thr
        if init is not None and not callable(init):
            raise TypeError("init must be a callable (N, rng) -> particles")
        self.init = init

    # -- construction ---------------------------------------------------------------------

    def initial_state(self, N: int, rng: np.random.Generator) -> ParticleState:
        """``N`` particles from ``init(N, rng)`` with uniform weights, ``t = 0``."""
        if self.init is None:
            raise ValueError("initial_state: this filter has no init; use ParticleState.initial(particles)")
        if isinstance(N, bool) or not isinstance(N, int | np.integer) or N < 1:
            raise ValueError(f"initial_state: N must be a positive integer, got {N!r}")
        particles = self.init(int(N), rng)
        n = _n_particles(particles, "init")
        if n != N:
            raise ValueError(f"init returned {n} particles, expected {N}")
        return ParticleState.initial(particles)

    # -- one step -------------------------------------------------------------------------

    def _should_resample(self, ess_value: float, n: int) -> bool:
        if self.ess_threshold >= 1.0:
            return True
        return ess_value < self.ess_threshold * n

    def _first_stage(self, state: ParticleState, control: Any, observation: Any) -> Array | None:
        """Log first-stage weights ``log aux(X_{t-1})``; ``None`` for the plain filter."""
        return None

    def step(
        self, state: ParticleState, control: Any, observation: Any, rng: np.random.Generator
    ) -> ParticleState:
        """One filter step ``t-1 -> t``; the input state is not modified.

        Parameters
        ----------
        state : ParticleState
            Belief at ``t-1``.
        control : any
            ``u_t``, passed to ``propose``.
        observation : any or None
            ``y_t``, passed to ``log_weight``; ``None`` skips the weighting (prediction only,
            log-likelihood unchanged).
        rng : numpy.random.Generator
            Source of all randomness (resampling and proposal).

        Returns
        -------
        ParticleState
            Belief at ``t``.
        """
        if not isinstance(state, ParticleState):
            raise TypeError(f"step: state must be a ParticleState, got {type(state).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"step: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        n = state.N
        log_aux = None if observation is None else self._first_stage(state, control, observation)
        if log_aux is None:
            lw1, log_c = np.asarray(state.logw), 0.0
        else:
            lw1, log_c = log_normalize(_add_logw(np.asarray(state.logw), log_aux))
        w1 = np.exp(lw1)
        if self._should_resample(float(1.0 / np.dot(w1, w1)), n):
            idx = np.asarray(self.resampler(w1, n, rng), dtype=np.int64)
            if idx.shape != (n,):
                raise ValueError(f"resampler returned shape {idx.shape}, expected ({n},)")
            parents = take_particles(state.particles, idx)
            lw_hat = np.full(n, -np.log(n))
            aux_a = None if log_aux is None else log_aux[idx]
            n_res, ancestors = state.n_resampled + 1, idx
        else:
            parents = state.particles
            lw_hat = lw1
            aux_a = log_aux
            n_res, ancestors = state.n_resampled, None
        new = self.propose(parents, control, rng)
        m = _n_particles(new, "propose")
        if m != n:
            raise ValueError(f"propose returned {m} particles, expected {n}")
        if observation is None:
            lw, log_s = lw_hat, 0.0
        else:
            lg = _check_logw_out(self.log_weight(new, observation), n, "log_weight")
            if aux_a is not None:
                with np.errstate(invalid="ignore"):
                    lg = np.where(np.isneginf(lg), -np.inf, lg - aux_a)
            lw, log_s = log_normalize(_add_logw(lw_hat, lg))
        return ParticleState(
            particles=new,
            logw=lw,
            log_likelihood=state.log_likelihood + log_c + log_s,
            t=state.t + 1,
            n_resampled=n_res,
            ancestors=ancestors,
        )

    # -- many steps -----------------------------------------------------------------------

    def run(
        self,
        state: ParticleState,
        controls: Iterable[Any] | None,
        observations: Iterable[Any] | None,
        rng: np.random.Generator,
    ) -> Iterator[ParticleState]:
        """Iterate :meth:`step` over a sequence; yields the state after each step.

        ``next(it)`` performs one step.  ``controls`` and ``observations`` are iterated in
        lockstep and must have the same length (``ValueError`` otherwise); either may be
        ``None`` (then ``None`` is passed at every step and the other one sets the length).
        """
        if controls is None and observations is None:
            raise ValueError("run: give controls, observations or both")
        if controls is None:
            pairs: Iterable[tuple[Any, Any]] = zip(itertools.repeat(None), observations)  # type: ignore[arg-type]
        elif observations is None:
            pairs = zip(controls, itertools.repeat(None))
        else:
            pairs = zip(controls, observations, strict=True)
        return self._iterate(state, pairs, rng)

    def _iterate(
        self, state: ParticleState, pairs: Iterable[tuple[Any, Any]], rng: np.random.Generator
    ) -> Iterator[ParticleState]:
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
        angle_dims: Sequence[int] = (2,),
        with_cov: bool = False,
    ) -> FilterHistory:
        """Run over a whole sequence and collect means, ESS and log-likelihood (see :func:`summarize`)."""
        return summarize(
            self.run(state, controls, observations, rng), angle_dims=angle_dims, with_cov=with_cov
        )


class AuxiliaryParticleFilter(ParticleFilter):
    """Auxiliary particle filter (Pitt & Shephard 1999).

    Parameters
    ----------
    log_aux : callable
        ``log_aux(particles, control, observation) -> (N,)``: first-stage log-weights,
        an approximation of ``log p(y_t | x_{t-1}, u_t)`` at the particles of ``t-1`` (for
        example the likelihood at the predicted mean).  Must be finite or ``-inf``.
    **kwargs
        As :class:`ParticleFilter` (``propose``, ``log_weight``, ``resampler``,
        ``ess_threshold``, ``init``).

    Notes
    -----
    Resampling (when the ESS of the first-stage weights ``W_{t-1} * aux`` is low) uses those
    weights; the second-stage log-weight is ``log g(y_t | X_t) - log aux(X_{t-1}^{A})``.  The
    log-likelihood increment ``log sum W_{t-1} aux + log sum W_hat g / aux`` stays unbiased.
    With ``log_aux = 0`` this is :class:`ParticleFilter`.
    """

    def __init__(self, *, log_aux: Callable[[Any, Any, Any], ArrayLike], **kwargs: Any) -> None:
        if not callable(log_aux):
            raise TypeError("log_aux must be a callable (particles, control, observation) -> (N,)")
        super().__init__(**kwargs)
        self.log_aux = log_aux

    def _first_stage(self, state: ParticleState, control: Any, observation: Any) -> Array | None:
        return _check_logw_out(self.log_aux(state.particles, control, observation), state.N, "log_aux")


def bootstrap_filter(
    *,
    motion: Any,
    sensor: Any,
    resampler: str | Resampler = "systematic",
    ess_threshold: float = 0.5,
    init: Callable[[int, np.random.Generator], Any] | None = None,
) -> ParticleFilter:
    """Bootstrap filter from model objects (the thin model adapter).

    Parameters
    ----------
    motion : object
        With ``sample(particles, control, rng) -> particles`` (a motion model).
    sensor : object
        With ``log_likelihood(particles, observation) -> (N,)`` (a sensor model bound to its map).
    resampler, ess_threshold, init
        As :class:`ParticleFilter`.
    """
    if not (hasattr(motion, "sample") and callable(motion.sample)):
        raise TypeError("bootstrap_filter: motion needs a sample(particles, control, rng) method")
    if not (hasattr(sensor, "log_likelihood") and callable(sensor.log_likelihood)):
        raise TypeError("bootstrap_filter: sensor needs a log_likelihood(particles, observation) method")
    return ParticleFilter(
        propose=motion.sample,
        log_weight=sensor.log_likelihood,
        resampler=resampler,
        ess_threshold=ess_threshold,
        init=init,
    )


# --------------------------------------------------------------------------------------------
# estimates
# --------------------------------------------------------------------------------------------


def _check_mean_inputs(
    particles: ArrayLike, W: ArrayLike, angle_dims: Sequence[int], name: str
) -> tuple[Array, Array, tuple[int, ...], bool]:
    x = np.asarray(particles, dtype=np.float64)
    flat = x.ndim == 1
    if flat:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"{name}: particles must have shape (N,) or (N, D), got {np.shape(particles)}")
    w = np.asarray(W, dtype=np.float64)
    if w.shape != (x.shape[0],):
        raise ValueError(f"{name}: W must have shape ({x.shape[0]},), got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise ValueError(f"{name}: W must be finite, non-negative and not all zero")
    d = x.shape[1]
    dims = tuple(int(k) for k in angle_dims)
    for k in dims:
        if not -d <= k < d:
            raise ValueError(
                f"{name}: angle dimension {k} out of range for D = {d}; "
                "pass angle_dims=() for particles without headings"
            )
    return x, w / w.sum(), tuple(k % d for k in dims), flat


def _mean(x: Array, w: Array, dims: tuple[int, ...]) -> Array:
    mu = w @ x
    for k in dims:
        a = np.arctan2(w @ np.sin(x[:, k]), w @ np.cos(x[:, k]))
        mu[k] = (a + np.pi) % (2.0 * np.pi) - np.pi
    return mu


def weighted_mean(particles: ArrayLike, W: ArrayLike, angle_dims: Sequence[int] = (2,)) -> Array:
    """Weighted mean of particles, circular on heading dimensions.

    Parameters
    ----------
    particles : array_like, shape (N, D) or (N,)
    W : array_like, shape (N,)
        Non-negative weights (normalized here).
    angle_dims : sequence of int, default (2,)
        Dimensions holding angles (radians): their mean is ``atan2(sum W sin, sum W cos)``,
        wrapped to ``[-pi, pi)``.  The default fits poses ``(x, y, theta)``.

    Returns
    -------
    ndarray, shape (D,), or () for particles of shape (N,)
    """
    x, w, dims, flat = _check_mean_inputs(particles, W, angle_dims, "weighted_mean")
    mu = _mean(x, w, dims)
    return mu[0] if flat else mu


def weighted_cov(
    particles: ArrayLike,
    W: ArrayLike,
    angle_dims: Sequence[int] = (2,),
    mean: ArrayLike | None = None,
) -> Array:
    """Weighted covariance ``sum_i W_i (x_i - mu)(x_i - mu)^T`` (no bias correction).

    Angle residuals are wrapped to ``[-pi, pi)`` before the product.

    Parameters
    ----------
    particles : array_like, shape (N, D) or (N,)
    W : array_like, shape (N,)
    angle_dims : sequence of int, default (2,)
    mean : array_like, shape (D,), optional
        Default :func:`weighted_mean`.

    Returns
    -------
    ndarray, shape (D, D), or () for particles of shape (N,)
    """
    x, w, dims, flat = _check_mean_inputs(particles, W, angle_dims, "weighted_cov")
    if mean is None:
        mu = _mean(x, w, dims)
    else:
        mu = np.atleast_1d(np.asarray(mean, dtype=np.float64))
        if mu.shape != (x.shape[1],):
            raise ValueError(f"weighted_cov: mean must have shape ({x.shape[1]},), got {mu.shape}")
    r = x - mu
    for k in dims:
        r[:, k] = (r[:, k] + np.pi) % (2.0 * np.pi) - np.pi
    c = (r * w[:, None]).T @ r
    c = 0.5 * (c + c.T)
    return c[0, 0] if flat else c


# --------------------------------------------------------------------------------------------
# history
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FilterHistory:
    """Per-step summaries of a particle filter run (``T`` steps).

    Attributes
    ----------
    t : ndarray of int, shape (T,)
    mean : ndarray, shape (T, D) (or (T,) for particles of shape (N,))
        Weighted means (circular on ``angle_dims``).
    cov : ndarray, shape (T, D, D) (or (T,)), or None
        Weighted covariances if asked for.
    ess : ndarray, shape (T,)
    log_likelihood : ndarray, shape (T,)
        Running estimate of ``log p(y_{1:t})``.
    resampled : ndarray of bool, shape (T,)
        Whether step ``t`` resampled.
    final : ParticleState
        The state after the last step.
    """

    t: NDArray[np.int64]
    mean: Array
    cov: Array | None
    ess: Array
    log_likelihood: Array
    resampled: NDArray[np.bool_]
    final: ParticleState


def summarize(
    states: Iterable[ParticleState], *, angle_dims: Sequence[int] = (2,), with_cov: bool = False
) -> FilterHistory:
    """Consume an iterator of states (e.g. :meth:`ParticleFilter.run`) and collect summaries.

    Only array particles ``(N, D)`` or ``(N,)`` can be summarized (means need numbers).

    Raises
    ------
    ValueError
        If ``states`` is empty.
    """
    ts, means, covs, esss, lls, res = [], [], [], [], [], []
    last: ParticleState | None = None
    for s in states:
        W = s.W
        means.append(weighted_mean(s.particles, W, angle_dims))
        if with_cov:
            covs.append(weighted_cov(s.particles, W, angle_dims, mean=means[-1]))
        ts.append(s.t)
        esss.append(s.ess)
        lls.append(s.log_likelihood)
        res.append(s.ancestors is not None)
        last = s
    if last is None:
        raise ValueError("summarize: no states")
    return FilterHistory(
        t=np.asarray(ts, dtype=np.int64),
        mean=np.asarray(means),
        cov=np.asarray(covs) if with_cov else None,
        ess=np.asarray(esss),
        log_likelihood=np.asarray(lls),
        resampled=np.asarray(res, dtype=bool),
        final=last,
    )
