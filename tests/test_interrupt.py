"""Ctrl-C between steps (``pfslam.interrupt``): the deferral context, interrupted runs that equal runs
stopped after the same steps (grid SLAM, FastSLAM, EKF SLAM, MCL), warm-up and the CLI's start-up.

A SIGINT is sent to this process with ``os.kill`` from a hook inside a step; a short sleep after it
lets Python's handler run there, inside the step.  Without the deferral it would raise
``KeyboardInterrupt`` at that point, mid-step.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from pfslam.interrupt import InterruptRequest, deferred_interrupt
from pfslam.sim import make_office, simulate
from pfslam.slam.ekf_slam import EKFSLAM
from pfslam.slam.fastslam import FastSLAM
from pfslam.slam.frontends.synthetic import synthetic_log
from pfslam.slam.gridslam import GridSLAM, GridSLAMParams, warmup


def _sigint() -> None:
    """Send SIGINT to this process and let Python's handler run before returning."""
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.005)


def _run(fn, *args, **kw):
    """``fn(*args, **kw)``, failing the test (not ending the session) if KeyboardInterrupt escapes."""
    try:
        return fn(*args, **kw)
    except KeyboardInterrupt:
        pytest.fail("KeyboardInterrupt escaped from the run")


@pytest.fixture(autouse=True)
def default_handler():
    """Every test starts and ends with Python's own SIGINT handler (a test that leaves another one
    fails, and the default is put back so the session is not affected)."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    left = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    assert left is signal.default_int_handler


# ------------------------------------------------------------------------------ the context


def test_sigint_is_deferred_to_the_check_point_and_the_handler_restored():
    before = signal.getsignal(signal.SIGINT)
    with deferred_interrupt() as stop:
        assert stop.active and signal.getsignal(signal.SIGINT) is not before
        try:
            _sigint()
            for _ in range(1000):  # bytecodes, where a pending signal would be raised
                pass
        except KeyboardInterrupt:
            pytest.fail("SIGINT raised inside the deferral, before the check point")
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            stop.check()
    assert signal.getsignal(signal.SIGINT) is before
    assert not stop.active


def test_no_signal_no_request():
    with deferred_interrupt() as stop:
        assert isinstance(stop, InterruptRequest)
        stop.check()
    assert not stop.requested


def test_second_sigint_raises_at_once_and_restores():
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupt() as stop:
            _sigint()
            assert stop.requested
            _sigint()  # the escape hatch
            pytest.fail("the second SIGINT did not raise")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_nested_deferral_passes_the_request_out():
    with deferred_interrupt() as outer:
        with deferred_interrupt() as inner:
            _sigint()
        assert inner.requested and outer.requested
        assert signal.getsignal(signal.SIGINT) == outer._handle


def test_ignored_sigint_is_left_alone():
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with deferred_interrupt() as stop:
            assert not stop.active and signal.getsignal(signal.SIGINT) == signal.SIG_IGN
            _sigint()
        assert not stop.requested
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_outside_the_main_thread_nothing_changes():
    seen: list = []

    def body():
        with deferred_interrupt() as stop:
            seen.append((stop.active, signal.getsignal(signal.SIGINT)))

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [(False, signal.default_int_handler)]


# ------------------------------------------------------------------------------ grid SLAM


@pytest.fixture(scope="module")
def grid_scans():
    """The first 40 scans of a lap of a simulated office (2 Hz, 120 beams): 10-20 updates."""
    run = simulate(4, world=make_office(4, 24.0, 18.0), n_loops=1, rate=2.0, lidar={"n_beams": 120})
    return run.scans[:40]


GRID = GridSLAMParams(particles=4, resampleThreshold=1.0)  # resample at every update


def _signal_on_call(obj, name: str, k: int, n_signals: int = 1) -> list[int]:
    """Make the ``k``-th call of ``obj.name`` (an instance attribute shadowing the method) send SIGINT
    after it returned, still inside the caller's step."""
    orig = getattr(obj, name)
    calls = [0]

    def hooked(*a, **kw):
        out = orig(*a, **kw)
        calls[0] += 1
        if calls[0] == k:
            for _ in range(n_signals):
                _sigint()
        return out

    setattr(obj, name, hooked)
    return calls


def _assert_same_grid(slam_a, res_a, slam_b, res_b):
    for f in ("timestamps", "poses", "updates", "ess", "resampled"):
        np.testing.assert_array_equal(getattr(res_a, f), getattr(res_b, f), err_msg=f)
    assert res_a.best == res_b.best and res_a.failed_matches == res_b.failed_matches
    np.testing.assert_array_equal(slam_a.poses, slam_b.poses)
    np.testing.assert_array_equal(slam_a.log_weights, slam_b.log_weights)
    for i in range(slam_a.n):
        pa, oa = slam_a.maps.probability(i)
        pb, ob = slam_b.maps.probability(i)
        assert oa == ob
        np.testing.assert_array_equal(pa, pb, err_msg=f"map of particle {i}")
        for ta, tb in zip(slam_a.lineage(i), slam_b.lineage(i), strict=True):
            np.testing.assert_array_equal(ta, tb)


