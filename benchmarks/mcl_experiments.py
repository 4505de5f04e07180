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
  Targets: >= 97 % converged, median <= 15 updates.
* ``kidnap`` -- ``--starts`` seeded kidnappings: track from a random keyframe for ``--warmup``
  updates, then continue the log from a keyframe >= 10 m away (odometry rebased so that it shows no
  jump, as when a robot is carried).  Recovered when the convergence criterion holds within 30
  updates.  Target: >= 90 %.

Run ``python benchmarks/mcl_experiments.py --site intel --experiment tracking --out DIR``; results
go to ``DIR/<site>-<experiment>.json``.  ``--site all`` runs the six sites one after the other.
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
from pfslam.maps import OccupancyGrid
from pfslam.models.likelihood_field import LikelihoodFieldModel
from pfslam.models.motion import OdometryMotionModel
from pfslam.types import LaserScan

SITES = ["intel", "aces", "fr079", "fr101", "fr-campus", "inf-corridor"]

#: Filter settings used for every site (one setting, not tuned per site).
TRACKING = dict(
    n_particles=2000,
    max_beams=90,
    update_min_d=0.0,
    update_min_a=0.0,
    extra_noise=[(0.5, 0.05, 0.03), (0.1, 0.3, 0.1)],
    alpha_slow=0.001,
    alpha_fast=0.2,
    inject_threshold=0.5,
    min_ess=0.1,
)
ALPHA = (0.05, 0.005, 0.02, 0.005)
SIGMA_HIT = 0.05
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


def make_filter(grid: OccupancyGrid, max_range: float, *, preset: str = "pfslam", **overrides) -> MCL:
    view = MapView.from_grid(grid, occupied_thresh=OCC_THRESH, free_thresh=FREE_THRESH)
    if preset == "textbook":
        kw = dict(TEXTBOOK)
        kw.update(overrides)
        sensor = LikelihoodFieldModel(sigma_hit=TEXTBOOK_SIGMA, z_hit=0.95, z_rand=0.05, max_range=max_range)
        return MCL(view, OdometryMotionModel(TEXTBOOK_ALPHA), sensor, laser_offset=(0.0, 0.0, 0.0), **kw)
    kw = dict(TRACKING)
    kw.update(overrides)
    sensor = LikelihoodFieldModel(sigma_hit=SIGMA_HIT, z_hit=0.95, z_rand=0.05, max_range=max_range)
    coarse = LikelihoodFieldModel(sigma_hit=SIGMA_COARSE, z_hit=0.95, z_rand=0.05, max_range=max_range)
    return MCL(
        view,
        OdometryMotionModel(ALPHA),
        sensor,
        coarse_sensor_model=coarse,
        laser_offset=(0.0, 0.0, 0.0),
        **kw,
    )


