"""Benchmarks of the maps layer: ray casting and scan insertion on an office-like grid.

``run()`` returns a dict of figures; ``python benchmarks/bench_maps.py`` prints them.  The world
(about 40 m x 30 m, 0.05 m cells: rooms along two corridors, walls 15 cm thick, 1 m doors,
some furniture) is built here so that the benchmark does not depend on the simulator.

Figures (all on one core):

* ``cast_rays_per_s``: :func:`pfslam.maps.cast_rays` with a prebuilt free-rectangle index
  (:func:`pfslam.maps.raycast.free_rectangle_index`), 360 beams from each of 2,000 random free
  poses, 30 m max range (``cast_rays_per_s_square_index``: with :func:`pfslam.maps.free_square_index`;
  ``cast_rays_per_s_no_index``: cell-by-cell walk; ``index_build_s`` / ``square_index_build_s``:
  cost of the indexes).
* ``insert_scans_per_s``: :meth:`OccupancyGrid.insert_scan` of 360-beam scans (ranges up to
  30 m, cast in the office from random free poses) one call per scan into a 40 m x 30 m grid;
  ``insert_scans_per_s_growing``: the same starting from a 10 m x 10 m grid that grows;
  ``insert_scans_per_s_uniform_0_30m``: a stress case with every range uniform in [0, 30) m.
* ``sim_office_*``: the same two figures in the simulator's office (:func:`sim_office`).

Each figure is the best of several repeats (wall clock); the ``_cpu`` figures divide by the
thread's CPU time instead, which other processes on a shared machine disturb less.
"""

from __future__ import annotations

import time

import numpy as np

from pfslam.maps import OccupancyGrid, cast_rays, free_square_index
from pfslam.maps.raycast import free_rectangle_index


