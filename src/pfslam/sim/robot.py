"""A simulated differential-drive robot: route planning, path following and noisy odometry.

* :class:`GridPlanner` -- A* (Hart, Nilsson & Raphael 1968) on an 8-connected grid of the world's
  free space, inflated by the robot's clearance, with a cost that grows near walls so that paths
  keep to the middle of corridors and doors.
* :func:`plan_route` -- the goals a route visits: round the world's corridor loops ``n_loops``
  times, detouring into rooms whose doors lie along the loop, joined by A* paths.
* :func:`follow_path` -- a lookahead (pure-pursuit style, Coulter 1992) controller with velocity,
  turn-rate and acceleration limits, integrated exactly for constant ``(v, w)`` over each step
  (Thrun et al., *Probabilistic Robotics*, sec. 5.3, eq. 5.9).
* :func:`sample_odometry` -- the robot's odometry: each true increment, decomposed into
  ``(rot1, trans, rot2)``, is corrupted with the noise of the odometry motion model
  (:class:`pfslam.models.OdometryMotionModel`; Thrun et al., sec. 5.4, Table 5.6, ``alpha`` are
  variance coefficients) and chained in the odometry frame.
"""

from __future__ import annotations

import heapq
import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import wrap_angle
from pfslam.models.motion import OdometryMotionModel, decompose

from .world import World

Array = NDArray[np.float64]

__all__ = ["GridPlanner", "follow_path", "odometry_noise_std", "plan_route", "route_goals", "sample_odometry"]


# ----------------------------------------------------------------------------------------------
# A* on a grid


@numba.njit(cache=True)
def _astar(cost, sy, sx, gy, gx):  # pragma: no cover - compiled
    """A* over the 8-connected grid ``cost (H, W)`` (``inf`` = blocked, else >= 1 per cell).

    Edge weight = step length (1 or sqrt 2) x mean cost of the two cells; diagonal steps need both
    side cells open.  Returns the path as flat cell indices from start to goal (empty if none).
    """
    h, w = cost.shape
    n = h * w
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    start = sy * w + sx
    goal = gy * w + gx
    dys = np.array([-1, 1, 0, 0, -1, -1, 1, 1])
    dxs = np.array([0, 0, -1, 1, -1, 1, -1, 1])
    sq2 = math.sqrt(2.0)
    g[start] = 0.0
    heap = [(0.0, 0.0, start)]
    while len(heap) > 0:
        _f, gc, node = heapq.heappop(heap)
        if closed[node]:
            continue
        closed[node] = True
        if node == goal:
            break
        y = node // w
        x = node - y * w
        for k in range(8):
            ny = y + dys[k]
            nx = x + dxs[k]
            if ny < 0 or ny >= h or nx < 0 or nx >= w:
                continue
            nb = ny * w + nx
            if closed[nb] or not np.isfinite(cost[ny, nx]):
                continue
            if k >= 4:
                if not (np.isfinite(cost[y, nx]) and np.isfinite(cost[ny, x])):
                    continue
                step = sq2
            else:
                step = 1.0
            ng = gc + step * 0.5 * (cost[y, x] + cost[ny, nx])
            if ng < g[nb]:
                g[nb] = ng
                parent[nb] = node
                ddx = abs(gx - nx)
                ddy = abs(gy - ny)
                hh = (sq2 - 1.0) * min(ddx, ddy) + max(ddx, ddy)  # octile distance, admissible
                heapq.heappush(heap, (ng + hh, ng, nb))
    if not closed[goal]:
        return np.empty(0, dtype=np.int64)
    m = 0
    node = goal
    while node != -1:
        m += 1
        node = parent[node]
    out = np.empty(m, dtype=np.int64)
    node = goal
    for i in range(m - 1, -1, -1):
        out[i] = node
        node = parent[node]
    return out


