"""Sequence sources and the SPEC parser: ``kitti/NN``, ``synthetic/NAME`` or a folder of scans."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np

from odom.datasets.base import Calibration, Frame, Sequence
from odom.datasets.folder import FolderSequence
from odom.datasets.kitti import KittiSequence
from odom.errors import DatasetError

REPO_ROOT = Path(__file__).resolve().parents[2]

__all__ = ["Calibration", "Frame", "Sequence", "FrameRange", "FrameSelection", "drop_frames", "get_sequence", "parse_frames",
           "default_cache_dir"]


def default_cache_dir() -> Path:
    return Path(os.environ.get("LIDAR_ODOM_CACHE", REPO_ROOT / ".cache"))


class FrameSelection:
    """The given frames of a sequence (increasing indices), re-indexed from 0; ground truth
    re-anchored on the first. Gaps in the indices are dropped frames, as a slow or lossy sensor
    would deliver them: the timestamps keep the gaps."""

    def __init__(self, seq: Sequence, indices: list[int] | range) -> None:
        idx = np.asarray(indices, dtype=np.int64)
        if len(idx) == 0:
            raise DatasetError(f"{seq.name}: no frames selected")
        if idx[0] < 0 or idx[-1] >= len(seq):
            raise DatasetError(f"{seq.name}: frames {int(idx[0])}..{int(idx[-1])} outside 0:{len(seq)}")
        if np.any(np.diff(idx) <= 0):
            raise DatasetError(f"{seq.name}: selected frames must increase")
        self._seq, self._idx = seq, idx
        self.name = seq.name

    def __len__(self) -> int:
        return len(self._idx)

    def __getitem__(self, index: int) -> Frame:
        if not 0 <= index < len(self):
            raise IndexError(index)
        f = self._seq[int(self._idx[index])]
        return Frame(index, f.timestamp - float(self._seq.timestamps[self._idx[0]]), f.points, f.intensity, f.path)

    @property
    def source_indices(self) -> np.ndarray:
        """(F,) each selected frame's index in the full sequence."""
        return self._idx.copy()

    @property
    def timestamps(self) -> np.ndarray:
        t = np.asarray(self._seq.timestamps)[self._idx]
        return t - t[0]

    @property
    def gt_poses(self) -> np.ndarray | None:
        gt = self._seq.gt_poses
        if gt is None:
            return None
        gt = gt[self._idx]
        return np.linalg.inv(gt[0]) @ gt

    @property
    def calibration(self) -> Calibration | None:
        return self._seq.calibration


class FrameRange(FrameSelection):
    """Frames start, start + step, ... below stop of a sequence (see FrameSelection)."""

    def __init__(self, seq: Sequence, start: int, stop: int, step: int = 1) -> None:
        if not 0 <= start < stop <= len(seq):
            raise DatasetError(f"{seq.name}: frames {start}:{stop} outside 0:{len(seq)}")
        if step < 1:
            raise DatasetError(f"{seq.name}: frame step {step} must be at least 1")
        super().__init__(seq, range(start, stop, step))


def drop_frames(frames: range | list[int], fraction: float, seed: int = 0) -> list[int]:
    """`frames` with each but the first dropped with probability `fraction`, seeded: a lossy link."""
    if not 0.0 <= fraction < 1.0:
        raise DatasetError(f"--drop-frames {fraction}: expected a fraction in [0, 1)")
    frames = list(frames)
    keep = np.random.default_rng(seed).random(len(frames)) >= fraction
    keep[:1] = True  # the run starts at the first frame asked for
    return [f for f, k in zip(frames, keep) if k]


def parse_frames(text: str | None, length: int) -> range:
    """'A:B' or 'A:B:STEP' (A and B optional) to the frames it selects, clipped to the sequence."""
    if not text:
        return range(length)
    try:
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ValueError(text)
        start = int(parts[0]) if parts[0] else 0
        stop = min(int(parts[1]), length) if parts[1] else length
        step = int(parts[2]) if len(parts) == 3 and parts[2] else 1
    except ValueError as exc:
        raise DatasetError(f"--frames '{text}': expected A:B or A:B:STEP with integers") from exc
    if not 0 <= start < stop:
        raise DatasetError(f"--frames '{text}': empty or negative range for a sequence of {length} frames")
    if step < 1:
        raise DatasetError(f"--frames '{text}': the step must be at least 1")
    return range(start, stop, step)


def path_for_name(path_from: str | Path | None, name: str) -> Path | None:
    """The poses file a synthetic sequence drives along: `path_from` itself, or, when it is a folder
    of KITTI poses (kitti-gt-poses/, poses/), its NAME.txt, so synthetic/00 ... synthetic/10 each
    take their own sequence's path."""
    if path_from is None:
        return None
    path_from = Path(path_from)
    if not path_from.is_dir():
        return path_from
    own = path_from / f"{name}.txt"
    if not own.is_file():
        raise DatasetError(f"{own}: no poses file for synthetic/{name} in the --path-from folder {path_from}")
    return own


def get_sequence(
    spec: str,
    data_root: str | Path | None = None,
    *,
    synthetic_config=None,
    cache_dir: Path | None = None,
    path_from: Path | None = None,
    correct_kitti_scan: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> Sequence:
    """Open ``kitti/NN`` (under data_root or $KITTI_ROOT), ``synthetic/NAME`` or a scan folder."""
    if spec.startswith("kitti/"):
        name = spec.split("/", 1)[1]
        root = data_root or os.environ.get("KITTI_ROOT")
        if root is None:
            raise DatasetError(f"{spec}: no KITTI root; pass --data-root DIR or set $KITTI_ROOT")
        if not Path(root).is_dir():
            raise DatasetError(f"{root}: KITTI root is not a directory")
        return KittiSequence(root, name, correct_scan=correct_kitti_scan)
    if spec.startswith("synthetic/"):
        from odom.datasets.synthetic import SyntheticConfig
        from odom.datasets.synthetic_cache import cached_synthetic

        name = spec.split("/", 1)[1]
        if not name:
            raise DatasetError(f"{spec}: synthetic sequences are named synthetic/NAME")
        root = Path(cache_dir or default_cache_dir()) / "synthetic"
        config = synthetic_config or SyntheticConfig()
        path_from = path_for_name(path_from, name)
        root = cached_synthetic(root, name, config, path_from=path_from, progress=progress)
        return KittiSequence(root, name, correct_scan=False)
    path = Path(spec)
    if path.is_dir():
        if (path / "velodyne").is_dir() and (path / "calib.txt").is_file():
            # A KITTI sequence folder given directly: sequences/NN.
            return KittiSequence(path.parent.parent, path.name, correct_scan=correct_kitti_scan)
        return FolderSequence(path)
    raise DatasetError(
        f"{spec}: unknown sequence; use kitti/NN (with --data-root), synthetic/NAME or a folder of scans"
    )
