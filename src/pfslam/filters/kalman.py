"""Kalman filter and extended Kalman filter as pure predict/update functions.

Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 3.2 (Kalman filter, Table 3.1) and
sec. 3.3 (EKF, Table 3.3).  The covariance update uses the Joseph form
``P' = (I - K H) P (I - K H)^T + K R K^T`` (Bucy & Joseph 1968; Bar-Shalom, Li & Kirubarajan
2001, ch. 5), which stays symmetric positive semi-definite under round-off and is exact for any
gain.

Every update returns a :class:`KalmanUpdate` with the innovation ``nu = z - h(x)``, its
covariance ``S = H P H^T + R``, the gain, the normalized innovation squared
``NIS = nu^T S^{-1} nu`` and the Gaussian log-likelihood ``log N(nu; 0, S)`` of the observation.
Bearing components of the innovation can be wrapped to ``[-pi, pi)`` by index
(``innovation_angle_dims``), and heading components of the state after each step
(``state_angle_dims``).

:func:`numerical_jacobian` (central differences) lets users and tests check hand-written
Jacobians.

Conventions: a filter object only holds the model; the belief ``(mean (n,), cov (n, n))`` is
passed in and returned, never stored.  In :meth:`KalmanFilter.filter` each step first predicts
with ``u_t`` and then updates with ``z_t`` (``z_t = None`` skips the update).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "ExtendedKalmanFilter",
    "KalmanFilter",
    "KalmanResult",
    "KalmanUpdate",
    "gaussian_update",
    "kf_predict",
    "kf_update",
    "numerical_jacobian",
]

_LOG_2PI = float(np.log(2.0 * np.pi))


def _wrap(a: Array, dims: tuple[int, ...]) -> Array:
    if not dims:
        return a
    a = a.copy()
    idx = list(dims)
    a[idx] = (a[idx] + np.pi) % (2.0 * np.pi) - np.pi
    return a


def _dims(dims: Sequence[int], n: int, name: str) -> tuple[int, ...]:
    out = []
    for k in dims:
        k = int(k)
        if not -n <= k < n:
            raise ValueError(f"{name}: index {k} out of range for dimension {n}")
        out.append(k % n)
    return tuple(out)


def _mean_cov(mean: ArrayLike, cov: ArrayLike, name: str) -> tuple[Array, Array]:
    x = np.asarray(mean, dtype=np.float64)
    P = np.asarray(cov, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"{name}: mean must have shape (n,), got {x.shape}")
    n = x.shape[0]
    if P.shape != (n, n):
        raise ValueError(f"{name}: cov must have shape ({n}, {n}), got {P.shape}")
    return x, P


def _matrix(A: ArrayLike, shape: tuple[int, int], name: str) -> Array:
    M = np.asarray(A, dtype=np.float64)
    if M.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {M.shape}")
    return M


@dataclass(frozen=True, eq=False)
class KalmanUpdate:
    """Result of a measurement update.

    Attributes
    ----------
    mean : ndarray, shape (n,)
        Posterior mean.
    cov : ndarray, shape (n, n)
        Posterior covariance (Joseph form, symmetrized).
    innovation : ndarray, shape (m,)
        ``nu = z - h(prior mean)`` (angle components wrapped where asked).
    S : ndarray, shape (m, m)
        Innovation covariance ``H P H^T + R``.
    K : ndarray, shape (n, m)
        Kalman gain ``P H^T S^{-1}``.
    nis : float
        Normalized innovation squared ``nu^T S^{-1} nu`` (chi-square with ``m`` dof if consistent).
    log_likelihood : float
        ``log N(nu; 0, S)``: the log predictive density of the observation.
    """

    mean: Array
    cov: Array
    innovation: Array
    S: Array
    K: Array
    nis: float
    log_likelihood: float


def kf_predict(
    mean: ArrayLike,
    cov: ArrayLike,
    F: ArrayLike,
    Q: ArrayLike,
    *,
    B: ArrayLike | None = None,
    u: ArrayLike | None = None,
) -> tuple[Array, Array]:
    """Linear prediction ``x' = F x + B u``, ``P' = F P F^T + Q``.

    Parameters
    ----------
    mean : array_like, shape (n,)
    cov : array_like, shape (n, n)
    F : array_like, shape (n, n)
    Q : array_like, shape (n, n)
    B : array_like, shape (n, k), optional
    u : array_like, shape (k,), optional
        Needed when ``B`` is given.

    Returns
    -------
    mean : ndarray, shape (n,)
    cov : ndarray, shape (n, n)
    """
    x, P = _mean_cov(mean, cov, "kf_predict")
    n = x.shape[0]
    F = _matrix(F, (n, n), "kf_predict: F")
    Q = _matrix(Q, (n, n), "kf_predict: Q")
    xp = F @ x
    if B is not None:
        if u is None:
            raise ValueError("kf_predict: B given but no control u")
        Bm = np.asarray(B, dtype=np.float64)
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        if Bm.ndim != 2 or Bm.shape[0] != n or uu.shape != (Bm.shape[1],):
            raise ValueError(f"kf_predict: B {Bm.shape} and u {uu.shape} do not fit a state of size {n}")
        xp = xp + Bm @ uu
    Pp = F @ P @ F.T + Q
    return xp, 0.5 * (Pp + Pp.T)


def gaussian_update(
    mean: ArrayLike,
    cov: ArrayLike,
    innovation: ArrayLike,
    H: ArrayLike,
    R: ArrayLike,
    *,
    state_angle_dims: Sequence[int] = (),
) -> KalmanUpdate:
    """Kalman measurement update from a given innovation (Joseph form).

    The common core of :func:`kf_update` and the EKF: ``S = H P H^T + R``,
    ``K = P H^T S^{-1}``, ``x' = x + K nu``, ``P' = (I-KH) P (I-KH)^T + K R K^T``.

    Parameters
    ----------
    mean : array_like, shape (n,)
    cov : array_like, shape (n, n)
    innovation : array_like, shape (m,)
        ``z - h(mean)``, already wrapped where needed.
    H : array_like, shape (m, n)
        Measurement matrix / Jacobian at the prior mean.
    R : array_like, shape (m, m)
        Measurement noise covariance.
    state_angle_dims : sequence of int
        State components wrapped to ``[-pi, pi)`` after the update.

    Raises
    ------
    ValueError
        On shape mismatches, or if ``S`` is not positive definite.
    """
    x, P = _mean_cov(mean, cov, "gaussian_update")
    n = x.shape[0]
    nu = np.atleast_1d(np.asarray(innovation, dtype=np.float64))
    if nu.ndim != 1:
        raise ValueError(f"gaussian_update: innovation must have shape (m,), got {nu.shape}")
    m = nu.shape[0]
    H = _matrix(H, (m, n), "gaussian_update: H")
    R = _matrix(R, (m, m), "gaussian_update: R")
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    try:
        cf = scipy.linalg.cho_factor(S, lower=True)
    except np.linalg.LinAlgError as exc:
        raise ValueError("gaussian_update: innovation covariance S is not positive definite") from exc
    PHt = P @ H.T
    K = scipy.linalg.cho_solve(cf, PHt.T).T
    Sinv_nu = scipy.linalg.cho_solve(cf, nu)
    nis = float(nu @ Sinv_nu)
    logdet = 2.0 * float(np.log(np.diag(cf[0])).sum())
    ll = -0.5 * (m * _LOG_2PI + logdet + nis)
    xn = _wrap(x + K @ nu, _dims(state_angle_dims, n, "gaussian_update: state_angle_dims"))
    IKH = np.eye(n) - K @ H
    Pn = IKH @ P @ IKH.T + K @ R @ K.T
    return KalmanUpdate(mean=xn, cov=0.5 * (Pn + Pn.T), innovation=nu, S=S, K=K, nis=nis, log_likelihood=ll)


def kf_update(
    mean: ArrayLike,
    cov: ArrayLike,
    z: ArrayLike,
    H: ArrayLike,
    R: ArrayLike,
    *,
    innovation_angle_dims: Sequence[int] = (),
    state_angle_dims: Sequence[int] = (),
) -> KalmanUpdate:
    """Linear measurement update with ``z = H x + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    mean : array_like, shape (n,)
    cov : array_like, shape (n, n)
    z : array_like, shape (m,)
    H : array_like, shape (m, n)
    R : array_like, shape (m, m)
    innovation_angle_dims : sequence of int
        Innovation components wrapped to ``[-pi, pi)``.
    state_angle_dims : sequence of int
        State components wrapped after the update.
    """
    x, P = _mean_cov(mean, cov, "kf_update")
    zz = np.atleast_1d(np.asarray(z, dtype=np.float64))
    Hm = np.asarray(H, dtype=np.float64)
    if Hm.ndim != 2 or Hm.shape != (zz.shape[0], x.shape[0]):
        raise ValueError(f"kf_update: H must have shape ({zz.shape[0]}, {x.shape[0]}), got {Hm.shape}")
    nu = _wrap(zz - Hm @ x, _dims(innovation_angle_dims, zz.shape[0], "kf_update: innovation_angle_dims"))
    return gaussian_update(x, P, nu, Hm, R, state_angle_dims=state_angle_dims)


@dataclass(frozen=True, eq=False)
class KalmanResult:
    """Output of a filter run over ``T`` steps.

    Attributes
    ----------
    means : ndarray, shape (T, n)
        Filtered means after each step.
    covs : ndarray, shape (T, n, n)
    nis : ndarray, shape (T,)
        NIS of each update (NaN where the observation was ``None``).
    log_likelihoods : ndarray, shape (T,)
        ``log p(z_t | z_{1:t-1})`` (0 where the observation was ``None``).
    log_likelihood : float
        ``log p(z_{1:T})``, the sum.
    """

    means: Array
    covs: Array
    nis: Array
    log_likelihoods: Array
    log_likelihood: float


def _run(
    predict: Callable[[Array, Array, Any], tuple[Array, Array]],
    update: Callable[[Array, Array, Any], KalmanUpdate],
    mean0: ArrayLike,
    cov0: ArrayLike,
    observations: Iterable[Any],
    controls: Iterable[Any] | None,
) -> KalmanResult:
    x, P = _mean_cov(mean0, cov0, "filter")
    obs = list(observations)
    ctl = [None] * len(obs) if controls is None else list(controls)
    if len(ctl) != len(obs):
        raise ValueError(f"filter: {len(ctl)} controls but {len(obs)} observations")
    means, covs, nis, lls = [], [], [], []
    for u, z in zip(ctl, obs):
        x, P = predict(x, P, u)
        if z is None:
            nis.append(np.nan)
            lls.append(0.0)
        else:
            r = update(x, P, z)
            x, P = r.mean, r.cov
            nis.append(r.nis)
            lls.append(r.log_likelihood)
        means.append(x)
        covs.append(P)
    n = np.asarray(mean0).shape[0]
    return KalmanResult(
        means=np.asarray(means).reshape(len(obs), n),
        covs=np.asarray(covs).reshape(len(obs), n, n),
        nis=np.asarray(nis, dtype=np.float64),
        log_likelihoods=np.asarray(lls, dtype=np.float64),
        log_likelihood=float(np.sum(lls)),
    )


class KalmanFilter:
    """Linear-Gaussian Kalman filter (Thrun et al., Table 3.1).

    ``x_t = F x_{t-1} + B u_t + w``, ``w ~ N(0, Q)``;  ``z_t = H x_t + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    F : array_like, shape (n, n)
    H : array_like, shape (m, n)
    Q : array_like, shape (n, n)
    R : array_like, shape (m, m)
    B : array_like, shape (n, k), optional
    """

    def __init__(
        self, *, F: ArrayLike, H: ArrayLike, Q: ArrayLike, R: ArrayLike, B: ArrayLike | None = None
    ) -> None:
        self.F = np.atleast_2d(np.asarray(F, dtype=np.float64))
        n = self.F.shape[0]
        if self.F.shape != (n, n):
            raise ValueError(f"KalmanFilter: F must be square, got {self.F.shape}")
        self.H = np.atleast_2d(np.asarray(H, dtype=np.float64))
        if self.H.ndim != 2 or self.H.shape[1] != n:
            raise ValueError(f"KalmanFilter: H must have shape (m, {n}), got {self.H.shape}")
        m = self.H.shape[0]
        self.Q = _matrix(np.atleast_2d(Q), (n, n), "KalmanFilter: Q")
        self.R = _matrix(np.atleast_2d(R), (m, m), "KalmanFilter: R")
        self.B = None if B is None else np.atleast_2d(np.asarray(B, dtype=np.float64))

    def predict(self, mean: ArrayLike, cov: ArrayLike, u: ArrayLike | None = None) -> tuple[Array, Array]:
        """``(mean (n,), cov (n, n)) -> (mean, cov)`` after the motion ``u``."""
        if self.B is None:
            return kf_predict(mean, cov, self.F, self.Q)
        return kf_predict(mean, cov, self.F, self.Q, B=self.B, u=u)

    def update(self, mean: ArrayLike, cov: ArrayLike, z: ArrayLike) -> KalmanUpdate:
        """Measurement update with ``z (m,)``."""
        return kf_update(mean, cov, z, self.H, self.R)

    def filter(
        self,
        mean0: ArrayLike,
        cov0: ArrayLike,
        observations: Iterable[Any],
        controls: Iterable[Any] | None = None,
    ) -> KalmanResult:
        """Predict-then-update over a sequence, starting from the belief ``(mean0, cov0)`` at ``t=0``."""
        return _run(self.predict, self.update, mean0, cov0, observations, controls)


class ExtendedKalmanFilter:
    """Extended Kalman filter (Thrun et al., Table 3.3).

    ``x_t = f(x_{t-1}, u_t) + w``, ``w ~ N(0, Q)``;  ``z_t = h(x_t, *args) + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    f : callable
        ``f(x (n,), u) -> (n,)``.
    F_jac : callable
        ``F_jac(x, u) -> (n, n)``, the Jacobian of ``f`` with respect to ``x``.
    h : callable
        ``h(x (n,), *args) -> (m,)``; ``args`` are passed on from :meth:`update` (a landmark
        position, for example).
    H_jac : callable
        ``H_jac(x, *args) -> (m, n)``.
    Q : array_like (n, n) or callable
        Process noise; a callable is called as ``Q(x, u)`` (noise that depends on the motion).
    R : array_like (m, m) or callable
        Measurement noise; a callable is called as ``R(x, *args)``.
    innovation_angle_dims : sequence of int
        Components of ``z - h(x)`` wrapped to ``[-pi, pi)`` (bearings).
    state_angle_dims : sequence of int
        Components of the state wrapped after predict and update (headings).
    """

    def __init__(
        self,
        *,
        f: Callable[..., ArrayLike],
        F_jac: Callable[..., ArrayLike],
        h: Callable[..., ArrayLike],
        H_jac: Callable[..., ArrayLike],
        Q: ArrayLike | Callable[..., ArrayLike],
        R: ArrayLike | Callable[..., ArrayLike],
        innovation_angle_dims: Sequence[int] = (),
        state_angle_dims: Sequence[int] = (),
    ) -> None:
        for name, fn in (("f", f), ("F_jac", F_jac), ("h", h), ("H_jac", H_jac)):
            if not callable(fn):
                raise TypeError(f"ExtendedKalmanFilter: {name} must be callable")
        self.f, self.F_jac, self.h, self.H_jac = f, F_jac, h, H_jac
        self.Q, self.R = Q, R
        self.innovation_angle_dims = tuple(int(k) for k in innovation_angle_dims)
        self.state_angle_dims = tuple(int(k) for k in state_angle_dims)

    def predict(self, mean: ArrayLike, cov: ArrayLike, u: Any = None) -> tuple[Array, Array]:
        """``(mean (n,), cov (n, n)) -> (f(mean, u), F P F^T + Q)``."""
        x, P = _mean_cov(mean, cov, "ExtendedKalmanFilter.predict")
        n = x.shape[0]
        xp = np.asarray(self.f(x, u), dtype=np.float64)
        if xp.shape != (n,):
            raise ValueError(f"ExtendedKalmanFilter: f returned shape {xp.shape}, expected ({n},)")
        F = _matrix(self.F_jac(x, u), (n, n), "ExtendedKalmanFilter: F_jac(x, u)")
        Q = _matrix(self.Q(x, u) if callable(self.Q) else self.Q, (n, n), "ExtendedKalmanFilter: Q")
        Pp = F @ P @ F.T + Q
        xp = _wrap(xp, _dims(self.state_angle_dims, n, "state_angle_dims"))
        return xp, 0.5 * (Pp + Pp.T)

    def update(self, mean: ArrayLike, cov: ArrayLike, z: ArrayLike, *args: Any) -> KalmanUpdate:
        """Measurement update with ``z (m,)``; ``args`` go to ``h``, ``H_jac`` and a callable ``R``."""
        x, P = _mean_cov(mean, cov, "ExtendedKalmanFilter.update")
        n = x.shape[0]
        zz = np.atleast_1d(np.asarray(z, dtype=np.float64))
        m = zz.shape[0]
        zh = np.atleast_1d(np.asarray(self.h(x, *args), dtype=np.float64))
        if zh.shape != zz.shape:
            raise ValueError(f"ExtendedKalmanFilter: h returned shape {zh.shape}, z has shape {zz.shape}")
        H = _matrix(self.H_jac(x, *args), (m, n), "ExtendedKalmanFilter: H_jac(x)")
        R = self.R(x, *args) if callable(self.R) else self.R
        nu = _wrap(zz - zh, _dims(self.innovation_angle_dims, m, "innovation_angle_dims"))
        return gaussian_update(x, P, nu, H, R, state_angle_dims=self.state_angle_dims)

    def filter(
        self,
        mean0: ArrayLike,
        cov0: ArrayLike,
        observations: Iterable[Any],
        controls: Iterable[Any] | None = None,
    ) -> KalmanResult:
        """Predict-then-update over a sequence, starting from the belief ``(mean0, cov0)`` at ``t=0``."""
        return _run(self.predict, self.update, mean0, cov0, observations, controls)


def numerical_jacobian(fun: Callable[..., ArrayLike], x: ArrayLike, *args: Any, eps: float = 1e-6) -> Array:
    """Jacobian of ``fun`` at ``x`` by central differences.

    Parameters
    ----------
    fun : callable
        ``fun(x (n,), *args) -> (m,)`` (a scalar output counts as ``m = 1``).
    x : array_like, shape (n,)
    *args
        Passed to ``fun``.
    eps : float, default 1e-6
        Relative step: component ``j`` is perturbed by ``eps * max(1, |x_j|)``.  The truncation
        error is ``O(eps^2)``, the round-off ``O(machine eps / eps)``, about ``1e-10`` here.

    Returns
    -------
    ndarray, shape (m, n)
        ``J[i, j] = d fun_i / d x_j``.  Angle outputs are not wrapped: keep ``x`` away from
        the branch cut or wrap the differences yourself.
    """
    x0 = np.asarray(x, dtype=np.float64)
    if x0.ndim != 1:
        raise ValueError(f"numerical_jacobian: x must have shape (n,), got {x0.shape}")
    if not eps > 0:
        raise ValueError(f"numerical_jacobian: eps must be positive, got {eps}")
    n = x0.shape[0]
    cols = []
    for j in range(n):
        h = eps * max(1.0, abs(x0[j]))
        xp = x0.copy()
        xm = x0.copy()
        xp[j] += h
        xm[j] -= h
        fp = np.atleast_1d(np.asarray(fun(xp, *args), dtype=np.float64))
        fm = np.atleast_1d(np.asarray(fun(xm, *args), dtype=np.float64))
        cols.append((fp - fm) / (xp[j] - xm[j]))
    return np.stack(cols, axis=-1)
