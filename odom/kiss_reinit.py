"""kiss-icp with re-initialisation by FPFH+RANSAC (method kiss-icp+fpfh): the classical peer of
the learned front end's re-initialisation. Without a trigger each frame is kiss-icp's own ICP from
the constant-velocity prediction, spanning the timestamps' sensor periods as the learned front end's
does (odometry.interval_aware_prediction)."""

from __future__ import annotations

import logging
import time

import numpy as np

from odom.config import PipelineConfig
from odom.datasets.base import Frame
from odom.degeneracy import DegeneracyCheck
from odom.frontend import FrameEstimate, FrontendSummary, KissIcpFrontend
from odom.kiss import FrameIntervals, Preprocessed
from odom.metrics import ReinitCounts, StageTimes, Trigger
from odom.reinit import FpfhGlobal, IcpRun, Reinitialiser, ScanPair, Triggers
from odom.trajectory import relative

log = logging.getLogger(__name__)


class KissIcpReinitFrontend(KissIcpFrontend):
    """kiss-icp's pipeline; on a trigger (odom.reinit) the scan is re-initialised from FPFH+RANSAC."""

    def __init__(self, config: PipelineConfig) -> None:
        super().__init__(config)
        self.kiss = self._kiss
        self.triggers = Triggers(config.odometry.reinit)
        self.reinitialiser = Reinitialiser(config.odometry.reinit, self.kiss, FpfhGlobal())
        self._degeneracy = DegeneracyCheck(config.odometry.degeneracy)  # where the sweep about the prediction may run
        self._intervals = FrameIntervals()  # the gap and low-rate triggers
        # as in the learned front end: across a gap the prediction spans its sensor periods, and the
        # motion model learns one period's motion from a re-initialised gap
        self._interval_aware = config.odometry.interval_aware_prediction
        self._prev_points: np.ndarray | None = None  # (m, 3) the previous scan's map points
        self._reinits = ReinitCounts()
        self._total_s = 0.0  # wall time of all frames
        self._reinit_s = 0.0  # of the re-initialisations

    def process(self, frame: Frame) -> FrameEstimate:
        t0 = time.perf_counter()
        self._set_prediction_scale(frame.timestamp)
        pre = self.kiss.preprocess(frame.points, frame.point_times)
        trigger = None
        if self._prev_points is None:
            pose = self.kiss.register(pre.map_points, pre.source).pose
        else:
            pose, trigger = self._next_pose(frame.index, pre)
        self._prev_points = pre.map_points
        self._poses.append(pose.copy())
        ms = (time.perf_counter() - t0) * 1e3
        self._total_s += ms / 1e3
        return FrameEstimate(frame.index, frame.timestamp, pose.copy(), pre.source, ms, reinit=trigger)

    def _next_pose(self, j: int, pre: Preprocessed) -> tuple[np.ndarray, Trigger | None]:
        prev_pose, prediction = self.kiss.last_pose, self.kiss.prediction
        interval, period = self._intervals.timing
        scan = ScanPair(pre.source, pre.map_points, self._prev_points, interval_s=interval, period_s=period)
        trigger = self.triggers.before_icp(len(self._poses) - 1, self._intervals)
        icp = None
        if trigger is None:  # at a low rate, a turn begun since the last scan (odom.speed_sweep)
            prediction = prev_pose @ self.reinitialiser.corrected_prediction(
                relative(prev_pose, prediction), scan, self._degeneracy.is_degenerate)
            icp = self.kiss.align(pre.source, prediction)
            if not self.triggers.icp_unhealthy(self.kiss, prediction, icp, None):
                self.kiss.commit(pre.map_points, icp)
                return icp, None
            trigger = Trigger.ICP_HEALTH
        t0 = time.perf_counter()
        ran = None if icp is None else IcpRun(prediction, icp)
        reinit = self.reinitialiser.run(trigger, prev_pose, relative(prev_pose, prediction), scan, ran)
        self.kiss.commit(pre.map_points, reinit.best.pose, reference=prev_pose @ reinit.best.start)
        self._reinits.add(trigger, reinit.kept_global, reinit.ran_global, reinit.global_ms, reinit.refused_global)
        self._reinit_s += time.perf_counter() - t0
        log.info("frame %d: re-initialised (%s), %s hypothesis kept, fit %.3f m", j, trigger.value,
                 reinit.best.name, reinit.best.fit_m)
        return reinit.best.pose, trigger

    def _set_prediction_scale(self, stamp: float) -> None:
        scale = self._intervals.scale(stamp)
        if self._interval_aware:
            self.kiss.delta_periods = self._intervals.steps
            self.kiss.prediction_scale = scale

    def skip(self, index: int, timestamp: float) -> FrameEstimate:
        self._set_prediction_scale(timestamp)
        return super().skip(index, timestamp)

    def summary(self) -> FrontendSummary:
        n = max(len(self._poses), 1)
        reinit_ms = self._reinit_s * 1e3 / n
        stages = StageTimes(reinit_ms=reinit_ms, other_ms=max(self._total_s * 1e3 / n - reinit_ms, 0.0))
        return FrontendSummary(fallbacks=self._fallbacks.total, fallback_reasons=self._fallbacks,
                               reinitialisations=self._reinits, stage_ms=stages)
