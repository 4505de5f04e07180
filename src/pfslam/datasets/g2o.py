"""2-D pose-graph files: g2o, TORO / ``.graph``, iSAM text, and a g2o writer.

A pose graph (Lu & Milios 1997; Grisetti, Kümmerle, Stachniss & Burgard, "A tutorial on graph-based
SLAM", IEEE ITS Magazine 2010, sec. III) holds pose vertices ``x_i = (x, y, theta)``, optional point
landmarks ``l_k = (x, y)``, and edges, each a measurement ``z_ij`` of ``⊖x_i ⊕ x_j`` (pose-pose) or of
``l_k`` in the frame of ``x_i`` (pose-landmark) with an information matrix ``Ω_ij``.  All formats read
here are converted to that one form, :class:`PoseGraph`, with ``Ω`` always a full symmetric
*information* matrix.

Formats (``format=`` of :func:`read_g2o`)
------------------------------------------
``"g2o"`` (Kümmerle et al., "g2o: A general framework for graph optimization", ICRA 2011)
    ``VERTEX_SE2 id x y th``, ``VERTEX_XY id x y``, ``FIX id ...``,
    ``EDGE_SE2 i j dx dy dth I11 I12 I13 I22 I23 I33`` and ``EDGE_SE2_XY i j x y I11 I12 I22``
    (upper triangle of the information matrix, row by row).  Poses and landmarks share one id space.
``"toro"`` (Grisetti et al., TORO, RSS 2007; HOG-Man's ``hog-man-format.txt``)
    ``VERTEX2 id x y th`` and ``EDGE2 i j dx dy dth inf_ff inf_fs inf_ss inf_rr inf_fr inf_sr``: the
    information entries in a different order, ``Ω = [[ff, fs, fr], [fs, ss, sr], [fr, sr, rr]]``.  The
    ``.graph`` files (Olson's ``w10000.graph``, GTSAM's ``w100.graph`` and ``example.graph``) are this
    format; GTSAM adds ``EQUIV i j`` (two vertices are the same pose, kept in
    :attr:`PoseGraph.equivalences`) and ``BR i l bearing range sigma_bearing sigma_range`` (see below).
    GTSAM's ``load2D`` reads ``.graph`` entries as a covariance; the data say information: in
    ``w10000.graph`` (entries ``100 0 100 400 0 0``) the vertex values fit the edges with residuals of
    about 0.1 m and 0.05 rad, i.e. ``1/sqrt(100)`` and ``1/sqrt(400)``, not 10 m and 20 rad.
``"isam"`` (Kaess, Ranganathan & Dellaert, "iSAM: Incremental smoothing and mapping", T-RO 2008)
    Edges only: ``ODOMETRY`` or ``EDGE2 i j dx dy dth s1 .. s6`` and ``LANDMARK i l x y s1 s2 s3``
    where the ``s`` are the upper-triangular *square-root* information ``R`` row by row, so
    ``Ω = RᵀR``.  Landmark ids are their own id space (``cityTrees10000``: pose 11 and landmark 11).
``"covariance"``
    The iSAM records with the six (three) numbers a covariance upper triangle, ``Ω = C⁻¹`` (GTSAM's
    ``NoiseFormatCOV``; ``gtsam-examples/victoria_park.txt`` is iSAM's ``victoriaPark.txt`` so written).

``"auto"`` decides from the first record: g2o tags -> g2o; ``VERTEX2``/``BR``/``EQUIV`` -> toro;
``ODOMETRY``/``LANDMARK`` -> isam; a leading ``EDGE2`` -> toro for ``.toro``/``.graph`` files, else isam
when its third information number (TORO's ``inf_ss``, which must be positive) is zero and toro otherwise.

``BR`` (bearing-range) records are turned into point measurements ``r (cos b, sin b)`` with the
information of the first-order propagated covariance ``J diag(σ_r², σ_b²) Jᵀ``; this linearization
is the only lossy conversion.  Records of any other type are counted in :attr:`PoseGraph.skipped`
(first line in :attr:`PoseGraph.skipped_first_line`) and reported by one
:class:`~pfslam.datasets.errors.DataFormatWarning` per type (a misspelled ``EDGE_SE2x`` is named with
the tag it resembles); blank lines and lines starting with ``#`` are comments, a UTF-8 byte-order mark
at the start of the file is dropped.  When a file declares vertices, an edge must join declared ones
(pose ends against the pose vertices; landmark ends against the landmark vertices, if any are
declared), and an information matrix given as such (g2o, TORO) must not have a negative diagonal entry
(it would not be positive semi-definite): both are :class:`DataFormatError` naming the line.
"""

from __future__ import annotations

