"""Grid SLAM (Rao-Blackwellized particle filter with the improved proposal) on a seeded simulated office."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.eval import ate
from pfslam.geometry import between, compose
from pfslam.sim import make_office, simulate
from pfslam.slam.gridslam import GridSLAM, GridSLAMParams
from pfslam.types import LaserScan


@pytest.fixture(scope="module")
def office_run():
    """A 24 m x 18 m office, one lap of its corridor loops (108 m, 396 scans at 2 Hz, 180 beams)."""
    world = make_office(3, 24.0, 18.0)
    return simulate(3, world=world, n_loops=1, rate=2.0, lidar={"n_beams": 180})


@pytest.fixture(scope="module")
def office_slam(office_run):
    slam = GridSLAM(GridSLAMParams(particles=10))
    res = slam.run(office_run.scans, np.random.default_rng(0))
    return slam, res


def test_ate_on_simulated_loop(office_run, office_slam):
    """ATE (SE(2)-aligned RMSE) below 5 cm, and below a tenth of the odometry's (about 0.9 m here)."""
    slam, res = office_slam
    sim = office_run
    assert res.n_scans == len(sim.scans) and not res.interrupted
    assert 100 < res.n_updates < res.n_scans
    a = ate(res.timestamps, res.poses, sim.timestamps, sim.true_poses).summary()
    o = ate(sim.timestamps, sim.odom_poses, sim.timestamps, sim.true_poses).summary()
    assert o["ate_rmse"] > 0.5
    assert a["ate_rmse"] < 0.05
    assert a["ate_rmse"] < 0.1 * o["ate_rmse"]
    assert a["heading_rmse_deg"] < 1.0
    assert res.failed_matches == 0


@pytest.fixture(scope="module")
def office_slam_chained(office_run):
    scans = office_run.scans[:150]
    return GridSLAM(GridSLAMParams(particles=4, refine_between=False)).run(scans, np.random.default_rng(0))


def test_poses_between_updates_are_chained_by_odometry(office_run, office_slam_chained):
    """With ``refine_between=False`` every scan between updates gets the last corrected pose (+) the
    odometry increment."""
    res = office_slam_chained
    odom = np.array([s.odom_pose for s in office_run.scans[:150]])
    upd = np.flatnonzero(res.updates)
    assert upd[0] == 0
    last = upd[np.searchsorted(upd, np.arange(res.n_scans), side="right") - 1]
    expect = compose(res.poses[last], between(odom[last], odom))
    np.testing.assert_allclose(res.poses, expect, atol=1e-9)


def test_maps_are_shared_after_resampling(office_slam):
    """Resampling left tiles shared between particles: fewer live tiles than the particles' tables
    reference, and the best particle's map holds the walls it saw."""
    slam, res = office_slam
    assert res.n_resamplings >= 1
    st = slam.maps.stats()
    assert st.shared_tiles > 0
    assert st.table_refs > st.live_tiles
    assert st.sharing > 1.2
    occ, _ = slam.maps.occupied(res.best)
    assert occ.sum() > 2000


def test_map_matches_world(office_run, office_slam):
    """The best map's occupied cells seen at least twice lie on the world's walls: 95 % of their centres
    within 10 cm once the map is put in the world frame by the trajectory's SE(2) alignment (cells hit
    once include the simulator's random readings, which may end anywhere)."""
    from pfslam.sim.world import point_segment_distance
    from pfslam.slam.gridslam.tiles import HITS

    slam, res = office_slam
    cells, origin = slam.maps.cells_dense(res.best)
    occ, origin2 = slam.maps.occupied(res.best)
    assert origin == origin2
    iy, ix = np.nonzero(occ & (cells[..., HITS] >= 2))
    assert iy.size > 1500
    pts = np.stack([origin[0] + (ix + 0.5) * 0.05, origin[1] + (iy + 0.5) * 0.05], axis=1)
    a = ate(res.timestamps, res.poses, office_run.timestamps, office_run.true_poses)
    c, s = np.cos(a.transform[2]), np.sin(a.transform[2])
    world_pts = np.stack([a.transform[0] + c * pts[:, 0] - s * pts[:, 1],
                          a.transform[1] + s * pts[:, 0] + c * pts[:, 1]], axis=1)  # fmt: skip
    d = point_segment_distance(world_pts, office_run.world.walls)
    assert np.mean(d < 0.10) > 0.95
    assert np.median(d) < 0.04


