"""The learned front end: RIENet frame-to-frame and frame-to-keyframe estimates, kiss-icp refinement,
fallbacks, and the confidence-weighted GTSAM pose graph with loop closure.

One frame goes through named stages: kiss-icp's preprocessing, RIENet's input, the frame-to-frame
estimate (odom.frame_to_frame), its odometry factor (odom.backend), the keyframe step
(odom.keyframes), loop closure on a new keyframe (odom.loops), and the graph update."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from mapping.loop_closure import LoopClosureDetector
from odom.backend import Backend
from odom.config import PipelineConfig
from odom.datasets.base import Frame
from odom.fit_covariance import SAMPLE_INFORMATION, ScanFitCovariance
from odom.frame_to_frame import FrameStep, FrameToFrame
from odom.frontend import BAD_SCAN_DETAIL, FrameEstimate, FrontendSummary
from odom.keyframes import Keyframes, KeyframeStep
from odom.kiss import FrameIntervals, KissOdometry, Preprocessed
from odom.loops import LoopCloser
from odom.metrics import FallbackCounts, FallbackReason, ReinitCounts, StageTimes
from odom.reinit import ScanPair
from odom.scan_input import ScanInput
from odom.stages import StageClock
from odom.startup import StartupUncertainty
from odom.trajectory import orthonormalize, relative
from registration.api import get_registrar

log = logging.getLogger(__name__)


@dataclass
class StepCounts:
    """What the frame-to-frame steps did, for the run's summary."""

    fallbacks: FallbackCounts = field(default_factory=FallbackCounts)
    reinits: ReinitCounts = field(default_factory=ReinitCounts)
    seeds: int = 0  # frames whose ICP started from RIENet's estimate
    beyond: int = 0  # frames whose ICP left the motion model's bounds and stood on its fit
    degenerate: int = 0  # frames whose scan pinned too few directions for ICP (odom.degeneracy)
    weights: list[float] = field(default_factory=list)  # mean inlier weight per frame-to-frame estimate

    def add(self, j: int, step: FrameStep) -> None:
        self.seeds += step.seeded
        self.beyond += step.beyond
        self.degenerate += step.degenerate
        if step.reinit is not None:
            self.reinits.add(step.reinit.trigger, step.reinit.kept_global, step.reinit.ran_global, step.reinit.global_ms,
                             step.reinit.refused_global)
        if step.result is not None:
            self.weights.append(step.result.fitness.mean_weight)
        if step.fallback:
            self.fallbacks.add(step.check.kind)
            log.info("frame %d: fallback (%s)", j, step.check.reason)


