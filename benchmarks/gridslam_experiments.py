"""Grid SLAM (Rao-Blackwellized PF, improved proposal) on one dataset: accuracy, speed, memory.

Runs :class:`pfslam.slam.gridslam.GridSLAM` on a laser log (``--dataset killian``, ``semi/intel``, ...,
a path, or ``sim`` for a seeded simulated office) for each seed and writes a JSON file with, per run,
the relation errors (Kümmerle et al. 2009, :func:`pfslam.eval.relation_error` against the dataset's
relations: translational mean +- std, max, rotational mean), for ``sim`` the ATE against ground truth,
the wall time, particle-updates per second, the time split, and the peak resident memory of the process
that ran it (every run is its own process, so the peaks do not mix).

Usage::

    python benchmarks/gridslam_experiments.py --dataset semi/intel --seeds 0 1 2 --particles 30 \\
        --out out/gridslam_intel.json [--set ogain=3 lsigma=0.075 ...] [--data ROOT] \\
        [--backend graph] [--map-png docs/gridslam]

``--map-png DIR`` writes the first seed's map, ``DIR/<site>.png`` (small, with the path).

``--set`` overrides :class:`~pfslam.slam.gridslam.GridSLAMParams` fields (``name=value``).
``--backend graph`` also runs the optional laser loop-closure / pose-graph back end
(:func:`pfslam.slam.graph.refine_trajectory`) on each run's trajectory and reports its relation errors
(``relations_graph``) beside the filter's own (``relations``), which stay the pure-RBPF figures.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from pfslam.cli.common import parse_value


def save_map_picture(slam, poses, path: Path, title: str, max_px: int = 900) -> None:
    """A small PNG of the chosen particle's map (free white, occupied black, unknown grey) with its path.

    Cells are pooled in blocks so that the longer side has at most ``max_px`` pixels (a block is
    occupied if any of its cells is, unknown if all are)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prob, origin, res = slam.map_probability()
    occ = np.nan_to_num(prob, nan=-1.0) >= slam.params.occ_thresh
    known = np.isfinite(prob)
    k = max(1, int(np.ceil(max(prob.shape) / max_px)))
    H, W = (prob.shape[0] // k) * k, (prob.shape[1] // k) * k
    occ_b = occ[:H, :W].reshape(H // k, k, W // k, k).any(axis=(1, 3))
    known_b = known[:H, :W].reshape(H // k, k, W // k, k).any(axis=(1, 3))
    img = np.where(occ_b, 0.0, np.where(known_b, 1.0, 0.75))
    ext = (origin[0], origin[0] + W * res, origin[1], origin[1] + H * res)
    fig, ax = plt.subplots(figsize=(6, 6 * H / max(W, 1)) if W >= H else (6 * W / max(H, 1), 6), dpi=110)
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=ext, interpolation="nearest")
    ax.plot(poses[:, 0], poses[:, 1], "-", color="tab:red", lw=0.4, alpha=0.7)
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=6)
    ax.set_xlabel("x [m]", fontsize=7)
    ax.set_ylabel("y [m]", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _relations_for(dataset: str, data: str | None):
    from pfslam.datasets import read_relations, registry

    try:
        entry = registry.get(dataset)
    except KeyError:
        return None
    rel = entry.files.get("relations")
    if rel is None:
        return None
    return read_relations(registry.dataset_paths(entry.name, data)["relations"])


def run_one(dataset: str, seed: int, particles: int, overrides: dict[str, Any], data: str | None,
            sim_seed: int, max_scans: int | None, backend: str = "none",
            map_png: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """One run in this process; returns its figures."""
    from pfslam.datasets import open_laser_log
    from pfslam.eval import ate, relation_error
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams, warmup
    from pfslam.types import LaserScan

    params = GridSLAMParams(particles=particles).replace(**overrides)
    jit_s = warmup(params)  # compile / load the kernels outside the timed run
    truth = None
    if dataset == "sim":
        from pfslam.sim import simulate

        sim = simulate(sim_seed, n_loops=3, rate=2.0, lidar={"n_beams": 180})
        scans = list(sim.scans)
        truth = (sim.timestamps, sim.true_poses, sim.odom_poses)
    else:
        scans = [r for r in open_laser_log(dataset, data=data) if isinstance(r, LaserScan)]
    if max_scans is not None:
        scans = scans[:max_scans]
    slam = GridSLAM(params)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    c0 = time.process_time()
    res = slam.run(scans, rng)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    out: dict[str, Any] = {
        "dataset": dataset,
        "seed": seed,
        "particles": particles,
        "params": {k: v for k, v in overrides.items()},
        "scans": res.n_scans,
        "updates": res.n_updates,
        "resamplings": res.n_resamplings,
        "failed_matches": res.failed_matches,
        "wall_s": wall,
        "cpu_s": cpu,
        "jit_s": jit_s,
        "particle_updates_per_s_wall": res.n_updates * particles / wall,
        "particle_updates_per_s_cpu": res.n_updates * particles / cpu,
        "timings": res.timings,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "map": vars(slam.maps.stats()),
        "ess_mean": float(np.mean(res.ess)) if res.ess.size else None,
    }
    rels = _relations_for(dataset, data)
    if rels is not None:
        re = relation_error(res.timestamps, res.poses, rels)
        out["relations"] = re.summary()
        out["relations"]["n_over_0.3m"] = int(np.count_nonzero(re.trans > 0.3))
        out["relations"]["n_over_0.5m"] = int(np.count_nonzero(re.trans > 0.5))
        odo = relation_error(res.timestamps, np.array([s.odom_pose for s in scans]), rels)
        out["relations_odometry"] = odo.summary()
    if map_png is not None:
        name = dataset.split("/")[-1]
        rr = out.get("relations")
        title = f"{name}: grid SLAM, {particles} particles, seed {seed}" + (
            f" (relation error {rr['trans_mean']:.3f} m, max {rr['trans_max']:.2f} m)" if rr else ""
        )
        save_map_picture(slam, res.poses, Path(map_png) / f"{name}.png", title)
    if backend == "graph":
        from pfslam.slam.graph import refine_trajectory

        tb, cb = time.perf_counter(), time.thread_time()
        refined, info = refine_trajectory(scans[: res.n_scans], res.poses)
        out["backend"] = {
            "name": "graph",
            "wall_s": time.perf_counter() - tb,
            "cpu_s": time.thread_time() - cb,
            "loops": int(len(info.loops)),
        }
        if rels is not None:
            rg = relation_error(res.timestamps, refined, rels)
            out["relations_graph"] = rg.summary()
            out["relations_graph"]["n_over_0.3m"] = int(np.count_nonzero(rg.trans > 0.3))
            out["relations_graph"]["n_over_0.5m"] = int(np.count_nonzero(rg.trans > 0.5))
        if truth is not None:
            out["ate_graph"] = ate(res.timestamps, refined, truth[0], truth[1]).summary()
    if truth is not None:
        a = ate(res.timestamps, res.poses, truth[0], truth[1]).summary()
        o = ate(truth[0], truth[2], truth[0], truth[1]).summary()
        out["ate"] = a
        out["ate_odometry"] = o
    return out


def _worker(args, q):
    try:
        q.put(run_one(*args))
    except BaseException as exc:  # report, do not hang the parent
        q.put({"error": repr(exc)})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True, help="killian, semi/intel, ..., a log path, or 'sim'")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--particles", type=int, default=30)
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="GridSLAMParams overrides")
    ap.add_argument("--sim-seed", type=int, default=0, help="world seed for --dataset sim")
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--data", default=None, help="data root")
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    ap.add_argument("--inline", action="store_true", help="run in this process (no per-run peak memory)")
    ap.add_argument(
        "--backend",
        choices=["none", "graph"],
        default="none",
        help="also run the pose-graph back end and report its figures beside the filter's",
    )
    ap.add_argument("--map-png", type=Path, default=None, metavar="DIR", help="write DIR/<site>.png (map)")
    a = ap.parse_args(argv)
    overrides = {}
    for item in a.set:
        if "=" not in item:
            ap.error(f"--set: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        overrides[k] = parse_value(v)
    runs = []
    for seed in a.seeds:
        args = (a.dataset, seed, a.particles, overrides, a.data, a.sim_seed, a.max_scans, a.backend,
                a.map_png if seed == a.seeds[0] else None)  # fmt: skip
        if a.inline:
            r = run_one(*args)
        else:
            ctx = mp.get_context("spawn")
            q = ctx.Queue()
            p = ctx.Process(target=_worker, args=(args, q))
            p.start()
            r = q.get()
            p.join()
        runs.append(r)
        short = {
            k: r.get(k) for k in ("seed", "updates", "wall_s", "particle_updates_per_s_cpu", "peak_rss_mb")
        }
        if "relations" in r:
            rr = r["relations"]
            short["rel"] = (
                f"{rr['trans_mean']:.4f} +- {rr['trans_std']:.4f} m, max {rr['trans_max']:.3f}, "
                f"{rr['rot_mean_deg']:.3f} deg, >0.3m: {rr['n_over_0.3m']}"
            )
        if "relations_graph" in r:
            rg = r["relations_graph"]
            short["rel_graph"] = (
                f"{rg['trans_mean']:.4f} +- {rg['trans_std']:.4f} m, max {rg['trans_max']:.3f}, "
                f"{rg['rot_mean_deg']:.3f} deg, >0.3m: {rg['n_over_0.3m']}"
            )
        if "ate" in r:
            short["ate_rmse"] = r["ate"]["ate_rmse"]
        if "error" in r:
            short["error"] = r["error"]
        print(json.dumps(short), file=sys.stderr, flush=True)
    summary: dict[str, Any] = {
        "dataset": a.dataset,
        "particles": a.particles,
        "overrides": overrides,
        "runs": runs,
    }
    ok = [r for r in runs if "relations" in r]
    if ok:
        tm = np.array([r["relations"]["trans_mean"] for r in ok])
        summary["trans_mean_over_seeds"] = float(tm.mean())
        summary["trans_mean_std_over_seeds"] = float(tm.std())
        summary["rot_mean_deg_over_seeds"] = float(np.mean([r["relations"]["rot_mean_deg"] for r in ok]))
        summary["trans_max_over_seeds"] = float(np.max([r["relations"]["trans_max"] for r in ok]))
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
