"""pfslam.filters: generic Bayes filters (Thrun et al., *Probabilistic Robotics*, ch. 3-4).

* :mod:`.weights` -- log-weights, log-sum-exp normalization, ESS, immutable :class:`Weights`.
* :mod:`.resampling` -- resamplers ``(W, M, rng) -> indices`` registered by name.
* :mod:`.particle` -- :class:`ParticleState`, :class:`ParticleFilter` (bootstrap / SIR),
  :class:`AuxiliaryParticleFilter`, weighted estimates.
* :mod:`.kalman` -- Kalman filter, extended Kalman filter (Joseph form), numerical Jacobians.
* :mod:`.histogram` -- discrete (grid) Bayes filter.

The filters are generic: they take models as arguments and import no concrete model.
"""

from .histogram import HistogramFilter
from .kalman import (
    ExtendedKalmanFilter,
    KalmanFilter,
    KalmanResult,
    KalmanUpdate,
    gaussian_update,
    kf_predict,
    kf_update,
    numerical_jacobian,
)
from .particle import (
    AuxiliaryParticleFilter,
    FilterHistory,
    ParticleFilter,
    ParticleState,
    bootstrap_filter,
    resample_state,
    reweight_state,
    summarize,
    take_particles,
    weighted_cov,
    weighted_mean,
)
from .resampling import (
    RESAMPLERS,
    Resampler,
    check_weights,
    get_resampler,
    multinomial,
    residual,
    residual_systematic,
    stratified,
    systematic,
)
from .weights import Weights, ess, log_mean_exp, log_normalize, log_sum_exp

__all__ = [
    "RESAMPLERS",
    "AuxiliaryParticleFilter",
    "ExtendedKalmanFilter",
    "FilterHistory",
    "HistogramFilter",
    "KalmanFilter",
    "KalmanResult",
    "KalmanUpdate",
    "ParticleFilter",
    "ParticleState",
    "Resampler",
    "Weights",
    "bootstrap_filter",
    "check_weights",
    "ess",
    "gaussian_update",
    "get_resampler",
    "kf_predict",
    "kf_update",
    "log_mean_exp",
    "log_normalize",
    "log_sum_exp",
    "multinomial",
    "numerical_jacobian",
    "resample_state",
    "residual",
    "residual_systematic",
    "reweight_state",
    "stratified",
    "summarize",
    "systematic",
    "take_particles",
    "weighted_cov",
    "weighted_mean",
]
