"""Global point map built from down-sampled keyframes, placed by their current poses.

Only a voxel-down-sampled float32 copy of each keyframe is stored (not every scan), so
memory stays bounded on long sequences; the world map is assembled on demand, so it
follows the pose graph after loop closures.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import open3d as o3d

from mapping.config import MapConfig
from mapping.errors import MappingError
from registration.preprocess import voxel_centroids

PoseLookup = Mapping[int, np.ndarray] | Callable[[int], np.ndarray]


def voxel_down_sample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(M, 3) float64 voxel centroids of (N, 3) points, on open3d's grid (the project's one
    centroid voxeliser, registration.preprocess.voxel_centroids)."""
    if len(points) == 0:
        return np.zeros((0, 3))
    return voxel_centroids(np.asarray(points, dtype=np.float64), voxel_m)


class GlobalMap:
    """Down-sampled keyframe scans in their sensor frames, at most config.max_points in all."""

    def __init__(self, config: MapConfig | None = None) -> None:
        self.config = config or MapConfig()
        self._keyframes: dict[int, np.ndarray] = {}  # kf_id -> (n, 3) float32, sensor frame
        self._n_points = 0  # stored over all keyframes
        self._cap = self.config.max_points_per_keyframe  # halved with every thinning
        self._rng = np.random.default_rng(self.config.seed)

    def add_keyframe(self, kf_id: int, points_local: np.ndarray) -> None:
        """Store a down-sampled copy of a keyframe scan (sensor frame, (N, 3))."""
        if kf_id in self._keyframes:
            raise MappingError(f"keyframe {kf_id} was already added to the map")
        pts = np.asarray(points_local, dtype=np.float64)  # (N, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise MappingError(f"keyframe points must be (N, 3), got {pts.shape}")
        c = self.config
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        pts = pts[np.linalg.norm(pts, axis=1) <= c.max_range_m]
        pts = voxel_down_sample(pts, c.keyframe_voxel_m)  # (n, 3)
        if len(pts) > self._cap:
            pts = pts[np.sort(self._rng.choice(len(pts), self._cap, replace=False))]
        self._keyframes[kf_id] = pts.astype(np.float32)
        self._n_points += len(pts)
        while self._n_points > c.max_points and self._thin():
            pass

    def points(self, poses: PoseLookup) -> np.ndarray:
        """(M, 3) world points of every keyframe placed by ``poses`` (dict or callable
        kf_id -> 4x4 T_world_sensor), voxel-down-sampled at voxel_size_m."""
        chunks = []
        for kf_id, local in self._keyframes.items():
            T = self._pose(kf_id, poses)  # (4, 4)
            chunks.append(local.astype(np.float64) @ T[:3, :3].T + T[:3, 3])  # (n, 3)
        if not chunks:
            return np.zeros((0, 3))
        return voxel_down_sample(np.concatenate(chunks), self.config.voxel_size_m)

    def _thin(self) -> bool:
        """Halve every stored keyframe (keep every other point) and the cap for later ones,
        so that old and new keyframes keep the same density; False when nothing is left
        to thin (one point per keyframe)."""
        before = self._n_points
        self._cap = max(1, self._cap // 2)
        self._n_points = 0
        for kf_id, pts in self._keyframes.items():
            self._keyframes[kf_id] = np.ascontiguousarray(pts[::2])  # (ceil(n / 2), 3)
            self._n_points += len(self._keyframes[kf_id])
        return self._n_points < before

    @staticmethod
    def _pose(kf_id: int, poses: PoseLookup) -> np.ndarray:
        if callable(poses):
            T = np.asarray(poses(kf_id), dtype=np.float64)  # (4, 4)
        elif kf_id in poses:
            T = np.asarray(poses[kf_id], dtype=np.float64)  # (4, 4)
        else:
            raise MappingError(f"no pose for map keyframe {kf_id}")
        if T.shape != (4, 4):
            raise MappingError(f"pose of keyframe {kf_id} must be (4, 4), got {T.shape}")
        return T


def write_ply(path: str | Path, points: np.ndarray) -> int:
    """Write (n, 3) points to a .ply file; MappingError naming the file when open3d cannot."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if not o3d.io.write_point_cloud(str(path), pcd):
        raise MappingError(f"{path}: open3d could not write the point cloud")
    return len(points)
