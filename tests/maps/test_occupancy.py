"""Occupancy grid: geometry, masks, scan insertion (Table 9.1/9.2), growth, distance field."""

import math

import numpy as np
import pytest

from pfslam.maps import OccupancyGrid, cast_rays
from pfslam.maps.occupancy import GROW_CHUNK, MAP_L_FREE, MAP_L_OCC


def segment_cells(grid, x, y, theta, length):
    """Brute force: cells whose box the open segment from (x, y), 0 < t < length, passes through."""
    H, W = grid.shape
    res = grid.resolution
    dx, dy = math.cos(theta), math.sin(theta)
    cells = set()
    for iy in range(H):
        for ix in range(W):
            bx0 = grid.origin[0] + ix * res
            by0 = grid.origin[1] + iy * res
            with np.errstate(divide="ignore", invalid="ignore"):
                tx = sorted(((bx0 - x) / dx, (bx0 + res - x) / dx))
                ty = sorted(((by0 - y) / dy, (by0 + res - y) / dy))
            tin, tout = max(tx[0], ty[0], 0.0), min(tx[1], ty[1], length)
            if tin < tout:
                cells.add((ix, iy))
    return cells


def cells_of(mask):
    iy, ix = np.nonzero(mask)
    return set(zip(ix.tolist(), iy.tolist()))


# -- construction and geometry ----------------------------------------------------------------


def test_empty_and_geometry():
    g = OccupancyGrid.empty(2.0, 1.0, 0.1)
    assert g.shape == (10, 20) and g.log_odds.dtype == np.float32
    assert np.allclose(g.origin, [-1.0, -0.5]) and g.origin.dtype == np.float64
    assert g.width_m == pytest.approx(2.0) and g.height_m == pytest.approx(1.0)
    assert g.bounds == pytest.approx((-1.0, -0.5, 1.0, 0.5))
    assert g.unknown_mask().all()
    g2 = OccupancyGrid.empty(1.01, 0.3, 0.25, origin=(5.0, -2.0))
    assert g2.shape == (2, 5) and np.array_equal(g2.origin, [5.0, -2.0])  # rounded up to whole cells


def test_world_cell_conversions():
    g = OccupancyGrid(np.zeros((4, 6)), 0.5, (-1.0, 2.0))
    assert np.array_equal(g.world_to_cell([[-1.0, 2.0], [-0.51, 2.49], [1.99, 3.99], [-1.01, 2.0]]),
                          [[0, 0], [0, 0], [5, 3], [-1, 0]])
    assert np.allclose(g.cell_to_world([[0, 0], [5, 3]]), [[-0.75, 2.25], [1.75, 3.75]])
    rng = np.random.default_rng(0)
    ixy = rng.integers(-5, 10, (7, 3, 2))
    assert np.array_equal(g.world_to_cell(g.cell_to_world(ixy)), ixy)  # shape (..., 2) kept
    assert np.array_equal(g.contains([[-1.0, 2.0], [1.999, 3.999], [2.0, 3.0], [0.0, 1.99], [np.nan, 3.0]]),
                          [True, True, False, False, False])


def test_probability_and_masks():
    lo = np.array([[0.0, 0.62, 0.61, -1.42, -1.40, 5.0]], dtype=np.float32)
    g = OccupancyGrid(lo, 0.1, (0, 0))
    assert np.allclose(g.probability(), 1.0 - 1.0 / (1.0 + np.exp(lo.astype(float))))
    # logit(0.65) = 0.619..., logit(0.196) = -1.4118...
    assert g.occupied_mask().tolist() == [[False, True, False, False, False, True]]
    assert g.free_mask().tolist() == [[False, False, False, True, False, False]]
    assert g.unknown_mask().tolist() == [[True, False, False, False, False, False]]
    assert g.occupied_mask(0.5).tolist() == [[False, True, True, False, False, True]]
    with pytest.raises(ValueError, match="thresh"):
        g.occupied_mask(1.0)


