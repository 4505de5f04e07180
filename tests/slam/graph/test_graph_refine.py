"""Tests of the laser loop-closure refiner (pfslam.slam.graph.refine) on a simulated office with loops."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.eval.trajectory import ate
from pfslam.geometry import between
from pfslam.sim import scenario
from pfslam.sim.world import make_office
from pfslam.slam.graph.refine import (
    RefineParams,
    _final_optimize,
    _Graph,
    _match,
    _optimize,
    _reverse_score,
    _trust_group,
    keyframe_indices,
    reference_points,
    refine_trajectory,
    scan_points,
)

PARAMS = RefineParams(match_range=12.0)


@pytest.fixture(scope="module")
def office_run():
    """Two laps of the corridors of a small (24 m x 18 m) office, 2 Hz scans of 180 beams to 12 m,
    odometry noise twice the simulator's default: the odometry drifts to ~1 m ATE."""
    return scenario.simulate(
        1,
        world=make_office(1, 24, 18),
        n_loops=2,
        visit_rooms=0.0,
        rate=2.0,
        lidar={"n_beams": 180, "max_range": 12.0},
        alpha=[0.02, 0.005, 0.02, 0.005],
    )


@pytest.fixture(scope="module")
def refined(office_run):
    return refine_trajectory(office_run.scans, office_run.odom_poses, params=PARAMS)


def test_refiner_brings_ate_to_bound(office_run, refined):
    """From the drifted odometry (ATE RMSE ~0.96 m for this seed) the refiner reaches ATE RMSE < 0.05 m
    and max < 0.12 m; measured 0.021 m / 0.047 m.  It closes loops (>= 20 accepted)."""
    r = office_run
    poses, info = refined
    a0 = ate(r.timestamps, r.odom_poses, r.timestamps, r.true_poses).summary()
    a1 = ate(r.timestamps, poses, r.timestamps, r.true_poses).summary()
    assert a0["ate_rmse"] > 0.5
    assert a1["ate_rmse"] < 0.05
    assert a1["ate_max"] < 0.12
    assert info.loops.shape[0] >= 20
    assert poses.shape == r.odom_poses.shape


def test_accepted_loops_are_correct(office_run, refined):
    """Every accepted loop edge agrees with the true relative pose to 0.15 m and 0.03 rad."""
    _, info = refined
    T = office_run.true_poses[info.keyframes]
    loop = np.abs(info.graph.edges[:, 0] - info.graph.edges[:, 1]) != 1
    err = between(
        between(T[info.graph.edges[loop, 0]], T[info.graph.edges[loop, 1]]), info.graph.measurements[loop]
    )
    assert np.hypot(err[:, 0], err[:, 1]).max() < 0.15
    assert np.abs(err[:, 2]).max() < 0.03


def test_wrong_candidates_rejected(office_run):
    """Verification against true poses.  A keyframe's scan matched against the submap of a keyframe 6-12 m
    away (a wrong candidate, searched over a 3 m window round that submap, the true place excluded):
    at most 1 in 4 passes the three tests (score, uniqueness, reverse score) at the default thresholds
    -- measured 6 of 30; the simulated office's bare, repeated corridors fool the tests far more often
    than the real logs do (0 of 30 on Intel and on ACES), and the rest is left to the robust kernel
    (see test_accepted_loops_are_correct).  Matched against a keyframe of the other lap within 0.5 m:
    always accepted, within 0.1 m and 0.03 rad of the truth."""
    r = office_run
    p = PARAMS
    kf = keyframe_indices(r.odom_poses, p.keyframe_distance, p.keyframe_angle)
    T = r.true_poses[kf]
    pts = [scan_points(r.scans[k], max_range=p.match_range, spacing=p.point_spacing) for k in kf]
    refs = [
        reference_points(r.scans[k], max_range=p.match_range, max_gap=p.ref_max_gap, spacing=p.resolution)
        for k in kf
    ]

    def accepted(m, i, j):
        if m is None or m.score < p.min_score or m.second > p.max_ambiguity * m.score:
            return False
        rev = _reverse_score(refs, T, range(max(0, j - p.loop_submap), j + 1), j, m.pose, pts[i], T[i], p)
        return rev >= p.min_reverse_score

    rng = np.random.default_rng(0)
    n = len(kf)
    wrong, right, n_wrong_ok = 0, 0, 0
    for _ in range(600):
        i, j = sorted(rng.choice(n, 2, replace=False))
        if j - i < p.loop_min_separation:
            continue
        d = np.hypot(*(T[i, :2] - T[j, :2]))
        ref = range(max(0, i - p.loop_submap), min(n, i + p.loop_submap + 1))
        if 6.0 < d < 12.0 and wrong < 30:
            guess = T[j] + np.array([*(T[i, :2] - T[j, :2]) * (1 - 2.5 / d), 0.0])  # window misses j
            m = _match(refs, T, ref, pts[j], guess, 3.0, 0.3, p, 20.0)
            n_wrong_ok += accepted(m, i, j)
            wrong += 1
        elif d < 0.5 and right < 8:
            m = _match(refs, T, ref, pts[j], T[j] + np.array([0.4, -0.3, 0.1]), 1.0, 0.3, p, 20.0)
            assert accepted(m, i, j), (i, j, m)
            e = between(T[j], m.pose)
            assert np.hypot(e[0], e[1]) < 0.1 and abs(e[2]) < 0.03
            right += 1
    assert wrong >= 20 and right >= 3
    assert n_wrong_ok <= 0.25 * wrong