def test_same_seed_same_run_bit_for_bit(office_run):
    scans = office_run.scans[:120]
    p = GridSLAMParams(particles=6, resampleThreshold=0.9)
    runs = [GridSLAM(p).run(scans, np.random.default_rng(s)) for s in (5, 5, 6)]
    np.testing.assert_array_equal(runs[0].poses, runs[1].poses)
    np.testing.assert_array_equal(runs[0].ess, runs[1].ess)
    assert runs[0].n_resamplings > 0
    assert not np.array_equal(runs[0].poses, runs[2].poses)


def test_odometry_proposal(office_run):
    """The plain motion-model proposal runs and weights by the likelihood (no matching): from identical
    particles one update gives them different log-weights, the weights keep the ESS low (so it
    resamples), and the weighted filter tracks the lap far better than the odometry does."""
    p = GridSLAMParams(particles=8, proposal="odometry")
    # identical particles, no resampling: after the first update only the likelihood separates them
    slam0 = GridSLAM(p.replace(resampleThreshold=0.0))
    rng = np.random.default_rng(1)
    scans = iter(office_run.scans)
    assert slam0.step(next(scans), rng)
    np.testing.assert_allclose(slam0.log_weights, -math.log(8))
    while not slam0.step(next(scans), rng):
        pass
    lw = slam0.log_weights
    assert np.all(np.isfinite(lw)) and np.ptp(lw) > 1.0  # measured: a spread of 52.5 nats

    slam = GridSLAM(p)
    res = slam.run(office_run.scans, np.random.default_rng(1))
    assert res.n_scans == len(office_run.scans) and np.all(np.isfinite(res.poses))
    assert res.failed_matches == 0
    assert np.all(slam.last_info[:, 1] == 0)  # no matcher iterations
    assert abs(np.exp(slam.log_weights).sum() - 1) < 1e-9
    # unweighted, the ESS would stay at 8 and nothing would be resampled (measured: ESS at most 2.1)
    assert np.all(res.ess < 0.75 * 8) and res.n_resamplings > 0
    # the full lap (396 scans): ATE RMSE 0.150 m against 0.903 m for the raw odometry (seeds 0-5:
    # 0.11-0.60 m); without the weights the particles random-walk away (3.8-10.6 m measured)
    a = ate(res.timestamps, res.poses, office_run.timestamps, office_run.true_poses).summary()["ate_rmse"]
    o = ate(office_run.timestamps, office_run.odom_poses, office_run.timestamps,
            office_run.true_poses).summary()["ate_rmse"]  # fmt: skip
    assert o > 0.5
    assert a < 0.75 * o, (a, o)


def test_interrupt_returns_what_it_has(office_run):
    def records():
        for k, s in enumerate(office_run.scans):
            if k == 50:
                raise KeyboardInterrupt
            yield s

    slam = GridSLAM(GridSLAMParams(particles=4))
    res = slam.run(records(), np.random.default_rng(0))
    assert res.interrupted
    assert res.n_scans == 50 and res.poses.shape == (50, 3) and np.all(np.isfinite(res.poses))


def test_refine_between_keeps_update_poses(office_run):
    """``refine_between`` changes only the poses of scans between updates, and keeps them close to the
    truth (the simulated odometry between updates is good to a few cm)."""
    scans = office_run.scans[:100]
    p = GridSLAMParams(particles=4, refine_between=False)
    assert GridSLAMParams().refine_between  # the default
    a = GridSLAM(p).run(scans, np.random.default_rng(2))
    b = GridSLAM(p.replace(refine_between=True)).run(scans, np.random.default_rng(2))
    np.testing.assert_array_equal(a.poses[a.updates], b.poses[b.updates])
    assert not np.array_equal(a.poses[~a.updates], b.poses[~b.updates])
    err = ate(b.timestamps, b.poses, office_run.timestamps[:100], office_run.true_poses[:100]).summary()
    assert err["ate_rmse"] < 0.05


def test_params_validation_and_replace():
    p = GridSLAMParams()
    assert (p.particles, p.srr, p.srt, p.str, p.stt) == (30, 0.1, 0.2, 0.1, 0.2)
    assert (p.linearUpdate, p.angularUpdate, p.resampleThreshold, p.delta) == (1.0, 0.5, 0.5, 0.05)
    assert p.replace(particles=7).particles == 7
    for bad in (dict(particles=0), dict(delta=-1.0), dict(proposal="magic"), dict(resampleThreshold=1.5),
                dict(kernelSize=0), dict(outlier=1.0), dict(resampler="nope"),
                dict(proposal_cov="plane")):  # fmt: skip
        with pytest.raises((ValueError, KeyError)):
            GridSLAMParams(**bad)
    with pytest.raises(ValueError, match="unknown"):
        p.replace(colour="red")
    with pytest.raises(ValueError):
        GridSLAM(p).step("not a scan", np.random.default_rng(0))
    with pytest.raises(ValueError):
        GridSLAM(p, initial_pose=[0.0, 1.0])


