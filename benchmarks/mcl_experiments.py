"""Semi-real Monte Carlo localization experiments: tracking, global localization, kidnapped robot.

Protocol (one site at a time, ``laser/semi-real/<site>.clf.gz`` of the data root):

* The keyframes (scans) of the log are numbered from 0.
* The map is built from the reference poses (``<site>.reference.tum.gz``) of the **even** keyframes
  only (occupancy-grid mapping with known poses; the FLASER pose is the laser pose).
* The filter runs through the whole log with the raw odometry (the FLASER pose field) and the scans,
  one filter update per keyframe.
* Only the **odd** keyframes are scored against the reference.

Experiments:

* ``tracking`` -- start at the reference pose of keyframe 0 (small covariance) and localize to the
  end.  Targets: median position error <= 3 cm, 95th percentile <= 10 cm, median heading error
  <= 1 deg, never lost (> 0.5 m).
* ``global`` -- ``--starts`` seeded starts at random keyframes with a uniform initial belief over the
  free space, KLD sampling up to 50,000 particles.  A start has converged at the first update from
  which every scored estimate of the next ``--hold`` (10) updates is within 0.3 m and 10 deg.
  Targets: >= 97 % converged, median <= 15 updates.  The filter gets ``fit_ref``, the median
  per-beam fit at the reference poses of the even (map) keyframes (``MCL.reference_fit``): at the
  first converged estimate the long-term fit average is reset to it, so that a belief converged on a
  wrong place that fits worse injects random particles (``--no-fit-ref``: the plain Table 8.3
  average, which starts from the poor fits of the uniform belief and never reacts).
* ``kidnap`` -- ``--starts`` seeded kidnappings: track from a random keyframe for ``--warmup``
  updates, then continue the log from a keyframe >= 10 m away (odometry rebased so that it shows no
  jump, as when a robot is carried).  Recovered when the convergence criterion holds within 30
  updates.  Target: >= 90 %.

Run ``python benchmarks/mcl_experiments.py --site intel --experiment tracking --out DIR``; results
go to ``DIR/<site>-<experiment>.json``.  ``--site all`` runs the six sites one after the other.
Pictures of Intel (the default site) for ``docs/localization/``: the tracking estimate over the map,
the global-localization error over updates (the first 25 of the 100 starts)::

    python benchmarks/mcl_experiments.py --experiment tracking --plot docs/localization
    python benchmarks/mcl_experiments.py --experiment global --subset 0:25 --plot docs/localization

``--preset textbook`` runs the tracking experiment with plain MCL/KLD and ROS AMCL's default
parameters instead (a reference point in the same harness, see :data:`TEXTBOOK`).

One setting serves every site (:data:`TRACKING`); the map resolution is 2.5 cm where the grid stays
under :data:`MAX_CELLS` cells, else 5 cm (campus, corridor).  For every scored keyframe more than
10 cm off, the tracking results also say whether the reference pose explains the scan worse than the
estimate (mean per-beam likelihood): the reference is a GMapping solution whose best particle can
switch, which shows as jumps of the reference that the odometry does not share.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pfslam.datasets.laserlogs import open_laser_log, semi_real
from pfslam.datasets.tum import read_tum
from pfslam.geometry import between, compose
from pfslam.localization import MCL, KLDConfig, MapView
from pfslam.localization.sensors import FieldParams
from pfslam.maps import OccupancyGrid
from pfslam.models.likelihood_field import LikelihoodFieldModel
from pfslam.models.motion import OdometryMotionModel
from pfslam.types import LaserScan

SITES = ["intel", "aces", "fr079", "fr101", "fr-campus", "inf-corridor"]

#: Filter settings used for every site (one setting, not tuned per site).  Augmented MCL reacts to a
#: short-term fit below 0.7 of the long-term one (``inject_threshold=0.3``) with a fast average
#: (``alpha_fast=0.5``): in buildings of repeated corridors (Freiburg 079) a wrong pose after a
#: kidnapping still explains 55-65 % of what the right one does, which the former 0.5 dead band never
#: reacted to (64 % recovered); provisional random particles (``inject_confirm``) keep the false
#: alarms of clutter and passers-by from moving the belief. Since session 10 the reported pose is the
#: converged cluster mean refined on the whole scan (``refine``; ``--no-refine``: the mean itself).
TRACKING = dict(
    n_particles=2000,
    max_beams=90,
    update_min_d=0.0,
    update_min_a=0.0,
    extra_noise=[(0.5, 0.05, 0.03), (0.1, 0.3, 0.1)],
    alpha_slow=0.001,
    alpha_fast=0.5,
    inject_threshold=0.3,
    min_ess=0.1,
    refine=True,
)
ALPHA = (0.05, 0.005, 0.02, 0.005)
SIGMA_HIT = 0.05
#: Beam skipping of the fine likelihood field (``FieldParams.beam_skip``, metres; 0: off; ROS AMCL's
#: ``beam_skip_distance``, with its threshold 0.3 and error threshold 0.9); ``--beam-skip``.
BEAM_SKIP = 0.5
#: Smoothed likelihood field used while the belief is not converged (global localization, recovery).
SIGMA_COARSE = 0.3
#: KLD error bound for the global and kidnap experiments (bins 0.5 m x 10 deg, z = 2.326).
KLD_ERR = 0.01


# ---------------------------------------------------------------------------------------------- data


def load_site(site: str, data=None) -> tuple[list[LaserScan], np.ndarray, np.ndarray]:
    """Scans (keyframes), reference timestamps ``(K,)`` and reference poses ``(K, 3)`` of a site."""
    paths = semi_real(site, data)
    scans = [r for r in open_laser_log(f"semi/{site}", data=data) if isinstance(r, LaserScan)]
    t_ref, ref = read_tum(paths.reference)
    if len(scans) != len(ref):
        raise SystemExit(f"{site}: {len(scans)} scans but {len(ref)} reference poses")
    dt = np.abs(np.array([s.timestamp for s in scans]) - t_ref)
    if dt.max() > 1e-3:
        raise SystemExit(f"{site}: scan and reference timestamps differ by up to {dt.max():.4f} s")
    return scans, t_ref, ref


#: Map resolution: the finer one unless the map would exceed :data:`MAX_CELLS` cells.
RESOLUTIONS = (0.025, 0.05)
MAX_CELLS = 16_000_000


def pick_resolution(ref: np.ndarray, margin: float = 10.0) -> float:
    """The finest of :data:`RESOLUTIONS` whose grid over the trajectory (plus margin) has at most
    :data:`MAX_CELLS` cells (a memory rule, the same for every site)."""
    span = ref[:, :2].max(axis=0) - ref[:, :2].min(axis=0) + 2 * margin
    for r in RESOLUTIONS:
        if span[0] * span[1] / r**2 <= MAX_CELLS:
            return r
    return RESOLUTIONS[-1]


def build_map(
    scans: list[LaserScan],
    ref: np.ndarray,
    *,
    resolution: float | None = None,
    max_insert_range: float = 20.0,
    l_occ: float = 3.0,
    l_free: float = -0.4,
) -> OccupancyGrid:
    """Occupancy grid from the reference poses of the even keyframes (laser pose = FLASER pose).

    Log-odds mapping with known poses (``OccupancyGrid.insert_scan``); ``l_occ = 3`` keeps a wall
    cell seen once occupied after several grazing beams passed through it (the default 0.85 erases
    thin walls, which costs the likelihood field accuracy); max-range readings clear free space up
    to ``max_insert_range``.
    """
    if resolution is None:
        resolution = pick_resolution(ref)
    even = np.arange(0, len(scans), 2)
    pts = ref[even, :2]
    lo = pts.min(axis=0) - 10.0
    hi = pts.max(axis=0) + 10.0
    grid = OccupancyGrid.empty(
        hi[0] - lo[0], hi[1] - lo[1], resolution, origin=np.floor(lo / resolution) * resolution
    )
    for k in even:
        s = scans[k]
        grid.insert_scan(
            ref[k],
            s.ranges,
            s.angles,
            s.max_range,
            max_insert_range=max_insert_range,
            grow=True,
            l_occ=l_occ,
            l_free=l_free,
        )
    return grid


#: Occupancy thresholds of the map view: occupied ``p > 0.65`` (one hit outweighs one pass), free
#: ``p < 0.45`` (any free-space evidence; where global localization and augmented MCL draw poses).
OCC_THRESH = 0.65
FREE_THRESH = 0.45


#: ``--preset textbook``: plain MCL / KLD with the default parameters of ROS AMCL (likelihood field
#: sigma 0.2 m, z_hit 0.95, z_rand 0.05, 30 beams, odometry alphas 0.2, KLD 500..5000 with
#: err 0.01 and AMCL's kld_z 0.99, resampling every 2 updates) and none of this library's additions
#: (no extra motion noise, no coarse model, no recovery).  A reference point in the same harness --
#: not ROS AMCL itself (whose beam weighting also differs: a sum of cubed beam probabilities).
TEXTBOOK = dict(
    n_particles=5000,
    kld=KLDConfig(n_min=500, n_max=5000, err=0.01, z=0.99),
    max_beams=30,
    update_min_d=0.0,
    update_min_a=0.0,
    resample_interval=2,
    resample_ess=0.0,
    alpha_fast=0.0,
    min_ess=0.0,
)
TEXTBOOK_ALPHA = (0.2, 0.2, 0.2, 0.2)
TEXTBOOK_SIGMA = 0.2


def make_filter(
    grid: OccupancyGrid,
    max_range: float,
    *,
    preset: str = "pfslam",
    laser_offset=(0.0, 0.0, 0.0),
    injection: str | None = None,
    beam_skip: float | None = None,
    **overrides,
) -> MCL:
    """The filter of every experiment (``laser_offset=None``: each scan's own offset, as in the
    simulated logs; the semi-real logs give laser poses, so there the robot frame is the laser frame;
    ``injection``: augmented MCL's recovery particles, uniform or sensor-based; default sensor-based,
    uniform for the textbook preset; ``beam_skip``: :data:`BEAM_SKIP` by default, none for the textbook
    preset)."""
    if injection is None:
        injection = "uniform" if preset == "textbook" else "sensor"
    view = MapView.from_grid(grid, occupied_thresh=OCC_THRESH, free_thresh=FREE_THRESH)
    if preset == "textbook":
        kw = dict(TEXTBOOK)
        kw.update(overrides)
        sensor = LikelihoodFieldModel(sigma_hit=TEXTBOOK_SIGMA, z_hit=0.95, z_rand=0.05, max_range=max_range)
        motion = OdometryMotionModel(TEXTBOOK_ALPHA)
        return MCL(view, motion, sensor, laser_offset=laser_offset, injection=injection, **kw)
    kw = dict(TRACKING)
    kw.update(overrides)
    sensor = LikelihoodFieldModel(sigma_hit=SIGMA_HIT, z_hit=0.95, z_rand=0.05, max_range=max_range)
    skip = BEAM_SKIP if beam_skip is None else float(beam_skip)
    if skip > 0:
        sensor = FieldParams(
            sigma_hit=SIGMA_HIT, z_hit=0.95, z_rand=0.05, max_range=max_range, beam_skip=skip
        )
    coarse = LikelihoodFieldModel(sigma_hit=SIGMA_COARSE, z_hit=0.95, z_rand=0.05, max_range=max_range)
    return MCL(
        view,
        OdometryMotionModel(ALPHA),
        sensor,
        coarse_sensor_model=coarse,
        laser_offset=laser_offset,
        injection=injection,
        **kw,
    )


def cpu_stats(cpu_s: list[float]) -> dict:
    """Thread CPU time per filter update [ms]: mean and max (``time.thread_time`` around ``step``)."""
    a = 1000.0 * np.asarray(cpu_s, dtype=np.float64)
    if a.size == 0:
        return {"cpu_ms_per_update_mean": None, "cpu_ms_per_update_max": None}
    return {"cpu_ms_per_update_mean": float(a.mean()), "cpu_ms_per_update_max": float(a.max())}


def errors(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and absolute heading [rad] errors ``(K,)`` of estimates against the reference."""
    d = between(ref, est)
    return np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])


