"""Front-end contract shared by the baseline and the learned pipeline, and the kiss-icp baseline."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from odom.config import PipelineConfig
from odom.datasets.base import Frame
from odom.kiss import KissOdometry
from odom.metrics import FallbackCounts, FallbackReason, ReinitCounts, StageTimes, Trigger

if TYPE_CHECKING:  # gtsam is imported by the learned front end only
    from mapping.loop_closure import PairCheck
    from mapping.odometry_factors import OdometryFactor
    from mapping.pose_graph import LoopClosure


@dataclass
class FrameEstimate:
    """What the front end knows after one frame; the run loop logs and writes it."""

    index: int
    timestamp: float
    pose: np.ndarray  # (4, 4) online estimate T_world_sensor
    scan_local: np.ndarray  # (m, 3) down-sampled scan, sensor frame
    runtime_ms: float
    fallback_reason: FallbackReason | None = None  # None: the pose is the learned estimate (or kiss-icp's own)
    fallback_detail: str | None = None  # the failed check in words, for the viewer and the log
    is_keyframe: bool = False
    inlier_points: np.ndarray | None = None  # (n, 3) RIENet sampled source points, sensor frame
    inlier_weights: np.ndarray | None = None  # (n,)
    pseudo_targets: np.ndarray | None = None  # (n, 3) in RIENet's target's frame: pseudo_target_frame's
    pseudo_target_frame: int | None = None  # the frame RIENet matched against (a keyframe); None: the previous one
    mean_inlier_weight: float | None = None
    inlier_ratio: float | None = None
    loop_closure: tuple[int, int] | None = None  # frame indices (old, new) closed at this frame
    map_changed: bool = False  # keyframe added or graph corrected: the map view is stale
    reinit: Trigger | None = None  # the frame was re-initialised from no guess, and why

    @property
    def fallback(self) -> bool:
        return self.fallback_reason is not None


BAD_SCAN_DETAIL = "unusable scan: the motion model gives the pose"


@dataclass
class FrontendSummary:
    fallbacks: int = 0
    fallback_reasons: FallbackCounts = field(default_factory=FallbackCounts)
    icp_seeded_by_rienet: int | None = None  # frames whose ICP started from RIENet's estimate
    # frames whose ICP left the motion model's bounds and stood on its fit (a start while moving, a dropped frame)
    icp_beyond_motion_model: int | None = None
    # frames whose scan pinned too few directions for ICP: held at its start or remapped (odom.degeneracy)
    icp_degenerate: int | None = None
    keyframes: int | None = None
    keyframe_factors: int | None = None  # frame-to-keyframe estimates that entered the pose graph
    loop_closures: int | None = None  # in the graph at the end
    loop_closures_withdrawn: int | None = None  # verified, then withdrawn as inconsistent with other closures
    # frames whose odometry covariance was raised while a start settled (odom.startup)
    startup_frames: int | None = None
    mean_inlier_weight: float | None = None
    keyframe_indices: list[int] = field(default_factory=list)
    loop_pairs: list[tuple[int, int]] = field(default_factory=list)
    # every verified closure, withdrawn ones too (active False); None: the method closes no loops
    loop_closure_factors: list[LoopClosure] | None = None
    loop_pair_checks: list[PairCheck] | None = None  # the consistency check's comparisons
    odometry_factors: list[OdometryFactor] | None = None  # one per frame after the first; None: no graph
    graph_error_before: float | None = None
    graph_error_after: float | None = None
    stage_ms: StageTimes | None = None
    graph_recoveries: int | None = None
    reinitialisations: ReinitCounts | None = None  # None: the method never re-initialises


class Frontend(Protocol):
    def process(self, frame: Frame) -> FrameEstimate: ...

    def skip(self, index: int, timestamp: float) -> FrameEstimate:
        """A frame whose scan is unusable: the pose comes from the motion model."""
        ...

    def finalize(self) -> np.ndarray:
        """(F, 4, 4) final poses (after any batch optimisation)."""
        ...

    def summary(self) -> FrontendSummary: ...

    def map_points(self) -> np.ndarray | None:
        """(M, 3) global map in the world frame, or None when the method keeps none."""
        ...


class KissIcpFrontend:
    """The baseline: kiss-icp's own pipeline, unchanged."""

    def __init__(self, config: PipelineConfig) -> None:
        self._kiss = KissOdometry(config.odometry.kiss_icp)
        self._poses: list[np.ndarray] = []
        self._fallbacks = FallbackCounts()

    def process(self, frame: Frame) -> FrameEstimate:
        t0 = time.perf_counter()
        step = self._kiss.step(frame.points, point_times=frame.point_times)
        self._poses.append(step.pose.copy())
        ms = (time.perf_counter() - t0) * 1e3
        return FrameEstimate(frame.index, frame.timestamp, step.pose.copy(), step.source, ms)

    def skip(self, index: int, timestamp: float) -> FrameEstimate:
        pose = self._kiss.prediction
        self._kiss.skip(pose)
        self._poses.append(pose.copy())
        self._fallbacks.add(FallbackReason.BAD_SCAN)
        return FrameEstimate(index, timestamp, pose.copy(), np.empty((0, 3)), 0.0, fallback_reason=FallbackReason.BAD_SCAN,
                             fallback_detail=BAD_SCAN_DETAIL)

    def finalize(self) -> np.ndarray:
        return np.asarray(self._poses)

    def summary(self) -> FrontendSummary:
        return FrontendSummary(fallbacks=self._fallbacks.total, fallback_reasons=self._fallbacks)

    def map_points(self) -> np.ndarray | None:
        return None


def get_frontend(config: PipelineConfig) -> Frontend:
    if config.odometry.method == "kiss-icp":
        return KissIcpFrontend(config)
    if config.odometry.method == "kiss-icp+fpfh":
        from odom.kiss_reinit import KissIcpReinitFrontend

        return KissIcpReinitFrontend(config)
    from odom.learned import LearnedFrontend

    return LearnedFrontend(config)
