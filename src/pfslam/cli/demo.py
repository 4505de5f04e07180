"""``pfslam demo``: grid SLAM on a simulated office world, scored against its ground truth; no download.

Steps (each shows its progress; ``--quiet`` silences them):

1. simulate a seeded office world (:func:`pfslam.sim.make_office`: rooms round a ring corridor and a
   cross corridor, so three corridor loops; doors, clutter) with people walking about, and drive the
   robot ``--loops`` laps round its loops (:func:`pfslam.sim.simulate`); write the CARMEN log and the
   TUM ground truth;
2. run grid SLAM (:class:`pfslam.slam.gridslam.GridSLAM`: Rao-Blackwellized particle filter with the
   improved proposal, Grisetti et al., IEEE T-RO 2007; ``--particles`` particles, default parameters)
   on the log read back through the same reader real logs use, and score its trajectory against the
   ground truth: ATE after SE(2) alignment (Sturm et al. 2012), and the odometry's ATE for scale;
3. map the same log with the known (ground-truth) poses, the best map the scans allow, as reference;
4. score both maps against the world (:func:`pfslam.eval.map_quality.map_agreement`) and draw the
   picture (``demo.png``: world and scans, SLAM map with its trajectory against the ground truth,
   position error over time, map from known poses).

Outputs in ``--out``: ``log.clf``, ``groundtruth.tum`` (and the simulator's own picture),
``slam_trajectory.tum``, ``slam_map.pgm/.yaml/.png``, ``map.pgm/.yaml/.png`` (known poses), ``demo.png``
and ``summary.json``.  Ctrl-C writes what was done so far (``"interrupted"`` in the summary, exit 130).
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

from .common import add_common, prepare_out, progress, write_summary
from .main import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="simulate an office world, run grid SLAM on it, score it against ground truth, draw it"
    )
    add_common(p, seed=True)
    p.set_defaults(out=Path("out/demo"))
    for a in p._actions:
        if a.dest == "out":
            a.required = False
            a.help = "output folder (default out/demo)"
    p.add_argument("--loops", type=int, default=3, help="laps round the corridor loops (default 3)")
    p.add_argument("--people", type=int, default=2, help="people walking through the world (default 2)")
    p.add_argument("--particles", type=int, default=30, help="grid SLAM particles (default 30)")
    p.add_argument(
        "--proposal", choices=["improved", "odometry"], default="improved", help="proposal (default improved)"
    )
    p.add_argument("--width", type=float, default=40.0, help="office width, m (default 40, at least 24)")
    p.add_argument("--height", type=float, default=30.0, help="office height, m (default 30, at least 18)")
    p.set_defaults(func=run)


def crop_to_bounds(grid, bounds, margin: float = 1.0):
    """The part of ``grid`` inside ``bounds = (x_min, y_min, x_max, y_max)`` grown by ``margin`` metres."""
    import numpy as np

    from pfslam.maps import OccupancyGrid

    x0, y0, x1, y1 = (float(v) for v in np.asarray(bounds, dtype=float).ravel()[:4])
    lo = grid.world_to_cell(np.array([x0 - margin, y0 - margin]))
    hi = grid.world_to_cell(np.array([x1 + margin, y1 + margin])) + 1
    H, W = grid.shape
    ix0, iy0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
    ix1, iy1 = min(int(hi[0]), W), min(int(hi[1]), H)
    origin = grid.origin + grid.resolution * np.array([ix0, iy0])
    return OccupancyGrid(grid.log_odds[iy0:iy1, ix0:ix1].copy(), grid.resolution, origin)


def run(args) -> int:
    import numpy as np

    from pfslam.datasets.carmen import iter_carmen
    from pfslam.datasets.tum import read_tum, write_tum
    from pfslam.eval import ate
    from pfslam.eval.map_quality import map_agreement
    from pfslam.maps import save_map, save_png
    from pfslam.sim import make_office, simulate, write_log
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams, warmup
    from pfslam.slam.known_poses import KnownPoseMapper
    from pfslam.types import LaserScan
    from pfslam.viz.demo import plot_demo

    from .slam_grid import map_grid

    if args.loops < 1:
        raise InputError(f"--loops: expected a number >= 1, found {args.loops}")
    if args.people < 0:
        raise InputError(f"--people: expected a number >= 0, found {args.people}")
    if args.particles < 1:
        raise InputError(f"--particles: expected a number >= 1, found {args.particles}")
    try:
        world = make_office(args.seed, args.width, args.height)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    out = prepare_out(args.out)
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    t0, c0 = time.perf_counter(), time.process_time()
    say = (lambda *a: None) if args.quiet else print
    interrupted = False
    summary: dict = {
        "seed": args.seed,
        "parameters": {
            "width": args.width,
            "height": args.height,
            "loops": args.loops,
            "people": args.people,
            "particles": args.particles,
            "proposal": args.proposal,
            "resolution": 0.05,
            "max_insert_range": 5.0,
        },
    }

    say(
        f"[1/4] simulating a {args.width:g} x {args.height:g} m office world (seed {args.seed}, "
        f"{len(world.loops)} corridor loops, {args.loops} lap{'s' * (args.loops != 1)}, {args.people} people)"
    )
    result = simulate(args.seed, world=world, n_loops=args.loops, people=args.people)
    paths = write_log(result, out)
    timings["simulate_s"] = time.perf_counter() - t0
    summary["scans"] = len(result.scans)
    summary["data_duration_s"] = float(result.timestamps[-1] - result.timestamps[0])
    summary["outputs"] = {k: Path(v).name for k, v in paths.items()}
    t_true, p_true = read_tum(paths["groundtruth"])

    # ---- grid SLAM
    say(f"[2/4] grid SLAM, {args.particles} particles, {args.proposal} proposal, on {paths['log'].name}")
    t1, c1 = time.perf_counter(), time.process_time()
    params = GridSLAMParams(particles=args.particles, proposal=args.proposal)
    warmup(params)  # compile (first run) or load the kernels, outside the timed run
    slam = GridSLAM(params)
    bar = progress(total=len(result.scans), desc="grid slam", quiet=args.quiet, unit="scan")

    def callback(s, updated: bool) -> None:
        bar.update(1)
        if updated and s.n_updates % 25 == 0:
            bar.set_postfix(updates=s.n_updates, refresh=False)

    t2, c2 = time.perf_counter(), time.process_time()
    try:
        scans = (r for r in iter_carmen(paths["log"]) if isinstance(r, LaserScan))
        res = slam.run(scans, np.random.default_rng(args.seed), callback=callback)
    finally:
        bar.close()
    timings["slam_s"] = time.perf_counter() - t2
    cpu["slam_s"] = time.process_time() - c2
    timings["slam_jit_s"] = t2 - t1
    cpu["slam_jit_s"] = c2 - c1
    interrupted = res.interrupted
    slam_grid = None
    if res.n_scans:
        write_tum(out / "slam_trajectory.tum", res.timestamps, res.poses)
        prob, origin, resolution = slam.map_probability(res.best)
        slam_grid = crop_to_bounds(map_grid(prob, origin, resolution, params.occ_thresh), world.bounds)
        save_map(slam_grid, out / "slam_map")
        save_png(slam_grid, out / "slam_map.png", trajectory=res.poses)
        e_slam = ate(res.timestamps, res.poses, t_true, p_true).summary()
        odom = np.array([s.odom_pose for s in result.scans[: res.n_scans]])
        e_odom = ate(result.timestamps[: res.n_scans], odom, t_true, p_true).summary()
        summary["slam"] = {
            "algorithm": "grid SLAM (Rao-Blackwellized PF, improved proposal)"
            if args.proposal == "improved"
            else "grid SLAM (Rao-Blackwellized PF, odometry proposal)",
            "particles": args.particles,
            "scans": res.n_scans,
            "updates": res.n_updates,
            "resamplings": res.n_resamplings,
            "failed_matches": res.failed_matches,
            "best_particle": res.best,
            "ate": e_slam,
            "ate_odometry": e_odom,
            "wall_s": timings["slam_s"],
            "cpu_s": cpu["slam_s"],
            "particle_updates_per_s_cpu": res.n_updates * args.particles / max(cpu["slam_s"], 1e-9),
            "timings_s": res.timings,
            "interrupted": bool(res.interrupted),
        }
        summary["outputs"] |= {
            "slam_trajectory": "slam_trajectory.tum",
            "slam_map": "slam_map.yaml",
            "slam_map_png": "slam_map.png",
        }
        say(
            f"grid SLAM: {res.n_scans} scans, {res.n_updates} updates in {timings['slam_s']:.1f} s "
            f"(CPU {cpu['slam_s']:.1f} s); ATE {100 * e_slam['ate_rmse']:.1f} cm RMSE "
            f"(max {100 * e_slam['ate_max']:.1f} cm); odometry's ATE {e_odom['ate_rmse']:.2f} m RMSE"
        )

    # ---- known poses
    grid = None
    if not interrupted:
        say("[3/4] mapping the log with the known (ground-truth) poses, for reference")
        t3 = time.perf_counter()
        mapper = KnownPoseMapper(resolution=0.05, poses=(t_true, p_true), max_insert_range=5.0)
        bar = progress(total=len(result.scans), desc="known-pose map", quiet=args.quiet, unit="scan")
        try:
            mapper.run(iter_carmen(paths["log"]), progress=bar)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            bar.close()
        timings["known_pose_mapping_s"] = time.perf_counter() - t3
        if mapper.grid is not None:
            grid = crop_to_bounds(mapper.grid, world.bounds, margin=1.0)
            save_map(grid, out / "map")
            save_png(grid, out / "map.png", trajectory=result.true_poses)
            summary["inserted"] = mapper.stats.inserted
            summary["outputs"] |= {"map": "map.yaml", "map_png": "map.png"}

    # ---- scores and picture
    say("[4/4] scoring the maps against the world and drawing the picture")
    t4 = time.perf_counter()
    try:
        truth = world.to_grid(0.05)
        if grid is not None:
            agree = map_agreement(grid, truth, tol=0.1)
            summary["map_agreement"] = agree.summary()  # the map from known poses
        if slam_grid is not None:
            summary["slam"]["map_agreement"] = map_agreement(slam_grid, truth, tol=0.1).summary()
        if slam_grid is not None or grid is not None:
            plot_demo(
                result,
                out / "demo.png",
                slam_grid=slam_grid,
                slam_t=res.timestamps if slam_grid is not None else None,
                slam_poses=res.poses if slam_grid is not None else None,
                known_grid=grid,
                particles=args.particles,
                title=f"pfslam demo: {args.width:g} x {args.height:g} m office world, seed {args.seed}",
            )
            summary["outputs"]["picture"] = "demo.png"
    except KeyboardInterrupt:
        interrupted = True
    timings["score_and_pictures_s"] = time.perf_counter() - t4
    timings["total_s"] = time.perf_counter() - t0
    cpu["total_s"] = time.process_time() - c0
    summary["timings"] = timings
    summary["cpu_timings"] = cpu
    summary["interrupted"] = interrupted
    summary["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
    write_summary(out, summary)
    if grid is not None and "map_agreement" in summary:
        a = summary["map_agreement"]
        say(
            f"map from known poses: {grid.shape[1]}x{grid.shape[0]} cells; walls found {a['recall']:.1%}, "
            f"occupied cells on a true wall {a['precision']:.1%} (within 0.1 m)"
        )
    if "slam" in summary and "map_agreement" in summary["slam"]:
        a = summary["slam"]["map_agreement"]
        say(
            f"grid SLAM map: walls found {a['recall']:.1%}, occupied cells on a true wall "
            f"{a['precision']:.1%} (within 0.1 m, no alignment)"
        )
    say(f"{timings['total_s']:.1f} s (CPU {cpu['total_s']:.1f} s) -> {out}")
    if interrupted:
        print("pfslam: interrupted; wrote what was done")
        return 130
    return 0
