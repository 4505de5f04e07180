"""Tests of pfslam.sim.robot: A*, routes, the path-following controller, odometry noise."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.geometry import between
from pfslam.models import OdometryMotionModel
from pfslam.models.motion import decompose
from pfslam.sim.robot import GridPlanner, follow_path, plan_route, sample_odometry
from pfslam.sim.world import World, make_office


def _room(size: float = 10.0, extra: list[list[float]] | None = None) -> World:
    b = np.array([[0, 0], [size, 0], [size, size], [0, size]], dtype=float)
    walls = np.concatenate([b, np.roll(b, -1, axis=0)], axis=1)
    if extra:
        walls = np.concatenate([walls, np.asarray(extra, dtype=float)])
    return World(walls=walls, boundary=b, start=[1.0, 1.0, 0.0])


def test_astar_straight_line_in_open_space():
    planner = GridPlanner(_room(), clearance=0.3, resolution=0.1, comfort_weight=0.0)
    path = planner.plan([2.05, 5.05], [8.05, 5.05])
    assert np.allclose(path[0], [2.05, 5.05]) and np.allclose(path[-1], [8.05, 5.05])
    assert np.allclose(path[:, 1], 5.05)  # the shortest path is the straight row of cells
    assert len(path) == 61


def test_astar_goes_round_a_wall_and_keeps_clearance():
    world = _room(extra=[[5.0, 0.0, 5.0, 8.0]])  # a wall from the bottom, gap of 2 m at the top
    for weight in (0.0, 3.0):
        planner = GridPlanner(world, clearance=0.4, resolution=0.05, comfort_weight=weight)
        path = planner.plan([2.0, 2.0], [8.0, 2.0])
        assert path[:, 1].max() > 8.4  # over the top of the wall
        assert world.distance_to_walls(path).min() >= 0.4
    # without the wall-distance cost the path is a shortest 8-connected one: at least the taut
    # string round the wall's end (8.4 = 8 + clearance), at most 8.3 % longer (octile / Euclid
    # at this slope) plus the detour round the end at the grid's clearance: 12 %
    planner = GridPlanner(world, clearance=0.4, resolution=0.05, comfort_weight=0.0)
    path = planner.plan([2.0, 2.0], [8.0, 2.0])
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    taut = 2 * np.hypot(3.0, 6.4)
    assert taut - 1e-6 <= length <= 1.12 * taut
    with pytest.raises(ValueError, match="no path"):
        GridPlanner(_room(extra=[[5.0, 0.0, 5.0, 10.0]]), clearance=0.4).plan([2.0, 2.0], [8.0, 2.0])


def test_follow_path_limits_and_exact_arc_integration():
    path = np.array([[1.0, 1.0], [6.0, 1.0], [6.0, 6.0], [2.0, 6.0]])
    dense = np.concatenate(
        [np.linspace(a, b, 60, endpoint=False) for a, b in zip(path[:-1], path[1:])] + [path[-1:]]
    )
    dt, v_max, w_max, a_max, alpha_max = 0.05, 0.7, 1.0, 0.5, 2.0
    poses, ctl = follow_path(
        dense, [1.0, 1.0, 0.0], dt=dt, v_max=v_max, w_max=w_max, a_max=a_max, alpha_max=alpha_max
    )
    assert np.hypot(*(poses[-1, :2] - path[-1])) < 0.1
    assert (
        ctl[:, 0].min() >= 0 and ctl[:, 0].max() <= v_max + 1e-12 and np.abs(ctl[:, 1]).max() <= w_max + 1e-12
    )
    dv = np.abs(np.diff(np.concatenate([[[0.0, 0.0]], ctl[:-1]]), axis=0))
    assert dv[:, 0].max() <= a_max * dt + 1e-12 and dv[:, 1].max() <= alpha_max * dt + 1e-12
    # each step is the exact arc of constant (v, w): in the frame of the old pose,
    # dx = v/w sin(w dt), dy = v/w (1 - cos(w dt)), dtheta = w dt
    v, w = ctl[:-1, 0], ctl[:-1, 1]
    rel = between(poses[:-1], poses[1:])
    wdt = w * dt
    with np.errstate(invalid="ignore", divide="ignore"):
        ex = np.where(np.abs(w) > 1e-9, v / w * np.sin(wdt), v * dt)
        ey = np.where(np.abs(w) > 1e-9, v / w * (1 - np.cos(wdt)), 0.0)
    assert np.allclose(rel, np.stack([ex, ey, wdt], axis=1), atol=1e-12)
    # the robot stays near the path (lookahead corner cutting only)
    from pfslam.sim.world import point_segment_distance

    segs = np.concatenate([path[:-1], path[1:]], axis=1)
    assert point_segment_distance(poses[:, :2], segs).max() < 0.3


def test_route_goes_round_the_loops_and_visits_rooms():
    world = make_office(2)
    rng = np.random.default_rng(0)
    path, goals = plan_route(world, n_loops=3, rng=rng, visit_rooms=1.0)
    # laps: ring, left half ring, right half ring -> winding round each block's centre is 2 (+ the
    # partial turns of the open ends, less than half a turn here)
    ring, left, right = world.loops
    for c in (left.mean(axis=0), right.mean(axis=0)):
        a = np.unwrap(np.arctan2(path[:, 1] - c[1], path[:, 0] - c[0]))
        turns = (a[-1] - a[0]) / (2 * np.pi)
        assert 2.0 <= turns < 2.5
    # every room centre is visited (a path point within one cell)
    d = np.hypot(*(world.rooms[:, None, :] - path[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert d.max() < 0.08
    # deterministic for a seed
    path2, _ = plan_route(world, n_loops=3, rng=np.random.default_rng(0), visit_rooms=1.0)
    assert np.array_equal(path, path2)
    assert goals[-1] == len(path) - 1


class _ZeroNormals:
    """Stands in for a Generator whose normals are all zero."""

    def standard_normal(self, shape):
        return np.zeros(shape)


def test_sample_odometry_without_noise_is_the_true_path():
    world = make_office(0)
    path, _ = plan_route(world, n_loops=1, rng=np.random.default_rng(1), visit_rooms=0.0)
    true, _ = follow_path(path[:400], world.start, dt=0.05)
    # (the model adds min_var = 1e-8 to every variance, so zero alpha is not zero noise: draw zeros)
    odo = sample_odometry(true, (0.1, 0.1, 0.1, 0.1), _ZeroNormals())
    # the pure-rotation convention drops lateral motion below 1 mm per step; the controller makes none
    assert np.allclose(odo, true, atol=1e-9)
    start = np.array([10.0, -3.0, 1.0])
    odo = sample_odometry(true, (0.1, 0.1, 0.1, 0.1), _ZeroNormals(), start=start)
    assert np.allclose(odo[0], start)
    assert np.allclose(between(odo[0], odo), between(true[0], true), atol=1e-9)


def test_odometry_noise_has_the_variance_of_the_motion_model():
    # a chain of 20000 identical true increments; the noise of each odometry increment is
    # independent, so the 20000 residuals are a sample of the model's noise.  Sample variances of
    # n = 20000 normals have relative standard error sqrt(2 / n) = 1 %: tolerance 5 % (5 sigma).
    alpha = (0.1, 0.05, 0.1, 0.05)
    n = 20000
    d_true = np.array([0.1, 0.2, -0.05])  # rot1, trans, rot2
    true = np.zeros((n + 1, 3))
    for k in range(n):
        p = true[k]
        h = p[2] + d_true[0]
        true[k + 1] = [p[0] + d_true[1] * np.cos(h), p[1] + d_true[1] * np.sin(h), h + d_true[2]]
    odo = sample_odometry(true, alpha, np.random.default_rng(42))
    resid = decompose(odo[:-1], odo[1:]) - d_true
    resid[:, [0, 2]] = (resid[:, [0, 2]] + np.pi) % (2 * np.pi) - np.pi
    # the model's variances at the noise-free increment (dx, dy) = trans (cos, sin) rot1, dtheta = rot1 + rot2
    var_model = OdometryMotionModel(alpha).variances(np.array([0.2 * np.cos(0.1), 0.2 * np.sin(0.1), 0.05]))
    # Table 5.6 by hand: a1 rot1^2 + a2 trans^2, a3 trans^2 + a4 (rot1^2 + rot2^2), a1 rot2^2 + a2 trans^2
    assert np.allclose(var_model, [0.003, 0.004625, 0.00225], rtol=1e-4)
    assert np.allclose(resid.var(axis=0), var_model, rtol=0.05)
    assert np.all(np.abs(resid.mean(axis=0)) < 5 * np.sqrt(var_model / n))
    # the three noise terms are independent
    c = np.corrcoef(resid.T)
    assert np.abs(c[np.triu_indices(3, 1)]).max() < 5 / np.sqrt(n)
    # same generator seed -> same chain; other seed -> other chain
    assert np.array_equal(odo, sample_odometry(true, alpha, np.random.default_rng(42)))
    assert not np.array_equal(odo, sample_odometry(true, alpha, np.random.default_rng(43)))


def test_validation():
    with pytest.raises(ValueError, match="true_poses"):
        sample_odometry(np.zeros((5, 2)), (0, 0, 0, 0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="alpha"):
        sample_odometry(np.zeros((5, 3)), (0, 0, 0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="path"):
        follow_path(np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="n_loops"):
        plan_route(make_office(0), n_loops=0, rng=np.random.default_rng(0))
