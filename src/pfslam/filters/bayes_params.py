"""Bayesian parameter learning alongside the state: SMC^2.

Chopin, Jacob & Papaspiliopoulos, "SMC^2: an efficient algorithm for sequential analysis of state
space models", JRSS B 75(3), 2013 (sec. 3, Algorithm 1 with PMMH rejuvenation, sec. 3.6).

A sample of ``K`` parameter values ``theta_k`` is carried alongside the data; each holds its own
bootstrap particle filter of ``N_x`` state particles.  At time ``t``:

1. every filter takes one step and returns ``l_k = log p_hat(y_t | y_{1:t-1}, theta_k)``;
2. ``log omega_k += l_k``; the running ``log Z_k = log p_hat(y_{1:t} | theta_k)`` grows by ``l_k``,
   and ``log sum_k Omega_k exp(l_k)`` estimates ``log p(y_t | y_{1:t-1})`` (evidence);
3. when the ESS of the ``omega`` falls below ``ess_threshold * K``: resample the ``theta_k``
   (with their filters), then move each by particle marginal Metropolis-Hastings (PMMH): propose
   ``theta' = theta_k + c L z`` (``L L^T`` the weighted covariance of the sample, ``c = 2.38 /
   sqrt(P)`` scaled), run a fresh filter for ``theta'`` over ``y_{1:t}``, accept with probability
   ``min(1, exp(log Z' + log prior(theta') - log Z_k - log prior(theta_k)))``.

Because each ``exp(log Z_k)`` is an unbiased estimate of ``p(y_{1:t} | theta_k)``, the weighted
sample targets the exact posterior ``p(theta | y_{1:t})`` for *any* ``N_x`` (the pseudo-marginal
argument; Andrieu, Doucet & Holenstein 2010); ``N_x`` only changes the efficiency.  The price is
the rejuvenation, which re-runs filters over the whole history; the ESS falls at a rate that
decreases like ``1/t``, so the total cost is ``O(K N_x T log T)``-ish in practice
(Chopin et al., sec. 3.7).  Why SMC^2 rather than Liu-West kernel smoothing: see
``docs/marginal.md``.

Model interface (vectorized over the ``K`` parameter values *and* the ``N_x`` particles)
----------------------------------------------------------------------------------------
``n_params`` : int
``prior_sample(K, rng) -> (K, P)``; ``prior_logpdf(theta (K, P)) -> (K,)`` (``-inf`` outside)
``initial(theta (K, P), N, rng) -> X (K, N, d)``
``transition_sample(theta, X (K, N, d), control, rng) -> (K, N, d)``
``log_likelihood(theta, X (K, N, d), observation) -> (K, N)``

:class:`BatchedAR1` is a reference model (the AR(1) plus noise model of
:class:`pfslam.filters.score.LinearGaussianAR1` with uniform priors), whose exact posterior on a
grid the tests compare with.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .resampling import Resampler, get_resampler
from .weights import log_normalize

Array = NDArray[np.float64]

__all__ = ["SMC2", "BatchedAR1", "SMC2History", "SMC2State"]


# --------------------------------------------------------------------------------------------
# many bootstrap filters at once
# --------------------------------------------------------------------------------------------


def _row_normalize(lw: Array) -> tuple[Array, Array]:
    """Row-wise log-sum-exp normalization of ``(K, N)`` log-weights; -> (normalized, log sums)."""
    mx = lw.max(axis=1)
    bad = ~np.isfinite(mx)
    mx = np.where(bad, 0.0, mx)
    with np.errstate(invalid="ignore"):
        s = np.log(np.exp(lw - mx[:, None]).sum(axis=1)) + mx
    s = np.where(bad, -np.inf, s)
    with np.errstate(invalid="ignore"):
        out = lw - s[:, None]
    n = lw.shape[1]
    out = np.where(bad[:, None], -math.log(n), out)
    return out, s


def _row_resample(logw: Array, rng: np.random.Generator) -> Array:
    """Stratified resampling of every row of ``(K, N)`` normalized log-weights -> indices ``(K, N)``."""
    K, N = logw.shape
    W = np.exp(logw)
    cum = np.cumsum(W, axis=1)
    cum /= cum[:, -1:]
    cum[:, -1] = 1.0 + 1e-12
    u = (np.arange(N)[None, :] + rng.random((K, N))) / N
    rows = np.arange(K)[:, None]
    idx = np.searchsorted((cum + 2.0 * rows).ravel(), (u + 2.0 * rows).ravel(), side="right")
    return np.minimum(idx.reshape(K, N) - rows * N, N - 1)


def _pf_step(model: Any, theta: Array, X: Array, logw: Array, u: Any, y: Any, rng: np.random.Generator):
    """One bootstrap step (resampling every step) of ``K`` filters; -> (X, logw, increments (K,))."""
    K, N = logw.shape
    idx = _row_resample(logw, rng)
    Xa = np.take_along_axis(X, idx[:, :, None], axis=1)
    Xn = np.asarray(model.transition_sample(theta, Xa, u, rng), dtype=np.float64)
    if Xn.shape != X.shape:
        raise ValueError(f"transition_sample returned shape {Xn.shape}, expected {X.shape}")
    lg = np.asarray(model.log_likelihood(theta, Xn, y), dtype=np.float64)
    if lg.shape != (K, N) or np.isnan(lg).any() or np.isposinf(lg).any():
        raise ValueError(f"log_likelihood must return finite or -inf values of shape {(K, N)}")
    lw, ls = _row_normalize(lg)
    return Xn, lw, ls - math.log(N)


# --------------------------------------------------------------------------------------------
# SMC^2
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SMC2State:
    """State of SMC^2 at time ``t`` (plain arrays).

    Attributes
    ----------
    theta : ndarray, shape (K, P)
    logw : ndarray, shape (K,)
        Normalized log-weights of the parameter sample.
    log_z : ndarray, shape (K,)
        ``log p_hat(y_{1:t} | theta_k)`` of each filter.
    X : ndarray, shape (K, N_x, d)
        State particles of each filter.
    logw_x : ndarray, shape (K, N_x)
        Their normalized log-weights.
    log_evidence : float
        Estimate of ``log p(y_{1:t})``.
    t : int
    n_rejuvenations : int
    acceptance : tuple of float
        PMMH acceptance rate of each rejuvenation so far.
    """

    theta: Array
    logw: Array
    log_z: Array
    X: Array
    logw_x: Array
    log_evidence: float = 0.0
    t: int = 0
    n_rejuvenations: int = 0
    acceptance: tuple[float, ...] = field(default=())

    @property
    def W(self) -> Array:
        """Normalized parameter weights ``(K,)``."""
        return np.exp(self.logw)

    @property
    def ess(self) -> float:
        """ESS of the parameter weights."""
        w = self.W
        return float(1.0 / np.dot(w, w))

    def posterior_mean(self) -> Array:
        """``E[theta | y_{1:t}]`` ``(P,)``."""
        return self.W @ self.theta

    def posterior_cov(self) -> Array:
        """``Cov[theta | y_{1:t}]`` ``(P, P)``."""
        r = self.theta - self.posterior_mean()
        return (r * self.W[:, None]).T @ r

    def state_mean(self) -> Array:
        """``E[x_t | y_{1:t}]`` (averaged over the parameter posterior) ``(d,)``."""
        inner = np.einsum("kn,knd->kd", np.exp(self.logw_x), self.X)
        return self.W @ inner


@dataclass(frozen=True, eq=False)
class SMC2History:
    """Per-step summaries of an SMC^2 run (``T`` steps).

    Attributes
    ----------
    mean, sd : ndarray, shape (T, P)
        Posterior means and standard deviations of ``theta``.
    ess : ndarray, shape (T,)
    log_evidence : ndarray, shape (T,)
        Running ``log p_hat(y_{1:t})``.
    final : SMC2State
    """

    mean: Array
    sd: Array
    ess: Array
    log_evidence: Array
    final: SMC2State


class SMC2:
    """SMC^2 (Chopin, Jacob & Papaspiliopoulos 2013) with bootstrap filters and PMMH moves.

    Parameters
    ----------
    model : object
        See the module notes.
    n_theta : int
        Parameter sample size ``K``.
    n_x : int
        State particles per parameter value ``N_x``.
    ess_threshold : float, default 0.5
        Rejuvenate when ``ESS < ess_threshold * K``.
    n_moves : int, default 1
        PMMH moves per rejuvenation.
    scale : float, default 1.0
        Multiplies the random-walk step ``2.38 / sqrt(P)``.
    resampler : str or callable, default "systematic"
        Resampler of the parameter sample.
    """

    def __init__(
        self,
        model: Any,
        *,
        n_theta: int,
        n_x: int,
        ess_threshold: float = 0.5,
        n_moves: int = 1,
        scale: float = 1.0,
        resampler: str | Resampler = "systematic",
    ) -> None:
        for name in ("prior_sample", "prior_logpdf", "initial", "transition_sample", "log_likelihood"):
            if not callable(getattr(model, name, None)):
                raise TypeError(f"SMC2: model needs {name}()")
        for name, v in (("n_theta", n_theta), ("n_x", n_x), ("n_moves", n_moves)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"SMC2: {name} must be a positive integer, got {v!r}")
        if not 0.0 <= ess_threshold <= 1.0:
            raise ValueError(f"SMC2: ess_threshold must be in [0, 1], got {ess_threshold}")
        if not scale > 0:
            raise ValueError(f"SMC2: scale must be > 0, got {scale}")
        self.model = model
        self.K = int(n_theta)
        self.N = int(n_x)
        self.ess_threshold = float(ess_threshold)
        self.n_moves = int(n_moves)
        self.scale = float(scale)
        self.resampler = get_resampler(resampler)

    def initial_state(self, rng: np.random.Generator) -> SMC2State:
        """Parameters from the prior, their filters at ``t = 0`` (uniform weights)."""
        theta = np.asarray(self.model.prior_sample(self.K, rng), dtype=np.float64)
        if theta.ndim != 2 or theta.shape[0] != self.K:
            raise ValueError(f"prior_sample returned shape {theta.shape}, expected ({self.K}, P)")
        X = self._x0(theta, rng)
        return SMC2State(
            theta=theta, logw=np.full(self.K, -math.log(self.K)), log_z=np.zeros(self.K), X=X,
            logw_x=np.full((self.K, self.N), -math.log(self.N)),
        )  # fmt: skip

    def _x0(self, theta: Array, rng: np.random.Generator) -> Array:
        X = np.asarray(self.model.initial(theta, self.N, rng), dtype=np.float64)
        if X.ndim != 3 or X.shape[:2] != (theta.shape[0], self.N):
            raise ValueError(f"initial returned shape {X.shape}, expected ({theta.shape[0]}, {self.N}, d)")
        return X

    def _run_filters(self, theta: Array, controls: list, observations: list, rng: np.random.Generator):
        """Fresh filters for ``theta`` over the history: -> (X, logw_x, log_z)."""
        X = self._x0(theta, rng)
        lw = np.full((theta.shape[0], self.N), -math.log(self.N))
        lz = np.zeros(theta.shape[0])
        for u, y in zip(controls, observations, strict=True):
            X, lw, inc = _pf_step(self.model, theta, X, lw, u, y, rng)
            lz = lz + inc
        return X, lw, lz

    def _rejuvenate(
        self, st: SMC2State, controls: list, observations: list, rng: np.random.Generator
    ) -> SMC2State:
        K = self.K
        idx = np.asarray(self.resampler(st.W, K, rng), dtype=np.int64)
        cov = st.posterior_cov()
        P = st.theta.shape[1]
        theta, lz, X, lwx = st.theta[idx], st.log_z[idx], st.X[idx], st.logw_x[idx]
        lp = np.asarray(self.model.prior_logpdf(theta), dtype=np.float64)
        c = self.scale * 2.38 / math.sqrt(P)
        jitter = 1e-12 * (1.0 + np.abs(np.diag(cov)).max())
        L = np.linalg.cholesky(cov + jitter * np.eye(P))
        acc = []
        for _ in range(self.n_moves):
            prop = theta + c * rng.standard_normal((K, P)) @ L.T
            lp_new = np.asarray(self.model.prior_logpdf(prop), dtype=np.float64)
            ok = np.isfinite(lp_new)
            Xn, lwn, lzn = X.copy(), lwx.copy(), np.full(K, -np.inf)
            if ok.any():
                Xo, lwo, lzo = self._run_filters(prop[ok], controls, observations, rng)
                Xn[ok], lwn[ok], lzn[ok] = Xo, lwo, lzo
            with np.errstate(invalid="ignore"):
                log_a = np.where(ok, lzn + lp_new - lz - lp, -np.inf)
            accept = np.log(rng.random(K)) < log_a
            theta = np.where(accept[:, None], prop, theta)
            lz = np.where(accept, lzn, lz)
            lp = np.where(accept, lp_new, lp)
            X = np.where(accept[:, None, None], Xn, X)
            lwx = np.where(accept[:, None], lwn, lwx)
            acc.append(float(accept.mean()))
        return SMC2State(
            theta=theta, logw=np.full(K, -math.log(K)), log_z=lz, X=X, logw_x=lwx,
            log_evidence=st.log_evidence, t=st.t, n_rejuvenations=st.n_rejuvenations + 1,
            acceptance=st.acceptance + (float(np.mean(acc)),),
        )  # fmt: skip

    def run(
        self,
        observations: Iterable[Any],
        rng: np.random.Generator,
        *,
        controls: Iterable[Any] | None = None,
        state: SMC2State | None = None,
    ) -> SMC2History:
        """Run over a sequence of observations (from the prior, or from ``state`` at ``t = 0``).

        Parameters
        ----------
        observations : iterable
        rng : numpy.random.Generator
        controls : iterable, optional
            Same length as ``observations`` (``None`` is passed when omitted).
        state : SMC2State, optional
            A state at ``t = 0`` (default :meth:`initial_state`).

        Returns
        -------
        SMC2History
        """
        obs = list(observations)
        ctl = [None] * len(obs) if controls is None else list(controls)
        if len(ctl) != len(obs):
            raise ValueError(f"SMC2.run: {len(ctl)} controls but {len(obs)} observations")
        st = self.initial_state(rng) if state is None else state
        if st.t != 0:
            raise ValueError("SMC2.run: start from a state at t = 0 (the history is needed for the moves)")
        means, sds, esss, evs = [], [], [], []
        for t, (u, y) in enumerate(zip(ctl, obs, strict=True)):
            X, lwx, inc = _pf_step(self.model, st.theta, st.X, st.logw_x, u, y, rng)
            with np.errstate(invalid="ignore"):
                a = st.logw + inc
            a = np.where(np.isneginf(st.logw) | np.isneginf(inc), -np.inf, a)
            logw, log_s = log_normalize(a)
            st = SMC2State(
                theta=st.theta, logw=logw, log_z=st.log_z + inc, X=X, logw_x=lwx,
                log_evidence=st.log_evidence + log_s, t=t + 1, n_rejuvenations=st.n_rejuvenations,
                acceptance=st.acceptance,
            )  # fmt: skip
            if st.ess < self.ess_threshold * self.K:
                st = self._rejuvenate(st, ctl[: t + 1], obs[: t + 1], rng)
            means.append(st.posterior_mean())
            sds.append(np.sqrt(np.maximum(np.diag(st.posterior_cov()), 0.0)))
            esss.append(st.ess)
            evs.append(st.log_evidence)
        if not obs:
            raise ValueError("SMC2.run: no observations")
        return SMC2History(
            mean=np.asarray(means),
            sd=np.asarray(sds),
            ess=np.asarray(esss),
            log_evidence=np.asarray(evs),
            final=st,
        )


# --------------------------------------------------------------------------------------------
# reference model
# --------------------------------------------------------------------------------------------

_BOUNDS = {"phi": (-1.0, 1.0), "q": (0.05, 5.0), "r": (0.05, 5.0)}


@dataclass(frozen=True)
class BatchedAR1:
    """``x_t = phi x_{t-1} + N(0, q)``, ``y_t = x_t + N(0, r)``, ``x_0 ~ N(m0, p0)``, batched over theta.

    The parameters in ``free`` have independent uniform priors (``phi`` on ``(-1, 1)``, ``q`` and
    ``r`` on ``(0.05, 5)``); the others are fixed at the given values.

    Parameters
    ----------
    phi, q, r, m0, p0 : float
    free : tuple of str
        Subset of ``("phi", "q", "r")``.
    """

    phi: float = 0.8
    q: float = 1.0
    r: float = 1.0
    m0: float = 0.0
    p0: float = 1.0
    free: tuple[str, ...] = ("phi",)

    def __post_init__(self) -> None:
        if not self.free or any(k not in _BOUNDS for k in self.free) or len(set(self.free)) != len(self.free):
            raise ValueError(f"BatchedAR1: free must be distinct names of {tuple(_BOUNDS)}, got {self.free}")

    @property
    def n_params(self) -> int:
        """``P``."""
        return len(self.free)

    def _params(self, theta: ArrayLike) -> tuple[Array, Array, Array]:
        th = np.asarray(theta, dtype=np.float64)
        if th.ndim != 2 or th.shape[1] != self.n_params:
            raise ValueError(f"BatchedAR1: theta must have shape (K, {self.n_params}), got {th.shape}")
        out = {k: np.full(th.shape[0], float(getattr(self, k))) for k in ("phi", "q", "r")}
        for j, k in enumerate(self.free):
            out[k] = th[:, j]
        return out["phi"], out["q"], out["r"]

    def prior_sample(self, K: int, rng: np.random.Generator) -> Array:
        """``(K, P)`` uniform draws."""
        lo = np.array([_BOUNDS[k][0] for k in self.free])
        hi = np.array([_BOUNDS[k][1] for k in self.free])
        return lo + (hi - lo) * rng.random((K, self.n_params))

    def prior_logpdf(self, theta: ArrayLike) -> Array:
        """``(K,)``: ``-sum log(hi - lo)`` inside the box, ``-inf`` outside."""
        th = np.asarray(theta, dtype=np.float64)
        lo = np.array([_BOUNDS[k][0] for k in self.free])
        hi = np.array([_BOUNDS[k][1] for k in self.free])
        inside = np.all((th > lo) & (th < hi), axis=1)
        return np.where(inside, -float(np.log(hi - lo).sum()), -np.inf)

    def initial(self, theta: ArrayLike, N: int, rng: np.random.Generator) -> Array:
        """``(K, N, 1)`` draws of ``x_0``."""
        K = np.asarray(theta).shape[0]
        return self.m0 + math.sqrt(self.p0) * rng.standard_normal((K, N, 1))

    def transition_sample(self, theta: ArrayLike, X: Array, control: Any, rng: np.random.Generator) -> Array:
        """``(K, N, 1)``."""
        phi, q, _ = self._params(theta)
        return phi[:, None, None] * X + np.sqrt(q)[:, None, None] * rng.standard_normal(X.shape)

    def log_likelihood(self, theta: ArrayLike, X: Array, y: Any) -> Array:
        """``(K, N)``."""
        _, _, r = self._params(theta)
        e = float(np.asarray(y).reshape(-1)[0]) - X[:, :, 0]
        return -0.5 * (np.log(2 * np.pi * r)[:, None] + e * e / r[:, None])