def test_from_occupancy():
    occ = np.zeros((3, 4), bool)
    occ[1, 2] = True
    g = OccupancyGrid.from_occupancy(occ, 0.2, (1.0, 1.0))
    assert g.log_odds[1, 2] == MAP_L_OCC and np.all(np.delete(g.log_odds.ravel(), 6) == MAP_L_FREE)
    free = np.zeros((3, 4), bool)
    free[0, :] = True
    free[1, 2] = True  # occupied wins
    g2 = OccupancyGrid.from_occupancy(occ, 0.2, (1.0, 1.0), free=free, l_occ=2.0, l_free=-1.5)
    assert g2.log_odds[1, 2] == 2.0 and np.all(g2.log_odds[0] == -1.5) and g2.unknown_mask().sum() == 7
    assert cells_of(g2.occupied_mask()) == {(2, 1)}


def test_copy_is_independent_and_crop_keeps_world_positions():
    g = OccupancyGrid.empty(3.0, 2.0, 0.1, origin=(0.0, 0.0))
    g.log_odds[5:8, 10:12] = 1.0
    g.log_odds[9, 20] = -2.0
    c = g.copy()
    c.log_odds[:] = 0
    assert g.log_odds[5, 10] == 1.0
    cr = g.crop_to_known(2)
    assert cr.shape == (9, 15)  # rows 3..11, columns 8..22
    assert np.allclose(cr.origin, [0.8, 0.3])
    xy = g.cell_to_world(np.array([[10, 5], [20, 9], [11, 7]]))
    ij = cr.world_to_cell(xy)
    assert cr.log_odds[ij[:, 1], ij[:, 0]].tolist() == [1.0, -2.0, 1.0]
    assert g.crop_to_known(100).shape == g.shape  # margin limited by the grid
    assert OccupancyGrid.empty(1, 1, 0.1).crop_to_known().shape == (10, 10)


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros((2, 2, 2)), 0.1, (0, 0)), "log_odds"),
        ((np.zeros((2, 2)), -0.1, (0, 0)), "resolution"),
        ((np.zeros((2, 2)), 0.1, (0, 0, 0)), "origin"),
        ((np.zeros((2, 2)), 0.1, (0, np.inf)), "origin"),
    ],
)
def test_constructor_checks(args, match):
    with pytest.raises(ValueError, match=match):
        OccupancyGrid(*args)


# -- scan insertion ---------------------------------------------------------------------------


def test_single_beam_clears_exactly_the_traversed_cells_and_marks_the_endpoint():
    rng = np.random.default_rng(1)
    for _ in range(8):
        g = OccupancyGrid.empty(4.0, 3.0, 0.1, origin=(-1.0, -0.5))
        x, y = rng.uniform(0.0, 2.0), rng.uniform(0.0, 2.0)
        theta = rng.uniform(-np.pi, np.pi)
        a = rng.uniform(-1, 1)
        r = rng.uniform(0.05, 1.0)
        g.insert_scan([x, y, theta], [r], [a], 5.0, grow=False)
        end = g.world_to_cell([x + r * math.cos(theta + a), y + r * math.sin(theta + a)])
        expected_free = segment_cells(g, x, y, theta + a, r) - {tuple(end)}
        assert cells_of(g.log_odds == np.float32(0.85)) == {tuple(end)}
        assert cells_of(g.log_odds == np.float32(-0.4)) == expected_free
        assert np.count_nonzero(g.log_odds) == len(expected_free) + 1


def test_repeated_insertion_clamps_log_odds():
    g = OccupancyGrid.empty(2.0, 2.0, 0.1, origin=(0.0, 0.0))
    for _ in range(20):
        g.insert_scan([0.55, 0.55, 0.0], [1.0], [0.0], 5.0, l_min=-2.0, l_max=3.0)
    assert g.log_odds[5, 15] == 3.0  # endpoint x = 1.55
    assert np.all(g.log_odds[5, 5:15] == -2.0)
    assert g.log_odds.min() == -2.0 and g.log_odds.max() == 3.0
    # back from a clamped state: one update moves by exactly one increment
    g.insert_scan([0.55, 0.55, 0.0], [0.5], [0.0], 5.0, l_min=-2.0, l_max=3.0)
    assert g.log_odds[5, 10] == np.float32(-2.0 + 0.85)


