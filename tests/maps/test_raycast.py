"""Ray casting: known answers, and agreement with a brute-force reference on random grids."""

import numpy as np
import pytest

from pfslam.maps import cast_rays, free_square_index
from pfslam.maps.raycast import (
    AUTO_INDEX_MIN_RAYS,
    AUTO_RECT_INDEX_MIN_RAYS,
    RECT_ASPECT,
    free_rectangle_index,
)


def reference_ranges(occ, origin, res, poses, angles, max_range):
    """Brute force, independent of any traversal: the smallest entry distance over all occupied cells.

    For each occupied cell (a box in world coordinates) the ray/box slab test gives the interval
    of ray parameters inside the box; the ray hits the box if that interval has positive length
    and does not end behind the ray origin.  The range is the first entry (0 when starting inside).
    """
    iy, ix = np.nonzero(occ)
    x0 = origin[0] + ix * res
    y0 = origin[1] + iy * res
    out = np.full((len(poses), len(angles)), float(max_range))
    for n, (px, py, th) in enumerate(poses):
        for b, a in enumerate(angles):
            dx, dy = np.cos(th + a), np.sin(th + a)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (x0 - px) / dx
                t2 = (x0 + res - px) / dx
                t3 = (y0 - py) / dy
                t4 = (y0 + res - py) / dy
            tin = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
            tout = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
            ok = (tin < tout) & (tout > 0)
            if ok.any():
                t = max(0.0, float(tin[ok].min()))
                if t < max_range:
                    out[n, b] = t
    return out


def wall_grid():
    """40 x 30 cells of 0.1 m, origin (-1, 2); a wall in column 20, i.e. x in [1.0, 1.1)."""
    occ = np.zeros((30, 40), dtype=bool)
    occ[:, 20] = True
    return occ, np.array([-1.0, 2.0]), 0.1


def test_axis_aligned_wall_known_distances():
    occ, origin, res = wall_grid()
    poses = np.array([[-0.45, 2.55, 0.0], [2.05, 3.0, 0.0], [2.05, 3.0, np.pi], [0.0, 2.33, np.pi / 2]])
    r = cast_rays(occ, origin, res, poses, np.array([0.0]), 10.0)
    # to the wall's near face x = 1.0; the second pose looks away from it and leaves the grid at
    # x = 3; the third looks back at the far face x = 1.1; the fourth runs parallel to the wall
    assert r[:, 0] == pytest.approx([1.45, 10.0, 0.95, 10.0], abs=1e-12)


def test_axis_aligned_walls_along_y():
    occ = np.zeros((30, 40), dtype=bool)
    occ[7, :] = True  # y in [0.7, 0.8)
    r = cast_rays(occ, (0.0, 0.0), 0.1, np.array([[1.23, 2.5, -np.pi / 2], [1.23, 0.1, np.pi / 2]]),
                  np.array([0.0]), 10.0)
    assert r[:, 0] == pytest.approx([1.7, 0.6], abs=1e-12)


def test_diagonal_and_beam_angles_relative_to_heading():
    occ, origin, res = wall_grid()
    # heading 0, beam +45 deg, or heading +90 deg, beam -45 deg: same world direction
    poses = np.array([[0.0, 3.5, 0.0], [0.0, 3.5, np.pi / 2]])
    r = cast_rays(occ, origin, res, poses, np.array([np.pi / 4, -np.pi / 4]), 10.0)
    assert r[0, 0] == pytest.approx(np.sqrt(2.0), abs=1e-12)
    assert r[1, 1] == pytest.approx(np.sqrt(2.0), abs=1e-12)
    # 3-4-5 triangle: direction (0.6, 0.8) from x = -0.2 reaches x = 1.0 after 2.0 m
    ang = np.arctan2(0.8, 0.6)
    r = cast_rays(occ, origin, res, [[-0.2, 2.05, ang]], [0.0], 10.0)
    assert r[0, 0] == pytest.approx(2.0, abs=1e-12)


def test_start_inside_an_obstacle_gives_zero():
    occ, origin, res = wall_grid()
    r = cast_rays(occ, origin, res, np.array([[1.05, 3.0, 0.3]]), np.linspace(-3, 3, 7), 10.0)
    assert np.all(r == 0.0)


