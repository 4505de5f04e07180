"""Tests of pfslam.sim.world: generators, rasterization, reachability, sampling, files."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import label

from pfslam.sim.robot import GridPlanner
from pfslam.sim.world import World, load_world, make_landmark_world, make_office, point_segment_distance


def _components_of_free_space(world: World, resolution: float = 0.05) -> tuple[int, int]:
    """(number of 4-connected free components, number of free cells not connected to the start)."""
    free, origin = world.free_mask(resolution)
    labels, n = label(free)  # default structure: 4-connectivity
    ix, iy = np.floor((world.start[:2] - origin) / resolution).astype(int)
    assert free[iy, ix], "start must be in free space"
    return n, int(np.count_nonzero(free & (labels != labels[iy, ix])))


def test_office_is_deterministic_and_seeded():
    a, b, c = make_office(7), make_office(7), make_office(8)
    assert np.array_equal(a.walls, b.walls)
    assert len(a.solids) == len(b.solids) and all(np.array_equal(p, q) for p, q in zip(a.solids, b.solids))
    assert np.array_equal(a.rooms, b.rooms) and np.array_equal(a.start, b.start)
    assert a.walls.shape != c.walls.shape or not np.array_equal(a.walls, c.walls)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_office_all_free_space_reachable_from_start(seed):
    world = make_office(seed)
    n, unreachable = _components_of_free_space(world)
    assert unreachable == 0 and n == 1
    # rooms off corridors, with clutter, and three loops
    assert world.rooms.shape[0] >= 15
    assert len(world.solids) >= 5
    assert len(world.loops) == 3
    # every room centre and loop corner is reachable by a robot of radius 0.25 (+0.15 margin)
    planner = GridPlanner(world, clearance=0.4)
    lab, _ = label(planner.valid)
    pts = np.concatenate([world.rooms, *world.loops], axis=0)
    cells = [planner.cell(p) for p in pts]
    start = planner.cell(world.start[:2])
    assert all(lab[c] == lab[start] for c in cells)
    # and those points really are in free space, not snapped from inside a wall
    assert world.distance_to_walls(pts).min() > 0.5


def test_reachability_check_detects_an_enclosed_room():
    # negative control for the flood fill: a closed box inside an open room is a second component
    outer = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
    box = np.array([[4, 4], [6, 4], [6, 6], [4, 6]], dtype=float)
    edges = lambda p: np.concatenate([p, np.roll(p, -1, axis=0)], axis=1)  # noqa: E731
    world = World(walls=np.concatenate([edges(outer), edges(box)]), boundary=outer, start=[1.0, 1.0, 0.0])
    n, unreachable = _components_of_free_space(world)
    assert n == 2
    inner_cells = (2.0 / 0.05 - 1) ** 2  # cells strictly inside the box, walls excluded
    assert abs(unreachable - inner_cells) <= 4 * 40
    # with a door (gap) in the box it is connected again
    door = np.array([[4, 4, 4.8, 4], [5.8, 4, 6, 4]], dtype=float)
    walls = np.concatenate([edges(outer), door, edges(box)[1:]])
    n, unreachable = _components_of_free_space(World(walls=walls, boundary=outer, start=[1.0, 1.0, 0.0]))
    assert (n, unreachable) == (1, 0)


def test_rasterize_axis_aligned_wall_marks_exactly_its_row():
    world = World(walls=np.array([[0.02, 0.52, 0.98, 0.52]]), boundary=None)
    occ, origin = world.rasterize(resolution=0.1, margin=0.0)
    assert np.allclose(origin, [0.0, 0.5])
    iy, ix = np.nonzero(occ)
    assert np.all(iy == 0)  # floor((0.52 - 0.5) / 0.1) = 0
    assert ix.tolist() == list(range(10))  # x from 0.02 to 0.98: cells 0..9


def test_rasterize_diagonal_wall_is_a_4_connected_supercover():
    seg = np.array([[0.13, 0.27, 3.91, 2.04]])
    world = World(walls=seg)
    res = 0.1
    occ, origin = world.rasterize(resolution=res, margin=0.5)
    # every point of the segment lies in a marked cell
    t = np.linspace(0, 1, 20001)[:, None]
    pts = seg[0, :2] + t * (seg[0, 2:] - seg[0, :2])
    ix, iy = np.floor((pts - origin) / res).astype(int).T
    assert occ[iy, ix].all()
    # and every marked cell is touched by the segment (its centre within half a diagonal)
    cy, cx = np.nonzero(occ)
    centres = origin + (np.stack([cx, cy], axis=1) + 0.5) * res
    assert point_segment_distance(centres, seg).max() <= res * np.sqrt(0.5) + 1e-12
    # 4-connected chain: as many cells as axis steps + 1
    n_steps = abs(ix[-1] - ix[0]) + abs(iy[-1] - iy[0])
    assert occ.sum() == n_steps + 1


def test_rasterize_fills_solids():
    box = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])
    boundary = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
    world = World(
        walls=np.concatenate([box, np.roll(box, -1, axis=0)], axis=1), solids=(box,), boundary=boundary
    )
    occ, origin = world.rasterize(resolution=0.05, margin=1.0)
    ix, iy = np.floor((np.array([1.5, 1.5]) - origin) / 0.05).astype(int)
    assert occ[iy, ix]
    # the filled area is the box: 1 m^2 = 400 cells, plus the boundary cells (at most 4 * 21 more)
    assert 400 <= occ.sum() <= 400 + 4 * 21
    assert world.inside(np.array([[1.5, 1.5], [0.5, 0.5], [3.5, 0.5]])).tolist() == [False, True, False]


def test_bounds_distance_and_validation():
    world = make_landmark_world(0, n_landmarks=5, size=(12.0, 9.0))
    assert np.allclose(world.bounds, [0, 0, 12, 9])
    d = world.distance_to_walls(np.array([[6.0, 2.0], [1.0, 4.5], [-3.0, -4.0]]))
    assert np.allclose(d, [2.0, 1.0, 5.0])
    with pytest.raises(ValueError, match="walls"):
        World(walls=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="start"):
        World(walls=np.zeros((1, 4)), start=[0.0, 0.0])
    with pytest.raises(ValueError, match="at least"):
        make_office(0, width=10.0)


def test_free_space_sampler_respects_clearance_and_is_uniform():
    world = make_landmark_world(3, n_landmarks=0, size=10.0)
    sampler = world.free_space_sampler(clearance=1.0)
    pts = sampler(np.random.default_rng(0), 20000)
    assert pts.shape == (20000, 2)
    assert world.distance_to_walls(pts).min() >= 1.0
    # uniform on [1, 9]^2 (up to one cell): mean 5, variance 8^2 / 12 per axis; 5 sigma bounds
    assert np.allclose(pts.mean(axis=0), 5.0, atol=5 * np.sqrt(64 / 12 / 20000))
    assert np.allclose(pts.var(axis=0), 64 / 12, rtol=0.05)
    again = world.free_space_sampler(clearance=1.0)(np.random.default_rng(0), 20000)
    assert np.array_equal(pts, again)


def test_landmark_world():
    w = make_landmark_world(5, n_landmarks=30, size=20.0, n_walls=3, min_separation=1.5)
    assert w.landmarks.shape == (30, 2)
    d = np.hypot(*(w.landmarks[:, None] - w.landmarks[None]).transpose(2, 0, 1))
    assert d[~np.eye(30, dtype=bool)].min() >= 1.5
    assert w.walls.shape[0] == 4 + 3
    assert w.distance_to_walls(w.landmarks).min() >= 0.3
    assert np.all(w.inside(w.landmarks))
    # the driving loop keeps 1.5 m from the free-standing walls
    loop_pts = np.concatenate(
        [np.linspace(a, b, 50) for a, b in zip(w.loops[0], np.roll(w.loops[0], -1, axis=0))]
    )
    assert point_segment_distance(loop_pts, w.walls[4:]).min() >= 1.5 - 1e-9
    assert np.array_equal(
        w.landmarks, make_landmark_world(5, 30, 20.0, n_walls=3, min_separation=1.5).landmarks
    )


def test_office_landmarks_and_save_load(tmp_path):
    w = make_office(4, n_landmarks=12)
    assert w.landmarks.shape == (12, 2) and w.distance_to_walls(w.landmarks).min() >= 0.3
    p = w.save(tmp_path / "w.npz")
    v = load_world(p)
    assert np.array_equal(v.walls, w.walls) and np.array_equal(v.landmarks, w.landmarks)
    assert len(v.solids) == len(w.solids) and all(np.array_equal(a, b) for a, b in zip(v.solids, w.solids))
    assert len(v.loops) == 3 and np.array_equal(v.start, w.start) and v.name == w.name


def test_to_grid_matches_rasterization():
    maps = pytest.importorskip("pfslam.maps")
    world = make_office(0)
    grid = world.to_grid(resolution=0.1)
    assert isinstance(grid, maps.OccupancyGrid)
    occ, origin = world.rasterize(resolution=0.1)
    free, _ = world.free_mask(resolution=0.1)
    assert np.array_equal(np.asarray(grid.occupied_mask()), occ)
    assert np.allclose(grid.origin, origin) and grid.resolution == 0.1
    lo = np.asarray(grid.log_odds)
    assert np.all(lo[occ] > 0) and np.all(lo[free] < 0)
    assert np.all(lo[~occ & ~free] == 0)  # outside the building: unknown
    assert lo[0, 0] == 0 and (~occ & ~free).sum() > 0
    # a point in a corridor maps to a free cell, one on a wall to an occupied cell
    ix, iy = grid.world_to_cell(np.array([world.start[:2], world.walls[0, :2] + [0.3, 0.0]])).T
    assert not occ[iy[0], ix[0]] and occ[iy[1], ix[1]]


def test_rasterized_walls_never_let_a_grid_ray_pass_a_wall():
    # every cell a wall touches is occupied, so a ray cast in the grid stops at or before the
    # exact wall distance (never after), and mostly within a cell of it
    raycast = pytest.importorskip("pfslam.maps.raycast")
    from pfslam.sim.sensors import cast_segments

    world = make_office(1)
    occ, origin = world.rasterize(resolution=0.05)
    xy = world.free_space_sampler(clearance=0.3)(np.random.default_rng(0), 40)
    poses = np.column_stack([xy, np.random.default_rng(1).uniform(-np.pi, np.pi, 40)])
    angles = np.linspace(-np.pi, np.pi, 180, endpoint=False)
    exact = np.minimum(cast_segments(poses, angles, world.walls), 30.0)
    grid = raycast.cast_rays(occ, origin, 0.05, poses, angles, 30.0)
    assert np.all(grid <= exact + 1e-9)
    assert np.mean(exact - grid < 2 * 0.05) > 0.9
