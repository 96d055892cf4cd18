"""Odometry covariances that stay honest while a start from a zero-velocity motion model settles.

A sequence that starts while moving gives kiss-icp a zero-motion first prediction, and its first
frames are off by far more than their registration covariances say. Until the prediction has held
for `settle_frames` frames in a row, each odometry factor's covariance is raised by ICP's correction
to the prediction squared on every axis: its angle on the rotation axes, its length on the
translation axes (docs/decisions.md).
"""

from __future__ import annotations

import numpy as np

from odom.config import StartupConfig
from odom.trajectory import rotation_angle_deg


class StartupUncertainty:
    """Tracks whether the constant-velocity model has settled, and what to add to a factor's
    covariance until it has."""

    def __init__(self, config: StartupConfig) -> None:
        self.config = config
        self._run = 0  # consecutive frames whose correction was within settle_m
        self._frames = 0  # frames seen
        self.settled_at: int | None = None  # frames seen when the model settled
        if not config.enabled:
            self.settled_at = 0

    @property
    def settled(self) -> bool:
        return self.settled_at is not None

    @property
    def frames_raised(self) -> int:
        """Frames whose factors got the start-up term (all frames seen while unsettled)."""
        return self._frames if self.settled_at is None else self.settled_at

    def extra_covariance(self, correction: np.ndarray) -> np.ndarray:
        """(6, 6) [rot, trans] to add to the covariance of one frame's odometry factor, whose final
        pose differs from the constant-velocity prediction by `correction` (4, 4): the correction's
        angle squared on each rotation axis [rad^2] and its length squared on each translation axis
        [m^2] while the model is unsettled, zero after.

        Whether the model has settled is judged on the translation alone: in steady state the
        rotation's corrections measure the motion model's lag in turns, not the registration."""
        extra = np.zeros((6, 6))
        if self.settled:
            return extra
        self._frames += 1
        trans_m = float(np.linalg.norm(correction[:3, 3]))
        self._run = self._run + 1 if trans_m <= self.config.settle_m else 0
        if self._run >= self.config.settle_frames:
            self.settled_at = self._frames
        extra[:3, :3] = np.radians(rotation_angle_deg(correction[:3, :3])) ** 2 * np.eye(3)
        extra[3:, 3:] = trans_m**2 * np.eye(3)
        return extra
