"""MPF-MCL against standard MCL on the semi-real sites: tracking, ESS over time, kidnapped robot.

The protocol is that of ``benchmarks/mcl_experiments.py`` (whose helpers this script imports): the
map from the reference poses of the even keyframes, one filter update per keyframe with the raw
odometry, only the odd keyframes scored; kidnappings spliced from a keyframe >= 10 m away with the
odometry rebased.  Filters compared (one setting for every site):

* ``standard`` -- :class:`pfslam.localization.MCL` with the published tracking setting
  (``mcl_experiments.TRACKING``: rot1-trans-rot2 odometry model plus extra noise);
* ``standard-gauss`` -- the same MCL with the transition of MPF-MCL
  (:class:`~pfslam.localization.marginal_mcl.GaussianOdometryModel`, same alphas and extra noise):
  isolates the effect of the filter from that of the motion model;
* ``marginal`` -- :class:`~pfslam.localization.marginal_mcl.MarginalMCL` (MPF weights, O(N^2) sums,
  scan-matching mixture proposal with ``PHI`` of the particles from the scan-matched Gaussian);
* ``path`` -- the same proposal with path-space importance weights (the MPF's Rao-Blackwellization
  switched off).

``--experiment tracking`` runs every filter at every ``--particles`` count through the whole log
and records the errors, the lost frames, the ESS of every update and the thread CPU time per update
(the machine is shared: wall times are inflated, CPU times are what to compare at "equal time").
``--experiment kidnap`` runs ``--starts`` seeded kidnappings for ``standard`` and ``marginal`` with
KLD sampling up to ``--n-max`` (the protocol's 50,000).  ``--plot`` draws ESS and error over time
for two filters at one particle count from a tracking JSON.

Run ``python benchmarks/mpf_mcl_experiments.py --site intel --experiment tracking --out DIR``;
results go to ``DIR/<site>-mpf-<experiment>.json``.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one core: tiny BLAS calls must not spin up threads

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

import mcl_experiments as mx  # noqa: E402
from pfslam.localization import MCL, KLDConfig, MapView  # noqa: E402
from pfslam.localization.marginal_mcl import GaussianOdometryModel, MarginalMCL  # noqa: E402
from pfslam.models.likelihood_field import LikelihoodFieldModel  # noqa: E402

FILTERS = ["standard", "standard-gauss", "marginal", "path"]
#: Share of the particles drawn from the scan-matched Gaussian (one value for every site).
PHI = 0.5
#: Standard deviations of the scan-matched Gaussian relative to the Laplace fit.
PROPOSAL_SCALE = 1.25


def make(kind: str, grid, max_range: float, n: int, kld: KLDConfig | None = None):
    """A filter of one of :data:`FILTERS` with ``n`` particles (the tracking setting otherwise)."""
    if kind == "standard":
        # uniform recovery particles, as when the MPF-MCL figures of BENCHMARKS.md were measured
        return mx.make_filter(grid, max_range, n_particles=n, kld=kld, injection="uniform", beam_skip=0.0)
    view = MapView.from_grid(grid, occupied_thresh=mx.OCC_THRESH, free_thresh=mx.FREE_THRESH)
    kw = dict(mx.TRACKING)
    extra = tuple(tuple(c) for c in kw.pop("extra_noise"))
    kw.update(n_particles=n, kld=kld)
    motion = GaussianOdometryModel(mx.ALPHA, extra_noise=extra)
    sensor = LikelihoodFieldModel(sigma_hit=mx.SIGMA_HIT, z_hit=0.95, z_rand=0.05, max_range=max_range)
    coarse = LikelihoodFieldModel(sigma_hit=mx.SIGMA_COARSE, z_hit=0.95, z_rand=0.05, max_range=max_range)
    common = dict(coarse_sensor_model=coarse, laser_offset=(0.0, 0.0, 0.0), **kw)
    if kind == "standard-gauss":
        return MCL(view, motion, sensor, **common)
    weights = "marginal" if kind == "marginal" else "path"
    return MarginalMCL(
        view,
        motion,
        sensor,
        proposal_fraction=PHI,
        proposal_scale=PROPOSAL_SCALE,
        weights=weights,
        stream_pairs=0,  # with one BLAS thread the blocked exact sums are the faster ones at every size
        **common,
    )


def run_tracking(site, scans, ref, grid, seed, kind, n, quiet) -> dict:
    f = make(kind, grid, scans[0].max_range, n)
    rng = np.random.default_rng(seed)
    st = f.init_pose(ref[0], (0.01, 0.01, 0.003), rng)
    poses, ess, cpu, marg = [], [], [], []
    w0, c0 = time.perf_counter(), time.thread_time()
    for s in scans:
        t = time.thread_time()
        st, est = f.step(st, s, s.laser_pose, rng)
        cpu.append(time.thread_time() - t)
        poses.append(est.pose)
        ess.append(est.extra.get("ess", float("nan")) / max(1, est.n_particles))
        marg.append(bool(est.extra.get("marginal", False)))
    wall, cpu_total = time.perf_counter() - w0, time.thread_time() - c0
    pe, he = mx.errors(np.array(poses), ref)
    odd = np.arange(1, len(ref), 2)
    e, h = pe[odd], np.degrees(he[odd])
    ess_a = np.array(ess)
    out = {
        "site": site,
        "experiment": "tracking",
        "filter": kind,
        "particles": n,
        "seed": seed,
        "keyframes": len(scans),
        "pos_median_m": float(np.median(e)),
        "pos_p95_m": float(np.percentile(e, 95)),
        "pos_max_m": float(e.max()),
        "head_median_deg": float(np.median(h)),
        "lost_count": int((e > 0.5).sum()),
        "ess_fraction_median": float(np.nanmedian(ess_a)),
        "ess_fraction_mean": float(np.nanmean(ess_a)),
        "marginal_updates": int(sum(marg)),
        "injected": int(st.n_injected),
        "cpu_ms_per_update": 1000.0 * float(np.mean(cpu)),
        "cpu_ms_per_update_median": 1000.0 * float(np.median(cpu)),
        "cpu_s": cpu_total,
        "wall_s": wall,
        "series": {
            "pos_err_m": [round(float(v), 5) for v in pe],
            "ess_fraction": [round(float(v), 4) for v in ess_a],
        },
    }
    if not quiet:
        brief = {k: v for k, v in out.items() if k != "series"}
        print(json.dumps(brief), file=sys.stderr, flush=True)
    return out


def run_kidnap(site, scans, ref, grid, seed, kind, starts, hold, warmup, window, n_max, quiet) -> dict:
    """The kidnap protocol of ``mcl_experiments.run_kidnap`` (same seeds and splices) for any filter."""
    kld = KLDConfig(n_min=500, n_max=n_max, err=mx.KLD_ERR, z=2.326)
    f = make(kind, grid, scans[0].max_range, 2000, kld=kld)
    need = window + hold
    results = []
    w0, c0 = time.perf_counter(), time.thread_time()
    for i, s, kid, j in mx.kidnap_splices(seed, ref, starts, warmup, need):
        rng = np.random.default_rng([seed, i])
        st = f.init_pose(ref[s], (0.01, 0.01, 0.003), rng)
        for k in range(s, kid):
            st, _ = f.step(st, scans[k], scans[k].laser_pose, rng)
        odo = mx.rebased(scans, j, j + need, scans[kid - 1].laser_pose)
        poses = []
        for m, k in enumerate(range(j, j + need)):
            st, est = f.step(st, scans[k], odo[m], rng)
            poses.append(est.pose)
        pe, he = mx.errors(np.array(poses), ref[j : j + need])
        scored = (np.arange(j, j + need) % 2) == 1
        u = mx.converged_at(pe, he, scored, hold=hold)
        rec = u >= 0 and u < window
        results.append(
            {"from": kid - 1, "to": j, "recovered_update": u + 1 if u >= 0 else None, "recovered": rec}
        )
        if not quiet:
            print(
                f"  {kind} kidnap {i + 1}/{starts}: recovered after {u + 1 if u >= 0 else '-'}",
                file=sys.stderr,
            )
    ok = [r["recovered_update"] for r in results if r["recovered"]]
    return {
        "site": site,
        "experiment": "kidnap",
        "filter": kind,
        "seed": seed,
        "kidnappings": len(results),
        "recovered_fraction": len(ok) / max(1, len(results)),
        "median_updates": float(np.median(ok)) if ok else None,
        "cpu_s": time.thread_time() - c0,
        "wall_s": time.perf_counter() - w0,
        "runs": results,
    }


def plot(path_json: Path, out_png: Path, n: int, kinds=("standard", "marginal")) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = json.loads(path_json.read_text())
    runs = {(r["filter"], r["particles"]): r for r in d["runs"]}
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    colors = {
        "standard": "tab:blue",
        "standard-gauss": "tab:cyan",
        "marginal": "tab:red",
        "path": "tab:orange",
    }
    for kind in kinds:
        r = runs.get((kind, n))
        if r is None:
            continue
        e = np.array(r["series"]["pos_err_m"])
        ess = np.array(r["series"]["ess_fraction"])
        k = np.arange(len(e))
        odd = k % 2 == 1
        lab = (
            f"{kind} (N={n}): median {100 * r['pos_median_m']:.1f} cm, "
            f"ESS/N median {r['ess_fraction_median']:.2g}"
        )
        axes[0].plot(k, ess, lw=0.6, color=colors[kind], label=lab)
        axes[1].plot(k[odd], 100 * e[odd], lw=0.6, color=colors[kind], label=kind)
    axes[0].set_ylabel("ESS / N after the update")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7, loc="lower right")
    axes[1].set_ylabel("position error [cm]\n(odd keyframes)")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("keyframe (filter update)")
    axes[0].set_title(f"{d['site']}: MPF-MCL vs standard MCL, N = {n}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


def plot_cost(out: Path, sites, png: Path) -> None:
    """Median tracking error against CPU time per update, one panel per site, one line per filter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    found = [s for s in sites if (out / f"{s}-mpf-tracking.json").exists()]
    if not found:
        return
    fig, axes = plt.subplots(1, len(found), figsize=(3.0 * len(found), 3.0), squeeze=False)
    colors = {
        "standard": "tab:blue",
        "standard-gauss": "tab:cyan",
        "marginal": "tab:red",
        "path": "tab:orange",
    }
    for ax, site in zip(axes[0], found, strict=True):
        runs = json.loads((out / f"{site}-mpf-tracking.json").read_text())["runs"]
        for kind in FILTERS:
            rr = sorted((r for r in runs if r["filter"] == kind), key=lambda r: r["particles"])
            if not rr:
                continue
            c = [r["cpu_ms_per_update"] for r in rr]
            e = [100 * r["pos_median_m"] for r in rr]
            ax.plot(c, e, "o-", ms=3, lw=1, color=colors[kind], label=kind)
            for r, x, y in zip(rr, c, e, strict=True):
                ax.annotate(
                    str(r["particles"]), (x, y), fontsize=5, xytext=(2, 2), textcoords="offset points"
                )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.set_title(site, fontsize=8)
        ax.set_xlabel("CPU ms per update", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0][0].set_ylabel("median position error [cm]", fontsize=7)
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def table(out: Path, sites) -> str:
    """Markdown table of the tracking results (one row per site, filter and particle count)."""
    rows = [
        "| site | filter | N | median | p95 | max | heading median | lost | ESS/N median | CPU ms/update |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for site in sites:
        p = out / f"{site}-mpf-tracking.json"
        if not p.exists():
            continue
        runs = json.loads(p.read_text())["runs"]
        order = {k: i for i, k in enumerate(FILTERS)}
        for r in sorted(runs, key=lambda r: (order[r["filter"]], r["particles"])):
            rows.append(
                f"| {site} | {r['filter']} | {r['particles']} | {100 * r['pos_median_m']:.2f} cm "
                f"| {100 * r['pos_p95_m']:.2f} cm | {100 * r['pos_max_m']:.1f} cm "
                f"| {r['head_median_deg']:.2f}° | {r['lost_count']} | {r['ess_fraction_median']:.4f} "
                f"| {r['cpu_ms_per_update']:.2f} |"
            )
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", default="intel", help=f"one of {', '.join(mx.SITES)} or 'all'")
    ap.add_argument("--experiment", default="tracking", choices=["tracking", "kidnap"])
    ap.add_argument(
        "--filters", default=",".join(FILTERS), help="comma-separated subset of " + ", ".join(FILTERS)
    )
    ap.add_argument("--particles", default="100,300,1000,2000", help="tracking: particle counts")
    ap.add_argument("--starts", type=int, default=50, help="kidnap: number of jumps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hold", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--window", type=int, default=30)
    ap.add_argument("--n-max", type=int, default=50000)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/mpf_mcl"))
    ap.add_argument("--plot", type=Path, default=None, metavar="PNG", help="tracking: ESS/error picture")
    ap.add_argument("--plot-n", type=int, default=300, help="particle count of the picture")
    ap.add_argument("--plot-only", action="store_true", help="draw --plot from an existing tracking JSON")
    ap.add_argument(
        "--plot-cost", type=Path, default=None, metavar="PNG", help="error vs CPU time, all sites"
    )
    ap.add_argument(
        "--table", action="store_true", help="print a markdown table of the tracking JSONs in --out"
    )
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument(
        "--no-refine",
        action="store_true",
        help="report the cluster mean (the setting of the MPF-MCL figures in BENCHMARKS.md, measured before "
        "the refined pose became the harness default)",
    )
    args = ap.parse_args(argv)
    mx.TRACKING["refine"] = not args.no_refine
    kinds = [k for k in args.filters.split(",") if k]
    bad = [k for k in kinds if k not in FILTERS]
    if bad:
        ap.error(f"unknown filters {bad}; known: {FILTERS}")
    counts = [int(v) for v in args.particles.split(",") if v]
    sites = mx.SITES if args.site == "all" else [args.site]
    if args.table:
        print(table(args.out, sites))
        return 0
    if args.plot_cost is not None:
        plot_cost(args.out, sites, args.plot_cost)
        return 0
    if args.plot_only:
        if args.plot is None:
            ap.error("--plot-only needs --plot PNG")
        plot(args.out / f"{sites[0]}-mpf-tracking.json", args.plot, args.plot_n)
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for site in sites:
        path = args.out / f"{site}-mpf-{args.experiment}.json"
        scans, _, ref = mx.load_site(site, args.data)
        grid = mx.build_map(scans, ref)
        old = json.loads(path.read_text()) if path.exists() else {"runs": []}
        runs = list(old["runs"])
        for kind in kinds:
            if args.experiment == "tracking":
                for n in counts:
                    runs = [r for r in runs if (r["filter"], r.get("particles")) != (kind, n)]
                    runs.append(run_tracking(site, scans, ref, grid, args.seed, kind, n, args.quiet))
                    path.write_text(json.dumps({"site": site, "phi": PHI, "runs": runs}) + "\n")
            else:
                runs = [r for r in runs if r["filter"] != kind]
                runs.append(
                    run_kidnap(
                        site,
                        scans,
                        ref,
                        grid,
                        args.seed,
                        kind,
                        args.starts,
                        args.hold,
                        args.warmup,
                        args.window,
                        args.n_max,
                        args.quiet,
                    )
                )
                path.write_text(json.dumps({"site": site, "phi": PHI, "runs": runs}) + "\n")
        if args.plot is not None and args.experiment == "tracking":
            plot(path, args.plot, args.plot_n)
        for r in runs:
            print(json.dumps({k: v for k, v in r.items() if k not in ("series", "runs")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
