"""Tests of pfslam.slam.fastslam: known single-step answers, landmark recovery, association,
copy-on-write maps (resampling shares, writing copies), determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.geometry import compose, wrap_angle
from pfslam.slam.fastslam import FastSLAM, FastSLAMConfig, resample_state
from pfslam.slam.frontends.synthetic import synthetic_log


@pytest.fixture(scope="module")
def world():
    return synthetic_log(11, n_steps=150, n_landmarks=25)


def _landmark_rmse(result, log):
    m = log.gt_landmarks[result.landmark_ids]
    return float(np.sqrt(np.mean(np.sum((result.landmarks - m) ** 2, axis=1))))


@pytest.mark.parametrize("version", [1, 2])
def test_recovers_landmarks_known_association(world, version):
    # 100 particles (FastSLAM 1.0 samples from the motion model and needs them).  Observation noise
    # 0.1 m / 1 deg, seen from 0.2-8 m: every landmark within 0.45 m, RMSE below 0.25 m (measured on
    # this seed: 1.0 0.27 / 0.15 m, 2.0 0.30 / 0.17 m; over seeds 0-2 and worlds 11-13 FastSLAM 2.0
    # ranges 0.08-0.24 m; EKF SLAM 0.04 m here; dead reckoning drifts 3.2 m RMS).
    r = FastSLAM(version=version, n_particles=100).run(world, 0)
    assert sorted(r.landmark_ids.tolist()) == sorted(set(world.ids.tolist()))
    err = np.hypot(*(r.landmarks - world.gt_landmarks[r.landmark_ids]).T)
    assert err.max() < 0.45
    assert _landmark_rmse(r, world) < 0.25
    dr = np.hypot(*(world.dead_reckoning()[:, :2] - world.gt_poses[:, :2]).T)
    pos = np.hypot(*(r.poses[:, :2] - world.gt_poses[:, :2]).T)
    assert np.sqrt(np.mean(pos**2)) < 0.5 * np.sqrt(np.mean(dr**2))
    assert r.trajectory.shape == (world.odom_times.shape[0], 3)
    assert np.all((r.ess >= 1.0 - 1e-9) & (r.ess <= 100 + 1e-9))


def test_unknown_association_matches_known_on_clean_world(world):
    known = FastSLAM(n_particles=50).run(world, 0)
    unk = FastSLAM(n_particles=50, unknown_association=True).run(world, 0)
    assert unk.landmarks.shape[0] == known.landmarks.shape[0]  # no spurious, none merged
    # the estimated landmarks pair one-to-one with the true ones within 0.5 m
    d = np.hypot(
        unk.landmarks[:, None, 0] - world.gt_landmarks[None, :, 0],
        unk.landmarks[:, None, 1] - world.gt_landmarks[None, :, 1],
    )
    nearest = d.argmin(axis=1)
    assert np.unique(nearest).size == unk.landmarks.shape[0]
    assert d.min(axis=1).max() < 0.5
    # and the associations of the best particle's path are consistent with the true ids
    pairs = {}
    for a, i in zip(unk.associations, world.ids):
        if a >= 0:
            pairs.setdefault(a, set()).add(int(i))
    assert all(len(v) == 1 for v in pairs.values())
    ek = np.sqrt(np.mean(np.sum((known.poses[:, :2] - world.gt_poses[:, :2]) ** 2, axis=1)))
    eu = np.sqrt(np.mean(np.sum((unk.poses[:, :2] - world.gt_poses[:, :2]) ** 2, axis=1)))
    assert eu < 1.5 * ek + 0.05


def test_fastslam2_proposal_is_the_kalman_posterior_of_the_pose():
    # One step from a known pose: motion noise Q, one observation of a landmark whose estimate
    # has covariance C.  FastSLAM 2.0 draws the pose from N(mu, Sigma) with Sigma = (Hx^T Qj^-1 Hx
    # + Sx^-1)^-1, mu = x_hat + Sigma Hx^T Qj^-1 (z - h(x_hat)), Qj = R + Hm C Hm^T, and all
    # particles get the same weight.
    N = 4000
    slam = FastSLAM(version=2, n_particles=N, resample_threshold=0.0)
    st = slam.initial_state([0.0, 0.0, 0.0])
    R = np.diag([0.01, 0.0004])
    rng = np.random.default_rng(5)
    slam.step(st, np.zeros(3), np.zeros((3, 3)), [[3.0, 0.5]], [R], [0], rng)  # maps landmark 0
    m = st.means[0, 0].copy()
    C = st.covs[0, 0].copy()
    u = np.array([0.5, 0.0, 0.1])
    Q = np.diag([0.01, 0.004, 0.003])
    z = np.array([2.55, 0.45])
    x_hat = compose(np.zeros(3), u)
    d = m - x_hat[:2]
    q = d @ d
    r = math.sqrt(q)
    Hx = np.array([[-d[0] / r, -d[1] / r, 0.0], [d[1] / q, -d[0] / q, -1.0]])
    Hm = -Hx[:, :2]
    Qj = R + Hm @ C @ Hm.T
    Sx = Q  # G = I at heading 0
    Sigma = np.linalg.inv(Hx.T @ np.linalg.inv(Qj) @ Hx + np.linalg.inv(Sx))
    nu = z - np.array([r, np.arctan2(d[1], d[0]) - x_hat[2]])
    mu = x_hat + Sigma @ Hx.T @ np.linalg.solve(Qj, nu)
    _, info = slam.step(st, u, Q, [z], [R], [0], rng)
    p = st.poses.copy()
    p[:, 2] = wrap_angle(p[:, 2])
    # Monte Carlo tolerance: 5 standard errors, of the mean (sqrt(S_ii / N)) and of each covariance
    # entry (sqrt((S_ii S_jj + S_ij^2) / N) for Gaussian samples)
    se = np.sqrt(np.diag(Sigma) / N)
    assert np.all(np.abs(p.mean(axis=0) - mu) < 5 * se)
    dg = np.diag(Sigma)
    se_cov = np.sqrt((np.outer(dg, dg) + Sigma**2) / N)
    assert np.all(np.abs(np.cov(p.T) - Sigma) < 5 * se_cov)
    assert info.ess == pytest.approx(N, rel=1e-9)


def test_fastslam1_weights_are_predictive_likelihoods():
    slam = FastSLAM(version=1, n_particles=3, resample_threshold=0.0, robust=False)
    st = slam.initial_state([0.0, 0.0, 0.0])
    R = np.diag([0.01, 0.0004])
    rng = np.random.default_rng(1)
    slam.step(st, np.zeros(3), np.zeros((3, 3)), [[3.0, 0.5]], [R], [4], rng)
    st.poses[:] = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.05]]
    m = st.means[:, 0].copy()
    C = st.covs[:, 0].copy()
    z = np.array([2.9, 0.48])
    _, info = slam.step(st, np.zeros(3), np.zeros((3, 3)), [z], [R], [4], rng)
    want = []
    for i, x in enumerate([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.05]]):
        d = m[i] - np.array(x[:2])
        q = d @ d
        Hm = np.array([[d[0], d[1]], [-d[1] / q * math.sqrt(q), d[0] / q * math.sqrt(q)]]) / math.sqrt(q)
        S = Hm @ C[i] @ Hm.T + R
        nu = z - [math.sqrt(q), np.arctan2(d[1], d[0]) - x[2]]
        want.append(-0.5 * nu @ np.linalg.solve(S, nu) - 0.5 * np.log(np.linalg.det(S)) - np.log(2 * np.pi))
    want = np.array(want) - np.logaddexp.reduce(want)
    np.testing.assert_allclose(st.logw, want, rtol=1e-9, atol=1e-9)
    assert not info.resampled


def test_resampling_shares_blocks_and_writes_copy():
    slam = FastSLAM(version=1, n_particles=4, block_size=4, resample_threshold=0.0, robust=False)
    st = slam.initial_state([0.0, 0.0, 0.0])
    rng = np.random.default_rng(2)
    R = np.diag([0.01, 0.0004])
    z = [[3.0, -0.3], [4.0, 0.0], [5.0, 0.4], [2.0, 0.9], [6.0, -0.8], [3.5, 0.2]]
    Q = np.diag([1e-3, 1e-3, 1e-4])
    slam.step(st, np.zeros(3), Q, z, [R] * 6, np.arange(6), rng)  # six landmarks: blocks 0 and 1
    mean_buf = st.pool.mean
    before = st.means.copy()
    table_before = st.table.copy()
    resample_state(st, np.array([2, 2, 2, 0]))
    # resampling copies no landmark data: same buffers, tables gathered, references counted
    assert st.pool.mean is mean_buf
    np.testing.assert_array_equal(st.table, table_before[[2, 2, 2, 0]])
    for blk in np.unique(st.table[st.table >= 0]):
        assert st.pool.refcount[blk] == np.sum(st.table == blk)
    assert np.sum(st.pool.refcount > 0) == 4  # 2 blocks of old particle 2, 2 of old particle 0
    np.testing.assert_array_equal(st.means, before[[2, 2, 2, 0]])
    # every particle re-observes landmark 1 (block 0) from its own sampled pose
    after_rs = st.means.copy()
    slam.step(st, np.zeros(3), Q, [[4.1, 0.01]], [R], [1], rng)
    # block 0: particles 0 and 1 copied it (it was shared three ways), 2 then owned it alone
    assert len(set(st.table[:, 0].tolist())) == 4
    assert st.table[2, 0] == table_before[2, 0]
    # block 1 (landmarks 4, 5, not observed) is still shared by particles 0-2 and unchanged
    assert st.table[0, 1] == st.table[1, 1] == st.table[2, 1] == table_before[2, 1]
    np.testing.assert_array_equal(st.means[:, 4:], after_rs[:, 4:])
    # the copies kept the other landmarks of block 0 and hold their own update of landmark 1
    np.testing.assert_array_equal(st.means[:, [0, 2, 3]], after_rs[:, [0, 2, 3]])
    m1 = st.means[:3, 1]
    assert not np.allclose(m1[0], m1[1]) and not np.allclose(m1[1], m1[2])
    assert np.all(np.abs(m1 - after_rs[:3, 1]).sum(axis=1) > 0)


def test_dense_views_and_particle_map(world):
    slam = FastSLAM(n_particles=10)
    st = slam.initial_state(world.initial_pose)
    rng = np.random.default_rng(0)
    for s in range(20):
        z, R, ids = world.observations(s)
        slam.step(st, world.motion[s], world.motion_cov[s], z, R, ids, rng)
    L = st.max_slots
    assert st.means.shape == (10, L, 2) and st.covs.shape == (10, L, 2, 2)
    assert st.active.shape == (10, L) and st.counters.shape == (10, L)
    slots, means, covs, seen = st.particle_map(3)
    np.testing.assert_array_equal(means, st.means[3, slots])
    assert np.all(seen >= 1)


def test_deterministic_for_a_seed(world):
    short = world.slice_steps(60)
    a = FastSLAM(n_particles=20, unknown_association=True).run(short, 7)
    b = FastSLAM(n_particles=20, unknown_association=True).run(short, np.random.default_rng(7))
    c = FastSLAM(n_particles=20, unknown_association=True).run(short, 8)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.landmarks, b.landmarks)
    assert not np.array_equal(a.poses, c.poses)


def test_pruning_removes_false_detections():
    log = synthetic_log(5, n_steps=120, n_landmarks=20, p_false=0.5)
    r = FastSLAM(n_particles=30, unknown_association=True).run(log, 0)
    r0 = FastSLAM(n_particles=30, unknown_association=True, prune=False).run(log, 0)

    def spurious(lm):
        g = log.gt_landmarks
        d = np.hypot(lm[:, None, 0] - g[None, :, 0], lm[:, None, 1] - g[None, :, 1])
        return int(np.sum(d.min(axis=1) > 1.0))

    assert r.params["pruning"] and not r0.params["pruning"]
    s0, s1 = spurious(r0.landmarks), spurious(r.landmarks)
    assert s0 >= 10 and s1 <= s0 // 3


def test_config_validation():
    with pytest.raises(ValueError):
        FastSLAMConfig(version=3)
    with pytest.raises(ValueError):
        FastSLAMConfig(n_particles=0)
    with pytest.raises(ValueError):
        FastSLAMConfig(resampler="nope")
    slam = FastSLAM(n_particles=2)
    st = slam.initial_state()
    no_z, no_r = np.zeros((0, 2)), np.zeros((0, 2, 2))
    with pytest.raises(ValueError):
        slam.step(st, np.zeros(2), np.eye(3), no_z, no_r, [], np.random.default_rng(0))
    with pytest.raises(ValueError):
        resample_state(st, [0, 5])


def _bad_first_sighting_log():
    from pfslam.slam.frontends.base import log_from_increments

    # a robot standing at the origin sees a landmark at (2, 0): first with a bearing 0.4 rad off
    # (a misread), then 20 times correctly (noise 0.02 m / 0.005 rad, exact values here)
    P = 22
    inc = np.zeros((P - 1, 3))
    cov = np.broadcast_to(1e-10 * np.eye(3), (P - 1, 3, 3)).copy()
    z = np.array([[2.0, 0.4]] + [[2.0, 0.0]] * 20)
    R = np.diag([0.02**2, 0.005**2])
    return log_from_increments(np.arange(P, dtype=float), inc, cov, np.arange(1, P), z, R, np.full(21, 7))


@pytest.mark.parametrize("version", [1, 2])
def test_landmark_started_from_a_bad_sighting_is_started_again(version):
    log = _bad_first_sighting_log()
    good = FastSLAM(version=version, n_particles=10).run(log, 0)
    np.testing.assert_allclose(good.landmarks[0], [2.0, 0.0], atol=0.01)
    assert good.landmark_seen[0] == 20  # the 20 good sightings (the restart counts as the first)
    # without it every later sighting fails the outlier gate and the bad estimate stays
    stuck = FastSLAM(version=version, n_particles=10, reinitialize_seen=0).run(log, 0)
    np.testing.assert_allclose(stuck.landmarks[0], [2 * np.cos(0.4), 2 * np.sin(0.4)], atol=0.01)
    assert stuck.landmark_seen[0] == 1
    with pytest.raises(ValueError, match="reinitialize_seen"):
        FastSLAMConfig(reinitialize_seen=-1)


def test_existence_hit_keeps_rarely_detected_landmarks():
    from pfslam.slam.frontends.base import log_from_increments

    # standing still facing a landmark at (3, 0) that the sensor reports in one step of three
    P = 31
    inc = np.zeros((P - 1, 3))
    cov = np.broadcast_to(1e-10 * np.eye(3), (P - 1, 3, 3)).copy()
    steps = np.arange(0, P, 3)
    z = np.tile([3.0, 0.0], (steps.size, 1))
    R = np.diag([0.01**2, 0.002**2])
    log = log_from_increments(
        np.arange(P, dtype=float), inc, cov, steps, z, R, np.full(steps.size, -1), max_range=8.0, fov=1.0
    )
    # counter +1 per sighting, -1 per step in view without one: gone after two misses, started again
    r1 = FastSLAM(n_particles=5, unknown_association=True).run(log, 0)
    assert r1.stats["slots_best"] == steps.size and r1.landmark_seen.tolist() == [1]
    # +4 per sighting: 4 - 2 misses + 4 ... never below 0, one landmark seen every time
    r4 = FastSLAM(n_particles=5, unknown_association=True, existence_hit=4).run(log, 0)
    assert r4.stats["slots_best"] == 1 and r4.landmark_seen.tolist() == [steps.size]
    np.testing.assert_allclose(r4.landmarks, [[3.0, 0.0]], atol=1e-3)
    with pytest.raises(ValueError, match="existence_hit"):
        FastSLAMConfig(existence_hit=0)