class GridPlanner:
    """Shortest paths through a world's free space for a disc of radius ``clearance``.

    Parameters
    ----------
    world : World
    clearance : float
        Minimum distance in metres from path cells to any wall (robot radius plus a margin).
    resolution : float
        Planning grid cell size in metres.
    comfort : float
        Distance from walls in metres below which the cost of a cell rises ...
    comfort_weight : float
        ... linearly up to ``1 + comfort_weight`` at the clearance limit.
    """

    def __init__(
        self,
        world: World,
        *,
        clearance: float = 0.4,
        resolution: float = 0.05,
        comfort: float = 1.0,
        comfort_weight: float = 3.0,
    ) -> None:
        from scipy.ndimage import distance_transform_edt

        if not clearance >= 0 or not resolution > 0:
            raise ValueError("GridPlanner: clearance must be >= 0 and resolution > 0")
        free, origin = world.free_mask(resolution)
        # distance from a cell centre to the nearest blocked cell centre, less half a diagonal for
        # the wall's position inside that cell: a lower bound on the distance to the wall itself
        dist = distance_transform_edt(free) * resolution - 0.5 * math.sqrt(2.0) * resolution
        ok = free & (dist >= clearance)
        cost = 1.0 + comfort_weight * np.clip((comfort - dist) / max(comfort - clearance, 1e-9), 0.0, 1.0)
        self.cost = np.where(ok, cost, np.inf)
        self.origin = origin
        self.resolution = float(resolution)
        self.clearance = float(clearance)
        self.valid = ok
        self._valid_iy, self._valid_ix = np.nonzero(ok)
        if self._valid_ix.size == 0:
            raise ValueError(f"GridPlanner: no free space with clearance {clearance} m")

    def cell(self, xy: ArrayLike) -> tuple[int, int]:
        """The valid cell ``(iy, ix)`` nearest to the point ``xy (2,)``."""
        p = np.asarray(xy, dtype=np.float64)
        ix = int(np.floor((p[0] - self.origin[0]) / self.resolution))
        iy = int(np.floor((p[1] - self.origin[1]) / self.resolution))
        h, w = self.valid.shape
        if 0 <= iy < h and 0 <= ix < w and self.valid[iy, ix]:
            return iy, ix
        d2 = (self._valid_ix - ix) ** 2 + (self._valid_iy - iy) ** 2
        k = int(np.argmin(d2))
        return int(self._valid_iy[k]), int(self._valid_ix[k])

    def cell_centres(self, cells: NDArray[np.int64]) -> Array:
        """World positions ``(K, 2)`` of flat cell indices ``(K,)``."""
        w = self.valid.shape[1]
        iy, ix = np.divmod(cells, w)
        return np.stack(
            [self.origin[0] + (ix + 0.5) * self.resolution, self.origin[1] + (iy + 0.5) * self.resolution],
            axis=1,
        )

    def plan(self, start: ArrayLike, goal: ArrayLike) -> Array:
        """Path ``(K, 2)`` of cell centres from the cell nearest ``start`` to the one nearest ``goal``.

        Raises
        ------
        ValueError
            If the goal cannot be reached.
        """
        sy, sx = self.cell(start)
        gy, gx = self.cell(goal)
        cells = _astar(self.cost, sy, sx, gy, gx)
        if cells.size == 0:
            raise ValueError(f"GridPlanner: no path from {np.asarray(start)} to {np.asarray(goal)}")
        return self.cell_centres(cells)


# ----------------------------------------------------------------------------------------------
# routes


def _nearest_edge(loop: Array, p: Array) -> int:
    """Index ``i`` of the closed-loop edge ``loop[i] -> loop[i+1]`` nearest to ``p``."""
    a = loop
    e = np.roll(loop, -1, axis=0) - a
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-12), 0, 1)
    return int(np.argmin(np.hypot(*(a + t[:, None] * e - p).T)))


def _door_edge(loop: Array, door: Array, reach: float) -> tuple[int, float] | None:
    """``(edge index, position along it in (0, 1))`` of the first loop edge passing within ``reach``
    of ``door`` (perpendicular foot inside the edge), or None."""
    a = loop
    e = np.roll(loop, -1, axis=0) - a
    t = np.einsum("ij,ij->i", door - a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-12)
    d = np.hypot(*(a + t[:, None] * e - door).T)
    ok = np.flatnonzero((t > 0.0) & (t < 1.0) & (d <= reach))
    return (int(ok[0]), float(t[ok[0]])) if ok.size else None