def odom_of(scan: LaserScan, odom: str = "laser") -> np.ndarray:
    """The odometry pose of a scan: its recorded laser pose (semi-real logs) or its ``odom_pose``."""
    return scan.laser_pose if odom == "laser" else scan.odom_pose


def rebased(
    scans: list[LaserScan], start: int, stop: int, anchor_odom: np.ndarray, odom: str = "laser"
) -> list[np.ndarray]:
    """Odometry of keyframes ``start .. stop-1``, re-expressed so that keyframe ``start`` reads
    ``anchor_odom``."""
    o0 = odom_of(scans[start], odom)
    return [compose(anchor_odom, between(o0, odom_of(scans[k], odom))) for k in range(start, stop)]


def scored_mask(idx: np.ndarray, score_every: int) -> np.ndarray:
    """Which keyframes ``idx`` are scored: the odd ones (``score_every = 2``) or all (``1``)."""
    return (idx % score_every) == score_every - 1


def kidnap_splices(seed: int, ref: np.ndarray, starts: int, warmup: int, need: int):
    """The seeded kidnappings of the protocol: yields ``(i, s, kid, j)`` for jump ``i``.

    The robot is tracked from keyframe ``s`` up to ``kid - 1`` (``warmup`` updates), then the log
    continues from keyframe ``j``, at least 10 m from ``kid - 1`` with ``need`` keyframes left.
    Jumps without such a keyframe are skipped; the draws are the same whichever jumps a caller uses.
    """
    rng0 = np.random.default_rng(seed)
    K = len(ref)
    for i in range(starts):
        s = int(rng0.integers(0, K - warmup))
        kid = s + warmup
        far = np.flatnonzero(
            (np.hypot(*(ref[:, :2] - ref[kid - 1, :2]).T) >= 10.0) & (np.arange(K) <= K - need)
        )
        if far.size == 0:
            continue
        yield i, s, kid, int(far[rng0.integers(0, far.size)])