@pytest.mark.parametrize(("hook", "k"), [("insert", 6), ("resample", 4)])
def test_gridslam_sigint_mid_update_equals_a_shorter_run(grid_scans, hook, k):
    """SIGINT after the scan went into the maps (or after they were resampled) but before the poses
    were committed: the run finishes that update, stops, and equals ``max_scans`` = its scans."""
    slam = GridSLAM(GRID)
    calls = _signal_on_call(slam.maps, hook, k)
    res = _run(slam.run, grid_scans, np.random.default_rng(0))
    assert calls[0] == k and res.interrupted
    n = res.n_scans
    assert 0 < n < len(grid_scans)
    if hook == "insert":  # the first scan, then one insertion per update
        assert res.n_updates == k
    ref_slam = GridSLAM(GRID)
    ref = ref_slam.run(grid_scans, np.random.default_rng(0), max_scans=n)
    assert not ref.interrupted and ref.n_scans == n
    _assert_same_grid(slam, res, ref_slam, ref)


def test_gridslam_keyboardinterrupt_from_callback_keeps_the_scan_done(grid_scans):
    def cb(slam, updated):
        if slam.n_scans == 17:
            raise KeyboardInterrupt

    slam = GridSLAM(GRID)
    res = _run(slam.run, grid_scans, np.random.default_rng(0), callback=cb)
    assert res.interrupted and res.n_scans == 17
    ref_slam = GridSLAM(GRID)
    _assert_same_grid(slam, res, ref_slam, ref_slam.run(grid_scans, np.random.default_rng(0), max_scans=17))


def test_gridslam_second_sigint_mid_update_propagates(grid_scans):
    """The escape hatch inside an update that has changed the maps: no consistent result exists, the
    interrupt goes on to the caller (the CLI prints ``pfslam: interrupted``)."""
    slam = GridSLAM(GRID)
    _signal_on_call(slam.maps, "insert", 3, n_signals=2)
    with pytest.raises(KeyboardInterrupt):
        slam.run(grid_scans, np.random.default_rng(0))


def test_warmup_reraises_a_sigint(monkeypatch):
    step = GridSLAM.step
    calls = [0]

    def hooked(self, scan, rng):
        calls[0] += 1
        if calls[0] == 2:
            _sigint()
        return step(self, scan, rng)

    monkeypatch.setattr(GridSLAM, "step", hooked)
    with pytest.raises(KeyboardInterrupt):
        warmup()
    assert calls[0] == 2  # stopped after that scan: no further scans, no second run


def test_warmup_reraises_a_caught_keyboardinterrupt(monkeypatch):
    step = GridSLAM.step

    def hooked(self, scan, rng):
        if self.n_scans == 1:
            raise KeyboardInterrupt
        return step(self, scan, rng)

    monkeypatch.setattr(GridSLAM, "step", hooked)
    with pytest.raises(KeyboardInterrupt):
        warmup()


# ------------------------------------------------------------------------------ landmark SLAM


@pytest.fixture(scope="module")
def landmark_log():
    return synthetic_log(11, n_steps=60, n_landmarks=15)


def _landmark_run(kind, log, callback=None):
    if kind == "ekf":
        return EKFSLAM().run(log, callback=callback)
    return FastSLAM(version=2, n_particles=30).run(log, 0, callback=callback)


def _assert_same_landmark_result(a, b):
    for f in dataclasses.fields(a):
        if f.name in ("timings", "stats", "params"):
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        else:
            assert va == vb, f.name
    skip = {"interrupted", "pool_blocks"}  # the pool starts sized by the ids of the whole log
    for key in a.stats.keys() - skip:
        np.testing.assert_array_equal(a.stats[key], b.stats[key], err_msg=key)


@pytest.mark.parametrize("kind", ["fastslam", "ekf"])
def test_landmark_slam_sigint_in_a_step_equals_a_shorter_run(landmark_log, kind):
    """SIGINT during step 20 (its callback): the step is finished, the run stops there, and the result,
    landmarks included, equals a run over the first 21 steps."""

    def cb(s, state, info):
        if s == 20:
            _sigint()

    r = _run(_landmark_run, kind, landmark_log, cb)
    assert r.stats["interrupted"] and r.stats["steps"] == 21
    ref = _landmark_run(kind, landmark_log.slice_steps(21))
    assert not ref.stats["interrupted"]
    _assert_same_landmark_result(r, ref)


@pytest.mark.parametrize("kind", ["fastslam", "ekf"])
def test_landmark_slam_keyboardinterrupt_from_callback_drops_that_step(landmark_log, kind):
    """A ``KeyboardInterrupt`` raised by the callback of step 20: the result holds steps 0-19, the
    landmarks as they were after them (the state itself has step 20 in it)."""

    def cb(s, state, info):
        if s == 20:
            raise KeyboardInterrupt

    r = _run(_landmark_run, kind, landmark_log, cb)
    assert r.stats["interrupted"] and r.stats["steps"] == 20
    _assert_same_landmark_result(r, _landmark_run(kind, landmark_log.slice_steps(20)))


