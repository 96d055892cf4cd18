"""Registration error measures of the RIENet / DCP / RPM-Net papers: MAE and MIE.

MAE(R): mean absolute difference of the Euler angles (deg, scipy 'zyx', wrapped to +-180);
MAE(t): mean absolute difference of the translation components (m);
MIE(R): the angle of R_gt^T R (deg); MIE(t): ||t_gt - t|| (m).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class PairErrors:
    """Per-pair errors, (P,) arrays."""

    mae_r_deg: np.ndarray
    mae_t_m: np.ndarray
    mie_r_deg: np.ndarray
    mie_t_m: np.ndarray


@dataclass
class RegistrationMetrics:
    mae_r_deg: float
    mae_t_m: float
    mie_r_deg: float
    mie_t_m: float
    pairs: int

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def score(self) -> float:
        """Model selection criterion: deg + 10 deg per metre (lower is better)."""
        return self.mie_r_deg + 10.0 * self.mie_t_m


def _as_batch(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return T[None] if T.ndim == 2 else T


def pair_errors(T_est: np.ndarray, T_gt: np.ndarray) -> PairErrors:
    """(P, 4, 4) or (4, 4) estimates against ground truth -> per-pair errors."""
    from scipy.spatial.transform import Rotation

    T_est, T_gt = _as_batch(T_est), _as_batch(T_gt)
    R_est, R_gt = T_est[:, :3, :3], T_gt[:, :3, :3]
    e_est = Rotation.from_matrix(R_est).as_euler("zyx", degrees=True)
    e_gt = Rotation.from_matrix(R_gt).as_euler("zyx", degrees=True)
    d_euler = (e_est - e_gt + 180.0) % 360.0 - 180.0  # (P, 3) wrapped
    dt = T_est[:, :3, 3] - T_gt[:, :3, 3]  # (P, 3)
    return PairErrors(
        mae_r_deg=np.abs(d_euler).mean(axis=1),
        mae_t_m=np.abs(dt).mean(axis=1),
        mie_r_deg=pair_rotation_deg(T_est, T_gt),
        mie_t_m=np.linalg.norm(dt, axis=1),
    )


def summarize(errors: PairErrors) -> RegistrationMetrics:
    return RegistrationMetrics(
        mae_r_deg=float(np.mean(errors.mae_r_deg)),
        mae_t_m=float(np.mean(errors.mae_t_m)),
        mie_r_deg=float(np.mean(errors.mie_r_deg)),
        mie_t_m=float(np.mean(errors.mie_t_m)),
        pairs=int(len(errors.mae_r_deg)),
    )


def registration_metrics(T_est: np.ndarray, T_gt: np.ndarray) -> RegistrationMetrics:
    """Mean MAE/MIE over pairs of (P, 4, 4) estimates and ground truth."""
    return summarize(pair_errors(T_est, T_gt))


class RegistrationEvaluator:
    """Accumulates estimates and ground truth over validation batches."""

    def __init__(self) -> None:
        self._est: list[np.ndarray] = []
        self._gt: list[np.ndarray] = []

    def update(self, T_est: np.ndarray, T_gt: np.ndarray) -> None:
        self._est.append(_as_batch(T_est))
        self._gt.append(_as_batch(T_gt))

    def compute(self) -> RegistrationMetrics | None:
        if not self._est:
            return None
        return registration_metrics(np.concatenate(self._est), np.concatenate(self._gt))


def inlier_auc(weights: np.ndarray, right: np.ndarray) -> float:
    """ROC AUC of `weights` as a score for `right` (bool) correspondences: the probability that a
    right one outweighs a wrong one, ties counting half (Mann-Whitney). 1 = perfect separation,
    0.5 = no information, 0 = reversed; NaN when either class is empty."""
    w = np.asarray(weights, dtype=np.float64).ravel()
    y = np.asarray(right, dtype=bool).ravel()
    if w.shape != y.shape:
        raise ValueError(f"weights {w.shape} and labels {y.shape} differ in shape")
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(w, kind="mergesort")
    ranks = np.empty(len(w))
    sorted_w = w[order]
    # average ranks over ties (1-based)
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_w)) + 1]
    ends = np.r_[starts[1:], len(w)]
    avg = (starts + ends + 1) / 2.0
    ranks[order] = np.repeat(avg, ends - starts)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


RIGHT_RADIUS_M = 0.6  # a correspondence is right when its pseudo target lies this close to the reference position


def correspondence_right(source: np.ndarray, pseudo: np.ndarray, T_ref: np.ndarray, radius_m: float = RIGHT_RADIUS_M) -> np.ndarray:
    """(..., N) bool: pseudo target within radius_m of where the reference motion T_ref (..., 4, 4)
    puts each source point; source and pseudo (..., N, 3) in the same (metric) frames as T_ref."""
    T_ref = np.asarray(T_ref, dtype=np.float64)
    moved = source @ np.swapaxes(T_ref[..., :3, :3], -1, -2) + T_ref[..., None, :3, 3]
    return np.linalg.norm(pseudo - moved, axis=-1) < radius_m


@dataclass
class InlierMetrics:
    inlier_auc: float  # ROC AUC of the weights for right vs wrong correspondences (NaN if one class is empty)
    right_fraction: float  # share of correspondences that are right
    mean_weight: float
    correspondences: int

    def as_dict(self) -> dict:
        return asdict(self)


def inlier_metrics(weights: np.ndarray, right: np.ndarray) -> InlierMetrics:
    w, y = np.asarray(weights).ravel(), np.asarray(right, dtype=bool).ravel()
    return InlierMetrics(inlier_auc(w, y), float(y.mean()) if len(y) else float("nan"), float(w.mean()) if len(w) else float("nan"), int(len(y)))


def pair_rotation_deg(T_est: np.ndarray, T_ref: np.ndarray) -> np.ndarray:
    """(P,) MIE(R): the angle of R_ref^T R_est in degrees (numpy only)."""
    T_est, T_ref = _as_batch(T_est), _as_batch(T_ref)
    R_err = np.transpose(T_ref[:, :3, :3], (0, 2, 1)) @ T_est[:, :3, :3]
    return np.degrees(np.arccos(np.clip((np.trace(R_err, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))