def converged_at(
    pos_err: np.ndarray,
    head_err: np.ndarray,
    scored: np.ndarray,
    *,
    hold: int,
    tol_xy: float = 0.3,
    tol_th: float = math.radians(10.0),
) -> int:
    """First update index ``u`` such that every scored update in ``u .. u+hold-1`` is within tolerance.

    ``-1`` if none (the window must fit in the run).
    """
    ok = (pos_err <= tol_xy) & (head_err <= tol_th)
    n = len(ok)
    for u in range(0, n - hold + 1):
        if not scored[u]:
            continue
        win = slice(u, u + hold)
        if np.all(ok[win] | ~scored[win]):
            return u
    return -1


# ---------------------------------------------------------------------------------------- experiments


def run_tracking(
    site: str,
    scans,
    ref,
    grid,
    seed: int,
    quiet: bool,
    preset: str = "pfslam",
    keep: dict | None = None,
    injection: str | None = None,
) -> dict:
    """Tracking from the first reference pose (``keep``, if given, receives the estimated poses)."""
    mcl = make_filter(grid, scans[0].max_range, preset=preset, injection=injection)
    rng = np.random.default_rng(seed)
    cpu: list[float] = []
    last = [time.thread_time()]

    def _tick(i, scan, state, est):
        now = time.thread_time()
        if est.updated:
            cpu.append(now - last[0])
        last[0] = now

    t0 = time.perf_counter()
    res = mcl.run(
        scans, rng, initial_pose=ref[0], initial_cov=(0.01, 0.01, 0.003), odom="laser", callback=_tick
    )
    wall = time.perf_counter() - t0
    if keep is not None:
        keep["poses"] = res.poses
    pe, he = errors(res.poses, ref)
    odd = np.arange(1, len(ref), 2)
    e, h = pe[odd], np.degrees(he[odd])
    # where the estimate is off by more than 10 cm: does the reference pose explain the scan worse?
    big = odd[e > 0.10]
    ref_worse = [int(k) for k in big if mcl.fit(ref[k], scans[k]) < mcl.fit(res.poses[k], scans[k])]
    # lost keyframes in detail: fits of the reference and of the estimate, and how far the reference
    # steps around the frame disagree with the odometry steps (a reference jump the odometry does not
    # share, e.g. while the robot stands still, is a glitch of the reference solution)
    odo = np.array([s.laser_pose for s in scans])
    lost_detail = []
    for k in odd[e > 0.5]:
        lo, hi = max(1, k - 2), min(len(ref) - 1, k + 2)
        steps = np.arange(lo, hi + 1)
        dd = between(between(odo[steps - 1], odo[steps]), between(ref[steps - 1], ref[steps]))
        lost_detail.append(
            {
                "keyframe": int(k),
                "error_m": round(float(pe[k]), 3),
                "fit_reference": round(mcl.fit(ref[k], scans[k]), 3),
                "fit_estimate": round(mcl.fit(res.poses[k], scans[k]), 3),
                "ref_vs_odometry_step_m": round(float(np.hypot(dd[:, 0], dd[:, 1]).max()), 3),
                "ref_vs_odometry_step_deg": round(float(np.degrees(np.abs(dd[:, 2]).max())), 2),
                "odometry_travel_m": round(float(np.hypot(*(odo[hi, :2] - odo[lo - 1, :2]))), 3),
            }
        )
    out = {
        "site": site,
        "experiment": "tracking",
        "seed": seed,
        "keyframes": len(scans),
        "scored": len(odd),
        "pos_median_m": float(np.median(e)),
        "pos_p95_m": float(np.percentile(e, 95)),
        "pos_max_m": float(e.max()),
        "head_median_deg": float(np.median(h)),
        "head_p95_deg": float(np.percentile(h, 95)),
        "lost_count": int((e > 0.5).sum()),
        "lost_keyframes": [int(k) for k in odd[e > 0.5]],
        "lost_detail": lost_detail,
        "over_10cm": int(len(big)),
        "over_10cm_reference_fits_worse": len(ref_worse),
        "lost_reference_fits_worse": int(sum(1 for k in odd[e > 0.5] if k in set(ref_worse))),
        "injected": int(res.state.n_injected),
        "mean_particles": float(res.n_particles.mean()),
        "wall_s": wall,
        "ms_per_update": 1000.0 * res.timings["total"] / max(1, res.timings["updates"]),
        "ms_per_update_median": 1000.0 * float(np.median(res.step_s[res.updated])),
        **cpu_stats(cpu),
        "injection": mcl.injection,
        "timings_s": {k: v for k, v in res.timings.items() if isinstance(v, float)},
        "preset": preset,
        "params": (
            {"alpha": ALPHA, "sigma_hit": SIGMA_HIT, **TRACKING}
            if preset == "pfslam"
            else {
                "alpha": TEXTBOOK_ALPHA,
                "sigma_hit": TEXTBOOK_SIGMA,
                **TEXTBOOK,
                "kld": str(TEXTBOOK["kld"]),
            }
        ),
    }
    out["targets"] = {
        "median<=3cm": out["pos_median_m"] <= 0.03,
        "p95<=10cm": out["pos_p95_m"] <= 0.10,
        "heading_median<=1deg": out["head_median_deg"] <= 1.0,
        "never_lost": out["lost_count"] == 0,
    }
    return out


