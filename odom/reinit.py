"""Re-initialisation where the constant-velocity prediction cannot be trusted: a start (zero
velocity), a low sensor rate, a timestamp gap, or ICP's health failing. The scan is registered to
the previous scan from no guess (a GlobalRegistration: RIENet's global regime or FPFH+RANSAC), ICP
on kiss-icp's local map refines each hypothesis (zero motion, the prediction, the global estimate,
ICP's own result), and the best fit to the previous scan decides where it is clearly better than
the default hypothesis's (ICP's own result, else the prediction). Where the learned front end holds
ICP to the motion model's bounds, the prediction's ICP is held to them here too: beyond them without
a clearly better fit than the prediction's own, the default is the prediction unrefined. With scans at
most low_rate_period_s apart the global estimate is computed only where no other hypothesis fits
within global_fit_m."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np
from scipy.spatial import cKDTree

from odom.checks import bounds_scale, within_motion_bounds
from odom.config import FallbackConfig, ReinitConfig
from odom.global_registration import FpfhRansac
from odom.kiss import FrameIntervals, KissOdometry
from odom.metrics import Trigger
from odom.scan_input import ScanInput
from odom.speed_sweep import SpeedSweep
from odom.trajectory import relative, rotation_angle_deg
from registration.api import PreparedCloud, Registrar, RegistrationResult


class ScanFit:
    """How well a scan fits the previous one: the mean truncated nearest-neighbour distance."""

    def __init__(self, previous: np.ndarray, max_distance_m: float) -> None:
        self._tree = cKDTree(np.asarray(previous, dtype=np.float64))  # (m, 3) previous scan, its sensor frame
        self.max_distance_m = max_distance_m

    def error(self, T_prev_cur: np.ndarray, points: np.ndarray) -> float:
        """Mean of min(d, max_distance_m) over `points` (n, 3) moved into the previous scan's frame [m]."""
        moved = points @ T_prev_cur[:3, :3].T + T_prev_cur[:3, 3]  # (n, 3)
        d, _ = self._tree.query(moved, k=1, distance_upper_bound=self.max_distance_m)
        return float(np.minimum(d, self.max_distance_m).mean())


class Triggers:
    """Which frames are re-initialised (odom.config.ReinitConfig)."""

    def __init__(self, config: ReinitConfig) -> None:
        self.config = config

    def before_icp(self, motions_so_far: int, intervals: FrameIntervals | None) -> Trigger | None:
        """The trigger known before ICP runs; motions_so_far: frame-to-frame motions estimated
        before this one (0 for the second scan)."""
        c = self.config
        if not c.enabled:
            return None
        if motions_so_far < c.start_frames:
            return Trigger.START
        if intervals is None:
            return None
        if intervals.steps >= c.gap_periods:
            return Trigger.GAP
        if motions_so_far < c.low_rate_start_frames and intervals.period > c.low_rate_period_s:
            return Trigger.LOW_RATE
        return None

    def icp_unhealthy(self, kiss: KissOdometry, start: np.ndarray, icp: np.ndarray, fit_m: float | None) -> bool:
        """Whether ICP from `start` (both (4, 4) poses in kiss-icp's map frame) failed its health
        checks: a correction beyond max_correction_thresholds kiss-icp thresholds, or a fit (when
        given) above max_fit_m."""
        c = self.config
        if not c.enabled:
            return False
        if c.max_correction_thresholds is not None:
            if kiss.model_error(relative(start, icp)) > c.max_correction_thresholds * kiss.threshold:
                return True
        return c.max_fit_m is not None and fit_m is not None and fit_m > c.max_fit_m


class GlobalRegistration(Protocol):
    def estimate(self, scan: ScanPair) -> np.ndarray | None:
        """(4, 4) T_{j-1, j} from no guess; None where the registration itself refuses it."""
        ...


@dataclass
class ScanPair:
    """The scan to re-initialise and the previous one, as each registration wants them."""

    source: np.ndarray  # (n, 3) the scan's kiss-icp registration points, sensor frame
    points: np.ndarray  # (m, 3) the scan's kiss-icp map points (voxel / 2), sensor frame
    previous_points: np.ndarray  # (k, 3) the previous scan's map points, its sensor frame
    current_input: ScanInput | None = None  # RIENet's input of the scan, prepared on first use
    previous_input: ScanInput | None = None  # and of the previous scan
    interval_s: float | None = None  # the time between the two scans (whole sensor periods); None: unknown
    period_s: float | None = None  # the sensor period; None: unknown

    @property
    def current(self) -> PreparedCloud:
        return self._prepared(self.current_input, "current")

    @property
    def previous(self) -> PreparedCloud:
        return self._prepared(self.previous_input, "previous")

    @staticmethod
    def _prepared(scan: ScanInput | None, which: str) -> PreparedCloud:
        if scan is None:
            raise ValueError(f"this scan pair carries no RIENet input for the {which} scan")
        return scan.get()


