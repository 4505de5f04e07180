"""Monte Carlo localization: MCL, KLD sampling and augmented MCL.

Thrun, Burgard & Fox, *Probabilistic Robotics*, ch. 8:

* MCL, Table 8.2 — sample the motion model, weight by the measurement model, resample.
* Augmented MCL, Table 8.3 — short- and long-term averages ``w_fast``, ``w_slow`` of the measurement
  likelihood; after resampling each particle is replaced by a random pose in free space with
  probability ``max(0, 1 - w_fast / w_slow)`` (recovery from a kidnapping or a failed global
  localization).
* KLD sampling, Table 8.4 / Fox, IJRR 22(12) 2003 — the number of particles drawn at resampling adapts
  to the number of histogram bins the belief occupies (:mod:`pfslam.localization.kld`).

and the practice of ROS AMCL (Gerkey's ``amcl`` package, after Fox's implementation): filter updates
only after the robot has moved ``update_min_d`` or turned ``update_min_a`` (odometry accumulated
between updates), a subset of beams per scan, resampling on a low effective sample size or every
``resample_interval`` updates, and the pose estimate taken from the heaviest particle cluster
(:mod:`pfslam.localization.cluster`).

**Likelihood scale.**  A scan of ``B`` beams gives log-likelihoods that differ between particles by
hundreds of nats; weights are kept as log-weights and normalized with log-sum-exp.  The averages of
augmented MCL must not depend on ``B`` (nor under- or overflow).  Table 8.3 averages the raw weights
``p(z | x_i)`` of the predicted set; here the average is taken of the *mean per-beam likelihood of the
most probable particle*, ``w_avg = (1/B) sum_b p(z_b | x*)`` (:meth:`MCL.fit`): bounded, comparable
between scans with different numbers of valid beams, robust to a few outlier beams (an arithmetic, not
a geometric mean: one beam on a passer-by costs a fraction 1/B, not a factor ``z_rand / z_max``), and
independent of how many exploratory particles the set holds.  The last point matters: averaged over
the predicted set, the random particles that augmented MCL injects lower the average, which raises the
injection rate -- a feedback loop that throws a well-localized filter away.

**Robustness.**  Besides Table 8.3 (``inject_threshold`` adds a dead band to ``1 - w_fast/w_slow``):

* ``inject_confirm`` -- injected random particles (and their copies) are *provisional*: together
  they hold at most a third of the weight until one of them explains a scan as well as the filter
  normally does (fit >= ``(1 - inject_threshold) w_slow``).  Scans that fit badly everywhere (people
  in front of the laser, parked cars, an unmapped corner) then cannot hand the belief to a random
  place that merely fits them less badly than the true one, while after a kidnapping the random
  hypothesis at the right place fits well and takes over;
* ``coarse_sensor_model`` and ``min_ess`` -- while the belief is not converged (global localization,
  recovery) a smoothed likelihood (a larger ``sigma_hit``) and tempering to a minimum effective sample
  size keep a sparse particle set from collapsing onto the first well-aligned wrong pose (Pfaff,
  Burgard & Fox 2006, adaptive likelihood models);
* ``extra_noise`` -- a scale mixture added to the odometry model (heavier tails: slip, odometry
  glitches);
* ``odom_jump`` -- an odometry increment too long to be motion is discarded and replaced by diffusion;
* ``fit_ref`` -- the long-term average after a global start.  Table 8.3 starts ``w_slow`` from the
  first fits, which under a uniform belief are fits of random poses (on Freiburg 079 about 2.5 per beam
  against about 7 at the true pose); with ``alpha_slow = 0.001`` it stays near them, so a filter that
  settles on a wrong place fitting half as well as the true one never injects.  The fits of the
  filter itself cannot tell: a wrong pose fits its own scans consistently.  A reference from outside
  the run is needed: the expected per-beam fit at the true pose, estimated once per map from scans at
  known poses (:meth:`MCL.reference_fit`, e.g. the scans the map was built from).  After
  :meth:`MCL.init_global`, ``w_slow`` follows Table 8.3 until the estimate first converges and is then
  reset to ``fit_ref`` (no injection while the belief is still spread over the map, where it would only
  thin the cloud); from there on the usual averaging goes on.  A converged estimate whose fit falls
  below ``(1 - inject_threshold) fit_ref`` injects random particles.  Position tracking
  (:meth:`MCL.init_pose`) starts ``w_slow`` from the fit at the given pose, which is the fit at the
  true pose, and is unchanged.

Optionally (``likelihood_power < 1``) the scan likelihood is tempered, ``l_i -> beta l_i``, the usual
remedy for beams that are not independent.

**State as data.**  :class:`MCLState` holds the particles, log-weights, averages and counters; the
filter object only holds the map and the models; ``step`` returns a new state.  The same seed gives
the same output bit for bit (every random number comes from the ``rng`` passed in).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.filters.resampling import get_resampler
from pfslam.geometry import between, compose, wrap_angle
from pfslam.interrupt import deferred_interrupt
from pfslam.types import LaserScan

from .cluster import PoseEstimate, dominant_cluster
from .kernels import kld_draw_kernel, normalize_kernel, temper_kernel
from .kld import KLDConfig, dense_bin_keys
from .refine import pattern_search, prior_objective
from .sampling import MapView, gaussian_poses, uniform_free_poses
from .sensors import (
    BeamWeigher,
    FieldParams,
    FieldWeigher,
    GenericWeigher,
    beam_params_of,
    field_params_of,
)

Array = NDArray[np.float64]

__all__ = ["MCL", "MCLResult", "MCLState"]


@dataclass(frozen=True, eq=False)
class MCLState:
    """The belief of MCL and its bookkeeping (plain arrays; copy, save, compare freely).

    Attributes
    ----------
    particles : ndarray, shape (N, 3)
        Robot poses in the map frame.
    logw : ndarray, shape (N,)
        Normalized log-weights.
    w_slow, w_fast : float
        Long- and short-term averages of the per-beam measurement likelihood (0 = not yet set).
    last_odom : ndarray, shape (3,) or None
        Odometry pose at the previous step (``None`` before the first step).
    accum : ndarray, shape (3,)
        Odometry increment accumulated since the last filter update (in the robot frame at that
        update).
    est_pose : ndarray, shape (3,)
        Pose estimated at the last filter update.
    est_cov : ndarray, shape (3, 3)
        Its covariance.
    converged : bool
        Whether the last estimate was converged.
    p_inject : float
        Random-particle probability ``max(0, 1 - w_fast / w_slow)`` at the last update.
    n_steps, n_updates, n_resamples, n_injected, n_odom_jumps, n_empty_scans, since_resample : int
        Counters: scans seen, filter updates, resamplings, random particles injected, odometry jumps
        discarded, updates with no usable beam, updates since the last resampling.
    provisional : ndarray of bool, shape (N,), or None
        Particles descending from injected random poses that have not yet been confirmed (see
        ``inject_confirm``); ``None``: none.
    slow_pending : bool
        ``w_slow`` is still to be reset to the filter's ``fit_ref`` at the first converged estimate
        (set by :meth:`MCL.init_global` when ``fit_ref`` is given).
    """

    particles: Array
    logw: Array
    w_slow: float = 0.0
    w_fast: float = 0.0
    last_odom: Array | None = None
    accum: Array = field(default_factory=lambda: np.zeros(3))
    est_pose: Array = field(default_factory=lambda: np.zeros(3))
    est_cov: Array = field(default_factory=lambda: np.eye(3))
    converged: bool = False
    p_inject: float = 0.0
    n_steps: int = 0
    n_updates: int = 0
    n_resamples: int = 0
    n_injected: int = 0
    n_odom_jumps: int = 0
    n_empty_scans: int = 0
    since_resample: int = 0
    provisional: NDArray[np.bool_] | None = None
    slow_pending: bool = False

    def __post_init__(self) -> None:
        p = self.particles
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
            raise ValueError(f"MCLState: particles must have shape (N, 3) with N >= 1, got {p.shape}")
        if self.logw.shape != (p.shape[0],):
            raise ValueError(f"MCLState: logw must have shape ({p.shape[0]},), got {self.logw.shape}")
        if self.provisional is not None and self.provisional.shape != (p.shape[0],):
            raise ValueError(
                f"MCLState: provisional must have shape ({p.shape[0]},), got {self.provisional.shape}"
            )

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.particles.shape[0])

    @property
    def weights(self) -> Array:
        """Normalized weights ``(N,)``."""
        w = np.empty(self.n)
        normalize_kernel(np.ascontiguousarray(self.logw), w)
        return w

    def ess(self) -> float:
        """Effective sample size ``1 / sum W^2``."""
        w = self.weights
        return float(1.0 / np.dot(w, w))

    def equals(self, other: MCLState) -> bool:
        """Bitwise equality of every field."""
        for f in self.__dataclass_fields__:
            a, b = getattr(self, f), getattr(other, f)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True


@dataclass(eq=False)
class MCLResult:
    """Output of :meth:`MCL.run`: one pose for every scan of the log.

    Attributes
    ----------
    timestamps : ndarray, shape (S,)
    poses : ndarray, shape (S, 3)
        Estimated robot poses (chained by odometry from the last update between updates).
    covs : ndarray, shape (S, 3, 3)
    converged, updated : ndarray of bool, shape (S,)
    n_particles : ndarray of int64, shape (S,)
    weight : ndarray, shape (S,)
        Weight fraction of the dominant cluster.
    p_inject : ndarray, shape (S,)
    state : MCLState
        The final state.
    timings : dict
        Seconds spent per phase (``motion``, ``weighting``, ``estimate``, ``resampling``, ``total``).
    lines : ndarray of int64, shape (S,)
        Line numbers of the scans in the source file.
    step_s : ndarray, shape (S,)
        Wall time of each step [s] (filter updates and odometry-only steps alike).
    """

    timestamps: Array
    poses: Array
    covs: Array
    converged: NDArray[np.bool_]
    updated: NDArray[np.bool_]
    n_particles: NDArray[np.int64]
    weight: Array
    p_inject: Array
    state: MCLState
    timings: dict
    lines: NDArray[np.int64]
    step_s: Array = field(default_factory=lambda: np.zeros(0))

    def convergence_index(self, hold: int = 1) -> int:
        """First scan index from which the estimate stays converged for ``hold`` updates (-1: never)."""
        upd = np.flatnonzero(self.updated)
        conv = self.converged[upd]
        run = 0
        for j, c in enumerate(conv):
            run = run + 1 if c else 0
            if run >= hold:
                return int(upd[j - hold + 1])
        return -1


class MCL:
    """Monte Carlo localization on an occupancy grid (Thrun et al., Tables 8.2-8.4).

    Parameters
    ----------
    grid : pfslam.maps.OccupancyGrid or MapView
        The map (``free_mask()``, ``occupied_mask()``, ``distance_field()``, ``resolution``, ``origin``).
    motion_model
        Odometry motion model: ``pfslam.models.OdometryMotionModel`` (a numba kernel) or any object
        with ``sample(poses (N, 3), u=(prev_odom (3,), cur_odom (3,)), rng) -> (N, 3)``; it is called
        with the odometry accumulated since the last update, ``u = (0, increment)``.
    sensor_model
        ``pfslam.models.LikelihoodFieldModel`` / ``BeamModel`` (fused kernels), a
        :class:`~pfslam.localization.sensors.FieldParams` / ``BeamParams``, or any object with
        ``log_likelihood(grid, laser_poses (N, 3), z (B,), angles (B,)) -> (N,)``.
    coarse_sensor_model : optional
        A smoother model of the same kind (e.g. the likelihood field with a larger ``sigma_hit``) used
        instead of ``sensor_model`` while the belief is not converged or random particles were just
        injected: a sparse particle set (global localization, recovery) needs a likelihood smoothed to
        its particle spacing, or a particle near the true pose scores worse than a well-aligned wrong
        one (Pfaff, Burgard & Fox, "Robust Monte-Carlo localization using adaptive likelihood models",
        EUROS 2006).  The fine model takes over once the estimate has converged.
    n_particles : int
        Number of particles without KLD sampling (and the initial number with it when not given).
    kld : KLDConfig or None
        Adapt the number of particles at each resampling (Fox 2003).
    laser_offset : array_like (3,) or None
        Laser pose in the robot frame; ``None`` uses each scan's ``laser_offset``.
    update_min_d, update_min_a : float
        Run a filter update only once the accumulated odometry has moved ``update_min_d`` metres or
        turned ``update_min_a`` radians (0, 0: every scan).
    max_beams : int or None
        Use this many beams, evenly spaced over the scan (``None``: all; ignored if ``beam_step``).
    beam_step : int or None
        Use every ``beam_step``-th beam.
    min_range : float
        Readings below this are invalid and dropped.
    range_limit : float or None
        Valid readings beyond this (but below the maximum range) are dropped: far end points are the
        most sensitive to heading errors and are often outside the map.
    likelihood_power : float
        Exponent ``beta`` in ``(0, 1]`` applied to the scan log-likelihood.
    min_ess : float
        While the belief is not converged (or the coarse model is in use) the scan log-likelihood is
        tempered, ``l -> beta l`` with the largest ``beta <= likelihood_power`` that keeps the effective
        sample size at ``min_ess * N`` or more (bisection on ``beta``), so that a sparse particle set
        keeps several hypotheses for more than one scan instead of collapsing on the first plausible
        one (tempering as in annealed importance sampling / SMC samplers).  0 disables.
    resampler : str or callable
        ``pfslam.filters.resampling`` name (``"systematic"`` ...) or ``(W, M, rng) -> idx``.
    resample_ess : float
        Resample when ``ESS < resample_ess * N`` (0: never on ESS).
    resample_interval : int
        Also resample every this many updates (0: only on ESS).
    alpha_slow, alpha_fast : float
        Augmented MCL averaging rates (``0 <= alpha_slow < alpha_fast``); ``alpha_fast = 0`` turns
        random-particle injection off.
    inject_threshold : float
        Dead band ``tau`` in ``[0, 1)``: the injection probability is
        ``max(0, 1 - w_fast / ((1 - tau) w_slow))``, so nothing is injected until the short-term fit
        falls below ``(1 - tau)`` times the long-term one (``tau = 0`` is Table 8.3; the default 0.5
        keeps normal variations of the fit -- open space, clutter -- from triggering injections).
    inject_reset : bool
        After an injection reset ``w_fast = w_slow`` (no repeated bursts from one drop), as AMCL does.
    kidnap_prior : float or None
        ``None``: injected particles weigh as much as the others (Table 8.3).  A probability ``eps``:
        the prediction is the mixture ``(1 - eps) motion + eps uniform`` sampled with the fraction
        ``f = p_inject`` of random poses, so random particles get the importance weight ``eps / f``
        and the others ``(1 - eps) / (1 - f)``; a random pose then takes over only when it explains
        the scan better by ``log(f / eps)`` nats -- a kidnapping does, a noisy scan does not.
    inject_confirm : bool
        Injected random particles and their copies are provisional: together they hold at most a third
        of the weight until the best of them fits a scan with ``fit >= (1 - inject_threshold) w_slow``
        (as well as the filter normally does); then they all compete freely.
        A scan that fits badly everywhere cannot move the belief to a random place that fits it merely
        less badly; a kidnapping, where a random particle near the true pose fits well, can.
    fit_ref : float or None
        Expected per-beam fit (:meth:`fit`) at the true pose (see :meth:`reference_fit`).  Given, a
        global start (:meth:`init_global`) resets ``w_slow`` to it when the estimate first converges,
        so that a filter converged on a wrong place that fits worse injects random particles (module
        notes).  ``None``: ``w_slow`` is the plain Table 8.3 average from the first fits.
    inject_region : optional
        Where random particles go (see :func:`uniform_free_poses`); default all free space.
    injection : {"uniform", "sensor"}
        How the random particles of augmented MCL are drawn: ``"uniform"`` over free space (Table 8.3,
        the default), or ``"sensor"``: around the poses that best explain the current scan, found by
        scoring ``inject_candidates`` uniform poses with a cheap likelihood field and hill climbing
        the best ``inject_keep`` (Mixture MCL / sensor resetting localization:
        :class:`~pfslam.localization.sensor_injection.SensorInjector`, whose notes say why this is a
        sound mixture proposal and what it approximates).  Where a uniform draw rarely lands near the
        true pose (large maps) recovery is much faster.
    inject_candidates : int
        ``"sensor"``: uniform candidate poses scored per injection (default 1,000,000; 24 MB).
    inject_keep : int
        ``"sensor"``: best candidates refined and kept as modes of the proposal.
    inject_beams : int
        ``"sensor"``: beams of the candidate score (valid readings below ``inject_max_range``).
    inject_max_range : float
        ``"sensor"``: longest reading [m] used in the candidate score.
    inject_uniform : float
        ``"sensor"``: fraction of the injected particles still drawn uniformly (defensive component:
        the proposal keeps support on all free space).
    inject_sigma : (sigma_xy, sigma_theta)
        ``"sensor"``: spread [m], [rad] of the injected particles around each mode.
    inject_better : bool
        ``"sensor"``: use only the modes that explain the scan better than the best particle of the
        belief (smoothed likelihood); the rest of the injected particles are uniform.  A false alarm
        (clutter, people) then does not copy a look-alike place into the particle set, while after a
        kidnapping or a wrong convergence the true place fits better than the belief and is used.
    inject_seeds : int
        ``"sensor"``: the belief's most probable particles refined as candidate poses besides the
        uniform ones (10; 0: uniform candidates only).  When a drifted belief fits a scan poorly, the
        place it drifted from then competes with the look-alikes of a finite uniform search (on
        Freiburg campus, without seeds, tracking once jumped to a place 102.6 m away).
    extra_noise : sequence of (fraction, sigma_xy, sigma_theta), optional
        Extra Gaussian noise added after the motion model to disjoint fractions of the particles at
        each update: a scale mixture that gives the motion model heavier tails than the Gaussian
        odometry model (lateral slip in turns, odometry glitches).  E.g. ``[(0.5, 0.05, 0.03), (0.1,
        0.3, 0.1)]``.
    odom_jump : float or None
        An odometry increment between two consecutive scans longer than this [m] is an odometry jump:
        it is discarded, the filter updates at once and diffuses the particles by ``jump_noise``.
    jump_noise : (sigma_xy, sigma_theta)
        Diffusion after an odometry jump.
    refine : bool
        Report, once the belief has converged, the cluster mean refined by a local search on the fine
        sensor model's log-likelihood of all the scan's usable beams plus a Gaussian prior around the
        mean (:mod:`~pfslam.localization.refine`); the particles are not changed (False: the cluster
        mean, as AMCL reports it; ``pfslam localize`` refines unless ``--no-refine``).  Scans between
        updates are refined the same way around the pose chained by odometry from the last update.
    refine_prior : (sigma_xy, sigma_theta)
        Standard deviations [m], [rad] of that prior (0.05 m, 0.02 rad).
    refine_step, refine_tol : (float, float)
        Initial and final step [m], [rad] of the search (0.02 m / 0.01 rad, 2 mm / 1 mrad).
    refine_iters : int
        Stencil evaluations at most (60).
    cluster_xy, cluster_theta : float
        Cluster grid for the estimate.
    converged_weight, converged_xy, converged_theta : float
        Criteria of ``PoseEstimate.converged`` (see :func:`dominant_cluster`).
    """

    def __init__(
        self,
        grid,
        motion_model,
        sensor_model,
        *,
        coarse_sensor_model=None,
        n_particles: int = 2000,
        kld: KLDConfig | None = None,
        laser_offset: ArrayLike | None = None,
        update_min_d: float = 0.2,
        update_min_a: float = math.pi / 6,
        max_beams: int | None = 60,
        beam_step: int | None = None,
        min_range: float = 0.0,
        range_limit: float | None = None,
        likelihood_power: float = 1.0,
        min_ess: float = 0.1,
        resampler="systematic",
        resample_ess: float = 0.5,
        resample_interval: int = 0,
        alpha_slow: float = 0.001,
        alpha_fast: float = 0.1,
        inject_threshold: float = 0.5,
        inject_reset: bool = False,
        kidnap_prior: float | None = None,
        inject_confirm: bool = True,
        inject_region=None,
        injection: str = "uniform",
        inject_candidates: int = 1_000_000,
        inject_keep: int = 100,
        inject_beams: int = 24,
        inject_max_range: float = 30.0,
        inject_uniform: float = 0.1,
        inject_sigma: tuple[float, float] = (0.1, math.radians(2.0)),
        inject_better: bool = True,
        inject_seeds: int = 10,
        fit_ref: float | None = None,
        extra_noise: Iterable[tuple[float, float, float]] | None = None,
        odom_jump: float | None = 3.0,
        jump_noise: tuple[float, float] = (0.5, 0.5),
        refine: bool = False,
        refine_prior: tuple[float, float] = (0.05, 0.02),
        refine_step: tuple[float, float] = (0.02, 0.01),
        refine_tol: tuple[float, float] = (0.002, 0.001),
        refine_iters: int = 60,
        cluster_xy: float = 0.5,
        cluster_theta: float = math.radians(30.0),
        converged_weight: float = 0.9,
        converged_xy: float = 0.5,
        converged_theta: float = math.radians(15.0),
    ) -> None:
        self.grid = grid
        self.view = grid if isinstance(grid, MapView) else MapView.from_grid(grid)
        if self.view.free_cells.shape[0] == 0:
            raise ValueError("MCL: the map has no free cell")
        if n_particles < 1:
            raise ValueError(f"MCL: n_particles must be >= 1, got {n_particles}")
        if kld is not None and not isinstance(kld, KLDConfig):
            raise TypeError(f"MCL: kld must be a KLDConfig or None, got {type(kld).__name__}")
        if not 0 < likelihood_power <= 1:
            raise ValueError(f"MCL: likelihood_power must be in (0, 1], got {likelihood_power}")
        if not (0 <= alpha_slow <= 1 and 0 <= alpha_fast <= 1) or (
            alpha_fast > 0 and alpha_slow >= alpha_fast
        ):
            raise ValueError(
                f"MCL: need 0 <= alpha_slow < alpha_fast <= 1 (or alpha_fast = 0), "
                f"got {alpha_slow}, {alpha_fast}"
            )
        if update_min_d < 0 or update_min_a < 0:
            raise ValueError("MCL: update_min_d and update_min_a must be >= 0")
        if max_beams is not None and max_beams < 1:
            raise ValueError(f"MCL: max_beams must be >= 1 or None, got {max_beams}")
        if beam_step is not None and beam_step < 1:
            raise ValueError(f"MCL: beam_step must be >= 1 or None, got {beam_step}")
        if not 0 <= resample_ess <= 1 or resample_interval < 0:
            raise ValueError("MCL: resample_ess must be in [0, 1] and resample_interval >= 0")
        comps = []
        for c in extra_noise or ():
            try:
                f, sxy, sth = (float(v) for v in c)
            except (TypeError, ValueError):
                raise ValueError(
                    f"MCL: extra_noise entries must be (fraction, sigma_xy, sigma_theta), got {c!r}"
                ) from None
            if not (0 <= f <= 1 and sxy >= 0 and sth >= 0):
                raise ValueError(f"MCL: extra_noise entries need fraction in [0, 1], sigmas >= 0, got {c!r}")
            comps.append((f, sxy, sth))
        if sum(c[0] for c in comps) > 1 + 1e-12:
            raise ValueError(f"MCL: extra_noise fractions sum to more than 1: {comps}")
        self.motion_model = motion_model
        self.sensor_model = sensor_model
        self.n_particles = int(n_particles)
        self.kld = kld
        self.laser_offset = None if laser_offset is None else self._pose3(laser_offset, "laser_offset")
        self.update_min_d = float(update_min_d)
        self.update_min_a = float(update_min_a)
        for name, v in (
            ("refine_prior", refine_prior),
            ("refine_step", refine_step),
            ("refine_tol", refine_tol),
        ):
            if len(v) != 2 or not all(math.isfinite(float(x)) and float(x) > 0 for x in v):
                raise ValueError(f"MCL: {name} must be two positive numbers, got {v!r}")
        if refine_iters < 1:
            raise ValueError(f"MCL: refine_iters must be >= 1, got {refine_iters}")
        self.refine = bool(refine)
        self.refine_prior = (float(refine_prior[0]), float(refine_prior[1]))
        self.refine_step = (float(refine_step[0]), float(refine_step[1]))
        self.refine_tol = (float(refine_tol[0]), float(refine_tol[1]))
        self.refine_iters = int(refine_iters)
        self.max_beams = max_beams
        self.beam_step = beam_step
        self.min_range = float(min_range)
        if range_limit is not None and not range_limit > min_range:
            raise ValueError(f"MCL: range_limit must be > min_range, got {range_limit}")
        self.range_limit = None if range_limit is None else float(range_limit)
        self.likelihood_power = float(likelihood_power)
        if not 0 <= min_ess < 1:
            raise ValueError(f"MCL: min_ess must be in [0, 1), got {min_ess}")
        self.min_ess = float(min_ess)
        self.resampler_name = (
            resampler if isinstance(resampler, str) else getattr(resampler, "__name__", "custom")
        )
        self.resampler = get_resampler(resampler)
        self.resample_ess = float(resample_ess)
        self.resample_interval = int(resample_interval)
        self.alpha_slow = float(alpha_slow)
        self.alpha_fast = float(alpha_fast)
        if not 0 <= inject_threshold < 1:
            raise ValueError(f"MCL: inject_threshold must be in [0, 1), got {inject_threshold}")
        self.inject_threshold = float(inject_threshold)
        self.inject_reset = bool(inject_reset)
        if kidnap_prior is not None and not 0 < kidnap_prior < 1:
            raise ValueError(f"MCL: kidnap_prior must be in (0, 1) or None, got {kidnap_prior}")
        self.kidnap_prior = None if kidnap_prior is None else float(kidnap_prior)
        self.inject_confirm = bool(inject_confirm)
        self.inject_region = inject_region
        if fit_ref is not None and not (math.isfinite(fit_ref) and fit_ref > 0):
            raise ValueError(f"MCL: fit_ref must be a finite positive number or None, got {fit_ref}")
        self.fit_ref = None if fit_ref is None else float(fit_ref)
        self._inject_cells = (
            self.view.free_cells
            if inject_region is None
            else np.flatnonzero(_region(self.view, inject_region).reshape(-1))
        )
        self.extra_noise = tuple(comps)
        self.odom_jump = odom_jump
        self.jump_noise = (float(jump_noise[0]), float(jump_noise[1]))
        self.cluster_kw = dict(
            bin_xy=float(cluster_xy),
            bin_theta=float(cluster_theta),
            converged_weight=float(converged_weight),
            converged_xy=float(converged_xy),
            converged_theta=float(converged_theta),
        )
        # back ends
        if not hasattr(motion_model, "sample"):
            raise TypeError(f"motion model {type(motion_model).__name__} has no sample(poses, u, rng)")
        self.weigher = self._make_weigher(grid, sensor_model)
        self.coarse_sensor_model = coarse_sensor_model
        self.coarse_weigher = None
        if coarse_sensor_model is not None:
            self.coarse_weigher = self._make_weigher(grid, coarse_sensor_model)
            if self.coarse_weigher.kind != self.weigher.kind:
                raise ValueError(
                    f"MCL: coarse_sensor_model must be of the same kind as the sensor model "
                    f"({self.weigher.kind}), got {self.coarse_weigher.kind}"
                )
        if injection not in ("uniform", "sensor"):
            raise ValueError(f"MCL: injection must be 'uniform' or 'sensor', got {injection!r}")
        self.injection = injection
        self.inject_better = bool(inject_better)
        if isinstance(inject_seeds, bool) or int(inject_seeds) != inject_seeds or inject_seeds < 0:
            raise ValueError(f"MCL: inject_seeds must be an integer >= 0, got {inject_seeds!r}")
        self.inject_seeds = int(inject_seeds)
        self.injector = None
        if injection == "sensor":
            from .sensor_injection import SensorInjector

            # the candidate score and the refinement use the smoothed likelihood field: the coarse
            # model if it is one, else the sensor model if it is one, else sigma 0.3 m
            fp = field_params_of(coarse_sensor_model) if coarse_sensor_model is not None else None
            fp = fp or field_params_of(sensor_model) or FieldParams(sigma_hit=0.3)
            if isinstance(self.coarse_weigher, FieldWeigher):
                refine = self.coarse_weigher
            elif isinstance(self.weigher, FieldWeigher):
                refine = self.weigher
            else:
                refine = FieldWeigher(self.view, fp)
            self.injector = SensorInjector(
                self.view,
                refine,
                sigma=fp.sigma_hit,
                z_hit=fp.z_hit,
                z_rand=fp.z_rand,
                candidates=inject_candidates,
                keep=inject_keep,
                beams=inject_beams,
                max_range=inject_max_range,
                uniform=inject_uniform,
                sigma_xy=float(inject_sigma[0]),
                sigma_theta=float(inject_sigma[1]),
                cells=self._inject_cells,
            )

    # ------------------------------------------------------------------------------- helpers

    def _make_weigher(self, grid, model):
        fp = field_params_of(model)
        if fp is not None:
            return FieldWeigher(self.view, fp)
        bp = beam_params_of(model)
        if bp is not None:
            return BeamWeigher(self.view, bp)
        return GenericWeigher(grid, model)

    @staticmethod
    def _pose3(p: ArrayLike, name: str) -> Array:
        a = np.asarray(p, dtype=np.float64).reshape(-1)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise ValueError(f"{name}: expected 3 finite numbers (x, y, theta), got {p!r}")
        return a

    @property
    def backend(self) -> str:
        """``"<motion>+<sensor>"`` with ``fused`` for the numba kernels."""
        return f"{type(self.motion_model).__name__}+{self.weigher.kind}"

    def select_beams(self, scan: LaserScan, *, all_beams: bool = False) -> tuple[Array, Array, float]:
        """Cleaned and subsampled beams of a scan: ``ranges (b,), angles (b,), max_range``.

        NaN, +-inf and negative readings become max-range readings (``docs/design.md``); readings
        below ``min_range`` are dropped; ``max_beams`` evenly spaced beams (or every ``beam_step``-th)
        are kept (``all_beams``: every beam); the sensor model then drops what it does not use (the
        likelihood field skips max-range readings).
        """
        r = np.asarray(scan.ranges, dtype=np.float64)
        a = np.asarray(scan.angles, dtype=np.float64)
        zmax = float(scan.max_range)
        if not zmax > 0 or not math.isfinite(zmax):
            raise ValueError(
                f"scan at line {scan.line}: max_range must be a positive number, got {scan.max_range!r}"
            )
        b = r.shape[0]
        if all_beams:
            idx = np.arange(b)
        elif self.beam_step is not None:
            idx = np.arange(0, b, self.beam_step)
        elif self.max_beams is not None and b > self.max_beams:
            idx = np.unique(np.round(np.linspace(0, b - 1, self.max_beams)).astype(np.int64))
        else:
            idx = np.arange(b)
        r = r[idx]
        a = a[idx]
        bad = ~np.isfinite(r) | (r < 0)
        if bad.any():
            r = np.where(bad, zmax, r)
        keep = (r >= self.min_range) & np.isfinite(a)
        if self.range_limit is not None:
            keep &= (r <= self.range_limit) | (r >= zmax)
        r, a = self.weigher.beams(r[keep], a[keep], zmax)
        return np.ascontiguousarray(r), np.ascontiguousarray(a), zmax

    def loglik(self, particles: ArrayLike, scan: LaserScan, laser_offset: ArrayLike | None = None) -> Array:
        """Log-likelihood ``(N,)`` of the (cleaned, subsampled) scan for robot poses ``(N, 3)``."""
        p = np.ascontiguousarray(particles, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"loglik: particles must have shape (N, 3), got {p.shape}")
        off = self._offset(scan) if laser_offset is None else self._pose3(laser_offset, "laser_offset")
        r, a, zmax = self.select_beams(scan)
        if r.shape[0] == 0:
            return np.zeros(p.shape[0])
        return self.weigher.loglik(p, off, r, a, zmax)

    def _offset(self, scan: LaserScan) -> Array:
        if self.laser_offset is not None:
            return self.laser_offset
        return np.ascontiguousarray(np.asarray(scan.laser_offset, dtype=np.float64))

    def move(self, particles: Array, rel: Array, rng: np.random.Generator) -> Array:
        """Sample the motion model for the odometry increment ``rel (3,)``: ``(N, 3) -> (N, 3)``."""
        out = np.asarray(self.motion_model.sample(particles, (np.zeros(3), rel), rng), dtype=np.float64)
        if out.shape != particles.shape:
            raise ValueError(f"motion model returned shape {out.shape}, expected {particles.shape}")
        out = np.array(out, dtype=np.float64, order="C", copy=True)
        if self.extra_noise:
            u = rng.random(out.shape[0])
            lo = 0.0
            for f, sxy, sth in self.extra_noise:
                sel = np.flatnonzero((u >= lo) & (u < lo + f))
                lo += f
                if sel.size:
                    nz = rng.standard_normal((sel.size, 3))
                    out[sel, 0] += sxy * nz[:, 0]
                    out[sel, 1] += sxy * nz[:, 1]
                    out[sel, 2] = wrap_angle(out[sel, 2] + sth * nz[:, 2])
        return out

    # ------------------------------------------------------------------------------ initial belief

    def init_global(self, rng: np.random.Generator, *, n: int | None = None, region=None) -> MCLState:
        """Uniform belief over free space (optionally a region): global localization.

        ``n`` defaults to ``kld.n_max`` with KLD sampling, else ``n_particles``.
        """
        n = int(n if n is not None else (self.kld.n_max if self.kld is not None else self.n_particles))
        if n < 1:
            raise ValueError(f"init_global: n must be >= 1, got {n}")
        p = uniform_free_poses(self.view, n, rng, region=region)
        return MCLState(
            particles=p,
            logw=np.full(n, -math.log(n)),
            est_pose=p[0].copy(),
            est_cov=np.diag([1e6, 1e6, math.pi**2 / 3]),
            slow_pending=self.fit_ref is not None and self.alpha_fast > 0,
        )

    def init_pose(
        self, pose: ArrayLike, cov: ArrayLike, rng: np.random.Generator, *, n: int | None = None
    ) -> MCLState:
        """Gaussian belief ``N(pose, cov)`` (position tracking).  ``cov`` is ``(3, 3)`` or its diagonal."""
        mu = self._pose3(pose, "init_pose: pose")
        n = int(n if n is not None else (self.kld.n_max if self.kld is not None else self.n_particles))
        if n < 1:
            raise ValueError(f"init_pose: n must be >= 1, got {n}")
        p = gaussian_poses(mu, cov, n, rng)
        c = np.asarray(cov, dtype=np.float64)
        c = np.diag(c) if c.shape == (3,) else c.copy()
        kw = self.cluster_kw
        compact = (
            math.sqrt(max(float(np.linalg.eigvalsh(c[:2, :2]).max()), 0.0)) <= kw["converged_xy"]
            and math.sqrt(max(float(c[2, 2]), 0.0)) <= kw["converged_theta"]
        )
        return MCLState(
            particles=p, logw=np.full(n, -math.log(n)), est_pose=mu.copy(), est_cov=c, converged=bool(compact)
        )

    # ----------------------------------------------------------------------------------- filter

    def refined(self, est: PoseEstimate, scan: LaserScan) -> PoseEstimate:
        """``est`` with its pose refined on ``scan`` (see ``refine``) if it is converged and ``refine`` is on;
        ``extra["cloud_pose"]`` keeps the pose it started from (the cluster mean at an update, the
        odometry-chained pose between updates)."""
        if not (self.refine and est.converged):
            return est
        r, a, zmax = self.select_beams(scan, all_beams=True)
        if r.shape[0] == 0:
            return est
        off = self._offset(scan)

        def loglik(P: Array) -> Array:
            return self.weigher.loglik(np.ascontiguousarray(P), off, r, a, zmax)

        f = prior_objective(loglik, est.pose, self.refine_prior)
        pose, _, _ = pattern_search(f, est.pose, self.refine_step, self.refine_tol, self.refine_iters)
        return replace(est, pose=pose, extra={**est.extra, "cloud_pose": est.pose.copy()})

    def estimate(self, state: MCLState) -> PoseEstimate:
        """Dominant-cluster estimate of a state."""
        est, _ = dominant_cluster(state.particles, state.logw, **self.cluster_kw)
        return est

    def step(
        self,
        state: MCLState,
        scan: LaserScan,
        odom_pose: ArrayLike | None = None,
        rng: np.random.Generator | None = None,
    ) -> tuple[MCLState, PoseEstimate]:
        """One MCL step for one scan.

        Parameters
        ----------
        state : MCLState
        scan : LaserScan
        odom_pose : array_like, shape (3,), optional
            Odometry pose at the scan (default ``scan.odom_pose``).
        rng : numpy.random.Generator

        Returns
        -------
        state : MCLState
            The new state (the input is not modified).
        estimate : PoseEstimate
            ``updated`` tells whether a filter update ran; otherwise the pose is the last estimate
            chained by the odometry accumulated since.  ``extra`` holds the timings of the phases.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError("step: rng must be a numpy.random.Generator")
        if not isinstance(scan, LaserScan):
            raise TypeError(f"step: scan must be a pfslam.types.LaserScan, got {type(scan).__name__}")
        odom = self._pose3(scan.odom_pose if odom_pose is None else odom_pose, "step: odom_pose")
        t0 = time.perf_counter()
        jump = False
        n_jumps = state.n_odom_jumps
        if state.last_odom is None:
            inc = np.zeros(3)
        else:
            inc = between(state.last_odom, odom)
            if self.odom_jump is not None and math.hypot(inc[0], inc[1]) > self.odom_jump:
                inc = np.zeros(3)
                jump = True
                n_jumps += 1
        accum = compose(state.accum, inc)
        first = state.n_updates == 0
        moved = math.hypot(accum[0], accum[1]) >= self.update_min_d or abs(accum[2]) >= self.update_min_a
        if not (first or moved or jump):
            pose = compose(state.est_pose, accum)
            new = replace(state, last_odom=odom, accum=accum, n_steps=state.n_steps + 1)
            # the scans between updates are refined too (the chain from the last update's pose is the
            # centre of the prior); the state keeps chaining from the update's own estimate
            return new, self.refined(
                PoseEstimate(
                    pose=pose,
                    cov=state.est_cov.copy(),
                    weight=1.0,
                    converged=state.converged,
                    updated=False,
                    n_particles=state.n,
                    extra={},
                ),
                scan,
            )
        timings = {}
        # ---- motion
        particles = np.ascontiguousarray(state.particles)
        if not first or np.any(accum != 0):
            particles = self.move(particles, np.ascontiguousarray(accum), rng)
        if jump:
            sxy, sth = self.jump_noise
            nz = rng.standard_normal(particles.shape)
            particles = particles + nz * np.array([sxy, sxy, sth])
            particles[:, 2] = wrap_angle(particles[:, 2])
        t1 = time.perf_counter()
        timings["motion"] = t1 - t0
        # ---- weighting
        r, a, zmax = self.select_beams(scan)
        nb = r.shape[0]
        logw = state.logw
        w_slow, w_fast = state.w_slow, state.w_fast
        n_empty = state.n_empty_scans
        prov = state.provisional if self.inject_confirm else None
        coarse = False
        if nb == 0:
            n_empty += 1
        else:
            coarse = self.coarse_weigher is not None and (not state.converged or state.p_inject > 0)
            weigher = self.coarse_weigher if coarse else self.weigher
            ll = weigher.loglik(particles, self._offset(scan), r, a, zmax)
            ll = np.where(np.isnan(ll), -np.inf, ll)
            beta = self.likelihood_power
            if self.min_ess > 0 and (coarse or (self.coarse_weigher is None and not state.converged)):
                beta = min(beta, _temper(logw, ll, self.min_ess * state.n))
            new_logw = logw + beta * ll
            if prov is not None and prov.any() and not prov.all():
                best = int(np.flatnonzero(prov)[np.argmax(new_logw[prov])])
                gate = (1.0 - self.inject_threshold) * w_slow
                if w_slow > 0 and self.fit(particles[best], scan, beams=(r, a, zmax)) >= gate:
                    prov = None  # a random hypothesis explains the scan well: confirmed
                else:
                    # provisional particles together may hold at most _PROVISIONAL_RATIO times the
                    # weight of the tracked ones (their relative weights are kept)
                    lm = _logsumexp(new_logw[~prov])
                    lp = _logsumexp(new_logw[prov])
                    excess = lp - lm - math.log(_PROVISIONAL_RATIO)
                    if math.isfinite(lm) and excess > 0:
                        new_logw = np.where(prov, new_logw - excess, new_logw)
            if np.isfinite(new_logw).any():  # else every particle is impossible: keep the prediction
                logw = new_logw
                if self.alpha_fast > 0:
                    # beams left out by beam skipping do not count as misfit where they end short of
                    # the map's obstacle (something the map does not hold stands in front of it)
                    best_p = particles[int(np.argmax(logw))]
                    used = getattr(weigher, "used", None)
                    if used is not None:
                        used = self._occluded_kept(best_p, scan, r, a, zmax, used, weigher.params.beam_skip)
                    kw = {} if used is None else {"used": used}
                    w_avg = self.fit(best_p, scan, beams=(r, a, zmax), **kw)
                    w_slow = w_avg if w_slow <= 0 else w_slow + self.alpha_slow * (w_avg - w_slow)
                    w_fast = w_avg if w_fast <= 0 else w_fast + self.alpha_fast * (w_avg - w_fast)
        w = np.empty(state.n)
        lse = normalize_kernel(np.ascontiguousarray(logw), w)
        logw = logw - lse if math.isfinite(lse) else np.full(state.n, -math.log(state.n))
        t2 = time.perf_counter()
        timings["weighting"] = t2 - t1
        # ---- estimate
        est, _ = dominant_cluster(particles, logw, **self.cluster_kw)
        slow_pending = state.slow_pending
        if slow_pending and est.converged and self.fit_ref is not None:
            w_slow = self.fit_ref  # first converged estimate after a global start (module notes)
            slow_pending = False
        est = self.refined(est, scan)
        t3 = time.perf_counter()
        timings["estimate"] = t3 - t2
        # ---- resampling (with random particles, KLD)
        p_inject = 0.0
        if self.alpha_fast > 0 and w_slow > 0:
            p_inject = max(0.0, 1.0 - w_fast / ((1.0 - self.inject_threshold) * w_slow))
        ess = 1.0 / float(w @ w)
        since = state.since_resample + 1
        do_resample = (
            (self.resample_ess > 0 and ess < self.resample_ess * state.n)
            or (self.resample_interval > 0 and since >= self.resample_interval)
            or p_inject > 0
            or (self.kld is not None and not self.kld.n_min <= state.n <= self.kld.n_max)
        )
        n_res = state.n_resamples
        n_inj = state.n_injected
        if do_resample:
            particles, injected, parent = self._resample(particles, w, p_inject, rng, scan=scan)
            if self.inject_confirm and (prov is not None or injected.any()):
                # provisional status follows the lineage; injected poses start provisional
                inherited = np.zeros(particles.shape[0], dtype=bool) if prov is None else prov[parent]
                prov = injected | inherited
            n_new_inj = int(injected.sum())
            logw = np.zeros(particles.shape[0])
            if n_new_inj and self.kidnap_prior is not None:
                # mixture prior (1 - eps) motion + eps uniform, sampled with fraction f = p_inject
                f = n_new_inj / particles.shape[0]
                eps = self.kidnap_prior
                logw[injected] = math.log(eps / f)
                logw[~injected] = math.log((1.0 - eps) / (1.0 - f)) if f < 1 else 0.0
            logw -= _logsumexp(logw)
            n_res += 1
            n_inj += n_new_inj
            since = 0
            if n_new_inj and self.inject_reset:
                w_fast = w_slow
        t4 = time.perf_counter()
        timings["resampling"] = t4 - t3
        timings["total"] = t4 - t0
        new = MCLState(
            particles=particles,
            logw=logw,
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
            n_odom_jumps=n_jumps,
            n_empty_scans=n_empty,
            since_resample=since,
            provisional=prov if prov is not None and prov.any() else None,
            slow_pending=slow_pending,
        )
        est = replace(
            est,
            updated=True,
            n_particles=state.n,
            extra={
                **est.extra,
                "timings": timings,
                "ess": ess,
                "beams": nb,
                "p_inject": p_inject,
                "resampled": bool(do_resample),
                "coarse": coarse,
            },
        )
        return new, est

    def _occluded_kept(self, pose, scan, r, a, zmax, used, margin):
        """``used (B,)`` with the left-out beams put back that reach beyond the obstacle the map has
        along them from ``pose`` (less ``margin``): a beam stopped short of it may have hit a person, one
        that reaches past it is evidence against the pose (after a kidnapping, about half of them)."""
        from pfslam.maps import cast_rays

        idx = np.flatnonzero(~used)
        if idx.size == 0:
            return used
        v = self.view
        laser = compose(np.asarray(pose, dtype=np.float64)[None, :], self._offset(scan))
        ang = np.ascontiguousarray(a[idx])
        exp = cast_rays(v.occupied, v.origin, v.resolution, laser, ang, float(zmax))[0]
        out = used.copy()
        out[idx[r[idx] > exp - margin]] = True
        return out

    def fit(self, pose: ArrayLike, scan: LaserScan, *, beams=None, used=None) -> float:
        """Measurement fit used by augmented MCL: mean per-beam likelihood of ``scan`` at ``pose``.

        ``(1 / B) sum_b p(z_b | pose)`` over the beams the model uses (``pose`` is the most
        probable particle in :meth:`step`), or over those of the mask ``used (B,)`` of ``beams``
        (the beams beam skipping kept).  See the module notes for why this and not Table 8.3's
        average of raw weights.  Returns 0 for a scan without usable beams.
        """
        r, a, zmax = self.select_beams(scan) if beams is None else beams
        if r.shape[0] == 0:
            return 0.0
        lp = self.weigher.per_beam(self._pose3(pose, "fit: pose"), self._offset(scan), r, a, zmax)
        p = np.exp(np.minimum(lp, 700.0))
        if used is not None and used.shape == p.shape and used.any():
            p = p[used]
        return float(np.mean(p))

    def reference_fit(self, scans: Sequence[LaserScan], poses: ArrayLike, *, q: float = 0.5) -> float:
        """Expected per-beam fit at the true pose, for ``fit_ref``: a quantile of :meth:`fit` over scans.

        Parameters
        ----------
        scans : sequence of LaserScan, length K
        poses : array_like, shape (K, 3)
            Known (reference) poses of the scans in the map frame, e.g. those the map was built from.
        q : float
            Quantile in ``[0, 1]`` (default the median, robust to scans blocked by people).

        Returns
        -------
        float
            The ``q``-quantile of the fits of the scans with usable beams.
        """
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != len(scans):
            raise ValueError(f"reference_fit: poses must have shape ({len(scans)}, 3), got {p.shape}")
        if not 0 <= q <= 1:
            raise ValueError(f"reference_fit: q must be in [0, 1], got {q}")
        fits = []
        for s, x in zip(scans, p, strict=True):
            beams = self.select_beams(s)
            if beams[0].shape[0]:
                fits.append(self.fit(x, s, beams=beams))
        if not fits:
            raise ValueError("reference_fit: no scan with usable beams")
        return float(np.quantile(fits, q))

    def _resample(
        self, particles: Array, w: Array, p_inject: float, rng: np.random.Generator, scan=None
    ) -> tuple[Array, NDArray[np.bool_]]:
        """Resample (KLD or fixed count), replacing draws by random poses with probability ``p_inject``.

        Returns the new particles ``(M, 3)``, which of them are random poses ``(M,)`` and the index
        of the parent of each other one ``(M,)`` (0 for random poses).  ``scan``: the scan of this
        update (for ``injection="sensor"``).
        """
        if self.kld is None:
            n = self.n_particles
            n_inj = int(rng.binomial(n, p_inject)) if p_inject > 0 else 0
            idx = self.resampler(w, n - n_inj, rng)
            mask = np.zeros(n, dtype=bool)
            if n_inj == 0:
                return np.ascontiguousarray(particles[idx]), mask, idx
            rand = self._random_poses(n_inj, rng, scan, particles, w)
            mask[n - n_inj :] = True
            parent = np.concatenate([idx, np.zeros(n_inj, dtype=np.int64)])
            return np.ascontiguousarray(np.concatenate([particles[idx], rand])), mask, parent
        k = self.kld
        n_max = int(k.n_max)
        u_pick = rng.random(n_max)
        if p_inject > 0:
            u_inj = rng.random(n_max)
            inj_mask = u_inj < p_inject
            pool = self._random_poses(int(inj_mask.sum()), rng, scan, particles, w)
            (pkeys, poolkeys), nk = dense_bin_keys(particles, pool, bin_xy=k.bin_xy, bin_theta=k.bin_theta)
            rkeys = np.zeros(n_max, dtype=np.int64)
            rkeys[inj_mask] = poolkeys
            pool_pos = np.cumsum(inj_mask) - 1
        else:
            u_inj = np.zeros(1)
            (pkeys,), nk = dense_bin_keys(particles, bin_xy=k.bin_xy, bin_theta=k.bin_theta)
            rkeys = np.zeros(1, dtype=np.int64)
        cum = np.cumsum(w)
        cum[-1] = 1.0
        choice = np.empty(n_max, dtype=np.int64)
        m, _ = kld_draw_kernel(
            cum,
            pkeys,
            rkeys,
            nk,
            u_pick,
            u_inj,
            float(p_inject),
            int(k.n_min),
            n_max,
            float(k.err),
            float(k.z),
            choice,
        )
        choice = choice[:m]
        inj = choice < 0
        n_inj = int(inj.sum())
        if self.resampler_name == "multinomial":
            out = np.empty((m, 3))
            out[~inj] = particles[choice[~inj]]
            if n_inj:
                out[inj] = pool[pool_pos[-choice[inj] - 1]]
            return out, inj, np.where(inj, 0, choice)
        idx = self.resampler(w, m - n_inj, rng)
        mask = np.zeros(m, dtype=bool)
        if n_inj == 0:
            return np.ascontiguousarray(particles[idx]), mask, idx
        mask[m - n_inj :] = True
        parent = np.concatenate([idx, np.zeros(n_inj, dtype=np.int64)])
        return (
            np.ascontiguousarray(np.concatenate([particles[idx], pool[pool_pos[-choice[inj] - 1]]])),
            mask,
            parent,
        )

    def _random_poses(self, n: int, rng: np.random.Generator, scan, particles: Array, w: Array) -> Array:
        """The ``n`` random poses of augmented MCL: uniform (Table 8.3) or from the sensor proposal,
        whose modes must explain the scan better than the belief's best particle, and whose search is
        seeded with the belief's ``inject_seeds`` most probable ``particles (N, 3)`` (weights ``w``)."""
        if self.injector is None or scan is None or n == 0:
            return uniform_free_poses(self.view, n, rng, cells=self._inject_cells)
        r = np.asarray(scan.ranges, dtype=np.float64)
        a = np.asarray(scan.angles, dtype=np.float64)
        zmax, off = float(scan.max_range), self._offset(scan)
        best = particles[int(np.argmax(w))]
        bar = float(self.injector.loglik(best, r, a, zmax, off)[0]) if self.inject_better else None
        k = min(self.inject_seeds, w.shape[0])
        seeds = particles[np.argsort(-w, kind="stable")[:k]] if k else None
        return self.injector.draw(n, r, a, zmax, off, rng, better_than=bar, seeds=seeds)

    # ------------------------------------------------------------------------------------- run

    def run(
        self,
        records: Iterable,
        rng: np.random.Generator,
        *,
        state: MCLState | None = None,
        initial_pose: ArrayLike | None = None,
        initial_cov: ArrayLike = (0.25, 0.25, 0.07),
        odom: str = "odom",
        callback: Callable[[int, LaserScan, MCLState, PoseEstimate], object] | None = None,
        progress=None,
    ) -> MCLResult:
        """Localize through a log: one pose for every scan.

        Parameters
        ----------
        records : iterable
            Log records (:class:`pfslam.types.LaserScan`; others are ignored).
        rng : numpy.random.Generator
        state : MCLState, optional
            Initial belief; else ``initial_pose`` (tracking) or, with neither, global localization.
        initial_pose : array_like (3,), optional
        initial_cov : array_like (3,) or (3, 3)
            Covariance (or variances) of the initial belief around ``initial_pose``.
        odom : {"odom", "laser"}
            Odometry source: the scan's ``odom_pose`` or its recorded ``laser_pose``.
        callback : callable, optional
            ``callback(i, scan, state, estimate)`` after each scan; returning ``False`` stops the run.
        progress : optional
            An object with ``update(n)`` (a tqdm bar).

        Returns
        -------
        MCLResult
            On ``KeyboardInterrupt`` the scans processed so far are returned (``timings["interrupted"]``),
            the same as a run stopped after them (``callback`` returning ``False``).

        Notes
        -----
        In the main thread a Ctrl-C is deferred to the end of the scan being processed
        (:func:`pfslam.interrupt.deferred_interrupt`).  A ``KeyboardInterrupt`` that still arrives
        as an exception (from ``records``, ``callback``, or a second Ctrl-C) keeps the scans whose
        step was recorded, and the state after the last of them (:meth:`step` returns a new state).
        """
        if odom not in ("odom", "laser"):
            raise ValueError(f"run: odom must be 'odom' or 'laser', got {odom!r}")
        if state is None:
            state = (
                self.init_global(rng)
                if initial_pose is None
                else self.init_pose(initial_pose, initial_cov, rng)
            )
        ts, poses, covs, conv, upd, npart, wdom, pinj, lines, step_s = ([] for _ in range(10))
        timings = {"motion": 0.0, "weighting": 0.0, "estimate": 0.0, "resampling": 0.0, "total": 0.0}
        interrupted = False
        done = 0  # scans recorded; ``state`` is the state after them
        lists = (ts, poses, covs, conv, upd, npart, wdom, pinj, lines, step_s)
        with deferred_interrupt() as stop:
            try:
                for rec in records:
                    if not isinstance(rec, LaserScan):
                        continue
                    if stop.requested:
                        break
                    op = rec.odom_pose if odom == "odom" else rec.laser_pose
                    t_step = time.perf_counter()
                    new, est = self.step(state, rec, op, rng)
                    step_s.append(time.perf_counter() - t_step)
                    ts.append(rec.timestamp)
                    poses.append(est.pose)
                    covs.append(est.cov)
                    conv.append(est.converged)
                    upd.append(est.updated)
                    npart.append(est.n_particles)
                    wdom.append(est.weight)
                    pinj.append(est.extra.get("p_inject", 0.0))
                    lines.append(rec.line)
                    state, done = new, done + 1
                    for key, v in est.extra.get("timings", {}).items():
                        timings[key] = timings.get(key, 0.0) + v
                    if progress is not None:
                        progress.update(1)
                    if callback is not None and callback(done - 1, rec, state, est) is False:
                        break
            except KeyboardInterrupt:
                interrupted = True
                for lst in lists:  # a step caught before it was recorded in full
                    del lst[done:]
            interrupted = interrupted or stop.requested
        timings["interrupted"] = interrupted
        timings["updates"] = int(np.sum(upd)) if upd else 0
        return MCLResult(
            timestamps=np.asarray(ts, dtype=np.float64),
            poses=np.asarray(poses, dtype=np.float64).reshape(-1, 3),
            covs=np.asarray(covs, dtype=np.float64).reshape(-1, 3, 3),
            converged=np.asarray(conv, dtype=bool),
            updated=np.asarray(upd, dtype=bool),
            n_particles=np.asarray(npart, dtype=np.int64),
            weight=np.asarray(wdom, dtype=np.float64),
            p_inject=np.asarray(pinj, dtype=np.float64),
            state=state,
            timings=timings,
            lines=np.asarray(lines, dtype=np.int64),
            step_s=np.asarray(step_s, dtype=np.float64),
        )


#: Weight of all provisional particles together relative to the others, at most (1/3 of the total).
_PROVISIONAL_RATIO = 0.5


def _temper(logw: Array, ll: Array, target: float, iters: int = 30) -> float:
    """Largest ``beta`` in ``(0, 1]`` with ``ESS(logw + beta ll) >= target``.

    Bisection (the ESS decreases as ``beta`` grows), compiled: :func:`~.kernels.temper_kernel`.
    """
    ok = np.isfinite(ll) & np.isfinite(logw)
    if ok.sum() < 2:
        return 1.0
    return float(temper_kernel(np.ascontiguousarray(logw[ok]), np.ascontiguousarray(ll[ok]), target, iters))


def _logsumexp(a: Array) -> float:
    m = float(a.max())
    return m + math.log(float(np.exp(a - m).sum()))


def _region(view: MapView, region):
    from .sampling import _region_mask

    return _region_mask(view, region)
