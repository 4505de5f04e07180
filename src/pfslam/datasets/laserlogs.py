"""Any 2-D laser log by canonical name or path, as one stream of ``LaserScan`` / ``Odometry`` records.

:func:`open_laser_log` dispatches by format: CARMEN (:mod:`pfslam.datasets.carmen`: Killian, the
semi-real and the corrected logs, simulator output), the DP-SLAM log format and the Mines ParisTech
``.dat`` format (both read here).  The format comes from the registry entry when the name or path is a
known dataset, else from the data lines at the start of the file (:func:`detect_format`: the first
well-formed line of a format decides, so one broken line at the top does not).  Records are those
of ``pfslam.types`` with the conventions of ``docs/design.md``; bad input behaves as in
:mod:`pfslam.datasets.carmen` (``DataFormatError`` with file and line, ``skip_bad_lines``,
NaN/inf/negative ranges -> max range, counted in :class:`~pfslam.datasets.carmen.ReadStats`).

DP-SLAM logs (Eliazar & Parr, DP-SLAM 0.1.1 ``README``; Duke ``loop5``)
    Lines ``Odometry x y theta`` (m, m, rad; names matched without case, the README spells them
    ``ODOMETRY``/``LASER``) and ``Laser n r1..rn`` (m).  Geometry assumed, from that README: readings
    "start at -90 degrees, and occur at every 1 degree up to +90 degrees, with regard to the robot's
    facing angle", so 181 beams at ``-90 + i`` deg (other counts: the FLASER rule of
    :func:`~pfslam.datasets.carmen.flaser_angles_resolution`), laser at the robot pose (offset 0; the
    README's ``TURN_RADIUS`` is not given).  Max range :data:`DPSLAM_MAX_RANGE` = 8.183 m: ``loop5``'s
    SICK ran in its 8 m (mm) mode; its readings rise continuously to 8.178 m and then 6721 of them sit
    at 8.183-8.191 m, the "no return" codes.  There are no timestamps: the ``k``-th Odometry line and
    the ``k``-th Laser line (from 0) are stamped ``k`` seconds; a Laser line carries the pose of the
    latest Odometry line.
Mines ParisTech ``.dat`` (CoreSLAM, Steux & El Hamzaoui, ICARCV 2010; BreezySLAM ``examples/mines.py``)
    707 whitespace-separated fields per line, 0-based: 0 timestamp (us), 2 and 3 left and right wheel
    encoder counts, 24..705 the 682 URG-04LX ranges in mm; the last field is not a range and the other
    fields are not used.  Geometry from BreezySLAM (``sensors.py`` ``URG04LX``: 682 beams over 240 deg;
    ``c/coreslam.c``: beam ``i`` at ``-120 + i * 240/681`` deg): angles ``-120..+120`` deg, mm -> m.
    Readings below 20 mm (0 = no detection, 1..19 = URG error codes) are invalid -> max range, counted.
    Max range :data:`MINES_MAX_RANGE` = 5.6 m, the URG-04LX's largest reading (the logs reach 5.562 m;
    BreezySLAM draws no-detection rays 4 m long, a mapping choice).  Laser 0.145 m ahead of the robot
    centre (``MinesLaser``: ``offset_mm = 145``).  Odometry from the encoders with BreezySLAM's
    ``Rover`` constants (``mines.py``, ``vehicles.py``): wheel radius 77 mm, half axle 165 mm, and
    ``ticks * 180 / 2000`` wheel degrees combined as ``r (dphi_l + dphi_r)`` and ``(r / half_axle)
    (dphi_r - dphi_l)``, i.e. standard differential drive with :data:`MINES_TICKS_PER_REV` = 2000
    ticks per wheel turn.  The pose starts at zero on the first line and is integrated with the
    midpoint heading; Odometry precedes its scan, both stamped with the line's time.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pfslam.datasets import registry
from pfslam.datasets.carmen import ReadStats, flaser_angles_resolution, iter_carmen, iter_lines
from pfslam.datasets.errors import DataFormatError, DataFormatWarning
from pfslam.geometry.se2 import compose, wrap_angle
from pfslam.types import LaserScan, Odometry

__all__ = [
    "DPSLAM_MAX_RANGE",
    "MINES_HALF_AXLE",
    "MINES_LASER_OFFSET",
    "MINES_MAX_RANGE",
    "MINES_TICKS_PER_REV",
    "MINES_WHEEL_RADIUS",
    "SemiReal",
    "detect_format",
    "iter_dpslam",
    "iter_mines",
    "open_laser_log",
    "semi_real",
]

DPSLAM_MAX_RANGE = 8.183
"""Max range (m) of DP-SLAM logs (SICK 8 m mode; 8.183-8.191 m = no return)."""
MINES_MAX_RANGE = 5.6
"""Max range (m) of the Mines URG-04LX logs."""
MINES_MIN_VALID_MM = 20
MINES_WHEEL_RADIUS = 0.077
MINES_HALF_AXLE = 0.165
MINES_TICKS_PER_REV = 2000
MINES_LASER_OFFSET = (0.145, 0.0, 0.0)
MINES_FIELDS = 707
MINES_BEAMS = 682
MINES_FIRST_RANGE = 24
_CARMEN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def _check_max_range(max_range: float) -> float:
    if not (isinstance(max_range, (int, float)) and math.isfinite(max_range) and max_range > 0):
        raise ValueError(f"max_range: expected a positive finite number of metres, got {max_range!r}")
    return float(max_range)


def _fix_ranges(r: np.ndarray, mr: float, invalid: np.ndarray, stats: ReadStats) -> None:
    k = int(np.count_nonzero(invalid))
    if k:
        r[invalid] = mr
        stats.invalid_ranges += k
    stats.max_range_readings += int(np.count_nonzero(r >= mr))


def _lines_or_truncated(path: Path, skip_bad_lines: bool, stats: ReadStats) -> Iterator[tuple[int, str]]:
    lines = iter_lines(path)
    while True:
        try:
            item = next(lines)
        except StopIteration:
            return
        except DataFormatError as exc:
            if not skip_bad_lines:
                raise
            stats.truncated = True
            stats._bad(exc)
            warnings.warn(f"{exc} (stream ends here)", DataFormatWarning, stacklevel=3)
            return
        stats.lines += 1
        yield item


def iter_dpslam(
    path: str | Path,
    *,
    skip_bad_lines: bool = False,
    stats: ReadStats | None = None,
    max_range: float = DPSLAM_MAX_RANGE,
) -> Iterator[LaserScan | Odometry]:
    """Stream a DP-SLAM log (``Odometry x y theta`` / ``Laser n r1..rn`` lines; gzip or plain).

    Parameters
    ----------
    path : str or Path
    skip_bad_lines : bool
        Skip and count malformed lines instead of raising :class:`DataFormatError`.
    stats : ReadStats, optional
        Filled in place (``scans_without_pose`` counts Laser lines before any Odometry line).
    max_range : float
        Max range of the scans (default :data:`DPSLAM_MAX_RANGE`).

    Yields
    ------
    Odometry or LaserScan
        In file order; see the module docstring for geometry and timestamps.
    """
    mr = _check_max_range(max_range)
    stats = ReadStats() if stats is None else stats
    path = Path(path)
    pose = None
    n_odom = 0
    n_scan = 0
    last_beams = -1
    angle_cache: dict[int, np.ndarray] = {}
    for lineno, text in _lines_or_truncated(path, skip_bad_lines, stats):
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            stats.comments += 1
            continue
        kind = toks[0].lower()
        try:
            if kind == "odometry":
                if len(toks) != 4:
                    raise DataFormatError(
                        path, lineno, "4 fields 'Odometry x y theta'", f"{len(toks)} fields"
                    )
                vals = _finite_fields(path, lineno, toks[1:4], ("x", "y", "theta"))
                pose = np.array(vals)
                pose[2] = wrap_angle(pose[2])
                stats.odometry += 1
                yield Odometry(timestamp=float(n_odom), pose=pose.copy(), line=lineno)
                n_odom += 1
            elif kind == "laser":
                if len(toks) < 2:
                    raise DataFormatError(path, lineno, "'Laser n r1 .. rn'", text)
                try:
                    n = int(toks[1])
                except ValueError:
                    n = -1
                if n < 0:
                    raise DataFormatError(path, lineno, "a non-negative number of readings", toks[1])
                if len(toks) != n + 2:
                    raise DataFormatError(
                        path, lineno, f"{n + 2} fields for Laser with {n} readings", f"{len(toks)} fields"
                    )
                try:
                    r = np.array(toks[2:], dtype=np.float64)
                except ValueError:
                    bad = next((t for t in toks[2:] if not _is_float(t)), " ".join(toks[2:])[:60])
                    raise DataFormatError(path, lineno, "a number (range reading)", bad) from None
                if pose is None:
                    stats.scans_without_pose += 1
                    opose = np.zeros(3)
                else:
                    opose = pose.copy()
                ang = angle_cache.get(n)
                if ang is None:
                    ang = -math.pi / 2 + flaser_angles_resolution(n) * np.arange(n, dtype=np.float64)
                    ang.setflags(write=False)
                    angle_cache[n] = ang
                _fix_ranges(r, mr, ~(r >= 0.0) | (r == np.inf), stats)
                if last_beams >= 0 and n != last_beams:
                    stats.beam_count_changes += 1
                last_beams = n
                stats.scans += 1
                yield LaserScan(
                    timestamp=float(n_scan),
                    ranges=r,
                    angles=ang,
                    max_range=mr,
                    laser_pose=opose.copy(),
                    odom_pose=opose,
                    laser_offset=np.zeros(3),
                    line=lineno,
                )
                n_scan += 1
            elif toks[0].isidentifier():
                stats.unknown += 1
                stats.unknown_types[toks[0]] = stats.unknown_types.get(toks[0], 0) + 1
            else:
                raise DataFormatError(path, lineno, "'Odometry', 'Laser' or '#'", toks[0][:60])
        except DataFormatError as exc:
            if not skip_bad_lines:
                raise
            stats._bad(exc)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _is_int(tok: str) -> bool:
    try:
        int(tok)
    except ValueError:
        return False
    return True


def _finite_fields(path: Path, lineno: int, toks: list[str], names: tuple[str, ...]) -> list[float]:
    out = []
    for name, tok in zip(names, toks):
        try:
            v = float(tok)
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            raise DataFormatError(path, lineno, f"a finite number ({name})", tok)
        out.append(v)
    return out


def iter_mines(
    path: str | Path,
    *,
    skip_bad_lines: bool = False,
    stats: ReadStats | None = None,
    max_range: float = MINES_MAX_RANGE,
) -> Iterator[LaserScan | Odometry]:
    """Stream a Mines ParisTech ``.dat`` log (gzip or plain): per line an Odometry, then its LaserScan.

    Parameters
    ----------
    path : str or Path
    skip_bad_lines : bool
        Skip and count malformed lines instead of raising :class:`DataFormatError`.
    stats : ReadStats, optional
        Filled in place.
    max_range : float
        Max range of the scans (default :data:`MINES_MAX_RANGE`).

    Yields
    ------
    Odometry or LaserScan
        Odometry pose integrated from the wheel encoders (see the module docstring), ``tv``/``rv``
        from the increment over the time since the previous line (0 on the first).
    """
    mr = _check_max_range(max_range)
    stats = ReadStats() if stats is None else stats
    path = Path(path)
    angles = np.deg2rad(-120.0 + (240.0 / (MINES_BEAMS - 1)) * np.arange(MINES_BEAMS, dtype=np.float64))
    angles.setflags(write=False)
    offset = np.array(MINES_LASER_OFFSET)
    per_tick = 2.0 * math.pi * MINES_WHEEL_RADIUS / MINES_TICKS_PER_REV
    pose = np.zeros(3)
    prev = None  # (t, left, right)
    for lineno, text in _lines_or_truncated(path, skip_bad_lines, stats):
        toks = text.split()
        if not toks or toks[0].startswith("#"):
            stats.comments += 1
            continue
        try:
            if len(toks) != MINES_FIELDS:
                raise DataFormatError(
                    path, lineno, f"{MINES_FIELDS} fields (Mines .dat line)", f"{len(toks)} fields"
                )
            try:
                t_us = int(toks[0])
                left = int(toks[2])
                right = int(toks[3])
            except ValueError:
                bad = next((t for t in (toks[0], toks[2], toks[3]) if not _is_int(t)), toks[0])
                raise DataFormatError(path, lineno, "an integer (timestamp or encoder count)", bad) from None
            for v, tok in ((t_us, toks[0]), (left, toks[2]), (right, toks[3])):
                if abs(v) >= 2**53:
                    raise DataFormatError(path, lineno, "an integer of magnitude below 2**53", tok[:60])
            try:
                mm = np.array(toks[MINES_FIRST_RANGE : MINES_FIRST_RANGE + MINES_BEAMS], dtype=np.float64)
            except ValueError:
                seg = toks[MINES_FIRST_RANGE : MINES_FIRST_RANGE + MINES_BEAMS]
                bad = next((t for t in seg if not _is_float(t)), " ".join(seg)[:60])
                raise DataFormatError(path, lineno, "a number (range in mm)", bad) from None
        except DataFormatError as exc:
            if not skip_bad_lines:
                raise
            stats._bad(exc)
            continue
        t = t_us * 1e-6
        tv = rv = 0.0
        if prev is not None:
            dl = (left - prev[1]) * per_tick
            dr = (right - prev[2]) * per_tick
            ds = 0.5 * (dl + dr)
            dth = (dr - dl) / (2.0 * MINES_HALF_AXLE)
            mid = pose[2] + 0.5 * dth
            pose = np.array([pose[0] + ds * math.cos(mid), pose[1] + ds * math.sin(mid), 0.0])
            pose[2] = wrap_angle(mid + 0.5 * dth)
            dt = t - prev[0]
            if dt > 0:
                tv, rv = ds / dt, dth / dt
        prev = (t, left, right)
        stats.odometry += 1
        yield Odometry(timestamp=t, pose=pose.copy(), tv=tv, rv=rv, line=lineno)
        r = mm * 1e-3
        _fix_ranges(r, mr, ~(mm >= MINES_MIN_VALID_MM) | (mm == np.inf), stats)
        stats.scans += 1
        yield LaserScan(
            timestamp=t,
            ranges=r,
            angles=angles,
            max_range=mr,
            laser_pose=compose(pose, offset),
            odom_pose=pose.copy(),
            laser_offset=offset.copy(),
            line=lineno,
        )


_DETECT_LINES = 50


def detect_format(path: str | Path, *, skip_bad_lines: bool = False) -> str:
    """``"carmen"``, ``"dpslam"`` or ``"mines"`` from the data lines at the start of a file (gzip or plain).

    The first of the first :data:`_DETECT_LINES` data lines that is a *well-formed* line of one format
    decides: ``Odometry``/``Laser`` (any case) -> DP-SLAM; 707 fields starting with an integer -> Mines;
    a first token that is a message name -> CARMEN.  So one broken line at the top (a Mines line cut
    short) does not decide the format.  If no line decides, a file whose data lines start with a
    number is taken for Mines (its reader then names the line and the 707 fields it expected), anything
    else for CARMEN.

    Parameters
    ----------
    path : str or Path
    skip_bad_lines : bool
        As for the readers: a damaged gzip stream before the deciding line ends the look (the reader
        then reports the damage, or with ``skip_bad_lines`` warns and stops there) instead of raising.

    Raises
    ------
    DataFormatError
        A damaged gzip stream before any line decided (unless ``skip_bad_lines``).
    """
    numeric = False
    seen = 0
    try:
        for _, text in iter_lines(path):
            toks = text.split()
            if not toks or toks[0].startswith("#"):
                continue
            head = toks[0]
            if head.lower() in ("odometry", "laser"):
                return "dpslam"
            if head.isdigit():
                if len(toks) == MINES_FIELDS:
                    return "mines"
                numeric = True
            elif _CARMEN_NAME.match(head):
                return "carmen"
            seen += 1
            if seen >= _DETECT_LINES:
                break
    except DataFormatError:
        if not skip_bad_lines:
            raise
    return "mines" if numeric else "carmen"


def open_laser_log(
    name_or_path: str | Path, *, data: str | Path | None = None, **kw
) -> Iterator[LaserScan | Odometry]:
    """Open a laser log by canonical name (``"killian"``, ``"semi/intel"``, ``"mines1"``, ...) or path.

    Parameters
    ----------
    name_or_path : str or Path
        An existing file, or a registry name / alias.
    data : str or Path, optional
        Data root (:func:`pfslam.datasets.registry.data_root`).
    **kw
        Passed to the reader: ``skip_bad_lines``, ``stats``, ``max_range`` for every format; ``params``
        for CARMEN.  For a known dataset whose registry entry fixes the max range (ACES, Infinite
        Corridor: 50 m) that value is used unless ``max_range`` is given.

    Returns
    -------
    iterator of LaserScan or Odometry

    Raises
    ------
    DatasetNotFound
        Unknown name or missing data (raised here, before iteration starts).
    ValueError
        The name is a landmark or pose-graph dataset, or the path is a folder.
    """
    entry = None
    if not Path(name_or_path).exists():
        try:
            entry = registry.get(str(name_or_path))
        except KeyError:
            entry = None
    path = registry.resolve(name_or_path, data)
    if entry is None:
        entry = registry.entry_for_path(path)
    if entry is not None and entry.kind != "laser":
        raise ValueError(f"{name_or_path}: {entry.name!r} is a {entry.kind} dataset, not a laser log")
    if path.is_dir():
        raise ValueError(f"{path}: a folder, not a laser log file")
    fmt = (
        entry.format
        if entry is not None
        else detect_format(path, skip_bad_lines=kw.get("skip_bad_lines", False))
    )
    if fmt == "carmen":
        if entry is not None and entry.max_range is not None and kw.get("max_range") is None:
            kw["max_range"] = entry.max_range
        return iter_carmen(path, **kw)
    if kw.get("max_range", 0) is None:
        kw.pop("max_range")
    if "params" in kw:
        raise TypeError(f"{path}: 'params' is only read from CARMEN logs, this is a {fmt} log")
    if fmt == "dpslam":
        return iter_dpslam(path, **kw)
    if fmt == "mines":
        return iter_mines(path, **kw)
    raise ValueError(f"{path}: unknown laser log format {fmt!r}")  # pragma: no cover - registry formats


class SemiReal(NamedTuple):
    """Paths of a semi-real site: the raw-odometry log, the reference trajectory, the relations."""

    log: Path
    reference: Path
    relations: Path


def semi_real(site: str, data: str | Path | None = None) -> SemiReal:
    """The files of a semi-real site.

    Parameters
    ----------
    site : str
        ``intel``, ``aces``, ``fr079``, ``fr101``, ``fr-campus``, ``inf-corridor`` (or the file stems
        ``freiburg-079``, ..., or ``semi/<site>``).
    data : str or Path, optional
        Data root.

    Returns
    -------
    SemiReal
        ``(log, reference, relations)`` paths (``.clf.gz``, ``.reference.tum.gz``, ``.relations.gz``).

    Raises
    ------
    ValueError
        Unknown site.
    DatasetNotFound
        Missing files.
    """
    name = site if site.startswith("semi/") else f"semi/{site}"
    try:
        d = registry.get(name)
    except KeyError:
        raise ValueError(
            f"site: expected one of {', '.join(registry.SEMI_REAL_SITES)}, got {site!r}"
        ) from None
    p = registry.dataset_paths(d.name, data)
    return SemiReal(log=p["main"], reference=p["reference"], relations=p["relations"])