def test_each_cell_updated_once_per_scan_and_occupied_wins():
    g = OccupancyGrid.empty(2.0, 2.0, 0.1, origin=(0.0, 0.0))
    # three beams along +x from the same pose: all pass through the cells near the laser
    g.insert_scan([0.55, 0.55, 0.0], [0.5, 0.8, 0.8], [0.0, 0.0, 1e-3], 5.0)
    assert g.log_odds[5, 5] == np.float32(-0.4)  # not -1.2
    # beam 0 ends in cell x = 1.05 (column 10); beams 1 and 2 pass through it: occupied wins
    assert g.log_odds[5, 10] == np.float32(0.85)
    assert g.log_odds[5, 13] == np.float32(0.85)


@pytest.mark.parametrize("reading", [np.nan, np.inf, 5.0, 7.0, -1.0])
def test_max_range_readings_clear_but_mark_no_obstacle(reading):
    g = OccupancyGrid.empty(8.0, 2.0, 0.1, origin=(0.0, 0.0))
    g.insert_scan([0.55, 0.55, 0.3], [reading], [0.0], 5.0, grow=False)
    assert not np.any(g.log_odds > 0)
    assert cells_of(g.log_odds < 0) == segment_cells(g, 0.55, 0.55, 0.3, 5.0)
    g2 = OccupancyGrid.empty(8.0, 2.0, 0.1, origin=(0.0, 0.0))
    g2.insert_scan([0.55, 0.55, 0.3], [reading], [0.0], 5.0, max_insert_range=2.0)
    assert cells_of(g2.log_odds < 0) == segment_cells(g2, 0.55, 0.55, 0.3, 2.0)
    g3 = OccupancyGrid.empty(8.0, 2.0, 0.1, origin=(0.0, 0.0))
    g3.insert_scan([0.55, 0.55, 0.3], [reading], [0.0], 5.0, max_insert_range=0.0)
    assert not np.any(g3.log_odds)


def test_max_insert_range_does_not_cut_readings_with_a_return():
    g = OccupancyGrid.empty(8.0, 2.0, 0.1, origin=(0.0, 0.0))
    g.insert_scan([0.55, 0.55, 0.0], [4.0], [0.0], 5.0, max_insert_range=2.0)
    assert g.log_odds[5, 45] == np.float32(0.85) and g.log_odds[5, 44] == np.float32(-0.4)


def test_growth_keeps_cells_at_their_world_positions():
    rng = np.random.default_rng(2)
    g = OccupancyGrid.empty(2.0, 2.0, 0.05, origin=(10.0, -3.0))
    g.log_odds[:] = rng.normal(size=g.shape).astype(np.float32)
    old = g.copy()
    centres = g.cell_to_world(np.stack(np.meshgrid(np.arange(40), np.arange(40)), axis=-1))
    # one beam 6 m to the left-bottom (a return), one max-range reading (clears 8 m) up
    a1, a2 = np.pi + 0.5, np.pi / 2
    g.insert_scan([11.0, -2.0, 0.0], [6.0, np.inf], [a1, a2], 8.0)
    H, W = g.shape
    assert (H - 40) % GROW_CHUNK == 0 and (W - 40) % GROW_CHUNK == 0 and H > 40 and W > 40
    shift = (old.origin - g.origin) / (0.05 * GROW_CHUNK)
    assert np.allclose(shift, np.round(shift)) and np.all(shift >= 0) and shift.max() >= 1
    # every old cell is still at its world position, changed only if a beam passed through it
    on_path = segment_cells(old, 11.0, -2.0, a1, 6.0) | segment_cells(old, 11.0, -2.0, a2, 8.0)
    expected = old.log_odds.copy()
    for ix, iy in on_path:
        expected[iy, ix] = max(float(expected[iy, ix]) - 0.4, -5.0)  # float64 sum, stored as float32
    ij = g.world_to_cell(centres)
    assert np.array_equal(g.log_odds[ij[..., 1], ij[..., 0]], expected) and len(on_path) > 40
    end = g.world_to_cell([11.0 + 6.0 * math.cos(a1), -2.0 + 6.0 * math.sin(a1)])
    assert g.log_odds[end[1], end[0]] == np.float32(0.85)
    top = g.world_to_cell([11.0, -2.0 + 7.97])
    assert g.log_odds[top[1], top[0]] == np.float32(-0.4) and g.contains([11.0, -2.0 + 8.0])
    # growth only where needed: nothing added on the right (+x) side
    assert g.bounds[2] == pytest.approx(old.bounds[2])