def test_first_scan_is_shared_by_all_particles(office_run):
    slam = GridSLAM(GridSLAMParams(particles=5))
    assert slam.step(office_run.scans[0], np.random.default_rng(0))
    st = slam.maps.stats()
    assert st.shared_tiles == st.live_tiles and st.table_refs == 5 * st.live_tiles
    np.testing.assert_allclose(slam.poses, np.repeat(office_run.scans[0].odom_pose[None], 5, axis=0))
    assert math.isclose(np.exp(slam.log_weights).sum(), 1.0)


def _corridor_scan(x: float, t: float) -> LaserScan:
    """A scan at ``(x, 0, 0)`` in an endless corridor with walls at ``y = +-1`` (max range 20 m: its
    ends are never seen, so nothing fixes the pose along it)."""
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    s = np.sin(angles)
    with np.errstate(divide="ignore"):
        r = np.where(np.abs(s) > 1e-9, 1.0 / np.abs(s), np.inf)
    r = np.minimum(r, 20.0)
    pose = np.array([x, 0.0, 0.0])
    return LaserScan(t, r, angles, 20.0, pose.copy(), pose.copy())


@pytest.mark.parametrize("cov", ["point", "line"])
def test_proposal_spread_along_a_featureless_corridor(cov):
    """Along an endless corridor the scan says nothing about x: the target is the motion prior there,
    ``N(1 m, (srr * 1 m)^2)``, 0.1 m standard deviation.  ``proposal_cov="line"`` samples most of that
    spread (400 particles: the sampling error of a standard deviation is 3.5 %); the point-to-point
    Laplace approximation pins the pose within a centimetre (measured 2.4 mm).  Across the corridor
    (y) and in heading the scan constrains the pose tightly either way."""
    n = 400
    p = GridSLAMParams(particles=n, resampleThreshold=0.0, proposal_cov=cov, searchAngle=0.0)
    slam = GridSLAM(p)
    rng = np.random.default_rng(11)
    assert slam.step(_corridor_scan(0.0, 0.0), rng)
    assert slam.step(_corridor_scan(1.0, 1.0), rng)
    x = slam.poses
    sx, sy, sth = x.std(axis=0)
    assert sy < 0.01 and sth < 0.005
    if cov == "line":
        # the point-to-point target is not quite flat: hits far along the walls are sparse in the map
        assert 0.05 < sx < 0.13 and abs(x[:, 0].mean() - 1.0) < 0.08
    else:
        assert sx < 0.01 and abs(x[:, 0].mean() - 1.0) < 0.03


def test_log_evidence_known_answers(office_run):
    """One particle: the evidence is that particle's cumulative log weight.  Eight particles, never
    resampled (so each update's increments are the change of the cumulative weights): the evidence is
    the sum of ``logsumexp(log W_before + increments)`` over the updates; the same seed gives it bit
    for bit, another seed another value."""
    scans = office_run.scans[:80]
    one = GridSLAM(GridSLAMParams(particles=1))
    r1 = one.run(scans, np.random.default_rng(2))
    assert r1.n_updates > 5 and r1.log_evidence == one.log_evidence < 0
    assert one.log_evidence == pytest.approx(float(one._cum[0]), rel=1e-12)

    p = GridSLAMParams(particles=8, resampleThreshold=0.0)
    slam = GridSLAM(p)
    rng = np.random.default_rng(4)
    expected = 0.0
    for sc in scans:
        logw, cum, first = slam.log_weights.copy(), slam._cum.copy(), slam.n_updates == 0
        if slam.step(sc, rng) and not first:
            inc = slam._cum - cum
            m = float(np.max(logw + inc))
            expected += m + math.log(float(np.exp(logw + inc - m).sum()))
    assert slam.n_updates > 5 and not any(slam._resampled)
    assert slam.log_evidence == pytest.approx(expected, rel=1e-12)
    assert GridSLAM(p).run(scans, np.random.default_rng(4)).log_evidence == slam.log_evidence
    assert GridSLAM(p).run(scans, np.random.default_rng(5)).log_evidence != slam.log_evidence
