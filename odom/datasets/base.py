"""Dataset protocol shared by every sequence source (KITTI layout, synthetic, scan folders)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One LiDAR scan in the sensor frame."""

    index: int
    timestamp: float  # seconds since the start of the sequence
    points: np.ndarray  # (N, 3) float64, metres
    intensity: np.ndarray  # (N,) float32
    path: Path | None = None
    # (N,) each point's acquisition time, any unit and offset (kiss-icp normalises them over the scan),
    # from a per-point time field of .pcd/.ply scans; None when the scan has none (KITTI .bin)
    point_times: np.ndarray | None = None


@dataclass(frozen=True)
class Calibration:
    """KITTI calibration: Tr maps velodyne points into the cam0 frame."""

    Tr: np.ndarray  # (4, 4) T_cam0_velo
    path: Path | None = None


@runtime_checkable
class Sequence(Protocol):
    """A LiDAR sequence. ``__getitem__`` raises BadScanError for an unusable scan."""

    name: str

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Frame: ...

    @property
    def timestamps(self) -> np.ndarray:  # (F,) seconds
        ...

    @property
    def gt_poses(self) -> np.ndarray | None:  # (F, 4, 4) T_world_velo, world = first scan
        ...

    @property
    def calibration(self) -> Calibration | None: ...

