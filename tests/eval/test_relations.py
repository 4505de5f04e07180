"""Relation error (Kümmerle et al. 2009): known answers on synthetic trajectories, then the real data.

Real-data figures are those of ``../shared/datasets/README.md`` (the odometry alone against the
semi-real relations, Killian's odometry against the Kümmerle relations), checked to their printed
precision (half a unit of the last printed digit).
"""

from __future__ import annotations

from functools import cache
from types import SimpleNamespace

import numpy as np
import pytest

from pfslam.eval.relations import RelationError, relation_error
from pfslam.geometry import between, compose, wrap_angle

SUMMARY_KEYS = {
    "n",
    "unmatched",
    "trans_mean",
    "trans_std",
    "trans_max",
    "trans_sq_mean",
    "rot_mean_deg",
    "rot_std_deg",
    "rot_max_deg",
    "rot_sq_mean",
}


def _trajectory(n=120, seed=0):
    rng = np.random.default_rng(seed)
    steps = np.column_stack([rng.uniform(0.1, 0.5, n), rng.normal(0, 0.05, n), rng.normal(0, 0.2, n)])
    poses = np.zeros((n, 3))
    for k in range(1, n):
        poses[k] = compose(poses[k - 1], steps[k])
    t = 1.0e9 + 0.2 * np.arange(n) + 0.0137  # IPC-like timestamps
    return t, poses


def _relations(t, poses, pairs):
    i = np.array([p[0] for p in pairs])
    j = np.array([p[1] for p in pairs])
    return SimpleNamespace(t1=t[i], t2=t[j], delta=between(poses[i], poses[j]))


def _pairs(n, span=10):
    out = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + span + 1))]
    out += [(n - 1, 0), (5, n - 3)]  # backwards and long-range relations
    return out


def test_identity_gives_zero_error():
    t, x = _trajectory()
    rel = _relations(t, x, _pairs(len(t)))
    res = relation_error(t, x, rel)
    s = res.summary()
    assert set(s) == SUMMARY_KEYS
    assert s["n"] == len(rel.t1) and s["unmatched"] == 0
    assert s["trans_max"] < 1e-9 and s["rot_max_deg"] < 1e-9
    assert res.error.shape == (s["n"], 3) and res.trans.shape == (s["n"],)


def test_invariant_to_a_global_rigid_transform():
    t, x = _trajectory()
    rel = _relations(t, x, _pairs(len(t)))
    moved = compose(np.array([12.0, -7.0, 2.5]), x)
    assert relation_error(t, moved, rel).summary()["trans_max"] < 1e-9


def test_constant_heading_offset_gives_known_translational_error():
    # same positions, every heading off by phi: the relative translation is rotated by -phi, so
    # |e_xy| = 2 |d| sin(phi / 2) with d the true relative translation, and e_theta = 0.
    t, x = _trajectory()
    pairs = _pairs(len(t))
    rel = _relations(t, x, pairs)
    phi = np.radians(5.0)
    est = x.copy()
    est[:, 2] = wrap_angle(est[:, 2] + phi)
    res = relation_error(t, est, rel)
    d = np.hypot(rel.delta[:, 0], rel.delta[:, 1])
    np.testing.assert_allclose(res.trans, 2 * d * np.sin(phi / 2), atol=1e-12)
    np.testing.assert_allclose(res.rot, 0.0, atol=1e-12)


def test_heading_drift_gives_known_rotational_error_and_squared_means():
    t, x = _trajectory()
    pairs = _pairs(len(t))
    rel = _relations(t, x, pairs)
    w = 0.002  # rad per pose, positions unchanged
    est = x.copy()
    est[:, 2] = wrap_angle(est[:, 2] + w * np.arange(len(t)))
    res = relation_error(t, est, rel)
    gap = np.array([abs(j - i) for i, j in pairs], dtype=float)
    np.testing.assert_allclose(res.rot, w * gap, atol=1e-12)
    s = res.summary()
    assert s["rot_mean_deg"] == pytest.approx(np.degrees(w * gap).mean(), rel=1e-10)
    assert s["rot_std_deg"] == pytest.approx(np.degrees(w * gap).std(), rel=1e-10)
    assert s["rot_max_deg"] == pytest.approx(np.degrees(w * gap.max()), rel=1e-10)
    assert s["rot_sq_mean"] == pytest.approx(np.mean(np.degrees(w * gap) ** 2), rel=1e-10)  # deg²
    assert s["trans_sq_mean"] == pytest.approx(np.mean(res.trans**2), rel=1e-12)


def test_scaled_positions_give_known_error():
    t, x = _trajectory()
    rel = _relations(t, x, _pairs(len(t)))
    est = x.copy()
    est[:, :2] *= 1.05
    res = relation_error(t, est, rel)
    d = np.hypot(rel.delta[:, 0], rel.delta[:, 1])
    np.testing.assert_allclose(res.trans, 0.05 * d, atol=1e-12)
    s = res.summary()
    assert s["trans_mean"] == pytest.approx(0.05 * d.mean(), rel=1e-10)
    assert s["trans_max"] == pytest.approx(0.05 * d.max(), rel=1e-10)


