"""``pfslam slam grid LOG``: Rao-Blackwellized particle filter grid SLAM (GMapping class).

``LOG`` is a laser log path (CARMEN, DP-SLAM, Mines) or a dataset name (``semi/intel``, ``killian``,
...).  Writes to ``--out``:

* ``trajectory.tum`` -- the chosen particle's robot pose at **every** scan of the log (corrected at
  the filter updates, matched against its final map in between (``--no-refine-between``: chained by
  odometry from the last corrected pose);
* with ``--backend graph``: ``trajectory_graph.tum``, that trajectory after the laser loop-closure and
  pose-graph back end of :func:`pfslam.slam.graph.refine_trajectory` (an option; the filter's own
  trajectory stays in ``trajectory.tum``);
* ``map.pgm`` / ``map.yaml`` (ROS map_server, trinary) and ``map.png`` -- its map;
* ``summary.json`` -- inputs, parameters, seed, scans, updates, wall seconds, data duration, peak
  memory, ESS after every update, resampling count, the time split (scan matching / map update /
  resampling / other), and the map's tile statistics;
* with ``--animate FILE.gif``: the map growing, with the particles and the path.

Ctrl-C stops the run and writes what it has (``"interrupted": true`` in the summary, exit code 130).

The map's counting model (``hits / visits`` per cell, :mod:`pfslam.slam.gridslam.tiles`) is written
as occupancy probabilities by a monotone map that sends the occupancy threshold ``occ_thresh`` to
0.7 (so the cells the scan matcher takes as occupied are occupied in the PGM), 0 to 0 and 1 to 1;
unvisited cells are unknown.
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .common import (
    StopAtBadLine,
    add_common,
    open_log,
    parse_assignments,
    prepare_out,
    progress,
    require_beams,
    write_summary,
)
from .main import InputError


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    """Numbers and short lists of a back end's info record, for the summary."""
    import numpy as np

    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, bool | int | float | str) or v is None:
            out[k] = v
        elif isinstance(v, np.generic):
            out[k] = v.item()
        elif isinstance(v, np.ndarray) and v.size <= 16:
            out[k] = v.tolist()
    return out


def register(algos) -> None:
    """Add ``grid`` to the ``pfslam slam`` sub-commands."""
    p = algos.add_parser("grid", help="grid SLAM: Rao-Blackwellized particle filter, improved proposal")
    p.add_argument("log", help="laser log path or dataset name (semi/intel, killian, ...)")
    add_common(p)
    p.add_argument("--particles", type=int, default=30, help="number of particles (default 30)")
    p.add_argument(
        "--proposal", choices=["improved", "odometry"], default="improved", help="proposal (default improved)"
    )
    p.add_argument("--animate", type=Path, default=None, metavar="FILE.gif", help="write an animation")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    p.add_argument(
        "--skip-bad-lines", action="store_true", help="read on past malformed lines, counting them"
    )
    p.add_argument(
        "--refine-between",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="match the scans between updates against the final map (default: on; --no-refine-between: "
        "odometry-chained)",
    )
    p.add_argument(
        "--backend",
        choices=["none", "graph"],
        default="none",
        help="optional back end after the filter: 'graph' closes loops on the filter's trajectory by laser "
        "matching and pose-graph optimization (pfslam.slam.graph.refine_trajectory) and writes "
        "trajectory_graph.tum beside the filter's own trajectory.tum (default none)",
    )
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="other GridSLAMParams fields, e.g. --set ogain=3 maxUrange=20",
    )
    p.set_defaults(func=run)


def map_grid(prob, origin, resolution: float, occ_thresh: float):
    """The counting map as a :class:`pfslam.maps.OccupancyGrid` (see the module docstring)."""
    import numpy as np

    from pfslam.maps import OccupancyGrid

    f = np.asarray(prob, dtype=np.float64)
    unknown = np.isnan(f)
    f = np.where(unknown, 0.0, f)
    p = np.where(
        f < occ_thresh, 0.7 * f / occ_thresh, 0.7 + 0.3 * (f - occ_thresh) / max(1.0 - occ_thresh, 1e-9)
    )
    p = np.clip(p, 1e-3, 1 - 1e-3)
    lo = np.log(p / (1.0 - p)).astype(np.float32)
    lo[unknown] = 0.0
    if lo.size == 0:
        lo = np.zeros((1, 1), np.float32)
    return OccupancyGrid(lo, resolution, origin)


