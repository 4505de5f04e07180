"""Sensor-based injection for augmented MCL: random particles drawn where the current scan fits.

Augmented MCL (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 8.3.5, Table 8.3) replaces a
fraction ``p`` of the resampled particles by poses drawn uniformly over free space.  On a large map
(Freiburg campus, 3 x 10^4 m^2 of free space) a uniform draw of even a million poses rarely lands
within the basin of the measurement model around the true pose (a few tenths of a metre and a few
degrees), so recovery from a kidnapping takes long or never happens.  *Mixture MCL* (Thrun, Fox,
Burgard & Dellaert, "Robust Monte Carlo localization for mobile robots", *Artificial Intelligence*
128, 2001, sec. 3) and *sensor resetting localization* (Lenser & Veloso, ICRA 2000) draw those
particles instead from a *dual* proposal ``q(x | z_t)`` proportional to the measurement likelihood.

:class:`SensorInjector` builds such a proposal by search:

1. ``candidates`` poses uniform over the injection region (a uniform free cell, a uniform point in
   it, a uniform heading) -- the same distribution as Table 8.3's random particles;
2. each is scored by a cheap likelihood field: ``beams`` beams of the current scan (evenly spaced
   among the valid readings shorter than ``max_range``), end points looked up without interpolation
   in a low-resolution table (cell ``cell``) of ``log(z_hit N(d; 0, sigma^2) + z_rand / z_max)``, with
   ``d`` the *smallest* distance to an obstacle within each low-resolution cell (min-pooling: an
   optimistic score, so a candidate near the true pose is not lost to quantization), the table padded
   by ``max_range`` so that a look-up is one integer addition (beam offsets precomputed for 1024
   headings) -- :func:`candidate_score_kernel`, one numba loop over millions of candidates;
3. the ``4 keep`` best, and the belief's most probable particles when given as ``seeds``, are refined
   by hill climbing (steps in x, y and heading, halved when no step improves) on the full-resolution
   bilinear likelihood field of the smoothed (coarse) sensor model,
   with up to ``4 * beams`` beams; refined poses closer than 0.5 m and 10 deg to a better one are
   dropped (non-maximum suppression), leaving up to ``keep`` modes;
4. modes that do not explain the scan better than the belief's best particle (same model and beams)
   are dropped (``draw(better_than=...)``, ``MCL(inject_better=True)``): on a false alarm (people,
   clutter) the belief is right and any other place that fits is a look-alike;
5. each injected particle is, with probability ``uniform``, a uniform pose (defensive component), else
   a mode chosen uniformly plus Gaussian noise ``(sigma_xy, sigma_xy, sigma_theta)``; with no mode
   left every injected particle is uniform, as in Table 8.3.

**What this changes in the filter, and why it is a sound mixture.**  Augmented MCL's random particles
enter the resampled set with the same weight as the others: the set after resampling stands for the
mixture ``(1 - p) bel_t(x) + p rho(x)``.  The resampled particles are draws from the posterior
``bel_t`` *after* the scan ``z_t``; with Table 8.3's ``rho = u`` (uniform) the random ones are draws of
a prior that has *not* seen ``z_t`` -- the weight they carry is that of a posterior particle, an
inconsistency that the next measurement update only partly repairs (and only where a random pose
happens to fall near the truth).  The sensor proposal targets ``rho(x) = u(x) p(z_t | x) / eta``: the
posterior after ``z_t`` of the hypothesis "the robot was put anywhere" (the belief a filter restarted
with a uniform prior would hold after this scan -- sensor resetting).  Both mixture components are then
posteriors at time ``t``, so equal weights are consistent, and the next scans weigh the kidnap
hypotheses against the tracked one as usual; ``inject_confirm`` and the mixture fraction ``p`` work
unchanged.  The approximations: (i) ``rho`` is represented by a finite search, not sampled exactly --
its mass is put on the neighbourhoods of the ``keep`` best candidates of a finite uniform set (a true
mode that no candidate came near is missed; the defensive fraction ``uniform`` of genuinely uniform
draws keeps the proposal's support on all free space, so no pose has zero proposal density); (ii) the
modes share the injected particles equally instead of in proportion to their likelihood (this keeps
several hypotheses alive; the following updates reweight them); (iii) the score is a smoothed,
subsampled likelihood field.  Mixture MCL weighs the dual samples by the predicted belief ``bel_bar``
(via density trees); as in sensor resetting and in Table 8.3 itself, that density is not evaluated
here -- the mixture fraction ``p`` from the fit averages plays its role.

Randomness: candidates and the injected draws come from the caller's ``numpy.random.Generator``; the
kernels draw nothing (``docs/design.md``).  The table for a map costs ``(H/f + 2P) (W/f + 2P)`` float32
(``f = cell / resolution``, ``P = max_range / cell``): 24 MB on Freiburg campus at the defaults
(0.15 m cells, padded by 30 m); a search holds ``candidates`` poses (24 bytes each) and a few index
arrays of the same length.  On campus one search of 10^6 candidates costs about 0.2 s of CPU.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from pfslam.geometry import compose, wrap_angle

from .sampling import MapView, uniform_free_poses

Array = NDArray[np.float64]

__all__ = [
    "SensorInjector",
    "candidate_score_kernel",
    "min_pool_distance",
]

#: Number of discrete headings of the candidate score (0.35 deg apart).
N_HEADINGS = 1024


# ------------------------------------------------------------------------------------------ kernels


@njit(cache=True)
def candidate_score_kernel(table, flat_cell, heading_idx, offsets, out):
    """Sum of table values at the beam end points of many candidate poses (no interpolation).

    Parameters
    ----------
    table : (M,) float32
        Flattened padded score table (row-major ``[iy, ix]``, width ``Wp``).
    flat_cell : (N,) int64
        Flat index ``iy * Wp + ix`` of each candidate's (laser) position in the padded table.
    heading_idx : (N,) int64
        Index of each candidate's discrete heading, ``0 .. H-1``.
    offsets : (H, B) int64
        Flat index offset of every beam's end point for every discrete heading
        (``dy * Wp + dx``, see :meth:`SensorInjector.beam_offsets`).
    out : (N,) float64
        Scores.
    """
    nb = offsets.shape[1]
    for i in range(flat_cell.shape[0]):
        base = flat_cell[i]
        h = heading_idx[i]
        acc = 0.0
        for b in range(nb):
            acc += table[base + offsets[h, b]]
        out[i] = acc


@njit(cache=True)
def _min_pool_kernel(dist, f, out):
    h, w = dist.shape
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            m = np.inf
            for a in range(i * f, min(h, (i + 1) * f)):
                for b in range(j * f, min(w, (j + 1) * f)):
                    if dist[a, b] < m:
                        m = dist[a, b]
            out[i, j] = m


def min_pool_distance(distance: NDArray, factor: int) -> NDArray[np.float32]:
    """Smallest value of each ``factor x factor`` block of a distance field ``(H, W)``.

    Returns ``(ceil(H / factor), ceil(W / factor))`` float32 (partial blocks at the far edges).
    """
    d = np.ascontiguousarray(np.asarray(distance, dtype=np.float32))
    if d.ndim != 2:
        raise ValueError(f"min_pool_distance: distance must be (H, W), got shape {d.shape}")
    if int(factor) < 1:
        raise ValueError(f"min_pool_distance: factor must be >= 1, got {factor}")
    f = int(factor)
    out = np.empty(((d.shape[0] + f - 1) // f, (d.shape[1] + f - 1) // f), dtype=np.float32)
    _min_pool_kernel(d, f, out)
    return out


# ---------------------------------------------------------------------------------------- injector


def _even_valid_beams(ranges, angles, limit: float, count: int) -> tuple[Array, Array]:
    """Up to ``count`` evenly spaced valid readings (finite, ``0 < r < limit``): ranges, angles."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    idx = np.flatnonzero(np.isfinite(r) & np.isfinite(a) & (r > 0) & (r < limit))
    if idx.shape[0] > count:
        idx = idx[np.unique(np.round(np.linspace(0, idx.shape[0] - 1, count)).astype(np.int64))]
    return np.ascontiguousarray(r[idx]), np.ascontiguousarray(a[idx])


