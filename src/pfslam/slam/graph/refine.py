"""Laser loop-closure refinement of a trajectory: a pose-graph back end for laser SLAM.

Given the scans of a log and an initial trajectory (raw odometry, or the best particle of a
Rao-Blackwellized particle filter), :func:`refine_trajectory` builds and optimizes a pose graph in the
manner of graph-based laser SLAM (Grisetti et al., "A tutorial on graph-based SLAM", IEEE ITS Magazine
2010, sec. III; Olson, "Real-time correlative scan matching", ICRA 2009, and Hess et al., "Real-time loop
closure in 2D LIDAR SLAM", ICRA 2016, for matching a scan against a submap by branch and bound; the
robust loop edges after Agarwal et al., ICRA 2013):

1. **Keyframes**: the first scan and every scan after which the initial trajectory has moved
   ``keyframe_distance`` or turned ``keyframe_angle``.
2. **Odometry edges** between consecutive keyframes: the initial trajectory's increment, refined by a
   correlative match (:mod:`.correlative`) of the new keyframe's scan against a local map of the
   previous ``odom_submap`` keyframes (small window).  An accepted match gives the edge the match
   information; a rejected one keeps the initial increment with an information that falls with the
   distance travelled (``odom_sigma_*``).
3. **Loop-closure candidates**: for each keyframe ``j`` (every ``loop_every``-th), the keyframes ``i``
   at least ``loop_min_separation`` keyframes earlier whose current estimate lies within
   ``loop_radius + loop_radius_growth * s`` of ``j``'s, ``s`` the path length from ``i`` to ``j``
   (the drift the initial trajectory may have accumulated since), nearest first, at most
   ``loop_candidates`` of them.
4. **Verification**: keyframe ``j``'s scan is matched against a submap of keyframes ``i - w .. i + w``
   (``w = loop_submap``) over a window of the candidate radius and ``loop_window_theta`` (+ growth),
   multi-resolution and exhaustive; a match is accepted when its score is at least ``min_score`` and
   its best distinct second mode scores at most ``max_ambiguity`` times as much, and keyframe ``i``'s
   own scan scores at least ``min_reverse_score`` against the submap of keyframes ``j - w .. j`` moved
   by the match (the test in the other direction).
5. Accepted edges carry a robust kernel (DCS by default) and the graph is re-optimized
   (Gauss-Newton, :func:`.optimize`) whenever a new edge disagrees with the current estimate by more
   than ``reoptimize_xy`` / ``reoptimize_theta``, so that later candidates are searched from the
   corrected estimate; a final optimization follows the last keyframe.
6. **Interpolation**: a scan between keyframes ``a`` and ``b`` gets the correction of ``a`` and of ``b``
   (each applied rigidly to the initial trajectory) blended by its path fraction between them.

Poses are robot poses; scan end points are placed through each scan's ``laser_offset``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.datasets.g2o import PoseGraph
from pfslam.geometry import between, compose, inverse, transform_points, wrap_angle
from pfslam.types import LaserScan

from .correlative import build_lookup_table, correlative_match
from .optimize import optimize

Array = NDArray[np.float64]

__all__ = [
    "RefineInfo",
    "RefineParams",
    "keyframe_indices",
    "reference_points",
    "refine_trajectory",
    "scan_points",
]


@dataclass(frozen=True)
class RefineParams:
    """Parameters of :func:`refine_trajectory` (one setting for every log; lengths in metres).

    Attributes
    ----------
    keyframe_distance, keyframe_angle : float
        A new keyframe after this much motion of the initial trajectory [m, rad].
    match_range : float
        Beams longer than this are left out of matching [m].
    point_spacing : float
        Scan end points are thinned to one per cell of this size before matching [m].
    ref_max_gap : float
        Reference (submap) scans are drawn as polylines: consecutive end points closer than this are
        joined, so that walls seen by sparse beams are continuous in the tables [m].
    resolution : float
        Cell size of the matching tables [m].
    sigma : float
        End-point kernel width of the tables [m].
    coarse_step : int
        Block size of the top level of the branch and bound (cells, a power of two; levels 1, 2, 4,
        ... up to it).
    odom_submap : int
        Keyframes in the local map an odometry edge is matched against.
    odom_window_xy, odom_window_theta : float
        Search window of the odometry match [m, rad].
    odom_min_score : float
        Least score of an odometry match.
    odometry_guess : bool
        Where the scans' own odometry increment between two keyframes differs from the initial
        trajectory's by more than the odometry window, also match from it and keep the better match
        (True).  A SLAM filter's trajectory given as the initial one can hold a gross error (a grid
        SLAM update turned 10-15 degrees by a look-alike); its increment then puts the window off the
        true motion, and the edge would keep the error.  From raw odometry the two are the same.
    odom_unique_distance, odom_unique_angle : float
        Second modes of an odometry match are looked for this far from the best [m, rad] (inside its
        small window: a corridor that does not fix the motion along it fails the uniqueness test).
    odom_sigma_xy, odom_sigma_theta : float
        Standard deviation of an unmatched odometry increment per metre travelled (plus
        ``odom_sigma_floor`` metres / radians) [m/m, rad/m].
    odom_sigma_rot : float
        Extra heading deviation per radian turned [rad/rad].
    odom_sigma_floor : float
    match_sigma_xy, match_sigma_theta : float
        Standard deviation given to an accepted match (odometry or loop) [m, rad].
    loop_min_separation : int
        Least keyframe distance between the two ends of a loop closure.
    loop_every : int
        Look for loops at every ``loop_every``-th keyframe.
    loop_radius, loop_radius_growth, loop_max_radius : float
        Candidate radius ``min(loop_radius + loop_radius_growth * s, loop_max_radius)`` [m, m/m, m].
    loop_window_theta, loop_window_theta_growth, loop_max_window_theta : float
        Rotation half-window of the loop search, likewise [rad, rad/m, rad].
    loop_candidates : int
        Candidates verified per keyframe (nearest first).
    loop_submap : int
        Half-width (keyframes) of the submap a loop candidate's scan is matched against.
    min_score : float
        Least score of an accepted loop match (mean table value of the scan's points, ``[0, 1]``).
    min_reverse_score : float
        Least score of the other direction: keyframe ``i``'s scan in the table of the submap of
        keyframes ``j - loop_submap .. j`` moved by the match (rejects a scan that fits into a larger
        submap at a wrong place).
    max_ambiguity : float
        Largest ratio of the second-mode score to the best one.
    unique_distance, unique_angle : float
        How far a second mode must lie from the best match [m, rad].
    min_points : int
        Least scan points (after thinning) for a scan to be matched.
    robust : str
        Kernel of the loop edges (``"dcs"``, ``"huber"``, ``"cauchy"`` or ``"none"``).
    robust_scale : float
        Its width (DCS ``Φ``).
    reoptimize_xy, reoptimize_theta : float
        Re-optimize when an accepted loop disagrees with the estimate by more than this [m, rad].
    group_size, group_window, group_xy, group_theta : int, int, float, float
        **Consistent loop groups** (0 disables): when at least ``group_size`` loop edges ending in the
        last ``group_window`` keyframes (the new one among them) disagree with the estimate, and their
        disagreements -- where each says its keyframe should be, against where it is -- lie within
        ``group_xy`` / ``group_theta`` [m, rad] of the new edge's, they are taken as one closure and
        exempted from the robust kernel, provided they reach two parts of the old map (more than
        ``loop_min_separation`` keyframes apart) and leave at least as many of the other loop edges
        inliers.  One edge that disagrees with a long chain of matched odometry edges by metres gets a
        DCS weight near zero, and so would every later one of a loop the estimate reached with that
        error; several independent matches that call for the same correction are the evidence a single
        one lacks.  Off by default (0, 20, 0.25 m, 0.03 rad): on Killian it closed the final loop that
        DCS alone leaves open on some RBPF paths but accepted wrong groups on others, and the outcome
        flips with micrometre changes of the input path (BENCHMARKS.md, grid SLAM, session 11).
    gnc_steps : int
        Graduated final optimization (graduated non-convexity; 0: off, 3 by default): before the last
        optimization, optimize with the robust kernel ``robust_scale * 10**k`` for ``k = gnc_steps ..
        1``, each from the one before.  Loop edges that the sequential pass discounted to a weight
        near 0 -- a loop the estimate reached metres off, every match of it disagreeing with a chain of
        matched odometry edges -- can then still pull the estimate where many of them agree, and the
        wrong ones are discounted again as the kernel narrows.  On Killian from the RBPF's paths it
        met the relation bars on 7 of 10 seeds, against 3 of 6 without (BENCHMARKS.md, grid SLAM,
        session 11).
    iterations : int
        Gauss-Newton iterations of each optimization.
    """

    keyframe_distance: float = 1.0
    keyframe_angle: float = 0.5
    match_range: float = 20.0
    point_spacing: float = 0.1
    ref_max_gap: float = 0.4
    resolution: float = 0.05
    sigma: float = 0.05
    coarse_step: int = 16
    odom_submap: int = 5
    odom_window_xy: float = 0.3
    odom_window_theta: float = 0.15
    odom_min_score: float = 0.5
    odometry_guess: bool = True
    odom_unique_distance: float = 0.15
    odom_unique_angle: float = 0.05
    odom_sigma_xy: float = 0.1
    odom_sigma_theta: float = 0.05
    odom_sigma_rot: float = 0.1
    odom_sigma_floor: float = 0.02
    match_sigma_xy: float = 0.05
    match_sigma_theta: float = 0.01
    loop_min_separation: int = 30
    loop_every: int = 2
    loop_radius: float = 1.0
    loop_radius_growth: float = 0.05
    loop_max_radius: float = 12.0
    loop_window_theta: float = 0.2
    loop_window_theta_growth: float = 0.005
    loop_max_window_theta: float = 0.6
    loop_candidates: int = 2
    loop_submap: int = 5
    min_score: float = 0.55
    min_reverse_score: float = 0.35
    max_ambiguity: float = 0.9
    unique_distance: float = 0.5
    unique_angle: float = 0.2
    min_points: int = 30
    robust: str = "dcs"
    robust_scale: float = 1.0
    reoptimize_xy: float = 0.05
    reoptimize_theta: float = 0.02
    group_size: int = 0
    group_window: int = 20
    group_xy: float = 0.25
    group_theta: float = 0.03
    gnc_steps: int = 3
    iterations: int = 20

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "robust":
                if v not in ("dcs", "huber", "cauchy", "none"):
                    raise ValueError(f"RefineParams.robust: expected dcs, huber, cauchy or none, got {v!r}")
            elif isinstance(v, int | float) and not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"RefineParams.{f.name} must be finite and >= 0, got {v}")
        if self.resolution <= 0 or self.sigma <= 0 or self.coarse_step < 1 or self.loop_every < 1:
            raise ValueError("RefineParams: resolution, sigma must be > 0; coarse_step, loop_every >= 1")


@dataclass(frozen=True)
class RefineInfo:
    """What :func:`refine_trajectory` did.

    Attributes
    ----------
    keyframes : ndarray of int64, shape (N,)
        Scan indices of the keyframes.
    keyframe_poses : ndarray, shape (N, 3)
        Optimized keyframe poses.
    loops : ndarray of int64, shape (L, 2)
        Keyframe numbers ``(i, j)`` (rows of ``keyframes``) of the accepted loop closures.
    loop_scores : ndarray, shape (L, 3)
        ``(score, second, reverse score)`` of each accepted match.
    loop_weights : ndarray, shape (L,)
        Final robust weight of each loop edge (near 0: the optimizer discounted it).
    loop_trusted : ndarray of bool, shape (L,)
        Loop edges of a consistent group, exempt from the robust kernel (``RefineParams.group_size``).
    candidates, rejected : int
        Loop candidates verified, and of them rejected by the match tests.
    odometry_matched : int
        Odometry edges refined by a match.
    graph : PoseGraph
        The final graph (vertex ids = keyframe numbers).
    chi2 : float
        Its final ``χ²``.
    optimizations : int
    seconds, cpu_seconds : float
        Wall and thread CPU time.
    params : dict
    """

    keyframes: NDArray[np.int64]
    keyframe_poses: Array
    loops: NDArray[np.int64]
    loop_scores: Array
    loop_weights: Array
    loop_trusted: NDArray[np.bool_]
    candidates: int
    rejected: int
    odometry_matched: int
    graph: PoseGraph
    chi2: float
    optimizations: int
    seconds: float
    cpu_seconds: float
    params: dict[str, Any]

    def summary(self) -> dict[str, Any]:
        """JSON-ready counts and timings."""
        return {
            "keyframes": int(self.keyframes.shape[0]),
            "loops_accepted": int(self.loops.shape[0]),
            "loops_discounted": int(np.sum(self.loop_weights < 0.1)),
            "candidates": self.candidates,
            "rejected": self.rejected,
            "odometry_matched": self.odometry_matched,
            "chi2": self.chi2,
            "optimizations": self.optimizations,
            "seconds": self.seconds,
            "cpu_seconds": self.cpu_seconds,
        }


# ----------------------------------------------------------------------------------------------
# helpers


def keyframe_indices(poses: ArrayLike, distance: float, angle: float) -> NDArray[np.int64]:
    """Indices ``(N,)`` of the keyframes of a trajectory ``(K, 3)``: the first pose and each pose
    that moved ``distance`` or turned ``angle`` from the previous keyframe."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"poses: expected shape (K, 3), got {P.shape}")
    if P.shape[0] == 0:
        return np.zeros(0, np.int64)
    keep = [0]
    last = P[0]
    for k in range(1, P.shape[0]):
        d = between(last, P[k])
        if math.hypot(d[0], d[1]) >= distance or abs(d[2]) >= angle:
            keep.append(k)
            last = P[k]
    return np.asarray(keep, np.int64)


def scan_points(scan: LaserScan, *, max_range: float, spacing: float) -> Array:
    """End points ``(N, 2)`` of a scan's valid beams (``< min(max_range, scan.max_range)``) in the
    **robot** frame, thinned to one per ``spacing`` cell (the first beam of each cell)."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    ok = np.isfinite(r) & (r > 0.0) & (r < min(max_range, scan.max_range))
    a = scan.angles[ok]
    pts = np.stack([r[ok] * np.cos(a), r[ok] * np.sin(a)], axis=1)
    pts = transform_points(np.asarray(scan.laser_offset, np.float64), pts)
    if spacing > 0 and pts.shape[0]:
        cell = np.floor(pts / spacing).astype(np.int64)
        _, first = np.unique(cell, axis=0, return_index=True)
        pts = pts[np.sort(first)]
    return pts


def reference_points(scan: LaserScan, *, max_range: float, max_gap: float, spacing: float) -> Array:
    """A scan's end points ``(N, 2)`` in the robot frame as a polyline: valid end points of adjacent
    beams closer than ``max_gap`` are joined by points ``spacing`` apart (then thinned to one per
    ``spacing`` cell)."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    ok = np.isfinite(r) & (r > 0.0) & (r < min(max_range, scan.max_range))
    pts = np.stack([r * np.cos(scan.angles), r * np.sin(scan.angles)], axis=1)
    out = [pts[ok]]
    if pts.shape[0] > 1 and max_gap > 0:
        a, b = pts[:-1], pts[1:]
        d = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
        join = ok[:-1] & ok[1:] & (d < max_gap) & (d > spacing)
        if np.any(join):
            n = np.ceil(d[join] / spacing).astype(np.int64)
            seg = np.repeat(np.arange(int(join.sum())), n)
            t = (np.arange(seg.shape[0]) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
            aa, bb = a[join][seg], b[join][seg]
            out.append(aa + t[:, None] * (bb - aa))
    pts = transform_points(np.asarray(scan.laser_offset, np.float64), np.concatenate(out))
    if spacing > 0 and pts.shape[0]:
        cell = np.floor(pts / spacing).astype(np.int64)
        _, first = np.unique(cell, axis=0, return_index=True)
        pts = pts[np.sort(first)]
    return pts


def _info(sxy: float, sth: float) -> Array:
    return np.diag([1.0 / sxy**2, 1.0 / sxy**2, 1.0 / sth**2])


class _Graph:
    """Keyframe graph under construction."""

    def __init__(self) -> None:
        self.edges: list[tuple[int, int]] = []
        self.z: list[Array] = []
        self.info: list[Array] = []
        self.is_loop: list[bool] = []

    def add(self, i: int, j: int, z: Array, info: Array, loop: bool) -> None:
        self.edges.append((i, j))
        self.z.append(np.asarray(z, np.float64))
        self.info.append(info)
        self.is_loop.append(loop)

    def pose_graph(self, poses: Array) -> PoseGraph:
        n = poses.shape[0]
        E = len(self.edges)
        return PoseGraph(
            pose_ids=np.arange(n, dtype=np.int64),
            poses=poses.copy(),
            edges=np.asarray(self.edges, np.int64).reshape(E, 2),
            measurements=np.asarray(self.z).reshape(E, 3),
            information=np.asarray(self.info).reshape(E, 3, 3),
        )


def _optimize(
    g: _Graph, poses: Array, p: RefineParams, trusted: list[bool], scale: float | None = None
) -> tuple[Array, Array, float]:
    pg = g.pose_graph(poses)
    robust = None if p.robust == "none" else p.robust
    mask = np.asarray(g.is_loop, bool).copy()
    mask[mask] = ~np.asarray(trusted, bool)
    res = optimize(
        pg,
        method="gn",
        robust=robust,
        robust_scale=p.robust_scale if scale is None else scale,
        robust_edges=mask,
        max_iterations=p.iterations,
        tol=1e-6,
        fixed="first",
    )
    return res.poses, res.weights, res.chi2


def _final_optimize(
    g: _Graph, poses: Array, p: RefineParams, trusted: list[bool]
) -> tuple[Array, Array, float]:
    """The last optimization: with ``gnc_steps`` the robust kernel is first widened to ``robust_scale *
    10**gnc_steps`` and narrowed a decade at a time, each solve starting from the one before."""
    est = poses
    for k in range(p.gnc_steps, 0, -1):
        est, _, _ = _optimize(g, est, p, trusted, p.robust_scale * 10.0**k)
    return _optimize(g, est, p, trusted)


def _trust_group(
    loops: list[tuple[int, int]], g: _Graph, trusted: list[bool], est: Array, j: int, p: RefineParams
) -> list[int]:
    """Mark the loop edges ending in the last ``group_window`` keyframes as trusted when at least
    ``group_size`` of them call for the same correction as the newest one (``RefineParams``); returns
    the loop numbers newly marked.

    The correction an edge ``(i, k)`` calls for is the rigid motion ``T`` with ``T (+) est[k] = est[i]
    (+) z``, ``T = (est[i] (+) z) (+) est[k]^-1``; over one stretch of a loop the estimate carries one
    error relative to the old part of the map, so the edges of that stretch agree on ``T``."""
    loop_idx = [q for q, is_loop in enumerate(g.is_loop) if is_loop]
    recent = [n for n in range(len(loops)) if loops[n][1] > j - p.group_window]
    if len(recent) < p.group_size:
        return []
    corr = np.array(
        [compose(compose(est[loops[n][0]], g.z[loop_idx[n]]), inverse(est[loops[n][1]])) for n in recent]
    )
    d = corr - corr[-1]
    d[:, 2] = wrap_angle(d[:, 2])
    agree = (np.hypot(d[:, 0], d[:, 1]) <= p.group_xy) & (np.abs(d[:, 2]) <= p.group_theta)
    if int(agree.sum()) < p.group_size:
        return []
    # and they reach two parts of the old map (a corridor that aliases along itself gives a run of
    # matches into one place that agree with each other just as well)
    olds = np.array([loops[n][0] for n, ok in zip(recent, agree, strict=True) if ok])
    if olds.max() - olds.min() <= p.loop_min_separation:
        return []
    new = [n for n, ok in zip(recent, agree, strict=True) if ok and not trusted[n]]
    for n in new:
        trusted[n] = True
    return new


def _optimize_with_group(
    g: _Graph, poses: Array, p: RefineParams, trusted: list[bool], group: list[int]
) -> tuple[Array, Array, float]:
    """:func:`_optimize`, and if loop edges were newly trusted (``group``), also without them: the
    group is kept only if it leaves at least as many of the other loop edges inliers (robust weight
    above 0.5) -- a group of look-alike matches that agree with each other but not with the loops
    already closed is taken back (``trusted`` is reset for it)."""
    if not group:
        return _optimize(g, poses, p, trusted)
    with_g = _optimize(g, poses, p, trusted)
    without = list(trusted)
    for n in group:
        without[n] = False
    without_g = _optimize(g, poses, p, without)
    others = np.ones(len(trusted), bool)
    others[group] = False
    loop_rows = np.flatnonzero(np.asarray(g.is_loop, bool))[others]
    if int(np.sum(with_g[1][loop_rows] > 0.5)) >= int(np.sum(without_g[1][loop_rows] > 0.5)):
        return with_g
    for n in group:
        trusted[n] = False
    return without_g


def _submap_points(pts: list[Array], poses: Array, idx: range) -> Array:
    return np.concatenate([transform_points(poses[k], pts[k]) for k in idx if pts[k].shape[0]], axis=0)


def _match(
    pts: list[Array],
    poses: Array,
    ref: range,
    query: Array,
    guess: Array,
    wxy: float,
    wth: float,
    p: RefineParams,
    reach: float,
    unique: tuple[float, float] | None = None,
):
    ref_pts = _submap_points(pts, poses, ref)
    bounds = np.array([guess[0] - reach, guess[1] - reach, guess[0] + reach, guess[1] + reach])
    keep = np.all((ref_pts >= bounds[:2]) & (ref_pts <= bounds[2:]), axis=1)
    ref_pts = ref_pts[keep]
    if ref_pts.shape[0] < p.min_points:
        return None
    table = build_lookup_table(
        ref_pts,
        resolution=p.resolution,
        sigma=p.sigma,
        step=p.coarse_step,
        margin=p.coarse_step * p.resolution,
    )
    return correlative_match(
        table,
        query,
        guess,
        window_xy=wxy,
        window_theta=wth,
        unique_distance=p.unique_distance if unique is None else unique[0],
        unique_angle=p.unique_angle if unique is None else unique[1],
        second_floor=p.max_ambiguity,
    )


# ----------------------------------------------------------------------------------------------
# the refiner


def refine_trajectory(
    scans: Sequence[LaserScan],
    poses: ArrayLike,
    *,
    params: RefineParams | None = None,
    callback: Callable[[int, int, int], None] | None = None,
) -> tuple[Array, RefineInfo]:
    """Close loops in a trajectory by laser scan matching and pose-graph optimization.

    Parameters
    ----------
    scans : sequence of LaserScan, length K
        The scans of the log, in time order.
    poses : array_like, shape (K, 3)
        Initial robot pose at every scan (odometry, or a SLAM filter's trajectory).
    params : RefineParams, optional
    callback : callable, optional
        Called as ``callback(j, n_keyframes, n_loops)`` before keyframe ``j`` is added (progress).

    Returns
    -------
    refined : ndarray, shape (K, 3)
        Refined robot pose at every scan.
    info : RefineInfo

    Raises
    ------
    ValueError
        If ``poses`` is not ``(len(scans), 3)`` or not finite.
    """
    p = RefineParams() if params is None else params
    P0 = np.asarray(poses, dtype=np.float64)
    K = len(scans)
    if P0.shape != (K, 3):
        raise ValueError(f"poses: expected shape ({K}, 3) (one per scan), got {P0.shape}")
    if not np.all(np.isfinite(P0)):
        raise ValueError("poses: must be finite")
    t0, c0 = time.perf_counter(), time.thread_time()
    kf = keyframe_indices(P0, p.keyframe_distance, p.keyframe_angle)
    N = kf.shape[0]
    init = P0[kf]
    odo = np.array([scans[k].odom_pose for k in kf], dtype=np.float64).reshape(N, 3)
    pts = [scan_points(scans[k], max_range=p.match_range, spacing=p.point_spacing) for k in kf]
    refs = [
        reference_points(scans[k], max_range=p.match_range, max_gap=p.ref_max_gap, spacing=p.resolution)
        for k in kf
    ]
    step = np.linalg.norm(np.diff(init[:, :2], axis=0), axis=1)
    path = np.concatenate([[0.0], np.cumsum(step)])
    est = np.zeros((N, 3))
    est[0] = init[0]
    g = _Graph()
    loops: list[tuple[int, int]] = []
    scores: list[tuple[float, float]] = []
    trusted: list[bool] = []  # per loop edge: exempt from the robust kernel (a consistent group)
    n_cand = n_rej = n_odo = n_opt = 0
    match_reach = p.match_range + p.loop_max_radius
    for j in range(1, N):
        if callback is not None:
            callback(j, N, len(loops))
        # odometry edge j-1 -> j: matched from the initial trajectory's increment and, where the raw
        # odometry's increment lies outside that window, from the odometry's too (the better match wins)
        z0 = between(init[j - 1], init[j])
        z, info = z0, None
        ref = range(max(0, j - p.odom_submap), j)
        if pts[j].shape[0] >= p.min_points:
            guesses = [z0]
            if p.odometry_guess:
                zo = between(odo[j - 1], odo[j])
                dz = between(z0, zo)
                if math.hypot(dz[0], dz[1]) > p.odom_window_xy or abs(dz[2]) > p.odom_window_theta:
                    guesses.append(zo)
            best = None
            for zg in guesses:
                m = _match(
                    refs,
                    est,
                    ref,
                    pts[j],
                    compose(est[j - 1], zg),
                    p.odom_window_xy,
                    p.odom_window_theta,
                    p,
                    match_reach,
                    (p.odom_unique_distance, p.odom_unique_angle),
                )
                ok = m is not None and m.score >= p.odom_min_score and m.second <= p.max_ambiguity * m.score
                if ok and (best is None or m.score > best.score):
                    best = m
            if best is not None:
                z = between(est[j - 1], best.pose)
                info = _info(p.match_sigma_xy, p.match_sigma_theta)
                n_odo += 1
        if info is None:
            d = float(np.hypot(z0[0], z0[1]))
            sxy = p.odom_sigma_floor + p.odom_sigma_xy * d
            sth = p.odom_sigma_floor + p.odom_sigma_theta * d + p.odom_sigma_rot * abs(float(z0[2]))
            info = _info(sxy, sth)
        g.add(j - 1, j, z, info, False)
        est[j] = compose(est[j - 1], z)
        # loop closures ending at j
        if j % p.loop_every or j < p.loop_min_separation or pts[j].shape[0] < p.min_points:
            continue
        hi = j - p.loop_min_separation
        s = path[j] - path[: hi + 1]
        radius = np.minimum(p.loop_radius + p.loop_radius_growth * s, p.loop_max_radius)
        dist = np.hypot(est[: hi + 1, 0] - est[j, 0], est[: hi + 1, 1] - est[j, 1])
        cand = np.flatnonzero(dist <= radius)
        if cand.size == 0:
            continue
        cand = cand[np.argsort(dist[cand])]
        chosen: list[int] = []
        for i in cand:  # nearest first, candidates at least a submap apart
            if all(abs(int(i) - c) > p.loop_submap for c in chosen):
                chosen.append(int(i))
            if len(chosen) >= p.loop_candidates:
                break
        reopt = False
        group: list[int] = []
        for i in chosen:
            n_cand += 1
            wxy = float(radius[i])
            wth = min(p.loop_window_theta + p.loop_window_theta_growth * float(s[i]), p.loop_max_window_theta)
            ref = range(max(0, i - p.loop_submap), min(hi + 1, i + p.loop_submap + 1))
            m = _match(refs, est, ref, pts[j], est[j], wxy, wth, p, match_reach)
            if m is None or m.score < p.min_score or m.second > p.max_ambiguity * m.score:
                n_rej += 1
                continue
            rev = _reverse_score(
                refs, est, range(max(0, j - p.loop_submap), j + 1), j, m.pose, pts[i], est[i], p
            )
            if rev < p.min_reverse_score:
                n_rej += 1
                continue
            zl = between(est[i], m.pose)
            g.add(i, j, zl, _info(p.match_sigma_xy, p.match_sigma_theta), True)
            loops.append((i, j))
            scores.append((m.score, m.second, rev))
            trusted.append(False)
            dz = between(m.pose, est[j])
            if math.hypot(dz[0], dz[1]) > p.reoptimize_xy or abs(dz[2]) > p.reoptimize_theta:
                reopt = True
                if p.group_size > 0:
                    group += _trust_group(loops, g, trusted, est, j, p)
        if reopt:
            est[: j + 1], _, _ = _optimize_with_group(g, est[: j + 1], p, trusted, group)
            n_opt += 1
    weights = np.zeros(0)
    chi2 = 0.0
    if N > 1:
        est, w_all, chi2 = _final_optimize(g, est, p, trusted)
        n_opt += 1
        weights = w_all[np.asarray(g.is_loop, bool)]
    refined = _interpolate(P0, kf, init, est)
    info_out = RefineInfo(
        keyframes=kf,
        keyframe_poses=est.copy(),
        loops=np.asarray(loops, np.int64).reshape(-1, 2),
        loop_scores=np.asarray(scores, np.float64).reshape(-1, 3),
        loop_weights=weights,
        loop_trusted=np.asarray(trusted, bool),
        candidates=n_cand,
        rejected=n_rej,
        odometry_matched=n_odo,
        graph=g.pose_graph(est),
        chi2=float(chi2),
        optimizations=n_opt,
        seconds=time.perf_counter() - t0,
        cpu_seconds=time.thread_time() - c0,
        params=asdict(p),
    )
    return refined, info_out


def _interpolate(P0: Array, kf: NDArray[np.int64], init: Array, est: Array) -> Array:
    """Every scan's pose: the keyframe corrections ``est ⊕ init⁻¹`` of the keyframes before and after
    it, each applied to the initial trajectory, blended by path fraction."""
    K = P0.shape[0]
    out = np.empty((K, 3))
    out[kf] = est
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(P0[:, :2], axis=0), axis=1)])
    cum = np.cumsum(step)
    for n in range(kf.shape[0]):
        a = kf[n]
        b = kf[n + 1] if n + 1 < kf.shape[0] else K
        if b - a <= 1:
            continue
        ks = np.arange(a + 1, b)
        from_a = compose(est[n], between(init[n], P0[ks]))
        if n + 1 < kf.shape[0]:
            from_b = compose(est[n + 1], between(init[n + 1], P0[ks]))
            span = cum[b] - cum[a]
            f = (cum[ks] - cum[a]) / span if span > 1e-9 else (ks - a) / (b - a)
            f = f[:, None]
            d = between(from_a, from_b)  # blend in the frame of from_a
            out[ks] = compose(from_a, d * f)
        else:
            out[ks] = from_a
    return out


def _reverse_score(
    refs: list[Array],
    poses: Array,
    ref: range,
    j: int,
    pose_j: Array,
    pts_i: Array,
    pose_i: Array,
    p: RefineParams,
) -> float:
    """Score of keyframe ``i``'s scan (at ``pose_i``) in the table of the submap of keyframes ``ref``
    (those up to ``j``), moved rigidly so that keyframe ``j`` sits at its matched pose ``pose_j``: the
    other direction of a loop match."""
    corr = compose(pose_j, inverse(poses[j]))
    sub = _submap_points(refs, poses, ref)
    if sub.shape[0] == 0 or pts_i.shape[0] == 0:
        return 0.0
    table = build_lookup_table(transform_points(corr, sub), resolution=p.resolution, sigma=p.sigma, step=1)
    q = transform_points(pose_i, pts_i)
    ix = np.floor((q[:, 0] - table.origin[0]) / p.resolution).astype(np.int64)
    iy = np.floor((q[:, 1] - table.origin[1]) / p.resolution).astype(np.int64)
    H, W = table.fine.shape
    ok = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
    return float(table.fine[iy[ok], ix[ok]].astype(np.float64).sum() / q.shape[0])
