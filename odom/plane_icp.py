"""A target cloud with normals for repeated point-to-plane ICP (open3d)."""

from __future__ import annotations

import numpy as np


class PlaneTarget:
    """A target cloud with its normals (computed once) for repeated point-to-plane ICP."""

    def __init__(self, points: np.ndarray) -> None:
        import open3d as o3d

        self.cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
        self.cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.5, max_nn=30))

    def align(self, source: np.ndarray, T: np.ndarray, min_overlap: float = 0.5,
              distances_m: tuple[float, ...] = (1.0, 0.5)) -> tuple[np.ndarray, float]:
        """open3d point-to-plane ICP (1.0 m then 0.5 m correspondences) of source (n, 3) onto this
        cloud from T. Returns (T_target_source, inlier RMSE in metres); the RMSE is infinite below
        min_overlap."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(source, dtype=np.float64)))
        result = None
        for max_distance in distances_m:
            result = reg.registration_icp(src, self.cloud, max_distance, T, reg.TransformationEstimationPointToPlane(),
                                          reg.ICPConvergenceCriteria(max_iteration=30))
            T = result.transformation
        rmse = result.inlier_rmse if result.fitness >= min_overlap else float("inf")
        return np.asarray(T), float(rmse)
