"""Optimization-based SLAM back end: SE(2) pose(-landmark) graph optimization and a laser loop-closure
refiner (Grisetti et al., "A tutorial on graph-based SLAM", IEEE ITS Magazine 2010)."""

from .initial import lago_initial_guess
from .optimize import (
    ROBUST_KERNELS,
    OptimizeResult,
    edge_errors,
    graph_chi2,
    linearize,
    optimize,
    robust_cost,
    robust_weight,
)
from .refine import RefineInfo, RefineParams, keyframe_indices, refine_trajectory

__all__ = [
    "ROBUST_KERNELS",
    "OptimizeResult",
    "RefineInfo",
    "RefineParams",
    "keyframe_indices",
    "lago_initial_guess",
    "refine_trajectory",
    "edge_errors",
    "graph_chi2",
    "linearize",
    "optimize",
    "robust_cost",
    "robust_weight",
]
