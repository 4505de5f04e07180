"""Agreement of an estimated occupancy grid with a reference grid.

Occupied cells of the estimate count as correct when a reference-occupied cell lies within
``tol`` metres (precision); reference-occupied cells that border observed free space count as found
when an estimated occupied cell lies within ``tol`` (recall over the *observed* part of the world, so
rooms the robot never saw do not count against it).  Free-space agreement: the fraction of cells the
estimate calls free that are free in the reference.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from pfslam.maps import OccupancyGrid

__all__ = ["MapAgreement", "map_agreement"]


@dataclass(frozen=True)
class MapAgreement:
    precision: float
    recall: float
    free_agreement: float
    n_estimated_occupied: int
    n_reference_observed: int

    def summary(self) -> dict:
        return asdict(self)


def _resample_onto(src: OccupancyGrid, mask: np.ndarray, dst: OccupancyGrid) -> np.ndarray:
    """Look up ``mask`` (over ``src``) at the cell centres of ``dst``; outside -> False."""
    H, W = dst.shape
    iy, ix = np.mgrid[0:H, 0:W]
    xy = dst.cell_to_world(np.stack([ix, iy], axis=-1))
    c = src.world_to_cell(xy)
    inside = (c[..., 0] >= 0) & (c[..., 0] < src.shape[1]) & (c[..., 1] >= 0) & (c[..., 1] < src.shape[0])
    out = np.zeros((H, W), dtype=bool)
    out[inside] = mask[c[..., 1][inside], c[..., 0][inside]]
    return out


def map_agreement(estimate: OccupancyGrid, reference: OccupancyGrid, *, tol: float = 0.1) -> MapAgreement:
    """Compare ``estimate`` with ``reference`` (both in the same world frame).

    Parameters
    ----------
    estimate, reference : OccupancyGrid
        The reference is looked up at the estimate's cell centres (resolutions may differ).
    tol : float
        Distance in metres within which an occupied cell counts as matched.
    """
    if tol < 0:
        raise ValueError(f"tol must be >= 0, got {tol}")
    est_occ = estimate.occupied_mask()
    est_free = estimate.free_mask()
    ref_occ = _resample_onto(reference, reference.occupied_mask(), estimate)
    ref_free = _resample_onto(reference, reference.free_mask(), estimate)
    res = estimate.resolution
    d_ref = (
        ndimage.distance_transform_edt(~ref_occ) * res if ref_occ.any() else np.full(est_occ.shape, np.inf)
    )
    d_est = (
        ndimage.distance_transform_edt(~est_occ) * res if est_occ.any() else np.full(est_occ.shape, np.inf)
    )
    n_est = int(est_occ.sum())
    precision = float((d_ref[est_occ] <= tol).mean()) if n_est else float("nan")
    # reference walls next to observed free space (within 2 cells)
    near_free = ndimage.binary_dilation(est_free, iterations=2)
    observed = ref_occ & near_free
    n_obs = int(observed.sum())
    recall = float((d_est[observed] <= tol).mean()) if n_obs else float("nan")
    free_agree = float(ref_free[est_free].mean()) if est_free.any() else float("nan")
    return MapAgreement(precision, recall, free_agree, n_est, n_obs)
