"""Beam skipping of the fused likelihood-field weighting (``FieldParams.beam_skip``, as ROS AMCL's)."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.localization.sensors import FieldParams, FieldWeigher

ZERO = np.zeros(3)


def _setup(scenario, k=40, n=200, seed=3):
    """Particles around the true pose of scan ``k`` and that scan's 60 beams with valid readings."""
    rng = np.random.default_rng(seed)
    pose = scenario.true[k]
    parts = pose + rng.normal(scale=[0.03, 0.03, 0.01], size=(n, 3))
    sc = scenario.scans[k]
    r, a = np.asarray(sc.ranges), np.asarray(sc.angles)
    # beams that the map explains at the true pose (end point within 10 cm of a wall): the simulated
    # scan also holds random readings, which skipping would rightly leave out
    lp = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0)).per_beam(
        pose, ZERO, r, a, 10.0
    )
    good = np.flatnonzero(
        (r < sc.max_range) & (lp > np.log(0.95 * np.exp(-2.0) / (0.05 * np.sqrt(2 * np.pi))))
    )
    ok = good[:: max(1, good.size // 60)][:60]
    assert ok.size == 60
    return np.ascontiguousarray(parts), r[ok].copy(), a[ok].copy()


def test_unmapped_obstacle_beams_are_left_out(scenario):
    parts, r, a = _setup(scenario)
    # a person 0.4 m in front of the laser on 9 consecutive beams: end points in free space for all
    blocked = np.arange(20, 29)
    r_occl = r.copy()
    r_occl[blocked] = 0.4
    plain = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0))
    skip = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0, beam_skip=0.5))
    got = skip.loglik(parts, ZERO, r_occl, a, 10.0)
    assert skip.skipped == blocked.size
    keep = np.setdiff1d(np.arange(r.size), blocked)
    want = plain.loglik(parts, ZERO, r[keep], a[keep], 10.0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # without skipping the occluded beams count (and pull the weights): the results differ
    assert not np.allclose(plain.loglik(parts, ZERO, r_occl, a, 10.0), want)


def test_all_beams_used_when_most_disagree(scenario):
    parts, r, a = _setup(scenario)
    # the belief is elsewhere (2 m off): almost every beam disagrees -> all are used, as without skipping
    far = parts + np.array([2.0, -1.0, 0.7])
    plain = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0))
    probe = FieldWeigher(
        scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0, beam_skip=0.5, beam_skip_error=1.0)
    )
    probe.loglik(far, ZERO, r, a, 10.0)
    assert probe.skipped > 0.5 * r.size  # most beams disagree with this belief
    skip = FieldWeigher(
        scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0, beam_skip=0.5, beam_skip_error=0.5)
    )
    got = skip.loglik(far, ZERO, r, a, 10.0)
    assert skip.skipped == 0
    np.testing.assert_allclose(got, plain.loglik(far, ZERO, r, a, 10.0), rtol=0, atol=1e-9)


def test_no_beam_skipped_in_a_clean_scan(scenario):
    parts, r, a = _setup(scenario)
    skip = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0, beam_skip=0.5))
    plain = FieldWeigher(scenario.view, FieldParams(sigma_hit=0.05, max_range=10.0))
    np.testing.assert_allclose(skip.loglik(parts, ZERO, r, a, 10.0), plain.loglik(parts, ZERO, r, a, 10.0))
    assert skip.skipped == 0


@pytest.mark.parametrize("kw", [{"beam_skip": -1.0}, {"beam_skip_threshold": 1.5}, {"beam_skip_error": -0.1}])
def test_bad_parameters(kw):
    with pytest.raises(ValueError, match="beam_skip"):
        FieldParams(**kw)


def test_fit_counts_only_the_beams_kept(scenario):
    """Augmented MCL's fit skips the beams beam skipping left out, so an occlusion is not a kidnapping."""
    from pfslam.localization import MCL
    from pfslam.models import OdometryMotionModel

    parts, r, a = _setup(scenario)
    r_occl = r.copy()
    r_occl[20:29] = 0.4
    fp = FieldParams(sigma_hit=0.05, max_range=10.0, beam_skip=0.5)
    mcl = MCL(scenario.grid, OdometryMotionModel((0.01, 0.001, 0.01, 0.001)), fp, max_beams=None)
    w = mcl.weigher
    w.loglik(parts, ZERO, r_occl, a, 10.0)
    assert w.used is not None and (~w.used).sum() == 9 and not w.used[20:29].any()
    scan = scenario.scans[40]
    pose = scenario.true[40]
    full = mcl.fit(pose, scan, beams=(r_occl, a, 10.0))
    kept = mcl.fit(pose, scan, beams=(r_occl, a, 10.0), used=w.used)
    clean = mcl.fit(pose, scan, beams=(r, a, 10.0))
    lp = w.per_beam(pose, ZERO, r_occl, a, 10.0)
    np.testing.assert_allclose(kept, np.mean(np.exp(lp[w.used])))
    assert full < 0.9 * clean  # the occluded beams drag the plain fit down ...
    assert kept > 0.95 * clean  # ... not the fit over the kept ones


def test_only_short_beams_stay_out_of_the_fit(scenario):
    """A left-out beam that ends short of the map's wall may be an occluder; one reaching past it is not."""
    from pfslam.localization import MCL
    from pfslam.models import OdometryMotionModel

    _, r, a = _setup(scenario)
    fp = FieldParams(sigma_hit=0.05, max_range=10.0, beam_skip=0.5)
    mcl = MCL(scenario.grid, OdometryMotionModel((0.01, 0.001, 0.01, 0.001)), fp, max_beams=None)
    rr = r.copy()
    rr[10:15] = 0.4  # a person in front of the laser
    rr[30:35] = np.minimum(r[30:35] + 2.0, 9.9)  # through the wall: not an occlusion
    used = np.ones(r.size, dtype=bool)
    used[10:15] = used[30:35] = False
    out = mcl._occluded_kept(scenario.true[40], scenario.scans[40], rr, a, 10.0, used, 0.5)
    assert not out[10:15].any() and out[30:35].all() and out[used].all()