def run_global(
    site: str,
    scans,
    ref,
    grid,
    seed: int,
    starts: int,
    hold: int,
    max_updates: int,
    n_max: int,
    quiet: bool,
    *,
    odom: str = "laser",
    score_every: int = 2,
    laser_offset=(0.0, 0.0, 0.0),
    subset: tuple[int, int] | None = None,
    use_fit_ref: bool = True,
    injection: str | None = None,
) -> dict:
    """Global localization from ``starts`` seeded starts (``subset = (a, b)``: only starts ``a .. b-1``
    of them, exactly as in the full run, to split a run over processes).  ``use_fit_ref``: reset the
    long-term fit average at the first converged estimate to the median fit at the reference poses of
    the even (map) keyframes (``MCL.fit_ref``); ``False`` gives the plain Table 8.3 average."""
    kld = KLDConfig(n_min=500, n_max=n_max, err=KLD_ERR, z=2.326)
    fit_ref = None
    if use_fit_ref:
        # expected fit at the true pose, from the scans the map was built from (even keyframes)
        even = np.arange(0, len(scans), 2)
        probe = make_filter(grid, scans[0].max_range, kld=kld, laser_offset=laser_offset)
        fit_ref = probe.reference_fit([scans[k] for k in even], ref[even])
    mcl = make_filter(
        grid, scans[0].max_range, kld=kld, laser_offset=laser_offset, fit_ref=fit_ref, injection=injection
    )
    rng0 = np.random.default_rng(seed)
    K = len(scans)
    starts_k = rng0.integers(0, K - max_updates, size=starts)
    a, b = subset if subset is not None else (0, starts)
    results = []
    cpu: list[float] = []
    t0 = time.perf_counter()
    for i, s in enumerate(starts_k):
        if not a <= i < b:
            continue
        rng = np.random.default_rng([seed, i])
        st = mcl.init_global(rng)
        poses = []
        for k in range(s, s + max_updates):
            c0 = time.thread_time()
            st, est = mcl.step(st, scans[k], odom_of(scans[k], odom), rng)
            if est.updated:
                cpu.append(time.thread_time() - c0)
            poses.append(est.pose)
        pe, he = errors(np.array(poses), ref[s : s + max_updates])
        scored = scored_mask(np.arange(s, s + max_updates), score_every)
        u = converged_at(pe, he, scored, hold=hold)
        results.append(
            {
                "start": int(s),
                "converged_update": u + 1 if u >= 0 else None,
                "pos_err_m": [round(float(v), 4) for v in pe],
                "head_err_deg": [round(float(v), 3) for v in np.degrees(he)],
            }
        )
        if not quiet:
            print(
                f"  global {i + 1}/{starts}: start {s}, converged after {u + 1 if u >= 0 else '-'} updates",
                file=sys.stderr,
            )
    wall = time.perf_counter() - t0
    conv = [r["converged_update"] for r in results if r["converged_update"] is not None]
    out = {
        "site": site,
        "experiment": "global",
        "seed": seed,
        "starts": len(results),
        "subset": [a, b],
        "hold": hold,
        "max_updates": max_updates,
        "n_max": n_max,
        "fit_ref": fit_ref,
        "converged_fraction": len(conv) / max(1, len(results)),
        "median_updates": float(np.median(conv)) if conv else None,
        "p90_updates": float(np.percentile(conv, 90)) if conv else None,
        "wall_s": wall,
        **cpu_stats(cpu),
        "injection": mcl.injection,
        "runs": results,
    }
    out["targets"] = {
        "converged>=97%": out["converged_fraction"] >= 0.97,
        "median<=15": out["median_updates"] is not None and out["median_updates"] <= 15,
    }
    return out


