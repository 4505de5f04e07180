"""MCL tracking with and without the scan-matched refinement of the reported pose, side by side.

For each semi-real site, the tracking experiment of :mod:`mcl_experiments` (map from the even keyframes'
reference poses, every scan one update, the odd keyframes scored) runs twice with the same seed:
``refine=True`` (the default since session 10) and ``refine=False`` (the dominant cluster's mean, as ROS
AMCL reports it).  The particle sets are the same in both runs; only the reported pose differs.  Writes
``DIR/refine-<site>.npz`` (errors of the scored keyframes) and, with ``--plot FILE``, the cumulative
error distributions of all sites found in ``DIR`` in one picture.

Usage::

    python benchmarks/mcl_refine_compare.py --site intel --out DIR      # one site (or --site all)
    python benchmarks/mcl_refine_compare.py --plot docs/localization/refine_cdf.png --out DIR
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import mcl_experiments as mx  # noqa: E402


def run_site(site: str, out: Path, seed: int = 0, data=None) -> Path:
    """Both runs on one site; returns the ``.npz`` written."""
    scans, _, ref = mx.load_site(site, data)
    grid = mx.build_map(scans, ref)
    odd = np.arange(1, len(ref), 2)
    errs = {}
    previous = mx.TRACKING["refine"]
    for flag in (True, False):
        mx.TRACKING["refine"] = flag
        keep: dict = {}
        o = mx.run_tracking(site, scans, ref, grid, seed, True, keep=keep)
        pe, he = mx.errors(keep["poses"], ref)
        errs["refined" if flag else "mean"] = np.c_[pe[odd], np.degrees(he[odd])]
        print(
            f"{site} refine={flag}: median {100 * o['pos_median_m']:.2f} cm, "
            f"p95 {100 * o['pos_p95_m']:.2f} cm, lost {o['lost_count']}",
            flush=True,
        )
    mx.TRACKING["refine"] = previous
    path = out / f"refine-{site}.npz"
    np.savez(path, **errs)
    return path


def plot(out: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sites = [s for s in mx.SITES if (out / f"refine-{s}.npz").exists()]
    fig, axes = plt.subplots(2, 3, figsize=(10, 5.6), dpi=100, sharex=True, sharey=True)
    for ax, site in zip(axes.ravel(), sites, strict=False):
        d = np.load(out / f"refine-{site}.npz")
        for key, style, label in (("mean", "C1--", "cluster mean"), ("refined", "C0-", "refined")):
            e = np.sort(100 * d[key][:, 0])
            ax.plot(
                e,
                np.arange(1, e.size + 1) / e.size,
                style,
                lw=1.3,
                label=f"{label} (median {np.median(e):.2f})",
            )
        ax.axvline(3.0, color="0.6", lw=0.8)
        ax.axvline(10.0, color="0.6", lw=0.8, ls=":")
        ax.axhline(0.95, color="0.8", lw=0.6)
        ax.set_title(site, fontsize=9)
        ax.set_xscale("log")
        ax.set_xlim(0.2, 100)
        ax.legend(fontsize=7, loc="lower right")
        ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("position error [cm] (bars: 3 cm median, 10 cm p95)", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("fraction of scored keyframes", fontsize=8)
    fig.suptitle(
        "MCL tracking: reported pose refined on the whole scan vs. the cluster mean (seed 0)", fontsize=10
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", default=None, help=f"one of {mx.SITES} or 'all'")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/mcl/refine"))
    ap.add_argument("--plot", type=Path, default=None, help="draw the CDFs of the sites in --out here")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.site is not None:
        for site in mx.SITES if args.site == "all" else [args.site]:
            run_site(site, args.out, args.seed, args.data)
    if args.plot is not None:
        plot(args.out, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
