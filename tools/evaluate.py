#!/usr/bin/env python3
"""Compare estimated KITTI poses against ground truth: devkit, ATE and RPE metrics, for one sequence or a set."""

from __future__ import annotations

import sys
from pathlib import Path

# The package may or may not be pip-installed: make the repo importable from anywhere.
REPO_ROOT = Path(__file__).resolve().parents[1]

import argparse
import json
from dataclasses import asdict

import numpy as np

from odom.errors import LIBRARY_ERRORS, DatasetError
from odom.metrics import (
    KITTI_FRAME_PERIOD_S,
    RunMetrics,
    combine_sequences,
    evaluate_trajectory,
    format_metrics_table,
    format_sequence_table,
)
from odom.trajectory import camera_to_lidar, read_frame_indices, read_kitti_poses

CALIB_HELP = (
    "KITTI calib.txt whose Tr line (velodyne -> cam0) converts both files from the camera to the "
    "LiDAR frame with inv(Tr) P Tr before evaluating. The conversion conjugates every relative "
    "motion, which keeps rotation angles: per-frame RPE rotation and each segment's rotation error "
    "are unchanged. Translations are then measured at the LiDAR origin (about 0.3 m from cam0), so "
    "RPE translation, ATE and the GT path length change slightly, and with the path the devkit's "
    "segment ends, which moves t_rel and r_rel a little (KITTI 08 with a synthetic 1 %% scale "
    "and 0.0057 deg/frame yaw drift: t_rel 1.8657 -> 1.8645 %%, r_rel 0.7388 -> 0.7390 deg/100 m). Official KITTI numbers are in the camera frame: no --calib."
)


def load_pair(gt_path: Path, est_path: Path, frames: Path | None,
              calib: Path | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GT and estimate as (F, 4, 4) stacks of the same frames: by `frames` (or the estimate's
    frames.txt when the lengths differ) the GT lines the estimate is of; and the frames' times for
    the devkit's segment speeds (KITTI's 10 Hz at the GT lines' indices)."""
    gt = read_kitti_poses(gt_path)
    est = read_kitti_poses(est_path)
    beside = est_path.parent / "frames.txt"
    if frames is None and len(gt) != len(est) and beside.is_file():
        frames = beside
        print(f"{est_path}: {len(est)} estimated against {len(gt)} GT poses: evaluating the frames in {beside}")
    idx = np.arange(len(gt))
    if frames is not None:
        idx = np.asarray(read_frame_indices(frames, len(gt)))
        gt = np.linalg.inv(gt[idx[0]]) @ gt[idx]  # re-anchored on the first kept frame, as the run's
    if len(gt) != len(est):
        raise DatasetError(f"{est_path}: {len(est)} poses, but {gt_path} has {len(gt)}")
    if calib is not None:
        from odom.datasets.kitti import read_calibration  # pulls in pykitti: only when asked

        Tr = read_calibration(calib).Tr
        gt, est = camera_to_lidar(gt, Tr), camera_to_lidar(est, Tr)
    return gt, est, KITTI_FRAME_PERIOD_S * (idx - idx[0])


def estimate_file(est_dir: Path, name: str) -> Path | None:
    """The estimate of sequence `name` in est_dir: NN.txt (the KITTI submission layout), or the latest
    run_sequence result, kitti_NN/latest/poses_kitti.txt."""
    for path in (est_dir / f"{name}.txt", est_dir / f"kitti_{name}" / "latest" / "poses_kitti.txt"):
        if path.is_file():
            return path
    return None


def evaluate_folders(gt_dir: Path, est_dir: Path, method: str, json_path: Path | None) -> None:
    """Every sequence of gt_dir (NN.txt) that est_dir has an estimate of, and the set's overall errors."""
    if not est_dir.is_dir():
        raise DatasetError(f"{est_dir}: not a folder (the ground truth {gt_dir} is one: pass a folder of estimates)")
    pairs = [(p.stem, p, estimate_file(est_dir, p.stem)) for p in sorted(gt_dir.glob("*.txt"))]
    pairs = [(name, gt, est) for name, gt, est in pairs if est is not None]
    if not pairs:
        raise DatasetError(f"{est_dir}: no estimate of any sequence in {gt_dir} (looked for NN.txt and "
                           "kitti_NN/latest/poses_kitti.txt)")
    names = [name for name, _, _ in pairs]
    runs = [RunMetrics.from_trajectory_metrics(evaluate_trajectory(*load_pair(gt, est, None, None)), method=method)
            for _, gt, est in pairs]  # (gt, est, times)
    overall = combine_sequences(names, runs)
    print(format_sequence_table(names, runs, overall))
    if json_path is not None:
        data = {"method": method, "overall": asdict(overall),
                "sequences": {name: asdict(run) for name, run in zip(names, runs)}}
        json_path.write_text(json.dumps(data, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("gt", type=Path, help="ground-truth KITTI poses file (3x4 row-major per line), or a folder "
                                              "of them (poses/NN.txt) to evaluate a set of sequences")
    parser.add_argument("est", type=Path, help="estimated KITTI poses file, same frame and length as GT; with a GT "
                                               "folder, a folder of NN.txt or of run_sequence results "
                                               "(kitti_NN/latest/poses_kitti.txt)")
    parser.add_argument("--json", type=Path, default=None, help="write the metrics.json keys to this file")
    parser.add_argument("--calib", type=Path, default=None, help=CALIB_HELP)
    parser.add_argument("--method", default="unknown", help="method name stored in the JSON (default: unknown)")
    parser.add_argument("--frames", type=Path, default=None,
                        help="frames.txt of a run with --frames A:B:STEP or --drop-frames: the GT lines its poses "
                             "are of (default: the est file's frames.txt, when the lengths differ)")
    args = parser.parse_args(argv)
    try:
        if args.gt.is_dir():
            if args.frames is not None or args.calib is not None:
                raise DatasetError(f"{args.gt} is a folder: --frames and --calib take one sequence's file")
            evaluate_folders(args.gt, args.est, args.method, args.json)
            return 0
        metrics = evaluate_trajectory(*load_pair(args.gt, args.est, args.frames, args.calib))
        run = RunMetrics.from_trajectory_metrics(metrics, method=args.method)
        print(format_metrics_table(run))
        if args.json is not None:
            run.to_json(args.json)
    except LIBRARY_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # e.g. the --json folder does not exist
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