def test_pose_outside_the_grid():
    occ, origin, res = wall_grid()
    poses = np.array([
        [-3.0, 2.55, 0.0],        # left of the grid, looking at the wall: enters at x = -1
        [-3.0, 2.55, np.pi],      # looking away
        [-3.0, 0.0, 0.0],         # below the grid's y range: the ray never enters it
        [0.5, 1.0, np.pi / 2],    # below the grid, looking up into free space: enters and leaves
        [1.05, 1.0, np.pi / 2],   # below the grid, looking up into the wall column: hits y = 2
    ])
    r = cast_rays(occ, origin, res, poses, np.array([0.0]), 10.0)
    assert r[:, 0] == pytest.approx([4.0, 10.0, 10.0, 10.0, 1.0], abs=1e-12)
    # the entry counts towards the range: out of reach when max_range is shorter than the way in
    assert cast_rays(occ, origin, res, poses[:1], [0.0], 3.9)[0, 0] == 3.9


def test_missing_everything_and_max_range():
    occ = np.zeros((50, 60), dtype=bool)
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(0, 6, 20), rng.uniform(0, 5, 20), rng.uniform(-4, 4, 20)])
    assert np.all(cast_rays(occ, (0, 0), 0.1, poses, np.linspace(-np.pi, np.pi, 33), 7.5) == 7.5)
    occ2, origin, res = wall_grid()
    # the wall at 1.45 m is beyond a 1.4 m max range
    assert cast_rays(occ2, origin, res, [[-0.45, 2.55, 0.0]], [0.0], 1.4)[0, 0] == 1.4


def test_agrees_with_brute_force_on_random_grids():
    rng = np.random.default_rng(42)
    for trial in range(6):
        H, W = rng.integers(5, 25, 2)
        occ = rng.random((H, W)) < rng.uniform(0.03, 0.3)
        res = rng.uniform(0.03, 0.5)
        origin = rng.uniform(-3, 3, 2)
        n = 12
        # poses inside and around the grid
        xy = origin + rng.uniform(-0.3, 1.3, (n, 2)) * np.array([W * res, H * res])
        poses = np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])
        angles = rng.uniform(-np.pi, np.pi, 17)
        max_range = rng.uniform(0.2, 1.5) * max(H, W) * res
        got = cast_rays(occ, origin, res, poses, angles, max_range)
        want = reference_ranges(occ, origin, res, poses, angles, max_range)
        assert np.allclose(got, want, rtol=0, atol=1e-9), trial


