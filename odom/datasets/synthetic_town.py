"""The synthetic town: a street laid out along the drive's centreline, on both sides, over a
heightfield ground.

Parcels walk the frontage: buildings 3-12 m behind the kerb (alleys between them), or a wall,
fence or hedge with a house behind; then parked cars, poles, signs, street trees and clutter.
Structure is what pins point-to-point ICP along the road, as in a real town; the open stretch
keeps only a guard rail and sparse poles. Every step draws from the one scene random stream, in
a fixed order, so a seed gives one town.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from odom.datasets.synthetic_drive import DrivePath, Terrain
from odom.datasets.synthetic_mesh import ALBEDO, SPHERE, MeshBuilder, Scene, box_mesh, cylinder_mesh

if TYPE_CHECKING:
    from odom.datasets.synthetic import SyntheticConfig

# Objects (other than the guard rail and the sparse poles) stay this far from the open stretch.
OPEN_CLEAR_M = 12.0


class _Occupancy:
    """1 m grid of footprints so objects do not overlap (corners); finer than the narrowest alley."""

    def __init__(self, cell: float = 1.0) -> None:
        self.cell = cell
        self.used: set[tuple[int, int]] = set()

    def cells(self, pts: np.ndarray) -> set[tuple[int, int]]:
        lo = np.floor(pts.min(0) / self.cell).astype(int)
        hi = np.floor(pts.max(0) / self.cell).astype(int)
        return {(i, j) for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1)}

    def claim(self, pts: np.ndarray) -> bool:
        c = self.cells(pts)
        if c & self.used:
            return False
        self.used |= c
        return True


def _footprint(center: np.ndarray, size: tuple[float, float], yaw: float, step: float = 2.0) -> np.ndarray:
    """Points on the outline and centre of a yawed rectangle, for clearance queries."""
    hx, hy = size[0] / 2, size[1] / 2
    nx, ny = max(int(size[0] / step), 1), max(int(size[1] / step), 1)
    xs, ys = np.linspace(-hx, hx, nx + 1), np.linspace(-hy, hy, ny + 1)
    pts = np.concatenate([np.c_[xs, np.full_like(xs, -hy)], np.c_[xs, np.full_like(xs, hy)],
                          np.c_[np.full_like(ys, -hx), ys], np.c_[np.full_like(ys, hx), ys], [[0, 0]]])
    c, s = np.cos(yaw), np.sin(yaw)
    return pts @ np.array([[c, s], [-s, c]]) + center


@dataclass
class _Street:
    """What every placement step works with: the centreline with its frames (position, tangent and
    left normal every 0.5 m), the clearance queries, the occupancy grid and the mesh being built."""

    mb: MeshBuilder
    terrain: Terrain
    rng: np.random.Generator
    rw: float  # road half width
    centre: np.ndarray  # (M, 2)
    tangent: np.ndarray  # (M, 2)
    normal: np.ndarray  # (M, 2)
    road: cKDTree
    open_tree: cKDTree | None  # centreline samples of the open stretch
    occ: _Occupancy

    @classmethod
    def along(cls, path: DrivePath, terrain: Terrain, config: SyntheticConfig, rng: np.random.Generator) -> _Street:
        centre = path.centerline
        open_pts = centre[path.open_mask]
        tangent = np.gradient(centre, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
        return cls(MeshBuilder(), terrain, rng, config.road_half_width_m, centre, tangent, normal, cKDTree(centre),
                   cKDTree(open_pts) if len(open_pts) else None, _Occupancy())

    @property
    def length(self) -> float:
        """Arc length of the centreline."""
        return (len(self.centre) - 1) * 0.5

    def index(self, si: float) -> int:
        """The centreline sample at arc length si (clipped to the ends)."""
        return int(np.clip(si / 0.5, 0, len(self.centre) - 1))

    def at(self, si: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Position, tangent, left normal and yaw of the centreline at arc length si."""
        k = self.index(si)
        return self.centre[k], self.tangent[k], self.normal[k], float(np.arctan2(self.tangent[k, 1], self.tangent[k, 0]))

    def clear(self, pts: np.ndarray, min_dist: float, open_dist: float = OPEN_CLEAR_M) -> bool:
        """All of pts at least min_dist from the centreline and open_dist from the open stretch."""
        if self.road.query(pts)[0].min() < min_dist:
            return False
        return self.open_tree is None or self.open_tree.query(pts)[0].min() >= open_dist

    def base(self, pts: np.ndarray) -> float:
        """Height to found an object on: below the lowest ground under pts."""
        return float(self.terrain.height(np.atleast_2d(pts)).min()) - 0.3

    def box(self, cxy: np.ndarray, size: tuple[float, float], yaw: float, z0: float, z1: float,
            albedo: float, kind: str | None = None) -> None:
        self.mb.add(*box_mesh(cxy, size, yaw, z0, z1), albedo, kind)


