"""Rao-Blackwellized particle filter grid SLAM with the improved proposal (GMapping class).

Grisetti, Stachniss & Burgard, "Improved techniques for grid mapping with Rao-Blackwellized particle
filters", IEEE T-RO 23(1), 2007 (sec. III-V, Table I); Doucet et al. (2000) and Murphy (1999) for the
factorisation ``p(x_{1:t}, m | z, u) = p(m | x_{1:t}, z) p(x_{1:t} | z, u)``; Thrun et al.,
*Probabilistic Robotics*, ch. 13.

Each particle is a trajectory hypothesis with its own occupancy map.  At every *update* (after the
robot moved ``linearUpdate`` metres or turned ``angularUpdate`` radians since the last one):

1. predict every particle by the odometry increment since the last update;
2. draw its new pose from the **improved proposal** (:mod:`.scanmatch`): scan-match the scan against
   the particle's own map from the prediction (corrected by the odometry error a wide search of the
   best particle found, ``searchAngle``), fit a Gaussian to likelihood x motion prior from a few
   sample points round the match, sample from it and multiply the weight by its normaliser -- or,
   with ``proposal="odometry"``, sample the motion model and weight by the likelihood;
3. insert the scan into each particle's map (:class:`.tiles.TileMaps`: copy-on-write tiles, so
   particles share what they have in common);
4. resample (systematic) only when the effective sample size drops below ``resampleThreshold * N``
   (selective resampling, sec. V of the paper).

Scans between updates are not processed; their poses are chained by odometry from the last corrected
pose of the chosen particle (``docs/design.md``, "Files") and then, with ``refine_between`` (the
default), matched at the end against that particle's map from those chained poses.  Trajectories are
kept as a tree of nodes (GMapping's ``TNode``): every update adds one node per particle pointing at
its parent, so the path of any particle, with all its resampling history, is read back at the end.

Motion model: GMapping's (``MotionModel::drawFromMotion``): for an odometry increment
``(dx, dy, dth)`` in the frame of the previous pose the noise standard deviations are
``srr |dx| + str |dth| + 0.3 srr |dy|``, ``srr |dy| + str |dth| + 0.3 srr |dx|`` and
``stt |dth| + srt sqrt(dx^2 + dy^2)``, independent.  GMapping draws this noise at every scan; here
the variances of the increments from scan to scan are summed up to the update (the same distribution
to first order) and the prior of the update is a Gaussian with them in the frame of the prediction.

Determinism: the normal deviates of the proposal and the uniforms of resampling come from the ``rng``
passed to :meth:`GridSLAM.step` / :meth:`GridSLAM.run`; the same seed gives the same run bit for bit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.filters.resampling import get_resampler
from pfslam.filters.weights import ess as ess_of
from pfslam.filters.weights import log_normalize
from pfslam.geometry import between, compose
from pfslam.interrupt import deferred_interrupt
from pfslam.types import LaserScan

from .scanmatch import (
    INFO_FAILED,
    _propose_many,
    _search,
    beam_tables,
    hermite_nodes,
    scan_normals,
)
from .tiles import TileMaps

Array = NDArray[np.float64]

__all__ = [
    "GridSLAM",
    "GridSLAMParams",
    "GridSLAMResult",
    "PreparedScan",
    "motion_std",
    "prepare_scan",
    "warmup",
]


_PROPOSALS = {"odometry": 0, "improved": 1}


@dataclass(frozen=True)
class GridSLAMParams:
    """Parameters, named as GMapping's (``gmapping/gridslamprocessor``, ``slam_gmapping``) where it has one.

    Attributes
    ----------
    particles : int
        Number of particles (30).
    srr, srt, str, stt : float
        Odometry noise: translation from translation, translation from rotation (m/rad), rotation from
        translation (rad/m), rotation from rotation (see the module docstring).  GMapping's defaults.
    linearUpdate, angularUpdate : float
        An update is made once the robot has travelled this far (m) or turned this much (rad) since the
        last one (1.0 m, 0.5 rad).
    temporalUpdate : float
        Also update when this many seconds passed since the last update (negative: never).
    resampleThreshold : float
        Resample when the effective sample size falls below ``resampleThreshold * particles`` (0.5).
    delta : float
        Map resolution, metres (0.05).
    sigma : float
        Final kernel width of the scan matcher, metres (0.05).
    kernelSize : int
        Radius, in cells, within which a beam end point finds its corresponding occupied cell (the
        ``near`` field of :mod:`.tiles`); GMapping searches a ``(2 kernelSize + 1)^2`` window, 1 by
        default, a 5 cm basin.  4 (20 cm) here: the field is kept up to date at insertion, so the
        radius costs time there (about its square per new occupied cell), not per look-up.
    lstep, astep : float
        Steps of the wide search (m, rad): rotations ``astep / 2`` apart within ``searchAngle``, the guide
        particle's translations ``2 lstep`` apart (0.05, 0.05).
    searchAngle : float
        Half-width of the rotation search, radians (0.4, 23 degrees: the raw odometry of the semi-real
        logs is off by more than 0.25 rad within one update at 2-4 updates of ACES, Freiburg 079 and
        Freiburg campus, where a narrower search cannot reach the right pose; see BENCHMARKS.md, grid
        SLAM, session 9).  Every update first matches the particle of
        largest weight (the *guide*) with a wide search: rotations within ``searchAngle`` times
        translations ``{-2 lstep, 0, 2 lstep}^2``, Levenberg-Marquardt from the 3 best.  What it finds,
        ``delta = prediction^-1 (+) match``, is the error of the odometry increment, the same for all
        particles, so every particle's matcher starts from ``prediction (+) delta``; a particle whose
        match still fails searches the rotations itself.  The motion prior stays centred on the
        prediction: only the starting point of the maximisation changes, not the proposal.
    iterations : int
        Levenberg-Marquardt iterations per kernel width at most (4; GMapping: 5 step halvings).
    levels : int
        Kernel widths of the matcher: ``2**(levels-1) * sigma`` down to ``sigma`` (2).
    lsigma : float
        Kernel width of the likelihood used by the proposal and the weights, metres (0.075).
    ogain : float
        The log weight increments are divided by ``ogain`` (3.0), as GMapping smooths its weights: the
        beams of a scan are not independent, so the product of their likelihoods is overconfident and
        would deplete the particle set at every update.
    pgain : float
        The likelihood in the proposal (and the scan matcher) is raised to ``1 / pgain`` (1.0: not
        tempered; the proposal stays as sharp as the scan allows in the directions the scan
        constrains, and as wide as the motion model in those it does not).
    lskip : int
        Use every ``(lskip + 1)``-th beam for matching and likelihood (0: all).
    maxRange : float or None
        Sensor range; readings at or beyond it are "no return" (None: each scan's ``max_range``).
    maxUrange : float
        Usable range: longer readings clear free space up to ``maxUrange`` and mark nothing (30 m).
    minimumScore : float
        The match counts as failed (the pose is then drawn from the motion model) if fewer than this
        fraction of the matched beams agree with the map (0.1).
    outlier : float
        Weight ``alpha`` of unexplained readings in the beam likelihood (0.05).
    occ_thresh : float
        A cell is occupied when ``hits >= occ_thresh * visits`` (0.1, GMapping's ``fullnessThreshold``;
        with 0.25 the relation error of Killian, ACES and Freiburg 079 was about twice as large, see
        BENCHMARKS.md, grid SLAM, session 9).
    proposal : {"improved", "odometry"}
        Proposal distribution.
    proposal_rule : {"cubature", "hermite"}
        Where the improved proposal evaluates its target around the match: the 6 nodes of the cubature
        rule or the 27 of the Gauss-Hermite rule, placed by the Laplace approximation (see
        :func:`.scanmatch.proposal_gaussian`).
    normals : bool
        Point-to-line distances for end points with a surface normal (False: point to point, as
        GMapping; see :mod:`.scanmatch`).
    proposal_cov : {"point", "line"}
        Hessian of the Laplace approximation that places the improved proposal's nodes: from the
        point-to-point residuals of the matcher ("point": every matched end point constrains both
        translations, so along a featureless corridor the nodes sit millimetres from the match and the
        proposal pins the pose there), or from point-to-line residuals where the scan gives an end point a
        surface normal ("line": a wall constrains only its normal direction, so along a corridor the
        Hessian is the motion prior's and the nodes, hence the fitted Gaussian, reach as far along it as
        the target allows; Grisetti et al. 2007, sec. IV, fig. 2).  The target itself is unchanged.
        Default "point": "line" lowered the relation error on Intel, ACES, Freiburg 079 and Killian
        (seed 0) but made the filter diverge on Freiburg campus (seeds 0 and 1: 1.27 and 3.52 m mean,
        max 50 and 148 m, against 0.21 and 0.15 m with "point"), so it stays an option.
    resampler : str
        Name of a resampler of :mod:`pfslam.filters.resampling` ("systematic").
    best : {"weight", "cumulative"}
        Which particle is reported: largest current weight, or largest sum of all its log-weight
        increments since the start (its whole lineage; "cumulative", the default).
    refine_between : bool
        After the run, match each scan between updates against the chosen particle's final map,
        starting from its odometry-chained pose (True, the default: it lowered the relation error on
        every log measured; False: keep the odometry-chained poses).
    tile_bits : int
        Tiles of ``2**tile_bits`` cells square (6: 64 x 64).
    """

    particles: int = 30
    srr: float = 0.1
    srt: float = 0.2
    str: float = 0.1
    stt: float = 0.2
    linearUpdate: float = 1.0
    angularUpdate: float = 0.5
    temporalUpdate: float = -1.0
    resampleThreshold: float = 0.5
    delta: float = 0.05
    sigma: float = 0.05
    kernelSize: int = 4
    lstep: float = 0.05
    astep: float = 0.05
    searchAngle: float = 0.4
    iterations: int = 4
    levels: int = 2
    lsigma: float = 0.075
    ogain: float = 3.0
    pgain: float = 1.0
    lskip: int = 0
    maxRange: float | None = None
    maxUrange: float = 30.0
    minimumScore: float = 0.1
    outlier: float = 0.05
    occ_thresh: float = 0.1
    proposal: str = "improved"
    proposal_rule: str = "cubature"
    normals: bool = False
    proposal_cov: str = "point"
    resampler: str = "systematic"
    best: str = "cumulative"
    refine_between: bool = True
    tile_bits: int = 6

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"GridSLAMParams.{name}: expected a positive number, got {v!r}")

        def nonneg(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"GridSLAMParams.{name}: expected a number >= 0, got {v!r}")

        def integer(name: str, lo: int, hi: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not lo <= v <= hi:
                raise ValueError(f"GridSLAMParams.{name}: expected an integer in [{lo}, {hi}], got {v!r}")

        integer("particles", 1, 100_000)
        for n in ("srr", "srt", "str", "stt", "linearUpdate", "angularUpdate"):
            nonneg(n)
        for n in ("delta", "sigma", "lsigma", "ogain", "pgain", "maxUrange", "lstep", "astep"):
            positive(n)
        nonneg("searchAngle")
        integer("kernelSize", 1, 16)
        integer("iterations", 1, 1000)
        integer("levels", 1, 8)
        integer("lskip", 0, 1000)
        integer("tile_bits", 4, 8)
        if self.maxRange is not None:
            positive("maxRange")
        if not isinstance(self.temporalUpdate, int | float) or math.isnan(self.temporalUpdate):
            raise ValueError(f"GridSLAMParams.temporalUpdate: expected a number, got {self.temporalUpdate!r}")
        if not 0.0 <= self.resampleThreshold <= 1.0:
            raise ValueError(
                f"GridSLAMParams.resampleThreshold: expected [0, 1], got {self.resampleThreshold!r}"
            )
        if not 0.0 <= self.minimumScore <= 1.0:
            raise ValueError(f"GridSLAMParams.minimumScore: expected [0, 1], got {self.minimumScore!r}")
        if not 0.0 < self.outlier < 1.0:
            raise ValueError(f"GridSLAMParams.outlier: expected (0, 1), got {self.outlier!r}")
        if not 0.0 < self.occ_thresh <= 1.0:
            raise ValueError(f"GridSLAMParams.occ_thresh: expected (0, 1], got {self.occ_thresh!r}")
        if self.proposal not in _PROPOSALS:
            raise ValueError(
                f"GridSLAMParams.proposal: expected one of {sorted(_PROPOSALS)}, got {self.proposal!r}"
            )
        if self.proposal_rule not in ("cubature", "hermite"):
            raise ValueError(
                f"GridSLAMParams.proposal_rule: expected 'cubature' or 'hermite', got {self.proposal_rule!r}"
            )
        if self.proposal_cov not in ("point", "line"):
            raise ValueError(
                f"GridSLAMParams.proposal_cov: expected 'point' or 'line', got {self.proposal_cov!r}"
            )
        if self.best not in ("weight", "cumulative"):
            raise ValueError(f"GridSLAMParams.best: expected 'weight' or 'cumulative', got {self.best!r}")
        get_resampler(self.resampler)

    def replace(self, **changes: Any) -> GridSLAMParams:
        """A copy with some fields changed (validated)."""
        d = asdict(self)
        unknown = set(changes) - set(d)
        if unknown:
            raise ValueError(f"GridSLAMParams: unknown parameter(s) {sorted(unknown)}")
        d.update(changes)
        return GridSLAMParams(**d)


def motion_std(delta: ArrayLike, srr: float, srt: float, str_: float, stt: float) -> Array:
    """GMapping's odometry noise: standard deviations ``(..., 3)`` of an increment ``delta (..., 3)``.

    ``(srr |dx| + str |dth| + 0.3 srr |dy|, srr |dy| + str |dth| + 0.3 srr |dx|,
    stt |dth| + srt sqrt(dx^2 + dy^2))``, in the frame of the predicted pose.
    """
    d = np.asarray(delta, dtype=np.float64)
    if d.ndim == 0 or d.shape[-1] != 3:
        raise ValueError(f"delta: expected shape (..., 3), got {d.shape}")
    ax, ay, at = np.abs(d[..., 0]), np.abs(d[..., 1]), np.abs(d[..., 2])
    sxy = 0.3 * srr
    return np.stack(
        [srr * ax + str_ * at + sxy * ay, srr * ay + str_ * at + sxy * ax, stt * at + srt * np.hypot(ax, ay)],
        axis=-1,
    )


@dataclass(frozen=True)
class PreparedScan:
    """One scan in the form the kernels take.

    Attributes
    ----------
    points : ndarray, shape (M, 2)
        End points of the beams used for matching (hits, every ``lskip + 1``-th), robot frame.
    normals : ndarray, shape (M, 2)
        Their surface normals, robot frame (``(0, 0)``: none).
    ranges : ndarray, shape (B',)
        Lengths to trace for map insertion (capped at ``maxUrange``).
    angles : ndarray, shape (B',)
        Their angles in the laser frame.
    is_hit : ndarray of bool, shape (B',)
        Whether each traced beam ends on an obstacle.
    offset : ndarray, shape (3,)
        Laser pose in the robot frame.
    cov_normals : ndarray, shape (M, 2), optional
        Normals for the proposal's Laplace approximation (``GridSLAMParams.proposal_cov``; default
        ``normals``).
    """

    points: Array
    normals: Array
    ranges: Array
    angles: Array
    is_hit: NDArray[np.bool_]
    offset: Array
    cov_normals: Array | None = None


def prepare_scan(scan: LaserScan, params: GridSLAMParams) -> PreparedScan:
    """Split a scan into matching points (and normals) and the beams to insert (:class:`PreparedScan`).

    Readings of 1 cm or less are dropped; readings at or beyond the sensor range (``maxRange``, else the
    scan's ``max_range``) or beyond ``maxUrange`` mark no obstacle and clear free space up to
    ``maxUrange`` (or the sensor range if shorter); the others are hits, and the matcher's points.
    """
    r = np.asarray(scan.ranges, dtype=np.float64)
    a = np.asarray(scan.angles, dtype=np.float64)
    mr = (
        float(scan.max_range)
        if params.maxRange is None
        else min(float(params.maxRange), float(scan.max_range))
    )
    r = np.where(np.isfinite(r), r, mr)  # the readers already make NaN / inf max-range readings
    keep = r > 0.01  # zero readings carry no information (GMapping skips them too)
    hit = keep & (r < mr) & (r < params.maxUrange)
    r_ins = np.minimum(r, params.maxUrange)
    off = np.asarray(scan.laser_offset, dtype=np.float64)
    c, s = math.cos(off[2]), math.sin(off[2])
    idx = np.flatnonzero(hit)
    lx = r[idx] * np.cos(a[idx])
    ly = r[idx] * np.sin(a[idx])
    pts_l = np.stack([lx, ly], axis=1)
    nl = scan_normals(pts_l) if (idx.size and params.normals) else np.zeros((idx.size, 2))
    if params.proposal_cov == "line" and idx.size:
        # grazing hits on a wall lie far apart: bridge wider gaps (the line fit still has to hold)
        nc = scan_normals(pts_l, max_gap=1.0)
    else:
        nc = None
    sel = slice(None, None, params.lskip + 1)
    pts_l, nl = pts_l[sel], nl[sel]
    nc = None if nc is None else nc[sel]
    pts = np.stack(
        [off[0] + c * pts_l[:, 0] - s * pts_l[:, 1], off[1] + s * pts_l[:, 0] + c * pts_l[:, 1]], axis=1
    )

    def rot(v: Array) -> Array:
        return np.ascontiguousarray(np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1))

    nrm = rot(nl)
    if nc is not None:
        nc = rot(nc)
    return PreparedScan(
        points=np.ascontiguousarray(pts),
        normals=nrm,
        cov_normals=nrm if nc is None else nc,
        ranges=np.ascontiguousarray(r_ins[keep]),
        angles=np.ascontiguousarray(a[keep]),
        is_hit=np.ascontiguousarray(hit[keep]),
        offset=off.copy(),
    )


@dataclass
class GridSLAMResult:
    """What a run produced.

    Attributes
    ----------
    timestamps : ndarray, shape (T,)
        Timestamps of every scan processed (updates and the scans between them).
    poses : ndarray, shape (T, 3)
        The chosen particle's robot poses at those scans (between updates chained by odometry, or
        refined, see ``GridSLAMParams.refine_between``).
    updates : ndarray of bool, shape (T,)
        Which scans were updates.
    best : int
        Index of the chosen particle.
    ess : ndarray, shape (U,)
        Effective sample size after each update's weighting.
    resampled : ndarray of bool, shape (U,)
        Whether each update resampled.
    failed_matches : int
        Particle-updates whose scan match failed (drawn from the motion model instead).
    timings : dict
        Seconds spent in ``scan_matching`` (the proposal), ``map_update``, ``resampling``, ``other``
        (scan preparation, bookkeeping) and ``total`` (all of :meth:`GridSLAM.step`).
    interrupted : bool
        The run stopped on KeyboardInterrupt; the result holds what was done before.
    log_evidence : float
        The filter's estimate of the log marginal likelihood of the scans (see
        :attr:`GridSLAM.log_evidence`).
    """

    timestamps: Array
    poses: Array
    updates: NDArray[np.bool_]
    best: int
    ess: Array
    resampled: NDArray[np.bool_]
    failed_matches: int
    timings: dict[str, float] = field(default_factory=dict)
    interrupted: bool = False
    log_evidence: float = 0.0

    @property
    def n_scans(self) -> int:
        return int(self.timestamps.shape[0])

    @property
    def n_updates(self) -> int:
        return int(np.count_nonzero(self.updates))

    @property
    def n_resamplings(self) -> int:
        return int(np.count_nonzero(self.resampled))


class GridSLAM:
    """Rao-Blackwellized particle filter grid SLAM (see the module docstring).

    Parameters
    ----------
    params : GridSLAMParams, optional
    initial_pose : array_like, shape (3,), optional
        World pose of the robot at the first scan (default: that scan's odometry pose, so the map is in
        the odometry frame).

    Notes
    -----
    The filter state is the particle set (``poses (N, 3)``, normalised ``log_weights (N,)``), the maps
    (:attr:`maps`, shared tiles) and the trajectory tree.  The maps are large and shared, so
    :meth:`step` updates the state in place instead of returning a new one; :attr:`poses`,
    :attr:`log_weights` return copies.
    """

    def __init__(
        self, params: GridSLAMParams | None = None, *, initial_pose: ArrayLike | None = None
    ) -> None:
        self.params = GridSLAMParams() if params is None else params
        if not isinstance(self.params, GridSLAMParams):
            raise ValueError(f"params: expected a GridSLAMParams, got {type(self.params).__name__}")
        p = self.params
        self.n = p.particles
        self._initial = None if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        if self._initial is not None and self._initial.shape != (3,):
            raise ValueError(f"initial_pose: expected shape (3,), got {self._initial.shape}")
        self.maps = TileMaps(self.n, p.delta, bits=p.tile_bits, radius=p.kernelSize, occ_thresh=p.occ_thresh)
        self._poses = np.zeros((self.n, 3))
        self._logw = np.full(self.n, -math.log(self.n))
        self._cum = np.zeros(self.n)
        self._log_evidence = 0.0
        self._gh_u, self._gh_logw = hermite_nodes(p.proposal_rule)
        self._sigmas = p.sigma * 2.0 ** np.arange(p.levels - 1, -1, -1, dtype=np.float64)
        self._resample = get_resampler(p.resampler)
        self._ell_t, self._w_t = beam_tables(p.outlier)
        # trajectory tree
        self._node_pose = np.zeros((1024, 3))
        self._node_parent = np.zeros(1024, dtype=np.int64)
        self._node_scan = np.zeros(1024, dtype=np.int64)
        self._n_nodes = 0
        self._node = np.full(self.n, -1, dtype=np.int64)
        # per scan
        self._times: list[float] = []
        self._odom: list[Array] = []
        self._is_update: list[bool] = []
        self._kept: dict[int, PreparedScan] = {}
        # update bookkeeping
        self._odom_last: Array | None = None
        self._odom_update: Array | None = None
        self._t_update = -math.inf
        self._lin = 0.0
        self._ang = 0.0
        self._var = np.zeros(3)
        self._ess: list[float] = []
        self._resampled: list[bool] = []
        self._failed = 0
        self.timings = {"scan_matching": 0.0, "map_update": 0.0, "resampling": 0.0, "total": 0.0}
        self._info = np.zeros((self.n, 4))
        self._nocorr = np.zeros((0, 3))
        # True from the first change of the state in a step to its end: an interrupt then finds it
        # half-updated (see :meth:`run`)
        self._dirty = False

    # ------------------------------------------------------------------------------------ state
    @property
    def poses(self) -> Array:
        """Current particle poses ``(N, 3)`` (a copy)."""
        return self._poses.copy()

    @property
    def log_weights(self) -> Array:
        """Current normalised log-weights ``(N,)`` (a copy)."""
        return self._logw.copy()

    @property
    def n_scans(self) -> int:
        return len(self._times)

    @property
    def n_updates(self) -> int:
        return len(self._ess) + (1 if self._n_nodes else 0)

    @property
    def last_info(self) -> Array:
        """Per-particle figures of the last update ``(N, 4)``: inliers, iterations, failed, log-weight."""
        return self._info.copy()

    @property
    def log_evidence(self) -> float:
        """The filter's estimate of the log marginal likelihood of the scans so far: the sum over updates
        of ``log sum_i W_i exp(l_i)``, ``W`` the normalised weights before the update and ``l_i`` each
        particle's log weight increment (the proposal's normaliser, divided by ``ogain``; Doucet, de
        Freitas & Gordon 2001).  Comparable between runs of the same log with the same parameters (e.g.
        seeds): on ACES and the Infinite Corridor the runs that closed their loops were the most likely
        ones (BENCHMARKS.md, grid SLAM, session 10); with one particle it is that particle's cumulative
        log weight.  ``-inf`` once every particle had weight zero at an update."""
        return float(self._log_evidence)

    def best_particle(self) -> int:
        """Index of the particle reported (``GridSLAMParams.best``)."""
        if self.params.best == "weight":
            return int(np.argmax(self._logw))
        return int(np.argmax(self._cum))

    # ------------------------------------------------------------------------------------ nodes
    def _add_nodes(self, poses: Array, parents: NDArray[np.int64], scan_index: int) -> NDArray[np.int64]:
        n = poses.shape[0]
        if self._n_nodes + n > self._node_pose.shape[0]:
            cap = max(2 * self._node_pose.shape[0], self._n_nodes + n)
            for name in ("_node_pose", "_node_parent", "_node_scan"):
                a = getattr(self, name)
                b = np.zeros((cap,) + a.shape[1:], dtype=a.dtype)
                b[: self._n_nodes] = a[: self._n_nodes]
                setattr(self, name, b)
        ids = np.arange(self._n_nodes, self._n_nodes + n, dtype=np.int64)
        self._node_pose[ids] = poses
        self._node_parent[ids] = parents
        self._node_scan[ids] = scan_index
        self._n_nodes += n
        return ids

    def lineage(self, particle: int) -> tuple[NDArray[np.int64], Array]:
        """Scan indices ``(U,)`` of the updates and the poses ``(U, 3)`` of one particle's trajectory."""
        particle = self.maps._check_particle(particle)
        node = int(self._node[particle])
        scans = []
        poses = []
        while node >= 0:
            scans.append(self._node_scan[node])
            poses.append(self._node_pose[node])
            node = int(self._node_parent[node])
        if not scans:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        return np.array(scans[::-1], dtype=np.int64), np.array(poses[::-1])

    # ------------------------------------------------------------------------------------ step
    def step(self, scan: LaserScan, rng: np.random.Generator) -> bool:
        """Process one scan; returns whether it was an update.

        Parameters
        ----------
        scan : LaserScan
            Its ``odom_pose`` is the odometry; its ``laser_offset`` the laser in the robot frame.
        rng : numpy.random.Generator
            Source of the proposal's normal deviates and of the resampling uniforms.
        """
        if not isinstance(scan, LaserScan):
            raise ValueError(f"scan: expected a LaserScan, got {type(scan).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        t0 = time.perf_counter()
        p = self.params
        odom = np.asarray(scan.odom_pose, dtype=np.float64)
        k = len(self._times)
        if self._odom_last is None:
            start = odom if self._initial is None else self._initial
            prep = prepare_scan(scan, p)
            self._dirty = True
            self._poses[:] = start
            t1 = time.perf_counter()
            self.maps.insert(compose(start, prep.offset)[None, :], prep.ranges, prep.angles, prep.is_hit, [0])
            self.maps.resample(np.zeros(self.n, dtype=np.int64))
            self.timings["map_update"] += time.perf_counter() - t1
            self._node = self._add_nodes(self._poses, np.full(self.n, -1, dtype=np.int64), k)
            self._commit_scan(scan, odom, True, prep)
            self._odom_update = odom
            self._t_update = scan.timestamp
            self._dirty = False
            self.timings["total"] += time.perf_counter() - t0
            return True
        # the odometry since the last update, kept in locals until the scan is committed
        d = between(self._odom_last, odom)
        lin = self._lin + math.hypot(d[0], d[1])
        ang = self._ang + abs(d[2])
        var = self._var + motion_std(d, p.srr, p.srt, p.str, p.stt) ** 2
        due = lin >= p.linearUpdate or ang >= p.angularUpdate
        if p.temporalUpdate >= 0 and scan.timestamp - self._t_update > p.temporalUpdate:
            due = True
        if not due:
            prep = prepare_scan(scan, p) if p.refine_between else None
            self._dirty = True
            self._lin, self._ang, self._var, self._odom_last = lin, ang, var, odom
            self._commit_scan(scan, odom, False, prep)
        else:
            self._update(scan, odom, k, var, rng)
        self._dirty = False
        self.timings["total"] += time.perf_counter() - t0
        return due

    def _commit_scan(self, scan: LaserScan, odom: Array, update: bool, prep: PreparedScan | None) -> None:
        self._times.append(float(scan.timestamp))
        self._odom.append(odom)
        self._is_update.append(update)
        if update:
            self._odom_last = odom
        if prep is not None and not update and self.params.refine_between:
            self._kept[len(self._times) - 1] = prep

    def _update(self, scan: LaserScan, odom: Array, k: int, var: Array, rng: np.random.Generator) -> None:
        """An update with the scan; ``var`` the odometry variances summed since the last one.  The
        state is changed only after the scan match (``_dirty`` from there on)."""
        p = self.params
        prep = prepare_scan(scan, p)
        delta = between(self._odom_update, odom)
        pred = np.ascontiguousarray(compose(self._poses, delta))
        std = np.sqrt(var)
        z = rng.standard_normal((self.n, 3))
        new = np.empty((self.n, 3))
        inc = np.empty(self.n)
        m = self.maps
        min_in = int(math.ceil(p.minimumScore * prep.points.shape[0]))
        n_rot = int(round(p.searchAngle / (0.5 * p.astep)))
        guide = int(np.argmax(self._logw))
        t1 = time.perf_counter()
        _propose_many(
            m.table, m.tx0, m.ty0, m.bits, m.inv_res, m.resolution, m.cells, prep.points, prep.normals,
            prep.normals if prep.cov_normals is None else prep.cov_normals, pred,
            std, z, _PROPOSALS[p.proposal], self._sigmas, p.lsigma, self._ell_t, self._w_t,
            math.log(p.outlier), 1.0 / p.pgain, 1.0 / p.ogain, p.iterations, min_in, n_rot, 0.5 * p.astep,
            guide, n_rot,
            1, 2.0 * p.lstep, self._gh_u, self._gh_logw, new, inc, self._info,
        )  # fmt: skip
        t2 = time.perf_counter()
        self.timings["scan_matching"] += t2 - t1
        failed = int(self._info[:, INFO_FAILED].sum())
        logw, log_z = log_normalize(self._logw + inc, all_zero="uniform")
        self._dirty = True
        self._failed += failed
        m.insert(compose(new, prep.offset), prep.ranges, prep.angles, prep.is_hit)
        t3 = time.perf_counter()
        self.timings["map_update"] += t3 - t2
        # commit
        self._poses = new
        self._cum = self._cum + inc
        self._log_evidence += float(log_z)
        self._node = self._add_nodes(new, self._node, k)
        W = np.exp(logw)
        e = float(ess_of(logw))
        self._ess.append(e)
        do = e < p.resampleThreshold * self.n
        if do:
            idx = self._resample(W / W.sum(), self.n, rng)
            m.resample(idx)
            self._poses = self._poses[idx]
            self._cum = self._cum[idx]
            self._node = self._node[idx]
            logw = np.full(self.n, -math.log(self.n))
        self._logw = logw
        self._resampled.append(bool(do))
        self._odom_update = odom
        self._t_update = scan.timestamp
        self._lin = 0.0
        self._ang = 0.0
        self._var = np.zeros(3)
        self._commit_scan(scan, odom, True, None)
        self.timings["resampling"] += time.perf_counter() - t3

    # ------------------------------------------------------------------------------------ run
    def run(
        self,
        records: Iterable[Any],
        rng: np.random.Generator,
        *,
        max_scans: int | None = None,
        callback: Callable[[GridSLAM, bool], None] | None = None,
    ) -> GridSLAMResult:
        """Process a stream of records (``LaserScan``; others, e.g. ``Odometry``, are skipped).

        Parameters
        ----------
        records : iterable
        rng : numpy.random.Generator
        max_scans : int, optional
            Stop after this many scans.
        callback : callable, optional
            ``callback(slam, updated)`` after every scan (progress bars, animation frames).

        Returns
        -------
        GridSLAMResult
            Also when interrupted (Ctrl-C): then ``interrupted`` is True and it holds the scans done,
            the same, bit for bit, as a run with ``max_scans`` that number of scans.

        Notes
        -----
        In the main thread a Ctrl-C is deferred to the end of the scan being processed
        (:func:`pfslam.interrupt.deferred_interrupt`): the maps are changed in place, and an
        interrupt in the middle of an update would leave them holding one scan more than the
        trajectory.  A ``KeyboardInterrupt`` that still arrives as an exception (raised by
        ``records`` or ``callback``, or a second Ctrl-C while the first is deferred) ends the run the
        same way when it finds the state between two changes; one that finds it half-updated
        propagates, since no consistent result exists then.
        """
        interrupted = False
        with deferred_interrupt() as stop:
            try:
                for rec in records:
                    if not isinstance(rec, LaserScan):
                        continue
                    if max_scans is not None and self.n_scans >= max_scans:
                        break
                    if stop.requested:
                        break
                    updated = self.step(rec, rng)
                    if callback is not None:
                        callback(self, updated)
            except KeyboardInterrupt:
                if self._dirty:
                    raise
                interrupted = True
            interrupted = interrupted or stop.requested
        return self.result(interrupted=interrupted)

    # ------------------------------------------------------------------------------------ output
    def trajectory(self, particle: int | None = None) -> tuple[Array, Array]:
        """Timestamps ``(T,)`` and robot poses ``(T, 3)`` of one particle (default the best) at every
        scan: its corrected poses at updates, odometry-chained (or refined) ones in between."""
        if particle is None:
            particle = self.best_particle()
        scans, poses = self.lineage(particle)
        T = len(self._times)
        out = np.zeros((T, 3))
        if T == 0 or scans.size == 0:
            return np.array(self._times), out
        odom = np.array(self._odom)
        # the last update at or before each scan
        last = np.searchsorted(scans, np.arange(T), side="right") - 1
        last = np.maximum(last, 0)
        out = compose(poses[last], between(odom[scans[last]], odom))
        if self.params.refine_between and self._kept:
            out = self._refine(particle, out, odom, scans[last])
        return np.array(self._times), out

    def _refine(self, particle: int, poses: Array, odom: Array, anchor: NDArray[np.int64]) -> Array:
        """Match the kept scans between updates against one particle's map, with the wide search of the
        updates (rotations within ``searchAngle``, translations ``2 lstep`` apart), from their
        odometry-chained poses and with the odometry noise since the anchor update as prior."""
        p = self.params
        m = self.maps
        out = poses.copy()
        info = np.empty(3)
        n_rot = int(round(p.searchAngle / (0.5 * p.astep)))
        for k, prep in self._kept.items():
            if prep.points.shape[0] == 0:
                continue
            std = np.maximum(motion_std(between(odom[anchor[k]], odom[k]), p.srr, p.srt, p.str, p.stt), 1e-3)
            info[:] = 1.0 / std**2
            x0 = out[k].copy()
            x, _o, _ll, n_in, _ev = _search(
                x0, prep.points, prep.normals, m.table, particle, m.tx0, m.ty0, m.bits, m.inv_res,
                m.resolution, m.cells, self._sigmas, self._ell_t, self._w_t, math.log(p.outlier),
                1.0 / p.pgain,
                x0, info, True, p.iterations, n_rot, 0.5 * p.astep, 1, 2.0 * p.lstep, 3, self._nocorr,
            )  # fmt: skip
            if n_in >= p.minimumScore * prep.points.shape[0]:
                out[k] = x
        return out

    def timing_split(self) -> dict[str, float]:
        """Seconds in ``scan_matching``, ``map_update``, ``resampling``, ``other`` and ``total``."""
        t = dict(self.timings)
        t["other"] = max(t["total"] - t["scan_matching"] - t["map_update"] - t["resampling"], 0.0)
        return t

    def result(self, *, interrupted: bool = False) -> GridSLAMResult:
        """The run so far as a :class:`GridSLAMResult`."""
        t, poses = self.trajectory()
        return GridSLAMResult(
            timestamps=t,
            poses=poses,
            updates=np.array(self._is_update, dtype=bool),
            best=self.best_particle(),
            ess=np.array(self._ess),
            resampled=np.array(self._resampled, dtype=bool),
            failed_matches=int(self._failed),
            timings=self.timing_split(),
            interrupted=bool(interrupted),
            log_evidence=self.log_evidence,
        )

    def map_probability(
        self, particle: int | None = None
    ) -> tuple[NDArray[np.float32], tuple[float, float], float]:
        """Occupancy frequency ``(H, W)`` (NaN unknown) of a particle's map (default the best), the world
        position of the outer corner of cell ``[0, 0]`` and the resolution."""
        if particle is None:
            particle = self.best_particle()
        prob, origin = self.maps.probability(particle)
        return prob, origin, self.maps.resolution


def warmup(params: GridSLAMParams | None = None) -> float:
    """Compile (or load from numba's cache) every kernel a run uses, on a tiny synthetic run.

    Returns the seconds it took, so that timings of real runs can leave compilation out.

    Raises
    ------
    KeyboardInterrupt
        On Ctrl-C, also one the tiny run caught (its result is not wanted).
    """
    t0 = time.perf_counter()
    p = (GridSLAMParams() if params is None else params).replace(particles=2, refine_between=True)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 91)
    c, s = np.cos(angles), np.sin(angles)
    big = np.full_like(s, np.inf)
    scans = []
    for k in range(4):
        x = 0.6 * k  # a corridor 2 m wide (walls at y = +-1) ending in a wall at x = 6
        left = np.divide(1.0, s, out=big.copy(), where=s > 1e-9)
        right = np.divide(-1.0, s, out=big.copy(), where=s < -1e-9)
        end = np.divide(6.0 - x, c, out=big.copy(), where=c > 1e-9)
        rr = np.minimum(np.minimum(left, right), np.minimum(end, 20.0))
        pose = np.array([x, 0.0, 0.0])
        scans.append(LaserScan(float(k), rr, angles, 20.0, pose.copy(), pose.copy()))
    for prop in ("improved", "odometry"):
        slam = GridSLAM(p.replace(proposal=prop, linearUpdate=0.5, resampleThreshold=1.0))
        if slam.run(scans, np.random.default_rng(0)).interrupted:
            raise KeyboardInterrupt
    return time.perf_counter() - t0
