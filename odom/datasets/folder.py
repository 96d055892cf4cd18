"""A plain folder of scans (.bin, .pcd or .ply), without ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from odom.datasets.base import Calibration
from odom.datasets.scan_io import SCAN_SUFFIXES, ScanFileSequence
from odom.errors import DatasetError


class FolderSequence(ScanFileSequence):
    def __init__(self, folder: str | Path, rate_hz: float = 10.0) -> None:
        folder = Path(folder)
        if not folder.is_dir():
            raise DatasetError(f"{folder}: not a directory")
        self.name = folder.name
        self.scan_files = sorted(p for p in folder.iterdir() if p.suffix.lower() in SCAN_SUFFIXES)
        if not self.scan_files:
            raise DatasetError(f"{folder}: no scans ({', '.join(SCAN_SUFFIXES)}) in folder")
        self._timestamps = np.arange(len(self.scan_files)) / rate_hz

    @property
    def gt_poses(self) -> np.ndarray | None:
        return None

    @property
    def calibration(self) -> Calibration | None:
        return None
