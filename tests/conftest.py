"""Shared fixtures. Tests that need ../shared skip with a reason when it is absent."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


# The rerun entity paths promised to users (the visualisation issue); tests read them back.
ISSUE_ENTITY_PATHS = [
    "world/trajectory/estimate",
    "world/trajectory/ground_truth",
    "world/ego",
    "world/scan",
    "world/inliers",
    "world/inliers/correspondences",
    "world/map",
    "world/keyframes",
    "world/loop_closures",
    "metrics/mean_inlier_weight",
    "metrics/inlier_ratio",
    "metrics/runtime_ms",
    "metrics/fallback",
    "metrics/trans_err_m",
    "metrics/rot_err_deg",
]


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data not available: {path} is missing")
    return path


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    """KITTI odometry layout with sequence 01, frames 0-39 (real data)."""
    return _require(SHARED_DATA / "kitti" / "sequences" / "01").parents[1]


@pytest.fixture(scope="session")
def kitti_gt_poses_dir() -> Path:
    """Official ground-truth poses 00-10 (camera frame)."""
    return _require(SHARED_DATA / "kitti-gt-poses")


@pytest.fixture(scope="session")
def kitti_raw_dir() -> Path:
    """78 unlabelled KITTI raw scans."""
    return _require(SHARED_DATA / "kitti-raw-2011_09_26" / "velodyne")
