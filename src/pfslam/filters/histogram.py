"""Discrete (histogram / grid) Bayes filter over a regular grid in 1-D, 2-D or 3-D.

Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 4.1 (discrete Bayes filter, Table 4.1) and
sec. 2.4.2 (the door-world example), and ch. 8.2 (grid localization).  The belief is a
probability mass per grid cell, kept as **log-probabilities** ``log_belief`` of the grid's
shape, normalized so that ``sum(exp(log_belief)) == 1``.

* :meth:`HistogramFilter.predict` -- ``bel'(x_j) = sum_i p(x_j | x_i, u) bel(x_i)`` for a
  shift-invariant motion given as a convolution kernel over cell displacements (any dimension,
  periodic axes wrap around, mass moved off a non-periodic edge is lost and the belief is
  renormalized), or for a general transition given as a callable returning the full
  ``(n_cells, n_cells)`` log-transition matrix (``O(n_cells^2)``; columns are normalized so that
  no mass leaves the grid).
* :meth:`HistogramFilter.update` -- ``bel(x) ∝ p(z | x) bel'(x)``, with the log-likelihood
  given per cell or as a callable evaluated at the cell centres; optionally returns the log
  evidence ``log p(z | z_{1:t-1})``.

Grid layout: axis ``k`` has ``shape[k]`` cells of size ``resolution[k]`` starting at
``origin[k]`` (the outer corner of cell 0, as in ``docs/design.md``); the centre of cell ``i``
is ``origin + (i + 0.5) * resolution``.  Axes listed in ``periodic`` wrap (a heading axis with
``origin = -pi``, ``shape * resolution = 2 pi``).  The mass outside the grid is not represented.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal, overload

import numpy as np
import scipy.ndimage
import scipy.special
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["HistogramFilter"]


def _per_axis(v: ArrayLike, d: int, name: str) -> Array:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(d, float(a))
    if a.shape != (d,):
        raise ValueError(f"HistogramFilter: {name} must be a scalar or have shape ({d},), got {a.shape}")
    return a


class HistogramFilter:
    """Discrete Bayes filter on a regular grid.

    Parameters
    ----------
    shape : int or tuple of int
        Number of cells per axis (1 to 3 axes).
    origin : float or array_like, shape (d,), default 0
        Outer corner of cell ``(0, ..., 0)``.
    resolution : float or array_like, shape (d,), default 1
        Cell size per axis (positive).
    periodic : sequence of int, default ()
        Axes that wrap around (headings).  Means on these axes are circular.
    """

    def __init__(
        self,
        *,
        shape: int | Sequence[int],
        origin: float | ArrayLike = 0.0,
        resolution: float | ArrayLike = 1.0,
        periodic: Sequence[int] = (),
    ) -> None:
        shp = (int(shape),) if np.ndim(shape) == 0 else tuple(int(s) for s in shape)  # type: ignore[arg-type]
        if not 1 <= len(shp) <= 3 or min(shp) < 1:
            raise ValueError(f"HistogramFilter: shape must have 1 to 3 positive sizes, got {shp}")
        d = len(shp)
        self.shape: tuple[int, ...] = shp
        self.ndim = d
        self.origin = _per_axis(origin, d, "origin")
        self.resolution = _per_axis(resolution, d, "resolution")
        if not (self.resolution > 0).all():
            raise ValueError(f"HistogramFilter: resolution must be positive, got {self.resolution}")
        per = []
        for k in periodic:
            k = int(k)
            if not -d <= k < d:
                raise ValueError(f"HistogramFilter: periodic axis {k} out of range for {d} axes")
            per.append(k % d)
        self.periodic: tuple[int, ...] = tuple(sorted(set(per)))

    # -- geometry -------------------------------------------------------------------------

    @property
    def n_cells(self) -> int:
        """Total number of cells."""
        return int(np.prod(self.shape))

    @property
    def cell_volume(self) -> float:
        """Product of the resolutions."""
        return float(np.prod(self.resolution))

    @property
    def centers(self) -> tuple[Array, ...]:
        """Cell centres per axis: tuple of ``d`` arrays of shapes ``(shape[k],)``."""
        return tuple(
            self.origin[k] + (np.arange(n) + 0.5) * self.resolution[k] for k, n in enumerate(self.shape)
        )

    @property
    def points(self) -> Array:
        """All cell centres, ``(n_cells, d)``, in C order of the grid (``ravel`` order)."""
        grids = np.meshgrid(*self.centers, indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=-1)

    def _check_belief(self, log_belief: ArrayLike, name: str) -> Array:
        lb = np.asarray(log_belief, dtype=np.float64)
        if lb.shape != self.shape:
            raise ValueError(f"{name}: log_belief must have the grid shape {self.shape}, got {lb.shape}")
        if np.isnan(lb).any() or np.isposinf(lb).any():
            raise ValueError(f"{name}: log_belief contains NaN or +inf")
        return lb

    @staticmethod
    def _normalize(lb: Array, name: str) -> tuple[Array, float]:
        m = lb.max()
        if m == -np.inf:
            raise ValueError(f"{name}: the belief has no mass left (all cells have probability 0)")
        s = float(np.log(np.exp(lb - m).sum()))
        return (lb - m) - s, float(m) + s

    # -- beliefs --------------------------------------------------------------------------

    def uniform(self) -> Array:
        """Uniform log-belief of the grid shape."""
        return np.full(self.shape, -np.log(self.n_cells))

    def from_log_density(self, log_density: Callable[[Array], ArrayLike]) -> Array:
        """Log-belief from a log-density evaluated at the cell centres (midpoint rule).

        Parameters
        ----------
        log_density : callable
            ``log_density(points (n_cells, d)) -> (n_cells,)``.
        """
        v = np.asarray(log_density(self.points), dtype=np.float64)
        if v.shape != (self.n_cells,):
            raise ValueError(f"from_log_density: expected shape ({self.n_cells},), got {v.shape}")
        lb = self._check_belief(v.reshape(self.shape), "from_log_density")
        return self._normalize(lb, "from_log_density")[0]

    def prob(self, log_belief: ArrayLike) -> Array:
        """Cell probabilities ``exp(log_belief)`` (grid shape)."""
        return np.exp(self._check_belief(log_belief, "prob"))

    def mean(self, log_belief: ArrayLike) -> Array:
        """Mean position ``(d,)``; circular on periodic axes (returned inside the axis range)."""
        p = self.prob(log_belief)
        mu = np.empty(self.ndim)
        for k, c in enumerate(self.centers):
            pk = p.sum(axis=tuple(j for j in range(self.ndim) if j != k))
            if k in self.periodic:
                period = self.shape[k] * self.resolution[k]
                a = 2.0 * np.pi * (c - self.origin[k]) / period
                ang = np.arctan2(pk @ np.sin(a), pk @ np.cos(a)) % (2.0 * np.pi)
                mu[k] = self.origin[k] + ang * period / (2.0 * np.pi)
            else:
                mu[k] = pk @ c
        return mu

    def cov(self, log_belief: ArrayLike) -> Array:
        """Covariance ``(d, d)`` of the cell centres; periodic residuals are wrapped to half a period."""
        p = self.prob(log_belief).ravel()
        mu = self.mean(log_belief)
        r = self.points - mu
        for k in self.periodic:
            period = self.shape[k] * self.resolution[k]
            r[:, k] = (r[:, k] + 0.5 * period) % period - 0.5 * period
        c = (r * p[:, None]).T @ r
        return 0.5 * (c + c.T)

    def argmax(self, log_belief: ArrayLike) -> Array:
        """Centre ``(d,)`` of the most probable cell."""
        lb = self._check_belief(log_belief, "argmax")
        idx = np.unravel_index(int(np.argmax(lb)), self.shape)
        return np.array([self.origin[k] + (i + 0.5) * self.resolution[k] for k, i in enumerate(idx)])

    # -- motion kernels -------------------------------------------------------------------

    def gaussian_kernel(self, shift: ArrayLike, cov: ArrayLike, *, n_sigma: float = 5.0) -> Array:
        """Convolution kernel of a Gaussian displacement ``N(shift, cov)`` in world units.

        The kernel holds the displacement density at every cell offset ``k * resolution``
        within ``|shift| + n_sigma * sigma`` per axis, normalized to sum 1; its size is odd with
        the zero displacement at the centre.

        Parameters
        ----------
        shift : array_like, shape (d,)
        cov : array_like, shape (d, d)
        n_sigma : float, default 5
        """
        mu = _per_axis(shift, self.ndim, "shift")
        C = np.atleast_2d(np.asarray(cov, dtype=np.float64))
        if C.shape != (self.ndim, self.ndim):
            d = self.ndim
            raise ValueError(f"gaussian_kernel: cov must have shape ({d}, {d}), got {C.shape}")
        sd = np.sqrt(np.diag(C))
        half = np.ceil((np.abs(mu) + n_sigma * sd) / self.resolution).astype(int)
        axes = [np.arange(-h, h + 1) * r for h, r in zip(half, self.resolution)]
        grids = np.meshgrid(*axes, indexing="ij")
        dx = np.stack([g.ravel() for g in grids], axis=-1) - mu
        try:
            Cinv = np.linalg.inv(C)
        except np.linalg.LinAlgError as exc:
            raise ValueError("gaussian_kernel: cov is singular") from exc
        q = np.einsum("ni,ij,nj->n", dx, Cinv, dx)
        k = np.exp(-0.5 * (q - q.min())).reshape(grids[0].shape)
        return k / k.sum()

    # -- filter steps ---------------------------------------------------------------------

    def predict(
        self,
        log_belief: ArrayLike,
        transition: ArrayLike | Callable[[Array], ArrayLike],
    ) -> Array:
        """Prediction (motion) step.

        Parameters
        ----------
        log_belief : array_like, grid shape
        transition : ndarray or callable
            * ndarray with one axis per grid axis, odd sizes: a shift-invariant kernel;
              ``kernel[c + delta]`` (``c`` = centre index) is the probability of moving by
              ``delta`` cells.  Non-negative; normalized here.
            * callable ``transition(points (n_cells, d)) -> (n_cells, n_cells)``: log transition
              probabilities ``logT[j, i] = log p(x_t = cell j | x_{t-1} = cell i)`` in ravel
              order; each column is normalized here.

        Returns
        -------
        ndarray, grid shape
            Normalized predicted log-belief.
        """
        lb = self._check_belief(log_belief, "predict")
        if callable(transition):
            return self.predict_matrix(lb, transition(self.points))
        k = np.asarray(transition, dtype=np.float64)
        if k.ndim != self.ndim or any(s % 2 == 0 for s in k.shape):
            raise ValueError(
                f"predict: a kernel needs {self.ndim} axes of odd size (centre = zero motion), got {k.shape}"
            )
        if not np.isfinite(k).all() or (k < 0).any() or k.sum() <= 0:
            raise ValueError("predict: kernel entries must be finite, non-negative and not all zero")
        k = k / k.sum()
        m = lb.max()
        if m == -np.inf:
            raise ValueError("predict: the belief has no mass")
        p = np.exp(lb - m)
        half = [s // 2 for s in k.shape]
        # Pad each axis by the kernel half-width: periodic axes wrap, others are zero (mass lost).
        padded = p
        for ax, h in enumerate(half):
            if h == 0:
                continue
            width = [(0, 0)] * self.ndim
            width[ax] = (h, h)
            mode = "wrap" if ax in self.periodic else "constant"
            padded = np.pad(padded, width, mode=mode)
        out = scipy.ndimage.convolve(padded, k, mode="constant", cval=0.0)
        crop = tuple(slice(h, h + n) for h, n in zip(half, self.shape))
        q = np.maximum(out[crop], 0.0)
        with np.errstate(divide="ignore"):
            lq = np.log(q) + m
        return self._normalize(lq, "predict")[0]

    def predict_matrix(self, log_belief: ArrayLike, log_transition: ArrayLike) -> Array:
        """Prediction with an explicit log-transition matrix ``(n_cells, n_cells)`` [to, from].

        Columns are normalized (log-sum-exp over the destination axis); a column that is all
        ``-inf`` is an error unless its cell has zero belief.
        """
        lb = self._check_belief(log_belief, "predict_matrix").ravel()
        n = self.n_cells
        lT = np.asarray(log_transition, dtype=np.float64)
        if lT.shape != (n, n):
            raise ValueError(f"predict_matrix: log_transition must have shape ({n}, {n}), got {lT.shape}")
        if np.isnan(lT).any() or np.isposinf(lT).any():
            raise ValueError("predict_matrix: log_transition contains NaN or +inf")
        col = scipy.special.logsumexp(lT, axis=0)
        dead = np.isneginf(col)
        if (dead & ~np.isneginf(lb)).any():
            raise ValueError("predict_matrix: a cell with belief mass has no transition (column all -inf)")
        col = np.where(dead, 0.0, col)
        lb_src = np.where(dead, -np.inf, lb)
        out = scipy.special.logsumexp(lT - col[None, :] + lb_src[None, :], axis=1)
        return self._normalize(out.reshape(self.shape), "predict_matrix")[0]

    @overload
    def update(
        self,
        log_belief: ArrayLike,
        log_likelihood: ArrayLike | Callable[[Array], ArrayLike],
        *,
        return_evidence: Literal[False] = ...,
    ) -> Array: ...

    @overload
    def update(
        self,
        log_belief: ArrayLike,
        log_likelihood: ArrayLike | Callable[[Array], ArrayLike],
        *,
        return_evidence: Literal[True],
    ) -> tuple[Array, float]: ...

    def update(
        self,
        log_belief: ArrayLike,
        log_likelihood: ArrayLike | Callable[[Array], ArrayLike],
        *,
        return_evidence: bool = False,
    ) -> Array | tuple[Array, float]:
        """Measurement step ``bel(x) ∝ p(z | x) bel'(x)``.

        Parameters
        ----------
        log_belief : array_like, grid shape
            Normalized predicted log-belief.
        log_likelihood : array_like (grid shape) or callable
            ``log p(z | x)`` per cell, or ``log_likelihood(points (n_cells, d)) -> (n_cells,)``
            evaluated at the cell centres.  ``-inf`` allowed.
        return_evidence : bool, default False
            Also return ``log sum_x p(z | x) bel'(x)``, the log predictive probability of ``z``.

        Returns
        -------
        ndarray, grid shape
            Normalized posterior log-belief (and the log evidence if asked for).

        Raises
        ------
        ValueError
            If the likelihood is zero wherever the belief is positive.
        """
        lb = self._check_belief(log_belief, "update")
        if callable(log_likelihood):
            ll = np.asarray(log_likelihood(self.points), dtype=np.float64)
            if ll.shape != (self.n_cells,):
                raise ValueError(f"update: likelihood callable must return ({self.n_cells},), got {ll.shape}")
            ll = ll.reshape(self.shape)
        else:
            ll = np.asarray(log_likelihood, dtype=np.float64)
            if ll.shape != self.shape:
                raise ValueError(f"update: log_likelihood must have grid shape {self.shape}, got {ll.shape}")
        if np.isnan(ll).any() or np.isposinf(ll).any():
            raise ValueError("update: log_likelihood contains NaN or +inf")
        with np.errstate(invalid="ignore"):
            s = np.where(np.isneginf(lb) | np.isneginf(ll), -np.inf, lb + ll)
        post, log_ev = self._normalize(s, "update")
        return (post, log_ev) if return_evidence else post
