"""DLR Spatial Cognition dataset (Udo Frese): planar odometry and circular-landmark observations.

U. Frese, "Treemap: An O(log n) algorithm for indoor simultaneous localization and mapping",
Autonomous Robots 21(2), 2006 (the DLR-Spatial-Cognition data set, distributed with OpenSLAM's SLoM as
``map.circles``).  The file (format in its own header and ``README.slom``) is a sequence of

``STEP <image> <dX> <dY> <dPhi> <cXX> <cXY> <cYY> <cXPhi> <cYPhi> <cPhiPhi>``
    the robot pose after the step in the frame of the pose before it, with its covariance (note
    the order: the 2x2 position block first, then the entries with Phi);
``LANDMARK_C <pX> <pY> <quality> <cXX> <cXY> <cYY> <ID0> [<ID1> ...]``
    a circle seen in the image taken after the preceding STEP: its position in the robot frame, its
    covariance, the detector's confidence in [0, 1] and its identity (``-1`` unknown; more than one
    id when ambiguous).

The file's robot frame has **X to the right and -Y forward**, with ``dPhi`` turning from X towards Y
(checked on the data: composing the odometry this way predicts re-observed landmarks to 2.4 cm
median, against 12 cm with the opposite sign).  By default :func:`read_dlr` converts everything to
the pfslam frame (x forward, y left, counter-clockwise angles, ``docs/design.md``):
``x = -Y, y = -X, θ = -Phi``, covariances ``J C Jᵀ`` with the same (reflection) ``J``.  Composition of
steps is unchanged by this conjugation, so poses chained either way describe the same path.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.g2o import _iter_lines, _short, _wrap

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["DLRLog", "read_dlr"]

_J3 = ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
_J2 = ((0.0, -1.0), (-1.0, 0.0))


@dataclass(frozen=True, slots=True)
class DLRLog:
    """Odometry steps and their groups of landmark observations.

    Attributes
    ----------
    images : tuple of str, length S
        Image name of each step.
    odometry : ndarray, shape (S, 3)
        Pose after step ``s`` in the frame of the pose before it.
    odometry_cov : ndarray, shape (S, 3, 3)
    offsets : ndarray, shape (S + 1,), int64
        Observations made after step ``s`` are rows ``offsets[s]:offsets[s + 1]``.
    obs_step : ndarray, shape (K,), int64
        The step each observation follows.
    obs_xy : ndarray, shape (K, 2)
        Landmark position in the robot frame [m].
    obs_cov : ndarray, shape (K, 2, 2)
    obs_quality : ndarray, shape (K,)
    obs_id : ndarray, shape (K,), int64
        First listed identity (``-1``: unknown).
    obs_extra_ids : dict[int, tuple[int, ...]]
        For the rows that list more than one id: the further ids.
    frame : str
        ``"pfslam"`` (x forward, y left) or ``"native"`` (the file's X right, -Y forward).
    skipped : dict[str, int]
        Records of other types, by tag.
    """

    images: tuple[str, ...]
    odometry: Array
    odometry_cov: Array
    offsets: IntArray
    obs_step: IntArray
    obs_xy: Array
    obs_cov: Array
    obs_quality: Array
    obs_id: IntArray
    obs_extra_ids: dict[int, tuple[int, ...]] = field(default_factory=dict)
    frame: str = "pfslam"
    skipped: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        S = len(self.images)
        K = self.obs_step.shape[0]
        if (
            self.odometry.shape != (S, 3)
            or self.odometry_cov.shape != (S, 3, 3)
            or self.offsets.shape != (S + 1,)
        ):
            raise ValueError(
                f"DLRLog: expected odometry (S, 3), odometry_cov (S, 3, 3), offsets (S+1,) with S={S}; "
                f"got {self.odometry.shape}, {self.odometry_cov.shape}, {self.offsets.shape}"
            )
        shapes = (self.obs_xy.shape, self.obs_cov.shape, self.obs_quality.shape, self.obs_id.shape)
        if shapes != ((K, 2), (K, 2, 2), (K,), (K,)):
            raise ValueError(
                f"DLRLog: observation arrays must be (K, 2), (K, 2, 2), (K,), (K,); got {shapes}"
            )

    @property
    def n_steps(self) -> int:
        return len(self.images)

    @property
    def n_observations(self) -> int:
        return int(self.obs_step.shape[0])

    def observations(self, step: int) -> slice:
        """Rows of the observation arrays made after ``step`` (0-based)."""
        if not 0 <= step < self.n_steps:
            raise ValueError(f"step {step} out of range [0, {self.n_steps})")
        return slice(int(self.offsets[step]), int(self.offsets[step + 1]))

    def range_bearing(self) -> Array:
        """``(K, 2)`` ``(range, bearing)`` of the observations (meaningful in the pfslam frame)."""
        r = np.hypot(self.obs_xy[:, 0], self.obs_xy[:, 1])
        return np.stack([r, np.arctan2(self.obs_xy[:, 1], self.obs_xy[:, 0])], axis=-1)


def read_dlr(path: str | os.PathLike, *, native: bool = False) -> DLRLog:
    """Read ``map.circles`` (gzip or plain).

    Parameters
    ----------
    path : str or PathLike
    native : bool
        Keep the file's frame (X right, -Y forward) instead of converting to pfslam's.

    Returns
    -------
    DLRLog

    Raises
    ------
    DataFormatError
        For a STEP or LANDMARK line with the wrong number of fields, a non-number, a non-integer id,
        or a landmark before the first STEP.
    """
    images: list[str] = []
    odo: list[list[float]] = []
    obs: list[list[float]] = []
    ids: list[int] = []
    extra: dict[int, tuple[int, ...]] = {}
    obs_step: list[int] = []
    skipped: dict[str, int] = {}
    for n, text in _iter_lines(path):
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            continue
        tag = toks[0]
        if tag == "STEP":
            if len(toks) != 11:
                raise DataFormatError(
                    path, n, "STEP image dX dY dPhi cXX cXY cYY cXPhi cYPhi cPhiPhi", _short(text)
                )
            odo.append(_numbers(path, n, text, toks[2:11]))
            images.append(toks[1])
        elif tag in ("LANDMARK_C", "LANDMARK"):
            if len(toks) < 8:
                raise DataFormatError(path, n, f"{tag} pX pY quality cXX cXY cYY ID [ID ...]", _short(text))
            if not images:
                raise DataFormatError(path, n, "a STEP before the first landmark", _short(text))
            obs.append(_numbers(path, n, text, toks[1:7]))
            try:
                idl = [int(t) for t in toks[7:]]
            except ValueError:
                raise DataFormatError(path, n, "integer landmark ids", _short(text)) from None
            if any(not -1 <= i < 2**62 for i in idl):
                raise DataFormatError(path, n, "landmark ids >= -1", _short(text))
            ids.append(idl[0])
            if len(idl) > 1:
                extra[len(ids) - 1] = tuple(idl[1:])
            obs_step.append(len(images) - 1)
        else:
            skipped[tag] = skipped.get(tag, 0) + 1

    o = np.array(odo, dtype=np.float64).reshape(-1, 9)
    cxx, cxy, cyy, cxp, cyp, cpp = (o[:, k] for k in range(3, 9))
    cov3 = np.stack(
        [np.stack([cxx, cxy, cxp], -1), np.stack([cxy, cyy, cyp], -1), np.stack([cxp, cyp, cpp], -1)], axis=-2
    )
    motion = o[:, :3].copy()
    b = np.array(obs, dtype=np.float64).reshape(-1, 6)
    xy = b[:, :2].copy()
    cov2 = np.stack([np.stack([b[:, 3], b[:, 4]], -1), np.stack([b[:, 4], b[:, 5]], -1)], axis=-2)
    if not native:
        j3 = np.array(_J3)
        j2 = np.array(_J2)
        motion = motion @ j3.T
        cov3 = j3 @ cov3 @ j3.T
        xy = xy @ j2.T
        cov2 = j2 @ cov2 @ j2.T
    motion[:, 2] = _wrap(motion[:, 2])
    step_arr = np.array(obs_step, dtype=np.int64)
    offsets = np.searchsorted(step_arr, np.arange(len(images) + 1), side="left").astype(np.int64)
    return DLRLog(
        images=tuple(images),
        odometry=motion,
        odometry_cov=cov3,
        offsets=offsets,
        obs_step=step_arr,
        obs_xy=xy,
        obs_cov=cov2,
        obs_quality=b[:, 2].copy(),
        obs_id=np.array(ids, dtype=np.int64),
        obs_extra_ids=extra,
        frame="native" if native else "pfslam",
        skipped=skipped,
    )


def _numbers(path: str | os.PathLike, n: int, text: str, toks: list[str]) -> list[float]:
    try:
        vals = [float(t) for t in toks]
    except ValueError:
        raise DataFormatError(path, n, "numbers", _short(text)) from None
    if not all(np.isfinite(vals)):
        raise DataFormatError(path, n, "finite numbers", _short(text))
    return vals
