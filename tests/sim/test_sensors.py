"""Tests of pfslam.sim.sensors: exact ray casting, lidar noise statistics, people, range-bearing."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.sim.sensors import Lidar, People, RangeBearingSensor, cast_segments
from pfslam.sim.world import World, make_landmark_world, make_office


def _square(half: float = 5.0) -> World:
    b = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return World(walls=np.concatenate([b, np.roll(b, -1, axis=0)], axis=1), boundary=b)


def _wall_ahead(d: float) -> World:
    """A single long wall x = d (the robot at the origin looks at it along +x)."""
    return World(walls=np.array([[d, -50.0, d, 50.0]]))


def test_ranges_match_analytic_distances_in_a_square_room():
    world = _square(5.0)
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-4.5, 4.5, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    lidar = Lidar(world, n_beams=361, fov=np.deg2rad(270), max_range=100.0)
    got = lidar.true_ranges(poses)
    a = poses[:, 2:3] + lidar.angles[None]
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (5 - poses[:, :1]) / c, np.where(c < 0, (-5 - poses[:, :1]) / c, np.inf))
        ty = np.where(s > 0, (5 - poses[:, 1:2]) / s, np.where(s < 0, (-5 - poses[:, 1:2]) / s, np.inf))
    assert np.allclose(got, np.minimum(tx, ty), rtol=0, atol=1e-9)


def test_cast_segments_circles_and_misses():
    segs = np.array([[10.0, -1.0, 10.0, 1.0]])
    circles = np.array([[3.0, 0.0, 0.5], [0.0, 0.0, 0.3]])  # the second contains the sensor: ignored
    tangent = np.arcsin(0.5 / 3.0)
    angles = np.array([0.0, 0.1, tangent + 0.01, np.pi / 2])
    r = cast_segments(np.zeros((1, 3)), angles, segs, circles)[0]
    assert r[0] == pytest.approx(2.5, abs=1e-12)
    # nearer intersection of the ray at 0.1 rad with the circle
    assert r[1] == pytest.approx(3 * np.cos(0.1) - np.sqrt(0.25 - (3 * np.sin(0.1)) ** 2), abs=1e-12)
    assert np.isinf(r[2])  # just past the tangent: misses the circle and the end of the segment
    assert np.isinf(r[3])
    # a segment seen end-on and one behind the sensor
    r = cast_segments(np.array([[0.0, 0.0, np.pi]]), np.array([0.0]), segs)
    assert np.isinf(r[0, 0])
    with pytest.raises(ValueError, match="poses"):
        cast_segments(np.zeros(3), angles, segs)


def test_beam_angles_and_offset():
    world = _wall_ahead(3.0)
    full = Lidar(world, n_beams=360)
    assert np.allclose(full.angles, -np.pi + np.arange(360) * np.pi / 180)
    half = Lidar(world, n_beams=181, fov=np.pi)
    assert np.allclose(half.angles, np.deg2rad(np.arange(-90, 91)))
    off = Lidar(world, n_beams=181, fov=np.pi, offset=(0.2, 0.0, 0.0), sigma=0.0)
    r = off.scan(np.zeros(3), 0.0, np.random.default_rng(0))
    assert r[90] == pytest.approx(2.8, abs=1e-12)  # the laser sits 0.2 m ahead of the robot
    # angles: beam i at angle a hits the wall at (3 - 0.2) / cos(a)
    a = half.angles[30:151]
    assert np.allclose(r[30:151], 2.8 / np.cos(a), atol=1e-9)


def test_hit_noise_std_is_sigma_and_max_range_is_respected():
    world = _wall_ahead(4.0)
    lidar = Lidar(world, n_beams=101, fov=np.deg2rad(60), max_range=10.0, sigma=0.05)
    rng = np.random.default_rng(1)
    poses = np.zeros((500, 3))
    z = lidar.scan_many(poses, np.zeros(500), rng)
    truth = lidar.true_ranges(poses[:1])[0]
    e = (z - truth).ravel()
    n = e.size  # 50 500 readings: relative standard error of the std = 1 / sqrt(2 n) = 0.3 %
    assert np.std(e) == pytest.approx(0.05, rel=0.02)
    assert abs(np.mean(e)) < 4 * 0.05 / np.sqrt(n)
    # beams that hit nothing read exactly max_range; no reading exceeds it even with large noise
    lid2 = Lidar(_wall_ahead(9.95), n_beams=181, fov=np.pi, max_range=10.0, sigma=0.2)
    z2 = lid2.scan_many(np.zeros((200, 3)), np.zeros(200), rng)
    assert z2.max() <= 10.0 and z2.min() >= 0.0
    assert np.all(z2[:, 0] == 10.0) and np.all(z2[:, -1] == 10.0)  # +-90 deg: parallel to the wall
    assert 0.3 < np.mean(z2[:, 90] == 10.0) < 0.7  # true 9.95, sigma 0.2: about 40 % clipped


def test_dropout_fraction_is_p_dropout():
    lidar = Lidar(_wall_ahead(3.0), n_beams=100, fov=0.5, max_range=10.0, sigma=0.01, p_dropout=0.1)
    z = lidar.scan_many(np.zeros((400, 3)), np.zeros(400), np.random.default_rng(2))
    n = z.size
    frac = np.mean(z == 10.0)
    assert abs(frac - 0.1) < 4 * np.sqrt(0.1 * 0.9 / n)  # binomial, 4 sigma
    # the rest are hits
    assert np.all(np.abs(z[z < 10.0] - lidar.true_ranges(np.zeros((1, 3)))[0][np.nonzero(z < 10.0)[1]]) < 0.1)


def test_short_and_random_readings_follow_their_distributions():
    d, lam, zmax = 4.0, 1.0, 10.0
    lidar = Lidar(
        _wall_ahead(d),
        n_beams=1,
        fov=0.1,
        max_range=zmax,
        sigma=0.01,
        p_short=0.3,
        p_rand=0.2,
        lambda_short=lam,
    )
    z = lidar.scan_many(np.zeros((100000, 3)), np.zeros(100000), np.random.default_rng(3))[:, 0]
    n = z.size
    hit = np.abs(z - d) < 0.06
    beyond = z > d + 0.06  # only random readings land beyond the wall: P = 0.2 * (zmax - d - 0.06) / zmax
    p_beyond = 0.2 * (zmax - d - 0.06) / zmax
    assert abs(beyond.mean() - p_beyond) < 4 * np.sqrt(p_beyond * (1 - p_beyond) / n)
    # uniform on (d + 0.06, zmax): mean in the middle
    assert abs(z[beyond].mean() - 0.5 * (d + 0.06 + zmax)) < 4 * (zmax - d) / np.sqrt(12 * beyond.sum())
    # readings short of the wall: short (truncated exponential on [0, d]) or random (uniform on [0, d])
    short = z < d - 0.06
    p_s, p_r = 0.3, 0.2 * (d - 0.06) / zmax
    mean_exp = 1 / lam - d / np.expm1(lam * d)  # mean of the exponential truncated to [0, d]
    expected = (p_s * mean_exp + p_r * 0.5 * (d - 0.06)) / (p_s + p_r)
    assert abs(short.mean() - (p_s + p_r)) < 4 * np.sqrt((p_s + p_r) * (1 - p_s - p_r) / n)
    assert abs(z[short].mean() - expected) < 4 * z[short].std() / np.sqrt(short.sum())
    assert abs(hit.mean() - 0.5) < 4 * np.sqrt(0.25 / n) + 0.2 * 0.12 / zmax + 0.3 * 0.06


def test_lidar_validation():
    w = _wall_ahead(1.0)
    with pytest.raises(ValueError, match="sum"):
        Lidar(w, p_short=0.6, p_dropout=0.6)
    with pytest.raises(ValueError, match="fov"):
        Lidar(w, fov=7.0)
    with pytest.raises(ValueError, match="true_pose"):
        Lidar(w).scan(np.zeros(2), 0.0, np.random.default_rng(0))


def test_people_walk_in_free_space_at_their_speed_and_are_seen():
    world = make_office(0)
    people = People(4, world, np.random.default_rng(5), speed=0.6)
    t = np.arange(0.0, 300.0, 0.25)
    p = people.positions(t)
    assert p.shape == (t.size, 4, 2)
    # never closer to a wall than their radius, and always inside the building
    flat = p.reshape(-1, 2)
    assert world.distance_to_walls(flat).min() >= people.radius
    assert np.all(world.inside(flat))
    # speed at most 1.2 x 0.6 m/s (+ rounding at path corners); they do move
    speed = np.hypot(*np.diff(p, axis=0).transpose(2, 0, 1)) / 0.25
    assert speed.max() <= 0.72 + 1e-9
    assert np.all(np.hypot(*(p[-1] - p[0]).T) > 0) or speed.mean() > 0.2
    # positions depend on the seed only, not on the order of queries
    other = People(4, world, np.random.default_rng(5), speed=0.6)
    late = other.positions(250.0)
    early = other.positions(10.0)
    assert np.array_equal(late, p[1000]) and np.array_equal(early, p[40])
    # the lidar sees a person that the map does not have
    open_world = make_landmark_world(0, n_landmarks=0, size=30.0)
    one = People(1, open_world, np.random.default_rng(6))
    c = one.positions(20.0)[0]
    side = 2.0 if c[0] < 25 else -2.0
    pose = np.array([c[0] + side, c[1], 0.0 if side < 0 else np.pi])
    with_p = Lidar(open_world, n_beams=1, fov=0.1, people=one).true_ranges(pose[None], 20.0)[0, 0]
    without = Lidar(open_world, n_beams=1, fov=0.1).true_ranges(pose[None], 20.0)[0, 0]
    assert with_p == pytest.approx(2.0 - one.radius, abs=1e-9)
    assert without > 2.0


def test_range_bearing_known_answers():
    sensor = RangeBearingSensor(max_range=10.0, fov=np.pi, sigma_r=0.0, sigma_b=0.0)
    lm = np.array([[3.0, 4.0], [-2.0, 0.0], [20.0, 0.0], [1.0, 0.0]])
    pose = np.array([0.0, 0.0, 0.0])
    obs = sensor.observe(pose, lm, 1.5, np.random.default_rng(0))
    # landmark 1 is behind (bearing pi), 2 out of range; 3 is occluded by the wall below
    assert obs.ids.tolist() == [0, 3] and obs.timestamp == 1.5
    assert np.allclose(obs.z, [[5.0, np.arctan2(4, 3)], [1.0, 0.0]])
    wall = np.array([[0.5, -0.3, 0.5, 0.3]])  # hides (1, 0), not (3, 4)
    obs = sensor.observe(pose, lm, 0.0, np.random.default_rng(0), walls=wall)
    assert obs.ids.tolist() == [0]
    # rotated robot: bearings are relative to the heading
    obs = sensor.observe(np.array([0.0, 0.0, np.pi / 2 + 0.1]), lm, 0.0, np.random.default_rng(0))
    assert obs.ids.tolist() == [0, 1] and np.allclose(obs.z[1], [2.0, np.pi / 2 - 0.1])


def test_range_bearing_noise_and_false_detections():
    sensor = RangeBearingSensor(max_range=10.0, fov=2 * np.pi, sigma_r=0.2, sigma_b=0.05, p_false=0.5)
    lm = np.array([[4.0, 3.0]])
    rng = np.random.default_rng(9)
    n = 8000
    obs = [sensor.observe(np.zeros(3), lm, 0.0, rng) for _ in range(n)]
    true_z = np.array([z for o in obs for z, i in zip(o.z, o.ids) if i == 0])
    assert true_z.shape == (n, 2)
    # std of n = 8000 normals: relative standard error 0.8 %, tolerance 4 %
    assert np.std(true_z[:, 0]) == pytest.approx(0.2, rel=0.04)
    assert np.std(true_z[:, 1] - np.arctan2(3, 4)) == pytest.approx(0.05, rel=0.04)
    n_false = np.array([np.sum(o.ids == -1) for o in obs])
    assert abs(n_false.mean() - 0.5) < 4 * np.sqrt(0.5 / n)  # Poisson(0.5)
    assert abs(n_false.var() - 0.5) < 0.05
    f = np.concatenate([o.z[o.ids == -1] for o in obs])
    assert f[:, 0].min() >= 0.1 and f[:, 0].max() <= 10.0 and np.abs(f[:, 1]).max() <= np.pi
    unknown = RangeBearingSensor(known_ids=False).observe(np.zeros(3), lm, 0.0, np.random.default_rng(0))
    assert unknown.ids.tolist() == [-1]
