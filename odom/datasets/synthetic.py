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

World ("town") frame: z up; LiDAR frame: x forward, y left, z up. The parts live beside this module:
synthetic_drive (calibration, terrain, path), synthetic_mesh (scene and primitives), synthetic_town
(the street along the path) and synthetic_lidar (the sensor); their public names are importable here.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import BaseModel

from odom.datasets.synthetic_drive import (  # noqa: F401  (re-exported)
    KITTI_00_02_CALIB,
    KITTI_04_10_TR,
    DrivePath,
    Terrain,
    generate_path,
    kitti_tr,
    path_from_poses,
    path_tr_values,
    random_terrain,
)
from odom.datasets.synthetic_lidar import LidarSimulator, beam_elevations_deg  # noqa: F401  (re-exported)
from odom.datasets.synthetic_mesh import ALBEDO, Scene, box_mesh, cylinder_mesh  # noqa: F401  (re-exported)
from odom.datasets.synthetic_town import build_town
from odom.errors import DatasetError
from odom.trajectory import invert, lidar_to_camera

GENERATOR_VERSION = 2  # 2: dense street frontage, road-like terrain, shorter open stretch
MANIFEST_NAME = "synthetic.json"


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


def generation_key(name: str, config: SyntheticConfig, path_from: Path | None) -> dict:
    """What a cached sequence was generated from; equal keys give the same scans."""
    src = None
    if path_from is not None:
        try:
            digest = hashlib.sha1(Path(path_from).read_bytes()).hexdigest()
        except OSError as exc:
            raise DatasetError(f"{path_from}: cannot read path_from ({exc})") from exc
        # By content, not by path: ../x/08.txt and /abs/x/08.txt are the same drive (the name
        # only matters through Tr, which is listed).
        src = {"sha1": digest, "tr": path_tr_values(Path(path_from), config)}
    # sweep_distortion enters the key only when on: a manifest without it stands for it off
    exclude = {"threads"} | (set() if config.sweep_distortion else {"sweep_distortion"})
    return {"generator_version": GENERATOR_VERSION, "name": name, "seed": derive_seed(name, config),
            "config": config.model_dump(exclude=exclude), "path_from": src}


def is_fresh(root: Path, name: str, expected: dict) -> bool:
    mpath = manifest_path(root, name)
    try:
        stored = json.loads(mpath.read_text())
    except (OSError, ValueError):
        return False
    if isinstance(stored.get("path_from"), dict):
        stored["path_from"].pop("path", None)  # a stored path is not part of the key: the content is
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
    expected = generation_key(name, config, path_from)
    if is_fresh(root, name, expected):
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
