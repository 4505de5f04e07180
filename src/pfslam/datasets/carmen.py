"""CARMEN laser logs (``.clf``, ``.log``; gzip or plain): a streaming reader and a writer.

The format is the CARMEN robot toolkit's logger format (Montemerlo, Roy & Thrun, IROS 2003; message
layouts as in CARMEN's ``logger/writelog.c``), the form in which the Radish datasets, the Freiburg
corrected logs and the Kümmerle et al. (AuRo 2009) SLAM-evaluation logs are distributed.  Conventions
follow ``docs/design.md`` (scan record, max-range readings) and the data root's ``README.md``.

Messages read
-------------
``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_ts host logger_ts``
    Front laser.  ``laser_pose = (x, y, theta)``, ``odom_pose = (odom_x, odom_y, odom_theta)``.
    FLASER carries no angles: beams start at -90 deg and are ``pi/n`` apart for even ``n``
    (180 -> 1 deg, 360 -> 0.5 deg) and ``pi/(n-1)`` apart for odd ``n`` (181 -> 1 deg, 361 -> 0.5 deg),
    the README's rule.  ``max_range``: ``PARAM robot_front_laser_max``, else
    :data:`DEFAULT_SICK_MAX_RANGE` (81.83 m, the lower SICK "no return" value, so that 81.83 and 81.91
    both count as max-range readings).  ``laser_offset``: always
    derived from the message's own two poses, ``between(odom_pose, laser_pose)``, so that
    ``laser_pose = odom_pose ⊕ laser_offset`` holds for every record (``pfslam.types.LaserScan``).
    The PARAM ``robot_frontlaser_offset`` stays in ``params`` only.  (In the semi-real logs both poses
    are equal while the PARAM says -0.04 m; the README says to treat the FLASER pose as the laser pose,
    so there the offset is zero and the robot frame *is* the laser frame; the reference trajectories
    are of that frame.)
``RLASER ...``
    Rear laser, same layout; ``max_range`` from ``PARAM robot_rear_laser_max``; ``laser_offset`` is
    always derived from the two poses (the sign convention of ``robot_rearlaser_offset`` is not fixed).
``ROBOTLASER1 type start fov res max_range accuracy remission_mode n r1..rn m e1..em``
``lx ly ltheta rx ry rtheta tv rv fwd_safety side_safety turn_axis ipc_ts host logger_ts``
    Beam ``i`` is at ``start + i * res``; ``max_range`` from the message; ``laser_offset`` derived from
    the two poses as for FLASER.
``RAWLASER1..4 type start fov res max_range accuracy remission_mode n r1..rn m e1..em ipc_ts host lts``
    No pose in the message: ``odom_pose`` is the last ODOM pose read (zeros before the first one,
    counted in ``ReadStats.scans_without_pose``), ``laser_offset`` the front-laser PARAM for
    RAWLASER1 and zero otherwise, ``laser_pose = odom_pose ⊕ laser_offset``.
``ODOM x y theta tv rv accel ipc_ts host logger_ts``
    -> :class:`pfslam.types.Odometry`.
``PARAM name value [ipc_ts host logger_ts]``
    Collected into the ``params`` dict (values as the text in the file); a PARAM applies to the
    messages after it.  Entries already in a caller's ``params`` act as defaults.
``# ...`` and blank lines are skipped (``ReadStats.comments``).  Any other message name (an
identifier such as ``NEFF``, ``SYNC``, ``TRUEPOS``) is skipped and counted in ``ReadStats.unknown``
and ``ReadStats.unknown_types``.  The timestamp of every record is the **IPC timestamp**.  The host
name and the logger timestamp are optional (a line may end right after the IPC timestamp).

Bad input (each case is tested in ``tests/datasets/test_carmen.py``)
--------------------------------------------------------------------
* **Malformed line** (wrong field count, a field that is not a number, a non-finite pose or timestamp,
  a negative beam count, a first token that is not a message name, a non-positive maximum range):
  :class:`DataFormatError` naming the file, the 1-based line, what was expected and what was found.
  With ``skip_bad_lines=True`` the line is skipped instead, counted in ``ReadStats.bad_lines`` (its
  number in ``bad_line_numbers``, the first errors in ``errors``) and reading goes on.
* **NaN, +inf, -inf and negative ranges** are replaced by the scan's ``max_range`` (they become
  max-range readings, ``docs/design.md``) and counted in ``ReadStats.invalid_ranges``.  Readings at or
  beyond ``max_range`` (the SICK 81.83/81.91 m codes, Killian's 51 m readings) are kept as they are
  and counted in ``ReadStats.max_range_readings``.
* **Beam count changing mid-log**: allowed -- every scan carries its own ``angles`` -- but counted in
  ``ReadStats.beam_count_changes`` (changes between consecutive scans) with one
  :class:`DataFormatWarning` per file.
* **Timestamps going backwards**: records are yielded in file order, never reordered.  A scan
  stamped earlier than the previous scan is counted in ``backward_scan_timestamps`` and warned about
  once per file (:class:`DataFormatWarning`); the same for odometry is only counted
  (``backward_odometry_timestamps``) because real logs do it routinely (the corrected logs restart the
  ODOM chain at each keyframe; the Intel ODOM stream jitters).  Equal timestamps are not backwards.
* **Truncated or corrupt gzip**: the records of every complete line before the damage have already
  been yielded; then :class:`DataFormatError` is raised at the last complete line (``found`` is the
  incomplete tail).  With ``skip_bad_lines=True`` the stream ends there instead, with
  ``ReadStats.truncated = True``, one more bad line counted and a :class:`DataFormatWarning`.
* **Undecodable bytes** are read as U+FFFD, so they are harmless in comments and unknown messages
  and a malformed field elsewhere.

Memory: the file is read in 64 KiB chunks and one record is built at a time; equal angle arrays are
shared between scans (read-only), so iterating a log does not grow with its length.
"""

