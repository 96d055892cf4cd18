"""Procedural synthetic town, ray cast with a Velodyne HDL-64E model, cached in KITTI layout.

The sequence is a pure function of (name, config, path_from): a seed drives three independent
random streams (trajectory, scene, sensor), so changing the sensor does not move the town.
The cache is written as a KITTI odometry sequence so every tool reads it like KITTI:

    ROOT/sequences/NAME/velodyne/000000.bin ...   float32 x, y, z, reflectance
                                                  (.ply with intensity and a per-point time t [s]
                                                  when sweep_distortion is on)
    ROOT/sequences/NAME/calib.txt                 P0-P3 and Tr (KITTI 00-02 numbers)
    ROOT/sequences/NAME/times.txt                 1 / rate_hz spacing
    ROOT/sequences/NAME/synthetic.json            manifest, written last (no manifest = stale)
    ROOT/poses/NAME.txt                           ground truth, KITTI camera frame

World ("town") frame: z up; LiDAR frame: x forward, y left, z up.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import BaseModel
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from odom.errors import DatasetError
from odom.trajectory import camera_to_lidar, invert, lidar_to_camera, read_kitti_poses, se3_power

GENERATOR_VERSION = 2  # 2: dense street frontage, road-like terrain, shorter open stretch
MANIFEST_NAME = "synthetic.json"
BEHIND_START_M = 40.0  # street laid out behind the start of an open drive

# Genuine KITTI calibration of sequences 00-02 (velodyne -> cam0 and the four projections).
KITTI_00_02_CALIB: dict[str, list[float]] = {
    "P0": [7.188560e02, 0.0, 6.071928e02, 0.0, 0.0, 7.188560e02, 1.852157e02, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P1": [7.188560e02, 0.0, 6.071928e02, -3.861448e02, 0.0, 7.188560e02, 1.852157e02, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P2": [7.188560e02, 0.0, 6.071928e02, 4.538225e01, 0.0, 7.188560e02, 1.852157e02, -1.130887e-01,
           0.0, 0.0, 1.0, 3.779761e-03],
    "P3": [7.188560e02, 0.0, 6.071928e02, -3.372877e02, 0.0, 7.188560e02, 1.852157e02, 2.369057e00,
           0.0, 0.0, 1.0, 4.915215e-03],
    "Tr": [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
           -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
           9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
}


# Tr (velodyne -> cam0) of KITTI odometry sequences 04-10 (shared data README); 00-02 use the one above.
KITTI_04_10_TR: list[float] = [
    -1.857739385241e-03, -9.999659513510e-01, -8.039975204516e-03, -4.784029760483e-03,
    -6.481465826011e-03, 8.051860151134e-03, -9.999466081774e-01, -7.337429464231e-02,
    9.999773098287e-01, -1.805528627661e-03, -6.496203536139e-03, -3.339968064433e-01,
]


def path_tr_values(path: Path, config: "SyntheticConfig") -> list[float] | None:
    """Tr to read a KITTI poses file with: config.path_tr, else by the file's sequence number.

    A wrong Tr tilts the whole path (a fraction of a degree climbs tens of metres over 08's 3 km),
    so 04.txt-10.txt get the 04-10 calibration; other names get 00-02's.
    """
    if config.path_tr is not None:
        return config.path_tr
    return KITTI_04_10_TR if Path(path).stem in {f"{i:02d}" for i in range(4, 11)} else None


def kitti_tr(values: list[float] | None = None) -> np.ndarray:
    """(4, 4) T_cam0_velo from 12 row-major values (default: KITTI 00-02)."""
    Tr = np.eye(4)
    Tr[:3, :4] = np.asarray(values if values is not None else KITTI_00_02_CALIB["Tr"], float).reshape(3, 4)
    return Tr


class SyntheticConfig(BaseModel):
    seed: int | None = None  # None -> zlib.crc32(name)
    length_m: float = 1000.0
    speed_min_mps: float = 5.0
    speed_max_mps: float = 15.0
    rate_hz: float = 10.0
    beams: int = 64
    fov_up_deg: float = 2.0
    fov_down_deg: float = -24.8
    azimuth_steps: int = 2000
    max_range_m: float = 120.0
    range_noise_m: float = 0.02
    dropout: float = 0.03
    revisit: bool = True
    max_frames: int | None = None
    # Additions.
    sensor_height_m: float = 1.73
    lateral_accel_mps2: float = 2.5  # speed is capped in turns by v^2 * curvature <= this
    revisit_extra_frac: float = 0.15  # after one lap, drive this fraction of the lap again
    corner_length_m: float = 50.0  # arc length of one 90 deg corner of the circuit
    terrain_amplitude_m: float = 0.6  # per sinusoid; wavelengths 300-700 m -> grades of ~1-2 %
    road_half_width_m: float = 4.5
    open_stretch_m: float = 70.0  # degenerate stretch (guard rail, sparse poles, open field); 0 disables
    open_stretch_at: float = 0.45  # where it starts, as a fraction of the laid-out path
    path_tr: list[float] | None = None  # 12 values of Tr for path_from; None -> by its name (04-10.txt: 04-10, else 00-02)
    ground_cell_m: float = 1.0
    # A spinning sensor on a moving car: each azimuth column is cast from the pose at its time in the
    # sweep, which ends at the frame's pose (the instant kiss-icp deskews to), and the scans carry each
    # point's time. Off: every ray leaves the frame's pose (a scan already motion-corrected).
    sweep_distortion: bool = False
    threads: int = 0  # ray casting threads (0 = all); not part of the cache key


# ----------------------------------------------------------------------------- trajectory


@dataclass
class DrivePath:
    """The driven path and the centreline the town is laid out along."""

    poses: np.ndarray  # (F, 4, 4) T_town_lidar
    centerline: np.ndarray  # (M, 2) xy samples of the road centreline, ~0.5 m apart
    open_mask: np.ndarray  # (M,) bool, centreline samples in the degenerate stretch
    speeds: np.ndarray | None = None  # (F,) m/s, None for path_from


@dataclass
class Terrain:
    """Ground height h(x, y) = offset + sum_k a_k sin(w_k . xy + phi_k), or a path-following surface."""

    amps: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,)
    waves: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (K, 2) rad/m
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,)
    # Path-following ground (path_from): heights at samples, blended by Gaussian weights.
    anchor_xy: np.ndarray | None = None  # (S, 2)
    anchor_z: np.ndarray | None = None  # (S,)
    blend_m: float = 5.0

    def height(self, xy: np.ndarray) -> np.ndarray:
        """(N,) ground height at (N, 2) points."""
        xy = np.atleast_2d(xy)
        if self.anchor_xy is not None:
            tree = cKDTree(self.anchor_xy)
            k = min(32, len(self.anchor_xy))
            d, idx = tree.query(xy, k=k)
            d, idx = d.reshape(len(xy), k), idx.reshape(len(xy), k)
            # Relative to the nearest anchor: far from the road the ground keeps its height.
            w = np.exp(-0.5 * ((d - d[:, :1]) / self.blend_m) ** 2)
            return (w * self.anchor_z[idx]).sum(1) / w.sum(1)
        arg = xy @ self.waves.T + self.phases  # (N, K)
        return (np.sin(arg) * self.amps).sum(axis=1) - (np.sin(self.phases) * self.amps).sum()

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) dh/dx, dh/dy."""
        xy = np.atleast_2d(xy)
        if self.anchor_xy is not None:
            e = 1.0
            gx = self.height(xy + [e, 0]) - self.height(xy - [e, 0])
            gy = self.height(xy + [0, e]) - self.height(xy - [0, e])
            return np.stack([gx, gy], 1) / (2 * e)
        arg = xy @ self.waves.T + self.phases
        return (np.cos(arg) * self.amps) @ self.waves


def random_terrain(config: SyntheticConfig, rng: np.random.Generator) -> Terrain:
    k = 3
    wavelength = rng.uniform(300.0, 700.0, k)
    direction = rng.uniform(0, 2 * np.pi, k)
    waves = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(direction), np.sin(direction)], 1)
    amps = config.terrain_amplitude_m * rng.uniform(0.5, 1.0, k)
    return Terrain(amps=amps, waves=waves, phases=rng.uniform(0, 2 * np.pi, k))


