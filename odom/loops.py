"""Loop closure for the learned front end: candidates from mapping.loop_closure, verified by RIENet,
kiss-icp and point-to-plane ICP, and kept in the pose graph while they agree with each other."""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from mapping.loop_closure import ClosureConsistency, LoopCandidateCheck, LoopClosureDetector
from mapping.pose_graph import FactorKind
from odom.backend import Backend
from odom.checks import motion_deviation
from odom.config import PipelineConfig
from odom.keyframes import Keyframe, Keyframes
from odom.kiss import KissOdometry, ScanMatcher
from odom.plane_icp import PlaneTarget
from odom.trajectory import relative
from registration.api import PreparedCloud, Registrar
from registration.preprocess import voxel_downsample

log = logging.getLogger(__name__)


@dataclass
class VerificationTarget:
    """An old keyframe as a loop-closure target: its RIENet input, kiss-icp map and plane normals."""

    prepared: PreparedCloud
    coarse: ScanMatcher
    plane: PlaneTarget


class LoopCloser:
    """Closes loops from the newest keyframe to older ones."""

    def __init__(self, config: PipelineConfig, registrar: Registrar, kiss: KissOdometry, backend: Backend,
                 keyframes: Keyframes, detector: LoopClosureDetector) -> None:
        self.config = config.mapping.loop_closure
        self.registrar = registrar
        self.kiss = kiss
        self.backend = backend
        self.keyframes = keyframes
        self.detector = detector
        self.consistency = ClosureConsistency(self.config)
        self.targets: OrderedDict[int, VerificationTarget] = OrderedDict()  # kf_id -> target, least recent first

    def close(self, j: int) -> tuple[int, int] | None:
        """A verified closure (old frame, j) from keyframe j, the newest, or None."""
        if not self.config.enabled:
            return None
        query = self.keyframes.current
        poses = self.keyframes.poses()
        coarse_source = None
        for cand_id in self.detector.candidates(query.kf_id, poses):
            cand = self.keyframes.all[cand_id]
            if coarse_source is None:  # kiss-icp's source resolution, for the coarse alignment
                coarse_source = voxel_downsample(query.points.astype(np.float64),
                                                 self.config.coarse_source_voxels * self.kiss.voxel_size, "first")
            guess = relative(poses[cand_id], poses[query.kf_id])  # T_cand_query
            T = self._verify(query, cand, guess, coarse_source)
            if T is None or not self._add(cand.frame_index, j, *T):
                continue
            log.info("loop closure: frame %d -> %d", cand.frame_index, j)
            return cand.frame_index, j
        return None

    def _verify(self, query: Keyframe, cand: Keyframe, guess: np.ndarray,
                coarse_source: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(T_cand_query, covariance) when the candidate passes the checks, else None."""
        target = self.target(cand)
        res = self.registrar.register(query.prepared, target.prepared, init=guess)
        # Coarse kiss-icp of the query on the candidate's stored scan, then point-to-plane ICP of the
        # query's 0.3 m voxels: a closure must be more precise than the odometry it corrects.
        T = target.coarse.align(coarse_source, res.transform, max_distance_m=3.0)
        T, rmse = target.plane.align(query.prepared.voxel_points, T)
        consensus_m, consensus_deg = motion_deviation(res.transform, T)
        correction_m, correction_deg = motion_deviation(guess, T)
        check = LoopCandidateCheck(
            inlier_ratio=res.fitness.inlier_ratio, mean_weight=res.fitness.mean_weight, rmse_m=rmse,
            consensus_m=consensus_m, consensus_deg=consensus_deg, correction_m=correction_m,
            travelled_m=self.backend.travelled(cand.frame_index, query.frame_index), correction_deg=correction_deg,
        )
        reason = self.detector.reject_reason(check)
        if reason is not None:
            log.info("loop candidate %d -> %d rejected: %s", cand.frame_index, query.frame_index, reason)
            return None
        # RIENet's inlier weights describe T only where ICP kept its estimate.
        cov = self.registrar.covariance_at(res, T, query.prepared, target.prepared, max_distance_m=0.5,
                                           trust_weights=self.detector.learned_consensus(check))
        return T, cov

    def _add(self, i: int, j: int, T_i_j: np.ndarray, covariance: np.ndarray) -> bool:
        """A verified closure into the graph and the consistency check; whether it stays in the graph."""
        graph = self.backend.graph
        loop_id = graph.add_between(i, j, T_i_j, covariance, FactorKind.LOOP_CLOSURE)
        active = self.consistency.add(i, j, T_i_j, self.backend.odometry_leg)
        self._sync(active)
        if loop_id not in active:
            closures = graph.loop_closures(include_withdrawn=True)
            others = sorted((closures[k].i, closures[k].j) for k in self.consistency.conflicts(loop_id))
            log.info("loop candidate %d -> %d withheld: inconsistent with the closures %s", i, j, others)
        return loop_id in active

    def _sync(self, active: set[int]) -> None:
        """Withdraw from the graph, or restore to it, the earlier closures the consistency check
        has just changed its mind about."""
        graph = self.backend.graph
        for loop_id, closure in enumerate(graph.loop_closures(include_withdrawn=True)):
            if closure.active != (loop_id in active):
                graph.set_loop_active(loop_id, loop_id in active)
                log.info("loop closure %d -> %d %s", closure.i, closure.j,
                         "restored" if loop_id in active else "withdrawn: inconsistent with later closures")

    def target(self, kf: Keyframe) -> VerificationTarget:
        """The loop-closure target of an old keyframe, from the cache of recent candidates."""
        target = self.targets.get(kf.kf_id)
        if target is None:
            points = kf.points.astype(np.float64)  # (m, 3)
            target = VerificationTarget(self.registrar.prepare(points), ScanMatcher(self.kiss, points), PlaneTarget(points))
        size = self.config.verification_cache
        if size > 0:
            self.targets[kf.kf_id] = target
            self.targets.move_to_end(kf.kf_id)
            while len(self.targets) > size:
                self.targets.popitem(last=False)
        return target
