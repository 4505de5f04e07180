"""The demo picture: simulated world with the robot's path and some scans, and the map built from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_world_scans_map(result, grid, path, *, n_scans: int = 6, title: str | None = None) -> Path:
    """Two panels: the world (walls, true path, a few lidar scans) and the occupancy grid.

    Parameters
    ----------
    result : pfslam.sim.SimResult
    grid : pfslam.maps.OccupancyGrid
    path : path of the PNG to write
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure


    fig = Figure(figsize=(13, 5.6), dpi=100)
    FigureCanvasAgg(fig)
    ax0, ax1 = fig.subplots(1, 2)
    w = result.world
    tp = result.true_poses
    _draw_world(ax0, result, n_scans)
    bx0, by0, bx1, by1 = np.asarray(w.bounds, dtype=float).ravel()[:4]
    ax0.set_xlim(bx0 - 1, bx1 + 1)
    ax0.set_ylim(by0 - 1, by1 + 1)
    ax0.set_aspect("equal")
    ax0.set_title(f"simulated world, true path, {n_scans} of {len(result.scans)} scans")
    ax0.legend(loc="upper right", fontsize=7)
    crop = grid.crop_to_known(4)
    x0, y0, x1, y1 = crop.bounds
    ax1.imshow(1.0 - crop.probability(), cmap="gray", origin="lower", extent=(x0, x1, y0, y1), vmin=0, vmax=1)
    ax1.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=0.5, alpha=0.6)
    ax1.set_title("occupancy grid from the log (known poses)")
    for ax in (ax0, ax1):
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    ax1.set_xlim(ax0.get_xlim())
    ax1.set_ylim(ax0.get_ylim())
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def _draw_world(ax, result, n_scans: int) -> None:
    """Walls, the true path, ``n_scans`` evenly spaced lidar scans and the people at t = 0."""
    from pfslam.geometry import compose, transform_points

    for x1, y1, x2, y2 in result.world.walls:
        ax.plot([x1, x2], [y1, y2], color="k", lw=1.0)
    tp = result.true_poses
    ax.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=0.8, label="true path")
    idx = np.linspace(0, len(result.scans) - 1, n_scans).astype(int)
    colors = ["tab:red", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive"]
    for c, k in zip(colors * 4, idx):
        s = result.scans[k]
        ok = s.ranges < s.max_range
        lp = compose(tp[k], s.laser_offset)
        pts = transform_points(
            lp, np.stack([s.ranges[ok] * np.cos(s.angles[ok]), s.ranges[ok] * np.sin(s.angles[ok])], -1)
        )
        ax.scatter(pts[:, 0], pts[:, 1], s=1.5, color=c)
        ax.plot(*tp[k, :2], "o", color=c, ms=4)
    if result.people is not None and result.people.size:
        ax.scatter(result.people[0, :, 0], result.people[0, :, 1], s=20, color="m", label="people (t=0)")


def _draw_grid(ax, grid, bounds) -> None:
    """The occupancy probability of ``grid`` (free white, occupied black), limited to ``bounds``."""
    crop = grid.crop_to_known(4)
    x0, y0, x1, y1 = crop.bounds
    ax.imshow(1.0 - crop.probability(), cmap="gray", origin="lower", extent=(x0, x1, y0, y1), vmin=0, vmax=1)
    bx0, by0, bx1, by1 = bounds
    ax.set_xlim(bx0 - 1, bx1 + 1)
    ax.set_ylim(by0 - 1, by1 + 1)
    ax.set_aspect("equal")


def plot_demo(
    result,
    path,
    *,
    slam_grid=None,
    slam_t=None,
    slam_poses=None,
    known_grid=None,
    particles: int | None = None,
    n_scans: int = 6,
    title: str | None = None,
) -> Path:
    """The demo picture: world, SLAM map and trajectory against ground truth, error over time, known-pose map.

    Four panels: (a) the simulated world with its walls, the true path, ``n_scans`` lidar scans and the
    people at the start; (b) the grid SLAM map (best particle) with the SLAM trajectory, the ground
    truth and the odometry, all in the map frame (the odometry frame, which starts at the true start
    pose); (c) the position error over time of SLAM and of odometry after SE(2) alignment onto the
    ground truth (:func:`pfslam.eval.ate`), log scale; (d) the map built with the known poses.
    Panels whose inputs are missing (an interrupted run) are left empty with a note.

    Parameters
    ----------
    result : pfslam.sim.SimResult
        The simulated run (world, true and odometry poses, scans, people).
    path : path of the PNG to write
    slam_grid : pfslam.maps.OccupancyGrid, optional
        The SLAM map.
    slam_t : ndarray, shape (T,), optional
        Timestamps of the SLAM poses.
    slam_poses : ndarray, shape (T, 3), optional
        SLAM robot poses (a prefix of the run if it was interrupted).
    known_grid : pfslam.maps.OccupancyGrid, optional
        The map from the known poses.
    particles : int, optional
        Number of particles, for the panel title.
    n_scans : int
        Scans drawn in panel (a).
    title : str, optional

    Returns
    -------
    Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pfslam.eval import ate

    have_slam = slam_t is not None and slam_poses is not None
    if have_slam:
        slam_t = np.asarray(slam_t, dtype=np.float64)
        slam_poses = np.asarray(slam_poses, dtype=np.float64)
        if slam_poses.ndim != 2 or slam_poses.shape[1] != 3 or slam_t.shape != (slam_poses.shape[0],):
            raise ValueError(
                "slam_t, slam_poses: expected shapes (T,) and (T, 3), "
                f"got {slam_t.shape} and {slam_poses.shape}"
            )
    fig = Figure(figsize=(13, 10.4), dpi=100)
    FigureCanvasAgg(fig)
    (ax0, ax1), (ax2, ax3) = fig.subplots(2, 2)
    w = result.world
    bounds = tuple(float(v) for v in np.asarray(w.bounds, dtype=float).ravel()[:4])
    tp = result.true_poses
    op = result.odom_poses

    # (a) world, path, scans, people
    _draw_world(ax0, result, n_scans)
    ax0.set_xlim(bounds[0] - 1, bounds[2] + 1)
    ax0.set_ylim(bounds[1] - 1, bounds[3] + 1)
    ax0.set_aspect("equal")
    ax0.set_title(f"(a) simulated world, true path, {n_scans} of {len(result.scans)} scans")
    ax0.legend(loc="upper right", fontsize=7)

    # (b) SLAM map and trajectories
    if slam_grid is not None:
        _draw_grid(ax1, slam_grid, bounds)
    else:
        ax1.text(0.5, 0.5, "no SLAM map", ha="center", va="center", transform=ax1.transAxes)
    ax1.plot(op[:, 0], op[:, 1], color="0.55", lw=0.6, ls="--", label="odometry")
    e_slam = e_odom = None
    if have_slam and slam_poses.shape[0]:
        ax1.plot(slam_poses[:, 0], slam_poses[:, 1], color="tab:red", lw=1.4, label="grid SLAM")
        e_slam = ate(slam_t, slam_poses, result.timestamps, tp)
        n = slam_poses.shape[0]
        e_odom = ate(result.timestamps[:n], op[:n], result.timestamps, tp)
    ax1.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=0.5, label="ground truth")
    name = f"grid SLAM, {particles} particles" if particles else "grid SLAM"
    if e_slam is not None:
        s_sl, s_od = e_slam.summary(), e_odom.summary()
        name += f": ATE {100 * s_sl['ate_rmse']:.1f} cm (odometry {s_od['ate_rmse']:.2f} m)"
    ax1.set_title(f"(b) {name}")
    ax1.legend(loc="upper right", fontsize=7)
    if slam_grid is None:
        ax1.set_xlim(bounds[0] - 1, bounds[2] + 1)
        ax1.set_ylim(bounds[1] - 1, bounds[3] + 1)
        ax1.set_aspect("equal")

    # (c) error over time
    if e_slam is not None:
        t_ref = result.timestamps[0]
        ax2.semilogy(
            e_odom.t - t_ref, np.maximum(e_odom.error_xy, 1e-4), color="0.45", lw=0.8, label="odometry"
        )
        ax2.semilogy(
            e_slam.t - t_ref, np.maximum(e_slam.error_xy, 1e-4), color="tab:red", lw=0.8, label="grid SLAM"
        )
        ax2.axhline(0.05, color="k", lw=0.6, ls=":", label="5 cm")
        ax2.legend(loc="lower right", fontsize=7)
        ax2.set_xlabel("time [s]")
        ax2.set_ylabel("position error after alignment [m]")
        ax2.grid(True, which="both", lw=0.3, alpha=0.5)
    else:
        ax2.text(0.5, 0.5, "no SLAM run", ha="center", va="center", transform=ax2.transAxes)
    ax2.set_title("(c) position error against ground truth (ATE, SE(2)-aligned)")

    # (d) known-pose map
    if known_grid is not None:
        _draw_grid(ax3, known_grid, bounds)
        ax3.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=0.5, alpha=0.6)
    else:
        ax3.text(0.5, 0.5, "no map from known poses", ha="center", va="center", transform=ax3.transAxes)
    ax3.set_title("(d) map from the known (true) poses, for reference")
    for ax in (ax0, ax1, ax3):
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path
