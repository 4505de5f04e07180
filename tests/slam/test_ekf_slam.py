"""Tests of pfslam.slam.ekf_slam: hand-checked steps, dense-formula equivalence, association,
consistency (NEES) on simulated worlds with exactly known noise."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.eval import consistency, nees
from pfslam.filters import numerical_jacobian
from pfslam.geometry import compose, wrap_angle
from pfslam.slam.ekf_slam import EKFSLAM, EKFSLAMConfig, EKFSLAMState
from pfslam.slam.frontends.base import compose_jacobians
from pfslam.slam.frontends.synthetic import synthetic_log


def _state_with_landmark(pose, pose_cov, m, m_cov, label=7):
    st = EKFSLAMState(pose, pose_cov, capacity=2)
    st.mean[3:5] = m
    st.cov[3:5, 3:5] = m_cov
    st.ids[0] = label
    st.slot_of[label] = 0
    st.n_landmarks = 1
    st.seen[0] = 1
    return st


def test_single_update_hand_checked():
    # Known pose at the origin, landmark at (2, 0) with covariance s2 I, measurement (2.1, 0) with
    # R = diag(r2, b2).  H_m = [[1, 0], [0, 1/2]]:  S = diag(s2 + r2, s2/4 + b2), and the range
    # innovation 0.1 moves the landmark by s2/(s2 + r2) * 0.1 along x; its variance becomes
    # s2 r2 / (s2 + r2).  With s2 = r2 = 0.04: x = 2.05, var_x = 0.02, y and var_y unchanged in mean.
    s2, r2, b2 = 0.04, 0.04, 0.01
    st = _state_with_landmark(np.zeros(3), np.zeros((3, 3)), [2.0, 0.0], s2 * np.eye(2))
    slam = EKFSLAM(outlier=None)
    info = slam.update(st, [[2.1, 0.0]], [np.diag([r2, b2])], [7])
    assert st.landmarks[0] == pytest.approx([2.05, 0.0], abs=1e-12)
    cov = st.landmark_covs[0]
    assert cov[0, 0] == pytest.approx(s2 * r2 / (s2 + r2), rel=1e-12)
    # bearing: var_y' = s2 - (s2/2)^2 / (s2/4 + b2)  (Kalman with H = 1/2 on y)
    assert cov[1, 1] == pytest.approx(s2 - (s2 / 2) ** 2 / (s2 / 4 + b2), rel=1e-12)
    assert cov[0, 1] == pytest.approx(0.0, abs=1e-15)
    assert info.nis == pytest.approx(0.1**2 / (s2 + r2), rel=1e-12)
    assert info.dof == 2
    np.testing.assert_array_equal(info.associations, [7])


def test_joint_update_equals_dense_joseph_form(rng):
    # Two landmarks, correlated state: the in-place kernel equals the textbook dense formulas.
    slam = EKFSLAM(outlier=None)
    st = slam.initial_state([0.3, -0.2, 0.4], np.diag([0.02, 0.03, 0.01]), capacity=4)
    for z, label in (([3.0, 0.2], 1), ([4.0, -0.5], 2), ([2.5, 0.9], 3)):
        slam.add_landmark(st, z, np.diag([0.05, 0.002]), label)
        slam.predict(st, [0.2, 0.05, 0.1], np.diag([1e-3, 5e-4, 2e-3]))
    n = st.dim
    x0 = st.mean[:n].copy()
    P0 = st.full_cov
    z = np.array([[3.1, 0.1], [2.4, 0.8]])
    R = np.array([np.diag([0.04, 0.003]), np.diag([0.02, 0.001])])
    slots = [st.slot_of[1], st.slot_of[3]]
    # dense reference
    H = np.zeros((4, n))
    nu = np.zeros(4)
    for k, j in enumerate(slots):
        m = x0[3 + 2 * j : 5 + 2 * j]
        d = m - x0[:2]
        q = d @ d
        r = np.sqrt(q)
        H[2 * k : 2 * k + 2, :3] = [[-d[0] / r, -d[1] / r, 0.0], [d[1] / q, -d[0] / q, -1.0]]
        H[2 * k : 2 * k + 2, 3 + 2 * j : 5 + 2 * j] = [[d[0] / r, d[1] / r], [-d[1] / q, d[0] / q]]
        nu[2 * k] = z[k, 0] - r
        nu[2 * k + 1] = wrap_angle(z[k, 1] - (np.arctan2(d[1], d[0]) - x0[2]))
    Rb = np.zeros((4, 4))
    Rb[:2, :2], Rb[2:, 2:] = R[0], R[1]
    S = H @ P0 @ H.T + Rb
    K = P0 @ H.T @ np.linalg.inv(S)
    x_ref = x0 + K @ nu
    IKH = np.eye(n) - K @ H
    P_ref = IKH @ P0 @ IKH.T + K @ Rb @ K.T
    info = slam.update(st, z, R, [1, 3])
    np.testing.assert_allclose(st.mean[:n], x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(st.full_cov, P_ref, rtol=0, atol=1e-13)
    assert np.array_equal(st.full_cov, st.full_cov.T)  # exactly symmetric
    assert info.nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-10)


def test_predict_touches_only_pose_blocks_and_matches_dense():
    slam = EKFSLAM()
    st = slam.initial_state([1.0, 2.0, 0.5], np.diag([0.01, 0.02, 0.03]), capacity=3)
    slam.add_landmark(st, [3.0, 0.3], np.diag([0.05, 0.002]), 0)
    slam.add_landmark(st, [5.0, -0.6], np.diag([0.05, 0.002]), 1)
    P0 = st.full_cov
    x0 = st.mean[: st.dim].copy()
    u = np.array([0.5, 0.1, 0.2])
    Q = np.diag([0.01, 0.005, 0.02])
    slam.predict(st, u, Q)
    F, G = compose_jacobians(x0[:3], u)
    Ff = np.eye(st.dim)
    Ff[:3, :3] = F
    Gf = np.zeros((st.dim, 3))
    Gf[:3] = G
    np.testing.assert_allclose(st.full_cov, Ff @ P0 @ Ff.T + Gf @ Q @ Gf.T, atol=1e-14)
    np.testing.assert_allclose(st.mean[:3], compose(x0[:3], u))
    np.testing.assert_array_equal(st.mean[3 : st.dim], x0[3:])
    np.testing.assert_array_equal(st.full_cov[3:, 3:], P0[3:, 3:])


def test_compose_jacobians_finite_differences():
    a = np.array([0.3, -1.2, 2.5])
    b = np.array([1.1, 0.4, -0.7])
    Ja, Jb = compose_jacobians(a, b)
    np.testing.assert_allclose(Ja, numerical_jacobian(lambda x: compose(x, b), a), atol=1e-7)
    np.testing.assert_allclose(Jb, numerical_jacobian(lambda x: compose(a, x), b), atol=1e-7)


def test_new_landmark_covariance_is_inverse_model_propagation():
    slam = EKFSLAM()
    Pr = np.array([[0.02, 0.005, 0.001], [0.005, 0.03, -0.002], [0.001, -0.002, 0.01]])
    st = slam.initial_state([1.0, -1.0, 0.3], Pr)
    z = np.array([4.0, -0.4])
    R = np.diag([0.09, 0.0004])
    slam.add_landmark(st, z, R, 5)

    def g(v):  # (pose, z) -> landmark
        return np.array([v[0] + v[3] * np.cos(v[2] + v[4]), v[1] + v[3] * np.sin(v[2] + v[4])])

    J = numerical_jacobian(g, np.concatenate([st.mean[:3], z]))
    Pj = np.zeros((5, 5))
    Pj[:3, :3] = Pr
    Pj[3:, 3:] = R
    np.testing.assert_allclose(st.landmark_covs[0], J @ Pj @ J.T, rtol=1e-6)
    np.testing.assert_allclose(st.cov[3:5, :3], J[:, :3] @ Pr, rtol=1e-6)
    np.testing.assert_allclose(st.landmarks[0], g(np.concatenate([st.mean[:3], z])))


@pytest.fixture(scope="module")
def world():
    return synthetic_log(3, n_steps=150, n_landmarks=25)


def test_known_association_maps_and_tracks(world):
    r = EKFSLAM().run(world)
    # every landmark observed is mapped, once (24 of the world's 25: landmark 10 is never in view);
    # every estimate within 0.3 m of its true position (noise 0.1 m, 1 deg)
    assert sorted(r.landmark_ids.tolist()) == sorted(set(world.ids.tolist()))
    seen = set(world.ids.tolist())
    assert len(seen) == 24 and seen < set(world.gt_landmark_ids.tolist())
    err = np.hypot(*(r.landmarks - world.gt_landmarks[r.landmark_ids]).T)
    assert err.max() < 0.3
    pos = np.hypot(*(r.poses[:, :2] - world.gt_poses[:, :2]).T)
    dr = np.hypot(*(world.dead_reckoning()[:, :2] - world.gt_poses[:, :2]).T)
    assert np.sqrt(np.mean(pos**2)) < 0.2 < np.sqrt(np.mean(dr**2))
    assert r.trajectory.shape == (world.odom_times.shape[0], 3)
    assert r.stats["discarded"] == 0


@pytest.mark.parametrize("association", ["ml", "jcbb"])
def test_unknown_association_matches_known_on_clean_world(world, association):
    known = EKFSLAM().run(world)
    unk = EKFSLAM(unknown_association=True, association=association).run(world)
    # one estimated landmark per true landmark: the labels map one-to-one onto the ids
    assert unk.landmarks.shape[0] == known.landmarks.shape[0]
    pairs = {}
    wrong = 0
    for a, i in zip(unk.associations, world.ids):
        if a < 0:
            continue
        if a in pairs and pairs[a] != i:
            wrong += 1
        pairs.setdefault(a, i)
    assert wrong == 0
    assert np.mean(unk.associations >= 0) > 0.97  # at most 3 % discarded as ambiguous
    ek = np.sqrt(np.mean(np.sum((known.poses[:, :2] - world.gt_poses[:, :2]) ** 2, axis=1)))
    eu = np.sqrt(np.mean(np.sum((unk.poses[:, :2] - world.gt_poses[:, :2]) ** 2, axis=1)))
    assert eu < 1.25 * ek + 0.02


def _monte_carlo_nees(q_scale: float = 1.0, runs: int = 12):
    """NEES consistency of 12 seeded runs of 120 steps; the filter is told the motion noise
    ``q_scale`` times the one the data were drawn with."""
    from dataclasses import replace

    vals = []
    for seed in range(runs):
        log = synthetic_log(100 + seed, n_steps=120, n_landmarks=20)
        r = EKFSLAM().run(replace(log, motion_cov=q_scale * log.motion_cov) if q_scale != 1.0 else log)
        vals.append(nees(r.poses[1:], log.gt_poses[1:], r.pose_covs[1:], angle_dims=(2,)))
    return consistency(np.array(vals), 3)


def test_nees_consistency_reduced_monte_carlo():
    # 12 seeded runs of 120 steps whose noise is exactly the filter's model.  A consistent filter
    # keeps the run-average NEES inside the two-sided 95 % chi2(3) bounds at about 95 % of the
    # steps; EKF SLAM's linearization makes it slightly optimistic over long runs, so >= 80 % is
    # required (measured: 85 %, mean NEES 3.83).
    c = _monte_carlo_nees()
    assert c.fraction_inside >= 0.8
    assert 1.5 < c.summary()["mean"] < 4.5
    # control: told a quarter of the motion noise the filter is overconfident and the same check fails
    # (measured: 2.5 % inside, mean 7.8).  Halving it fails too (35 %, mean 5.0); too much noise does
    # not: with 2x or 4x the pose NEES stays inside (96 % / 100 %, means 3.3 / 3.1), since the
    # landmark updates, not the motion model, set the pose covariance here.
    over = _monte_carlo_nees(0.25)
    assert over.fraction_inside < 0.5 and over.summary()["mean"] > 4.5


def _spurious(landmarks, truth, far=1.0):
    d = np.hypot(landmarks[:, None, 0] - truth[None, :, 0], landmarks[:, None, 1] - truth[None, :, 1])
    return int(np.sum(d.min(axis=1) > far))


def test_pruning_removes_false_detections():
    # 0.5 false detections (id -1) per step; the filter ignores ids with unknown association.
    # Existence counters remove the false landmarks the robot looks at again; those it never sees
    # again (outside its later field of view) stay, as in Thrun et al. sec. 13.8.5.
    log = synthetic_log(5, n_steps=120, n_landmarks=20, p_false=0.5)
    assert np.sum(log.ids < 0) > 40
    r = EKFSLAM(unknown_association=True, prune=True).run(log)
    r0 = EKFSLAM(unknown_association=True, prune=False).run(log)
    assert r.stats["pruned_landmarks"] > 0
    s0 = _spurious(r0.landmarks, log.gt_landmarks)
    s1 = _spurious(r.landmarks, log.gt_landmarks)
    assert s0 >= 10 and s1 <= s0 // 3
    # every true landmark that was seen survives
    seen = np.unique(log.ids[log.ids >= 0])
    g = log.gt_landmarks[seen]
    d = np.hypot(g[:, None, 0] - r.landmarks[None, :, 0], g[:, None, 1] - r.landmarks[None, :, 1])
    assert np.all(d.min(axis=1) < 0.5)


def test_interrupt_keeps_steps_done(world):
    def stop(s, state, info):
        if s == 9:
            raise KeyboardInterrupt

    r = EKFSLAM().run(world, callback=stop)
    assert r.stats["interrupted"] and r.poses.shape == (9, 3)
    assert np.all(r.odom_times < world.times[9])


def test_input_validation():
    with pytest.raises(ValueError):
        EKFSLAMConfig(association="magic")
    with pytest.raises(ValueError):
        EKFSLAMConfig(gate=0.999, new_landmark=0.99)
    slam = EKFSLAM()
    st = slam.initial_state()
    with pytest.raises(ValueError):
        slam.predict(st, np.zeros(2), np.eye(3))
    with pytest.raises(ValueError):
        slam.update(st, np.zeros((2, 2)), np.zeros((1, 2, 2)), [0, 1])
    with pytest.raises(ValueError):
        EKFSLAMState(np.zeros(2))


def test_landmark_started_from_a_bad_sighting_is_started_again():
    from pfslam.slam.frontends.base import log_from_increments

    # standing at the origin: a landmark at (2, 0) first seen 0.4 rad off, then 20 times correctly
    P = 22
    inc = np.zeros((P - 1, 3))
    cov = np.broadcast_to(1e-10 * np.eye(3), (P - 1, 3, 3)).copy()
    z = np.array([[2.0, 0.4]] + [[2.0, 0.0]] * 20)
    R = np.diag([0.02**2, 0.005**2])
    log = log_from_increments(np.arange(P, dtype=float), inc, cov, np.arange(1, P), z, R, np.full(21, 7))
    good = EKFSLAM().run(log)
    np.testing.assert_allclose(good.landmarks[0], [2.0, 0.0], atol=1e-3)
    assert good.landmark_seen[0] == 20 and good.landmark_ids.tolist() == [7]
    stuck = EKFSLAM(reinitialize_seen=0).run(log)
    np.testing.assert_allclose(stuck.landmarks[0], [2 * np.cos(0.4), 2 * np.sin(0.4)], atol=1e-3)
    assert stuck.landmark_seen[0] == 1
    with pytest.raises(ValueError, match="reinitialize_seen"):
        EKFSLAMConfig(reinitialize_seen=-1)
