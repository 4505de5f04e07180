"""The MCL experiment harnesses (benchmarks/mcl_experiments.py, mcl_sim_experiments.py): known answers
of the scoring rules, and a short simulated run with people scored against ground truth."""

from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from pfslam.geometry import between

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def mods():
    sys.path.insert(0, str(BENCH))
    try:
        yield importlib.import_module("mcl_experiments"), importlib.import_module("mcl_sim_experiments")
    finally:
        sys.path.remove(str(BENCH))


def test_scored_mask(mods):
    mx, _ = mods
    idx = np.arange(3, 9)
    np.testing.assert_array_equal(mx.scored_mask(idx, 2), [True, False, True, False, True, False])
    assert mx.scored_mask(idx, 1).all()


def test_converged_at_known_answer(mods):
    mx, _ = mods
    pe = np.array([2.0, 1.0, 0.1, 0.2, 0.9, 0.1, 0.1, 0.1, 0.1, 0.1])
    he = np.zeros(10)
    scored = np.ones(10, dtype=bool)
    # first window of 3 updates all within 0.3 m starts at update 5
    assert mx.converged_at(pe, he, scored, hold=3) == 5
    # with update 4 unscored, the window 2..4 counts
    s2 = scored.copy()
    s2[4] = False
    assert mx.converged_at(pe, he, s2, hold=3) == 2
    # a heading error over 10 deg breaks a window
    he2 = he.copy()
    he2[6] = math.radians(11.0)
    assert mx.converged_at(pe, he2, scored, hold=3) == 7
    assert mx.converged_at(pe, he, scored, hold=20) == -1


def test_rebased_odometry_keeps_increments(mods, rng):
    mx, _ = mods
    from pfslam.types import LaserScan

    poses = np.cumsum(rng.normal(size=(6, 3)) * [0.3, 0.3, 0.2], axis=0)
    scans = [
        LaserScan(
            ranges=np.ones(3),
            angles=np.zeros(3),
            max_range=5.0,
            laser_pose=p,
            odom_pose=p,
            laser_offset=np.zeros(3),
            timestamp=float(i),
        )
        for i, p in enumerate(poses)
    ]
    anchor = np.array([10.0, -3.0, 1.0])
    odo = mx.rebased(scans, 2, 6, anchor, "odom")
    np.testing.assert_allclose(odo[0], anchor, atol=1e-12)
    for k in range(1, 4):
        d_ref = between(poses[k + 1], poses[k + 2])
        np.testing.assert_allclose(between(odo[k - 1], odo[k]), d_ref, atol=1e-12)


def test_sim_tracking_with_people_against_ground_truth(mods):
    """A 40 s run through office 0 with 10 people (not in the map): the semi-real filter setting tracks
    it to within a few centimetres of the true pose (simulated lidar sigma 1 cm)."""
    _, ms = mods
    scans, truth, grid = ms.make_world(0, people=10, duration=40.0)
    assert len(scans) == 201 and truth.shape == (201, 3)
    out = ms.sim_tracking(0, scans, truth, grid, quiet=True)
    assert out["lost_count"] == 0
    assert out["pos_median_m"] < 0.02
    assert out["pos_p95_m"] < 0.04
    assert out["head_median_deg"] < 0.3
