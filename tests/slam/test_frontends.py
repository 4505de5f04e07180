"""Tests of pfslam.slam.frontends: log builders (exact arcs, noise accumulation), tree detection,
vehicle model, evaluation helpers, and the MRCLAM / Victoria Park / DLR front ends on the data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.filters import numerical_jacobian
from pfslam.geometry import between, compose, inverse, transform_points, wrap_angle
from pfslam.slam.frontends import dataset_kind, load_landmark_log
from pfslam.slam.frontends.base import (
    MotionNoise,
    log_from_increments,
    log_from_velocities,
    polar_covariance,
    trajectory_at_odometry,
)
from pfslam.slam.frontends.evaluation import first_pose_alignment, gps_error, landmark_error, trajectory_error
from pfslam.slam.frontends.synthetic import synthetic_log
from pfslam.slam.frontends.victoria import detect_trees, vehicle_twist

NOISE = MotionNoise(
    forward=2e-3, lateral=5e-4, heading=1e-3, heading_per_m=4e-4, per_second=(1e-6, 2e-6, 3e-6)
)


def _empty_obs(times):
    k = len(times)
    return np.asarray(times, dtype=float), np.zeros((k, 2)), np.eye(2), np.full(k, -1)


def test_constant_twist_gives_exact_arc_at_any_rate():
    v, w, T = 0.8, 0.3, 5.0
    # exact pose after T seconds on the arc of radius v / w
    th = w * T
    exact = np.array([v / w * np.sin(th), v / w * (1 - np.cos(th)), wrap_angle(th)])
    covs = []
    for rate in (5.0, 100.0):
        t = np.arange(0.0, T + 1e-9, 1.0 / rate)
        log = log_from_velocities(t, np.full(t.size, v), np.full(t.size, w), *_empty_obs([T]), noise=NOISE)
        assert log.n_steps == 2 and log.times[1] == pytest.approx(T)
        np.testing.assert_allclose(log.motion[1], exact, atol=1e-12)
        covs.append(log.motion_cov[1])
    # the random walk hardly depends on how finely the odometry is sampled (0.06 rad per reading at
    # 5 Hz: the covariances agree to a few per cent)
    np.testing.assert_allclose(covs[0], covs[1], rtol=0.03, atol=1e-7)


def test_straight_motion_covariance_is_the_random_walk():
    v, T = 1.0, 4.0
    t = np.linspace(0.0, T, 41)
    log = log_from_velocities(t, np.full(t.size, v), np.zeros(t.size), *_empty_obs([T]), noise=NOISE)
    d = v * T
    C = log.motion_cov[1]
    # heading noise is a random walk of intensity q = k_rd + q_t / v per metre; the lateral error
    # integrates it: var_y = k_l d + q_y T + q d^3 / 3, cov(y, theta) = q d^2 / 2 (exact, any rate)
    q = NOISE.heading_per_m + NOISE.per_second[2] / v
    assert C[0, 0] == pytest.approx(NOISE.forward * d + NOISE.per_second[0] * T, rel=1e-12)
    assert C[2, 2] == pytest.approx(q * d, rel=1e-12)
    assert C[1, 1] == pytest.approx(NOISE.lateral * d + NOISE.per_second[1] * T + q * d**3 / 3, rel=1e-9)
    assert C[1, 2] == pytest.approx(q * d**2 / 2, rel=1e-9)
    assert C[0, 1] == pytest.approx(0.0, abs=1e-15) and C[0, 2] == pytest.approx(0.0, abs=1e-15)


def test_steps_at_observation_times_and_odometry_chaining(rng):
    t = np.arange(0.0, 10.0, 0.1)
    v = 0.5 + 0.2 * np.sin(t)
    w = 0.3 * np.cos(0.7 * t)
    obs_t = np.array([1.05, 1.05, 2.0, 7.33, 9.9, 12.0])  # two at 1.05 s; one after the odometry
    z = rng.uniform(1, 3, size=(6, 2))
    ids = np.array([3, 4, 3, 5, 6, 7])
    log = log_from_velocities(t, v, w, obs_t, z, np.eye(2) * 0.01, ids, noise=NOISE)
    np.testing.assert_allclose(log.times, [0.0, 1.05, 2.0, 7.33, t[-1]])
    np.testing.assert_array_equal(np.diff(log.obs_offsets), [0, 2, 1, 1, 1])
    assert log.meta["dropped_outside_odometry"] == 1
    np.testing.assert_array_equal(log.observations(1)[2], [3, 4])
    # chaining the step increments and the odometry offsets reproduces plain integration
    chained = trajectory_at_odometry(log, log.dead_reckoning())
    direct = np.zeros((t.size, 3))
    for k in range(1, t.size):
        h = t[k] - t[k - 1]
        a = w[k - 1] * h
        sinc = np.sinc(a / 2 / np.pi)
        inc = np.array([v[k - 1] * h * sinc * np.cos(a / 2), v[k - 1] * h * sinc * np.sin(a / 2), a])
        direct[k] = compose(direct[k - 1], inc)
    np.testing.assert_allclose(chained, direct, atol=1e-10)


def test_log_from_increments():
    inc = np.array([[1.0, 0.0, 0.1], [1.0, 0.1, -0.2]])
    cov = np.broadcast_to(np.eye(3) * 1e-3, (2, 3, 3))
    z = [[1, 0], [2, 0], [3, 0]]
    log = log_from_increments([0.0, 1.0, 2.0], inc, cov, [2, 0, 2], z, np.eye(2), [1, 2, 3])
    assert log.n_steps == 3
    np.testing.assert_array_equal(log.obs_offsets, [0, 1, 1, 3])
    np.testing.assert_array_equal(log.ids, [2, 1, 3])
    np.testing.assert_allclose(log.dead_reckoning()[2], compose(inc[0], inc[1]))
    with pytest.raises(ValueError):
        log_from_increments([0.0, 1.0], inc, cov, [0], [[1, 0]], np.eye(2), [1])


def test_polar_covariance_first_order(rng):
    xy = np.array([[2.0, 1.0], [-1.0, 3.0]])
    C = np.array([[[0.01, 0.002], [0.002, 0.02]], [[0.03, -0.01], [-0.01, 0.01]]])
    z, R = polar_covariance(xy, C)
    for k in range(2):
        J = numerical_jacobian(lambda p: np.array([np.hypot(*p), np.arctan2(p[1], p[0])]), xy[k])
        np.testing.assert_allclose(R[k], J @ C[k] @ J.T, rtol=1e-6)
        assert z[k, 0] == pytest.approx(np.hypot(*xy[k]))


def test_synthetic_log_noise_is_the_model():
    # the true increments differ from the odometry by N(0, motion_cov): NEES of the differences
    # averages 3 (chi2(3)); 400 steps give a standard error of sqrt(6 / 400) = 0.12
    log = synthetic_log(2, n_steps=400)
    d = between(log.gt_poses[:-1], log.gt_poses[1:]) - log.motion[1:]
    d[:, 2] = wrap_angle(d[:, 2])
    q = np.einsum("ki,kij,kj->k", d, np.linalg.inv(log.motion_cov[1:]), d)
    assert abs(q.mean() - 3.0) < 0.5
    assert log.gt_landmarks.shape == (30, 2) and log.n_observations > 1000


def _scan_of_circles(circles, n=361, max_range=80.0, wall=None):
    """Ranges of a 180-degree scan from the origin to circles (cx, cy, radius) and an optional
    wall at x = wall."""
    ang = np.deg2rad(-90.0 + 0.5 * np.arange(n))
    r = np.full(n, 81.91)
    for cx, cy, rad in circles:
        # ray-circle intersection: |t u - c|^2 = rad^2
        b = np.cos(ang) * cx + np.sin(ang) * cy
        c = cx * cx + cy * cy - rad * rad
        disc = b * b - c
        hit = disc >= 0
        t = b - np.sqrt(np.where(hit, disc, 0.0))
        r = np.where(hit & (t > 0) & (t < r), t, r)
    if wall is not None:
        tw = np.where(np.cos(ang) > 1e-6, wall / np.maximum(np.cos(ang), 1e-6), np.inf)
        r = np.where((tw < r) & (tw < max_range), tw, r)
    return r, ang


def test_detect_trees_finds_trunks_and_rejects_occluded_and_walls():
    circles = [(10.0, 3.0, 0.3), (20.0, -6.0, 0.25), (6.0, 8.0, 0.4)]
    # a fourth trunk half hidden behind the first one
    circles.append((16.0, 4.95, 0.3))
    r, ang = _scan_of_circles(circles)
    det = detect_trees(r[None], ang)
    found = np.stack([det.range * np.cos(det.bearing), det.range * np.sin(det.bearing)], axis=-1)
    assert len(det) == 3
    for cx, cy, rad in circles[:3]:
        k = np.argmin(np.hypot(found[:, 0] - cx, found[:, 1] - cy))
        # centre within 0.1 m; diameter from the beam count within 0.5 deg * range + 10 %
        assert np.hypot(found[k, 0] - cx, found[k, 1] - cy) < 0.1 + 0.0044 * np.hypot(cx, cy)
        assert abs(det.diameter[k] - 2 * rad) < 0.1 * 2 * rad + np.deg2rad(0.5) * np.hypot(cx, cy)
    # a long wall behind them is not a trunk
    r2, _ = _scan_of_circles(circles[:1], wall=30.0)
    det2 = detect_trees(r2[None], ang)
    assert len(det2) == 1 and det2.scan[0] == 0
    with pytest.raises(ValueError):
        detect_trees(r2, ang)


def test_vehicle_twist():
    vc, w = vehicle_twist([2.0, 2.0], [0.0, 0.2], H=0.76, L=2.83)
    assert vc[0] == 2.0 and w[0] == 0.0
    t = np.tan(0.2)
    assert vc[1] == pytest.approx(2.0 / (1 - t * 0.76 / 2.83))
    assert w[1] == pytest.approx(vc[1] * t / 2.83)


def test_first_pose_alignment_and_trajectory_error():
    gt_t = np.linspace(0, 10, 101)
    gt = np.stack([gt_t, np.sin(gt_t), np.full(gt_t.size, 0.2)], axis=-1)
    T = np.array([3.0, -2.0, 0.7])  # the estimate lives in another frame
    est_t = gt_t[5:]
    est = compose(inverse(T), gt[5:])
    A = first_pose_alignment(est_t, est, gt_t, gt)
    np.testing.assert_allclose(A, T, atol=1e-12)
    te = trajectory_error(est_t, est, gt_t, gt)
    assert te.rmse < 1e-9
    # a heading error at the first pose grows with distance under first-pose alignment
    est2 = est.copy()
    est2[1:] = compose(compose(est[0], np.array([0, 0, 0.01])), compose(inverse(est[0]), est[1:]))
    assert trajectory_error(est_t, est2, gt_t, gt).error_xy[-1] > 0.05
    first = trajectory_error(est_t, est2, gt_t, gt).rmse
    assert trajectory_error(est_t, est2, gt_t, gt, align="lsq").rmse < first


def test_landmark_error_pairs_nearest_and_reports_unmatched():
    truth = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    est = np.array([[0.1, 0.0], [0.3, 0.0], [5.0, 0.2], [20.0, 20.0]])
    le = landmark_error(est, truth, ids=[1, 2, 3, 4], truth_ids=[1, 3, 9], max_distance=2.0)
    np.testing.assert_array_equal(le.pairs, [[0, 0], [2, 1]])
    np.testing.assert_allclose(le.error, [0.1, 0.2])
    np.testing.assert_array_equal(le.unmatched_estimates, [1, 3])
    np.testing.assert_array_equal(le.unmatched_truth, [2])
    assert le.id_agreement == 1.0 and le.rmse == pytest.approx(np.sqrt((0.01 + 0.04) / 2))
    # the transform is applied first
    le2 = landmark_error(est - [1.0, 0.0], truth, transform=[1.0, 0.0, 0.0], max_distance=2.0)
    np.testing.assert_allclose(le2.error, le.error, atol=1e-12)


def test_gps_error_alignment_and_dropouts(rng):
    t = np.linspace(0, 100, 201)
    est = np.stack([t, 10 * np.sin(t / 20), np.zeros(t.size)], axis=-1)
    T = np.array([50.0, -20.0, 0.4])
    gps = transform_points(T, est[:, :2]) + rng.normal(0, 0.5, (t.size, 2))
    gps[40:50] += [15.0, 0.0]  # a jump of the receiver
    ge = gps_error(t, est, t, gps)
    assert ge.summary()["dropouts"] == 10 and not ge.inlier[40:50].any()
    assert ge.rms == pytest.approx(0.5 * np.sqrt(2), rel=0.15)
    np.testing.assert_allclose(ge.transform, T, atol=0.15)


# ---------------------------------------------------------------------------------- real data


def test_mrclam_front_end(dataset_path):
    from pfslam.datasets.mrclam import read_mrclam
    from pfslam.slam.frontends.mrclam import mrclam_log, repeated_measurements

    folder = dataset_path("landmarks/mrclam/raw/MRCLAM_Dataset6")
    data = read_mrclam(folder)
    log = mrclam_log(data, 2)
    lm, robots = data.robot(2).split_measurements()
    assert log.meta["other_robot_measurements_dropped"] == len(robots) > 0
    rep = repeated_measurements(lm.subject, lm.time, lm.z)
    assert log.meta["repeated_measurements"] == int(rep.sum()) > 0
    assert log.n_observations == len(lm) - int(rep.sum()) and set(log.ids.tolist()) <= set(range(6, 21))
    # one step per distinct measurement time, plus the start
    assert log.n_steps == np.unique(lm.time[~rep]).size + 1
    assert mrclam_log(data, 2, drop_repeats=False).n_observations == len(lm)
    assert log.odom_times.size == data.robot(2).odometry_time.size
    # started at Vicon: aligning the first pose is (nearly) the identity
    dr = trajectory_at_odometry(log, log.dead_reckoning())
    A = first_pose_alignment(log.odom_times, dr, log.gt_times, log.gt_poses)
    np.testing.assert_allclose(A, 0.0, atol=1e-9)
    # measurement covariance grows with range (the 1 ms clock adds < 1e-9 m^2)
    assert np.all(np.diff(log.R[np.argsort(log.z[:, 0]), 0, 0]) >= -1e-9)
    assert dataset_kind(folder) == "mrclam"


def test_repeated_measurements():
    from pfslam.slam.frontends.mrclam import repeated_measurements

    subj = np.array([6, 7, 6, 6, 7, 6])
    t = np.array([0.0, 0.0, 0.2, 0.4, 0.4, 0.6])
    z = np.array([[1.0, 0.1], [2.0, 0.2], [1.0, 0.1], [1.0, 0.11], [2.0, 0.2], [1.0, 0.11]])
    np.testing.assert_array_equal(repeated_measurements(subj, t, z), [0, 0, 1, 0, 1, 1])
    with pytest.raises(ValueError, match="expected"):
        repeated_measurements(subj, t[:-1], z)


def test_timing_covariance_matches_finite_differences():
    from pfslam.slam.frontends.mrclam import timing_covariance

    # a robot at constant (v, w) sees a fixed landmark; shifting the measurement time by e changes
    # z by J e to first order, and the covariance is J J^T res^2 / 12
    v, w = 0.08, -0.4
    pose = np.array([0.3, -0.2, 0.7])
    m = np.array([2.0, 1.5])

    def z_at(e):
        p = compose(pose, np.array([v * e, 0.0, w * e]))  # exact to first order in e
        d = transform_points(inverse(p), m[None])[0]
        return np.array([np.hypot(d[0], d[1]), np.arctan2(d[1], d[0])])

    h = 1e-6
    J = (z_at(h) - z_at(-h)) / (2 * h)
    z0 = z_at(0.0)[None]
    t_o = np.array([0.0, 10.0])
    C = timing_covariance(z0, np.array([5.0]), np.array([0.1]), t_o, np.full(2, v), np.full(2, w))
    np.testing.assert_allclose(C[0], np.outer(J, J) * 0.1**2 / 12, rtol=1e-6, atol=1e-12)
    # standing still: no timing error
    C0 = timing_covariance(z0, np.array([5.0]), np.array([0.1]), np.array([0.0]), np.zeros(1), np.zeros(1))
    assert np.all(C0 == 0)


def test_victoria_front_end(dataset_path):
    from pfslam.slam.frontends.victoria import victoria_log

    folder = dataset_path("landmarks/victoria-park")
    log = victoria_log(folder, max_scans=600)
    assert log.meta["scans"] == 600 and log.meta["detections"] > 600
    assert np.all(log.ids == -1)
    assert log.meta["laser_offset"] == pytest.approx([2.83 + 0.95, 0.5])
    # observations are in the rear-axle frame: nothing closer than the laser's offset minus 40 m range
    assert np.all(log.z[:, 0] > 1.5) and log.meta["gps"].shape[1] == 3
    assert dataset_kind(folder) == "victoria"


def test_dlr_front_end(dataset_path):
    path = dataset_path("landmarks/dlr/map.circles.gz")
    log = load_landmark_log(path, max_steps=200)
    assert log.n_steps == 201 and log.motion.shape == (201, 3)
    assert np.all(np.linalg.eigvalsh(log.R) > 0)
    assert dataset_kind(path) == "dlr"


def test_cli_writes_outputs(dataset_path, tmp_path):
    from pfslam.cli.main import main
    from pfslam.datasets.tum import read_tum
    from pfslam.maps import LandmarkMap

    folder = dataset_path("landmarks/mrclam/raw/MRCLAM_Dataset6")
    out = tmp_path / "run"
    args = ["slam", "ekf", str(folder), "--robot", "3", "--max-steps", "150", "--out", str(out), "--quiet"]
    rc = main(args)
    assert rc == 0
    t, poses = read_tum(out / "trajectory.tum")
    assert poses.shape[0] == t.shape[0] > 150
    lm = LandmarkMap.load_csv(out / "landmarks.csv")
    assert len(lm) > 0 and lm.cov is not None
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algorithm"] == "ekf" and "trajectory" in summary["results"]
    assert (out / "slam.png").stat().st_size > 1000
    rc = main(["slam", "fastslam2", "no-such-dataset", "--out", str(out), "--quiet"])
    assert rc == 2
    bad = ["slam", "fastslam2", str(folder), "--unknown-association", "--existence-hit", "0"]
    assert main([*bad, "--out", str(out), "--quiet"]) == 2


def test_cli_new_landmark_gate(dataset_path, tmp_path):
    from pfslam.cli.main import main

    folder = dataset_path("landmarks/mrclam/raw/MRCLAM_Dataset6")
    out = tmp_path / "run"
    base = [
        "slam",
        "fastslam2",
        str(folder),
        "--unknown-association",
        "--max-steps",
        "100",
        "--particles",
        "5",
    ]
    assert main([*base, "--new-landmark", "0.999999", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parameters"]["new_landmark"] == 0.999999
    assert summary["parameters"]["unknown_association"] is True
    # outside (0, 1): a clear error (exit status 2), not a traceback
    assert main([*base, "--new-landmark", "1.5", "--out", str(tmp_path / "bad"), "--quiet"]) == 2
