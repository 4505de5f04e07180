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
