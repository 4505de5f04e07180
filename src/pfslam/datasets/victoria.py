"""Victoria Park (Sydney) dataset: the original ASCII release, read straight from its zip.

Guivant & Nebot, "Optimization of the simultaneous localization and map-building algorithm for
real-time implementation", IEEE Trans. Robotics and Automation 17(3), 2001.  A utility car drives
among trees with a SICK laser, wheel-encoder speed and steering angle ("dead reckoning"), and an
unreliable GPS.  ``victoria_park_ascii.zip`` holds:

* ``LASER.txt``  one tab-separated stream with no line breaks, 362 values per scan: the time and 361
  ranges [m], 0.5° apart over 180° (beam k at ``-90° + 0.5° k`` from the laser's x axis, which points
  forward).  Readings above 80 m (the release writes 81.91, sometimes 81.83 or 81.87) are "no
  reflection" per ``info.txt``.  7230 scans.  Read in chunks (:func:`iter_victoria_laser`).
* ``DRS.txt``    time, speed [m/s] (of the rear-left wheel encoder), steering angle [rad].
* ``GPS.txt``    time, then the GPS position in metres, relative to the first fix: column 2 is the
  latitude (northing) and column 3 the longitude (easting) -- ``Documentation.txt`` orders them
  Lat, Lon and ``info.txt`` names them ``La_m``/``Lo_m``; matched against ``aa3_gpsx.mat``.
* ``Sensors_manager.txt`` time, sensor (1 GPS, 2 DRS, 3 laser), 1-based index into that sensor's
  file: the order of all events.

**Time unit.** Every time in the ASCII files is in *seconds* from the start of the run (0 to 1545 s).
The MATLAB copies (``aa3_dr.mat``, ``aa3_gpsx.mat``) keep *milliseconds* of another clock: ASCII time =
(MAT time − 20967 ms) / 1000 for both DRS and GPS.

The vehicle model (Guivant & Nebot 2001, sec. II) is in :class:`VictoriaVehicle`.  The g2o graphs of
the same run (``g2o/victoriaPark-{full,noassoc}.g2o``) are read with :func:`read_victoria_graph`.
"""

from __future__ import annotations

import os
import re
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.g2o import PoseGraph, _short, read_g2o

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "VictoriaDRS",
    "VictoriaEvents",
    "VictoriaGPS",
    "VictoriaLaser",
    "VictoriaPark",
    "VictoriaSensor",
    "VictoriaVehicle",
    "iter_victoria_laser",
    "read_victoria_drs",
    "read_victoria_events",
    "read_victoria_gps",
    "read_victoria_graph",
    "read_victoria_info",
    "read_victoria_laser",
    "read_victoria_park",
]

N_BEAMS = 361
_ZIP_REL = Path("ascii-original") / "victoria_park_ascii.zip"


class VictoriaSensor(IntEnum):
    """Sensor codes of ``Sensors_manager.txt``."""

    GPS = 1
    DRS = 2
    LASER = 3


@dataclass(frozen=True, slots=True)
class VictoriaVehicle:
    """Vehicle geometry of ``info.txt`` (Guivant & Nebot 2001, sec. II, fig. 2), metres.

    Attributes
    ----------
    a : float
        Forward offset of the laser from the rear axle centre (0.95 m).
    b : float
        Lateral offset (to the left) of the laser from the rear axle centre (0.5 m).
    H : float
        Lateral offset of the wheel encoder (rear-left wheel) from the rear axle centre (0.76 m).
    L : float
        Wheelbase (2.83 m).
    """

    a: float = 0.95
    b: float = 0.5
    H: float = 0.76
    L: float = 2.83

    @property
    def laser_offset(self) -> Array:
        """Laser pose ``(L + a, b, 0)`` ``(3,)`` in the frame of the rear axle centre.

        ``a`` is measured forward from the *front* axle (the laser sits on the front bumper): with
        ``(a, b)`` from the rear axle the GPS error of a landmark-SLAM run is about 37 m, with
        ``(L + a, b) = (3.78, 0.5)`` about 2.2 m (benchmarks/landmark_experiments.py); 3.78 m is also the
        forward offset used by the usual Victoria Park EKF models."""
        return np.array([self.L + self.a, self.b, 0.0])

    def center_speed(self, speed: Array, steering: Array) -> Array:
        """Speed of the rear axle centre from the encoder speed: ``v_c = v_e / (1 - tan(α) H / L)``.

        Parameters
        ----------
        speed, steering : array_like, same shape
            Encoder speed [m/s] and steering angle α [rad] (``DRS.txt``).

        Returns
        -------
        ndarray, same shape
        """
        v = np.asarray(speed, dtype=np.float64)
        alpha = np.asarray(steering, dtype=np.float64)
        if v.shape != alpha.shape:
            raise ValueError(f"speed {v.shape} and steering {alpha.shape} must have the same shape")
        return v / (1.0 - np.tan(alpha) * self.H / self.L)


