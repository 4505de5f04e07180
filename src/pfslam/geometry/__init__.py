"""SE(2) geometry: poses ``(..., 3)`` as ``(x, y, theta)``, vectorized over leading axes."""

from .se2 import (
    angle_diff,
    between,
    compose,
    from_matrix,
    inverse,
    to_matrix,
    transform_points,
    wrap_angle,
)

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
