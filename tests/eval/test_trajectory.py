"""Known answers for timestamp association, SE(2) alignment, ATE and RPE."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.eval.trajectory import align_se2, associate, ate, nearest_indices, rpe
from pfslam.geometry import compose, inverse, wrap_angle


def _random_walk(rng, n=200):
    steps = np.column_stack([rng.uniform(0.05, 0.3, n), rng.normal(0, 0.02, n), rng.normal(0, 0.1, n)])
    poses = np.zeros((n, 3))
    for k in range(1, n):
        poses[k] = compose(poses[k - 1], steps[k])
    return poses


# ------------------------------------------------------------------------------------- matching


def test_nearest_indices_unsorted_with_tolerance():
    ts = np.array([3.0, 1.0, 2.0, 10.0])
    q = np.array([0.9995, 2.0008, 2.5, 10.0, -5.0, 3.0011])
    got = nearest_indices(ts, q, tol=1e-3)
    np.testing.assert_array_equal(got, [1, 2, -1, 3, -1, -1])


def test_nearest_indices_exactly_one_ms_at_large_timestamps():
    # 1 ms apart in the file; in float64 the difference of two ~1e9 s stamps is not exactly 1e-3
    ts = np.array([1031745824.658, 1031745830.000])
    q = np.array([1031745824.659, 1031745824.6585, 1031745824.6602])
    np.testing.assert_array_equal(nearest_indices(ts, q, tol=1e-3), [0, 0, -1])
    np.testing.assert_array_equal(nearest_indices(ts, q, tol=0.0), [-1, -1, -1])


def test_nearest_indices_empty_and_bad_shapes():
    assert nearest_indices(np.zeros(0), np.array([1.0])).tolist() == [-1]
    with pytest.raises(ValueError, match="timestamps"):
        nearest_indices(np.zeros((2, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="tol"):
        nearest_indices(np.zeros(2), np.zeros(2), tol=-1.0)


def test_associate_one_to_one_and_unmatched():
    t_ref = np.arange(10.0)
    # two estimates near ref 3 (only the closer keeps it), one off by more than tol
    t_est = np.array([0.0, 3.0004, 2.9998, 5.002, 9.0])
    ie, ir = associate(t_est, t_ref, tol=1e-3)
    np.testing.assert_array_equal(ie, [0, 2, 4])
    np.testing.assert_array_equal(ir, [0, 3, 9])


def test_associate_shuffled_reference():
    rng = np.random.default_rng(1)
    t_ref = np.arange(50.0)
    perm = rng.permutation(50)
    ie, ir = associate(t_ref + 1e-4, t_ref[perm], tol=1e-3)
    np.testing.assert_array_equal(ie, np.arange(50))
    np.testing.assert_array_equal(perm[ir], np.arange(50))


# ------------------------------------------------------------------------------------ alignment


@pytest.mark.parametrize(
    "g", [(3.0, -2.0, 0.7), (-10.0, 4.0, -2.9), (0.0, 0.0, 0.0), (1.0, 1.0, np.pi - 1e-3)]
)
def test_align_recovers_known_transform_exactly(g):
    rng = np.random.default_rng(7)
    ref = _random_walk(rng)
    est = compose(np.array(g), ref)  # estimate = G ⊕ reference
    t = align_se2(est, ref)
    np.testing.assert_allclose(t[:2], inverse(np.array(g))[:2], atol=1e-10)
    assert abs(wrap_angle(t[2] - inverse(np.array(g))[2])) < 1e-12
    res = ate(np.arange(len(ref)), est, np.arange(len(ref)), ref)
    assert res.summary()["ate_rmse"] < 1e-10
    assert res.summary()["heading_max_deg"] < 1e-9


def test_align_is_least_squares_optimum():
    rng = np.random.default_rng(3)
    ref = _random_walk(rng)
    est = compose(np.array([1.0, 2.0, 0.3]), ref)
    est[:, :2] += rng.normal(0, 0.2, (len(ref), 2))
    t = align_se2(est, ref)

    def cost(tr):
        a = compose(tr, est)
        return np.sum((a[:, :2] - ref[:, :2]) ** 2)

    c0 = cost(t)
    for k in range(3):
        for h in (1e-4, -1e-4):
            d = np.zeros(3)
            d[k] = h
            assert cost(t + d) > c0


def test_ate_constant_offset_without_alignment():
    rng = np.random.default_rng(5)
    ref = _random_walk(rng)
    est = ref.copy()
    est[:, 0] += 0.3
    est[:, 1] -= 0.4
    est[:, 2] = wrap_angle(est[:, 2] + np.radians(2.0))
    t = np.linspace(0, 100, len(ref))
    s = ate(t, est, t, ref, align=False).summary()
    assert s["n"] == len(ref) and s["unmatched"] == 0
    for k in ("ate_rmse", "ate_mean", "ate_max", "ate_median"):
        assert s[k] == pytest.approx(0.5, abs=1e-12)
    assert s["heading_mean_deg"] == pytest.approx(2.0, abs=1e-9)
    # alignment removes a pure translation completely (positions only, heading stays)
    sa = ate(t, est, t, ref, align=True).summary()
    assert sa["ate_rmse"] < 1e-10


def test_ate_counts_unmatched_and_checks_shapes():
    ref = np.zeros((5, 3))
    t = np.arange(5.0)
    res = ate(t + np.array([0, 0, 0.01, 0, 0]), ref, t, ref, align=False)
    assert res.n == 4 and res.unmatched == 1
    with pytest.raises(ValueError, match="est"):
        ate(t, np.zeros((4, 3)), t, ref)
    with pytest.raises(ValueError, match="ref"):
        ate(t, ref, t, np.zeros((5, 2)))


# ------------------------------------------------------------------------------------------ RPE


def _line(n=101, step=0.1):
    ref = np.zeros((n, 3))
    ref[:, 0] = step * np.arange(n)
    return ref


def test_rpe_scale_error_over_distance_time_and_frames():
    ref = _line()
    est = ref.copy()
    est[:, 0] *= 1.1  # 10 % too long: 0.1 m error per metre
    t = np.arange(len(ref)) * 0.5
    r = rpe(t, est, t, ref, delta=1.0, unit="m")
    assert r.n == len(ref) - 10
    np.testing.assert_array_equal(r.j - r.i, 10)
    np.testing.assert_allclose(r.trans, 0.1, atol=1e-12)
    np.testing.assert_allclose(r.rot, 0.0, atol=1e-15)
    rf = rpe(t, est, t, ref, delta=10, unit="frames")
    np.testing.assert_allclose(rf.trans, 0.1, atol=1e-12)
    rs = rpe(t, est, t, ref, delta=2.5, unit="s")  # 5 frames
    np.testing.assert_allclose(rs.trans, 0.05, atol=1e-12)
    assert rs.summary()["trans_rmse"] == pytest.approx(0.05, abs=1e-12)


def test_rpe_invariant_to_global_transform_and_sees_heading_drift():
    rng = np.random.default_rng(11)
    ref = _random_walk(rng)
    t = np.arange(len(ref), dtype=float)
    est = compose(np.array([5.0, -3.0, 1.2]), ref)
    r = rpe(t, est, t, ref, delta=1.0, unit="m")
    assert r.n > 100
    assert r.summary()["trans_max"] < 1e-10 and r.summary()["rot_max_deg"] < 1e-9
    # a heading drift of 0.01 rad per frame: rotational RPE over 7 frames is 0.07 rad
    drift = ref.copy()
    drift[:, 2] = wrap_angle(drift[:, 2] + 0.01 * np.arange(len(ref)))
    r7 = rpe(t, drift, t, ref, delta=7, unit="frames")
    np.testing.assert_allclose(r7.rot, 0.07, atol=1e-12)


def test_rpe_rejects_bad_arguments():
    ref = _line(5)
    t = np.arange(5.0)
    with pytest.raises(ValueError, match="unit"):
        rpe(t, ref, t, ref, delta=1.0, unit="km")
    with pytest.raises(ValueError, match="delta"):
        rpe(t, ref, t, ref, delta=0.0)
    with pytest.raises(ValueError, match="integer"):
        rpe(t, ref, t, ref, delta=1.5, unit="frames")
