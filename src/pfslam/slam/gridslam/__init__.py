"""Rao-Blackwellized particle filter grid SLAM with the improved proposal (GMapping class).

Grisetti, Stachniss & Burgard, "Improved techniques for grid mapping with Rao-Blackwellized particle
filters", IEEE T-RO 23(1), 2007.

* :mod:`.gridslam` -- :class:`GridSLAM`, :class:`GridSLAMParams`, :class:`GridSLAMResult`.
* :mod:`.scanmatch` -- the scan matcher, the beam likelihood and the Gaussian fit of the proposal.
* :mod:`.tiles` -- :class:`TileMaps`, the particles' maps as shared copy-on-write tiles.
"""

from .gridslam import GridSLAM, GridSLAMParams, GridSLAMResult, PreparedScan, motion_std, prepare_scan, warmup
from .scanmatch import (
    gaussian_from_samples,
    hermite_nodes,
    match_scan,
    proposal_gaussian,
    scan_log_likelihood,
    scan_normals,
)
from .tiles import NEAR_NONE, MapStats, TileMaps

__all__ = [
    "NEAR_NONE",
    "GridSLAM",
    "GridSLAMParams",
    "GridSLAMResult",
    "MapStats",
    "PreparedScan",
    "TileMaps",
    "gaussian_from_samples",
    "match_scan",
    "proposal_gaussian",
    "motion_std",
    "prepare_scan",
    "hermite_nodes",
    "scan_log_likelihood",
    "scan_normals",
    "warmup",
]
