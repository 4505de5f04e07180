"""UTIAS Multi-Robot Cooperative Localization and Mapping (MRCLAM) datasets.

Leung, Halpern, Barfoot & Liu, "The UTIAS multi-robot cooperative localization and mapping dataset",
IJRR 30(8), 2011.  Five robots drive among 15 cylindrical landmarks; each robot logs forward and
angular velocity (odometry), range-bearing measurements of the barcodes of landmarks *and of the other
robots*, and its Vicon ground truth.  Per folder:

* ``RobotN_Odometry.dat``     time [s], forward velocity v [m/s], angular velocity ω [rad/s]
* ``RobotN_Measurement.dat``  time [s], barcode, range [m], bearing [rad]
* ``RobotN_Groundtruth.dat``  time [s], x [m], y [m], θ [rad]
* ``Landmark_Groundtruth.dat`` subject, x, y, σx, σy
* ``Barcodes.dat``            subject, barcode (subjects 1-5 are the robots, 6-20 the landmarks)

Measurements name a *barcode*; :func:`read_mrclam` maps them to subjects through the folder's own
``Barcodes.dat`` (the mapping differs between datasets).  A barcode not in that file (43 appears) is a
false reading: it is dropped and counted in :attr:`MRCLAMRobot.skipped_barcodes`.  The released files
(raw) start with ``#`` header lines and use absolute Unix times; the resampled 50 Hz copies have no
header and a clock starting at 0 s; they print times with 5 significant digits, so from 1000 s on
the printed clock steps by 0.1 s.  For odometry and ground truth (one row per 50 Hz tick) the reader
restores the exact clock ``0.02 k`` (see ``_restore_clock``); measurement times after 1000 s keep the
printed ±0.05 s.  Files may be plain or gzip-compressed (``.dat`` or ``.dat.gz``).

Two flaws of the data that the reader reports (and, for the first, repairs):

* **Headings resampled across ±π.**  The 50 Hz copies interpolated the Vicon heading linearly,
  also between a sample just below +π and the next just above -π, so at every wrap crossing one to
  a few samples sweep through 0 (``3.139, -0.755, -3.127``; 26-48 times per robot in datasets 1
  and 2).  :func:`repair_wrapped_headings` finds these runs (jumps faster than any robot turns
  that start at ±π and return to it) and replaces them by the circular interpolation of the
  samples on either side; the count is :attr:`MRCLAMRobot.repaired_headings`.
* **Labels of two landmarks swapped in dataset 1.**  There the measurements of barcode 18
  (subject 11 in ``Barcodes.dat``) fit the surveyed position of subject 17 to 0.02 m and those of
  barcode 61 (subject 17) that of subject 11 (every other landmark fits its own position to
  <= 0.07 m).  The reader keeps the files' labels; the error is harmless for SLAM (it needs only
  consistent labels, and the evaluation pairs estimates with the nearest surveyed landmark) and is
  detected by :func:`label_mismatches`.
"""

from __future__ import annotations

import gzip
import io
import os
import re
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.g2o import _open_text, _short, _wrap

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "MRCLAM",
    "MRCLAMMeasurements",
    "MRCLAMRobot",
    "label_mismatches",
    "read_mrclam",
    "repair_wrapped_headings",
    "split_measurements",
]

ROBOT_SUBJECTS = (1, 2, 3, 4, 5)


@dataclass(frozen=True, slots=True)
class MRCLAMMeasurements:
    """Range-bearing measurements of one robot, as arrays.

    Attributes
    ----------
    time : ndarray, shape (K,)
        Seconds.
    subject : ndarray, shape (K,), int64
        The measured subject (1-5 robots, 6-20 landmarks).
    barcode : ndarray, shape (K,), int64
        The barcode as read.
    z : ndarray, shape (K, 2)
        ``(range [m], bearing [rad])``.
    """

    time: Array
    subject: IntArray
    barcode: IntArray
    z: Array

    def __post_init__(self) -> None:
        K = self.time.shape[0] if self.time.ndim == 1 else -1
        if K < 0 or self.subject.shape != (K,) or self.barcode.shape != (K,) or self.z.shape != (K, 2):
            raise ValueError(
                "MRCLAMMeasurements: expected time (K,), subject (K,), barcode (K,), z (K, 2); got "
                f"{self.time.shape}, {self.subject.shape}, {self.barcode.shape}, {self.z.shape}"
            )

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def select(self, mask: NDArray[np.bool_] | IntArray) -> MRCLAMMeasurements:
        """The measurements picked by a boolean mask ``(K,)`` or an index array."""
        return MRCLAMMeasurements(self.time[mask], self.subject[mask], self.barcode[mask], self.z[mask])


