#!/usr/bin/env python3
"""Compare an estimated KITTI pose file against ground truth: devkit, ATE and RPE metrics."""

from __future__ import annotations

import sys
from pathlib import Path

# The package may or may not be pip-installed: make the repo importable from anywhere.
REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

import argparse  # noqa: E402

import numpy as np  # noqa: E402

from odom.errors import OdomError  # noqa: E402
from odom.metrics import RunMetrics, evaluate_trajectory, format_metrics_table  # noqa: E402
from odom.trajectory import camera_to_lidar, read_frame_indices, read_kitti_poses  # noqa: E402

CALIB_HELP = (
    "KITTI calib.txt whose Tr line (velodyne -> cam0) converts both files from the camera to the "
    "LiDAR frame with inv(Tr) P Tr before evaluating. The conversion conjugates every relative "
    "motion, which keeps rotation angles: per-frame RPE rotation and each segment's rotation error "
    "are unchanged. Translations are then measured at the LiDAR origin (about 0.3 m from cam0), so "
    "RPE translation, ATE and the GT path length change slightly, and with the path the devkit's "
    "segment ends, which moves t_rel and r_rel a little (KITTI 08 with a synthetic 1 %% scale "
    "and 0.0057 deg/frame yaw drift: t_rel 1.8657 -> 1.8645 %%, r_rel 0.7388 -> 0.7390 deg/100 m). Official KITTI numbers are in the camera frame: no --calib."
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("gt", type=Path, help="ground-truth KITTI poses file (3x4 row-major per line)")
    parser.add_argument("est", type=Path, help="estimated KITTI poses file, same frame and length as GT")
    parser.add_argument("--json", type=Path, default=None, help="write the metrics.json keys to this file")
    parser.add_argument("--calib", type=Path, default=None, help=CALIB_HELP)
    parser.add_argument("--method", default="unknown", help="method name stored in the JSON (default: unknown)")
    parser.add_argument("--frames", type=Path, default=None,
                        help="frames.txt of a run with --frames A:B:STEP or --drop-frames: the GT lines its poses "
                             "are of (default: the est file's frames.txt, when the lengths differ)")
    args = parser.parse_args(argv)
    try:
        gt = read_kitti_poses(args.gt)
        est = read_kitti_poses(args.est)
        beside = args.est.parent / "frames.txt"
        if args.frames is None and len(gt) != len(est) and beside.is_file():
            args.frames = beside
            print(f"{len(est)} estimated against {len(gt)} GT poses: evaluating the frames in {beside}")
        if args.frames is not None:
            idx = read_frame_indices(args.frames, len(gt))
            gt = np.linalg.inv(gt[idx[0]]) @ gt[idx]  # re-anchored on the first kept frame, as the run's
        if args.calib is not None:
            from odom.datasets.kitti import read_calibration  # pulls in pykitti: only when asked

            Tr = read_calibration(args.calib).Tr
            gt, est = camera_to_lidar(gt, Tr), camera_to_lidar(est, Tr)
        metrics = evaluate_trajectory(gt, est)
        run = RunMetrics.from_trajectory_metrics(metrics, method=args.method)
        print(format_metrics_table(run))
        if args.json is not None:
            run.to_json(args.json)
    except OdomError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # e.g. the --json folder does not exist
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
