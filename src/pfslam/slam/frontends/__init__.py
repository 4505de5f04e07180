"""Front ends of landmark SLAM: real and simulated logs as :class:`~.base.LandmarkLog`.

* :mod:`.base` -- the log (steps of odometry increments and range-bearing observations), builders
  from velocities or increments, the run result.
* :mod:`.mrclam` -- UTIAS MRCLAM robots (Leung et al., IJRR 2011).
* :mod:`.victoria` -- Victoria Park: tree trunks detected in the laser, the car's kinematics
  (Guivant & Nebot, IEEE T-RA 2001).
* :mod:`.dlr` -- DLR Spatial Cognition circles (Frese 2006).
* :mod:`.synthetic` -- simulated runs with exactly known noise, and :func:`~.synthetic.log_from_sim`.
* :mod:`.evaluation` -- first-pose alignment, trajectory, landmark and GPS errors.

:func:`load_landmark_log` opens any of the real data sets by canonical name or path.
"""

from __future__ import annotations

import os
from pathlib import Path

from .base import (
    LandmarkLog,
    LandmarkSLAMResult,
    MotionNoise,
    interpolate_poses,
    log_from_increments,
    log_from_velocities,
    trajectory_at_odometry,
)

__all__ = [
    "LandmarkLog",
    "LandmarkSLAMResult",
    "MotionNoise",
    "dataset_kind",
    "interpolate_poses",
    "load_landmark_log",
    "log_from_increments",
    "log_from_velocities",
    "trajectory_at_odometry",
]


def dataset_kind(path: str | os.PathLike) -> str:
    """``"mrclam"``, ``"victoria"`` or ``"dlr"`` from the files at ``path``.

    Raises
    ------
    ValueError
        If the path is none of them.
    """
    p = Path(path)
    if p.is_dir():
        names = {q.name for q in p.iterdir()}
        if "Barcodes.dat" in names or "Barcodes.dat.gz" in names:
            return "mrclam"
        if (p / "ascii-original" / "victoria_park_ascii.zip").exists() or "victoria_park_ascii.zip" in names:
            return "victoria"
        if "map.circles" in names or "map.circles.gz" in names:
            return "dlr"
    else:
        if p.name.endswith(".zip") and "victoria" in p.name.lower():
            return "victoria"
        if p.name.startswith("map.circles"):
            return "dlr"
    raise ValueError(f"{p}: not an MRCLAM folder, Victoria Park folder/zip or DLR map.circles file")


def load_landmark_log(
    name_or_path: str | os.PathLike,
    *,
    robot: int = 1,
    data: str | os.PathLike | None = None,
    **kw,
) -> LandmarkLog:
    """Open a landmark data set by canonical name (``mrclam6``, ``victoria-park``, ``dlr``, ...) or path.

    Parameters
    ----------
    name_or_path : str or PathLike
    robot : int
        MRCLAM robot, from 1.
    data : str or PathLike, optional
        Data root (``docs/design.md``, section Data root).
    **kw
        Passed to the front end (:func:`.mrclam.mrclam_log`, :func:`.victoria.victoria_log`,
        :func:`.dlr.dlr_log`).

    Raises
    ------
    pfslam.datasets.DatasetNotFound
        Unknown name or missing data.
    ValueError
        A path that is none of the known kinds.
    """
    from pfslam.datasets.registry import resolve

    p = resolve(name_or_path, data)
    if p.is_dir() and dataset_kind(p) == "dlr":
        p = next(q for q in (p / "map.circles", p / "map.circles.gz") if q.exists())
    kind = dataset_kind(p)
    if kind == "mrclam":
        from .mrclam import mrclam_log

        return mrclam_log(p, robot, **kw)
    if kind == "victoria":
        from .victoria import victoria_log

        return victoria_log(p, **kw)
    from .dlr import dlr_log

    return dlr_log(p, **kw)
