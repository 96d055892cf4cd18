"""KITTI odometry layout: sequences/NN/{velodyne/*.bin, calib.txt, times.txt}, poses/NN.txt."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pykitti.utils

from odom.datasets.base import Calibration
from odom.datasets.scan_io import ScanFileSequence
from odom.errors import DatasetError
from odom.trajectory import camera_to_lidar, read_kitti_poses

log = logging.getLogger(__name__)

DEFAULT_RATE_HZ = 10.0


def read_calibration(path: Path) -> Calibration:
    """Tr (velodyne -> cam0) from a KITTI calib.txt."""
    if not path.is_file():
        raise DatasetError(f"{path}: calibration file not found")
    try:
        data = pykitti.utils.read_calib_file(str(path))
    except ValueError as exc:  # a line without ':'
        raise DatasetError(f"{path}: malformed calibration line ({exc})") from exc
    if "Tr" not in data:
        raise DatasetError(f"{path}: no 'Tr:' line (velodyne to cam0 transform) in calibration file")
    if data["Tr"].size != 12:
        raise DatasetError(f"{path}: 'Tr:' line has {data['Tr'].size} values, expected 12")
    Tr = np.eye(4)
    Tr[:3, :4] = data["Tr"].reshape(3, 4)
    return Calibration(Tr=Tr, path=path)


def correct_kitti_scan(points: np.ndarray) -> np.ndarray:
    """KITTI's known vertical-angle calibration error (0.22 deg), as kiss-icp applies it."""
    from kiss_icp.pybind import kiss_icp_pybind

    return np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(points)))


class KittiSequence(ScanFileSequence):
    """A sequence in the KITTI odometry layout. Ground truth is in the LiDAR frame."""

    def __init__(self, root: str | Path, name: str, correct_scan: bool = True) -> None:
        root = Path(root)
        self.root = root
        self.name = name
        self.seq_dir = root / "sequences" / name
        if not self.seq_dir.is_dir():
            available = list_sequences(root)
            listing = ", ".join(available) if available else "none"
            raise DatasetError(f"{self.seq_dir}: sequence '{name}' not found (available in {root}: {listing})")
        velodyne = self.seq_dir / "velodyne"
        # KITTI's .bin scans, or (synthetic sweeps, converted data) .ply / .pcd ones with per-point times
        self.scan_files = sorted(velodyne.glob("*.bin"))
        for suffix in (".ply", ".pcd"):
            self.scan_files = self.scan_files or sorted(velodyne.glob(f"*{suffix}"))
        if not self.scan_files:
            raise DatasetError(f"{velodyne}: no .bin, .ply or .pcd scans")
        self._correct = correct_scan
        self._calibration = read_calibration(self.seq_dir / "calib.txt")
        self._timestamps = self._read_times(self.seq_dir / "times.txt")
        self._gt = self._read_gt(root / "poses" / f"{name}.txt")

    def _read_times(self, path: Path) -> np.ndarray:
        n = len(self.scan_files)
        if not path.is_file():
            log.warning("%s: missing, assuming %.0f Hz", path, DEFAULT_RATE_HZ)
            return np.arange(n) / DEFAULT_RATE_HZ
        try:
            times = np.loadtxt(path, ndmin=1).astype(np.float64)
        except ValueError as exc:
            raise DatasetError(f"{path}: malformed timestamps ({exc})") from exc
        if len(times) < n:
            raise DatasetError(f"{path}: {len(times)} timestamps for {n} scans")
        times = times[:n]
        steps = np.diff(times)
        if not np.all(np.isfinite(times)) or np.any(steps <= 0.0):
            bad = int(np.argmax(~(steps > 0.0))) + 1 if len(steps) else 0
            raise DatasetError(f"{path}: timestamps must be finite and strictly increasing (line {bad + 1})")
        return times

    def _read_gt(self, path: Path) -> np.ndarray | None:
        if not path.is_file():
            log.warning("%s: no ground truth, metrics will be skipped", path)
            return None
        poses_cam = read_kitti_poses(path)
        if len(poses_cam) < len(self.scan_files):
            raise DatasetError(f"{path}: {len(poses_cam)} poses for {len(self.scan_files)} scans")
        return camera_to_lidar(poses_cam[: len(self.scan_files)], self._calibration.Tr)

    def _correct_points(self, points: np.ndarray) -> np.ndarray:
        return correct_kitti_scan(points) if self._correct else points

    @property
    def gt_poses(self) -> np.ndarray | None:
        return self._gt

    @property
    def calibration(self) -> Calibration:
        return self._calibration


def list_sequences(root: Path) -> list[str]:
    seq_root = Path(root) / "sequences"
    if not seq_root.is_dir():
        return []
    return sorted(p.name for p in seq_root.iterdir() if (p / "velodyne").is_dir())