import difflib
import gzip
import math
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pfslam.datasets.carmen import iter_lines
from pfslam.datasets.errors import DataFormatError, DataFormatWarning
from pfslam.geometry.se2 import compose, inverse, transform_points, wrap_angle

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["GRAPH_FORMATS", "PoseGraph", "read_g2o", "write_g2o"]

GRAPH_FORMATS = ("auto", "g2o", "toro", "isam", "covariance")

_MAX_ID = 2**62  # ids must fit an int64 with room to offset landmark ids when writing
_G2O_TAGS = {"VERTEX_SE2", "VERTEX_XY", "EDGE_SE2", "EDGE_SE2_XY", "FIX"}
_FOUND_MAX = 120


# ----------------------------------------------------------------------------------------------
# the graph


@dataclass(frozen=True, slots=True)
class PoseGraph:
    """A 2-D pose(-landmark) graph.

    Attributes
    ----------
    pose_ids : ndarray, shape (V,), int64
        Pose vertex ids, strictly increasing.
    poses : ndarray, shape (V, 3)
        Vertex values ``(x, y, theta)``; NaN rows where the file gave no value (edge-only files: use
        :meth:`odometry_initial_guess`).
    landmark_ids : ndarray, shape (M,), int64
        Landmark ids, strictly increasing.  In g2o/TORO files they share the id space of the poses;
        in iSAM files they are their own space.
    landmarks : ndarray, shape (M, 2)
        Landmark positions, NaN where not given.
    edges : ndarray, shape (E, 2), int64
        ``(i, j)`` pose ids of each pose-pose edge, in file order.
    measurements : ndarray, shape (E, 3)
        ``z_ij``: pose ``j`` in the frame of pose ``i``.
    information : ndarray, shape (E, 3, 3)
        Symmetric information matrices in ``(x, y, theta)`` order.
    landmark_edges : ndarray, shape (K, 2), int64
        ``(pose id, landmark id)`` of each pose-landmark edge.
    landmark_measurements : ndarray, shape (K, 2)
        Landmark position in the frame of the pose.
    landmark_information : ndarray, shape (K, 2, 2)
    fixed : ndarray, shape (F,), int64
        Ids named by ``FIX`` records.
    equivalences : ndarray, shape (Q, 2), int64
        Pose id pairs named by ``EQUIV`` records (GTSAM ``.graph``).
    skipped : dict[str, int]
        Counts of records of types this reader does not use, by tag (each type is also reported by one
        :class:`~pfslam.datasets.errors.DataFormatWarning` with its count and first line).
    skipped_first_line : dict[str, int]
        The line of the first record of each skipped type.
    bad_lines : tuple[int, ...]
        Lines skipped as malformed (only with ``skip_bad_lines=True``).
    format : str
        The format the file was read as (``"g2o"``, ``"toro"``, ``"isam"``, ``"covariance"``).
    """

    pose_ids: IntArray
    poses: Array
    landmark_ids: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    landmarks: Array = field(default_factory=lambda: np.zeros((0, 2)))
    edges: IntArray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    measurements: Array = field(default_factory=lambda: np.zeros((0, 3)))
    information: Array = field(default_factory=lambda: np.zeros((0, 3, 3)))
    landmark_edges: IntArray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    landmark_measurements: Array = field(default_factory=lambda: np.zeros((0, 2)))
    landmark_information: Array = field(default_factory=lambda: np.zeros((0, 2, 2)))
    fixed: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    equivalences: IntArray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    skipped: dict[str, int] = field(default_factory=dict)
    bad_lines: tuple[int, ...] = ()
    format: str = "g2o"
    skipped_first_line: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        V = self.pose_ids.shape[0] if self.pose_ids.ndim == 1 else -1
        M = self.landmark_ids.shape[0] if self.landmark_ids.ndim == 1 else -1
        E = self.edges.shape[0] if self.edges.ndim == 2 else -1
        K = self.landmark_edges.shape[0] if self.landmark_edges.ndim == 2 else -1
        checks = [
            ("pose_ids", self.pose_ids, (V,)),
            ("poses", self.poses, (V, 3)),
            ("landmark_ids", self.landmark_ids, (M,)),
            ("landmarks", self.landmarks, (M, 2)),
            ("edges", self.edges, (E, 2)),
            ("measurements", self.measurements, (E, 3)),
            ("information", self.information, (E, 3, 3)),
            ("landmark_edges", self.landmark_edges, (K, 2)),
            ("landmark_measurements", self.landmark_measurements, (K, 2)),
            ("landmark_information", self.landmark_information, (K, 2, 2)),
        ]
        for name, a, shape in checks:
            if min(shape) < 0 or a.shape != shape:
                raise ValueError(
                    f"PoseGraph.{name}: expected shape {tuple('?' if s < 0 else s for s in shape)}, "
                    f"got {a.shape}"
                )
        if self.fixed.ndim != 1:
            raise ValueError(f"PoseGraph.fixed: expected shape (F,), got {self.fixed.shape}")
        if self.equivalences.ndim != 2 or self.equivalences.shape[1] != 2:
            raise ValueError(f"PoseGraph.equivalences: expected shape (Q, 2), got {self.equivalences.shape}")
        for name, ids in (("pose_ids", self.pose_ids), ("landmark_ids", self.landmark_ids)):
            if ids.size > 1 and not np.all(np.diff(ids) > 0):
                raise ValueError(f"PoseGraph.{name} must be strictly increasing")

    # -- sizes ------------------------------------------------------------------------------

    @property
    def n_poses(self) -> int:
        return int(self.pose_ids.shape[0])

    @property
    def n_landmarks(self) -> int:
        return int(self.landmark_ids.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def n_landmark_edges(self) -> int:
        return int(self.landmark_edges.shape[0])

    # -- lookups ----------------------------------------------------------------------------

    def pose_index(self, ids: NDArray[np.integer] | int) -> IntArray:
        """Rows of :attr:`poses` of the given pose ids (any shape).  Unknown ids raise ValueError."""
        return _index(self.pose_ids, ids, "pose")

    def landmark_index(self, ids: NDArray[np.integer] | int) -> IntArray:
        """Rows of :attr:`landmarks` of the given landmark ids (any shape)."""
        return _index(self.landmark_ids, ids, "landmark")

    def odometry_mask(self) -> NDArray[np.bool_]:
        """``(E,)`` True for edges joining poses adjacent in id order (either direction)."""
        if self.n_edges == 0:
            return np.zeros(0, bool)
        rank = self.pose_index(self.edges)
        return np.abs(rank[:, 1] - rank[:, 0]) == 1

    def odometry_initial_guess(self, start: NDArray[np.float64] | None = None) -> PoseGraph:
        """The graph with every vertex value replaced by the odometry chain.

        Poses are visited in id order; pose ``k+1`` is pose ``k`` composed with the first edge (in
        file order) that joins them, inverted when it runs from ``k+1`` to ``k``.  Where no edge joins
        two consecutive poses (a new session, as in ``ais2klinik``) the next run of chained poses is
        attached, as a rigid block, by the first edge that joins it to a pose placed before it.  Each
        landmark is placed by its first measurement from the chained pose.  This is the initial guess
        to measure an optimizer from; never start from vertex values that are already a solution.

        Parameters
        ----------
        start : array_like, shape (3,), optional
            Value of the first pose; default: its value in the file if finite, else ``(0, 0, 0)``.

        Returns
        -------
        PoseGraph
            Same edges, new ``poses`` (V, 3) and ``landmarks`` (M, 2) (NaN for landmarks no edge sees).

        Raises
        ------
        ValueError
            If a run of consecutive poses is joined by no edge to the poses before it.
        """
        V = self.n_poses
        if start is None:
            start = self.poses[0] if V and np.all(np.isfinite(self.poses[0])) else np.zeros(3)
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (3,):
            raise ValueError(f"start: expected shape (3,), got {start.shape}")
        if V == 0:
            return self
        steps = np.full((V - 1, 3), np.nan)
        rank = self.pose_index(self.edges)
        if self.n_edges:
            fwd = rank[:, 1] == rank[:, 0] + 1
            bwd = rank[:, 0] == rank[:, 1] + 1
            first_fwd = _first_per_link(rank, fwd, V)
            first_bwd = _first_per_link(rank, bwd, V)
            use_bwd = (first_bwd >= 0) & ((first_fwd < 0) | (first_bwd < first_fwd))
            steps[use_bwd] = inverse(self.measurements[first_bwd[use_bwd]])
            use_fwd = (first_fwd >= 0) & ~use_bwd
            steps[use_fwd] = self.measurements[first_fwd[use_fwd]]
        gaps = np.flatnonzero(np.isnan(steps[:, 0]))
        bounds = np.concatenate([[0], gaps + 1, [V]])
        poses = np.empty((V, 3))
        for a, b in zip(bounds[:-1], bounds[1:]):
            rel = _chain(np.zeros(3), steps[a : b - 1])
            if a == 0:
                poses[a:b] = compose(start, rel)
                continue
            lo = np.minimum(rank[:, 0], rank[:, 1])
            hi = np.maximum(rank[:, 0], rank[:, 1])
            link = np.flatnonzero((lo < a) & (hi >= a) & (hi < b))
            if link.size == 0:
                raise ValueError(
                    f"odometry_initial_guess: no edge joins pose {self.pose_ids[a]} (and the poses "
                    f"chained after it) to the poses before it"
                )
            k = int(link[0])
            z = self.measurements[k]
            if rank[k, 0] < a:  # earlier -> segment
                u, w = rank[k, 0], rank[k, 1]
            else:
                u, w = rank[k, 1], rank[k, 0]
                z = inverse(z)
            block = compose(compose(poses[u], z), inverse(rel[w - a]))
            poses[a:b] = compose(block, rel)
        landmarks = np.full((self.n_landmarks, 2), np.nan)
        if self.n_landmark_edges:
            lrow = self.landmark_index(self.landmark_edges[:, 1])
            rows, first = np.unique(lrow, return_index=True)  # first measurement of each landmark
            prow = self.pose_index(self.landmark_edges[first, 0])
            pts = transform_points(poses[prow], self.landmark_measurements[first][:, None, :])[:, 0]
            landmarks[rows] = pts
        return replace(self, poses=poses, landmarks=landmarks)


def _first_per_link(rank: IntArray, mask: NDArray[np.bool_], V: int) -> IntArray:
    """For each link ``k -> k+1`` the index of the first edge selected by ``mask``, else -1."""
    out = np.full(V - 1, -1, np.int64)
    idx = np.flatnonzero(mask)
    links, first = np.unique(np.minimum(rank[idx, 0], rank[idx, 1]), return_index=True)
    out[links] = idx[first]
    return out


def _chain(start: Array, steps: Array) -> Array:
    """Compose ``start ⊕ s_0 ⊕ s_1 ⊕ ...`` for steps ``(V-1, 3)``, vectorized: ``(V, 3)``."""
    theta = start[2] + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
    c = np.cos(theta[:-1])
    s = np.sin(theta[:-1])
    dx = c * steps[:, 0] - s * steps[:, 1]
    dy = s * steps[:, 0] + c * steps[:, 1]
    x = start[0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(dy)])
    return np.stack([x, y, wrap_angle(theta)], axis=-1)


