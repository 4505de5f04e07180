"""EKF SLAM with range-bearing landmarks, known or unknown correspondences.

Thrun, Burgard & Fox, *Probabilistic Robotics* (2005), ch. 10: the joint state
``y = (x, y, theta, m_1x, m_1y, ..., m_Lx, m_Ly)`` with covariance ``P`` is predicted with the
odometry increment (Table 10.1, lines 2-5) and corrected with every observation (lines 6-17);
landmarks enter the state at their first sighting (sec. 10.2.3), with the covariance of the inverse
measurement model ``m = g(x, z)``::

    P_mm = G_x P_xx G_x^T + G_z R G_z^T,     P_m,y = G_x P_x,y .

Unknown correspondences (sec. 10.3, Table 10.2): each measurement is compared with every landmark
by the Mahalanobis distance of its innovation; pairs outside a chi-square gate are impossible;
measurements are paired by maximum likelihood (or nearest neighbour) with each landmark used at
most once per scan, or jointly with JCBB (Neira & Tardós 2001, :mod:`pfslam.slam.association`).
A measurement far from every landmark (beyond the ``new_landmark`` quantile) starts a new one;
one between the gates is discarded as ambiguous.  With known correspondences a measurement beyond
the ``outlier`` gate is discarded, unless its landmark has been seen only once: then that landmark
is initialized again from it (``reinitialize_seen``; one bad first sighting would otherwise make
every later one an outlier).  Optional existence counters (Thrun et al.
sec. 10.3.3 / 13.8.5) remove landmarks that are not seen when they should be.

Efficiency.  With ``n = 3 + 2L`` the prediction touches only the pose rows and columns (``O(n)``:
``P_xx <- F P_xx F^T + G Q G^T``, ``P_x,m <- F P_x,m``).  The update of ``q`` measurement rows
gathers only the touched columns ``P[:, idx]`` (pose and observed landmarks), forms
``A = P H^T`` ``(n, q)``, ``S = H P H^T + R`` and ``K = A S^-1``, and applies the Joseph form
``P' = (I - K H) P (I - K H)^T + K R K^T``, which expands, for *any* gain ``K``, to
``P' = P - K A^T - A K^T + K S K^T``: a single ``O(n^2 q)`` pass over the upper triangle in a
compiled kernel, without ever forming an ``n x n`` product.  Landmark initialization is ``O(n)``.

All observations of one step are fused in one joint update (their innovations stacked), linearized
at the predicted state; new landmarks are then initialized from the corrected pose.  The state is
updated in place (``EKFSLAMState.copy`` keeps a snapshot).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import compose, wrap_angle
from pfslam.models import RangeBearingModel
from pfslam.slam.association import chi2_gate, jcbb, mahalanobis_sq, nearest_neighbor
from pfslam.slam.frontends.base import (
    LandmarkLog,
    LandmarkSLAMResult,
    compose_jacobians,
    finished_steps,
    run_steps,
    trajectory_at_odometry,
)

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["EKFSLAM", "EKFSLAMConfig", "EKFSLAMState", "StepInfo"]


@dataclass(frozen=True)
class EKFSLAMConfig:
    """Parameters of :class:`EKFSLAM`.

    Parameters
    ----------
    unknown_association : bool
        Ignore the observations' ids and associate by the innovations.
    association : {"ml", "nn", "jcbb"}
        Unknown association: maximum likelihood (``d2 + log det S``), nearest neighbour (``d2``),
        or joint compatibility branch and bound.
    gate : float
        Probability of the individual chi-square gate (pairs with ``d2`` above its quantile are
        impossible).
    new_landmark : float
        Unknown association: a measurement whose smallest ``d2`` exceeds this chi-square quantile
        starts a new landmark (between ``gate`` and this it is discarded).
    outlier : float or None
        Known association: discard a measurement whose ``d2`` exceeds this quantile; ``None`` keeps
        all.
    reinitialize_seen : int
        Known association: a landmark observed at most this many times whose next measurement
        fails the ``outlier`` gate is removed and initialized again from that measurement (a
        landmark started from one bad sighting would otherwise reject every later one); 0: off.
    jcbb_alpha : float
        Significance of the joint test of JCBB.
    jcbb_max_nodes : int
    prune : bool
        Existence counters: ``+1`` when a landmark is observed, ``-1`` when it lies in the field of
        view (the log's ``max_range`` and ``fov``) and is not; a landmark below 0 is removed.
    min_new_range : float
        Measurements closer than this do not start landmarks (range-bearing is singular at 0).
    """

    unknown_association: bool = False
    association: Literal["ml", "nn", "jcbb"] = "ml"
    gate: float = 0.99
    new_landmark: float = 0.9999
    outlier: float | None = 0.9999
    reinitialize_seen: int = 1
    jcbb_alpha: float = 0.01
    jcbb_max_nodes: int = 20000
    prune: bool = False
    min_new_range: float = 1e-3

    def __post_init__(self) -> None:
        if self.association not in ("ml", "nn", "jcbb"):
            raise ValueError(
                f"EKFSLAMConfig: association must be 'ml', 'nn' or 'jcbb', got {self.association!r}"
            )
        for name in ("gate", "new_landmark", "jcbb_alpha"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"EKFSLAMConfig: {name} must be in (0, 1), got {v}")
        if self.outlier is not None and not 0.0 < self.outlier < 1.0:
            raise ValueError(f"EKFSLAMConfig: outlier must be in (0, 1) or None, got {self.outlier}")
        if self.new_landmark < self.gate:
            raise ValueError("EKFSLAMConfig: new_landmark must be >= gate")
        if int(self.reinitialize_seen) < 0:
            raise ValueError(f"EKFSLAMConfig: reinitialize_seen must be >= 0, got {self.reinitialize_seen}")


class EKFSLAMState:
    """Mean and covariance of the joint state, with room for more landmarks.

    Attributes
    ----------
    mean : ndarray, shape (3 + 2 C,)
        Buffer; the live part is ``mean[:dim]``.
    cov : ndarray, shape (3 + 2 C, 3 + 2 C)
        Buffer; the live part is ``cov[:dim, :dim]``.
    n_landmarks : int
    ids : ndarray of int64, shape (C,)
        Identity of each landmark slot (first ``n_landmarks`` live).
    seen : ndarray of int64, shape (C,)
        Times each landmark was observed.
    counter : ndarray of int64, shape (C,)
        Existence counters.
    """

    __slots__ = ("mean", "cov", "n_landmarks", "ids", "seen", "counter", "slot_of", "next_label")

    def __init__(
        self, pose: ArrayLike = (0.0, 0.0, 0.0), pose_cov: ArrayLike | None = None, capacity: int = 32
    ) -> None:
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (3,):
            raise ValueError(f"EKFSLAMState: pose must have shape (3,), got {p.shape}")
        C = max(int(capacity), 1)
        self.mean = np.zeros(3 + 2 * C)
        self.mean[:3] = p
        self.mean[2] = wrap_angle(p[2])
        self.cov = np.zeros((3 + 2 * C, 3 + 2 * C))
        if pose_cov is not None:
            pc = np.asarray(pose_cov, dtype=np.float64)
            if pc.shape != (3, 3):
                raise ValueError(f"EKFSLAMState: pose_cov must have shape (3, 3), got {pc.shape}")
            self.cov[:3, :3] = pc
        self.n_landmarks = 0
        self.ids = np.full(C, -1, dtype=np.int64)
        self.seen = np.zeros(C, dtype=np.int64)
        self.counter = np.zeros(C, dtype=np.int64)
        self.slot_of: dict[int, int] = {}
        self.next_label = 0

    @property
    def dim(self) -> int:
        """Live state dimension ``3 + 2 L``."""
        return 3 + 2 * self.n_landmarks

    @property
    def capacity(self) -> int:
        return int(self.ids.shape[0])

    @property
    def pose(self) -> Array:
        """``(3,)`` copy of the pose mean."""
        return self.mean[:3].copy()

    @property
    def pose_cov(self) -> Array:
        """``(3, 3)`` copy of the pose covariance."""
        return self.cov[:3, :3].copy()

    @property
    def landmarks(self) -> Array:
        """``(L, 2)`` copy of the landmark means."""
        return self.mean[3 : self.dim].reshape(-1, 2).copy()

    @property
    def landmark_covs(self) -> Array:
        """``(L, 2, 2)`` marginal covariances of the landmarks."""
        L = self.n_landmarks
        j = 3 + 2 * np.arange(L)
        out = np.empty((L, 2, 2))
        out[:, 0, 0] = self.cov[j, j]
        out[:, 0, 1] = self.cov[j, j + 1]
        out[:, 1, 0] = self.cov[j + 1, j]
        out[:, 1, 1] = self.cov[j + 1, j + 1]
        return out

    @property
    def full_cov(self) -> Array:
        """``(dim, dim)`` copy of the live covariance."""
        return self.cov[: self.dim, : self.dim].copy()

    def copy(self) -> EKFSLAMState:
        """A deep copy (only the live part of the buffers is kept, plus room for 8 landmarks)."""
        out = EKFSLAMState.__new__(EKFSLAMState)
        L = self.n_landmarks
        C = L + 8
        n = self.dim
        out.mean = np.zeros(3 + 2 * C)
        out.mean[:n] = self.mean[:n]
        out.cov = np.zeros((3 + 2 * C, 3 + 2 * C))
        out.cov[:n, :n] = self.cov[:n, :n]
        out.n_landmarks = L
        out.ids = np.full(C, -1, dtype=np.int64)
        out.ids[:L] = self.ids[:L]
        out.seen = np.zeros(C, dtype=np.int64)
        out.seen[:L] = self.seen[:L]
        out.counter = np.zeros(C, dtype=np.int64)
        out.counter[:L] = self.counter[:L]
        out.slot_of = dict(self.slot_of)
        out.next_label = self.next_label
        return out

    def _grow(self, extra: int) -> None:
        need = self.n_landmarks + extra
        if need <= self.capacity:
            return
        C = max(need, 2 * self.capacity)
        n = self.dim
        mean = np.zeros(3 + 2 * C)
        mean[:n] = self.mean[:n]
        cov = np.zeros((3 + 2 * C, 3 + 2 * C))
        cov[:n, :n] = self.cov[:n, :n]
        self.mean, self.cov = mean, cov
        for name in ("ids", "seen", "counter"):
            old = getattr(self, name)
            new = np.full(C, -1 if name == "ids" else 0, dtype=np.int64)
            new[: old.shape[0]] = old
            setattr(self, name, new)


@dataclass(frozen=True)
class StepInfo:
    """What one update did.

    Attributes
    ----------
    associations : ndarray of int64, shape (k,)
        Landmark id each measurement was paired with or started (``-1``: discarded).
    new : ndarray of bool, shape (k,)
        Measurements that started a landmark.
    nis : float
        Joint NIS of the paired measurements (NaN when none).
    dof : int
        Its degrees of freedom (``2 * pairs``).
    pruned : int
        Landmarks removed by the existence counters.
    """

    associations: IntArray
    new: NDArray[np.bool_]
    nis: float
    dof: int
    pruned: int


@njit(cache=True)
def _joseph_update(x, P, n, idx, H, nu, Rm):  # pragma: no cover - compiled
    """In-place joint EKF update of the live block ``[:n, :n]`` (see the module docstring).

    ``P' = P - K A^T - A K^T + M M^T`` with ``A = P H^T``, ``K = A S^-1`` and ``M = K L``
    (``S = L L^T``, so ``M M^T = K S K^T``): every entry is computed by the same expression as its
    mirror image, so ``P'`` is exactly symmetric, in one row-major pass.
    """
    t = idx.shape[0]
    q = H.shape[0]
    # A^T = H P[idx, :]  (rows of the symmetric P are contiguous)
    At = np.zeros((q, n))
    for c in range(t):
        row = idx[c]
        for a in range(q):
            h = H[a, c]
            if h != 0.0:
                for j in range(n):
                    At[a, j] += h * P[row, j]
    S = np.empty((q, q))
    for a in range(q):
        for b in range(q):
            acc = 0.0
            for c in range(t):
                acc += H[a, c] * At[b, idx[c]]
            S[a, b] = acc
    for a in range(q):
        for b in range(a + 1, q):
            m = 0.5 * (S[a, b] + S[b, a])
            S[a, b] = m
            S[b, a] = m
    S += Rm
    Lc = _cholesky(S)
    Kt = At.copy()  # (q, n) = S^-1 A^T
    _chol_solve(Lc, Kt)
    y = nu.copy().reshape(q, 1)
    _chol_solve(Lc, y)
    nis = 0.0
    for a in range(q):
        nis += nu[a] * y[a, 0]
    Mt = np.zeros((q, n))  # M^T = L^T K^T
    for a in range(q):
        for b in range(a, q):
            lba = Lc[b, a]
            for j in range(n):
                Mt[a, j] += lba * Kt[b, j]
    for i in range(n):
        acc = 0.0
        for a in range(q):
            acc += Kt[a, i] * nu[a]
        x[i] += acc
    for i in range(n):
        row = P[i]
        for a in range(q):
            ka = Kt[a, i]
            aa = At[a, i]
            ma = Mt[a, i]
            ra = At[a]
            rk = Kt[a]
            rm = Mt[a]
            for j in range(n):
                row[j] = row[j] + ((-(ka * ra[j]) - aa * rk[j]) + ma * rm[j])
    return nis


@njit(cache=True)
def _cholesky(S):  # pragma: no cover - compiled
    """Lower Cholesky factor of a small SPD matrix (no LAPACK: no thread start-up per call)."""
    q = S.shape[0]
    L = np.zeros((q, q))
    for i in range(q):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if acc <= 0.0:
                    acc = 1e-300
                L[i, i] = np.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    return L


@njit(cache=True)
def _chol_solve(L, B):  # pragma: no cover - compiled
    """Overwrite ``B (q, m)`` with ``(L L^T)^-1 B``."""
    q, m = B.shape
    for c in range(m):
        for i in range(q):
            acc = B[i, c]
            for k in range(i):
                acc -= L[i, k] * B[k, c]
            B[i, c] = acc / L[i, i]
        for i in range(q - 1, -1, -1):
            acc = B[i, c]
            for k in range(i + 1, q):
                acc -= L[k, i] * B[k, c]
            B[i, c] = acc / L[i, i]


class EKFSLAM:
    """EKF SLAM (Thrun et al. ch. 10) over the steps of a :class:`LandmarkLog`.

    Parameters
    ----------
    config : EKFSLAMConfig, optional
    **overrides
        Fields of :class:`EKFSLAMConfig` (e.g. ``unknown_association=True``).

    Examples
    --------
    >>> slam = EKFSLAM(unknown_association=True, association="jcbb")   # doctest: +SKIP
    >>> result = slam.run(log)                                          # doctest: +SKIP
    """

    def __init__(self, config: EKFSLAMConfig | None = None, **overrides) -> None:
        base = config if config is not None else EKFSLAMConfig()
        self.config = EKFSLAMConfig(**{**asdict(base), **overrides})
        self._geom = RangeBearingModel(1.0, 1.0)  # geometry only; noise comes with each observation
        c = self.config
        self._gate = chi2_gate(c.gate, 2)
        self._new_gate = chi2_gate(c.new_landmark, 2)
        self._outlier_gate = chi2_gate(c.outlier, 2) if c.outlier is not None else np.inf

    # -- building blocks -------------------------------------------------------------------------

    def initial_state(
        self, pose: ArrayLike = (0.0, 0.0, 0.0), pose_cov: ArrayLike | None = None, capacity: int = 32
    ) -> EKFSLAMState:
        """A state with no landmarks at ``pose (3,)`` (covariance ``pose_cov (3, 3)``, default 0)."""
        return EKFSLAMState(pose, pose_cov, capacity)

    def predict(self, state: EKFSLAMState, motion: ArrayLike, motion_cov: ArrayLike) -> EKFSLAMState:
        """Motion update with the increment ``motion (3,)`` of covariance ``motion_cov (3, 3)``.

        ``x <- x ⊕ motion``; ``P_xx <- F P_xx F^T + G Q G^T``, ``P_x,m <- F P_x,m`` with
        ``F = d(x ⊕ u)/dx``, ``G = d(x ⊕ u)/du``.  In place; returns ``state``.
        """
        u = np.asarray(motion, dtype=np.float64)
        Q = np.asarray(motion_cov, dtype=np.float64)
        if u.shape != (3,) or Q.shape != (3, 3):
            raise ValueError(f"predict: motion must be (3,) and motion_cov (3, 3), got {u.shape}, {Q.shape}")
        x = state.mean[:3]
        F, G = compose_jacobians(x, u)
        n = state.dim
        P = state.cov
        Prr = F @ P[:3, :3] @ F.T + G @ Q @ G.T
        P[:3, :3] = 0.5 * (Prr + Prr.T)
        if n > 3:
            P[:3, 3:n] = F @ P[:3, 3:n]
            P[3:n, :3] = P[:3, 3:n].T
        state.mean[:3] = compose(x, u)
        return state

    def _predict_obs(self, state: EKFSLAMState, slots: IntArray) -> tuple[Array, Array, Array]:
        x = state.mean[:3]
        m = state.mean[3 + 2 * slots[:, None] + np.arange(2)]
        zhat = self._geom.predict(x, m)
        Hr = self._geom.jacobian_pose(x, m)
        Hm = self._geom.jacobian_landmark(x, m)
        return zhat, Hr, Hm

    def _individual(
        self, state: EKFSLAMState, slots: IntArray, z: Array, R: Array
    ) -> tuple[Array, Array, Array, Array, tuple[Array, Array]]:
        """Innovations ``(k, M, 2)``, their covariances, ``d2``, ``log det S`` and Jacobians for all
        measurements ``z (k, 2)`` against landmarks ``slots (M,)``."""
        zhat, Hr, Hm = self._predict_obs(state, slots)
        P = state.cov
        cols = 3 + 2 * slots[:, None] + np.arange(2)  # (M, 2)
        Prr = P[:3, :3]
        Prm = P[:3][:, cols].transpose(1, 0, 2)  # (M, 3, 2)
        Pmm = P[cols[:, :, None], cols[:, None, :]]  # (M, 2, 2)
        HrT = np.swapaxes(Hr, -1, -2)
        HmT = np.swapaxes(Hm, -1, -2)
        cross = Hr @ Prm @ HmT
        S0 = Hr @ Prr @ HrT + cross + np.swapaxes(cross, -1, -2) + Hm @ Pmm @ HmT  # (M, 2, 2)
        S = S0[None] + R[:, None]
        nu = z[:, None, :] - zhat[None]
        nu[..., 1] = wrap_angle(nu[..., 1])
        d2, logdet = mahalanobis_sq(nu, S)
        return nu, S, d2, logdet, (Hr, Hm)

    def _joint_update(self, state: EKFSLAMState, pairs: list[tuple[int, int]], z: Array, R: Array) -> float:
        """Fuse measurements ``i`` with landmark slots ``j`` of ``pairs`` in one update; joint NIS."""
        if not pairs:
            return float("nan")
        ii = np.array([p[0] for p in pairs], dtype=np.int64)
        jj = np.array([p[1] for p in pairs], dtype=np.int64)
        zhat, Hr, Hm = self._predict_obs(state, jj)
        uniq, col = np.unique(jj, return_inverse=True)
        idx = np.concatenate([np.arange(3), (3 + 2 * uniq[:, None] + np.arange(2)).ravel()]).astype(np.int64)
        q = 2 * len(pairs)
        H = np.zeros((q, idx.shape[0]))
        nu = np.empty(q)
        Rm = np.zeros((q, q))
        for k in range(len(pairs)):
            r = slice(2 * k, 2 * k + 2)
            H[r, :3] = Hr[k]
            H[r, 3 + 2 * col[k] : 5 + 2 * col[k]] = Hm[k]
            nu[r] = z[ii[k]] - zhat[k]
            nu[2 * k + 1] = wrap_angle(nu[2 * k + 1])
            Rm[r, r] = R[ii[k]]
        nis = _joseph_update(state.mean, state.cov, state.dim, idx, H, nu, Rm)
        state.mean[2] = wrap_angle(state.mean[2])
        return float(nis)

    def add_landmark(self, state: EKFSLAMState, z: ArrayLike, R: ArrayLike, label: int) -> int:
        """Append a landmark initialized from the measurement ``z (2,)`` (covariance ``R (2, 2)``)
        at the current pose (sec. 10.2.3); returns its slot."""
        zz = np.asarray(z, dtype=np.float64)
        RR = np.asarray(R, dtype=np.float64)
        state._grow(1)
        x = state.mean[:3].copy()
        n = state.dim
        P = state.cov
        m = self._geom.inverse(x, zz)
        Gx = self._geom.inverse_jacobian_pose(x, zz)
        Gz = self._geom.inverse_jacobian_z(x, zz)
        Pmm = Gx @ P[:3, :3] @ Gx.T + Gz @ RR @ Gz.T
        P[n : n + 2, :n] = Gx @ P[:3, :n]
        P[:n, n : n + 2] = P[n : n + 2, :n].T
        P[n : n + 2, n : n + 2] = 0.5 * (Pmm + Pmm.T)
        state.mean[n : n + 2] = m
        slot = state.n_landmarks
        state.ids[slot] = label
        state.seen[slot] = 1
        state.counter[slot] = 1
        state.slot_of[int(label)] = slot
        state.n_landmarks += 1
        return slot

    def remove_landmarks(self, state: EKFSLAMState, slots: ArrayLike) -> None:
        """Delete landmark slots from the state (their rows and columns), ``O(n^2)``."""
        drop = np.zeros(state.n_landmarks, dtype=bool)
        drop[np.asarray(slots, dtype=np.int64)] = True
        if not drop.any():
            return
        keep = np.flatnonzero(~drop)
        dims = np.concatenate([np.arange(3), (3 + 2 * keep[:, None] + np.arange(2)).ravel()]).astype(np.int64)
        n = dims.shape[0]
        state.mean[:n] = state.mean[dims]
        state.cov[:n, :n] = state.cov[np.ix_(dims, dims)]
        L = keep.shape[0]
        for name in ("ids", "seen", "counter"):
            a = getattr(state, name)
            a[:L] = a[keep]
        state.ids[L:] = -1
        state.n_landmarks = L
        state.slot_of = {int(state.ids[k]): k for k in range(L)}

    def update(
        self,
        state: EKFSLAMState,
        z: ArrayLike,
        R: ArrayLike,
        ids: ArrayLike,
        *,
        max_range: float = np.inf,
        fov: float = 2.0 * np.pi,
    ) -> StepInfo:
        """Measurement update with the observations of one step (in place).

        Parameters
        ----------
        state : EKFSLAMState
        z : array_like, shape (k, 2)
            ``(range, bearing)``.
        R : array_like, shape (k, 2, 2)
        ids : array_like, shape (k,)
            Landmark identities (used with known association; ``-1`` measurements are discarded).
        max_range, fov : float
            Sensor range and field of view for the existence counters (``prune``).

        Returns
        -------
        StepInfo
        """
        zz = np.asarray(z, dtype=np.float64).reshape(-1, 2)
        k = zz.shape[0]
        RR = np.asarray(R, dtype=np.float64).reshape(-1, 2, 2)
        ii = np.asarray(ids, dtype=np.int64).reshape(-1)
        if RR.shape[0] != k or ii.shape[0] != k:
            raise ValueError(f"update: z {zz.shape}, R {RR.shape} and ids {ii.shape} must have k = {k} rows")
        cfg = self.config
        assoc = np.full(k, -1, dtype=np.int64)
        new = np.zeros(k, dtype=bool)
        if k == 0:
            return StepInfo(assoc, new, float("nan"), 0, self._prune(state, [], max_range, fov))
        pairs: list[tuple[int, int]] = []
        to_add: list[tuple[int, int]] = []  # (measurement, label)
        restart: list[int] = []  # slots to initialize again (known association)
        if not cfg.unknown_association:
            seen_new: set[int] = set()
            slots = np.array([state.slot_of.get(int(i), -1) if i >= 0 else -1 for i in ii], dtype=np.int64)
            have = np.flatnonzero(slots >= 0)
            if have.size:
                ok = np.ones(have.size, dtype=bool)
                if cfg.outlier is not None:
                    nu, S, d2, _, _ = self._individual(state, slots[have], zz[have], RR[have])
                    ok = d2[np.arange(have.size), np.arange(have.size)] < self._outlier_gate
                pairs = [(int(i), int(slots[i])) for i, g in zip(have, ok) if g]
                for i, g in zip(have, ok):
                    if not g and state.seen[slots[i]] <= cfg.reinitialize_seen:
                        restart.append(int(slots[i]))
                        to_add.append((int(i), int(ii[i])))
            for i in np.flatnonzero((slots < 0) & (ii >= 0)):
                if int(ii[i]) not in seen_new and zz[i, 0] > cfg.min_new_range:
                    seen_new.add(int(ii[i]))
                    to_add.append((int(i), int(ii[i])))
        else:
            L = state.n_landmarks
            if L > 0:
                slots_all = np.arange(L, dtype=np.int64)
                nu, S, d2, logdet, (Hr, Hm) = self._individual(state, slots_all, zz, RR)
                gated = d2 < self._gate
                if cfg.association == "jcbb":
                    cand = np.flatnonzero(gated.any(axis=0))
                    a = np.full(k, -1, dtype=np.int64)
                    if cand.size:
                        P = state.cov
                        cols = (3 + 2 * cand[:, None] + np.arange(2)).ravel()
                        Ppl = P[:3][:, cols].reshape(3, cand.size, 2).transpose(1, 0, 2)
                        Pll = P[np.ix_(cols, cols)].reshape(cand.size, 2, cand.size, 2).transpose(0, 2, 1, 3)
                        res = jcbb(
                            nu[:, cand],
                            np.broadcast_to(Hr[cand][None], (k, cand.size, 2, 3)),
                            np.broadcast_to(Hm[cand][None], (k, cand.size, 2, 2)),
                            P[:3, :3],
                            Ppl,
                            Pll,
                            RR,
                            compatible=gated[:, cand],
                            alpha=cfg.jcbb_alpha,
                            max_nodes=cfg.jcbb_max_nodes,
                        )
                        a = np.where(res.assignment >= 0, cand[np.maximum(res.assignment, 0)], -1)
                else:
                    cost = d2 + logdet if cfg.association == "ml" else d2.copy()
                    cost[~gated] = np.inf
                    a = nearest_neighbor(cost)
                pairs = [(int(i), int(a[i])) for i in range(k) if a[i] >= 0]
                fresh = (a < 0) & (d2.min(axis=1) > self._new_gate)
            else:
                fresh = np.ones(k, dtype=bool)
            for i in np.flatnonzero(fresh):
                if zz[i, 0] > cfg.min_new_range:
                    to_add.append((int(i), state.next_label))
                    state.next_label += 1
        nis = self._joint_update(state, pairs, zz, RR)
        observed = []
        for i, j in pairs:
            assoc[i] = state.ids[j]
            state.seen[j] += 1
            observed.append(j)
        labels = [int(state.ids[j]) for j in restart]
        pruned = self._prune(state, observed, max_range, fov)  # before the new ones (counter 1)
        if labels:  # pruning may have renumbered the slots
            self.remove_landmarks(state, [state.slot_of[lb] for lb in labels if lb in state.slot_of])
        for i, label in to_add:
            self.add_landmark(state, zz[i], RR[i], label)
            assoc[i] = label
            new[i] = True
        return StepInfo(assoc, new, nis, 2 * len(pairs), pruned)

    def _prune(self, state: EKFSLAMState, observed: list[int], max_range: float, fov: float) -> int:
        if not self.config.prune or state.n_landmarks == 0:
            return 0
        L = state.n_landmarks
        obs = np.zeros(L, dtype=bool)
        obs[np.asarray(observed, dtype=np.int64)] = True
        zhat = self._geom.predict(state.mean[:3], state.mean[3 : state.dim].reshape(-1, 2))
        in_view = (zhat[:, 0] < max_range) & (np.abs(zhat[:, 1]) < 0.5 * fov)
        c = state.counter[:L]
        c[obs] += 1
        c[in_view & ~obs] -= 1
        gone = np.flatnonzero(c < 0)
        if gone.size:
            self.remove_landmarks(state, gone)
        return int(gone.size)

    def step(
        self,
        state: EKFSLAMState,
        motion: ArrayLike,
        motion_cov: ArrayLike,
        z: ArrayLike,
        R: ArrayLike,
        ids: ArrayLike,
        **kw,
    ) -> tuple[EKFSLAMState, StepInfo]:
        """Predict with ``motion`` then update with the observations (in place); ``kw`` go to
        :meth:`update`."""
        self.predict(state, motion, motion_cov)
        return state, self.update(state, z, R, ids, **kw)

    # -- whole logs ------------------------------------------------------------------------------

    def run(
        self,
        log: LandmarkLog,
        *,
        pose_cov: ArrayLike | None = None,
        progress=None,
        callback=None,
    ) -> LandmarkSLAMResult:
        """Run over every step of ``log``.

        Parameters
        ----------
        log : LandmarkLog
        pose_cov : array_like, shape (3, 3), optional
            Initial pose covariance (default 0: the map frame is the first pose).
        progress : tqdm-like, optional
            ``update(1)`` is called per step.
        callback : callable, optional
            ``callback(s, state, info)`` after each step (e.g. to record full covariances).

        Returns
        -------
        LandmarkSLAMResult
            On ``KeyboardInterrupt`` after the first step, the result of the steps done
            (``stats["interrupted"]``), the same as that of a run over ``log.slice_steps`` of them.

        Notes
        -----
        Interrupts as in :func:`pfslam.slam.frontends.base.finished_steps`.
        """
        t0 = time.perf_counter()
        S = log.n_steps
        state = self.initial_state(log.initial_pose, pose_cov, capacity=max(len(log.known_ids), 32))
        poses = np.empty((S, 3))
        covs = np.empty((S, 3, 3))
        assoc = np.full(log.n_observations, -1, dtype=np.int64)
        nis = np.full(S, np.nan)
        dof = np.zeros(S, dtype=np.int64)
        counts = [0, 0]  # new landmarks, pruned ones (of the steps finished)

        def step(s: int) -> None:
            if s > 0:
                self.predict(state, log.motion[s], log.motion_cov[s])
            z, R, ids = log.observations(s)
            info = self.update(state, z, R, ids, max_range=log.max_range, fov=log.fov)
            a = int(log.obs_offsets[s])
            assoc[a : a + z.shape[0]] = info.associations
            nis[s] = info.nis
            dof[s] = info.dof
            poses[s] = state.mean[:3]
            covs[s] = state.cov[:3, :3]
            step_new, step_pruned = int(info.new.sum()), int(info.pruned)
            if callback is not None:
                callback(s, state, info)
            if progress is not None:
                progress.update(1)
            counts[0] += step_new
            counts[1] += step_pruned

        done, interrupted, kept = run_steps(
            S, step, lambda: _landmarks_of(state), with_callback=callback is not None
        )
        n_new, n_pruned = counts
        if done < S:
            log, S = finished_steps(log, done), done
            poses, covs, nis, dof = poses[:S], covs[:S], nis[:S], dof[:S]
            assoc = assoc[: log.n_observations]
        landmarks, landmark_covs, landmark_ids, landmark_seen = kept
        elapsed = time.perf_counter() - t0
        return LandmarkSLAMResult(
            algorithm="ekf",
            times=log.times.copy(),
            poses=poses,
            filtered_poses=poses.copy(),
            pose_covs=covs,
            landmarks=landmarks,
            landmark_covs=landmark_covs,
            landmark_ids=landmark_ids,
            landmark_seen=landmark_seen,
            associations=assoc,
            odom_times=log.odom_times.copy(),
            trajectory=trajectory_at_odometry(log, poses),
            ess=np.ones(S),
            resampled=np.zeros(S, dtype=bool),
            timings={"total": elapsed, "per_step": elapsed / max(S, 1)},
            params=asdict(self.config),
            stats={
                "steps": S,
                "observations": int(log.n_observations),
                "paired": int(np.sum(dof) // 2),
                "new_landmarks": n_new,
                "pruned_landmarks": n_pruned,
                "discarded": int(np.sum(assoc < 0)),
                "nis": nis,
                "nis_dof": dof,
                "interrupted": interrupted,
            },
        )


def _landmarks_of(state: EKFSLAMState) -> tuple[Array, Array, IntArray, IntArray]:
    """What a run's result takes from the state: landmark means ``(L, 2)``, marginal covariances
    ``(L, 2, 2)``, identities and observation counts ``(L,)`` (copies)."""
    L = state.n_landmarks
    return state.landmarks, state.landmark_covs, state.ids[:L].copy(), state.seen[:L].copy()