def split_measurements(
    measurements: MRCLAMMeasurements, robot_subjects: tuple[int, ...] = ROBOT_SUBJECTS
) -> tuple[MRCLAMMeasurements, MRCLAMMeasurements]:
    """Split measurements into those of landmarks and those of other robots.

    Parameters
    ----------
    measurements : MRCLAMMeasurements
    robot_subjects : tuple of int
        Subjects that are robots (MRCLAM: 1-5).

    Returns
    -------
    landmarks, robots : MRCLAMMeasurements
    """
    is_robot = np.isin(measurements.subject, np.asarray(robot_subjects, dtype=np.int64))
    return measurements.select(~is_robot), measurements.select(is_robot)


@dataclass(frozen=True, slots=True)
class MRCLAMRobot:
    """Everything one robot logged.

    Attributes
    ----------
    number : int
        Robot number, from 1 (the ``N`` of ``RobotN_*.dat``; also its subject number).
    odometry_time : ndarray, shape (T,)
    odometry : ndarray, shape (T, 2)
        ``(v [m/s], ω [rad/s])`` commanded from ``odometry_time`` on.
    measurements : MRCLAMMeasurements
        Measurements with a known barcode, mapped to subjects.
    groundtruth_time : ndarray, shape (G,)
    groundtruth : ndarray, shape (G, 3)
        Vicon poses ``(x, y, θ)``, θ wrapped to ``[-pi, pi)``.
    skipped_barcodes : dict[int, int]
        Barcodes not in ``Barcodes.dat`` and how often each was dropped.
    repaired_headings : int
        Ground-truth samples whose heading :func:`repair_wrapped_headings` replaced.
    """

    number: int
    odometry_time: Array
    odometry: Array
    measurements: MRCLAMMeasurements
    groundtruth_time: Array
    groundtruth: Array
    skipped_barcodes: dict[int, int] = field(default_factory=dict)
    repaired_headings: int = 0

    def __post_init__(self) -> None:
        T = self.odometry_time.shape[0]
        G = self.groundtruth_time.shape[0]
        if self.odometry_time.ndim != 1 or self.odometry.shape != (T, 2):
            raise ValueError(
                f"MRCLAMRobot: odometry must be (T, 2) with time (T,), got {self.odometry.shape}"
            )
        if self.groundtruth_time.ndim != 1 or self.groundtruth.shape != (G, 3):
            raise ValueError(
                f"MRCLAMRobot: groundtruth must be (G, 3) with time (G,), got {self.groundtruth.shape}"
            )

    def split_measurements(self) -> tuple[MRCLAMMeasurements, MRCLAMMeasurements]:
        """``(landmark measurements, robot measurements)``; see :func:`split_measurements`."""
        return split_measurements(self.measurements)


@dataclass(frozen=True, slots=True)
class MRCLAM:
    """One MRCLAM dataset folder.

    Attributes
    ----------
    path : str
    synced : bool
        True for the header-less resampled (50 Hz) copies, False for the released files.
    robots : tuple of MRCLAMRobot
        In robot order; ``robots[0]`` is robot 1 (see :meth:`robot`).
    landmark_subjects : ndarray, shape (L,), int64
    landmarks : ndarray, shape (L, 2)
        Landmark positions ``(x, y)`` [m].
    landmark_std : ndarray, shape (L, 2)
        ``(σx, σy)`` of the landmark survey [m].
    barcode_subjects, barcodes : ndarray, shape (S,), int64
        The ``Barcodes.dat`` table.
    """

    path: str
    synced: bool
    robots: tuple[MRCLAMRobot, ...]
    landmark_subjects: IntArray
    landmarks: Array
    landmark_std: Array
    barcode_subjects: IntArray
    barcodes: IntArray

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    def robot(self, number: int) -> MRCLAMRobot:
        """Robot ``number`` (from 1)."""
        for r in self.robots:
            if r.number == number:
                return r
        raise ValueError(f"no robot {number}; robots are {[r.number for r in self.robots]}")

    @property
    def skipped_barcodes(self) -> dict[int, int]:
        """Unknown barcodes over all robots, with counts."""
        out: dict[int, int] = {}
        for r in self.robots:
            for b, c in r.skipped_barcodes.items():
                out[b] = out.get(b, 0) + c
        return dict(sorted(out.items()))

    def landmark_position(self, subjects: IntArray) -> Array:
        """Ground-truth positions ``(..., 2)`` of landmark subjects (any shape); unknown -> ValueError."""
        q = np.asarray(subjects, dtype=np.int64)
        order = np.argsort(self.landmark_subjects)
        s = self.landmark_subjects[order]
        pos = np.searchsorted(s, q)
        ok = (pos < s.size) & (s[np.minimum(pos, s.size - 1)] == q)
        if not np.all(ok):
            raise ValueError(f"not a landmark subject: {q[~ok].ravel()[0]}")
        return self.landmarks[order[pos]]