from __future__ import annotations

import gzip
import io
import math
import re
import warnings
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pfslam.datasets.errors import DataFormatError, DataFormatWarning
from pfslam.geometry.se2 import between, compose
from pfslam.types import LaserScan, Odometry

Array = NDArray[np.float64]

__all__ = [
    "DEFAULT_SICK_MAX_RANGE",
    "CarmenLog",
    "ReadStats",
    "flaser_angles_resolution",
    "is_gzip",
    "iter_carmen",
    "iter_lines",
    "read_carmen",
    "write_carmen",
]

GZIP_MAGIC = b"\x1f\x8b"
DEFAULT_SICK_MAX_RANGE = 81.83
"""Max range (m) of FLASER/RLASER scans when neither the caller nor a PARAM gives one."""

_CHUNK = 1 << 16
_MAX_KEPT_ERRORS = 20
_MAX_KEPT_LINE_NUMBERS = 1000
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_RAWLASERS = {"RAWLASER1", "RAWLASER2", "RAWLASER3", "RAWLASER4"}


@dataclass
class ReadStats:
    """Counts kept while reading a log (filled in place; pass one in to see them while streaming).

    Attributes
    ----------
    lines : int
        Lines read (complete lines, including comments and skipped ones).
    scans, odometry, params : int
        Records yielded / PARAM lines collected.
    comments : int
        Comment (``#``) and blank lines.
    unknown : int
        Lines of message types the reader does not use, skipped; per type in ``unknown_types``.
    bad_lines : int
        Malformed lines skipped with ``skip_bad_lines=True`` (numbers in ``bad_line_numbers``, the
        first errors in ``errors``).
    invalid_ranges : int
        NaN / inf / negative ranges replaced by the max range.
    max_range_readings : int
        Readings ``>= max_range`` after the replacement (no-return readings included).
    beam_count_changes : int
        Times the number of beams differed from the previous scan's.
    backward_scan_timestamps, backward_odometry_timestamps : int
        Records stamped earlier than the previous record of the same kind.
    scans_without_pose : int
        RAWLASER scans read before any ODOM line (given the zero pose).
    truncated : bool
        The input ended in a damaged gzip stream (only with ``skip_bad_lines=True``; otherwise it raised).
    """

    lines: int = 0
    scans: int = 0
    odometry: int = 0
    params: int = 0
    comments: int = 0
    unknown: int = 0
    unknown_types: dict[str, int] = field(default_factory=dict)
    bad_lines: int = 0
    bad_line_numbers: list[int] = field(default_factory=list)
    errors: list[DataFormatError] = field(default_factory=list)
    invalid_ranges: int = 0
    max_range_readings: int = 0
    beam_count_changes: int = 0
    backward_scan_timestamps: int = 0
    backward_odometry_timestamps: int = 0
    scans_without_pose: int = 0
    truncated: bool = False

    def _bad(self, exc: DataFormatError) -> None:
        self.bad_lines += 1
        if len(self.bad_line_numbers) < _MAX_KEPT_LINE_NUMBERS:
            self.bad_line_numbers.append(exc.line)
        if len(self.errors) < _MAX_KEPT_ERRORS:
            self.errors.append(exc)


