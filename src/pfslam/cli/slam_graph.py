"""``pfslam slam graph-opt GRAPH`` and ``pfslam slam graph-refine LOG``: the graph back end.

``graph-opt`` optimizes a 2-D pose(-landmark) graph file (g2o, TORO / ``.graph``, iSAM text; a path or
a dataset name such as ``graph/m3500``) by sparse Gauss-Newton or Levenberg-Marquardt
(:func:`pfslam.slam.graph.optimize`).  Writes to ``--out``:

* ``optimized.g2o`` -- the graph with the optimized vertex values;
* ``graph.png`` -- the initial and optimized poses (and landmarks);
* ``summary.json`` -- inputs, parameters, initial and final ``χ²``, iterations, the cost after each
  step, wall and CPU seconds, how many loop edges the robust kernel discounted.

``graph-refine`` closes loops in a trajectory of a laser log by scan matching and pose-graph
optimization (:func:`pfslam.slam.graph.refine_trajectory`), from the raw odometry or from a TUM
trajectory (``--init``, e.g. the ``trajectory.tum`` of ``pfslam slam grid``).  Writes
``trajectory.tum`` (a pose for every scan), ``keyframes.g2o``, ``trajectory.png`` and
``summary.json`` (with the relation error before and after when the dataset has relations).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from .common import add_common, input_error, open_log, parse_assignments, prepare_out, write_summary
from .main import InputError


def register(algos) -> None:
    """Add ``graph-opt`` and ``graph-refine`` to the ``pfslam slam`` sub-commands."""
    p = algos.add_parser("graph-opt", help="optimize a 2-D pose graph (g2o / TORO / iSAM file)")
    p.add_argument("graph", help="pose-graph file or dataset name (graph/m3500, graph/intel, ...)")
    add_common(p, seed=False)
    p.add_argument("--method", choices=["gn", "lm"], default="gn", help="Gauss-Newton or Levenberg-Marquardt")
    p.add_argument(
        "--robust", choices=["none", "huber", "cauchy", "dcs"], default="none", help="robust kernel"
    )
    p.add_argument("--robust-scale", type=float, default=None, help="kernel width (DCS Φ, Huber/Cauchy δ)")
    p.add_argument(
        "--robust-edges", choices=["loops", "all"], default="loops", help="edges the kernel acts on"
    )
    p.add_argument("--max-iterations", type=int, default=100)
    p.add_argument("--tol", type=float, default=1e-9, help="relative cost decrease to stop at")
    p.add_argument(
        "--init",
        choices=["file", "odometry", "lago"],
        default="file",
        help="start from the file's vertex values (missing ones: odometry), the odometry chain, or LAGO's "
        "linear estimate (orientations, then positions)",
    )
    p.add_argument("--format", default="auto", help="file format (auto, g2o, toro, isam, covariance)")
    p.set_defaults(func=run_opt)

    r = algos.add_parser(
        "graph-refine", help="close loops in a laser trajectory (scan matching + pose graph)"
    )
    r.add_argument("log", help="laser log path or dataset name (killian, semi/intel, ...)")
    add_common(r, seed=False)
    r.add_argument("--init", type=Path, default=None, help="TUM trajectory to refine (default: raw odometry)")
    r.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="RefineParams fields")
    r.add_argument(
        "--skip-bad-lines", action="store_true", help="read on past malformed lines, counting them"
    )
    r.set_defaults(func=run_refine)


def _plot(path: Path, before, after, landmarks=None, loops=None, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6), dpi=90)
    ax.plot(before[:, 0], before[:, 1], lw=0.5, color="0.65", label="initial")
    ax.plot(after[:, 0], after[:, 1], lw=0.7, color="C0", label="optimized")
    if landmarks is not None and len(landmarks):
        ax.plot(landmarks[:, 0], landmarks[:, 1], "+", ms=3, color="C2", label="landmarks")
    if loops is not None:
        for i, j in loops:
            ax.plot(after[[i, j], 0], after[[i, j], 1], lw=0.3, color="C3", alpha=0.5)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_opt(args) -> int:
    import numpy as np

    from pfslam.datasets import registry
    from pfslam.datasets.errors import DataFormatError, DatasetNotFound
    from pfslam.datasets.g2o import read_g2o, write_g2o
    from pfslam.slam.graph import optimize

    try:
        path = registry.resolve(args.graph, args.data)
    except (DatasetNotFound, KeyError) as exc:
        raise InputError(str(exc)) from exc
    try:
        g = read_g2o(path, format=args.format)
    except DataFormatError as exc:
        raise InputError(str(exc)) from exc
    except (ValueError, OSError) as exc:
        raise input_error(args.graph, exc) from exc
    if g.n_poses == 0:
        raise InputError(f"{path}: no pose vertices or edges found")
    if args.max_iterations < 0:
        raise InputError(f"--max-iterations: expected a number >= 0, found {args.max_iterations}")
    out = prepare_out(args.out)
    start = g.odometry_initial_guess() if args.init == "odometry" else g
    if args.init == "lago":
        from dataclasses import replace

        from pfslam.slam.graph import lago_initial_guess

        start = replace(g, poses=lago_initial_guess(g))
    robust = None if args.robust == "none" else args.robust
    try:
        res = optimize(
            start,
            method=args.method,
            robust=robust,
            robust_scale=args.robust_scale,
            robust_edges=args.robust_edges,
            max_iterations=args.max_iterations,
            tol=args.tol,
        )
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from exc
    except KeyboardInterrupt:
        print("pfslam: interrupted before the first step finished; nothing written", file=sys.stderr)
        return 130
    opt = res.graph(start)
    write_g2o(out / "optimized.g2o", opt)
    P0 = start.poses if np.all(np.isfinite(start.poses)) else start.odometry_initial_guess().poses
    _plot(
        out / "graph.png",
        P0,
        res.poses,
        res.landmarks,
        title=f"{Path(str(path)).name}: χ² {res.initial_chi2:.4g} → {res.chi2:.6g} ({res.iterations} it.)",
    )
    summary = {
        "inputs": {"graph": str(args.graph), "path": str(path), "format": g.format},
        "algorithm": "graph-opt",
        "parameters": {
            "method": args.method,
            "robust": robust,
            "robust_scale": args.robust_scale,
            "robust_edges": args.robust_edges,
            "max_iterations": args.max_iterations,
            "tol": args.tol,
            "init": args.init,
        },
        "poses": g.n_poses,
        "landmarks": g.n_landmarks,
        "edges": g.n_edges,
        "landmark_edges": g.n_landmark_edges,
        "fixed": res.fixed,
        "initial_chi2": res.initial_chi2,
        "chi2": res.chi2,
        "initial_cost": res.initial_cost,
        "cost": res.cost,
        "iterations": res.iterations,
        "converged": res.converged,
        "message": res.message,
        "history": res.history,
        "discounted_edges": int(np.sum(res.weights < 0.1)),
        "wall_s": res.seconds,
        "cpu_s": res.cpu_seconds,
        "outputs": ["optimized.g2o", "graph.png", "summary.json"],
    }
    write_summary(out, summary)
    if not args.quiet:
        print(
            f"graph-opt: {g.n_poses} poses, {g.n_edges + g.n_landmark_edges} edges: "
            f"χ² {res.initial_chi2:.6g} -> "
            f"{res.chi2:.6g} in {res.iterations} iterations, {res.seconds:.2f} s ({res.message}) -> {out}",
            file=sys.stderr,
        )
    return 0


def run_refine(args) -> int:
    from dataclasses import replace

    import numpy as np

    from pfslam.datasets import read_relations, registry
    from pfslam.datasets.carmen import ReadStats
    from pfslam.datasets.errors import DataFormatError, DatasetNotFound
    from pfslam.datasets.g2o import write_g2o
    from pfslam.datasets.tum import read_tum, write_tum
    from pfslam.eval import relation_error
    from pfslam.eval.trajectory import nearest_indices
    from pfslam.slam.graph import RefineParams, refine_trajectory
    from pfslam.types import LaserScan

    try:
        params = replace(RefineParams(), **parse_assignments(args.set, error=InputError))
    except (ValueError, TypeError) as exc:
        raise InputError(str(exc)) from exc
    stats = ReadStats()
    records = open_log(args.log, data=args.data, skip_bad_lines=args.skip_bad_lines, stats=stats)
    try:
        scans = [r for r in records if isinstance(r, LaserScan)]
    except (DataFormatError, ValueError, OSError) as exc:
        raise input_error(args.log, exc) from exc
    if not scans:
        raise InputError(stats.no_scans_message(args.log))
    ts = np.array([s.timestamp for s in scans])
    if args.init is None:
        P0 = np.stack([s.odom_pose for s in scans])
    else:
        try:
            t_in, p_in = read_tum(args.init)
        except (ValueError, OSError) as exc:
            raise input_error(args.init, exc) from exc
        idx = nearest_indices(t_in, ts, 1e-3)
        if np.any(idx < 0):
            raise InputError(
                f"{args.init}: {int(np.sum(idx < 0))} of {len(ts)} scans have no pose within 1 ms"
            )
        P0 = p_in[idx]
    out = prepare_out(args.out)
    t0 = time.perf_counter()
    refined, info = refine_trajectory(scans, P0, params=params)
    wall = time.perf_counter() - t0
    write_tum(out / "trajectory.tum", ts, refined)
    write_g2o(out / "keyframes.g2o", info.graph)
    rel_summary: dict[str, Any] = {}
    rel = None
    try:
        entry = registry.get(str(args.log))
        if "relations" in entry.files:
            rel = read_relations(registry.dataset_paths(entry.name, args.data)["relations"])
    except (KeyError, DatasetNotFound):
        rel = None
    if rel is not None:
        for name, traj in (("before", P0), ("after", refined)):
            e = relation_error(ts, traj, rel)
            t = np.hypot(e.error[:, 0], e.error[:, 1])
            rel_summary[name] = {
                "n": int(t.shape[0]),
                "trans_mean": float(t.mean()),
                "trans_std": float(t.std()),
                "trans_max": float(t.max()),
                "rot_mean_deg": float(np.degrees(np.abs(e.error[:, 2])).mean()),
            }
    _plot(
        out / "trajectory.png",
        P0,
        refined,
        title=f"{args.log}: {info.loops.shape[0]} loops, {info.keyframes.shape[0]} keyframes",
    )
    summary = {
        "inputs": {"log": str(args.log), "init": str(args.init) if args.init else "odometry"},
        "algorithm": "graph-refine",
        "parameters": info.params,
        "scans": len(scans),
        **info.summary(),
        "wall_s": wall,
        "relation_error": rel_summary,
        "outputs": ["trajectory.tum", "keyframes.g2o", "trajectory.png", "summary.json"],
    }
    write_summary(out, summary)
    if not args.quiet:
        print(
            f"graph-refine: {len(scans)} scans, {info.keyframes.shape[0]} keyframes, "
            f"{info.loops.shape[0]} loops "
            f"in {wall:.1f} s -> {out}",
            file=sys.stderr,
        )
    return 0