def route_goals(
    world: World, *, n_loops: int, rng: np.random.Generator, visit_rooms: float = 1.0, door_reach: float = 2.0
) -> Array:
    """The sequence of goal points of a route (see :func:`plan_route`), shape ``(G, 2)``.

    The first goal is the start position.
    """
    pos = world.start[:2].copy()
    if not world.loops:
        sampler = world.free_space_sampler(clearance=1.0)
        return np.concatenate([pos[None], sampler(rng, 4 * n_loops)], axis=0)
    laps = [world.loops[k % len(world.loops)] for k in range(n_loops)]
    # rooms: which laps pass their door; assign each chosen room to the least-loaded such lap
    n_rooms = world.rooms.shape[0]
    visits: list[dict[int, list[tuple[float, int]]]] = [{} for _ in laps]  # lap -> edge -> [(t, room)]
    load = [0] * len(laps)
    if n_rooms and visit_rooms > 0 and world.room_doors.shape[0] == n_rooms:
        for r in rng.permutation(n_rooms)[: int(round(visit_rooms * n_rooms))]:
            cands = []
            for li, lp in enumerate(laps):
                hit = _door_edge(lp, world.room_doors[r], door_reach)
                if hit is not None:
                    cands.append((load[li], li, hit))
            if cands:
                _, li, (edge, t) = min(cands)
                visits[li].setdefault(edge, []).append((t, int(r)))
                load[li] += 1
    goals = [pos]
    for li, lp in enumerate(laps):
        k = lp.shape[0]
        i0 = (_nearest_edge(lp, pos) + 1) % k
        for j in range(k):
            edge = (i0 + j) % k
            goals.append(lp[edge])
            goals += [world.rooms[r] for _t, r in sorted(visits[li].get(edge, []))]
        goals.append(lp[i0])
        pos = lp[i0]
    return np.asarray(goals)


def plan_route(
    world: World,
    *,
    n_loops: int = 3,
    rng: np.random.Generator,
    planner: GridPlanner | None = None,
    clearance: float = 0.4,
    visit_rooms: float = 1.0,
) -> tuple[Array, NDArray[np.int64]]:
    """A route through the world's free space that goes round its loops and visits rooms.

    Lap ``k`` goes once round ``world.loops[k % len(world.loops)]`` (corner waypoints as goals),
    and on the way detours into rooms whose door is within 2 m of the lap's loop (each chosen room
    once, spread evenly over the laps).  Consecutive goals are joined by A* paths.  A world without
    loops gets ``4 n_loops`` random goals in free space instead.

    Parameters
    ----------
    world : World
    n_loops : int
        Number of laps (>= 1).
    rng : numpy.random.Generator
        Chooses which rooms are visited in which lap.
    planner : GridPlanner, optional
        Planner to use; default one with the given ``clearance``.
    clearance : float
        Robot radius plus margin in metres (used when ``planner`` is None).
    visit_rooms : float
        Fraction of the rooms to visit (0 = corridors only).

    Returns
    -------
    path : ndarray, shape (K, 2)
        Dense path (grid cell centres; the first point is the start position).
    goal_index : ndarray of int, shape (G,)
        Index into ``path`` of each goal reached.
    """
    if n_loops < 1:
        raise ValueError(f"plan_route: n_loops must be >= 1, got {n_loops}")
    if not 0.0 <= visit_rooms <= 1.0:
        raise ValueError(f"plan_route: visit_rooms must be in [0, 1], got {visit_rooms}")
    planner = planner or GridPlanner(world, clearance=clearance)
    goals = route_goals(world, n_loops=n_loops, rng=rng, visit_rooms=visit_rooms)
    pieces = [world.start[None, :2]]
    goal_index = [0]
    n = 1
    prev = goals[0]
    for g in goals[1:]:
        leg = planner.plan(prev, g)
        if np.allclose(leg[0], pieces[-1][-1]):
            leg = leg[1:]
        if leg.shape[0]:
            pieces.append(leg)
            n += leg.shape[0]
        goal_index.append(n - 1)
        prev = g
    return np.concatenate(pieces, axis=0), np.asarray(goal_index, dtype=np.int64)


# ----------------------------------------------------------------------------------------------
# path following


def _speed_profile(path: Array, s: Array, v_max: float, a_max: float, window: float) -> Array:
    """Speed limit at each path point from the heading change over ``+-window`` (stop at reversals)."""
    n = path.shape[0]
    i_back = np.clip(np.searchsorted(s, s - window), 0, n - 1)
    i_fwd = np.clip(np.searchsorted(s, s + window), 0, n - 1)
    d_in = path - path[i_back]
    d_out = path[i_fwd] - path
    h_in = np.arctan2(d_in[:, 1], d_in[:, 0])
    h_out = np.arctan2(d_out[:, 1], d_out[:, 0])
    valid = (np.hypot(*d_in.T) > 1e-9) & (np.hypot(*d_out.T) > 1e-9)
    turn = np.where(valid, np.abs(wrap_angle(h_out - h_in)), 0.0)
    v = v_max * np.clip(1.0 - turn / (0.6 * np.pi), 0.0, 1.0)
    v[-1] = 0.0
    for i in range(n - 2, -1, -1):  # decelerate in time for every limit ahead
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a_max * (s[i + 1] - s[i])))
    return v


