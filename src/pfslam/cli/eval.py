"""``pfslam eval``: score a trajectory.

* ``pfslam eval relations TRAJ RELATIONS [--json] [--tol S] [--plot FILE.png]`` — relation error of
  Kümmerle et al. (AuRo 2009); ``RELATIONS`` is a relations file or a dataset name with one
  (``killian``, ``semi/intel``, ...).
* ``pfslam eval ate TRAJ GROUNDTRUTH [--json] [--no-align] [--plot FILE.png]`` — absolute trajectory
  error; ``GROUNDTRUTH`` is a TUM file or a dataset name with a reference trajectory.
* ``pfslam eval rpe TRAJ GROUNDTRUTH --delta D [--unit m|s|frames] [--json]`` — relative pose error.

``TRAJ`` is a TUM trajectory with a pose for every scan of the log.  ``--json`` prints one JSON
object; otherwise a table.  ``--out DIR`` also writes ``DIR/summary.json``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .common import add_common, prepare_out, write_summary
from .main import InputError

RELATION_KEYS = (
    "n",
    "unmatched",
    "trans_mean",
    "trans_std",
    "trans_max",
    "trans_sq_mean",
    "rot_mean_deg",
    "rot_std_deg",
    "rot_max_deg",
    "rot_sq_mean",
)
ATE_KEYS = ("n", "ate_rmse", "ate_mean", "ate_max")
_TOL_HELP = "timestamp match tolerance in seconds (default 1 ms)"
RPE_KEYS = ("n", "trans_rmse", "trans_mean", "trans_max", "rot_rmse_deg", "rot_mean_deg", "rot_max_deg")

_UNITS = {
    "unmatched": "",
    "n": "",
    "trans_mean": "m",
    "trans_std": "m",
    "trans_max": "m",
    "trans_sq_mean": "m²",
    "rot_mean_deg": "deg",
    "rot_std_deg": "deg",
    "rot_max_deg": "deg",
    "rot_sq_mean": "deg²",
    "ate_rmse": "m",
    "ate_mean": "m",
    "ate_median": "m",
    "ate_std": "m",
    "ate_max": "m",
    "heading_rmse_deg": "deg",
    "heading_mean_deg": "deg",
    "heading_max_deg": "deg",
    "trans_rmse": "m",
    "rot_rmse_deg": "deg",
}


def register(sub) -> None:
    p = sub.add_parser("eval", help="score a trajectory (relation error, ATE, RPE)")
    p.set_defaults(func=lambda args: _help(p))
    esub = p.add_subparsers(dest="eval_command", metavar="MEASURE")

    r = esub.add_parser("relations", help="relation error (Kümmerle et al. 2009)")
    r.add_argument("traj", help="TUM trajectory with a pose for every scan of the log")
    r.add_argument("relations", help="relations file (t1 t2 dx dy dz roll pitch yaw) or a dataset name")
    r.add_argument("--tol", type=float, default=1e-3, help=_TOL_HELP)
    _add_output_options(r)
    r.set_defaults(func=run_relations)

    a = esub.add_parser("ate", help="absolute trajectory error")
    a.add_argument("traj", help="TUM trajectory")
    a.add_argument("groundtruth", help="TUM reference trajectory or a dataset name with one")
    a.add_argument("--no-align", action="store_true", help="do not align the estimate onto the reference")
    a.add_argument("--tol", type=float, default=1e-3, help=_TOL_HELP)
    _add_output_options(a)
    a.set_defaults(func=run_ate)

    e = esub.add_parser("rpe", help="relative pose error")
    e.add_argument("traj", help="TUM trajectory")
    e.add_argument("groundtruth", help="TUM reference trajectory or a dataset name with one")
    e.add_argument("--delta", type=float, default=1.0, help="window length (default 1)")
    e.add_argument("--unit", choices=("m", "s", "frames"), default="m", help="unit of --delta (default m)")
    e.add_argument("--tol", type=float, default=1e-3, help=_TOL_HELP)
    _add_output_options(e, plot=False)
    e.set_defaults(func=run_rpe)


def _add_output_options(p, *, plot: bool = True) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    if plot:
        p.add_argument("--plot", type=Path, default=None, metavar="FILE.png", help="write a plot")
    p.add_argument("--out", type=Path, default=None, help="also write summary.json into this folder")
    add_common(p, out=False, seed=False)


def _help(parser) -> int:
    parser.print_help()
    return 2


# ----------------------------------------------------------------------------------------- inputs


def _dataset_file(name: str, data, kind: str) -> Path:
    """The ``kind`` file ("relations" or "reference") of dataset ``name`` through the registry."""
    from pfslam.datasets.errors import DatasetNotFound
    from pfslam.datasets.registry import resolve

    try:
        return Path(resolve(name, data=data, file=kind))
    except DatasetNotFound as exc:
        raise InputError(str(exc)) from exc


def _load_tum(arg: str, data=None, *, dataset_kind: str | None = None):
    from pfslam.datasets.errors import DataFormatError
    from pfslam.datasets.tum import read_tum

    path = Path(arg)
    if not path.is_file():
        if dataset_kind is None:
            raise InputError(f"{arg}: trajectory file not found")
        path = _dataset_file(arg, data, dataset_kind)
    try:
        t, poses = read_tum(path)
    except DataFormatError as exc:
        raise InputError(str(exc)) from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read the trajectory ({exc.strerror or exc})") from exc
    if len(t) == 0:
        raise InputError(f"{path}: the trajectory holds no pose")
    return path, t, poses


def _load_relations(arg: str, data=None):
    from pfslam.datasets.errors import DataFormatError
    from pfslam.datasets.relations import read_relations

    path = Path(arg)
    if not path.is_file():
        path = _dataset_file(arg, data, "relations")
    try:
        rel = read_relations(path)
    except DataFormatError as exc:
        raise InputError(str(exc)) from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read the relations ({exc.strerror or exc})") from exc
    if len(rel.t1) == 0:
        raise InputError(f"{path}: the file holds no relation")
    return path, rel


def _check_tol(tol: float) -> None:
    if not tol >= 0.0:
        raise InputError(f"--tol: expected a time >= 0 seconds, found {tol}")


# ---------------------------------------------------------------------------------------- outputs


def _fmt(v) -> str:
    if isinstance(v, (int, str)):
        return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f"{v:.4f}" if v == 0 or 1e-3 <= abs(v) < 1e5 else f"{v:.3e}"


def _print(result: dict, keys, as_json: bool, header: str) -> None:
    if as_json:
        print(json.dumps({k: result[k] for k in keys}))
        return
    print(header)
    width = max(len(k) for k in result)
    for k, v in result.items():
        unit = _UNITS.get(k, "")
        print(f"  {k:<{width}}  {_fmt(v):>12} {unit}".rstrip())


def _write_out(args, summary: dict) -> None:
    if args.out is not None:
        write_summary(prepare_out(args.out), summary)


def _plot(fn, result, path: Path | None, title: str) -> None:
    if path is None:
        return
    if path.parent and not path.parent.exists():
        raise InputError(f"{path}: the folder {path.parent} does not exist")
    fn(result, path, title=title)


# ---------------------------------------------------------------------------------------- commands


def run_relations(args) -> int:
    from pfslam.eval.relations import relation_error

    _check_tol(args.tol)
    traj_path, t, poses = _load_tum(args.traj)
    rel_path, rel = _load_relations(args.relations, args.data)
    res = relation_error(t, poses, rel, tol=args.tol)
    if res.n == 0:
        raise InputError(
            f"{traj_path}: no relation of {rel_path} has both ends within {args.tol} s of a trajectory "
            "timestamp (the trajectory must carry a pose for every scan of the log)"
        )
    s = res.summary()
    _plot(_plot_fn("plot_relation_errors"), res, args.plot, traj_path.name)
    _write_out(
        args,
        {
            "inputs": {"trajectory": traj_path, "relations": rel_path},
            "parameters": {"tol": args.tol},
            "results": s,
        },
    )
    _print(s, RELATION_KEYS, args.json, f"relation error of {traj_path} against {rel_path}")
    return 0


def run_ate(args) -> int:
    from pfslam.eval.trajectory import ate

    _check_tol(args.tol)
    traj_path, t, poses = _load_tum(args.traj)
    gt_path, tg, gt = _load_tum(args.groundtruth, args.data, dataset_kind="reference")
    res = ate(t, poses, tg, gt, align=not args.no_align, tol=args.tol)
    if res.n == 0:
        raise InputError(f"{traj_path}: no pose within {args.tol} s of a pose of {gt_path} (try --tol)")
    s = res.summary()
    _plot(_plot_fn("plot_ate"), res, args.plot, traj_path.name)
    _write_out(
        args,
        {
            "inputs": {"trajectory": traj_path, "groundtruth": gt_path},
            "parameters": {"align": not args.no_align, "tol": args.tol},
            "results": dict(s, transform=res.transform),
        },
    )
    _print(s, ATE_KEYS, args.json, f"ATE of {traj_path} against {gt_path}")
    return 0


def run_rpe(args) -> int:
    from pfslam.eval.trajectory import rpe

    _check_tol(args.tol)
    if not args.delta > 0 or (args.unit == "frames" and args.delta != int(args.delta)):
        raise InputError(f"--delta: expected a positive length (an integer for frames), found {args.delta}")
    traj_path, t, poses = _load_tum(args.traj)
    gt_path, tg, gt = _load_tum(args.groundtruth, args.data, dataset_kind="reference")
    res = rpe(t, poses, tg, gt, delta=args.delta, unit=args.unit, tol=args.tol)
    if res.n == 0:
        raise InputError(f"{traj_path}: no pose pair {args.delta} {args.unit} apart matched in {gt_path}")
    s = res.summary()
    _write_out(
        args,
        {
            "inputs": {"trajectory": traj_path, "groundtruth": gt_path},
            "parameters": {"delta": args.delta, "unit": args.unit, "tol": args.tol},
            "results": s,
        },
    )
    _print(s, RPE_KEYS, args.json, f"RPE ({args.delta:g} {args.unit}) of {traj_path} against {gt_path}")
    return 0


def _plot_fn(name: str):
    from pfslam.viz import eval_plots

    return getattr(eval_plots, name)
