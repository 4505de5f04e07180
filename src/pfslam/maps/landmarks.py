"""Feature (landmark) maps: point landmarks with identities and position uncertainty.

The map representation of landmark-based localization and SLAM (Thrun, Burgard & Fox,
*Probabilistic Robotics*, sec. 6.6 "feature-based measurement models", ch. 10 EKF SLAM,
ch. 13 FastSLAM): a list of 2-D landmark positions ``m_j`` with signatures (identities), here with
an optional 2 x 2 covariance per landmark (e.g. the estimate a SLAM run ended with).

File format (CSV with a header line)::

    id,x,y,cxx,cxy,cyy
    0,1.5,-2.0,0.01,0.0,0.01

Covariance columns are empty when the map has no covariances.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .io import MapFormatError

__all__ = ["LandmarkMap"]

_HEADER = ["id", "x", "y", "cxx", "cxy", "cyy"]


class LandmarkMap:
    """Point landmarks ``(L, 2)`` with integer identities and optional covariances.

    Parameters
    ----------
    positions : array_like, shape (L, 2)
        Landmark positions in the world frame, metres.
    ids : array_like of int, shape (L,), optional
        Distinct identities (signatures); default ``0 .. L-1``.
    cov : array_like, shape (L, 2, 2), optional
        Symmetric covariances of the positions.

    Attributes
    ----------
    positions : ndarray of float64, shape (L, 2)
    ids : ndarray of int64, shape (L,)
    cov : ndarray of float64, shape (L, 2, 2), or None
    """

    def __init__(self, positions: ArrayLike, ids: ArrayLike | None = None, cov: ArrayLike | None = None):
        pos = np.array(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2:
            if pos.size == 0:
                pos = pos.reshape(0, 2)
            else:
                raise ValueError(f"positions: expected shape (L, 2), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("positions: contains NaN or infinite values")
        L = pos.shape[0]
        if ids is None:
            idv = np.arange(L, dtype=np.int64)
        else:
            raw = np.asarray(ids)
            if raw.shape != (L,):
                raise ValueError(f"ids: expected shape ({L},), got {raw.shape}")
            if not np.issubdtype(raw.dtype, np.integer):
                f = raw.astype(np.float64)
                if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
                    raise ValueError("ids: expected integers")
            idv = raw.astype(np.int64)
            if np.unique(idv).size != L:
                raise ValueError("ids: expected distinct identities, found duplicates")
        c = None
        if cov is not None:
            c = np.array(cov, dtype=np.float64)
            if c.shape != (L, 2, 2):
                raise ValueError(f"cov: expected shape ({L}, 2, 2), got {c.shape}")
            if not np.all(np.isfinite(c)):
                raise ValueError("cov: contains NaN or infinite values")
            if not np.allclose(c, np.swapaxes(c, 1, 2), rtol=1e-9, atol=1e-12):
                raise ValueError("cov: expected symmetric 2 x 2 matrices")
        self.positions = pos
        self.ids = idv
        self.cov = c
        self._tree = None

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def __repr__(self) -> str:
        return f"LandmarkMap({len(self)} landmarks{', with covariances' if self.cov is not None else ''})"

    def index_of(self, ids: ArrayLike) -> NDArray[np.int64]:
        """Row indices of the given identities, ``(...) -> (...)``; -1 where an id is not in the map."""
        q = np.asarray(ids, dtype=np.int64)
        if len(self) == 0:
            return np.full(q.shape, -1, np.int64)
        order = np.argsort(self.ids, kind="stable")
        s = self.ids[order]
        pos = np.clip(np.searchsorted(s, q), 0, len(s) - 1)
        return np.where(s[pos] == q, order[pos], -1).astype(np.int64)

    def nearest(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The landmark nearest to each query point.

        Parameters
        ----------
        xy : array_like, shape (..., 2)

        Returns
        -------
        index : ndarray of int64, shape (...)
            Row index into ``positions`` (its identity is ``ids[index]``).
        distance : ndarray of float64, shape (...)
            Euclidean distance to it.
        """
        q = np.asarray(xy, dtype=np.float64)
        if q.ndim < 1 or q.shape[-1] != 2:
            raise ValueError(f"xy: expected shape (..., 2), got {q.shape}")
        if len(self) == 0:
            raise ValueError("nearest: the map has no landmarks")
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.positions)
        d, i = self._tree.query(q.reshape(-1, 2))
        return np.asarray(i, dtype=np.int64).reshape(q.shape[:-1]), np.asarray(d).reshape(q.shape[:-1])

    def save_csv(self, path: str | os.PathLike) -> Path:
        """Write ``id,x,y,cxx,cxy,cyy`` lines (covariance fields empty without covariances)."""
        out = Path(path)
        with out.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(_HEADER)
            for k in range(len(self)):
                row = [int(self.ids[k]), repr(float(self.positions[k, 0])), repr(float(self.positions[k, 1]))]
                if self.cov is None:
                    row += ["", "", ""]
                else:
                    c = self.cov[k]
                    row += [repr(float(c[0, 0])), repr(float(c[0, 1])), repr(float(c[1, 1]))]
                w.writerow(row)
        return out

    @classmethod
    def load_csv(cls, path: str | os.PathLike) -> LandmarkMap:
        """Read a file written by :meth:`save_csv`.

        Raises
        ------
        MapFormatError
            Wrong header, wrong number of fields, unreadable numbers, duplicate ids, covariances on
            only some lines.
        """
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise MapFormatError(p, "expected a landmark CSV file, found no such file") from None
        rows = list(csv.reader(text.splitlines()))
        if not rows or [h.strip() for h in rows[0]] != _HEADER:
            found = ",".join(rows[0]) if rows else "an empty file"
            raise MapFormatError(p, f"expected the header {','.join(_HEADER)!r}, found {found!r}", line=1)
        ids, pos, cov = [], [], []
        has_cov = None
        seen: dict[int, int] = {}
        for lineno, row in enumerate(rows[1:], start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 6:
                raise MapFormatError(p, f"expected 6 comma-separated fields, found {len(row)}", line=lineno)
            cells = [c.strip() for c in row]
            try:
                ident = int(cells[0])
            except ValueError:
                raise MapFormatError(p, f"expected an integer id, found {cells[0]!r}", line=lineno,
                                     field="id") from None
            if ident in seen:
                raise MapFormatError(p, f"expected distinct ids, found {ident} again (first on line "
                                     f"{seen[ident]})", line=lineno, field="id")
            seen[ident] = lineno
            vals = []
            for name, c in zip(_HEADER[1:3], cells[1:3]):
                vals.append(_num(c, p, lineno, name))
            row_cov = [c != "" for c in cells[3:]]
            if any(row_cov) and not all(row_cov):
                raise MapFormatError(p, "expected all three covariance fields or none, found some empty",
                                     line=lineno)
            if has_cov is None:
                has_cov = all(row_cov)
            elif has_cov != all(row_cov):
                raise MapFormatError(p, "expected covariances on every line or on none, found a mix",
                                     line=lineno)
            if has_cov:
                cxx, cxy, cyy = (_num(c, p, lineno, n) for n, c in zip(_HEADER[3:], cells[3:]))
                cov.append([[cxx, cxy], [cxy, cyy]])
            ids.append(ident)
            pos.append(vals)
        return cls(np.array(pos, dtype=np.float64).reshape(-1, 2), np.array(ids, dtype=np.int64),
                   np.array(cov, dtype=np.float64).reshape(-1, 2, 2) if has_cov else None)


def _num(s: str, path: Path, line: int, field: str) -> float:
    try:
        v = float(s)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise MapFormatError(path, f"expected a finite number, found {s!r}", line=line, field=field)
    return v
