"""KLD sampling: adapt the number of particles to the complexity of the belief.

Fox, "Adapting the sample size in particle filters through KLD-sampling", IJRR 22(12), 2003;
Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 8.3.7, Table 8.4.

With ``k`` histogram bins of the state space occupied by the belief, the number of samples that
keeps the Kullback-Leibler divergence between the sample-based maximum-likelihood estimate and the
true (binned) belief below ``err`` with probability ``1 - delta`` is

    n = chi2_{k-1, 1-delta} / (2 err)
      ~ (k - 1) / (2 err) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z_{1-delta})^3

(the second line is the Wilson-Hilferty approximation, Fox eq. 12).  During resampling samples are
drawn one at a time, the bins they fall into counted, and drawing stops once the count reaches the
bound for the bins seen so far (and at least ``n_min``, at most ``n_max``).

``kld_z`` is the upper standard normal quantile ``z_{1-delta}`` itself (2.326 for ``delta = 0.01``).
ROS AMCL's parameter of the same name is used the same way, but its default 0.99 is a *quantile*, not
a probability: it corresponds to ``delta = 0.16``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .kernels import bin_index_kernel

__all__ = ["KLDConfig", "bin_indices", "dense_bin_keys", "kld_bound", "kld_bound_exact", "occupied_bins"]


@dataclass(frozen=True)
class KLDConfig:
    """Parameters of KLD sampling.

    Attributes
    ----------
    n_min, n_max : int
        Bounds on the number of particles (``1 <= n_min <= n_max``).
    err : float
        Bound ``epsilon`` on the K-L divergence (``> 0``).
    z : float
        Upper standard normal quantile ``z_{1-delta}`` (``2.326`` for ``delta = 0.01``).
    bin_xy : float
        Histogram bin size in x and y [m].
    bin_theta : float
        Histogram bin size in heading [rad].
    """

    n_min: int = 500
    n_max: int = 5000
    err: float = 0.01
    z: float = 2.326
    bin_xy: float = 0.5
    bin_theta: float = math.radians(10.0)

    def __post_init__(self) -> None:
        if not (isinstance(self.n_min, int | np.integer) and isinstance(self.n_max, int | np.integer)):
            raise ValueError(
                f"KLDConfig: n_min and n_max must be integers, got {self.n_min!r}, {self.n_max!r}"
            )
        if not 1 <= self.n_min <= self.n_max:
            raise ValueError(
                f"KLDConfig: need 1 <= n_min <= n_max, got n_min={self.n_min}, n_max={self.n_max}"
            )
        if not self.err > 0:
            raise ValueError(f"KLDConfig: err must be > 0, got {self.err}")
        if not self.bin_xy > 0 or not self.bin_theta > 0:
            raise ValueError(f"KLDConfig: bin sizes must be > 0, got {self.bin_xy}, {self.bin_theta}")

    @classmethod
    def parse(cls, text: str, **kw) -> KLDConfig:
        """``"MIN:MAX"`` -> ``KLDConfig(n_min=MIN, n_max=MAX, **kw)``."""
        try:
            lo, hi = (int(v) for v in str(text).split(":"))
        except ValueError:
            raise ValueError(f"expected MIN:MAX particle counts (two integers), found {text!r}") from None
        return cls(n_min=lo, n_max=hi, **kw)


def kld_bound(k: ArrayLike, err: float, z: float) -> NDArray[np.float64]:
    """Fox's sample-size bound (Wilson-Hilferty form) for ``k`` occupied bins; any shape.

    Parameters
    ----------
    k : array_like of int
        Numbers of occupied bins (``>= 1``); the bound is 0 for ``k <= 1``.
    err : float
        K-L error bound ``epsilon > 0``.
    z : float
        Upper standard normal quantile ``z_{1-delta}``.

    Returns
    -------
    ndarray of float64, same shape as ``k``
    """
    if not err > 0:
        raise ValueError(f"kld_bound: err must be > 0, got {err}")
    ka = np.asarray(k, dtype=np.float64)
    km = np.maximum(ka - 1.0, 1.0)
    a = 2.0 / (9.0 * km)
    b = 1.0 - a + np.sqrt(a) * z
    return np.where(ka > 1, km / (2.0 * err) * b**3, 0.0)  # as the kernel used while drawing


def kld_bound_exact(k: ArrayLike, err: float, delta: float) -> NDArray[np.float64]:
    """The bound with the exact chi-square quantile: ``chi2.ppf(1 - delta, k - 1) / (2 err)``.

    For checking :func:`kld_bound`; uses :mod:`scipy.stats`.
    """
    from scipy.stats import chi2

    ka = np.asarray(k, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        out = np.where(ka > 1, chi2.ppf(1.0 - delta, np.maximum(ka - 1, 1)) / (2.0 * err), 0.0)
    return np.asarray(out, dtype=np.float64)


def bin_indices(poses: ArrayLike, bin_xy: float, bin_theta: float) -> tuple[NDArray[np.int64], int]:
    """Histogram-bin indices ``(N, 3)`` of poses ``(N, 3)`` and the number of heading bins."""
    p = np.ascontiguousarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"bin_indices: poses must have shape (N, 3), got {p.shape}")
    out = np.empty((p.shape[0], 3), dtype=np.int64)
    nt = bin_index_kernel(p, float(bin_xy), float(bin_theta), out)
    return out, int(nt)


def _scalar_keys(b: NDArray[np.int64], nt: int) -> NDArray[np.int64]:
    """One int64 per bin row ``(bx, by, bt)``."""
    if b.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    bx = b[:, 0] - b[:, 0].min()
    by = b[:, 1] - b[:, 1].min()
    ny = int(by.max()) + 1
    return (bx * ny + by) * nt + b[:, 2]


def dense_bin_keys(
    *pose_sets: ArrayLike, bin_xy: float, bin_theta: float
) -> tuple[list[NDArray[np.int64]], int]:
    """Bin every pose of several sets on one histogram.

    Returns dense bin ids ``0 .. K-1`` ``(N_s,)`` for each set and the number ``K`` of distinct bins.
    """
    idx = [bin_indices(p, bin_xy, bin_theta) for p in pose_sets]
    nt = idx[0][1]
    allb = np.concatenate([b for b, _ in idx], axis=0)
    keys = _scalar_keys(allb, nt)
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1).astype(np.int64)
    out = []
    start = 0
    for b, _ in idx:
        out.append(np.ascontiguousarray(inv[start : start + b.shape[0]]))
        start += b.shape[0]
    return out, int(uniq.shape[0])


def occupied_bins(poses: ArrayLike, bin_xy: float, bin_theta: float) -> int:
    """Number of distinct histogram bins occupied by poses ``(N, 3)``."""
    b, nt = bin_indices(poses, bin_xy, bin_theta)
    return int(np.unique(_scalar_keys(b, nt)).shape[0])
