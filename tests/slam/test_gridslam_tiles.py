"""Copy-on-write tiled maps of grid SLAM (pfslam.slam.gridslam.tiles): ray insertion, the
nearest-occupied field against brute force, tile sharing after resampling, growth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.slam.gridslam import NEAR_NONE, TileMaps


def _scan_pose_rays(rng, n_beams=60, r_lo=0.5, r_hi=3.0):
    angles = np.linspace(-math.pi, math.pi, n_beams, endpoint=False)
    ranges = rng.uniform(r_lo, r_hi, n_beams)
    return ranges, angles


def test_single_beam_cells():
    """A beam from the centre of cell (0, 0) along +x, 1.0 m long: cells 0..19 passed (one visit, no
    hit), cell 20 hit with its mean at the end point, everything else unknown."""
    m = TileMaps(1, 0.05, radius=2)
    m.insert([[0.025, 0.025, 0.0]], [1.0], [0.0], [True])
    h, v, origin = m.counts(0)
    ox = int(round(-origin[0] / 0.05))
    oy = int(round(-origin[1] / 0.05))
    row_h = h[oy]
    row_v = v[oy]
    assert np.all(row_v[ox : ox + 21] == 1)
    assert np.all(row_h[ox : ox + 20] == 0) and row_h[ox + 20] == 1
    assert v.sum() == 21 and h.sum() == 1
    pts = m.hit_points(0)
    assert pts.shape == (1, 2)
    # end point x = 1.025 (mean quantised to res/256)
    assert abs(pts[0, 0] - 1.025) <= 0.05 / 256 and abs(pts[0, 1] - 0.025) <= 0.05 / 256


def test_miss_beam_marks_no_hit():
    m = TileMaps(1, 0.05)
    m.insert([[0.0, 0.0, 0.0]], [2.0], [math.pi / 2], [False])
    h, v, _ = m.counts(0)
    assert h.sum() == 0 and v.sum() == 41


def _brute_near_d2(occ: np.ndarray, radius: int) -> np.ndarray:
    """Squared integer distance to the nearest occupied cell within ``radius`` (inf if none)."""
    H, W = occ.shape
    best = np.full((H, W), np.inf)
    oy, ox = np.nonzero(occ)
    for y, x in zip(oy, ox):
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                d2 = dx * dx + dy * dy
                if d2 > radius * radius:
                    continue
                yy, xx = y + dy, x + dx
                if 0 <= yy < H and 0 <= xx < W and d2 < best[yy, xx]:
                    best[yy, xx] = d2
    return best


@pytest.mark.parametrize("radius", [2, 4])
def test_near_field_equals_brute_force(radius):
    """After scans that create and erase occupied cells, every observed cell's ``near`` offset points
    at an occupied cell at the brute-force nearest distance (and is NEAR_NONE exactly when there is
    none within the radius)."""
    rng = np.random.default_rng(3)
    m = TileMaps(1, 0.05, radius=radius, occ_thresh=0.4)
    for _ in range(25):
        pose = np.array([[rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)]])
        r, a = _scan_pose_rays(rng)
        m.insert(pose, r, a, rng.random(r.shape[0]) < 0.8)
    occ, origin = m.occupied(0)
    near, origin2 = m.near_field(0)
    assert origin == origin2
    assert occ.sum() > 100
    d2 = _brute_near_d2(occ, radius)
    h, v, _ = m.counts(0)
    seen_tile = v.reshape(v.shape[0] // 64, 64, v.shape[1] // 64, 64).any(axis=(1, 3))
    seen = np.repeat(np.repeat(seen_tile, 64, axis=0), 64, axis=1)
    none = near[..., 0] == NEAR_NONE
    # where the field says none, brute force agrees (inside observed tiles)
    assert np.all(np.isinf(d2[none & seen]))
    ys, xs = np.nonzero(~none)
    dx, dy = near[ys, xs, 0], near[ys, xs, 1]
    assert np.all(occ[ys + dy, xs + dx]), "near points at a cell that is not occupied"
    np.testing.assert_array_equal(dx * dx + dy * dy, d2[ys, xs])
    # and there were cells that changed back to free (the repair path ran)
    assert m.meta[5] > 0


def test_copy_on_write_after_resampling():
    """After resampling to one ancestor every tile is shared; writing one particle's map copies only
    the tiles it touches and leaves the other particles' maps bit for bit unchanged."""
    rng = np.random.default_rng(0)
    m = TileMaps(4, 0.05, radius=3)
    r, a = _scan_pose_rays(rng, 180, 1.0, 6.0)
    m.insert([[0.0, 0.0, 0.0]], r, a, np.ones(180, bool), particles=[0])
    m.resample(np.zeros(4, dtype=np.int64))
    st = m.stats()
    assert st.live_tiles > 4
    assert st.shared_tiles == st.live_tiles
    assert st.table_refs == 4 * st.live_tiles
    before = [m.cells_dense(i)[0].copy() for i in range(4)]
    copies0 = st.copies
    r2, a2 = _scan_pose_rays(rng, 90, 0.5, 2.0)
    m.insert([[0.3, 0.1, 0.5]], r2, a2, np.ones(90, bool), particles=[1])
    after = [m.cells_dense(i)[0] for i in range(4)]
    for i in (0, 2, 3):
        np.testing.assert_array_equal(before[i], after[i])
    assert before[1].shape != after[1].shape or not np.array_equal(before[1], after[1])
    st2 = m.stats()
    touched = np.count_nonzero(m.table[1] != m.table[0])
    assert st2.copies - copies0 == touched > 0
    # the untouched tiles are still shared by all four
    same = m.table[1] == m.table[0]
    assert np.count_nonzero(same & (m.table[0] >= 0)) == st.live_tiles - touched
    assert st2.live_tiles == st.live_tiles + touched