# ----------------------------------------------------------------------------------------------
# reading


def _find(folder: Path, name: str) -> Path:
    for cand in (folder / name, folder / (name + ".gz")):
        if cand.exists():
            return cand
    raise FileNotFoundError(f"MRCLAM: {name}[.gz] not found in {folder}")


def _read_table(path: Path, ncols: int, what: str, int_cols: tuple[int, ...] = ()) -> Array:
    """Whitespace table with ``#`` comments -> ``(R, ncols)``; bad content -> DataFormatError."""
    try:
        with _open_text(path) as f:
            text = f.read()
    except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
        raise DataFormatError(path, 0, "a complete gzip stream", str(exc)) from exc
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data"
            a = np.loadtxt(io.StringIO(text), comments="#", ndmin=2, dtype=np.float64)
        if a.size == 0:
            a = a.reshape(0, ncols)
        ok = a.shape[1] == ncols and bool(np.all(np.isfinite(a)))
        for c in int_cols:
            ok = ok and bool(np.all((a[:, c] == np.round(a[:, c])) & (np.abs(a[:, c]) < 2**53)))
    except ValueError:
        ok = False
    if ok:
        return a
    _locate_error(path, text, ncols, what, int_cols)
    raise DataFormatError(path, 0, what, "unreadable table")  # pragma: no cover -- _locate_error raises


def _locate_error(path: Path, text: str, ncols: int, what: str, int_cols: tuple[int, ...]) -> None:
    """Find the first malformed line of a table and raise DataFormatError for it."""
    for n, line in enumerate(io.StringIO(text), start=1):
        toks = line.split()
        if not toks or toks[0].startswith("#"):
            continue
        if len(toks) != ncols:
            raise DataFormatError(path, n, f"{ncols} columns ({what})", _short(line))
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            raise DataFormatError(path, n, f"numbers ({what})", _short(line)) from None
        if not all(np.isfinite(vals)):
            raise DataFormatError(path, n, f"finite numbers ({what})", _short(line))
        for c in int_cols:
            if vals[c] != round(vals[c]) or abs(vals[c]) >= 2**53:
                raise DataFormatError(path, n, f"an integer in column {c + 1} ({what})", _short(line))


def _restore_clock(t: Array) -> Array:
    """Undo the 5-significant-digit printing of a resampled clock.

    The 50 Hz copies print times with 5 significant digits, so from 1000 s on they step by 0.1 s
    (``1000, 1000, 1000, 1000.1, ...``).  When every printed time is within that rounding of
    ``t0 + k dt`` (``dt = t[1] - t[0]``, rounded to microseconds) the grid is returned instead;
    otherwise the times are returned unchanged.
    """
    if t.size < 2:
        return t.copy()
    dt = round(float(t[1] - t[0]), 6)
    if dt <= 0:
        return t.copy()
    grid = t[0] + dt * np.arange(t.size)
    tol = np.maximum(1e-6, 5e-5 * np.abs(grid)) + 1e-9
    return grid if bool(np.all(np.abs(t - grid) <= tol)) else t.copy()


