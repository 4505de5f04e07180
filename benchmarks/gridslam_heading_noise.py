"""Where grid SLAM's heading goes wrong: per-update heading noise against a reference path.

Three figures for one seeded run of :class:`pfslam.slam.gridslam.GridSLAM` (default parameters unless
``--set``), used in BENCHMARKS.md (grid SLAM, session 9) with the graph back end's path from raw
odometry as the Killian reference::

    pfslam slam graph-refine killian --out out/kg          # reference path (0.040 m on the relations)
    python benchmarks/gridslam_heading_noise.py killian out/kg/trajectory.tum [--seed 0] [--set k=v ...]

1. **Path against the reference**: for each update of the best particle's lineage, its heading increment
   since the previous update minus the reference's, and the same for the odometry; RMS of both and the
   slope of the regression of the first on the second.
2. **Proposal spread**: at each update, the spread of the particles' heading corrections (new pose
   against its odometry prediction) around their median, beside the motion prior's heading deviation.
3. **Matcher repeatability**: the last ``--repeat`` update scans of the lineage matched again against the
   best particle's final map from 8 starts perturbed by 3 cm / 0.5 degrees; the spread of the optimum's
   heading, and its distance from the lineage pose.

Figure 2 wraps the proposal kernel (``gridslam._propose_many``) to see its inputs and outputs; it is a
diagnostic, not an interface.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", help="laser log or dataset name (killian, semi/intel, ...)")
    ap.add_argument("reference", help="TUM trajectory with a pose at every scan (e.g. graph-refine's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=60, help="update scans matched again (figure 3)")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="GridSLAMParams overrides")
    ap.add_argument("--data", default=None)
    a = ap.parse_args(argv)

    import pfslam.slam.gridslam.gridslam as G
    from pfslam.cli.common import parse_value
    from pfslam.datasets import open_laser_log, read_tum
    from pfslam.geometry import between
    from pfslam.geometry.se2 import angle_diff
    from pfslam.slam.gridslam import GridSLAM, GridSLAMParams
    from pfslam.slam.gridslam.gridslam import prepare_scan
    from pfslam.slam.gridslam.scanmatch import match_scan
    from pfslam.types import LaserScan

    overrides = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        overrides[k] = parse_value(v)
    params = GridSLAMParams().replace(**overrides)
    scans = [r for r in open_laser_log(a.dataset, data=a.data) if isinstance(r, LaserScan)]
    ref_t, R = read_tum(a.reference)
    if R.shape[0] != len(scans) or not np.allclose(ref_t, [s.timestamp for s in scans], atol=1e-3):
        print(f"{a.reference}: expected a pose at each of the {len(scans)} scans", file=sys.stderr)
        return 2

    kernel = G._propose_many
    seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def recording(*args):
        kernel(*args)
        seen.append((args[10].copy(), args[11].copy(), args[-3].copy()))  # pred, prior std, new poses

    G._propose_many = recording
    try:
        slam = GridSLAM(params)
        res = slam.run(scans, np.random.default_rng(a.seed))
    finally:
        G._propose_many = kernel

    # 1. the lineage's heading increments against the reference's
    si, P = slam.lineage(res.best)
    O = np.array([s.odom_pose for s in scans])
    dR = angle_diff(R[si[1:], 2], R[si[:-1], 2])
    e_est = angle_diff(angle_diff(P[1:, 2], P[:-1, 2]), dR)
    e_odo = angle_diff(angle_diff(O[si[1:], 2], O[si[:-1], 2]), dR)
    ok = (np.abs(e_est) < 0.05) & (np.abs(e_odo) < 0.05)  # gross jumps (> 2.9 deg) left out
    slope = float(np.polyfit(e_odo[ok], e_est[ok], 1)[0])
    print(
        f"1. {ok.sum()} of {e_est.size} update steps (jumps > 2.9 deg left out): heading error RMS "
        f"{np.degrees(np.sqrt(np.mean(e_est[ok] ** 2))):.3f} deg (odometry "
        f"{np.degrees(np.sqrt(np.mean(e_odo[ok] ** 2))):.3f} deg), slope on the odometry's {slope:.2f}"
    )

    # 2. the particles' spread around the common correction
    spread, prior = [], []
    for pred, std, new in seen:
        d = np.array([between(p, q) for p, q in zip(pred, new, strict=True)])
        spread.append(np.std(d[:, 2] - np.median(d[:, 2])))
        prior.append(std[2])
    print(
        f"2. particles' heading corrections spread {np.degrees(np.median(spread)):.3f} deg (median over "
        f"{len(spread)} updates), motion prior {np.degrees(np.median(prior)):.2f} deg"
    )

    # 3. the matcher again on the final map, from perturbed starts
    rng = np.random.default_rng(1)
    sp, off = [], []
    for j in range(max(1, len(si) - a.repeat), len(si)):
        prep = prepare_scan(scans[si[j]], params)
        hs = []
        for _ in range(8):
            x0 = P[j] + rng.normal(0.0, [0.03, 0.03, np.radians(0.5)])
            x, _ll, _n, _it = match_scan(
                slam.maps, res.best, x0, prep.points, sigma=params.sigma, levels=params.levels,
                iterations=params.iterations, outlier=params.outlier,
            )  # fmt: skip
            hs.append(x[2])
        hs = np.unwrap(np.array(hs))
        sp.append(np.std(hs))
        off.append(abs(float(angle_diff(np.mean(hs), P[j, 2]))))
    print(
        f"3. re-matched heading spread {np.degrees(np.median(sp)):.3f} deg median, "
        f"{np.degrees(np.percentile(sp, 90)):.3f} p90; {np.degrees(np.median(off)):.3f} deg from the lineage"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