@dataclass
class IcpRun:
    start: np.ndarray  # (4, 4) the pose ICP started from, kiss-icp's map frame
    pose: np.ndarray  # (4, 4) the pose it reached


@dataclass
class Hypothesis:
    name: str  # "zero", "prediction", "icp", "global", "sweep", "motion_model" (the prediction without ICP)
    start: np.ndarray  # (4, 4) T_{j-1, j} ICP started from
    pose: np.ndarray  # (4, 4) the pose ICP reached, kiss-icp's map frame
    fit_m: float  # its fit to the previous scan


@dataclass
class Reinit:
    trigger: Trigger
    best: Hypothesis
    hypotheses: list[Hypothesis]
    ran_global: bool = True  # the global registration ran (odom.config.ReinitConfig.global_fit_m)
    global_ms: float = 0.0  # the global registration's wall time [ms], 0 where it did not run
    refused_global: bool = False  # it ran and refused its own estimate (RienetGlobal's consensus gate)

    @property
    def kept_global(self) -> bool:
        return self.best.name == "global"


class Reinitialiser:
    """Hypotheses refined by kiss-icp on its local map; the best fit to the previous scan wins."""

    def __init__(self, config: ReinitConfig, kiss: KissOdometry, global_registration: GlobalRegistration,
                 bounds: FallbackConfig | None = None) -> None:
        self.config = config
        self.kiss = kiss
        self.global_registration = global_registration
        # the motion model's bounds (max_prediction_dev_*, icp_beyond_bounds_fit_ratio) that hold the
        # prediction's ICP, as the learned front end holds ICP on every other frame; None: unbounded
        self.bounds = bounds
        self.sweep = SpeedSweep(config.sweep, config.low_rate_period_s)

    def corrected_prediction(self, predicted_rel: np.ndarray, scan: ScanPair,
                             degenerate: Callable[[np.ndarray], bool]) -> np.ndarray:
        """The prediction T_{j-1, j} of a frame without a trigger, or at a low rate the arc about it
        that fits the previous scan clearly better (odom.speed_sweep), unless degenerate(scan.source)
        (asked at a low rate only) says the scan pins too few directions to tell arcs apart."""
        c = self.config
        if not (c.enabled and self.sweep.applies(scan.interval_s)) or degenerate(scan.source):
            return predicted_rel
        fit = ScanFit(scan.previous_points, c.fit_max_distance_m)
        better = self.sweep.around(predicted_rel, scan.interval_s, scan.source, fit, c.switch_fit_ratio)
        return predicted_rel if better is None else better

    def run(self, trigger: Trigger, prev_pose: np.ndarray, predicted_rel: np.ndarray, scan: ScanPair,
            icp: IcpRun | None = None) -> Reinit:
        """The re-initialised pose of the scan after the one at prev_pose; `icp`: the ICP that has
        already run (an ICP-health trigger), kept as the default hypothesis and not run again."""
        fit = ScanFit(scan.previous_points, self.config.fit_max_distance_m)
        sweeping = trigger in (Trigger.START, Trigger.LOW_RATE) and self.sweep.applies(scan.interval_s)
        limit = self.config.sweep_hypothesis_icp_iterations if sweeping else self.config.hypothesis_icp_iterations
        hypotheses: list[Hypothesis] = []
        if icp is not None:
            start = relative(prev_pose, icp.start)
            hypotheses.append(Hypothesis("icp", start, icp.pose, fit.error(relative(prev_pose, icp.pose), scan.source)))
        self._add(hypotheses, [("prediction", predicted_rel), ("zero", np.eye(4))], prev_pose, scan.source, fit, limit)
        before_global = len(hypotheses)
        if trigger in (Trigger.START, Trigger.LOW_RATE):  # the speed is unknown: forward moves too
            sweep = [("sweep", T) for T in self.sweep.starts(scan.interval_s, scan.source, fit)]
            self._add(hypotheses, sweep, prev_pose, scan.source, fit, limit)
        ran_global, global_ms, refused = self._needs_global(hypotheses, scan), 0.0, False
        if ran_global:  # among the hypotheses before the arcs, as ties go to the earlier one
            t0 = time.perf_counter()
            T = self.global_registration.estimate(scan)
            global_ms = (time.perf_counter() - t0) * 1e3
            refused = T is None
            if T is not None and not _has_run(T, hypotheses[:before_global]):
                hypotheses.insert(before_global, self._refined("global", T, prev_pose, scan.source, fit, limit))
        default = hypotheses[0]  # ICP's own result, else the prediction's
        if icp is None:  # the prediction's ICP, held to the motion model's bounds
            default = hypotheses[0] = self._bounded(default, prev_pose, scan, fit)
        plausible = [h for h in hypotheses if h is default or self._turn_deg(h, prev_pose, predicted_rel) <= self.config.max_turn_deg]
        best = min(plausible, key=lambda h: h.fit_m)
        if best.fit_m >= self.config.switch_fit_ratio * default.fit_m:
            best = default
        return Reinit(trigger, self._converged(best, prev_pose, scan.source, fit, limit), hypotheses, ran_global, global_ms,
                      refused)

    def _add(self, hypotheses: list[Hypothesis], starts: list[tuple[str, np.ndarray]], prev_pose: np.ndarray,
             source: np.ndarray, fit: ScanFit, limit: int | None) -> None:
        """The hypotheses of `starts` (name, T_{j-1, j}) appended, except where ICP from that start has run."""
        for name, T in starts:
            if not _has_run(T, hypotheses):
                hypotheses.append(self._refined(name, T, prev_pose, source, fit, limit))

    def _needs_global(self, hypotheses: list[Hypothesis], scan: ScanPair) -> bool:
        """Whether the global registration runs: always with scans more than low_rate_period_s apart
        (a low rate, a gap) or an unknown interval, else only where no hypothesis so far fits within
        global_fit_m (odom.config.ReinitConfig)."""
        c = self.config
        if c.global_fit_m is None or scan.interval_s is None or scan.interval_s > c.low_rate_period_s:
            return True
        return min(h.fit_m for h in hypotheses) > c.global_fit_m

    def _converged(self, best: Hypothesis, prev_pose: np.ndarray, source: np.ndarray, fit: ScanFit,
                   limit: int | None) -> Hypothesis:
        """The winner with its ICP run on to convergence (an ICP-health trigger's own ICP has), where
        the hypotheses' ICP stopped after `limit` iterations."""
        if limit is None or best.name in ("icp", "motion_model"):
            return best
        pose = self.kiss.align(source, best.pose)
        return Hypothesis(best.name, best.start, pose, fit.error(relative(prev_pose, pose), source))

    def _bounded(self, refined: Hypothesis, prev_pose: np.ndarray, scan: ScanPair, fit: ScanFit) -> Hypothesis:
        """The prediction's hypothesis, or the prediction unrefined where its ICP left the motion
        model's bounds without fitting below icp_beyond_bounds_fit_ratio of the prediction's fit."""
        b = self.bounds
        if b is None:
            return refined
        if within_motion_bounds(b, prev_pose @ refined.start, refined.pose, bounds_scale(b, scan.period_s)):
            return refined
        held = Hypothesis("motion_model", refined.start, prev_pose @ refined.start, fit.error(refined.start, scan.source))
        if b.icp_beyond_bounds_fit_ratio is not None and refined.fit_m < b.icp_beyond_bounds_fit_ratio * held.fit_m:
            return refined
        return held

    @staticmethod
    def _turn_deg(h: Hypothesis, prev_pose: np.ndarray, predicted_rel: np.ndarray) -> float:
        """How far the hypothesis's motion turns from the prediction [deg]."""
        return float(rotation_angle_deg(relative(predicted_rel, relative(prev_pose, h.pose))[:3, :3]))

    def _refined(self, name: str, start: np.ndarray, prev_pose: np.ndarray, source: np.ndarray, fit: ScanFit,
                 limit: int | None) -> Hypothesis:
        pose = self.kiss.align(source, prev_pose @ start, limit)
        return Hypothesis(name, start, pose, fit.error(relative(prev_pose, pose), source))