@dataclass
class CarmenLog:
    """A whole CARMEN log in memory (:func:`read_carmen`).

    Attributes
    ----------
    path : Path
    scans : list of LaserScan
        In file order.
    odometry : list of Odometry
        In file order.
    params : dict of str to str
        PARAM name -> value text.
    stats : ReadStats
    """

    path: Path
    scans: list[LaserScan]
    odometry: list[Odometry]
    params: dict[str, str]
    stats: ReadStats

    def scan_timestamps(self) -> Array:
        """``(S,)`` IPC timestamps of the scans."""
        return np.array([s.timestamp for s in self.scans], dtype=np.float64)

    def scan_poses(self, which: str = "laser") -> Array:
        """``(S, 3)`` poses of the scans: ``which`` is ``"laser"`` or ``"odom"``."""
        if which not in ("laser", "odom"):
            raise ValueError(f"which: expected 'laser' or 'odom', got {which!r}")
        attr = "laser_pose" if which == "laser" else "odom_pose"
        if not self.scans:
            return np.zeros((0, 3))
        return np.stack([getattr(s, attr) for s in self.scans])


# ------------------------------------------------------------------------------------------ lines


def is_gzip(path: str | Path) -> bool:
    """Whether the file starts with the gzip magic bytes (the suffix is not looked at)."""
    with open(path, "rb") as f:
        return f.read(2) == GZIP_MAGIC


def iter_lines(path: str | Path) -> Iterator[tuple[int, str]]:
    """Stream the lines of a text file, gzip or plain (detected by magic bytes).

    Yields ``(line_number, text)`` with 1-based numbers and the line ending (``\\n`` or ``\\r\\n``)
    removed; bytes that are not ASCII are decoded as U+FFFD.  A final line without a newline is
    yielded too -- except in a damaged gzip stream, where the complete lines are yielded and then
    :class:`DataFormatError` is raised at the last complete line, with the incomplete tail as
    ``found``.  Reads 64 KiB at a time.

    Raises
    ------
    FileNotFoundError, OSError
        The file cannot be opened.
    DataFormatError
        Truncated or corrupt gzip data.
    """
    path = Path(path)
    with open(path, "rb") as raw:
        gz = raw.read(2) == GZIP_MAGIC
        raw.seek(0)
        stream: io.RawIOBase | gzip.GzipFile = gzip.GzipFile(fileobj=raw, mode="rb") if gz else raw
        try:
            read = stream.read1 if gz else stream.read
            buf = b""
            lineno = 0
            while True:
                try:
                    chunk = read(_CHUNK)
                except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
                    tail = buf.decode("ascii", errors="replace")
                    if len(tail) > 60:
                        tail = tail[:60] + "..."
                    raise DataFormatError(
                        path,
                        lineno,
                        f"a complete gzip stream after this line ({type(exc).__name__}: {exc})",
                        tail or "<end of data>",
                    ) from exc
                if not chunk:
                    break
                buf += chunk
                if b"\n" not in chunk:
                    continue
                parts = buf.split(b"\n")
                buf = parts.pop()
                for part in parts:
                    lineno += 1
                    if part.endswith(b"\r"):
                        part = part[:-1]
                    yield lineno, part.decode("ascii", errors="replace")
            if buf:
                lineno += 1
                if buf.endswith(b"\r"):
                    buf = buf[:-1]
                yield lineno, buf.decode("ascii", errors="replace")
        finally:
            if gz:
                stream.close()


