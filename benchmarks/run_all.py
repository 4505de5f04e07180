"""Run every benchmark (``make bench``) on ONE core and print a Markdown table for BENCHMARKS.md.

Each ``benchmarks/bench_*.py`` module defines ``run() -> dict`` of named figures.  Results are also
written to ``benchmarks/results/latest.json`` (ignored by git).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"),
    }


def pin_one_core() -> None:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        except OSError:
            pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("names", nargs="*", help="benchmark module names (default: all bench_*.py)")
    args = ap.parse_args(argv)
    pin_one_core()
    mods = sorted(HERE.glob("bench_*.py"))
    if args.names:
        mods = [m for m in mods if any(n in m.stem for n in args.names)]
    results = {"machine": machine(), "benchmarks": {}}
    for path in mods:
        spec = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[path.stem] = mod
        spec.loader.exec_module(mod)
        t0 = time.perf_counter()
        print(f"## {path.stem}", flush=True)
        res = mod.run()
        res["_wall_s"] = round(time.perf_counter() - t0, 2)
        results["benchmarks"][path.stem] = res
        for k, v in res.items():
            print(f"| {k} | {v} |", flush=True)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "latest.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(json.dumps(results["machine"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
