"""``pfslam simulate``: a seeded simulated world and robot run, written as a CARMEN log."""

from __future__ import annotations

import time

from .common import add_common, prepare_out, write_summary
from .main import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "simulate", help="simulate a seeded indoor world and write a CARMEN log + ground truth"
    )
    add_common(p, seed=True)
    p.add_argument(
        "--loops", type=int, default=3, help="times the route goes round the corridor loop (default 3)"
    )
    p.add_argument("--people", type=int, default=0, help="people walking through the world (not in the map)")
    p.add_argument("--width", type=float, default=40.0, help="world width in metres (default 40)")
    p.add_argument("--height", type=float, default=30.0, help="world height in metres (default 30)")
    p.add_argument(
        "--landmarks", action="store_true", help="also simulate point landmarks and a range-bearing sensor"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from pfslam.sim import make_office, simulate, write_log

    out = prepare_out(args.out)
    t0 = time.perf_counter()
    try:
        world = make_office(args.seed, width=args.width, height=args.height)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    result = simulate(
        args.seed, world=world, n_loops=args.loops, people=args.people, landmarks=args.landmarks
    )
    t_sim = time.perf_counter() - t0
    paths = write_log(result, out)
    write_summary(
        out,
        {
            "seed": args.seed,
            "parameters": {
                "loops": args.loops,
                "people": args.people,
                "width": args.width,
                "height": args.height,
            },
            "scans": len(result.scans),
            "timings": {"simulate_s": t_sim, "total_s": time.perf_counter() - t0},
            "outputs": {k: str(v) for k, v in (paths.items() if isinstance(paths, dict) else [])},
        },
    )
    if not args.quiet:
        print(f"simulated {len(result.scans)} scans -> {out}")
    return 0
