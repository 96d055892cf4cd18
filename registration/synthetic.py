"""Procedural structured clouds for tests and the synthetic fallback of the benchmark."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def structured_cloud(n: int, rng: np.random.Generator, extent: float = 20.0) -> np.ndarray:
    """(n, 3) points on a street-like scene: ground, two facades, boxes and poles (metres)."""
    parts = []
    m = n // 5
    parts.append(np.c_[rng.uniform(-extent, extent, (m, 2)), rng.normal(0, 0.02, m)])  # ground
    for side in (-1.0, 1.0):  # facades with a recess, so that the street is not a pure corridor
        x = rng.uniform(-extent, extent, m // 2)
        y = side * (8.0 + 2.0 * (np.abs(x) < 4.0))
        parts.append(np.c_[x, y + rng.normal(0, 0.02, len(x)), rng.uniform(0, 6, len(x))])
    for cx, cy, s in ((-6.0, 3.0, 1.5), (5.0, -4.0, 2.0), (12.0, 2.0, 1.0)):  # boxes (cars)
        u = rng.uniform(-1, 1, (m // 3, 3))
        face = rng.integers(0, 3, len(u))
        u[np.arange(len(u)), face] = np.sign(u[np.arange(len(u)), face])
        parts.append(u * np.array([s, s * 0.5, 0.75]) + np.array([cx, cy, 0.75]))
    k = n - sum(len(p) for p in parts)
    ang = rng.uniform(0, 2 * np.pi, k)  # poles
    pole = rng.integers(0, 4, k)
    centres = np.array([[-15.0, -6.0], [-3.0, 6.0], [9.0, -6.0], [16.0, 6.0]])
    parts.append(np.c_[centres[pole] + 0.2 * np.c_[np.cos(ang), np.sin(ang)], rng.uniform(0, 4, k)])
    return np.concatenate(parts)[:n]


def random_transform(rng: np.random.Generator, max_angle_deg: float, max_translation: float) -> np.ndarray:
    """4x4 rigid transform with a random axis, angle <= max_angle_deg and |t| <= max_translation."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, max_angle_deg))).as_matrix()
    d = rng.normal(size=3)
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0, max_translation)
    return T


def synthetic_pair(n: int, rng: np.random.Generator, max_angle_deg: float = 5.0, max_translation: float = 1.0, noise: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(source, target, T_target_source): target = T @ source + noise, independently subsampled."""
    scene = structured_cloud(2 * n, rng)
    T = random_transform(rng, max_angle_deg, max_translation)
    src = scene[rng.choice(len(scene), n, replace=False)]
    tgt = scene[rng.choice(len(scene), n, replace=False)]
    src = (src - T[:3, 3]) @ T[:3, :3]  # inv(T) applied: then T @ src lies on the scene
    return src + rng.normal(0, noise, src.shape), tgt + rng.normal(0, noise, tgt.shape), T
