"""Speed of one MCL update: numba kernels (``pfslam.localization``) against plain vectorized NumPy.

One update = sample the odometry motion model for every particle, weight every particle with the
scan, resample (systematic).  Two workloads, as the targets are stated:

* likelihood field, 5,000 particles x 60 beams (target <= 10 ms on one core);
* beam model, 2,000 particles x 60 beams (target <= 20 ms).

The NumPy reference implements the *same* update (same odometry model, same bilinear lookup of the
same likelihood table, the same ray marching on the same distance field for the beam model, the same
systematic resampling) with whole-array operations and no Python loop over particles or beams; it
lives here, not in the library.  Both run in this process on a simulated office floor
(``pfslam.sim.make_office``), particles spread around a true pose as in position tracking.

``python benchmarks/bench_mcl.py`` prints the figures; ``benchmarks/run_all.py`` calls :func:`run`.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from pfslam.localization import MCL, MapView
from pfslam.maps import OccupancyGrid
from pfslam.models import BeamModel, LikelihoodFieldModel, OdometryMotionModel
from pfslam.sim import Lidar, make_office
from pfslam.types import LaserScan

ALPHA = (0.05, 0.005, 0.02, 0.005)
INC = np.array([0.2, 0.01, 0.05])  # odometry increment of one update


# ------------------------------------------------------------------------------------- NumPy reference


def np_motion(p: np.ndarray, rel: np.ndarray, alpha, rng: np.random.Generator) -> np.ndarray:
    """Odometry motion model (Thrun Table 5.6, the decomposition of :class:`OdometryMotionModel`)."""
    dx, dy, dth = rel
    trans = math.hypot(dx, dy)
    rot1 = math.atan2(dy, dx) if trans >= 1e-3 else 0.0
    if abs(rot1) > math.pi / 2:
        rot1 = (rot1 + 2 * math.pi) % (2 * math.pi) - math.pi
        trans = -trans
    rot2 = (dth - rot1 + math.pi) % (2 * math.pi) - math.pi
    a1, a2, a3, a4 = alpha
    std = np.sqrt(
        np.array(
            [
                a1 * rot1**2 + a2 * trans**2,
                a3 * trans**2 + a4 * (rot1**2 + rot2**2),
                a1 * rot2**2 + a2 * trans**2,
            ]
        )
        + 1e-8
    )
    z = rng.standard_normal((3, p.shape[0]))
    r1 = rot1 + std[0] * z[0]
    t = trans + std[1] * z[1]
    r2 = rot2 + std[2] * z[2]
    h = p[:, 2] + r1
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + t * np.cos(h)
    out[:, 1] = p[:, 1] + t * np.sin(h)
    out[:, 2] = (h + r2 + math.pi) % (2 * math.pi) - math.pi
    return out


def np_field_loglik(p, ranges, angles, table, res, origin, outside):
    """Likelihood field: bilinear lookup of the per-cell log-likelihood table at every end point."""
    ex = ranges * np.cos(angles)
    ey = ranges * np.sin(angles)
    c = np.cos(p[:, 2:3])
    s = np.sin(p[:, 2:3])
    gx = (p[:, 0:1] + c * ex - s * ey - origin[0]) / res - 0.5
    gy = (p[:, 1:2] + s * ex + c * ey - origin[1]) / res - 0.5
    fx = np.floor(gx)
    fy = np.floor(gy)
    ix = fx.astype(np.int64)
    iy = fy.astype(np.int64)
    h, w = table.shape
    inside = (ix >= 0) & (iy >= 0) & (ix < w - 1) & (iy < h - 1)
    ixc = np.where(inside, ix, 0)
    iyc = np.where(inside, iy, 0)
    ax = gx - fx
    ay = gy - fy
    t00 = table[iyc, ixc]
    t01 = table[iyc, ixc + 1]
    t10 = table[iyc + 1, ixc]
    t11 = table[iyc + 1, ixc + 1]
    v0 = t00 + ax * (t01 - t00)
    v1 = t10 + ax * (t11 - t10)
    v = np.where(inside, v0 + ay * (v1 - v0), outside)
    return v.sum(axis=1)


def np_cell_distance(occupied) -> np.ndarray:
    """Distance in cells from each cell centre to the nearest occupied cell centre, 0 in occupied cells."""
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(~np.asarray(occupied, dtype=bool)).astype(np.float32)


def np_raymarch(p, angles, dcell, res, origin, max_range):
    """Expected ranges ``(N, B)`` by ray marching on all rays at once: sphere-tracing steps of
    ``d - sqrt(2)`` cells far from obstacles (they cannot skip an occupied cell), exact cell-boundary
    steps within two cells of one.  The library casts the same rays exactly with
    :func:`pfslam.maps.cast_rays` (free-square index); the ranges agree to ~1e-7 m (checked below)."""
    h, w = dcell.shape
    a = p[:, 2:3] + angles[None, :]
    c = np.cos(a).ravel()
    s = np.sin(a).ravel()
    gx = np.repeat((p[:, 0] - origin[0]) / res, angles.shape[0])
    gy = np.repeat((p[:, 1] - origin[1]) / res, angles.shape[0])
    tmax = max_range / res
    t = np.zeros(c.shape)
    out = np.full(c.shape, tmax)
    act = np.arange(c.shape[0])
    while act.size:
        px = gx[act] + t[act] * c[act]
        py = gy[act] + t[act] * s[act]
        ix = np.floor(px).astype(np.int64)
        iy = np.floor(py).astype(np.int64)
        outside = (ix < 0) | (iy < 0) | (ix >= w) | (iy >= h) | (t[act] >= tmax)
        d = np.where(outside, 1.0, dcell[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)])
        hit = (d == 0.0) & ~outside
        out[act[hit]] = t[act[hit]]
        far = d > 2.0
        cc, ss = c[act], s[act]
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(cc > 1e-12, (ix + 1 - px) / cc, np.where(cc < -1e-12, (ix - px) / cc, 1e30))
            ty = np.where(ss > 1e-12, (iy + 1 - py) / ss, np.where(ss < -1e-12, (iy - py) / ss, 1e30))
        t[act] += np.where(far, d - math.sqrt(2.0), np.minimum(tx, ty) + 1e-6)
        act = act[~(hit | outside)]
    return np.minimum(out * res, max_range).reshape(p.shape[0], angles.shape[0])


def np_beam_loglik(p, z, angles, dcell, res, origin, max_range, prm):
    """Beam model (Table 6.1, normalized hit and short components) with ray-marched expected ranges."""
    from scipy.special import erf

    z_hit, z_short, z_max, z_rand, sigma, lam = prm
    zs = np_raymarch(p, angles, dcell, res, origin, max_range)
    zz = np.broadcast_to(z, zs.shape)
    ph = z_hit * np.exp(-0.5 * ((zz - zs) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    ph /= np.maximum(
        0.5 * (erf((max_range - zs) / (sigma * math.sqrt(2))) + erf(zs / (sigma * math.sqrt(2)))), 1e-12
    )
    eta2 = -np.expm1(-lam * zs)
    ps = np.where(
        (zz <= zs) & (eta2 > 1e-12), z_short * lam * np.exp(-lam * zz) / np.maximum(eta2, 1e-12), 0.0
    )
    lp = np.where(zz >= max_range, math.log(z_max), np.log(ph + ps + z_rand / max_range))
    return lp.sum(axis=1)


def np_systematic(w, m, rng):
    cum = np.cumsum(w)
    cum[-1] = 1.0
    return np.searchsorted(cum, (rng.random() + np.arange(m)) / m, side="left")


def np_update(p, logw, rel, weigh, rng):
    p = np_motion(p, rel, ALPHA, rng)
    lw = logw + weigh(p)
    lw -= lw.max()
    w = np.exp(lw)
    w /= w.sum()
    idx = np_systematic(w, p.shape[0], rng)
    return p[idx], np.full(p.shape[0], -math.log(p.shape[0]))


# ------------------------------------------------------------------------------------------ set-up


def setup(seed: int = 0):
    world = make_office(seed)
    occ, origin = world.rasterize(0.05)
    free, _ = world.free_mask(0.05)
    grid = OccupancyGrid.from_occupancy(occ, 0.05, origin, free=free)
    rng = np.random.default_rng(seed)
    pose = np.array([*world.free_space_sampler(0.5)(rng, 1)[0], 0.3])
    lidar = Lidar(world, n_beams=181, fov=math.pi, max_range=20.0, sigma=0.02, p_rand=0.02, p_dropout=0.02)
    ranges = lidar.scan(pose, 0.0, rng)
    scan = LaserScan(
        timestamp=0.0,
        ranges=ranges,
        angles=lidar.angles,
        max_range=20.0,
        laser_pose=np.zeros(3),
        odom_pose=np.zeros(3),
    )
    return grid, pose, scan


def _particles(pose, n, rng):
    p = pose + rng.normal(0.0, [0.1, 0.1, 0.05], size=(n, 3))
    p[:, 2] = (p[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return p


def time_numba(mcl: MCL, pose, scan, n, reps, rng):
    st = mcl.init_pose(pose, (0.01, 0.01, 0.0025), rng, n=n)
    odo = np.zeros(3)
    full, phases, cpu = [], [], []
    from pfslam.geometry import compose

    for i in range(reps + 3):
        # reset the cloud each time so every update sees the same spread
        st = type(st)(
            particles=_particles(pose, n, rng),
            logw=np.full(n, -math.log(n)),
            last_odom=odo,
            est_pose=pose.copy(),
            est_cov=np.eye(3) * 0.01,
            converged=True,
            n_updates=1,
        )
        odo2 = compose(odo, INC)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        st2, est = mcl.step(st, scan, odo2, rng)
        dt = time.perf_counter() - t0
        dc = time.thread_time() - c0
        if i >= 3:  # skip compilation and warm-up
            tm = est.extra["timings"]
            full.append(dt)
            cpu.append(dc)
            phases.append(tm["motion"] + tm["weighting"] + tm["resampling"])
    return float(np.median(full)), float(np.median(phases)), float(np.median(cpu))


def time_numpy(update, pose, n, reps, rng):
    """Median wall and thread-CPU seconds of the NumPy update."""
    ts, cs = [], []
    for i in range(reps + 1):
        p = _particles(pose, n, rng)
        lw = np.full(n, -math.log(n))
        c0 = time.thread_time()
        t0 = time.perf_counter()
        update(p, lw, INC, rng)
        if i >= 1:
            ts.append(time.perf_counter() - t0)
            cs.append(time.thread_time() - c0)
    return float(np.median(ts)), float(np.median(cs))


def run(reps: int = 30) -> dict:
    grid, pose, scan = setup()
    rng = np.random.default_rng(1)
    out: dict = {}
    # ---- likelihood field, 5000 x 60
    lfm = LikelihoodFieldModel(sigma_hit=0.05, z_hit=0.95, z_rand=0.05, max_range=20.0)
    mcl = MCL(
        grid,
        OdometryMotionModel(ALPHA),
        lfm,
        n_particles=5000,
        update_min_d=0,
        update_min_a=0,
        max_beams=60,
        resample_interval=1,
        alpha_fast=0.0,
    )
    full, ph, cpu = time_numba(mcl, pose, scan, 5000, reps, rng)
    r, a, zmax = mcl.select_beams(scan)
    tab, outside = mcl.weigher.table(zmax)
    view: MapView = mcl.view
    t_np, c_np = time_numpy(
        lambda p, lw, rel, g: np_update(
            p, lw, rel, lambda q: np_field_loglik(q, r, a, tab, view.resolution, view.origin, outside), g
        ),
        pose,
        5000,
        max(5, reps // 3),
        rng,
    )
    # same answer: the NumPy weighting equals the kernel's on the same particles
    q = _particles(pose, 100, rng)
    np.testing.assert_allclose(
        np_field_loglik(q, r, a, tab, view.resolution, view.origin, outside),
        mcl.loglik(q, scan),
        rtol=1e-4,
        atol=1e-3,
    )
    out["lf_5000x60_update_ms"] = round(1000 * ph, 3)
    out["lf_5000x60_step_ms_incl_estimate"] = round(1000 * full, 3)
    out["lf_5000x60_numpy_update_ms"] = round(1000 * t_np, 3)
    out["lf_speedup_vs_numpy"] = round(t_np / ph, 1)
    # thread CPU time (wall times inflate on a loaded machine): whole step vs the NumPy update
    out["lf_5000x60_step_cpu_ms"] = round(1000 * cpu, 3)
    out["lf_5000x60_numpy_update_cpu_ms"] = round(1000 * c_np, 3)
    out["lf_speedup_vs_numpy_cpu"] = round(c_np / cpu, 1)
    out["lf_beams_used"] = int(r.shape[0])
    # ---- beam model, 2000 x 60
    bm = BeamModel(
        z_hit=0.8, z_short=0.05, z_max=0.05, z_rand=0.1, sigma_hit=0.1, lambda_short=0.1, max_range=20.0
    )
    mcl_b = MCL(
        grid,
        OdometryMotionModel(ALPHA),
        bm,
        n_particles=2000,
        update_min_d=0,
        update_min_a=0,
        max_beams=60,
        resample_interval=1,
        alpha_fast=0.0,
    )
    full_b, ph_b, cpu_b = time_numba(mcl_b, pose, scan, 2000, reps, rng)
    rb, ab, zb = mcl_b.select_beams(scan)
    prm = mcl_b.weigher.params.as_array()
    vb = mcl_b.view
    dcell = np_cell_distance(vb.occupied)
    t_np_b, c_np_b = time_numpy(
        lambda p, lw, rel, g: np_update(
            p, lw, rel, lambda q: np_beam_loglik(q, rb, ab, dcell, vb.resolution, vb.origin, zb, prm), g
        ),
        pose,
        2000,
        max(3, reps // 10),
        rng,
    )
    q = _particles(pose, 50, rng)
    np.testing.assert_allclose(
        np_beam_loglik(q, rb, ab, dcell, vb.resolution, vb.origin, zb, prm),
        mcl_b.loglik(q, scan),
        rtol=1e-6,
        atol=1e-3,
    )
    # and the NumPy ray marching against the exact casting the library uses
    ex = np_raymarch(q, ab, dcell, vb.resolution, vb.origin, zb)
    out["numpy_march_vs_exact_cast_max_m"] = float(
        np.abs(ex - mcl_b.weigher.expected(q, np.zeros(3), ab, zb)).max()
    )
    out["beam_2000x60_update_ms"] = round(1000 * ph_b, 3)
    out["beam_2000x60_step_ms_incl_estimate"] = round(1000 * full_b, 3)
    out["beam_2000x60_numpy_update_ms"] = round(1000 * t_np_b, 3)
    out["beam_speedup_vs_numpy"] = round(t_np_b / ph_b, 1)
    out["beam_2000x60_step_cpu_ms"] = round(1000 * cpu_b, 3)
    out["beam_2000x60_numpy_update_cpu_ms"] = round(1000 * c_np_b, 3)
    out["beam_speedup_vs_numpy_cpu"] = round(c_np_b / cpu_b, 1)
    out["targets"] = {
        "lf<=10ms": ph <= 0.010,
        "beam<=20ms": ph_b <= 0.020,
        "lf>=10x_numpy": t_np / ph >= 10,
        "beam>=10x_numpy": t_np_b / ph_b >= 10,
    }
    return out


if __name__ == "__main__":
    import json

    if hasattr(__import__("os"), "sched_setaffinity"):
        try:
            import os

            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        except OSError:
            pass
    print(json.dumps(run(), indent=2))
    sys.exit(0)
