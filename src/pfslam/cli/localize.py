"""``pfslam localize``: Monte Carlo localization of a laser log in a known map.

Writes to ``--out``: ``trajectory.tum`` (one pose for every scan; between filter updates the last
estimate chained by odometry), ``summary.json`` (parameters, particle counts, convergence, timings,
and errors against ``--reference`` if given), ``localization.png`` (the estimate over the map) and,
with ``--animate FILE.gif``, an animation of the particle cloud.

``--filter standard`` (default) is :class:`pfslam.localization.MCL`; ``--filter marginal`` is
:class:`pfslam.localization.marginal_mcl.MarginalMCL`, the marginal particle filter with a
scan-matching mixture proposal (``--proposal-fraction`` of the particles drawn near the scan-matched
pose) and the same odometry alphas and extra noise in its Gaussian motion model.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from .common import add_common, input_error, prepare_out, progress, require_beams, write_summary
from .main import InputError

#: Particles drawn per picture / animation frame at most.
MAX_DRAWN = 3000


def _triple(text: str, what: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{what}: expected three numbers x,y,theta, found {text!r}")
    return vals  # type: ignore[return-value]


def register(sub) -> None:
    p = sub.add_parser("localize", help="Monte Carlo localization of a laser log in a known map")
    p.add_argument("log", help="laser log (CARMEN .clf/.log[.gz], DP-SLAM, Mines) or a dataset name")
    p.add_argument("--map", required=True, type=Path, help="ROS map_server YAML file")
    add_common(p)
    p.add_argument(
        "--global",
        dest="global_",
        action="store_true",
        help="global localization: uniform initial belief over the free space",
    )
    p.add_argument(
        "--initial-pose",
        default=None,
        metavar="X,Y,THETA",
        help="tracking from this pose (default: the first scan's odometry pose)",
    )
    p.add_argument(
        "--initial-std",
        default="0.2,0.2,0.1",
        metavar="SX,SY,STHETA",
        help="standard deviations of the initial belief around the initial pose",
    )
    p.add_argument("--model", choices=["likelihood", "beam"], default="likelihood", help="sensor model")
    p.add_argument(
        "--filter",
        choices=["standard", "marginal"],
        default="standard",
        help="standard MCL or the marginal particle filter with a scan-matching proposal (MPF-MCL)",
    )
    p.add_argument(
        "--proposal-fraction",
        type=float,
        default=0.5,
        help="--filter marginal: share of the particles drawn near the scan-matched pose (default 0.5)",
    )
    p.add_argument(
        "--sigma",
        type=float,
        default=None,
        help="sensor noise sigma_hit in metres (default 0.05 likelihood field, 0.1 beam)",
    )
    n = p.add_mutually_exclusive_group()
    n.add_argument("--particles", type=int, default=None, help="fixed number of particles")
    n.add_argument(
        "--kld",
        default=None,
        metavar="MIN:MAX",
        help="KLD sampling between MIN and MAX particles (default 500:5000, 1000:50000 with --global)",
    )
    p.add_argument("--beams", type=int, default=60, help="beams used per scan, evenly spaced (default 60)")
    p.add_argument("--update-min-d", type=float, default=0.1, help="filter update after this travel [m]")
    p.add_argument("--update-min-a", type=float, default=0.1, help="filter update after this rotation [rad]")
    p.add_argument(
        "--resampler",
        default="systematic",
        help="systematic, stratified, multinomial, residual, residual_systematic",
    )
    p.add_argument("--no-recovery", action="store_true", help="no random particles (plain MCL / KLD)")
    p.add_argument(
        "--no-refine",
        action="store_true",
        help="report the converged cluster mean itself (as AMCL does), not refined by matching the whole "
        "scan against the map around it (MCL(refine=...))",
    )
    p.add_argument(
        "--injection",
        choices=["uniform", "sensor"],
        default=None,
        help="recovery particles drawn where the scan fits (sensor resetting / Mixture MCL; the default "
        "with --filter standard) or uniform over free space (Table 8.3; the default and the only choice "
        "with --filter marginal)",
    )
    p.add_argument(
        "--beam-skip",
        type=float,
        default=None,
        metavar="METRES",
        help="likelihood field: leave out beams whose end point is this far from every obstacle for "
        "more than 70 %% of the particles, unless 90 %% of the beams would be left out (ROS AMCL's beam "
        "skipping, against people and other things the map does not hold; default 0.5 with --filter "
        "standard, 0 = off)",
    )
    p.add_argument(
        "--odom",
        choices=["odom", "laser"],
        default="odom",
        help="odometry source: the scans' odometry pose or their recorded laser pose",
    )
    p.add_argument(
        "--laser-offset",
        default=None,
        metavar="X,Y,THETA",
        help="laser pose in the robot frame (default: from each scan)",
    )
    p.add_argument("--reference", default=None, help="TUM trajectory to score the estimate against")
    p.add_argument("--animate", type=Path, default=None, metavar="FILE.gif", help="GIF of the particle cloud")
    p.add_argument("--frames", type=int, default=60, help="frames of the --animate GIF at most (default 60)")
    p.add_argument(
        "--skip-bad-lines", action="store_true", help="read on past malformed lines, counting them"
    )
    p.set_defaults(func=run)


def _load_map(path: Path):
    from pfslam.maps import MapFormatError, load_map

    try:
        return load_map(path)
    except MapFormatError as exc:
        raise InputError(str(exc)) from exc


def _models(args, max_range: float):
    from pfslam.models import BeamModel, LikelihoodFieldModel

    if args.model == "likelihood":
        s = 0.05 if args.sigma is None else args.sigma
        if args.beam_skip:
            from pfslam.localization.sensors import FieldParams

            fine = FieldParams(
                sigma_hit=s, z_hit=0.95, z_rand=0.05, max_range=max_range, beam_skip=args.beam_skip
            )
        else:
            fine = LikelihoodFieldModel(sigma_hit=s, z_hit=0.95, z_rand=0.05, max_range=max_range)
        coarse = LikelihoodFieldModel(sigma_hit=max(0.3, s), z_hit=0.95, z_rand=0.05, max_range=max_range)
    else:
        s = 0.1 if args.sigma is None else args.sigma
        fine = BeamModel(
            z_hit=0.8,
            z_short=0.05,
            z_max=0.05,
            z_rand=0.1,
            sigma_hit=s,
            lambda_short=0.1,
            max_range=max_range,
        )
        coarse = BeamModel(
            z_hit=0.8,
            z_short=0.05,
            z_max=0.05,
            z_rand=0.1,
            sigma_hit=max(0.3, s),
            lambda_short=0.1,
            max_range=max_range,
        )
    if not s > 0:
        raise InputError(f"--sigma: expected a positive number, found {s}")
    return fine, coarse


def _plot(grid, res, out: Path, reference=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 8 * grid.shape[0] / max(grid.shape[1], 1) + 0.5))
    x0, y0 = grid.origin
    H, W = grid.shape
    ext = (x0, x0 + W * grid.resolution, y0, y0 + H * grid.resolution)
    ax.imshow(1.0 - grid.probability(), cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1)
    if reference is not None:
        ax.plot(reference[:, 0], reference[:, 1], "-", color="tab:green", lw=1.0, label="reference")
    conv_xy = np.where(res.converged[:, None], res.poses[:, :2], np.nan)  # gaps where not converged
    ax.plot(conv_xy[:, 0], conv_xy[:, 1], "-", color="tab:red", lw=1.0, label="MCL estimate (converged)")
    if not res.converged.all():
        un = ~res.converged
        ax.plot(res.poses[un, 0], res.poses[un, 1], ".", color="tab:purple", ms=3, label="not converged")
    p = res.state.particles
    if len(p) > MAX_DRAWN:
        p = p[:: int(math.ceil(len(p) / MAX_DRAWN))]
    ax.plot(p[:, 0], p[:, 1], ".", ms=1, color="tab:blue", alpha=0.5, label="final particles")
    conv = np.flatnonzero(res.converged)
    if conv.size:
        ax.plot(*res.poses[conv[0], :2], "o", color="tab:orange", ms=6, label="first converged")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = out / "localization.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _animate(grid, frames, path: Path) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(6, 6 * grid.shape[0] / max(grid.shape[1], 1) + 0.3))
    x0, y0 = grid.origin
    H, W = grid.shape
    ext = (x0, x0 + W * grid.resolution, y0, y0 + H * grid.resolution)
    ax.imshow(1.0 - grid.probability(), cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1)
    (cloud,) = ax.plot([], [], ".", ms=1.5, color="tab:blue", alpha=0.6)
    (est,) = ax.plot([], [], "o", ms=5, color="tab:red")
    title = ax.set_title("")
    ax.set_aspect("equal")

    def draw(i):
        k, p, pose, n = frames[i]
        cloud.set_data(p[:, 0], p[:, 1])
        est.set_data([pose[0]], [pose[1]])
        title.set_text(f"scan {k}, {n} particles")
        return cloud, est, title

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=8), dpi=80)
    plt.close(fig)
    return len(frames)


def run(args) -> int:
    import numpy as np

    from pfslam.datasets.carmen import ReadStats
    from pfslam.datasets.errors import DataFormatError
    from pfslam.geometry import between
    from pfslam.localization import MCL, KLDConfig
    from pfslam.localization.marginal_mcl import GaussianOdometryModel, MarginalMCL
    from pfslam.models import OdometryMotionModel
    from pfslam.types import LaserScan

    from .common import open_log
    from .map import load_poses

    t_start = time.perf_counter()
    if args.animate is not None and args.animate.suffix.lower() != ".gif":
        raise InputError(f"--animate: expected a .gif file name, found {str(args.animate)!r}")
    if args.particles is not None and args.particles < 1:
        raise InputError(f"--particles: expected a positive integer, found {args.particles}")
    if args.beams < 1:
        raise InputError(f"--beams: expected a positive integer, found {args.beams}")
    if args.injection is None:
        args.injection = "sensor" if args.filter == "standard" else "uniform"
    if args.injection != "uniform" and args.filter != "standard":
        raise InputError(f"--injection {args.injection}: supported by --filter standard only")
    if args.beam_skip is None:
        args.beam_skip = 0.5 if (args.filter == "standard" and args.model == "likelihood") else 0.0
    if not args.beam_skip >= 0:
        raise InputError(f"--beam-skip: expected a distance >= 0 (0: off), found {args.beam_skip}")
    if args.beam_skip and args.model != "likelihood":
        raise InputError("--beam-skip: supported with --model likelihood only")
    if not 0 <= args.proposal_fraction < 1:
        raise InputError(f"--proposal-fraction: expected a number in [0, 1), found {args.proposal_fraction}")
    kld = None
    if args.particles is None:
        text = args.kld or ("1000:50000" if args.global_ else "500:5000")
        try:
            kld = KLDConfig.parse(text)
        except ValueError as exc:
            raise InputError(f"--kld: {exc}") from exc
    initial = _triple(args.initial_pose, "--initial-pose") if args.initial_pose else None
    if initial is not None and args.global_:
        raise InputError("--global and --initial-pose exclude each other")
    std = _triple(args.initial_std, "--initial-std")
    offset = _triple(args.laser_offset, "--laser-offset") if args.laser_offset else None
    grid = _load_map(args.map)
    reference = load_poses(args.reference) if args.reference else None

    # read the scans (the whole log: localization needs them in order anyway)
    stats = ReadStats()
    records = open_log(args.log, data=args.data, skip_bad_lines=args.skip_bad_lines, stats=stats)
    try:
        scans = [r for r in records if isinstance(r, LaserScan)]
    except DataFormatError as exc:
        raise input_error(args.log, exc) from exc
    if not scans:
        raise InputError(stats.no_scans_message(args.log))
    require_beams(args.log, len(scans), sum(len(s.ranges) for s in scans))
    t_read = time.perf_counter() - t_start

    fine, coarse = _models(args, float(scans[0].max_range))
    out = prepare_out(args.out)
    alpha = (0.05, 0.005, 0.02, 0.005)
    extra = ((0.5, 0.05, 0.03), (0.1, 0.3, 0.1))
    common = dict(
        coarse_sensor_model=coarse,
        n_particles=args.particles or 2000,
        kld=kld,
        laser_offset=offset,
        update_min_d=args.update_min_d,
        update_min_a=args.update_min_a,
        max_beams=args.beams,
        resampler=args.resampler,
        min_ess=0.1,
        alpha_slow=0.001,
        alpha_fast=0.0 if args.no_recovery else 0.2,
        inject_threshold=0.5,
        refine=not args.no_refine,
    )
    try:
        if args.filter == "marginal":
            mcl = MarginalMCL(
                grid,
                GaussianOdometryModel(alpha, extra_noise=extra),
                fine,
                proposal_fraction=args.proposal_fraction,
                **common,
            )
        else:
            mcl = MCL(
                grid,
                OdometryMotionModel(alpha),
                fine,
                extra_noise=[list(c) for c in extra],
                injection=args.injection,
                **common,
            )
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    rng = np.random.default_rng(args.seed)
    if args.global_:
        state = mcl.init_global(rng)
    else:
        if initial is None:
            first = scans[0].odom_pose if args.odom == "odom" else scans[0].laser_pose
            initial = tuple(float(v) for v in first)
        state = mcl.init_pose(initial, np.square(std), rng)

    frames = []
    if args.frames < 1:
        raise InputError(f"--frames: expected a positive integer, found {args.frames}")
    stride = max(1, int(math.ceil(len(scans) / args.frames)))

    n_marginal = [0]

    def keep_frames(i, scan, st, est):
        n_marginal[0] += bool(est.extra.get("marginal", False))
        if args.animate is not None and (i % stride == 0 or i == len(scans) - 1):
            p = st.particles
            if len(p) > MAX_DRAWN:
                p = p[:: int(math.ceil(len(p) / MAX_DRAWN))]
            frames.append((i, p.copy(), est.pose.copy(), st.n))

    bar = progress(total=len(scans), desc="localizing", quiet=args.quiet, unit="scan")
    try:
        res = mcl.run(scans, rng, state=state, odom=args.odom, callback=keep_frames, progress=bar)
    finally:
        bar.close()
    interrupted = bool(res.timings.get("interrupted"))

    from pfslam.datasets.tum import write_tum

    write_tum(out / "trajectory.tum", res.timestamps, res.poses)
    ref_xy = None
    errors = None
    if reference is not None:
        from pfslam.slam.known_poses import match_timestamps

        t_ref, p_ref = reference
        idx = match_timestamps(res.timestamps, t_ref, 1e-3)
        ok = idx >= 0
        if ok.any():
            d = between(p_ref[idx[ok]], res.poses[ok])
            e = np.hypot(d[:, 0], d[:, 1])
            h = np.degrees(np.abs(d[:, 2]))
            errors = {
                "matched": int(ok.sum()),
                "unmatched": int((~ok).sum()),
                "pos_median_m": float(np.median(e)),
                "pos_p95_m": float(np.percentile(e, 95)),
                "pos_max_m": float(e.max()),
                "head_median_deg": float(np.median(h)),
                "lost_over_0.5m": int((e > 0.5).sum()),
            }
        ref_xy = p_ref
    _plot(grid, res, out, ref_xy)
    n_frames = _animate(grid, frames, args.animate) if args.animate is not None and frames else 0
    upd = int(res.updated.sum())
    ci = res.convergence_index(hold=1)
    summary = {
        "inputs": {"log": str(args.log), "map": str(args.map), "reference": args.reference},
        "parameters": {
            "filter": args.filter,
            "proposal_fraction": args.proposal_fraction if args.filter == "marginal" else None,
            "mode": "global" if args.global_ else "tracking",
            "initial_pose": None if args.global_ else list(initial),
            "initial_std": list(std),
            "model": args.model,
            "sigma_hit": fine.sigma_hit,
            "particles": args.particles,
            "kld": None if kld is None else [kld.n_min, kld.n_max],
            "beams": args.beams,
            "update_min_d": args.update_min_d,
            "update_min_a": args.update_min_a,
            "resampler": args.resampler,
            "recovery": not args.no_recovery,
            "refine": not args.no_refine,
            "injection": args.injection,
            "beam_skip": args.beam_skip,
            "odom": args.odom,
            "laser_offset": offset,
            "backend": mcl.backend,
        },
        "seed": args.seed,
        "scans": int(len(res.poses)),
        "updates": upd,
        "interrupted": interrupted,
        "particles": {
            "initial": int(state.n),
            "final": int(res.state.n),
            "min": int(res.n_particles.min()) if len(res.n_particles) else 0,
            "max": int(res.n_particles.max()) if len(res.n_particles) else 0,
            "mean": float(res.n_particles.mean()) if len(res.n_particles) else 0.0,
        },
        "convergence": {
            "first_converged_scan": ci,
            "first_converged_time_s": float(res.timestamps[ci] - res.timestamps[0]) if ci >= 0 else None,
            "converged_fraction": float(res.converged.mean()) if len(res.converged) else 0.0,
            "final_converged": bool(res.converged[-1]) if len(res.converged) else False,
        },
        "counters": {
            "resamplings": res.state.n_resamples,
            "injected": res.state.n_injected,
            "odometry_jumps": res.state.n_odom_jumps,
            "scans_without_beams": res.state.n_empty_scans,
            "marginal_updates": n_marginal[0],
        },
        "errors": errors,
        "outputs": {
            "trajectory": "trajectory.tum",
            "picture": "localization.png",
            "animation": str(args.animate) if n_frames else None,
            "frames": n_frames,
        },
        "timings": {
            "read_s": t_read,
            "filter_s": res.timings["total"],
            "ms_per_update": 1000.0 * res.timings["total"] / max(upd, 1),
            **{
                f"{k}_s": v
                for k, v in res.timings.items()
                if k in ("motion", "weighting", "estimate", "resampling", "proposal", "sums")
            },
            "total_s": time.perf_counter() - t_start,
        },
    }
    write_summary(out, summary)
    if not args.quiet:
        msg = f"localized {len(res.poses)} scans ({upd} updates), final {res.state.n} particles"
        if errors:
            msg += f", median error {100 * errors['pos_median_m']:.1f} cm"
        print(msg + f" -> {out / 'trajectory.tum'}")
    if interrupted:
        print("pfslam: interrupted; wrote what was done", file=sys.stderr)
        return 130
    return 0
