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
    the two poses as for FLASER.  ``ROBOTLASER2`` (the rear laser) is read the same way: like RLASER
    and RAWLASER2 it is a scan of its own, told apart by its pose and offset.
``RAWLASER1..4 type start fov res max_range accuracy remission_mode n r1..rn m e1..em ipc_ts host lts``
    No pose in the message: ``odom_pose`` is the last ODOM pose read, ``laser_pose = odom_pose ⊕
    laser_offset``.  ``laser_offset`` is the laser's mount from the PARAMs, ``(robot_frontlaser_offset,
    robot_frontlaser_side_offset, robot_frontlaser_angular_offset)`` for RAWLASER1 and the
    ``robot_rearlaser_*`` ones for RAWLASER2 (missing entries 0; CARMEN gives a rear-facing laser an
    angular offset of pi), zero for RAWLASER3/4 and when none of the three is given.  A RAWLASER scan
    **before the first ODOM line** has no pose: it is skipped, counted in
    ``ReadStats.scans_without_pose``, with one :class:`DataFormatWarning` per file (a streaming reader
    cannot know the first pose yet, and the zero pose would be a wrong one).
    **Duplicates**: when a log holds ROBOTLASER1 or FLASER lines, its RAWLASER1 lines are the same
    front-laser scans again (CARMEN's logger writes both); the scans with poses are read and the
    RAWLASER1 lines skipped, counted in ``ReadStats.duplicate_scans``, with one warning (the same for
    ROBOTLASER2/RLASER and RAWLASER2).  Which kinds a log holds is decided from its first 5000 lines;
    a ROBOTLASER1/FLASER line appearing only later switches the RAWLASER1 lines off from there (warned).
``ODOM x y theta tv rv accel ipc_ts host logger_ts``
    -> :class:`pfslam.types.Odometry`.
``PARAM name value [ipc_ts host logger_ts]``
    Collected into the ``params`` dict (values as the text in the file); a PARAM applies to the
    messages after it.  Entries already in a caller's ``params`` act as defaults.
``# ...`` and blank lines are skipped (``ReadStats.comments``).  Any other message name (an
identifier such as ``NEFF``, ``SYNC``, ``TRUEPOS``) is skipped and counted in ``ReadStats.unknown``
and ``ReadStats.unknown_types``.  Laser messages among them (``REMISSIONFLASER``, ``LASER3``, ...: a
name containing ``LASER``) are also counted in ``ReadStats.unused_laser_types`` and, at the end of the
file, reported by one :class:`DataFormatWarning` per type (count, file, first line), so that a log whose
scans are all of such a type does not just come out empty; :meth:`ReadStats.no_scans_message` says so
too.  The timestamp of every record is the **IPC timestamp**.  The host
name and the logger timestamp are optional (a line may end right after the IPC timestamp).

Bad input (each case is tested in ``tests/datasets/test_carmen.py``)
--------------------------------------------------------------------
* **Malformed line** (wrong field count, a field that is not a number, a non-finite pose or timestamp,
  a negative beam count, a first token that is not a message name, a non-positive maximum range; a
  ROBOTLASER angular resolution that is not positive for 2 or more beams, or a field of view that is
  not ``(n - 1)`` to ``n`` times it within :data:`FOV_TOLERANCE`):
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
* **Truncated or corrupt gzip** (cut short, corrupt deflate data, bad CRC): the records of every
  complete line decoded before the damage have already been yielded (to the byte, what the deflate data
  gives before zlib detects the damage); then :class:`DataFormatError` is raised at the last complete
  line (``found`` is the incomplete tail).  With ``skip_bad_lines=True`` the stream ends there instead, with
  ``ReadStats.truncated = True``, one more bad line counted and a :class:`DataFormatWarning`.
* **Undecodable bytes** are read as U+FFFD, so they are harmless in comments and unknown messages
  and a malformed field elsewhere.  A UTF-8 byte-order mark at the start of the file is dropped.
