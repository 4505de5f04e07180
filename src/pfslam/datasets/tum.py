"""TUM trajectory files: ``timestamp x y z qx qy qz qw`` per line (gzip or plain).

The format of the TUM RGB-D benchmark (Sturm et al., IROS 2012) as read by ``evo``.  pfslam's planar
poses ``(x, y, theta)`` are written with ``z = 0`` and the unit quaternion of a rotation by ``theta``
about z, ``(0, 0, sin(theta/2), cos(theta/2))`` (``docs/design.md``, section Files).  Reading takes the
yaw of the (normalized) quaternion, ``atan2(2 (qw qz + qx qy), 1 - 2 (qy^2 + qz^2))`` (the z-y-x Euler
yaw), so a trajectory with small roll/pitch still gives its heading; ``z`` is ignored.

Bad input: a line with other than 8 fields, a field that is not a finite number, or a zero quaternion
raises :class:`pfslam.datasets.errors.DataFormatError` (file, line, expected, found).  ``#`` comments
and blank lines are skipped.  Timestamps are returned in file order (not sorted, not checked).
"""

from __future__ import annotations

import gzip
import io
import math
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.datasets.carmen import iter_lines
from pfslam.datasets.errors import DataFormatError
from pfslam.geometry.se2 import wrap_angle

Array = NDArray[np.float64]

__all__ = ["read_tum", "write_tum", "yaw_from_quaternion", "quaternion_from_yaw"]


def yaw_from_quaternion(q: ArrayLike) -> Array:
    """Yaw (rad, in ``[-pi, pi)``) of quaternions ``(..., 4)`` = ``(qx, qy, qz, qw)``, normalized first."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ValueError(f"q: expected quaternions of shape (..., 4), got {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~(n > 0)):
        raise ValueError("q: zero or non-finite quaternion")
    qx, qy, qz, qw = np.moveaxis(q / n, -1, 0)
    return wrap_angle(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


def quaternion_from_yaw(theta: ArrayLike) -> Array:
    """Quaternions ``(..., 4)`` = ``(0, 0, sin(theta/2), cos(theta/2))`` of yaws ``(...)``."""
    t = np.asarray(theta, dtype=np.float64)
    q = np.zeros(t.shape + (4,))
    q[..., 2] = np.sin(0.5 * t)
    q[..., 3] = np.cos(0.5 * t)
    return q


def read_tum(path: str | Path) -> tuple[Array, Array]:
    """Read a TUM trajectory.

    Parameters
    ----------
    path : str or Path
        Plain or gzip (detected by magic bytes).

    Returns
    -------
    timestamps : ndarray, shape (T,)
    poses : ndarray, shape (T, 3)
        ``(x, y, yaw)``, yaw in ``[-pi, pi)``.

    Raises
    ------
    DataFormatError
        Malformed line (see the module docstring), truncated gzip.
    """
    path = Path(path)
    rows: list[list[float]] = []
    for lineno, text in iter_lines(path):
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            continue
        if len(toks) != 8:
            raise DataFormatError(
                path, lineno, "8 fields 'timestamp x y z qx qy qz qw'", f"{len(toks)} fields"
            )
        vals = []
        for name, tok in zip(("timestamp", "x", "y", "z", "qx", "qy", "qz", "qw"), toks):
            try:
                v = float(tok)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise DataFormatError(path, lineno, f"a finite number ({name})", tok)
            vals.append(v)
        if vals[4] == vals[5] == vals[6] == vals[7] == 0.0:
            raise DataFormatError(path, lineno, "a non-zero quaternion", " ".join(toks[4:]))
        rows.append(vals)
    if not rows:
        return np.zeros(0), np.zeros((0, 3))
    a = np.array(rows, dtype=np.float64)
    poses = np.stack([a[:, 1], a[:, 2], yaw_from_quaternion(a[:, 4:8])], axis=-1)
    return a[:, 0].copy(), poses


def write_tum(path: str | Path, timestamps: ArrayLike, poses: ArrayLike) -> None:
    """Write a TUM trajectory (gzip if the name ends in ``.gz``), readable by ``evo``.

    Parameters
    ----------
    path : str or Path
    timestamps : array_like, shape (T,)
        Written ``%.6f``.
    poses : array_like, shape (T, 3)
        ``(x, y, theta)``; written ``x y 0`` (``%.6f``) and the quaternion of ``theta`` (``%.9f``).

    Raises
    ------
    ValueError
        Wrong shapes or non-finite values.
    """
    t = np.asarray(timestamps, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"timestamps: expected shape (T,), got {t.shape}")
    if p.shape != (t.shape[0], 3):
        raise ValueError(f"poses: expected shape ({t.shape[0]}, 3) to match the timestamps, got {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise ValueError("timestamps and poses must be finite")
    q = quaternion_from_yaw(p[:, 2])
    path = Path(path)
    if path.name.endswith(".gz"):
        f = io.TextIOWrapper(
            gzip.GzipFile(filename=str(path), mode="wb", mtime=0), encoding="ascii", newline="\n"
        )
    else:
        f = open(path, "w", encoding="ascii", newline="\n")
    with f:
        f.write("# timestamp x y z qx qy qz qw\n")
        for k in range(t.shape[0]):
            f.write(f"{t[k]:.6f} {p[k, 0]:.6f} {p[k, 1]:.6f} 0 0 0 {q[k, 2]:.9f} {q[k, 3]:.9f}\n")
