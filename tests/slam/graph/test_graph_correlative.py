"""Tests of the correlative scan matcher (branch and bound) of pfslam.slam.graph.correlative."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.geometry import inverse, transform_points
from pfslam.slam.graph.correlative import _bnb, _bnb_multi, build_lookup_table, correlative_match


def _room(rng, n=400):
    """Points on the walls of an L-shaped room with a pillar: no symmetry."""
    segs = [
        ((0, 0), (8, 0)),
        ((8, 0), (8, 3)),
        ((8, 3), (3, 3)),
        ((3, 3), (3, 6)),
        ((3, 6), (0, 6)),
        ((0, 6), (0, 0)),
    ]
    pts = []
    for a, b in segs:
        t = rng.uniform(0, 1, n // len(segs))[:, None]
        pts.append(np.asarray(a) + t * (np.asarray(b) - np.asarray(a)))
    ang = rng.uniform(0, 2 * np.pi, 40)
    pts.append(np.column_stack([5 + 0.3 * np.cos(ang), 1.5 + 0.3 * np.sin(ang)]))
    return np.concatenate(pts)


def test_recovers_known_pose(rng):
    """A scan (the room's points seen from pose T) is placed at T to within one cell and one angle step,
    from a guess 0.8 m and 0.15 rad off; the score of the true pose is near 1."""
    world = _room(rng)
    T = np.array([2.0, 1.5, 0.4])
    scan = transform_points(inverse(T), world[rng.choice(world.shape[0], 200, replace=False)])
    table = build_lookup_table(world, resolution=0.05, sigma=0.05, step=8, margin=1.0)
    m = correlative_match(table, scan, T + np.array([0.6, -0.5, 0.15]), window_xy=1.0, window_theta=0.3)
    assert abs(m.pose[0] - T[0]) <= 0.05 + 1e-9 and abs(m.pose[1] - T[1]) <= 0.05 + 1e-9
    assert abs(m.pose[2] - T[2]) <= 0.015  # two angle steps (0.05 m / ~8 m)
    assert m.score > 0.75
    assert m.second < 0.8 * m.score  # the L-shaped room has no second mode


@pytest.mark.parametrize("step", [4, 16])
def test_branch_and_bound_equals_exhaustive(rng, step):
    """Both searches (two-level and multi-level) find the best score of scoring every pose of the
    window, and the multi-level one the best score away from it (the second mode) too."""
    world = _room(rng)
    table = build_lookup_table(world, resolution=0.1, sigma=0.1, step=step, margin=1.0)
    scan = transform_points(inverse(np.array([3.0, 2.0, -0.2])), world[::5])
    A = 9
    th = -0.2 + 0.02 * np.arange(-4, 5)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    wx = c * scan[:, 0] - s * scan[:, 1] + 3.3
    wy = s * scan[:, 0] + c * scan[:, 1] + 1.8
    ix = np.floor((wx - table.origin[0]) / 0.1).astype(np.int64)
    iy = np.floor((wy - table.origin[1]) / 0.1).astype(np.int64)
    H, W = table.fine.shape
    scores = np.zeros((A, 19, 19))
    for a in range(A):
        for tx in range(-9, 10):
            for ty in range(-9, 10):
                x, y = ix[a] + tx, iy[a] + ty
                ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
                scores[a, tx + 9, ty + 9] = float(table.fine[y[ok], x[ok]].astype(np.float64).sum())
    best, ba, bx, by, _, _ = _bnb(table.fine, table.coarse, step, ix, iy, -9, 9, -9, 9, 5, 2)
    assert best == pytest.approx(scores.max(), rel=1e-9)
    best, ba, bx, by, second, _ = _bnb_multi(table.pyramid, ix, iy, -9, 9, -9, 9, 5, 2, 0.0)
    assert best == pytest.approx(scores.max(), rel=1e-9)
    aa, xx, yy = np.meshgrid(np.arange(A), np.arange(-9, 10), np.arange(-9, 10), indexing="ij")
    near = (np.abs(aa - ba) <= 2) & ((xx - bx) ** 2 + (yy - by) ** 2 <= 25)
    assert second == pytest.approx(scores[~near].max(), rel=1e-9)
    # with a floor: the same second mode when above it, else 0
    ratio = scores[~near].max() / best
    assert _bnb_multi(table.pyramid, ix, iy, -9, 9, -9, 9, 5, 2, ratio - 0.01)[4] == pytest.approx(second)
    assert _bnb_multi(table.pyramid, ix, iy, -9, 9, -9, 9, 5, 2, ratio + 0.01)[4] == 0.0


def test_corridor_is_ambiguous(rng):
    """Two long parallel walls: the pose along the corridor is not determined, so a second mode 1 m away
    scores about as high as the best (ratio > 0.9) -- the refiner's uniqueness test rejects it."""
    x = np.linspace(-10, 10, 1001)  # walls 2 cm apart: a continuous table along them
    world = np.concatenate(
        [np.column_stack([x, np.full(x.size, -1.0)]), np.column_stack([x, np.full(x.size, 1.0)])]
    )
    xs = rng.uniform(-4, 4, 200)
    scan_world = np.column_stack([xs, np.where(np.arange(200) % 2, 1.0, -1.0)])
    scan = scan_world - np.array([0.3, 0.0])
    table = build_lookup_table(world, resolution=0.05, sigma=0.05, margin=1.0)
    m = correlative_match(
        table, scan, np.array([0.0, 0.1, 0.0]), window_xy=2.0, window_theta=0.1, unique_distance=1.0
    )
    assert m.second > 0.9 * m.score


def test_bad_inputs():
    with pytest.raises(ValueError):
        build_lookup_table(np.zeros((0, 2)), resolution=0.05, sigma=0.05)
    t = build_lookup_table(np.zeros((3, 2)), resolution=0.05, sigma=0.05)
    with pytest.raises(ValueError):
        correlative_match(t, np.zeros((3, 3)), np.zeros(3), window_xy=1, window_theta=0.1)
    with pytest.raises(ValueError):
        correlative_match(t, np.zeros((3, 2)), np.zeros(2), window_xy=1, window_theta=0.1)
