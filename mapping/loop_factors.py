"""The loop-closure factors of the pose graph: each closure's record and factor by id, and
whether it is in the graph (active) or withdrawn."""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np

from mapping.errors import MappingError


@dataclass(frozen=True)
class LoopClosure:
    """One loop-closure factor as the graph weighs it."""

    i: int  # frame indices
    j: int
    T_i_j: np.ndarray  # (4, 4) the measured inv(T_i) @ T_j
    covariance: np.ndarray  # (6, 6) [rot, trans] after clamping and scaling: what the factor uses
    active: bool = True  # False: withdrawn from the graph (set_loop_active), e.g. as inconsistent


class LoopFactors:
    """Loop closures by id (the order they were added in), their factors and active flags.

    They are kept apart from the other factors so that a withdrawn closure leaves both the
    online and the batch graph (mapping.graph_solver.GraphSolver asks for ``active()``)."""

    def __init__(self) -> None:
        self._closures: list[LoopClosure] = []
        self._factors: list[gtsam.NonlinearFactor] = []

    def add(self, closure: LoopClosure, factor: gtsam.NonlinearFactor) -> int:
        """Record an active closure and its factor; returns its id."""
        self._closures.append(closure)
        self._factors.append(factor)
        return len(self._closures) - 1

    def set_active(self, loop_id: int, active: bool) -> bool:
        """Mark closure ``loop_id`` active or withdrawn; whether that changed it."""
        if not 0 <= loop_id < len(self._closures):
            raise MappingError(f"unknown loop closure {loop_id}")
        if self._closures[loop_id].active == active:
            return False
        self._closures[loop_id] = replace(self._closures[loop_id], active=active)
        return True

    def factor(self, loop_id: int) -> gtsam.NonlinearFactor:
        return self._factors[loop_id]

    def active(self) -> list[tuple[int, gtsam.NonlinearFactor]]:
        """(id, factor) of the active closures, in id order."""
        return [(lid, self._factors[lid]) for lid, c in enumerate(self._closures) if c.active]

    def count_active(self) -> int:
        return sum(c.active for c in self._closures)

    def pairs(self) -> list[tuple[int, int]]:
        """(i, j) of the active closures, in id order."""
        return [(c.i, c.j) for c in self._closures if c.active]

    def closures(self, include_withdrawn: bool = False) -> list[LoopClosure]:
        """Copies of the active closures' records in id order; with ``include_withdrawn`` the
        withdrawn ones too."""
        return [replace(c, T_i_j=c.T_i_j.copy(), covariance=c.covariance.copy())
                for c in self._closures if include_withdrawn or c.active]
