"""The graph's factors scored against the ground truth: summaries that metrics.json reports."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass
class LoopClosureErrors:
    """The loop-closure factors' measurements against the ground truth (metrics.json
    loop_closure_errors; each closure is a row of loop_closures.csv)."""

    count: int
    median_rot_deg: float
    max_rot_deg: float
    median_trans_m: float
    max_trans_m: float
    # mean of e' C^-1 e over the closures, the factors' squared Mahalanobis errors: about 6 when
    # their covariances are right, far above when they are over-confident
    mean_mahalanobis2: float

    @classmethod
    def from_errors(cls, rot_deg: Sequence[float], trans_m: Sequence[float], mahalanobis2: Sequence[float]) -> LoopClosureErrors:
        if not len(rot_deg) == len(trans_m) == len(mahalanobis2) > 0:
            raise ValueError("loop-closure errors need one rotation, translation and Mahalanobis error per closure")
        r, t = np.asarray(rot_deg, dtype=np.float64), np.asarray(trans_m, dtype=np.float64)
        return cls(len(r), float(np.median(r)), float(r.max()), float(np.median(t)), float(t.max()),
                   float(np.mean(mahalanobis2)))

    def summary(self) -> str:
        return (f"{self.count} vs ground truth: median {self.median_rot_deg:.3f} deg / {self.median_trans_m:.3f} m, "
                f"max {self.max_rot_deg:.3f} deg / {self.max_trans_m:.3f} m, "
                f"mean Mahalanobis^2 {self.mean_mahalanobis2:.3g} (6 when calibrated)")


@dataclass
class OdometryFactorErrors:
    """The odometry factors' measurements against the ground truth (metrics.json
    odometry_factor_errors; each factor is a row of odometry_factors.csv). A NEES here is a squared
    error over the trace of its block's covariance: 1 when calibrated, below 1 when conservative."""

    count: int
    mean_mahalanobis2: float  # mean e' C^-1 e: 6 when calibrated
    rotation_nees: float
    translation_nees: float
    startup_count: int  # factors with the start-up term (odom.startup)
    startup_translation_nees: float | None  # over those factors; None when there are none

    @classmethod
    def from_errors(cls, rot_rad: Sequence[float], trans_m: Sequence[float], mahalanobis2: Sequence[float],
                    var_rot_rad2: Sequence[float], var_trans_m2: Sequence[float],
                    startup: Sequence[bool]) -> OdometryFactorErrors:
        n = len(rot_rad)
        if not n or any(len(x) != n for x in (trans_m, mahalanobis2, var_rot_rad2, var_trans_m2, startup)):
            raise ValueError("odometry-factor errors need every field once per factor")
        r, t = np.asarray(rot_rad, dtype=np.float64), np.asarray(trans_m, dtype=np.float64)
        vr, vt = np.asarray(var_rot_rad2, dtype=np.float64), np.asarray(var_trans_m2, dtype=np.float64)
        s = np.asarray(startup, dtype=bool)
        t_nees = t**2 / vt
        return cls(n, float(np.mean(mahalanobis2)), float(np.mean(r**2 / vr)), float(np.mean(t_nees)),
                   int(s.sum()), float(np.mean(t_nees[s])) if s.any() else None)

    def summary(self) -> str:
        start = (f", start-up translation NEES {self.startup_translation_nees:.3g} over {self.startup_count}"
                 if self.startup_translation_nees is not None else "")
        return (f"{self.count} vs ground truth: mean Mahalanobis^2 {self.mean_mahalanobis2:.3g} (6 when calibrated), "
                f"NEES rotation {self.rotation_nees:.3g}, translation {self.translation_nees:.3g} (1 when calibrated)"
                + start)