def repair_wrapped_headings(
    t: Array, theta: Array, *, max_rate: float = 2.0, tol: float = 0.05, max_run: float = 5.0
) -> tuple[Array, int]:
    """Undo headings that a resampler interpolated the long way round across ±π.

    A run starts at a sample ``a`` within ``0.2`` rad of ±π followed by a jump faster than
    ``max_rate`` [rad/s] (plus ``tol``), and ends at the first later sample ``b`` (within
    ``max_run`` seconds) that is again near ±π and only a physically possible turn away from ``a``.
    Samples between them that stray from the circular interpolation of ``a`` and ``b`` by more
    than ``tol + max_rate * (time to the nearer end)`` are replaced by the circular interpolation
    of the samples kept.  A jump that no such ``b`` closes is left alone.

    Parameters
    ----------
    t : ndarray, shape (G,)
        Increasing times [s].
    theta : ndarray, shape (G,)
        Headings [rad], wrapped.
    max_rate, tol, max_run : float

    Returns
    -------
    theta : ndarray, shape (G,)
        Repaired headings, wrapped to ``[-pi, pi)``.
    n_repaired : int
        Samples replaced.
    """
    t = np.asarray(t, dtype=np.float64)
    th = np.asarray(theta, dtype=np.float64)
    if t.ndim != 1 or th.shape != t.shape:
        raise ValueError(
            f"repair_wrapped_headings: expected t (G,) and theta (G,), got {t.shape}, {th.shape}"
        )
    out = _wrap(th)
    if t.size < 3:
        return out, 0
    d = _wrap(np.diff(out))
    jump = np.abs(d) > max_rate * np.diff(t) + tol
    near = np.abs(np.abs(out) - np.pi) < 0.2
    bad = np.zeros(t.size, dtype=bool)
    k = 0
    J = np.flatnonzero(jump)
    ji = 0
    while ji < J.size:
        a = int(J[ji])
        ji += 1
        if a < k or not near[a]:
            continue
        end = -1
        for b in range(a + 2, t.size):
            if t[b] - t[a] > max_run:
                break
            if near[b] and abs(_wrap(out[b] - out[a])) <= max_rate * (t[b] - t[a]) + tol and not jump[b - 1]:
                end = b
                break
        if end < 0:
            continue
        i = np.arange(a + 1, end)
        f = (t[i] - t[a]) / (t[end] - t[a])
        ref = out[a] + f * _wrap(out[end] - out[a])
        allow = tol + max_rate * np.minimum(t[i] - t[a], t[end] - t[i])
        bad[i] = np.abs(_wrap(out[i] - ref)) > allow
        k = end
        while ji < J.size and J[ji] < end:
            ji += 1
    n = int(bad.sum())
    if n:
        good = ~bad
        un = np.unwrap(out[good])
        out = out.copy()
        out[bad] = _wrap(np.interp(t[bad], t[good], un))
    return out, n


def label_mismatches(data: MRCLAM, *, max_distance: float = 0.3) -> dict[int, int]:
    """Landmark subjects whose measurements fit another surveyed landmark better than their own.

    Every landmark measurement is placed in the world from the robot's Vicon pose at its time
    (interpolated; measurements outside the ground truth are skipped); a subject whose median
    placed position is more than ``max_distance`` from its own surveyed position and within
    ``max_distance`` of another's is reported.

    Parameters
    ----------
    data : MRCLAM
    max_distance : float
        Metres.

    Returns
    -------
    dict[int, int]
        ``{subject in the files: subject whose position its measurements fit}`` (dataset 1:
        ``{11: 17, 17: 11}``).
    """
    placed: dict[int, list[Array]] = {}
    for r in data.robots:
        lm, _ = r.split_measurements()
        gt_t = r.groundtruth_time
        if gt_t.size < 2 or len(lm) == 0:
            continue
        ok = (lm.time >= gt_t[0]) & (lm.time <= gt_t[-1])
        tq = lm.time[ok]
        x = np.interp(tq, gt_t, r.groundtruth[:, 0])
        y = np.interp(tq, gt_t, r.groundtruth[:, 1])
        h = np.interp(tq, gt_t, np.unwrap(r.groundtruth[:, 2]))
        z = lm.z[ok]
        px = x + z[:, 0] * np.cos(h + z[:, 1])
        py = y + z[:, 0] * np.sin(h + z[:, 1])
        for s in np.unique(lm.subject[ok]).tolist():
            m = lm.subject[ok] == s
            placed.setdefault(int(s), []).append(np.stack([px[m], py[m]], axis=-1))
    out: dict[int, int] = {}
    for s, parts in sorted(placed.items()):
        if s not in data.landmark_subjects:
            continue
        med = np.median(np.concatenate(parts), axis=0)
        dist = np.hypot(data.landmarks[:, 0] - med[0], data.landmarks[:, 1] - med[1])
        own = float(dist[data.landmark_subjects == s][0])
        j = int(np.argmin(dist))
        if own > max_distance and dist[j] <= max_distance:
            out[s] = int(data.landmark_subjects[j])
    return out