def _add_tree(st: _Street, xy: np.ndarray) -> None:
    rng = st.rng
    trunk_h = rng.uniform(1.8, 3.0)
    r = rng.uniform(1.5, 3.0)
    z0 = st.base(xy)
    st.mb.add(*cylinder_mesh(xy, rng.uniform(0.15, 0.3), z0, z0 + trunk_h + 0.5 * r, sides=6), ALBEDO["trunk"], "tree")
    sv, tris = SPHERE
    v = sv * [r, r, r * rng.uniform(0.8, 1.3)] + [*xy, z0 + trunk_h + r]
    st.mb.add(v, tris, ALBEDO["crown"] * rng.uniform(0.8, 1.2))


def _add_building(st: _Street, si: float, width: float, setback: float, side: float, kind: str = "building") -> bool:
    """Block of `width` along the road, its facade `setback` m behind the kerb; True if placed."""
    rng, rw = st.rng, st.rw
    p, t, n, yaw = st.at(si + width / 2)
    depth = rng.uniform(8.0, 18.0)
    front = rw + setback
    cxy = p + side * n * (front + depth / 2)
    fp = _footprint(cxy, (width, depth), yaw)
    if not (st.clear(fp, rw + 2.5) and st.occ.claim(fp)):
        return False
    z0 = st.base(fp)
    height = rng.uniform(4.0, 9.0) if kind == "house" else rng.uniform(5.0, 22.0)
    facade = rng.uniform(0.25, 0.6)
    st.box(cxy, (width, depth), yaw, z0, z0 + height, facade, kind)
    # The scanner sees facades only up to ~2-3 m (2 deg up-FOV): the ground floor carries
    # the detail that pins motion along the wall (pilasters, bays, porches, steps).
    pw, step = rng.uniform(0.3, 0.8), rng.uniform(2.0, 5.0)
    for u in np.arange(-width / 2 + pw / 2, width / 2 - pw / 2 + 1e-6, step):
        pd = rng.uniform(0.2, 0.5)
        st.box(p + t * u + side * n * (front - pd / 2 + 0.05), (pw, pd), yaw, z0, z0 + height, facade * 0.8)
    for _ in range(rng.integers(1, 4)):
        bw, bd = rng.uniform(1.5, 5.0), rng.uniform(0.5, min(2.0, setback - 1.0))
        bxy = p + t * rng.uniform(-(width - bw) / 2, (width - bw) / 2) + side * n * (front - bd / 2 + 0.05)
        if st.clear(_footprint(bxy, (bw, bd), yaw, step=1.0), rw + 1.5):
            st.box(bxy, (bw, bd), yaw, z0, z0 + rng.uniform(0.6, min(4.0, height)), facade * rng.uniform(0.7, 1.3))
    if rng.random() < 0.4:  # an L-shaped wing behind, of another height
        wing = (rng.uniform(4.0, width * 0.7), rng.uniform(5.0, 12.0))
        wxy = cxy + t * rng.uniform(-1, 1) * (width - wing[0]) / 2 + side * n * (depth + wing[1]) / 2
        wfp = _footprint(wxy, wing, yaw)
        if st.clear(wfp, rw + 2.5) and st.occ.claim(wfp):
            st.box(wxy, wing, yaw, st.base(wfp), z0 + rng.uniform(3.0, 15.0), rng.uniform(0.25, 0.6))
    return True


def _add_hedge(st: _Street, line: np.ndarray, t: np.ndarray, yaw: float, width: float, z0: float) -> None:
    """Irregular clipped segments along the property line."""
    rng = st.rng
    u = -width / 2
    while u < width / 2:
        seg = min(rng.uniform(1.0, 2.5), width / 2 - u)
        d = rng.uniform(0.6, 1.3)
        st.box(line + t * (u + seg / 2), (seg, d), yaw, z0, z0 + 0.3 + rng.uniform(0.8, 1.8),
               ALBEDO["grass"] * rng.uniform(0.8, 1.2))
        u += seg
    st.mb.count("hedge")


