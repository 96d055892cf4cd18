"""The pose graph's solvers: ISAM2 online, fed only the factors and values added since its last
update, and Levenberg-Marquardt over the whole graph in batch; a failed ISAM2 update is absorbed
by a batch re-solve and a fresh ISAM2."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np

from mapping.config import PoseGraphConfig
from mapping.errors import MappingError
from mapping.loop_factors import LoopFactors

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GraphErrors:
    """Total graph error (0.5 * sum of whitened squared residuals, robust loss applied)."""

    before: float
    after: float


class GraphSolver:
    """ISAM2 and the batch optimisation over the same factors.

    Three kinds of factor: ``add_factor`` (online and batch), ``add_batch_factor`` (batch only) and
    the loop closures of ``loops``, which ISAM2 gets through ``add_loop`` and gives up through
    ``withdraw_loop``; the batch graph takes the active ones when it runs.
    """

    def __init__(self, config: PoseGraphConfig, loops: LoopFactors) -> None:
        self._config = config
        self._loops = loops
        self._isam = self._new_isam()
        self._online = gtsam.NonlinearFactorGraph()  # every add_factor factor, as ISAM2 holds them
        self._batch = gtsam.NonlinearFactorGraph()  # those and the batch-only ones
        # Since the last update(): each new factor with its loop-closure id (None for the others).
        self._new_factors: list[tuple[gtsam.NonlinearFactor, int | None]] = []
        self._new_values = gtsam.Values()
        self._remove_indices: list[int] = []  # ISAM2 factor indices to drop at the next update()
        self._loops_changed = False
        self._loop_index: dict[int, int] = {}  # loop id -> ISAM2 factor index, once through update()
        self._estimate = gtsam.Values()  # latest optimised values of the updated poses
        self.recoveries = 0  # ISAM2 failures absorbed by a batch re-solve

    # ---- new factors and values -----------------------------------------------------

    def add_value(self, key: int, pose: gtsam.Pose3) -> None:
        self._new_values.insert(key, pose)

    def add_factor(self, factor: gtsam.NonlinearFactor) -> None:
        self._new_factors.append((factor, None))
        self._online.push_back(factor)
        self._batch.push_back(factor)

    def add_batch_factor(self, factor: gtsam.NonlinearFactor) -> None:
        self._batch.push_back(factor)

    def add_loop(self, loop_id: int, factor: gtsam.NonlinearFactor) -> None:
        """Loop closure ``loop_id`` (new, or restored after ``withdraw_loop``) into ISAM2 at the
        next update()."""
        self._new_factors.append((factor, loop_id))
        self._loops_changed = True

    def withdraw_loop(self, loop_id: int) -> None:
        """Loop closure ``loop_id`` out of ISAM2 at the next update(), or out of the pending
        factors if it has not been through one."""
        pending = [k for k, (_, lid) in enumerate(self._new_factors) if lid == loop_id]
        if pending:
            del self._new_factors[pending[0]]
        else:
            self._remove_indices.append(self._loop_index.pop(loop_id))
        self._loops_changed = True

    def has_changes(self) -> bool:
        return bool(self._new_factors) or self._new_values.size() > 0 or bool(self._remove_indices)

    # ---- solving --------------------------------------------------------------------

    def update(self) -> None:
        """ISAM2 with the new factors, values and removals (nothing when there are none);
        MappingError when neither it nor the batch re-solve can."""
        if not self.has_changes():
            return
        new = gtsam.NonlinearFactorGraph()
        for factor, _ in self._new_factors:
            new.push_back(factor)
        try:
            result = self._isam.update(new, self._new_values, self._remove_indices)
            self._note_loop_indices(result.getNewFactorsIndices(), [lid for _, lid in self._new_factors])
            if self._loops_changed:
                for _ in range(self._config.isam_extra_updates_on_loop):
                    self._isam.update()
            self._estimate = self._isam.calculateEstimate()
        except RuntimeError as exc:  # gtsam raises e.g. IndeterminantLinearSystemException
            self._recover(exc)
        self._new_factors = []
        self._new_values = gtsam.Values()
        self._remove_indices = []
        self._loops_changed = False

    def optimize_batch(self) -> GraphErrors:
        """Levenberg-Marquardt on the full graph from the current estimate (call after update());
        ISAM2 is re-seeded with the result so later updates continue from it."""
        graph = self._with_loops(self._batch)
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
            self._estimate.size(), graph.size(), before, after,
        )
        if after > before:  # LM never accepts a worse step; keep the estimate if it did
            logger.warning("batch optimisation increased the error; keeping the ISAM2 estimate")
            return GraphErrors(before, before)
        self._reseed(result)
        return GraphErrors(float(before), float(after))

    def pose(self, key: int) -> np.ndarray:
        """(4, 4) the optimised value of ``key``, its initial value until it went through update()."""
        if self._estimate.exists(key):
            return self._estimate.atPose3(key).matrix()
        return self._new_values.atPose3(key).matrix()

    # ---- internals ------------------------------------------------------------------

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self._config.isam_relinearize_threshold)
        params.relinearizeSkip = self._config.isam_relinearize_skip
        params.setFactorization(self._config.factorization.upper())
        return gtsam.ISAM2(params)

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self._config.batch_max_iterations)
        qr = self._config.factorization == "qr"
        params.setLinearSolverType("MULTIFRONTAL_QR" if qr else "MULTIFRONTAL_CHOLESKY")
        return params

    def _with_loops(self, base: gtsam.NonlinearFactorGraph) -> gtsam.NonlinearFactorGraph:
        """``base`` and the active loop-closure factors after it, in id order."""
        graph = gtsam.NonlinearFactorGraph(base)
        for _, factor in self._loops.active():
            graph.push_back(factor)
        return graph

    def _note_loop_indices(self, indices: list[int], loop_ids: list[int | None]) -> None:
        for index, lid in zip(indices, loop_ids, strict=True):
            if lid is not None:
                self._loop_index[lid] = int(index)

    def _reseed(self, values: gtsam.Values) -> None:
        """A fresh ISAM2 holding the online factors and the active closures, linearised at `values`."""
        self._isam = self._new_isam()
        ids = [None] * self._online.size() + [lid for lid, _ in self._loops.active()]
        result = self._isam.update(self._with_loops(self._online), values)
        self._loop_index = {}
        self._note_loop_indices(result.getNewFactorsIndices(), ids)
        self._estimate = values

    def _recover(self, exc: RuntimeError) -> None:
        """ISAM2 failed on an ill-conditioned update: solve the online graph with damped
        Levenberg-Marquardt from the current values and restart ISAM2 from its result, so
        that one bad factor does not end the run. MappingError when that fails as well."""
        logger.warning("ISAM2 update failed (%s); re-solving the full graph", str(exc).strip().splitlines()[0])
        initial = gtsam.Values(self._estimate)
        initial.insert(self._new_values)
        try:
            result = gtsam.LevenbergMarquardtOptimizer(self._with_loops(self._online), initial,
                                                       self._lm_params()).optimize()
            self._reseed(result)
        except RuntimeError as exc2:
            raise MappingError(f"ISAM2 update failed: {exc}; batch re-solve failed too: {exc2}") from exc2
        self.recoveries += 1
