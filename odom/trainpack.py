"""Build RIENet training packs from any sequence source: voxelised scans plus kiss-icp's own
trajectory over them as the teacher (no ground truth in it), and the ground truth where the
source has one (kept apart, for validation metrics only)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from odom.config import KissIcpConfig
from odom.datasets import FrameRange, get_sequence
from odom.errors import DatasetError
from odom.kiss import KissOdometry
from registration.pack import PackSequence, TrainPack
from registration.preprocess import clean_points, voxel_downsample


@dataclass
class PackSource:
    """One sequence for a pack: NAME=SPEC[:START:STOP] on the command line."""

    name: str
    spec: str
    frames: tuple[int, int] | None = None
    data_root: str | None = None
    synthetic_seed: int | None = None
    synthetic_length_m: float = 300.0
    path_from: str | None = None  # synthetic: drive along this KITTI poses file (a folder: its NAME.txt)
    max_frames: int | None = None  # synthetic: generate at most this many frames

    @classmethod
    def parse(cls, text: str, data_root: str | None = None, path_from: str | None = None,
              max_frames: int | None = None) -> "PackSource":
        """`NAME=SPEC[@SEED[:LENGTH_M]][#START:STOP]`."""
        if "=" not in text:
            raise DatasetError(f"{text!r}: a pack source is NAME=SPEC (e.g. raw0926=../shared/data/kitti-raw-2011_09_26/velodyne)")
        name, spec = text.split("=", 1)
        frames = None
        if "#" in spec:
            spec, rng = spec.split("#", 1)
            try:
                a, b = (int(v) for v in rng.split(":"))
            except ValueError as exc:
                raise DatasetError(f"{text!r}: the frame range after '#' is START:STOP") from exc
            frames = (a, b)
        spec, kw = split_synthetic_options(spec)
        if spec.startswith("synthetic/"):
            kw.update(path_from=path_from, max_frames=max_frames)
        return cls(name, spec, frames, data_root if spec.startswith("kitti/") else None, **kw)


def split_synthetic_options(spec: str) -> tuple[str, dict]:
    """`synthetic/NAME@SEED[:LENGTH_M]` -> (`synthetic/NAME`, {synthetic_seed, synthetic_length_m}); others unchanged."""
    kw: dict = {}
    if spec.startswith("synthetic/") and "@" in spec:
        spec, opts = spec.split("@", 1)
        seed, _, length = opts.partition(":")
        kw["synthetic_seed"] = int(seed)
        if length:
            kw["synthetic_length_m"] = float(length)
    return spec, kw


def kiss_trajectory(scans: list[np.ndarray], config: KissIcpConfig | None = None) -> np.ndarray:
    """(F, 4, 4) kiss-icp's own poses T_first_scan over `scans` (sensor frame, no deskewing)."""
    kiss = KissOdometry(config or KissIcpConfig(deskew=False))
    poses = []
    for pts in scans:
        poses.append(kiss.step(pts).pose.copy())
    return np.stack(poses)


def build_sequence(source: PackSource, voxel_size: float, teacher: bool = True, cache_dir: Path | None = None,
                   progress: Callable[[int, int], None] | None = None) -> PackSequence:
    synthetic_config = None
    if source.spec.startswith("synthetic/"):
        from odom.datasets.synthetic import SyntheticConfig

        synthetic_config = SyntheticConfig(seed=source.synthetic_seed, length_m=source.synthetic_length_m,
                                           max_frames=source.max_frames)
    seq = get_sequence(source.spec, source.data_root, synthetic_config=synthetic_config, cache_dir=cache_dir,
                       path_from=None if source.path_from is None else Path(source.path_from))
    if source.frames is not None:
        seq = FrameRange(seq, *source.frames)
    raw, vox = [], []
    for i in range(len(seq)):
        pts = clean_points(seq[i].points)
        raw.append(pts)
        vox.append(voxel_downsample(pts, voxel_size).astype(np.float32))
        if progress is not None:
            progress(i + 1, len(seq))
    poses = kiss_trajectory(raw) if teacher else None
    gt = seq.gt_poses
    if gt is not None:
        gt = np.linalg.inv(gt[0]) @ np.asarray(gt)  # first scan = world, as the teacher's
    return PackSequence(source.name, vox, poses, gt)


def build_pack(sources: list[PackSource], voxel_size: float = 0.3, teacher: bool = True,
               cache_dir: Path | None = None, progress: Callable[[str, int, int], None] | None = None) -> TrainPack:
    seqs = []
    for src in sources:
        cb = None if progress is None else (lambda i, n, _name=src.name: progress(_name, i, n))
        seqs.append(build_sequence(src, voxel_size, teacher, cache_dir, cb))
    return TrainPack(seqs, voxel_size)
