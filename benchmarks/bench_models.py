"""Benchmark of the models layer: motion sampling and range-finder scoring.

``run() -> dict`` reports, in milliseconds, the best of several repeats after a warm-up call (numba
compilation / cache loading), on one core (the kernels are single-threaded):

* ``odometry_sample_1e6_ms``: :meth:`OdometryMotionModel.sample` of 10^6 particles, i.e. drawing
  the 3 x 10^6 standard normals *and* moving the particles (one kernel, block by block);
  ``odometry_normals_1e6_ms`` is the same draw on its own (:func:`pfslam.models.motion.fast_standard_normal`,
  3 x 10^6 values; ``numpy_normals_3e6_ms``: ``rng.standard_normal`` for comparison) and
  ``odometry_kernel_1e6_ms`` the move with given normals (:meth:`~OdometryMotionModel.apply_noise`).
  Target: sampling <= 20 ms.  ``odometry_sample_1e6_cpu_ms`` divides by the thread's CPU time.
* ``velocity_sample_1e6_ms``: the same for the velocity model.
* ``likelihood_field_5000x60_ms``: :meth:`LikelihoodFieldModel.log_likelihood` of 5,000 particles
  x 60 beams against a precomputed table of a 20 m x 20 m map at 5 cm.
* ``beam_score_2000x60_ms``: :meth:`BeamModel.log_likelihood` of 2,000 x 60 given expected ranges;
  ``beam_grid_2000x60_ms``: :meth:`BeamModel.log_likelihood_grid` including the ray casting, when
  ``pfslam.maps.OccupancyGrid`` is available (else ``None``).

Run ``python benchmarks/bench_models.py`` to print the results.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.ndimage import distance_transform_edt

from pfslam.models import BeamModel, LikelihoodFieldModel, OdometryMotionModel, VelocityMotionModel
from pfslam.models.motion import fast_standard_normal

RES = 0.05
SIZE = 400  # cells: 20 m x 20 m


def _best_of(fn, repeats: int, cpu: list | None = None) -> float:
    best = best_cpu = np.inf
    for _ in range(repeats):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.thread_time() - c0)
    if cpu is not None:
        cpu.append(best_cpu)
    return best


def _occupied() -> np.ndarray:
    """A square room with a few boxes, ``[iy, ix]``."""
    occ = np.zeros((SIZE, SIZE), dtype=bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    for iy, ix, h, w in [(60, 80, 40, 30), (200, 250, 20, 80), (300, 60, 50, 50), (120, 300, 60, 20)]:
        occ[iy : iy + h, ix : ix + w] = True
    return occ


def _grid(occ: np.ndarray):
    """A ``pfslam.maps.OccupancyGrid`` of ``occ`` if the maps layer is available, else None."""
    try:
        from pfslam.maps import OccupancyGrid
    except ImportError:
        return None
    return OccupancyGrid.from_occupancy(occ, RES, np.zeros(2))


def run(repeats: int = 7, seed: int = 0) -> dict:
    """Time the models (see the module docstring).

    Parameters
    ----------
    repeats : int
        Timed repeats; the best is reported.
    seed : int

    Returns
    -------
    dict
        Figures in milliseconds, plus ``odometry_target_ms`` and ``odometry_ok``.
    """
    rng = np.random.default_rng(seed)
    out: dict = {"repeats": repeats}

    # -- motion, N = 10^6
    n = 1_000_000
    poses = np.column_stack([rng.uniform(0, 20, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    odo = OdometryMotionModel((0.05, 0.01, 0.02, 0.01))
    u = (np.array([1.0, 2.0, 0.3]), np.array([1.2, 2.1, 0.4]))
    noise = rng.standard_normal((3, n))
    odo.sample(poses, u, rng)  # warm-up
    odo.apply_noise(poses, u, noise)
    fast_standard_normal(rng, (n, 3))
    cpu: list = []
    out["odometry_sample_1e6_ms"] = 1e3 * _best_of(lambda: odo.sample(poses, u, rng), repeats, cpu)
    out["odometry_sample_1e6_cpu_ms"] = 1e3 * cpu[0]
    out["odometry_normals_1e6_ms"] = 1e3 * _best_of(lambda: fast_standard_normal(rng, (n, 3)), repeats)
    out["numpy_normals_3e6_ms"] = 1e3 * _best_of(lambda: rng.standard_normal((3, n)), repeats)
    out["odometry_kernel_1e6_ms"] = 1e3 * _best_of(lambda: odo.apply_noise(poses, u, noise), repeats)
    vel = VelocityMotionModel((0.05, 0.01, 0.02, 0.05, 0.01, 0.01))
    vel.sample(poses, (0.5, 0.2), 0.1, rng)
    out["velocity_sample_1e6_ms"] = 1e3 * _best_of(lambda: vel.sample(poses, (0.5, 0.2), 0.1, rng), repeats)

    # -- range finders, 60 beams over 180 degrees
    occ = _occupied()
    free = np.argwhere(~occ[10:-10, 10:-10]) + 10
    angles = np.linspace(-np.pi / 2, np.pi / 2, 60)
    max_range = 8.0

    def particles(k):
        cells = free[rng.integers(0, len(free), k)]
        return np.column_stack([(cells[:, ::-1] + 0.5) * RES, rng.uniform(-np.pi, np.pi, k)])

    lf = LikelihoodFieldModel(max_range=max_range)
    field = lf.precompute(distance_transform_edt(~occ) * RES, origin=np.zeros(2), resolution=RES)
    p5k = particles(5000)
    z = rng.uniform(0.2, max_range, 60)
    z[::10] = max_range
    lf.log_likelihood(field, p5k, z, angles)
    out["likelihood_field_5000x60_ms"] = 1e3 * _best_of(
        lambda: lf.log_likelihood(field, p5k, z, angles), repeats
    )

    beam = BeamModel(max_range=max_range)
    p2k = particles(2000)
    expected = rng.uniform(0.2, max_range, (2000, 60))
    beam.log_likelihood(expected, z)
    out["beam_score_2000x60_ms"] = 1e3 * _best_of(lambda: beam.log_likelihood(expected, z), repeats)
    grid = _grid(occ)
    if grid is not None:
        beam.log_likelihood_grid(grid, p2k, z, angles)  # also builds the grid's ray-casting index
        out["beam_grid_2000x60_ms"] = 1e3 * _best_of(
            lambda: beam.log_likelihood_grid(grid, p2k, z, angles), max(2, repeats // 2)
        )
    else:
        out["beam_grid_2000x60_ms"] = None

    out["odometry_target_ms"] = 20.0
    out["odometry_ok"] = out["odometry_sample_1e6_ms"] <= 20.0
    return out


if __name__ == "__main__":
    r = run()
    print(f"models benchmark (best of {r['repeats']}, one core), milliseconds:")
    for k, v in r.items():
        if k.endswith("_ms"):
            print(f"  {k:32s} {v if v is None else f'{v:8.2f}'}")
    ok = "ok" if r["odometry_ok"] else "ABOVE TARGET"
    print(f"odometry sampling target <= {r['odometry_target_ms']:.0f} ms: {ok}")
