"""``pfslam slam ekf|fastslam1|fastslam2 DATASET``: landmark SLAM on MRCLAM, Victoria Park or DLR.

Writes to ``--out``:

* ``trajectory.tum`` -- the robot pose at every odometry time (the estimate at the filter steps,
  chained by odometry in between);
* ``landmarks.csv`` -- ``id,x,y,cxx,cxy,cyy`` of the final map (:class:`pfslam.maps.LandmarkMap`);
* ``summary.json`` -- command, inputs, parameters, seed, timings and, where the data set has ground
  truth, the trajectory error (first pose aligned to the ground truth) and the landmark error
  (nearest true landmark after that alignment); GPS errors for Victoria Park;
* ``slam.png`` -- the estimate against the ground truth.

``DATASET`` is a canonical name (``mrclam6``, ``mrclam1-50hz``, ``victoria-park``, ``dlr``, ...) or a
folder / file; MRCLAM robots are numbered from 1.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

from .common import add_common, input_error, prepare_out, progress, write_summary
from .main import InputError

ALGORITHMS = {
    "ekf": "EKF SLAM (Thrun et al. ch. 10)",
    "fastslam1": "FastSLAM 1.0 (Montemerlo et al. 2002)",
    "fastslam2": "FastSLAM 2.0 (Montemerlo et al. 2003)",
}


def register(algos) -> None:
    """Add ``ekf``, ``fastslam1`` and ``fastslam2`` to the ``pfslam slam`` sub-commands."""
    for name, help_ in ALGORITHMS.items():
        p = algos.add_parser(name, help=f"landmark SLAM: {help_}")
        p.add_argument("dataset", help="canonical name (mrclam6, victoria-park, dlr, ...) or a path")
        add_common(p)
        p.add_argument("--robot", type=int, default=1, help="MRCLAM robot, from 1 (default 1)")
        p.add_argument(
            "--unknown-association",
            action="store_true",
            help="ignore landmark identities, associate by the innovations (Victoria Park always does)",
        )
        p.add_argument("--max-steps", type=int, default=None, help="stop after this many filter steps")
        if name == "ekf":
            p.add_argument(
                "--association",
                choices=["ml", "nn", "jcbb"],
                default="ml",
                help="unknown association: maximum likelihood, nearest neighbour or JCBB (default ml)",
            )
            p.add_argument("--prune", action="store_true", help="existence counters remove unseen landmarks")
        else:
            p.add_argument("--particles", type=int, default=100, help="number of particles (default 100)")
            p.add_argument(
                "--existence-hit",
                type=int,
                default=1,
                help="unknown association: existence counter increment per sighting (default 1; the "
                "MRCLAM figures use 4)",
            )
            p.add_argument(
                "--new-landmark",
                type=float,
                default=None,
                help="chi-square quantile of the association gate beyond which a sighting starts a landmark; "
                "it also sets the new-landmark density (default 0.999; with unknown association 0.999999 "
                "suits a closed arena whose few landmarks are all seen again, such as MRCLAM, and breaks "
                "Victoria Park)",
            )
        p.set_defaults(func=run, slam_algorithm=name)


def _load(args):
    from pfslam.datasets.errors import DataFormatError, DatasetNotFound
    from pfslam.datasets.registry import resolve
    from pfslam.slam.frontends import dataset_kind, load_landmark_log

    try:
        path = resolve(args.dataset, args.data)
        kind = dataset_kind(path)
        log = load_landmark_log(args.dataset, robot=args.robot, data=args.data)
    except DatasetNotFound as exc:
        raise InputError(str(exc)) from exc
    except (DataFormatError, ValueError, OSError) as exc:
        raise input_error(args.dataset, exc) from exc
    if args.max_steps is not None:
        if args.max_steps < 1:
            raise InputError(f"--max-steps: expected a number >= 1, found {args.max_steps}")
        log = log.slice_steps(args.max_steps)
    return path, kind, log


def run(args) -> int:
    import numpy as np

    from pfslam.datasets.tum import write_tum
    from pfslam.maps import LandmarkMap

    out = prepare_out(args.out)
    t0 = time.perf_counter()
    path, kind, log = _load(args)
    unknown = bool(args.unknown_association or kind == "victoria")
    t_load = time.perf_counter() - t0
    algo = args.slam_algorithm
    if algo == "ekf":
        from pfslam.slam.ekf_slam import EKFSLAM

        prune = bool(args.prune or kind == "victoria")
        slam = EKFSLAM(unknown_association=unknown, association=args.association, prune=prune)
        runner = slam.run
    else:
        from pfslam.slam.fastslam import FastSLAM

        if args.particles < 1:
            raise InputError(f"--particles: expected a number >= 1, found {args.particles}")
        if args.existence_hit < 1:
            raise InputError(f"--existence-hit: expected a number >= 1, found {args.existence_hit}")
        extra = {}
        if args.new_landmark is not None:
            if not 0.0 < args.new_landmark < 1.0:
                raise InputError(f"--new-landmark: expected a quantile in (0, 1), found {args.new_landmark}")
            extra["new_landmark"] = args.new_landmark
        slam = FastSLAM(
            version=1 if algo == "fastslam1" else 2,
            n_particles=args.particles,
            unknown_association=unknown,
            existence_hit=args.existence_hit,
            **extra,
        )

        def runner(lg, progress=None):
            return slam.run(lg, np.random.default_rng(args.seed), progress=progress)

    bar = progress(total=log.n_steps, desc=algo, quiet=args.quiet, unit="step")
    try:
        result = runner(log, progress=bar)
    finally:
        bar.close()
    t_run = time.perf_counter() - t0 - t_load
    if result.stats.get("interrupted"):
        log = log.slice_steps(result.times.shape[0])
    write_tum(out / "trajectory.tum", result.odom_times, result.trajectory)
    LandmarkMap(result.landmarks, result.landmark_ids, result.landmark_covs).save_csv(out / "landmarks.csv")
    results = _evaluate(log, result, kind)
    _plot(out / "slam.png", log, result, results, title=f"{algo} on {log.name}")
    duration = float(log.odom_times[-1] - log.odom_times[0]) if log.odom_times.size > 1 else 0.0
    write_summary(
        out,
        {
            "inputs": {"dataset": str(args.dataset), "path": str(path), "kind": kind, "robot": args.robot},
            "algorithm": algo,
            "seed": args.seed,
            "parameters": {**asdict(slam.config), "unknown_association": unknown},
            "front_end": {k: v for k, v in log.meta.items() if k != "gps"},
            "steps": int(log.n_steps),
            "observations": int(log.n_observations),
            "landmarks": int(result.landmarks.shape[0]),
            "landmarks_seen_5_times": int(np.sum(result.landmark_seen >= 5)),
            "stats": {k: v for k, v in result.stats.items() if k not in ("nis", "nis_dof")},
            "results": results,
            "timings": {
                "load_s": t_load,
                "slam_s": t_run,
                "per_step_ms": 1e3 * t_run / max(log.n_steps, 1),
                "log_duration_s": duration,
                "real_time_factor": duration / t_run if t_run > 0 else None,
                "total_s": time.perf_counter() - t0,
            },
        },
    )
    if not args.quiet:
        msg = f"{algo}: {log.n_steps} steps, {result.landmarks.shape[0]} landmarks in {t_run:.1f} s"
        if "trajectory" in results:
            msg += f"; ATE {results['trajectory']['ate_rmse']:.3f} m"
        if "landmarks" in results:
            msg += f", landmark RMSE {results['landmarks']['rmse']:.3f} m"
        if "gps" in results:
            msg += f"; GPS RMS {results['gps']['rms']:.2f} m ({results['gps']['dropouts']} dropouts)"
        print(msg + f" -> {out}")
    if result.stats.get("interrupted"):
        print("pfslam: interrupted; wrote what was done", file=sys.stderr)
        return 130
    return 0


def _evaluate(log, result, kind: str) -> dict:
    from pfslam.slam.frontends.evaluation import gps_error, landmark_error, trajectory_error

    out: dict = {}
    if log.gt_times is not None and log.gt_poses is not None and log.gt_times.size:
        try:
            te = trajectory_error(result.odom_times, result.trajectory, log.gt_times, log.gt_poses)
        except ValueError:
            te = None
        if te is not None:
            out["trajectory"] = {"alignment": "first pose", **te.summary()}
            if log.gt_landmarks is not None:
                le = landmark_error(
                    result.landmarks,
                    log.gt_landmarks,
                    transform=te.transform,
                    ids=result.landmark_ids,
                    truth_ids=log.gt_landmark_ids,
                )
                out["landmarks"] = le.summary()
    gps = log.meta.get("gps")
    if gps is not None and len(gps):
        ge = gps_error(result.odom_times, result.trajectory, gps[:, 0], gps[:, 1:])
        out["gps"] = ge.summary()
    return out


def _plot(path: Path, log, result, results: dict, *, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pfslam.geometry import compose, transform_points

    fig, ax = plt.subplots(figsize=(8, 7))
    T = np.zeros(3)
    if "trajectory" in results:
        T = np.asarray(results["trajectory"]["transform"])
    elif "gps" in results:
        T = np.asarray(results["gps"]["transform"])
    tr = compose(T, result.trajectory)
    lm = transform_points(T, result.landmarks) if result.landmarks.size else result.landmarks
    if log.gt_poses is not None:
        ax.plot(log.gt_poses[:, 0], log.gt_poses[:, 1], "-", color="0.6", lw=1.0, label="ground truth")
    gps = log.meta.get("gps")
    if gps is not None and len(gps):
        ax.plot(gps[:, 1], gps[:, 2], ".", color="tab:green", ms=2, label="GPS")
    ax.plot(tr[:, 0], tr[:, 1], "-", color="tab:blue", lw=0.8, label="estimate")
    if log.gt_landmarks is not None:
        g = log.gt_landmarks
        ax.plot(g[:, 0], g[:, 1], "ks", mfc="none", ms=7, label="true landmarks")
    if lm.size:
        ax.plot(lm[:, 0], lm[:, 1], "r+", ms=6, label="estimated landmarks")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
