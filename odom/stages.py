"""Wall time per stage of the learned front end."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import fields

from odom.metrics import StageTimes


class StageClock:
    """Seconds spent in each StageTimes stage, summed over frames."""

    def __init__(self) -> None:
        self.seconds: defaultdict[str, float] = defaultdict(float)  # StageTimes field -> seconds
        self.frames = 0

    @contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - t0

    def frame_done(self, runtime_s: float) -> None:
        self.frames += 1
        self.seconds["total"] += runtime_s

    def per_frame(self) -> StageTimes:
        """Mean milliseconds per frame; other_ms is what no stage accounts for."""
        n = max(self.frames, 1)
        per_frame = {f.name: self.seconds[f.name] * 1e3 / n for f in fields(StageTimes) if f.name != "other_ms"}
        other = self.seconds["total"] * 1e3 / n - sum(per_frame.values())
        return StageTimes(**per_frame, other_ms=max(other, 0.0))
