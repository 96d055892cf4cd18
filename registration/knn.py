"""k nearest neighbours on CPU arrays: pykdtree when installed, else torch (the GPU kit's machine)."""

from __future__ import annotations

import numpy as np
import torch


def nearest_neighbours(query: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """(Q, k) int64 indices into `points` of each query's k nearest points, nearest first.

    pykdtree in float32: 1.7 ms for 2048 points and k = 17 here, against open3d's kNN search at
    2.5 ms and scipy cKDTree's 7 ms.
    """
    k = min(k, len(points))
    q = np.ascontiguousarray(query, dtype=np.float32)
    p = np.ascontiguousarray(points, dtype=np.float32)
    try:
        from pykdtree.kdtree import KDTree
    except ImportError:
        d = torch.cdist(torch.from_numpy(q), torch.from_numpy(p))
        return d.topk(k, dim=1, largest=False, sorted=True).indices.numpy().astype(np.int64)
    _, idx = KDTree(p, leafsize=16).query(q, k=k)
    return idx.reshape(len(q), k).astype(np.int64)


def knn_indices(xyz: np.ndarray, k: int) -> np.ndarray:
    """(N, k) int64 nearest neighbours of each point, the point itself excluded (a duplicate listed
    before it takes its place, and the farthest of the k + 1 goes instead)."""
    idx = nearest_neighbours(xyz, xyz, k + 1)
    keep = idx != np.arange(len(xyz))[:, None]
    keep[keep.sum(1) > k, -1] = False
    return idx[keep].reshape(len(xyz), k)
