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

    from pfslam.geometry import compose, transform_points

    fig = Figure(figsize=(13, 5.6), dpi=100)
    FigureCanvasAgg(fig)
    ax0, ax1 = fig.subplots(1, 2)
    w = result.world
    for x1, y1, x2, y2 in w.walls:
        ax0.plot([x1, x2], [y1, y2], color="k", lw=1.0)
    tp = result.true_poses
    ax0.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=0.8, label="true path")
    idx = np.linspace(0, len(result.scans) - 1, n_scans).astype(int)
    colors = ["tab:red", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive"]
    for c, k in zip(colors * 4, idx):
        s = result.scans[k]
        ok = s.ranges < s.max_range
        lp = compose(tp[k], s.laser_offset)
        pts = transform_points(
            lp, np.stack([s.ranges[ok] * np.cos(s.angles[ok]), s.ranges[ok] * np.sin(s.angles[ok])], -1)
        )
        ax0.scatter(pts[:, 0], pts[:, 1], s=1.5, color=c)
        ax0.plot(*tp[k, :2], "o", color=c, ms=4)
    if result.people is not None and result.people.size:
        ax0.scatter(result.people[0, :, 0], result.people[0, :, 1], s=20, color="m", label="people (t=0)")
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
