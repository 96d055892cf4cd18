"""Reading single scans (.bin, .pcd, .ply) with validation that names the file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from odom.datasets.base import Frame
from odom.errors import BadScanError

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")
# Per-point time fields of .pcd/.ply scans, in the order kiss-icp's generic loader looks for them.
TIME_FIELDS = ("t", "timestamp", "timestamps", "time", "stamps")


@dataclass(frozen=True)
class Scan:
    points: np.ndarray  # (N, 3) float64, sensor frame
    intensity: np.ndarray  # (N,) float32
    times: np.ndarray | None = None  # (N,) float64 per-point acquisition times, None without a time field


def read_bin(path: Path) -> Scan:
    """KITTI velodyne .bin: float32 x, y, z, reflectance. Returns (N,3) f64, (N,) f32."""
    size = path.stat().st_size
    if size % 16 != 0:
        raise BadScanError(
            f"{path}: size {size} bytes is not a multiple of 16 (float32 x, y, z, reflectance); "
            "the file is truncated or not a KITTI scan"
        )
    data = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    return Scan(data[:, :3].astype(np.float64), data[:, 3].copy())


def read_o3d(path: Path) -> Scan:
    """.pcd / .ply through open3d's tensor IO, which keeps extra per-point fields: intensity (else the
    mean colour) and a per-point time (TIME_FIELDS) for kiss-icp's deskewing."""
    import open3d as o3d

    pcd = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pcd.point:
        return Scan(np.empty((0, 3)), np.empty(0, dtype=np.float32))
    pts = pcd.point["positions"].numpy().astype(np.float64).reshape(-1, 3)
    if "intensity" in pcd.point:
        intensity = pcd.point["intensity"].numpy().astype(np.float32).reshape(-1)
    elif "colors" in pcd.point:
        colors = pcd.point["colors"].numpy()
        scale = 255.0 if colors.dtype == np.uint8 else 1.0  # the tensor IO keeps 8-bit colours as read
        intensity = (colors.astype(np.float32) / scale).reshape(len(pts), -1).mean(axis=1)
    else:
        intensity = np.zeros(len(pts), dtype=np.float32)
    times = None
    field = next((f for f in TIME_FIELDS if f in pcd.point), None)
    if field is not None:
        times = pcd.point[field].numpy().astype(np.float64).reshape(-1)
        if len(times) != len(pts):
            raise BadScanError(f"{path}: time field '{field}' has {len(times)} values for {len(pts)} points")
    return Scan(pts, intensity, times)


def read_scan(path: str | Path) -> Scan:
    """Read and validate one scan: finite points only; raises BadScanError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise BadScanError(f"{path}: scan file not found")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        scan = read_bin(path)
    elif suffix in (".pcd", ".ply"):
        scan = read_o3d(path)
    else:
        raise BadScanError(f"{path}: unsupported scan format '{suffix}' (use {', '.join(SCAN_SUFFIXES)})")
    if len(scan.points) == 0:
        raise BadScanError(f"{path}: scan is empty")
    finite = np.isfinite(scan.points).all(axis=1)
    times = scan.times
    if times is not None:
        finite &= np.isfinite(times)
    if not finite.any():
        raise BadScanError(f"{path}: every point is NaN or infinite")
    if times is not None:
        times = times[finite]
        if times.max() == times.min():  # one instant: nothing to deskew (kiss-icp would divide by zero)
            times = None
    return Scan(scan.points[finite], scan.intensity[finite], times)


class ScanFileSequence:
    """Common part of sequences backed by one scan file per frame."""

    scan_files: list[Path]
    _timestamps: np.ndarray

    def __len__(self) -> int:
        return len(self.scan_files)

    def __getitem__(self, index: int) -> Frame:
        path = self.scan_files[index]
        scan = read_scan(path)
        return Frame(index, float(self._timestamps[index]), self._correct_points(scan.points), scan.intensity, path,
                     point_times=scan.times)

    def _correct_points(self, points: np.ndarray) -> np.ndarray:
        return points

    @property
    def timestamps(self) -> np.ndarray:
        return self._timestamps
