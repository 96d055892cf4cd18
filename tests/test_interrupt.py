"""Ctrl-C during a run: the first stops it after the frame in progress and finishes it on the frames
done; a second aborts at once, keeping the poses written so far."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from odom.config import load_config
from odom.datasets import FrameSelection, get_sequence
from odom.datasets.synthetic import SyntheticConfig
from odom.pipeline import OdometryPipeline
from odom.trajectory import read_frame_indices, read_kitti_poses

REPO = Path(__file__).resolve().parents[1]
SYN = SyntheticConfig(length_m=50, azimuth_steps=1000)  # 74 frames, generated in ~3 s


class InterruptOnRead:
    """A sequence that sends SIGINT to this process when one of the given frames is read (as often
    as `frames` says), as a user's Ctrl-C in the middle of that frame would."""

    def __init__(self, seq, frames: dict[int, int]) -> None:
        self._seq, self._frames = seq, frames
        self.name = seq.name

    def __len__(self) -> int:
        return len(self._seq)

    def __getitem__(self, index: int):
        frame = self._seq[index]
        for _ in range(self._frames.get(index, 0)):
            os.kill(os.getpid(), signal.SIGINT)
        return frame

    @property
    def timestamps(self) -> np.ndarray:
        return self._seq.timestamps

    @property
    def gt_poses(self) -> np.ndarray | None:
        return self._seq.gt_poses

    @property
    def calibration(self):
        return self._seq.calibration


@pytest.fixture(scope="module")
def short_sequence(tmp_path_factory):
    return get_sequence("synthetic/interrupt", None, synthetic_config=SYN, cache_dir=tmp_path_factory.mktemp("cache"))


def _config(method: str):
    cfg = load_config(None)
    cfg.odometry.method = method
    cfg.data.synthetic = SYN
    return cfg


@pytest.mark.parametrize("method", ["kiss-icp", "rienet"])
def test_first_interrupt_finishes_the_run_on_the_frames_done(short_sequence, tmp_path: Path, method: str) -> None:
    n_total, stop_at = len(short_sequence), 11  # SIGINT while frame 11 is read: frames 0..11 are done
    out = tmp_path / "stopped"
    result = OdometryPipeline(InterruptOnRead(short_sequence, {stop_at: 1}), _config(method), out, progress=False,
                              stop_on_interrupt=True).run()
    done = stop_at + 1
    assert result.interrupted and result.frames_requested == n_total == 74
    assert result.poses.shape == (done, 4, 4) and result.metrics.frames == done
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is put back

    # The files are of the frames done: poses, ground truth, frames.txt, metrics and report.
    assert read_kitti_poses(out / "poses_kitti.txt").shape == (done, 4, 4)
    assert len((out / "poses_tum.txt").read_text().splitlines()) == done
    assert read_kitti_poses(out / "gt_poses_kitti.txt").shape == (done, 4, 4)
    assert read_frame_indices(out / "frames.txt") == list(range(done))
    assert json.loads((out / "metrics.json").read_text())["frames"] == done
    assert f"stopped by Ctrl-C after {done} of {n_total} frames" in (out / "report.md").read_text()
    assert not list(out.glob("*.tmp"))

    # ... and they are what a run of those frames alone gives.
    ref = OdometryPipeline(FrameSelection(short_sequence, range(done)), _config(method), tmp_path / "ref",
                           progress=False).run()
    assert not ref.interrupted
    np.testing.assert_allclose(result.poses, ref.poses, atol=1e-9)
    assert result.metrics.rpe_rot_deg == pytest.approx(ref.metrics.rpe_rot_deg, abs=1e-9)
    assert result.metrics.rpe_trans_m == pytest.approx(ref.metrics.rpe_trans_m, abs=1e-9)
    assert result.metrics.ate_rmse_m == pytest.approx(ref.metrics.ate_rmse_m, abs=1e-9)
    assert result.metrics.rpe_trans_m < 0.05  # and a real odometry run: measured ~1 cm per frame
    if method == "rienet":
        assert (out / "map.ply").is_file() and result.summary.keyframes == ref.summary.keyframes >= 1
        assert result.metrics.frontend is result.summary


