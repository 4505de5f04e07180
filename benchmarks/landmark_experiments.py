"""The landmark-SLAM experiments: MRCLAM robots, Victoria Park, consistency, speed.

Usage (one experiment at a time; each writes ``<out>/landmark_<name>.json``, a Markdown table
``landmark_<name>.md`` and its figures)::

    python benchmarks/landmark_experiments.py mrclam      [--datasets mrclam6,mrclam1-50hz,mrclam2-50hz]
    python benchmarks/landmark_experiments.py victoria    [--fastslam]
    python benchmarks/landmark_experiments.py consistency [--runs 50 --steps 150]
    python benchmarks/landmark_experiments.py speed

* **mrclam** -- every robot of MRCLAM datasets 6 (as released), 1 and 2 (50 Hz copies) alone, with
  EKF SLAM, FastSLAM 1.0 and 2.0 (100 particles, known association) and FastSLAM 2.0 with unknown
  association (existence counters +4 per sighting, -1 per miss: the camera reports a landmark in
  view in only some of the steps, and +1/-1 removes every landmark seen in fewer than half of them).
  Robot ATE after aligning the estimate's *first pose* to Vicon at that time;
  landmark RMSE after the same alignment, each estimate paired with the nearest surveyed landmark
  (unmatched ones reported).  Targets: FastSLAM 2.0 ATE <= 0.15 m and landmark RMSE <= 0.10 m;
  unknown association ATE within 1.5x of known.
* **victoria** -- Victoria Park with trees detected in ``LASER.txt`` (EKF SLAM, ML association,
  existence counters; optionally FastSLAM 2.0): landmarks, how many were seen >= 5 times, RMS
  distance to GPS after the least-squares SE(2) alignment at the GPS times with fixes > 5 m from the
  median offset counted as dropouts.  Targets: >= 100 landmarks seen >= 5 times, RMS <= 4 m.
* **consistency** -- seeded simulated runs whose noise is exactly the filters' model
  (:func:`pfslam.slam.frontends.synthetic.synthetic_log`); the average NEES of the pose over the
  runs against the two-sided 95 % chi-square bounds, for EKF SLAM and FastSLAM 1.0 / 2.0.  Target:
  EKF inside at >= 90 % of the steps.
* **speed** -- :mod:`bench_landmark_slam` figures (EKF update with 500 landmarks; FastSLAM 2.0 real-time
  factor on a whole MRCLAM robot log).

Randomness: FastSLAM runs use ``numpy.random.default_rng(seed)`` with ``--seed`` (default 0).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ALGOS = ("ekf", "fastslam1", "fastslam2", "fastslam2-unknown")
#: EKF localization on the surveyed map (not SLAM): what the odometry and the sensor allow at best.
BOUND = "localization-true-map"


def _make(algo: str, n_particles: int, existence_hit: int = 1, new_landmark: float | None = None):
    from pfslam.slam.ekf_slam import EKFSLAM
    from pfslam.slam.fastslam import FastSLAM

    if algo == "ekf":
        return EKFSLAM()
    if algo == "ekf-unknown":
        return EKFSLAM(unknown_association=True)
    version = 1 if algo.startswith("fastslam1") else 2
    unknown = algo.endswith("unknown")
    return FastSLAM(
        version=version,
        n_particles=n_particles,
        unknown_association=unknown,
        existence_hit=existence_hit if unknown else 1,
        **({"new_landmark": new_landmark} if unknown and new_landmark is not None else {}),
    )


def _run(slam, log, seed: int):
    from pfslam.slam.ekf_slam import EKFSLAM

    if isinstance(slam, EKFSLAM):
        return slam.run(log)
    return slam.run(log, np.random.default_rng(seed))


def _true_map_localization(log):
    """EKF on ``log`` with the surveyed landmarks as a fixed map; ``(odom_times, trajectory)``."""
    from pfslam.slam.ekf_slam import EKFSLAM
    from pfslam.slam.frontends.base import trajectory_at_odometry

    slam = EKFSLAM()
    L = len(log.gt_landmark_ids)
    st = slam.initial_state(log.initial_pose, capacity=L)
    st.mean[3 : 3 + 2 * L] = log.gt_landmarks.ravel()
    for k in range(L):
        st.cov[3 + 2 * k, 3 + 2 * k] = st.cov[4 + 2 * k, 4 + 2 * k] = 1e-10
        st.ids[k] = log.gt_landmark_ids[k]
        st.slot_of[int(log.gt_landmark_ids[k])] = k
    st.n_landmarks = L
    poses = np.empty((log.n_steps, 3))
    for s in range(log.n_steps):
        if s > 0:
            slam.predict(st, log.motion[s], log.motion_cov[s])
        z, R, ids = log.observations(s)
        slam.update(st, z, R, ids)
        poses[s] = st.mean[:3]
    return log.odom_times, trajectory_at_odometry(log, poses)


def mrclam(args) -> dict:
    import dataclasses

    from pfslam.datasets.mrclam import label_mismatches, read_mrclam
    from pfslam.datasets.registry import resolve
    from pfslam.slam.frontends.evaluation import landmark_error, trajectory_error
    from pfslam.slam.frontends.mrclam import mrclam_log

    rows = []
    for name in args.datasets.split(","):
        data = read_mrclam(resolve(name, args.data))
        swaps = label_mismatches(data)  # for the true-map bound only (SLAM needs no survey labels)
        for robot in [r.number for r in data.robots]:
            log = mrclam_log(data, robot)
            duration = float(log.odom_times[-1] - log.odom_times[0])
            if args.bound:
                ids = np.array([swaps.get(int(i), int(i)) for i in log.ids], dtype=np.int64)
                t, tr = _true_map_localization(dataclasses.replace(log, ids=ids))
                te = trajectory_error(t, tr, log.gt_times, log.gt_poses)
                rows.append(
                    {"dataset": name, "robot": robot, "algorithm": BOUND, "seed": 0, "ate": te.rmse,
                     "ate_max": float(te.error_xy.max()), "landmark_rmse": float("nan")}
                )  # fmt: skip
                print(f"{name:13s} robot {robot} {BOUND:18s} ATE {te.rmse:6.3f} m", flush=True)
            for algo in args.algorithms.split(","):
                n_seeds = 1 if algo.startswith("ekf") else args.seeds
                seeds = list(range(args.seed, args.seed + n_seeds))
                for seed in seeds:
                    slam = _make(algo, args.particles, args.existence_hit, args.new_landmark)
                    t0 = time.perf_counter()
                    c0 = time.thread_time()
                    res = _run(slam, log, seed)
                    cpu = time.thread_time() - c0
                    wall = time.perf_counter() - t0
                    te = trajectory_error(res.odom_times, res.trajectory, log.gt_times, log.gt_poses)
                    tl = trajectory_error(
                        res.odom_times, res.trajectory, log.gt_times, log.gt_poses, align="lsq"
                    )
                    le = landmark_error(
                        res.landmarks,
                        log.gt_landmarks,
                        transform=te.transform,
                        ids=res.landmark_ids,
                        truth_ids=log.gt_landmark_ids,
                    )
                    rows.append(
                        {
                            "dataset": name,
                            "robot": robot,
                            "algorithm": algo,
                            "seed": seed,
                            "ate": te.rmse,
                            "ate_lsq": tl.rmse,
                            "ate_max": float(te.error_xy.max()),
                            "heading_rmse_deg": te.summary()["heading_rmse_deg"],
                            "landmark_rmse": le.rmse,
                            "landmarks": int(res.landmarks.shape[0]),
                            "matched": int(le.pairs.shape[0]),
                            "unmatched_estimates": int(le.unmatched_estimates.size),
                            "unmatched_truth": int(le.unmatched_truth.size),
                            "steps": int(log.n_steps),
                            "wall_s": wall,
                            "cpu_s": cpu,
                            "real_time_factor": duration / wall,
                            "real_time_factor_cpu": duration / max(cpu, 1e-9),
                        }
                    )
                    print(
                        f"{name:13s} robot {robot} {algo:18s} seed {seed} ATE {te.rmse:6.3f} m "
                        f"(lsq {tl.rmse:.3f}) landmarks {le.rmse:6.3f} m ({le.pairs.shape[0]} matched, "
                        f"{le.unmatched_estimates.size} unmatched)  {wall:6.1f} s wall, {cpu:6.1f} s CPU "
                        f"({duration / max(cpu, 1e-9):5.0f}x real time)",
                        flush=True,
                    )
    return {
        "rows": rows,
        "particles": args.particles,
        "seed": args.seed,
        "seeds": args.seeds,
        "existence_hit": args.existence_hit,
        "new_landmark": args.new_landmark,
    }


def _mrclam_table(res: dict) -> str:
    """Per robot: median over seeds (FastSLAM) of ATE / landmark RMSE, with the ATE range."""
    rows = res["rows"]
    algos = list(dict.fromkeys(r["algorithm"] for r in rows))
    head = "| dataset | robot | " + " | ".join(f"{a} ATE / landmarks [m]" for a in algos) + " |"
    lines = [head, "|" + "---|" * (2 + len(algos))]
    keys = list(dict.fromkeys((r["dataset"], r["robot"]) for r in rows))
    per: dict[tuple, tuple[float, float]] = {}
    for ds, rb in keys:
        cells = []
        for a in algos:
            sel = [r for r in rows if (r["dataset"], r["robot"], r["algorithm"]) == (ds, rb, a)]
            if not sel:
                cells.append("")
                continue
            ate = np.array([r["ate"] for r in sel])
            lm = np.array([r["landmark_rmse"] for r in sel])
            per[(ds, rb, a)] = (float(np.median(ate)), float(np.median(lm)))
            cell = f"{np.median(ate):.3f}" + ("" if np.isnan(lm).all() else f" / {np.median(lm):.3f}")
            if ate.size > 1:
                cell += f" ({ate.min():.2f}-{ate.max():.2f})"
            cells.append(cell)
        lines.append(f"| {ds} | {rb} | " + " | ".join(cells) + " |")
    for a in algos:
        vals = np.array([v for k, v in per.items() if k[2] == a])
        ate, lm = vals[:, 0], vals[:, 1]
        text = f"ATE {np.median(ate):.3f}, ATE <= 0.15 m: {int(np.sum(ate <= 0.15))}/{ate.size}"
        if np.isfinite(lm).any():
            text += f"; landmarks {np.nanmedian(lm):.3f}, <= 0.10 m: {int(np.sum(lm <= 0.10))}/{lm.size}"
        rtf = [r["real_time_factor_cpu"] for r in rows if r["algorithm"] == a and "real_time_factor_cpu" in r]
        if rtf:
            text += f"; real time x{np.median(rtf):.0f} (CPU)"
        lines.append(f"| **median** {a} | | {text} |")
    return "\n".join(lines) + "\n"


def victoria(args) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pfslam.datasets.registry import resolve
    from pfslam.geometry import transform_points
    from pfslam.slam.ekf_slam import EKFSLAM
    from pfslam.slam.fastslam import FastSLAM
    from pfslam.slam.frontends.evaluation import gps_error
    from pfslam.slam.frontends.victoria import victoria_log

    log = victoria_log(resolve("victoria-park", args.data))
    gps = log.meta["gps"]
    out = {"steps": int(log.n_steps), "detections": int(log.n_observations), "runs": {}}
    algos = [("ekf", EKFSLAM(unknown_association=True, prune=True))]
    if args.fastslam:
        extra = {} if args.new_landmark is None else {"new_landmark": args.new_landmark}
        algos.append(
            ("fastslam2", FastSLAM(version=2, n_particles=args.particles, unknown_association=True, **extra))
        )
    fig, axes = plt.subplots(1, len(algos), figsize=(8 * len(algos), 8), squeeze=False)
    for (name, slam), ax in zip(algos, axes[0]):
        t0 = time.perf_counter()
        res = _run(slam, log, args.seed)
        wall = time.perf_counter() - t0
        ge = gps_error(res.odom_times, res.trajectory, gps[:, 0], gps[:, 1:])
        # the same rule without iterating: one alignment on all fixes, dropouts, one re-alignment
        ge1 = gps_error(res.odom_times, res.trajectory, gps[:, 0], gps[:, 1:], iterations=2)
        seen5 = int(np.sum(res.landmark_seen >= 5))
        out["runs"][name] = {
            "landmarks": int(res.landmarks.shape[0]),
            "landmarks_seen_5": seen5,
            "gps": ge.summary(),
            "gps_one_pass": ge1.summary(),
            "wall_s": wall,
            "stats": {k: v for k, v in res.stats.items() if k not in ("nis", "nis_dof")},
        }
        print(
            f"victoria {name}: {res.landmarks.shape[0]} landmarks ({seen5} seen >= 5 times), GPS RMS "
            f"{ge.rms:.2f} m with {int(np.sum(~ge.inlier))} of {ge.t.size} fixes dropouts "
            f"(one pass: {ge1.rms:.2f} m, {int(np.sum(~ge1.inlier))}), {wall:.0f} s",
            flush=True,
        )
        tr = transform_points(ge.transform, res.trajectory[:, :2])
        lm = transform_points(ge.transform, res.landmarks)
        ax.plot(tr[:, 0], tr[:, 1], "-", color="tab:blue", lw=0.6, label="estimate")
        ax.plot(gps[:, 1], gps[:, 2], ".", color="tab:green", ms=2, label="GPS")
        sel = np.isin(gps[:, 0], ge.t[~ge.inlier])
        ax.plot(gps[sel, 1], gps[sel, 2], "x", color="tab:red", ms=3, label="GPS dropouts")
        keep = res.landmark_seen >= 5
        ax.plot(lm[keep, 0], lm[keep, 1], "k+", ms=4, label="trees seen >= 5 times")
        ax.set_aspect("equal")
        ax.set_title(f"Victoria Park, {name}: GPS RMS {ge.rms:.2f} m, {seen5} trees")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "landmark_victoria.png", dpi=100)
    plt.close(fig)
    return out


def consistency(args) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pfslam.eval import consistency as consistency_test
    from pfslam.eval import nees
    from pfslam.slam.frontends.synthetic import synthetic_log

    algos = {"ekf": [], "fastslam1": [], "fastslam2": []}
    for run in range(args.runs):
        log = synthetic_log(1000 + run, n_steps=args.steps, n_landmarks=25)
        for name in algos:
            slam = _make(name, args.particles)
            res = _run(slam, log, args.seed + run)
            covs = res.pose_covs[1:] + 1e-12 * np.eye(3)
            algos[name].append(nees(res.filtered_poses[1:], log.gt_poses[1:], covs, angle_dims=(2,)))
    out = {"runs": args.runs, "steps": args.steps, "particles": args.particles, "algorithms": {}}
    fig, ax = plt.subplots(figsize=(9, 5))
    for name, vals in algos.items():
        c = consistency_test(np.array(vals), 3)
        out["algorithms"][name] = {**c.summary(), "median_of_mean": float(np.median(c.mean))}
        label = f"{name} ({100 * c.fraction_inside:.0f} % inside)"
        ax.semilogy(np.arange(1, c.mean.size + 1), c.mean, label=label)
        print(f"consistency {name}: mean NEES {c.summary()['mean']:.2f}, inside the bounds at "
              f"{100 * c.fraction_inside:.1f} % of the steps", flush=True)  # fmt: skip
    ax.plot(np.arange(1, c.mean.size + 1), c.lower, "k--", lw=0.8, label="95 % bounds")
    ax.plot(np.arange(1, c.mean.size + 1), c.upper, "k--", lw=0.8)
    ax.axhline(3.0, color="0.5", lw=0.5)
    ax.set_xlabel("step")
    ax.set_ylabel(f"average pose NEES over {args.runs} runs")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "landmark_consistency.png", dpi=100)
    plt.close(fig)
    return out


def speed(args) -> dict:
    sys.path.insert(0, str(HERE))
    import bench_landmark_slam

    return bench_landmark_slam.run()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", choices=["mrclam", "victoria", "consistency", "speed"])
    ap.add_argument("--out", type=Path, default=HERE / "results")
    ap.add_argument("--data", type=Path, default=None, help="data root")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--datasets", default="mrclam6,mrclam1-50hz,mrclam2-50hz")
    ap.add_argument("--algorithms", default=",".join(ALGOS))
    ap.add_argument("--fastslam", action="store_true", help="victoria: also run FastSLAM 2.0")
    ap.add_argument("--seeds", type=int, default=1, help="mrclam: FastSLAM runs per robot, from --seed")
    ap.add_argument(
        "--new-landmark",
        type=float,
        default=None,
        help="FastSLAM, unknown association: chi-square quantile of the new-landmark gate (default "
        "FastSLAMConfig's, 0.999)",
    )
    ap.add_argument(
        "--existence-hit", type=int, default=4, help="mrclam, unknown association: existence counter step"
    )
    ap.add_argument("--bound", action="store_true", help="mrclam: also EKF localization on the surveyed map")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--steps", type=int, default=150)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    experiments = {"mrclam": mrclam, "victoria": victoria, "consistency": consistency, "speed": speed}
    res = experiments[args.experiment](args)
    res["wall_s"] = time.perf_counter() - t0
    text = json.dumps(res, indent=2, default=float) + "\n"
    (args.out / f"landmark_{args.experiment}.json").write_text(text)
    if args.experiment == "mrclam":
        table = _mrclam_table(res)
        (args.out / "landmark_mrclam.md").write_text(table)
        print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
