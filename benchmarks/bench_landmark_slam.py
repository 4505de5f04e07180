"""Benchmark of landmark SLAM: EKF SLAM updates with 500 landmarks, FastSLAM 2.0 on a whole MRCLAM log,
and the cost of resampling FastSLAM's copy-on-write maps.

``run() -> dict`` (best of several repeats after a warm-up that compiles or loads the numba cache;
wall-clock and thread CPU time, single core):

* ``ekf500_update_ms`` -- one range-bearing measurement fused into an EKF SLAM state of 500
  landmarks (``n = 1003``); ``ekf500_update5_ms`` for five at once; ``ekf500_predict_ms``.
  Target: <= 5 ms per update.
* ``fastslam2_mrclam_rtf`` -- FastSLAM 2.0, 100 particles, known association, on the whole log of
  MRCLAM dataset 1 robot 1 (1500 s): log duration / run time.  Target: >= 100.
* ``resample_cow_us`` vs ``resample_deepcopy_us`` -- replacing 100 particles' maps of 1000
  landmarks by resampling: block tables only, against copying the ``(N, L, 2)`` means,
  ``(N, L, 2, 2)`` covariances and counters.

Run ``python benchmarks/bench_landmark_slam.py`` to print the results.
"""

from __future__ import annotations

import time

import numpy as np


def _best_of(fn, repeats: int) -> tuple[float, float]:
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        c1, t1 = time.thread_time(), time.perf_counter()
        wall, cpu = min(wall, t1 - t0), min(cpu, c1 - c0)
    return wall, cpu


def _ekf(repeats: int, seed: int) -> dict:
    from pfslam.slam.ekf_slam import EKFSLAM

    rng = np.random.default_rng(seed)
    slam = EKFSLAM(outlier=None)
    st = slam.initial_state(capacity=512)
    R = np.diag([0.01, 1e-4])
    for k in range(500):
        z = np.array([rng.uniform(1.0, 30.0), rng.uniform(-np.pi, np.pi)])
        slam.add_landmark(st, z, R, k)
        slam.predict(st, np.array([0.2, 0.0, 0.01]), np.diag([1e-4, 1e-4, 1e-5]))
    out: dict = {"ekf_landmarks": st.n_landmarks, "ekf_state_dim": st.dim}

    def update(q):
        ids = rng.choice(500, q, replace=False)
        zhat = slam._geom.predict(st.mean[:3], st.mean[3 + 2 * ids[:, None] + np.arange(2)])
        z = zhat + rng.normal(0.0, [0.05, 0.005], size=zhat.shape)
        return lambda: slam.update(st, z, np.broadcast_to(R, (q, 2, 2)), ids)

    for q, key in ((1, "ekf500_update"), (5, "ekf500_update5")):
        update(q)()  # warm-up
        wall, cpu = _best_of(update(q), repeats)
        out[f"{key}_ms"] = round(1e3 * wall, 3)
        out[f"{key}_cpu_ms"] = round(1e3 * cpu, 3)
    Q = np.diag([1e-4, 1e-4, 1e-5])
    wall, cpu = _best_of(lambda: slam.predict(st, np.array([0.2, 0.0, 0.01]), Q), repeats)
    out["ekf500_predict_ms"] = round(1e3 * wall, 3)
    out["ekf500_target_ms"] = 5.0
    out["ekf500_ok"] = bool(out["ekf500_update_cpu_ms"] <= 5.0)
    return out


def _fastslam_mrclam(seed: int) -> dict:
    from pfslam.datasets.errors import DatasetNotFound
    from pfslam.datasets.registry import resolve
    from pfslam.slam.fastslam import FastSLAM
    from pfslam.slam.frontends.mrclam import mrclam_log

    try:
        log = mrclam_log(resolve("mrclam1-50hz"), 1)
    except DatasetNotFound:
        return {"fastslam2_mrclam_rtf": None}
    slam = FastSLAM(version=2, n_particles=100)
    slam.run(log.slice_steps(50), 0)  # warm-up
    t0, c0 = time.perf_counter(), time.thread_time()
    slam.run(log, np.random.default_rng(seed))
    c1, t1 = time.thread_time(), time.perf_counter()
    duration = float(log.odom_times[-1] - log.odom_times[0])
    return {
        "fastslam2_mrclam_log_s": round(duration, 1),
        "fastslam2_mrclam_steps": int(log.n_steps),
        "fastslam2_mrclam_s": round(t1 - t0, 2),
        "fastslam2_mrclam_rtf": round(duration / (t1 - t0), 1),
        "fastslam2_mrclam_cpu_rtf": round(duration / (c1 - c0), 1),
        "fastslam2_mrclam_target_rtf": 100,
        "fastslam2_mrclam_ok": bool(duration / (c1 - c0) >= 100),
    }


def _resampling(repeats: int, seed: int) -> dict:
    from pfslam.slam.fastslam import FastSLAM, resample_state

    rng = np.random.default_rng(seed)
    N, L = 100, 1000
    slam = FastSLAM(n_particles=N, block_size=8)
    st = slam.initial_state(capacity=L)
    R = np.diag([0.01, 1e-4])
    z = np.stack([rng.uniform(1, 30, L), rng.uniform(-np.pi, np.pi, L)], axis=-1)
    slam.step(st, np.zeros(3), np.zeros((3, 3)), z, np.broadcast_to(R, (L, 2, 2)), np.arange(L), rng)
    idx = np.sort(rng.integers(0, N, N))
    wall, _ = _best_of(lambda: resample_state(st, idx), repeats)
    means, covs, cnt = st.means, st.covs, st.counters
    wall_d, _ = _best_of(lambda: (means[idx].copy(), covs[idx].copy(), cnt[idx].copy()), repeats)
    return {
        "resample_particles": N,
        "resample_landmarks": L,
        "resample_cow_us": round(1e6 * wall, 1),
        "resample_deepcopy_us": round(1e6 * wall_d, 1),
    }


def run(repeats: int = 9, seed: int = 0) -> dict:
    """All figures (see the module docstring)."""
    out: dict = {}
    out.update(_ekf(repeats, seed))
    out.update(_resampling(repeats, seed))
    out.update(_fastslam_mrclam(seed))
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"| {k} | {v} |")
