"""Input preparation: voxel down-sampling, fixed-count sampling, kNN graphs, normalisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import torch
from kiss_icp.voxelization import voxel_down_sample as kiss_voxel_down_sample
from scipy.spatial import cKDTree

from odom.errors import RegistrationError


def clean_points(xyz: np.ndarray, min_points: int = 3) -> np.ndarray:
    """(N, 3) float64 finite points; RegistrationError on a wrong shape or too few points."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise RegistrationError(f"expected an (N, 3) point array, got shape {xyz.shape}")
    xyz = np.ascontiguousarray(xyz[:, :3], dtype=np.float64)  # no copy for (N, 3) float64 input
    finite = np.isfinite(xyz.sum(axis=1))  # NaN or inf anywhere in a row makes its sum non-finite; 4x faster
    if not finite.all():
        xyz = xyz[finite]
    if len(xyz) < min_points:
        raise RegistrationError(f"{len(xyz)} valid points, need at least {min_points}")
    return xyz


def voxel_downsample(xyz: np.ndarray, voxel_size: float, method: str = "centroid") -> np.ndarray:
    """(V, 3) one point per occupied voxel: the centroid (open3d) or the first point in scan
    order (kiss-icp); voxel_size <= 0 returns the input."""
    if voxel_size <= 0:
        return xyz
    if method == "first":
        return kiss_voxel_down_sample(xyz, voxel_size)
    if method != "centroid":
        raise RegistrationError(f"unknown voxel method {method!r} (known: centroid, first)")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    return np.asarray(pcd.voxel_down_sample(voxel_size).points)


def sample_indices(n_available: int, num_points: int, rng: np.random.Generator) -> np.ndarray:
    """(num_points,) indices: a random subset, or all points plus random repeats when too few."""
    if n_available >= num_points:
        return np.sort(rng.choice(n_available, num_points, replace=False))
    extra = rng.choice(n_available, num_points - n_available, replace=True)
    return np.concatenate([np.arange(n_available), extra])


def knn_numpy(xyz: np.ndarray, k: int) -> np.ndarray:
    """(N, k) int64 indices of the k nearest neighbours of each point, the point itself excluded."""
    # One worker: for a few thousand points, thread start-up costs more than it saves (3.7 vs 4.0 ms).
    _, idx = cKDTree(xyz).query(xyz, k=k + 1)
    return _drop_self(torch.from_numpy(idx.astype(np.int64))[None])[0].numpy()


def knn_graph(xyz: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) kNN indices of (B, N, 3) points, the point itself excluded (torch; for training batches)."""
    with torch.no_grad():
        dist = torch.cdist(xyz, xyz)  # (B, N, N)
        idx = dist.topk(k + 1, dim=-1, largest=False, sorted=True).indices  # (B, N, k+1)
    return _drop_self(idx)


def _drop_self(idx: torch.Tensor) -> torch.Tensor:
    """Remove each point's own index from its sorted (B, N, k+1) neighbour list.

    The nearest hit is normally the point itself; with duplicated points it may be a twin, in
    which case the last (farthest) column goes instead so that every row keeps k entries.
    """
    B, N, kp1 = idx.shape
    own = torch.arange(N, device=idx.device).view(1, N, 1)
    is_self = idx == own  # (B, N, k+1)
    no_self = ~is_self.any(-1, keepdim=True)
    drop = is_self | (no_self & (torch.arange(kp1, device=idx.device) == kp1 - 1))
    # exactly one True per row: keep the others in their order
    return idx[~drop].view(B, N, kp1 - 1)


@dataclass(frozen=True)
class Normalization:
    """Network coordinates x_n = (x - center) / scale, shared by source and target.

    The centre is the target's centroid, so the target's normalised cloud (and its cached
    features) do not depend on the source.
    """

    center: np.ndarray  # (3,) metres
    scale: float  # metres per network unit

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        return (xyz - self.center) / self.scale

    def to_metric(self, T_n: np.ndarray) -> np.ndarray:
        """Metric 4x4 T with T x = s * (T_n ((x - c) / s)) + c, i.e. S^-1 T_n S in homogeneous form."""
        T_n = np.asarray(T_n, dtype=np.float64)
        R = T_n[:3, :3]
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = self.scale * T_n[:3, 3] + self.center - R @ self.center
        return T

    def points_to_metric(self, xyz_n: np.ndarray) -> np.ndarray:
        return np.asarray(xyz_n, dtype=np.float64) * self.scale + self.center
