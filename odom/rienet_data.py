"""Training pairs for unsupervised RIENet: scans (i, i + gap) of any sequence, augmented.

Inputs go through the same steps as ``Registrar.prepare`` (clean, voxel grid, fixed-count
sampling, kNN, centring on the target's centroid) so the network sees at training time what
it sees at inference time. Voxelised scans are cached in memory (float32).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from odom.datasets import Sequence, get_sequence
from odom.errors import DatasetError
from registration.preprocess import clean_points, knn_numpy, sample_indices, voxel_downsample


class AugmentConfig(BaseModel):
    """A random rigid motion of the source about the sensor origin, drawn per sample."""

    model_config = ConfigDict(extra="forbid")

    yaw_deg: float = Field(20.0, ge=0.0)  # uniform in [-yaw, yaw] about the vertical axis
    tilt_deg: float = Field(2.0, ge=0.0)  # uniform roll and pitch in [-tilt, tilt]
    translation_m: float = Field(0.0, ge=0.0)  # uniform per axis in [-t, t]


class SourceSpec(BaseModel):
    """One data source: ``kitti/NN``, ``synthetic/NAME`` or a folder of scans."""

    model_config = ConfigDict(extra="forbid")

    spec: str
    data_root: str | None = None  # for kitti/NN
    frames: tuple[int, int] | None = None  # [start, stop) subset, None = all
    synthetic_seed: int | None = None  # synthetic/NAME generation options (cache key)
    synthetic_length_m: float = 300.0
    weight: float = Field(1.0, gt=0.0)  # sampling weight per pair (oversample scarce real data)


@dataclass
class PairSample:
    """One prepared pair in network coordinates (centred on the target's centroid)."""

    source: np.ndarray  # (N, 3) float32
    target: np.ndarray  # (M, 3) float32
    source_knn: np.ndarray  # (N, K) int64
    target_knn: np.ndarray  # (M, K) int64
    T_gt: np.ndarray | None  # (4, 4) metric T_target_source (after augmentation), None without GT
    center: np.ndarray  # (3,) metres: network x_n = (x - center) / scale
    scale: float
    name: str  # "<sequence>:<i>-<j>"


@dataclass
class PairBatch:
    source: torch.Tensor  # (B, N, 3)
    target: torch.Tensor  # (B, M, 3)
    source_knn: torch.Tensor  # (B, N, K)
    target_knn: torch.Tensor  # (B, M, K)
    T_gt: np.ndarray | None  # (B, 4, 4) metric, None unless every sample has ground truth
    centers: np.ndarray  # (B, 3)
    scales: np.ndarray  # (B,)
    names: list[str]

    def to(self, device: torch.device) -> "PairBatch":
        return PairBatch(
            self.source.to(device), self.target.to(device), self.source_knn.to(device), self.target_knn.to(device),
            self.T_gt, self.centers, self.scales, self.names
        )


def collate(samples: list[PairSample]) -> PairBatch:
    gts = [s.T_gt for s in samples]
    return PairBatch(
        torch.from_numpy(np.stack([s.source for s in samples])),
        torch.from_numpy(np.stack([s.target for s in samples])),
        torch.from_numpy(np.stack([s.source_knn for s in samples])),
        torch.from_numpy(np.stack([s.target_knn for s in samples])),
        None if any(g is None for g in gts) else np.stack(gts),
        np.stack([s.center for s in samples]),
        np.array([s.scale for s in samples]),
        [s.name for s in samples],
    )


REPO_ROOT = Path(__file__).resolve().parents[1]


def open_source(source: SourceSpec, cache_dir: Path | None = None) -> Sequence:
    """Open a source; a relative folder that does not exist from the cwd is tried from the repo root."""
    spec = source.spec
    if not spec.startswith(("kitti/", "synthetic/")) and not Path(spec).is_absolute() and not Path(spec).exists():
        spec = str(REPO_ROOT / spec)
    synthetic_config = None
    if source.spec.startswith("synthetic/"):
        from odom.datasets.synthetic import SyntheticConfig

        synthetic_config = SyntheticConfig(seed=source.synthetic_seed, length_m=source.synthetic_length_m)
    seq = get_sequence(spec, source.data_root, synthetic_config=synthetic_config, cache_dir=cache_dir)
    if source.frames is not None:
        from odom.datasets import FrameRange

        seq = FrameRange(seq, *source.frames)
    return seq


def random_rotation(rng: np.random.Generator, aug: AugmentConfig) -> np.ndarray:
    """(4, 4): yaw about z, then small roll/pitch tilts, plus an optional shift."""
    yaw, roll, pitch = rng.uniform(-1, 1, 3) * np.array([aug.yaw_deg, aug.tilt_deg, aug.tilt_deg])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [yaw, pitch, roll], degrees=True).as_matrix()
    T[:3, 3] = rng.uniform(-1, 1, 3) * aug.translation_m
    return T


