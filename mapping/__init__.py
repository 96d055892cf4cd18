"""Mapping back end: GTSAM pose graph, loop closure candidates and the global point map.

The only package that imports gtsam.
"""

from mapping.config import LoopClosureConfig, MapConfig, MappingConfig, MotionPriorConfig, PoseGraphConfig
from mapping.global_map import GlobalMap, get_global_map
from mapping.loop_closure import (
    DescriptorMatch,
    LoopCandidateCheck,
    LoopClosureDetector,
    get_loop_closure_detector,
)
from mapping.noise import CovarianceAverage
from mapping.pose_graph import FactorCounts, FactorKind, GraphErrors, PoseGraph, get_pose_graph

__all__ = [
    "CovarianceAverage",
    "DescriptorMatch",
    "FactorCounts",
    "FactorKind",
    "GlobalMap",
    "GraphErrors",
    "LoopCandidateCheck",
    "LoopClosureConfig",
    "LoopClosureDetector",
    "MapConfig",
    "MappingConfig",
    "MotionPriorConfig",
    "PoseGraph",
    "PoseGraphConfig",
    "get_global_map",
    "get_loop_closure_detector",
    "get_pose_graph",
]
