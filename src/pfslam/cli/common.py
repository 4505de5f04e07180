"""Helpers shared by the CLI commands: output folder, summary.json, progress bars, common options."""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def add_common(p, *, out: bool = True, seed: bool = True) -> None:
    """Add ``--out``, ``--seed``, ``--quiet`` and ``--data`` to a subparser."""
    if out:
        p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    if seed:
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    p.add_argument(
        "--data", type=Path, default=None, help="data root (default: $PFSLAM_DATA or ../shared/datasets)"
    )


def parse_value(text: str) -> Any:
    """``"3"`` -> 3, ``"0.5"`` -> 0.5, ``"true"``/``"false"`` -> bool, ``"none"`` -> None, else the text."""
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low == "none":
        return None
    return text


def parse_assignments(
    items: list[str], *, option: str = "--set", error: type[Exception] = ValueError
) -> dict[str, Any]:
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}`` (values through :func:`parse_value`); an item
    without ``=`` raises ``error`` naming ``option``."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise error(f"{option}: expected NAME=VALUE, found {item!r}")
        k, v = item.split("=", 1)
        out[k] = parse_value(v)
    return out


def input_error(name: Any, exc: BaseException):
    """A :class:`pfslam.cli.main.InputError` for ``exc`` met while reading ``name``: its message,
    prefixed with ``name`` unless the message already names it (the readers' errors say
    ``FILE:LINE: ...``), an ``OSError`` by its reason (``x: Is a directory``)."""
    from .main import InputError

    name = str(name)
    if isinstance(exc, OSError) and exc.strerror:
        fn = getattr(exc, "filename", None)
        text = f"{fn}: {exc.strerror}" if fn is not None and str(fn) != name else exc.strerror
    else:
        text = str(exc)
    if text.startswith(f"{name}:") or text.startswith(f"{name} ") or text == name:
        return InputError(text)
    return InputError(f"{name}: {text}")


def open_log(name_or_path: Any, data=None, **kw):
    """:func:`pfslam.datasets.laserlogs.open_laser_log` with its errors as ``InputError`` (a missing file
    or dataset, a folder, a landmark dataset, a file that cannot be read or recognised)."""
    from pfslam.datasets.errors import DataFormatError, DatasetNotFound
    from pfslam.datasets.laserlogs import open_laser_log

    try:
        return open_laser_log(name_or_path, data=data, **kw)
    except DatasetNotFound as exc:
        raise input_error(name_or_path, exc) from exc
    except FileNotFoundError as exc:
        raise input_error(name_or_path, FileNotFoundError("no such file or dataset")) from exc
    except (DataFormatError, ValueError, OSError) as exc:
        raise input_error(name_or_path, exc) from exc


class StopAtBadLine:
    """Iterate a reader's records, stopping at the first malformed one instead of failing.

    A long run on a log whose last line was cut off keeps (and writes) what it computed before that
    line; :meth:`check` then raises the reader's error as an ``InputError`` saying that the outputs
    hold the records read before it.  The error is kept in :attr:`error` (None while none);
    :attr:`beams` counts the readings of the scans passed on (see :func:`require_beams`)."""

    def __init__(self, records) -> None:
        self.records = records
        self.error: BaseException | None = None
        self.beams = 0

    def __iter__(self):
        from pfslam.datasets.errors import DataFormatError
        from pfslam.types import LaserScan

        try:
            for r in self.records:
                if isinstance(r, LaserScan):
                    self.beams += len(r.ranges)
                yield r
        except DataFormatError as exc:
            self.error = exc

    def check(self, name: Any, written: str = "") -> None:
        """Raise the kept error (``written``: what the outputs hold, e.g. ``"the 291 scans before it"``)."""
        if self.error is None:
            return
        err = input_error(name, self.error)
        tail = f"; the outputs hold {written}" if written else ""
        raise type(err)(f"{err}{tail} (--skip-bad-lines reads on past malformed lines)") from self.error


def require_beams(name: Any, n_scans: int, n_beams: int) -> None:
    """``InputError`` when the ``n_scans`` scans read hold no reading at all (``n_beams == 0``)."""
    from .main import InputError

    if n_beams == 0:
        raise InputError(f"{name}: expected laser readings, found {n_scans} scans with no beams")


def prepare_out(path: Path) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """Write ``out/summary.json`` with the given content plus the command line and platform."""
    full = {
        "command": sys.argv[:],
        "python": platform.python_version(),
        "machine": platform.machine(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    full.update(summary)
    p = Path(out) / "summary.json"
    p.write_text(json.dumps(_jsonable(full), indent=2, sort_keys=False) + "\n")
    return p


def progress(iterable=None, *, total=None, desc: str = "", quiet: bool = False, unit: str = "it"):
    """A tqdm progress bar on stderr (disabled with ``quiet``)."""
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, disable=quiet, unit=unit, file=sys.stderr, leave=False)


class Timer:
    """Accumulating wall-clock timers by name: ``with timer("scan_matching"): ...``."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def __call__(self, name: str):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer.totals[name] = timer.totals.get(name, 0.0) + time.perf_counter() - self.t0

        return _Ctx()
