"""Whether a RIENet estimate may replace its guess: the inlier weights, the residual, the motion
model's bounds and the fit against the guess's."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odom.config import FallbackConfig
from odom.metrics import FallbackReason
from odom.trajectory import relative, rotation_angle_deg
from registration.api import PreparedCloud, RegistrationResult, Registrar


@dataclass
class Check:
    ok: bool
    reason: str | None = None  # for the log
    kind: FallbackReason | None = None  # for the report's count


PASSED = Check(True)


def failed(kind: FallbackReason, reason: str) -> Check:
    return Check(False, reason, kind)


def motion_deviation(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two (4, 4) transforms."""
    d = relative(a, b)
    return float(np.linalg.norm(d[:3, 3])), float(rotation_angle_deg(d[:3, :3]))


def bounds_scale(fb: FallbackConfig, period_s: float | None) -> float:
    """How much the motion model's bounds widen at a sensor period of period_s (None: unknown): the
    period in whole multiples of fallback.bounds_period_s, so that a 10 Hz sensor's jitter keeps 1."""
    if fb.bounds_period_s is None or period_s is None:
        return 1.0
    return max(1.0, float(round(period_s / fb.bounds_period_s)))


def within_motion_bounds(fb: FallbackConfig, prediction: np.ndarray, pose: np.ndarray, scale: float = 1.0) -> bool:
    """Whether `pose` lies within `scale` × fallback.max_prediction_dev_m / _deg of `prediction`
    (both (4, 4))."""
    dev_m, dev_deg = motion_deviation(prediction, pose)
    return dev_m <= scale * fb.max_prediction_dev_m and dev_deg <= scale * fb.max_prediction_dev_deg


def weighted_rmse(res: RegistrationResult) -> float:
    """Weighted RMS of ||T p_i - q'_i|| over the RIENet correspondences."""
    p = res.source_points @ res.transform[:3, :3].T + res.transform[:3, 3]  # (n, 3)
    r2 = np.sum((p - res.pseudo_targets) ** 2, axis=1)  # (n,)
    w = res.inlier_weights
    return float(np.sqrt(np.sum(w * r2) / max(np.sum(w), 1e-9)))


class EstimateCheck:
    """The fallback checks of odom.config.FallbackConfig on one RIENet estimate."""

    def __init__(self, config: FallbackConfig, registrar: Registrar) -> None:
        self.config = config
        self.registrar = registrar

    def __call__(self, res: RegistrationResult, guess: np.ndarray, source: PreparedCloud,
                 target: PreparedCloud, bounds_scale: float = 1.0) -> Check:
        """Whether RIENet's estimate (from `guess`, source -> target) may replace the guess; the
        motion model's bounds widened by bounds_scale (a low sensor rate)."""
        fb = self.config
        if res.fitness.mean_weight < fb.min_mean_weight:
            return failed(FallbackReason.LOW_INLIER_WEIGHT,
                          f"mean inlier weight {res.fitness.mean_weight:.2f} < {fb.min_mean_weight}")
        rmse = weighted_rmse(res)
        if rmse > fb.max_rmse_m:
            return failed(FallbackReason.HIGH_RESIDUAL, f"weighted residual {rmse:.2f} m > {fb.max_rmse_m}")
        if not within_motion_bounds(fb, guess, res.transform, bounds_scale):
            dev_m, dev_deg = motion_deviation(guess, res.transform)
            return failed(FallbackReason.OFF_MOTION_MODEL,
                          f"disagrees with the motion model by {dev_m:.2f} m / {dev_deg:.2f} deg")
        if fb.better_fit_ratio is not None:
            fit_rienet, fit_guess = self.registrar.fit_error([res.transform, guess], source, target)
            if fit_rienet >= fb.better_fit_ratio * fit_guess:
                return failed(FallbackReason.NO_BETTER_FIT, f"fit {fit_rienet:.3f} m, not below "
                              f"{fb.better_fit_ratio} x its guess's {fit_guess:.3f} m")
        return PASSED