def _wrap(theta: Array) -> Array:
    """Wrap to ``[-pi, pi)``, leaving angles already in range bit-for-bit unchanged."""
    theta = np.asarray(theta, dtype=np.float64)
    inside = (theta >= -np.pi) & (theta < np.pi)
    return np.where(inside, theta, wrap_angle(theta))


def _wrap_rows(a: Array) -> Array:
    a[:, 2] = _wrap(a[:, 2])
    return a


def _index(sorted_ids: IntArray, ids: NDArray[np.integer] | int, kind: str) -> IntArray:
    q = np.asarray(ids, dtype=np.int64)
    pos = np.searchsorted(sorted_ids, q)
    pos_c = np.minimum(pos, max(sorted_ids.size - 1, 0))
    ok = (pos < sorted_ids.size) & (sorted_ids[pos_c] == q) if sorted_ids.size else np.zeros(q.shape, bool)
    if not np.all(ok):
        bad = q[~ok].ravel()[0]
        raise ValueError(f"unknown {kind} id {bad}")
    return pos


# ----------------------------------------------------------------------------------------------
# reading


def _open_text(path: str | os.PathLike):
    """Open a text file, gzip-compressed or plain (decided by the magic bytes, not the name)."""
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="utf-8", errors="replace")
    return open(path, encoding="utf-8", errors="replace")


