"""Training and validation pairs drawn from a TrainPack (numpy and torch only).

Each pair goes through the inference API's own steps: `num_points` random voxels of each scan
(what the features see at inference), the kNN graph, and centring on the target's centroid.
Training may then keep only the `train_points` of them nearest each sensor: a crop, so that the
local density, and with it every kNN neighbourhood, is the one the network meets at inference,
while the (N, M) matching maps shrink by (num_points / train_points)^2.

Two regimes, as the network is used:
- global: no guess, the pair at its own displacement plus a random rotation of the source (the
  paper's protocol and augmentation);
- guided: the source is first moved by a guess that is off by a random perturbation, and the
  network is called as the odometry front end calls it (guided matching over `candidates`
  target points, `n_iters_with_init` iterations).

A curriculum widens the displacements: the largest gap and the augmentation grow linearly from
near-aligned pairs (gap 1, no rotation) over `curriculum_steps`.

The pack's teacher poses (kiss-icp's trajectory, no ground truth) become the batch's `T_teacher`,
which a loss may read; its ground truth becomes `T_gt`, for validation metrics only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from registration.errors import DatasetError
from registration.knn import knn_indices
from registration.pack import PackSequence, TrainPack


@dataclass
class SamplerSettings:
    num_points: int = 2048  # sampled per scan, as at inference
    train_points: int | None = 1024  # kept nearest the sensor for training (None: all num_points)
    knn: int = 16  # neighbours per point (max of the model's k and k2)
    min_gap: int = 1
    max_gap: int = 10
    curriculum_steps: int = 3000  # max gap and augmentation reach their full range after these steps
    yaw_deg: float = 15.0  # global regime: source rotated by uniform yaw in [-yaw, yaw] ...
    tilt_deg: float = 2.0  # ... and roll/pitch in [-tilt, tilt]
    translation_m: float = 0.0  # ... and shifted by uniform [-t, t] along x and y (a longer displacement) ...
    translation_z_m: float = 0.0  # ... and along z
    guided_fraction: float = 0.5  # share of steps in the guided (odometry) regime
    guided_max_gap: int = 4  # odometry pairs: consecutive scans up to a few dropped frames
    guess_yaw_deg: float = 2.0  # the guess's error: yaw, roll/pitch and per-axis translation
    guess_tilt_deg: float = 0.5
    guess_translation_m: float = 0.5
    guess_from_teacher: bool = True  # guess = teacher motion + error; False: identity + error
    candidates: int = 8  # guided matching, as odometry.guided_candidates
    seed: int = 0


@dataclass
class TrainBatch:
    source: torch.Tensor  # (B, N, 3) network coordinates (target centroid at the origin)
    target: torch.Tensor  # (B, M, 3)
    source_knn: torch.Tensor  # (B, N, K)
    target_knn: torch.Tensor  # (B, M, K)
    guided: bool  # the guided regime: call the model with `candidates`
    candidates: int
    T_teacher: torch.Tensor | None  # (B, 4, 4) network-frame teacher motion source -> target; loss may use
    T_gt: np.ndarray | None  # (B, 4, 4) metric ground truth: metrics only, never a loss
    T_teacher_metric: np.ndarray | None  # (B, 4, 4) metric teacher motion (metrics on data without GT)
    centers: np.ndarray  # (B, 3) metres: x_n = x - center
    names: list[str]

    @property
    def reference(self) -> np.ndarray:
        """(B, 4, 4) metric motion the metrics score against: the ground truth where the data has
        it, else the teacher's."""
        return self.T_gt if self.T_gt is not None else self.T_teacher_metric

    def inputs(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The network's inputs on `device`; the reference motions stay where they are, read only by
        the loss that uses them (the teacher's) or by the metrics (the ground truth)."""
        return self.source.to(device), self.target.to(device), self.source_knn.to(device), self.target_knn.to(device)


def rotation_zyx(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    cz, sz, cy, sy, cx, sx = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return Rz @ Ry @ Rx


def random_motion(rng: np.random.Generator, yaw_deg: float, tilt_deg: float, translation_m: float,
                  translation_z_m: float | None = None) -> np.ndarray:
    """(4, 4) uniform yaw, roll/pitch and per-axis shift within the given bounds (z: translation_z_m,
    None: translation_m)."""
    yaw, pitch, roll = rng.uniform(-1, 1, 3) * np.array([yaw_deg, tilt_deg, tilt_deg])
    T = np.eye(4)
    T[:3, :3] = rotation_zyx(yaw, pitch, roll)
    tz = translation_m if translation_z_m is None else translation_z_m
    T[:3, 3] = rng.uniform(-1, 1, 3) * np.array([translation_m, translation_m, tz])
    return T


def network_motion(T: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Metric T (x -> R x + t) in network coordinates x_n = x - center, for (4, 4) or (B, 4, 4) T
    with (3,) or (B, 3) centers; network_motion(T_n, -center) maps back to metres."""
    T = np.asarray(T, dtype=np.float64)
    out = T.copy()
    out[..., :3, 3] = np.einsum("...ij,...j->...i", T[..., :3, :3], center) + T[..., :3, 3] - center
    return out


def sample_scan(scan: np.ndarray, num_points: int, keep: int | None, rng: np.random.Generator) -> np.ndarray:
    """num_points random voxels (repeats when fewer), then the `keep` nearest the sensor."""
    n = len(scan)
    if n >= num_points:
        idx = rng.choice(n, num_points, replace=False)
    else:
        idx = np.concatenate([np.arange(n), rng.choice(n, num_points - n, replace=True)])
    pts = scan[idx].astype(np.float64)
    if keep is not None and keep < num_points:
        near = np.argpartition(np.einsum("ij,ij->i", pts[:, :2], pts[:, :2]), keep - 1)[:keep]
        pts = pts[near]
    return pts


@dataclass
class _Pair:
    source: np.ndarray
    target: np.ndarray
    teacher: np.ndarray | None  # metric T_target_source of the network's input pair
    gt: np.ndarray | None
    name: str


class PairSampler:
    """Batches of pairs from a pack; every draw is seeded by (seed, step), so a resumed run
    draws what an uninterrupted one would."""

    def __init__(self, pack: TrainPack, settings: SamplerSettings) -> None:
        usable = [s for s in pack.sequences if len(s) > settings.min_gap]
        if not usable:
            raise DatasetError(f"no pack sequence has more than {settings.min_gap} scans")
        self.sequences = usable
        self.settings = settings
        sizes = np.array([len(s) for s in usable], dtype=np.float64)
        self._p = sizes / sizes.sum()

    def progress(self, step: int) -> float:
        return min(1.0, step / self.settings.curriculum_steps) if self.settings.curriculum_steps else 1.0

    def is_guided(self, step: int) -> bool:
        return bool(np.random.default_rng([self.settings.seed, step, 7]).random() < self.settings.guided_fraction)

    def batch(self, step: int, batch_size: int) -> TrainBatch:
        guided = self.is_guided(step)
        pairs = [self._draw(step, b, guided) for b in range(batch_size)]
        return collate_pairs(pairs, self.settings, guided, train=True)

    def _draw(self, step: int, b: int, guided: bool) -> _Pair:
        cfg = self.settings
        rng = np.random.default_rng([cfg.seed, step, b])
        seq = self.sequences[int(rng.choice(len(self.sequences), p=self._p))]
        f = self.progress(step)
        top = cfg.guided_max_gap if guided else cfg.max_gap
        gmax = min(len(seq) - 1, max(cfg.min_gap, int(round(cfg.min_gap + f * (top - cfg.min_gap)))))
        gap = int(rng.integers(cfg.min_gap, gmax + 1))
        i = int(rng.integers(0, len(seq) - gap))
        src_i, tgt_i = (i + gap, i) if rng.random() < 0.5 else (i, i + gap)
        if guided:
            err = random_motion(rng, cfg.guess_yaw_deg * f, cfg.guess_tilt_deg * f, cfg.guess_translation_m * f)
            return make_pair(seq, src_i, tgt_i, rng, cfg, guess_error=err)
        aug = random_motion(rng, cfg.yaw_deg * f, cfg.tilt_deg * f, cfg.translation_m * f, cfg.translation_z_m * f)
        return make_pair(seq, src_i, tgt_i, rng, cfg, augment=aug)


def make_pair(seq: PackSequence, src_i: int, tgt_i: int, rng: np.random.Generator, cfg: SamplerSettings,
              augment: np.ndarray | None = None, guess_error: np.ndarray | None = None, train: bool = True) -> _Pair:
    """The source as the network receives it: augmented (global) or moved by a guess (guided).

    guided: the guess is the teacher's motion (or identity) followed by `guess_error`, so the
    network must undo that error; the reference motion of its input is then inv(error) (teacher).
    """
    keep = cfg.train_points if train else None
    src = sample_scan(seq.scans[src_i], cfg.num_points, keep, rng)
    tgt = sample_scan(seq.scans[tgt_i], cfg.num_points, keep, rng)
    rel = lambda poses: None if poses is None else np.linalg.inv(poses[tgt_i]) @ poses[src_i]  # noqa: E731
    teacher, gt = rel(seq.teacher), rel(seq.gt)
    if guess_error is not None:
        base = teacher if (cfg.guess_from_teacher and teacher is not None) else np.eye(4)
        augment = guess_error @ base  # the input source is base-aligned, then off by the error
    if augment is not None:  # input source = A source, so its motion is T inv(A)
        src = src @ augment[:3, :3].T + augment[:3, 3]
        inv = np.linalg.inv(augment)
        teacher = None if teacher is None else teacher @ inv
        gt = None if gt is None else gt @ inv
    return _Pair(src, tgt, teacher, gt, f"{seq.name}:{src_i}-{tgt_i}")


def collate_pairs(pairs: list[_Pair], cfg: SamplerSettings, guided: bool, train: bool = True) -> TrainBatch:
    centers = np.stack([p.target.mean(axis=0) for p in pairs])
    f32 = lambda a: torch.from_numpy(np.stack(a).astype(np.float32))  # noqa: E731
    i64 = lambda a: torch.from_numpy(np.stack(a).astype(np.int64))  # noqa: E731
    teachers = [p.teacher for p in pairs]
    gts = [p.gt for p in pairs]
    has_teacher = all(t is not None for t in teachers)
    return TrainBatch(
        source=f32([p.source - c for p, c in zip(pairs, centers)]),
        target=f32([p.target - c for p, c in zip(pairs, centers)]),
        source_knn=i64([knn_indices(p.source, cfg.knn) for p in pairs]),
        target_knn=i64([knn_indices(p.target, cfg.knn) for p in pairs]),
        guided=guided,
        candidates=cfg.candidates,
        T_teacher=f32([network_motion(t, c) for t, c in zip(teachers, centers)]) if has_teacher else None,
        T_gt=np.stack(gts) if all(g is not None for g in gts) else None,
        T_teacher_metric=np.stack(teachers) if has_teacher else None,
        centers=centers,
        names=[p.name for p in pairs],
    )


def validation_batches(pack: TrainPack, cfg: SamplerSettings, gap: int, per_sequence: int, guided: bool,
                       batch_size: int, seed: int = 1) -> list[TrainBatch]:
    """Fixed pairs (source i + gap, target i) spread over each sequence, at the inference point
    count; guided pairs start from the teacher's motion off by a fixed draw of the full guess error
    (whatever the training guess is, so that runs with different recipes are scored alike)."""
    cfg = replace(cfg, guess_from_teacher=True)
    pairs = []
    for s, seq in enumerate(pack.sequences):
        if len(seq) <= gap:
            continue
        for i in np.linspace(0, len(seq) - 1 - gap, min(per_sequence, len(seq) - gap)).astype(int):
            rng = np.random.default_rng([seed, s, int(i), gap, int(guided)])
            err = random_motion(rng, cfg.guess_yaw_deg, cfg.guess_tilt_deg, cfg.guess_translation_m) if guided else None
            pairs.append(make_pair(seq, int(i) + gap, int(i), rng, cfg, guess_error=err, train=False))
    return [collate_pairs(pairs[k : k + batch_size], cfg, guided, train=False) for k in range(0, len(pairs), batch_size)]
