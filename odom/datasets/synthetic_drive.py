"""The synthetic drive: the KITTI calibration its poses are written with, the ground it rides on
and its path, procedural (curvature and speed profiles) or along a KITTI poses file.

World ("town") frame: z up; LiDAR frame: x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from odom.errors import DatasetError
from odom.trajectory import camera_to_lidar, invert, read_kitti_poses

if TYPE_CHECKING:
    from odom.datasets.synthetic import SyntheticConfig

BEHIND_START_M = 40.0  # street laid out behind the start of an open drive

# ----------------------------------------------------------------------------- calibration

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


def path_tr_values(path: Path, config: SyntheticConfig) -> list[float] | None:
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


# ----------------------------------------------------------------------------- drive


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
