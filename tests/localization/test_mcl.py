"""Monte Carlo localization on a small simulated world: tracking, global localization, kidnapping,
determinism and defined behaviour on bad input.

The world (``conftest.py``) is 12 m x 8 m, three rooms, no symmetry; the lidar sees 360 deg with
2 cm noise, 2 % random and 2 % max-range readings; odometry drifts with alpha = (0.01, 0.001, 0.01,
0.001).  Tolerances are stated at each test; all seeds are fixed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.geometry import between, compose
from pfslam.localization import MCL, BeamParams, FieldParams, KLDConfig, MCLState
from pfslam.models import BeamModel, LikelihoodFieldModel, OdometryMotionModel
from pfslam.types import LaserScan

ALPHA = (0.05, 0.005, 0.02, 0.005)


def lf(sigma=0.05):
    return LikelihoodFieldModel(sigma_hit=sigma, z_hit=0.95, z_rand=0.05, max_range=10.0)


def make(scenario, **kw):
    base = dict(
        n_particles=500,
        update_min_d=0.0,
        update_min_a=0.0,
        max_beams=60,
        extra_noise=[(0.5, 0.02, 0.02)],
        alpha_fast=0.0,
    )
    base.update(kw)
    sensor = base.pop("sensor", lf())
    return MCL(scenario.grid, OdometryMotionModel(ALPHA), sensor, **base)


def make_global(scenario, n_max=20000, **kw):
    return make(
        scenario,
        coarse_sensor_model=lf(0.3),
        kld=KLDConfig(n_min=300, n_max=n_max),
        min_ess=0.1,
        alpha_fast=0.1,
        alpha_slow=0.001,
        inject_threshold=0.5,
        **kw,
    )


def pos_err(poses, true):
    return np.hypot(poses[:, 0] - true[:, 0], poses[:, 1] - true[:, 1])


def test_tracking_stays_on_the_true_path(scenario):
    """Start at the true pose: median error < 1 cm, max < 5 cm, heading within 1 deg (lidar sigma 2 cm)."""
    mcl = make(scenario)
    res = mcl.run(
        scenario.scans,
        np.random.default_rng(0),
        initial_pose=scenario.true[0],
        initial_cov=(1e-4, 1e-4, 1e-4),
    )
    assert res.poses.shape == (len(scenario.scans), 3) and res.updated.all()
    e = pos_err(res.poses, scenario.true)
    dth = np.abs(between(scenario.true, res.poses)[:, 2])
    assert np.median(e) < 0.01
    assert e.max() < 0.05
    assert np.degrees(dth.max()) < 1.0
    assert res.converged.all()
    # odometry alone drifts much further
    odo_err = pos_err(compose(scenario.true[0], between(scenario.odom[0], scenario.odom)), scenario.true)
    assert odo_err.max() > 5 * e.max()


def test_tracking_with_the_beam_model(scenario):
    mcl = make(
        scenario,
        sensor=BeamModel(
            z_hit=0.8, z_short=0.05, z_max=0.05, z_rand=0.1, sigma_hit=0.05, lambda_short=0.5, max_range=10.0
        ),
        n_particles=300,
        max_beams=30,
    )
    assert mcl.backend.endswith("beam")
    res = mcl.run(
        scenario.scans[:120],
        np.random.default_rng(1),
        initial_pose=scenario.true[0],
        initial_cov=(1e-4, 1e-4, 1e-4),
    )
    e = pos_err(res.poses, scenario.true[:120])
    assert np.median(e) < 0.02 and e.max() < 0.08


def test_tracking_through_a_generic_sensor_model(scenario):
    """Any object with log_likelihood(grid, laser_poses, z, angles) works (slow path, same answers)."""

    class Generic:
        def __init__(self):
            self.m = lf()

        def log_likelihood(self, grid, poses, z, angles):
            return self.m.log_likelihood(grid, poses, z, angles)

    mcl = make(scenario, sensor=Generic(), n_particles=200)
    assert mcl.backend.endswith("generic")
    res = mcl.run(
        scenario.scans[:60],
        np.random.default_rng(2),
        initial_pose=scenario.true[0],
        initial_cov=(1e-4, 1e-4, 1e-4),
    )
    assert pos_err(res.poses, scenario.true[:60]).max() < 0.06


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_global_localization_converges(scenario, seed):
    """Uniform initial belief over the 90 m^2 of free space: within 0.2 m and 5 deg after 10 updates."""
    mcl = make_global(scenario)
    res = mcl.run(scenario.scans[:40], np.random.default_rng(seed))
    assert res.n_particles[0] == 20000
    e = pos_err(res.poses, scenario.true[:40])
    dth = np.abs(between(scenario.true[:40], res.poses)[:, 2])
    assert (e[10:] < 0.2).all() and np.degrees(dth[10:]).max() < 5.0
    assert res.converged[10:].all()
    assert res.n_particles[-1] < 2000  # KLD shrank the set once converged
    assert 0 <= res.convergence_index(hold=5) <= 10


def test_kidnapped_robot_recovers(scenario):
    """Track 40 scans, then carry the robot to scan 150 (about 6 m away, odometry shows no jump):
    augmented MCL injects random particles and is back within 0.2 m in at most 25 updates."""
    mcl = make_global(scenario)
    rng = np.random.default_rng(5)
    st = mcl.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-4), rng)
    for k in range(40):
        st, est = mcl.step(st, scenario.scans[k], scenario.odom[k], rng)
    assert np.hypot(*(est.pose[:2] - scenario.true[39, :2])) < 0.05
    assert st.n_injected == 0  # no injection while tracking
    j = 150
    assert np.hypot(*(scenario.true[j, :2] - scenario.true[39, :2])) > 5.0
    anchor = scenario.odom[39]
    errs = []
    for k in range(j, j + 40):
        st, est = mcl.step(
            st, scenario.scans[k], compose(anchor, between(scenario.odom[j], scenario.odom[k])), rng
        )
        errs.append(np.hypot(*(est.pose[:2] - scenario.true[k, :2])))
    errs = np.array(errs)
    assert errs[0] > 3.0
    assert st.n_injected > 0
    bad = np.flatnonzero(errs >= 0.2)
    assert bad.max() < 25


def test_augmented_mcl_without_injection_stays_lost(scenario):
    """The same kidnapping with alpha_fast = 0 (plain MCL): no recovery -- the test above is not vacuous."""
    mcl = make(scenario, coarse_sensor_model=lf(0.3), kld=KLDConfig(n_min=300, n_max=20000), alpha_fast=0.0)
    rng = np.random.default_rng(5)
    st = mcl.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-4), rng)
    for k in range(40):
        st, _ = mcl.step(st, scenario.scans[k], scenario.odom[k], rng)
    j, anchor = 150, scenario.odom[39]
    for k in range(j, j + 30):
        st, est = mcl.step(
            st, scenario.scans[k], compose(anchor, between(scenario.odom[j], scenario.odom[k])), rng
        )
    assert st.n_injected == 0
    assert np.hypot(*(est.pose[:2] - scenario.true[j + 29, :2])) > 1.0


def test_same_seed_same_output(scenario):
    runs = []
    for seed in (11, 11, 12):
        mcl = make_global(scenario)
        runs.append(mcl.run(scenario.scans[:15], np.random.default_rng(seed)))
    assert np.array_equal(runs[0].poses, runs[1].poses)
    assert np.array_equal(runs[0].n_particles, runs[1].n_particles)
    assert runs[0].state.equals(runs[1].state)
    assert not np.array_equal(runs[0].poses, runs[2].poses)


def test_update_thresholds_accumulate_odometry(scenario):
    """No filter update until 0.3 m or 0.2 rad of motion has accumulated; in between, poses are the
    last estimate chained by odometry."""
    mcl = make(scenario, update_min_d=0.3, update_min_a=0.2)
    rng = np.random.default_rng(3)
    res = mcl.run(scenario.scans[:40], rng, initial_pose=scenario.true[0], initial_cov=(1e-4, 1e-4, 1e-4))
    upd = np.flatnonzero(res.updated)
    assert upd[0] == 0 and 5 < len(upd) < 25  # steps are 0.1 m
    odo = scenario.odom[:40]
    for i in range(1, 40):
        last = upd[upd <= i].max()
        inc = between(odo[last], odo[i])
        if i != last:
            assert math.hypot(inc[0], inc[1]) < 0.3 and abs(inc[2]) < 0.2
            np.testing.assert_allclose(res.poses[i], compose(res.poses[last], inc), atol=1e-12)
    # every update happened after enough motion since the previous one
    for a, b in zip(upd[:-1], upd[1:], strict=True):
        inc = between(odo[a], odo[b])
        assert math.hypot(inc[0], inc[1]) >= 0.3 or abs(inc[2]) >= 0.2


def _scan(base: LaserScan, ranges) -> LaserScan:
    return LaserScan(
        timestamp=base.timestamp,
        ranges=np.asarray(ranges, dtype=np.float64),
        angles=base.angles,
        max_range=base.max_range,
        laser_pose=base.laser_pose,
        odom_pose=base.odom_pose,
    )


def test_nan_inf_negative_and_max_range_readings(scenario):
    """NaN, +-inf and negative readings count as max-range readings (skipped by the likelihood field;
    the z_max point mass in the beam model); weights stay finite."""
    s0 = scenario.scans[0]
    r = s0.ranges.copy()
    r[::7] = np.nan
    r[1::7] = np.inf
    r[2::7] = -1.0
    r[3::7] = 10.0
    bad = _scan(s0, r)
    for sensor in (lf(), BeamParams(sigma_hit=0.05, max_range=10.0)):
        mcl = make(scenario, sensor=sensor, max_beams=None)
        rr, aa, _ = mcl.select_beams(bad)
        assert np.isfinite(rr).all() and (rr >= 0).all()
        st = mcl.init_pose(scenario.true[0], (1e-3, 1e-3, 1e-3), np.random.default_rng(0))
        ll = mcl.loglik(st.particles, bad)
        assert np.isfinite(ll).all()
        st2, est = mcl.step(st, bad, s0.odom_pose, np.random.default_rng(0))
        assert np.isfinite(st2.logw).all() and est.updated
        assert np.hypot(*(est.pose[:2] - scenario.true[0, :2])) < 0.05
    # the likelihood field ignores the bad readings entirely
    mcl = make(scenario, max_beams=None)
    good = ~(np.isnan(r) | np.isinf(r) | (r < 0) | (r >= 10.0))
    clean = _scan(s0, np.where(good, r, 10.0))
    p = scenario.true[:1]
    assert mcl.loglik(p, bad)[0] == pytest.approx(mcl.loglik(p, clean)[0])


def test_scan_without_usable_beams(scenario):
    """A scan with no usable beam: the particles move, the weights are unchanged, the count says so."""
    s0 = scenario.scans[0]
    empty = _scan(s0, np.full(s0.n_beams, np.nan))
    mcl = make(scenario, resample_ess=0.0)
    rng = np.random.default_rng(0)
    st = mcl.init_pose(scenario.true[0], (1e-3, 1e-3, 1e-3), rng)
    st1, est = mcl.step(st, empty, s0.odom_pose, rng)
    assert st1.n_empty_scans == 1 and est.updated
    np.testing.assert_allclose(st1.logw, st.logw)


def test_odometry_jump_is_discarded(scenario):
    """An odometry increment longer than odom_jump (3 m) between two scans is not applied as motion: the
    estimate stays put (diffused by jump_noise) and the jump is counted."""
    mcl = make(scenario, odom_jump=3.0, jump_noise=(0.1, 0.05), n_particles=1000)
    rng = np.random.default_rng(0)
    st = mcl.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-4), rng)
    st, _ = mcl.step(st, scenario.scans[0], scenario.odom[0], rng)
    jumped = scenario.odom[1] + np.array([10.0, -7.0, 0.0])
    st, est = mcl.step(st, scenario.scans[1], jumped, rng)
    assert st.n_odom_jumps == 1
    assert np.hypot(*(est.pose[:2] - scenario.true[1, :2])) < 0.1  # the scan keeps it in place
    # the next increments are measured from the jumped odometry: tracking continues
    for k in range(2, 20):
        st, est = mcl.step(
            st, scenario.scans[k], compose(jumped, between(scenario.odom[1], scenario.odom[k])), rng
        )
    assert st.n_odom_jumps == 1
    assert np.hypot(*(est.pose[:2] - scenario.true[19, :2])) < 0.1


def test_resampler_choice_and_fixed_count(scenario):
    for name in ("systematic", "stratified", "multinomial", "residual"):
        mcl = make(scenario, resampler=name, resample_interval=1, n_particles=321)
        rng = np.random.default_rng(0)
        res = mcl.run(scenario.scans[:10], rng, initial_pose=scenario.true[0], initial_cov=(1e-4, 1e-4, 1e-4))
        assert res.state.n == 321 and res.state.n_resamples == 10
        assert pos_err(res.poses, scenario.true[:10]).max() < 0.05
    with pytest.raises(ValueError, match="unknown resampler"):
        make(scenario, resampler="nope")


def test_resample_on_ess_only(scenario):
    """resample_ess = 0 and no interval: never resample (weights accumulate); 1.0: every update."""
    never = make(scenario, resample_ess=0.0, resample_interval=0, extra_noise=None, n_particles=200)
    rng = np.random.default_rng(0)
    res = never.run(scenario.scans[:5], rng, initial_pose=scenario.true[0], initial_cov=(1e-3, 1e-3, 1e-3))
    assert res.state.n_resamples == 0 and res.state.ess() < 200
    always = make(scenario, resample_ess=1.0, n_particles=200)
    res = always.run(scenario.scans[:5], rng, initial_pose=scenario.true[0], initial_cov=(1e-3, 1e-3, 1e-3))
    assert res.state.n_resamples == 5


def test_weights_accumulate_without_resampling(scenario):
    """Without resampling the update multiplies the previous weights: after two hand-made steps
    st2.logw = normalize(st1.logw + beta * loglik(st2.particles, scan_2)), to 1e-9.  min_ess = 0
    (no tempering) and no coarse model, so beta is exactly likelihood_power (0.5 here)."""
    mcl = make(
        scenario,
        resample_ess=0.0,
        resample_interval=0,
        extra_noise=None,
        n_particles=200,
        min_ess=0.0,
        likelihood_power=0.5,
    )
    rng = np.random.default_rng(1)
    st0 = mcl.init_pose(scenario.true[0], (1e-3, 1e-3, 1e-3), rng)
    st1, _ = mcl.step(st0, scenario.scans[0], scenario.odom[0], rng)
    st2, _ = mcl.step(st1, scenario.scans[1], scenario.odom[1], rng)
    assert st1.n_updates == 1 and st2.n_updates == 2 and st2.n_resamples == 0
    assert st1.logw.std() > 0.1  # the first update made the weights unequal: history matters
    ll2 = mcl.loglik(st2.particles, scenario.scans[1])
    assert np.isfinite(ll2).all()
    expected = st1.logw + 0.5 * ll2
    expected -= np.logaddexp.reduce(expected)
    np.testing.assert_allclose(st2.logw, expected, rtol=0, atol=1e-9)
    # and the first step from uniform weights is the normalized tempered likelihood
    ll1 = mcl.loglik(st1.particles, scenario.scans[0])
    np.testing.assert_allclose(st1.logw, 0.5 * ll1 - np.logaddexp.reduce(0.5 * ll1), rtol=0, atol=1e-9)


def test_state_is_data_and_step_does_not_mutate(scenario):
    mcl = make(scenario)
    rng = np.random.default_rng(0)
    st = mcl.init_pose(scenario.true[0], (1e-3, 1e-3, 1e-3), rng)
    p0, w0 = st.particles.copy(), st.logw.copy()
    st1, _ = mcl.step(st, scenario.scans[0], scenario.odom[0], rng)
    st2, _ = mcl.step(st1, scenario.scans[1], scenario.odom[1], rng)
    assert np.array_equal(st.particles, p0) and np.array_equal(st.logw, w0)
    assert st2.n_updates == 2 and st2.n_steps == 2 and st1.n_updates == 1
    assert np.isclose(np.logaddexp.reduce(st2.logw), 0.0)


def test_bad_arguments(scenario):
    mcl = make(scenario)
    rng = np.random.default_rng(0)
    st = mcl.init_pose(scenario.true[0], (1e-3, 1e-3, 1e-3), rng)
    with pytest.raises(ValueError, match="odom_pose"):
        mcl.step(st, scenario.scans[0], np.zeros(2), rng)
    with pytest.raises(TypeError, match="rng"):
        mcl.step(st, scenario.scans[0], np.zeros(3), None)
    with pytest.raises(TypeError, match="LaserScan"):
        mcl.step(st, "scan", np.zeros(3), rng)
    with pytest.raises(ValueError, match="particles"):
        MCLState(particles=np.zeros((3, 2)), logw=np.zeros(3))
    with pytest.raises(ValueError, match="n_particles"):
        make(scenario, n_particles=0)
    with pytest.raises(ValueError, match="alpha_slow < alpha_fast"):
        make(scenario, alpha_slow=0.5, alpha_fast=0.1)
    with pytest.raises(ValueError, match="likelihood_power"):
        make(scenario, likelihood_power=0.0)
    with pytest.raises(ValueError, match="extra_noise"):
        make(scenario, extra_noise=[(0.5, -1.0, 0.0)])
    with pytest.raises(ValueError, match="same kind"):
        make(scenario, coarse_sensor_model=BeamParams())
    with pytest.raises(TypeError, match="sample"):
        MCL(scenario.grid, object(), FieldParams())
    with pytest.raises(ValueError, match="pose"):
        mcl.init_pose([0.0, 0.0], np.eye(3), rng)


def _clutter_run(scenario, seed, confirm):
    """Track 40 scans, then 15 scans with 95 % of the beams on clutter 0.3-2 m away (not in the map),
    then 5 clean scans.  Returns the largest error, the final error and the number injected."""
    mcl = make_global(scenario, n_max=5000, inject_confirm=confirm)
    rng = np.random.default_rng(seed)
    g = np.random.default_rng(100 + seed)
    st = mcl.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-4), rng)
    for k in range(40):
        st, est = mcl.step(st, scenario.scans[k], scenario.odom[k], rng)
    worst = 0.0
    for k in range(40, 60):
        sc = scenario.scans[k]
        if k < 55:
            r = sc.ranges.copy()
            m = g.random(r.shape) < 0.95
            r[m] = g.uniform(0.3, 2.0, int(m.sum()))
            sc = _scan(sc, r)
        st, est = mcl.step(st, sc, scenario.odom[k], rng)
        worst = max(worst, float(np.hypot(*(est.pose[:2] - scenario.true[k, :2]))))
    return worst, float(np.hypot(*(est.pose[:2] - scenario.true[59, :2]))), st.n_injected


def test_clutter_does_not_hand_the_belief_to_a_random_place(scenario):
    """Scans that fit badly everywhere trigger injections, but provisional random particles cannot take
    the belief: the estimate strays less than without the confirmation and is back once the clutter ends.
    (Seeded; measured: worst 1.8-1.9 m with, 5.3-6.0 m without confirmation.)"""
    for seed in (0, 1):
        worst, final, injected = _clutter_run(scenario, seed, True)
        worst_off, _, injected_off = _clutter_run(scenario, seed, False)
        assert injected > 0 and injected_off > 0
        assert final < 0.05
        assert worst < 2.5 and worst_off > 4.0


# ------------------------------------------------------------------ fit_ref: w_slow after a global start


def _fit_run(scenario, fits, *, fit_ref, pending=True, compact=True, seed=0):
    """Steps with the measurement fit replaced by the synthetic sequence ``fits`` (one value per update).

    The belief starts as after the uniform phase of a global start: averages ``w_slow = w_fast = 2.5``;
    ``compact``: particles within 1 cm of the true pose (converged estimate), else uniform.
    """
    mcl = make(scenario, alpha_fast=0.5, alpha_slow=0.001, inject_threshold=0.3, fit_ref=fit_ref)
    rng = np.random.default_rng(seed)
    cur = [0.0]
    mcl.fit = lambda pose, scan, beams=None: cur[0]
    if compact:
        st = mcl.init_pose(scenario.true[0], (1e-4, 1e-4, 1e-4), rng)
    else:
        st = mcl.init_global(rng, n=500)
    st = MCLState(
        particles=st.particles,
        logw=st.logw,
        w_slow=2.5,
        w_fast=2.5,
        est_pose=st.est_pose,
        slow_pending=pending,
    )
    out = []
    for k, f in enumerate(fits):
        cur[0] = f
        st, _ = mcl.step(st, scenario.scans[k], rng=rng)
        out.append((st.w_slow, st.w_fast, st.p_inject, st.n_injected, st.slow_pending))
    return out


def _expected(fits, fit_ref, reset_at=0):
    """Table 8.3 recurrence with ``w_slow := fit_ref`` at update ``reset_at`` (None: never)."""
    ws = wf = 2.5
    p = []
    for k, f in enumerate(fits):
        ws += 0.001 * (f - ws)
        wf += 0.5 * (f - wf)
        if reset_at is not None and k == reset_at:
            ws = fit_ref
        p.append((ws, wf, max(0.0, 1.0 - wf / (0.7 * ws))))
    return p


def test_fit_ref_makes_a_worse_converged_fit_inject(scenario):
    """Converged on a place fitting 3.5 per beam with fit_ref = 7: w_slow is reset to 7 at the first
    converged estimate and p_inject = 1 - w_fast / (0.7 * 7) (0.388, 0.337, 0.311, ...) > 0 at every
    update (0.29 at the fifth); with the plain average (no fit_ref) w_slow stays ~2.5 and nothing is ever
    injected."""
    fits = [3.5] * 5
    got = _fit_run(scenario, fits, fit_ref=7.0)
    for (ws, wf, p, _, pend), (ews, ewf, ep) in zip(got, _expected(fits, 7.0), strict=True):
        assert not pend
        assert ws == pytest.approx(ews, rel=1e-12) and wf == pytest.approx(ewf, rel=1e-12)
        assert p == pytest.approx(ep, rel=1e-12) and p > 0.25
    assert got[0][3] > 0.25 * 500  # binomial(500, 0.388): 194 expected, > 125 at 8 sigma
    plain = _fit_run(scenario, fits, fit_ref=None)
    for (ws, _, p, n_inj, _), (ews, _, ep) in zip(plain, _expected(fits, None, None), strict=True):
        assert ws == pytest.approx(ews, rel=1e-12) and p == ep == 0.0 and n_inj == 0


def test_fit_ref_leaves_a_good_fit_alone(scenario):
    """Converged on the true place (fit 7 per beam = fit_ref): w_fast = 4.75 after the first update
    (p = 1 - 4.75 / 4.9 = 0.031, the tail of the uniform phase), then 5.875 >= 4.9: p = 0 from the
    second update on, for good."""
    fits = [7.0] * 6
    got = _fit_run(scenario, fits, fit_ref=7.0)
    exp = _expected(fits, 7.0)
    assert got[0][2] == pytest.approx(exp[0][2], rel=1e-12) and 0.03 < got[0][2] < 0.032
    n_first = got[0][3]
    for ws, _, p, n_inj, _ in got[1:]:
        assert ws == pytest.approx(7.0, rel=1e-12) and p == 0.0 and n_inj == n_first


def test_fit_ref_waits_for_convergence(scenario):
    """Uniform belief (not converged): w_slow follows the plain average and the reset stays pending,
    so no injection thins the cloud (fit 2.5 = w_fast = w_slow: p = 0 exactly)."""
    got = _fit_run(scenario, [2.5] * 2, fit_ref=7.0, compact=False)
    for ws, wf, p, n_inj, pend in got:
        assert pend and ws == pytest.approx(2.5) and wf == pytest.approx(2.5) and p == 0.0 and n_inj == 0


def test_reference_fit_is_the_median_fit_at_the_true_poses(scenario):
    """reference_fit = median of fit() at the given poses; poses 0.3 m off fit clearly worse (< 0.5x)."""
    mcl = make(scenario)
    scans, true = scenario.scans[:20], scenario.true[:20]
    ref = mcl.reference_fit(scans, true)
    assert ref == pytest.approx(float(np.median([mcl.fit(x, s) for s, x in zip(scans, true, strict=True)])))
    off = true + np.array([0.3, 0.0, 0.0])
    assert mcl.reference_fit(scans, off) < 0.5 * ref
    assert mcl.reference_fit(scans, true, q=1.0) >= ref >= mcl.reference_fit(scans, true, q=0.0)
    with pytest.raises(ValueError, match="poses must have shape"):
        mcl.reference_fit(scans, true[:5])
    with pytest.raises(ValueError, match="fit_ref"):
        make(scenario, fit_ref=-1.0)
