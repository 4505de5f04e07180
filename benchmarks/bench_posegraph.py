"""Benchmarks of the graph back end (:mod:`pfslam.slam.graph`).

``graphs``: every shared 2-D pose graph (``posegraphs/`` of the data root, plus the Victoria Park
pose-landmark graph), optimized from the **odometry-chain initial guess** (never from vertex values
that are already a solution) by Gauss-Newton and by Levenberg-Marquardt: initial and final ``χ²``,
iterations, wall and thread CPU seconds.

``refine``: the laser loop-closure refiner on a real log with relations (``killian``, ``semi/<site>``),
from the raw odometry (the scans' ``odom_pose``) or from a trajectory file (TUM, e.g. the
``trajectory.tum`` of ``pfslam slam grid``): relation error (Kümmerle et al. 2009,
:func:`pfslam.eval.relation_error`) before and after, keyframes, loops, seconds.

Usage::

    python benchmarks/bench_posegraph.py graphs --out benchmarks/results/posegraph_graphs.json [--data ROOT]
    python benchmarks/bench_posegraph.py refine --dataset killian [--init TRAJ.tum] \\
        --out benchmarks/results/refine_killian_odom.json [--tum OUT.tum] [--plot OUT.png] [--set k=v ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pfslam.cli.common import parse_assignments

GRAPHS = [
    "other/M3500.toro",
    "other/M3500b.g2o",
    "other/intel-carlone.g2o",
    "other/killian-input.g2o.gz",
    "other/killian-small.toro",
    "other/w10000.graph.gz",
    "se-sync/intel.g2o.gz",
    "se-sync/MIT.g2o.gz",
    "se-sync/manhattan.g2o.gz",
    "se-sync/city10000.g2o.gz",
    "se-sync/ais2klinik.g2o.gz",
    "se-sync/kitti_00.g2o.gz",
    "se-sync/kitti_02.g2o.gz",
    "se-sync/kitti_05.g2o.gz",
    "isam/manhattanOlson3500.txt.gz",
    "isam/city10000.txt.gz",
    "isam/cityTrees10000.txt.gz",
    "isam/victoriaPark.txt.gz",
]
LANDMARK_GRAPHS = ["landmarks/victoria-park/g2o/victoriaPark-full.g2o"]


def _root(data: str | None) -> Path:
    from pfslam.datasets import registry

    root = registry.data_root(data)
    if root is None:
        sys.exit("bench_posegraph: no data root (use --data or PFSLAM_DATA)")
    return root


def run_graphs(data: str | None, methods: list[str], max_iterations: int) -> list[dict[str, Any]]:
    from pfslam.datasets.g2o import read_g2o
    from pfslam.slam.graph import optimize

    root = _root(data)
    rows = []
    names = [("posegraphs/" + g) for g in GRAPHS] + LANDMARK_GRAPHS
    for rel in names:
        path = root / rel
        if not path.exists():
            cand = list(path.parent.glob(path.name + "*")) if path.parent.exists() else []
            if not cand:
                print(f"{rel}: missing", flush=True)
                continue
            path = cand[0]
        g = read_g2o(path)
        g0 = g.odometry_initial_guess()
        for m in methods:
            r = optimize(g0, method=m, max_iterations=max_iterations)
            row = {
                "graph": rel,
                "poses": g.n_poses,
                "edges": g.n_edges,
                "landmarks": g.n_landmarks,
                "landmark_edges": g.n_landmark_edges,
                "method": m,
                "initial_chi2": r.initial_chi2,
                "chi2": r.chi2,
                "iterations": r.iterations,
                "converged": r.converged,
                "message": r.message,
                "wall_s": r.seconds,
                "cpu_s": r.cpu_seconds,
            }
            rows.append(row)
            print(
                f"{rel:55s} {m}  V={g.n_poses:6d} E={g.n_edges + g.n_landmark_edges:6d}  chi2 "
                f"{r.initial_chi2:.4g} -> {r.chi2:.6g}  it {r.iterations:3d} {r.message:14.14s} "
                f"wall {r.seconds:6.2f} s cpu {r.cpu_seconds:6.2f} s",
                flush=True,
            )
    return rows


def run() -> dict[str, Any]:
    """``make bench`` entry (``benchmarks/run_all.py``): Gauss-Newton on M3500 and the SE-Sync Intel
    graph from the odometry chain (final chi^2, iterations, thread CPU seconds); empty when the data
    root is missing."""
    from pfslam.datasets import registry
    from pfslam.datasets.g2o import read_g2o
    from pfslam.slam.graph import optimize

    root = registry.data_root(None)
    out: dict[str, Any] = {}
    for key, rel in (("m3500", "posegraphs/other/M3500.toro"), ("intel", "posegraphs/se-sync/intel.g2o.gz")):
        path = None if root is None else root / rel
        if path is None or not path.exists():
            out[f"{key}_missing"] = True
            continue
        g0 = read_g2o(path).odometry_initial_guess()
        optimize(g0, method="gn", max_iterations=2)  # warm-up (numba compile / caches)
        r = optimize(g0, method="gn", max_iterations=100)
        out[f"{key}_chi2"] = round(float(r.chi2), 4)
        out[f"{key}_iterations"] = int(r.iterations)
        out[f"{key}_wall_s"] = round(float(r.seconds), 3)
        out[f"{key}_cpu_s"] = round(float(r.cpu_seconds), 3)
    return out


def _load_scans(dataset: str, data: str | None):
    from pfslam.datasets import open_laser_log
    from pfslam.types import LaserScan

    return [r for r in open_laser_log(dataset, data=data) if isinstance(r, LaserScan)]


def _relations(dataset: str, data: str | None):
    from pfslam.datasets import read_relations, registry

    entry = registry.get(dataset)
    return read_relations(registry.dataset_paths(entry.name, data)["relations"])


def _rel_summary(ts, poses, rel) -> dict[str, float]:
    from pfslam.eval import relation_error

    e = relation_error(ts, poses, rel)
    t = np.hypot(e.error[:, 0], e.error[:, 1])
    r = np.degrees(np.abs(e.error[:, 2]))
    return {
        "n": int(t.shape[0]),
        "trans_mean": float(t.mean()),
        "trans_std": float(t.std()),
        "trans_max": float(t.max()),
        "rot_mean_deg": float(r.mean()),
    }


def run_refine(dataset: str, init: str | None, data: str | None, overrides: dict[str, Any],
               tum_out: str | None, plot: str | None) -> dict[str, Any]:  # fmt: skip
    from pfslam.datasets.tum import read_tum, write_tum
    from pfslam.eval.trajectory import nearest_indices
    from pfslam.slam.graph import RefineParams, refine_trajectory

    scans = _load_scans(dataset, data)
    ts = np.array([s.timestamp for s in scans])
    if init is None:
        P0 = np.stack([s.odom_pose for s in scans])
    else:
        t_in, p_in = read_tum(init)
        idx = nearest_indices(t_in, ts, 1e-3)
        if np.any(idx < 0):
            sys.exit(f"{init}: {int(np.sum(idx < 0))} scans have no pose within 1 ms")
        P0 = p_in[idx]
    rel = _relations(dataset, data)
    params = replace(RefineParams(), **overrides)
    before = _rel_summary(ts, P0, rel)
    t_start = time.perf_counter()

    def report(j: int, n: int, loops: int) -> None:
        if j % 250 == 0:
            dt = time.perf_counter() - t_start
            print(f"  keyframe {j}/{n}, {loops} loops, {dt:.0f} s", file=sys.stderr, flush=True)

    out, info = refine_trajectory(scans, P0, params=params, callback=report)
    after = _rel_summary(ts, out, rel)
    res = {
        "dataset": dataset,
        "init": init or "odometry",
        "scans": len(scans),
        "before": before,
        "after": after,
        "refine": info.summary(),
        "params": info.params,
    }
    print(json.dumps(res, indent=1), flush=True)
    if tum_out:
        write_tum(tum_out, ts, out)
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 6), dpi=90)
        ax.plot(P0[:, 0], P0[:, 1], lw=0.6, color="0.6", label="input")
        ax.plot(out[:, 0], out[:, 1], lw=0.7, color="C0", label="refined")
        kp = info.keyframe_poses
        for i, j in info.loops:
            ax.plot(kp[[i, j], 0], kp[[i, j], 1], color="C3", lw=0.4, alpha=0.5)
        ax.set_aspect("equal")
        ax.set_title(
            f"{dataset} ({'RBPF' if init else 'odometry'}): "
            f"{after['trans_mean']:.3f} ± {after['trans_std']:.3f} m, "
            f"{info.loops.shape[0]} loops",
            fontsize=9,
        )
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(plot)
    return res


def run_pictures(data: str | None, out_dir: Path) -> dict[str, Any]:
    """docs/graph pictures: M3500 and Intel before/after, Victoria Park with landmarks, the simulated
    office refined from drifted odometry."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pfslam.datasets.g2o import read_g2o
    from pfslam.eval.trajectory import align_se2, ate
    from pfslam.geometry import compose
    from pfslam.sim import scenario
    from pfslam.sim.world import make_office
    from pfslam.slam.graph import RefineParams, optimize, refine_trajectory

    root = _root(data)
    out_dir.mkdir(parents=True, exist_ok=True)
    made: dict[str, Any] = {}
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), dpi=80)
    for ax, rel in zip(
        axes,
        ["posegraphs/other/M3500.toro", "posegraphs/se-sync/intel.g2o.gz",
         "landmarks/victoria-park/g2o/victoriaPark-full.g2o"],
    ):  # fmt: skip
        g = read_g2o(root / rel).odometry_initial_guess()
        r = optimize(g)
        ax.plot(g.poses[:, 0], g.poses[:, 1], lw=0.4, color="0.7", label="odometry chain")
        ax.plot(r.poses[:, 0], r.poses[:, 1], lw=0.5, color="C0", label="optimized (GN)")
        if g.n_landmarks:
            ax.plot(r.landmarks[:, 0], r.landmarks[:, 1], "+", ms=3, color="C3", label="landmarks")
        ax.set_aspect("equal")
        ax.set_title(f"{Path(rel).name}: χ² {r.initial_chi2:.3g} → {r.chi2:.5g}", fontsize=9)
        ax.legend(fontsize=7, loc="best")
        made[rel] = {"chi2": r.chi2, "iterations": r.iterations, "cpu_s": r.cpu_seconds}
    fig.tight_layout()
    fig.savefig(out_dir / "posegraphs.png")
    plt.close(fig)
    sim = scenario.simulate(
        1, world=make_office(1, 24, 18), n_loops=2, visit_rooms=0.0, rate=2.0,
        lidar={"n_beams": 180, "max_range": 12.0}, alpha=[0.02, 0.005, 0.02, 0.005],
    )  # fmt: skip
    refined, info = refine_trajectory(sim.scans, sim.odom_poses, params=RefineParams(match_range=12.0))
    a0 = ate(sim.timestamps, sim.odom_poses, sim.timestamps, sim.true_poses).summary()
    a1 = ate(sim.timestamps, refined, sim.timestamps, sim.true_poses).summary()
    fig, ax = plt.subplots(figsize=(6, 4.8), dpi=80)
    segs = sim.world.walls
    if segs is not None:
        for s_ in np.asarray(segs):
            ax.plot([s_[0], s_[2]], [s_[1], s_[3]], color="k", lw=0.6)
    T0 = align_se2(sim.odom_poses[:, :2], sim.true_poses[:, :2])
    T1 = align_se2(refined[:, :2], sim.true_poses[:, :2])
    od = compose(T0, sim.odom_poses)
    rf = compose(T1, refined)
    ax.plot(od[:, 0], od[:, 1], lw=0.6, color="0.6", label=f"odometry (ATE {a0['ate_rmse']:.2f} m)")
    ax.plot(sim.true_poses[:, 0], sim.true_poses[:, 1], lw=1.5, color="C2", alpha=0.5, label="truth")
    ax.plot(rf[:, 0], rf[:, 1], lw=0.7, color="C0", label=f"refined (ATE {a1['ate_rmse']:.3f} m)")
    kp = compose(T1, info.keyframe_poses)
    for i, j in info.loops:
        ax.plot(kp[[i, j], 0], kp[[i, j], 1], color="C3", lw=0.5)
    ax.set_aspect("equal")
    ax.set_title(f"refine_trajectory on a simulated office: {info.loops.shape[0]} loops", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "refine_sim.png")
    plt.close(fig)
    made["sim"] = {"ate_odom": a0["ate_rmse"], "ate_refined": a1["ate_rmse"], **info.summary()}
    return made


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("graphs")
    g.add_argument("--out", type=Path, default=None)
    g.add_argument("--data", default=None)
    g.add_argument("--methods", nargs="*", default=["gn", "lm"])
    g.add_argument("--max-iterations", type=int, default=100)
    r = sub.add_parser("refine")
    r.add_argument("--dataset", required=True)
    r.add_argument("--init", default=None, help="TUM trajectory to start from (default: raw odometry)")
    r.add_argument("--out", type=Path, default=None)
    r.add_argument("--tum", default=None)
    r.add_argument("--plot", default=None)
    r.add_argument("--data", default=None)
    r.add_argument("--set", nargs="*", default=[])
    pc = sub.add_parser("pictures")
    pc.add_argument("--out", type=Path, default=Path("docs/graph"))
    pc.add_argument("--data", default=None)
    a = ap.parse_args(argv)
    t0, c0 = time.perf_counter(), time.process_time()
    if a.cmd == "pictures":
        print(json.dumps(run_pictures(a.data, a.out), indent=1))
        return 0
    if a.cmd == "graphs":
        res: Any = {"graphs": run_graphs(a.data, a.methods, a.max_iterations)}
    else:
        res = run_refine(a.dataset, a.init, a.data, parse_assignments(a.set), a.tum, a.plot)
    res_meta = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "argv": sys.argv}
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({**res, **res_meta} if isinstance(res, dict) else res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
