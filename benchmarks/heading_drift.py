"""Heading of trajectories against a reference path, scan by scan: drift and gross jumps.

For every trajectory (TUM, the same timestamps as the reference) the heading error accumulated from the
first scan, ``sum_k wrap(dtheta_k - dtheta_ref_k)`` over consecutive scans, and the steps where one
scan's heading step differs from the reference's by more than ``--jump`` degrees.  Used in BENCHMARKS.md
(grid SLAM, session 6) with the graph back end's path from raw odometry as the Killian reference::

    pfslam slam graph-refine killian --out out/kg                  # reference path (0.040 m relations)
    pfslam slam grid killian --out out/k0                          # RBPF, seed 0
    python benchmarks/heading_drift.py out/kg/trajectory.tum ODOM.tum out/k0/trajectory.tum \\
        --labels odometry "RBPF seed 0" --out docs/gridslam/killian_heading.png

``ODOM.tum``: the log's odometry at its scans (``--write-odometry killian ODOM.tum`` writes it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def heading_steps(ref: np.ndarray, est: np.ndarray) -> np.ndarray:
    """Per-step heading error ``(T-1,)`` [rad] of ``est (T, 3)`` against ``ref (T, 3)``."""
    from pfslam.geometry.se2 import angle_diff

    return angle_diff(np.diff(est[:, 2]), np.diff(ref[:, 2]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", type=Path, help="REF.tum TRAJ.tum [TRAJ.tum ...]")
    ap.add_argument("--labels", nargs="*", default=None)
    ap.add_argument("--jump", type=float, default=5.0, help="a step off by more than this many degrees")
    ap.add_argument("--out", type=Path, default=None, help="PNG to write")
    ap.add_argument("--write-odometry", nargs=2, metavar=("LOG", "TUM"), default=None)
    a = ap.parse_args(argv)
    from pfslam.datasets import open_laser_log, read_tum, write_tum
    from pfslam.types import LaserScan

    if a.write_odometry is not None:
        scans = [r for r in open_laser_log(a.write_odometry[0]) if isinstance(r, LaserScan)]
        stamps = np.array([s.timestamp for s in scans])
        write_tum(a.write_odometry[1], stamps, np.array([s.odom_pose for s in scans]))
        return 0
    if len(a.paths) < 2:
        ap.error("expected a reference and at least one trajectory")
    t_ref, ref = read_tum(a.paths[0])
    labels = a.labels or [p.stem for p in a.paths[1:]]
    curves = []
    for path, label in zip(a.paths[1:], labels, strict=False):
        t, x = read_tum(path)
        if t.shape != t_ref.shape or np.abs(t - t_ref).max() > 1e-3:
            print(f"{path}: timestamps differ from the reference's", file=sys.stderr)
            return 2
        e = np.degrees(heading_steps(ref, x))
        jumps = np.flatnonzero(np.abs(e) > a.jump) + 1
        curves.append((label, np.concatenate([[0.0], np.cumsum(e)]), jumps))
        end = curves[-1][1][-1]
        print(f"{label}: drift at the end {end:+.2f} deg, {jumps.size} steps off by > {a.jump} deg")
    if a.out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
        for label, c, jumps in curves:
            (ln,) = ax.plot(c, lw=1.0, label=f"{label} ({jumps.size} jumps > {a.jump:g}°)")
            ax.plot(jumps, c[jumps], "o", ms=3, color=ln.get_color())
        ax.set_xlabel("scan")
        ax.set_ylabel("heading error [deg]")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.legend(fontsize=7)
        ax.set_title("heading against the reference path (dots: one-scan jumps)", fontsize=8)
        fig.tight_layout()
        a.out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