@pytest.mark.parametrize("kind", ["fastslam", "ekf"])
def test_landmark_slam_interrupt_in_the_first_step(landmark_log, kind):
    """SIGINT in step 0: that step is finished and returned; a ``KeyboardInterrupt`` raised in it
    leaves nothing to return and propagates."""
    log = landmark_log.slice_steps(5)

    def signal_cb(s, state, info):
        if s == 0:
            _sigint()

    r = _run(_landmark_run, kind, log, signal_cb)
    assert r.stats["interrupted"] and r.stats["steps"] == 1
    _assert_same_landmark_result(r, _landmark_run(kind, log.slice_steps(1)))

    def raise_cb(s, state, info):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _landmark_run(kind, log, raise_cb)


# ------------------------------------------------------------------------------ MCL


@pytest.fixture(scope="module")
def mcl_setup():
    from pfslam.localization import MCL
    from pfslam.maps import OccupancyGrid
    from pfslam.models import LikelihoodFieldModel, OdometryMotionModel
    from pfslam.sim import Lidar, World, sample_odometry
    from pfslam.types import LaserScan

    walls = np.array(
        [[0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0], [2, 0, 2, 2.5], [4, 1.5, 4, 4]], float
    )
    world = World(walls=walls + 0.025, boundary=np.array([[0, 0], [6, 0], [6, 4], [0, 4]]) + 0.025)
    occ, origin = world.rasterize(0.05)
    free, _ = world.free_mask(0.05)
    grid = OccupancyGrid.from_occupancy(occ, 0.05, origin, free=free)
    t = np.linspace(0.0, 1.0, 30)
    true = np.c_[1.0 + 0.2 * t, 0.8 + 2.4 * t, np.full(t.size, math.pi / 2)]
    rng = np.random.default_rng(3)
    odom = sample_odometry(true, (0.01, 0.001, 0.01, 0.001), rng)
    lidar = Lidar(world, n_beams=90, max_range=8.0, sigma=0.02)
    R = lidar.scan_many(true, np.arange(t.size) * 0.2, rng)
    scans = [
        LaserScan(0.2 * i, R[i].copy(), lidar.angles, 8.0, odom[i].copy(), odom[i].copy(), line=i + 1)
        for i in range(t.size)
    ]
    sensor = LikelihoodFieldModel(sigma_hit=0.05, z_hit=0.95, z_rand=0.05, max_range=8.0)

    def make():
        return MCL(
            grid, OdometryMotionModel((0.05, 0.005, 0.02, 0.005)), sensor, n_particles=200,
            update_min_d=0.0, update_min_a=0.0, max_beams=30,
        )  # fmt: skip

    return make, scans, true[0]


def _assert_same_mcl(a, b):
    for f in ("timestamps", "poses", "covs", "converged", "updated", "n_particles", "weight", "p_inject"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(a.lines, b.lines)
    np.testing.assert_array_equal(a.state.particles, b.state.particles)
    np.testing.assert_array_equal(a.state.logw, b.state.logw)
    assert len(a.step_s) == len(a.poses)


def test_mcl_sigint_between_records_equals_a_run_stopped_there(mcl_setup, monkeypatch):
    """SIGINT while MCL records the estimate of scan 9 (``extra`` read between the appends): the run
    keeps scan 9 in full and stops, like one whose callback returns False at scan 9."""
    make, scans, start = mcl_setup
    from pfslam.localization import mcl as mcl_module

    step = mcl_module.MCL.step

    class Extra(dict):
        def get(self, key, default=None):
            if key == "p_inject":
                _sigint()
            return super().get(key, default)

    def hooked(self, state, scan, odom_pose=None, rng=None):
        new, est = step(self, state, scan, odom_pose, rng)
        if scan.line == 10:
            est = dataclasses.replace(est, extra=Extra(est.extra))
        return new, est

    monkeypatch.setattr(mcl_module.MCL, "step", hooked)
    a = _run(make().run, scans, np.random.default_rng(1), initial_pose=start)
    assert a.timings["interrupted"] and a.poses.shape == (10, 3)
    monkeypatch.undo()
    b = make().run(scans, np.random.default_rng(1), initial_pose=start, callback=lambda i, *_: i < 9)
    assert not b.timings["interrupted"]
    _assert_same_mcl(a, b)


# ------------------------------------------------------------------------------ CLI


def test_cli_interrupt_during_start_up_exits_130(monkeypatch, capsys):
    from pfslam.cli import main as cli_main

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main, "build_parser", interrupted)
    assert _run(cli_main.main, ["slam", "grid", "--help"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "pfslam: interrupted"
