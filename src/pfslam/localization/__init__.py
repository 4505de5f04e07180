"""Monte Carlo localization (Thrun, Burgard & Fox, *Probabilistic Robotics*, ch. 8).

* :class:`MCL` — MCL (Table 8.2) with KLD sampling (Table 8.4, Fox 2003) and augmented MCL
  (Table 8.3), generic over motion and sensor models, fused numba kernels for the likelihood field
  and the beam model; :class:`MCLState` is the belief as data, :class:`MCLResult` a whole run.
* :mod:`~pfslam.localization.kld` — Fox's sample-size bound and histogram bins.
* :mod:`~pfslam.localization.cluster` — pose estimate from the dominant particle cluster.
* :mod:`~pfslam.localization.sampling` — uniform-in-free-space and Gaussian particle sets.
* :class:`SensorInjector` — augmented MCL's random particles drawn where the current scan fits
  (Mixture MCL / sensor resetting; ``MCL(injection="sensor")``).
"""

from .cluster import PoseEstimate, dominant_cluster, weighted_pose_stats
from .kld import KLDConfig, kld_bound, kld_bound_exact, occupied_bins
from .mcl import MCL, MCLResult, MCLState
from .sampling import MapView, gaussian_poses, uniform_free_poses
from .sensor_injection import SensorInjector
from .sensors import BeamParams, FieldParams

__all__ = [
    "MCL",
    "BeamParams",
    "FieldParams",
    "KLDConfig",
    "MCLResult",
    "MCLState",
    "MapView",
    "PoseEstimate",
    "SensorInjector",
    "dominant_cluster",
    "gaussian_poses",
    "kld_bound",
    "kld_bound_exact",
    "occupied_bins",
    "uniform_free_poses",
    "weighted_pose_stats",
]