def test_no_growth_clips_to_the_grid():
    g = OccupancyGrid.empty(1.0, 1.0, 0.1, origin=(0.0, 0.0))
    g.insert_scan([0.55, 0.55, 0.0], [3.0], [0.0], 5.0, grow=False)
    assert g.shape == (10, 10)
    assert cells_of(g.log_odds != 0) == {(ix, 5) for ix in range(5, 10)}
    # a laser outside the grid: only the part of the beam inside is used
    g2 = OccupancyGrid.empty(1.0, 1.0, 0.1, origin=(0.0, 0.0))
    g2.insert_scan([-2.0, 0.55, 0.0], [2.75], [0.0], 5.0, grow=False)
    assert cells_of(g2.log_odds < 0) == {(ix, 5) for ix in range(7)} and g2.log_odds[5, 7] == np.float32(0.85)


def test_insert_scans_equals_one_by_one():
    rng = np.random.default_rng(4)
    occ = np.zeros((60, 80), bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    occ[20:25, 30:50] = True
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    poses = np.column_stack([rng.uniform(1, 7, 10), rng.uniform(1, 5, 10), rng.uniform(-3, 3, 10)])
    poses = poses[~occ[(poses[:, 1] / 0.1).astype(int), (poses[:, 0] / 0.1).astype(int)]]
    ranges = cast_rays(occ, (0, 0), 0.1, poses, angles, 5.0) + 1e-6  # end points just inside walls
    ranges[:, ::7] = np.nan
    a = OccupancyGrid.empty(3.0, 3.0, 0.1, origin=(2.0, 1.0))
    b = a.copy()
    for p, r in zip(poses, ranges):
        a.insert_scan(p, r, angles, 5.0)
    b.insert_scans(poses, ranges, angles, 5.0)
    assert a.shape == b.shape and np.array_equal(a.origin, b.origin)
    assert np.array_equal(a.log_odds, b.log_odds)
    # the map of this noiseless world: every cell marked occupied is a wall cell of the world
    iy, ix = np.nonzero(b.occupied_mask(0.6))
    j = np.floor(b.cell_to_world(np.column_stack([ix, iy])) / 0.1).astype(int)
    assert len(j) > 100 and occ[j[:, 1], j[:, 0]].all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(laser_pose=[0.0, 0.0]), "laser_pose"),
        (dict(ranges=np.zeros((2, 2))), "ranges"),
        (dict(angles=np.zeros(3)), "angles"),
        (dict(max_range=0.0), "max_range"),
        (dict(laser_pose=[np.nan, 0.0, 0.0]), "NaN"),
        (dict(max_insert_range=-1.0), "max_insert_range"),
        (dict(l_min=2.0, l_max=1.0), "l_min"),
        (dict(l_occ=np.nan), "l_occ"),
    ],
)
def test_insert_scan_checks(kwargs, match):
    args = dict(laser_pose=[0.0, 0.0, 0.0], ranges=np.ones(2), angles=np.zeros(2), max_range=5.0)
    args.update(kwargs)
    g = OccupancyGrid.empty(1.0, 1.0, 0.1)
    with pytest.raises(ValueError, match=match):
        g.insert_scan(**args)
    assert not g.log_odds.any()


# -- reading: distance field and ray casting ----------------------------------------------------