def _has_header(path: Path) -> bool:
    with _open_text(path) as f:
        for line in f:
            if line.strip():
                return line.lstrip().startswith("#")
    return False


def read_mrclam(folder: str | os.PathLike, *, synced: bool | None = None) -> MRCLAM:
    """Read an MRCLAM dataset folder (released or 50 Hz resampled, plain or gzip).

    Parameters
    ----------
    folder : str or PathLike
        A folder such as ``MRCLAM_Dataset6``: ``Barcodes.dat``, ``Landmark_Groundtruth.dat`` and
        ``RobotN_{Odometry,Measurement,Groundtruth}.dat`` for N = 1, 2, ... (each optionally ``.gz``).
    synced : bool, optional
        Whether this is a resampled copy; by default decided from the robot files: the released
        files begin with ``#`` header lines, the resampled ones have none.  Either kind is parsed the
        same way (``#`` lines are comments); the flag is recorded in :attr:`MRCLAM.synced`.

    Returns
    -------
    MRCLAM

    Raises
    ------
    FileNotFoundError
        If the folder lacks ``Barcodes.dat``, ``Landmark_Groundtruth.dat``, or a robot's three files.
    DataFormatError
        For a line with the wrong number of columns, a non-number, or a non-integer subject/barcode.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"MRCLAM: not a folder: {folder}")
    bc = _read_table(_find(folder, "Barcodes.dat"), 2, "subject barcode", (0, 1)).astype(np.int64)
    lg = _read_table(_find(folder, "Landmark_Groundtruth.dat"), 5, "subject x y sx sy", (0,))
    numbers = sorted(
        {int(m.group(1)) for p in folder.iterdir() if (m := re.match(r"Robot(\d+)_Odometry\.dat", p.name))}
    )
    if not numbers:
        raise FileNotFoundError(f"MRCLAM: no RobotN_Odometry.dat[.gz] in {folder}")
    if synced is None:
        synced = not _has_header(_find(folder, f"Robot{numbers[0]}_Odometry.dat"))

    lookup = dict(zip(bc[:, 1].tolist(), bc[:, 0].tolist()))  # barcode -> subject
    codes = np.array(sorted(lookup), dtype=np.int64)
    subj_of_code = np.array([lookup[c] for c in codes.tolist()], dtype=np.int64)
    robots = []
    for n in numbers:
        odo = _read_table(_find(folder, f"Robot{n}_Odometry.dat"), 3, "time v w")
        mea = _read_table(_find(folder, f"Robot{n}_Measurement.dat"), 4, "time barcode range bearing", (1,))
        gt = _read_table(_find(folder, f"Robot{n}_Groundtruth.dat"), 4, "time x y theta")
        barcode = mea[:, 1].astype(np.int64)
        pos = np.searchsorted(codes, barcode)
        known = (pos < codes.size) & (codes[np.minimum(pos, max(codes.size - 1, 0))] == barcode)
        unknown, counts = np.unique(barcode[~known], return_counts=True)
        meas = MRCLAMMeasurements(
            time=mea[known, 0].copy(),
            subject=subj_of_code[pos[known]],
            barcode=barcode[known],
            z=mea[known][:, 2:4].copy(),
        )
        odo_t = _restore_clock(odo[:, 0]) if synced else odo[:, 0].copy()
        gt_t = _restore_clock(gt[:, 0]) if synced else gt[:, 0].copy()
        pose = gt[:, 1:4].copy()
        pose[:, 2], n_rep = repair_wrapped_headings(gt_t, pose[:, 2])
        robots.append(
            MRCLAMRobot(
                number=n,
                odometry_time=odo_t,
                odometry=odo[:, 1:3].copy(),
                measurements=meas,
                groundtruth_time=gt_t,
                groundtruth=pose,
                skipped_barcodes=dict(zip(unknown.tolist(), counts.tolist())),
                repaired_headings=n_rep,
            )
        )
    return MRCLAM(
        path=str(folder),
        synced=bool(synced),
        robots=tuple(robots),
        landmark_subjects=lg[:, 0].astype(np.int64),
        landmarks=lg[:, 1:3].copy(),
        landmark_std=lg[:, 3:5].copy(),
        barcode_subjects=bc[:, 0].copy(),
        barcodes=bc[:, 1].copy(),
    )