def _iter_lines(path: str | os.PathLike) -> Iterator[tuple[int, str]]:
    """``(line number from 1, text)`` of a text file, gzip or plain (by magic bytes), UTF-8 (bad bytes
    read as U+FFFD, a byte-order mark at the start dropped, ``\n``/``\r\n``/``\r`` line ends).  A
    damaged gzip stream yields every complete line before the damage and then raises
    :class:`DataFormatError` (:func:`pfslam.datasets.carmen.iter_lines`)."""
    return iter_lines(path, encoding="utf-8")


def _line_text(path: str | os.PathLike, n: int) -> str:
    """Text of line ``n`` (for error messages)."""
    for k, text in _iter_lines(path):
        if k == n:
            return text
    return ""


def _short(text: str) -> str:
    text = text.strip()
    return text if len(text) <= _FOUND_MAX else text[: _FOUND_MAX - 3] + "..."


class _Bad(Exception):
    """A malformed record; carries what was expected."""

    def __init__(self, expected: str) -> None:
        super().__init__(expected)
        self.expected = expected


def _id(tok: str) -> int:
    try:
        v = int(tok)
    except ValueError:
        raise _Bad(f"an integer id, not {tok!r},") from None
    if not 0 <= v < _MAX_ID:
        raise _Bad(f"an id in [0, 2**62), not {tok},")
    return v


