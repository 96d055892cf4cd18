"""Registration covariance from weighted residuals r_i = T p_i - q'_i, GTSAM Pose3 tangent order.

Perturbation convention (gtsam.Pose3 retract = right Expmap): T(xi) = T * Exp(xi), xi = [w, v].
Then T(xi) p ~ R p + t + R (w x p) + R v, so d(T p)/d xi = [-R [p]_x, R]   (3 x 6).

Two information models:
- "point_to_point": H = sum w_i J_i^T J_i. With given correspondences every point pins all three
  translations, so this H is never degenerate for a corridor or a plane (only a line's roll).
- "point_to_plane" (default): each residual only counts along the local surface normal n_i,
  H = sum w_i J_i^T n_i n_i^T J_i. A corridor then leaves its axis unconstrained, which is what a
  pose graph must know about scans like KITTI 01's highway.
Both use sigma^2 = max(sum w_i |r_i|^2 / sum w_i, floor^2) and cov = sigma^2 H^-1.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices [v]_x."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(-1, 3, 3)


def point_jacobians(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3, 6) Jacobians of T p_i w.r.t. the right perturbation [rx, ry, rz, tx, ty, tz]."""
    R = T[:3, :3]
    J = np.empty((len(points), 3, 6))
    J[:, :, :3] = -R @ skew(points)
    J[:, :, 3:] = R
    return J


def estimate_normals(points: np.ndarray, knn: np.ndarray) -> np.ndarray:
    """(N, 3) normals scaled by planarity: the least-variance direction of each point's
    neighbourhood (PCA) times (l1 - l0) / l2 of its eigenvalues l0 <= l1 <= l2, so that
    corners and edges (no well-defined plane) do not claim a direction they cannot pin.
    The sign of a normal is arbitrary (every use is sign-invariant)."""
    # Coordinate-major (3, N, k+1) offsets from each point (local, so the moments below lose no
    # precision): every reduction is then a contiguous dot product (2.3 -> 1.1 ms at 2048 points).
    xyz = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)  # (3, N)
    d = np.take(xyz, knn, axis=1) - xyz[:, :, None]  # (3, N, k); the point itself is offset 0
    mean = d.sum(axis=2) / (knn.shape[1] + 1)  # (3, N)
    x, y, z = d
    scatter = np.empty((len(points), 3, 3))
    for (a, b), u, v in (((0, 0), x, x), ((1, 1), y, y), ((2, 2), z, z), ((0, 1), x, y), ((0, 2), x, z), ((1, 2), y, z)):
        scatter[:, a, b] = scatter[:, b, a] = np.einsum("nk,nk->n", u, v) - (knn.shape[1] + 1) * mean[a] * mean[b]
    vals, normal = smallest_eigenpairs(scatter)
    planarity = (vals[:, 1] - vals[:, 0]) / np.maximum(vals[:, 2], 1e-12)
    return normal * planarity[:, None]


def smallest_eigenpairs(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (N, 3) ascending and the unit eigenvector (N, 3) of the smallest, for symmetric
    (N, 3, 3) S, in closed form (the trigonometric solution of the characteristic cubic): 0.7 ms
    for 2048 matrices against LAPACK's batched eigh at 2.7 ms in the same run."""
    q = np.trace(S, axis1=1, axis2=2) / 3.0  # (N,)
    off = S[:, 0, 1] ** 2 + S[:, 0, 2] ** 2 + S[:, 1, 2] ** 2
    d0, d1, d2 = S[:, 0, 0] - q, S[:, 1, 1] - q, S[:, 2, 2] - q
    p = np.sqrt((d0**2 + d1**2 + d2**2 + 2.0 * off) / 6.0)  # (N,)
    safe = np.where(p > 0, p, 1.0)
    # det((S - q I) / p) / 2, the cosine of three times the angle of the largest root
    det = d0 * (d1 * d2 - S[:, 1, 2] ** 2) - S[:, 0, 1] * (S[:, 0, 1] * d2 - S[:, 1, 2] * S[:, 0, 2]) \
        + S[:, 0, 2] * (S[:, 0, 1] * S[:, 1, 2] - d1 * S[:, 0, 2])
    phi = np.arccos(np.clip(det / (2.0 * safe**3), -1.0, 1.0)) / 3.0
    top = q + 2.0 * p * np.cos(phi)
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    vals = np.stack([low, 3.0 * q - top - low, top], axis=1)
    # The eigenvector of `low` is orthogonal to the rows of S - low I: the longest cross product
    # of two rows is the best-conditioned estimate.
    A = S - low[:, None, None] * np.eye(3)
    cands = np.stack([np.cross(A[:, 0], A[:, 1]), np.cross(A[:, 0], A[:, 2]), np.cross(A[:, 1], A[:, 2])], axis=1)
    norms = np.linalg.norm(cands, axis=2)  # (N, 3)
    best = norms.argmax(axis=1)
    rows = np.arange(len(S))
    vec = cands[rows, best] / np.maximum(norms[rows, best], 1e-300)[:, None]
    # Isotropic or rank-deficient neighbourhoods (all rows parallel): any unit vector; planarity is 0 there.
    degenerate = norms[rows, best] <= 1e-12 * np.maximum(vals[:, 2], 1e-300) ** 2
    vec[degenerate] = (1.0, 0.0, 0.0)
    return vals, vec


def registration_covariance(
    T: np.ndarray,
    source: np.ndarray,
    targets: np.ndarray,
    weights: np.ndarray,
    sigma_floor: float = 0.01 / np.sqrt(3.0),
    normals: np.ndarray | None = None,
    ridge: float = 1e-12,
) -> np.ndarray:
    """6x6 covariance of T (T @ source ~ targets) in GTSAM order, rad^2 and m^2.

    H = sum w_i J_i^T J_i (normals None: point-to-point) or sum w_i J_i^T n_i n_i^T J_i with
    `normals` (N, 3) of the source points in the source frame (point-to-plane);
    sigma^2 = max(sum w_i |r_i|^2 / sum w_i, sigma_floor^2), cov = sigma^2 H^-1.
    A tiny ridge (relative to trace H) keeps an exactly degenerate scene invertible; the
    unconstrained direction then gets a huge (not infinite) variance.
    """
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(source, dtype=np.float64)
    q = np.asarray(targets, dtype=np.float64)
    w = np.clip(np.asarray(weights, dtype=np.float64), 0.0, None)
    wsum = w.sum()
    if wsum <= 0:
        w = np.ones_like(w)
        wsum = w.sum()
    r = p @ T[:3, :3].T + T[:3, 3] - q  # (N, 3)
    sigma2 = max(float((w * (r**2).sum(1)).sum() / wsum), sigma_floor**2)
    J = point_jacobians(T, p)  # (N, 3, 6)
    if normals is None:
        H = np.einsum("n,nki,nkj->ij", w, J, J)
    else:
        n_t = np.asarray(normals, dtype=np.float64) @ T[:3, :3].T  # normals in the target frame
        Jn = np.einsum("nk,nkj->nj", n_t, J)  # (N, 6)
        H = (w[:, None] * Jn).T @ Jn
    H += ridge * max(np.trace(H), 1e-12) * np.eye(6)
    cov = sigma2 * np.linalg.inv(H)
    return 0.5 * (cov + cov.T)
