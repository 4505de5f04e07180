"""``pfslam map``: occupancy-grid mapping with known poses from a laser log."""

from __future__ import annotations

import time
from pathlib import Path

from .common import (
    StopAtBadLine,
    add_common,
    input_error,
    open_log,
    prepare_out,
    progress,
    require_beams,
    write_summary,
)
from .main import InputError


def register(sub) -> None:
    p = sub.add_parser("map", help="occupancy-grid map of a laser log with known poses")
    p.add_argument("log", help="laser log (CARMEN .clf/.log[.gz], DP-SLAM, Mines) or a dataset name")
    add_common(p, seed=False)
    p.add_argument(
        "--poses", default=None, help="TUM trajectory of robot poses matched to scans by timestamp"
    )
    p.add_argument(
        "--tol", type=float, default=1e-3, help="timestamp match tolerance in seconds (default 1 ms)"
    )
    p.add_argument("--resolution", type=float, default=0.05, help="cell size in metres (default 0.05)")
    p.add_argument(
        "--max-insert-range", type=float, default=None, help="cap on ray length folded into the map"
    )
    p.add_argument(
        "--skip-bad-lines", action="store_true", help="read on past malformed lines, counting them"
    )
    p.set_defaults(func=run)


def load_poses(path: str, data=None):
    from pfslam.datasets.errors import DataFormatError
    from pfslam.datasets.tum import read_tum

    try:
        return read_tum(path)
    except FileNotFoundError as exc:
        raise InputError(f"{path}: trajectory file not found") from exc
    except (DataFormatError, ValueError, OSError) as exc:
        raise input_error(path, exc) from exc


def run(args) -> int:
    from pfslam.maps import save_map, save_png
    from pfslam.slam.known_poses import KnownPoseMapper

    out = prepare_out(args.out)
    t0 = time.perf_counter()
    poses = load_poses(args.poses) if args.poses else None
    mapper = KnownPoseMapper(
        resolution=args.resolution, max_insert_range=args.max_insert_range, poses=poses, tol=args.tol
    )
    records = StopAtBadLine(open_log(args.log, data=args.data, skip_bad_lines=args.skip_bad_lines))
    bar = progress(desc="mapping", quiet=args.quiet, unit="scan")
    interrupted = False
    try:
        mapper.run(records, progress=bar)
    except KeyboardInterrupt:
        interrupted = True  # write what we have
    except ValueError as exc:
        records.check(args.log)
        raise input_error(args.log, exc) from exc
    finally:
        bar.close()
    if mapper.grid is None:
        records.check(args.log)
        raise InputError(f"{args.log}: no scan could be inserted")
    if records.beams == 0:
        records.check(args.log)
        require_beams(args.log, mapper.stats.scans, records.beams)
    t_map = time.perf_counter() - t0
    save_map(mapper.grid, out / "map")
    import numpy as np

    traj = np.array(mapper.stats.poses) if mapper.stats.poses else None
    save_png(mapper.grid, out / "map.png", trajectory=traj)
    write_summary(
        out,
        {
            "inputs": {"log": str(args.log), "poses": args.poses},
            "parameters": {
                "resolution": args.resolution,
                "max_insert_range": args.max_insert_range,
                "tol": args.tol,
            },
            "scans": mapper.stats.scans,
            "inserted": mapper.stats.inserted,
            "unmatched": mapper.stats.unmatched,
            "interrupted": interrupted,
            "map_shape": list(mapper.grid.shape),
            "timings": {"mapping_s": t_map, "total_s": time.perf_counter() - t0},
        },
    )
    if not args.quiet:
        print(
            f"map {mapper.grid.shape[1]}x{mapper.grid.shape[0]} cells from {mapper.stats.inserted} scans "
            f"({mapper.stats.unmatched} unmatched) -> {Path(out) / 'map.yaml'}"
        )
    records.check(args.log, f"the {mapper.stats.inserted} scans inserted before it")
    return 130 if interrupted else 0
