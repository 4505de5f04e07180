"""Ground-truth relations of Kümmerle et al., "On measuring the accuracy of SLAM algorithms",
Autonomous Robots 27 (2009): one relation per line, ``t1 t2 dx dy dz roll pitch yaw``, the true pose at
time ``t2`` expressed in the frame of the pose at ``t1`` (``between(x(t1), x(t2))``).  Plain or gzip.

Only the planar part is kept: ``delta = (dx, dy, yaw)`` (yaw wrapped to ``[-pi, pi)``); ``dz``, roll
and pitch are read and checked to be numbers but dropped.  The relation error itself is computed by
:mod:`pfslam.eval.relations`.

Bad input: a line with other than 8 fields or a field that is not a finite number raises
:class:`pfslam.datasets.errors.DataFormatError`; ``#`` comments and blank lines are skipped.  Relations are
returned in file order (the files are not sorted by time).
"""

from __future__ import annotations

import gzip
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.datasets.carmen import iter_lines
from pfslam.datasets.errors import DataFormatError
from pfslam.geometry.se2 import wrap_angle

Array = NDArray[np.float64]

__all__ = ["Relations", "read_relations", "write_relations"]

_FIELDS = ("t1", "t2", "dx", "dy", "dz", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class Relations:
    """Relative-pose ground truth.

    Attributes
    ----------
    t1, t2 : ndarray, shape (R,)
        Timestamps of the two ends (IPC timestamps of the scans).
    delta : ndarray, shape (R, 3)
        ``(dx, dy, dyaw)``: the pose at ``t2`` in the frame of the pose at ``t1``.
    """

    t1: Array
    t2: Array
    delta: Array

    def __post_init__(self) -> None:
        if self.t1.ndim != 1 or self.t2.shape != self.t1.shape or self.delta.shape != (self.t1.shape[0], 3):
            raise ValueError(
                f"Relations: t1 {self.t1.shape}, t2 {self.t2.shape} must be (R,) "
                f"and delta {self.delta.shape} (R, 3)"
            )

    def __len__(self) -> int:
        return int(self.t1.shape[0])


def read_relations(path: str | Path) -> Relations:
    """Read a relations file.

    Parameters
    ----------
    path : str or Path
        Plain or gzip (detected by magic bytes).

    Returns
    -------
    Relations
        ``t1 (R,)``, ``t2 (R,)``, ``delta (R, 3)``.

    Raises
    ------
    DataFormatError
        Malformed line, truncated gzip.
    """
    path = Path(path)
    rows: list[tuple[float, ...]] = []
    for lineno, text in iter_lines(path):
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            continue
        if len(toks) != 8:
            raise DataFormatError(
                path, lineno, "8 fields 't1 t2 dx dy dz roll pitch yaw'", f"{len(toks)} fields"
            )
        vals = []
        for name, tok in zip(_FIELDS, toks):
            try:
                v = float(tok)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise DataFormatError(path, lineno, f"a finite number ({name})", tok)
            vals.append(v)
        rows.append((vals[0], vals[1], vals[2], vals[3], vals[7]))
    a = np.array(rows, dtype=np.float64).reshape(-1, 5)
    delta = a[:, 2:5].copy()
    delta[:, 2] = wrap_angle(delta[:, 2])
    return Relations(t1=a[:, 0].copy(), t2=a[:, 1].copy(), delta=delta)


def write_relations(path: str | Path, t1: ArrayLike, t2: ArrayLike, delta: ArrayLike) -> None:
    """Write relations ``t1 t2 dx dy 0 0 0 dyaw`` (``%.6f``; gzip if the name ends in ``.gz``).

    Parameters
    ----------
    t1, t2 : array_like, shape (R,)
    delta : array_like, shape (R, 3)

    Raises
    ------
    ValueError
        Wrong shapes or non-finite values.
    """
    a = np.asarray(t1, dtype=np.float64)
    b = np.asarray(t2, dtype=np.float64)
    d = np.asarray(delta, dtype=np.float64)
    if a.ndim != 1 or b.shape != a.shape or d.shape != (a.shape[0], 3):
        raise ValueError(f"expected t1 (R,), t2 (R,), delta (R, 3); got {a.shape}, {b.shape}, {d.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(d))):
        raise ValueError("t1, t2 and delta must be finite")
    path = Path(path)
    if path.name.endswith(".gz"):
        f = io.TextIOWrapper(
            gzip.GzipFile(filename=str(path), mode="wb", mtime=0), encoding="ascii", newline="\n"
        )
    else:
        f = open(path, "w", encoding="ascii", newline="\n")
    with f:
        for k in range(a.shape[0]):
            f.write(f"{a[k]:.6f} {b[k]:.6f} {d[k, 0]:.6f} {d[k, 1]:.6f} 0 0 0 {d[k, 2]:.6f}\n")
