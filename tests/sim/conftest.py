"""Fixtures of the simulator tests: one small office run shared by the tests that need a whole run."""

from __future__ import annotations

import pytest

from pfslam.sim import simulate


@pytest.fixture(scope="session")
def office_run():
    """Seed 1 office, three laps (ring, left and right half rings), 2 people, a 90-beam lidar."""
    return simulate(1, n_loops=3, people=2, lidar={"n_beams": 90}, visit_rooms=0.3)