# ---------------------------------------------------------------------------------------- parsing


class _Bad(Exception):
    """Internal: a malformed line (expected, found)."""

    def __init__(self, expected: str, found: object) -> None:
        super().__init__(expected)
        self.expected = expected
        self.found = found


def _num(tok: str, what: str) -> float:
    try:
        return float(tok)
    except ValueError:
        raise _Bad(f"a number ({what})", tok) from None


def _finite(tok: str, what: str) -> float:
    v = _num(tok, what)
    if not math.isfinite(v):
        raise _Bad(f"a finite number ({what})", tok)
    return v


def _count(tok: str, what: str) -> int:
    try:
        n = int(tok)
    except ValueError:
        raise _Bad(f"an integer count ({what})", tok) from None
    if n < 0:
        raise _Bad(f"a non-negative count ({what})", tok)
    return n


def _pose(toks: list[str], i: int, what: str) -> Array:
    return np.array(
        [
            _finite(toks[i], what + " x"),
            _finite(toks[i + 1], what + " y"),
            _finite(toks[i + 2], what + " theta"),
        ]
    )


def _ranges(toks: list[str], i: int, n: int) -> Array:
    try:
        return np.array(toks[i : i + n], dtype=np.float64)
    except (ValueError, TypeError, OverflowError):
        for k, tok in enumerate(toks[i : i + n]):
            try:
                float(tok)
            except ValueError:
                raise _Bad(f"a number (range reading {k + 1} of {n})", tok) from None
        raise _Bad(f"{n} numeric range readings", " ".join(toks[i : i + n])[:60]) from None


def _check_len(toks: list[str], lo: int, hi: int, msg: str) -> None:
    if not lo <= len(toks) <= hi:
        want = f"{lo}" if lo == hi else f"{lo} to {hi}"
        raise _Bad(f"{want} fields for {msg}", f"{len(toks)} fields")


def _max_range(tok: str) -> float:
    v = _finite(tok, "maximum range")
    if v <= 0.0:
        raise _Bad("a positive maximum range", tok)
    return v


class _AngleCache:
    """Shares one read-only angle array between scans of equal geometry."""

    def __init__(self) -> None:
        self._cache: dict[tuple[float, float, int], Array] = {}

    def get(self, start: float, res: float, n: int) -> Array:
        key = (start, res, n)
        a = self._cache.get(key)
        if a is None:
            if len(self._cache) > 64:
                self._cache.clear()
            a = start + res * np.arange(n, dtype=np.float64)
            a.setflags(write=False)
            self._cache[key] = a
        return a


def flaser_angles_resolution(n: int) -> float:
    """Beam spacing (rad) of an ``n``-beam FLASER/RLASER scan (README rule): ``pi/n`` for even ``n``,
    ``pi/(n-1)`` for odd ``n`` (so 180 and 181 -> 1 deg, 360 and 361 -> 0.5 deg)."""
    if n <= 1:
        return 0.0
    return math.pi / n if n % 2 == 0 else math.pi / (n - 1)


def _param_float(params: dict[str, str], name: str, *, positive: bool) -> float | None:
    if name not in params:
        return None
    try:
        v = float(params[name])
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or (positive and v <= 0):
        raise _Bad(
            f"a {'positive ' if positive else ''}finite number as the value of PARAM {name}", params[name]
        )
    return v


