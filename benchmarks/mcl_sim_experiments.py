"""Monte Carlo localization in simulated offices with people walking about, scored against ground truth.

The three experiments of :mod:`mcl_experiments` (tracking, global localization, kidnapped robot) on
the seeded office worlds of :mod:`pfslam.sim` (Thrun, Burgard & Fox, *Probabilistic Robotics*,
ch. 8; the people are the unmodelled dynamic obstacles of sec. 6.3 / Fox, Burgard & Thrun 1999):

* ``simulate(seed, people=P)`` drives a robot round ``make_office(seed)`` (one lap, 5 Hz scans of
  360 beams over 360 deg, noisy odometry, ``laser_offset`` 0.15 m) while ``P`` people walk through
  the office; they are seen by the lidar and are **not** in the map.
* The map is the world's own occupancy grid (``World.to_grid``) at the cell size that
  :func:`mcl_experiments.pick_resolution` picks (2.5 cm for these offices): walls and clutter only.
* The filter reads the log's odometry (``odom_pose``) and every scan is one filter update; the
  settings are exactly those of the semi-real experiments (:func:`mcl_experiments.make_filter`, with
  each scan's own laser offset).  **Every** scan is scored against the true pose.

Experiments and criteria (as on the semi-real sites):

* ``tracking`` -- from the true start pose (small covariance) to the end of the lap.  Median /
  p95 / max position error, median heading error, lost (> 0.5 m).
* ``global`` -- ``--starts`` seeded starts per world at random scans, uniform belief over the free
  space, KLD sampling up to 50,000 particles, 60 updates: converged at the first update from which
  every estimate of the next 10 updates is within 0.3 m and 10 deg.
* ``kidnap`` -- ``--starts`` seeded kidnappings per world: track for 20 updates from a random scan,
  then continue from a scan whose true pose is >= 10 m away with the odometry rebased (no jump
  visible); recovered if the convergence criterion holds within 30 updates.

Run ``python benchmarks/mcl_sim_experiments.py --experiment tracking --worlds 0 1 2 3 --out DIR``;
results go to ``DIR/sim-<experiment>.json`` (one entry per world, plus totals).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import mcl_experiments as mx  # noqa: E402
from pfslam.sim import simulate  # noqa: E402

#: People walking through each office (missing from the map).
PEOPLE = 10


def make_world(seed: int, people: int = PEOPLE, duration: float | None = None):
    """Simulated run ``seed`` (one lap, or ``duration`` seconds) and its map: ``(scans, true poses
    (T, 3), grid)``."""
    run = simulate(seed, people=people, n_loops=1, duration=duration)
    res = mx.pick_resolution(run.true_poses, margin=1.0)
    grid = run.world.to_grid(res)
    return run.scans, run.true_poses, grid


def sim_tracking(seed: int, scans, truth, grid, quiet: bool) -> dict:
    """Tracking from the true start pose; every scan scored."""
    mcl = mx.make_filter(grid, scans[0].max_range, laser_offset=None)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    c0 = time.process_time()
    res = mcl.run(scans, rng, initial_pose=truth[0], initial_cov=(0.01, 0.01, 0.003), odom="odom")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pe, he = mx.errors(res.poses, truth)
    h = np.degrees(he)
    return {
        "world": seed,
        "filter_seed": seed,
        "scans": len(scans),
        "pos_median_m": float(np.median(pe)),
        "pos_p95_m": float(np.percentile(pe, 95)),
        "pos_max_m": float(pe.max()),
        "head_median_deg": float(np.median(h)),
        "head_p95_deg": float(np.percentile(h, 95)),
        "lost_count": int((pe > 0.5).sum()),
        "injected": int(res.state.n_injected),
        "wall_s": wall,
        "cpu_s": cpu,
        "ms_per_update_cpu": 1000.0 * cpu / max(1, len(scans)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--experiment", default="tracking", choices=["tracking", "global", "kidnap"])
    ap.add_argument("--worlds", type=int, nargs="+", default=[0, 1, 2, 3], help="office seeds")
    ap.add_argument("--people", type=int, default=PEOPLE)
    ap.add_argument("--starts", type=int, default=None, help="per world (global: 25, kidnap: 13)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the filter and of the starts")
    ap.add_argument("--n-max", type=int, default=50000)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/mcl"))
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument(
        "--beam-skip", type=float, default=mx.BEAM_SKIP, help="beam skipping distance [m] (0: off)"
    )
    ap.add_argument(
        "--no-refine", action="store_true", help="report the cluster mean itself (MCL(refine=False))"
    )
    args = ap.parse_args(argv)
    mx.BEAM_SKIP = float(args.beam_skip)
    mx.TRACKING["refine"] = not args.no_refine
    args.out.mkdir(parents=True, exist_ok=True)
    per_world = []
    for w in args.worlds:
        scans, truth, grid = make_world(w, args.people)
        if args.experiment == "tracking":
            # filter seed: the world's number for --seed 0, as before
            out = sim_tracking(w + 1000 * args.seed, scans, truth, grid, args.quiet)
        elif args.experiment == "global":
            out = mx.run_global(
                f"office-{w}",
                scans,
                truth,
                grid,
                args.seed + 1000 * w,
                args.starts or 25,
                10,
                60,
                args.n_max,
                args.quiet,
                odom="odom",
                score_every=1,
                laser_offset=None,
            )
        else:
            out = mx.run_kidnap(
                f"office-{w}",
                scans,
                truth,
                grid,
                args.seed + 1000 * w,
                args.starts or 13,
                10,
                20,
                30,
                args.n_max,
                args.quiet,
                odom="odom",
                score_every=1,
                laser_offset=None,
            )
        out["world"] = w
        out["people"] = args.people
        out["map"] = {"resolution": grid.resolution, "shape": list(grid.shape)}
        per_world.append(out)
        brief = {k: v for k, v in out.items() if k not in ("runs",)}
        print(json.dumps(brief), flush=True)
    total: dict = {"experiment": args.experiment, "worlds": args.worlds, "people": args.people}
    if args.experiment == "tracking":
        total["lost_count"] = sum(o["lost_count"] for o in per_world)
        total["pos_median_m_worst"] = max(o["pos_median_m"] for o in per_world)
        total["pos_p95_m_worst"] = max(o["pos_p95_m"] for o in per_world)
    elif args.experiment == "global":
        conv = [r["converged_update"] for o in per_world for r in o["runs"]]
        ok = [c for c in conv if c is not None]
        total["starts"] = len(conv)
        total["converged_fraction"] = len(ok) / max(1, len(conv))
        total["median_updates"] = float(np.median(ok)) if ok else None
    else:
        runs = [r for o in per_world for r in o["runs"]]
        ok = [r["recovered_update"] for r in runs if r["recovered"]]
        total["kidnappings"] = len(runs)
        total["recovered_fraction"] = len(ok) / max(1, len(runs))
        total["median_updates"] = float(np.median(ok)) if ok else None
    print(json.dumps(total))
    path = args.out / f"sim-{args.experiment}.json"
    path.write_text(json.dumps({"total": total, "per_world": per_world}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
