"""pfslam.eval: accuracy and consistency measures.

* :mod:`pfslam.eval.relations` — relation error of Kümmerle et al. (AuRo 2009).
* :mod:`pfslam.eval.trajectory` — timestamp association, ATE (with SE(2) alignment) and RPE.
* :mod:`pfslam.eval.consistency` — NEES / NIS with chi-square bounds.
"""

from .consistency import ConsistencyResult, chi2_bounds, consistency, nees, nis, normalized_error_squared
from .relations import RelationError, relation_error
from .trajectory import ATEResult, RPEResult, align_se2, associate, ate, nearest_indices, rpe

__all__ = [
    "ATEResult",
    "ConsistencyResult",
    "RPEResult",
    "RelationError",
    "align_se2",
    "associate",
    "ate",
    "chi2_bounds",
    "consistency",
    "nearest_indices",
    "nees",
    "nis",
    "normalized_error_squared",
    "relation_error",
    "rpe",
]