def _raised_cosine_turn(length: float, angle: float, ds: float) -> np.ndarray:
    """Curvature samples of a turn by `angle` over `length` with zero curvature at both ends."""
    n = max(int(round(length / ds)), 2)
    u = (np.arange(n) + 0.5) / n
    return angle / length * (1 - np.cos(2 * np.pi * u))


def _curvature_profile(config: SyntheticConfig, rng: np.random.Generator, ds: float) -> tuple[np.ndarray, float]:
    """Curvature per arc-length sample of the drive, and the length of the laid-out part (one lap)."""
    L = config.length_m
    lap = L / (1 + config.revisit_extra_frac)
    corner = min(config.corner_length_m, lap / 12)
    if config.revisit and lap >= 8 * corner and corner >= 25.0:
        # Rounded rectangle: sides a, b, a, b and four equal left corners close exactly.
        straight = lap - 4 * corner
        ratio = rng.uniform(1.5, 2.5)
        a = straight / 2 * ratio / (1 + ratio)
        b = straight / 2 - a
        turn = _raised_cosine_turn(corner, np.pi / 2, ds)
        parts = [np.zeros(int(round(a / 2 / ds)))]
        for side in (b, a, b):
            parts += [turn, np.zeros(int(round(side / ds)))]
        parts += [turn, np.zeros(int(round(a / 2 / ds)))]
        kappa_lap = np.concatenate(parts)
        reps = int(np.ceil(L / lap)) + 1
        kappa = np.tile(kappa_lap, reps)[: int(round(L / ds)) + 1]
        return kappa, len(kappa_lap) * ds
    # Open drive: straights and gentle turns; the first 60 m are straight.
    parts = [np.zeros(int(round(min(60.0, L / 2) / ds)))]
    total = len(parts[0]) * ds
    while total < L:
        straight = rng.uniform(40.0, 150.0)
        turn_len = rng.uniform(40.0, 70.0)
        angle = rng.choice([-1.0, 1.0]) * rng.uniform(np.pi / 6, np.pi / 2)
        parts += [_raised_cosine_turn(turn_len, angle, ds), np.zeros(int(round(straight / ds)))]
        total += turn_len + straight
    kappa = np.concatenate(parts)[: int(round(L / ds)) + 1]
    return kappa, len(kappa) * ds