def test_no_loops_keeps_odometry_shape():
    """A straight run without revisits: no loop candidates, and the refined trajectory is the input
    where the scan matches confirm it (a corridor, matched against itself)."""
    from pfslam.types import LaserScan

    K = 40
    poses = np.column_stack([0.2 * np.arange(K), np.zeros(K), np.zeros(K)])
    ang = np.linspace(-np.pi / 2, np.pi / 2, 181)
    scans = []
    for k in range(K):
        # walls at y = +-1 and a wall across at x = 12
        with np.errstate(divide="ignore"):
            ry = np.where(np.sin(ang) != 0, 1.0 / np.abs(np.sin(ang)), np.inf)
            rx = np.where(np.cos(ang) > 0, (12.0 - poses[k, 0]) / np.cos(ang), np.inf)
        rr = np.minimum(np.minimum(ry, rx), 30.0)
        scans.append(LaserScan(float(k), rr, ang, 30.0, poses[k].copy(), poses[k].copy()))
    out, info = refine_trajectory(scans, poses, params=PARAMS)
    assert info.loops.shape[0] == 0 and info.candidates == 0
    np.testing.assert_allclose(out, poses, atol=0.06)


def test_bad_inputs(office_run):
    with pytest.raises(ValueError, match="poses"):
        refine_trajectory(office_run.scans[:5], np.zeros((4, 3)))
    with pytest.raises(ValueError):
        RefineParams(resolution=0.0)
    with pytest.raises(ValueError):
        RefineParams(robust="tukey")


def test_odometry_guess_repairs_a_gross_turn_of_the_initial_trajectory(office_run, refined):
    """An initial trajectory (the odometry) given a 12 deg turn at one scan of the first lap, as a grid
    SLAM update fooled by a look-alike makes: the odometry edge there, matched from the scans' own
    odometry increment (``odometry_guess``, the default), loses the turn, and the result is as good as
    from the odometry itself (ATE RMSE < 0.05 m; measured equal to within 1 mm); matched only from the
    initial increment (0.15 rad window), and without the graduated final optimization, the turn stays
    in the graph; with it (``gnc_steps``, the default) the loops take the turn out even then (measured
    0.018 m)."""
    import dataclasses

    from pfslam.geometry import compose

    r = office_run
    k0 = 60
    bad = r.odom_poses.copy()
    bad[k0:] = compose(bad[k0 - 1], compose(np.array([0.0, 0.0, np.radians(12.0)]),
                                            between(r.odom_poses[k0 - 1], r.odom_poses[k0:])))  # fmt: skip
    a_ref = ate(r.timestamps, refined[0], r.timestamps, r.true_poses).summary()["ate_rmse"]
    with_guess, _ = refine_trajectory(r.scans, bad, params=PARAMS)
    a1 = ate(r.timestamps, with_guess, r.timestamps, r.true_poses).summary()["ate_rmse"]
    assert a1 < 0.05 and abs(a1 - a_ref) < 0.01
    off = dataclasses.replace(PARAMS, odometry_guess=False, gnc_steps=0)
    without, _ = refine_trajectory(r.scans, bad, params=off)
    a2 = ate(r.timestamps, without, r.timestamps, r.true_poses).summary()["ate_rmse"]
    assert a2 > 2 * a1 + 0.02
    gnc_only, _ = refine_trajectory(r.scans, bad, params=dataclasses.replace(PARAMS, odometry_guess=False))
    a3 = ate(r.timestamps, gnc_only, r.timestamps, r.true_poses).summary()["ate_rmse"]
    assert a3 < 0.05