def iter_carmen(
    path: str | Path,
    *,
    skip_bad_lines: bool = False,
    stats: ReadStats | None = None,
    params: dict[str, str] | None = None,
    max_range: float | None = None,
) -> Iterator[LaserScan | Odometry]:
    """Stream the scans and odometry of a CARMEN log, one line at a time.

    Parameters
    ----------
    path : str or Path
        ``.clf`` / ``.log`` file, gzip or plain (detected by its magic bytes).
    skip_bad_lines : bool
        Skip and count malformed lines instead of raising (see the module docstring).
    stats : ReadStats, optional
        Filled in place while reading.
    params : dict, optional
        Filled in place with the PARAM lines (name -> value text); entries already in it act as
        defaults (e.g. ``{"robot_frontlaser_offset": "-0.04"}``).
    max_range : float, optional
        If given, the max range of every scan (overrides the message, PARAM and default values);
        e.g. 50 m for ACES, whose "no return" code is 50 m.

    Yields
    ------
    LaserScan or Odometry
        In file order.  ``LaserScan.ranges (B,)`` float64 (fresh array per scan), ``angles (B,)``
        (shared, read-only), ``line`` the 1-based line number.

    Raises
    ------
    DataFormatError
        Malformed line (unless ``skip_bad_lines``), truncated or corrupt gzip.
    FileNotFoundError
        ``path`` does not exist.
    ValueError
        ``max_range`` not a positive finite number, or bad values in a caller's ``params``.
    """
    if max_range is not None and not (math.isfinite(max_range) and max_range > 0):
        raise ValueError(f"max_range: expected a positive finite number of metres, got {max_range!r}")
    stats = ReadStats() if stats is None else stats
    params = {} if params is None else params
    path = Path(path)
    # state from PARAM lines
    try:
        front_offset = _param_float(params, "robot_frontlaser_offset", positive=False)
        front_side = _param_float(params, "robot_frontlaser_side_offset", positive=False) or 0.0
        front_angle = _param_float(params, "robot_frontlaser_angular_offset", positive=False) or 0.0
        front_max = _param_float(params, "robot_front_laser_max", positive=True)
        rear_max = _param_float(params, "robot_rear_laser_max", positive=True)
    except _Bad as exc:
        raise ValueError(f"params: expected {exc.expected}, found {exc.found!r}") from None

    angles = _AngleCache()
    last_odom = None
    last_scan_t = -math.inf
    last_odom_t = -math.inf
    last_beams = -1
    warned_beams = False
    warned_time = False
    lines = iter_lines(path)

    while True:
        try:
            lineno, text = next(lines)
        except StopIteration:
            break
        except DataFormatError as exc:
            if not skip_bad_lines:
                raise
            stats.truncated = True
            stats._bad(exc)
            warnings.warn(f"{exc} (stream ends here)", DataFormatWarning, stacklevel=2)
            break
        stats.lines += 1
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            stats.comments += 1
            continue
        kind = toks[0]
        try:
            if kind == "FLASER" or kind == "RLASER":
                if len(toks) < 2:
                    raise _Bad(f"the number of readings after {kind}", text)
                n = _count(toks[1], "number of readings")
                _check_len(toks, n + 9, n + 11, f"{kind} with {n} readings")
                ranges = _ranges(toks, 2, n)
                i = 2 + n
                lpose = _pose(toks, i, "laser pose")
                opose = _pose(toks, i + 3, "odometry pose")
                t = _finite(toks[i + 6], "IPC timestamp")
                res = flaser_angles_resolution(n)
                ang = angles.get(-math.pi / 2, res, n)
                if kind == "FLASER":
                    mr = front_max if front_max is not None else DEFAULT_SICK_MAX_RANGE
                    off = between(opose, lpose)
                else:
                    mr = rear_max if rear_max is not None else DEFAULT_SICK_MAX_RANGE
                    off = between(opose, lpose)
                parts = (ranges, ang, mr, lpose, opose, off, t)
            elif kind == "ROBOTLASER1":
                if len(toks) < 9:
                    raise _Bad("at least 9 fields for ROBOTLASER1", f"{len(toks)} fields")
                start = _finite(toks[2], "start angle")
                res = _finite(toks[4], "angular resolution")
                mr = _max_range(toks[5])
                n = _count(toks[8], "number of readings")
                if len(toks) < 10 + n:
                    raise _Bad(
                        f"at least {10 + n} fields for ROBOTLASER1 with {n} readings", f"{len(toks)} fields"
                    )
                m = _count(toks[9 + n], "number of remissions")
                i = 10 + n + m
                _check_len(toks, i + 12, i + 14, f"ROBOTLASER1 with {n} readings and {m} remissions")
                ranges = _ranges(toks, 9, n)
                lpose = _pose(toks, i, "laser pose")
                opose = _pose(toks, i + 3, "robot pose")
                t = _finite(toks[i + 11], "IPC timestamp")
                off = between(opose, lpose)
                parts = (ranges, angles.get(start, res, n), mr, lpose, opose, off, t)
            elif kind in _RAWLASERS:
                if len(toks) < 9:
                    raise _Bad(f"at least 9 fields for {kind}", f"{len(toks)} fields")
                start = _finite(toks[2], "start angle")
                res = _finite(toks[4], "angular resolution")
                mr = _max_range(toks[5])
                n = _count(toks[8], "number of readings")
                if len(toks) < 10 + n:
                    raise _Bad(
                        f"at least {10 + n} fields for {kind} with {n} readings", f"{len(toks)} fields"
                    )
                m = _count(toks[9 + n], "number of remissions")
                i = 10 + n + m
                _check_len(toks, i + 1, i + 3, f"{kind} with {n} readings and {m} remissions")
                ranges = _ranges(toks, 9, n)
                t = _finite(toks[i], "IPC timestamp")
                if last_odom is None:
                    stats.scans_without_pose += 1
                    opose = np.zeros(3)
                else:
                    opose = last_odom.copy()
                off = np.zeros(3)
                if kind == "RAWLASER1" and front_offset is not None:
                    off[:] = (front_offset, front_side, front_angle)
                parts = (ranges, angles.get(start, res, n), mr, compose(opose, off), opose, off, t)
            elif kind == "ODOM":
                _check_len(toks, 8, 10, "ODOM")
                pose = _pose(toks, 1, "odometry pose")
                tv = _finite(toks[4], "translational velocity")
                rv = _finite(toks[5], "rotational velocity")
                _num(toks[6], "acceleration")
                t = _finite(toks[7], "IPC timestamp")
                last_odom = pose
                if t < last_odom_t:
                    stats.backward_odometry_timestamps += 1
                last_odom_t = t
                stats.odometry += 1
                yield Odometry(timestamp=t, pose=pose, tv=tv, rv=rv, line=lineno)
                continue
            elif kind == "PARAM":
                if len(toks) < 3:
                    raise _Bad("PARAM name value", text)
                name, value = toks[1], toks[2]
                trial = {name: value}
                if name == "robot_frontlaser_offset":
                    front_offset = _param_float(trial, name, positive=False)
                elif name == "robot_frontlaser_side_offset":
                    front_side = _param_float(trial, name, positive=False)
                elif name == "robot_frontlaser_angular_offset":
                    front_angle = _param_float(trial, name, positive=False)
                elif name == "robot_front_laser_max":
                    front_max = _param_float(trial, name, positive=True)
                elif name == "robot_rear_laser_max":
                    rear_max = _param_float(trial, name, positive=True)
                params[name] = value
                stats.params += 1
                continue
            elif _NAME.match(kind):
                stats.unknown += 1
                stats.unknown_types[kind] = stats.unknown_types.get(kind, 0) + 1
                continue
            else:
                raise _Bad("a CARMEN message name or '#'", kind[:60])
        except _Bad as bad:
            exc = DataFormatError(path, lineno, bad.expected, bad.found)
            if not skip_bad_lines:
                raise exc from None
            stats._bad(exc)
            continue

        # a scan: fix invalid ranges, count, check the stream
        ranges, ang, mr, lpose, opose, off, t = parts
        if max_range is not None:
            mr = max_range
        invalid = ~(ranges >= 0.0) | (ranges == np.inf)  # NaN, negative, +inf (and -inf)
        n_invalid = int(np.count_nonzero(invalid))
        if n_invalid:
            ranges[invalid] = mr
            stats.invalid_ranges += n_invalid
        stats.max_range_readings += int(np.count_nonzero(ranges >= mr))
        n = ranges.shape[0]
        if last_beams >= 0 and n != last_beams:
            stats.beam_count_changes += 1
            if not warned_beams:
                warned_beams = True
                warnings.warn(
                    f"{path}:{lineno}: the number of beams changes from {last_beams} to {n} "
                    "(allowed; further changes are counted in ReadStats.beam_count_changes)",
                    DataFormatWarning,
                    stacklevel=2,
                )
        last_beams = n
        if t < last_scan_t:
            stats.backward_scan_timestamps += 1
            if not warned_time:
                warned_time = True
                warnings.warn(
                    f"{path}:{lineno}: scan timestamp {t:.6f} is earlier than the previous scan's "
                    f"{last_scan_t:.6f} (kept in file order; further cases are counted in "
                    "ReadStats.backward_scan_timestamps)",
                    DataFormatWarning,
                    stacklevel=2,
                )
        last_scan_t = t
        stats.scans += 1
        yield LaserScan(
            timestamp=t,
            ranges=ranges,
            angles=ang,
            max_range=float(mr),
            laser_pose=lpose,
            odom_pose=opose,
            laser_offset=np.asarray(off, dtype=np.float64),
            line=lineno,
        )


