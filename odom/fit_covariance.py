"""The network-free covariance of a frame whose pose ICP gave alone (rienet_schedule: triggers).

Registrar.fit_covariance needs both scans' RIENet input (0.3 m voxels, a 2048-point sample, its
kNN graph), about 10 ms a scan on this CPU, which the triggers schedule prepares only where RIENet
runs. Here the same point-to-plane fit is taken from what every frame already has: the sample
and normals of the degeneracy check (odom.degeneracy.scan_constraint) against the previous scan's
kiss-icp map points. Its information is scaled to `equivalent_points` sampled points, so that
it is on the scale of Registrar.fit_covariance's: on the 251 consecutive pairs of the three real
training drives (triggers schedule, both covariances of each frame) the sample's variances at
num_points were 1.58, 1.74 and 1.81 times the RIENet input's (median over frames of the geometric
mean over the six axes): the coarser kiss-icp points give flatter normals. SAMPLE_INFORMATION
scales num_points by that ratio.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from odom.degeneracy import ScanConstraint, point_tree
from registration.covariance import registration_covariance

SAMPLE_INFORMATION = 1.7  # RIENet-input sample points per constraint sample point, by information


class ScanFitCovariance:
    """(6, 6) covariance, GTSAM order, of T_{j-1, j} from the scan's constraint sample against
    the previous scan's map points; the previous scan's KD-tree is built once."""

    def __init__(self, equivalent_points: int, sigma_floor: float, max_distance_m: float = 1.0) -> None:
        self.equivalent_points = equivalent_points
        self.sigma_floor = sigma_floor
        self.max_distance_m = max_distance_m
        self._target: np.ndarray | None = None  # the previous scan's map points, and their tree
        self._tree: cKDTree | None = None

    def __call__(self, rel: np.ndarray, constraint: ScanConstraint, previous_points: np.ndarray) -> np.ndarray | None:
        """The covariance of rel (4, 4), which takes the scan's sample into the previous scan's
        frame where previous_points (k, 3) lie; None when fewer than 6 sampled points lie within
        max_distance_m of a previous point."""
        p, normals = constraint.points, constraint.normals  # (s, 3), (s, 3) sensor frame
        if len(p) < 6 or len(previous_points) == 0:
            return None
        moved = p @ rel[:3, :3].T + rel[:3, 3]  # (s, 3) in the previous scan's frame
        dist, idx = self._tree_of(previous_points).query(moved, k=1, distance_upper_bound=self.max_distance_m)
        close = np.isfinite(dist)
        if close.sum() < 6:
            return None
        nearest = previous_points[idx[close]]  # (c, 3)
        n_t = normals[close] @ rel[:3, :3].T
        n_t /= np.maximum(np.linalg.norm(n_t, axis=1, keepdims=True), 1e-12)
        # point to plane: only the residual along the normal is error, the rest is point spacing
        onto_plane = moved[close] - np.sum((moved[close] - nearest) * n_t, axis=1, keepdims=True) * n_t
        weights = np.full(int(close.sum()), self.equivalent_points / len(p))  # far points count as none
        return registration_covariance(rel, p[close], onto_plane, weights, self.sigma_floor, normals[close])

    def _tree_of(self, points: np.ndarray) -> cKDTree:
        if points is not self._target:
            self._target, self._tree = points, point_tree(points)
        return self._tree
