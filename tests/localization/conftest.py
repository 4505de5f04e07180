"""A small asymmetric simulated world, a drive through it, scans and odometry (shared by the tests).

Walls run through cell centres of the 5 cm grid (coordinates ``k * 0.05 + 0.025``), so the
rasterized map has no half-cell offset and the true poses are the ground truth of the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from pfslam.geometry import wrap_angle
from pfslam.localization import MapView
from pfslam.maps import OccupancyGrid
from pfslam.sim import Lidar, World, sample_odometry
from pfslam.types import LaserScan

RES = 0.05
C = 0.025  # put walls through cell centres


def _box(x0, y0, x1, y1):
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


def make_world() -> World:
    walls = (
        _box(0, 0, 12, 8)
        + [[4, 0, 4, 5.5], [8.5, 4, 8.5, 8], [5, 6.5, 6.5, 7.5], [8.5, 0, 8.5, 1.5]]
        + _box(1.5, 1.5, 2.5, 2.2)
        + _box(9.5, 5.0, 10.5, 6.5)
        + _box(5.5, 1.0, 6.0, 2.5)
        + _box(0.5, 6.8, 0.9, 7.5)
    )
    w = np.asarray(walls, dtype=np.float64) + C
    boundary = np.array([[0, 0], [12, 0], [12, 8], [0, 8]], dtype=np.float64) + C
    return World(walls=w, boundary=boundary, name="test-L")


def make_path(step: float = 0.1) -> np.ndarray:
    """True poses ``(T, 3)`` along a polyline through the three rooms, heading along the path."""
    wp = np.array(
        [
            [1.0, 4.0],
            [2.0, 6.4],
            [5.0, 6.0],
            [7.0, 4.2],
            [7.2, 2.0],
            [9.5, 2.5],
            [10.8, 3.5],
            [11.2, 7.0],
            [9.2, 7.3],
        ]
    )
    pts = [wp[0]]
    for a, b in zip(wp[:-1], wp[1:], strict=True):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / step)))
        for i in range(1, n + 1):
            pts.append(a + (b - a) * i / n)
    p = np.array(pts)
    d = np.diff(p, axis=0)
    th = np.arctan2(d[:, 1], d[:, 0])
    th = np.concatenate([th, th[-1:]])
    return np.c_[p, wrap_angle(th)]


@dataclass
class Scenario:
    world: World
    grid: OccupancyGrid
    view: MapView
    true: np.ndarray
    odom: np.ndarray
    scans: list[LaserScan]
    lidar: Lidar


def make_scenario(
    seed: int = 7,
    *,
    alpha=(0.01, 0.001, 0.01, 0.001),
    n_beams: int = 180,
    fov: float = 2 * math.pi,
    p_rand: float = 0.02,
    p_dropout: float = 0.02,
) -> Scenario:
    rng = np.random.default_rng(seed)
    world = make_world()
    occ, origin = world.rasterize(RES)
    free, _ = world.free_mask(RES)
    grid = OccupancyGrid.from_occupancy(occ, RES, origin, free=free)
    true = make_path()
    odom = sample_odometry(true, alpha, rng)
    lidar = Lidar(
        world, n_beams=n_beams, fov=fov, max_range=10.0, sigma=0.02, p_rand=p_rand, p_dropout=p_dropout
    )
    R = lidar.scan_many(true, np.arange(len(true)) * 0.2, rng)
    scans = [
        LaserScan(
            timestamp=0.2 * i,
            ranges=R[i].copy(),
            angles=lidar.angles,
            max_range=10.0,
            laser_pose=odom[i].copy(),
            odom_pose=odom[i].copy(),
            line=i + 1,
        )
        for i in range(len(true))
    ]
    return Scenario(world, grid, MapView.from_grid(grid), true, odom, scans, lidar)


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return make_scenario()
