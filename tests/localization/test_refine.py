"""The scan-matched refinement of MCL's estimate (``MCL(refine=True)``) and the shared pattern search.

Known answers: the search finds the maximum of a quadratic to its final step; on the simulated world of
``conftest.py`` (lidar noise 2 cm, a 5 cm map whose walls run through cell centres) a pose estimate
put 4 cm / 1.5 deg off the true pose is refined to within 1 cm / 0.3 deg of it, and a tracking run
with refinement is no worse than without while its particles are bit-identical.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.geometry import between
from pfslam.localization import MCL, PoseEstimate
from pfslam.localization.refine import STENCIL, pattern_search, prior_objective
from pfslam.models import LikelihoodFieldModel, OdometryMotionModel

ALPHA = (0.05, 0.005, 0.02, 0.005)


def make(scenario, **kw):
    """The tracking filter of ``test_mcl.py`` (500 particles, 60 beams, no recovery), with ``kw``."""
    base = {"n_particles": 500, "update_min_d": 0.0, "update_min_a": 0.0, "max_beams": 60, "alpha_fast": 0.0}
    base["extra_noise"] = [(0.5, 0.02, 0.02)]
    sensor = LikelihoodFieldModel(sigma_hit=0.05, z_hit=0.95, z_rand=0.05, max_range=10.0)
    return MCL(scenario.grid, OdometryMotionModel(ALPHA), sensor, **base | kw)


def test_stencil_is_the_3x3x3_cube_centre_first():
    assert STENCIL.shape == (27, 3)
    assert (STENCIL[0] == 0).all()
    assert len({tuple(r) for r in STENCIL}) == 27 and np.abs(STENCIL).max() == 1


def test_pattern_search_finds_the_maximum_of_a_quadratic():
    """Concave quadratic with its peak at (0.123, -0.456, 0.2): found to within the final step."""
    peak = np.array([0.123, -0.456, 0.2])
    A = np.diag([4.0, 1.0, 9.0])

    def f(P):
        d = P - peak
        return -np.einsum("ni,ij,nj->n", d, A, d)

    x, v, it = pattern_search(f, np.zeros(3), (0.08, 0.04), (0.001, 0.0005), 400)
    assert np.abs(x[:2] - peak[:2]).max() <= 0.001
    assert abs(x[2] - peak[2]) <= 0.0005
    assert v == pytest.approx(f(x[None])[0]) and 1 < it < 400


def test_pattern_search_stops_at_max_iter_and_wraps_heading():
    x, _, it = pattern_search(lambda P: P[:, 2], np.array([0.0, 0.0, 3.1]), (0.1, 0.1), (1e-9, 1e-9), 5)
    assert it == 5
    assert -math.pi <= x[2] < math.pi  # 3.1 + 5 * 0.1 wrapped


def test_prior_objective_penalises_distance_with_wrapped_heading():
    f = prior_objective(lambda P: np.where(P[:, 0] > 9, np.nan, 0.0), [0.0, 0.0, math.pi - 0.01], (0.1, 0.2))
    P = np.array([[0.1, 0.0, math.pi - 0.01], [0.0, 0.0, -math.pi + 0.01], [10.0, 0.0, 0.0]])
    v = f(P)
    assert v[0] == pytest.approx(-0.5)
    assert v[1] == pytest.approx(-0.5 * (0.02 / 0.2) ** 2)  # across the cut: 0.02 rad, not 2 pi
    assert v[2] == -np.inf  # NaN log-likelihood


def test_refined_moves_an_offset_estimate_to_the_true_pose(scenario):
    """Estimate 4 cm / 1.5 deg off the truth at scan k: refined within 1 cm and 0.3 deg, for 5 scans."""
    mcl = make(scenario, refine=True)
    for k in (10, 40, 80, 120, 160):
        true = scenario.true[k]
        off = true + np.array([0.03, -0.0265, math.radians(1.5)])
        est = PoseEstimate(pose=off, cov=np.eye(3) * 1e-4, converged=True)
        r = mcl.refined(est, scenario.scans[k])
        d = between(true[None], r.pose[None])[0]
        assert math.hypot(d[0], d[1]) < 0.01, (k, d)
        assert abs(math.degrees(d[2])) < 0.3, (k, d)
        assert np.array_equal(r.extra["cloud_pose"], off)


def test_refined_leaves_unconverged_or_disabled_estimates_alone(scenario):
    est = PoseEstimate(pose=scenario.true[10] + 0.05, cov=np.eye(3), converged=False)
    assert make(scenario, refine=True).refined(est, scenario.scans[10]) is est
    est_c = PoseEstimate(pose=est.pose, cov=est.cov, converged=True)
    assert make(scenario).refined(est_c, scenario.scans[10]) is est_c


def test_tracking_with_refinement_same_particles_no_worse(scenario):
    """Same seed: the particle sets are bit-identical with and without refinement; the refined run's
    median error is no larger (tolerance 1 mm) and its heading error stays within 1 deg."""
    runs = {}
    for flag in (False, True):
        res = make(scenario, refine=flag).run(
            scenario.scans,
            np.random.default_rng(3),
            initial_pose=scenario.true[0],
            initial_cov=(1e-4, 1e-4, 1e-4),
        )
        runs[flag] = res
    assert np.array_equal(runs[False].state.particles, runs[True].state.particles)
    e = {f: np.hypot(*(r.poses[:, :2] - scenario.true[:, :2]).T) for f, r in runs.items()}
    assert np.median(e[True]) <= np.median(e[False]) + 1e-3
    assert np.degrees(np.abs(between(scenario.true, runs[True].poses)[:, 2])).max() < 1.0
    assert not np.array_equal(runs[False].poses, runs[True].poses)


def test_scans_between_updates_are_refined_too(scenario):
    """Updates only every 0.5 m / 0.3 rad: the poses of the scans in between, chained by odometry from
    the last update, come closer to the truth when refined (median at least 20 % lower); the update
    poses are those of a run that refines at updates only (the state chains from them)."""
    med = {}
    for flag in (False, True):
        res = make(scenario, refine=flag, update_min_d=0.5, update_min_a=0.3).run(
            scenario.scans, np.random.default_rng(1), initial_pose=scenario.true[0], initial_cov=(1e-4,) * 3
        )
        between_ = ~res.updated
        assert 50 < between_.sum() < len(scenario.scans) - 10
        e = np.hypot(*(res.poses[between_, :2] - scenario.true[between_, :2]).T)
        med[flag] = np.median(e)
    assert med[True] < 0.8 * med[False], med


@pytest.mark.parametrize(
    "kw",
    [
        {"refine_prior": (0.0, 0.02)},
        {"refine_step": (0.02,)},
        {"refine_tol": (float("nan"), 0.001)},
        {"refine_iters": 0},
    ],
)
def test_bad_refine_arguments(scenario, kw):
    with pytest.raises(ValueError, match="refine"):
        make(scenario, **kw)