def _has_run(start: np.ndarray, hypotheses: list[Hypothesis]) -> bool:
    """Whether ICP has run from `start` (4, 4) T_{j-1, j} for one of `hypotheses`."""
    return any(np.allclose(start, h.start, atol=1e-9) for h in hypotheses)


class RienetGlobal:
    """RIENet from no guess (its paper regime) on the two scans' prepared clouds; a consensus over
    its matches (registration.global_estimator: ransac) counts only with min_consensus_inliers."""

    def __init__(self, registrar: Registrar, min_consensus_inliers: int = 0) -> None:
        self.registrar = registrar
        self.min_consensus_inliers = min_consensus_inliers
        self.last: RegistrationResult | None = None  # the last estimate's result, for the inlier maps and the covariance

    def estimate(self, scan: ScanPair) -> np.ndarray | None:
        self.last = self.registrar.register(scan.current, scan.previous)
        inliers = self.last.consensus_inliers
        if inliers is not None and inliers < self.min_consensus_inliers:
            return None
        return self.last.transform


class FpfhGlobal:
    """FPFH + RANSAC (open3d) on the two scans' kiss-icp map points."""

    def __init__(self, fpfh: FpfhRansac | None = None) -> None:
        self.fpfh = fpfh or FpfhRansac()

    def estimate(self, scan: ScanPair) -> np.ndarray:
        return self.fpfh.register(scan.points, scan.previous_points)
