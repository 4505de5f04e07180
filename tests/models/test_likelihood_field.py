"""Likelihood-field model (Thrun et al. sec. 6.4): known answers on a tiny grid, reference
implementation, policies, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.geometry import compose
from pfslam.models.likelihood_field import LikelihoodField, LikelihoodFieldModel, subsample_beams

RES = 0.5
ORIGIN = np.array([-1.0, -2.0])
H, W = 10, 12


def brute_distance(occupied, res):
    """Distance (m) from every cell centre to the nearest occupied cell centre."""
    iy, ix = np.nonzero(occupied)
    yy, xx = np.mgrid[0 : occupied.shape[0], 0 : occupied.shape[1]]
    if iy.size == 0:
        return np.full(occupied.shape, np.inf)
    d = np.hypot(xx[..., None] - ix, yy[..., None] - iy).min(axis=-1)
    return d * res


def tiny_field():
    occ = np.zeros((H, W), dtype=bool)
    occ[4, 6] = True  # one occupied cell: ix = 6, iy = 4
    return occ, brute_distance(occ, RES)


def centre(ix, iy):
    return ORIGIN + (np.array([ix, iy]) + 0.5) * RES


MODEL = LikelihoodFieldModel(z_hit=0.9, z_rand=0.1, sigma_hit=0.2, max_range=8.0)


def per_beam(d, model=MODEL):
    return math.log(
        model.z_hit * math.exp(-0.5 * (d / model.sigma_hit) ** 2) / (model.sigma_hit * math.sqrt(2 * math.pi))
        + model.z_rand / model.max_range
    )


def test_known_answers_on_a_tiny_grid():
    _, dist = tiny_field()
    field = MODEL.precompute(dist, origin=ORIGIN, resolution=RES)
    assert field.log_p.shape == (H, W) and field.log_p.dtype == np.float32
    x, y = centre(2, 4)  # (0.25, 0.25)
    pose = np.array([[x, y, 0.0]])
    floor = math.log(0.1 / 8.0)
    assert field.floor == pytest.approx(floor)
    cases = [
        (0.0, 2.0, 0.0),  # straight ahead to cell (6, 4): the obstacle itself
        (np.pi / 2, 1.0, RES * math.hypot(4, 2)),  # up to cell (2, 6)
        (np.pi, 0.5, RES * 5),  # back to cell (1, 4)
        (0.0, 1.0, RES * 2),  # cell (4, 4)
    ]
    for a, z, d in cases:
        ll = MODEL.log_likelihood(field, pose, [z], [a])
        assert ll[0] == pytest.approx(per_beam(d), abs=1e-5), (a, z)  # float32 table
    # end points outside the grid: the z_rand floor
    assert MODEL.log_likelihood(field, pose, [7.0], [np.pi / 2])[0] == pytest.approx(floor)
    assert MODEL.log_likelihood(field, pose, [1.5], [np.pi])[0] == pytest.approx(floor)  # x < x0
    # all beams together: the sum; max-range, NaN and negative readings skipped
    z = [c[1] for c in cases] + [8.0, 9.0, np.inf, np.nan, -1.0]
    a = [c[0] for c in cases] + [0.0] * 5
    total = sum(per_beam(c[2]) for c in cases)
    assert MODEL.log_likelihood(field, pose, z, a)[0] == pytest.approx(total, abs=1e-4)
    uni = LikelihoodFieldModel(z_hit=0.9, z_rand=0.1, sigma_hit=0.2, max_range=8.0, max_policy="uniform")
    assert uni.log_likelihood(field, pose, z, a)[0] == pytest.approx(total + 3 * floor, abs=1e-4)


def test_rotated_pose_and_laser_offset():
    _, dist = tiny_field()
    field = MODEL.precompute(dist, origin=ORIGIN, resolution=RES)
    # from cell (6, 1) facing +y, 1.5 m ahead is the obstacle cell (6, 4)
    x, y = centre(6, 1)
    assert MODEL.log_likelihood(field, [[x, y, np.pi / 2]], [1.5], [0.0])[0] == pytest.approx(
        per_beam(0.0), abs=1e-5
    )
    # a laser mounted 0.5 m ahead of a robot facing +y
    off = np.array([0.5, 0.0, 0.0])
    robot = np.array([[x, y - 0.5, np.pi / 2]])
    assert MODEL.log_likelihood(field, robot, [1.5], [0.0], laser_offset=off)[0] == pytest.approx(
        per_beam(0.0), abs=1e-5
    )
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-1, 5, (30, 2)), rng.uniform(-np.pi, np.pi, 30)])
    z, a = rng.uniform(0, 3, 20), np.linspace(-1.5, 1.5, 20)
    off = np.array([0.1, -0.05, 0.2])
    assert np.allclose(
        MODEL.log_likelihood(field, poses, z, a, laser_offset=off),
        MODEL.log_likelihood(field, compose(poses, off), z, a),
    )


def reference(model, dist, origin, res, poses, z, angles):
    """Table 6.3 written directly, in float64, beam by beam."""
    out = np.zeros(len(poses))
    for i, (x, y, t) in enumerate(poses):
        for zk, ak in zip(z, angles, strict=True):
            if not zk >= 0 or zk >= model.max_range:
                continue
            ex, ey = x + zk * math.cos(t + ak), y + zk * math.sin(t + ak)
            ix, iy = math.floor((ex - origin[0]) / res), math.floor((ey - origin[1]) / res)
            if 0 <= ix < dist.shape[1] and 0 <= iy < dist.shape[0]:
                out[i] += per_beam(dist[iy, ix], model)
            else:
                out[i] += math.log(model.z_rand / model.max_range)
    return out


def test_kernel_matches_reference_on_random_map():
    rng = np.random.default_rng(1)
    occ = rng.random((30, 40)) < 0.05
    origin = np.array([-3.0, 2.0])
    dist = brute_distance(occ, 0.25)
    model = LikelihoodFieldModel(z_hit=0.8, z_rand=0.2, sigma_hit=0.3, max_range=5.0)
    field = model.precompute(dist, origin=origin, resolution=0.25)
    poses = np.column_stack([rng.uniform(-4, 8, 200), rng.uniform(1, 10, 200), rng.uniform(-4, 4, 200)])
    angles = np.linspace(-np.pi, np.pi, 37)
    z = rng.uniform(0, 6, 37)
    z[3] = np.nan
    got = model.log_likelihood(field, poses, z, angles)
    ref = reference(model, dist, origin, 0.25, poses, z, angles)
    assert np.allclose(got, ref, atol=1e-4 * len(z))


def test_grid_objects_are_accepted():
    class Grid:  # duck-typed OccupancyGrid: distance_field(), origin, resolution
        origin = ORIGIN
        resolution = RES

        def distance_field(self):
            return tiny_field()[1]

    field = MODEL.precompute(Grid())
    pose = np.array([[*centre(2, 4), 0.0]])
    assert np.array_equal(field.log_p, MODEL.precompute(tiny_field()[1], origin=ORIGIN, resolution=RES).log_p)
    assert np.allclose(
        MODEL.log_likelihood(Grid(), pose, [2.0], [0.0]), MODEL.log_likelihood(field, pose, [2.0], [0.0])
    )
    # a map without obstacles scores every end point at the floor
    empty = MODEL.precompute(np.full((3, 3), np.inf), origin=(0, 0), resolution=1.0)
    assert np.allclose(empty.log_p, empty.floor)


def test_validation():
    with pytest.raises(ValueError, match="max_policy"):
        LikelihoodFieldModel(max_range=5.0, max_policy="drop")
    with pytest.raises(ValueError, match="sigma_hit"):
        LikelihoodFieldModel(max_range=5.0, sigma_hit=0.0)
    with pytest.raises(ValueError, match="both be 0"):
        LikelihoodFieldModel(max_range=5.0, z_hit=0.0, z_rand=0.0)
    with pytest.raises(ValueError, match="origin"):
        MODEL.precompute(np.zeros((3, 3)))
    field = MODEL.precompute(np.zeros((3, 3)), origin=(0, 0), resolution=1.0)
    assert isinstance(field, LikelihoodField)
    with pytest.raises(ValueError, match="poses"):
        MODEL.log_likelihood(field, np.zeros(3), [1.0], [0.0])
    with pytest.raises(ValueError, match="angles"):
        MODEL.log_likelihood(field, np.zeros((1, 3)), [1.0, 2.0], [0.0])


def test_subsample_beams():
    a = np.linspace(-1, 1, 181)
    r = np.arange(2 * 181, dtype=float).reshape(2, 181)
    rs, as_ = subsample_beams(r, a, 19)
    assert rs.shape == (2, 19) and as_.shape == (19,)
    assert as_[0] == -1 and as_[-1] == 1
    assert np.allclose(np.diff(as_), as_[1] - as_[0])  # 180 / 18 = 10 beams apart
    assert np.array_equal(rs[1], r[1, ::10])
    full_r, full_a = subsample_beams(r[0], a, 500)
    assert np.array_equal(full_a, a) and np.array_equal(full_r, r[0])
    with pytest.raises(ValueError):
        subsample_beams(r[:, :5], a, 3)


def test_with_an_occupancy_grid():
    """The table of a real grid equals the one of the brute-force distance field; known answer."""
    from pfslam.maps import OccupancyGrid

    occ, dist = tiny_field()
    grid = OccupancyGrid.from_occupancy(occ, RES, ORIGIN)
    field = MODEL.precompute(grid)
    assert np.allclose(field.log_p, MODEL.precompute(dist, origin=ORIGIN, resolution=RES).log_p, atol=1e-6)
    assert np.allclose(field.origin, ORIGIN) and field.resolution == RES
    pose = np.array([[*centre(2, 4), 0.0]])
    assert MODEL.log_likelihood(grid, pose, [2.0, 1.0], [0.0, np.pi / 2])[0] == pytest.approx(
        per_beam(0.0) + per_beam(RES * math.hypot(4, 2)), abs=1e-4
    )