* **Line endings**: ``\n``, ``\r\n`` and old Mac ``\r`` all end a line (:func:`iter_lines`).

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
_ROBOTLASERS = {"ROBOTLASER1", "ROBOTLASER2"}
_SIDE = {
    "FLASER": "front", "ROBOTLASER1": "front", "RAWLASER1": "front",
    "RLASER": "rear", "ROBOTLASER2": "rear", "RAWLASER2": "rear",
}  # fmt: skip
_WITH_POSE = {"front": ("ROBOTLASER1", "FLASER"), "rear": ("ROBOTLASER2", "RLASER")}
_MOUNT_PARAMS = tuple(
    f"robot_{side}laser{s}offset" for side in ("front", "rear") for s in ("_", "_side_", "_angular_")
)  # the laser's pose in the robot frame: x, y, theta
_HEAD_LINES = 5000  # lines looked at first to see which laser messages a log holds
READ_LASER_TYPES = "FLASER, RLASER, ROBOTLASER1, ROBOTLASER2 and RAWLASER1-4"
"""The laser message types :func:`iter_carmen` reads (for messages)."""
_BOM = b"\xef\xbb\xbf"
_EOL = re.compile(rb"\r\n|\r|\n")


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
        Scans that had no pose and were skipped: CARMEN RAWLASER lines before the first ODOM line
        (:func:`iter_carmen`, with one :class:`DataFormatWarning`).  The DP-SLAM reader counts here the
        Laser lines before the first Odometry line, which it keeps at the zero pose.
    unused_laser_types : dict of str to int
        Laser messages of types the reader does not read (``REMISSIONFLASER``, ``LASER3``, ...: any
        skipped message name containing ``LASER``), by type; they are in ``unknown_types`` too.  A
        :class:`DataFormatWarning` per type gives the count and the file at the end of the file.
    duplicate_scans : dict of str to int
        RAWLASER1 (RAWLASER2) lines skipped because the log also holds the same laser's scans with
        poses, ROBOTLASER1 or FLASER (ROBOTLASER2 or RLASER), by type.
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
    unused_laser_types: dict[str, int] = field(default_factory=dict)
    duplicate_scans: dict[str, int] = field(default_factory=dict)
    truncated: bool = False

    def _bad(self, exc: DataFormatError) -> None:
        self.bad_lines += 1
        if len(self.bad_line_numbers) < _MAX_KEPT_LINE_NUMBERS:
            self.bad_line_numbers.append(exc.line)
        if len(self.errors) < _MAX_KEPT_ERRORS:
            self.errors.append(exc)

    def no_scans_message(self, path: str | Path) -> str:
        """What to tell the user when a log gave no scan: ``"no laser scans found in F"``, followed by
        the laser lines it holds that are not read and the scans that were skipped, if any."""
        msg = f"no laser scans found in {path}"
        unused = sorted(self.unused_laser_types.items())
        if unused:
            held = ", ".join(f"{n} {kind} line{'s' if n != 1 else ''}" for kind, n in unused)
            verb = "are" if len(unused) > 1 or unused[0][1] != 1 else "is"
            msg += f"; it holds {held}, which {verb} not read: pfslam reads {READ_LASER_TYPES}"
        if self.scans_without_pose:
            msg += f"; {self.scans_without_pose} RAWLASER scans before the first ODOM line were skipped"
        if self.bad_lines:
            msg += f"; {self.bad_lines} malformed lines were skipped"
        return msg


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


class _GzipBroken(Exception):
    """Internal: the gzip stream ends in damage (after everything decodable has been yielded)."""