def _add_boundary(st: _Street, si: float, width: float, setback: float, side: float, kind: str) -> bool:
    """Wall, fence or hedge along the property line `setback` m behind the kerb."""
    rng = st.rng
    p, t, n, yaw = st.at(si + width / 2)
    line = p + side * n * (st.rw + setback)
    fp = _footprint(line, (width, 1.0), yaw, step=1.0)
    if not (st.clear(fp, st.rw + 1.5) and st.occ.claim(fp)):
        return False
    z0 = st.base(fp)
    albedo = rng.uniform(0.25, 0.6)
    gate = rng.uniform(-width / 2, width / 2) if rng.random() < 0.5 else None
    if kind == "hedge":
        _add_hedge(st, line, t, yaw, width, z0)
        return True
    height = rng.uniform(1.0, 2.2) if kind == "wall" else rng.uniform(1.1, 1.8)
    thick = 0.3 if kind == "wall" else 0.05
    bounds = [(-width / 2, width / 2)]
    if gate is not None:  # a gate or driveway through it
        g = rng.uniform(1.2, 3.5)
        bounds = [(-width / 2, gate - g / 2), (gate + g / 2, width / 2)]
    for a, b in bounds:
        if b - a > 0.3:
            st.box(line + t * (a + b) / 2, (b - a, thick), yaw, z0, z0 + 0.3 + height, albedo)
        # Pillars (walls) or posts (fences), every few metres.
        size = (0.45, 0.45) if kind == "wall" else (0.1, 0.1)
        for u in np.arange(a, b + 1e-6, rng.uniform(2.0, 4.5) if kind == "wall" else 2.5):
            st.box(line + t * u, size, yaw, z0, z0 + 0.3 + height + (0.15 if kind == "wall" else 0.05), albedo * 0.9)
    st.mb.count(kind)
    return True


def _lay_parcel(st: _Street, si: float, width: float, setback: float, side: float, front_at: np.ndarray) -> None:
    """One plot: a building (60 %), a garden behind a wall, fence or hedge with a house further
    back (33 %), or an empty lot with a tree or two. Lowers front_at where the frontage is placed."""
    rng, rw = st.rng, st.rw
    k0, k1 = int(si / 0.5), int((si + width) / 0.5) + 1
    u = rng.random()
    if u < 0.6:
        placed = _add_building(st, si, width, setback, side)
        if placed:
            front_at[k0:k1] = np.minimum(front_at[k0:k1], setback)
    elif u < 0.93:
        line = rng.uniform(2.5, 4.5)
        kind = ("wall", "fence", "hedge")[int(rng.integers(0, 3))]
        if _add_boundary(st, si, width, line, side, kind):
            front_at[k0:k1] = np.minimum(front_at[k0:k1], line)
        if rng.random() < 0.8:
            _add_building(st, si + 1.0, max(width - 2.0, 6.0), line + rng.uniform(4.0, 9.0), side, "house")
    else:
        for _ in range(rng.integers(1, 3)):
            p, t, n, _ = st.at(si + rng.uniform(0, width))
            xy = p + side * n * (rw + rng.uniform(4.0, 12.0))
            if st.clear(xy[None], rw + 2.5) and st.occ.claim(xy[None] + [[-1.5, -1.5], [1.5, 1.5]]):
                _add_tree(st, xy)


def _lay_frontage(st: _Street, side: float) -> np.ndarray:
    """Parcels along one side; returns the kerb-to-frontage distance per centreline sample, so
    furniture stays in front of it."""
    rng = st.rng
    front_at = np.full(len(st.centre), 12.0)
    si = rng.uniform(0.0, 4.0)
    setback = rng.uniform(3.0, 8.0)
    while si < st.length:
        width = rng.uniform(8.0, 28.0)
        # The building line of a street drifts slowly; single plots step in or out of it.
        setback = float(np.clip(0.7 * setback + 0.3 * rng.uniform(3.0, 12.0) + rng.normal(0, 0.7), 3.0, 12.0))
        _lay_parcel(st, si, width, setback, side, front_at)
        # Alleys and driveways between plots, now and then a wider gap.
        si += width + (rng.uniform(1.5, 5.0) if rng.random() < 0.85 else rng.uniform(6.0, 14.0))
    return front_at


