"""Measured 6x6 covariances to GTSAM noise models.

Covariances are in GTSAM Pose3 tangent order [rx, ry, rz, tx, ty, tz] (rad^2, m^2).
"""

from __future__ import annotations

import gtsam
import numpy as np

from mapping.config import PoseGraphConfig
from mapping.errors import MappingError

_ROT = slice(0, 3)
_TRANS = slice(3, 6)
# Largest allowed |correlation| between the rotation and translation blocks; keeps the
# clamped matrix positive definite.
_MAX_CROSS_CORRELATION = 0.99


def _block_roots(C: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Of a symmetric 3x3 block, from one eigen-decomposition: the inverse of its symmetric square
    root (eigenvalues floored at a tiny value), and the symmetric square root of the block with its
    eigenvalues (per-axis variances) clamped into [lo^2, hi^2]."""
    w, V = np.linalg.eigh(C)  # (3,), (3, 3)
    root = np.sqrt(np.maximum(w, 1e-24))
    clamped = np.sqrt(np.clip(w, lo * lo, hi * hi))
    return (V / root) @ V.T, (V * clamped) @ V.T


def clamp_covariance(covariance: np.ndarray, config: PoseGraphConfig) -> np.ndarray:
    """Symmetrise a 6x6 covariance and clamp its rotation and translation sigmas.

    Each 3x3 diagonal block has its eigenvalues clamped into the configured sigma range;
    the cross block keeps its correlation (shrunk if needed so the result is positive
    definite).
    """
    C = np.asarray(covariance, dtype=np.float64)  # (6, 6)
    if C.shape != (6, 6):
        raise MappingError(f"covariance must be (6, 6), got {C.shape}")
    if not np.all(np.isfinite(C)):
        raise MappingError("covariance has non-finite entries")
    C = 0.5 * (C + C.T)

    # Normalise with the old block square roots: N = A_old^-1 C A_old^-T has identity
    # diagonal blocks and the rotation/translation correlation K off the diagonal.
    rot_inv, rot_new = _block_roots(C[_ROT, _ROT], config.min_sigma_rot, config.max_sigma_rot)
    trans_inv, trans_new = _block_roots(C[_TRANS, _TRANS], config.min_sigma_trans, config.max_sigma_trans)
    K = rot_inv @ C[_ROT, _TRANS] @ trans_inv.T  # (3, 3)
    k_max = np.linalg.norm(K, 2)
    if k_max > _MAX_CROSS_CORRELATION:
        K = K * (_MAX_CROSS_CORRELATION / k_max)
    N = np.eye(6)
    N[_ROT, _TRANS] = K
    N[_TRANS, _ROT] = K.T

    A_new = np.zeros((6, 6))
    A_new[_ROT, _ROT] = rot_new
    A_new[_TRANS, _TRANS] = trans_new
    out = A_new @ N @ A_new.T
    return 0.5 * (out + out.T)


def axis_sigmas(covariance: np.ndarray) -> tuple[float, float]:
    """(rotation [deg], translation [m]) RMS per-axis sigma of a 6x6 [rot, trans] covariance."""
    C = np.asarray(covariance, dtype=np.float64)  # (6, 6)
    return float(np.degrees(np.sqrt(np.trace(C[_ROT, _ROT]) / 3))), float(np.sqrt(np.trace(C[_TRANS, _TRANS]) / 3))


def get_robust_kernel(config: PoseGraphConfig) -> gtsam.noiseModel.mEstimator.Base | None:
    """The configured M-estimator, or None for plain least squares."""
    if config.robust_kernel == "huber":
        return gtsam.noiseModel.mEstimator.Huber.Create(config.robust_k)
    if config.robust_kernel == "cauchy":
        return gtsam.noiseModel.mEstimator.Cauchy.Create(config.robust_k)
    return None


def between_noise(
    covariance: np.ndarray,
    config: PoseGraphConfig,
    scale: float = 1.0,
    robust: bool = True,
) -> gtsam.noiseModel.Base:
    """Noise model of a between factor.

    ``scale`` multiplies the (clamped) covariance: scale > 1 down-weights a factor, e.g.
    a fallback registration. It is applied after clamping so it always takes effect.
    """
    if not (np.isfinite(scale) and scale > 0.0):
        raise MappingError(f"factor covariance scale must be > 0, got {scale}")
    C = clamp_covariance(covariance, config) * scale
    gaussian = gtsam.noiseModel.Gaussian.Covariance(C)
    kernel = get_robust_kernel(config) if robust else None
    if kernel is None:
        return gaussian
    return gtsam.noiseModel.Robust.Create(kernel, gaussian)


def prior_noise(config: PoseGraphConfig) -> gtsam.noiseModel.Base:
    """Diagonal noise model of the anchoring prior, order [rot, trans]."""
    sigmas = np.array([config.prior_sigma_rot] * 3 + [config.prior_sigma_trans] * 3)  # (6,)
    return gtsam.noiseModel.Diagonal.Sigmas(sigmas)


class CovarianceAverage:
    """A running average of 6x6 covariances that one outlier cannot inflate.

    Each covariance is split into its variances and its correlation matrix. The variances are
    averaged in log space (a geometric mean, independent of units) and the correlations
    arithmetically (bounded by 1). The newest covariance gets weight max(rate, 1/n) at the n-th
    update, so the first ~1/rate updates form a plain mean instead of all leaning on the first.
    An arithmetic mean of the matrices would let one 4.5 deg start-up sigma on synthetic/08 hold
    the average at 10x the median for hundreds of frames (docs/decisions.md, the motion prior).
    """

    def __init__(self, rate: float) -> None:
        if not 0.0 < rate <= 1.0:
            raise MappingError(f"covariance average rate must be in (0, 1], got {rate}")
        self.rate = rate
        self.count = 0
        self._log_var: np.ndarray | None = None  # (6,)
        self._corr: np.ndarray | None = None  # (6, 6)

    def update(self, covariance: np.ndarray) -> np.ndarray:
        """Add a covariance and return the average (6, 6)."""
        C = np.asarray(covariance, dtype=np.float64)  # (6, 6)
        if C.shape != (6, 6) or not np.all(np.isfinite(C)):
            raise MappingError(f"covariance must be a finite (6, 6) matrix, got shape {C.shape}")
        var = np.diag(C)  # (6,)
        if np.any(var <= 0.0):
            raise MappingError(f"covariance has a non-positive variance: {var}")
        sd = np.sqrt(var)  # (6,)
        corr = 0.5 * (C + C.T) / np.outer(sd, sd)  # (6, 6)
        self.count += 1
        w = max(self.rate, 1.0 / self.count)
        if self._log_var is None:
            self._log_var, self._corr = np.log(var), corr
        else:
            self._log_var = (1.0 - w) * self._log_var + w * np.log(var)
            self._corr = (1.0 - w) * self._corr + w * corr
        return self.value

    @property
    def value(self) -> np.ndarray:
        """(6, 6) the current average."""
        if self._log_var is None:
            raise MappingError("no covariance averaged yet")
        sd = np.exp(0.5 * self._log_var)  # (6,)
        return self._corr * np.outer(sd, sd)
