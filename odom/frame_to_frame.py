"""The frame-to-frame estimate: RIENet from the constant-velocity prediction, its checks, and
kiss-icp's refinement on its local map."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from odom.checks import Check, EstimateCheck, failed, motion_deviation
from odom.config import PipelineConfig
from odom.kiss import KissOdometry
from odom.metrics import FallbackReason
from odom.stages import StageClock
from odom.trajectory import relative
from registration.api import PreparedCloud, RegistrationResult, Registrar

log = logging.getLogger(__name__)


@dataclass
class FrameStep:
    """One frame-to-frame estimate and how it was reached."""

    pose: np.ndarray  # (4, 4) the new pose in the odometry chain (kiss-icp map frame)
    result: RegistrationResult  # RIENet's estimate T_{j-1, j} with its inlier weights
    check: Check  # the deciding check; a failure names the fallback
    scale: float = 1.0  # the odometry factor's covariance scale
    motion_only: bool = False  # the pose is the constant-velocity prediction alone
    weights_fit: bool = True  # the inlier weights describe the final pose's fit
    seeded: bool = False  # ICP started from RIENet's estimate
    beyond: bool = False  # ICP left the motion model's bounds and stood on its fit

    @property
    def fallback(self) -> bool:
        return not self.check.ok


class FrameToFrame:
    """RIENet's frame-to-frame estimate with its fallbacks, refined by kiss-icp when refining."""

    def __init__(self, config: PipelineConfig, registrar: Registrar, kiss: KissOdometry, clock: StageClock) -> None:
        self.fallback = config.odometry.fallback
        self.refine = config.odometry.refine
        self.candidates = config.odometry.guided_candidates
        self.registrar = registrar
        self.kiss = kiss
        self.check = EstimateCheck(self.fallback, registrar)
        self.clock = clock

    def estimate(self, prev_pose: np.ndarray, predicted_rel: np.ndarray, scan: np.ndarray, source: np.ndarray,
                 current: PreparedCloud, previous: PreparedCloud) -> FrameStep:
        """The pose of the scan `current` after `previous` (at prev_pose), from the prediction
        T_{j-1, j} = predicted_rel. scan: kiss-icp's map points; source: its registration points."""
        with self.clock.timed("rienet_ms"):
            res = self.registrar.register(current, previous, init=predicted_rel, candidates=self.candidates)
            check = self.check(res, predicted_rel, current, previous)
        estimate = prev_pose @ (res.transform if check.ok else predicted_rel)  # without ICP
        step = FrameStep(estimate, res, check, self.fallback.icp_downweight if not check.ok else 1.0,
                         motion_only=not check.ok, weights_fit=check.ok)
        if not self.refine:
            self.kiss.commit(scan, estimate)
            return step
        step.seeded = check.ok and self.departs_from_prediction(res.transform, predicted_rel)
        with self.clock.timed("refine_ms"):
            icp = self._refine(source, estimate if step.seeded else prev_pose @ predicted_rel, prev_pose,
                               predicted_rel, current, previous)
        if icp is None:  # ICP left the motion model's bounds: keep RIENet's estimate or the prediction
            self._icp_rejected(step)
        else:
            step.beyond = icp.beyond
            self._icp_kept(step, icp.pose)
        self.kiss.commit(scan, step.pose)
        return step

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
                current: PreparedCloud, previous: PreparedCloud) -> RefinedPose | None:
        """kiss-icp from the guess; None when ICP leaves the motion model's bounds without fitting
        the previous scan clearly better than the prediction does."""
        icp = self.kiss.align(source, guess)
        dev_m, dev_deg = motion_deviation(prev_pose @ predicted_rel, icp)
        if dev_m <= self.fallback.max_prediction_dev_m and dev_deg <= self.fallback.max_prediction_dev_deg:
            return RefinedPose(icp, beyond=False)
        if self.fits_better(relative(prev_pose, icp), predicted_rel, current, previous):
            return RefinedPose(icp, beyond=True)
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
