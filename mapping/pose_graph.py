"""GTSAM pose graph over the scan poses: ISAM2 online, Levenberg-Marquardt in batch.

Pose i is the variable X(i) holding T_world_sensor of frame i. A relative measurement
T_i_j = inv(T_i) @ T_j is a BetweenFactorPose3(X(i), X(j)).
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from mapping.config import PoseGraphConfig
from mapping.motion_prior import motion_prior_factor, motion_prior_terms, poses_needed
from mapping.noise import between_noise, clamp_covariance, get_robust_kernel, prior_noise
from mapping.errors import MappingError
from registration.geometry import orthonormalize, rotation_angle_deg

logger = logging.getLogger(__name__)


class FactorKind(enum.Enum):
    ODOMETRY = "odometry"  # frame-to-frame, T_{j-1,j}
    KEYFRAME = "keyframe"  # frame-to-keyframe, T_{k,j}
    LOOP_CLOSURE = "loop_closure"  # verified revisit, T_{a,b}
    MOTION_PRIOR = "motion_prior"  # smooth motion over three or four consecutive poses


@dataclass(frozen=True)
class GraphErrors:
    """Total graph error (0.5 * sum of whitened squared residuals, robust loss applied)."""

    before: float
    after: float


@dataclass(frozen=True)
class FactorCounts:
    prior: int
    odometry: int
    keyframe: int
    loop_closure: int
    motion_prior: int = 0

    @property
    def total(self) -> int:
        return self.prior + self.odometry + self.keyframe + self.loop_closure + self.motion_prior


@dataclass(frozen=True)
class LoopClosure:
    """One loop-closure factor as the graph weighs it."""

    i: int  # frame indices
    j: int
    T_i_j: np.ndarray  # (4, 4) the measured inv(T_i) @ T_j
    covariance: np.ndarray  # (6, 6) [rot, trans] after clamping and scaling: what the factor uses
    active: bool = True  # False: withdrawn from the graph (set_loop_active), e.g. as inconsistent


@dataclass(frozen=True)
class MeasurementError:
    """A relative measurement against the true relative pose."""

    rot_deg: float  # angle of the rotation error
    trans_m: float  # norm of the translation error
    # e' C^-1 e with e = Log(inv(measured) @ true), the factor's own error: chi-square with 6
    # degrees of freedom (mean 6) when the covariance is right, larger when it is over-confident
    mahalanobis2: float


def measurement_error(measured: np.ndarray, true: np.ndarray, covariance: np.ndarray) -> MeasurementError:
    """How far a between factor's measurement (4, 4) is from the true relative pose (4, 4), in
    degrees, metres and its own covariance (6, 6, [rot, trans])."""
    d = np.linalg.inv(np.asarray(measured, dtype=np.float64)) @ np.asarray(true, dtype=np.float64)
    e = gtsam.Pose3.Logmap(_as_pose3(d, "measurement error"))
    m2 = float(e @ np.linalg.solve(np.asarray(covariance, dtype=np.float64), e))
    return MeasurementError(float(rotation_angle_deg(d[:3, :3])), float(np.linalg.norm(d[:3, 3])), m2)


def _as_pose3(T: np.ndarray, what: str) -> gtsam.Pose3:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise MappingError(f"{what} must be a finite (4, 4) transform, got shape {T.shape}")
    # gtsam keeps a non-orthonormal rotation as given, and every retract compounds it
    return gtsam.Pose3(orthonormalize(T))


class PoseGraph:
    """Incremental pose graph. Add poses/factors, then ``update()`` once per frame."""

    def __init__(self, config: PoseGraphConfig | None = None) -> None:
        self.config = config or PoseGraphConfig()
        self._isam = self._new_isam()
        self._graph = gtsam.NonlinearFactorGraph()  # every factor, for batch optimisation
        # Since the last update(): each new factor with its loop-closure id (None for the others).
        self._new_factors: list[tuple[gtsam.NonlinearFactor, int | None]] = []
        self._new_values = gtsam.Values()
        self._new_has_loop = False
        self._estimate = gtsam.Values()  # latest optimised values of updated poses
        self._poses: set[int] = set()  # every added pose, updated or pending
        self._counts = {kind: 0 for kind in FactorKind}
        self._n_priors = 0
        self._loops: list[LoopClosure] = []  # in the order they were added
        # Loop-closure factors live outside _graph and _online_graph so that they can be withdrawn:
        # id -> factor, and the ISAM2 factor index of each active one once it went through update().
        self._loop_factors: list[gtsam.NonlinearFactor] = []
        self._loop_isam_index: dict[int, int] = {}
        self._remove_indices: list[int] = []  # ISAM2 factor indices to drop at the next update()
        self.recoveries = 0  # ISAM2 failures absorbed by a batch re-solve
        # Every factor but the motion priors and loop closures, as ISAM2 holds them (for re-seeding
        # and recovery).
        self._online_graph = gtsam.NonlinearFactorGraph()

    # ---- building -------------------------------------------------------------------

    def add_pose(self, i: int, initial_pose: np.ndarray) -> None:
        """Declare pose i with its initial guess (e.g. previous estimate @ odometry)."""
        if i in self._poses:
            raise MappingError(f"pose {i} was already added")
        self._new_values.insert(X(i), _as_pose3(initial_pose, f"initial pose {i}"))
        self._poses.add(i)

    def add_prior(self, i: int, pose: np.ndarray) -> None:
        """Anchor pose i (usually the first) with the configured prior sigmas."""
        self._require(i)
        factor = gtsam.PriorFactorPose3(X(i), _as_pose3(pose, f"prior {i}"), prior_noise(self.config))
        self._push(factor)
        self._n_priors += 1

    def add_between(
        self,
        i: int,
        j: int,
        T_i_j: np.ndarray,
        covariance: np.ndarray,
        kind: FactorKind,
        scale: float = 1.0,
    ) -> int | None:
        """Relative measurement T_i_j = inv(T_i) @ T_j with a 6x6 [rot, trans] covariance.

        ``scale`` multiplies the covariance (> 1 down-weights, e.g. a fallback result).
        Returns a loop closure's id (for ``set_loop_active``), None for other kinds.
        """
        if i == j:
            raise MappingError(f"between factor needs two different poses, got {i} twice")
        self._require(i)
        self._require(j)
        robust = kind.value in self.config.robust_kinds
        noise = between_noise(covariance, self.config, scale=scale, robust=robust)
        factor = gtsam.BetweenFactorPose3(X(i), X(j), _as_pose3(T_i_j, f"T_{i}_{j}"), noise)
        if kind is not FactorKind.LOOP_CLOSURE:
            self._push(factor)
            self._counts[kind] += 1
            return None
        loop_id = len(self._loops)
        self._loops.append(LoopClosure(i, j, np.array(T_i_j, dtype=np.float64),
                                       clamp_covariance(covariance, self.config) * scale))
        self._loop_factors.append(factor)
        self._new_factors.append((factor, loop_id))
        self._new_has_loop = True
        return loop_id

    def set_loop_active(self, loop_id: int, active: bool) -> None:
        """Withdraw a loop closure from the graph (active=False) or restore it; ISAM2 sees the
        change at the next update(), the batch optimisation uses the active closures only."""
        if not 0 <= loop_id < len(self._loops):
            raise MappingError(f"unknown loop closure {loop_id}")
        if self._loops[loop_id].active == active:
            return
        self._loops[loop_id] = replace(self._loops[loop_id], active=active)
        pending = [k for k, (_, lid) in enumerate(self._new_factors) if lid == loop_id]
        if not active:
            if pending:  # never reached ISAM2
                del self._new_factors[pending[0]]
            else:
                self._remove_indices.append(self._loop_isam_index.pop(loop_id))
        elif not pending:
            self._new_factors.append((self._loop_factors[loop_id], loop_id))
        self._new_has_loop = True

    def add_motion_prior(self, indices: list[int], stamps: list[float]) -> bool:
        """Smooth-motion factor on the consecutive frames `indices` (the last 3 or 4 for the
        configured model) with their timestamps [s], when config.motion_prior is enabled and the
        intervals are comparable. Returns whether a factor was added."""
        cfg = self.config.motion_prior
        n = poses_needed(cfg.model)
        if not cfg.enabled or len(indices) < n:
            return False
        if len(stamps) != len(indices):
            raise MappingError(f"motion prior: {len(stamps)} timestamps for {len(indices)} poses")
        indices, stamps = list(indices[-n:]), np.asarray(stamps[-n:], dtype=np.float64)
        for i in indices:
            self._require(i)
        dts = np.diff(stamps)
        if not np.all(dts > 0.0):
            raise MappingError(f"motion prior on poses {indices}: timestamps {stamps.tolist()} must increase")
        if dts.max() / dts.min() > cfg.max_interval_ratio:
            return False
        if cfg.model == "velocity":
            sig_t, sig_r = cfg.accel_sigma_mps2, np.radians(cfg.angular_accel_sigma_dps2)
        else:
            sig_t, sig_r = cfg.jerk_sigma_mps3, np.radians(cfg.angular_jerk_sigma_dps3)
        coeffs, sigmas = motion_prior_terms(cfg.model, dts, sig_t, sig_r)
        noise: gtsam.noiseModel.Base = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
        kernel = get_robust_kernel(self.config) if FactorKind.MOTION_PRIOR.value in self.config.robust_kinds else None
        if kernel is not None:
            noise = gtsam.noiseModel.Robust.Create(kernel, noise)
        # The batch optimisation only: in ISAM2, four-pose factors widen the cliques along every
        # loop, and each later frame re-eliminates them (docs/results.md, session 14).
        self._graph.push_back(motion_prior_factor([X(i) for i in indices], coeffs, noise))
        self._counts[FactorKind.MOTION_PRIOR] += 1
        return True

    # ---- solving --------------------------------------------------------------------

    def update(self) -> None:
        """Run ISAM2 with only the factors and values added since the last update.

        Raises MappingError when the system is ill-posed (e.g. a pose not tied to the
        prior); the graph should not be used after that.
        """
        if not self._new_factors and self._new_values.size() == 0 and not self._remove_indices:
            return
        if self._n_priors == 0:
            raise MappingError("add_prior() on the first pose before the first update()")
        new = gtsam.NonlinearFactorGraph()
        for factor, _ in self._new_factors:
            new.push_back(factor)
        try:
            result = self._isam.update(new, self._new_values, self._remove_indices)
            self._note_loop_indices(result.getNewFactorsIndices(), [lid for _, lid in self._new_factors])
            if self._new_has_loop:
                for _ in range(self.config.isam_extra_updates_on_loop):
                    self._isam.update()
            self._estimate = self._isam.calculateEstimate()
        except RuntimeError as exc:  # gtsam raises e.g. IndeterminantLinearSystemException
            self._recover(exc)
        self._new_factors = []
        self._new_values = gtsam.Values()
        self._remove_indices = []
        self._new_has_loop = False

    def _note_loop_indices(self, indices: list[int], loop_ids: list[int | None]) -> None:
        for index, lid in zip(indices, loop_ids, strict=True):
            if lid is not None:
                self._loop_isam_index[lid] = int(index)

    def optimize_batch(self) -> GraphErrors:
        """Levenberg-Marquardt on the full graph from the current estimate.

        ISAM2 is re-seeded with the result so later updates continue from it.
        """
        self.update()
        graph = self._with_loops(self._graph)
        if graph.size() == 0:
            return GraphErrors(0.0, 0.0)
        before = graph.error(self._estimate)
        try:
            result = gtsam.LevenbergMarquardtOptimizer(graph, self._estimate, self._lm_params()).optimize()
        except RuntimeError as exc:
            raise MappingError(f"batch optimisation failed: {exc}") from exc
        after = graph.error(result)
        logger.info(
            "batch optimisation of %d poses, %d factors: error %.6g -> %.6g",
            len(self._poses), graph.size(), before, after,
        )
        if after > before:  # LM never accepts a worse step; keep the estimate if it did
            logger.warning("batch optimisation increased the error; keeping the ISAM2 estimate")
            return GraphErrors(before, before)
        self._reseed(result)
        return GraphErrors(float(before), float(after))

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.isam_relinearize_threshold)
        params.relinearizeSkip = self.config.isam_relinearize_skip
        params.setFactorization(self.config.factorization.upper())
        return gtsam.ISAM2(params)

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.config.batch_max_iterations)
        params.setLinearSolverType("MULTIFRONTAL_QR" if self.config.factorization == "qr" else "MULTIFRONTAL_CHOLESKY")
        return params

    def _with_loops(self, base: gtsam.NonlinearFactorGraph) -> gtsam.NonlinearFactorGraph:
        """``base`` and the active loop-closure factors after it, in id order."""
        graph = gtsam.NonlinearFactorGraph(base)
        for lid in self._active_loop_ids():
            graph.push_back(self._loop_factors[lid])
        return graph

    def _active_loop_ids(self) -> list[int]:
        return [lid for lid, c in enumerate(self._loops) if c.active]

    def _reseed(self, values: gtsam.Values) -> None:
        """A fresh ISAM2 holding the full graph (active closures), linearised at `values`."""
        self._isam = self._new_isam()
        ids = [None] * self._online_graph.size() + self._active_loop_ids()
        result = self._isam.update(self._with_loops(self._online_graph), values)
        self._loop_isam_index = {}
        self._note_loop_indices(result.getNewFactorsIndices(), ids)
        self._estimate = values

    def _recover(self, exc: RuntimeError) -> None:
        """ISAM2 failed on an ill-conditioned update: solve the full graph with damped
        Levenberg-Marquardt from the current values and restart ISAM2 from its result, so
        that one bad factor does not end the run. MappingError when that fails as well."""
        logger.warning("ISAM2 update failed (%s); re-solving the full graph", str(exc).strip().splitlines()[0])
        initial = gtsam.Values(self._estimate)
        initial.insert(self._new_values)
        try:
            result = gtsam.LevenbergMarquardtOptimizer(self._with_loops(self._online_graph), initial,
                                                       self._lm_params()).optimize()
            self._reseed(result)
        except RuntimeError as exc2:
            raise MappingError(f"ISAM2 update failed: {exc}; batch re-solve failed too: {exc2}") from exc2
        self.recoveries += 1

    # ---- reading --------------------------------------------------------------------

    def estimate(self, i: int) -> np.ndarray:
        """(4, 4) current estimate of pose i (its initial guess until the next update)."""
        self._require(i)
        if self._estimate.exists(X(i)):
            return self._estimate.atPose3(X(i)).matrix()
        return self._new_values.atPose3(X(i)).matrix()

    def estimates(self) -> np.ndarray:
        """(F, 4, 4) current estimates of all poses in increasing index order."""
        return np.stack([self.estimate(i) for i in sorted(self._poses)]) if self._poses else np.zeros((0, 4, 4))

    def indices(self) -> list[int]:
        return sorted(self._poses)

    def marginal_covariance(self, i: int) -> np.ndarray:
        """(6, 6) marginal covariance of pose i, [rot, trans], from ISAM2 (after update)."""
        self._require(i)
        if not self._estimate.exists(X(i)):
            raise MappingError(f"pose {i} has not been through update() yet")
        return np.asarray(self._isam.marginalCovariance(X(i)))

    def error(self) -> float:
        """Total error of the full graph at the current estimate (pending poses excluded)."""
        self.update()
        return float(self._with_loops(self._graph).error(self._estimate))

    def factor_counts(self) -> FactorCounts:
        return FactorCounts(
            prior=self._n_priors,
            odometry=self._counts[FactorKind.ODOMETRY],
            keyframe=self._counts[FactorKind.KEYFRAME],
            loop_closure=sum(c.active for c in self._loops),
            motion_prior=self._counts[FactorKind.MOTION_PRIOR],
        )

    def loop_closure_pairs(self) -> list[tuple[int, int]]:
        """(i, j) of the active loop closures, in the order they were added."""
        return [(c.i, c.j) for c in self._loops if c.active]

    def loop_closures(self, include_withdrawn: bool = False) -> list[LoopClosure]:
        """The active loop-closure factors (measurement and covariance as added, not optimised), in
        order; with ``include_withdrawn`` the withdrawn ones too (``active`` False)."""
        return [replace(c, T_i_j=c.T_i_j.copy(), covariance=c.covariance.copy())
                for c in self._loops if include_withdrawn or c.active]

    def __contains__(self, i: int) -> bool:
        return i in self._poses

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def isam(self) -> gtsam.ISAM2:
        """The underlying ISAM2 instance (for diagnostics)."""
        return self._isam

    # ---- internals ------------------------------------------------------------------

    def _require(self, i: int) -> None:
        if i not in self._poses:
            raise MappingError(f"unknown pose {i}: add_pose() it first")

    def _push(self, factor: gtsam.NonlinearFactor) -> None:
        self._new_factors.append((factor, None))
        self._online_graph.push_back(factor)
        self._graph.push_back(factor)


def get_pose_graph(config: PoseGraphConfig | None = None) -> PoseGraph:
    return PoseGraph(config or PoseGraphConfig())
