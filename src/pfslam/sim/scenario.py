"""Whole simulated runs: world + route + robot + sensors -> a log like a real robot's.

:func:`simulate` drives a robot round a world (default: :func:`~pfslam.sim.world.make_office`),
recording true poses, odometry (noisy, Thrun et al., *Probabilistic Robotics*, sec. 5.4), lidar
scans (beam-model noise, sec. 6.3) with people walking about, and optionally range-bearing landmark
observations (sec. 6.6).  :func:`write_log` writes the run in the formats real data comes in
(``docs/design.md``): a CARMEN log, a TUM ground-truth trajectory, landmark files and a picture,
so every algorithm reads simulated and real runs through the same readers.

Determinism: every random choice comes from child generators of ``numpy.random.SeedSequence(seed)``
(one per purpose, spawned in a fixed order), so a seed gives the same run bit for bit.  The office
itself is ``make_office(seed)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.datasets.carmen import write_carmen
from pfslam.datasets.tum import write_tum
from pfslam.geometry import compose
from pfslam.types import LandmarkObservations, LaserScan, Odometry

from .robot import GridPlanner, follow_path, plan_route, sample_odometry
from .sensors import Lidar, People, RangeBearingSensor
from .world import World, make_landmark_world, make_office

Array = NDArray[np.float64]

__all__ = ["SimResult", "simulate", "write_log", "DEFAULT_ALPHA", "DEFAULT_LIDAR", "DEFAULT_ROBOT"]

#: Odometry noise (variance coefficients of Thrun Table 5.6), applied per odometry step.
DEFAULT_ALPHA = (0.01, 0.002, 0.01, 0.002)
#: Lidar parameters (see :class:`pfslam.sim.sensors.Lidar`).
DEFAULT_LIDAR: dict[str, Any] = {
    "n_beams": 360,
    "fov": 2 * math.pi,
    "max_range": 30.0,
    "sigma": 0.01,
    "p_short": 0.01,
    "p_dropout": 0.01,
    "p_rand": 0.002,
    "lambda_short": 1.0,
}
#: Robot and controller parameters (see :func:`pfslam.sim.robot.follow_path`).
DEFAULT_ROBOT: dict[str, Any] = {
    "radius": 0.25,
    "margin": 0.15,
    "v_max": 0.8,
    "w_max": 1.2,
    "a_max": 0.6,
    "alpha_max": 3.0,
    "lookahead": 0.5,
}
#: Range-bearing sensor parameters (see :class:`pfslam.sim.sensors.RangeBearingSensor`).
DEFAULT_RB: dict[str, Any] = {
    "max_range": 8.0,
    "fov": math.pi,
    "sigma_r": 0.1,
    "sigma_b": math.radians(2.0),
    "p_false": 0.05,
}


@dataclass(eq=False)
class SimResult:
    """A simulated run.

    Attributes
    ----------
    seed : int
    world : World
        The world, including any landmarks placed for the run.
    timestamps : ndarray, shape (T,)
        Scan times in seconds.
    true_poses : ndarray, shape (T, 3)
        True robot poses at the scan times (world frame).
    odom_poses : ndarray, shape (T, 3)
        Odometry poses at the scan times (odometry frame).
    scans : list of LaserScan, length T
        ``odom_pose`` = odometry pose, ``laser_pose = odom_pose ⊕ laser_offset``.
    odometry : list of Odometry, length T_o
        Odometry readings at the odometry rate (``tv``, ``rv`` = commanded velocities).
    odom_true_poses : ndarray, shape (T_o, 3)
        True poses at the odometry times.
    controls : ndarray, shape (T_o, 2)
        Commanded ``(v, w)`` from each odometry time to the next.
    landmark_observations : list of LandmarkObservations or None
        One per scan time in landmark runs.
    people : ndarray, shape (T, P, 2)
        Positions of the people at the scan times.
    laser_offset : ndarray, shape (3,)
        Lidar pose in the robot frame.
    params : dict
        Every parameter of the run (lidar, odometry noise, rates, robot, sensor).
    """

    seed: int
    world: World
    timestamps: Array
    true_poses: Array
    odom_poses: Array
    scans: list[LaserScan]
    odometry: list[Odometry]
    odom_true_poses: Array
    controls: Array
    landmark_observations: list[LandmarkObservations] | None
    people: Array
    laser_offset: Array
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def odom_timestamps(self) -> Array:
        """Times of the odometry readings ``(T_o,)``."""
        return np.array([o.timestamp for o in self.odometry])

    @property
    def ranges(self) -> Array:
        """All scan ranges ``(T, B)``."""
        return np.stack([s.ranges for s in self.scans]) if self.scans else np.zeros((0, 0))


def _merge(defaults: dict[str, Any], given: dict[str, Any] | None, what: str) -> dict[str, Any]:
    out = dict(defaults)
    for k, v in (given or {}).items():
        if k not in defaults:
            raise ValueError(f"simulate: unknown {what} parameter {k!r} (known: {', '.join(defaults)})")
        out[k] = v
    return out


def simulate(
    seed: int,
    *,
    world: str | World = "office",
    n_loops: int = 3,
    duration: float | None = None,
    rate: float = 5.0,
    odom_rate: float = 20.0,
    lidar: dict[str, Any] | None = None,
    alpha: ArrayLike = DEFAULT_ALPHA,
    people: int = 0,
    people_speed: float = 0.6,
    landmarks: bool = False,
    n_landmarks: int = 40,
    rb_sensor: dict[str, Any] | None = None,
    robot: dict[str, Any] | None = None,
    visit_rooms: float = 0.5,
    laser_offset: ArrayLike = (0.15, 0.0, 0.0),
    odom_start: str = "true",
    t0: float = 0.0,
) -> SimResult:
    """Simulate a robot run.

    Parameters
    ----------
    seed : int
        Seed of everything random (the office world is ``make_office(seed)``).
    world : {"office", "landmarks"} or World
        ``"office"``: :func:`make_office` ``(seed)``; ``"landmarks"``: :func:`make_landmark_world`
        ``(seed, n_landmarks)``; or a world of your own.
    n_loops : int
        Laps round the world's loops (see :func:`pfslam.sim.robot.plan_route`).
    duration : float, optional
        If given, the run lasts this long (seconds, rounded up to a whole scan period): laps are
        added as needed and the run is cut there; ``n_loops`` is then the minimum number of laps.
    rate : float
        Scan (and landmark observation) rate in Hz.
    odom_rate : float
        Odometry and control rate in Hz, an integer multiple of ``rate``.
    lidar : dict, optional
        Overrides of :data:`DEFAULT_LIDAR` (``n_beams``, ``fov``, ``max_range``, ``sigma``,
        ``p_short``, ``p_dropout``, ``p_rand``, ``lambda_short``).
    alpha : array_like, shape (4,)
        Odometry noise, variance coefficients per odometry step (Thrun Table 5.6).
    people : int
        Number of people walking about (seen by the lidar, not in the map).
    people_speed : float
        Their mean walking speed, m/s.
    landmarks : bool
        Also simulate range-bearing landmark observations (a world without landmarks gets
        ``n_landmarks`` placed uniformly in free space).
    n_landmarks : int
    rb_sensor : dict, optional
        Overrides of the range-bearing sensor parameters (``max_range``, ``fov``, ``sigma_r``,
        ``sigma_b``, ``p_false``, ``p_detect``, ``known_ids``, ``min_range``).
    robot : dict, optional
        Overrides of :data:`DEFAULT_ROBOT` (``radius``, ``margin`` -- planning clearance is
        ``radius + margin`` --, ``v_max``, ``w_max``, ``a_max``, ``alpha_max``, ``lookahead``).
    visit_rooms : float
        Fraction of the rooms the route visits.
    laser_offset : array_like, shape (3,)
        Lidar pose in the robot frame.
    odom_start : {"true", "origin"}
        Odometry frame: starts at the true start pose (odometry frame = world frame at ``t0``), or
        at ``(0, 0, 0)``.
    t0 : float
        Timestamp of the first reading.

    Returns
    -------
    SimResult
    """
    if not rate > 0 or not odom_rate > 0:
        raise ValueError(f"simulate: rate and odom_rate must be > 0, got {rate}, {odom_rate}")
    ratio = odom_rate / rate
    k_sub = int(round(ratio))
    if k_sub < 1 or abs(ratio - k_sub) > 1e-9:
        raise ValueError(f"simulate: odom_rate ({odom_rate}) must be an integer multiple of rate ({rate})")
    if duration is not None and not duration > 0:
        raise ValueError(f"simulate: duration must be > 0, got {duration}")
    if odom_start not in ("true", "origin"):
        raise ValueError(f"simulate: odom_start must be 'true' or 'origin', got {odom_start!r}")
    if people < 0:
        raise ValueError(f"simulate: people must be >= 0, got {people}")
    offset = np.asarray(laser_offset, dtype=np.float64)
    if offset.shape != (3,):
        raise ValueError(f"simulate: laser_offset must have shape (3,), got {offset.shape}")
    alpha = np.asarray(alpha, dtype=np.float64)
    lidar_p = _merge(DEFAULT_LIDAR, lidar, "lidar")
    robot_p = _merge(DEFAULT_ROBOT, robot, "robot")
    rb_defaults = dict(DEFAULT_RB, p_detect=1.0, min_range=0.1, known_ids=True)
    rb_p = _merge(rb_defaults, rb_sensor, "rb_sensor")

    if isinstance(world, str):
        if world == "office":
            world = make_office(seed)
        elif world == "landmarks":
            world = make_landmark_world(seed, n_landmarks)
        else:
            raise ValueError(f"simulate: world must be 'office', 'landmarks' or a World, got {world!r}")
    elif not isinstance(world, World):
        raise ValueError(
            f"simulate: world must be 'office', 'landmarks' or a World, got {type(world).__name__}"
        )

    seq_route, *seqs = np.random.SeedSequence(seed).spawn(6)
    rng_people, rng_odom, rng_lidar, rng_lm, rng_rb = (np.random.default_rng(s) for s in seqs)
    if landmarks and world.landmarks.shape[0] == 0:
        world = world.with_landmarks(world.free_space_sampler(clearance=0.3)(rng_lm, n_landmarks))

    if not world.inside(world.start[None, :2])[0] or world.distance_to_walls(world.start[None, :2])[0] < (
        robot_p["radius"] + robot_p["margin"]
    ):
        raise ValueError(
            f"simulate: the world's start {world.start[:2].tolist()} must be in free space, at least "
            f"radius + margin = {robot_p['radius'] + robot_p['margin']} m from walls"
        )
    # route and true trajectory at the odometry rate
    dt = 1.0 / odom_rate
    planner = GridPlanner(world, clearance=robot_p["radius"] + robot_p["margin"])
    ctrl = {k: robot_p[k] for k in ("v_max", "w_max", "a_max", "alpha_max", "lookahead")}
    laps = n_loops
    while True:
        rng_route = np.random.default_rng(seq_route)  # the same choices on every try
        path, _goals = plan_route(
            world, n_loops=laps, rng=rng_route, planner=planner, visit_rooms=visit_rooms
        )
        true_o, controls = follow_path(path, world.start, dt=dt, **ctrl)
        if duration is None or (true_o.shape[0] - 1) * dt >= duration:
            break
        laps *= 2
    clearance = world.distance_to_walls(true_o[:, :2]).min()
    if clearance < robot_p["radius"]:  # not seen in any tested world; a guard for worlds of your own
        raise RuntimeError(
            f"simulate: the robot came {clearance:.3f} m close to a wall (radius {robot_p['radius']}); "
            "raise robot['margin'] or lower robot['lookahead'] / robot['v_max']"
        )
    if duration is not None:
        n_steps = int(math.floor(duration * odom_rate + 1e-9)) + 1
        true_o, controls = true_o[:n_steps], controls[:n_steps].copy()
        controls[-1] = 0.0
    # pad so that the last odometry time is a scan time
    pad = (-(true_o.shape[0] - 1)) % k_sub
    if pad:
        true_o = np.concatenate([true_o, np.repeat(true_o[-1:], pad, axis=0)])
        controls = np.concatenate([controls, np.zeros((pad, 2))])
    t_o = t0 + np.arange(true_o.shape[0]) * dt
    start = world.start if odom_start == "true" else np.zeros(3)
    odom_o = sample_odometry(true_o, alpha, rng_odom, start=start)

    # scans
    idx = np.arange(0, true_o.shape[0], k_sub)
    times = t_o[idx]
    true_s = true_o[idx]
    odom_s = odom_o[idx]
    crowd = People(people, world, rng_people, speed=people_speed) if people > 0 else None
    sensor = Lidar(
        world,
        **{k: lidar_p[k] for k in ("n_beams", "fov", "max_range", "sigma", "p_short", "p_dropout", "p_rand")},
        lambda_short=lidar_p["lambda_short"],
        offset=offset,
        people=crowd,
    )
    ranges = sensor.scan_many(true_s, times - t0, rng_lidar)
    people_xy = crowd.positions(times - t0) if crowd is not None else np.zeros((times.shape[0], 0, 2))
    laser_s = compose(odom_s, offset)
    angles = sensor.angles.copy()
    angles.setflags(write=False)  # shared by all scans, as the log readers do
    scans = [
        LaserScan(
            timestamp=float(times[k]),
            ranges=ranges[k],
            angles=angles,
            max_range=sensor.max_range,
            laser_pose=laser_s[k],
            odom_pose=odom_s[k].copy(),
            laser_offset=offset.copy(),
        )
        for k in range(times.shape[0])
    ]
    odometry = [
        Odometry(
            timestamp=float(t_o[j]), pose=odom_o[j].copy(), tv=float(controls[j, 0]), rv=float(controls[j, 1])
        )
        for j in range(t_o.shape[0])
    ]

    obs = None
    if landmarks:
        rb = RangeBearingSensor(
            rb_p["max_range"],
            rb_p["fov"],
            rb_p["sigma_r"],
            rb_p["sigma_b"],
            rb_p["p_false"],
            p_detect=rb_p["p_detect"],
            min_range=rb_p["min_range"],
            known_ids=rb_p["known_ids"],
        )
        obs = [
            rb.observe(true_s[k], world.landmarks, float(times[k]), rng_rb, walls=world.walls)
            for k in range(len(idx))
        ]

    params = {
        "seed": int(seed),
        "world": world.name,
        "n_loops": int(n_loops),
        "laps": int(laps),
        "duration": duration,
        "rate": float(rate),
        "odom_rate": float(odom_rate),
        "alpha": alpha.tolist(),
        "lidar": sensor.params(),
        "robot": robot_p,
        "people": int(people),
        "people_speed": float(people_speed),
        "landmarks": bool(landmarks),
        "rb_sensor": rb_p if landmarks else None,
        "visit_rooms": float(visit_rooms),
        "laser_offset": offset.tolist(),
        "odom_start": odom_start,
        "t0": float(t0),
    }
    return SimResult(
        seed=int(seed),
        world=world,
        timestamps=times,
        true_poses=true_s,
        odom_poses=odom_s,
        scans=scans,
        odometry=odometry,
        odom_true_poses=true_o,
        controls=controls,
        landmark_observations=obs,
        people=people_xy,
        laser_offset=offset,
        params=params,
    )


# ----------------------------------------------------------------------------------------------
# files


def carmen_params(result: SimResult) -> dict[str, str]:
    """The ``PARAM`` entries of a simulated log (CARMEN names where there are some), as strings.

    ``robot_frontlaser_offset`` is left out when the laser has a side or angular offset (readers read
    it as ``(x, 0, 0)``; without it they derive the full offset from the two poses of each scan).
    """
    lid = result.params["lidar"]
    off = result.laser_offset
    n = int(lid["n_beams"])
    res = float(np.diff(result.scans[0].angles[:2])[0]) if n > 1 else 0.0
    rob = result.params["robot"]

    def f(x: float) -> str:
        return f"{float(x):.9g}"

    out = {
        "robot_frontlaser_offset": f(off[0]),
        "robot_frontlaser_side_offset": f(off[1]),
        "robot_frontlaser_angular_offset": f(off[2]),
        "laser_front_laser_fov": f(math.degrees(res * (n - 1))),
        "laser_front_laser_resolution": f(math.degrees(res)),
        "laser_front_laser_num_readings": str(n),
        "robot_front_laser_max": f(lid["max_range"]),
        "robot_width": f(2 * rob["radius"]),
        "robot_length": f(2 * rob["radius"]),
        "robot_odometry_rate": f(result.params["odom_rate"]),
        "robot_laser_rate": f(result.params["rate"]),
        "sim_seed": str(result.seed),
        "sim_world": result.world.name,
        "sim_odom_alpha": ",".join(f(a) for a in result.params["alpha"]),
        "sim_lidar_sigma": f(lid["sigma"]),
        "sim_lidar_p_short": f(lid["p_short"]),
        "sim_lidar_p_dropout": f(lid["p_dropout"]),
        "sim_lidar_p_rand": f(lid["p_rand"]),
        "sim_lidar_lambda_short": f(lid["lambda_short"]),
        "sim_people": str(result.params["people"]),
    }
    if off[1] != 0.0 or off[2] != 0.0:
        # readers take robot_frontlaser_offset as an offset (x, 0, 0); with a side or angular offset
        # they must derive the offset from the laser and robot poses of each ROBOTLASER1 line instead
        del out["robot_frontlaser_offset"]
    return out


def _log_records(result: SimResult) -> list:
    """ODOM and scan records in time order (ODOM first at equal times)."""
    items = [(o.timestamp, 0, j, o) for j, o in enumerate(result.odometry)]
    items += [(s.timestamp, 1, k, s) for k, s in enumerate(result.scans)]
    items.sort(key=lambda it: it[:3])
    return [it[3] for it in items]


def write_log(result: SimResult, out_dir: str | Path, *, picture: bool = True) -> dict[str, Path]:
    """Write a simulated run in the formats of real data.

    Files in ``out_dir`` (created):

    * ``log.clf`` -- CARMEN: ``PARAM`` lines (laser geometry, ``robot_frontlaser_offset``, ...,
      ``sim_*`` noise parameters), ``ODOM`` lines at the odometry rate, ``ROBOTLASER1`` per scan.
    * ``groundtruth.tum`` -- true robot poses at every scan time (TUM).
    * ``world.npz`` -- the world (:func:`pfslam.sim.world.load_world`).
    * landmark runs: ``landmarks.csv`` (``id,x,y``, true positions) and ``observations.csv``
      (``timestamp,id,range,bearing``, one row per detection, ``id = -1`` for false or unknown
      ones; bearings in the robot frame, observation times = scan times).
    * ``world.png`` -- walls, true path (and odometry), landmarks and a few scans (``picture``).

    Returns
    -------
    dict
        ``name -> path`` of every file written (keys ``log``, ``groundtruth``, ``world``,
        ``landmarks``, ``observations``, ``picture``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    records = _log_records(result)
    params = carmen_params(result)
    log = out / "log.clf"
    write_carmen(log, records, params=params)
    paths["log"] = log
    gt = out / "groundtruth.tum"
    write_tum(gt, result.timestamps, result.true_poses)
    paths["groundtruth"] = gt
    paths["world"] = result.world.save(out / "world.npz")
    if result.landmark_observations is not None:
        lm = result.world.landmarks
        p = out / "landmarks.csv"
        p.write_text("id,x,y\n" + "".join(f"{i},{x:.6f},{y:.6f}\n" for i, (x, y) in enumerate(lm)))
        paths["landmarks"] = p
        rows = []
        for o in result.landmark_observations:
            for (r, b), i in zip(o.z, o.ids):
                rows.append(f"{o.timestamp:.6f},{int(i)},{r:.6f},{b:.6f}\n")
        p = out / "observations.csv"
        p.write_text("timestamp,id,range,bearing\n" + "".join(rows))
        paths["observations"] = p
    if picture:
        paths["picture"] = plot_run(result, out / "world.png")
    return paths


def plot_run(result: SimResult, path: str | Path, *, n_scans: int = 4) -> Path:
    """Draw the world, the true path, the odometry and ``n_scans`` scans (at true poses) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = result.world
    b = w.bounds
    size = (b[2] - b[0], b[3] - b[1])
    scale = 10.0 / max(size)
    fig, ax = plt.subplots(figsize=(max(4.0, size[0] * scale) + 1.0, max(3.0, size[1] * scale) + 0.5))
    for s in w.solids:
        ax.fill(s[:, 0], s[:, 1], color="0.6", lw=0)
    ax.plot(w.walls[:, [0, 2]].T, w.walls[:, [1, 3]].T, color="k", lw=1.0)
    ax.plot(
        result.odom_poses[:, 0], result.odom_poses[:, 1], color="tab:red", lw=0.6, alpha=0.6, label="odometry"
    )
    ax.plot(result.true_poses[:, 0], result.true_poses[:, 1], color="tab:blue", lw=0.8, label="true path")
    if w.landmarks.shape[0]:
        ax.plot(w.landmarks[:, 0], w.landmarks[:, 1], "*", color="tab:green", ms=6, label="landmarks")
    t = result.true_poses.shape[0]
    colors = plt.get_cmap("viridis")(np.linspace(0.1, 0.9, max(n_scans, 1)))
    for c, k in zip(colors, np.linspace(0, t - 1, n_scans + 2).astype(int)[1:-1]):
        s = result.scans[k]
        ok = s.ranges < s.max_range
        lp = compose(result.true_poses[k], s.laser_offset)
        a = lp[2] + s.angles[ok]
        ax.plot(lp[0] + s.ranges[ok] * np.cos(a), lp[1] + s.ranges[ok] * np.sin(a), ".", color=c, ms=2.0)
        ax.plot(lp[0], lp[1], "o", color=c, ms=4)
    ax.plot(*result.true_poses[0, :2], "k^", ms=7, label="start")
    ax.set_xlim(b[0] - 1.0, b[2] + 1.0)
    ax.set_ylim(b[1] - 1.0, b[3] + 1.0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{w.name}: {len(result.scans)} scans, {result.params.get('people', 0)} people")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