def _park_cars(st: _Street, side: float) -> None:
    """Parked cars along the kerb, in runs with gaps."""
    rng = st.rng
    si = rng.uniform(0, 6)
    while si < st.length:
        p, t, n, yaw = st.at(si)
        if rng.random() < 0.55:
            cxy = p + side * n * (st.rw - 1.0)
            yaw_c = yaw + rng.normal(0, 0.03)
            size = (rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9))
            fp = _footprint(cxy, size, yaw_c, step=1.0)
            if st.clear(fp, 2.2) and st.occ.claim(fp):
                z0 = st.base(fp) + 0.5  # body above the wheels
                albedo = rng.uniform(0.1, 0.8)
                st.box(cxy, size, yaw_c, z0, z0 + rng.uniform(0.6, 0.8), albedo, "car")
                cab = (size[0] * rng.uniform(0.5, 0.65), size[1] * 0.9)
                st.box(cxy - t * rng.uniform(0.0, 0.3) * size[0] * 0.2, cab, yaw_c, z0, z0 + rng.uniform(1.1, 1.5),
                       albedo * 0.7)
                st.box(cxy, (size[0] * 0.95, size[1] * 0.8), yaw_c, z0 - 0.5, z0, 0.05)
        si += rng.uniform(5.5, 7.5)


def _place_poles(st: _Street, side: float) -> None:
    """Poles (street lamps, some with signs) on the kerb; sparse ones in the open stretch."""
    rng, rw = st.rng, st.rw
    si = rng.uniform(0, 15)
    while si < st.length:
        p, t, n, yaw = st.at(si)
        xy = p + side * n * (rw + rng.uniform(0.3, 0.8))
        in_open = st.open_tree is not None and st.open_tree.query(xy)[0] < OPEN_CLEAR_M
        if st.road.query(xy)[0] > rw + 0.2:
            z0 = st.base(xy)
            top = z0 + rng.uniform(3.5, 9.0)
            st.mb.add(*cylinder_mesh(xy, rng.uniform(0.08, 0.18), z0, top), ALBEDO["pole"], "pole")
            if rng.random() < 0.4:  # lamp arm over the road
                st.box(xy - side * n * 0.8, (0.15, 1.6), yaw, top - 0.15, top, ALBEDO["pole"])
            if rng.random() < 0.35:  # a traffic sign, retro-reflective
                st.box(xy - side * n * 0.05 + t * 0.1, (0.05, 0.7), yaw, z0 + 2.0, z0 + 2.7, 0.95, "sign")
        si += rng.uniform(50.0, 70.0) if in_open else rng.uniform(12.0, 25.0)


def _plant_street_trees(st: _Street, side: float, front_at: np.ndarray) -> None:
    """Street trees, trunks 2-6 m behind the kerb, in front of the frontage."""
    rng = st.rng
    si = rng.uniform(0, 8)
    while si < st.length:
        room = min(6.0, front_at[st.index(si)] - 1.2)
        if rng.random() < 0.6 and room > 2.0:
            p, t, n, yaw = st.at(si)
            xy = p + side * n * (st.rw + rng.uniform(2.0, room))
            if st.clear(xy[None], st.rw + 1.8):
                _add_tree(st, xy)
        si += rng.uniform(7.0, 16.0)


def _add_clutter_item(st: _Street, xy: np.ndarray, t: np.ndarray, n: np.ndarray, yaw: float, side: float) -> None:
    """A bin, a row of bollards, a bench or a cabinet at xy."""
    rng = st.rng
    z0 = st.base(xy)
    what = int(rng.integers(0, 4))
    if what == 0:
        st.box(xy, (0.6, 0.7), yaw, z0, z0 + 0.3 + rng.uniform(0.8, 1.0), rng.uniform(0.1, 0.5), "bin")
    elif what == 1:
        for b in range(int(rng.integers(2, 6))):
            st.mb.add(*cylinder_mesh(xy + t * 1.5 * b, 0.1, z0, z0 + 0.3 + 0.9, sides=6), 0.6)
        st.mb.count("bollards")
    elif what == 2:
        st.box(xy, (1.8, 0.5), yaw, z0, z0 + 0.75, 0.35, "bench")
        st.box(xy + side * n * 0.25, (1.8, 0.08), yaw, z0 + 0.75, z0 + 1.2, 0.35)
    else:
        st.box(xy, (0.9, 0.45), yaw, z0, z0 + 0.3 + rng.uniform(1.0, 1.5), rng.uniform(0.3, 0.6), "cabinet")


def _place_clutter(st: _Street, side: float, front_at: np.ndarray) -> None:
    """Clutter on the sidewalk: bins, bollards, benches, cabinets."""
    rng = st.rng
    si = rng.uniform(0, 5)
    while si < st.length:
        k = st.index(si)
        p, t, n, yaw = st.at(si)
        room = min(2.2, front_at[k] - 0.6)
        xy = p + side * n * (st.rw + rng.uniform(0.4, max(room, 0.5)))
        if rng.random() < 0.5 and room > 0.5 and st.clear(xy[None], st.rw + 0.3):
            _add_clutter_item(st, xy, t, n, yaw, side)
        si += rng.uniform(5.0, 14.0)


