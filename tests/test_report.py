"""Run reports and the comparison tool on synthetic trajectories with known errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from odom.errors import DatasetError
from odom.frontend import FrontendSummary
from odom.metrics import (FallbackCounts, RunMetrics, evaluate_trajectory, paired_difference, relative_pose_errors,
                          write_rpe_per_frame)
from odom.report import ReportData, comparison_table, load_result, write_comparison, write_report
from odom.trajectory import write_kitti_poses

REPO = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _loop_trajectory(frames: int, radius: float) -> np.ndarray:
    """(F, 4, 4) a circle in the x-y plane, heading along the tangent."""
    theta = np.linspace(0.0, 1.8 * np.pi, frames)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 3] = radius * np.sin(theta)
    poses[:, 1, 3] = radius * (1.0 - np.cos(theta))
    c, s = np.cos(theta), np.sin(theta)
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    return poses


def _drifting(gt: np.ndarray, scale: float) -> np.ndarray:
    est = gt.copy()
    est[:, :3, 3] *= scale  # 1 + x scale error = x * 100 % t_rel
    return est


def _check_png(path: Path, min_h: int = 400, min_w: int = 400) -> None:
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(path)
    assert img.shape[0] >= min_h and img.shape[1] >= min_w, img.shape


@pytest.fixture(scope="module")
def long_run() -> ReportData:
    gt = _loop_trajectory(300, radius=50.0)  # ~283 m path
    est = _drifting(gt, 1.02)
    metrics = evaluate_trajectory(gt, est)
    w = np.linspace(0.2, 0.8, len(gt))
    w[::7] = np.nan
    return ReportData(
        method="rienet",
        sequence="synthetic-loop",
        est_poses=est,
        timestamps=np.arange(len(gt)) * 0.1,
        gt_poses=gt,
        keyframe_indices=list(range(0, 300, 10)),
        loop_pairs=[(0, 290), (10, 280)],
        mean_inlier_weight=w,
        trajectory_metrics=metrics,
        run_metrics=RunMetrics.from_trajectory_metrics(
            metrics, method="rienet", seconds_per_frame=0.1234, peak_rss_mb=812.0,
            frontend=FrontendSummary(fallbacks=3, fallback_reasons=FallbackCounts(no_better_fit=2, off_motion_model=1)),
        ),
    )


def test_report_files_and_numbers(tmp_path: Path, long_run: ReportData) -> None:
    paths = write_report(tmp_path, long_run)
    for png in (paths.trajectory_png, paths.errors_png, paths.inliers_png):
        _check_png(png)
    m = long_run.trajectory_metrics
    assert m is not None and m.kitti_t_rel_pct is not None
    assert 0.5 < m.kitti_t_rel_pct < 2.0  # 2 % scale drift on chords shorter than the arcs
    text = paths.report_md.read_text()
    assert f"| KITTI t_rel [%] | {m.kitti_t_rel_pct:.3f} |" in text
    assert f"| ATE RMSE [m] | {m.ate_rmse_m:.3f} |" in text
    assert "| keyframes | 30 |" in text
    assert "| loop closures | 2 |" in text
    assert "| fallbacks (RIENet's estimate not used) | 3 |" in text
    assert "| fallback reasons | no_better_fit 2, off_motion_model 1 |" in text
    assert "| seconds per frame | 0.1234 |" in text
    assert "| total run time [s] | 37.0 |" in text  # 300 frames x 0.1234 s
    assert "| peak RSS [MiB] | 812 |" in text
    assert f"| mean inlier weight | {np.nanmean(long_run.mean_inlier_weight):.3f} |" in text
    assert "| 200 |" in text  # per-segment-length row (path ~283 m: 100 and 200 m segments)
    # ~0.94 m per 0.1 s frame: the segments' speeds fall in the 8 and 10 m/s bins
    assert [b.speed_mps for b in m.speed_bins if b.plotted] == [8.0, 10.0]
    bin10 = m.speed_bins[1]
    assert f"| 10 ± 2 | {bin10.t_rel_pct:.3f} | {bin10.r_rel_deg_per_100m:.3f} | {bin10.count} |" in text
    assert "![errors](errors.png)" in text


def test_short_run_without_weights_notes_what_is_missing(tmp_path: Path) -> None:
    gt = _loop_trajectory(40, radius=5.0)  # ~28 m: no devkit segment
    est = _drifting(gt, 1.01)
    data = ReportData(
        method="kiss-icp",
        sequence="short",
        est_poses=est,
        timestamps=np.arange(40) * 0.1,
        gt_poses=gt,
        mean_inlier_weight=np.full(40, np.nan),
        trajectory_metrics=evaluate_trajectory(gt, est),
    )
    assert not data.has_inlier_weights
    paths = write_report(tmp_path, data)
    for png in (paths.trajectory_png, paths.errors_png, paths.inliers_png):
        _check_png(png)
    text = paths.report_md.read_text()
    assert "| KITTI t_rel [%] | n/a |" in text
    assert "KITTI devkit errors not available" in text
    assert "| mean inlier weight | n/a |" in text


def test_report_without_ground_truth(tmp_path: Path) -> None:
    est = _loop_trajectory(20, radius=3.0)
    paths = write_report(tmp_path, ReportData("kiss-icp", "folder", est, np.arange(20) * 0.1))
    _check_png(paths.errors_png)
    assert "No ground truth" in paths.report_md.read_text()


def test_report_rejects_mismatched_ground_truth() -> None:
    est = _loop_trajectory(20, radius=3.0)
    with pytest.raises(DatasetError):
        ReportData("x", "y", est, np.arange(20) * 0.1, gt_poses=est[:10])


def _fake_result(folder: Path, method: str, gt: np.ndarray, scale: float, with_gt: bool) -> RunMetrics:
    folder.mkdir(parents=True)
    est = _drifting(gt, scale)
    traj = evaluate_trajectory(gt, est)
    metrics = RunMetrics.from_trajectory_metrics(traj, method=method, seconds_per_frame=0.05,
                                                 frontend=FrontendSummary(fallbacks=0))
    metrics.to_json(folder / "metrics.json")
    write_rpe_per_frame(folder / "rpe_per_frame.csv", traj)
    write_kitti_poses(folder / "poses_kitti.txt", est)
    if with_gt:
        write_kitti_poses(folder / "gt_poses_kitti.txt", gt)
    return metrics


def test_compare_tool_names_both_methods(tmp_path: Path) -> None:
    gt = _loop_trajectory(200, radius=40.0)
    m_rienet = _fake_result(tmp_path / "rienet_01", "rienet", gt, 1.01, with_gt=True)
    m_kiss = _fake_result(tmp_path / "kiss_01", "kiss-icp", gt, 1.03, with_gt=False)
    out = tmp_path / "cmp"
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "compare.py"), str(tmp_path / "rienet_01"),
         str(tmp_path / "kiss_01"), "--output", str(out)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    table = (out / "comparison.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| rienet |") or line.startswith("| kiss-icp |")]
    assert len(rows) == 2
    assert f"{m_rienet.kitti_t_rel_pct:.3f}" in rows[0] and f"{m_kiss.kitti_t_rel_pct:.3f}" in rows[1]
    assert m_kiss.kitti_t_rel_pct > m_rienet.kitti_t_rel_pct
    # the second run paired with the first against the ground truth of the folder that has it
    d = paired_difference(*relative_pose_errors(gt, _drifting(gt, 1.01)), *relative_pose_errors(gt, _drifting(gt, 1.03)))
    assert d.trans_m > 0.0
    assert f"kiss-icp − rienet: rotation {d.rot_deg:+.5f} ± {d.rot_se_deg:.5f} deg, translation {d.trans_m:+.5f} ± {d.trans_se_m:.5f} m per frame (199 frame pairs)" in table
    _check_png(out / "comparison.png")
    assert load_result(tmp_path / "kiss_01").gt_poses is None
    # a folder without per-frame RPE is named, not paired
    (tmp_path / "kiss_01" / "rpe_per_frame.csv").unlink()
    md, _ = write_comparison(tmp_path / "cmp2", [tmp_path / "rienet_01", tmp_path / "kiss_01"])
    assert "- kiss-icp: not paired (no rpe_per_frame.csv)" in md.read_text()
    md, _ = write_comparison(tmp_path / "cmp3", [tmp_path / "kiss_01", tmp_path / "rienet_01"])
    assert "Per-frame RPE not paired: the first run, kiss_01, has no rpe_per_frame.csv." in md.read_text()


def test_compare_tool_fails_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "compare.py"), str(tmp_path / "missing"), "--output", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert len(proc.stdout.strip().splitlines()) == 1 and "not found" in proc.stdout


def test_comparison_table_marks_duplicate_methods(tmp_path: Path) -> None:
    gt = _loop_trajectory(50, radius=10.0)
    _fake_result(tmp_path / "a", "rienet", gt, 1.0, with_gt=False)
    _fake_result(tmp_path / "b", "rienet", gt, 1.05, with_gt=False)
    table = comparison_table([load_result(tmp_path / "a"), load_result(tmp_path / "b")])
    assert "| rienet | a |" in table and "| rienet | b |" in table