class SensorInjector:
    """Draws augmented-MCL random particles from poses that explain the current scan (module notes).

    Parameters
    ----------
    view : MapView
        The map.
    refine_weigher
        A :class:`~pfslam.localization.sensors.FieldWeigher` (its ``loglik``) used to refine the best
        candidates: normally the coarse (smoothed) likelihood field of MCL.
    sigma : float
        End-point noise [m] of the candidate score (the coarse model's ``sigma_hit``).
    z_hit, z_rand : float
        Mixture weights of the candidate score (as the likelihood field).
    candidates : int
        Uniform candidate poses scored per search.
    keep : int
        Best candidates refined and kept as modes.
    beams : int
        Beams of the candidate score (evenly spaced among the valid readings below ``max_range``).
    uniform : float
        Fraction in ``[0, 1]`` of the injected particles drawn uniformly (defensive component).
    sigma_xy, sigma_theta : float
        Spread [m], [rad] of the injected particles around a mode.
    cell : float or None
        Cell [m] of the score table; ``None``: ``max(resolution, sigma / 2)`` rounded to a multiple
        of the map resolution.
    max_range : float
        Readings at or beyond this [m] are not used in the candidate score (and the table is padded
        by it).
    refine_iters : int
        Hill-climbing iterations.
    cells : ndarray of int64, optional
        Flat free-cell indices where candidates and uniform draws go (default all free cells).
    """

    def __init__(
        self,
        view: MapView,
        refine_weigher,
        *,
        sigma: float = 0.3,
        z_hit: float = 0.95,
        z_rand: float = 0.05,
        candidates: int = 1_000_000,
        keep: int = 100,
        beams: int = 24,
        uniform: float = 0.1,
        sigma_xy: float = 0.1,
        sigma_theta: float = math.radians(2.0),
        cell: float | None = None,
        max_range: float = 30.0,
        refine_iters: int = 12,
        cells: NDArray[np.int64] | None = None,
    ) -> None:
        if not isinstance(view, MapView):
            raise TypeError(f"SensorInjector: view must be a MapView, got {type(view).__name__}")
        if not sigma > 0:
            raise ValueError(f"SensorInjector: sigma must be > 0, got {sigma}")
        if not (z_hit >= 0 and z_rand > 0):
            raise ValueError(f"SensorInjector: need z_hit >= 0 and z_rand > 0, got {z_hit}, {z_rand}")
        if int(candidates) < 1 or int(keep) < 1 or int(beams) < 1:
            raise ValueError(
                f"SensorInjector: candidates, keep and beams must be >= 1, got {candidates}, {keep}, {beams}"
            )
        if not 0 <= uniform <= 1:
            raise ValueError(f"SensorInjector: uniform must be in [0, 1], got {uniform}")
        if sigma_xy < 0 or sigma_theta < 0:
            raise ValueError("SensorInjector: sigma_xy and sigma_theta must be >= 0")
        if not max_range > 0:
            raise ValueError(f"SensorInjector: max_range must be > 0, got {max_range}")
        if refine_iters < 0:
            raise ValueError(f"SensorInjector: refine_iters must be >= 0, got {refine_iters}")
        self.view = view
        self.refine_weigher = refine_weigher
        self.sigma = float(sigma)
        self.z_hit = float(z_hit)
        self.z_rand = float(z_rand)
        self.n_candidates = int(candidates)
        self.keep = int(keep)
        self.n_beams = int(beams)
        self.uniform = float(uniform)
        self.sigma_xy = float(sigma_xy)
        self.sigma_theta = float(sigma_theta)
        res = view.resolution
        c = max(res, self.sigma / 2.0) if cell is None else float(cell)
        if not c > 0:
            raise ValueError(f"SensorInjector: cell must be > 0, got {cell}")
        self.factor = max(1, int(round(c / res)))
        self.cell = self.factor * res
        self.max_range = float(max_range)
        self.pad = int(math.ceil(self.max_range / self.cell)) + 2
        self.refine_iters = int(refine_iters)
        self.cells = view.free_cells if cells is None else np.asarray(cells, dtype=np.int64)
        if self.cells.shape[0] == 0:
            raise ValueError("SensorInjector: no free cell to draw from")
        self._pooled: NDArray[np.float32] | None = None
        self._tables: dict[float, tuple[NDArray[np.float32], float]] = {}

    # ------------------------------------------------------------------------------ score table

    def table(self, z_max: float) -> tuple[NDArray[np.float32], float]:
        """Padded score table ``(Hp, Wp)`` float32 for readings of maximum range ``z_max``, and the
        value of an end point off the map ``log(z_rand / z_max)``."""
        key = float(z_max)
        if key not in self._tables:
            if self._pooled is None:
                self._pooled = min_pool_distance(self.view.distance, self.factor)
            d = self._pooled.astype(np.float64)
            s = self.sigma
            dens = self.z_hit * np.exp(-0.5 * (d / s) ** 2) / (s * math.sqrt(2 * math.pi))
            outside = math.log(self.z_rand / key)
            p = self.pad
            tab = np.full((d.shape[0] + 2 * p, d.shape[1] + 2 * p), outside, dtype=np.float32)
            tab[p : p + d.shape[0], p : p + d.shape[1]] = np.log(dens + self.z_rand / key)
            self._tables[key] = (tab, outside)
        return self._tables[key]

    @property
    def origin(self) -> Array:
        """World position of the outer corner of padded cell ``(0, 0)``."""
        return self.view.origin - self.pad * self.cell

    def beam_offsets(self, ranges: Array, angles: Array, width: int) -> NDArray[np.int64]:
        """Flat end-point offsets ``(H, B)`` (``dy * width + dx`` in table cells, rounded) of beams
        ``(B,)`` in the laser frame for the :data:`N_HEADINGS` headings ``2 pi k / H - pi``."""
        th = -math.pi + 2 * math.pi * np.arange(N_HEADINGS) / N_HEADINGS
        a = th[:, None] + angles[None, :]
        dx = np.rint(ranges[None, :] * np.cos(a) / self.cell).astype(np.int64)
        dy = np.rint(ranges[None, :] * np.sin(a) / self.cell).astype(np.int64)
        return np.ascontiguousarray(dy * width + dx)

    def score_beams(self, ranges: Array, angles: Array, z_max: float) -> tuple[Array, Array]:
        """The beams of the candidate score: up to ``beams`` evenly spaced valid readings below
        ``min(max_range, z_max)``."""
        return _even_valid_beams(ranges, angles, min(self.max_range, z_max), self.n_beams)

    def score(self, laser_poses: Array, ranges: Array, angles: Array, z_max: float) -> Array:
        """Candidate scores ``(N,)`` of laser poses ``(N, 3)`` for the beams given (all are used;
        ranges must be below ``max_range``).  Headings are rounded to the :data:`N_HEADINGS` grid and
        positions to the table cells."""
        p = np.asarray(laser_poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"SensorInjector.score: poses must have shape (N, 3), got {p.shape}")
        r = np.ascontiguousarray(ranges, dtype=np.float64)
        a = np.ascontiguousarray(angles, dtype=np.float64)
        if r.shape != a.shape or r.ndim != 1:
            raise ValueError(f"SensorInjector.score: ranges {r.shape} and angles {a.shape} must be (B,)")
        if r.shape[0] and not (r.max() < self.max_range):
            raise ValueError(f"SensorInjector.score: ranges must be < max_range = {self.max_range}")
        tab, _ = self.table(z_max)
        flat, hidx = self._cells(p, tab.shape)
        out = np.empty(p.shape[0])
        offs = self.beam_offsets(r, a, tab.shape[1])
        candidate_score_kernel(tab.reshape(-1), flat, hidx, offs, out)
        return out

    def _cells(self, p: Array, shape: tuple[int, int]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        org = self.origin
        hp, wp = shape
        ix = np.floor((p[:, 0] - org[0]) / self.cell).astype(np.int64)
        iy = np.floor((p[:, 1] - org[1]) / self.cell).astype(np.int64)
        lo, hx, hy = self.pad - 1, wp - self.pad, hp - self.pad
        if p.shape[0] and (ix.min() < lo or iy.min() < lo or ix.max() > hx or iy.max() > hy):
            raise ValueError("SensorInjector.score: a pose lies outside the map")
        h = np.rint((wrap_angle(p[:, 2]) + math.pi) * (N_HEADINGS / (2 * math.pi))).astype(np.int64)
        return iy * wp + ix, h % N_HEADINGS

    # ------------------------------------------------------------------------------------ search

    def search(
        self,
        ranges: Array,
        angles: Array,
        z_max: float,
        offset: Array,
        rng: np.random.Generator,
        seeds: Array | None = None,
    ) -> tuple[Array, Array]:
        """Modes of the sensor proposal for one scan: robot poses ``(K, 3)`` and their refined
        log-likelihoods ``(K,)`` (best first; ``K <= keep``, ``K = 0`` if no beam is usable).

        Parameters
        ----------
        ranges, angles : ndarray, shape (B,)
            The scan's readings (laser frame); invalid and max-range readings are skipped.
        z_max : float
            Maximum range of the sensor.
        offset : ndarray, shape (3,)
            Laser pose in the robot frame.
        rng : numpy.random.Generator
        seeds : ndarray, shape (S, 3), optional
            Robot poses refined together with the best uniform candidates (normally the belief's
            most probable particles: see :meth:`draw`).
        """
        r = np.asarray(ranges, dtype=np.float64)
        a = np.asarray(angles, dtype=np.float64)
        off = np.asarray(offset, dtype=np.float64).reshape(3)
        rs, as_ = self.score_beams(r, a, z_max)
        if rs.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros(0)
        # 1. uniform candidates (robot poses), scored as laser poses
        cand = uniform_free_poses(self.view, self.n_candidates, rng, cells=self.cells)
        laser = compose(cand, off) if np.any(off != 0) else cand
        s = self.score(laser, rs, as_, z_max)
        k = min(self.keep * 4, s.shape[0])
        best = np.argpartition(-s, k - 1)[:k] if k < s.shape[0] else np.arange(s.shape[0])
        # 2. hill climbing on the full-resolution likelihood field (robot poses)
        rr, aa = self.refine_beams(r, a, z_max)
        start = cand[best]
        if seeds is not None and len(seeds):
            start = np.concatenate([np.asarray(seeds, dtype=np.float64).reshape(-1, 3), start])
        poses, ll = self.refine(start, rr, aa, z_max, off)
        # 3. non-maximum suppression (0.5 m, 10 deg bins), best first
        order = np.argsort(-ll, kind="stable")
        poses, ll = poses[order], ll[order]
        keys = np.stack(
            [
                np.floor(poses[:, 0] / 0.5),
                np.floor(poses[:, 1] / 0.5),
                np.floor((poses[:, 2] + math.pi) / math.radians(10.0)),
            ],
            axis=1,
        ).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        sel = np.sort(first)[: self.keep]
        return poses[sel], ll[sel]

    def refine_beams(self, ranges: Array, angles: Array, z_max: float) -> tuple[Array, Array]:
        """The beams of the refinement: up to ``4 * beams`` evenly spaced valid readings below
        ``z_max``."""
        return _even_valid_beams(ranges, angles, z_max, 4 * self.n_beams)

    def loglik(self, poses: Array, ranges: Array, angles: Array, z_max: float, offset: Array) -> Array:
        """Log-likelihoods ``(N,)`` of robot poses ``(N, 3)`` as the modes are scored (the refinement
        model and beams), e.g. of the current belief's best particle for ``draw(better_than=...)``."""
        p = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 3))
        rr, aa = self.refine_beams(ranges, angles, z_max)
        if rr.shape[0] == 0:
            return np.zeros(p.shape[0])
        off = np.ascontiguousarray(offset, dtype=np.float64)
        return self.refine_weigher.loglik(p, off, rr, aa, z_max)

    def refine(
        self, poses: Array, ranges: Array, angles: Array, z_max: float, offset: Array
    ) -> tuple[Array, Array]:
        """Hill climbing of robot poses ``(K, 3)`` on ``refine_weigher.loglik``: at each iteration
        every pose moves to the best of its six neighbours (``+-step`` in x, y, heading) if that is
        better, else its steps are halved.  Initial steps: the table cell and 2 deg.

        Returns the refined poses ``(K, 3)`` and their log-likelihoods ``(K,)``.
        """
        p = np.array(poses, dtype=np.float64, order="C", copy=True)
        off = np.ascontiguousarray(offset, dtype=np.float64)
        k = p.shape[0]
        if k == 0 or ranges.shape[0] == 0:
            return p, np.zeros(k)
        w = self.refine_weigher
        ll = w.loglik(p, off, ranges, angles, z_max)
        step = np.empty((k, 3))
        step[:, :2] = self.cell
        step[:, 2] = math.radians(2.0)
        dirs = np.array(
            [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
        )
        for _ in range(self.refine_iters):
            nb = p[:, None, :] + dirs[None, :, :] * step[:, None, :]
            nb[..., 2] = wrap_angle(nb[..., 2])
            flat = np.ascontiguousarray(nb.reshape(-1, 3))
            lln = w.loglik(flat, off, ranges, angles, z_max).reshape(k, 6)
            j = np.argmax(lln, axis=1)
            gain = lln[np.arange(k), j] > ll
            p[gain] = nb[np.flatnonzero(gain), j[gain]]
            ll[gain] = lln[np.flatnonzero(gain), j[gain]]
            step[~gain] *= 0.5
        return p, ll

    def draw(
        self,
        n: int,
        ranges: Array,
        angles: Array,
        z_max: float,
        offset: Array,
        rng: np.random.Generator,
        *,
        better_than: float | None = None,
        seeds: Array | None = None,
    ) -> Array:
        """``n`` injected robot poses ``(n, 3)``: a fraction ``uniform`` uniform over free space, the
        rest around the modes of :meth:`search` (all uniform when no mode is found).

        ``better_than``: keep only the modes whose log-likelihood (:meth:`loglik`) exceeds this value,
        normally that of the current belief's best particle: a place that explains the scan no better
        than the belief already does is not evidence of a kidnapping (its posterior odds against the
        belief are below the prior odds of one), so a false alarm -- a scan that fits badly because of
        clutter or people -- injects uniform poses as Table 8.3 does, not copies of a look-alike place.

        ``seeds (S, 3)``: poses refined as candidates besides the uniform ones, normally the belief's
        most probable particles.  The dual proposal ``u(x) p(z_t | x)`` of Mixture MCL is weighed by the
        predicted belief; this search does not evaluate that density, but seeding it with the belief
        puts a mode wherever the belief is close to a pose that explains the scan.  When the belief has
        drifted (a stretch that fits poorly, short of a kidnapping), the place it drifted from then
        competes among the modes, instead of only the look-alikes a finite uniform search finds
        elsewhere on a large map.
        """
        if n < 0:
            raise ValueError(f"SensorInjector.draw: n must be >= 0, got {n}")
        if n == 0:
            return np.zeros((0, 3))
        modes, ll = self.search(ranges, angles, z_max, offset, rng, seeds=seeds)
        if better_than is not None:
            modes = modes[ll > better_than]
        n_uni = n if modes.shape[0] == 0 else int(rng.binomial(n, self.uniform))
        out = np.empty((n, 3))
        if n_uni:
            out[:n_uni] = uniform_free_poses(self.view, n_uni, rng, cells=self.cells)
        m = n - n_uni
        if m:
            pick = rng.integers(0, modes.shape[0], size=m)
            nz = rng.standard_normal((m, 3))
            q = modes[pick] + nz * np.array([self.sigma_xy, self.sigma_xy, self.sigma_theta])
            q[:, 2] = wrap_angle(q[:, 2])
            out[n_uni:] = q
        return out