def _add_guard_rail(st: _Street, open_mask: np.ndarray) -> None:
    """The open stretch: a guard rail on one side (posts every 4 m), nothing else near the road."""
    side = 1.0 if st.rng.random() < 0.5 else -1.0
    ks = np.nonzero(open_mask)[0]
    for k in range(ks[0], ks[-1], 8):  # 8 samples = 4 m
        p, t, n, yaw = st.at(k * 0.5)
        xy = p + side * n * (st.rw + 0.8)
        z0 = st.base(xy)
        st.box(xy, (0.12, 0.12), yaw, z0, z0 + 0.3 + 0.75, 0.5)
        st.box(xy - side * n * 0.1 + t * 2.0, (4.0, 0.06), yaw, z0 + 0.3 + 0.4, z0 + 0.3 + 0.72, 0.7)
    st.mb.count("guard_rail")


def _add_ground(mb: MeshBuilder, path: DrivePath, terrain: Terrain, config: SyntheticConfig,
                road: cKDTree, rng: np.random.Generator) -> None:
    """Heightfield over every cell within reach of the sensor, with road/sidewalk/grass albedo."""
    cell = config.ground_cell_m
    reach = config.max_range_m + 15.0
    sensor_xy = np.concatenate([path.poses[:, :2, 3], path.centerline])
    lo = np.floor((sensor_xy.min(0) - reach) / cell) * cell
    hi = np.ceil((sensor_xy.max(0) + reach) / cell) * cell
    nx, ny = int(round((hi[0] - lo[0]) / cell)) + 1, int(round((hi[1] - lo[1]) / cell)) + 1
    gx, gy = np.meshgrid(lo[0] + cell * np.arange(nx), lo[1] + cell * np.arange(ny), indexing="ij")
    verts_xy = np.stack([gx.ravel(), gy.ravel()], 1)  # vertex (i, j) -> i * ny + j
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    centres = np.stack([lo[0] + cell * (i + 0.5), lo[1] + cell * (j + 0.5)], 1)
    near = cKDTree(sensor_xy).query(centres, distance_upper_bound=reach)[0] < reach
    i, j, centres = i[near], j[near], centres[near]
    used = np.unique(np.concatenate([i * ny + j, (i + 1) * ny + j, i * ny + j + 1, (i + 1) * ny + j + 1]))
    remap = np.full(nx * ny, -1, np.int64)
    remap[used] = np.arange(len(used))
    v00, v10, v01, v11 = (remap[a * ny + b] for a, b in ((i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)))
    tris = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    # Kerbs and surface roughness: a perfectly flat plane would let ground rings pin
    # point-to-point ICP at zero motion, which real ground (grass, kerbs, camber) does not.
    vd = road.query(verts_xy[used])[0]
    rough = np.where(vd < config.road_half_width_m + 2.0, 0.015, 0.05)  # asphalt/paving, grass
    kerb = np.where(vd >= config.road_half_width_m, 0.12, 0.0)
    v = np.c_[verts_xy[used], terrain.height(verts_xy[used]) + kerb + rng.normal(0.0, 1.0, len(used)) * rough]
    d = road.query(centres)[0]
    albedo = np.where(d < config.road_half_width_m, ALBEDO["asphalt"],
                      np.where(d < config.road_half_width_m + 2.0, ALBEDO["sidewalk"], ALBEDO["grass"]))
    albedo = albedo * rng.uniform(0.85, 1.15, len(albedo))
    mb.add(v, tris, np.concatenate([albedo, albedo]))


def build_town(path: DrivePath, terrain: Terrain, config: SyntheticConfig, rng: np.random.Generator) -> Scene:
    """Ground heightfield and a street laid out along the centreline, on both sides (see the module
    docstring); every object drawn from rng."""
    st = _Street.along(path, terrain, config, rng)
    for side in (1.0, -1.0):
        front_at = _lay_frontage(st, side)
        _park_cars(st, side)
        _place_poles(st, side)
        _plant_street_trees(st, side, front_at)
        _place_clutter(st, side, front_at)
    if st.open_tree is not None:
        _add_guard_rail(st, path.open_mask)
    _add_ground(st.mb, path, terrain, config, st.road, rng)
    return st.mb.build()
