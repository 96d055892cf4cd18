"""Smooth-motion factors on consecutive poses.

A vehicle's velocity changes slowly from one scan to the next, while scan-to-map ICP on a
feature-poor road jitters along its weak direction (KITTI 01: kiss-icp's forward steps
alternate by ±5 cm where the ground truth's change by < 1 cm; docs/decisions.md).

With xi_n = Log(inv(X_n) X_{n+1}) the body twist of interval n (dt_n seconds), v_n = xi_n / dt_n:

- ``velocity`` model, three poses: e = v_1 - v_0, a velocity change [rad/s, m/s], whose sigma
  is an acceleration times the time between the two intervals' midpoints;
- ``acceleration`` model, four poses: e = a_1 - a_0 with a_n = (v_{n+1} - v_n) / midpoint
  spacing, an acceleration change [rad/s^2, m/s^2], whose sigma is a jerk times the spacing of
  the two accelerations. It leaves a steady acceleration (braking, pulling away) unpenalised.

e is linear in the twists, e = sum_n c_n xi_n, order [rot, trans], per sensor axis. Both models
are exact (zero error) for their motion under uneven frame intervals.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from mapping.config import MotionPriorConfig
from mapping.errors import MappingError

MotionModel = Literal["velocity", "acceleration"]


def poses_needed(model: MotionModel) -> int:
    return 3 if model == "velocity" else 4


def motion_prior_terms(model: MotionModel, dts: Sequence[float], sigma_trans: float,
                       sigma_rot_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients c (n_intervals,) of e = sum c_n xi_n and its (6,) sigmas [rot x3, trans x3].

    dts: the intervals between consecutive poses [s], 2 for ``velocity``, 3 for ``acceleration``.
    sigma_trans / sigma_rot_rad: the model's acceleration [m/s^2, rad/s^2] or jerk [m/s^3, rad/s^3].
    """
    dts = np.asarray(dts, dtype=np.float64)  # (n_intervals,)
    if len(dts) != poses_needed(model) - 1:
        raise MappingError(f"{model} motion prior needs {poses_needed(model) - 1} intervals, got {len(dts)}")
    if not np.all(np.isfinite(dts)) or np.any(dts <= 0.0):
        raise MappingError(f"motion prior needs positive frame intervals, got {dts.tolist()}")
    inv = 1.0 / dts
    if model == "velocity":
        coeffs = np.array([-inv[0], inv[1]])  # (2,)
        spacing = 0.5 * (dts[0] + dts[1])
    else:
        m0, m1 = 0.5 * (dts[0] + dts[1]), 0.5 * (dts[1] + dts[2])
        # a_0 = (v_1 - v_0) / m0, a_1 = (v_2 - v_1) / m1
        coeffs = np.array([inv[0] / m0, -inv[1] / m0 - inv[1] / m1, inv[2] / m1])  # (3,)
        spacing = 0.5 * (m0 + m1)
    sigmas = np.array([sigma_rot_rad * spacing] * 3 + [sigma_trans * spacing] * 3)  # (6,)
    return coeffs, sigmas


def twist_combination(poses: Sequence[gtsam.Pose3], coeffs: np.ndarray,
                      jacobians: bool = False) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """e = sum_n coeffs[n] * Log(inv(P_n) P_{n+1}) (6,) and, when asked, its (6, 6) Jacobians
    with respect to each pose."""
    if len(poses) != len(coeffs) + 1:
        raise MappingError(f"{len(coeffs)} coefficients need {len(coeffs) + 1} poses, got {len(poses)}")
    error = np.zeros(6)
    if not jacobians:
        for n, c in enumerate(coeffs):
            error += c * gtsam.Pose3.Logmap(poses[n].between(poses[n + 1]))
        return error, None
    # Called by every linearisation of the batch optimisation: the Jacobian of between() with
    # respect to its second pose is the identity, so only the first is asked for.
    H = [np.zeros((6, 6)) for _ in poses]
    A, L = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    for n, c in enumerate(coeffs):
        T = poses[n].between(poses[n + 1], A, None)
        error += c * gtsam.Pose3.Logmap(T, L)
        cL = c * L
        H[n] += cL @ A
        H[n + 1] += cL
    return error, H


def motion_prior_factor(keys: Sequence[int], coeffs: np.ndarray, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """The smooth-motion factor sum_n coeffs[n] xi_n = 0 on consecutive pose keys."""
    coeffs = np.asarray(coeffs, dtype=np.float64)  # (n_intervals,)
    if len(keys) != len(coeffs) + 1:
        raise MappingError(f"{len(coeffs)} coefficients need {len(coeffs) + 1} keys, got {len(keys)}")
    keys = list(keys)

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        poses = [values.atPose3(k) for k in keys]
        e, jac = twist_combination(poses, coeffs, jacobians=H is not None)
        if H is not None:
            for n, J in enumerate(jac):
                H[n] = J
        return e

    return gtsam.CustomFactor(noise, keys, error)


def motion_prior_window(config: MotionPriorConfig, indices: Sequence[int],
                        stamps: Sequence[float]) -> tuple[list[int], np.ndarray] | None:
    """The last poses_needed(config.model) of the consecutive frames ``indices`` and their
    timestamps (n,) [s], or None when the prior is off or there are fewer frames."""
    n = poses_needed(config.model)
    if not config.enabled or len(indices) < n:
        return None
    if len(stamps) != len(indices):
        raise MappingError(f"motion prior: {len(stamps)} timestamps for {len(indices)} poses")
    return list(indices[-n:]), np.asarray(stamps[-n:], dtype=np.float64)


def configured_motion_prior(config: MotionPriorConfig, indices: Sequence[int], stamps: np.ndarray,
                            kernel: gtsam.noiseModel.mEstimator.Base | None) -> gtsam.CustomFactor | None:
    """The configured model's factor on the poses X(i) of ``indices`` at ``stamps`` (n,) [s]
    (a motion_prior_window), robust under ``kernel`` unless None; None when the intervals are
    too uneven (config.max_interval_ratio)."""
    dts = np.diff(stamps)  # (n - 1,)
    if not np.all(dts > 0.0):
        raise MappingError(f"motion prior on poses {list(indices)}: timestamps {stamps.tolist()} must increase")
    if dts.max() / dts.min() > config.max_interval_ratio:
        return None
    if config.model == "velocity":
        sig_t, sig_r = config.accel_sigma_mps2, np.radians(config.angular_accel_sigma_dps2)
    else:
        sig_t, sig_r = config.jerk_sigma_mps3, np.radians(config.angular_jerk_sigma_dps3)
    coeffs, sigmas = motion_prior_terms(config.model, dts, sig_t, sig_r)
    noise: gtsam.noiseModel.Base = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    if kernel is not None:
        noise = gtsam.noiseModel.Robust.Create(kernel, noise)
    return motion_prior_factor([X(i) for i in indices], coeffs, noise)
