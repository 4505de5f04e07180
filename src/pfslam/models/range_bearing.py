"""Range-bearing measurement model of point landmarks.

Implements Thrun, Burgard & Fox, *Probabilistic Robotics* (2005), sec. 6.6 (feature-based
measurement model, Eq. 6.40 and Table 6.4) with the Jacobians used by EKF localization
(sec. 7.4, Eq. 7.14), EKF SLAM (sec. 10.2) and FastSLAM (sec. 13.3, landmark initialization by
the inverse model).

A landmark at ``m = (mx, my)`` seen from the pose ``(x, y, theta)`` gives::

    r   = sqrt((mx - x)^2 + (my - y)^2) + N(0, sigma_range^2)
    phi = atan2(my - y, mx - x) - theta  + N(0, sigma_bearing^2)      (wrapped to [-pi, pi))

Shapes: poses ``(..., 3)``, landmarks ``(..., L, 2)``; the pose gets an axis for the landmarks, so
``(N, 3)`` with ``(L, 2)`` or ``(N, L, 2)`` gives ``(N, L, 2)``.  The Jacobian functions
broadcast their leading axes plainly (pass ``poses[:, None]`` for ``(N, L)`` landmarks).  All
Jacobians are undefined when the landmark coincides with the sensor (``r = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pfslam.geometry import wrap_angle

Array = NDArray[np.float64]

__all__ = ["RangeBearingModel"]


def _pose(p: ArrayLike, name: str = "pose") -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), got {a.shape}")
    return a


def _pair(p: ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), got {a.shape}")
    return a


@dataclass(frozen=True)
class RangeBearingModel:
    """Range-bearing sensor with independent Gaussian noise.

    Parameters
    ----------
    sigma_range : float
        Range noise standard deviation (m), ``> 0``.
    sigma_bearing : float
        Bearing noise standard deviation (rad), ``> 0``.
    """

    sigma_range: float
    sigma_bearing: float

    def __post_init__(self) -> None:
        for name in ("sigma_range", "sigma_bearing"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"RangeBearingModel: {name} must be finite and > 0, got {v}")

    @property
    def R(self) -> Array:
        """Measurement noise covariance ``diag(sigma_range^2, sigma_bearing^2)`` ``(2, 2)``."""
        return np.diag([self.sigma_range**2, self.sigma_bearing**2])

    def predict(self, poses: ArrayLike, landmarks: ArrayLike) -> Array:
        """Noise-free measurements of landmarks.

        Parameters
        ----------
        poses : array_like, shape (..., 3), e.g. (N, 3)
        landmarks : array_like, shape (..., L, 2), e.g. (L, 2) or (N, L, 2)

        Returns
        -------
        ndarray, shape (..., L, 2)
            ``(range, bearing)``, bearing wrapped to ``[-pi, pi)``.
        """
        p = _pose(poses, "poses")[..., None, :]
        m = _pair(landmarks, "landmarks")
        if m.ndim < 2:
            raise ValueError(f"landmarks: expected shape (..., L, 2), got {m.shape}")
        dx = m[..., 0] - p[..., 0]
        dy = m[..., 1] - p[..., 1]
        r = np.hypot(dx, dy)
        b = wrap_angle(np.arctan2(dy, dx) - p[..., 2])
        return np.stack(np.broadcast_arrays(r, b), axis=-1)

    def jacobian_pose(self, pose: ArrayLike, landmark: ArrayLike) -> Array:
        """``d (r, phi) / d (x, y, theta)``, shape ``(..., 2, 3)`` (Eq. 7.14).

        Parameters
        ----------
        pose : array_like, shape (..., 3)
        landmark : array_like, shape (..., 2)
            Leading axes broadcast against those of ``pose``.
        """
        p = _pose(pose)
        m = _pair(landmark, "landmark")
        dx = m[..., 0] - p[..., 0]
        dy = m[..., 1] - p[..., 1]
        q = dx * dx + dy * dy
        r = np.sqrt(q)
        shape = np.broadcast(dx, p[..., 2]).shape
        j = np.zeros(shape + (2, 3))
        j[..., 0, 0] = -dx / r
        j[..., 0, 1] = -dy / r
        j[..., 1, 0] = dy / q
        j[..., 1, 1] = -dx / q
        j[..., 1, 2] = -1.0
        return j

    def jacobian_landmark(self, pose: ArrayLike, landmark: ArrayLike) -> Array:
        """``d (r, phi) / d (mx, my)``, shape ``(..., 2, 2)``."""
        p = _pose(pose)
        m = _pair(landmark, "landmark")
        dx = m[..., 0] - p[..., 0]
        dy = m[..., 1] - p[..., 1]
        q = dx * dx + dy * dy
        r = np.sqrt(q)
        j = np.empty(dx.shape + (2, 2))
        j[..., 0, 0] = dx / r
        j[..., 0, 1] = dy / r
        j[..., 1, 0] = -dy / q
        j[..., 1, 1] = dx / q
        return j

    def inverse(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """Landmark position of a measurement: ``(x + r cos(theta + phi), y + r sin(theta + phi))``.

        Parameters
        ----------
        pose : array_like, shape (..., 3)
        z : array_like, shape (..., 2)
            ``(range, bearing)``; leading axes broadcast against those of ``pose``.

        Returns
        -------
        ndarray, shape (..., 2)
        """
        p = _pose(pose)
        zz = _pair(z, "z")
        a = p[..., 2] + zz[..., 1]
        x = p[..., 0] + zz[..., 0] * np.cos(a)
        y = p[..., 1] + zz[..., 0] * np.sin(a)
        return np.stack(np.broadcast_arrays(x, y), axis=-1)

    def inverse_jacobian_pose(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """``d inverse / d (x, y, theta)``, shape ``(..., 2, 3)``."""
        p = _pose(pose)
        zz = _pair(z, "z")
        a = p[..., 2] + zz[..., 1]
        rs = zz[..., 0] * np.sin(a)
        rc = zz[..., 0] * np.cos(a)
        j = np.zeros(rs.shape + (2, 3))
        j[..., 0, 0] = 1.0
        j[..., 1, 1] = 1.0
        j[..., 0, 2] = -rs
        j[..., 1, 2] = rc
        return j

    def inverse_jacobian_z(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """``d inverse / d (r, phi)``, shape ``(..., 2, 2)``.

        A new landmark's covariance is ``G R G^T`` with ``G`` this Jacobian (FastSLAM).
        """
        p = _pose(pose)
        zz = _pair(z, "z")
        a = p[..., 2] + zz[..., 1]
        c = np.cos(a)
        s = np.sin(a)
        j = np.empty(np.broadcast(a, zz[..., 0]).shape + (2, 2))
        j[..., 0, 0] = c
        j[..., 0, 1] = -zz[..., 0] * s
        j[..., 1, 0] = s
        j[..., 1, 1] = zz[..., 0] * c
        return j

    def log_prob(self, z: ArrayLike, pred: ArrayLike) -> Array:
        """Log density of measurements given predictions (bearing difference wrapped).

        Parameters
        ----------
        z, pred : array_like, shape (..., 2)
            Leading axes broadcast.

        Returns
        -------
        ndarray, shape (...,)
        """
        zz = _pair(z, "z")
        pp = _pair(pred, "pred")
        er = (zz[..., 0] - pp[..., 0]) / self.sigma_range
        eb = wrap_angle(zz[..., 1] - pp[..., 1]) / self.sigma_bearing
        return -0.5 * (er * er + eb * eb) - math.log(2.0 * math.pi * self.sigma_range * self.sigma_bearing)

    def sample(self, poses: ArrayLike, landmarks: ArrayLike, rng: np.random.Generator) -> Array:
        """Noisy measurements ``(..., L, 2)`` of landmarks (shapes as in :meth:`predict`).

        The range noise is Gaussian as in :meth:`log_prob` (a range near 0 may come out
        negative); bearings are wrapped.
        """
        pred = self.predict(poses, landmarks)
        noise = rng.standard_normal(pred.shape)
        r = pred[..., 0] + self.sigma_range * noise[..., 0]
        b = wrap_angle(pred[..., 1] + self.sigma_bearing * noise[..., 1])
        return np.stack([r, b], axis=-1)
