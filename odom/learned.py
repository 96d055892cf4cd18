"""The learned front end: RIENet frame-to-frame and frame-to-keyframe estimates, kiss-icp refinement,
fallbacks, and the confidence-weighted GTSAM pose graph with loop closure."""

from __future__ import annotations

import logging
import time
from collections import OrderedDict, defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields

import numpy as np

from mapping.global_map import GlobalMap
from mapping.loop_closure import ClosureConsistency, LoopCandidateCheck, LoopClosureDetector, OdometryLeg
from mapping.noise import CovarianceAverage, clamp_covariance
from mapping.odometry_factors import OdometryFactor
from mapping.pose_graph import FactorKind, PoseGraph
from odom.config import PipelineConfig
from odom.datasets.base import Frame
from odom.frontend import BAD_SCAN_DETAIL, FrameEstimate, FrontendSummary
from odom.kiss import FrameIntervals, KissOdometry, ScanMatcher
from odom.metrics import FallbackCounts, FallbackReason, StageTimes
from odom.startup import StartupUncertainty
from odom.trajectory import orthonormalize, relative, rotation_angle_deg
from registration.api import PreparedCloud, RegistrationResult, get_registrar
from registration.preprocess import voxel_downsample

log = logging.getLogger(__name__)


@dataclass
class Keyframe:
    kf_id: int
    frame_index: int
    odom_pose: np.ndarray  # (4, 4) pose in the odometry chain when it was created
    points: np.ndarray  # (m, 3) float32 down-sampled scan, sensor frame: all an old keyframe keeps
    # Only the current keyframe keeps its RIENet input (features cached) and its ICP map, so memory
    # grows by the down-sampled scan alone per keyframe on long sequences.
    prepared: PreparedCloud | None
    matcher: ScanMatcher | PlaneTarget | None  # ICP target, built on the first refinement against it


@dataclass
class VerificationTarget:
    """An old keyframe as a loop-closure target: its RIENet input, kiss-icp map and plane normals."""

    prepared: PreparedCloud
    coarse: ScanMatcher
    plane: PlaneTarget


@dataclass
class Check:
    ok: bool
    reason: str | None = None  # for the log
    kind: FallbackReason | None = None  # for the report's count


def failed(kind: FallbackReason, reason: str) -> Check:
    return Check(False, reason, kind)