@dataclass(frozen=True, slots=True)
class VictoriaLaser:
    """Laser scans.

    Attributes
    ----------
    time : ndarray, shape (S,)
        Seconds from the start.
    ranges : ndarray, shape (S, 361)
        Metres; ``>= max_range`` means no return.
    """

    time: Array
    ranges: Array
    max_range: float = 80.0

    def __post_init__(self) -> None:
        if self.time.ndim != 1 or self.ranges.shape != (self.time.shape[0], N_BEAMS):
            raise ValueError(f"VictoriaLaser: expected time (S,), ranges (S, 361); got {self.ranges.shape}")

    @property
    def angles(self) -> Array:
        """Beam angles ``(361,)`` in the laser frame: ``-pi/2 .. pi/2`` in 0.5° steps."""
        return np.deg2rad(-90.0 + 0.5 * np.arange(N_BEAMS))

    @property
    def no_return(self) -> NDArray[np.bool_]:
        """``(S, 361)`` True where the laser saw nothing (range >= :attr:`max_range`)."""
        return self.ranges >= self.max_range

    def __len__(self) -> int:
        return int(self.time.shape[0])


@dataclass(frozen=True, slots=True)
class VictoriaDRS:
    """Dead reckoning: ``time (D,)`` [s], encoder ``speed (D,)`` [m/s], ``steering (D,)`` [rad]."""

    time: Array
    speed: Array
    steering: Array


@dataclass(frozen=True, slots=True)
class VictoriaGPS:
    """GPS fixes: ``time (G,)`` [s]; ``latitude``, ``longitude`` ``(G,)`` metres from the first fix."""

    time: Array
    latitude: Array
    longitude: Array

    @property
    def xy(self) -> Array:
        """``(G, 2)`` positions ``(east, north) = (longitude, latitude)`` [m]."""
        return np.stack([self.longitude, self.latitude], axis=-1)


@dataclass(frozen=True, slots=True)
class VictoriaEvents:
    """The order of sensor events: ``time (N,)``, ``sensor (N,)`` (:class:`VictoriaSensor` codes) and
    ``index (N,)``, the 0-based row of that event in its sensor's arrays."""

    time: Array
    sensor: IntArray
    index: IntArray


@dataclass(frozen=True, slots=True)
class VictoriaPark:
    """The whole ASCII release plus the vehicle geometry."""

    laser: VictoriaLaser
    drs: VictoriaDRS
    gps: VictoriaGPS
    events: VictoriaEvents
    vehicle: VictoriaVehicle


# ----------------------------------------------------------------------------------------------


def _zip_path(source: str | os.PathLike) -> Path:
    p = Path(source)
    if p.is_dir():
        for cand in (p / _ZIP_REL, p / _ZIP_REL.name):
            if cand.exists():
                return cand
        raise FileNotFoundError(f"Victoria Park: no {_ZIP_REL} in {p}")
    if not p.exists():
        raise FileNotFoundError(f"Victoria Park: {p} not found")
    return p


def _member(zf: zipfile.ZipFile, name: str, zpath: Path) -> str:
    """The member called ``name`` (any case, any folder inside the zip)."""
    for info in zf.infolist():
        if Path(info.filename).name.lower() == name.lower():
            return info.filename
    raise FileNotFoundError(f"Victoria Park: {name} not in {zpath}")


