"""SE(2) geometry: poses ``(..., 3)`` as ``(x, y, theta)``, vectorized over leading axes."""

from .se2 import (
    between,
    compose,
    inverse,
    to_matrix,
    from_matrix,
    transform_points,
    wrap_angle,
    angle_diff,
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
