"""Initial particle sets: uniform over free space (global localization), Gaussian (tracking)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chisquare

from pfslam.localization import MapView, gaussian_poses, uniform_free_poses


def _view():
    occ = np.zeros((20, 30), dtype=bool)
    occ[:, 10] = True  # a wall splitting the map
    free = ~occ
    free[:, 25:] = False  # unknown strip on the right
    return MapView.from_arrays(occ, free, 0.1, (-1.0, 2.0))


def test_uniform_poses_lie_in_free_cells_and_are_uniform():
    v = _view()
    rng = np.random.default_rng(0)
    p = uniform_free_poses(v, 60000, rng)
    assert v.is_free(p[:, :2]).all()
    assert (p[:, 2] >= -np.pi).all() and (p[:, 2] < np.pi).all()
    # counts per free cell are uniform (chi-square test at the 0.1 % level; fixed seed)
    ix, iy, _ = v.cells_of(p[:, :2])
    counts = np.bincount(iy * v.shape[1] + ix, minlength=v.shape[0] * v.shape[1])[v.free_cells]
    assert chisquare(counts).pvalue > 1e-3
    # the left part (10 columns) and the right part (14 columns) get shares 10/24 and 14/24
    left = (ix < 10).mean()
    assert left == pytest.approx(10 / 24, abs=0.01)


def test_uniform_poses_in_a_region():
    v = _view()
    rng = np.random.default_rng(1)
    p = uniform_free_poses(v, 5000, rng, region=(-1.0, 2.0, -0.05, 2.55))
    assert (p[:, 0] <= -0.0).all() and (p[:, 1] <= 2.6).all()
    mask = np.zeros(v.shape, dtype=bool)
    mask[0:2, 0:3] = True
    q = uniform_free_poses(v, 1000, rng, region=mask)
    ix, iy, _ = v.cells_of(q[:, :2])
    assert mask[iy, ix].all()
    with pytest.raises(ValueError, match="no free cell"):
        uniform_free_poses(v, 10, rng, region=(0.05, 2.0, 0.06, 4.0))  # only the wall column
    with pytest.raises(ValueError, match="region"):
        uniform_free_poses(v, 10, rng, region=(1, 2, 3))


def test_gaussian_poses_moments():
    rng = np.random.default_rng(2)
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    p = gaussian_poses([1.0, -2.0, 0.5], cov, 200000, rng)
    np.testing.assert_allclose(p.mean(axis=0), [1.0, -2.0, 0.5], atol=3e-3)
    np.testing.assert_allclose(np.cov(p.T), cov, atol=2e-3)
    q = gaussian_poses([0.0, 0.0, np.pi - 0.01], [1e-4, 1e-4, 0.01], 1000, rng)
    assert (q[:, 2] >= -np.pi).all() and (q[:, 2] < np.pi).all()
    with pytest.raises(ValueError, match="positive semi-definite"):
        gaussian_poses([0, 0, 0], np.diag([1.0, -1.0, 1.0]), 10, rng)
    with pytest.raises(ValueError, match="pose"):
        gaussian_poses([0, 0], np.eye(3), 10, rng)


def test_mapview_from_grid_and_errors():
    from pfslam.maps import OccupancyGrid

    occ = np.zeros((10, 12), dtype=bool)
    occ[5, 3] = True
    g = OccupancyGrid.from_occupancy(occ, 0.05, (1.0, 1.0))
    v = MapView.from_grid(g)
    assert v.occupied.sum() == 1 and v.distance[5, 3] == 0.0
    # distances to the one obstacle, exactly
    assert v.distance[5, 7] == pytest.approx(4 * 0.05)
    assert v.distance[1, 0] == pytest.approx(5 * 0.05)  # (dy, dx) = (4, 3) cells
    assert v.free.sum() == 10 * 12 - 1
    with pytest.raises(TypeError, match="no attribute"):
        MapView.from_grid(object())
    with pytest.raises(ValueError, match="resolution"):
        MapView.from_arrays(occ, ~occ, 0.0, (0, 0))