def read_carmen(path: str | Path, **kw) -> CarmenLog:
    """Read a whole CARMEN log into memory (for small logs; stream big ones with :func:`iter_carmen`).

    Parameters
    ----------
    path : str or Path
    **kw
        ``skip_bad_lines``, ``max_range``, ``params`` (defaults) as for :func:`iter_carmen`.

    Returns
    -------
    CarmenLog
    """
    if "stats" in kw:
        raise TypeError("read_carmen: 'stats' is returned in CarmenLog.stats, do not pass it")
    stats = ReadStats()
    params: dict[str, str] = dict(kw.pop("params", None) or {})
    scans: list[LaserScan] = []
    odom: list[Odometry] = []
    for rec in iter_carmen(path, stats=stats, params=params, **kw):
        (scans if isinstance(rec, LaserScan) else odom).append(rec)
    return CarmenLog(path=Path(path), scans=scans, odometry=odom, params=params, stats=stats)


# ---------------------------------------------------------------------------------------- writing


def _open_text_out(path: Path):
    if path.name.endswith(".gz"):
        gz = gzip.GzipFile(filename=str(path), mode="wb", mtime=0)
        return io.TextIOWrapper(gz, encoding="ascii", newline="\n")
    return open(path, "w", encoding="ascii", newline="\n")


