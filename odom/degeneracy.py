"""How well a scan's own geometry constrains ICP; on a degenerate scan ICP's start is kept, or
its correction only along the directions the scan constrains (solution remapping: Zhang, Kaess
& Singh, "On degeneracy of optimization-based state estimation problems", ICRA 2016).

A point on a surface pins the pose only along its normal n: for the right perturbation
T Exp([w, v]) its residual moves by n . (w x p + v) = [p x n, n] . [w, v]. The scan's information
is the sum of those rows' outer products over its points, with rotations scaled by a lever arm
(w in metres at lever_m) so that all six eigenvalues count points' worth of planar evidence. A
corridor leaves its axis near zero, an open field with a few poles nearly everything.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np
from scipy.spatial import cKDTree

from odom.config import DegeneracyConfig
from registration.covariance import smallest_eigenpairs


@dataclass
class ScanConstraint:
    """The eigen-decomposition of a scan's point-to-plane information, tangent [lever_m * w, v]."""

    eigenvalues: np.ndarray  # (6,) ascending, in points' worth of planar evidence
    eigenvectors: np.ndarray  # (6, 6) unit columns, in the scaled tangent
    lever_m: float
    points: np.ndarray  # (s, 3) the sampled points, sensor frame
    normals: np.ndarray  # (s, 3) their planarity-scaled normals (zero off a surface)

    def weak_directions(self, min_information: float) -> int:
        """How many directions carry less than min_information points' worth of evidence."""
        return int(np.sum(self.eigenvalues < min_information))

    def remap(self, start: np.ndarray, icp: np.ndarray, min_information: float) -> np.ndarray:
        """ICP's pose (4, 4) with its correction of `start` (4, 4, same frame) kept only along the
        directions of at least min_information: along the others the start stands."""
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(start) @ icp))  # (6,) [w, v], right tangent
        scale = np.r_[np.full(3, self.lever_m), np.ones(3)]
        strong = self.eigenvectors[:, self.eigenvalues >= min_information]  # (6, s)
        kept = strong @ (strong.T @ (xi * scale)) / scale
        return start @ gtsam.Pose3.Expmap(kept).matrix()


def point_tree(points: np.ndarray) -> cKDTree:
    """A KD-tree over points (n, 3) for the front end's per-frame queries of a few hundred points:
    cKDTree, queried single-threaded (workers=1). pykdtree's OpenMP queries of so few points cost
    more than they save, the more so with the other core busy."""
    return cKDTree(np.ascontiguousarray(points, dtype=np.float64), leafsize=32, balanced_tree=False, compact_nodes=False)


def scan_constraint(points: np.ndarray, lever_m: float = 10.0, sample: int = 256, k: int = 10) -> ScanConstraint:
    """The constraint of a scan's points (N, 3), sensor frame: planarity-scaled normals (as
    registration.covariance.estimate_normals scales them) from the k nearest neighbours of an even
    subsample of `sample` points, their information summed and scaled up to all N points."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = len(points)
    if n <= k:
        return ScanConstraint(np.zeros(6), np.eye(6), lever_m, np.zeros((0, 3)), np.zeros((0, 3)))
    at = np.linspace(0, n - 1, min(sample, n)).astype(np.int64)  # (s,) an even subsample
    _, knn = point_tree(points).query(points[at], k=k + 1)  # (s, k + 1), the point itself among them
    hood = points[knn]  # (s, k + 1, 3)
    hood = hood - hood.mean(axis=1, keepdims=True)
    vals, normal = smallest_eigenpairs(hood.transpose(0, 2, 1) @ hood)  # (s, 3) ascending, (s, 3)
    normals = normal * ((vals[:, 1] - vals[:, 0]) / np.maximum(vals[:, 2], 1e-12))[:, None]  # planarity-scaled
    p = points[at]
    rows = np.concatenate([np.cross(p, normals) / lever_m, normals], axis=1)  # (s, 6)
    vals, vecs = np.linalg.eigh(rows.T @ rows * (n / len(at)))
    return ScanConstraint(np.maximum(vals, 0.0), vecs, lever_m, p, normals)


class DegeneracyCheck:
    """ICP's start kept, or ICP's result remapped onto the scan's constrained directions, where the
    scan is degenerate (odom.config.DegeneracyConfig)."""

    def __init__(self, config: DegeneracyConfig) -> None:
        self.config = config
        self._scan: np.ndarray | None = None  # the last scan asked about, and its constraint: a low
        self._constraint: ScanConstraint | None = None  # rate's arcs and ICP ask about the same scan

    def is_degenerate(self, source: np.ndarray) -> bool:
        """Whether the scan's registration points (n, 3) pin too few directions, the check enabled or not."""
        c = self.config
        return self.constraint(source).weak_directions(c.min_information) > c.max_weak_directions

    def holds(self, source: np.ndarray) -> bool:
        """Whether the check is on and the scan (n, 3) is degenerate: its ICP is not used as it is."""
        return self.config.enabled and self.is_degenerate(source)

    def constraint(self, source: np.ndarray) -> ScanConstraint:
        """The constraint of the scan's registration points (n, 3), computed once per scan."""
        if source is not self._scan:
            self._scan, self._constraint = source, scan_constraint(source, self.config.lever_m, self.config.sample_points)
        return self._constraint

    def __call__(self, source: np.ndarray, start: np.ndarray,
                 align: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, bool]:
        """(the pose, whether the scan was degenerate) of the scan with registration points
        `source` (n, 3), sensor frame: align(start) is ICP from `start` (both (4, 4)), not run
        where the start is held."""
        c = self.config
        if not self.holds(source):
            return align(start), False
        if c.response == "hold":
            return start.copy(), True
        return self.constraint(source).remap(start, align(start), c.min_information), True
