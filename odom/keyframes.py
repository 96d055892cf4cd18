"""Keyframes: the frame-to-keyframe RIENet estimate, refined by ICP, as a pose-graph factor, and
the decision when the next keyframe begins."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapping.loop_closure import LoopClosureDetector
from mapping.pose_graph import FactorKind
from odom.backend import Backend
from odom.checks import EstimateCheck, motion_deviation
from odom.config import PipelineConfig
from odom.kiss import KissOdometry, ScanMatcher
from odom.scan_input import ScanInput
from odom.trajectory import relative, rotation_angle_deg
from registration.api import PreparedCloud, RegistrationResult, Registrar
from registration.preprocess import voxel_downsample


@dataclass
class Keyframe:
    kf_id: int
    frame_index: int
    odom_pose: np.ndarray  # (4, 4) pose in the odometry chain when it was created
    points: np.ndarray  # (m, 3) float32 down-sampled scan, sensor frame: all an old keyframe keeps
    # Only the current keyframe keeps its RIENet input (features cached) and its ICP map, so memory
    # grows by the down-sampled scan alone per keyframe on long sequences.
    prepared: PreparedCloud | None
    matcher: ScanMatcher | None  # ICP target, built on the first refinement against it


@dataclass
class KeyframeStep:
    """What frame j's keyframe step did."""

    new: bool  # j should become the next keyframe
    result: RegistrationResult | None = None  # RIENet's match of j against the current keyframe, where it ran
    keyframe_index: int | None = None  # the frame index of that keyframe: the result's pseudo targets are in its frame


class Keyframes:
    """The keyframe list; frame-to-keyframe factors every keyframes.match_every frames."""

    def __init__(self, config: PipelineConfig, registrar: Registrar, kiss: KissOdometry, backend: Backend,
                 detector: LoopClosureDetector) -> None:
        self.config = config.odometry.keyframes
        self.candidates = config.odometry.guided_candidates
        # rienet_schedule triggers: a frame matches its keyframe only when it becomes the next one
        self.every_frame = config.odometry.rienet_every_frame
        self.registrar = registrar
        self.kiss = kiss
        self.backend = backend
        self.detector = detector  # told of each keyframe, for loop-closure candidates
        self.check = EstimateCheck(config.odometry.fallback, registrar)
        self.all: list[Keyframe] = []

    @property
    def current(self) -> Keyframe:
        return self.all[-1]

    def step(self, j: int, source: np.ndarray, scan: ScanInput) -> KeyframeStep:
        """Frame j against the current keyframe: a factor when due, and whether j should become
        the next keyframe (it moved on, or the match degraded)."""
        kf, kcfg = self.current, self.config
        guess = self.guess()
        dist_m, rot_deg = np.linalg.norm(guess[:3, 3]), float(rotation_angle_deg(guess[:3, :3]))
        moved_on = dist_m > kcfg.distance_m or rot_deg > kcfg.rotation_deg
        if not moved_on and (not self.every_frame or (j - kf.frame_index) % kcfg.match_every != 0):
            return KeyframeStep(False)
        current = scan.get()
        res = self.registrar.register(current, kf.prepared, init=guess, candidates=self.candidates)
        T = res.transform if self.check(res, guess, current, kf.prepared).ok else None
        if T is not None and kcfg.refine:
            T = self._refine(kf, source, T)
        if T is not None and not (dist_m < 1e-3 and rot_deg < 1e-3):
            cov = self.registrar.covariance_at(res, T, current, kf.prepared)
            self.backend.graph.add_between(kf.frame_index, j, T, cov, FactorKind.KEYFRAME)
        return KeyframeStep(moved_on or res.fitness.inlier_ratio < kcfg.min_inlier_ratio, res, kf.frame_index)

    def guess(self) -> np.ndarray:
        """(4, 4) T_kf_j of the newest frame j from odometry."""
        return relative(self.current.odom_pose, self.backend.odom[-1])

    def _refine(self, kf: Keyframe, source: np.ndarray, T: np.ndarray) -> np.ndarray | None:
        """T_kf_j refined by kiss-icp from T; None when ICP moves the guess beyond the bounds."""
        if kf.matcher is None:  # built on first use: most keyframes are never refined against
            kf.matcher = ScanMatcher(self.kiss, kf.points.astype(np.float64))
        refined = kf.matcher.align(source, T, max_distance_m=3 * self.kiss.threshold)
        dev_m, dev_deg = motion_deviation(T, refined)
        if dev_m > self.config.max_icp_dev_m or dev_deg > self.config.max_icp_dev_deg:
            return None
        return refined

    def add(self, j: int, stamp: float, scan: np.ndarray, current: PreparedCloud) -> Keyframe:
        """Frame j as the new keyframe; the previous one drops its RIENet input and ICP map."""
        points = voxel_downsample(scan, self.config.voxel_size_m, "first")  # (m, 3)
        if self.all:
            self.current.prepared = self.current.matcher = None
        kf = Keyframe(len(self.all), j, self.backend.odom[-1], points.astype(np.float32), current, None)
        self.all.append(kf)
        self.backend.map.add_keyframe(kf.kf_id, points)
        self.detector.add_keyframe(kf.kf_id, j, stamp, self.backend.graph.estimate(j), points)
        return kf

    def poses(self) -> dict[int, np.ndarray]:
        """kf_id -> (4, 4) the graph's current estimate of each keyframe's pose."""
        return {kf.kf_id: self.backend.graph.estimate(kf.frame_index) for kf in self.all}
