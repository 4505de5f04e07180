"""Probabilistic motion and measurement models (Thrun, Burgard & Fox, *Probabilistic Robotics*).

* Motion (ch. 5): :class:`OdometryMotionModel` (sec. 5.4), :class:`VelocityMotionModel` (sec. 5.3),
  with :func:`decompose` / :func:`compose_increment` for odometry increments.
* Range finders (ch. 6): :class:`BeamModel` (sec. 6.3) with :func:`fit_beam_model` /
  :func:`fit_from_map` (Table 6.2), :class:`LikelihoodFieldModel` (sec. 6.4).
* Landmarks (sec. 6.6): :class:`RangeBearingModel`.

Every model samples and scores whole particle sets ``(N, ...)`` at once; log densities throughout.
"""

from .beam import BeamModel, fit_beam_model, fit_from_map
from .likelihood_field import LikelihoodField, LikelihoodFieldModel, subsample_beams
from .motion import OdometryMotionModel, VelocityMotionModel, compose_increment, decompose
from .range_bearing import RangeBearingModel

__all__ = [
    "BeamModel",
    "LikelihoodField",
    "LikelihoodFieldModel",
    "OdometryMotionModel",
    "RangeBearingModel",
    "VelocityMotionModel",
    "compose_increment",
    "decompose",
    "fit_beam_model",
    "fit_from_map",
    "subsample_beams",
]
