"""``pfslam demo``: the main job on the built-in default, no download needed.

Simulates a seeded office world (rooms, corridors, doors, loops, clutter), writes its CARMEN log and
ground truth, reads the log back through the same reader real logs use, maps it with the known
(ground-truth) poses, scores the map against the world, and writes the map, the ground truth and
pictures.
"""

from __future__ import annotations

import time
from pathlib import Path

from .common import add_common, prepare_out, progress, write_summary


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulate an office world, map it, write map, ground truth and pictures")
    add_common(p, seed=True)
    p.set_defaults(out=Path("out/demo"))
    for a in p._actions:
        if a.dest == "out":
            a.required = False
            a.help = "output folder (default out/demo)"
    p.add_argument("--loops", type=int, default=3, help="laps round the corridor loops (default 3)")
    p.add_argument("--people", type=int, default=2, help="people walking through the world (default 2)")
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
    from pfslam.datasets.carmen import iter_carmen
    from pfslam.datasets.tum import read_tum
    from pfslam.eval.map_quality import map_agreement
    from pfslam.maps import save_map, save_png
    from pfslam.sim import make_office, simulate, write_log
    from pfslam.slam.known_poses import KnownPoseMapper
    from pfslam.viz.demo import plot_world_scans_map

    out = prepare_out(args.out)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    say = (lambda *a: None) if args.quiet else print
    say(f"[1/3] simulating office world (seed {args.seed}, {args.loops} loops, {args.people} people)")
    world = make_office(args.seed)
    result = simulate(args.seed, world=world, n_loops=args.loops, people=args.people)
    paths = write_log(result, out)
    timings["simulate_s"] = time.perf_counter() - t0

    say(f"[2/3] mapping {len(result.scans)} scans with known poses from {paths['log']}")
    t1 = time.perf_counter()
    poses = read_tum(paths["groundtruth"])
    mapper = KnownPoseMapper(resolution=0.05, poses=poses, max_insert_range=5.0)
    bar = progress(total=len(result.scans), desc="mapping", quiet=args.quiet, unit="scan")
    try:
        grid = mapper.run(iter_carmen(paths["log"]), progress=bar)
    finally:
        bar.close()
    timings["mapping_s"] = time.perf_counter() - t1

    say("[3/3] scoring the map against the world and writing pictures")
    t2 = time.perf_counter()
    grid = crop_to_bounds(grid, world.bounds, margin=1.0)
    save_map(grid, out / "map")
    save_png(grid, out / "map.png", trajectory=result.true_poses)
    plot_world_scans_map(result, grid, out / "demo.png", title=f"pfslam demo: office world seed {args.seed}")
    agree = map_agreement(grid, world.to_grid(0.05), tol=0.1)
    timings["score_and_pictures_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    summary = {
        "seed": args.seed,
        "parameters": {
            "loops": args.loops,
            "people": args.people,
            "resolution": 0.05,
            "max_insert_range": 5.0,
        },
        "scans": len(result.scans),
        "inserted": mapper.stats.inserted,
        "map_agreement": agree.summary(),
        "timings": timings,
        "outputs": {k: Path(v).name for k, v in paths.items()}
        | {"map": "map.yaml", "map_png": "map.png", "picture": "demo.png"},
    }
    write_summary(out, summary)
    say(
        f"map: {grid.shape[1]}x{grid.shape[0]} cells; walls found {agree.recall:.1%}, "
        f"occupied cells on a true wall {agree.precision:.1%} (within 0.1 m); "
        f"{timings['total_s']:.1f} s -> {out}"
    )
    return 0
