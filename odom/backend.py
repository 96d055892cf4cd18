"""The back end of the learned front end: the odometry chain, the confidence-weighted GTSAM pose
graph built from it, and the global map of keyframe scans."""

from __future__ import annotations

import numpy as np

from mapping.global_map import GlobalMap
from mapping.loop_closure import OdometryLeg
from mapping.noise import CovarianceAverage, clamp_covariance
from mapping.odometry_factors import OdometryFactor
from mapping.pose_graph import FactorKind, PoseGraph
from odom.config import PipelineConfig
from odom.trajectory import relative


class Backend:
    """Frame poses X(i) with odometry, motion-prior, keyframe and loop-closure factors."""

    def __init__(self, config: PipelineConfig) -> None:
        self.config = config
        self.graph = PoseGraph(config.mapping.pose_graph)
        self.map = GlobalMap(config.mapping.map)
        self.odom: list[np.ndarray] = []  # (4, 4) per frame: the odometry chain (kiss-icp map frame)
        # per frame, the summed traces of the rotation [rad^2] and translation [m^2] covariances of
        # the odometry factors up to it, so that a leg's variance is a difference
        self._odom_var: list[tuple[float, float]] = []
        self.odometry_factors: list[OdometryFactor] = []  # as the graph weighs them, for odometry_factors.csv
        self._stamps: list[float] = []  # frame timestamps [s], for the motion prior
        self._prior = config.mapping.pose_graph.motion_prior
        self._cov_average = CovarianceAverage(self._prior.odometry_covariance_average)
        self.graph_errors: tuple[float | None, float | None] = (None, None)

    # -- building ---------------------------------------------------------------------------------
    def start(self, index: int, stamp: float, pose: np.ndarray) -> None:
        """The first frame: its pose, held by a prior."""
        self.odom.append(pose)
        self._stamps.append(stamp)
        self.graph.add_pose(index, pose)
        self.graph.add_prior(index, pose)

    def add_frame(self, j: int, stamp: float, pose: np.ndarray, cov: np.ndarray, scale: float,
                  startup: bool = False) -> None:
        """Frame j at odometry pose `pose`, tied to j-1 by an odometry factor (covariance `cov`,
        scaled by `scale` after clamping) and to its neighbours by the motion prior."""
        rel = relative(self.odom[-1], pose)
        self.odom.append(pose)
        self.graph.add_pose(j, self.graph.estimate(j - 1) @ rel)
        self.graph.add_between(j - 1, j, rel, cov, FactorKind.ODOMETRY, scale=scale)
        C = clamp_covariance(cov, self.graph.config) * scale  # what the factor carries
        self.odometry_factors.append(OdometryFactor(j, rel, C, startup))
        rot, trans = self._odom_var[-1] if self._odom_var else (0.0, 0.0)
        while len(self._odom_var) < j:  # the first frame (and any before it) carry none
            self._odom_var.append((rot, trans))
        self._odom_var.append((rot + float(np.trace(C[:3, :3])), trans + float(np.trace(C[3:, 3:]))))
        self._add_motion_prior(j, stamp)

    def _add_motion_prior(self, j: int, stamp: float) -> None:
        """The smooth-motion factor ending at frame j (after j's odometry factor)."""
        self._stamps.append(stamp)
        first = max(j - 3, 0)
        self.graph.add_motion_prior(list(range(first, j + 1)), self._stamps[first : j + 1])

    def odometry_covariance(self, cov: np.ndarray) -> np.ndarray:
        """The (6, 6) registration covariance, or with the motion prior on its running average:
        the prior weighs each frame against its neighbours, so frame-to-frame noise in the weights
        becomes bias (mapping.config.MotionPriorConfig.odometry_covariance_average)."""
        if not self._prior.enabled:
            return cov
        # clamped first, so that the average is of what the factors would have carried; at rate 1
        # the average is the newest covariance itself
        return self._cov_average.update(clamp_covariance(cov, self.graph.config))

    def motion_model_covariance(self) -> np.ndarray:
        """The constant-velocity model's own per-frame (6, 6) covariance, for motion-only frames."""
        fb = self.config.odometry.fallback
        return np.diag([fb.motion_sigma_rot_rad**2] * 3 + [fb.motion_sigma_trans_m**2] * 3)

    # -- reading ---------------------------------------------------------------------------------
    def odometry_leg(self, a: int, b: int) -> OdometryLeg:
        """The odometry chain from frame a to frame b, its path length and its factors' variance."""
        lo, hi = min(a, b), max(a, b)
        (rot_lo, trans_lo), (rot_hi, trans_hi) = self._odom_var[lo], self._odom_var[hi]
        return OdometryLeg(relative(self.odom[a], self.odom[b]), self.travelled(lo, hi), rot_hi - rot_lo,
                           trans_hi - trans_lo)

    def travelled(self, a: int, b: int) -> float:
        """Path length of the odometry chain between frames a < b [m]."""
        steps = np.diff(np.asarray([T[:3, 3] for T in self.odom[a : b + 1]]), axis=0)  # (b - a, 3)
        return float(np.linalg.norm(steps, axis=1).sum())

    def finalize(self) -> np.ndarray:
        """(F, 4, 4) final poses, after the batch optimisation when configured."""
        self.graph.update()
        if self.config.mapping.pose_graph.batch_optimize and len(self.graph) > 1:
            errors = self.graph.optimize_batch()
            self.graph_errors = (errors.before, errors.after)
        return self.graph.estimates()
