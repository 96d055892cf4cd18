"""Relative-pose measurements: the checked conversion to gtsam.Pose3, and a measurement's error
against the true relative pose."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from mapping.errors import MappingError
from registration.geometry import orthonormalize, rotation_angle_deg


def as_pose3(T: np.ndarray, what: str) -> gtsam.Pose3:
    """gtsam.Pose3 of a finite (4, 4) transform, its rotation orthonormalised; ``what`` names it in
    the MappingError otherwise."""
    T = np.asarray(T, dtype=np.float64)  # (4, 4)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise MappingError(f"{what} must be a finite (4, 4) transform, got shape {T.shape}")
    # gtsam keeps a non-orthonormal rotation as given, and every retract compounds it
    return gtsam.Pose3(orthonormalize(T))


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
    d = np.linalg.inv(np.asarray(measured, dtype=np.float64)) @ np.asarray(true, dtype=np.float64)  # (4, 4)
    e = gtsam.Pose3.Logmap(as_pose3(d, "measurement error"))  # (6,) [rot, trans]
    m2 = float(e @ np.linalg.solve(np.asarray(covariance, dtype=np.float64), e))
    return MeasurementError(float(rotation_angle_deg(d[:3, :3])), float(np.linalg.norm(d[:3, 3])), m2)
