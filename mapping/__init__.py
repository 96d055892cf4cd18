"""Mapping back end: GTSAM pose graph, loop closure candidates and the global point map.

The only package that imports gtsam. The names below load on first use, so that
``mapping.errors`` imports without gtsam or pydantic.
"""

from importlib import import_module

_EXPORTS = {
    "LoopClosureConfig": "mapping.config",
    "MapConfig": "mapping.config",
    "MappingConfig": "mapping.config",
    "MotionPriorConfig": "mapping.config",
    "PoseGraphConfig": "mapping.config",
    "GlobalMap": "mapping.global_map",
    "DescriptorMatch": "mapping.loop_closure",
    "LoopCandidateCheck": "mapping.loop_closure",
    "LoopClosureDetector": "mapping.loop_closure",
    "CovarianceAverage": "mapping.noise",
    "FactorCounts": "mapping.factor_counts",
    "FactorKind": "mapping.factor_counts",
    "GraphErrors": "mapping.graph_solver",
    "PoseGraph": "mapping.pose_graph",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'mapping' has no attribute {name!r}")
    return getattr(import_module(_EXPORTS[name]), name)