def _f6(x: float) -> str:
    return f"{x:.6f}"


def write_carmen(
    path: str | Path,
    records: Iterable[LaserScan | Odometry],
    *,
    params: dict[str, object] | None = None,
) -> int:
    """Write a CARMEN log of ``PARAM``, ``ODOM`` and ``ROBOTLASER1`` lines (gzip if the name ends in ``.gz``).

    Round trip through :func:`iter_carmen` is exact to the printed precision: ranges ``%.4f`` (0.1 mm),
    poses, velocities, max range and timestamps ``%.6f``; start angle and angular resolution are written
    with 17 significant digits so the angles come back to ~1e-15 rad.  Non-finite ranges are written as
    the scan's max range (what the reader would make of them).  The laser offset is not written as such:
    the reader derives it from the two poses unless ``params`` holds ``robot_frontlaser_offset``.

    Parameters
    ----------
    path : str or Path
    records : iterable of LaserScan or Odometry
        Written in the given order (may be a generator; nothing is held in memory).
    params : dict, optional
        ``PARAM name value`` lines written first (values with ``str``; must contain no whitespace).

    Returns
    -------
    int
        Number of records written.

    Raises
    ------
    ValueError
        A record of another type, a scan whose angles are not evenly spaced (ROBOTLASER1 cannot hold
        them), non-finite poses, timestamps or max range, or a PARAM name/value with whitespace.
    """
    path = Path(path)
    count = 0
    with _open_text_out(path) as f:
        f.write("# CARMEN log written by pfslam: PARAM, ODOM and ROBOTLASER1 lines\n")
        for name, value in (params or {}).items():
            sv = str(value)
            if not str(name) or any(c.isspace() for c in str(name) + sv) or not sv:
                raise ValueError(
                    f"params: name and value must be non-empty without whitespace, got {name!r}: {sv!r}"
                )
            f.write(f"PARAM {name} {sv} 0.000000 pfslam 0.000000\n")
        for rec in records:
            if isinstance(rec, Odometry):
                p = np.asarray(rec.pose, dtype=np.float64)
                if p.shape != (3,):
                    raise ValueError(f"record {count}: Odometry.pose must have shape (3,), got {p.shape}")
                if not (np.all(np.isfinite(p)) and math.isfinite(rec.timestamp)):
                    raise ValueError(f"record {count}: Odometry pose and timestamp must be finite")
                ts = _f6(rec.timestamp)
                pose_s = f"{_f6(p[0])} {_f6(p[1])} {_f6(p[2])}"
                f.write(f"ODOM {pose_s} {_f6(rec.tv)} {_f6(rec.rv)} 0 {ts} pfslam {ts}\n")
            elif isinstance(rec, LaserScan):
                f.write(_robotlaser_line(rec, count))
            else:
                raise ValueError(f"record {count}: expected LaserScan or Odometry, got {type(rec).__name__}")
            count += 1
    return count