class LearnedFrontend:
    def __init__(self, config: PipelineConfig) -> None:
        self.config = config
        odo = config.odometry
        weights = None if odo.rienet_weights == "none" else odo.rienet_weights
        self.registrar = get_registrar(config.registration, weights=weights)
        self.kiss = KissOdometry(odo.kiss_icp)
        self.clock = StageClock()
        self.backend = Backend(config)
        self.frame_to_frame = FrameToFrame(config, self.registrar, self.kiss, self.clock)
        detector = LoopClosureDetector(config.mapping.loop_closure)
        self.keyframes = Keyframes(config, self.registrar, self.kiss, self.backend, detector)
        self.loops = LoopCloser(config, self.registrar, self.kiss, self.backend, self.keyframes, detector)
        self._intervals = FrameIntervals() if odo.interval_aware_prediction else None
        self._startup = StartupUncertainty(odo.startup)
        self._prev: ScanInput | None = None  # the previous scan's RIENet input
        self._prev_points: np.ndarray | None = None  # (m, 3) its kiss-icp map points
        self._counts = StepCounts()
        # On the every-frame schedule each scan is prepared with its target features at once; on the
        # triggers schedule only where RIENet runs (odom.scan_input), and frames where ICP suffices
        # take their fit covariance from kiss-icp's points instead (odom.fit_covariance).
        self._every_frame = odo.rienet_every_frame
        reg = config.registration
        self._scan_fit = ScanFitCovariance(round(SAMPLE_INFORMATION * reg.num_points), reg.sigma_floor)

    # -- per frame -------------------------------------------------------------------------------
    def process(self, frame: Frame) -> FrameEstimate:
        t0 = time.perf_counter()
        self._set_prediction_scale(frame.timestamp)
        pre = self.kiss.preprocess(frame.points, frame.point_times)
        # RIENet's own 0.3 m voxels
        current = ScanInput(self.registrar, pre.full, self.clock, eager=self._every_frame)
        if self._prev is None:
            est = self._first_scan(frame, pre, current)
        else:
            est = self._next_frame(frame, pre, current)
        self._prev, self._prev_points = current, pre.map_points
        est.runtime_ms = (time.perf_counter() - t0) * 1e3
        self.clock.frame_done(est.runtime_ms / 1e3)
        return est

    def _first_scan(self, frame: Frame, pre: Preprocessed, current: ScanInput) -> FrameEstimate:
        """The first usable scan: the origin, or after unusable ones the motion model's pose."""
        if not self.backend.odom:
            pose = np.eye(4)
            self.backend.start(frame.index, frame.timestamp, pose)
        else:
            pose = orthonormalize(self.kiss.prediction)
            self.backend.add_frame(frame.index, frame.timestamp, pose, self.backend.motion_model_covariance(), 1.0)
        self.kiss.commit(pre.map_points, pose)
        self.backend.graph.update()
        self.keyframes.add(frame.index, frame.timestamp, pre.map_points, current.get())
        return FrameEstimate(frame.index, frame.timestamp, self.backend.graph.estimate(frame.index), pre.source, 0.0,
                             is_keyframe=True, map_changed=True)

    def _next_frame(self, frame: Frame, pre: Preprocessed, current: ScanInput) -> FrameEstimate:
        j = frame.index
        prev_pose = self.backend.odom[-1]
        predicted_rel = relative(prev_pose, self.kiss.prediction)  # T_{j-1, j}
        interval, period = (None, None) if self._intervals is None else self._intervals.timing
        pair = ScanPair(pre.source, pre.map_points, self._prev_points, current, self._prev, interval, period)
        trigger = self.frame_to_frame.triggers.before_icp(len(self.backend.odom) - 1, self._intervals)
        step = self.frame_to_frame.estimate(prev_pose, predicted_rel, pair, trigger)
        self._counts.add(j, step)
        # The chain composes with rigid inverses (R^T): a rotation off SO(3) by e is off by 2e a frame
        # later. synthetic/08 rienet-only reached a singular rotation at frame 121.
        pose = orthonormalize(step.pose)
        with self.clock.timed("covariance_ms"):
            cov, scale, raised = self._odometry_covariance(step, relative(prev_pose, pose), predicted_rel, pair)
        self.backend.add_frame(j, frame.timestamp, pose, cov, scale, raised)
        match, loop = self._keyframe_step(j, frame.timestamp, pre, current)
        with self.clock.timed("graph_ms"):
            self.backend.graph.update()
        return self._estimate(frame, pre.source, step, match, loop)

    def _odometry_covariance(self, step: FrameStep, rel: np.ndarray, predicted_rel: np.ndarray,
                             pair: ScanPair) -> tuple[np.ndarray, float, bool]:
        """The odometry factor's (6, 6) covariance, its scale, and whether the start-up term raised it."""
        if step.motion_only:
            return self.backend.motion_model_covariance(), 1.0, False
        # a failed RIENet match says nothing about the ICP fit: then every correspondence counts alike
        if step.result is not None:
            cov = self.registrar.covariance_at(step.result, rel, pair.current, pair.previous,
                                               trust_weights=step.weights_fit)
        else:
            cov = self._fit_covariance(rel, pair)
            if cov is None:
                return self.backend.motion_model_covariance(), 1.0, False
        cov = self.backend.odometry_covariance(cov)
        if self._startup.settled:
            return cov, step.scale, False
        # While a start settles (a motion-only frame is no evidence that the prediction holds).
        # Divided by the scale, which the graph applies after clamping: the floor stays as measured.
        return cov + self._startup.extra_covariance(relative(predicted_rel, rel)) / step.scale, step.scale, True

    def _fit_covariance(self, rel: np.ndarray, pair: ScanPair) -> np.ndarray | None:
        """The network-free covariance of T_{j-1, j} = rel from the two scans' fit: on their RIENet
        inputs where both are prepared (always on the every-frame schedule), else on kiss-icp's
        points (odom.fit_covariance)."""
        if pair.current_input.ready and pair.previous_input.ready:
            return self.registrar.fit_covariance(rel, pair.current, pair.previous)
        constraint = self.frame_to_frame.degeneracy.constraint(pair.source)
        return self._scan_fit(rel, constraint, pair.previous_points)

    def _keyframe_step(self, j: int, stamp: float, pre: Preprocessed,
                       current: ScanInput) -> tuple[KeyframeStep, tuple[int, int] | None]:
        """What frame j's keyframe step did, and the loop it closed as a new keyframe."""
        if not self.config.odometry.keyframes.enabled:
            return KeyframeStep(False), None
        with self.clock.timed("keyframe_ms"):
            match = self.keyframes.step(j, pre.source, current)
            if match.new:
                self.keyframes.add(j, stamp, pre.map_points, current.get())
        if not match.new:
            return match, None
        with self.clock.timed("loop_closure_ms"):
            return match, self.loops.close(j)

    def _estimate(self, frame: Frame, source: np.ndarray, step: FrameStep, match: KeyframeStep,
                  loop: tuple[int, int] | None) -> FrameEstimate:
        est = FrameEstimate(
            index=frame.index, timestamp=frame.timestamp, pose=self.backend.graph.estimate(frame.index),
            scan_local=source, runtime_ms=0.0,
            fallback_reason=step.check.kind if step.fallback else None,
            fallback_detail=step.check.reason if step.fallback else None,
            is_keyframe=match.new, loop_closure=loop, map_changed=match.new or loop is not None,
            reinit=step.reinit.trigger if step.reinit is not None else None,
        )
        # the inlier map: the frame-to-frame match, else (the triggers schedule's ICP-only frames) the
        # match against the keyframe where one ran, its pseudo targets in that keyframe's frame
        res, target = (step.result, None) if step.result is not None else (match.result, match.keyframe_index)
        if res is not None:
            est.inlier_points, est.inlier_weights, est.pseudo_targets = res.source_points, res.inlier_weights, res.pseudo_targets
            est.mean_inlier_weight, est.inlier_ratio = res.fitness.mean_weight, res.fitness.inlier_ratio
            est.pseudo_target_frame = target
        return est

    def skip(self, index: int, timestamp: float) -> FrameEstimate:
        """Bad scan: the motion model gives the pose, with a weak factor so the graph stays connected."""
        self._counts.fallbacks.add(FallbackReason.BAD_SCAN)
        self._set_prediction_scale(timestamp)
        if not self.backend.odom:
            self.backend.start(index, timestamp, np.eye(4))
        else:
            pose = orthonormalize(self.kiss.prediction)
            self.kiss.skip(pose)
            self.backend.add_frame(index, timestamp, pose, self.backend.motion_model_covariance(), 1.0)
        self.backend.graph.update()
        return FrameEstimate(index, timestamp, self.backend.graph.estimate(index), np.empty((0, 3)), 0.0,
                             fallback_reason=FallbackReason.BAD_SCAN, fallback_detail=BAD_SCAN_DETAIL)

    def _set_prediction_scale(self, stamp: float) -> None:
        if self._intervals is not None:
            self.kiss.delta_periods = self._intervals.steps  # what the motion model's last delta spans
            self.kiss.prediction_scale = self._intervals.scale(stamp)

    # -- end of run ------------------------------------------------------------------------------
    def finalize(self) -> np.ndarray:
        return self.backend.finalize()

    def summary(self) -> FrontendSummary:
        before, after = self.backend.graph_errors
        graph, refine, counts = self.backend.graph, self.config.odometry.refine, self._counts
        return FrontendSummary(
            fallbacks=counts.fallbacks.total,
            fallback_reasons=counts.fallbacks,
            icp_seeded_by_rienet=counts.seeds if refine else None,
            icp_beyond_motion_model=counts.beyond if refine else None,
            icp_degenerate=counts.degenerate if refine else None,
            keyframes=len(self.keyframes.all),
            keyframe_factors=graph.factor_counts().keyframe,
            loop_closures=len(graph.loop_closure_pairs()),
            loop_closures_withdrawn=len(self.loops.consistency.withdrawn()),
            startup_frames=self._startup.frames_raised,
            odometry_factors=list(self.backend.odometry_factors),
            mean_inlier_weight=float(np.mean(counts.weights)) if counts.weights else None,
            keyframe_indices=[kf.frame_index for kf in self.keyframes.all],
            loop_pairs=graph.loop_closure_pairs(),
            loop_closure_factors=graph.loop_closures(include_withdrawn=True),
            loop_pair_checks=list(self.loops.consistency.checks),
            graph_error_before=before,
            graph_error_after=after,
            stage_ms=self.stage_times(),
            graph_recoveries=graph.recoveries,
            reinitialisations=counts.reinits,
        )

    def stage_times(self) -> StageTimes:
        return self.clock.per_frame()

    def map_points(self) -> np.ndarray | None:
        poses = self.keyframes.poses()
        return self.backend.map.points(poses) if poses else None