def test_copied_and_reused_tiles_match_an_unshared_map():
    """Tiles copied on write, and freed tiles reused for new ground (they hold stale cells until
    cleared), give bit for bit the map of one particle that saw the same scans without any sharing."""
    rng = np.random.default_rng(3)
    scans = [(_scan_pose_rays(rng, 120, 1.0, 6.0), pose) for pose in ([0.0, 0.0, 0.0], [0.4, 0.2, 0.3])]
    far = (_scan_pose_rays(rng, 120, 1.0, 6.0), [40.0, -30.0, 1.0])
    hits = np.ones(120, bool)
    m = TileMaps(3, 0.05, radius=3)
    (r, a), pose = scans[0]
    m.insert([pose], r, a, hits, particles=[0])
    m.resample(np.zeros(3, dtype=np.int64))
    (r, a), pose = scans[1]
    m.insert([pose], r, a, hits, particles=[1])  # copies the shared tiles it writes
    assert m.stats().copies > 0
    m.resample(np.array([1, 1, 1]))  # particle 0's own tiles go back to the pool, dirty
    free_before = int(m.meta[0])
    assert free_before > 0
    (r, a), pose = far
    m.insert([pose], r, a, hits, particles=[2])  # new ground: reuses freed tiles
    assert int(m.meta[0]) < free_before
    ref = TileMaps(1, 0.05, radius=3)
    for (r, a), pose in [*scans, far]:
        ref.insert([pose], r, a, hits)
    got, o1 = m.cells_dense(2)
    want, o2 = ref.cells_dense(0)
    assert o1 == o2
    np.testing.assert_array_equal(got, want)


