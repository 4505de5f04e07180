"""Tests of pfslam.sim.scenario: determinism, the true path, scan records, written logs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pfslam.datasets.carmen import read_carmen
from pfslam.datasets.tum import read_tum
from pfslam.geometry import compose
from pfslam.sim import simulate, write_log
from pfslam.types import LaserScan, Odometry


def _small(seed: int, **kw):
    args = {
        "n_loops": 1,
        "people": 2,
        "lidar": {"n_beams": 45},
        "landmarks": True,
        "visit_rooms": 0.2,
        "duration": 40.0,
    }
    args.update(kw)
    return simulate(seed, **args)


def test_same_seed_same_run_bit_for_bit_and_seeds_differ():
    a, b, c = _small(3), _small(3), _small(4)
    for name in ("timestamps", "true_poses", "odom_poses", "odom_true_poses", "controls", "people"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.ranges, b.ranges)
    assert np.array_equal(a.world.walls, b.world.walls) and np.array_equal(
        a.world.landmarks, b.world.landmarks
    )
    assert all(
        np.array_equal(p.z, q.z) and np.array_equal(p.ids, q.ids)
        for p, q in zip(a.landmark_observations, b.landmark_observations)
    )
    assert a.ranges.shape != c.ranges.shape or not np.array_equal(a.ranges, c.ranges)
    assert not np.array_equal(a.world.walls[:10], c.world.walls[:10])


def test_duration_rates_and_records():
    r = _small(5, duration=30.0, rate=5.0, odom_rate=20.0)
    assert r.timestamps[0] == 0.0 and r.timestamps[-1] == pytest.approx(30.0)
    assert len(r.scans) == 151 and len(r.odometry) == 601
    assert np.allclose(np.diff(r.timestamps), 0.2) and np.allclose(np.diff(r.odom_timestamps), 0.05)
    # scans are at every 4th odometry time, with the odometry pose of that time
    assert np.allclose(r.odom_timestamps[::4], r.timestamps)
    odo = np.stack([o.pose for o in r.odometry])
    assert np.array_equal(odo[::4], r.odom_poses)
    assert np.array_equal(r.odom_true_poses[::4], r.true_poses)
    for k, s in enumerate(r.scans):
        assert isinstance(s, LaserScan) and s.n_beams == 45 and s.max_range == 30.0
        assert np.array_equal(s.odom_pose, r.odom_poses[k])
        assert np.allclose(s.laser_pose, compose(r.odom_poses[k], [0.15, 0.0, 0.0]), atol=1e-12)
        assert np.array_equal(s.laser_offset, [0.15, 0.0, 0.0])
    assert len(r.landmark_observations) == len(r.scans)
    with pytest.raises(ValueError, match="integer multiple"):
        simulate(0, rate=3.0, odom_rate=20.0)
    with pytest.raises(ValueError, match="unknown lidar"):
        simulate(0, lidar={"beams": 10})
    with pytest.raises(ValueError, match="start"):
        simulate(0, world=replace(r.world, start=np.array([0.1, 0.1, 0.0])))


def test_true_path_keeps_the_robot_radius_from_walls(office_run):
    r = office_run
    radius = r.params["robot"]["radius"]
    d = r.world.distance_to_walls(r.odom_true_poses[:, :2])
    assert d.min() >= radius
    assert np.all(r.world.inside(r.odom_true_poses[:, :2]))  # never inside a box or pillar
    # the run went round the loops: it covered the ring's four corners
    for corner in r.world.loops[0]:
        assert np.hypot(*(r.true_poses[:, :2] - corner).T).min() < 0.5


def test_scans_see_the_walls(office_run):
    # noise-free ranges from the true laser poses against the world agree with the scans wherever
    # the reading is a hit: |z - z*| small for most beams (people and the outlier components aside)
    r = office_run
    from pfslam.sim.sensors import cast_segments

    k = np.arange(0, len(r.scans), 97)
    laser = compose(r.true_poses[k], r.laser_offset)
    truth = np.minimum(cast_segments(laser, r.scans[0].angles, r.world.walls), 30.0)
    z = np.stack([r.scans[i].ranges for i in k])
    close = np.abs(z - truth) < 0.05
    assert close.mean() > 0.95


def test_odometry_drifts_and_starts_at_the_true_pose(office_run):
    r = office_run
    assert np.array_equal(r.odom_poses[0], r.true_poses[0])
    err = np.hypot(*(r.odom_poses[:, :2] - r.true_poses[:, :2]).T)
    assert err[-1] > 0.1  # noisy
    origin = simulate(1, n_loops=1, lidar={"n_beams": 8}, odom_start="origin", duration=20.0)
    assert np.array_equal(origin.odom_poses[0], np.zeros(3))


def test_write_log_round_trips_through_the_readers(tmp_path):
    r = _small(6, duration=20.0)
    paths = write_log(r, tmp_path / "run")
    for key in ("log", "groundtruth", "world", "landmarks", "observations", "picture"):
        assert paths[key].exists(), key
    assert paths["picture"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log = read_carmen(paths["log"])
    assert log.params["robot_frontlaser_offset"] == "0.15"
    assert log.params["sim_odom_alpha"] == "0.01,0.002,0.01,0.002"
    assert len(log.scans) == len(r.scans) and len(log.odometry) == len(r.odometry)
    for a, b in zip(log.scans, r.scans):
        assert a.timestamp == pytest.approx(b.timestamp, abs=1e-6)
        assert np.allclose(a.ranges, b.ranges, atol=5.1e-5, rtol=0)  # written %.4f
        assert np.allclose(a.angles, b.angles, atol=1e-12)
        assert a.max_range == b.max_range
        assert np.allclose(a.laser_pose, b.laser_pose, atol=5.1e-7) and np.allclose(
            a.odom_pose, b.odom_pose, atol=5.1e-7
        )
        assert np.allclose(a.laser_offset, b.laser_offset, atol=3e-6)  # PARAM, or derived from %.6f poses
    odo = [x for x in log.odometry if isinstance(x, Odometry)]
    assert np.allclose([o.pose for o in odo], [o.pose for o in r.odometry], atol=5.1e-7)
    t, poses = read_tum(paths["groundtruth"])
    assert np.allclose(t, r.timestamps, atol=1e-6) and np.allclose(
        poses[:, :2], r.true_poses[:, :2], atol=5.1e-7
    )
    assert np.allclose(np.angle(np.exp(1j * (poses[:, 2] - r.true_poses[:, 2]))), 0, atol=1e-8)
    lm = np.loadtxt(paths["landmarks"], delimiter=",", skiprows=1)
    assert np.allclose(lm[:, 1:], r.world.landmarks, atol=5.1e-7) and np.array_equal(
        lm[:, 0], np.arange(len(lm))
    )
    obs = np.loadtxt(paths["observations"], delimiter=",", skiprows=1, ndmin=2)
    assert obs.shape[0] == sum(len(o.ids) for o in r.landmark_observations)
    first = r.landmark_observations[0]
    assert np.allclose(obs[: len(first.ids), 2:], first.z, atol=5.1e-7)


def test_side_offset_is_left_to_the_poses(tmp_path):
    r = simulate(0, n_loops=1, lidar={"n_beams": 8}, duration=5.0, laser_offset=(0.1, 0.05, 0.2))
    log = read_carmen(write_log(r, tmp_path, picture=False)["log"])
    assert "robot_frontlaser_offset" not in log.params
    assert np.allclose(log.scans[3].laser_offset, [0.1, 0.05, 0.2], atol=2e-6)
