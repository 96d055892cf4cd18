"""Input preparation: voxel down-sampling, fixed-count sampling, kNN graphs, normalisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from kiss_icp.voxelization import voxel_down_sample as kiss_voxel_down_sample

from odom.errors import RegistrationError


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


def voxel_downsample(
    xyz: np.ndarray, voxel_size: float, method: str = "centroid", grid: CentroidVoxelizer | None = None
) -> np.ndarray:
    """(V, 3) one point per occupied voxel: the centroid (open3d's grid) or the first point in
    scan order (kiss-icp); voxel_size <= 0 returns the input. Pass a `grid` to reuse its table."""
    if voxel_size <= 0:
        return xyz
    if method == "first":
        return kiss_voxel_down_sample(xyz, voxel_size)
    if method != "centroid":
        raise RegistrationError(f"unknown voxel method {method!r} (known: centroid, first)")
    return (grid or CentroidVoxelizer())(xyz, voxel_size)


class CentroidVoxelizer:
    """Voxel centroids on open3d's grid (origin half a voxel below the minimum corner), so the
    voxels and their means are exactly those of `PointCloud.voxel_down_sample`.

    Voxels come in the scan order of their first point. A dense cell table kept between calls
    finds each point's voxel without a sort: 3.7 ms on a KITTI scan against open3d's 8.3 ms.
    Grids of more than `max_cells` cells (far outliers) are sorted instead. Not thread-safe.
    """

    def __init__(self, max_cells: int = 1 << 25) -> None:
        self.max_cells = max_cells  # int32 cells; only the touched pages become resident
        self._table = np.empty(0, dtype=np.int32)

    def __call__(self, xyz: np.ndarray, voxel_size: float) -> np.ndarray:
        xt = np.ascontiguousarray(xyz.T, dtype=np.float64)  # (3, N): row reductions are 30x faster
        origin = xt.min(axis=1) - 0.5 * voxel_size
        rel = xt - origin[:, None]
        rel /= voxel_size  # divide, not multiply by 1/v: open3d's rounding at cell borders
        top = rel.max(axis=1)  # (3,)
        if top.max() >= 2.0**62:
            raise RegistrationError(f"points span {np.ptp(xt, axis=1).max():.3g} m: too many {voxel_size} m voxels to index")
        ijk = rel.astype(np.int64)  # rel > 0, so truncation is floor; (3, N)
        dims = [int(d) + 1 for d in top]  # truncation is monotone: the largest index per axis
        cells = dims[0] * dims[1] * dims[2]  # Python int: no overflow
        if cells <= self.max_cells and xt.shape[1] < 1 << 31:  # int32 point indices
            voxel_of = self._ids_dense(self._linear(ijk, dims), cells)
        elif cells < 1 << 62:
            voxel_of = self._ids_sorted(self._linear(ijk, dims))
        else:
            voxel_of = self._ids_sorted(ijk.T)
        n_voxels = int(voxel_of.max()) + 1
        count = np.bincount(voxel_of, minlength=n_voxels).astype(np.float64)
        out = np.empty((n_voxels, 3))
        for axis in range(3):
            out[:, axis] = np.bincount(voxel_of, weights=xt[axis], minlength=n_voxels) / count
        return out

    @staticmethod
    def _linear(ijk: np.ndarray, dims: list[int]) -> np.ndarray:
        key = ijk[0] * dims[1]
        key += ijk[1]
        key *= dims[2]
        key += ijk[2]
        return key  # (N,)

    def _ids_dense(self, key: np.ndarray, cells: int) -> np.ndarray:
        if cells > len(self._table):
            self._table = np.empty(cells, dtype=np.int32)  # never read before written below
        order = np.arange(len(key), dtype=np.int32)
        self._table[key[::-1]] = order[::-1]  # written last to first: each cell keeps its first point
        first = self._table[key]  # (N,) first point of each point's cell
        rank = np.cumsum(first == order) - 1  # voxel ids in the scan order of the first points
        return rank[first]

    @staticmethod
    def _ids_sorted(key: np.ndarray) -> np.ndarray:
        """The same ids as _ids_dense, from a sort; `key` is (N,) or (N, 3)."""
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
    idx = nearest_neighbours(xyz, xyz, k + 1)
    if (idx[:, 0] == np.arange(len(idx))).all():  # the usual case: each point is its own nearest hit
        return idx[:, 1:]
    return _drop_self(torch.from_numpy(idx)[None])[0].numpy()  # duplicated points


def nearest_neighbours(query: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """(Q, k) int64 indices into `points` of each query's k nearest points, nearest first.

    open3d's kNN search: 3.8 ms for 2048 points and k = 17 here, against scipy cKDTree's 7 ms.
    """
    import open3d as o3d  # deferred: only preparation and guided matching need it

    k = min(k, len(points))
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32)))
    nns.knn_index()
    idx, _ = nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(query, dtype=np.float32)), k)
    return idx.numpy().astype(np.int64)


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
