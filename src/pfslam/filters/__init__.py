"""pfslam.filters: generic Bayes filters (Thrun et al., *Probabilistic Robotics*, ch. 3-4).

* :mod:`.weights` -- log-weights, log-sum-exp normalization, ESS, immutable :class:`Weights`.
* :mod:`.resampling` -- resamplers ``(W, M, rng) -> indices`` registered by name.
* :mod:`.particle` -- :class:`ParticleState`, :class:`ParticleFilter` (bootstrap / SIR),
  :class:`AuxiliaryParticleFilter`, weighted estimates.
* :mod:`.kalman` -- Kalman filter, extended Kalman filter (Joseph form), numerical Jacobians.
* :mod:`.histogram` -- discrete (grid) Bayes filter.
* :mod:`.kernels_n2` -- exact and fast O(N^2) kernel sums in log space (Gaussian, per-source
  variances, numba and NumPy kernels).
* :mod:`.marginal` -- the marginal particle filter (Klaas, de Freitas & Doucet 2005), plain and
  auxiliary, and :func:`marginal_reweight` for filters that keep their own state.
* :mod:`.score` -- particle score and observed information (Poyiadjis, Doucet & Singh 2011),
  online and batch parameter estimation.
* :mod:`.bayes_params` -- SMC^2 (Chopin, Jacob & Papaspiliopoulos 2013) for static parameters.

The filters are generic: they take models as arguments and import no concrete model.
"""

from .bayes_params import SMC2, BatchedAR1, SMC2History, SMC2State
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
from .kernels_n2 import (
    MAX_FAST_LEVELS,
    CallableKernel,
    FastSumInfo,
    GaussianKernel,
    NjitKernel,
    ScalarGaussianKernel,
    callable_log_kernel_sum,
    fast_gauss_error_bound,
    fast_gauss_sum,
    gaussian_log_kernel_sum,
    log_kernel_matrix_sum,
    njit_log_kernel_sum,
    quantize_variances,
    scalar_gaussian_log_kernel_sum,
)
from .marginal import (
    LinearGaussianModel,
    MarginalParticleFilter,
    MarginalStep,
    marginal_log_weights,
    marginal_reweight,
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
from .score import (
    ConstantStep,
    EstimationResult,
    LinearGaussianAR1,
    MarginalScore,
    PathScore,
    PowerStep,
    ScoreState,
    batch_estimate,
    recursive_mle,
)
from .weights import Weights, ess, log_mean_exp, log_normalize, log_sum_exp

__all__ = [
    "AuxiliaryParticleFilter",
    "BatchedAR1",
    "CallableKernel",
    "ConstantStep",
    "EstimationResult",
    "ExtendedKalmanFilter",
    "FastSumInfo",
    "FilterHistory",
    "GaussianKernel",
    "HistogramFilter",
    "KalmanFilter",
    "KalmanResult",
    "KalmanUpdate",
    "LinearGaussianAR1",
    "LinearGaussianModel",
    "MAX_FAST_LEVELS",
    "MarginalParticleFilter",
    "MarginalScore",
    "MarginalStep",
    "NjitKernel",
    "ParticleFilter",
    "ParticleState",
    "PathScore",
    "PowerStep",
    "RESAMPLERS",
    "Resampler",
    "SMC2",
    "SMC2History",
    "SMC2State",
    "ScalarGaussianKernel",
    "ScoreState",
    "Weights",
    "batch_estimate",
    "bootstrap_filter",
    "callable_log_kernel_sum",
    "check_weights",
    "ess",
    "fast_gauss_error_bound",
    "fast_gauss_sum",
    "gaussian_log_kernel_sum",
    "gaussian_update",
    "get_resampler",
    "kf_predict",
    "kf_update",
    "log_kernel_matrix_sum",
    "log_mean_exp",
    "log_normalize",
    "log_sum_exp",
    "marginal_log_weights",
    "marginal_reweight",
    "multinomial",
    "njit_log_kernel_sum",
    "numerical_jacobian",
    "quantize_variances",
    "recursive_mle",
    "resample_state",
    "residual",
    "residual_systematic",
    "reweight_state",
    "scalar_gaussian_log_kernel_sum",
    "stratified",
    "summarize",
    "systematic",
    "take_particles",
    "weighted_cov",
    "weighted_mean",
]