def test_second_interrupt_aborts_and_keeps_the_poses_written(short_sequence, tmp_path: Path) -> None:
    out = tmp_path / "aborted"
    pipeline = OdometryPipeline(InterruptOnRead(short_sequence, {5: 2}), _config("kiss-icp"), out, progress=False,
                                stop_on_interrupt=True)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run()
    # Both came while frame 5 was read: frames 0..4 had been written, frame by frame.
    assert read_kitti_poses(out / "poses_kitti.txt").shape == (5, 4, 4)
    assert not (out / "metrics.json").exists()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_without_stop_on_interrupt_ctrl_c_raises(short_sequence, tmp_path: Path) -> None:
    pipeline = OdometryPipeline(InterruptOnRead(short_sequence, {3: 1}), _config("kiss-icp"), tmp_path / "lib",
                                progress=False)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run()
    assert read_kitti_poses(tmp_path / "lib" / "poses_kitti.txt").shape == (3, 4, 4)


def test_ctrl_c_in_run_sequence_finishes_with_exit_code_130(short_sequence, tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"data:\n  cache_dir: {tmp_path / 'cache'}\n  synthetic:\n    length_m: 50\n    azimuth_steps: 1000\n")
    out = tmp_path / "cli"
    cmd = [sys.executable, str(REPO / "tools" / "run_sequence.py"), "synthetic/interrupt", "--config", str(cfg),
           "--method", "kiss-icp", "--output", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    poses = out / "poses_kitti.txt"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if poses.is_file() and len(poses.read_text().splitlines()) >= 5:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr[-2000:]
    done = json.loads((out / "metrics.json").read_text())["frames"]
    assert 5 <= done < len(short_sequence)  # the same sequence: name and settings
    assert f"stopped by Ctrl-C after {done} of {len(short_sequence)} frames" in stdout
    assert "Ctrl-C again to abort" in stderr
    assert read_kitti_poses(poses).shape == (done, 4, 4)
    assert read_frame_indices(out / "frames.txt") == list(range(done))
    # evaluate.py scores the stopped run against the matching ground-truth lines, by its frames.txt
    # (--calib: in the LiDAR frame, as the run measures)
    (root,) = (tmp_path / "cache" / "synthetic").glob("interrupt-*")  # the settings' own cache folder
    ev = subprocess.run([sys.executable, str(REPO / "tools" / "evaluate.py"), str(root / "poses" / "interrupt.txt"),
                         str(poses), "--calib", str(root / "sequences" / "interrupt" / "calib.txt"), "--json",
                         str(tmp_path / "ev.json")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert ev.returncode == 0, ev.stderr
    scored = json.loads((tmp_path / "ev.json").read_text())
    ran = json.loads((out / "metrics.json").read_text())
    assert scored["frames"] == done
    assert scored["rpe_trans_m"] == pytest.approx(ran["rpe_trans_m"], rel=1e-6)


def test_interrupt_of_a_frame_selection_lists_the_source_frames_done(short_sequence, tmp_path: Path) -> None:
    # every second frame (--frames 0:74:2); the SIGINT comes while source frame 20 (the 11th kept) is read
    selection = FrameSelection(InterruptOnRead(short_sequence, {20: 1}), range(0, len(short_sequence), 2))
    out = tmp_path / "sel"
    result = OdometryPipeline(selection, _config("kiss-icp"), out, progress=False, stop_on_interrupt=True).run()
    assert result.interrupted and result.poses.shape == (11, 4, 4)
    assert read_frame_indices(out / "frames.txt") == list(range(0, 22, 2))
    expected_gt = FrameSelection(short_sequence, range(0, 22, 2)).gt_poses
    np.testing.assert_allclose(read_kitti_poses(out / "gt_poses_kitti.txt"),
                               read_kitti_poses(_written_kitti(tmp_path, expected_gt, selection)), atol=1e-9)


def _written_kitti(tmp_path: Path, poses_lidar: np.ndarray, seq) -> Path:
    """`poses_lidar` written as the pipeline writes ground truth (camera frame with the calibration)."""
    from odom.trajectory import lidar_to_camera, write_kitti_poses

    path = tmp_path / "expected_gt.txt"
    calib = seq.calibration
    write_kitti_poses(path, lidar_to_camera(poses_lidar, calib.Tr) if calib is not None else poses_lidar)
    return path