def test_distance_field_known_answers():
    lo = np.full((10, 12), -3.0, np.float32)
    lo[4, 5] = 3.0
    g = OccupancyGrid(lo, 0.2, (0, 0))
    d = g.distance_field()
    assert d[4, 5] == 0.0 and d[8, 8] == pytest.approx(0.2 * 5.0) and d[4, 0] == pytest.approx(1.0)
    iy, ix = np.mgrid[0:10, 0:12]
    assert np.allclose(d, 0.2 * np.hypot(iy - 4, ix - 5))
    assert np.allclose(g.distance_field(0.5), np.minimum(0.2 * np.hypot(iy - 4, ix - 5), 0.5))
    # unknown cells count as free
    lo2 = np.zeros((3, 3), np.float32)
    lo2[0, 0] = 2.0
    assert OccupancyGrid(lo2, 1.0, (0, 0)).distance_field()[2, 2] == pytest.approx(np.sqrt(8))
    assert np.all(np.isinf(OccupancyGrid.empty(1, 1, 0.5).distance_field()))
    assert np.all(OccupancyGrid.empty(1, 1, 0.5).distance_field(0.7) == 0.7)


def test_distance_field_is_cached_and_invalidated_by_updates():
    g = OccupancyGrid.empty(2.0, 2.0, 0.1, origin=(0.0, 0.0))
    g.insert_scan([0.55, 0.55, 0.0], [1.0], [0.0], 5.0)
    g.insert_scan([0.55, 0.55, 0.0], [1.0], [0.0], 5.0)
    d1 = g.distance_field()
    assert g.distance_field() is d1 and not d1.flags.writeable
    assert d1[5, 15] == 0.0 and d1[5, 5] == pytest.approx(1.0)
    g.insert_scan([0.55, 0.55, np.pi / 2], [0.5], [0.0], 5.0)
    g.insert_scan([0.55, 0.55, np.pi / 2], [0.5], [0.0], 5.0)
    d2 = g.distance_field()
    assert d2 is not d1 and d2[5, 5] == pytest.approx(0.5)
    g.log_odds[5, 6] = 5.0
    assert g.distance_field()[5, 5] == pytest.approx(0.5)  # in-place edit: stale until invalidate()
    g.invalidate()
    assert g.distance_field()[5, 5] == pytest.approx(0.1)


def test_cast_is_cast_rays_on_the_occupied_mask():
    rng = np.random.default_rng(8)
    lo = rng.normal(0, 2, (40, 50)).astype(np.float32)
    g = OccupancyGrid(lo, 0.1, (-2.0, 1.0))
    poses = np.column_stack([rng.uniform(-2, 3, 20), rng.uniform(1, 5, 20), rng.uniform(-3, 3, 20)])
    angles = np.linspace(-1, 1, 9)
    for th in (0.65, 0.9):
        want = cast_rays(g.occupied_mask(th), g.origin, g.resolution, poses, angles, 3.0)
        assert np.array_equal(g.cast(poses, angles, 3.0, thresh=th), want)
    g.log_odds[:] = -1.0
    g.invalidate()
    assert np.all(g.cast(poses, angles, 3.0) == 3.0)


def test_growth_refuses_absurd_extents():
    g = OccupancyGrid.empty(1.0, 1.0, 0.05)
    with pytest.raises(ValueError, match="exceed"):
        g.insert_scan([5000.0, 5000.0, 0.0], [1.0], [0.0], 5.0)
    assert g.shape == (20, 20) and not g.log_odds.any()


def reference_insert(lo, origin, res, pose, ranges, angles, max_range, l_occ=0.85, l_free=-0.4, l_min=-5.0,
                     l_max=5.0):
    """The documented semantics, by brute force over all cells (slab test per beam, as segment_cells):
    end cells of returns get ``l_occ``, the other cells the beams pass through ``l_free``, each cell
    once per scan; max-range readings clear ``max_range``."""
    H, W = lo.shape
    x0 = origin[0] + np.arange(W) * res
    y0 = origin[1] + np.arange(H) * res
    X0, Y0 = np.meshgrid(x0, y0)
    occ = np.zeros((H, W), bool)
    free = np.zeros((H, W), bool)
    for r, a in zip(ranges, angles):
        hit = 0.0 <= r < max_range
        length = r if hit else max_range
        th = pose[2] + a
        dx, dy = math.cos(th), math.sin(th)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.sort(np.stack([(X0 - pose[0]) / dx, (X0 + res - pose[0]) / dx]), axis=0)
            ty = np.sort(np.stack([(Y0 - pose[1]) / dy, (Y0 + res - pose[1]) / dy]), axis=0)
        tin = np.maximum(np.maximum(tx[0], ty[0]), 0.0)
        tout = np.minimum(np.minimum(tx[1], ty[1]), length)
        free |= tin < tout
        if hit:
            ex, ey = pose[0] + r * dx, pose[1] + r * dy
            ix, iy = math.floor((ex - origin[0]) / res), math.floor((ey - origin[1]) / res)
            if 0 <= ix < W and 0 <= iy < H:
                occ[iy, ix] = True
    out = lo.astype(np.float64)
    out[occ] += l_occ
    out[free & ~occ] += l_free
    return np.clip(out, l_min, l_max).astype(np.float32)


