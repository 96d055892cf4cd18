"""Registration from no guess, for re-initialisation: FPFH + RANSAC (open3d), the classical peer of
RIENet's global regime."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from registration.preprocess import clean_points


@dataclass
class FpfhSettings:
    """KITTI settings: 0.5 m voxels (0.3 m took 29 s per KITTI 01 pair for the same accuracy),
    normals over 1.5 m, FPFH over 2.5 m, inlier distance 2 voxels, mutual feature matches."""

    voxel_m: float = 0.5
    normal_radius_m: float = 1.5
    feature_radius_m: float = 2.5
    max_iterations: int = 100_000
    confidence: float = 0.999
    mutual: bool = True
    seed: int = 0


class FpfhRansac:
    """open3d FPFH features and RANSAC over their matches: T_target_source from no guess."""

    def __init__(self, settings: FpfhSettings | None = None) -> None:
        self.settings = settings or FpfhSettings()

    def features(self, xyz: np.ndarray):
        """(open3d cloud, its FPFH features) of (N, 3) points, at the settings' voxels."""
        import open3d as o3d

        s = self.settings
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(clean_points(xyz)))
        pcd = pcd.voxel_down_sample(s.voxel_m)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=s.normal_radius_m, max_nn=30))
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=s.feature_radius_m, max_nn=100))
        return pcd, fpfh

    def register(self, source: np.ndarray, target: np.ndarray, source_features=None, target_features=None) -> np.ndarray:
        """(4, 4) T_target_source; features() outputs may be passed to reuse them."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        s = self.settings
        o3d.utility.random.seed(s.seed)
        src, f_src = source_features or self.features(source)
        tgt, f_tgt = target_features or self.features(target)
        dist = 2.0 * s.voxel_m
        result = reg.registration_ransac_based_on_feature_matching(
            src, tgt, f_src, f_tgt, s.mutual, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(s.max_iterations, s.confidence),
        )
        return np.asarray(result.transformation, dtype=np.float64).copy()