def iter_victoria_laser(
    source: str | os.PathLike, *, chunk_scans: int = 1000
) -> Iterator[tuple[Array, Array]]:
    """Stream ``LASER.txt`` from the zip in blocks of scans, without extracting it.

    Parameters
    ----------
    source : str or PathLike
        ``victoria_park_ascii.zip`` or the ``victoria-park`` folder.
    chunk_scans : int
        Scans per block (the last block may be shorter).

    Yields
    ------
    time : ndarray, shape (k,)
    ranges : ndarray, shape (k, 361)

    Raises
    ------
    DataFormatError
        If a value is not a number or the stream does not end on a whole scan.  The stream has no
        line breaks, so the error names line 1 and says which scan.
    """
    if chunk_scans < 1:
        raise ValueError(f"chunk_scans must be >= 1, got {chunk_scans}")
    zpath = _zip_path(source)
    width = N_BEAMS + 1
    label = f"{zpath}:LASER.txt"
    try:
        with zipfile.ZipFile(zpath) as zf, zf.open(_member(zf, "LASER.txt", zpath)) as f:
            tail = b""
            pending = np.zeros(0)
            n_done = 0
            block = chunk_scans * width * 8  # ~6 bytes per value: a block holds > chunk_scans scans
            while True:
                data = f.read(block)
                last = not data
                buf = tail + data
                if not last:
                    cut = max(buf.rfind(b"\t"), buf.rfind(b"\n"), buf.rfind(b"\r"), buf.rfind(b" "))
                    if cut < 0:
                        tail = buf
                        continue
                    buf, tail = buf[:cut], buf[cut + 1 :]
                else:
                    tail = b""
                toks = buf.split()
                try:
                    vals = np.array(toks, dtype=np.float64)
                except ValueError:
                    i = next(i for i, t in enumerate(toks) if not _is_float(t))
                    scan = n_done + (pending.size + i) // width + 1
                    found = _short(toks[i].decode("latin-1"))
                    raise DataFormatError(label, 1, f"numbers (scan {scan})", found) from None
                if not np.all(np.isfinite(vals)):
                    i = int(np.flatnonzero(~np.isfinite(vals))[0])
                    scan = n_done + (pending.size + i) // width + 1
                    found = toks[i].decode("latin-1")
                    raise DataFormatError(label, 1, f"finite numbers (scan {scan})", found)
                pending = np.concatenate([pending, vals])
                k = pending.size // width
                while k >= chunk_scans or (last and k > 0):
                    m = min(k, chunk_scans)
                    rows = pending[: m * width].reshape(m, width)
                    pending = pending[m * width :]
                    n_done += m
                    k -= m
                    yield rows[:, 0].copy(), rows[:, 1:].copy()
                if last:
                    if pending.size:
                        raise DataFormatError(
                            label,
                            1,
                            f"a whole number of scans of {width} values",
                            f"{pending.size} values after scan {n_done}",
                        )
                    return
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise DataFormatError(zpath, 0, "a readable zip archive", str(exc)) from exc


def _is_float(tok: bytes) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def read_victoria_laser(source: str | os.PathLike) -> VictoriaLaser:
    """All laser scans: :class:`VictoriaLaser` with ``time (S,)`` and ``ranges (S, 361)``."""
    times, ranges = [], []
    for t, r in iter_victoria_laser(source):
        times.append(t)
        ranges.append(r)
    if not times:
        return VictoriaLaser(np.zeros(0), np.zeros((0, N_BEAMS)))
    return VictoriaLaser(np.concatenate(times), np.concatenate(ranges))


def _read_member_table(source: str | os.PathLike, name: str, ncols: int, what: str) -> Array:
    zpath = _zip_path(source)
    label = f"{zpath}:{name}"
    try:
        with zipfile.ZipFile(zpath) as zf:
            raw = zf.read(_member(zf, name, zpath))
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise DataFormatError(zpath, 0, "a readable zip archive", str(exc)) from exc
    try:
        a = np.array(raw.split(), dtype=np.float64)
        ok = a.size % ncols == 0 and bool(np.all(np.isfinite(a)))
    except ValueError:
        ok = False
    if ok:
        return a.reshape(-1, ncols)
    text = raw.decode("latin-1")
    for n, line in enumerate(text.splitlines(), start=1):
        toks = line.split()
        if not toks:
            continue
        if len(toks) != ncols:
            raise DataFormatError(label, n, f"{ncols} columns ({what})", _short(line))
        if not all(_is_float(t.encode()) and np.isfinite(float(t)) for t in toks):
            raise DataFormatError(label, n, f"finite numbers ({what})", _short(line))
    raise DataFormatError(label, 0, what, "unreadable table")  # pragma: no cover