class ScanCache:
    """Voxelised scans of one sequence, computed on first use and kept in memory."""

    def __init__(self, seq: Sequence, voxel_size: float, min_points: int, voxel_method: str = "centroid") -> None:
        self.seq = seq
        self.voxel_size = voxel_size
        self.voxel_method = voxel_method
        self.min_points = min_points
        self._voxels: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.seq)

    def voxels(self, index: int) -> np.ndarray:
        """(V, 3) float64 voxel points of scan `index` (stored as float32)."""
        if index not in self._voxels:
            pts = clean_points(self.seq[index].points, self.min_points)
            self._voxels[index] = voxel_downsample(pts, self.voxel_size, self.voxel_method).astype(np.float32)
        return self._voxels[index].astype(np.float64)


class PairDataset:
    """Pairs (i, i + gap) with gap in [min_gap, max_gap] over several sequences.

    Training: `sample(epoch, index)` draws the pair, the gap, the point subsets and the
    augmentation from a generator seeded with (base_seed, epoch, index), so every sample gets
    its own draw and a run is reproducible. Validation: `fixed_pairs` lists pairs once.
    """

    def __init__(
        self,
        sequences: list[Sequence],
        voxel_size: float,
        num_points: int,
        knn: int,
        min_gap: int = 1,
        max_gap: int = 10,
        augment: AugmentConfig | None = None,
        coord_scale: float = 1.0,
        min_points: int = 32,
        base_seed: int = 0,
        weights: list[float] | None = None,
        voxel_method: str = "centroid",
    ) -> None:
        if not 1 <= min_gap <= max_gap:
            raise DatasetError(f"gap range [{min_gap}, {max_gap}] is empty")
        weights = weights or [1.0] * len(sequences)
        kept = [(ScanCache(seq, voxel_size, min_points, voxel_method), w) for seq, w in zip(sequences, weights) if len(seq) > min_gap]
        self.caches = [c for c, _ in kept]
        if not self.caches:
            raise DatasetError(f"no sequence has more than {min_gap} scans")
        self.num_points, self.knn, self.coord_scale = num_points, knn, coord_scale
        self.min_gap, self.max_gap = min_gap, max_gap
        self.augment = augment
        self.base_seed = base_seed
        # a pair's first scan, weighted by how many scans each sequence has
        self._sizes = np.array([len(c) - min_gap for c in self.caches], dtype=np.float64)
        self._p = self._sizes * np.array([w for _, w in kept])
        self._p /= self._p.sum()

    def __len__(self) -> int:
        return int(self._sizes.sum())

    def sample(self, epoch: int, index: int) -> PairSample:
        rng = np.random.default_rng([self.base_seed, epoch, index])
        s = int(rng.choice(len(self.caches), p=self._p))
        n = len(self.caches[s])
        gap = int(rng.integers(self.min_gap, min(self.max_gap, n - 1) + 1))
        i = int(rng.integers(0, n - gap))
        j = i + gap
        if rng.random() < 0.5:  # both directions: source ahead of or behind the target
            i, j = j, i
        return self.make(s, j, i, rng, augment=True)

    def fixed_pairs(self, gap: int, count: int) -> list[PairSample]:
        """`count` evenly spread pairs (source i + gap, target i) per sequence, no augmentation."""
        out = []
        for s, cache in enumerate(self.caches):
            n = len(cache)
            if n <= gap:
                continue
            for i in np.linspace(0, n - 1 - gap, min(count, n - gap)).astype(int):
                rng = np.random.default_rng([self.base_seed, s, int(i), gap])
                out.append(self.make(s, int(i) + gap, int(i), rng, augment=False))
        return out

    def make(self, s: int, src_index: int, tgt_index: int, rng: np.random.Generator, augment: bool) -> PairSample:
        cache = self.caches[s]
        src_vox, tgt_vox = cache.voxels(src_index), cache.voxels(tgt_index)
        src = src_vox[sample_indices(len(src_vox), self.num_points, rng)]
        tgt = tgt_vox[sample_indices(len(tgt_vox), self.num_points, rng)]
        gt = cache.seq.gt_poses
        T_gt = None if gt is None else np.linalg.inv(gt[tgt_index]) @ gt[src_index]  # T_tgt_src
        if augment and self.augment is not None:
            A = random_rotation(rng, self.augment)  # source' = A source, so T' = T inv(A)
            src = src @ A[:3, :3].T + A[:3, 3]
            T_gt = None if T_gt is None else T_gt @ np.linalg.inv(A)
        # the network frame of the inference API: x_n = (x - c) / s, c = the target's centroid
        c, scale = tgt.mean(axis=0), self.coord_scale
        name = f"{cache.seq.name}:{src_index}-{tgt_index}"
        return PairSample(
            ((src - c) / scale).astype(np.float32),
            ((tgt - c) / scale).astype(np.float32),
            knn_numpy(src, self.knn),
            knn_numpy(tgt, self.knn),
            T_gt,
            c,
            scale,
            name,
        )
