"""Measurement back ends of :class:`pfslam.localization.MCL` (likelihood field, beam model, any model).

MCL is generic over its sensor model: any object with ``log_likelihood(grid, poses (N, 3), z (B,),
angles (B,)) -> (N,)`` (poses of the laser in the map frame) can be used.  For the two standard laser
models the work is instead done by fused numba kernels (:mod:`pfslam.localization.kernels`) that
compute the same quantities without Python overhead:

* likelihood field (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 6.4, Table 6.3): per beam
  ``log(z_hit N(d; 0, sigma_hit^2) + z_rand / z_max)`` with ``d`` the distance from the end point to
  the nearest obstacle; tabulated per cell once per map and read with bilinear interpolation;
  max-range readings are skipped (as in Table 6.3); end points off the map get ``log(z_rand/z_max)``.
* beam model (sec. 6.3, Table 6.1): mixture of hit, short, max and random components; the expected
  ranges come from the exact ray casting of :func:`pfslam.maps.cast_rays`.

The parameters of the fused path are read from the model objects of :mod:`pfslam.models` (their
attribute names are listed in :func:`field_params_of` / :func:`beam_params_of`); :class:`FieldParams`
and :class:`BeamParams` can also be passed directly as the sensor model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pfslam.geometry import compose

from .kernels import beam_loglik_kernel, field_loglik_kernel, field_loglik_skip_kernel
from .sampling import MapView

Array = NDArray[np.float64]

__all__ = [
    "BeamParams",
    "FieldParams",
    "beam_params_of",
    "field_params_of",
]


@dataclass(frozen=True)
class FieldParams:
    """Likelihood-field parameters (Table 6.3), as :class:`pfslam.models.LikelihoodFieldModel`.

    ``sigma_hit`` [m] is the end-point noise; ``z_hit + z_rand`` need not be 1 (only their ratio and
    scale matter for the weights); ``max_range`` overrides the scan's own maximum range (the ``z_max``
    of the random component) when given; ``max_policy`` is ``"skip"`` (max-range readings ignored,
    the book's policy) or ``"uniform"`` (each scores ``log(z_rand / max_range)``).

    Beam skipping (as ROS AMCL's ``do_beamskip``; off when ``beam_skip`` is 0): a beam whose end point
    lies within ``beam_skip`` metres of an obstacle for fewer than a fraction ``beam_skip_threshold`` of
    the particles is left out of every particle's likelihood -- it most likely hit something the map
    does not hold (a person, a door, furniture moved); if more than a fraction ``beam_skip_error`` of
    the beams would be left out, all are used (then the belief, not the scan, is in doubt).  The
    particles are counted unweighted.  Skipping changes the absolute log-likelihood of a scan (fewer
    beams), not only the relative weights.
    """

    sigma_hit: float = 0.1
    z_hit: float = 0.95
    z_rand: float = 0.05
    max_range: float | None = None
    max_policy: str = "skip"
    beam_skip: float = 0.0
    beam_skip_threshold: float = 0.3
    beam_skip_error: float = 0.9

    def __post_init__(self) -> None:
        fractions = (self.beam_skip_threshold, self.beam_skip_error)
        if not (self.beam_skip >= 0 and all(0 <= f <= 1 for f in fractions)):
            raise ValueError(
                "FieldParams: beam_skip must be >= 0 and beam_skip_threshold, beam_skip_error in [0, 1], got "
                f"{self.beam_skip}, {self.beam_skip_threshold}, {self.beam_skip_error}"
            )
        if self.max_policy not in ("skip", "uniform"):
            raise ValueError(f"FieldParams: max_policy must be 'skip' or 'uniform', got {self.max_policy!r}")
        if not self.sigma_hit > 0:
            raise ValueError(f"FieldParams: sigma_hit must be > 0, got {self.sigma_hit}")
        if self.z_hit < 0 or self.z_rand < 0 or self.z_hit + self.z_rand <= 0:
            raise ValueError(
                f"FieldParams: z_hit, z_rand must be >= 0 and not both 0, got {self.z_hit}, {self.z_rand}"
            )
        if self.z_rand == 0:
            raise ValueError("FieldParams: z_rand must be > 0 (else one outlier beam zeroes a particle)")


@dataclass(frozen=True)
class BeamParams:
    """Beam-model parameters (Table 6.1, eqs. 6.4-6.12)."""

    z_hit: float = 0.8
    z_short: float = 0.1
    z_max: float = 0.05
    z_rand: float = 0.05
    sigma_hit: float = 0.1
    lambda_short: float = 0.1
    normalize: bool = True
    max_range: float | None = None

    def __post_init__(self) -> None:
        if not self.sigma_hit > 0 or not self.lambda_short > 0:
            raise ValueError("BeamParams: sigma_hit and lambda_short must be > 0")
        ws = (self.z_hit, self.z_short, self.z_max, self.z_rand)
        if min(ws) < 0 or sum(ws) <= 0:
            raise ValueError(f"BeamParams: mixture weights must be >= 0 and not all 0, got {ws}")
        if self.z_rand <= 0:
            raise ValueError("BeamParams: z_rand must be > 0")

    def as_array(self) -> Array:
        return np.array(
            [self.z_hit, self.z_short, self.z_max, self.z_rand, self.sigma_hit, self.lambda_short]
        )


def _first_attr(obj, names, default=None):
    for n in names:
        if hasattr(obj, n):
            v = getattr(obj, n)
            if v is not None and not callable(v):
                return v
    return default


def field_params_of(model) -> FieldParams | None:
    """Fused-kernel parameters of a likelihood-field model, or ``None`` if it is not one.

    Recognized: :class:`FieldParams`; any object whose class name contains ``LikelihoodField`` with a
    ``sigma_hit``/``sigma`` attribute (and optionally ``z_hit``, ``z_rand``, ``max_range``).
    """
    if isinstance(model, FieldParams):
        return model
    if "LikelihoodField" not in type(model).__name__:
        return None
    sigma = _first_attr(model, ("sigma_hit", "sigma"))
    if sigma is None:
        return None
    z_rand = float(_first_attr(model, ("z_rand", "z_random"), 0.05))
    if not z_rand > 0:
        return None  # the generic path handles z_rand = 0 (-inf log-likelihoods)
    return FieldParams(
        sigma_hit=float(sigma),
        z_hit=float(_first_attr(model, ("z_hit",), 0.95)),
        z_rand=z_rand,
        max_range=_first_attr(model, ("max_range", "z_max_range")),
        max_policy=str(_first_attr(model, ("max_policy",), "skip")),
    )


def beam_params_of(model) -> BeamParams | None:
    """Fused-kernel parameters of a beam model, or ``None`` if it is not one.

    Recognized: :class:`BeamParams`; any object whose class name contains ``BeamModel`` with
    ``z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short`` attributes.
    """
    if isinstance(model, BeamParams):
        return model
    if "BeamModel" not in type(model).__name__:
        return None
    if not float(_first_attr(model, ("z_rand",), 0.0)) > 0:
        return None
    names = ("z_hit", "z_short", "z_max", "z_rand", "sigma_hit", "lambda_short")
    vals = {}
    for n in names:
        v = _first_attr(model, (n, {"sigma_hit": "sigma", "lambda_short": "lambda_"}.get(n, n)))
        if v is None:
            return None
        vals[n] = float(v)
    return BeamParams(
        **vals,
        normalize=bool(_first_attr(model, ("normalize",), True)),
        max_range=_first_attr(model, ("max_range",)),
    )


# ------------------------------------------------------------------------------------- weighers


class FieldWeigher:
    """Fused likelihood-field weighting against a :class:`MapView` (tables cached per ``z_max``)."""

    kind = "likelihood"

    def __init__(self, view: MapView, params: FieldParams) -> None:
        self.view = view
        self.params = params
        self.skipped = 0  # beams left out by beam skipping in the last call
        self.used = None  # and, when some were, the mask (B,) of the beams kept
        self._tables: dict[float, tuple[NDArray[np.float32], float]] = {}
        if params.max_range is not None:
            self.table(float(params.max_range))  # build now, not inside the first update

    def table(self, max_range: float) -> tuple[NDArray[np.float32], float]:
        """Per-cell log-likelihood table ``(H, W)`` float32 and the off-map value for ``z_max``."""
        zmax = float(self.params.max_range or max_range)
        if zmax not in self._tables:
            p = self.params
            d = self.view.distance.astype(np.float64)
            dens = p.z_hit * np.exp(-0.5 * (d / p.sigma_hit) ** 2) / (p.sigma_hit * math.sqrt(2 * math.pi))
            tab = np.log(dens + p.z_rand / zmax).astype(np.float32)
            self._tables[zmax] = (np.ascontiguousarray(tab), math.log(p.z_rand / zmax))
        return self._tables[zmax]

    def beams(self, ranges: Array, angles: Array, max_range: float) -> tuple[Array, Array]:
        """Beams the model uses: ``"skip"`` drops max-range readings, ``"uniform"`` keeps them."""
        if self.params.max_policy == "uniform":
            return ranges, angles
        zmax = float(self.params.max_range or max_range)
        keep = ranges < min(zmax, max_range)
        return ranges[keep], angles[keep]

    def loglik(
        self, particles: Array, offset: Array, ranges: Array, angles: Array, max_range: float
    ) -> Array:
        tab, outside = self.table(max_range)
        zmax = float(self.params.max_range or max_range)
        hit = ranges < min(zmax, max_range)
        n_max = int(ranges.shape[0] - hit.sum())
        ex = np.ascontiguousarray(ranges[hit] * np.cos(angles[hit]))
        ey = np.ascontiguousarray(ranges[hit] * np.sin(angles[hit]))
        out = np.empty(particles.shape[0])
        v = self.view
        p = self.params
        self.used = None
        self.skipped = 0
        if p.beam_skip > 0 and particles.shape[0] > 1:
            use = np.ones(ex.shape[0], dtype=np.bool_)
            self.skipped = field_loglik_skip_kernel(
                particles, offset, ex, ey, tab, v.distance, v.resolution, float(v.origin[0]),
                float(v.origin[1]), outside, p.beam_skip, p.beam_skip_threshold, p.beam_skip_error, out, use,
            )  # fmt: skip
            if self.skipped:
                self.used = np.ones(ranges.shape[0], dtype=np.bool_)
                self.used[np.flatnonzero(hit)[~use]] = False
        else:
            field_loglik_kernel(
                particles, offset, ex, ey, tab, v.resolution, float(v.origin[0]), float(v.origin[1]), outside,
                out,
            )  # fmt: skip
        if n_max:
            out += n_max * outside
        return out

    def per_beam(self, pose: Array, offset: Array, ranges: Array, angles: Array, max_range: float) -> Array:
        """Per-beam log-likelihoods ``(B,)`` for one robot pose ``(3,)``, interpolated as in the kernel."""
        tab, outside = self.table(max_range)
        zmax = float(self.params.max_range or max_range)
        lp = compose(np.asarray(pose, dtype=np.float64), offset)
        a = lp[2] + angles
        v = self.view
        gx = (lp[0] + ranges * np.cos(a) - v.origin[0]) / v.resolution - 0.5
        gy = (lp[1] + ranges * np.sin(a) - v.origin[1]) / v.resolution - 0.5
        ix = np.floor(gx).astype(np.int64)
        iy = np.floor(gy).astype(np.int64)
        h, w = tab.shape
        inside = (ix >= 0) & (iy >= 0) & (ix < w - 1) & (iy < h - 1) & (ranges < min(zmax, max_range))
        out = np.full(ranges.shape[0], outside)
        i, j = ix[inside], iy[inside]
        ax, ay = gx[inside] - i, gy[inside] - j
        v0 = tab[j, i] + ax * (tab[j, i + 1] - tab[j, i])
        v1 = tab[j + 1, i] + ax * (tab[j + 1, i + 1] - tab[j + 1, i])
        out[inside] = v0 + ay * (v1 - v0)
        return out


class BeamWeigher:
    """Beam-model weighting: exact ray casting (:func:`pfslam.maps.cast_rays`, free-square index built
    once per map) and a fused numba kernel for the mixture density."""

    kind = "beam"

    def __init__(self, view: MapView, params: BeamParams) -> None:
        from pfslam.maps import free_square_index

        self.view = view
        self.params = params
        self._p = params.as_array()
        self._index = free_square_index(view.occupied)

    def beams(self, ranges: Array, angles: Array, max_range: float) -> tuple[Array, Array]:
        zmax = float(self.params.max_range or max_range)
        return np.minimum(ranges, zmax), angles

    def expected(self, particles: Array, offset: Array, angles: Array, max_range: float) -> Array:
        """Expected ranges ``(N, B)`` of the beams from the laser poses ``particles ⊕ offset``."""
        from pfslam.maps import cast_rays

        v = self.view
        laser = compose(particles, offset)
        return cast_rays(v.occupied, v.origin, v.resolution, laser, angles, max_range, index=self._index)

    def _run(self, particles, offset, ranges, angles, max_range, per_beam):
        zmax = float(self.params.max_range or max_range)
        exp = self.expected(particles, offset, np.ascontiguousarray(angles), zmax)
        out = np.empty(particles.shape[0])
        beam_loglik_kernel(
            exp, np.ascontiguousarray(ranges), zmax, self._p, bool(self.params.normalize), out, per_beam
        )
        return out

    def loglik(
        self, particles: Array, offset: Array, ranges: Array, angles: Array, max_range: float
    ) -> Array:
        return self._run(particles, offset, ranges, angles, max_range, np.empty((0, 0)))

    def per_beam(self, pose: Array, offset: Array, ranges: Array, angles: Array, max_range: float) -> Array:
        """Per-beam log densities ``(B,)`` for one robot pose ``(3,)``."""
        pb = np.empty((1, ranges.shape[0]))
        self._run(np.asarray(pose, dtype=np.float64).reshape(1, 3), offset, ranges, angles, max_range, pb)
        return pb[0]


class GenericWeigher:
    """Any sensor model with ``log_likelihood(grid, laser_poses (N, 3), z (B,), angles (B,)) -> (N,)``.

    A model with ``log_likelihood_grid`` (the beam model of :mod:`pfslam.models`) is called through
    that; a model with ``precompute(grid)`` (the likelihood field) is given its precomputed table.
    """

    kind = "generic"

    def __init__(self, grid, model) -> None:
        fn = getattr(model, "log_likelihood_grid", None) or getattr(model, "log_likelihood", None)
        if fn is None:
            raise TypeError(
                f"sensor model {type(model).__name__} has no log_likelihood(grid, poses, z, angles)"
            )
        self._fn = fn
        self.grid = (
            model.precompute(grid)
            if hasattr(model, "precompute") and not hasattr(model, "log_likelihood_grid")
            else grid
        )
        self.model = model

    def beams(self, ranges: Array, angles: Array, max_range: float) -> tuple[Array, Array]:
        return ranges, angles

    def loglik(
        self, particles: Array, offset: Array, ranges: Array, angles: Array, max_range: float
    ) -> Array:
        laser = compose(particles, offset)
        ll = np.asarray(self._fn(self.grid, laser, ranges, angles), dtype=np.float64)
        if ll.shape != (particles.shape[0],):
            raise ValueError(f"sensor model returned shape {ll.shape}, expected ({particles.shape[0]},)")
        return np.where(np.isnan(ll), -np.inf, ll)

    def per_beam(self, pose: Array, offset: Array, ranges: Array, angles: Array, max_range: float) -> Array:
        """Per-beam log-likelihoods ``(B,)`` for one robot pose (one model call per beam)."""
        p = np.asarray(pose, dtype=np.float64).reshape(1, 3)
        return np.array(
            [
                self.loglik(p, offset, ranges[b : b + 1], angles[b : b + 1], max_range)[0]
                for b in range(ranges.shape[0])
            ]
        )