def read_victoria_drs(source: str | os.PathLike) -> VictoriaDRS:
    """``DRS.txt``: time [s], encoder speed [m/s], steering [rad]."""
    a = _read_member_table(source, "DRS.txt", 3, "time speed steering")
    return VictoriaDRS(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy())


def read_victoria_gps(source: str | os.PathLike) -> VictoriaGPS:
    """``GPS.txt``: time [s], latitude and longitude in metres from the first fix."""
    a = _read_member_table(source, "GPS.txt", 3, "time lat_m lon_m")
    return VictoriaGPS(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy())


def read_victoria_events(source: str | os.PathLike) -> VictoriaEvents:
    """``Sensors_manager.txt``: the event order, indices made 0-based."""
    name = "Sensors_manager.txt"
    a = _read_member_table(source, name, 3, "time sensor index")
    sensor = a[:, 1]
    index = a[:, 2]
    bad = ~np.isin(sensor, [1, 2, 3]) | (index < 1) | (index != np.round(index)) | (index > 2**53)
    if np.any(bad):
        n = int(np.flatnonzero(bad)[0])
        raise DataFormatError(
            f"{_zip_path(source)}:{name}", n + 1, "sensor 1, 2 or 3 and an index >= 1", a[n].tolist()
        )
    return VictoriaEvents(a[:, 0].copy(), sensor.astype(np.int64), index.astype(np.int64) - 1)


def read_victoria_info(path: str | os.PathLike) -> VictoriaVehicle:
    """The car parameters ``a``, ``b``, ``H``, ``L`` from ``info.txt`` (lines like ``a  : 0.95 m``)."""
    found: dict[str, float] = {}
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    for line in text.splitlines():
        m = re.match(r"\s*([abHL])\s*:\s*([-+0-9.eE]+)\s*m\b", line)
        if m:
            found[m.group(1)] = float(m.group(2))
    missing = [k for k in "abHL" if k not in found]
    if missing:
        raise DataFormatError(path, 0, "car parameters a, b, H, L as 'a : 0.95 m'", f"none for {missing}")
    return VictoriaVehicle(**found)


def read_victoria_park(source: str | os.PathLike) -> VictoriaPark:
    """Laser, dead reckoning, GPS and event order of the ASCII release, plus the vehicle.

    Parameters
    ----------
    source : str or PathLike
        ``victoria_park_ascii.zip`` or the ``victoria-park`` folder.  When a folder holding
        ``info.txt`` is given, the vehicle parameters are read from it; otherwise the defaults of
        :class:`VictoriaVehicle` (the same numbers) are used.
    """
    p = Path(source)
    info = p / "info.txt" if p.is_dir() else None
    vehicle = read_victoria_info(info) if info is not None and info.exists() else VictoriaVehicle()
    return VictoriaPark(
        laser=read_victoria_laser(source),
        drs=read_victoria_drs(source),
        gps=read_victoria_gps(source),
        events=read_victoria_events(source),
        vehicle=vehicle,
    )


def read_victoria_graph(folder: str | os.PathLike, which: str = "full") -> PoseGraph:
    """One of the g2o pose-landmark graphs of the run: ``which`` = ``"full"`` or ``"noassoc"``.

    ``full`` has ``VERTEX_XY`` landmarks and ``EDGE_SE2_XY`` edges (data association given);
    ``noassoc`` keeps the landmark sightings as ``DATA_FEATURE_POINTXY`` records, which
    :func:`~pfslam.datasets.g2o.read_g2o` counts in ``skipped``.  Their information entries are the
    numbers of iSAM's ``victoriaPark.txt`` square-root information written as information.
    """
    if which not in ("full", "noassoc"):
        raise ValueError(f"which: expected 'full' or 'noassoc', got {which!r}")
    p = Path(folder)
    for cand in (p / "g2o" / f"victoriaPark-{which}.g2o", p / f"victoriaPark-{which}.g2o"):
        for c in (cand, cand.with_name(cand.name + ".gz")):
            if c.exists():
                return read_g2o(c, format="g2o")
    raise FileNotFoundError(f"Victoria Park: no g2o/victoriaPark-{which}.g2o[.gz] in {p}")