def office_world(resolution: float = 0.05, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An office floor: ``occupied (H, W)`` bool and ``origin (2,)``.

    40 m x 30 m; corridors at y in [7, 9] and [21, 23] joined by one at x in [19, 21]; rooms 5 m
    wide (some 10 m) on both sides with 1 m doors; 40 boxes of furniture 0.3 m - 1.5 m.
    """
    W_m, H_m = 40.0, 30.0
    nx, ny = round(W_m / resolution), round(H_m / resolution)
    occ = np.zeros((ny, nx), bool)
    t = 0.15

    def box(x0, y0, x1, y1, value):
        i0, i1 = int(np.floor(x0 / resolution)), int(np.ceil(x1 / resolution))
        j0, j1 = int(np.floor(y0 / resolution)), int(np.ceil(y1 / resolution))
        occ[max(j0, 0) : min(j1, ny), max(i0, 0) : min(i1, nx)] = value

    box(0, 0, W_m, t, True)
    box(0, H_m - t, W_m, H_m, True)
    box(0, 0, t, H_m, True)
    box(W_m - t, 0, W_m, H_m, True)
    for yc in (7.0, 9.0, 15.0, 21.0, 23.0):
        box(0, yc - t / 2, W_m, yc + t / 2, True)
    for (y0, y1), door_y in (((0, 7), 7.0), ((9, 15), 9.0), ((15, 21), 21.0), ((23, 30), 23.0)):
        for k, xs in enumerate(np.arange(5.0, W_m, 5.0)):
            if (k + y0) % 3 != 2:
                box(xs - t / 2, y0, xs + t / 2, y1, True)
        for xd in np.arange(1.5, W_m, 5.0):
            box(xd, door_y - 0.2, xd + 1.0, door_y + 0.2, False)
    box(19, 9 - 0.2, 21, 21 + 0.2, False)
    box(19 - t / 2, 9, 19 + t / 2, 21, True)
    box(21 - t / 2, 9, 21 + t / 2, 21, True)
    box(19 - 0.2, 11.5, 19 + 0.2, 12.5, False)
    box(21 - 0.2, 17.5, 21 + 0.2, 18.5, False)
    rng = np.random.default_rng(seed)
    for _ in range(40):
        cx, cy = rng.uniform(1, W_m - 1), rng.uniform(1, H_m - 1)
        w, h = rng.uniform(0.3, 1.5, 2)
        box(cx, cy, cx + w, cy + h, True)
    return occ, np.zeros(2)


def free_poses(occupied: np.ndarray, origin: np.ndarray, resolution: float, n: int,
               rng: np.random.Generator) -> np.ndarray:
    """``n`` poses ``(n, 3)`` uniformly in free cells, with uniform headings."""
    free = np.argwhere(~occupied)
    cells = free[rng.integers(0, len(free), n)]
    xy = origin + (cells[:, ::-1] + rng.random((n, 2))) * resolution
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


def _best(f, repeats: int, cpu: list | None = None) -> float:
    """Best wall-clock time of ``repeats`` calls; the best thread CPU time is appended to ``cpu``."""
    best = best_cpu = np.inf
    for _ in range(repeats):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.thread_time() - c0)
    if cpu is not None:
        cpu.append(best_cpu)
    return best


def run(repeats: int = 5) -> dict:
    """Measure the figures listed in the module docstring; returns them as a dict."""
    res, max_range = 0.05, 30.0
    occ, origin = office_world(res)
    rng = np.random.default_rng(1)
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)

    # ray casting
    poses = free_poses(occ, origin, res, 2000, rng)
    n_rays = poses.shape[0] * angles.size
    index = free_rectangle_index(occ)  # also compiles
    square = free_square_index(occ)
    cast_rays(occ, origin, res, poses[:4], angles, max_range, index=index)
    cast_rays(occ, origin, res, poses[:4], angles, max_range)
    t_index = _best(lambda: free_rectangle_index(occ), repeats)
    t_square_index = _best(lambda: free_square_index(occ), repeats)
    cpu: list = []
    t_cast = _best(lambda: cast_rays(occ, origin, res, poses, angles, max_range, index=index), repeats, cpu)
    t_square = _best(lambda: cast_rays(occ, origin, res, poses, angles, max_range, index=square), repeats)
    few = poses[:200]
    t_plain = _best(lambda: cast_rays(occ, origin, res, few, angles, max_range), repeats)
    ranges = cast_rays(occ, origin, res, poses, angles, max_range, index=index)

    # scan insertion: scans simulated in the office, one call per scan
    n_scans = 1000
    scan_poses = poses[:n_scans]
    scans = ranges[:n_scans] + rng.normal(0.0, 0.01, (n_scans, angles.size))
    scans[ranges[:n_scans] >= max_range] = max_range

    def insert(grid):
        for k in range(n_scans):
            grid.insert_scan(scan_poses[k], scans[k], angles, max_range)

    warm = OccupancyGrid.empty(4.0, 4.0, res)
    warm.insert_scan(scan_poses[0], scans[0], angles, max_range)  # compile
    t_insert = _best(lambda: insert(OccupancyGrid.empty(40.0, 30.0, res, origin=origin)), repeats, cpu)
    t_grow = _best(lambda: insert(OccupancyGrid.empty(10.0, 10.0, res, origin=(15.0, 10.0))), repeats)
    # stress case, not an office: every beam uniformly long in [0, 30) m (about 5x the office's cells)
    long_scans = rng.uniform(0.0, max_range, (200, angles.size))

    def insert_long(grid):
        for k in range(200):
            grid.insert_scan(scan_poses[k], long_scans[k], angles, max_range)

    t_long = _best(lambda: insert_long(OccupancyGrid.empty(70.0, 70.0, res, origin=(-15.0, -20.0))), 2)

    sim = sim_office(repeats)
    return {
        **sim,
        "grid_cells": [int(occ.shape[0]), int(occ.shape[1])],
        "resolution_m": res,
        "max_range_m": max_range,
        "mean_range_m": float(ranges.mean()),
        "cast_rays_per_s": n_rays / t_cast,
        "cast_rays_per_s_cpu": n_rays / cpu[0],
        "cast_rays_per_s_square_index": n_rays / t_square,
        "cast_rays_per_s_no_index": few.shape[0] * angles.size / t_plain,
        "index_build_s": t_index,
        "square_index_build_s": t_square_index,
        "insert_scans_per_s": n_scans / t_insert,
        "insert_scans_per_s_cpu": n_scans / cpu[1],
        "insert_scans_per_s_growing": n_scans / t_grow,
        "insert_scans_per_s_uniform_0_30m": 200 / t_long,
        "beams_per_scan": int(angles.size),
    }


def sim_office(repeats: int = 5) -> dict:
    """The same two figures in the simulator's office (``pfslam.sim.make_office(0).to_grid(0.05)``,
    40 m x 30 m plus a 1 m margin): rays cast from the laser poses of a simulated run (one loop,
    1,941 poses, 360 beams, 30 m) with a free-rectangle index (``_square_index``: free-square
    index), and that run's own 360-beam scans (30 m max range, about 1% max-range readings that
    clear 30 m and grow the grid) inserted one call per scan into a grid starting at the world's
    extent.  ``_cpu`` figures divide by the thread's CPU time."""
    from pfslam.geometry import compose
    from pfslam.sim import make_office, simulate

    res, max_range = 0.05, 30.0
    world = make_office(0)
    grid = world.to_grid(res)
    occ = grid.occupied_mask()
    result = simulate(0, world=world, n_loops=1)
    scans = result.scans
    angles = scans[0].angles
    poses = compose(result.true_poses, result.laser_offset)
    index = free_rectangle_index(occ)
    square = free_square_index(occ)
    org = grid.origin
    cast_rays(occ, org, res, poses[:4], angles, max_range, index=index)
    cpu: list = []
    t_cast = _best(lambda: cast_rays(occ, org, res, poses, angles, max_range, index=index), repeats, cpu)
    t_square = _best(lambda: cast_rays(occ, org, res, poses, angles, max_range, index=square), repeats)
    ranges = cast_rays(occ, org, res, poses, angles, max_range, index=index)
    n = min(1000, len(scans))

    def insert(g):
        for k in range(n):
            g.insert_scan(poses[k], scans[k].ranges, angles, max_range)

    b = grid.bounds
    t_ins = _best(lambda: insert(OccupancyGrid.empty(b[2] - b[0], b[3] - b[1], res, origin=b[:2])), repeats,
                  cpu)
    n_rays = poses.shape[0] * angles.size
    return {
        "sim_office_cast_rays_per_s": n_rays / t_cast,
        "sim_office_cast_rays_per_s_cpu": n_rays / cpu[0],
        "sim_office_cast_rays_per_s_square_index": n_rays / t_square,
        "sim_office_mean_range_m": float(ranges.mean()),
        "sim_office_insert_scans_per_s": n / t_ins,
        "sim_office_insert_scans_per_s_cpu": n / cpu[1],
        "sim_office_scans": n,
    }


if __name__ == "__main__":
    for key, value in run().items():
        if isinstance(value, float):
            print(f"{key:34s} {value:,.4g}")
        else:
            print(f"{key:34s} {value}")