def test_many_scans_match_the_reference_across_stamp_wraparound():
    # more than 255 scans (the per-scan marks wrap round), one by one and in one batch
    rng = np.random.default_rng(6)
    g = OccupancyGrid.empty(2.0, 1.5, 0.1, origin=(0.0, 0.0))
    b = g.copy()
    ref = g.log_odds.copy()
    S, B = 300, 6
    poses = np.column_stack([rng.uniform(0.2, 1.8, S), rng.uniform(0.2, 1.3, S), rng.uniform(-4, 4, S)])
    ranges = rng.uniform(0.0, 1.2, (S, B))
    ranges[rng.random((S, B)) < 0.2] = np.inf
    angles = rng.uniform(-np.pi, np.pi, B)
    for p, r in zip(poses, ranges):
        g.insert_scan(p, r, angles, 1.0, grow=False)
        ref = reference_insert(ref, g.origin, 0.1, p, r, angles, 1.0)
    b.insert_scans(poses, ranges, angles, 1.0, grow=False)
    assert np.array_equal(g.log_odds, ref) and np.array_equal(b.log_odds, ref)
    assert ref.min() == -5.0 and len(np.unique(ref)) > 10  # clamped, and many histories


def test_growing_grid_matches_the_reference_on_its_final_extent():
    rng = np.random.default_rng(7)
    g = OccupancyGrid.empty(1.0, 1.0, 0.02, origin=(0.0, 0.0))  # grows by 64 cells = 1.28 m
    S, B = 40, 5
    poses = np.column_stack([rng.uniform(0.1, 0.9, S), rng.uniform(0.1, 0.9, S), rng.uniform(-4, 4, S)])
    ranges = rng.uniform(0.0, 3.0, (S, B))
    ranges[rng.random((S, B)) < 0.2] = np.nan
    angles = rng.uniform(-np.pi, np.pi, B)
    shapes = set()
    for p, r in zip(poses, ranges):
        g.insert_scan(p, r, angles, 2.5)
        shapes.add(g.shape)
    assert len(shapes) > 2  # grew several times
    ref = np.zeros(g.shape, np.float32)
    for p, r in zip(poses, ranges):
        ref = reference_insert(ref, g.origin, 0.02, p, r, angles, 2.5)
    assert np.array_equal(g.log_odds, ref)


def test_changed_parameters_and_angles_take_effect():
    # parameters and beam directions are remembered between calls; any change must be seen
    g = OccupancyGrid.empty(2.0, 2.0, 0.1, origin=(0.0, 0.0))
    angles = np.array([0.0])
    g.insert_scan([0.55, 0.55, 0.0], [0.5], angles, 5.0)
    assert g.log_odds[5, 10] == np.float32(0.85)
    g.insert_scan([0.55, 0.55, 0.0], [0.5], angles, 5.0, l_occ=2.0)
    assert g.log_odds[5, 10] == np.float32(2.85)
    angles[0] = np.pi / 2  # same array, changed in place: the beam now goes up
    g.insert_scan([0.55, 0.55, 0.0], [0.5], angles, 5.0)
    assert g.log_odds[10, 5] == np.float32(0.85) and g.log_odds[5, 10] == np.float32(2.85)
    with pytest.raises(ValueError, match="NaN"):
        g.insert_scan([0.55, 0.55, 0.0], [0.5], [np.nan], 5.0)
    with pytest.raises(ValueError, match="l_occ"):
        g.insert_scan([0.55, 0.55, 0.0], [0.5], angles, 5.0, l_occ=np.inf)