class _Gunzip:
    """Incremental gzip decoder over one or more members, zero padding between members allowed."""

    def __init__(self) -> None:
        self.d = zlib.decompressobj(wbits=31)
        self.between = False  # after a complete member, before the next one starts

    def copy(self) -> _Gunzip:
        c = _Gunzip.__new__(_Gunzip)
        c.d = self.d.copy()
        c.between = self.between
        return c

    def feed(self, data: bytes) -> list[bytes]:
        out = []
        while data:
            if self.between:
                data = data.lstrip(b"\0")
                if not data:
                    break
                self.d = zlib.decompressobj(wbits=31)
                self.between = False
            chunk = self.d.decompress(data)
            if chunk:
                out.append(chunk)
            if not self.d.eof:
                break
            data = self.d.unused_data
            self.between = True
        return out

    @property
    def complete(self) -> bool:
        return self.between


def _gunzip_chunks(raw: io.BufferedReader) -> Iterator[bytes]:
    """The decompressed bytes of a gzip file, chunk by chunk.  At damage (corrupt deflate data, a bad
    CRC or length, a truncated stream) everything decodable before it is yielded, to the byte, and then
    :class:`_GzipBroken` is raised with the reason."""
    z = _Gunzip()
    while True:
        data = raw.read(_CHUNK)
        if not data:
            break
        saved = z.copy()
        try:
            out = z.feed(data)
        except zlib.error as exc:
            # redo this chunk one byte at a time from the saved state to keep every decodable byte
            z = saved
            for k in range(len(data)):
                try:
                    part = z.feed(data[k : k + 1])
                except zlib.error:
                    break
                yield from part
            raise _GzipBroken(f"corrupt gzip data: {exc}") from None
        yield from out
    if not z.complete:
        raise _GzipBroken("the gzip stream ends before its end-of-stream marker (truncated file)")


def _plain_chunks(raw: io.BufferedReader) -> Iterator[bytes]:
    while True:
        data = raw.read(_CHUNK)
        if not data:
            return
        yield data


