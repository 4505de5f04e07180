"""Plain data records shared by every layer (readers, simulator, filters, SLAM).

These hold no behaviour beyond validation, so any layer may import them without pulling in
another layer.  Shapes are fixed here and documented in ``docs/design.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["LaserScan", "Odometry", "LandmarkObservations", "VelocityCommand"]


@dataclass(frozen=True, slots=True)
class LaserScan:
    """One 2-D laser scan.

    Attributes
    ----------
    timestamp : float
        Seconds (the IPC timestamp of CARMEN logs).
    ranges : ndarray, shape (B,)
        Measured ranges in metres.  Readings ``>= max_range`` mean "no return"; NaN/inf are
        replaced by ``max_range`` by the readers (documented in ``docs/design.md``).
    angles : ndarray, shape (B,)
        Beam angles in the laser frame, radians, counter-clockwise from the laser's x axis.
    max_range : float
        Sensor maximum range in metres.
    laser_pose : ndarray, shape (3,)
        Pose of the laser in the odometry frame as recorded with the scan.
    odom_pose : ndarray, shape (3,)
        Pose of the robot in the odometry frame as recorded with the scan.
    laser_offset : ndarray, shape (3,)
        Pose of the laser in the robot frame (``laser_pose = odom_pose ⊕ laser_offset``).
    line : int
        Line number (1-based) in the source file, 0 if not from a file.
    """

    timestamp: float
    ranges: Array
    angles: Array
    max_range: float
    laser_pose: Array
    odom_pose: Array
    laser_offset: Array = field(default_factory=lambda: np.zeros(3))
    line: int = 0

    def __post_init__(self) -> None:
        if self.ranges.ndim != 1 or self.angles.shape != self.ranges.shape:
            raise ValueError(
                f"LaserScan: ranges {self.ranges.shape} and angles {self.angles.shape} must be equal (B,)"
            )
        if self.laser_pose.shape != (3,) or self.odom_pose.shape != (3,):
            raise ValueError("LaserScan: laser_pose and odom_pose must have shape (3,)")

    @property
    def n_beams(self) -> int:
        return int(self.ranges.shape[0])


@dataclass(frozen=True, slots=True)
class Odometry:
    """An odometry reading: the robot pose ``(3,)`` in the odometry frame at ``timestamp``."""

    timestamp: float
    pose: Array
    tv: float = 0.0
    rv: float = 0.0
    line: int = 0


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """Forward and angular velocity ``(v [m/s], w [rad/s])`` held from ``timestamp`` on."""

    timestamp: float
    v: float
    w: float


@dataclass(frozen=True, slots=True)
class LandmarkObservations:
    """Range-bearing observations taken at one time.

    Attributes
    ----------
    timestamp : float
    z : ndarray, shape (K, 2)
        ``(range [m], bearing [rad])`` in the robot (sensor) frame.
    ids : ndarray, shape (K,), int
        Landmark identities (``-1`` where unknown / a false detection is possible).
    """

    timestamp: float
    z: Array
    ids: NDArray[np.int64]
