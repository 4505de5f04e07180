"""Shared fixtures, and the hypothesis profile (derandomized: the same examples on every run).

Dataset tests: :func:`dataset_path` returns the path of a file under the data root; when the
file is missing the test is skipped, except under ``CI=true``, where it fails (CI has the data).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

# Property tests draw the same examples on every run (CI included): a failure found once is found again,
# and a green run stays green.  Tests may still raise max_examples with their own @settings.
settings.register_profile("pfslam", derandomize=True, database=None)
settings.load_profile("pfslam")


def _data_root() -> Path:
    env = os.environ.get("PFSLAM_DATA")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "datasets"


@pytest.fixture(scope="session")
def data_root() -> Path:
    return _data_root()


@pytest.fixture
def dataset_path(data_root):
    def get(rel: str) -> Path:
        p = data_root / rel
        if not p.exists():
            msg = f"dataset file missing: {p}"
            if os.environ.get("CI", "").lower() == "true":
                pytest.fail(msg + " (CI=true: datasets must be present)")
            pytest.skip(msg)
        return p

    return get


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
