"""The frame-to-frame estimate: RIENet from the constant-velocity prediction, its checks, and
kiss-icp's refinement on its local map."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from odom.checks import PASSED, Check, EstimateCheck, bounds_scale, failed, motion_deviation, within_motion_bounds
from odom.config import PipelineConfig
from odom.degeneracy import DegeneracyCheck
from odom.kiss import KissOdometry
from odom.metrics import FallbackReason, Trigger
from odom.reinit import IcpRun, Reinit, Reinitialiser, RienetGlobal, ScanPair, Triggers
from odom.stages import StageClock
from odom.trajectory import relative
from registration.api import PreparedCloud, RegistrationResult, Registrar

log = logging.getLogger(__name__)


@dataclass
class FrameStep:
    """One frame-to-frame estimate and how it was reached."""

    pose: np.ndarray  # (4, 4) the new pose in the odometry chain (kiss-icp map frame)
    result: RegistrationResult | None  # RIENet's estimate T_{j-1, j} with its inlier weights; None: not run
    check: Check  # the deciding check; a failure names the fallback
    scale: float = 1.0  # the odometry factor's covariance scale
    motion_only: bool = False  # the pose is the constant-velocity prediction alone
    weights_fit: bool = True  # the inlier weights describe the final pose's fit
    seeded: bool = False  # ICP started from RIENet's estimate
    beyond: bool = False  # ICP left the motion model's bounds and stood on its fit
    degenerate: bool = False  # the scan pinned too few directions for ICP (odom.degeneracy)
    reinit: Reinit | None = None  # the frame was re-initialised from no guess

    @property
    def fallback(self) -> bool:
        return not self.check.ok


class FrameToFrame:
    """RIENet's frame-to-frame estimate with its fallbacks, refined by kiss-icp when refining, and
    re-initialisation from no guess where the prediction cannot be trusted (odom.reinit)."""

    def __init__(self, config: PipelineConfig, registrar: Registrar, kiss: KissOdometry, clock: StageClock) -> None:
        odo = config.odometry
        self.fallback = odo.fallback
        self.refine = odo.refine
        self.candidates = odo.guided_candidates
        self.every_frame = odo.rienet_every_frame
        self.registrar = registrar
        self.kiss = kiss
        self.check = EstimateCheck(self.fallback, registrar)
        self.degeneracy = DegeneracyCheck(odo.degeneracy)
        self.clock = clock
        self.triggers = Triggers(odo.reinit)
        self.global_rienet = RienetGlobal(registrar, odo.reinit.min_consensus_inliers)
        self.reinitialiser = Reinitialiser(odo.reinit, kiss, self.global_rienet, odo.fallback)

    def estimate(self, prev_pose: np.ndarray, predicted_rel: np.ndarray, pair: ScanPair,
                 trigger: Trigger | None = None) -> FrameStep:
        """The pose of the scan pair.current after pair.previous (at prev_pose), from the prediction
        T_{j-1, j} = predicted_rel, or re-initialised on `trigger`."""
        if trigger is not None and self.refine:
            return self._reinitialise(trigger, prev_pose, predicted_rel, pair)
        if self.refine:  # at a low rate, a turn begun since the last scan (odom.speed_sweep)
            predicted_rel = self.reinitialiser.corrected_prediction(predicted_rel, pair, self.degeneracy.is_degenerate)
        if not self.every_frame:  # the triggers schedule (which implies refining: OdometryConfig.rienet_every_frame)
            return self._icp_only(prev_pose, predicted_rel, pair)
        scan, source, current, previous = pair.points, pair.source, pair.current, pair.previous
        with self.clock.timed("rienet_ms"):
            res = self.registrar.register(current, previous, init=predicted_rel, candidates=self.candidates)
            check = self.check(res, predicted_rel, current, previous, bounds_scale(self.fallback, pair.period_s))
            if check.ok and self.degeneracy.holds(source):
                check = failed(FallbackReason.DEGENERATE_SCAN, "the scan pins too few directions to check the estimate")
        estimate = prev_pose @ (res.transform if check.ok else predicted_rel)  # without ICP
        step = FrameStep(estimate, res, check, self.fallback.icp_downweight if not check.ok else 1.0,
                         motion_only=not check.ok, weights_fit=check.ok)
        if not self.refine:
            self.kiss.commit(scan, estimate)
            return step
        step.seeded = check.ok and self.departs_from_prediction(res.transform, predicted_rel)
        start = estimate if step.seeded else prev_pose @ predicted_rel
        with self.clock.timed("refine_ms"):
            icp = self._refine(source, start, prev_pose, predicted_rel, pair)
        if icp is not None and self.triggers.icp_unhealthy(self.kiss, start, icp.pose, None):
            return self._reinitialise(Trigger.ICP_HEALTH, prev_pose, predicted_rel, pair, IcpRun(start, icp.pose))
        if icp is None:  # ICP left the motion model's bounds: keep RIENet's estimate or the prediction
            self._icp_rejected(step)
        else:
            step.beyond, step.degenerate = icp.beyond, icp.degenerate
            self._icp_kept(step, icp.pose)
        self.kiss.commit(scan, step.pose)
        return step

    def _icp_only(self, prev_pose: np.ndarray, predicted_rel: np.ndarray, pair: ScanPair) -> FrameStep:
        """kiss-icp from the prediction alone (rienet_schedule: triggers), re-initialised when its
        health fails, and held to the motion model's bounds as on the every-frame schedule."""
        start = prev_pose @ predicted_rel
        with self.clock.timed("refine_ms"):
            icp = self._refine(pair.source, start, prev_pose, predicted_rel, pair)
        if icp is not None and self.triggers.icp_unhealthy(self.kiss, start, icp.pose, None):
            return self._reinitialise(Trigger.ICP_HEALTH, prev_pose, predicted_rel, pair, IcpRun(start, icp.pose))
        if icp is None:  # ICP left the motion model's bounds without fitting better: the prediction
            step = FrameStep(start, None, PASSED, motion_only=True, weights_fit=False)
            self._icp_rejected(step)  # counted as the icp_rejected fallback
        else:  # as on the every-frame schedule where ICP from the prediction stands without RIENet
            step = FrameStep(icp.pose, None, PASSED, self.fallback.icp_downweight, weights_fit=False,
                             beyond=icp.beyond, degenerate=icp.degenerate)
        self.kiss.commit(pair.points, step.pose)
        return step

    def _reinitialise(self, trigger: Trigger, prev_pose: np.ndarray, predicted_rel: np.ndarray, pair: ScanPair,
                      icp: IcpRun | None = None) -> FrameStep:
        """The best of the hypotheses (odom.reinit), RIENet's global estimate among them; its
        inlier weights describe the pose only where that hypothesis won."""
        with self.clock.timed("reinit_ms"):
            reinit = self.reinitialiser.run(trigger, prev_pose, predicted_rel, pair, icp)
            self.kiss.commit(pair.points, reinit.best.pose, reference=prev_pose @ reinit.best.start)
        log.info("re-initialised (%s): the %s hypothesis, fit %.3f m", trigger.value, reinit.best.name, reinit.best.fit_m)
        result = self.global_rienet.last if reinit.ran_global else None  # else the last one is another frame's
        return FrameStep(reinit.best.pose, result, PASSED, weights_fit=reinit.kept_global, reinit=reinit)

    def _icp_rejected(self, step: FrameStep) -> None:
        if step.check.ok:  # RIENet's estimate stands, trusted less
            step.scale = self.fallback.icp_downweight
        step.check = failed(FallbackReason.ICP_REJECTED, "icp disagrees with the motion model")

    def _icp_kept(self, step: FrameStep, pose: np.ndarray) -> None:
        estimate, step.pose, step.motion_only = step.pose, pose, False
        if not step.check.ok:
            return
        dev_m, dev_deg = motion_deviation(estimate, pose)
        if dev_m > self.fallback.max_icp_dev_m or dev_deg > self.fallback.max_icp_dev_deg:
            # RIENet and ICP disagree: ICP on the local map wins, the factor is trusted less.
            step.check = failed(FallbackReason.ICP_MOVED_ESTIMATE, f"icp moved the estimate {dev_m:.2f} m / {dev_deg:.2f} deg")
            step.scale, step.weights_fit = self.fallback.icp_downweight, False

    def departs_from_prediction(self, estimate: np.ndarray, predicted_rel: np.ndarray) -> bool:
        """Whether RIENet's accepted estimate (T_{j-1, j}) should seed ICP: its departure from the
        prediction exceeds fallback.seed_icp_beyond_thresholds kiss-icp thresholds."""
        factor = self.fallback.seed_icp_beyond_thresholds
        if factor is None:
            return True
        return self.kiss.model_error(relative(predicted_rel, estimate)) > factor * self.kiss.threshold

    def _refine(self, source: np.ndarray, guess: np.ndarray, prev_pose: np.ndarray, predicted_rel: np.ndarray,
                pair: ScanPair) -> RefinedPose | None:
        """kiss-icp from the guess, held or remapped on a degenerate scan (odom.degeneracy); None
        when ICP leaves the motion model's bounds without fitting the previous scan clearly better
        than the prediction does (the pair's RIENet inputs are prepared for that fit, if not yet)."""
        icp, degenerate = self.degeneracy(source, guess, lambda start: self.kiss.align(source, start))
        if within_motion_bounds(self.fallback, prev_pose @ predicted_rel, icp, bounds_scale(self.fallback, pair.period_s)):
            return RefinedPose(icp, beyond=False, degenerate=degenerate)
        if self.fits_better(relative(prev_pose, icp), predicted_rel, pair.current, pair.previous):
            return RefinedPose(icp, beyond=True, degenerate=degenerate)
        return None

    def fits_better(self, rel: np.ndarray, predicted_rel: np.ndarray, current: PreparedCloud,
                    previous: PreparedCloud) -> bool:
        """Whether T_{j-1, j} = rel fits the previous scan by fallback.icp_beyond_bounds_fit_ratio
        better than the prediction: the scan's evidence that the motion really changed."""
        ratio = self.fallback.icp_beyond_bounds_fit_ratio
        if ratio is None:
            return False
        fit, fit_prediction = self.registrar.fit_error([rel, predicted_rel], current, previous)
        log.info("ICP beyond the motion model's bounds: fit %.3f m against the prediction's %.3f m", fit, fit_prediction)
        return fit < ratio * fit_prediction


@dataclass
class RefinedPose:
    pose: np.ndarray  # (4, 4) ICP's pose
    beyond: bool  # beyond the motion model's bounds, kept on its fit
    degenerate: bool = False  # a degenerate scan: held at the guess or remapped
