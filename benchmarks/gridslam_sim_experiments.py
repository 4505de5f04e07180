"""Grid SLAM on seeded simulated office worlds: the simulation figure of issue #5 (ATE <= 0.05 m, 10 seeds).

Protocol (the one ``pfslam demo`` runs, on more seeds):

* world ``pfslam.sim.make_office(seed)``: 40 m x 30 m, rooms round a ring corridor split by a cross
  corridor, so three corridor loops (the ring and its two halves); doors, boxes and pillars;
* run ``pfslam.sim.simulate(seed, n_loops=3, people=2)``: one lap round each of the three loops with
  detours into half the rooms, two people walking about (seen by the lidar, not in the map), 5 Hz scans
  of 360 beams over 360 degrees (30 m range), 20 Hz odometry with the simulator's default noise;
* the log is written as CARMEN and read back through the reader real logs use;
* :class:`pfslam.slam.gridslam.GridSLAM`, 30 particles, improved proposal, default parameters,
  ``rng = numpy.random.default_rng(seed)``;
* ATE (Sturm et al., IROS 2012, sec. VI-B) of the reported trajectory (a pose for every scan) against
  the ground truth after SE(2) alignment, and the odometry's ATE for scale.

Checks of the world, per seed (in the JSON under ``world``): its bounds; its corridor loops; how many
times the true path winds round the centre of each of the two inner blocks (the ring lap goes round both,
each half-ring lap round one, so 2 and 2 when the route really goes round all three loops); and the
people: how many scans have at least one beam ending on a person (the end point within 0.35 m of a
person and more than 0.15 m from any wall).

Timing: wall and thread CPU time (``time.thread_time``; the kernels run in the calling thread) of the
SLAM run alone, after :func:`pfslam.slam.gridslam.warmup` has compiled or loaded the kernels.

Usage::

    python benchmarks/gridslam_sim_experiments.py [--seeds 0 1 ... 9] [--particles 30] \\
        [--out benchmarks/results/gridslam_sim.json]
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent


def winding_number(path_xy: np.ndarray, point: np.ndarray) -> float:
    """Signed number of turns of the polyline ``path_xy (K, 2)`` round ``point (2,)`` (not rounded)."""
    d = path_xy - point
    a = np.arctan2(d[:, 1], d[:, 0])
    step = np.diff(a)
    step = (step + math.pi) % (2 * math.pi) - math.pi
    return float(step.sum() / (2 * math.pi))


def world_checks(sim) -> dict[str, Any]:
    """Size, loops, laps of the true path round the inner blocks, and people seen by the lidar."""
    from pfslam.geometry import compose

    w = sim.world
    x0, y0, x1, y1 = (float(v) for v in np.asarray(w.bounds).ravel()[:4])
    ring, left, right = w.loops
    turns = {
        name: round(winding_number(sim.true_poses[:, :2], lp.mean(axis=0)), 3)
        for name, lp in (("left_block", left), ("right_block", right))
    }
    # people seen: beam end points (true laser pose) near a person and away from the walls
    scans_with_person = 0
    beams_on_person = 0
    if sim.people.shape[1]:
        for k, s in enumerate(sim.scans):
            ok = s.ranges < s.max_range
            lp = compose(sim.true_poses[k], s.laser_offset)
            r, a = s.ranges[ok], s.angles[ok] + lp[2]
            pts = np.stack([lp[0] + r * np.cos(a), lp[1] + r * np.sin(a)], axis=1)
            d_p = np.min(np.hypot(*(pts[:, None, :] - sim.people[k][None, :, :]).transpose(2, 0, 1)), axis=1)
            cand = pts[d_p < 0.35]
            if cand.shape[0]:
                n = int(np.count_nonzero(w.distance_to_walls(cand) > 0.15))
                beams_on_person += n
                scans_with_person += n > 0
    return {
        "bounds": [x0, y0, x1, y1],
        "size_m": [x1 - x0, y1 - y0],
        "corridor_loops": len(w.loops),
        "loop_lengths_m": [
            round(float(np.sum(np.hypot(*(np.roll(lp, -1, 0) - lp).T))), 2) for lp in (ring, left, right)
        ],
        "laps_round_inner_blocks": turns,
        "laps": int(sim.params["laps"]),
        "path_length_m": round(float(np.sum(np.hypot(*np.diff(sim.true_poses[:, :2], axis=0).T))), 1),
        "people": int(sim.people.shape[1]),
        "scans_with_a_person": int(scans_with_person),
        "beams_on_people": int(beams_on_person),
    }


def run_seed(seed: int, particles: int) -> dict[str, Any]:
    """Simulate world/run ``seed``, run grid SLAM with ``rng = default_rng(seed)``, score it."""
    from pfslam.datasets.carmen import iter_carmen
    from pfslam.eval import ate
    from pfslam.sim import make_office, simulate, write_log
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams
    from pfslam.types import LaserScan

    t0 = time.perf_counter()
    world = make_office(seed)
    sim = simulate(seed, world=world, n_loops=3, people=2)
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_log(sim, tmp, picture=False)
        scans = [r for r in iter_carmen(paths["log"]) if isinstance(r, LaserScan)]
    sim_s = time.perf_counter() - t0
    checks = world_checks(sim)
    slam = GridSLAM(GridSLAMParams(particles=particles))
    rng = np.random.default_rng(seed)
    w0, c0 = time.perf_counter(), time.thread_time()
    res = slam.run(scans, rng)
    wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
    e = ate(res.timestamps, res.poses, sim.timestamps, sim.true_poses).summary()
    o = ate(sim.timestamps, sim.odom_poses, sim.timestamps, sim.true_poses).summary()
    return {
        "seed": seed,
        "world": checks,
        "scans": res.n_scans,
        "updates": res.n_updates,
        "resamplings": res.n_resamplings,
        "failed_matches": res.failed_matches,
        "ate": e,
        "ate_odometry": o,
        "simulate_s": sim_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "particle_updates_per_s_cpu": res.n_updates * particles / max(cpu, 1e-9),
        "timings": res.timings,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--particles", type=int, default=30)
    ap.add_argument("--bound", type=float, default=0.05, help="ATE target, m (default 0.05)")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "gridslam_sim.json")
    a = ap.parse_args(argv)
    from pfslam.slam.gridslam import GridSLAMParams, warmup

    jit_s = warmup(GridSLAMParams(particles=a.particles))
    runs = []
    print(
        f"{'seed':>4} {'ATE rmse':>9} {'ATE max':>8} {'odom ATE':>9} {'scans':>6} {'upd':>5} "
        f"{'wall s':>7} {'CPU s':>6} {'pu/s':>6}  world check",
        file=sys.stderr,
        flush=True,
    )
    for seed in a.seeds:
        r = run_seed(seed, a.particles)
        runs.append(r)
        w = r["world"]
        print(
            f"{seed:4d} {r['ate']['ate_rmse']:9.4f} {r['ate']['ate_max']:8.4f} "
            f"{r['ate_odometry']['ate_rmse']:9.3f} {r['scans']:6d} {r['updates']:5d} {r['wall_s']:7.1f} "
            f"{r['cpu_s']:6.1f} {r['particle_updates_per_s_cpu']:6.0f}  "
            f"{w['size_m'][0]:g}x{w['size_m'][1]:g} m, {w['corridor_loops']} loops, laps round blocks "
            f"{w['laps_round_inner_blocks']['left_block']:+.2f}/{w['laps_round_inner_blocks']['right_block']:+.2f}"
            f", people {w['people']} seen in {w['scans_with_a_person']} scans",
            file=sys.stderr,
            flush=True,
        )
    rmse = np.array([r["ate"]["ate_rmse"] for r in runs])
    summary = {
        "protocol": "make_office(seed) 40x30 m, simulate(seed, n_loops=3, people=2), CARMEN round trip, "
        f"GridSLAM({a.particles} particles, improved proposal, defaults), rng default_rng(seed)",
        "particles": a.particles,
        "seeds": a.seeds,
        "bound_m": a.bound,
        "jit_s": jit_s,
        "ate_rmse_per_seed": rmse.tolist(),
        "ate_rmse_mean": float(rmse.mean()),
        "ate_rmse_max": float(rmse.max()),
        "ate_max_over_seeds": float(max(r["ate"]["ate_max"] for r in runs)),
        "odometry_ate_rmse_mean": float(np.mean([r["ate_odometry"]["ate_rmse"] for r in runs])),
        "all_below_bound": bool(np.all(rmse <= a.bound)),
        "wall_s_total": float(sum(r["wall_s"] for r in runs)),
        "cpu_s_total": float(sum(r["cpu_s"] for r in runs)),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "runs": runs,
    }
    print(
        f"ATE rmse over {len(runs)} seeds: mean {rmse.mean():.4f} m, max {rmse.max():.4f} m "
        f"(bound {a.bound} m: {'met' if summary['all_below_bound'] else 'NOT met'}); odometry mean "
        f"{summary['odometry_ate_rmse_mean']:.3f} m",
        file=sys.stderr,
    )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