def errors(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and absolute heading [rad] errors ``(K,)`` of estimates against the reference."""
    d = between(ref, est)
    return np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])


def rebased(scans: list[LaserScan], start: int, stop: int, anchor_odom: np.ndarray) -> list[np.ndarray]:
    """Odometry of keyframes ``start .. stop-1``, re-expressed so that keyframe ``start`` reads
    ``anchor_odom``."""
    o0 = scans[start].laser_pose
    return [compose(anchor_odom, between(o0, scans[k].laser_pose)) for k in range(start, stop)]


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


def run_tracking(site: str, scans, ref, grid, seed: int, quiet: bool, preset: str = "pfslam") -> dict:
    mcl = make_filter(grid, scans[0].max_range, preset=preset)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    res = mcl.run(scans, rng, initial_pose=ref[0], initial_cov=(0.01, 0.01, 0.003), odom="laser")
    wall = time.perf_counter() - t0
    pe, he = errors(res.poses, ref)
    odd = np.arange(1, len(ref), 2)
    e, h = pe[odd], np.degrees(he[odd])
    # where the estimate is off by more than 10 cm: does the reference pose explain the scan worse?
    big = odd[e > 0.10]
    ref_worse = [int(k) for k in big if mcl.fit(ref[k], scans[k]) < mcl.fit(res.poses[k], scans[k])]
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
        "over_10cm": int(len(big)),
        "over_10cm_reference_fits_worse": len(ref_worse),
        "lost_reference_fits_worse": int(sum(1 for k in odd[e > 0.5] if k in set(ref_worse))),
        "injected": int(res.state.n_injected),
        "mean_particles": float(res.n_particles.mean()),
        "wall_s": wall,
        "ms_per_update": 1000.0 * res.timings["total"] / max(1, res.timings["updates"]),
        "ms_per_update_median": 1000.0 * float(np.median(res.step_s[res.updated])),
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
    site: str, scans, ref, grid, seed: int, starts: int, hold: int, max_updates: int, n_max: int, quiet: bool
) -> dict:
    kld = KLDConfig(n_min=500, n_max=n_max, err=KLD_ERR, z=2.326)
    mcl = make_filter(grid, scans[0].max_range, kld=kld)
    rng0 = np.random.default_rng(seed)
    K = len(scans)
    starts_k = rng0.integers(0, K - max_updates, size=starts)
    results = []
    t0 = time.perf_counter()
    for i, s in enumerate(starts_k):
        rng = np.random.default_rng([seed, i])
        st = mcl.init_global(rng)
        poses = []
        for k in range(s, s + max_updates):
            st, est = mcl.step(st, scans[k], scans[k].laser_pose, rng)
            poses.append(est.pose)
        pe, he = errors(np.array(poses), ref[s : s + max_updates])
        scored = (np.arange(s, s + max_updates) % 2) == 1
        u = converged_at(pe, he, scored, hold=hold)
        results.append({"start": int(s), "converged_update": u + 1 if u >= 0 else None})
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
        "starts": starts,
        "hold": hold,
        "max_updates": max_updates,
        "n_max": n_max,
        "converged_fraction": len(conv) / starts,
        "median_updates": float(np.median(conv)) if conv else None,
        "p90_updates": float(np.percentile(conv, 90)) if conv else None,
        "wall_s": wall,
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
) -> dict:
    kld = KLDConfig(n_min=500, n_max=n_max, err=KLD_ERR, z=2.326)
    mcl = make_filter(grid, scans[0].max_range, kld=kld)
    rng0 = np.random.default_rng(seed)
    K = len(scans)
    need = window + hold
    results = []
    t0 = time.perf_counter()
    for i in range(starts):
        rng = np.random.default_rng([seed, i])
        s = int(rng0.integers(0, K - warmup))
        kid = s + warmup
        far = np.flatnonzero(
            (np.hypot(*(ref[:, :2] - ref[kid - 1, :2]).T) >= 10.0) & (np.arange(K) <= K - need)
        )
        if far.size == 0:
            continue
        j = int(far[rng0.integers(0, far.size)])
        st = mcl.init_pose(ref[s], (0.01, 0.01, 0.003), rng)
        for k in range(s, kid):
            st, est = mcl.step(st, scans[k], scans[k].laser_pose, rng)
        odo = rebased(scans, j, j + need, scans[kid - 1].laser_pose)
        poses = []
        inj = st.n_injected
        for m, k in enumerate(range(j, j + need)):
            st, est = mcl.step(st, scans[k], odo[m], rng)
            poses.append(est.pose)
        pe, he = errors(np.array(poses), ref[j : j + need])
        scored = (np.arange(j, j + need) % 2) == 1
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
        "hold": hold,
        "window": window,
        "recovered_fraction": len(ok) / max(1, len(results)),
        "median_updates": float(np.median(rec_u)) if rec_u else None,
        "wall_s": wall,
        "runs": results,
    }
    out["targets"] = {"recovered>=90%": out["recovered_fraction"] >= 0.90}
    return out


def main(argv=None) -> int:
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
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument(
        "--preset",
        choices=["pfslam", "textbook"],
        default="pfslam",
        help="tracking: this library's settings, or textbook MCL with ROS AMCL's defaults",
    )
    args = ap.parse_args(argv)
    sites = SITES if args.site == "all" else [args.site]
    args.out.mkdir(parents=True, exist_ok=True)
    for site in sites:
        t0 = time.perf_counter()
        scans, _, ref = load_site(site, args.data)
        grid = build_map(scans, ref, resolution=args.resolution)
        t_map = time.perf_counter() - t0
        if args.experiment == "tracking":
            out = run_tracking(site, scans, ref, grid, args.seed, args.quiet, args.preset)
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
            )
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
            )
        out["map"] = {"resolution": grid.resolution, "shape": list(grid.shape), "build_s": t_map}
        tag = "" if args.preset == "pfslam" else f"-{args.preset}"
        path = args.out / f"{site}-{args.experiment}{tag}.json"
        path.write_text(json.dumps(out, indent=2) + "\n")
        brief = {k: v for k, v in out.items() if k not in ("runs", "params", "timings_s")}
        print(json.dumps(brief))
    return 0


if __name__ == "__main__":
    sys.exit(main())
