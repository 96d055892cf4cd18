"""The kinds of factor in the pose graph and how many of each it holds."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from mapping.errors import MappingError


class FactorKind(enum.Enum):
    ODOMETRY = "odometry"  # frame-to-frame, T_{j-1,j}
    KEYFRAME = "keyframe"  # frame-to-keyframe, T_{k,j}
    LOOP_CLOSURE = "loop_closure"  # verified revisit, T_{a,b}
    MOTION_PRIOR = "motion_prior"  # smooth motion over three or four consecutive poses


@dataclass(frozen=True)
class FactorCounts:
    prior: int
    odometry: int
    keyframe: int
    loop_closure: int
    motion_prior: int = 0


class FactorTally:
    """Running counts of the anchoring priors and of the factors of each kind but loop closures,
    whose count is that of the active ones (mapping.loop_factors.LoopFactors)."""

    def __init__(self) -> None:
        self.priors = 0
        self._counts = {kind: 0 for kind in FactorKind if kind is not FactorKind.LOOP_CLOSURE}

    def add_prior(self) -> None:
        self.priors += 1

    def add(self, kind: FactorKind) -> None:
        if kind is FactorKind.LOOP_CLOSURE:
            raise MappingError("loop closures are counted by mapping.loop_factors.LoopFactors")
        self._counts[kind] += 1

    def counts(self, loop_closures: int) -> FactorCounts:
        """The counts, with ``loop_closures`` active loop-closure factors."""
        return FactorCounts(
            prior=self.priors,
            odometry=self._counts[FactorKind.ODOMETRY],
            keyframe=self._counts[FactorKind.KEYFRAME],
            loop_closure=loop_closures,
            motion_prior=self._counts[FactorKind.MOTION_PRIOR],
        )