def _speed_profile(config: SyntheticConfig, rng: np.random.Generator, kappa: np.ndarray, ds: float) -> np.ndarray:
    """Smooth speed per arc-length sample in [speed_min, speed_max], slowing down in turns."""
    s = np.arange(len(kappa)) * ds
    vmin, vmax = config.speed_min_mps, config.speed_max_mps
    wave = np.zeros_like(s)
    for _ in range(3):
        wave += np.sin(2 * np.pi * s / rng.uniform(150.0, 500.0) + rng.uniform(0, 2 * np.pi))
    target = vmin + (vmax - vmin) * (0.75 + 0.3 * wave / 3)
    # Pull away from the start at speed_min, reaching cruising speed over ~80 m.
    ramp = np.clip(s / 80.0, 0.0, 1.0)
    target = vmin + (target - vmin) * ramp * ramp * (3 - 2 * ramp)
    corner_cap = np.sqrt(config.lateral_accel_mps2 / np.maximum(np.abs(kappa), 1e-9))
    # Brake ahead of / accelerate after turns: take the running minimum over +-20 m, then smooth.
    win = max(int(20.0 / ds), 1)
    padded = np.pad(corner_cap, win, mode="edge")
    cap = np.lib.stride_tricks.sliding_window_view(padded, 2 * win + 1).min(axis=1)
    v = gaussian_filter1d(np.minimum(target, cap), sigma=10.0 / ds, mode="nearest")
    return np.clip(v, vmin, vmax)


