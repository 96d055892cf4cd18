"""A training pack: voxelised scans of several sequences with their reference trajectories, in
one `.npz` that needs only numpy to read (the GPU kit carries it to a machine without the
data layer).

Each scan is stored as int16 coordinates in `QUANTUM_M` steps (1 cm, +-327 m), so the 254 real
KITTI raw scans at 0.3 m voxels fit in ~23 MB. Per scan the pack holds the teacher pose (kiss-icp's
own trajectory: no ground truth, usable by a loss) and, where the sequence has one, the ground-truth
pose (for validation metrics only; a loss must never read it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from registration.errors import DatasetError

QUANTUM_M = 0.01
_LIMIT = np.iinfo(np.int16).max * QUANTUM_M
FORMAT = "rienet-train-pack/1"


class PackError(DatasetError):
    """A pack file is missing, unreadable or inconsistent."""


@dataclass
class PackSequence:
    """One sequence in memory: scans as float32 arrays in the sensor frame."""

    name: str
    scans: list[np.ndarray]  # each (V, 3) float32, metres, sensor frame
    teacher: np.ndarray | None  # (F, 4, 4) T_world_scan from an odometry (kiss-icp), or None
    gt: np.ndarray | None = None  # (F, 4, 4) T_world_scan ground truth: metrics only, never a loss

    def __len__(self) -> int:
        return len(self.scans)

    def __post_init__(self) -> None:
        for label, poses in (("teacher", self.teacher), ("gt", self.gt)):
            if poses is not None and np.shape(poses) != (len(self.scans), 4, 4):
                raise PackError(f"sequence {self.name!r}: {label} poses have shape {np.shape(poses)}, "
                                f"expected ({len(self.scans)}, 4, 4)")


@dataclass
class TrainPack:
    sequences: list[PackSequence]
    voxel_size: float  # metres, the voxel grid the scans were reduced on

    def sequence(self, name: str) -> PackSequence:
        for seq in self.sequences:
            if seq.name == name:
                return seq
        raise PackError(f"no sequence {name!r} in the pack (has: {', '.join(s.name for s in self.sequences)})")

    def subset(self, names: list[str]) -> "TrainPack":
        return TrainPack([self.sequence(n) for n in names], self.voxel_size)

    @property
    def scans(self) -> int:
        return sum(len(s) for s in self.sequences)


def _poses_array(seqs: list[PackSequence], attr: str) -> tuple[np.ndarray, np.ndarray]:
    present = np.array([getattr(s, attr) is not None for s in seqs])
    blocks = [getattr(s, attr) if getattr(s, attr) is not None else np.full((len(s), 4, 4), np.nan) for s in seqs]
    return np.concatenate(blocks).astype(np.float64), present


def save_pack(path: str | Path, pack: TrainPack) -> None:
    """Write `pack` to `path` (.npz, compressed); coordinates beyond +-327 m are an error."""
    path = Path(path)
    scans = [s for seq in pack.sequences for s in seq.scans]
    sizes = np.array([len(s) for s in scans], dtype=np.int64)
    allpts = np.concatenate(scans) if scans else np.zeros((0, 3))
    if np.abs(allpts).max(initial=0.0) >= _LIMIT:
        raise PackError(f"{path}: a point lies {np.abs(allpts).max():.1f} m out, beyond the pack's +-{_LIMIT:.0f} m")
    teacher, has_teacher = _poses_array(pack.sequences, "teacher")
    gt, has_gt = _poses_array(pack.sequences, "gt")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        np.savez_compressed(
            fh,
            format=np.array(FORMAT),
            voxel_size=np.array(pack.voxel_size),
            points=np.round(allpts / QUANTUM_M).astype(np.int16),
            scan_sizes=sizes,
            seq_names=np.array([s.name for s in pack.sequences]),
            seq_lengths=np.array([len(s) for s in pack.sequences], dtype=np.int64),
            teacher=teacher,
            has_teacher=has_teacher,
            gt=gt,
            has_gt=has_gt,
        )
    tmp.replace(path)


def load_pack(path: str | Path) -> TrainPack:
    path = Path(path)
    if not path.is_file():
        raise PackError(f"{path}: training pack not found (build it with tools/build_train_pack.py)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise PackError(f"{path}: not a readable .npz training pack ({exc})") from exc
    if str(data.get("format", "")) != FORMAT:
        raise PackError(f"{path}: not a {FORMAT} file (format {data.get('format')!r})")
    sizes, lengths = data["scan_sizes"], data["seq_lengths"]
    if sizes.sum() != len(data["points"]) or lengths.sum() != len(sizes):
        raise PackError(f"{path}: inconsistent sizes ({sizes.sum()} points listed, {len(data['points'])} stored)")
    pts = data["points"].astype(np.float32) * np.float32(QUANTUM_M)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    scans = [pts[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
    seqs, first = [], 0
    for k, (name, n) in enumerate(zip(data["seq_names"], lengths)):
        sl = slice(first, first + int(n))
        seqs.append(PackSequence(
            str(name), scans[sl],
            data["teacher"][sl] if data["has_teacher"][k] else None,
            data["gt"][sl] if data["has_gt"][k] else None,
        ))
        first += int(n)
    return TrainPack(seqs, float(data["voxel_size"]))
