"""MRCLAM: what FastSLAM 2.0 reaches with help it does not get in the real runs (a diagnostic, not a method).

Two experiments for BENCHMARKS.md (landmark SLAM, session 11), each against the same filter on the same
log and seeds:

* ``--calibrate``: the measurements are corrected by a per-robot sensor calibration **fitted on the Vicon
  ground truth** (camera offset ``cx, cy`` from the Vicon centre, range scale and offset, bearing
  offset; robust least squares on the residuals of the measurements seen from the true poses at the
  surveyed landmarks; dataset 1's swapped subjects 11 and 17 left out of the fit).  That is calibration
  on ground truth, so it is never applied in the real runs; it bounds what a calibration could give.
* ``--particles N``: the same runs with more particles (the issue's figure is at 100).

Usage::

    python benchmarks/mrclam_ceiling.py --calibrate --seeds 0 1 2 [--robots 6:1 1:4 ...]
    python benchmarks/mrclam_ceiling.py --particles 1000 --seeds 0 1 2

Prints one line per robot (ATE RMSE after the first-pose alignment, per seed, and the mean) and the
median of the per-robot means.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

DATASETS = {"6": "mrclam6", "1": "mrclam1-50hz", "2": "mrclam2-50hz"}


def fit_calibration(log) -> np.ndarray:
    """``(cx, cy, range_scale, range_offset, bearing_offset)`` fitted on the log's ground truth."""
    from scipy.optimize import least_squares

    from pfslam.slam.frontends.base import interpolate_poses

    step_of = np.repeat(np.arange(log.n_steps), np.diff(log.obs_offsets))
    tz = log.times[step_of]
    truth = dict(zip(log.gt_landmark_ids.tolist(), log.gt_landmarks, strict=True))
    ok = (tz >= log.gt_times[0]) & (tz <= log.gt_times[-1])
    ok &= np.array([i in truth and i not in (11, 17) for i in log.ids.tolist()])
    pose = interpolate_poses(tz[ok], log.gt_times, log.gt_poses)
    lm = np.array([truth[i] for i in log.ids[ok].tolist()])
    z = log.z[ok]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    dx, dy = lm[:, 0] - pose[:, 0], lm[:, 1] - pose[:, 1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy

    def residuals(q):
        cx, cy, scale, off, boff = q
        ux, uy = lx - cx, ly - cy
        r = z[:, 0] - (scale * np.hypot(ux, uy) + off)
        b = np.angle(np.exp(1j * (z[:, 1] - np.arctan2(uy, ux) - boff)))
        return np.r_[r / 0.1, b / 0.01]

    lo, hi = [-0.3, -0.3, 0.8, -0.5, -0.1], [0.3, 0.3, 1.2, 0.5, 0.1]
    return least_squares(residuals, np.array([0.0, 0.0, 1.0, 0.0, 0.0]), loss="soft_l1", bounds=(lo, hi)).x


def calibrated(z: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Measurements ``(K, 2)`` of the camera corrected into range-bearing from the robot centre."""
    cx, cy, scale, off, boff = q
    r = (z[:, 0] - off) / scale
    b = z[:, 1] - boff
    px, py = cx + r * np.cos(b), cy + r * np.sin(b)
    return np.c_[np.hypot(px, py), np.arctan2(py, px)]


def ate(log, particles: int, seed: int) -> float:
    from pfslam.slam.fastslam import FastSLAM
    from pfslam.slam.frontends.evaluation import trajectory_error

    res = FastSLAM(version=2, n_particles=particles).run(log, np.random.default_rng(seed))
    err = trajectory_error(res.odom_times, res.trajectory, log.gt_times, log.gt_poses)
    return float(err.summary()["ate_rmse"])


def main(argv: list[str] | None = None) -> int:
    from pfslam.datasets import registry
    from pfslam.slam.frontends.mrclam import mrclam_log

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calibrate", action="store_true", help="compare with the Vicon-fitted calibration")
    ap.add_argument("--particles", type=int, default=None, help="compare with this many particles")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--robots", nargs="+", default=[f"{d}:{r}" for d in "612" for r in range(1, 6)],
                    help="DATASET:ROBOT, dataset 6, 1 or 2")  # fmt: skip
    ap.add_argument("--data", default=None, help="data root (default: $PFSLAM_DATA or ../shared/datasets)")
    a = ap.parse_args(argv)
    if not a.calibrate and a.particles is None:
        ap.error("give --calibrate or --particles N")
    base_means, alt_means = [], []
    for item in a.robots:
        ds, robot = item.split(":")
        log = mrclam_log(registry.dataset_paths(DATASETS[ds], a.data)["main"], int(robot))
        base = [ate(log, 100, s) for s in a.seeds]
        extra = ""
        if a.calibrate:
            q = fit_calibration(log)
            log.z[:] = calibrated(log.z, q)
            cx, cy, scale, off, boff = q
            extra = (
                f"calibration cx {cx:.3f} cy {cy:.3f} scale {scale:.3f} offset {off:.3f} bearing {boff:.4f}; "
            )
            alt = [ate(log, 100, s) for s in a.seeds]
        else:
            alt = [ate(log, a.particles, s) for s in a.seeds]
        base_means.append(np.mean(base))
        alt_means.append(np.mean(alt))
        label = "calibrated" if a.calibrate else f"{a.particles} particles"
        print(f"{DATASETS[ds]} robot {robot}: {extra}100 particles "
              + " / ".join(f"{v:.3f}" for v in base) + f" (mean {np.mean(base):.3f}); {label} "
              + " / ".join(f"{v:.3f}" for v in alt) + f" (mean {np.mean(alt):.3f})", flush=True)  # fmt: skip
    label = "calibrated" if a.calibrate else f"{a.particles} particles"
    print(f"median of the per-robot means: 100 particles {np.median(base_means):.3f} m, "
          f"{label} {np.median(alt_means):.3f} m")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