def motion_deviation(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two transforms."""
    d = relative(a, b)
    return float(np.linalg.norm(d[:3, 3])), float(rotation_angle_deg(d[:3, :3]))


class LearnedFrontend:
    def __init__(self, config: PipelineConfig) -> None:
        self.config = config
        odo = config.odometry
        self.refine = odo.refine
        self.use_keyframes = odo.keyframes.enabled
        self._candidates = odo.guided_candidates  # loop closures match densely: their guess carries the drift
        weights = None if odo.rienet_weights == "none" else odo.rienet_weights
        self.registrar = get_registrar(config.registration, weights=weights)
        self.kiss = KissOdometry(odo.kiss_icp)
        self._intervals = FrameIntervals() if odo.interval_aware_prediction else None
        self._startup = StartupUncertainty(odo.startup)
        self.graph = PoseGraph(config.mapping.pose_graph)
        self.loops = LoopClosureDetector(config.mapping.loop_closure)
        self.loop_enabled = config.mapping.loop_closure.enabled
        self.consistency = ClosureConsistency(config.mapping.loop_closure)
        self._loops_changed = False  # this frame withdrew or restored an earlier closure
        self.map = GlobalMap(config.mapping.map)
        self._odom: list[np.ndarray] = []  # odometry chain (kiss-icp map frame)
        # per frame, the summed traces of the rotation [rad^2] and translation [m^2] covariances of
        # the odometry factors up to it, so that a leg's variance is a difference
        self._odom_var: list[tuple[float, float]] = []
        self._odom_factors: list[OdometryFactor] = []  # as the graph weighs them, for odometry_factors.csv
        self._stamps: list[float] = []  # frame timestamps [s], for the motion prior
        self._cov_average = CovarianceAverage(config.mapping.pose_graph.motion_prior.odometry_covariance_average)
        self._prev: PreparedCloud | None = None
        self._keyframe: Keyframe | None = None
        self._keyframes: list[Keyframe] = []
        self._targets: OrderedDict[int, VerificationTarget] = OrderedDict()  # kf_id -> target, least recent first
        self._fallbacks = FallbackCounts()
        self._seeds = 0  # frames whose ICP started from RIENet's estimate
        self._beyond = 0  # frames whose ICP left the motion model's bounds and stood on its fit
        self._weights: list[float] = []
        self._graph_errors: tuple[float | None, float | None] = (None, None)
        self._stage_s: defaultdict[str, float] = defaultdict(float)  # StageTimes field -> seconds
        self._frames = 0

    @contextmanager
    def _timed(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._stage_s[stage] += time.perf_counter() - t0

    # -- per frame -------------------------------------------------------------------------------
    def process(self, frame: Frame) -> FrameEstimate:
        t0 = time.perf_counter()
        self._set_prediction_scale(frame.timestamp)
        pre = self.kiss.preprocess(frame.points, frame.point_times)
        scan, source = pre.map_points, pre.source
        with self._timed("prepare_ms"):
            current = self.registrar.prepare(pre.full)  # RIENet's own 0.3 m voxels, as in training
        if not self._odom:
            est = self._first_frame(frame, scan, source, current)
        else:
            est = self._next_frame(frame, scan, source, current)
        self._prev = current
        est.runtime_ms = (time.perf_counter() - t0) * 1e3
        self._frames += 1
        self._stage_s["total"] += est.runtime_ms / 1e3
        return est

    def _first_frame(self, frame: Frame, scan: np.ndarray, source: np.ndarray, current: PreparedCloud) -> FrameEstimate:
        pose = np.eye(4)
        self.kiss.commit(scan, pose)
        self._odom.append(pose)
        self._stamps.append(frame.timestamp)
        self.graph.add_pose(0, pose)
        self.graph.add_prior(0, pose)
        self.graph.update()
        self._new_keyframe(0, frame.timestamp, scan, current)
        return FrameEstimate(frame.index, frame.timestamp, pose, source, 0.0, is_keyframe=True, map_changed=True)

    def _next_frame(self, frame: Frame, scan: np.ndarray, source: np.ndarray, current: PreparedCloud) -> FrameEstimate:
        j = frame.index
        fb = self.config.odometry.fallback
        prev_pose = self._odom[-1]
        predicted_rel = relative(prev_pose, self.kiss.prediction)  # T_{j-1, j}

        # Frame to frame: RIENet from the constant-velocity prediction, then kiss-icp on its map.
        with self._timed("rienet_ms"):
            res = self.registrar.register(current, self._prev, init=predicted_rel, candidates=self._candidates)
            check = self._check(res, predicted_rel, current, self._prev)
        estimate = prev_pose @ (res.transform if check.ok else predicted_rel)  # without ICP
        fallback, scale = not check.ok, fb.icp_downweight if not check.ok else 1.0
        motion_only = False  # the pose is the constant-velocity prediction alone
        weights_fit = check.ok  # the inlier weights describe the final pose's fit
        if self.refine:
            seeds = check.ok and self._departs_from_prediction(res.transform, predicted_rel)
            self._seeds += seeds
            with self._timed("refine_ms"):
                pose = self._refine(scan, source, estimate if seeds else prev_pose @ predicted_rel, predicted_rel,
                                    current)
            if pose is None:  # ICP left the motion model's bounds: keep RIENet's estimate or the prediction
                motion_only = not check.ok
                if check.ok:  # RIENet's estimate stands, trusted less
                    weights_fit, scale = True, fb.icp_downweight
                pose = estimate
                check = failed(FallbackReason.ICP_REJECTED, "icp disagrees with the motion model")
                fallback = True
                self.kiss.commit(scan, pose)
            elif check.ok:
                dev_m, dev_deg = motion_deviation(estimate, pose)
                if dev_m > fb.max_icp_dev_m or dev_deg > fb.max_icp_dev_deg:
                    # RIENet and ICP disagree: ICP on the local map wins, the factor is trusted less.
                    check = failed(FallbackReason.ICP_MOVED_ESTIMATE, f"icp moved the estimate {dev_m:.2f} m / {dev_deg:.2f} deg")
                    fallback, scale, weights_fit = True, fb.icp_downweight, False
        else:
            pose = estimate
            motion_only = not check.ok
            self.kiss.commit(scan, pose)
        if fallback:
            self._fallbacks.add(check.kind)
            log.info("frame %d: fallback (%s)", j, check.reason)
        # The chain composes with rigid inverses (R^T): a rotation off SO(3) by e is off by 2e a frame
        # later. synthetic/08 rienet-only reached a singular rotation at frame 121.
        pose = orthonormalize(pose)
        self._odom.append(pose)
        rel = relative(prev_pose, pose)
        self.graph.add_pose(j, self.graph.estimate(j - 1) @ rel)
        with self._timed("covariance_ms"):
            raised = False  # the factor carries the start-up term
            if motion_only:
                cov, scale = self._motion_model_covariance(), 1.0
            else:  # a failed RIENet match says nothing about the ICP fit: then every correspondence counts alike
                cov = self._odometry_covariance(
                    self.registrar.covariance_at(res, rel, current, self._prev, trust_weights=weights_fit))
                # While a start settles (a motion-only frame is no evidence that the prediction holds).
                # Divided by the scale, which the graph applies after clamping: the floor stays as measured.
                if not self._startup.settled:
                    raised = True
                    cov = cov + self._startup.extra_covariance(relative(predicted_rel, rel)) / scale
        self._add_odometry_factor(j, rel, cov, scale, raised)
        self._add_motion_prior(j, frame.timestamp)
        self._weights.append(res.fitness.mean_weight)

        is_kf, loop = False, None
        self._loops_changed = False
        if self.use_keyframes:
            is_kf, loop = self._keyframe_step(j, frame.timestamp, scan, source, current)
        with self._timed("graph_ms"):
            self.graph.update()
        est_pose = self.graph.estimate(j)
        return FrameEstimate(
            index=j,
            timestamp=frame.timestamp,
            pose=est_pose,
            scan_local=source,
            runtime_ms=0.0,
            fallback_reason=check.kind if fallback else None,
            fallback_detail=check.reason if fallback else None,
            is_keyframe=is_kf,
            inlier_points=res.source_points,
            inlier_weights=res.inlier_weights,
            pseudo_targets=res.pseudo_targets,
            mean_inlier_weight=res.fitness.mean_weight,
            inlier_ratio=res.fitness.inlier_ratio,
            loop_closure=loop,
            map_changed=is_kf or loop is not None or self._loops_changed,
        )

    def skip(self, index: int, timestamp: float) -> FrameEstimate:
        """Bad scan: the motion model gives the pose, with a weak factor so the graph stays connected."""
        self._fallbacks.add(FallbackReason.BAD_SCAN)
        self._set_prediction_scale(timestamp)
        if not self._odom:
            pose = np.eye(4)
            self._odom.append(pose)
            self._stamps.append(timestamp)
            self.graph.add_pose(index, pose)
            self.graph.add_prior(index, pose)
        else:
            pose = orthonormalize(self.kiss.prediction)
            rel = relative(self._odom[-1], pose)
            self.kiss.skip(pose)
            self._odom.append(pose)
            cov = self._motion_model_covariance()
            self.graph.add_pose(index, self.graph.estimate(index - 1) @ rel)
            self._add_odometry_factor(index, rel, cov, 1.0)
            self._add_motion_prior(index, timestamp)
        self.graph.update()
        return FrameEstimate(index, timestamp, self.graph.estimate(index), np.empty((0, 3)), 0.0,
                             fallback_reason=FallbackReason.BAD_SCAN, fallback_detail=BAD_SCAN_DETAIL)

    def _add_odometry_factor(self, j: int, rel: np.ndarray, cov: np.ndarray, scale: float,
                             startup: bool = False) -> None:
        self.graph.add_between(j - 1, j, rel, cov, FactorKind.ODOMETRY, scale=scale)
        C = clamp_covariance(cov, self.graph.config) * scale  # what the factor carries
        self._odom_factors.append(OdometryFactor(j, rel, C, startup))
        rot, trans = self._odom_var[-1] if self._odom_var else (0.0, 0.0)
        while len(self._odom_var) < j:  # the first frame (and any before it) carry none
            self._odom_var.append((rot, trans))
        self._odom_var.append((rot + float(np.trace(C[:3, :3])), trans + float(np.trace(C[3:, 3:]))))

    def _set_prediction_scale(self, stamp: float) -> None:
        if self._intervals is not None:
            self.kiss.delta_periods = self._intervals.steps  # what the motion model's last delta spans
            self.kiss.prediction_scale = self._intervals.scale(stamp)

    def _odometry_covariance(self, cov: np.ndarray) -> np.ndarray:
        """The registration covariance, or with the motion prior on its running average: the prior
        weighs each frame against its neighbours, so frame-to-frame noise in the weights becomes
        bias (mapping.config.MotionPriorConfig.odometry_covariance_average)."""
        if not self.config.mapping.pose_graph.motion_prior.enabled:
            return cov
        # clamped first, so that the average is of what the factors would have carried; at rate 1
        # the average is the newest covariance itself
        return self._cov_average.update(clamp_covariance(cov, self.graph.config))

    def _add_motion_prior(self, j: int, stamp: float) -> None:
        """The smooth-motion factor ending at frame j (after j's odometry factor)."""
        self._stamps.append(stamp)
        first = max(j - 3, 0)
        self.graph.add_motion_prior(list(range(first, j + 1)), self._stamps[first : j + 1])

    def _departs_from_prediction(self, estimate: np.ndarray, predicted_rel: np.ndarray) -> bool:
        """Whether RIENet's accepted estimate (T_{j-1, j}) should seed ICP: its departure from the
        prediction exceeds fallback.seed_icp_beyond_thresholds kiss-icp thresholds."""
        factor = self.config.odometry.fallback.seed_icp_beyond_thresholds
        if factor is None:
            return True
        return self.kiss.model_error(relative(predicted_rel, estimate)) > factor * self.kiss.threshold

    def _motion_model_covariance(self) -> np.ndarray:
        fb = self.config.odometry.fallback
        return np.diag([fb.motion_sigma_rot_rad**2] * 3 + [fb.motion_sigma_trans_m**2] * 3)

    def _refine(self, scan: np.ndarray, source: np.ndarray, guess: np.ndarray,
                predicted_rel: np.ndarray, current: PreparedCloud) -> np.ndarray | None:
        """kiss-icp from the guess; None (and no map update) when ICP leaves the motion model's bounds
        without fitting the previous scan clearly better than the prediction does."""
        fb = self.config.odometry.fallback
        icp = self.kiss.align(source, guess)
        dev_m, dev_deg = motion_deviation(self._odom[-1] @ predicted_rel, icp)
        if dev_m > fb.max_prediction_dev_m or dev_deg > fb.max_prediction_dev_deg:
            if not self._fits_better(relative(self._odom[-1], icp), predicted_rel, current):
                return None
            self._beyond += 1
        self.kiss.commit(scan, icp)
        return icp

    def _fits_better(self, rel: np.ndarray, predicted_rel: np.ndarray, current: PreparedCloud) -> bool:
        """Whether T_{j-1, j} = rel fits the previous scan by fallback.icp_beyond_bounds_fit_ratio
        better than the prediction: the scan's evidence that the motion really changed."""
        ratio = self.config.odometry.fallback.icp_beyond_bounds_fit_ratio
        if ratio is None:
            return False
        fit, fit_prediction = self.registrar.fit_error([rel, predicted_rel], current, self._prev)
        log.info("ICP beyond the motion model's bounds: fit %.3f m against the prediction's %.3f m", fit, fit_prediction)
        return fit < ratio * fit_prediction

    # -- checks ----------------------------------------------------------------------------------
    def _check(self, res: RegistrationResult, guess: np.ndarray, source: PreparedCloud, target: PreparedCloud) -> Check:
        """Whether RIENet's estimate (from `guess`, source -> target) may replace the guess."""
        fb = self.config.odometry.fallback
        if res.fitness.mean_weight < fb.min_mean_weight:
            return failed(FallbackReason.LOW_INLIER_WEIGHT, f"mean inlier weight {res.fitness.mean_weight:.2f} < {fb.min_mean_weight}")
        rmse = weighted_rmse(res)
        if rmse > fb.max_rmse_m:
            return failed(FallbackReason.HIGH_RESIDUAL, f"weighted residual {rmse:.2f} m > {fb.max_rmse_m}")
        dev_m, dev_deg = motion_deviation(guess, res.transform)
        if dev_m > fb.max_prediction_dev_m or dev_deg > fb.max_prediction_dev_deg:
            return failed(FallbackReason.OFF_MOTION_MODEL, f"disagrees with the motion model by {dev_m:.2f} m / {dev_deg:.2f} deg")
        if fb.better_fit_ratio is not None:
            fit_rienet, fit_guess = self.registrar.fit_error([res.transform, guess], source, target)
            if fit_rienet >= fb.better_fit_ratio * fit_guess:
                return failed(FallbackReason.NO_BETTER_FIT, f"fit {fit_rienet:.3f} m, not below {fb.better_fit_ratio} x its guess's {fit_guess:.3f} m")
        return Check(True)

    # -- keyframes and loop closure --------------------------------------------------------------
    def _keyframe_step(
        self, j: int, stamp: float, scan: np.ndarray, source: np.ndarray, current: PreparedCloud
    ) -> tuple[bool, tuple[int, int] | None]:
        t0 = time.perf_counter()
        loop_s = self._stage_s["loop_closure_ms"]
        try:
            return self._keyframe_match(j, stamp, scan, source, current)
        finally:  # loop closure has its own stage
            self._stage_s["keyframe_ms"] += time.perf_counter() - t0 - (self._stage_s["loop_closure_ms"] - loop_s)

    def _keyframe_match(
        self, j: int, stamp: float, scan: np.ndarray, source: np.ndarray, current: PreparedCloud
    ) -> tuple[bool, tuple[int, int] | None]:
        kf = self._keyframe
        kcfg = self.config.odometry.keyframes
        guess = relative(kf.odom_pose, self._odom[-1])  # T_kf_j from odometry
        dist_m, rot_deg = np.linalg.norm(guess[:3, 3]), float(rotation_angle_deg(guess[:3, :3]))
        moved_on = dist_m > kcfg.distance_m or rot_deg > kcfg.rotation_deg
        new_kf = moved_on
        if moved_on or (j - kf.frame_index) % kcfg.match_every == 0:
            res = self.registrar.register(current, kf.prepared, init=guess, candidates=self._candidates)
            ok = self._check(res, guess, current, kf.prepared).ok
            T = res.transform if ok else guess
            # ICP from a failed match is only worth its time when it may become a factor
            refined = kcfg.refine and (ok or kcfg.icp_fallback)
            if refined:
                T = self._refine_to_keyframe(kf, current, source, T)
            if T is None:  # ICP failed or left the odometry's bounds: no factor
                refined, ok, T = False, False, guess
            use = ok or (kcfg.icp_fallback and refined)
            if use and not (dist_m < 1e-3 and rot_deg < 1e-3):
                cov = self.registrar.covariance_at(res, T, current, kf.prepared, trust_weights=ok)
                scale = 1.0 if ok else self.config.odometry.fallback.icp_downweight
                self.graph.add_between(kf.frame_index, j, T, cov, FactorKind.KEYFRAME, scale=scale)
            new_kf = moved_on or res.fitness.inlier_ratio < kcfg.min_inlier_ratio
        if not new_kf:
            return False, None
        self._new_keyframe(j, stamp, scan, current)
        with self._timed("loop_closure_ms"):
            return True, self._close_loops(j)

    def _refine_to_keyframe(self, kf: Keyframe, current: PreparedCloud, source: np.ndarray, T: np.ndarray) -> np.ndarray | None:
        """T_kf_j refined by ICP from T; None when ICP fails or moves the guess beyond the bounds."""
        kcfg = self.config.odometry.keyframes
        if kf.matcher is None:  # built on first use: most keyframes are never refined against
            points = kf.points.astype(np.float64)
            kf.matcher = PlaneTarget(points) if kcfg.refine_method == "point_to_plane" else ScanMatcher(self.kiss, points)
        if isinstance(kf.matcher, PlaneTarget):
            refined, rmse = kf.matcher.align(current.voxel_points, T)
            if not np.isfinite(rmse):
                return None
        else:
            refined = kf.matcher.align(source, T, max_distance_m=3 * self.kiss.threshold)
        dev_m, dev_deg = motion_deviation(T, refined)
        if dev_m > kcfg.max_icp_dev_m or dev_deg > kcfg.max_icp_dev_deg:
            return None
        return refined

    def _new_keyframe(self, j: int, stamp: float, scan: np.ndarray, current: PreparedCloud) -> None:
        kcfg = self.config.odometry.keyframes
        points = voxel_downsample(scan, kcfg.voxel_size_m, "first")
        if self._keyframe is not None:
            self._keyframe.prepared = self._keyframe.matcher = None
        kf = Keyframe(len(self._keyframes), j, self._odom[-1], points.astype(np.float32), current, None)
        self._keyframes.append(kf)
        self._keyframe = kf
        self.map.add_keyframe(kf.kf_id, points)
        self.loops.add_keyframe(kf.kf_id, j, stamp, self.graph.estimate(j), points)

    def _close_loops(self, j: int) -> tuple[int, int] | None:
        if not self.loop_enabled:
            return None
        query = self._keyframes[-1]
        poses = {kf.kf_id: self.graph.estimate(kf.frame_index) for kf in self._keyframes}
        lcfg = self.config.mapping.loop_closure
        coarse_source = None
        for cand_id in self.loops.candidates(query.kf_id, poses):
            cand = self._keyframes[cand_id]
            target = self._verification_target(cand)
            guess = relative(poses[cand_id], poses[query.kf_id])  # T_cand_query
            res = self.registrar.register(query.prepared, target.prepared, init=guess)
            # Coarse kiss-icp of the query (at kiss-icp's source resolution) on the candidate's stored
            # scan, then point-to-plane ICP of the query's 0.3 m voxels: a closure must be more
            # precise than the odometry it corrects.
            if coarse_source is None:
                coarse_source = voxel_downsample(query.points.astype(np.float64), lcfg.coarse_source_voxels * self.kiss.voxel_size,
                                                 "first")
            T = target.coarse.align(coarse_source, res.transform, max_distance_m=3.0)
            T, rmse = target.plane.align(query.prepared.voxel_points, T)
            consensus_m, consensus_deg = motion_deviation(res.transform, T)
            correction_m, correction_deg = motion_deviation(guess, T)
            check = LoopCandidateCheck(
                inlier_ratio=res.fitness.inlier_ratio,
                mean_weight=res.fitness.mean_weight,
                rmse_m=rmse,
                consensus_m=consensus_m,
                consensus_deg=consensus_deg,
                correction_m=correction_m,
                travelled_m=self._travelled(cand.frame_index, query.frame_index),
                correction_deg=correction_deg,
            )
            reason = self.loops.reject_reason(check)
            if reason is not None:
                log.info("loop candidate %d -> %d rejected: %s", cand.frame_index, j, reason)
                continue
            # RIENet's inlier weights describe T only where ICP kept its estimate.
            cov = self.registrar.covariance_at(res, T, query.prepared, target.prepared, max_distance_m=0.5,
                                               trust_weights=self.loops.learned_consensus(check))
            if not self._add_loop_closure(cand.frame_index, j, T, cov):
                continue
            log.info("loop closure: frame %d -> %d", cand.frame_index, j)
            return cand.frame_index, j
        return None

    def _add_loop_closure(self, i: int, j: int, T_i_j: np.ndarray, covariance: np.ndarray) -> bool:
        """A verified closure into the graph and the consistency check; whether it stays in the graph."""
        loop_id = self.graph.add_between(i, j, T_i_j, covariance, FactorKind.LOOP_CLOSURE)
        active = self.consistency.add(i, j, T_i_j, self._odometry_leg)
        self._sync_loops(active)
        if loop_id not in active:
            others = sorted(self._frames_of(self.consistency.conflicts(loop_id)))
            log.info("loop candidate %d -> %d withheld: inconsistent with the closures %s", i, j, others)
        return loop_id in active

    def _sync_loops(self, active: set[int]) -> None:
        """Withdraw from the graph, or restore to it, the earlier closures the consistency check
        has just changed its mind about."""
        for loop_id, closure in enumerate(self.graph.loop_closures(include_withdrawn=True)):
            if closure.active != (loop_id in active):
                self.graph.set_loop_active(loop_id, loop_id in active)
                self._loops_changed = True
                log.info("loop closure %d -> %d %s", closure.i, closure.j,
                         "restored" if loop_id in active else "withdrawn: inconsistent with later closures")

    def _frames_of(self, loop_ids: set[int]) -> list[tuple[int, int]]:
        closures = self.graph.loop_closures(include_withdrawn=True)
        return [(closures[k].i, closures[k].j) for k in loop_ids]

    def _odometry_leg(self, a: int, b: int) -> OdometryLeg:
        """The odometry chain from frame a to frame b, its path length and its factors' variance."""
        lo, hi = min(a, b), max(a, b)
        (rot_lo, trans_lo), (rot_hi, trans_hi) = self._odom_var[lo], self._odom_var[hi]
        return OdometryLeg(relative(self._odom[a], self._odom[b]), self._travelled(lo, hi), rot_hi - rot_lo, trans_hi - trans_lo)

    def _verification_target(self, kf: Keyframe) -> VerificationTarget:
        """The loop-closure target of an old keyframe, from the cache of recent candidates."""
        target = self._targets.get(kf.kf_id)
        if target is None:
            points = kf.points.astype(np.float64)
            target = VerificationTarget(self.registrar.prepare(points), ScanMatcher(self.kiss, points), PlaneTarget(points))
        size = self.config.mapping.loop_closure.verification_cache
        if size > 0:
            self._targets[kf.kf_id] = target
            self._targets.move_to_end(kf.kf_id)
            while len(self._targets) > size:
                self._targets.popitem(last=False)
        return target

    def _travelled(self, a: int, b: int) -> float:
        """Path length of the odometry chain between frames a < b."""
        steps = np.diff(np.asarray([T[:3, 3] for T in self._odom[a : b + 1]]), axis=0)
        return float(np.linalg.norm(steps, axis=1).sum())

    # -- end of run ------------------------------------------------------------------------------
    def finalize(self) -> np.ndarray:
        self.graph.update()
        if self.config.mapping.pose_graph.batch_optimize and len(self.graph) > 1:
            errors = self.graph.optimize_batch()
            self._graph_errors = (errors.before, errors.after)
        return self.graph.estimates()

    def summary(self) -> FrontendSummary:
        before, after = self._graph_errors
        return FrontendSummary(
            fallbacks=self._fallbacks.total,
            fallback_reasons=self._fallbacks,
            icp_seeded_by_rienet=self._seeds if self.refine else None,
            icp_beyond_motion_model=self._beyond if self.refine else None,
            keyframes=len(self._keyframes),
            keyframe_factors=self.graph.factor_counts().keyframe,
            loop_closures=len(self.graph.loop_closure_pairs()),
            loop_closures_withdrawn=len(self.consistency.withdrawn()),
            startup_frames=self._startup.frames_raised,
            odometry_factors=list(self._odom_factors),
            mean_inlier_weight=float(np.mean(self._weights)) if self._weights else None,
            keyframe_indices=[kf.frame_index for kf in self._keyframes],
            loop_pairs=self.graph.loop_closure_pairs(),
            loop_closure_factors=self.graph.loop_closures(include_withdrawn=True),
            loop_pair_checks=list(self.consistency.checks),
            graph_error_before=before,
            graph_error_after=after,
            stage_ms=self.stage_times(),
            graph_recoveries=self.graph.recoveries,
        )

    def stage_times(self) -> StageTimes:
        n = max(self._frames, 1)
        per_frame = {f.name: self._stage_s[f.name] * 1e3 / n for f in fields(StageTimes) if f.name != "other_ms"}
        other = self._stage_s["total"] * 1e3 / n - sum(per_frame.values())
        return StageTimes(**per_frame, other_ms=max(other, 0.0))

    def map_points(self) -> np.ndarray | None:
        poses = {kf.kf_id: self.graph.estimate(kf.frame_index) for kf in self._keyframes}
        return self.map.points(poses) if poses else None


def weighted_rmse(res: RegistrationResult) -> float:
    """Weighted RMS of ||T p_i - q'_i|| over the RIENet correspondences."""
    p = res.source_points @ res.transform[:3, :3].T + res.transform[:3, 3]
    r2 = np.sum((p - res.pseudo_targets) ** 2, axis=1)
    w = res.inlier_weights
    return float(np.sqrt(np.sum(w * r2) / max(np.sum(w), 1e-9)))


class PlaneTarget:
    """A target cloud with its normals (computed once) for repeated point-to-plane ICP."""

    def __init__(self, points: np.ndarray) -> None:
        import open3d as o3d

        self.cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
        self.cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.5, max_nn=30))

    def align(self, source: np.ndarray, T: np.ndarray, min_overlap: float = 0.5,
              distances_m: tuple[float, ...] = (1.0, 0.5)) -> tuple[np.ndarray, float]:
        """open3d point-to-plane ICP (1.0 m then 0.5 m correspondences) of source onto this cloud
        from T. Returns (T_target_source, inlier RMSE in metres); the RMSE is infinite below min_overlap."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(source, dtype=np.float64)))
        result = None
        for max_distance in distances_m:
            result = reg.registration_icp(src, self.cloud, max_distance, T, reg.TransformationEstimationPointToPlane(),
                                          reg.ICPConvergenceCriteria(max_iteration=30))
            T = result.transformation
        rmse = result.inlier_rmse if result.fitness >= min_overlap else float("inf")
        return np.asarray(T), float(rmse)
