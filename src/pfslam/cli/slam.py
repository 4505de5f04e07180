"""``pfslam slam <algorithm>``: SLAM runs.  Each algorithm family registers its own sub-subcommands:

* ``pfslam.cli.slam_grid``      — ``grid`` (Rao-Blackwellized grid SLAM)
* ``pfslam.cli.slam_landmarks`` — ``ekf``, ``fastslam1``, ``fastslam2``
* ``pfslam.cli.slam_graph``     — ``graph-opt`` (pose-graph optimization), ``graph-refine``
"""

from __future__ import annotations

import importlib

FAMILIES = ["slam_grid", "slam_landmarks", "slam_graph"]


def register(sub) -> None:
    p = sub.add_parser("slam", help="simultaneous localization and mapping")
    algos = p.add_subparsers(dest="algorithm", metavar="ALGORITHM")
    for fam in FAMILIES:
        try:
            mod = importlib.import_module(f"pfslam.cli.{fam}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pfslam.cli.{fam}":
                continue
            raise
        mod.register(algos)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
