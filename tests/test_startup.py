"""Odometry covariances while a start from a zero-velocity prediction settles (odom.startup)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import start_at_speed
from odom.config import StartupConfig
from odom.startup import StartupUncertainty


def _step(trans_m: float, rot_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    a = np.radians(rot_deg)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [trans_m * 0.6, trans_m * 0.8, 0.0]
    return T


def test_the_correction_squared_is_added_until_the_prediction_holds() -> None:
    s = StartupUncertainty(StartupConfig(settle_m=0.1, settle_frames=3))
    extra = s.extra_covariance(_step(1.0, rot_deg=2.0))
    np.testing.assert_allclose(extra, np.diag([np.radians(2.0) ** 2] * 3 + [1.0] * 3), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(np.diag(s.extra_covariance(_step(0.05)))[3:], [0.0025] * 3, rtol=1e-12)
    np.testing.assert_allclose(np.diag(s.extra_covariance(_step(0.2)))[3:], [0.04] * 3, rtol=1e-12)  # resets the run
    assert not s.settled and s.frames_raised == 3
    for _ in range(2):
        assert s.extra_covariance(_step(0.08))[3, 3] == pytest.approx(0.0064)
    assert not s.settled
    assert s.extra_covariance(_step(0.09))[3, 3] == pytest.approx(0.0081)  # the third in a row still counts
    assert s.settled and s.settled_at == 6 and s.frames_raised == 6
    np.testing.assert_array_equal(s.extra_covariance(_step(3.0)), np.zeros((6, 6)))  # settled for good
    assert s.frames_raised == 6


def test_switched_off_nothing_is_added() -> None:
    s = StartupUncertainty(StartupConfig(enabled=False))
    assert s.settled and s.frames_raised == 0
    np.testing.assert_array_equal(s.extra_covariance(_step(2.0)), np.zeros((6, 6)))


def _fast_start(tmp_path: Path, enabled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(poses, ground truth, per-frame translation variance [m^2, trace] of the odometry factors,
    frames raised) of the odometry-only learned front end on a synthetic drive that starts at
    10-12 m/s, so that the first prediction (zero motion) is ~1.1 m off."""
    def configure(cfg) -> None:
        cfg.odometry.startup.enabled = enabled

    fe, seq = start_at_speed(tmp_path / "cache", "start", (10, 12), configure)
    poses = np.array([fe.process(seq[k]).pose for k in range(25)])
    variance = np.array([np.trace(f.covariance[3:, 3:]) for f in fe.backend.odometry_factors])  # (24,)
    return poses, seq.gt_poses[:25], variance, fe.summary().startup_frames


def _translation_errors(poses: np.ndarray, gt: np.ndarray) -> np.ndarray:
    steps = [np.linalg.inv(np.linalg.inv(gt[i]) @ gt[i + 1]) @ np.linalg.inv(poses[i]) @ poses[i + 1]
             for i in range(len(poses) - 1)]
    return np.array([np.linalg.norm(E[:3, 3]) for E in steps])


def test_a_start_at_speed_gets_honest_covariances(tmp_path: Path) -> None:
    # Measured: frame 1 is 0.080 m off. Its registration covariance says 0.018 m (4.5 sigma); with
    # its ~1.1 m correction added, 0.05 sigma. The model settled after 6 frames. Without loop
    # closures the chain is the same either way: only the factors' weights change.
    poses, gt, var_on, raised = _fast_start(tmp_path, True)
    poses_off, _, var_off, raised_off = _fast_start(tmp_path, False)
    np.testing.assert_allclose(poses, poses_off, atol=1e-9)
    err = _translation_errors(poses, gt)
    assert err[0] > 0.05  # the start is really off
    assert err[0] / np.sqrt(var_off[0]) > 3.0  # over-confident without the start-up term
    assert err[0] / np.sqrt(var_on[0]) < 1.0
    assert np.all(err[:raised] / np.sqrt(var_on[:raised]) < 2.0)
    assert 3 <= raised <= 10 and raised_off == 0
    np.testing.assert_allclose(var_on[raised:], var_off[raised:], rtol=1e-12)  # nothing changes once settled