def _block_max(prob, step: int):
    """Downsample by ``step`` keeping the largest occupancy of each block (NaN if all unknown), so that
    one-cell walls stay visible."""
    import numpy as np

    if step == 1:
        return prob.copy()
    H, W = prob.shape
    h, w = -(-H // step), -(-W // step)
    pad = np.full((h * step, w * step), np.nan, np.float32)
    pad[:H, :W] = prob
    blocks = pad.reshape(h, step, w, step)
    known = ~np.isnan(blocks)
    out = np.where(known, blocks, -1.0).max(axis=(1, 3))
    out[~known.any(axis=(1, 3))] = np.nan
    return out.astype(np.float32)


class _Animation:
    """Frames of the best particle's map (downsampled), its path and the particles, every few updates."""

    def __init__(self, path: Path, every: int = 10, max_px: int = 480) -> None:
        self.path = path
        self.every = every
        self.max_px = max_px
        self.frames: list[tuple[Any, tuple[float, float], float, Any, Any]] = []

    def __call__(self, slam, updated: bool) -> None:
        if not updated or (slam.n_updates - 1) % self.every != 0:
            return
        import numpy as np

        prob, origin, res = slam.map_probability()
        if prob.size == 0:
            return
        step = max(1, int(math.ceil(max(prob.shape) / self.max_px)))
        small = _block_max(prob, step)
        _, traj = slam.trajectory()
        self.frames.append((small, origin, res * step, traj[:, :2].copy(), np.asarray(slam.poses)[:, :2]))

    def write(self) -> Path | None:
        if not self.frames:
            return None
        import numpy as np
        from PIL import Image, ImageDraw

        # a common canvas: the union of the frames' extents
        x0 = min(f[1][0] for f in self.frames)
        y0 = min(f[1][1] for f in self.frames)
        x1 = max(f[1][0] + f[0].shape[1] * f[2] for f in self.frames)
        y1 = max(f[1][1] + f[0].shape[0] * f[2] for f in self.frames)
        res = max(f[2] for f in self.frames)
        W = max(1, int(math.ceil((x1 - x0) / res)))
        H = max(1, int(math.ceil((y1 - y0) / res)))
        images = []
        for small, origin, r, traj, parts in self.frames:
            canvas = np.full((H, W), 128, np.uint8)
            g = np.where(
                np.isnan(small), 128, np.clip(255 * (1 - np.nan_to_num(small) * 2.5), 0, 255)
            ).astype(np.uint8)
            ox = int((origin[0] - x0) / res)
            oy = int((origin[1] - y0) / res)
            k = max(1, int(round(res / r)))
            g = g[::k, ::k]
            h, w = min(g.shape[0], H - oy), min(g.shape[1], W - ox)
            if h > 0 and w > 0:
                canvas[oy : oy + h, ox : ox + w] = g[:h, :w]
            im = Image.fromarray(np.ascontiguousarray(canvas[::-1]), "L").convert("RGB")
            d = ImageDraw.Draw(im)

            def px(p):
                return ((p[0] - x0) / res, H - 1 - (p[1] - y0) / res)

            if traj.shape[0] > 1:
                d.line([px(p) for p in traj], fill=(220, 30, 30), width=1)
            for q in parts:
                u, v = px(q)
                d.ellipse([u - 1, v - 1, u + 1, v + 1], fill=(30, 60, 230))
            images.append(im)
        images[0].save(self.path, save_all=True, append_images=images[1:], duration=80, loop=0)
        return self.path


def run(args) -> int:
    import numpy as np

    from pfslam.datasets.carmen import ReadStats
    from pfslam.datasets.tum import write_tum
    from pfslam.maps import save_map, save_png
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams, warmup
    from pfslam.types import LaserScan

    if args.particles < 1:
        raise InputError(f"--particles: expected a number >= 1, found {args.particles}")
    if args.max_scans is not None and args.max_scans < 1:
        raise InputError(f"--max-scans: expected a number >= 1, found {args.max_scans}")
    overrides = parse_assignments(args.set, error=InputError)
    overrides.update(particles=args.particles, proposal=args.proposal)
    if args.refine_between is not None:
        overrides["refine_between"] = bool(args.refine_between)
    try:
        params = GridSLAMParams().replace(**overrides)
    except (ValueError, TypeError) as exc:
        raise InputError(str(exc)) from exc
    stats = ReadStats()
    records = StopAtBadLine(
        open_log(args.log, data=args.data, skip_bad_lines=args.skip_bad_lines, stats=stats)
    )
    out = prepare_out(args.out)

    jit_s = warmup(params)  # compile / load the kernels outside the timed run
    slam = GridSLAM(params)
    rng = np.random.default_rng(args.seed)
    bar = progress(desc="grid slam", quiet=args.quiet, unit="scan")
    anim = _Animation(args.animate) if args.animate is not None else None

    def callback(s, updated: bool) -> None:
        bar.update(1)
        if updated and not args.quiet and s.n_updates % 20 == 0:
            bar.set_postfix(updates=s.n_updates, ess=f"{s._ess[-1]:.1f}" if s._ess else "-")
        if anim is not None:
            anim(s, updated)

    kept: list[LaserScan] = []

    def scans_only():
        for r in records:
            if isinstance(r, LaserScan):
                if args.backend == "graph":
                    kept.append(r)
                yield r

    t0 = time.perf_counter()
    try:
        result = slam.run(scans_only(), rng, max_scans=args.max_scans, callback=callback)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    interrupted = result.interrupted
    if result.n_scans == 0:
        records.check(args.log)
        raise InputError(stats.no_scans_message(args.log))
    require_beams(args.log, result.n_scans, records.beams)

    write_tum(out / "trajectory.tum", result.timestamps, result.poses)
    backend: dict[str, Any] | None = None
    if args.backend == "graph" and not interrupted:
        from pfslam.slam.graph import refine_trajectory

        tb = time.perf_counter()
        refined, info = refine_trajectory(kept[: result.n_scans], result.poses)
        write_tum(out / "trajectory_graph.tum", result.timestamps, refined)
        backend = {
            "name": "graph",
            "wall_s": time.perf_counter() - tb,
            "loops": int(len(info.loops)),
            "info": _jsonable(vars(info)),
        }
    prob, origin, res = slam.map_probability(result.best)
    grid = map_grid(prob, origin, res, params.occ_thresh)
    save_map(grid, out / "map")
    save_png(grid, out / "map.png", trajectory=result.poses)
    anim_path = anim.write() if anim is not None else None
    st = slam.maps.stats()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if sys.platform == "darwin":  # pragma: no cover - bytes there
        peak_mb /= 1024.0
    summary = {
        "inputs": {"log": str(args.log), "data": str(args.data) if args.data else None},
        "algorithm": "grid (Rao-Blackwellized PF, improved proposal)"
        if params.proposal == "improved"
        else "grid",
        "seed": args.seed,
        "parameters": asdict(params),
        "interrupted": bool(interrupted),
        "scans": result.n_scans,
        "updates": result.n_updates,
        "particle_updates": result.n_updates * params.particles,
        "wall_s": wall,
        "jit_s": jit_s,
        "particle_updates_per_s": result.n_updates * params.particles / wall if wall > 0 else None,
        "data_duration_s": float(result.timestamps[-1] - result.timestamps[0]),
        "peak_memory_mb": peak_mb,
        "best_particle": result.best,
        "resamplings": result.n_resamplings,
        "failed_matches": result.failed_matches,
        "log_evidence": result.log_evidence if math.isfinite(result.log_evidence) else None,
        "ess": [round(float(e), 3) for e in result.ess],
        "timings_s": result.timings,
        "map": {
            "resolution": res,
            "origin": list(origin),
            "shape": list(prob.shape),
            "live_tiles": st.live_tiles,
            "tile_references": st.table_refs,
            "shared_tiles": st.shared_tiles,
            "tile_bytes": st.tile_bytes,
            "copies": st.copies,
        },
        "outputs": ["trajectory.tum", "map.pgm", "map.yaml", "map.png", "summary.json"]
        + (["trajectory_graph.tum"] if backend else [])
        + ([str(anim_path)] if anim_path else []),
        "backend": backend,
    }
    write_summary(out, summary)
    if not args.quiet:
        print(
            f"grid slam: {result.n_scans} scans, {result.n_updates} updates in {wall:.1f} s "
            f"({summary['particle_updates_per_s'] or 0:.0f} particle-updates/s), "
            f"peak {peak_mb:.0f} MB -> {out}",
            file=sys.stderr,
        )
    records.check(args.log, f"the {result.n_scans} scans before it")
    if interrupted:
        print("pfslam: interrupted; wrote what was done", file=sys.stderr)
        return 130
    return 0