def _floats(toks: list[str]) -> list[float]:
    try:
        vals = [float(t) for t in toks]
    except ValueError:
        raise _Bad("numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise _Bad("finite numbers")
    return vals


# record layouts: tag -> (kind, number of fields after the tag, description)
_LAYOUT = {
    "g2o": {
        "VERTEX_SE2": ("vertex", 4, "VERTEX_SE2 id x y theta"),
        "VERTEX_XY": ("landmark", 3, "VERTEX_XY id x y"),
        "EDGE_SE2": ("edge", 11, "EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33"),
        "EDGE_SE2_XY": ("ledge", 7, "EDGE_SE2_XY i j x y I11 I12 I22"),
        "FIX": ("fix", -1, "FIX id [id ...]"),
    },
    "toro": {
        "VERTEX2": ("vertex", 4, "VERTEX2 id x y theta"),
        "EDGE2": ("edge", 11, "EDGE2 i j dx dy dtheta inf_ff inf_fs inf_ss inf_rr inf_fr inf_sr"),
        "EQUIV": ("equiv", 2, "EQUIV i j"),
        "BR": ("br", 6, "BR i l bearing range sigma_bearing sigma_range"),
        "FIX": ("fix", -1, "FIX id [id ...]"),
    },
    "isam": {
        "ODOMETRY": ("edge", 11, "ODOMETRY i j dx dy dtheta s11 s12 s13 s22 s23 s33"),
        "EDGE2": ("edge", 11, "EDGE2 i j dx dy dtheta s11 s12 s13 s22 s23 s33"),
        "LANDMARK": ("ledge", 7, "LANDMARK i l x y s11 s12 s22"),
    },
}
_LAYOUT["covariance"] = {
    "ODOMETRY": ("edge", 11, "ODOMETRY i j dx dy dtheta C11 C12 C13 C22 C23 C33"),
    "EDGE2": ("edge", 11, "EDGE2 i j dx dy dtheta C11 C12 C13 C22 C23 C33"),
    "LANDMARK": ("ledge", 7, "LANDMARK i l x y C11 C12 C22"),
}


def _finite(info: Array) -> Array:
    if not np.all(np.isfinite(info)):
        raise _Bad("an information matrix that is finite (entries overflow)")
    return info


def _psd_diagonal(info: Array) -> Array:
    """An information matrix given as such must be positive semi-definite; a negative diagonal entry
    (a typo, or a covariance-form file read as information) can not be."""
    if np.any(np.diagonal(info) < 0):
        raise _Bad("a positive semi-definite information matrix (a diagonal entry is negative)")
    return info


def _info3(fmt: str, v: list[float]) -> Array:
    a, b, c, d, e, f = v
    if fmt == "g2o":
        return _psd_diagonal(np.array([[a, b, c], [b, d, e], [c, e, f]]))
    if fmt == "toro":  # inf_ff inf_fs inf_ss inf_rr inf_fr inf_sr
        return _psd_diagonal(np.array([[a, b, e], [b, c, f], [e, f, d]]))
    if fmt == "isam":
        r = np.array([[a, b, c], [0.0, d, e], [0.0, 0.0, f]])
        with np.errstate(over="ignore", invalid="ignore"):
            return _finite(r.T @ r)
    cov = np.array([[a, b, c], [b, d, e], [c, e, f]])
    return _inv_cov(cov)


def _info2(fmt: str, v: list[float]) -> Array:
    a, b, c = v
    if fmt in ("g2o", "toro"):
        return _psd_diagonal(np.array([[a, b], [b, c]]))
    if fmt == "isam":
        r = np.array([[a, b], [0.0, c]])
        with np.errstate(over="ignore", invalid="ignore"):
            return _finite(r.T @ r)
    return _inv_cov(np.array([[a, b], [b, c]]))


def _inv_cov(cov: Array) -> Array:
    try:
        with np.errstate(all="ignore"):
            chol = np.linalg.cholesky(cov)
            ci = np.linalg.inv(chol)
            info = ci.T @ ci
    except np.linalg.LinAlgError:
        raise _Bad("a positive definite covariance") from None
    if not np.all(np.isfinite(info)):
        raise _Bad("a positive definite covariance")
    return info


def _bearing_range(v: list[float]) -> tuple[list[float], Array]:
    b, r, sb, sr = v
    if not (r > 0 and sb > 0 and sr > 0):
        raise _Bad("a positive range and positive standard deviations")
    c, s = math.cos(b), math.sin(b)
    jac = np.array([[c, -r * s], [s, r * c]])  # d(x, y) / d(r, b)
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        cov = jac @ np.diag([sr * sr, sb * sb]) @ jac.T
        if not np.all(np.isfinite(cov)):
            raise _Bad("a range and standard deviations whose covariance is finite")
        return [r * c, r * s], _inv_cov(cov)


def _detect(path: str | os.PathLike, tag: str, toks: list[str]) -> str:
    if tag in _G2O_TAGS:
        return "g2o"
    if tag in ("VERTEX2", "BR", "EQUIV"):
        return "toro"
    if tag in ("ODOMETRY", "LANDMARK"):
        return "isam"
    name = Path(path).name.lower()
    if name.endswith(".gz"):
        name = name[:-3]
    if name.endswith((".toro", ".graph")):
        return "toro"
    # EDGE2 with no other clue: TORO's third information entry inf_ss is a diagonal entry (> 0);
    # iSAM's third is the x-theta square-root entry (0 in every known file) and its fourth is s22.
    if len(toks) == 12:
        try:
            third, fourth = float(toks[8]), float(toks[9])
        except ValueError:
            return "toro"
        if third == 0.0 and fourth != 0.0:
            return "isam"
    return "toro"


def read_g2o(path: str | os.PathLike, *, format: str = "auto", skip_bad_lines: bool = False) -> PoseGraph:
    """Read a 2-D pose graph: g2o, TORO/``.graph``, iSAM or covariance-form text, gzip or plain.

    Parameters
    ----------
    path : str or PathLike
        The file (``.gz`` or plain, recognized by content).
    format : {"auto", "g2o", "toro", "isam", "covariance"}
        See the module docstring for each format and for how ``"auto"`` decides.
    skip_bad_lines : bool
        If True, malformed records are skipped and listed in :attr:`PoseGraph.bad_lines` instead of
        raising.

    Returns
    -------
    PoseGraph

    Raises
    ------
    DataFormatError
        ``(path, line, expected, found)`` for the first malformed record (a wrong number of fields, a
        non-integer or negative id, a non-finite number, a duplicate vertex, a pose id used as a
        landmark in g2o's shared id space, an edge to a vertex the file does not declare (when it
        declares vertices), an information matrix with a negative diagonal entry, a
        non-positive-definite covariance, a self-loop edge) or a broken gzip stream.

    Warns
    -----
    DataFormatWarning
        Once per record type that is skipped, with its count and first line.
    ValueError
        If ``format`` is not one of the above.
    """
    if format not in GRAPH_FORMATS:
        raise ValueError(f"format: expected one of {GRAPH_FORMATS}, got {format!r}")
    fmt = None if format == "auto" else format

    pose_vals: dict[int, tuple[float, float, float]] = {}
    lm_vals: dict[int, tuple[float, float]] = {}
    decl_line: dict[tuple[str, int], int] = {}
    edges: list[tuple[int, int]] = []
    meas: list[list[float]] = []
    infos: list[Array] = []
    edge_lines: list[int] = []
    ledges: list[tuple[int, int]] = []
    lmeas: list[list[float]] = []
    linfos: list[Array] = []
    ledge_lines: list[int] = []
    fixed: list[int] = []
    equiv: list[tuple[int, int]] = []
    skipped: dict[str, int] = {}
    skipped_first: dict[str, int] = {}
    bad: list[int] = []

    def skip(n: int, tag: str) -> None:
        skipped[tag] = skipped.get(tag, 0) + 1
        skipped_first.setdefault(tag, n)

    def fail(n: int, expected: str, text: str) -> None:
        if not skip_bad_lines:
            raise DataFormatError(path, n, expected, _short(text))
        bad.append(n)

    for n, text in _iter_lines(path):
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            continue
        tag = toks[0]
        if fmt is None:
            if tag not in _G2O_TAGS | {"VERTEX2", "EDGE2", "BR", "EQUIV", "ODOMETRY", "LANDMARK"}:
                skip(n, tag)
                continue
            fmt = _detect(path, tag, toks)
        layout = _LAYOUT[fmt].get(tag)
        if layout is None:
            skip(n, tag)
            continue
        kind, nf, desc = layout
        if nf >= 0 and len(toks) - 1 != nf:
            fail(n, f"{desc} ({nf + 1} fields)", text)
            continue
        try:
            if kind == "vertex":
                i = _id(toks[1])
                x, y, th = _floats(toks[2:5])
                if i in pose_vals or (fmt == "g2o" and i in lm_vals):  # g2o: one id space
                    first = decl_line.get(("p", i), decl_line.get(("l", i), 0))
                    raise _Bad(f"a new vertex id ({i} was declared on line {first})")
                pose_vals[i] = (x, y, th)
                decl_line[("p", i)] = n
            elif kind == "landmark":
                i = _id(toks[1])
                x, y = _floats(toks[2:4])
                if i in lm_vals or i in pose_vals:  # only g2o declares landmarks
                    first = decl_line.get(("l", i), decl_line.get(("p", i), 0))
                    raise _Bad(f"a new vertex id ({i} was declared on line {first})")
                lm_vals[i] = (x, y)
                decl_line[("l", i)] = n
            elif kind == "edge":
                i, j = _id(toks[1]), _id(toks[2])
                if i == j:
                    raise _Bad("two different vertex ids")
                v = _floats(toks[3:12])
                info = _info3(fmt, v[3:])
                edges.append((i, j))
                meas.append(v[:3])
                infos.append(info)
                edge_lines.append(n)
            elif kind == "ledge":
                i, j = _id(toks[1]), _id(toks[2])
                if fmt == "g2o" and i == j:
                    raise _Bad("two different vertex ids")
                v = _floats(toks[3:8])
                info = _info2(fmt, v[2:])
                ledges.append((i, j))
                lmeas.append(v[:2])
                linfos.append(info)
                ledge_lines.append(n)
            elif kind == "br":
                i, j = _id(toks[1]), _id(toks[2])
                xy, info = _bearing_range(_floats(toks[3:7]))
                ledges.append((i, j))
                lmeas.append(xy)
                linfos.append(info)
                ledge_lines.append(n)
            elif kind == "fix":
                if len(toks) < 2:
                    raise _Bad(desc)
                fixed.extend(_id(t) for t in toks[1:])
            elif kind == "equiv":
                equiv.append((_id(toks[1]), _id(toks[2])))
        except _Bad as exc:
            fail(n, f"{exc.expected} in {desc}", text)

    fmt = fmt or "g2o"
    shared = fmt == "g2o"

    # when the file declares vertices, every edge end must be one of them (a typo in an id would
    # otherwise make a new vertex with no value); pose ends against the pose vertices, landmark ends
    # against the landmark vertices (g2o: one id space, the kinds are checked below)
    declared_p = set(pose_vals) | set(lm_vals) if shared else set(pose_vals)
    declared_l = set(lm_vals) | set(pose_vals) if shared else set(lm_vals)
    undeclared: list[tuple[int, int]] = []  # (line, id)
    keep_e, keep_l = [], []
    for k, (i, j) in enumerate(edges):
        missing = [v for v in (i, j) if pose_vals and v not in declared_p]
        if missing:
            undeclared.append((edge_lines[k], missing[0]))
        else:
            keep_e.append(k)
    for k, (i, j) in enumerate(ledges):
        missing = ([i] if pose_vals and i not in declared_p else []) + (
            [j] if lm_vals and j not in declared_l else []
        )
        if missing:
            undeclared.append((ledge_lines[k], missing[0]))
        else:
            keep_l.append(k)
    if undeclared:
        n0, v0 = min(undeclared)
        if not skip_bad_lines:
            raise DataFormatError(
                path,
                n0,
                f"an edge between vertices declared in the file (vertex {v0} is not declared)",
                _short(_line_text(path, n0)),
            )
        bad.extend(n for n, _ in undeclared)
        edges, meas, infos, edge_lines = ([a[k] for k in keep_e] for a in (edges, meas, infos, edge_lines))
        ledges, lmeas, linfos, ledge_lines = (
            [a[k] for k in keep_l] for a in (ledges, lmeas, linfos, ledge_lines)
        )

    # ids referenced only by edges; in a shared id space an edge end must be of the right kind
    lm_edge_ids = {j for _, j in ledges}
    pose_edge_ids = {i for e in edges for i in e} | {i for i, _ in ledges}
    if shared:
        keep_e = [k for k, (i, j) in enumerate(edges) if i not in lm_vals and j not in lm_vals]
        keep_l = [k for k, (i, j) in enumerate(ledges) if i not in lm_vals and j not in pose_vals and j != i]
        # an id used as a landmark by some edge and as a pose by another
        both = lm_edge_ids & pose_edge_ids
        keep_l = [k for k in keep_l if ledges[k][1] not in both]
        bad_e = sorted(set(range(len(edges))) - set(keep_e))
        bad_l = sorted(set(range(len(ledges))) - set(keep_l))
        offenders = [(edge_lines[k], "edge") for k in bad_e] + [(ledge_lines[k], "ledge") for k in bad_l]
        if offenders:
            n0, kind0 = min(offenders)
            if not skip_bad_lines:
                what = "two pose vertices" if kind0 == "edge" else "a pose vertex and a landmark vertex"
                raise DataFormatError(path, n0, f"an edge between {what}", _short(_line_text(path, n0)))
            bad.extend(n for n, _ in offenders)
            edges = [edges[k] for k in keep_e]
            meas = [meas[k] for k in keep_e]
            infos = [infos[k] for k in keep_e]
            ledges = [ledges[k] for k in keep_l]
            lmeas = [lmeas[k] for k in keep_l]
            linfos = [linfos[k] for k in keep_l]
        lm_edge_ids = {j for _, j in ledges}
        pose_edge_ids = {i for e in edges for i in e} | {i for i, _ in ledges}

    for tag, count in skipped.items():
        like = difflib.get_close_matches(tag, list(_LAYOUT[fmt]), n=1, cutoff=0.8)
        hint = f" (did you mean {like[0]}?)" if like else ""
        warnings.warn(
            f"{path}: {count} {tag} record{'s' if count != 1 else ''} skipped (the first on line "
            f"{skipped_first[tag]}): not a {fmt} record type this reader uses{hint}; counted in "
            "PoseGraph.skipped",
            DataFormatWarning,
            stacklevel=2,
        )

    pose_ids = np.array(sorted(set(pose_vals) | pose_edge_ids), dtype=np.int64)
    lm_ids = np.array(sorted(set(lm_vals) | lm_edge_ids), dtype=np.int64)
    nan3, nan2 = (np.nan,) * 3, (np.nan,) * 2
    poses = np.array([pose_vals.get(int(i), nan3) for i in pose_ids], dtype=np.float64).reshape(-1, 3)
    lms = np.array([lm_vals.get(int(i), nan2) for i in lm_ids], dtype=np.float64).reshape(-1, 2)
    poses[:, 2] = _wrap(poses[:, 2])

    return PoseGraph(
        pose_ids=pose_ids,
        poses=poses,
        landmark_ids=lm_ids,
        landmarks=lms,
        edges=np.array(edges, dtype=np.int64).reshape(-1, 2),
        measurements=_wrap_rows(np.array(meas, dtype=np.float64).reshape(-1, 3)),
        information=np.array(infos, dtype=np.float64).reshape(-1, 3, 3),
        landmark_edges=np.array(ledges, dtype=np.int64).reshape(-1, 2),
        landmark_measurements=np.array(lmeas, dtype=np.float64).reshape(-1, 2),
        landmark_information=np.array(linfos, dtype=np.float64).reshape(-1, 2, 2),
        fixed=np.array(sorted(set(fixed)), dtype=np.int64),
        equivalences=np.array(equiv, dtype=np.int64).reshape(-1, 2),
        skipped=skipped,
        bad_lines=tuple(sorted(bad)),
        format=fmt,
        skipped_first_line=skipped_first,
    )


# ----------------------------------------------------------------------------------------------
# writing


def write_g2o(path: str | os.PathLike, graph: PoseGraph) -> None:
    """Write ``graph`` as a g2o file (gzip-compressed when ``path`` ends in ``.gz``).

    Writes ``VERTEX_SE2`` / ``VERTEX_XY`` for every vertex with a finite value, ``FIX``, then
    ``EDGE_SE2`` and ``EDGE_SE2_XY`` with the upper triangle of the (symmetrized) information.
    Numbers are written with 17 significant digits, so :func:`read_g2o` gives back the same arrays.
    g2o has one id space: if landmark ids collide with pose ids (iSAM graphs), landmark ``k``-th in
    id order is written as ``max(pose id) + 1 + k``.  ``equivalences`` and ``skipped`` records are
    not written.

    Parameters
    ----------
    path : str or PathLike
    graph : PoseGraph
    """
    if not isinstance(graph, PoseGraph):
        raise ValueError(f"graph: expected a PoseGraph, got {type(graph).__name__}")
    lm_out = graph.landmark_ids
    if np.intersect1d(graph.pose_ids, graph.landmark_ids).size:
        base = int(graph.pose_ids.max()) + 1 if graph.n_poses else 0
        lm_out = base + np.arange(graph.n_landmarks, dtype=np.int64)
    lm_map = dict(zip(graph.landmark_ids.tolist(), lm_out.tolist()))

    def g(v: float) -> str:
        return repr(float(v))

    lines: list[str] = []
    for i, p in zip(graph.pose_ids.tolist(), graph.poses):
        if np.all(np.isfinite(p)):
            lines.append(f"VERTEX_SE2 {i} {g(p[0])} {g(p[1])} {g(p[2])}\n")
    for i, p in zip(lm_out.tolist(), graph.landmarks):
        if np.all(np.isfinite(p)):
            lines.append(f"VERTEX_XY {i} {g(p[0])} {g(p[1])}\n")
    pose_set = set(graph.pose_ids.tolist())
    fixed = [i if i in pose_set else lm_map.get(i, i) for i in graph.fixed.tolist()]
    if fixed:
        lines.append("FIX " + " ".join(str(i) for i in fixed) + "\n")
    info = 0.5 * (graph.information + np.swapaxes(graph.information, 1, 2))
    iu = np.triu_indices(3)
    for (i, j), z, om in zip(graph.edges.tolist(), graph.measurements, info):
        vals = " ".join(g(v) for v in np.concatenate([z, om[iu]]))
        lines.append(f"EDGE_SE2 {i} {j} {vals}\n")
    linfo = 0.5 * (graph.landmark_information + np.swapaxes(graph.landmark_information, 1, 2))
    iu2 = np.triu_indices(2)
    for (i, j), z, om in zip(graph.landmark_edges.tolist(), graph.landmark_measurements, linfo):
        vals = " ".join(g(v) for v in np.concatenate([z, om[iu2]]))
        lines.append(f"EDGE_SE2_XY {i} {lm_map[j]} {vals}\n")
    text = "".join(lines)
    if str(path).endswith(".gz"):
        with gzip.open(path, "wt", encoding="utf-8") as f:
            f.write(text)
    else:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