def run_kidnap(
    site: str,
    scans,
    ref,
    grid,
    seed: int,
    starts: int,
    hold: int,
    warmup: int,
    window: int,
    n_max: int,
    quiet: bool,
    *,
    odom: str = "laser",
    score_every: int = 2,
    laser_offset=(0.0, 0.0, 0.0),
    subset: tuple[int, int] | None = None,
    injection: str | None = None,
) -> dict:
    """Kidnapped robot, ``starts`` seeded jumps (``subset = (a, b)``: only jumps ``a .. b-1``, the
    seeded draws of the others are still made so that every jump is the one of the full run)."""
    kld = KLDConfig(n_min=500, n_max=n_max, err=KLD_ERR, z=2.326)
    mcl = make_filter(grid, scans[0].max_range, kld=kld, laser_offset=laser_offset, injection=injection)
    need = window + hold
    a, b = subset if subset is not None else (0, starts)
    results = []
    cpu: list[float] = []
    t0 = time.perf_counter()
    for i, s, kid, j in kidnap_splices(seed, ref, starts, warmup, need):
        if not a <= i < b:
            continue
        rng = np.random.default_rng([seed, i])
        st = mcl.init_pose(ref[s], (0.01, 0.01, 0.003), rng)
        for k in range(s, kid):
            st, est = mcl.step(st, scans[k], odom_of(scans[k], odom), rng)
        odo = rebased(scans, j, j + need, odom_of(scans[kid - 1], odom), odom)
        poses = []
        inj = st.n_injected
        for m, k in enumerate(range(j, j + need)):
            c0 = time.thread_time()
            st, est = mcl.step(st, scans[k], odo[m], rng)
            if est.updated:
                cpu.append(time.thread_time() - c0)
            poses.append(est.pose)
        pe, he = errors(np.array(poses), ref[j : j + need])
        scored = scored_mask(np.arange(j, j + need), score_every)
        u = converged_at(pe, he, scored, hold=hold)
        rec = u >= 0 and u < window
        results.append(
            {
                "from": kid - 1,
                "to": j,
                "distance_m": float(np.hypot(*(ref[j, :2] - ref[kid - 1, :2]))),
                "recovered_update": u + 1 if u >= 0 else None,
                "recovered": bool(rec),
                "injected": int(st.n_injected - inj),
            }
        )
        if not quiet:
            print(
                f"  kidnap {i + 1}/{starts}: {kid - 1} -> {j}, recovered after {u + 1 if u >= 0 else '-'}",
                file=sys.stderr,
            )
    wall = time.perf_counter() - t0
    ok = [r for r in results if r["recovered"]]
    rec_u = [r["recovered_update"] for r in ok]
    out = {
        "site": site,
        "experiment": "kidnap",
        "seed": seed,
        "kidnappings": len(results),
        "subset": [a, b],
        "hold": hold,
        "window": window,
        "recovered_fraction": len(ok) / max(1, len(results)),
        "median_updates": float(np.median(rec_u)) if rec_u else None,
        "wall_s": wall,
        **cpu_stats(cpu),
        "injection": mcl.injection,
        "runs": results,
    }
    out["targets"] = {"recovered>=90%": out["recovered_fraction"] >= 0.90}
    return out


