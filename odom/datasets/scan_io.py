"""Reading single scans (.bin, .pcd, .ply) with validation that names the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from odom.datasets.base import Frame
from odom.errors import BadScanError

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")


def read_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """KITTI velodyne .bin: float32 x, y, z, reflectance. Returns (N,3) f64, (N,) f32."""
    size = path.stat().st_size
    if size % 16 != 0:
        raise BadScanError(
            f"{path}: size {size} bytes is not a multiple of 16 (float32 x, y, z, reflectance); "
            "the file is truncated or not a KITTI scan"
        )
    data = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    return data[:, :3].astype(np.float64), data[:, 3].copy()


def read_o3d(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pcd.has_colors():
        intensity = np.asarray(pcd.colors, dtype=np.float32).mean(axis=1)
    else:
        intensity = np.zeros(len(pts), dtype=np.float32)
    return pts, intensity


def read_scan(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate one scan: finite points only; raises BadScanError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise BadScanError(f"{path}: scan file not found")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        pts, intensity = read_bin(path)
    elif suffix in (".pcd", ".ply"):
        pts, intensity = read_o3d(path)
    else:
        raise BadScanError(f"{path}: unsupported scan format '{suffix}' (use {', '.join(SCAN_SUFFIXES)})")
    if len(pts) == 0:
        raise BadScanError(f"{path}: scan is empty")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.any():
        raise BadScanError(f"{path}: every point is NaN or infinite")
    return pts[finite], intensity[finite]


class ScanFileSequence:
    """Common part of sequences backed by one scan file per frame."""

    scan_files: list[Path]
    _timestamps: np.ndarray

    def __len__(self) -> int:
        return len(self.scan_files)

    def __getitem__(self, index: int) -> Frame:
        path = self.scan_files[index]
        points, intensity = read_scan(path)
        return Frame(index, float(self._timestamps[index]), self._correct_points(points), intensity, path)

    def _correct_points(self, points: np.ndarray) -> np.ndarray:
        return points

    @property
    def timestamps(self) -> np.ndarray:
        return self._timestamps
