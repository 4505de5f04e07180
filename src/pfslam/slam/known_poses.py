"""Occupancy-grid mapping with known poses (Thrun et al., Probabilistic Robotics, Table 9.1).

Given scans and the poses they were taken at, fold every scan into a log-odds grid with the inverse
sensor model of :class:`pfslam.maps.OccupancyGrid`.  Poses come either from the log itself (the laser
pose recorded with each scan) or from a trajectory matched to the scans by timestamp.

Trajectories are robot poses; the laser pose is ``robot ⊕ scan.laser_offset`` (``docs/design.md``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from pfslam.geometry import compose
from pfslam.maps import OccupancyGrid
from pfslam.types import LaserScan

__all__ = ["KnownPoseMapper", "MappingStats", "match_timestamps"]


def match_timestamps(t_query: np.ndarray, t_ref: np.ndarray, tol: float) -> np.ndarray:
    """Index into sorted ``t_ref`` of the nearest stamp to each query, ``-1`` where none is within ``tol``.

    ``(Q,), (T,) -> (Q,) int64``.
    """
    t_query = np.atleast_1d(np.asarray(t_query, dtype=np.float64))
    t_ref = np.asarray(t_ref, dtype=np.float64)
    if t_ref.ndim != 1 or t_ref.size == 0:
        return np.full(t_query.shape, -1, dtype=np.int64)
    order = np.argsort(t_ref, kind="stable")
    ts = t_ref[order]
    pos = np.clip(np.searchsorted(ts, t_query), 1, max(len(ts) - 1, 1))
    left = np.clip(pos - 1, 0, len(ts) - 1)
    right = np.clip(pos, 0, len(ts) - 1)
    pick = np.where(np.abs(ts[left] - t_query) <= np.abs(ts[right] - t_query), left, right)
    ok = np.abs(ts[pick] - t_query) <= tol
    return np.where(ok, order[pick], -1).astype(np.int64)


@dataclass
class MappingStats:
    scans: int = 0
    inserted: int = 0
    unmatched: int = 0
    poses: list = field(default_factory=list)
    timestamps: list = field(default_factory=list)


class KnownPoseMapper:
    """Build an occupancy grid from scans at known poses.

    Parameters
    ----------
    resolution : float
        Cell size in metres.
    max_insert_range : float or None
        Cap on the length of a ray folded into the map (max-range readings clear free space up to it).
    poses : tuple (timestamps (T,), poses (T, 3)) or None
        Robot poses matched to scans by timestamp within ``tol``; ``None`` uses each scan's own
        recorded laser pose.
    """

    def __init__(
        self,
        *,
        resolution: float = 0.05,
        max_insert_range: float | None = None,
        poses: tuple[np.ndarray, np.ndarray] | None = None,
        tol: float = 1e-3,
        l_occ: float = 0.85,
        l_free: float = -0.4,
    ) -> None:
        if resolution <= 0:
            raise ValueError(f"resolution must be positive, got {resolution}")
        self.resolution = float(resolution)
        self.max_insert_range = max_insert_range
        self.tol = float(tol)
        self.l_occ = l_occ
        self.l_free = l_free
        self._traj = None
        if poses is not None:
            t, p = (np.asarray(a, dtype=np.float64) for a in poses)
            if p.ndim != 2 or p.shape[1] != 3 or t.shape != (p.shape[0],):
                raise ValueError(
                    f"poses: expected (T,) timestamps and (T, 3) poses, got {t.shape}, {p.shape}"
                )
            self._traj = (t, p)
        self.grid: OccupancyGrid | None = None
        self.stats = MappingStats()

    def laser_pose(self, scan: LaserScan) -> np.ndarray | None:
        """The world pose of the laser for ``scan`` or ``None`` when its timestamp has no match."""
        if self._traj is None:
            return scan.laser_pose
        idx = match_timestamps(np.array([scan.timestamp]), self._traj[0], self.tol)[0]
        if idx < 0:
            return None
        return compose(self._traj[1][idx], scan.laser_offset)

    def add(self, scan: LaserScan) -> bool:
        """Fold one scan into the map; returns whether it was inserted."""
        self.stats.scans += 1
        pose = self.laser_pose(scan)
        if pose is None:
            self.stats.unmatched += 1
            return False
        if self.grid is None:
            span = 2 * min(scan.max_range, self.max_insert_range or scan.max_range, 20.0)
            origin = (pose[0] - span / 2, pose[1] - span / 2)
            self.grid = OccupancyGrid.empty(span, span, self.resolution, origin=origin)
        self.grid.insert_scan(
            pose,
            scan.ranges,
            scan.angles,
            scan.max_range,
            l_occ=self.l_occ,
            l_free=self.l_free,
            max_insert_range=self.max_insert_range,
            grow=True,
        )
        self.stats.inserted += 1
        self.stats.poses.append(np.asarray(pose))
        self.stats.timestamps.append(scan.timestamp)
        return True

    def run(self, records: Iterable, progress=None) -> OccupancyGrid:
        """Consume records (scans; other record types are ignored) and return the grid."""
        it: Iterator = iter(records)
        for rec in it:
            if isinstance(rec, LaserScan):
                self.add(rec)
                if progress is not None:
                    progress.update(1)
        if self.grid is None:
            raise ValueError("no scan could be inserted (no scans in the log, or no pose matched)")
        return self.grid