# ------------------------------------------------------------------------------------------ pictures


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_tracking(grid: OccupancyGrid, est: np.ndarray, ref: np.ndarray, path: Path, title: str) -> Path:
    """The map with the reference trajectory and the tracking estimate; scored-keyframe errors below."""
    fig = _figure((6.4, 7.6))
    ax, ax2 = fig.subplots(2, 1, height_ratios=(3.2, 1))
    lo = ref[:, :2].min(axis=0) - 2.0
    hi = ref[:, :2].max(axis=0) + 2.0
    x0, y0 = grid.origin
    h, w = grid.shape
    i0 = max(0, int((lo[1] - y0) / grid.resolution))
    i1 = min(h, int((hi[1] - y0) / grid.resolution) + 1)
    j0 = max(0, int((lo[0] - x0) / grid.resolution))
    j1 = min(w, int((hi[0] - x0) / grid.resolution) + 1)
    prob = grid.probability()[i0:i1, j0:j1]
    ext = (
        x0 + j0 * grid.resolution,
        x0 + j1 * grid.resolution,
        y0 + i0 * grid.resolution,
        y0 + i1 * grid.resolution,
    )
    ax.imshow(1.0 - prob, cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1, interpolation="nearest")
    ax.plot(ref[:, 0], ref[:, 1], "-", color="tab:green", lw=1.6, label="reference")
    ax.plot(est[:, 0], est[:, 1], "-", color="tab:red", lw=0.7, label="MCL estimate")
    ax.set_aspect("equal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title, fontsize=10)
    odd = np.arange(1, len(ref), 2)
    e, _ = errors(est[odd], ref[odd])
    ax2.semilogy(odd, np.maximum(100 * e, 1e-2), ".", ms=2, color="tab:red")
    ax2.axhline(3.0, color="k", lw=0.6, ls="--")
    ax2.axhline(10.0, color="k", lw=0.6, ls=":")
    ax2.set_xlabel("keyframe (odd, scored)")
    ax2.set_ylabel("position error [cm]")
    fig.savefig(path, dpi=80)
    return path


def plot_global(out: dict, path: Path, title: str) -> Path:
    """Position error against the number of updates for every global-localization start."""
    errs = np.array([r["pos_err_m"] for r in out["runs"]])
    u = np.arange(1, errs.shape[1] + 1)
    fig = _figure((6.4, 3.6))
    ax = fig.subplots()
    for row in errs:
        ax.semilogy(u, np.maximum(row, 1e-3), "-", color="0.6", lw=0.4, alpha=0.6)
    ax.semilogy(u, np.median(errs, axis=0), "-", color="tab:red", lw=1.8, label="median")
    ax.semilogy(u, np.percentile(errs, 90, axis=0), "--", color="tab:blue", lw=1.2, label="90th percentile")
    ax.axhline(0.3, color="k", lw=0.6, ls=":", label="0.3 m")
    ax.set_xlabel("filter update")
    ax.set_ylabel("position error [m]")
    ax.set_xlim(1, u[-1])
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.savefig(path, dpi=80)
    return path


def kidnap_snapshots(
    scans,
    ref,
    grid,
    seed: int,
    warmup: int,
    n_max: int,
    injection: str,
    *,
    jump: int = 0,
    at: tuple[int, ...] = (1, 2, 4),
    odom: str = "laser",
    window: int = 30,
    hold: int = 10,
) -> dict:
    """Particles of kidnapping number ``jump`` of :func:`run_kidnap` (the same seeded draws) after
    ``at`` updates past the jump, with their position errors."""
    kld = KLDConfig(n_min=500, n_max=n_max, err=KLD_ERR, z=2.326)
    mcl = make_filter(grid, scans[0].max_range, kld=kld, injection=injection)
    need = max(at) + 1
    chosen = [c for c in kidnap_splices(seed, ref, jump + 1, warmup, window + hold) if c[0] == jump]
    if not chosen:
        raise ValueError(f"kidnapping {jump} has no keyframe 10 m away; pick another --subset")
    _, s, kid, j = chosen[0]
    rng = np.random.default_rng([seed, jump])
    st = mcl.init_pose(ref[s], (0.01, 0.01, 0.003), rng)
    for k in range(s, kid):
        st, _ = mcl.step(st, scans[k], odom_of(scans[k], odom), rng)
    odo = rebased(scans, j, j + need, odom_of(scans[kid - 1], odom), odom)
    snaps = []
    for m, k in enumerate(range(j, j + need)):
        st, est = mcl.step(st, scans[k], odo[m], rng)
        if m + 1 in at:
            e = float(np.hypot(*(est.pose[:2] - ref[k, :2])))
            snaps.append({"update": m + 1, "particles": st.particles.copy(), "truth": ref[k], "error": e})
    return {"from": ref[kid - 1], "snaps": snaps, "injection": injection}


def plot_kidnap(grid: OccupancyGrid, runs: list[dict], path: Path, title: str) -> Path:
    """Rows: injection variants; columns: the particle set some updates after a kidnapping."""
    ncol = len(runs[0]["snaps"])
    fig = _figure((2.6 * ncol, 2.5 * len(runs) + 0.4))
    axes = np.atleast_2d(fig.subplots(len(runs), ncol))
    step = max(1, int(round(0.4 / grid.resolution)))
    prob = grid.probability()[::step, ::step]
    x0, y0 = grid.origin
    h, w = grid.shape
    ext = (x0, x0 + w * grid.resolution, y0, y0 + h * grid.resolution)
    for row, run in zip(axes, runs, strict=True):
        for ax, sn in zip(row, run["snaps"], strict=True):
            ax.imshow(1.0 - prob, cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1)
            p = sn["particles"]
            if len(p) > 4000:
                p = p[:: int(math.ceil(len(p) / 4000))]
            ax.plot(p[:, 0], p[:, 1], ".", ms=1.0, color="tab:blue", alpha=0.5)
            ax.plot(*run["from"][:2], "x", color="tab:orange", ms=7, mew=2)
            ax.plot(*sn["truth"][:2], "o", mfc="none", color="tab:red", ms=8, mew=1.5)
            ax.set_title(f"{run['injection']}: update {sn['update']}, error {sn['error']:.2f} m", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=70)
    return path


def main(argv=None) -> int:
    global BEAM_SKIP
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", default="intel", help=f"one of {', '.join(SITES)} or 'all'")
    ap.add_argument("--experiment", default="tracking", choices=["tracking", "global", "kidnap"])
    ap.add_argument(
        "--starts", type=int, default=None, help="global: 100 starts, kidnap: 50 jumps (defaults)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hold", type=int, default=10, help="updates an estimate must stay within tolerance")
    ap.add_argument("--max-updates", type=int, default=60, help="global: updates per start")
    ap.add_argument("--warmup", type=int, default=20, help="kidnap: tracking updates before the jump")
    ap.add_argument("--window", type=int, default=30, help="kidnap: updates allowed for recovery")
    ap.add_argument("--n-max", type=int, default=50000, help="KLD maximum number of particles")
    ap.add_argument("--resolution", type=float, default=None, help="map cell size (default: pick_resolution)")
    ap.add_argument("--data", default=None, help="data root (default: $PFSLAM_DATA or ../shared/datasets)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/mcl"))
    ap.add_argument(
        "--beam-skip", type=float, default=BEAM_SKIP, help=f"beam skipping distance [m] (0: off; {BEAM_SKIP})"
    )
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument(
        "--no-refine",
        action="store_true",
        help="report the converged cluster mean itself, not refined on the whole scan (MCL(refine=False))",
    )
    ap.add_argument(
        "--preset",
        choices=["pfslam", "textbook"],
        default="pfslam",
        help="tracking: this library's settings, or textbook MCL with ROS AMCL's defaults",
    )
    ap.add_argument(
        "--subset",
        default=None,
        help="global/kidnap: run only starts A..B-1 (A:B) of the seeded set, to split a run over processes",
    )
    ap.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="also draw the tracking / global / kidnap (uniform vs sensor injection) picture here",
    )
    ap.add_argument(
        "--no-fit-ref",
        action="store_true",
        help="global: plain Table 8.3 long-term average (no reset to the reference fit; the former rule)",
    )
    ap.add_argument(
        "--injection",
        choices=["uniform", "sensor"],
        default=None,
        help="augmented MCL random particles: from the sensor proposal (default) or uniform (Table 8.3; "
        "the default of --preset textbook)",
    )
    args = ap.parse_args(argv)
    BEAM_SKIP = float(args.beam_skip)
    TRACKING["refine"] = not args.no_refine
    subset = None if args.subset is None else tuple(int(v) for v in args.subset.split(":"))
    sites = SITES if args.site == "all" else [args.site]
    args.out.mkdir(parents=True, exist_ok=True)
    for site in sites:
        t0 = time.perf_counter()
        scans, _, ref = load_site(site, args.data)
        grid = build_map(scans, ref, resolution=args.resolution)
        t_map = time.perf_counter() - t0
        if args.experiment == "tracking":
            keep: dict = {}
            out = run_tracking(
                site, scans, ref, grid, args.seed, args.quiet, args.preset, keep, injection=args.injection
            )
            if args.plot is not None:
                args.plot.mkdir(parents=True, exist_ok=True)
                title = (
                    f"{site}: tracking, median {100 * out['pos_median_m']:.2f} cm, "
                    f"p95 {100 * out['pos_p95_m']:.2f} cm"
                )
                plot_tracking(grid, keep["poses"], ref, args.plot / f"{site}-tracking.png", title)
        elif args.experiment == "global":
            out = run_global(
                site,
                scans,
                ref,
                grid,
                args.seed,
                args.starts or 100,
                args.hold,
                args.max_updates,
                args.n_max,
                args.quiet,
                subset=subset,
                use_fit_ref=not args.no_fit_ref,
                injection=args.injection,
            )
            if args.plot is not None:
                args.plot.mkdir(parents=True, exist_ok=True)
                title = (
                    f"{site}: global localization, {out['starts']} starts, "
                    f"{100 * out['converged_fraction']:.0f}% converged"
                )
                plot_global(out, args.plot / f"{site}-global.png", title)
        else:
            out = run_kidnap(
                site,
                scans,
                ref,
                grid,
                args.seed,
                args.starts or 50,
                args.hold,
                args.warmup,
                args.window,
                args.n_max,
                args.quiet,
                subset=subset,
                injection=args.injection,
            )
            if args.plot is not None:
                args.plot.mkdir(parents=True, exist_ok=True)
                a0 = subset[0] if subset is not None else 0
                runs = [
                    kidnap_snapshots(
                        scans,
                        ref,
                        grid,
                        args.seed,
                        args.warmup,
                        args.n_max,
                        m,
                        jump=a0,
                        window=args.window,
                        hold=args.hold,
                    )
                    for m in ("uniform", "sensor")
                ]
                title = (
                    f"{site}: kidnapping {a0} (x: before the jump, o: true pose); "
                    "particles after 1, 2, 4 updates"
                )
                plot_kidnap(grid, runs, args.plot / f"{site}-kidnap-injection.png", title)
        out["map"] = {"resolution": grid.resolution, "shape": list(grid.shape), "build_s": t_map}
        tag = "" if args.preset == "pfslam" else f"-{args.preset}"
        if args.injection is not None:
            tag += f"-{args.injection}"
        if subset is not None and args.experiment != "tracking":
            tag += f"-{subset[0]}-{subset[1]}"
        path = args.out / f"{site}-{args.experiment}{tag}.json"
        path.write_text(json.dumps(out, indent=2) + "\n")
        brief = {k: v for k, v in out.items() if k not in ("runs", "params", "timings_s")}
        print(json.dumps(brief))
    return 0


if __name__ == "__main__":
    sys.exit(main())
