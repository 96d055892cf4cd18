"""Per-frame interleaved speed comparison of two front ends on the same frames.

Both front ends process frame i before either sees frame i + 1, in one process, so slow drifts in
machine load (other tenants, thermal state) hit both alike. That makes the ratio far steadier on a
shared CPU than two runs one after the other. The cost: each front end evicts the other's caches
between frames, so both absolute times are somewhat pessimistic. Scans are read before timing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np

from odom.config import PipelineConfig
from odom.datasets.base import Frame
from odom.errors import ConfigError
from odom.frontend import get_frontend
from odom.metrics import StageTimes


@dataclass
class SpeedRound:
    baseline_ms: float  # mean front-end time per frame, milliseconds
    candidate_ms: float
    # the candidate's own per-stage split of its time (learned front ends; None for kiss-icp)
    candidate_stages: StageTimes | None = None

    @property
    def ratio(self) -> float:
        return self.candidate_ms / self.baseline_ms


@dataclass
class SpeedComparison:
    baseline: str  # method names
    candidate: str
    frames: int
    rounds: list[SpeedRound] = field(default_factory=list)

    @property
    def ratio(self) -> float:
        """Median over rounds of candidate / baseline time per frame."""
        return float(np.median([r.ratio for r in self.rounds]))

    @property
    def ratio_without_reinit(self) -> float | None:
        """Median over rounds of the ratio with the candidate's re-initialisation time taken out: the
        start's re-initialisation is a one-off cost that a short sequence weighs heavily; None
        where the candidate reports no stages."""
        if not self.rounds or any(r.candidate_stages is None for r in self.rounds):
            return None
        return float(np.median([(r.candidate_ms - r.candidate_stages.reinit_ms) / r.baseline_ms for r in self.rounds]))

    @property
    def baseline_ms(self) -> float:
        return float(np.median([r.baseline_ms for r in self.rounds]))

    @property
    def candidate_ms(self) -> float:
        return float(np.median([r.candidate_ms for r in self.rounds]))

    @property
    def candidate_stages(self) -> StageTimes | None:
        """Median over rounds of each stage's time per frame [ms]; None when the candidate reports none."""
        rounds = [r.candidate_stages for r in self.rounds]
        if not rounds or any(st is None for st in rounds):
            return None
        return StageTimes(**{f.name: float(np.median([getattr(st, f.name) for st in rounds])) for f in fields(StageTimes)})


def interleaved_speed(
    frames: list[Frame],
    baseline: PipelineConfig,
    candidate: PipelineConfig,
    rounds: int = 3,
    progress: Callable[[int, int], None] | None = None,
) -> SpeedComparison:
    """Time two front ends frame by frame, alternating, with fresh front ends in every round.
    `progress(done, total)` is called after each frame pair."""
    if rounds < 1:
        raise ConfigError(f"rounds must be at least 1, got {rounds}")
    if len(frames) < 2:
        raise ConfigError(f"need at least 2 frames to compare speed, got {len(frames)}")
    out = SpeedComparison(baseline.odometry.method, candidate.odometry.method, len(frames))
    total, done = rounds * len(frames), 0
    for _ in range(rounds):
        fronts = [get_frontend(baseline), get_frontend(candidate)]
        seconds = [0.0, 0.0]
        for frame in frames:
            for k, front in enumerate(fronts):
                t0 = time.perf_counter()
                front.process(frame)
                seconds[k] += time.perf_counter() - t0
            done += 1
            if progress is not None:
                progress(done, total)
        stages = fronts[1].summary().stage_ms
        out.rounds.append(SpeedRound(seconds[0] * 1e3 / len(frames), seconds[1] * 1e3 / len(frames), stages))
    return out
