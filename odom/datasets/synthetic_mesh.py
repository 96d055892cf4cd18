"""Meshes of the synthetic town: the scene (one triangle soup with a per-triangle albedo), the
builder that gathers it, and the box, cylinder and sphere primitives its objects are made of."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ALBEDO = {"asphalt": 0.18, "sidewalk": 0.32, "grass": 0.42, "pole": 0.65, "trunk": 0.25, "crown": 0.45}


@dataclass
class Scene:
    """One triangle soup with a per-triangle albedo, in the town frame."""

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int64
    albedo: np.ndarray  # (T,) float32
    counts: dict[str, int] = field(default_factory=dict)  # objects per kind


class MeshBuilder:
    """Gathers meshes into one Scene and counts the objects placed, per kind."""

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.tris: list[np.ndarray] = []
        self.albedo: list[np.ndarray] = []
        self.n = 0
        self.counts: dict[str, int] = {}

    def add(self, v: np.ndarray, t: np.ndarray, albedo: float | np.ndarray, kind: str | None = None) -> None:
        self.verts.append(v)
        self.tris.append(t + self.n)
        self.albedo.append(np.broadcast_to(np.asarray(albedo, np.float32), (len(t),)))
        self.n += len(v)
        if kind:
            self.count(kind)

    def count(self, kind: str) -> None:
        """One more object of `kind` (for objects made of several meshes, once)."""
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def build(self) -> Scene:
        return Scene(np.concatenate(self.verts), np.concatenate(self.tris),
                     np.concatenate(self.albedo).astype(np.float32), self.counts)


_BOX_TRIS = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])


def box_mesh(center_xy: np.ndarray, size_xy: tuple[float, float], yaw: float, z0: float, z1: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Yawed box from z0 to z1: (8, 3) vertices, (12, 3) triangles."""
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    c, s = np.cos(yaw), np.sin(yaw)
    xy = local @ np.array([[c, s], [-s, c]]) + center_xy
    v = np.concatenate([np.c_[xy, np.full(4, z0)], np.c_[xy, np.full(4, z1)]])
    return v, _BOX_TRIS


def cylinder_mesh(center_xy: np.ndarray, radius: float, z0: float, z1: float, sides: int = 8
                  ) -> tuple[np.ndarray, np.ndarray]:
    a = np.arange(sides) * 2 * np.pi / sides
    ring = center_xy + radius * np.stack([np.cos(a), np.sin(a)], 1)
    v = np.concatenate([np.c_[ring, np.full(sides, z0)], np.c_[ring, np.full(sides, z1)],
                        [[*center_xy, z1]]])
    i = np.arange(sides)
    j = (i + 1) % sides
    side = np.concatenate([np.stack([i, j, j + sides], 1), np.stack([i, j + sides, i + sides], 1)])
    cap = np.stack([i + sides, j + sides, np.full(sides, 2 * sides)], 1)
    return v, np.concatenate([side, cap])


def _unit_sphere() -> tuple[np.ndarray, np.ndarray]:
    """Icosphere with one subdivision (42 vertices, 80 triangles)."""
    p = (1 + 5**0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
         [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [x for x in v]
    mids: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in mids:
            verts.append((verts[a] + verts[b]) / 2)
            mids[key] = len(verts) - 1
        return mids[key]

    faces = []
    for a, b, c in f:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        faces += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    out = np.array(verts)
    return out / np.linalg.norm(out, axis=1, keepdims=True), np.array(faces)


SPHERE = _unit_sphere()  # (42, 3) unit vertices, (80, 3) triangles
