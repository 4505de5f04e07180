"""Simulated 2-D worlds: wall segments, solid clutter and point landmarks.

A :class:`World` is a set of zero-thickness wall line segments ``(S, 4)`` = ``(x1, y1, x2, y2)``,
optional filled obstacles ("solids", closed polygons whose edges are also walls) and optional point
landmarks ``(L, 2)``.  It carries the few facts a route planner needs (room points to visit, closed
corridor loops, a start pose) so that :mod:`pfslam.sim.robot` can drive round it.

Two seeded generators build worlds for the examples and tests:

* :func:`make_office` -- a procedural office floor: rooms off a ring corridor with a cross
  corridor (so there are three corridor loops for loop closing), doors as gaps in walls, boxes and
  pillars in the rooms.  Every free cell is reachable from the start.
* :func:`make_landmark_world` -- an open walled area with point landmarks (and optionally a few
  free-standing walls) for landmark SLAM (FastSLAM, Montemerlo et al. 2002; Thrun et al.,
  *Probabilistic Robotics*, ch. 13).

Rasterization (:meth:`World.rasterize`) marks every grid cell a wall passes through (a supercover
traversal, Amanatides & Woo 1987, "A fast voxel traversal algorithm for ray tracing") and fills the
solids, in the grid layout of ``docs/design.md`` (``[iy, ix]``, origin = corner of cell ``(0, 0)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["World", "load_world", "make_landmark_world", "make_office", "point_segment_distance"]


# ----------------------------------------------------------------------------------------------
# kernels


@numba.njit(cache=True)
def _rasterize_segments(segs, x0, y0, res, out):  # pragma: no cover - compiled
    """Mark in ``out[iy, ix]`` every cell that one of the segments ``(S, 4)`` passes through."""
    h, w = out.shape
    for k in range(segs.shape[0]):
        gx0 = (segs[k, 0] - x0) / res
        gy0 = (segs[k, 1] - y0) / res
        gx1 = (segs[k, 2] - x0) / res
        gy1 = (segs[k, 3] - y0) / res
        ix = int(np.floor(gx0))
        iy = int(np.floor(gy0))
        ix_end = int(np.floor(gx1))
        iy_end = int(np.floor(gy1))
        dx = gx1 - gx0
        dy = gy1 - gy0
        if dx > 0:
            step_x = 1
            t_max_x = (ix + 1 - gx0) / dx
            t_dx = 1.0 / dx
        elif dx < 0:
            step_x = -1
            t_max_x = (ix - gx0) / dx
            t_dx = -1.0 / dx
        else:
            step_x = 0
            t_max_x = np.inf
            t_dx = np.inf
        if dy > 0:
            step_y = 1
            t_max_y = (iy + 1 - gy0) / dy
            t_dy = 1.0 / dy
        elif dy < 0:
            step_y = -1
            t_max_y = (iy - gy0) / dy
            t_dy = -1.0 / dy
        else:
            step_y = 0
            t_max_y = np.inf
            t_dy = np.inf
        n = abs(ix_end - ix) + abs(iy_end - iy)
        if 0 <= ix < w and 0 <= iy < h:
            out[iy, ix] = True
        for _ in range(n):
            if t_max_x < t_max_y:
                ix += step_x
                t_max_x += t_dx
            else:
                iy += step_y
                t_max_y += t_dy
            if 0 <= ix < w and 0 <= iy < h:
                out[iy, ix] = True


def _points_in_polygon(px: Array, py: Array, poly: Array) -> NDArray[np.bool_]:
    """Even-odd rule: which points ``(px, py)`` (any equal shapes) lie inside ``poly (P, 2)``."""
    inside = np.zeros(px.shape, dtype=bool)
    xj, yj = poly[-1]
    for xi, yi in poly:
        crosses = (yi > py) != (yj > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = (xj - xi) * (py - yi) / (yj - yi) + xi
        inside ^= crosses & (px < x_at)
        xj, yj = xi, yi
    return inside


def _polygon_edges(poly: Array) -> Array:
    """Closed polygon ``(P, 2)`` -> its edges ``(P, 4)``."""
    nxt = np.roll(poly, -1, axis=0)
    return np.concatenate([poly, nxt], axis=1)


@numba.njit(cache=True)
def _point_segment_distance(pts, segs, out):  # pragma: no cover - compiled
    for i in range(pts.shape[0]):
        px = pts[i, 0]
        py = pts[i, 1]
        best = np.inf
        for k in range(segs.shape[0]):
            ax = segs[k, 0]
            ay = segs[k, 1]
            ex = segs[k, 2] - ax
            ey = segs[k, 3] - ay
            ee = ex * ex + ey * ey
            t = 0.0
            if ee > 0.0:
                t = ((px - ax) * ex + (py - ay) * ey) / ee
                t = min(1.0, max(0.0, t))
            dx = ax + t * ex - px
            dy = ay + t * ey - py
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
        out[i] = np.sqrt(best)


def point_segment_distance(points: ArrayLike, segs: ArrayLike) -> Array:
    """Euclidean distance of each point to the nearest of a set of segments.

    Parameters
    ----------
    points : array_like, shape (N, 2)
    segs : array_like, shape (S, 4)
        ``(x1, y1, x2, y2)``.

    Returns
    -------
    ndarray, shape (N,)
        ``inf`` where there are no segments.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    segs = np.ascontiguousarray(segs, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points: expected shape (N, 2), got {pts.shape}")
    if segs.ndim != 2 or segs.shape[1] != 4:
        raise ValueError(f"segs: expected shape (S, 4), got {segs.shape}")
    out = np.empty(pts.shape[0])
    _point_segment_distance(pts, segs, out)
    return out


# ----------------------------------------------------------------------------------------------
# the world


def _empty(shape: tuple[int, ...]) -> Array:
    return np.zeros(shape, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class World:
    """A 2-D world of wall segments, filled obstacles and point landmarks.

    Attributes
    ----------
    walls : ndarray, shape (S, 4)
        Wall segments ``(x1, y1, x2, y2)`` in metres, including the edges of ``solids``.
    landmarks : ndarray, shape (L, 2)
        Point landmarks (may be empty); landmark ``i`` has id ``i``.
    boundary : ndarray, shape (P, 2) or None
        Closed outer boundary polygon; free space is inside it.  ``None``: the bounding box.
    solids : tuple of ndarray, each shape (K, 2)
        Filled obstacles (boxes, pillars) as closed polygons; their interiors are occupied.
    rooms : ndarray, shape (R, 2)
        Points inside rooms that a route should visit (away from clutter).
    room_doors : ndarray, shape (R, 2)
        The door (on the corridor side) of each room, used to order visits along a loop.
    loops : tuple of ndarray, each shape (K, 2)
        Closed loops of corridor waypoints (in driving order) that a route goes round.
    start : ndarray, shape (3,)
        Start pose of the robot ``(x, y, theta)``.
    name : str
    """

    walls: Array
    landmarks: Array = field(default_factory=lambda: _empty((0, 2)))
    boundary: Array | None = None
    solids: tuple[Array, ...] = ()
    rooms: Array = field(default_factory=lambda: _empty((0, 2)))
    room_doors: Array = field(default_factory=lambda: _empty((0, 2)))
    loops: tuple[Array, ...] = ()
    start: Array = field(default_factory=lambda: _empty((3,)))
    name: str = "world"

    def __post_init__(self) -> None:
        def arr(name: str, shape_tail: tuple[int, ...]) -> None:
            a = np.ascontiguousarray(np.asarray(getattr(self, name), dtype=np.float64))
            if a.size == 0:
                a = a.reshape((0,) + shape_tail)
            if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
                raise ValueError(
                    f"World.{name}: expected shape (n, {', '.join(map(str, shape_tail))}), got {a.shape}"
                )
            object.__setattr__(self, name, a)

        arr("walls", (4,))
        arr("landmarks", (2,))
        arr("rooms", (2,))
        arr("room_doors", (2,))
        if self.room_doors.shape[0] not in (0, self.rooms.shape[0]):
            raise ValueError("World.room_doors: one door per room expected")
        if self.boundary is not None:
            b = np.asarray(self.boundary, dtype=np.float64)
            if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 3:
                raise ValueError(f"World.boundary: expected a polygon of shape (P >= 3, 2), got {b.shape}")
            object.__setattr__(self, "boundary", b)
        solids = tuple(np.asarray(s, dtype=np.float64) for s in self.solids)
        for s in solids:
            if s.ndim != 2 or s.shape[1] != 2 or s.shape[0] < 3:
                raise ValueError(f"World.solids: expected polygons of shape (K >= 3, 2), got {s.shape}")
        object.__setattr__(self, "solids", solids)
        loops = tuple(np.asarray(lp, dtype=np.float64) for lp in self.loops)
        for lp in loops:
            if lp.ndim != 2 or lp.shape[1] != 2 or lp.shape[0] < 2:
                raise ValueError(
                    f"World.loops: expected waypoint arrays of shape (K >= 2, 2), got {lp.shape}"
                )
        object.__setattr__(self, "loops", loops)
        st = np.asarray(self.start, dtype=np.float64)
        if st.shape != (3,):
            raise ValueError(f"World.start: expected shape (3,), got {st.shape}")
        object.__setattr__(self, "start", st)
        if self.walls.shape[0] == 0 and self.boundary is None and self.landmarks.shape[0] == 0:
            raise ValueError("World: needs walls, a boundary or landmarks to have any extent")

    # -- geometry --------------------------------------------------------------------------

    @property
    def bounds(self) -> Array:
        """``(xmin, ymin, xmax, ymax)`` of walls, boundary and landmarks, shape (4,)."""
        pts = [self.walls[:, :2], self.walls[:, 2:], self.landmarks]
        if self.boundary is not None:
            pts.append(self.boundary)
        p = np.concatenate(pts, axis=0)
        return np.array([p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()])

    def with_landmarks(self, landmarks: ArrayLike) -> World:
        """A copy of this world with the given landmarks ``(L, 2)``."""
        return replace(self, landmarks=np.asarray(landmarks, dtype=np.float64).reshape(-1, 2))

    def distance_to_walls(self, points: ArrayLike) -> Array:
        """Exact distance of points ``(N, 2)`` to the nearest wall (or solid edge) -> ``(N,)``."""
        return point_segment_distance(points, self.walls)

    def inside(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether points ``(N, 2)`` are inside the boundary and outside every solid -> ``(N,)``."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"points: expected shape (N, 2), got {p.shape}")
        if self.boundary is not None:
            ok = _points_in_polygon(p[:, 0], p[:, 1], self.boundary)
        else:
            b = self.bounds
            ok = (p[:, 0] >= b[0]) & (p[:, 0] <= b[2]) & (p[:, 1] >= b[1]) & (p[:, 1] <= b[3])
        for s in self.solids:
            ok &= ~_points_in_polygon(p[:, 0], p[:, 1], s)
        return ok

    # -- rasters ---------------------------------------------------------------------------

    def grid_frame(self, resolution: float, margin: float = 1.0) -> tuple[Array, tuple[int, int]]:
        """Origin ``(2,)`` (a multiple of ``resolution``) and shape ``(H, W)`` of the world's grid."""
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0, got {resolution}")
        b = self.bounds
        x0 = np.floor((b[0] - margin) / resolution) * resolution
        y0 = np.floor((b[1] - margin) / resolution) * resolution
        w = int(np.ceil((b[2] + margin - x0) / resolution))
        h = int(np.ceil((b[3] + margin - y0) / resolution))
        return np.array([x0, y0]), (h, w)

    def rasterize(self, resolution: float = 0.05, margin: float = 1.0) -> tuple[NDArray[np.bool_], Array]:
        """Occupied cells of the walls and solids.

        Parameters
        ----------
        resolution : float
            Cell size in metres.
        margin : float
            Free border around :attr:`bounds` in metres.

        Returns
        -------
        occupied : ndarray of bool, shape (H, W)
            Indexed ``[iy, ix]``; every cell a wall passes through and every cell whose centre is
            inside a solid.
        origin : ndarray, shape (2,)
            World position of the outer corner of cell ``(0, 0)``.
        """
        origin, (h, w) = self.grid_frame(resolution, margin)
        occ = np.zeros((h, w), dtype=np.bool_)
        _rasterize_segments(self.walls, float(origin[0]), float(origin[1]), float(resolution), occ)
        for s in self.solids:
            lo = np.floor((s.min(axis=0) - origin) / resolution).astype(int)
            hi = np.ceil((s.max(axis=0) - origin) / resolution).astype(int)
            lo = np.maximum(lo, 0)
            hi = np.minimum(hi, [w, h])
            ix = np.arange(lo[0], hi[0])
            iy = np.arange(lo[1], hi[1])
            cx = origin[0] + (ix + 0.5) * resolution
            cy = origin[1] + (iy + 0.5) * resolution
            gx, gy = np.meshgrid(cx, cy)
            occ[lo[1] : hi[1], lo[0] : hi[0]] |= _points_in_polygon(gx, gy, s)
        return occ, origin

    def free_mask(self, resolution: float = 0.05, margin: float = 1.0) -> tuple[NDArray[np.bool_], Array]:
        """Free cells: centre inside the boundary and not occupied.  ``-> (free (H, W), origin (2,))``."""
        occ, origin = self.rasterize(resolution, margin)
        return self._inside_mask(occ.shape, origin, resolution) & ~occ, origin

    def _inside_mask(self, shape: tuple[int, int], origin: Array, resolution: float) -> NDArray[np.bool_]:
        h, w = shape
        if self.boundary is None:
            return np.ones((h, w), dtype=bool)
        cx = origin[0] + (np.arange(w) + 0.5) * resolution
        cy = origin[1] + (np.arange(h) + 0.5) * resolution
        gx, gy = np.meshgrid(cx, cy)
        return _points_in_polygon(gx, gy, self.boundary)

    def to_grid(self, resolution: float = 0.05, margin: float = 1.0, *, unknown_outside: bool = True):
        """The world as a :class:`pfslam.maps.OccupancyGrid`.

        Walls and solids are occupied; the rest inside the boundary is free; outside the boundary
        is unknown (log odds 0), or free with ``unknown_outside=False``.

        Parameters
        ----------
        resolution : float
            Cell size in metres.
        margin : float
            Border around :attr:`bounds` in metres.
        unknown_outside : bool
            Leave the cells outside the boundary unknown.
        """
        from pfslam.maps import OccupancyGrid

        occ, origin = self.rasterize(resolution, margin)
        free = self._inside_mask(occ.shape, origin, resolution) & ~occ if unknown_outside else None
        return OccupancyGrid.from_occupancy(occ, resolution, origin, free=free)

    def free_space_sampler(
        self, clearance: float = 0.3, resolution: float = 0.05
    ) -> Callable[[np.random.Generator, int], Array]:
        """A sampler of points uniformly distributed in free space at least ``clearance`` from walls.

        The clearance is taken on the grid of the given resolution (cell centres farther than
        ``clearance + resolution`` from every occupied cell), and points are uniform within the
        chosen cells.

        Returns
        -------
        callable
            ``sampler(rng, n) -> (n, 2)`` points.
        """
        from scipy.ndimage import distance_transform_edt

        free, origin = self.free_mask(resolution)
        dist = distance_transform_edt(free) * resolution
        ok = free & (dist > clearance + resolution)
        iy, ix = np.nonzero(ok)
        if ix.size == 0:
            raise ValueError(f"free_space_sampler: no free space with clearance {clearance} m")

        def sampler(rng: np.random.Generator, n: int) -> Array:
            k = rng.integers(0, ix.size, size=int(n))
            u = rng.random((int(n), 2))
            return np.stack(
                [origin[0] + (ix[k] + u[:, 0]) * resolution, origin[1] + (iy[k] + u[:, 1]) * resolution],
                axis=1,
            )

        return sampler

    # -- files -----------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the world to an ``.npz`` file (read back with :func:`load_world`)."""
        path = Path(path)
        data = {
            "walls": self.walls,
            "landmarks": self.landmarks,
            "rooms": self.rooms,
            "room_doors": self.room_doors,
            "start": self.start,
            "name": np.array(self.name),
            "n_solids": np.array(len(self.solids)),
            "n_loops": np.array(len(self.loops)),
        }
        if self.boundary is not None:
            data["boundary"] = self.boundary
        for i, s in enumerate(self.solids):
            data[f"solid_{i}"] = s
        for i, lp in enumerate(self.loops):
            data[f"loop_{i}"] = lp
        with path.open("wb") as f:
            np.savez_compressed(f, **data)
        return path


def load_world(path: str | Path) -> World:
    """Read a world written by :meth:`World.save`."""
    with np.load(Path(path), allow_pickle=False) as z:
        return World(
            walls=z["walls"],
            landmarks=z["landmarks"],
            boundary=z["boundary"] if "boundary" in z.files else None,
            solids=tuple(z[f"solid_{i}"] for i in range(int(z["n_solids"]))),
            rooms=z["rooms"],
            room_doors=z["room_doors"],
            loops=tuple(z[f"loop_{i}"] for i in range(int(z["n_loops"]))),
            start=z["start"],
            name=str(z["name"]),
        )


# ----------------------------------------------------------------------------------------------
# office generator


def _wall_with_gaps(p: ArrayLike, q: ArrayLike, gaps: list[tuple[float, float]]) -> list[list[float]]:
    """Segments of the wall ``p -> q`` with the gaps ``[(s0, s1), ...]`` (distances from ``p``) left open."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    length = float(np.hypot(*(q - p)))
    u = (q - p) / length
    out: list[list[float]] = []
    s = 0.0
    for g0, g1 in sorted(gaps):
        g0 = max(g0, 0.0)
        g1 = min(g1, length)
        if g0 > s + 1e-9:
            a, b = p + s * u, p + g0 * u
            out.append([a[0], a[1], b[0], b[1]])
        s = max(s, g1)
    if s < length - 1e-9:
        a = p + s * u
        out.append([a[0], a[1], q[0], q[1]])
    return out


def _partition(rng: np.random.Generator, a: float, b: float, lo: float, hi: float) -> list[float]:
    """Cut points splitting ``[a, b]`` into pieces of length in ``[lo, hi]`` (as far as possible)."""
    length = b - a
    n = max(1, int(round(length / (0.5 * (lo + hi)))))
    while n > 1 and length / n < lo:
        n -= 1
    while length / n > hi:
        n += 1
    w = rng.uniform(lo, hi, size=n)
    w *= length / w.sum()
    cuts = a + np.cumsum(w)
    cuts[-1] = b
    return [a, *cuts.tolist()]


@dataclass
class _Room:
    x0: float
    y0: float
    x1: float
    y1: float
    door: tuple[float, float]  # centre of the corridor door


def _door_gap(
    rng: np.random.Generator, a: float, b: float, width: float, margin: float = 0.4
) -> tuple[float, float]:
    """A door gap ``(s0, s1)`` of ``width`` inside ``[a, b]``, at least ``margin`` from either end."""
    lo = a + margin + width / 2
    hi = b - margin - width / 2
    c = rng.uniform(lo, hi) if hi > lo else 0.5 * (a + b)
    return c - width / 2, c + width / 2


def _box(cx: float, cy: float, hw: float, hh: float, angle: float) -> Array:
    c, s = np.cos(angle), np.sin(angle)
    corners = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
    rot = np.array([[c, -s], [s, c]])
    return corners @ rot.T + [cx, cy]


def _pillar(cx: float, cy: float, r: float, sides: int = 12) -> Array:
    a = np.arange(sides) * (2 * np.pi / sides)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


def _place_clutter(
    rng: np.random.Generator, room: _Room, walls: Array, solids: list[Array], n: int, gap: float
) -> None:
    """Add up to ``n`` boxes/pillars to ``solids``, each ``gap`` away from walls, doors, other clutter and
    the room centre (the room's visit point)."""
    centre = np.array([0.5 * (room.x0 + room.x1), 0.5 * (room.y0 + room.y1)])
    door = np.asarray(room.door)
    for _ in range(n):
        for _try in range(30):
            if rng.random() < 0.6:
                hw, hh = rng.uniform(0.2, 0.6, size=2)
                poly = _box(
                    0.0, 0.0, hw, hh, rng.uniform(-np.pi / 4, np.pi / 4) if rng.random() < 0.3 else 0.0
                )
            else:
                poly = _pillar(0.0, 0.0, rng.uniform(0.12, 0.3))
            ext = np.abs(poly).max(axis=0)
            lo = np.array([room.x0, room.y0]) + ext + gap
            hi = np.array([room.x1, room.y1]) - ext - gap
            if np.any(hi <= lo):
                break
            c = rng.uniform(lo, hi)
            cand = poly + c
            r_out = float(np.hypot(*ext))
            if np.hypot(*(c - centre)) < r_out + 1.0 or np.hypot(*(c - door)) < r_out + gap + 1.0:
                continue
            if point_segment_distance(cand, walls).min() < gap:
                continue
            if solids:
                others = np.concatenate([_polygon_edges(s) for s in solids], axis=0)
                if point_segment_distance(cand, others).min() < gap:
                    continue
                if any(_points_in_polygon(s[:, 0], s[:, 1], cand).any() for s in solids):
                    continue
            solids.append(cand)
            break


def make_office(
    seed: int,
    width: float = 40.0,
    height: float = 30.0,
    *,
    corridor_width: tuple[float, float] = (1.8, 2.4),
    room_depth: tuple[float, float] = (4.0, 5.5),
    room_width: tuple[float, float] = (3.5, 6.0),
    door_width: tuple[float, float] = (1.1, 1.5),
    clutter_per_room: int = 3,
    clutter_gap: float = 0.9,
    n_landmarks: int = 0,
) -> World:
    """A seeded procedural office floor.

    Layout: the outer wall encloses a band of rooms (``room_depth`` deep) round a ring corridor; the
    block inside the ring is split by a cross corridor into two blocks of rooms.  Every room has a
    door to a corridor (rooms next to the cross corridor sometimes a second one), so the ring and the
    two half rings give three corridor loops.  Rooms hold up to ``clutter_per_room`` boxes and
    pillars, kept ``clutter_gap`` away from walls, doors, each other and the room centre, so all free
    space stays connected and a robot can reach every room centre.

    Parameters
    ----------
    seed : int
        Seed of the generator; the same seed gives the same world.
    width, height : float
        Outer size in metres (at least 24 x 18); the world spans ``[0, width] x [0, height]``.
    corridor_width, room_depth, room_width, door_width : (float, float)
        Ranges ``(lo, hi)`` the sizes are drawn from, metres.
    clutter_per_room : int
        Maximum number of boxes/pillars per room.
    clutter_gap : float
        Minimum free gap between clutter and anything else, metres.
    n_landmarks : int
        Point landmarks placed uniformly in free space (0.3 m from walls).

    Returns
    -------
    World
        With ``rooms`` (room centres), ``room_doors``, ``loops`` = (ring, left half ring, right half
        ring) as corridor-centre waypoints, counter-clockwise, and ``start`` in the ring corridor.
    """
    if width < 24.0 or height < 18.0:
        raise ValueError(f"make_office: width x height must be at least 24 x 18 m, got {width} x {height}")
    for name, rg in [
        ("corridor_width", corridor_width),
        ("room_depth", room_depth),
        ("room_width", room_width),
        ("door_width", door_width),
    ]:
        if len(rg) != 2 or not 0 < rg[0] <= rg[1]:
            raise ValueError(f"make_office: {name} must be a range (lo, hi) with 0 < lo <= hi, got {rg}")
    rng = np.random.default_rng(seed)
    W, H = float(width), float(height)
    c = float(rng.uniform(*corridor_width))
    d = float(rng.uniform(*room_depth))
    d = min(d, 0.2 * H)  # keep the inner block deep enough for two rows of rooms
    dw = lambda: float(rng.uniform(*door_width))  # noqa: E731
    walls: list[list[float]] = []
    rooms: list[_Room] = []

    # outer boundary
    boundary = np.array([[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]])
    walls += _polygon_edges(boundary).tolist()

    # outer band of rooms; doors in the ring's outer wall (the rectangle [d, W-d] x [d, H-d])
    gaps_bottom: list[tuple[float, float]] = []  # along y = d from x = d
    gaps_top: list[tuple[float, float]] = []  # along y = H-d from x = d
    gaps_left: list[tuple[float, float]] = []  # along x = d from y = d
    gaps_right: list[tuple[float, float]] = []  # along x = W-d from y = d
    corner_min = d + door_width[1] + 1.0
    for side in ("bottom", "top"):
        cuts = _partition(rng, 0.0, W, *room_width)
        # corner rooms must reach past the corridor's end far enough for a door
        cuts = [x for x in cuts if x == 0.0 or x == W or corner_min <= x <= W - corner_min]
        y_wall = d if side == "bottom" else H - d
        y_out = 0.0 if side == "bottom" else H
        for x in cuts[1:-1]:
            walls.append([x, y_out, x, y_wall])
        for a, b in zip(cuts[:-1], cuts[1:]):
            lo, hi = max(a, d), min(b, W - d)
            g = _door_gap(rng, lo, hi, dw())
            (gaps_bottom if side == "bottom" else gaps_top).append((g[0] - d, g[1] - d))
            y0, y1 = (0.0, d) if side == "bottom" else (H - d, H)
            rooms.append(_Room(a, y0, b, y1, (0.5 * (g[0] + g[1]), y_wall)))
    for side in ("left", "right"):
        cuts = _partition(rng, d, H - d, *room_width)
        x_wall = d if side == "left" else W - d
        x_out = 0.0 if side == "left" else W
        for y in cuts[1:-1]:
            walls.append([x_out, y, x_wall, y])
        for a, b in zip(cuts[:-1], cuts[1:]):
            g = _door_gap(rng, a, b, dw())
            (gaps_left if side == "left" else gaps_right).append((g[0] - d, g[1] - d))
            x0, x1 = (0.0, d) if side == "left" else (W - d, W)
            rooms.append(_Room(x0, a, x1, b, (x_wall, 0.5 * (g[0] + g[1]))))
    # close the corner rooms off from the side bands
    walls += [[0.0, d, d, d], [W - d, d, W, d], [0.0, H - d, d, H - d], [W - d, H - d, W, H - d]]
    walls += _wall_with_gaps((d, d), (W - d, d), gaps_bottom)
    walls += _wall_with_gaps((d, H - d), (W - d, H - d), gaps_top)
    walls += _wall_with_gaps((d, d), (d, H - d), gaps_left)
    walls += _wall_with_gaps((W - d, d), (W - d, H - d), gaps_right)

    # inner block [e, W-e] x [f, H-f] split by a vertical cross corridor of width c at xc
    e = d + c
    f = d + c
    xi0, xi1, yi0, yi1 = e, W - e, f, H - f
    xc = float(rng.uniform(xi0 + 0.4 * (xi1 - xi0), xi0 + 0.6 * (xi1 - xi0)))
    cl, cr = xc - c / 2, xc + c / 2
    gaps_ib: list[tuple[float, float]] = [(cl - xi0, cr - xi0)]  # along y = yi0 from x = xi0
    gaps_it: list[tuple[float, float]] = [(cl - xi0, cr - xi0)]
    gaps_cl: list[tuple[float, float]] = []  # along x = cl from y = yi0
    gaps_cr: list[tuple[float, float]] = []
    for bx0, bx1, gaps_c in ((xi0, cl, gaps_cl), (cr, xi1, gaps_cr)):
        ym = float(rng.uniform(yi0 + 0.4 * (yi1 - yi0), yi0 + 0.6 * (yi1 - yi0)))
        walls.append([bx0, ym, bx1, ym])
        for y0, y1, gaps_ring, y_wall in ((yi0, ym, gaps_ib, yi0), (ym, yi1, gaps_it, yi1)):
            cuts = _partition(rng, bx0, bx1, *room_width)
            for x in cuts[1:-1]:
                walls.append([x, y0, x, y1])
            for k, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
                g = _door_gap(rng, a, b, dw())
                gaps_ring.append((g[0] - xi0, g[1] - xi0))
                rooms.append(_Room(a, y0, b, y1, (0.5 * (g[0] + g[1]), y_wall)))
                next_to_cross = (k == len(cuts) - 2 and bx1 == cl) or (k == 0 and bx0 == cr)
                if next_to_cross and rng.random() < 0.5:
                    g2 = _door_gap(rng, y0, y1, dw(), margin=0.8)
                    gaps_c.append((g2[0] - yi0, g2[1] - yi0))
    walls += _wall_with_gaps((xi0, yi0), (xi1, yi0), gaps_ib)
    walls += _wall_with_gaps((xi0, yi1), (xi1, yi1), gaps_it)
    walls += _wall_with_gaps((xi0, yi0), (xi0, yi1), [])
    walls += _wall_with_gaps((xi1, yi0), (xi1, yi1), [])
    walls += _wall_with_gaps((cl, yi0), (cl, yi1), gaps_cl)
    walls += _wall_with_gaps((cr, yi0), (cr, yi1), gaps_cr)

    wall_arr = np.asarray(walls, dtype=np.float64)
    solids: list[Array] = []
    for room in rooms:
        n = int(rng.integers(0, clutter_per_room + 1)) if clutter_per_room > 0 else 0
        _place_clutter(rng, room, wall_arr, solids, n, clutter_gap)
    all_walls = np.concatenate([wall_arr] + [_polygon_edges(s) for s in solids], axis=0)

    m = d + c / 2  # corridor centre line of the ring
    ring = np.array([[m, m], [W - m, m], [W - m, H - m], [m, H - m]])
    left = np.array([[m, m], [xc, m], [xc, H - m], [m, H - m]])
    right = np.array([[xc, m], [W - m, m], [W - m, H - m], [xc, H - m]])
    world = World(
        walls=all_walls,
        boundary=boundary,
        solids=tuple(solids),
        rooms=np.array([[0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1)] for r in rooms]),
        room_doors=np.array([r.door for r in rooms]),
        loops=(ring, left, right),
        start=np.array([m + 1.0, m, 0.0]),
        name=f"office-{seed}",
    )
    if n_landmarks > 0:
        world = world.with_landmarks(world.free_space_sampler(0.3)(rng, n_landmarks))
    return world


# ----------------------------------------------------------------------------------------------
# landmark world


def make_landmark_world(
    seed: int,
    n_landmarks: int = 40,
    size: float | tuple[float, float] = 30.0,
    *,
    n_walls: int = 0,
    min_separation: float = 1.0,
) -> World:
    """A seeded open area with point landmarks for landmark SLAM.

    The area ``[0, w] x [0, h]`` is walled; landmarks are spread uniformly with at least
    ``min_separation`` between them (rejection sampling), and ``n_walls`` free-standing walls
    (2-5 m long) are placed away from the driving loop, a rectangle inset by a quarter of the size.

    Parameters
    ----------
    seed : int
    n_landmarks : int
    size : float or (float, float)
        Side length(s) of the area in metres (at least 8 m).
    n_walls : int
        Free-standing interior walls (they occlude landmarks and give the lidar structure).
    min_separation : float
        Minimum distance between landmarks in metres.

    Returns
    -------
    World
        ``landmarks`` ``(n_landmarks, 2)``, one loop, start on the loop.
    """
    w, h = (float(size), float(size)) if np.ndim(size) == 0 else (float(size[0]), float(size[1]))
    if w < 8.0 or h < 8.0:
        raise ValueError(f"make_landmark_world: size must be at least 8 x 8 m, got {w} x {h}")
    if n_landmarks < 0 or n_walls < 0:
        raise ValueError("make_landmark_world: n_landmarks and n_walls must be >= 0")
    rng = np.random.default_rng(seed)
    boundary = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    ix, iy = 0.25 * w, 0.25 * h
    loop = np.array([[ix, iy], [w - ix, iy], [w - ix, h - iy], [ix, h - iy]])
    loop_edges = _polygon_edges(loop)
    walls = _polygon_edges(boundary)
    extra: list[list[float]] = []
    tries = 0
    while len(extra) < n_walls and tries < 200 * max(n_walls, 1):
        tries += 1
        length = rng.uniform(2.0, 5.0)
        a = rng.uniform([1.0, 1.0], [w - 1.0, h - 1.0])
        ang = rng.uniform(-np.pi, np.pi)
        b = a + length * np.array([np.cos(ang), np.sin(ang)])
        if not (1.0 <= b[0] <= w - 1.0 and 1.0 <= b[1] <= h - 1.0):
            continue
        pts = np.linspace(a, b, 12)
        if point_segment_distance(pts, loop_edges).min() < 1.5:
            continue
        if extra and point_segment_distance(pts, np.asarray(extra)).min() < 1.5:
            continue
        extra.append([a[0], a[1], b[0], b[1]])
    if extra:
        walls = np.concatenate([walls, np.asarray(extra)], axis=0)
    lms: list[Array] = []
    tries = 0
    while len(lms) < n_landmarks and tries < 1000 * max(n_landmarks, 1):
        tries += 1
        p = rng.uniform([0.5, 0.5], [w - 0.5, h - 0.5])
        if lms and np.min(np.hypot(*(np.asarray(lms) - p).T)) < min_separation:
            continue
        if point_segment_distance(p[None], walls).min() < 0.3:
            continue
        lms.append(p)
    if len(lms) < n_landmarks:
        raise ValueError(
            f"make_landmark_world: could not place {n_landmarks} landmarks {min_separation} m apart"
        )
    return World(
        walls=walls,
        landmarks=np.asarray(lms).reshape(-1, 2),
        boundary=boundary,
        loops=(loop,),
        start=np.array([ix + 1.0, iy, 0.0]),
        name=f"landmarks-{seed}",
    )
