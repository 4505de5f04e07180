"""Shared fixtures.

Dataset tests: :func:`dataset_path` returns the path of a file under the data root; when the
file is missing the test is skipped, except under ``CI=true``, where it fails (CI has the data).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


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