def _robotlaser_line(scan: LaserScan, index: int) -> str:
    n = scan.n_beams
    a = np.asarray(scan.angles, dtype=np.float64)
    start = float(a[0]) if n else 0.0
    res = float((a[-1] - a[0]) / (n - 1)) if n > 1 else 0.0
    if n > 2 and not np.allclose(a, start + res * np.arange(n), rtol=0.0, atol=1e-9):
        raise ValueError(f"record {index}: ROBOTLASER1 needs evenly spaced angles; this scan's are not")
    mr = float(scan.max_range)
    if not (math.isfinite(mr) and mr > 0 and math.isfinite(start) and math.isfinite(res)):
        raise ValueError(f"record {index}: max_range must be positive and the angles finite")
    if not (np.all(np.isfinite(scan.laser_pose)) and np.all(np.isfinite(scan.odom_pose))):
        raise ValueError(f"record {index}: LaserScan poses must be finite")
    if not math.isfinite(scan.timestamp):
        raise ValueError(f"record {index}: LaserScan timestamp must be finite")
    r = np.where(np.isfinite(scan.ranges), scan.ranges, mr)
    lp, op = scan.laser_pose, scan.odom_pose
    ts = _f6(scan.timestamp)
    parts = [
        "ROBOTLASER1 0",
        f"{start:.17g}",
        f"{res * max(n - 1, 0):.17g}",
        f"{res:.17g}",
        _f6(mr),
        "0.010000 0",
        str(n),
        " ".join(f"{v:.4f}" for v in r.tolist()),
        "0",
        " ".join(_f6(v) for v in (*lp.tolist(), *op.tolist())),
        "0.000000 0.000000 0.000000 0.000000 0.000000",
        f"{ts} pfslam {ts}",
    ]
    if n == 0:
        del parts[7]
    return " ".join(parts) + "\n"
