"""End to end: tools/run_sequence.py on the real KITTI 01 sample, and error reporting."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from odom.trajectory import read_kitti_poses

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "run_sequence.py"


def run_tool(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args, "--no-progress"], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


@pytest.fixture(scope="module")
def kiss_run(kitti_root: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("kiss") / "run"
    proc = run_tool("kitti/01", "--data-root", str(kitti_root), "--method", "kiss-icp", "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_kiss_icp_on_kitti01_metrics(kiss_run: Path) -> None:
    m = json.loads((kiss_run / "metrics.json").read_text())
    assert m["method"] == "kiss-icp" and m["frames"] == 40
    # kiss-icp measured 0.047 deg / 3.8 cm here; the bound is 0.06 deg / 5 cm.
    assert m["rpe_rot_deg"] <= 0.06
    assert m["rpe_trans_m"] <= 0.05
    assert m["kitti_t_rel_pct"] is None  # 39 m is shorter than the devkit's 100 m segments
    assert 35.0 < m["path_m"] < 45.0
    assert m["ate_rmse_m"] < 0.2
    # rpe_per_frame.csv holds the per-frame errors the RPE means average
    from odom.metrics import read_rpe_per_frame

    rot, trans = read_rpe_per_frame(kiss_run / "rpe_per_frame.csv")
    assert rot.shape == trans.shape == (39,)
    assert abs(rot.mean() - m["rpe_rot_deg"]) < 1e-8 and abs(trans.mean() - m["rpe_trans_m"]) < 1e-8


def test_kiss_icp_outputs(kiss_run: Path, kitti_root: Path) -> None:
    for name in ("poses_kitti.txt", "poses_tum.txt", "metrics.json", "config.yaml", "report.md", "trajectory.png"):
        assert (kiss_run / name).is_file(), name
    est = read_kitti_poses(kiss_run / "poses_kitti.txt")
    gt = read_kitti_poses(kitti_root / "poses" / "01.txt")
    assert est.shape == (40, 4, 4)
    # Written in the camera frame: directly comparable with KITTI's poses/01.txt.
    assert np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3]) < 1.0
    tum = np.loadtxt(kiss_run / "poses_tum.txt", ndmin=2)  # stamp tx ty tz qx qy qz qw
    np.testing.assert_allclose(tum[:, 1:4], est[:, :3, 3], atol=1e-6)
    assert (kiss_run / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_missing_sequence_is_one_clear_line(kitti_root: Path, tmp_path: Path) -> None:
    proc = run_tool("kitti/05", "--data-root", str(kitti_root), "--method", "kiss-icp", "--output", str(tmp_path))
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "sequence '05' not found" in lines[0] and "01" in lines[0]


def test_bad_scan_midway_keeps_one_pose_per_frame(kitti_root: Path, tmp_path: Path) -> None:
    import shutil

    src = kitti_root / "sequences" / "01"
    dst = tmp_path / "kitti" / "sequences" / "01"
    (dst / "velodyne").mkdir(parents=True)
    for i in range(8):
        shutil.copy(src / "velodyne" / f"{i:06d}.bin", dst / "velodyne")
    shutil.copy(src / "calib.txt", dst)
    bad = dst / "velodyne" / "000004.bin"
    bad.write_bytes(bad.read_bytes()[:1001])
    (tmp_path / "kitti" / "poses").mkdir()
    (tmp_path / "kitti" / "poses" / "01.txt").write_text(
        "\n".join((kitti_root / "poses" / "01.txt").read_text().splitlines()[:8]) + "\n")
    out = tmp_path / "out"
    proc = run_tool("kitti/01", "--data-root", str(tmp_path / "kitti"), "--method", "kiss-icp", "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "000004.bin" in proc.stderr and "multiple of 16" in proc.stderr
    assert "assuming 10 Hz" in proc.stderr
    est = read_kitti_poses(out / "poses_kitti.txt")
    assert est.shape == (8, 4, 4)
    m = json.loads((out / "metrics.json").read_text())
    assert m["fallbacks"] == 1
    assert m["rpe_trans_m"] < 0.2  # the skipped frame is bridged by the motion model


def test_apply_run_options_sets_the_switches_in_place() -> None:
    from odom.config import apply_run_options, load_config

    cfg = load_config(None)
    assert apply_run_options(cfg) is cfg and cfg.odometry.refine and cfg.odometry.keyframes.enabled
    only = apply_run_options(load_config(None), "rienet-only")
    assert only.odometry.method == "rienet-only" and only.odometry.refine is False  # never refines
    off = apply_run_options(load_config(None), refine=False, keyframes=False, loop_closure=False)
    assert off.odometry.method == "rienet" and off.odometry.refine is False
    assert off.odometry.keyframes.enabled is False and off.mapping.loop_closure.enabled is False


def test_dropped_frames_run_and_record_which(kitti_root: Path, tmp_path: Path) -> None:
    from odom.datasets import drop_frames

    out = tmp_path / "drop"
    proc = run_tool("kitti/01", "--data-root", str(kitti_root), "--method", "kiss-icp", "--drop-frames", "0.3",
                    "--drop-seed", "1", "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    kept = drop_frames(range(40), 0.3, seed=1)
    assert [int(x) for x in (out / "frames.txt").read_text().split()] == kept
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == len(kept) == 29
    assert read_kitti_poses(out / "poses_kitti.txt").shape == (29, 4, 4)
    # the ground truth written beside the poses is that of the kept frames, re-anchored on the first
    gt_all = read_kitti_poses(kitti_root / "poses" / "01.txt")
    gt_kept = read_kitti_poses(out / "gt_poses_kitti.txt")
    np.testing.assert_allclose(gt_kept, np.linalg.inv(gt_all[kept[0]]) @ gt_all[kept], atol=1e-6)
    # measured: 0.0562 deg / 4.05 cm per motion over the gaps
    assert m["rpe_rot_deg"] < 0.07 and m["rpe_trans_m"] < 0.05
    bad = run_tool("kitti/01", "--data-root", str(kitti_root), "--drop-frames", "1.0", "--output", str(tmp_path / "bad"))
    assert bad.returncode == 1
    lines = bad.stderr.strip().splitlines()
    assert len(lines) == 1 and "--drop-frames 1.0" in lines[0]