def test_unmatched_relations_are_counted_and_left_out():
    t, x = _trajectory(50)
    pairs = _pairs(50, span=3)
    rel = _relations(t, x, pairs)
    t1 = rel.t1.copy()
    t2 = rel.t2.copy()
    t1[:4] += 2e-3  # off by more than 1 ms: unmatched
    t2[4:7] -= 1.5e-3  # unmatched
    t1[7:10] += 0.9e-3  # within 1 ms: matched, to the right pose
    res = relation_error(t, x, (t1, t2, rel.delta))
    assert res.unmatched == 7
    assert res.n == len(pairs) - 7
    np.testing.assert_array_equal(res.index, np.arange(7, len(pairs)))
    assert res.summary()["trans_max"] < 1e-9
    # a looser tolerance matches them all
    assert relation_error(t, x, (t1, t2, rel.delta), tol=3e-3).unmatched == 0


def test_unsorted_trajectory_and_empty_result():
    t, x = _trajectory(40)
    rel = _relations(t, x, _pairs(40, 4))
    perm = np.random.default_rng(2).permutation(40)
    assert relation_error(t[perm], x[perm], rel).summary()["trans_max"] < 1e-9
    none = relation_error(t + 10.0, x, rel)
    assert none.n == 0 and none.unmatched == len(rel.t1)
    assert np.isnan(none.summary()["trans_mean"])


def test_bad_shapes_raise():
    t, x = _trajectory(10)
    rel = _relations(t, x, [(0, 1)])
    with pytest.raises(ValueError, match="poses"):
        relation_error(t, x[:5], rel)
    with pytest.raises(ValueError, match="delta"):
        relation_error(t, x, (rel.t1, rel.t2, np.zeros((1, 2))))
    with pytest.raises(ValueError, match="relations"):
        relation_error(t, x, 3.0)


# ------------------------------------------------------------------------------------ real data

SITES = {
    # name: (file stem, trans mean, trans std, rot mean [deg], decimals of (mean, std), of rot)
    "intel": ("intel", 2.67, 9.32, 19.8, 2, 1),
    "aces": ("aces", 0.61, 2.31, 3.4, 2, 1),
    "fr079": ("freiburg-079", 0.43, 3.76, 3.8, 2, 1),
    "fr101": ("freiburg-101", 0.55, 1.89, 6.5, 2, 1),
    "fr-campus": ("freiburg-campus", 12.0, 56.0, 9.0, 1, 1),
    "inf-corridor": ("infinite-corridor", 0.40, 1.79, 0.6, 2, 1),
}


def _close(value: float, printed: float, decimals: int) -> bool:
    return abs(value - printed) <= 0.5 * 10.0**-decimals + 1e-12


@cache
def _read_relations(path):
    from pfslam.datasets.relations import read_relations

    return read_relations(path)


@cache
def _odometry(path):
    """Timestamps and the laser pose of every scan of a CARMEN log."""
    from pfslam.datasets.carmen import iter_carmen
    from pfslam.types import LaserScan

    t, p = [], []
    for rec in iter_carmen(path):
        if isinstance(rec, LaserScan):
            t.append(rec.timestamp)
            p.append(rec.laser_pose)
    return np.asarray(t), np.asarray(p)


@pytest.mark.dataset
@pytest.mark.parametrize("site", sorted(SITES))
def test_semi_real_reference_scores_zero(site, dataset_path):
    from pfslam.datasets.tum import read_tum

    stem = SITES[site][0]
    rel = _read_relations(dataset_path(f"laser/semi-real/{stem}.relations.gz"))
    t, x = read_tum(dataset_path(f"laser/semi-real/{stem}.reference.tum.gz"))
    s = relation_error(t, x, rel).summary()
    assert s["unmatched"] == 0 and s["n"] == len(rel.t1)
    assert s["trans_mean"] < 1e-4  # the files keep 6 decimals
    assert s["rot_mean_deg"] < 1e-3


@pytest.mark.dataset
@pytest.mark.parametrize("site", sorted(SITES))
def test_semi_real_odometry_matches_readme(site, dataset_path):
    stem, mean, std, rot, dec, rdec = SITES[site]
    rel = _read_relations(dataset_path(f"laser/semi-real/{stem}.relations.gz"))
    t, x = _odometry(dataset_path(f"laser/semi-real/{stem}.clf.gz"))
    res = relation_error(t, x, rel)
    assert isinstance(res, RelationError)
    s = res.summary()
    assert s["unmatched"] == 0
    assert _close(s["trans_mean"], mean, dec), s
    assert _close(s["trans_std"], std, dec), s
    assert _close(s["rot_mean_deg"], rot, rdec), s


@pytest.mark.dataset
def test_killian_odometry_matches_readme(dataset_path):
    rel = _read_relations(dataset_path("laser/mit-killian/mit-killian.relations"))
    t, x = _odometry(dataset_path("laser/mit-killian/killian.clf.gz"))
    assert len(t) == 3873
    s = relation_error(t, x, rel).summary()
    assert s["n"] == 658
    assert s["unmatched"] == 4677 - 658
    assert _close(s["trans_mean"], 0.93, 2), s
    assert _close(s["trans_std"], 3.99, 2), s
    assert _close(s["trans_max"], 25.6, 1), s
    assert _close(s["rot_mean_deg"], 1.38, 2), s
