"""GTSAM pose graph over the scan poses: ISAM2 online, Levenberg-Marquardt in batch.

Pose i is the variable X(i) holding T_world_sensor of frame i. A relative measurement
T_i_j = inv(T_i) @ T_j is a BetweenFactorPose3(X(i), X(j)).

PoseGraph is the facade over its parts: mapping.factor_counts (kinds and counts of factors),
mapping.loop_factors (the loop closures, which can be withdrawn), mapping.graph_solver (ISAM2,
the batch optimisation and the recovery from a failed ISAM2 update) and mapping.motion_prior.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from mapping.config import PoseGraphConfig
from mapping.errors import MappingError
from mapping.factor_counts import FactorCounts, FactorKind, FactorTally
from mapping.graph_solver import GraphErrors, GraphSolver
from mapping.loop_factors import LoopClosure, LoopFactors
from mapping.measurement import as_pose3
from mapping.motion_prior import configured_motion_prior, motion_prior_window
from mapping.noise import between_noise, clamp_covariance, get_robust_kernel, prior_noise


class PoseGraph:
    """Incremental pose graph. Add poses/factors, then ``update()`` once per frame."""

    def __init__(self, config: PoseGraphConfig | None = None) -> None:
        self.config = config or PoseGraphConfig()
        self._poses: set[int] = set()  # every added pose, updated or pending
        self._tally = FactorTally()
        self._loops = LoopFactors()
        self._solver = GraphSolver(self.config, self._loops)

    # ---- building -------------------------------------------------------------------

    def add_pose(self, i: int, initial_pose: np.ndarray) -> None:
        """Declare pose i with its initial guess (e.g. the estimate of i - 1 @ odometry)."""
        if i in self._poses:
            raise MappingError(f"pose {i} was already added")
        self._solver.add_value(X(i), as_pose3(initial_pose, f"initial pose {i}"))
        self._poses.add(i)

    def add_prior(self, i: int, pose: np.ndarray) -> None:
        """Anchor pose i (usually the first) with the configured prior sigmas."""
        self._require(i)
        self._solver.add_factor(gtsam.PriorFactorPose3(X(i), as_pose3(pose, f"prior {i}"), prior_noise(self.config)))
        self._tally.add_prior()

    def add_between(self, i: int, j: int, T_i_j: np.ndarray, covariance: np.ndarray, kind: FactorKind,
                    scale: float = 1.0) -> int | None:
        """Relative measurement T_i_j (4, 4) = inv(T_i) @ T_j with a (6, 6) [rot, trans] covariance.

        ``scale`` multiplies the covariance (> 1 down-weights, e.g. a fallback result).
        Returns a loop closure's id (for ``set_loop_active``), None for other kinds.
        """
        if i == j:
            raise MappingError(f"between factor needs two different poses, got {i} twice")
        self._require(i)
        self._require(j)
        noise = between_noise(covariance, self.config, scale=scale, robust=self._robust(kind))
        factor = gtsam.BetweenFactorPose3(X(i), X(j), as_pose3(T_i_j, f"T_{i}_{j}"), noise)
        if kind is not FactorKind.LOOP_CLOSURE:
            self._solver.add_factor(factor)
            self._tally.add(kind)
            return None
        C = clamp_covariance(covariance, self.config) * scale  # (6, 6) what the factor uses
        closure = LoopClosure(i, j, np.array(T_i_j, dtype=np.float64), C)
        loop_id = self._loops.add(closure, factor)
        self._solver.add_loop(loop_id, factor)
        return loop_id

    def set_loop_active(self, loop_id: int, active: bool) -> None:
        """Withdraw a loop closure from the graph (active=False) or restore it; ISAM2 sees the
        change at the next update(), the batch optimisation uses the active closures only."""
        if not self._loops.set_active(loop_id, active):
            return
        if active:
            self._solver.add_loop(loop_id, self._loops.factor(loop_id))
        else:
            self._solver.withdraw_loop(loop_id)

    def add_motion_prior(self, indices: list[int], stamps: list[float]) -> bool:
        """Smooth-motion factor on the consecutive frames `indices` (the last 3 or 4 for the
        configured model) with their timestamps [s], when config.motion_prior is enabled and the
        intervals are comparable. Returns whether a factor was added.

        The batch optimisation only: in ISAM2, four-pose factors widen the cliques along every
        loop, and each later frame re-eliminates them."""
        window = motion_prior_window(self.config.motion_prior, indices, stamps)
        if window is None:
            return False
        indices, stamps_s = window
        for i in indices:
            self._require(i)
        kernel = get_robust_kernel(self.config) if self._robust(FactorKind.MOTION_PRIOR) else None
        factor = configured_motion_prior(self.config.motion_prior, indices, stamps_s, kernel)
        if factor is None:
            return False
        self._solver.add_batch_factor(factor)
        self._tally.add(FactorKind.MOTION_PRIOR)
        return True

    # ---- solving --------------------------------------------------------------------

    def update(self) -> None:
        """Run ISAM2 with only the factors and values added since the last update.

        Raises MappingError when the system is ill-posed (e.g. a pose not tied to the
        prior); the graph should not be used after that.
        """
        if self._solver.has_changes() and self._tally.priors == 0:
            raise MappingError("add_prior() on the first pose before the first update()")
        self._solver.update()

    def optimize_batch(self) -> GraphErrors:
        """Levenberg-Marquardt on the full graph from the current estimate.

        ISAM2 is re-seeded with the result so later updates continue from it.
        """
        self.update()
        return self._solver.optimize_batch()

    @property
    def recoveries(self) -> int:
        """ISAM2 failures absorbed by a batch re-solve."""
        return self._solver.recoveries

    # ---- reading --------------------------------------------------------------------

    def estimate(self, i: int) -> np.ndarray:
        """(4, 4) current estimate of pose i (its initial guess until the next update)."""
        self._require(i)
        return self._solver.pose(X(i))

    def estimates(self) -> np.ndarray:
        """(F, 4, 4) current estimates of all poses in increasing index order."""
        return np.stack([self.estimate(i) for i in sorted(self._poses)]) if self._poses else np.zeros((0, 4, 4))

    def factor_counts(self) -> FactorCounts:
        return self._tally.counts(loop_closures=self._loops.count_active())

    def loop_closure_pairs(self) -> list[tuple[int, int]]:
        """(i, j) of the active loop closures, in the order they were added."""
        return self._loops.pairs()

    def loop_closures(self, include_withdrawn: bool = False) -> list[LoopClosure]:
        """The active loop-closure factors (measurement and covariance as added, not optimised), in
        order; with ``include_withdrawn`` the withdrawn ones too (``active`` False)."""
        return self._loops.closures(include_withdrawn)

    def __len__(self) -> int:
        return len(self._poses)

    # ---- internals ------------------------------------------------------------------

    def _require(self, i: int) -> None:
        if i not in self._poses:
            raise MappingError(f"unknown pose {i}: add_pose() it first")

    def _robust(self, kind: FactorKind) -> bool:
        return kind.value in self.config.robust_kinds