def follow_path(
    path: ArrayLike,
    start_pose: ArrayLike,
    *,
    dt: float = 0.05,
    v_max: float = 0.7,
    w_max: float = 1.2,
    a_max: float = 0.6,
    alpha_max: float = 3.0,
    lookahead: float = 0.5,
    heading_gain: float = 2.5,
    v_min: float = 0.05,
    max_steps: int | None = None,
) -> tuple[Array, Array]:
    """Drive a differential-drive robot along a path.

    Each step the robot steers towards the path point ``lookahead`` metres of arc ahead of its
    progress point: ``w = heading_gain * alpha`` (``alpha`` = bearing of that point), ``v`` from a
    speed profile that slows for turns and stops at reversals, reduced with ``cos(alpha)`` and zero
    (turn on the spot) when ``|alpha| > pi/4``.  Both are limited in magnitude and rate, then the
    pose is advanced exactly along the arc of constant ``(v, w)``.

    Parameters
    ----------
    path : array_like, shape (K, 2)
        Path points, e.g. from :func:`plan_route`.
    start_pose : array_like, shape (3,)
    dt : float
        Control (and output) period in seconds.
    v_max, w_max : float
        Speed limits [m/s], [rad/s].
    a_max, alpha_max : float
        Acceleration limits [m/s^2], [rad/s^2].
    lookahead : float
        Lookahead distance along the path [m].
    heading_gain : float
        Proportional gain from heading error to turn rate [1/s].
    v_min : float
        Minimum forward speed while still making progress (avoids creeping to a stop early).
    max_steps : int, optional
        Safety limit on the number of steps (default: 20 x the time at ``v_max``, + 10 min).

    Returns
    -------
    poses : ndarray, shape (T, 3)
        True poses at times ``k dt``, ``poses[0] = start_pose``.
    controls : ndarray, shape (T, 2)
        ``(v, w)`` applied from ``poses[k]`` to ``poses[k + 1]`` (last row zero).

    Raises
    ------
    RuntimeError
        If the end is not reached within ``max_steps``.
    """
    path = np.asarray(path, dtype=np.float64)
    start_pose = np.asarray(start_pose, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 1:
        raise ValueError(f"follow_path: path must have shape (K >= 1, 2), got {path.shape}")
    if start_pose.shape != (3,):
        raise ValueError(f"follow_path: start_pose must have shape (3,), got {start_pose.shape}")
    if not (dt > 0 and v_max > 0 and w_max > 0 and a_max > 0 and alpha_max > 0 and lookahead > 0):
        raise ValueError("follow_path: dt, v_max, w_max, a_max, alpha_max and lookahead must be > 0")
    keep = np.concatenate([[True], np.hypot(*np.diff(path, axis=0).T) > 1e-9])
    path = path[keep]
    if path.shape[0] == 1:
        return start_pose[None].copy(), np.zeros((1, 2))
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    total = float(s[-1])
    v_lim = _speed_profile(path, s, v_max, a_max, window=0.5)
    if max_steps is None:
        max_steps = int(20 * total / (v_max * dt)) + int(600 / dt)
    n = path.shape[0]
    px = path[:, 0].tolist()
    py = path[:, 1].tolist()
    sl = s.tolist()
    vl = v_lim.tolist()
    x, y, th = (float(v) for v in start_pose)
    v = w = 0.0
    i = 0
    poses = [(x, y, th)]
    controls = []
    dv = a_max * dt
    dw = alpha_max * dt
    for _ in range(max_steps):
        # progress: nearest path point within the next metre of arc (never backwards)
        best = (px[i] - x) ** 2 + (py[i] - y) ** 2
        j = i + 1
        while j < n and sl[j] <= sl[i] + 1.0:
            d2 = (px[j] - x) ** 2 + (py[j] - y) ** 2
            if d2 < best:
                best, i = d2, j
            j += 1
        d_end = math.hypot(px[-1] - x, py[-1] - y)
        if i == n - 1 and d_end < 0.1 and v < 1e-6 + dv:
            break
        t = i
        while t < n - 1 and sl[t] < sl[i] + lookahead:
            t += 1
        alpha = math.atan2(py[t] - y, px[t] - x) - th
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        if i == n - 1 and d_end < 0.1:
            v_des, w_des = 0.0, 0.0
        else:
            w_des = max(-w_max, min(w_max, heading_gain * alpha))
            if abs(alpha) > math.pi / 4:
                v_des = 0.0
            else:
                v_des = vl[i] * math.cos(2.0 * alpha)
                v_des = max(v_des, min(v_min, d_end))
                v_des = min(v_des, math.sqrt(2.0 * a_max * d_end))
        v = max(v - dv, min(v + dv, v_des))
        w = max(w - dw, min(w + dw, w_des))
        if abs(w) > 1e-9:
            r = v / w
            x += r * (math.sin(th + w * dt) - math.sin(th))
            y += r * (math.cos(th) - math.cos(th + w * dt))
        else:
            x += v * dt * math.cos(th)
            y += v * dt * math.sin(th)
        th = (th + w * dt + math.pi) % (2 * math.pi) - math.pi
        controls.append((v, w))
        poses.append((x, y, th))
    else:
        raise RuntimeError(f"follow_path: end of the path not reached in {max_steps} steps")
    controls.append((0.0, 0.0))
    return np.asarray(poses), np.asarray(controls)


# ----------------------------------------------------------------------------------------------
# odometry


def odometry_noise_std(d: ArrayLike, model: OdometryMotionModel) -> Array:
    """Standard deviations ``(..., 3)`` of the ``(rot1, trans, rot2)`` noise at decompositions ``d (..., 3)``.

    The variances of :class:`pfslam.models.OdometryMotionModel` (Thrun Table 5.6 with ``min_var``):
    ``a1 rot1^2 + a2 trans^2``, ``a3 trans^2 + a4 (rot1^2 + rot2^2)``, ``a1 rot2^2 + a2 trans^2``.
    """
    d = np.asarray(d, dtype=np.float64)
    a1, a2, a3, a4 = model.alpha
    r1, t, r2 = d[..., 0] ** 2, d[..., 1] ** 2, d[..., 2] ** 2
    var = np.stack([a1 * r1 + a2 * t, a3 * t + a4 * (r1 + r2), a1 * r2 + a2 * t], axis=-1)
    return np.sqrt(var + model.min_var)


def sample_odometry(
    true_poses: ArrayLike,
    alpha: ArrayLike,
    rng: np.random.Generator,
    *,
    start: ArrayLike | None = None,
) -> Array:
    """The odometry pose chain of a robot that moved along ``true_poses``.

    Each true increment ``true[k-1] -> true[k]`` is decomposed into ``(rot1, trans, rot2)``
    (:func:`pfslam.models.motion.decompose`), corrupted with zero-mean Gaussian noise of the
    variances of ``OdometryMotionModel(alpha)`` (:func:`odometry_noise_std`), and the noisy
    increments are chained (:func:`pfslam.models.motion.compose_increment`) from ``start``.  This
    is the model's sampler run with the true motion as the control, so the odometry increments have
    exactly the noise the model predicts for them.  The noise is drawn per increment: the drift over
    a path grows as the odometry rate falls (variance per metre ~ ``alpha * step length``).

    Parameters
    ----------
    true_poses : array_like, shape (T, 3)
    alpha : array_like, shape (4,)
        ``(a1, a2, a3, a4)``: rotation from rotation, rotation from translation, translation from
        translation, translation from rotation (variance coefficients, Thrun Table 5.6).
    rng : numpy.random.Generator
        Draws ``(T - 1, 3)`` standard normals.
    start : array_like, shape (3,), optional
        First odometry pose.  Default: the true start pose (odometry frame = world frame at t=0).

    Returns
    -------
    ndarray, shape (T, 3)
        Odometry poses, ``[0] = start``.
    """
    tp = np.asarray(true_poses, dtype=np.float64)
    if tp.ndim != 2 or tp.shape[1] != 3 or tp.shape[0] < 1:
        raise ValueError(f"sample_odometry: true_poses must have shape (T >= 1, 3), got {tp.shape}")
    model = OdometryMotionModel(tuple(np.asarray(alpha, dtype=np.float64).reshape(-1)))
    x0 = tp[0].copy() if start is None else np.asarray(start, dtype=np.float64)
    if x0.shape != (3,):
        raise ValueError(f"sample_odometry: start must have shape (3,), got {x0.shape}")
    d = decompose(tp[:-1], tp[1:], trans_eps=model.trans_eps)
    noisy = d + odometry_noise_std(d, model) * rng.standard_normal(d.shape)
    r1, tr, r2 = noisy[:, 0], noisy[:, 1], noisy[:, 2]
    # compose_increment applied in sequence, written as running sums
    th_after = x0[2] + np.cumsum(r1 + r2)
    heading = np.concatenate([[x0[2]], th_after[:-1]]) + r1
    out = np.empty_like(tp)
    out[0] = x0
    out[1:, 0] = x0[0] + np.cumsum(tr * np.cos(heading))
    out[1:, 1] = x0[1] + np.cumsum(tr * np.sin(heading))
    out[1:, 2] = th_after
    out[:, 2] = wrap_angle(out[:, 2])
    return out