def test_resample_moves_reference_counts_and_frees():
    rng = np.random.default_rng(1)
    m = TileMaps(3, 0.05)
    for i, x in enumerate((0.0, 10.0, 20.0)):  # three disjoint maps
        r, a = _scan_pose_rays(rng, 60, 0.5, 1.5)
        m.insert([[x, 0.0, 0.0]], r, a, np.ones(60, bool), particles=[i])
    per = [np.count_nonzero(m.table[i] >= 0) for i in range(3)]
    assert m.stats().live_tiles == sum(per)
    m.resample(np.array([1, 1, 2]))
    st = m.stats()
    assert st.live_tiles == per[1] + per[2]
    refs = m.refs[: m.meta[1]]
    assert refs.sum() == st.table_refs == 2 * per[1] + per[2]
    assert m.meta[0] == per[0]  # particle 0's tiles went to the free list
    # freed tiles are reused before fresh ones
    hw = int(m.meta[1])
    r, a = _scan_pose_rays(rng, 30, 0.3, 0.6)
    m.insert([[-30.0, 0.0, 0.0]], r, a, np.ones(30, bool), particles=[0])
    assert int(m.meta[1]) == hw


def test_pool_and_tables_grow():
    rng = np.random.default_rng(2)
    m = TileMaps(2, 0.05, bits=4, capacity=4)
    r, a = _scan_pose_rays(rng, 120, 2.0, 8.0)
    m.insert([[-5.0, 3.0, 0.0], [-5.0, 3.1, 0.0]], r, a, np.ones(120, bool))
    assert m.capacity > 4
    st = m.stats()
    assert st.live_tiles > 4 and st.live_tiles <= m.capacity
    x0, y0, x1, y1 = m.bounds
    ends = np.stack([-5.0 + r * np.cos(a), 3.0 + r * np.sin(a)], axis=1)
    assert x0 < ends[:, 0].min() and x1 > ends[:, 0].max() and y0 < ends[:, 1].min() and y1 > ends[:, 1].max()
    pts = m.hit_points(0)
    d = np.min(np.hypot(pts[:, None, 0] - ends[None, :, 0], pts[:, None, 1] - ends[None, :, 1]), axis=0)
    assert np.all(d < 0.05 * 0.71)  # every end point is within its cell of a hit point


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_particles=0, resolution=0.05),
        dict(n_particles=2, resolution=-1.0),
        dict(n_particles=2, resolution=0.05, bits=3),
        dict(n_particles=2, resolution=0.05, radius=0),
        dict(n_particles=2, resolution=0.05, occ_thresh=0.0),
    ],  # fmt: skip
)
def test_bad_construction(kwargs):
    with pytest.raises(ValueError):
        TileMaps(**kwargs)


def test_bad_insert_shapes():
    m = TileMaps(2, 0.05)
    with pytest.raises(ValueError, match="laser_poses"):
        m.insert([[0.0, 0.0, 0.0]], [1.0], [0.0], [True])
    with pytest.raises(ValueError, match="must all have shape"):
        m.insert([[0.0, 0.0, 0.0]] * 2, [1.0, 2.0], [0.0], [True])
    with pytest.raises(ValueError):
        m.insert([[0.0, 0.0, 0.0]] * 2, [np.nan], [0.0], [True])
    with pytest.raises(ValueError):
        m.resample([0])
    with pytest.raises(ValueError):
        m.counts(5)


def _ref_insert(cells, pose, ranges, angles, is_hit, res):
    """Plain-Python reference of one scan insertion into a dict ``(ix, iy) -> [hits, visits, mx, my]``:
    the same Bresenham trace, counting model, int16 halving and int8 mean as the kernel, cell by cell."""
    x0 = math.floor(pose[0] / res)
    y0 = math.floor(pose[1] / res)

    def visit(c):
        if c[1] == 32767:
            c[0] //= 2
            c[1] //= 2
        c[1] += 1

    for r, a, hit in zip(ranges, angles, is_hit):
        fx = (pose[0] + r * math.cos(pose[2] + a)) / res
        fy = (pose[1] + r * math.sin(pose[2] + a)) / res
        x1, y1 = math.floor(fx), math.floor(fy)
        dx, dy = abs(x1 - x0), -abs(y1 - y0)
        sx, sy = (1 if x0 < x1 else -1), (1 if y0 < y1 else -1)
        err, x, y = dx + dy, x0, y0
        while (x, y) != (x1, y1):
            visit(cells.setdefault((x, y), [0, 0, 0, 0]))
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += sx
            if e2 <= dx:
                err += dx
                y += sy
        c = cells.setdefault((x1, y1), [0, 0, 0, 0])
        visit(c)
        if hit:
            c[0] += 1
            ox = min(max((fx - x1 - 0.5) * 256.0, -128.0), 127.0)
            oy = min(max((fy - y1 - 0.5) * 256.0, -128.0), 127.0)
            c[2] = int(min(max(round(c[2] + (ox - c[2]) / c[0]), -128.0), 127.0))
            c[3] = int(min(max(round(c[3] + (oy - c[3]) / c[0]), -128.0), 127.0))