def _poses_on_terrain(xy: np.ndarray, heading: np.ndarray, terrain: Terrain, height: float) -> np.ndarray:
    """(F, 4, 4) sensor poses at xy with yaw=heading, pitch/roll following the terrain normal."""
    grad = terrain.gradient(xy)  # (F, 2)
    up = np.stack([-grad[:, 0], -grad[:, 1], np.ones(len(xy))], 1)
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    fwd = np.stack([np.cos(heading), np.sin(heading), np.zeros(len(xy))], 1)
    fwd -= (fwd * up).sum(1, keepdims=True) * up
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    left = np.cross(up, fwd)
    poses = np.tile(np.eye(4), (len(xy), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = fwd, left, up
    poses[:, :2, 3] = xy
    poses[:, 2, 3] = terrain.height(xy) + height  # vertical offset, as a sensor mount on a level car
    return poses


def _open_mask(s: np.ndarray, layout_len: float, config: SyntheticConfig) -> np.ndarray:
    start = config.open_stretch_at * layout_len
    if config.open_stretch_m <= 0 or start < 100.0:  # keep the first ~40 frames structured
        return np.zeros(len(s), bool)
    return (s >= start) & (s < start + config.open_stretch_m)


def generate_path(config: SyntheticConfig, rng: np.random.Generator, terrain: Terrain) -> DrivePath:
    """Procedural drive: curvature and speed profiles integrated over arc length, sampled at rate_hz."""
    ds = 0.25
    kappa, layout_len = _curvature_profile(config, rng, ds)
    speed_s = _speed_profile(config, rng, kappa, ds)
    heading_s = np.concatenate([[0.0], np.cumsum(kappa[:-1] * ds)])
    # Midpoint rule for position, so closed circuits close to within millimetres.
    mid = heading_s + 0.5 * kappa * ds
    xy_s = np.concatenate([[[0.0, 0.0]], np.cumsum(ds * np.stack([np.cos(mid), np.sin(mid)], 1), 0)[:-1]])
    s = np.arange(len(kappa)) * ds
    # Time along the path: t(s) = integral ds / v(s); frames at t = i / rate.
    t_s = np.concatenate([[0.0], np.cumsum(ds / (0.5 * (speed_s[1:] + speed_s[:-1])))])
    n_frames = int(np.floor(t_s[-1] * config.rate_hz)) + 1
    if config.max_frames is not None:
        n_frames = min(n_frames, config.max_frames)
    t_f = np.arange(n_frames) / config.rate_hz
    s_f = np.interp(t_f, t_s, s)
    xy_f = np.stack([np.interp(s_f, s, xy_s[:, 0]), np.interp(s_f, s, xy_s[:, 1])], 1)
    heading_f = np.interp(s_f, s, heading_s)
    poses = _poses_on_terrain(xy_f, heading_f, terrain, config.sensor_height_m)
    lay = s < layout_len
    centre = xy_s[lay][::2]
    open_mask = _open_mask(s[lay][::2], layout_len, config)
    if np.linalg.norm(centre[-1] - centre[0]) > 5.0:
        # An open drive starts mid-street: the street runs on behind the start (heading 0 = +x).
        back = np.stack([-0.5 * np.arange(int(BEHIND_START_M / 0.5), 0, -1), np.zeros(int(BEHIND_START_M / 0.5))], 1)
        centre = np.concatenate([back, centre])
        open_mask = np.concatenate([np.zeros(len(back), bool), open_mask])
    return DrivePath(poses, centre, open_mask, np.interp(s_f, s, speed_s))


def generate_trajectory(config: SyntheticConfig, rng: np.random.Generator) -> np.ndarray:
    """(F, 4, 4) T_town_lidar of the procedural drive (terrain drawn from rng first)."""
    terrain = random_terrain(config, rng)
    return generate_path(config, rng, terrain).poses


def path_from_poses(path: Path, config: SyntheticConfig) -> tuple[DrivePath, Terrain]:
    """Drive along a KITTI camera-frame poses file; the ground follows the path."""
    try:
        cam = read_kitti_poses(path)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read poses ({exc})") from exc
    if config.max_frames is not None:
        cam = cam[: config.max_frames]
    if len(cam) < 2:
        raise DatasetError(f"{path}: need at least 2 poses, got {len(cam)}")
    lidar = camera_to_lidar(cam, kitti_tr(path_tr_values(path, config)))
    poses = invert(lidar[0]) @ lidar  # town frame = first scan
    ground = poses[:, :3, 3] - config.sensor_height_m * poses[:, :3, 2]
    terrain = Terrain(anchor_xy=ground[:, :2].copy(), anchor_z=ground[:, 2].copy())
    # Centreline: the driven xy resampled every 0.5 m (drops stops).
    xy = poses[:, :2, 3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-6])
    s_c = np.arange(0.0, s[-1] + 1e-9, 0.5)
    centre = np.stack([np.interp(s_c, s[keep], xy[keep, 0]), np.interp(s_c, s[keep], xy[keep, 1])], 1)
    return DrivePath(poses, centre, _open_mask(s_c, s[-1], config)), terrain


# ----------------------------------------------------------------------------- scene

ALBEDO = {"asphalt": 0.18, "sidewalk": 0.32, "grass": 0.42, "pole": 0.65, "trunk": 0.25, "crown": 0.45}


@dataclass
class Scene:
    """One triangle soup with a per-triangle albedo, in the town frame."""

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int64
    albedo: np.ndarray  # (T,) float32
    counts: dict[str, int] = field(default_factory=dict)  # objects per kind


class _MeshBuilder:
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


_SPHERE = _unit_sphere()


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


# Objects (other than the guard rail and the sparse poles) stay this far from the open stretch.
OPEN_CLEAR_M = 12.0


def build_town(path: DrivePath, terrain: Terrain, config: SyntheticConfig, rng: np.random.Generator) -> Scene:
    """Ground heightfield and a street laid out along the centreline, on both sides.

    Parcels walk the frontage: buildings 3-12 m behind the kerb (alleys between them), or a
    wall, fence or hedge with a house behind; then parked cars, poles, signs, street trees
    and clutter. Structure is what pins point-to-point ICP along the road, as in a real
    town; the open stretch keeps only a guard rail and sparse poles.
    """
    mb = _MeshBuilder()
    centre = path.centerline
    road = cKDTree(centre)
    open_pts = centre[path.open_mask]
    open_tree = cKDTree(open_pts) if len(open_pts) else None
    occ = _Occupancy()
    rw = config.road_half_width_m

    def clear(pts: np.ndarray, min_dist: float, open_dist: float = OPEN_CLEAR_M) -> bool:
        if road.query(pts)[0].min() < min_dist:
            return False
        return open_tree is None or open_tree.query(pts)[0].min() >= open_dist

    # Frames along the centreline: position, tangent and left normal every 0.5 m.
    tangent = np.gradient(centre, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    s = np.arange(len(centre)) * 0.5
    length = s[-1]

    def at(si: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        k = int(np.clip(si / 0.5, 0, len(centre) - 1))
        return centre[k], tangent[k], normal[k], float(np.arctan2(tangent[k, 1], tangent[k, 0]))

    def base(pts: np.ndarray) -> float:
        return float(terrain.height(np.atleast_2d(pts)).min()) - 0.3

    def box(cxy: np.ndarray, size: tuple[float, float], yaw: float, z0: float, z1: float,
            albedo: float, kind: str | None = None) -> None:
        mb.add(*box_mesh(cxy, size, yaw, z0, z1), albedo, kind)

    def add_tree(xy: np.ndarray) -> None:
        trunk_h = rng.uniform(1.8, 3.0)
        r = rng.uniform(1.5, 3.0)
        z0 = base(xy)
        mb.add(*cylinder_mesh(xy, rng.uniform(0.15, 0.3), z0, z0 + trunk_h + 0.5 * r, sides=6), ALBEDO["trunk"], "tree")
        sv, st = _SPHERE
        v = sv * [r, r, r * rng.uniform(0.8, 1.3)] + [*xy, z0 + trunk_h + r]
        mb.add(v, st, ALBEDO["crown"] * rng.uniform(0.8, 1.2))

    def add_building(si: float, width: float, setback: float, side: float, kind: str = "building") -> bool:
        """Block of `width` along the road, its facade `setback` m behind the kerb; True if placed."""
        p, t, n, yaw = at(si + width / 2)
        depth = rng.uniform(8.0, 18.0)
        front = rw + setback
        cxy = p + side * n * (front + depth / 2)
        fp = _footprint(cxy, (width, depth), yaw)
        if not (clear(fp, rw + 2.5) and occ.claim(fp)):
            return False
        z0 = base(fp)
        height = rng.uniform(4.0, 9.0) if kind == "house" else rng.uniform(5.0, 22.0)
        facade = rng.uniform(0.25, 0.6)
        box(cxy, (width, depth), yaw, z0, z0 + height, facade, kind)
        # The scanner sees facades only up to ~2-3 m (2 deg up-FOV): the ground floor carries
        # the detail that pins motion along the wall (pilasters, bays, porches, steps).
        pw, step = rng.uniform(0.3, 0.8), rng.uniform(2.0, 5.0)
        for u in np.arange(-width / 2 + pw / 2, width / 2 - pw / 2 + 1e-6, step):
            pd = rng.uniform(0.2, 0.5)
            box(p + t * u + side * n * (front - pd / 2 + 0.05), (pw, pd), yaw, z0, z0 + height, facade * 0.8)
        for _ in range(rng.integers(1, 4)):
            bw, bd = rng.uniform(1.5, 5.0), rng.uniform(0.5, min(2.0, setback - 1.0))
            bxy = p + t * rng.uniform(-(width - bw) / 2, (width - bw) / 2) + side * n * (front - bd / 2 + 0.05)
            if clear(_footprint(bxy, (bw, bd), yaw, step=1.0), rw + 1.5):
                box(bxy, (bw, bd), yaw, z0, z0 + rng.uniform(0.6, min(4.0, height)), facade * rng.uniform(0.7, 1.3))
        if rng.random() < 0.4:  # an L-shaped wing behind, of another height
            wing = (rng.uniform(4.0, width * 0.7), rng.uniform(5.0, 12.0))
            wxy = cxy + t * rng.uniform(-1, 1) * (width - wing[0]) / 2 + side * n * (depth + wing[1]) / 2
            wfp = _footprint(wxy, wing, yaw)
            if clear(wfp, rw + 2.5) and occ.claim(wfp):
                box(wxy, wing, yaw, base(wfp), z0 + rng.uniform(3.0, 15.0), rng.uniform(0.25, 0.6))
        return True

    def add_boundary(si: float, width: float, setback: float, side: float, kind: str) -> bool:
        """Wall, fence or hedge along the property line `setback` m behind the kerb."""
        p, t, n, yaw = at(si + width / 2)
        line = p + side * n * (rw + setback)
        fp = _footprint(line, (width, 1.0), yaw, step=1.0)
        if not (clear(fp, rw + 1.5) and occ.claim(fp)):
            return False
        z0 = base(fp)
        albedo = rng.uniform(0.25, 0.6)
        gate = rng.uniform(-width / 2, width / 2) if rng.random() < 0.5 else None
        if kind == "hedge":  # irregular clipped segments
            u = -width / 2
            while u < width / 2:
                seg = min(rng.uniform(1.0, 2.5), width / 2 - u)
                d = rng.uniform(0.6, 1.3)
                box(line + t * (u + seg / 2), (seg, d), yaw, z0, z0 + 0.3 + rng.uniform(0.8, 1.8),
                    ALBEDO["grass"] * rng.uniform(0.8, 1.2))
                u += seg
            mb.counts["hedge"] = mb.counts.get("hedge", 0) + 1
            return True
        height = rng.uniform(1.0, 2.2) if kind == "wall" else rng.uniform(1.1, 1.8)
        thick = 0.3 if kind == "wall" else 0.05
        bounds = [(-width / 2, width / 2)]
        if gate is not None:  # a gate or driveway through it
            g = rng.uniform(1.2, 3.5)
            bounds = [(-width / 2, gate - g / 2), (gate + g / 2, width / 2)]
        for a, b in bounds:
            if b - a > 0.3:
                box(line + t * (a + b) / 2, (b - a, thick), yaw, z0, z0 + 0.3 + height, albedo)
            # Pillars (walls) or posts (fences), every few metres.
            size = (0.45, 0.45) if kind == "wall" else (0.1, 0.1)
            for u in np.arange(a, b + 1e-6, rng.uniform(2.0, 4.5) if kind == "wall" else 2.5):
                box(line + t * u, size, yaw, z0, z0 + 0.3 + height + (0.15 if kind == "wall" else 0.05), albedo * 0.9)
        mb.counts[kind] = mb.counts.get(kind, 0) + 1
        return True

    for side in (1.0, -1.0):
        # Kerb-to-frontage distance per centreline sample, so furniture stays in front of it.
        front_at = np.full(len(centre), 12.0)
        si = rng.uniform(0.0, 4.0)
        setback = rng.uniform(3.0, 8.0)
        while si < length:
            width = rng.uniform(8.0, 28.0)
            # The building line of a street drifts slowly; single plots step in or out of it.
            setback = float(np.clip(0.7 * setback + 0.3 * rng.uniform(3.0, 12.0) + rng.normal(0, 0.7), 3.0, 12.0))
            k0, k1 = int(si / 0.5), int((si + width) / 0.5) + 1
            u = rng.random()
            if u < 0.6:
                placed = add_building(si, width, setback, side)
                if placed:
                    front_at[k0:k1] = np.minimum(front_at[k0:k1], setback)
            elif u < 0.93:  # a garden behind a wall, fence or hedge, a house further back
                line = rng.uniform(2.5, 4.5)
                kind = ("wall", "fence", "hedge")[int(rng.integers(0, 3))]
                if add_boundary(si, width, line, side, kind):
                    front_at[k0:k1] = np.minimum(front_at[k0:k1], line)
                if rng.random() < 0.8:
                    add_building(si + 1.0, max(width - 2.0, 6.0), line + rng.uniform(4.0, 9.0), side, "house")
            else:  # an empty lot with a tree or two
                for _ in range(rng.integers(1, 3)):
                    p, t, n, _ = at(si + rng.uniform(0, width))
                    xy = p + side * n * (rw + rng.uniform(4.0, 12.0))
                    if clear(xy[None], rw + 2.5) and occ.claim(xy[None] + [[-1.5, -1.5], [1.5, 1.5]]):
                        add_tree(xy)
            # Alleys and driveways between plots, now and then a wider gap.
            si += width + (rng.uniform(1.5, 5.0) if rng.random() < 0.85 else rng.uniform(6.0, 14.0))

        # Parked cars along the kerb, in runs with gaps.
        si = rng.uniform(0, 6)
        while si < length:
            p, t, n, yaw = at(si)
            if rng.random() < 0.55:
                cxy = p + side * n * (rw - 1.0)
                yaw_c = yaw + rng.normal(0, 0.03)
                size = (rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9))
                fp = _footprint(cxy, size, yaw_c, step=1.0)
                if clear(fp, 2.2) and occ.claim(fp):
                    z0 = base(fp) + 0.5  # body above the wheels
                    albedo = rng.uniform(0.1, 0.8)
                    box(cxy, size, yaw_c, z0, z0 + rng.uniform(0.6, 0.8), albedo, "car")
                    cab = (size[0] * rng.uniform(0.5, 0.65), size[1] * 0.9)
                    box(cxy - t * rng.uniform(0.0, 0.3) * size[0] * 0.2, cab, yaw_c, z0, z0 + rng.uniform(1.1, 1.5), albedo * 0.7)
                    box(cxy, (size[0] * 0.95, size[1] * 0.8), yaw_c, z0 - 0.5, z0, 0.05)
            si += rng.uniform(5.5, 7.5)

        # Poles (street lamps, some with signs) on the kerb; sparse ones in the open stretch.
        si = rng.uniform(0, 15)
        while si < length:
            p, t, n, yaw = at(si)
            xy = p + side * n * (rw + rng.uniform(0.3, 0.8))
            in_open = open_tree is not None and open_tree.query(xy)[0] < OPEN_CLEAR_M
            if road.query(xy)[0] > rw + 0.2:
                z0 = base(xy)
                top = z0 + rng.uniform(3.5, 9.0)
                mb.add(*cylinder_mesh(xy, rng.uniform(0.08, 0.18), z0, top), ALBEDO["pole"], "pole")
                if rng.random() < 0.4:  # lamp arm over the road
                    box(xy - side * n * 0.8, (0.15, 1.6), yaw, top - 0.15, top, ALBEDO["pole"])
                if rng.random() < 0.35:  # a traffic sign, retro-reflective
                    box(xy - side * n * 0.05 + t * 0.1, (0.05, 0.7), yaw, z0 + 2.0, z0 + 2.7, 0.95, "sign")
            si += rng.uniform(50.0, 70.0) if in_open else rng.uniform(12.0, 25.0)

        # Street trees, trunks 2-6 m behind the kerb, in front of the frontage.
        si = rng.uniform(0, 8)
        while si < length:
            k = int(np.clip(si / 0.5, 0, len(centre) - 1))
            room = min(6.0, front_at[k] - 1.2)
            if rng.random() < 0.6 and room > 2.0:
                p, t, n, yaw = at(si)
                xy = p + side * n * (rw + rng.uniform(2.0, room))
                if clear(xy[None], rw + 1.8):
                    add_tree(xy)
            si += rng.uniform(7.0, 16.0)

        # Clutter on the sidewalk: bins, bollards, benches, cabinets.
        si = rng.uniform(0, 5)
        while si < length:
            k = int(np.clip(si / 0.5, 0, len(centre) - 1))
            p, t, n, yaw = at(si)
            room = min(2.2, front_at[k] - 0.6)
            xy = p + side * n * (rw + rng.uniform(0.4, max(room, 0.5)))
            if rng.random() < 0.5 and room > 0.5 and clear(xy[None], rw + 0.3):
                z0 = base(xy)
                what = int(rng.integers(0, 4))
                if what == 0:
                    box(xy, (0.6, 0.7), yaw, z0, z0 + 0.3 + rng.uniform(0.8, 1.0), rng.uniform(0.1, 0.5), "bin")
                elif what == 1:
                    for b in range(int(rng.integers(2, 6))):
                        mb.add(*cylinder_mesh(xy + t * 1.5 * b, 0.1, z0, z0 + 0.3 + 0.9, sides=6), 0.6)
                    mb.counts["bollards"] = mb.counts.get("bollards", 0) + 1
                elif what == 2:
                    box(xy, (1.8, 0.5), yaw, z0, z0 + 0.75, 0.35, "bench")
                    box(xy + side * n * 0.25, (1.8, 0.08), yaw, z0 + 0.75, z0 + 1.2, 0.35)
                else:
                    box(xy, (0.9, 0.45), yaw, z0, z0 + 0.3 + rng.uniform(1.0, 1.5), rng.uniform(0.3, 0.6), "cabinet")
            si += rng.uniform(5.0, 14.0)

    # Open stretch: a guard rail on one side (posts every 4 m), nothing else near the road.
    if open_tree is not None:
        side = 1.0 if rng.random() < 0.5 else -1.0
        ks = np.nonzero(path.open_mask)[0]
        for k in range(ks[0], ks[-1], 8):  # 8 samples = 4 m
            p, t, n, yaw = at(k * 0.5)
            xy = p + side * n * (rw + 0.8)
            z0 = base(xy)
            box(xy, (0.12, 0.12), yaw, z0, z0 + 0.3 + 0.75, 0.5)
            box(xy - side * n * 0.1 + t * 2.0, (4.0, 0.06), yaw, z0 + 0.3 + 0.4, z0 + 0.3 + 0.72, 0.7)
        mb.counts["guard_rail"] = 1

    _add_ground(mb, path, terrain, config, road, rng)
    return mb.build()


def _add_ground(mb: _MeshBuilder, path: DrivePath, terrain: Terrain, config: SyntheticConfig,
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


# ----------------------------------------------------------------------------- sensor


def beam_elevations_deg(config: SyntheticConfig) -> np.ndarray:
    """(beams,) elevation of each laser, top to bottom, evenly spaced over the vertical FOV."""
    return np.linspace(config.fov_up_deg, config.fov_down_deg, config.beams)


class LidarSimulator:
    """HDL-64E-like spinning LiDAR ray cast into a Scene."""

    def __init__(self, scene: Scene, config: SyntheticConfig) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.config = config
        self.albedo = scene.albedo
        # Cast in a frame centred on the scene so float32 keeps sub-millimetre precision.
        self.offset = scene.vertices.mean(0)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor((scene.vertices - self.offset).astype(np.float32)),
                                 o3d.core.Tensor(scene.triangles.astype(np.uint32)))
        elev = np.radians(beam_elevations_deg(config))
        self._cos_el, self._sin_el = np.cos(elev), np.sin(elev)

    def scan(self, T_town_lidar: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(N, 4) float32 x, y, z, reflectance in the LiDAR frame, every ray from one pose."""
        return self._cast(lambda az: T_town_lidar, rng)[0]

    def sweep(self, T_start: np.ndarray, T_end: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One rotation while the sensor moves from T_start to T_end (constant twist): (N, 4) float32
        x, y, z, reflectance, each point in the sensor frame at its own time, and (N,) that time as a
        fraction of the sweep in [0, 1) (the azimuth over a full turn)."""
        delta = invert(T_start) @ T_end

        def poses(az: np.ndarray) -> np.ndarray:
            return np.stack([T_start @ se3_power(delta, a) for a in az / (2 * np.pi)])

        return self._cast(poses, rng)

    def _cast(self, poses: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Ray cast one turn, each azimuth column from poses(az): (A, 4, 4), or one (4, 4) for all;
        returns the points and each one's azimuth fraction of the turn."""
        cfg = self.config
        az = (np.arange(cfg.azimuth_steps) + rng.random()) * (2 * np.pi / cfg.azimuth_steps)  # (A,)
        dirs = np.stack([self._cos_el[:, None] * np.cos(az)[None], self._cos_el[:, None] * np.sin(az)[None],
                         np.broadcast_to(self._sin_el[:, None], (cfg.beams, cfg.azimuth_steps))], -1).reshape(-1, 3)
        T = poses(az)
        frac = np.tile(az / (2 * np.pi), cfg.beams)  # (B*A,) rays are ordered beam-major, column-minor
        rays = np.empty((len(dirs), 6), np.float32)
        if T.ndim == 2:  # one pose
            rays[:, :3] = T[:3, 3] - self.offset
            rays[:, 3:] = dirs @ T[:3, :3].T
        else:  # (A, 4, 4), one per column
            rays[:, :3] = np.tile(T[:, :3, 3], (cfg.beams, 1)) - self.offset
            rays[:, 3:] = np.einsum("nij,nj->ni", np.tile(T[:, :3, :3], (cfg.beams, 1, 1)), dirs)
        hit = self.scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=cfg.threads)
        rng_m = hit["t_hit"].numpy().astype(np.float64)
        prim = hit["primitive_ids"].numpy()
        normals = hit["primitive_normals"].numpy()
        keep = np.isfinite(rng_m) & (rng_m <= cfg.max_range_m)
        keep &= rng.random(len(keep)) >= cfg.dropout
        rng_m, prim, normals, d_local, d_world = rng_m[keep], prim[keep], normals[keep], dirs[keep], rays[keep, 3:]
        noisy = rng_m + rng.normal(0.0, cfg.range_noise_m, len(rng_m))
        ok = (noisy > 0.5) & (noisy <= cfg.max_range_m)
        cos_inc = np.abs((normals * d_world).sum(1))
        refl = self.albedo[prim] * (0.25 + 0.75 * cos_inc) * np.exp(-rng_m / 400.0)
        refl = np.clip(refl + rng.normal(0.0, 0.01, len(refl)), 0.0, 1.0)
        out = np.empty((int(ok.sum()), 4), np.float32)
        out[:, :3] = d_local[ok] * noisy[ok, None]
        out[:, 3] = refl[ok]
        return out, frac[keep][ok]



# ----------------------------------------------------------------------------- cache


def _write_timed_ply(path: Path, scan: np.ndarray, times_s: np.ndarray) -> None:
    """A scan with intensity and a per-point time field t [s] (odom.datasets.scan_io reads it)."""
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(scan[:, :3])))
    pcd.point["intensity"] = o3d.core.Tensor(np.ascontiguousarray(scan[:, 3:4]))
    pcd.point["t"] = o3d.core.Tensor(times_s.astype(np.float32)[:, None])
    if not o3d.t.io.write_point_cloud(str(path), pcd):
        raise DatasetError(f"{path}: cannot write the synthetic scan")


def derive_seed(name: str, config: SyntheticConfig) -> int:
    return config.seed if config.seed is not None else zlib.crc32(name.encode())


def _streams(name: str, config: SyntheticConfig) -> list[np.random.Generator]:
    """Independent trajectory, scene and sensor random streams."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(derive_seed(name, config)).spawn(3)]


def plan_drive(name: str, config: SyntheticConfig, path_from: Path | None = None) -> tuple[DrivePath, Terrain]:
    """The drive and terrain that ensure_synthetic(root, name, config, path_from) uses."""
    if path_from is not None:
        return path_from_poses(Path(path_from), config)
    rng = _streams(name, config)[0]
    terrain = random_terrain(config, rng)
    return generate_path(config, rng, terrain), terrain


def manifest_path(root: Path, name: str) -> Path:
    return Path(root) / "sequences" / name / MANIFEST_NAME


def _manifest(name: str, config: SyntheticConfig, path_from: Path | None) -> dict:
    src = None
    if path_from is not None:
        try:
            digest = hashlib.sha1(Path(path_from).read_bytes()).hexdigest()
        except OSError as exc:
            raise DatasetError(f"{path_from}: cannot read path_from ({exc})") from exc
        # By content, not by path: ../x/08.txt and /abs/x/08.txt are the same drive (the name
        # only matters through Tr, which is listed).
        src = {"sha1": digest, "tr": path_tr_values(Path(path_from), config)}
    # sweep_distortion enters the key only when on, so caches written before the option stay valid
    exclude = {"threads"} | (set() if config.sweep_distortion else {"sweep_distortion"})
    return {"generator_version": GENERATOR_VERSION, "name": name, "seed": derive_seed(name, config),
            "config": config.model_dump(exclude=exclude), "path_from": src}


def _is_fresh(root: Path, name: str, expected: dict) -> bool:
    mpath = manifest_path(root, name)
    try:
        stored = json.loads(mpath.read_text())
    except (OSError, ValueError):
        return False
    if isinstance(stored.get("path_from"), dict):
        stored["path_from"].pop("path", None)  # caches written before the path left the key
    frames = stored.get("frames")
    if {k: stored.get(k) for k in expected} != expected or not isinstance(frames, int):
        return False
    seq = mpath.parent
    suffix = "ply" if expected["config"].get("sweep_distortion") else "bin"
    return (len(list((seq / "velodyne").glob(f"*.{suffix}"))) == frames
            and (Path(root) / "poses" / f"{name}.txt").is_file() and (seq / "times.txt").is_file())


def ensure_synthetic(root: Path, name: str, config: SyntheticConfig, path_from: Path | None = None,
                     progress: Callable[[int, int], None] | None = None) -> Path:
    """Generate ROOT/sequences/NAME (KITTI layout) unless a cache with the same config exists; returns root."""
    root = Path(root)
    expected = _manifest(name, config, path_from)
    if _is_fresh(root, name, expected):
        return root
    seq = root / "sequences" / name
    try:
        manifest_path(root, name).unlink(missing_ok=True)  # stale until the manifest is rewritten
        if (seq / "velodyne").exists():
            shutil.rmtree(seq / "velodyne")
        (seq / "velodyne").mkdir(parents=True)
        (root / "poses").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{seq}: cannot prepare the synthetic cache ({exc})") from exc

    path, terrain = plan_drive(name, config, path_from)
    _, rng_scene, rng_sensor = _streams(name, config)
    scene = build_town(path, terrain, config, rng_scene)
    lidar = LidarSimulator(scene, config)

    n = len(path.poses)
    T0_inv = invert(path.poses[0])
    for k, T in enumerate(path.poses):
        if config.sweep_distortion:
            # the sweep ends at this frame's pose and starts one frame's motion earlier
            step = invert(path.poses[k - 1]) @ T if k > 0 else invert(T) @ path.poses[min(1, n - 1)]
            scan, frac = lidar.sweep(T @ invert(step), T, rng_sensor)
            _write_timed_ply(seq / "velodyne" / f"{k:06d}.ply", scan, frac / config.rate_hz)
        else:
            lidar.scan(T, rng_sensor).tofile(seq / "velodyne" / f"{k:06d}.bin")
        if progress is not None:
            progress(k + 1, n)

    Tr = kitti_tr()
    with (seq / "calib.txt").open("w") as fh:
        for key in ("P0", "P1", "P2", "P3", "Tr"):
            fh.write(f"{key}: " + " ".join(f"{v:.12e}" for v in KITTI_00_02_CALIB[key]) + "\n")
    with (seq / "times.txt").open("w") as fh:
        for k in range(n):
            fh.write(f"{k / config.rate_hz:.6e}\n")
    cam = lidar_to_camera(T0_inv @ path.poses, Tr)
    with (root / "poses" / f"{name}.txt").open("w") as fh:
        for P in cam:
            fh.write(" ".join(f"{v:.12e}" for v in P[:3, :4].reshape(-1)) + "\n")
    manifest = dict(expected, frames=n, objects=scene.counts, triangles=int(len(scene.triangles)),
                    path_from_file=None if path_from is None else str(path_from))
    # Written last: a generation that was interrupted has no manifest and is regenerated.
    manifest_path(root, name).write_text(json.dumps(manifest, indent=2))
    return root
