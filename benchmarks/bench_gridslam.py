"""Benchmark of grid SLAM (Rao-Blackwellized PF, improved proposal): speed and accuracy.

``run() -> dict`` times :class:`pfslam.slam.gridslam.GridSLAM` with 30 particles

* on the semi-real Intel log (910 scans of 180 beams; skipped when the data root is missing):
  particle-updates per second (wall clock and thread CPU time, after a warm-up that compiles or loads
  the numba kernels), the split into scan matching / map update / resampling, and the relation error
  against the Intel relations (with the scans between updates odometry-chained, and refined);
* on a seeded simulated 40 m x 30 m office driven round 3 times (180 beams, 2 Hz): ATE against ground
  truth and against the odometry.

Targets (the issue's): >= 3000 particle-updates/s on Intel on one core; ATE <= 0.05 m in simulation.
``intel_poses_sha1`` fingerprints the seeded trajectory (odometry-chained between updates): speed work
must leave it unchanged (``550208ad364b`` on the project machine with the defaults of 14 Dec,
``occ_thresh`` 0.1 and ``searchAngle`` 0.4; ``02162f236c32`` with the earlier 0.25 and 0.25).
Peak memory on Freiburg campus is measured by ``benchmarks/gridslam_experiments.py --dataset
semi/fr-campus`` (a 4-minute run, not part of this benchmark).

Run ``python benchmarks/bench_gridslam.py`` to print the results.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np


def _intel(seed: int) -> dict:
    from pfslam.datasets import open_laser_log, read_relations, semi_real
    from pfslam.datasets.errors import DatasetNotFound
    from pfslam.eval import relation_error
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams
    from pfslam.types import LaserScan

    try:
        files = semi_real("intel")
    except (DatasetNotFound, FileNotFoundError):
        return {"intel_skipped": "data root missing"}
    scans = [r for r in open_laser_log(files.log) if isinstance(r, LaserScan)]
    rels = read_relations(files.relations)
    out: dict = {}
    for refine in (False, True):
        slam = GridSLAM(GridSLAMParams(particles=30, refine_between=refine))
        t0, c0 = time.perf_counter(), time.thread_time()
        res = slam.run(scans, np.random.default_rng(seed))
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        s = relation_error(res.timestamps, res.poses, rels).summary()
        tag = "intel_refined" if refine else "intel"
        out[f"{tag}_trans_mean_m"] = round(s["trans_mean"], 4)
        out[f"{tag}_trans_std_m"] = round(s["trans_std"], 4)
        out[f"{tag}_trans_max_m"] = round(s["trans_max"], 3)
        out[f"{tag}_rot_mean_deg"] = round(s["rot_mean_deg"], 3)
        if not refine:
            pu = res.n_updates * 30
            out["intel_updates"] = res.n_updates
            out["intel_particle_updates_per_s"] = round(pu / wall)
            out["intel_particle_updates_per_s_cpu"] = round(pu / cpu)
            for k in ("scan_matching", "map_update", "resampling", "other"):
                out[f"intel_{k}_s"] = round(res.timings[k], 2)
            out["intel_speed_target"] = 3000
            out["intel_speed_ok"] = bool(pu / wall >= 3000)
            # fingerprint of the seeded trajectory: a speed change must leave it as it is
            out["intel_poses_sha1"] = hashlib.sha1(np.ascontiguousarray(res.poses).tobytes()).hexdigest()[:12]
    return out


def _sim(seed: int) -> dict:
    from pfslam.eval import ate
    from pfslam.sim import simulate
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams

    sim = simulate(seed, n_loops=3, rate=2.0, lidar={"n_beams": 180})
    slam = GridSLAM(GridSLAMParams(particles=30))
    t0 = time.perf_counter()
    res = slam.run(sim.scans, np.random.default_rng(seed))
    wall = time.perf_counter() - t0
    a = ate(res.timestamps, res.poses, sim.timestamps, sim.true_poses).summary()
    o = ate(sim.timestamps, sim.odom_poses, sim.timestamps, sim.true_poses).summary()
    return {
        "sim_scans": res.n_scans,
        "sim_updates": res.n_updates,
        "sim_ate_rmse_m": round(a["ate_rmse"], 4),
        "sim_ate_max_m": round(a["ate_max"], 4),
        "sim_odometry_ate_rmse_m": round(o["ate_rmse"], 3),
        "sim_wall_s": round(wall, 2),
        "sim_ate_target_m": 0.05,
        "sim_ate_ok": bool(a["ate_rmse"] <= 0.05),
    }


def run(seed: int = 0) -> dict:
    """Intel speed and accuracy, simulated-office ATE (see the module docstring).

    Returns
    -------
    dict
        Flat figures (``intel_*``, ``sim_*``).
    """
    from pfslam.slam.gridslam import warmup

    out: dict = {"particles": 30, "warmup_s": round(warmup(), 2)}
    out.update(_intel(seed))
    out.update(_sim(seed))
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
