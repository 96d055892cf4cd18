"""SE(3) helpers on 4x4 numpy poses (numpy only), shared by every layer above.

Convention: T_a_b maps points of frame b into frame a; relative(T_a, T_b) = inv(T_a) @ T_b.
"""

from __future__ import annotations

import numpy as np


def relative(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """T_a_b = inv(T_a) @ T_b."""
    return invert(T_a) @ T_b


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (or a stack (..., 4, 4))."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = np.zeros_like(T, dtype=np.float64)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """(4, 4) copy of T with its rotation projected onto SO(3) (nearest in Frobenius norm).

    Poses read from text files or composed in float32 are orthonormal only to ~1e-8, and
    kiss-icp (Sophus) aborts the process on such a matrix. Already orthonormal (to 1e-12): unchanged."""
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = nearest_rotation(out[:3, :3])
    return out


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation nearest to R in Frobenius norm (R itself when orthonormal to 1e-12)."""
    R = np.asarray(R, dtype=np.float64)
    if np.abs(R.T @ R - np.eye(3)).max() < 1e-12 and np.linalg.det(R) > 0:
        return R
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices (..., 3, 3) in degrees; atan2 keeps tiny angles accurate."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    axis = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.linalg.norm(axis, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))
