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
    "metrics/reinit",
    "log/reinitialisations",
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


def start_at_speed(cache: Path, name: str, speed_mps: tuple[float, float], configure=None):
    """(odometry-only learned front end, its sequence): a 60 m synthetic drive that starts at
    `speed_mps` (min, max), so that the first prediction (zero motion) is a full step off. Keyframes
    and loop closure are off; `configure(cfg)` may change the config before the front end is built."""
    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.datasets.synthetic import SyntheticConfig
    from odom.learned import LearnedFrontend

    syn = SyntheticConfig(length_m=60, speed_min_mps=speed_mps[0], speed_max_mps=speed_mps[1], azimuth_steps=1000)
    seq = get_sequence(f"synthetic/{name}", synthetic_config=syn, cache_dir=cache)
    cfg = load_config(None)
    cfg.odometry.keyframes.enabled = False
    cfg.mapping.loop_closure.enabled = False
    if configure is not None:
        configure(cfg)
    return LearnedFrontend(cfg), seq
