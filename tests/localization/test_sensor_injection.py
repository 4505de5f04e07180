"""Sensor-based injection (Mixture MCL / sensor resetting) for augmented MCL.

Known answers: the numba candidate score equals a brute-force NumPy evaluation of the same sums; the
min-pooled distance equals the block minima; on the small three-room world of ``conftest.py`` the
best mode of the sensor proposal lies within 0.3 m / 10 deg of the true pose for (almost) every scan;
and a kidnapped filter with sensor-based injection is back on the true pose in fewer updates than
with Table 8.3's uniform injection.  All seeds are fixed; tolerances are stated at each test.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pfslam.cli.main import main
from pfslam.datasets.carmen import write_carmen
from pfslam.datasets.tum import read_tum
from pfslam.geometry import between, compose
from pfslam.localization import MCL, FieldParams, KLDConfig, SensorInjector, uniform_free_poses
from pfslam.localization.sensor_injection import (
    N_HEADINGS,
    candidate_score_kernel,
    min_pool_distance,
)
from pfslam.localization.sensors import FieldWeigher
from pfslam.maps import save_map
from pfslam.models import LikelihoodFieldModel, OdometryMotionModel
from pfslam.types import LaserScan

ALPHA = (0.05, 0.005, 0.02, 0.005)


def lf(sigma=0.05):
    return LikelihoodFieldModel(sigma_hit=sigma, z_hit=0.95, z_rand=0.05, max_range=10.0)


def injector(scenario, **kw):
    base = dict(sigma=0.3, candidates=20000, keep=50, beams=24, max_range=9.0)
    base.update(kw)
    return SensorInjector(scenario.view, FieldWeigher(scenario.view, FieldParams(sigma_hit=0.3)), **base)


def test_min_pool_is_the_block_minimum():
    rng = np.random.default_rng(0)
    d = rng.random((23, 17)).astype(np.float32)
    out = min_pool_distance(d, 3)
    assert out.shape == (8, 6)
    for i in range(8):
        for j in range(6):
            assert out[i, j] == d[3 * i : 3 * i + 3, 3 * j : 3 * j + 3].min()
    with pytest.raises(ValueError, match="factor"):
        min_pool_distance(d, 0)


def test_score_kernel_equals_brute_force(scenario):
    """Kernel sums == a direct NumPy evaluation: end point of every beam at the rounded heading, cell
    of the laser position plus the rounded beam vector, summed table values (exact, float64 sums of
    float32 entries in the same order up to 1e-9 relative)."""
    inj = injector(scenario)
    rng = np.random.default_rng(1)
    tab, outside = inj.table(10.0)
    poses = np.c_[rng.uniform(0.2, 11.8, 500), rng.uniform(0.2, 7.8, 500), rng.uniform(-np.pi, np.pi, 500)]
    r = rng.uniform(0.3, 8.9, 30)
    a = rng.uniform(-np.pi, np.pi, 30)
    got = inj.score(poses, r, a, 10.0)
    org = inj.view.origin - inj.pad * inj.cell
    expect = np.empty(500)
    for i, (x, y, th) in enumerate(poses):
        k = int(np.rint((th + math.pi) * N_HEADINGS / (2 * math.pi))) % N_HEADINGS
        thq = -math.pi + 2 * math.pi * k / N_HEADINGS
        ix = int(np.floor((x - org[0]) / inj.cell)) + np.rint(r * np.cos(thq + a) / inj.cell).astype(int)
        iy = int(np.floor((y - org[1]) / inj.cell)) + np.rint(r * np.sin(thq + a) / inj.cell).astype(int)
        expect[i] = tab[iy, ix].astype(np.float64).sum()
    np.testing.assert_allclose(got, expect, rtol=1e-9)
    # the raw kernel on hand-made offsets
    t = np.arange(20, dtype=np.float32)
    out = np.empty(2)
    candidate_score_kernel(t, np.array([5, 10]), np.array([0, 1]), np.array([[0, 1], [-3, 4]]), out)
    np.testing.assert_array_equal(out, [5 + 6, 7 + 14])
    # the table: log(z_hit N(d) + z_rand / z_max) of the min-pooled distance, off-map value outside
    assert tab[0, 0] == np.float32(outside) and outside == pytest.approx(math.log(0.05 / 10.0))
    p = inj.pad
    dmin = min_pool_distance(scenario.view.distance, inj.factor).astype(np.float64)
    dens = 0.95 * np.exp(-0.5 * (dmin / 0.3) ** 2) / (0.3 * math.sqrt(2 * math.pi))
    np.testing.assert_allclose(tab[p:-p, p:-p], np.log(dens + 0.005), rtol=1e-6)


def test_best_mode_is_the_true_pose(scenario):
    """12 scans along the path, 20,000 uniform candidates each (about 220 per m^2 of free space): the
    best mode lies within 0.3 m and 10 deg of the true pose for at least 11 of them (seed 3), whereas
    the best of the same number of uniform poses scored by the full likelihood would need luck: fewer
    than 1 % of uniform poses are that close."""
    inj = injector(scenario)
    rng = np.random.default_rng(3)
    hits = 0
    for k in range(5, 200, 17):
        s = scenario.scans[k]
        modes, ll = inj.search(s.ranges, s.angles, s.max_range, np.zeros(3), rng)
        assert 1 <= modes.shape[0] <= 50 and np.all(np.diff(ll) <= 0)
        d = between(scenario.true[k], modes[0])
        hits += bool(math.hypot(d[0], d[1]) < 0.3 and abs(d[2]) < math.radians(10.0))
    assert hits >= 11
    # what a uniform draw gives: the fraction of uniform poses within tolerance of one true pose
    u = uniform_free_poses(scenario.view, 20000, rng)
    d = between(scenario.true[50], u)
    close = (np.hypot(d[:, 0], d[:, 1]) < 0.3) & (np.abs(d[:, 2]) < math.radians(10.0))
    assert close.mean() < 0.01


def test_draw_shapes_fractions_and_determinism(scenario):
    """``draw``: n poses; with ``uniform = 0`` all within 5 sigma of a mode; same seed, same poses."""
    inj = injector(scenario, uniform=0.0)
    s = scenario.scans[40]
    a = inj.draw(300, s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(9))
    b = inj.draw(300, s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (300, 3)
    modes, _ = inj.search(s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(9))
    dxy = np.hypot(a[:, None, 0] - modes[None, :, 0], a[:, None, 1] - modes[None, :, 1]).min(axis=1)
    assert dxy.max() < 5 * inj.sigma_xy * math.sqrt(2)
    # better_than: -inf keeps every mode (same draw as without it); above the best mode none is
    # kept and every pose is uniform (in free space, mostly far from the modes)
    c = inj.draw(
        300, s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(9), better_than=-np.inf
    )
    np.testing.assert_array_equal(a, c)
    ll_true = inj.loglik(scenario.true[40], s.ranges, s.angles, s.max_range, np.zeros(3))
    assert ll_true.shape == (1,)
    _, ll = inj.search(s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(9))
    assert ll[0] >= ll_true[0] - 5.0  # the best mode explains the scan about as well as the truth
    u = inj.draw(
        300, s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(9), better_than=ll[0]
    )
    assert scenario.view.is_free(u[:, :2]).all()
    du = np.hypot(u[:, None, 0] - modes[None, :, 0], u[:, None, 1] - modes[None, :, 1]).min(axis=1)
    assert np.mean(du < 0.5) < 0.3  # measured 0.11 (uniform draws near one of the 24 modes), 1.0 with them
    # no usable beam: all uniform
    none = inj.draw(
        50, np.full(10, 10.0), np.linspace(-1, 1, 10), 10.0, np.zeros(3), np.random.default_rng(0)
    )
    assert none.shape == (50, 3) and scenario.view.is_free(none[:, :2]).all()
    assert inj.draw(0, s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(0)).shape == (0, 3)


def test_bad_arguments(scenario):
    w = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.3))
    for kw, msg in [
        (dict(candidates=0), "candidates"),
        (dict(uniform=1.5), "uniform"),
        (dict(sigma=0.0), "sigma"),
        (dict(max_range=0.0), "max_range"),
    ]:
        with pytest.raises(ValueError, match=msg):
            SensorInjector(scenario.view, w, **kw)
    inj = SensorInjector(scenario.view, w, max_range=5.0)
    with pytest.raises(ValueError, match="max_range"):
        inj.score(np.zeros((1, 3)) + 5.0, np.array([6.0]), np.array([0.0]), 10.0)
    with pytest.raises(ValueError, match="outside"):
        inj.score(np.array([[500.0, 0.0, 0.0]]), np.array([1.0]), np.array([0.0]), 10.0)
    with pytest.raises(ValueError, match="injection"):
        MCL(scenario.grid, OdometryMotionModel(ALPHA), lf(), injection="dual")


def _kidnap_recovery(scenario, injection: str, s0: int, j: int) -> int:
    """Track 30 scans from ``s0``, then carry the robot to scan ``j`` (odometry shows no jump); the
    number of updates after which the estimate stays within 0.2 m for the rest of 40 updates."""
    kw = {} if injection == "uniform" else dict(injection="sensor", inject_candidates=50000)
    mcl = MCL(
        scenario.grid,
        OdometryMotionModel(ALPHA),
        lf(),
        coarse_sensor_model=lf(0.3),
        kld=KLDConfig(n_min=300, n_max=2000),
        min_ess=0.1,
        alpha_fast=0.5,
        alpha_slow=0.001,
        inject_threshold=0.3,
        update_min_d=0.0,
        update_min_a=0.0,
        max_beams=60,
        extra_noise=[(0.5, 0.02, 0.02)],
        **kw,
    )
    rng = np.random.default_rng(5)
    st = mcl.init_pose(scenario.true[s0], (1e-4, 1e-4, 1e-4), rng)
    for k in range(s0, s0 + 30):
        st, _ = mcl.step(st, scenario.scans[k], scenario.odom[k], rng)
    anchor = scenario.odom[s0 + 29]
    errs = []
    for k in range(j, j + 40):
        st, est = mcl.step(
            st, scenario.scans[k], compose(anchor, between(scenario.odom[j], scenario.odom[k])), rng
        )
        errs.append(math.hypot(*(est.pose[:2] - scenario.true[k, :2])))
    bad = np.flatnonzero(np.asarray(errs) >= 0.2)
    return int(bad.max()) + 1 if bad.size else 0


def test_sensor_injection_recovers_a_kidnapping_faster(scenario):
    """Four kidnappings (2,000 particles at most, seed 5): with sensor-based injection every one is
    recovered within 5 updates; uniform injection needs at least twice as many updates in total
    (measured: uniform 34, 26, 14, 9 updates; sensor 1-2 each)."""
    jumps = [(0, 150), (60, 10), (100, 160), (170, 40)]
    sensor = [_kidnap_recovery(scenario, "sensor", s0, j) for s0, j in jumps]
    uniform = [_kidnap_recovery(scenario, "uniform", s0, j) for s0, j in jumps]
    assert max(sensor) <= 5
    assert sum(uniform) >= 2 * sum(sensor) + 10


def test_uniform_injection_is_unchanged(scenario):
    """``injection="uniform"`` (the default) draws exactly what it drew before the option existed:
    the same seed gives the same states with and without naming it."""
    kw = dict(
        coarse_sensor_model=lf(0.3),
        kld=KLDConfig(n_min=300, n_max=2000),
        alpha_fast=0.5,
        inject_threshold=0.3,
        update_min_d=0.0,
        update_min_a=0.0,
    )
    a = MCL(scenario.grid, OdometryMotionModel(ALPHA), lf(), **kw)
    b = MCL(scenario.grid, OdometryMotionModel(ALPHA), lf(), injection="uniform", inject_candidates=7, **kw)
    ra, rb = np.random.default_rng(2), np.random.default_rng(2)
    sa, sb = a.init_global(ra), b.init_global(rb)
    for k in range(12):
        sa, _ = a.step(sa, scenario.scans[k], scenario.odom[k], ra)
        sb, _ = b.step(sb, scenario.scans[k], scenario.odom[k], rb)
    assert sa.equals(sb)


def test_cli_flag(scenario, tmp_path, capsys):
    """``pfslam localize --injection sensor``: a kidnapped log (scans 0-29, then 150-189 with the
    odometry rebased so that it shows no jump) is recovered: the last 10 poses within 0.2 m; the
    summary records the option; with ``--filter marginal`` it is an input error.  Without the flag the
    standard filter injects from the sensor proposal (the same run, pose for pose), the marginal one
    uniformly."""

    scans = list(scenario.scans[:30])
    anchor = scenario.odom[29]
    for k in range(150, 190):
        o = compose(anchor, between(scenario.odom[150], scenario.odom[k]))
        s = scenario.scans[k]
        scans.append(
            LaserScan(
                timestamp=s.timestamp,
                ranges=s.ranges,
                angles=s.angles,
                max_range=s.max_range,
                laser_pose=o,
                odom_pose=o,
                line=s.line,
            )
        )
    write_carmen(tmp_path / "kid.clf", scans)
    save_map(scenario.grid, tmp_path / "map")
    x, y, t = scenario.true[0]
    base = ["localize", str(tmp_path / "kid.clf"), "--map", str(tmp_path / "map.yaml"), "--quiet"]
    opts = ["--initial-pose", f"{x},{y},{t}", "--initial-std", "0.02,0.02,0.01", "--kld", "300:2000"]
    opts += ["--update-min-d", "0", "--update-min-a", "0", "--injection", "sensor"]
    rc = main([*base, "--out", str(tmp_path / "o"), *opts])
    assert rc == 0
    _, poses = read_tum(tmp_path / "o" / "trajectory.tum")
    e = np.hypot(*(poses[-10:, :2] - scenario.true[180:190, :2]).T)
    assert e.max() < 0.2
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["parameters"]["injection"] == "sensor"
    rc = main([*base, "--out", str(tmp_path / "o2"), *opts, "--filter", "marginal"])
    assert rc == 2 and "--injection" in capsys.readouterr().err
    rc = main([*base, "--out", str(tmp_path / "o3"), *opts[:-2]])
    assert rc == 0
    assert json.loads((tmp_path / "o3" / "summary.json").read_text())["parameters"]["injection"] == "sensor"
    np.testing.assert_array_equal(read_tum(tmp_path / "o3" / "trajectory.tum")[1], poses)
    mopts = [o for o in opts[:-2] if o not in ("--kld", "300:2000")] + ["--particles", "100"]
    rc = main([*base, "--out", str(tmp_path / "o4"), *mopts, "--filter", "marginal"])
    assert rc == 0
    assert json.loads((tmp_path / "o4" / "summary.json").read_text())["parameters"]["injection"] == "uniform"


def test_seeds_put_a_mode_where_the_belief_is_close(scenario):
    """A search of only 20 uniform candidates (about 0.2 per m^2: it does not find the true pose) finds
    it when seeded with a pose 0.3 m and 4 deg off: its best mode is then within 5 cm and 1 deg of the
    truth for each of 12 scans, and explains the scan as well as the true pose does (within 0.1).  Seeds
    are refined like candidates (the search draws the same uniform candidates with and without them)."""
    inj = injector(scenario, candidates=20, keep=5)
    near = 0
    for k in range(5, 200, 17):
        s = scenario.scans[k]
        off = compose(scenario.true[k], np.array([0.2, -0.2, math.radians(4.0)]))
        plain, _ = inj.search(s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(k))
        modes, ll = inj.search(
            s.ranges, s.angles, s.max_range, np.zeros(3), np.random.default_rng(k), seeds=off[None]
        )
        d = between(scenario.true[k], modes[0])
        near += bool(math.hypot(d[0], d[1]) < 0.05 and abs(d[2]) < math.radians(1.0))
        ll_true = inj.loglik(scenario.true[k], s.ranges, s.angles, s.max_range, np.zeros(3))[0]
        assert ll[0] >= ll_true - 0.1
        dp = between(scenario.true[k], plain)
        assert not np.any((np.hypot(dp[:, 0], dp[:, 1]) < 0.05) & (np.abs(dp[:, 2]) < math.radians(1.0)))
    assert near == 12