def test_index_gives_identical_results():
    rng = np.random.default_rng(3)
    occ = rng.random((70, 90)) < 0.02
    occ[30:40, 10:80] = True
    index = free_square_index(occ)
    poses = np.column_stack([rng.uniform(-1, 10, 300), rng.uniform(-1, 8, 300), rng.uniform(-4, 4, 300)])
    angles = rng.uniform(-np.pi, np.pi, 11)  # odd: the last beam of each pose goes alone
    plain = cast_rays(occ, (0.0, 0.0), 0.1, poses, angles, 6.0)
    assert poses.shape[0] * angles.size < AUTO_INDEX_MIN_RAYS  # walked cell by cell
    fast = cast_rays(occ, (0.0, 0.0), 0.1, poses, angles, 6.0, index=index)
    assert np.array_equal(plain, fast)
    assert np.allclose(plain[:20], reference_ranges(occ, (0.0, 0.0), 0.1, poses[:20], angles, 6.0), atol=1e-9)
    many = np.tile(poses, (AUTO_INDEX_MIN_RAYS // (300 * 11) + 1, 1))
    auto = cast_rays(occ, (0.0, 0.0), 0.1, many, angles, 6.0)  # builds the index itself
    assert np.array_equal(auto[: len(poses)], plain)


def test_long_rays_through_open_space_match_reference():
    # large free regions exercise long jumps across free squares (capped at 255 cells)
    occ = np.zeros((300, 400), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[150:153, 100:300] = True
    rng = np.random.default_rng(7)
    poses = np.column_stack([rng.uniform(1, 39, 30), rng.uniform(1, 29, 30), rng.uniform(-4, 4, 30)])
    angles = rng.uniform(-np.pi, np.pi, 8)
    got = cast_rays(occ, (0.0, 0.0), 0.1, poses, angles, 60.0, index=free_square_index(occ))
    want = reference_ranges(occ, (0.0, 0.0), 0.1, poses, angles, 60.0)
    assert np.allclose(got, want, atol=1e-9)


def brute_squares(occ, q):
    H, W = occ.shape
    sx = -1 if q & 1 else 1
    sy = -1 if q >> 1 else 1
    out = np.zeros((H, W), int)
    for iy in range(H):
        for ix in range(W):
            v = 0
            while True:
                xs = ix + sx * np.arange(v + 1)
                ys = iy + sy * np.arange(v + 1)
                if xs.min() < 0 or ys.min() < 0 or xs.max() >= W or ys.max() >= H:
                    break
                if occ[np.ix_(ys, xs)].any():
                    break
                v += 1
            out[iy, ix] = v
    return out


def test_free_square_index_known_answer():
    rng = np.random.default_rng(5)
    occ = rng.random((9, 13)) < 0.15
    index = free_square_index(occ)
    assert index.shape == (4, 9, 13) and index.dtype == np.uint8
    for q in range(4):
        assert np.array_equal(index[q], brute_squares(occ, q)), q
    # an empty 3 x 4 grid: squares limited by the grid border
    e = free_square_index(np.zeros((3, 4), bool))
    assert e[0, 0, 0] == 3 and e[0, 2, 3] == 1 and e[3, 2, 3] == 3 and e[1, 0, 3] == 3


def test_free_square_index_caps_at_255():
    index = free_square_index(np.zeros((300, 300), bool))
    assert index.max() == 255 and index[0, 0, 0] == 255 and index[0, 299, 299] == 1


def test_uint8_and_bool_grids_agree():
    occ, origin, res = wall_grid()
    poses = np.array([[0.1, 3.0, 0.2], [2.5, 3.3, 2.9]])
    a = cast_rays(occ, origin, res, poses, np.linspace(-1, 1, 5), 10.0)
    b = cast_rays(occ.astype(np.uint8) * 7, origin, res, poses, np.linspace(-1, 1, 5), 10.0)
    assert np.array_equal(a, b)


def test_empty_inputs_and_shapes():
    occ, origin, res = wall_grid()
    assert cast_rays(occ, origin, res, np.zeros((0, 3)), np.zeros(4), 5.0).shape == (0, 4)
    assert cast_rays(occ, origin, res, np.zeros((3, 3)), np.zeros(0), 5.0).shape == (3, 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(occupied=np.zeros((3, 3, 3), bool)), "occupied"),
        (dict(occupied=np.zeros((3, 3))), "dtype"),
        (dict(origin=(0.0,)), "origin"),
        (dict(resolution=0.0), "resolution"),
        (dict(resolution=np.nan), "resolution"),
        (dict(poses=np.zeros((2, 2))), "poses"),
        (dict(poses=np.array([[0.0, np.nan, 0.0]])), "poses"),
        (dict(angles=np.zeros((2, 2))), "angles"),
        (dict(angles=np.array([np.inf])), "angles"),
        (dict(max_range=-1.0), "max_range"),
        (dict(index=np.zeros((4, 2, 2), np.uint8)), "index"),
        (dict(index=np.zeros((4, 3, 3), np.int32)), "index"),
    ],
)
def test_bad_inputs_raise(kwargs, match):
    args = dict(occupied=np.zeros((3, 3), bool), origin=(0.0, 0.0), resolution=0.1,
                poses=np.zeros((1, 3)), angles=np.zeros(2), max_range=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        cast_rays(**args)


def test_rays_through_cell_corners_and_along_faces_are_identical_with_and_without_index():
    # poses on lattice points, beams along the axes and diagonals: every step is a tie between faces
    rng = np.random.default_rng(11)
    occ = rng.random((60, 80)) < 0.08
    index = free_square_index(occ)
    ij = rng.integers(1, 59, (150, 2))
    poses = np.column_stack([ij[:, 1] * 0.05, ij[:, 0] * 0.05, rng.integers(-4, 4, 150) * np.pi / 2])
    angles = np.arange(-4, 4) * np.pi / 4
    plain = cast_rays(occ, (0.0, 0.0), 0.05, poses, angles, 5.0)
    assert np.array_equal(plain, cast_rays(occ, (0.0, 0.0), 0.05, poses, angles, 5.0, index=index))
    assert np.all(plain >= 0)


def test_ray_along_a_cell_face_never_goes_back_in_time():
    # the beam runs up the face x = 16.5 (column boundary 330) with a direction of -1.8e-16 in x,
    # i.e. just inside column 329, which is occupied from y = 0.9 on: entered 0.75 m away (a jump
    # across free space rounds the crossing point to x = 330 exactly; the walk must not then
    # "enter" column 329 at t = 0)
    occ = np.zeros((40, 400), dtype=bool)
    occ[18:, 329] = True
    pose = np.array([[16.5, 0.15, -np.pi]])
    for index in (None, free_square_index(occ)):
        r = cast_rays(occ, (0.0, 0.0), 0.05, pose, [-np.pi / 2], 5.0, index=index)
        assert r[0, 0] == pytest.approx(0.75)


def brute_rects(occ, q, aspect, long_x):
    """Largest h with the free (aspect h x h) [long_x] or (h x aspect h) rectangle at the near corner."""
    H, W = occ.shape
    sx = -1 if q & 1 else 1
    sy = -1 if q >> 1 else 1
    out = np.zeros((H, W), int)
    for iy in range(H):
        for ix in range(W):
            h = 0
            while h < 255:
                w_, h_ = (aspect * (h + 1), h + 1) if long_x else (h + 1, aspect * (h + 1))
                xs = ix + sx * np.arange(w_)
                ys = iy + sy * np.arange(h_)
                inside = xs.min() >= 0 and ys.min() >= 0 and xs.max() < W and ys.max() < H
                if not inside or occ[np.ix_(ys, xs)].any():
                    break
                h += 1
            out[iy, ix] = h
    return out


def test_free_rectangle_index_known_answer():
    rng = np.random.default_rng(8)
    for trial in range(3):
        H, W = rng.integers(6, 30, 2)
        occ = rng.random((H, W)) < (0.03, 0.1, 0.25)[trial]
        index = free_rectangle_index(occ)
        assert index.shape == (12, H, W) and index.dtype == np.uint8
        assert np.array_equal(index[:4], free_square_index(occ))
        for q in range(4):
            assert np.array_equal(index[4 + q], brute_rects(occ, q, RECT_ASPECT, True)), (trial, q)
            assert np.array_equal(index[8 + q], brute_rects(occ, q, RECT_ASPECT, False)), (trial, q)
    # an empty 300 x 2000 grid: limited by the border, capped at 255
    e = free_rectangle_index(np.zeros((300, 2000), bool))
    assert e[4, 0, 0] == 255 and e[8, 0, 0] == 300 // RECT_ASPECT and e[4, 299, 0] == 1
    assert e[4, 0, 1999] == 0 and e[5, 0, 1999] == 255 and e[8, 0, 1999] == 1


def test_rectangle_index_gives_identical_results():
    # long free corridors (where the rectangles are used) with clutter, poses inside and outside,
    # on lattice points with beams along axes and diagonals (ties) and at random
    rng = np.random.default_rng(12)
    occ = np.zeros((120, 300), dtype=bool)
    occ[[0, 40, 41, 80, -1], :] = True
    occ[:, [0, -1]] = True
    occ[rng.random(occ.shape) < 0.004] = True
    occ[40:42, 100:104] = occ[80, 200:203] = False  # doors
    square, rect = free_square_index(occ), free_rectangle_index(occ)
    ij = rng.integers(-2, 300, (60, 2))
    lattice = np.column_stack([ij[:, 1] * 0.05, (ij[:, 0] % 122) * 0.05, rng.integers(-4, 4, 60) * np.pi / 4])
    free = np.column_stack([rng.uniform(-1, 16, 60), rng.uniform(-1, 7, 60), rng.uniform(-4, 4, 60)])
    for poses, angles in ((lattice, np.arange(-8, 8) * np.pi / 8), (free, rng.uniform(-np.pi, np.pi, 25))):
        plain = cast_rays(occ, (0.0, 0.0), 0.05, poses, angles, 20.0)
        assert np.array_equal(plain, cast_rays(occ, (0.0, 0.0), 0.05, poses, angles, 20.0, index=square))
        assert np.array_equal(plain, cast_rays(occ, (0.0, 0.0), 0.05, poses, angles, 20.0, index=rect))
    sub = free[:8]
    assert np.allclose(plain[:8], reference_ranges(occ, (0.0, 0.0), 0.05, sub, angles, 20.0), atol=1e-9)
    # calls large enough to build an index themselves give the same numbers
    many = np.tile(free, (AUTO_RECT_INDEX_MIN_RAYS // (60 * 25) + 1, 1))
    assert np.array_equal(cast_rays(occ, (0.0, 0.0), 0.05, many, angles, 20.0)[:60], plain)


def test_index_shape_is_checked():
    occ = np.zeros((3, 4), bool)
    for bad in (np.zeros((12, 4, 3), np.uint8), np.zeros((8, 3, 4), np.uint8), np.zeros((12, 3, 4), np.int8)):
        with pytest.raises(ValueError, match="index"):
            cast_rays(occ, (0.0, 0.0), 0.1, np.zeros((1, 3)), np.zeros(2), 1.0, index=bad)
