"""SE(2) algebra on poses stored as arrays ``(..., 3)`` = ``(x, y, theta)``.

All functions are pure and broadcast over leading axes (NumPy broadcasting rules), so a
``(N, 3)`` particle set can be composed with a single ``(3,)`` increment.  Angles are wrapped to
``[-pi, pi)``.

Conventions (Thrun, Burgard & Fox, *Probabilistic Robotics*, ch. 5; Lu & Milios 1997 for ⊕/⊖):

* ``compose(a, b)`` is ``a ⊕ b``: the pose ``b`` expressed in the frame of ``a``, mapped to the
  world frame.
* ``inverse(a)`` is ``⊖a``, so ``compose(inverse(a), a) == 0``.
* ``between(a, b)`` is ``⊖a ⊕ b``: the pose of ``b`` in the frame of ``a`` (the relative motion
  from ``a`` to ``b``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "angle_diff",
    "between",
    "compose",
    "from_matrix",
    "inverse",
    "to_matrix",
    "transform_points",
    "wrap_angle",
]


def _as_pose(p: ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected a pose array of shape (..., 3), got shape {a.shape}")
    return a


def wrap_angle(theta: ArrayLike) -> Array:
    """Wrap angles to ``[-pi, pi)``.  Any shape."""
    t = np.asarray(theta, dtype=np.float64)
    return (t + np.pi) % (2.0 * np.pi) - np.pi


def angle_diff(a: ArrayLike, b: ArrayLike) -> Array:
    """Smallest signed difference ``a - b`` wrapped to ``[-pi, pi)``."""
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))


def compose(a: ArrayLike, b: ArrayLike) -> Array:
    """``a ⊕ b``.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)
        Poses; leading axes broadcast.

    Returns
    -------
    ndarray, shape (broadcast(...), 3)
    """
    a = _as_pose(a, "a")
    b = _as_pose(b, "b")
    c = np.cos(a[..., 2])
    s = np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    t = wrap_angle(a[..., 2] + b[..., 2])
    return np.stack(np.broadcast_arrays(x, y, t), axis=-1)


def inverse(a: ArrayLike) -> Array:
    """``⊖a``: the inverse transform.  ``(..., 3) -> (..., 3)``."""
    a = _as_pose(a, "a")
    c = np.cos(a[..., 2])
    s = np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def between(a: ArrayLike, b: ArrayLike) -> Array:
    """``⊖a ⊕ b``: pose of ``b`` in the frame of ``a``.  ``(..., 3), (..., 3) -> (..., 3)``."""
    a = _as_pose(a, "a")
    b = _as_pose(b, "b")
    c = np.cos(a[..., 2])
    s = np.sin(a[..., 2])
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    x = c * dx + s * dy
    y = -s * dx + c * dy
    t = wrap_angle(b[..., 2] - a[..., 2])
    return np.stack(np.broadcast_arrays(x, y, t), axis=-1)


def to_matrix(a: ArrayLike) -> Array:
    """Homogeneous matrices ``(..., 3, 3)`` of poses ``(..., 3)``."""
    a = _as_pose(a, "a")
    c = np.cos(a[..., 2])
    s = np.sin(a[..., 2])
    m = np.zeros(a.shape[:-1] + (3, 3))
    m[..., 0, 0] = c
    m[..., 0, 1] = -s
    m[..., 1, 0] = s
    m[..., 1, 1] = c
    m[..., 0, 2] = a[..., 0]
    m[..., 1, 2] = a[..., 1]
    m[..., 2, 2] = 1.0
    return m


def from_matrix(m: ArrayLike) -> Array:
    """Poses ``(..., 3)`` of homogeneous matrices ``(..., 3, 3)``."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"expected matrices of shape (..., 3, 3), got {m.shape}")
    return np.stack([m[..., 0, 2], m[..., 1, 2], np.arctan2(m[..., 1, 0], m[..., 0, 0])], axis=-1)


def transform_points(pose: ArrayLike, points: ArrayLike) -> Array:
    """Map points from the frame of ``pose`` to the world frame.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
    points : array_like, shape (..., M, 2)
        Leading axes broadcast against those of ``pose``.

    Returns
    -------
    ndarray, shape (..., M, 2)
    """
    pose = _as_pose(pose, "pose")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim < 2 or pts.shape[-1] != 2:
        raise ValueError(f"points: expected shape (..., M, 2), got {pts.shape}")
    c = np.cos(pose[..., 2])[..., None]
    s = np.sin(pose[..., 2])[..., None]
    x = pose[..., 0][..., None] + c * pts[..., 0] - s * pts[..., 1]
    y = pose[..., 1][..., None] + s * pts[..., 0] + c * pts[..., 1]
    return np.stack([x, y], axis=-1)
