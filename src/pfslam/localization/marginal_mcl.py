"""Monte Carlo localization with the marginal particle filter (MPF-MCL).

Klaas, de Freitas & Doucet, "Toward practical N^2 Monte Carlo: the marginal particle filter",
UAI 2005, sec. 3; the proposal is a mixture in the spirit of Mixture-MCL (Thrun, Fox, Burgard &
Dellaert, "Robust Monte Carlo localization for mobile robots", Artificial Intelligence 128, 2001;
*Probabilistic Robotics* sec. 8.3.7) and of the scan-matching proposal of Grisetti, Stachniss &
Burgard (IEEE T-RO 23(1), 2007).

The marginal weights
--------------------
With the previous belief ``sum_j W_j delta(x_{t-1}^j)`` the MPF draws ``x_i`` from a mixture over
all previous particles and weights it by the ratio of two mixtures::

    w_i  ∝  p(z | x_i) * sum_j W_j p(x_i | x_j, u)  /  sum_j W_j q(x_i | x_j, u, z).

With the motion model as the proposal the two sums cancel and the weight is ``p(z | x_i)``:
bootstrap MCL that resamples at every update.  The MPF pays only with a proposal that uses the
scan.  Here it is the *defensive mixture*

    q(x | x_j, u, z) = (1 - phi) p(x | x_j, u) + phi h(x | z),

``h`` a Gaussian around the pose found by matching the scan against the map, started from the last
estimate moved by the odometry (a deterministic local search on the scan log-likelihood, then a
Laplace fit: the covariance is the inverse of the finite-difference Hessian of ``-log p(z | x)``,
eigenvalues clipped, scaled by ``proposal_scale^2``).  ``h`` depends on the past and on ``z`` only,
not on the draws of this update, so ``sum_j W_j q = (1 - phi) P(x) + phi h(x)`` with the predictive
density ``P(x) = sum_j W_j p(x | x_j, u)``, and the weights are

    w_i = p(z | x_i) P(x_i) / ((1 - phi) P(x_i) + phi h(x_i)).

Why this proposal: the scan likelihood of a laser with 60-90 beams is far narrower (millimetres)
than the motion prediction (centimetres), so few motion samples land where the posterior is; the
``phi`` share drawn from ``h`` puts particles there, and the marginal weight evaluates each of them
against the whole predictive density instead of against the one ancestor it was paired with.  The
path-space weight of the same proposal, ``p(z|x) p(x|x_a) / ((1-phi) p(x|x_a) + phi h(x))`` with
the particle's own ancestor ``a`` (``weights="path"``, O(N), offered for comparison), has a larger
variance by Rao-Blackwell -- but only by as much as ``p(x|x_a)`` varies with ``a``: while tracking,
the previous cloud is narrower than the motion noise, so ``p(x|x_a)`` is close to ``P(x)`` for
every ancestor and the two weightings perform alike (measured: ``benchmarks/mpf_mcl_experiments.py``).
The defensive component bounds every weight by ``p(z|x) / (1 - phi)`` and keeps the filter right
where the scan matcher fails (a corridor, a wrong local optimum): there ``h`` is just a wasted share
of the samples.  ``round(phi N)`` samples come from ``h`` and the rest from the motion model with
ancestors drawn by the resampler (a deterministic-mixture allocation; the weights use the mixture
density, so they are valid for any allocation).

The O(N^2) sums
---------------
``P(x_i)`` needs every previous particle for every new one.  The motion model of MPF-MCL is
:class:`GaussianOdometryModel`: the pose ``x_j (+) u`` plus Gaussian noise isotropic in the plane,
a scale mixture over a few components (the extra-noise components of :class:`MCL`).  Its density is
then a sum of Gaussian kernels with one covariance per component, shared by all sources, so the
sums are :func:`pfslam.filters.kernels_n2.gaussian_log_kernel_sum`: exact (numba, blocked) while
``targets x sources x components <= exact_pairs``, the fast interpolation sum with relative error
``rtol`` beyond; sums of at most ``stream_pairs`` terms are one streaming pass over all components
(:func:`pfslam.filters.kernels_n2.njit_log_kernel_sum` with a compiled mixture kernel), which has no
per-call set-up.  Headings are unwrapped around the proposal mode (the MPF update runs only while the belief
is converged, so the cloud spans far less than pi); sources within reach of the cut also enter with
their ``+-2 pi`` images.  Targets whose weight cannot depend on ``P`` are not summed: for a motion
sample with ancestor ``a``, ``P(x_i) >= W_a p(x_i | x_a, u)``; when ``phi h(x_i)`` is below
``e^-36`` times ``(1 - phi)`` that bound, ``w_i = p(z|x_i) / (1 - phi)`` to a relative 2e-16.

Where MPF-MCL runs and where it hands over
------------------------------------------
The marginal update runs while the belief is converged (a single scan-matched mode makes sense),
nothing was injected and the scan has beams.  Otherwise (global localization, recovery after a
kidnapping, the first update, an odometry jump) the update is :meth:`MCL.step` itself -- the coarse
model, tempering, KLD sampling and augmented MCL as there.  After a marginal update the augmented
MCL averages are updated as in :class:`MCL`, and a drop of the fit injects random particles through
the same resampling.  Each marginal update is a resampling (the mixture draw); with KLD sampling the
count is Fox's bound for the histogram bins the previous particles occupy, within ``[n_min, n_max]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from pfslam.filters.kernels_n2 import gaussian_log_kernel_sum, njit_log_kernel_sum
from pfslam.geometry import between, compose, wrap_angle
from pfslam.models.motion import decompose
from pfslam.types import LaserScan

from .cluster import PoseEstimate, dominant_cluster
from .kld import kld_bound, occupied_bins
from .mcl import MCL, MCLState
from .refine import STENCIL as _STENCIL
from .refine import pattern_search

Array = NDArray[np.float64]

__all__ = ["GaussianOdometryModel", "MarginalMCL", "ScanProposal"]

_LOG_2PI = math.log(2.0 * math.pi)
#: ``phi h`` below ``exp(_PRUNE)`` times the lower bound of ``(1 - phi) P``: ``P`` not needed.
_PRUNE = -36.0


def _increment(u) -> Array:
    """Odometry increment ``(3,)`` from a pair ``(prev, cur)``, an array ``(2, 3)`` or an increment."""
    a = np.asarray(u, dtype=np.float64)
    if a.shape == (3,):
        return a
    if a.shape == (2, 3):
        return between(a[0], a[1])
    raise ValueError(f"u: expected an increment (3,) or a pair of poses (2, 3), got shape {a.shape}")


@njit(cache=True)
def _mixture_log_kernel(x, s, params):  # pragma: no cover - compiled
    """``log sum_c pi_c N(x; s, diag(sd_c^2))`` in 3-D; ``params`` = ``C`` rows of
    ``(log pi_c - log norm_c, 1/sd_x, 1/sd_y, 1/sd_theta)`` flattened."""
    dx = x[0] - s[0]
    dy = x[1] - s[1]
    dt = x[2] - s[2]
    c = params.shape[0] // 4
    mx = -np.inf
    vals = np.empty(c)
    for k in range(c):
        a = dx * params[4 * k + 1]
        b = dy * params[4 * k + 2]
        e = dt * params[4 * k + 3]
        v = params[4 * k] - 0.5 * (a * a + b * b + e * e)
        vals[k] = v
        if v > mx:
            mx = v
    if mx == -np.inf:
        return mx
    acc = 0.0
    for k in range(c):
        acc += math.exp(vals[k] - mx)
    return mx + math.log(acc)


@dataclass(frozen=True)
class GaussianOdometryModel:
    """Odometry motion with Gaussian noise isotropic in the plane (a scale mixture).

    ``x = x_j (+) u + e``, ``e ~ sum_c pi_c N(0, diag(s_c^2, s_c^2, t_c^2))`` for the odometry
    increment ``u`` (robot frame).  The base variances follow the odometry model of Thrun et al.
    sec. 5.4 at the measured increment ``(rot1, trans, rot2)``:
    ``s^2 = a3 trans^2 + a4 (rot1^2 + rot2^2) + min_xy^2`` (applied in every planar direction) and
    ``t^2 = a1 (rot1^2 + rot2^2) + 2 a2 trans^2 + min_theta^2``.  Each ``extra_noise`` entry
    ``(fraction, sigma_xy, sigma_theta)`` is a component with those variances added (the heavy tails
    of :class:`MCL`'s ``extra_noise``); the base component has the remaining fraction.

    The planar noise is isotropic so that the covariance of the density of ``x`` given ``x_j`` does
    not depend on the heading of ``x_j``: ``p(x | x_j, u)`` is a Gaussian kernel with a shared
    covariance per component, whose sums over ``j`` :mod:`pfslam.filters.kernels_n2` computes.
    (The rot1-trans-rot2 model's lateral noise, ``trans * std(rot1)``, is well below this
    isotropic ``s`` for the short increments between filter updates.)

    Parameters
    ----------
    alpha : (a1, a2, a3, a4)
    extra_noise : sequence of (fraction, sigma_xy [m], sigma_theta [rad])
    min_xy, min_theta : float
        Standard deviations added to every component [m], [rad] (standstill stays proper).
    """

    alpha: tuple[float, float, float, float] = (0.05, 0.005, 0.02, 0.005)
    extra_noise: tuple[tuple[float, float, float], ...] = ()
    min_xy: float = 0.002
    min_theta: float = 0.002

    def __post_init__(self) -> None:
        a = tuple(float(v) for v in self.alpha)
        if len(a) != 4 or not all(v >= 0 and math.isfinite(v) for v in a):
            raise ValueError(f"GaussianOdometryModel: alpha must be 4 numbers >= 0, got {self.alpha!r}")
        comps = []
        for c in self.extra_noise:
            try:
                f, sxy, sth = (float(v) for v in c)
            except (TypeError, ValueError):
                raise ValueError(
                    f"GaussianOdometryModel: extra_noise entries must be (fraction, sigma_xy, sigma_theta), "
                    f"got {c!r}"
                ) from None
            if not (0 < f <= 1 and sxy >= 0 and sth >= 0):
                raise ValueError(f"GaussianOdometryModel: bad extra_noise entry {c!r}")
            comps.append((f, sxy, sth))
        if sum(c[0] for c in comps) > 1 + 1e-12:
            raise ValueError(f"GaussianOdometryModel: extra_noise fractions sum to more than 1: {comps}")
        if not (self.min_xy > 0 and self.min_theta > 0):
            raise ValueError("GaussianOdometryModel: min_xy and min_theta must be > 0")
        object.__setattr__(self, "alpha", a)
        object.__setattr__(self, "extra_noise", tuple(comps))

    def components(self, u) -> tuple[Array, Array]:
        """Mixture of the noise for a control: log fractions ``(C,)`` and std ``(C, 3)``.

        Components with zero fraction are left out.
        """
        rel = _increment(u)
        rot1, trans, rot2 = decompose(np.zeros(3), rel)
        a1, a2, a3, a4 = self.alpha
        rr = rot1 * rot1 + rot2 * rot2
        vxy = a3 * trans * trans + a4 * rr + self.min_xy**2
        vth = a1 * rr + 2.0 * a2 * trans * trans + self.min_theta**2
        fr = [1.0 - sum(c[0] for c in self.extra_noise)]
        std = [(vxy, vxy, vth)]
        for f, sxy, sth in self.extra_noise:
            fr.append(f)
            std.append((vxy + sxy * sxy, vxy + sxy * sxy, vth + sth * sth))
        fr_a = np.array(fr)
        keep = fr_a > 1e-15
        return np.log(fr_a[keep]), np.sqrt(np.array(std)[keep])

    def sample(self, poses: ArrayLike, u, rng: np.random.Generator) -> Array:
        """Draw ``(N, 3)`` new poses for poses ``(N, 3)`` and control ``u`` (increment or pair)."""
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"GaussianOdometryModel.sample: poses must have shape (N, 3), got {p.shape}")
        logf, std = self.components(u)
        n = p.shape[0]
        cum = np.cumsum(np.exp(logf))
        c = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1], side="right"), len(cum) - 1)
        out = compose(p, _increment(u)) + rng.standard_normal((n, 3)) * std[c]
        out[:, 2] = wrap_angle(out[:, 2])
        return out

    def log_prob(self, new: ArrayLike, old: ArrayLike, u) -> Array:
        """``log p(new | old, u)`` with broadcasting over leading axes (``(..., 3)`` each)."""
        a = np.asarray(new, dtype=np.float64)
        b = np.asarray(old, dtype=np.float64)
        if a.shape[-1] != 3 or b.shape[-1] != 3:
            raise ValueError(
                f"GaussianOdometryModel.log_prob: poses must be (..., 3), got {a.shape}, {b.shape}"
            )
        logf, std = self.components(u)
        m = compose(b, _increment(u))
        d = a - m
        d = np.concatenate([d[..., :2], wrap_angle(d[..., 2:3])], axis=-1)
        terms = [
            lf - 0.5 * np.sum((d / s) ** 2, axis=-1) - 1.5 * _LOG_2PI - np.log(s).sum()
            for lf, s in zip(logf, std, strict=True)
        ]
        return np.logaddexp.reduce(np.stack(terms), axis=0)


@dataclass(frozen=True)
class ScanProposal:
    """The sensor-driven component ``h = N(mean, cov)`` of one update (a record, for tests and plots)."""

    mean: Array
    cov: Array
    start: Array
    iterations: int
    loglik: float

    def log_pdf(self, x: ArrayLike) -> Array:
        """``log h(x)`` for poses ``(N, 3)`` (heading difference wrapped)."""
        p = np.asarray(x, dtype=np.float64)
        d = p - self.mean
        d[:, 2] = wrap_angle(d[:, 2])
        L = np.linalg.cholesky(self.cov)
        z = np.linalg.solve(L, d.T)
        return -0.5 * (z * z).sum(axis=0) - 1.5 * _LOG_2PI - float(np.log(np.diag(L)).sum())

    def sample(self, n: int, rng: np.random.Generator) -> Array:
        """``n`` draws ``(n, 3)``."""
        L = np.linalg.cholesky(self.cov)
        out = self.mean + rng.standard_normal((n, 3)) @ L.T
        out[:, 2] = wrap_angle(out[:, 2])
        return out


class MarginalMCL(MCL):
    """MCL with marginal-particle-filter weights and a scan-matching mixture proposal.

    See the module notes.  All :class:`MCL` parameters apply (``extra_noise`` must be left out: the
    heavy tails belong in the :class:`GaussianOdometryModel`, whose density the weights need).

    Parameters
    ----------
    grid, sensor_model
        As :class:`MCL`.
    motion_model : GaussianOdometryModel
    proposal_fraction : float
        ``phi`` in ``[0, 1)``: share of the particles drawn from the scan-matched Gaussian ``h``
        (0: bootstrap MCL resampling at every update).
    weights : {"marginal", "path"}
        ``"marginal"``: the MPF weights (O(N^2) sums).  ``"path"``: the standard (path-space)
        importance weights of the same proposal, ``p(z|x) p(x|x_a) / ((1-phi) p(x|x_a) + phi h(x))``
        with the particle's own ancestor ``a`` (O(N); for comparison).
    sum_method : {"auto", "exact", "fast"}
        ``"auto"``: exact while ``targets * sources * components <= exact_pairs``, else fast.
    exact_pairs : int
        The default is the measured crossover for a tracking cloud (one core: 5,000 targets x 10,000
        sources x 3 components, exact 0.34 s, fast 0.28 s; at 1,000 x 2,000 exact 19 ms, fast 1.9 s).
    stream_pairs : int
        Exact sums up to this size run as one streaming pass over all components
        (:func:`~pfslam.filters.kernels_n2.njit_log_kernel_sum` with a compiled mixture kernel, no
        per-call set-up); larger ones as blocked Gaussian sums per component
        (:func:`~pfslam.filters.kernels_n2.gaussian_log_kernel_sum`, faster per pair).
    rtol : float
        Relative error of the fast sums.
    proposal_scale : float
        Standard deviations of ``h`` are this times the Laplace ones (``>= 1`` keeps ``h`` wider than
        the likelihood peak it approximates).
    match_step : (float, float)
        Initial step of the scan matcher's pattern search [m], [rad].
    match_tol : (float, float)
        Final step [m], [rad] (the search halves the step until it is below this).
    match_iters : int
        Maximum stencil evaluations.
    hessian_step : (float, float)
        Finite-difference step of the Laplace fit [m], [rad] (about a map cell: the likelihood field
        is bilinear between cells).
    proposal_std_min, proposal_std_max : (float, float)
        Clip of the standard deviations of ``h`` in x-y [m] and heading [rad] (a flat direction, e.g.
        along a corridor, gets the maximum).
    **kw
        Passed to :class:`MCL`.
    """

    def __init__(
        self,
        grid,
        motion_model: GaussianOdometryModel,
        sensor_model,
        *,
        proposal_fraction: float = 0.5,
        weights: str = "marginal",
        sum_method: str = "auto",
        exact_pairs: int = 150_000_000,
        stream_pairs: int = 100_000,
        rtol: float = 1e-4,
        proposal_scale: float = 1.25,
        match_step: tuple[float, float] = (0.08, 0.04),
        match_tol: tuple[float, float] = (0.004, 0.002),
        match_iters: int = 40,
        hessian_step: tuple[float, float] = (0.02, 0.01),
        proposal_std_min: tuple[float, float] = (0.004, 0.002),
        proposal_std_max: tuple[float, float] = (0.2, 0.1),
        **kw,
    ) -> None:
        if not isinstance(motion_model, GaussianOdometryModel):
            raise TypeError(
                "MarginalMCL: motion_model must be a GaussianOdometryModel (the weights need its density), "
                f"got {type(motion_model).__name__}"
            )
        if kw.get("extra_noise"):
            raise ValueError(
                "MarginalMCL: pass the extra noise to GaussianOdometryModel(extra_noise=...), not to MCL"
            )
        kw.pop("extra_noise", None)
        super().__init__(grid, motion_model, sensor_model, **kw)
        if not 0 <= proposal_fraction < 1:
            raise ValueError(f"MarginalMCL: proposal_fraction must be in [0, 1), got {proposal_fraction}")
        if weights not in ("marginal", "path"):
            raise ValueError(f"MarginalMCL: weights must be 'marginal' or 'path', got {weights!r}")
        if sum_method not in ("auto", "exact", "fast"):
            raise ValueError(f"MarginalMCL: sum_method must be 'auto', 'exact' or 'fast', got {sum_method!r}")
        if not proposal_scale > 0:
            raise ValueError(f"MarginalMCL: proposal_scale must be > 0, got {proposal_scale}")
        for name, v in (
            ("match_step", match_step),
            ("match_tol", match_tol),
            ("hessian_step", hessian_step),
            ("proposal_std_min", proposal_std_min),
            ("proposal_std_max", proposal_std_max),
        ):
            if len(v) != 2 or not all(float(x) > 0 for x in v):
                raise ValueError(f"MarginalMCL: {name} must be two positive numbers, got {v!r}")
        if any(a > b for a, b in zip(proposal_std_min, proposal_std_max, strict=True)):
            raise ValueError("MarginalMCL: proposal_std_min must not exceed proposal_std_max")
        if match_iters < 1 or exact_pairs < 0:
            raise ValueError("MarginalMCL: match_iters must be >= 1 and exact_pairs >= 0")
        self.proposal_fraction = float(proposal_fraction)
        self.weights_kind = weights
        self.sum_method = sum_method
        self.exact_pairs = int(exact_pairs)
        self.stream_pairs = int(stream_pairs)
        self.rtol = float(rtol)
        self.proposal_scale = float(proposal_scale)
        self.match_step = (float(match_step[0]), float(match_step[1]))
        self.match_tol = (float(match_tol[0]), float(match_tol[1]))
        self.match_iters = int(match_iters)
        self.hessian_step = (float(hessian_step[0]), float(hessian_step[1]))
        self.proposal_std_min = (float(proposal_std_min[0]), float(proposal_std_min[1]))
        self.proposal_std_max = (float(proposal_std_max[0]), float(proposal_std_max[1]))

    # ---------------------------------------------------------------------------- the proposal

    def scan_proposal(self, start: ArrayLike, scan: LaserScan, *, beams=None) -> ScanProposal:
        """Match ``scan`` against the map from robot pose ``start`` (3,) and fit ``h`` (Laplace).

        Pattern search on the (tempered) scan log-likelihood over the 3 x 3 x 3 stencil of the
        current step, moving to the best pose and halving the step when the centre is best, then the
        Hessian of ``-log p(z|x)`` by central differences (``hessian_step``); its inverse, with the
        standard deviations clipped to ``[proposal_std_min, proposal_std_max]`` and multiplied by
        ``proposal_scale``, is the covariance.  Deterministic (draws nothing).
        """
        x = self._pose3(start, "scan_proposal: start").copy()
        r, a, zmax = self.select_beams(scan) if beams is None else beams
        off = self._offset(scan)
        beta = self.likelihood_power

        def f(P):
            ll = self.weigher.loglik(np.ascontiguousarray(P), off, r, a, zmax)
            return beta * np.where(np.isnan(ll), -np.inf, ll)

        x, best, it = pattern_search(f, x, self.match_step, self.match_tol, self.match_iters)
        hx, ht = self.hessian_step
        h = np.array([hx, hx, ht])
        P = x + _STENCIL * h
        v = f(P)
        cov = self._laplace(v, h)
        return ScanProposal(
            mean=x, cov=cov, start=np.asarray(start, dtype=np.float64).copy(), iterations=it, loglik=best
        )

    def _laplace(self, v: Array, h: Array) -> Array:
        """Covariance from the stencil values ``v (27,)`` of the log-likelihood (Hessian, clipped)."""
        if not np.isfinite(v).all():
            return np.diag(np.square(self.proposal_scale * np.array(self._max3())))
        val = {tuple(int(c) for c in o): float(vv) for o, vv in zip(_STENCIL, v, strict=True)}
        H = np.empty((3, 3))
        e = np.eye(3, dtype=int)
        c0 = val[(0, 0, 0)]
        for i in range(3):
            ei = tuple(e[i])
            mi = tuple(-e[i])
            H[i, i] = (val[ei] - 2 * c0 + val[mi]) / (h[i] * h[i])
            for j in range(i + 1, 3):
                pp = tuple(e[i] + e[j])
                pm = tuple(e[i] - e[j])
                mp = tuple(-e[i] + e[j])
                mm = tuple(-e[i] - e[j])
                H[i, j] = H[j, i] = (val[pp] - val[pm] - val[mp] + val[mm]) / (4 * h[i] * h[j])
        # information of the scan in scaled coordinates (heading in units of ell = smin_xy / smin_th)
        lo = np.array([self.proposal_std_min[0]] * 2 + [self.proposal_std_min[1]])
        hi = np.array([self.proposal_std_max[0]] * 2 + [self.proposal_std_max[1]])
        ell = lo[0] / lo[2]
        D = np.array([1.0, 1.0, 1.0 / ell])
        info = -H * D[:, None] * D[None, :]
        info = 0.5 * (info + info.T)
        ev, U = np.linalg.eigh(info)
        s_lo, s_hi = lo[0], float(max(hi[0], hi[2] * ell))
        ev = np.clip(ev, 1.0 / s_hi**2, 1.0 / s_lo**2)
        cov_s = (U / ev) @ U.T
        cov = cov_s * D[:, None] * D[None, :]
        # clip the marginal standard deviations to the box as well
        sd = np.sqrt(np.diag(cov))
        fac = np.clip(sd, lo, hi) / sd
        cov = cov * fac[:, None] * fac[None, :]
        return (self.proposal_scale**2) * 0.5 * (cov + cov.T)

    def _max3(self) -> tuple[float, float, float]:
        return (self.proposal_std_max[0], self.proposal_std_max[0], self.proposal_std_max[1])

    # ------------------------------------------------------------------------ the O(N^2) sums

    def log_predictive(
        self,
        x: ArrayLike,
        prev: ArrayLike,
        W: ArrayLike,
        u,
        *,
        ref: float | None = None,
        method: str | None = None,
    ) -> Array:
        """``log P(x_i) = log sum_j W_j p(x_i | x_j, u)`` for targets ``(n, 3)``, sources ``(M, 3)``.

        Gaussian kernel sums per mixture component (:func:`gaussian_log_kernel_sum`), exact or fast
        (``method``, default ``sum_method``).  Headings are unwrapped around ``ref`` (default the
        circular mean of the targets); sources within reach of the cut at ``ref +- pi`` also enter
        with their ``+-2 pi`` images.
        """
        xx = np.asarray(x, dtype=np.float64)
        pv = np.asarray(prev, dtype=np.float64)
        w = np.asarray(W, dtype=np.float64)
        if xx.ndim != 2 or xx.shape[1] != 3 or pv.ndim != 2 or pv.shape[1] != 3 or w.shape != (pv.shape[0],):
            raise ValueError(
                f"log_predictive: need x (n, 3), prev (M, 3), W (M,); got {xx.shape}, {pv.shape}, {w.shape}"
            )
        if xx.shape[0] == 0:
            return np.zeros(0)
        logf, std = self.motion_model.components(u)
        mu = compose(pv, _increment(u))
        if ref is None:
            ref = float(np.arctan2(np.sin(xx[:, 2]).mean(), np.cos(xx[:, 2]).mean()))
        t = xx.copy()
        t[:, 2] = ref + wrap_angle(xx[:, 2] - ref)
        s = mu.copy()
        s[:, 2] = ref + wrap_angle(mu[:, 2] - ref)
        with np.errstate(divide="ignore"):
            lw = np.log(w)
        reach = 10.0 * float(std[:, 2].max())
        near = np.abs(s[:, 2] - ref) > math.pi - reach
        if near.any():
            up = s[near].copy()
            up[:, 2] += 2 * math.pi
            dn = s[near].copy()
            dn[:, 2] -= 2 * math.pi
            s = np.concatenate([s, up, dn])
            lw = np.concatenate([lw, lw[near], lw[near]])
        meth = method or self.sum_method
        pairs = t.shape[0] * s.shape[0] * len(logf)
        if meth == "auto":
            meth = "exact" if pairs <= self.exact_pairs else "fast"
        if meth == "exact" and pairs <= self.stream_pairs:
            # small sums: one streaming pass over all components (no per-call set-up)
            prm = np.stack(
                [
                    logf - 1.5 * _LOG_2PI - np.log(std).sum(axis=1),
                    1 / std[:, 0],
                    1 / std[:, 1],
                    1 / std[:, 2],
                ],
                axis=1,
            ).reshape(-1)
            return njit_log_kernel_sum(_mixture_log_kernel, t, s, prm, lw)
        terms = []
        for lf, sd in zip(logf, std, strict=True):
            cov = np.diag(sd * sd)
            if meth == "fast":
                try:
                    v = gaussian_log_kernel_sum(t, s, cov, lw, method="fast", rtol=self.rtol)
                except (ValueError, MemoryError):  # grid too large for a wide cloud: exact
                    v = gaussian_log_kernel_sum(t, s, cov, lw, method="exact")
            else:
                v = gaussian_log_kernel_sum(t, s, cov, lw, method="exact")
            terms.append(lf + v)
        return np.logaddexp.reduce(np.stack(terms), axis=0)

    # ---------------------------------------------------------------------------------- step

    def _wants_marginal(self, state: MCLState, scan: LaserScan, odom: Array) -> Array | None:
        """The odometry increment of a marginal update, or ``None`` to run :meth:`MCL.step`."""
        if self.proposal_fraction == 0 or state.last_odom is None or state.n_updates == 0:
            return None
        if not state.converged or state.p_inject > 0 or state.provisional is not None:
            return None
        inc = between(state.last_odom, odom)
        if self.odom_jump is not None and math.hypot(inc[0], inc[1]) > self.odom_jump:
            return None
        accum = compose(state.accum, inc)
        moved = math.hypot(accum[0], accum[1]) >= self.update_min_d or abs(accum[2]) >= self.update_min_a
        return accum if moved else None

    def _count(self, state: MCLState) -> int:
        """Particles to draw: ``n_particles``, or with KLD sampling Fox's bound for the bins the
        (weighted) previous particles occupy, within ``[n_min, n_max]``."""
        if self.kld is None:
            return self.n_particles
        k = self.kld
        p = state.particles[state.logw > state.logw.max() - 30.0]  # bins holding any weight
        n = float(kld_bound(occupied_bins(p, k.bin_xy, k.bin_theta), k.err, k.z))
        return int(min(max(math.ceil(n), k.n_min), k.n_max))

    def step(
        self,
        state: MCLState,
        scan: LaserScan,
        odom_pose: ArrayLike | None = None,
        rng: np.random.Generator | None = None,
    ) -> tuple[MCLState, PoseEstimate]:
        """One update; the marginal update where it applies (module notes), else :meth:`MCL.step`.

        ``estimate.extra`` of a marginal update holds ``"marginal": True``, the ``"proposal"``
        (:class:`ScanProposal`), ``"n_summed"`` (targets whose predictive density was summed),
        ``"ess"`` and the phase timings.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError("step: rng must be a numpy.random.Generator")
        if not isinstance(scan, LaserScan):
            raise TypeError(f"step: scan must be a pfslam.types.LaserScan, got {type(scan).__name__}")
        odom = self._pose3(scan.odom_pose if odom_pose is None else odom_pose, "step: odom_pose")
        rel = self._wants_marginal(state, scan, odom)
        if rel is None:
            return super().step(state, scan, odom, rng)
        beams = self.select_beams(scan)
        if beams[0].shape[0] == 0:
            return super().step(state, scan, odom, rng)
        return self._marginal_step(state, scan, odom, rel, beams, rng)

    def _marginal_step(self, state, scan, odom, rel, beams, rng):
        t0 = time.perf_counter()
        timings = {}
        r, a, zmax = beams
        prev = np.ascontiguousarray(state.particles)
        W = state.weights
        n = self._count(state)
        phi = self.proposal_fraction
        n_h = int(round(phi * n))
        n_f = n - n_h
        u = (np.zeros(3), rel)
        # ---- proposal: motion share with ancestors from W, scan-matched share from h
        anc_f = np.asarray(self.resampler(W, n_f, rng), dtype=np.int64) if n_f else np.zeros(0, np.int64)
        xf = self.motion_model.sample(prev[anc_f], u, rng) if n_f else np.zeros((0, 3))
        t1 = time.perf_counter()
        start = compose(state.est_pose, rel)
        prop = self.scan_proposal(start, scan, beams=beams)
        xh = prop.sample(n_h, rng) if n_h else np.zeros((0, 3))
        anc_h = (
            np.asarray(self.resampler(W, n_h, rng), dtype=np.int64)
            if (n_h and self.weights_kind == "path")
            else np.zeros(n_h, np.int64)
        )
        x = np.ascontiguousarray(np.concatenate([xf, xh]))
        t2 = time.perf_counter()
        timings["motion"] = t2 - t0
        timings["proposal"] = t2 - t1
        # ---- weights
        ll = self.weigher.loglik(x, self._offset(scan), r, a, zmax)
        ll = self.likelihood_power * np.where(np.isnan(ll), -np.inf, ll)
        log_h = prop.log_pdf(x)
        l1, l2 = math.log1p(-phi), (math.log(phi) if phi > 0 else -np.inf)
        anc = np.concatenate([anc_f, anc_h])
        with np.errstate(divide="ignore"):
            log_own = self.motion_model.log_prob(x, prev[anc], u)
            lW = np.log(W)
        n_summed = 0
        if self.weights_kind == "path":
            log_pred = log_own
            log_q = np.logaddexp(l1 + log_own, l2 + log_h)
        else:
            log_pred = np.empty(n)
            # a motion sample whose weight cannot depend on P (see module notes) is not summed
            lower = l1 + lW[anc] + log_own
            skip = np.zeros(n, dtype=bool)
            skip[:n_f] = (l2 + log_h[:n_f]) - lower[:n_f] < _PRUNE
            need = np.flatnonzero(~skip)
            n_summed = int(need.size)
            log_pred[skip] = 0.0
            if need.size:
                log_pred[need] = self.log_predictive(x[need], prev, W, u, ref=float(prop.mean[2]))
            log_q = np.where(skip, l1, np.logaddexp(l1 + log_pred, l2 + log_h))
            log_pred = np.where(skip, 0.0, log_pred)
        with np.errstate(invalid="ignore"):
            logw = ll + log_pred - log_q
        logw = np.where(np.isneginf(ll), -np.inf, logw)
        timings["sums"] = time.perf_counter() - t2
        w_slow, w_fast = state.w_slow, state.w_fast
        if not np.isfinite(logw).any():
            logw = np.zeros(n)
        m = float(logw.max())
        w = np.exp(logw - m)
        lse = m + math.log(float(w.sum()))
        logw = logw - lse
        w = w / w.sum()
        if self.alpha_fast > 0:
            w_avg = self.fit(x[int(np.argmax(logw))], scan, beams=beams)
            w_slow = w_avg if w_slow <= 0 else w_slow + self.alpha_slow * (w_avg - w_slow)
            w_fast = w_avg if w_fast <= 0 else w_fast + self.alpha_fast * (w_avg - w_fast)
        t3 = time.perf_counter()
        timings["weighting"] = t3 - t1 - timings["proposal"]
        est = self.refined(dominant_cluster(x, logw, **self.cluster_kw)[0], scan)
        t4 = time.perf_counter()
        timings["estimate"] = t4 - t3
        # ---- augmented MCL: a drop of the fit injects random particles (MCL's resampling)
        p_inject = 0.0
        if self.alpha_fast > 0 and w_slow > 0:
            p_inject = max(0.0, 1.0 - w_fast / ((1.0 - self.inject_threshold) * w_slow))
        ess = 1.0 / float(w @ w)
        particles = x
        prov = None
        n_inj = state.n_injected
        n_res = state.n_resamples + 1
        if p_inject > 0:
            particles, injected, _parent = self._resample(x, w, p_inject, rng)
            logw = np.full(particles.shape[0], -math.log(particles.shape[0]))
            n_res += 1
            n_inj += int(injected.sum())
            if self.inject_confirm and injected.any():
                prov = injected
            if injected.any() and self.inject_reset:
                w_fast = w_slow
        t5 = time.perf_counter()
        timings["resampling"] = t5 - t4
        timings["total"] = t5 - t0
        new = MCLState(
            particles=np.ascontiguousarray(particles),
            logw=np.ascontiguousarray(logw),
            w_slow=w_slow,
            w_fast=w_fast,
            last_odom=odom,
            accum=np.zeros(3),
            est_pose=est.pose,
            est_cov=est.cov,
            converged=est.converged,
            p_inject=p_inject,
            n_steps=state.n_steps + 1,
            n_updates=state.n_updates + 1,
            n_resamples=n_res,
            n_injected=n_inj,
            n_odom_jumps=state.n_odom_jumps,
            n_empty_scans=state.n_empty_scans,
            since_resample=0,
            provisional=prov,
        )
        est = replace(
            est,
            updated=True,
            n_particles=n,
            extra={
                **est.extra,
                "timings": timings,
                "ess": ess,
                "beams": int(r.shape[0]),
                "p_inject": p_inject,
                "resampled": True,
                "coarse": False,
                "marginal": True,
                "proposal": prop,
                "n_summed": n_summed,
                "n_proposal": n_h,
            },
        )
        return new, est