def _group_case(olds, *, off_last=(0.0, 0.0, 0.0)):
    """A trajectory along x whose keyframes 100-109 carry one rigid error (2 m along x, 1 deg) relative
    to the true poses, and loop edges from keyframes 100-109 to the old keyframes ``olds``, measured
    from the truth (the last one perturbed by ``off_last``)."""
    from pfslam.geometry import compose

    true = np.column_stack([np.arange(110.0), np.zeros(110), np.zeros(110)])
    true[60:, 1] = 5.0  # the second pass runs beside the first
    err = np.array([2.0, 0.0, np.radians(1.0)])
    est = true.copy()
    est[100:] = compose(err, true[100:])
    g = _Graph()
    for k in range(1, 110):
        g.add(k - 1, k, between(est[k - 1], est[k]), 400.0 * np.eye(3), False)  # matched, 5 cm
    loops, trusted = [], []
    for n, (i, j) in enumerate(zip(olds, range(100, 100 + len(olds)), strict=True)):
        z = between(true[i], true[j])
        if n == len(olds) - 1:
            z = compose(z, np.asarray(off_last))
        g.add(i, j, z, 400.0 * np.eye(3), True)
        loops.append((i, j))
        trusted.append(False)
    return loops, g, trusted, est


def test_consistent_loop_group_is_trusted():
    """Loop edges that call for one correction of the estimate's last stretch, into two parts of the old
    map, become trusted (exempt from the robust kernel); into one part only (what a corridor aliasing
    along itself gives), or with the newest edge disagreeing by 0.5 m, they do not.  Trusted, the
    optimizer moves the stretch most of the way to the loops (all edges of equal weight: keyframe 102
    ends under 1 m from the truth, measured 0.12 m); under DCS alone it stays 2.5 m off."""
    p = RefineParams(group_size=4)
    loops, g, trusted, est = _group_case([40, 41, 42, 90, 91])
    assert _trust_group(loops, g, trusted, est, 104, p) == [0, 1, 2, 3, 4] and all(trusted)
    loops, g, trusted, est = _group_case([40, 41, 42, 43, 44])
    assert _trust_group(loops, g, trusted, est, 104, p) == [] and not any(trusted)
    loops, g, trusted, est = _group_case([40, 41, 42, 90, 91], off_last=(0.5, 0.0, 0.0))
    assert _trust_group(loops, g, trusted, est, 104, p) == [] and not any(trusted)
    loops, g, trusted, est = _group_case([40, 41, 90])  # fewer than group_size
    assert _trust_group(loops, g, trusted, est, 102, p) == []
    loops, g, trusted, est = _group_case([40, 41, 42, 90, 91])
    free, _, _ = _optimize(g, est.copy(), p, trusted)
    _trust_group(loops, g, trusted, est, 104, p)
    fixed, _, _ = _optimize(g, est.copy(), p, trusted)
    truth_102 = np.array([102.0, 5.0])
    assert np.hypot(*(free[102, :2] - truth_102)) > 1.9
    assert np.hypot(*(fixed[102, :2] - truth_102)) < 1.0


def test_graduated_final_optimization_closes_what_dcs_discounts():
    """The 2 m loop of the case above, every edge under DCS: the plain final optimization leaves
    keyframe 102 2.5 m off (every loop gets a weight near 0); with ``gnc_steps`` 3 (kernel widths
    1000, 100, 10, then 1) the loops pull first, and it ends under 0.5 m from the truth (measured 0.011
    m) with the three loops into keyframes 40-42 at weight 1 (the two into keyframes 90 and 91, tied to
    the stretch by the few strong odometry edges that hold its error, end discounted; measured 0)."""
    loops, g, trusted, est = _group_case([40, 41, 42, 90, 91])
    plain, w0, _ = _final_optimize(g, est.copy(), RefineParams(gnc_steps=0), trusted)
    grad, w3, _ = _final_optimize(g, est.copy(), RefineParams(gnc_steps=3), trusted)
    truth_102 = np.array([102.0, 5.0])
    loop_rows = np.flatnonzero(g.is_loop)
    assert np.hypot(*(plain[102, :2] - truth_102)) > 1.9 and w0[loop_rows].max() < 0.1
    assert np.hypot(*(grad[102, :2] - truth_102)) < 0.5 and np.sum(w3[loop_rows] > 0.5) >= 3