def _assert_equals_reference(m, p, ref, res):
    c, origin = m.cells_dense(p)
    ox, oy = round(origin[0] / res), round(origin[1] / res)
    got = c[..., :2].astype(np.int64)
    want = np.zeros_like(got)
    want_mean = np.zeros(got.shape[:2], dtype=np.int64)
    for (x, y), (h, v, mx, my) in ref.items():
        want[y - oy, x - ox] = (h, v)
        want_mean[y - oy, x - ox] = ((mx & 0xFF) << 8) | (my & 0xFF)
    np.testing.assert_array_equal(got, want)
    hit = want[..., 0] > 0
    np.testing.assert_array_equal(c[..., 2].astype(np.int64)[hit] & 0xFFFF, want_mean[hit])


def test_insert_equals_a_plain_reference_with_sharing():
    """Small tiles (16 x 16: many tile crossings), three particles resampled at random between scans (so
    tiles are shared, copied on write, freed and reused), hits and max-range beams: every particle's
    hits, visits and means equal a cell-by-cell plain-Python reference of the same model, and its near
    field the brute-force nearest occupied cell."""
    rng = np.random.default_rng(11)
    res, n = 0.05, 3
    m = TileMaps(n, res, bits=4, radius=3, occ_thresh=0.4)
    refs = [{} for _ in range(n)]
    for k in range(8):
        base = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3)])
        poses = base + rng.normal(0.0, [0.03, 0.03, 0.02], (n, 3))
        r, a = _scan_pose_rays(rng, 90, 0.2, 2.5)
        hit = rng.random(90) < 0.8
        m.insert(poses, r, a, hit)
        for p in range(n):
            _ref_insert(refs[p], poses[p], r, a, hit, res)
        if k % 2:
            idx = np.sort(rng.integers(0, n, n))
            m.resample(idx)
            refs = [{c: list(v) for c, v in refs[i].items()} for i in idx]
    st = m.stats()
    assert st.copies > 0 and int(m.meta[5]) > 0
    for p in range(n):
        _assert_equals_reference(m, p, refs[p], res)
        occ, _ = m.occupied(p)
        near, _ = m.near_field(p)
        d2 = _brute_near_d2(occ, 3)
        ys, xs = np.nonzero(near[..., 0] != NEAR_NONE)
        np.testing.assert_array_equal(near[ys, xs, 0] ** 2 + near[ys, xs, 1] ** 2, d2[ys, xs])


def test_visit_counts_halve_at_the_int16_limit():
    """Counts halve (hits and visits together) when a cell's visits reach 32767, as the reference."""
    res = 0.05
    m = TileMaps(1, res, radius=2)
    ref = {}
    r = np.array([0.3, 0.3 + 1e-9] * 100)
    a = np.zeros(200)
    hit = np.array([True, False] * 100)
    for _ in range(170):
        m.insert([[0.01, 0.01, 0.0]], r, a, hit)
        _ref_insert(ref, [0.01, 0.01, 0.0], r, a, hit, res)
    assert max(v[1] for v in ref.values()) < 32767 < 170 * 200
    _assert_equals_reference(m, 0, ref, res)