def iter_lines(path: str | Path, *, encoding: str = "ascii") -> Iterator[tuple[int, str]]:
    """Stream the lines of a text file, gzip or plain (detected by magic bytes).

    Yields ``(line_number, text)`` with 1-based numbers and the line ending removed.  ``\\n``,
    ``\\r\\n`` and a lone ``\\r`` (old Mac files) all end a line.  A UTF-8 byte-order mark at the start
    of the file is dropped.  Bytes that do not decode (``encoding``, default ASCII) are read as U+FFFD.
    A final line without a line ending is yielded too -- except in a damaged gzip stream (corrupt data,
    bad CRC, truncated): there every complete line decodable before the damage is yielded (as much as
    ``zcat`` recovers), then :class:`DataFormatError` is raised naming the last complete line, with the
    incomplete tail as ``found``.  Reads 64 KiB at a time.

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
        chunks = _gunzip_chunks(raw) if gz else _plain_chunks(raw)
        buf = b""
        lineno = 0
        at_start = True
        try:
            for chunk in chunks:
                buf += chunk
                if at_start:
                    if len(buf) < len(_BOM) and _BOM.startswith(buf):
                        continue
                    if buf.startswith(_BOM):
                        buf = buf[len(_BOM) :]
                    at_start = False
                if b"\n" not in chunk and b"\r" not in chunk:
                    continue
                parts, buf = _split_lines(buf, final=False)
                for part in parts:
                    lineno += 1
                    yield lineno, part.decode(encoding, errors="replace")
        except _GzipBroken as exc:
            tail = buf.decode(encoding, errors="replace")
            if len(tail) > 60:
                tail = tail[:60] + "..."
            raise DataFormatError(
                path, lineno, f"a complete gzip stream after this line ({exc})", tail or "<end of data>"
            ) from None
        if at_start and buf.startswith(_BOM):
            buf = buf[len(_BOM) :]
        parts, rest = _split_lines(buf, final=True)
        if rest:
            parts.append(rest)
        for part in parts:
            lineno += 1
            yield lineno, part.decode(encoding, errors="replace")


def _split_lines(buf: bytes, *, final: bool) -> tuple[list[bytes], bytes]:
    """Complete lines of ``buf`` and the rest.  A ``\\r`` at the very end is kept back unless ``final``
    (it may be the first half of ``\\r\\n``)."""
    keep = b""
    if not final and buf.endswith(b"\r"):
        buf, keep = buf[:-1], b"\r"
    if b"\r" in buf:
        parts = _EOL.split(buf)
    else:
        parts = buf.split(b"\n")
    return parts, parts.pop() + keep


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


FOV_TOLERANCE = 1e-3
"""Slack (rad, plus 1e-6 per beam for the 6-decimal rounding of the resolution) of the ROBOTLASER
field-of-view check."""


def _check_beam_geometry(kind: str, n: int, fov: float, res: float, fov_tok: str, res_tok: str) -> None:
    """ROBOTLASER: a positive resolution for 2 or more beams, and a field of view that fits the beams:
    between ``(n - 1) * res`` (CARMEN's and pfslam's writers) and ``n * res`` (e.g. Killian: 180 beams,
    1 deg, fov pi), give or take :data:`FOV_TOLERANCE`."""
    if n >= 2 and not res > 0:
        raise _Bad(f"a positive angular resolution for {kind} with {n} readings", res_tok)
    if n == 1 and not res >= 0:
        raise _Bad(f"a non-negative angular resolution for {kind} with 1 reading", res_tok)
    if n >= 1:
        lo, hi = (n - 1) * res, n * res
        tol = FOV_TOLERANCE + 1e-6 * n
        if not lo - tol <= fov <= hi + tol:
            raise _Bad(
                f"a field of view of {n - 1} to {n} x the angular resolution {res_tok} "
                f"({lo:.6f} to {hi:.6f} rad) for {kind} with {n} readings",
                fov_tok,
            )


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
        front_max = _param_float(params, "robot_front_laser_max", positive=True)
        rear_max = _param_float(params, "robot_rear_laser_max", positive=True)
        mount = {name: _param_float(params, name, positive=False) for name in _MOUNT_PARAMS}
    except _Bad as exc:
        raise ValueError(f"params: expected {exc.expected}, found {exc.found!r}") from None

    angles = _AngleCache()
    last_odom = None
    last_scan_t = -math.inf
    last_odom_t = -math.inf
    last_beams = -1
    warned_beams = False
    warned_time = False
    warned_no_pose = False
    # lasers whose scans come with poses (ROBOTLASER1/FLASER, ROBOTLASER2/RLASER): their RAWLASER
    # lines are the same scans again and are skipped; decided from the head of the file (looked at
    # when the first RAWLASER line comes: most logs have none), then updated as such lines are read
    with_pose: set[str] = set()
    head_looked = False
    raw_read = {"front": 0, "rear": 0}
    duplicates: dict[str, int] = {}
    unused: dict[str, tuple[int, int]] = {}  # type -> (count, first line) in this file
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
                else:
                    mr = rear_max if rear_max is not None else DEFAULT_SICK_MAX_RANGE
                off = between(opose, lpose)
                parts = (ranges, ang, mr, lpose, opose, off, t)
            elif kind in _ROBOTLASERS:
                if len(toks) < 9:
                    raise _Bad(f"at least 9 fields for {kind}", f"{len(toks)} fields")
                start = _finite(toks[2], "start angle")
                fov = _finite(toks[3], "field of view")
                res = _finite(toks[4], "angular resolution")
                mr = _max_range(toks[5])
                n = _count(toks[8], "number of readings")
                if len(toks) < 10 + n:
                    raise _Bad(
                        f"at least {10 + n} fields for {kind} with {n} readings", f"{len(toks)} fields"
                    )
                _check_beam_geometry(kind, n, fov, res, toks[3], toks[4])
                m = _count(toks[9 + n], "number of remissions")
                i = 10 + n + m
                _check_len(toks, i + 12, i + 14, f"{kind} with {n} readings and {m} remissions")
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
                side = _SIDE.get(kind)
                if not head_looked:
                    head_looked = True
                    with_pose |= _sides_with_pose(path)
                if side in with_pose:
                    duplicates[kind] = duplicates.get(kind, 0) + 1
                    stats.duplicate_scans[kind] = stats.duplicate_scans.get(kind, 0) + 1
                    if duplicates[kind] == 1:
                        warnings.warn(
                            f"{path}:{lineno}: skipping the {kind} lines: the log holds the {side} laser's "
                            f"scans with poses as {' or '.join(_WITH_POSE[side])} lines too (the same "
                            "scans); skipped lines are counted in ReadStats.duplicate_scans",
                            DataFormatWarning,
                            stacklevel=2,
                        )
                    continue
                if last_odom is None:
                    stats.scans_without_pose += 1
                    if not warned_no_pose:
                        warned_no_pose = True
                        warnings.warn(
                            f"{path}:{lineno}: {kind} scan before the first ODOM line has no pose and is "
                            "skipped (further ones are counted in ReadStats.scans_without_pose)",
                            DataFormatWarning,
                            stacklevel=2,
                        )
                    continue
                opose = last_odom.copy()
                off = np.zeros(3)
                if side is not None:
                    vals = [mount[f"robot_{side}laser{s}offset"] for s in ("_", "_side_", "_angular_")]
                    if any(v is not None for v in vals):
                        off[:] = [v or 0.0 for v in vals]
                    raw_read[side] += 1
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
                yield Odometry(timestamp=t, pose=pose.copy(), tv=tv, rv=rv, line=lineno)
                continue
            elif kind == "PARAM":
                if len(toks) < 3:
                    raise _Bad("PARAM name value", text)
                name, value = toks[1], toks[2]
                trial = {name: value}
                if name in _MOUNT_PARAMS:
                    mount[name] = _param_float(trial, name, positive=False)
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
                if "LASER" in kind.upper():
                    stats.unused_laser_types[kind] = stats.unused_laser_types.get(kind, 0) + 1
                    count, first = unused.get(kind, (0, lineno))
                    unused[kind] = (count + 1, first)
                continue
            else:
                raise _Bad("a CARMEN message name or '#'", kind[:60])
        except _Bad as bad:
            exc = DataFormatError(path, lineno, bad.expected, bad.found)
            if not skip_bad_lines:
                raise exc from None
            stats._bad(exc)
            continue

        side = _SIDE.get(kind)
        if side is not None and not kind.startswith("RAW") and side not in with_pose:
            with_pose.add(side)  # from here on, this laser's RAWLASER lines are duplicates
            if raw_read[side]:
                raw = "RAWLASER1" if side == "front" else "RAWLASER2"
                warnings.warn(
                    f"{path}:{lineno}: the first {kind} line comes after {raw_read[side]} {raw} lines, "
                    f"which were read; the {raw} lines after it are skipped as duplicates (counted in "
                    "ReadStats.duplicate_scans)",
                    DataFormatWarning,
                    stacklevel=2,
                )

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

    for kind, (count, first) in unused.items():
        warnings.warn(
            f"{path}: {count} {kind} line{'s' if count != 1 else ''} (the first on line {first}) "
            f"skipped: {kind} messages are not read (pfslam reads {READ_LASER_TYPES}); counted in "
            "ReadStats.unused_laser_types",
            DataFormatWarning,
            stacklevel=2,
        )


def _sides_with_pose(path: Path) -> set[str]:
    """The lasers (``"front"``, ``"rear"``) whose scans come with poses (ROBOTLASER1/FLASER,
    ROBOTLASER2/RLASER) in the first :data:`_HEAD_LINES` lines (damage in the file ends the look)."""
    sides: set[str] = set()
    try:
        for lineno, text in iter_lines(path):
            if lineno > _HEAD_LINES:
                break
            kind = text.split(None, 1)[0] if text.strip() else ""
            if kind in _SIDE and not kind.startswith("RAW"):
                sides.add(_SIDE[kind])
    except DataFormatError:
        pass
    return sides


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
