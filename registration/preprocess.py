"""Input preparation: voxel down-sampling, fixed-count sampling, kNN graphs, normalisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from kiss_icp.voxelization import voxel_down_sample as kiss_voxel_down_sample

from registration.errors import RegistrationError
from registration.knn import knn_indices, nearest_neighbours  # noqa: F401  (nearest_neighbours re-exported)


def clean_points(xyz: np.ndarray, min_points: int = 3) -> np.ndarray:
    """(N, 3) float64 finite points; RegistrationError on a wrong shape or too few points."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise RegistrationError(f"expected an (N, 3) point array, got shape {xyz.shape}")
    xyz = np.ascontiguousarray(xyz[:, :3], dtype=np.float64)  # no copy for (N, 3) float64 input
    if not np.isfinite(xyz).all():  # 0.1 ms; a row-wise test costs 1.7 ms on a KITTI scan
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) < min_points:
        raise RegistrationError(f"{len(xyz)} valid points, need at least {min_points}")
    return xyz


def voxel_downsample(xyz: np.ndarray, voxel_size: float, method: str = "centroid") -> np.ndarray:
    """(V, 3) one point per occupied voxel: the centroid (open3d's grid) or the first point in
    scan order (kiss-icp); voxel_size <= 0 returns the input."""
    if voxel_size <= 0:
        return xyz
    if method == "first":
        return kiss_voxel_down_sample(xyz, voxel_size)
    if method != "centroid":
        raise RegistrationError(f"unknown voxel method {method!r} (known: centroid, first)")
    return voxel_centroids(xyz, voxel_size)


def voxel_centroids(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """(V, 3) voxel centroids on open3d's grid (origin half a voxel below the minimum corner), so
    the voxels and their means are exactly those of `PointCloud.voxel_down_sample`.

    Voxels come in the scan order of their first point: pandas' hash factorisation of the cell
    keys numbers them so, without a sort. 2.2 ms on a KITTI scan inside the odometry loop, against
    open3d's 8.3 ms; a dense cell table took 3.4 ms there, with 90-200 ms page-fault spikes
    whenever a wider scan grew it. Grids too large for int64 keys are sorted instead.
    """
    xt = np.ascontiguousarray(xyz.T, dtype=np.float64)  # (3, N): row reductions are 30x faster
    origin = xt.min(axis=1) - 0.5 * voxel_size
    rel = xt - origin[:, None]
    rel /= voxel_size  # divide, not multiply by 1/v: open3d's rounding at cell borders
    top = rel.max(axis=1)  # (3,)
    if top.max() >= 2.0**62:
        raise RegistrationError(f"points span {np.ptp(xt, axis=1).max():.3g} m: too many {voxel_size} m voxels to index")
    ijk = rel.astype(np.int64)  # rel > 0, so truncation is floor; (3, N)
    dims = [int(d) + 1 for d in top]  # truncation is monotone: the largest index per axis
    if dims[0] * dims[1] * dims[2] < 1 << 62:  # Python ints: no overflow
        key = (ijk[0] * dims[1] + ijk[1]) * dims[2] + ijk[2]  # (N,)
        voxel_of = pd.factorize(key)[0]  # codes in order of first appearance
    else:
        voxel_of = first_appearance_ids(ijk.T)
    n_voxels = int(voxel_of.max()) + 1
    count = np.bincount(voxel_of, minlength=n_voxels).astype(np.float64)
    out = np.empty((n_voxels, 3))
    for axis in range(3):
        out[:, axis] = np.bincount(voxel_of, weights=xt[axis], minlength=n_voxels) / count
    return out


def first_appearance_ids(key: np.ndarray) -> np.ndarray:
    """(N,) ids of the distinct rows of `key` ((N,) or (N, k)), numbered in order of first
    appearance, from a sort: pandas' factorisation for keys that do not fit one int64."""
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inverse.ravel()]


def sample_indices(n_available: int, num_points: int, rng: np.random.Generator) -> np.ndarray:
    """(num_points,) indices: a random subset, or all points plus random repeats when too few."""
    if n_available >= num_points:
        return np.sort(rng.choice(n_available, num_points, replace=False))
    extra = rng.choice(n_available, num_points - n_available, replace=True)
    return np.concatenate([np.arange(n_available), extra])


def knn_numpy(xyz: np.ndarray, k: int) -> np.ndarray:
    """(N, k) int64 indices of the k nearest neighbours of each point, the point itself excluded."""
    return knn_indices(xyz, k)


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
