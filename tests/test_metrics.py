"""Metrics: hand-computed devkit cases, agreement with kiss-icp on real KITTI GT, ATE, RPE, evaluate tool."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from odom.errors import DatasetError
from odom.frontend import FrontendSummary
from odom.metrics import (
    KITTI_LENGTHS_M,
    FallbackCounts,
    FallbackReason,
    LoopClosureErrors,
    OdometryFactorErrors,
    SUMMARY_KEYS,
    RunMetrics,
    StageTimes,
    absolute_trajectory_error,
    combine_sequences,
    end_position_error,
    evaluate_trajectory,
    kitti_devkit_errors,
    paired_difference,
    peak_rss_mb,
    read_rpe_per_frame,
    write_rpe_per_frame,
    relative_pose_errors,
)
from odom.trajectory import cumulative_distance, read_kitti_poses, write_kitti_poses

REPO = Path(__file__).resolve().parents[1]
EVALUATE = REPO / "tools" / "evaluate.py"
RUN_METRICS_KEYS = {
    "method", "frames", "path_m", "kitti_t_rel_pct", "kitti_r_rel_deg_per_100m", "ate_rmse_m",
    "rpe_rot_deg", "rpe_trans_m", "seconds_per_frame", "peak_rss_mb", "keyframes", "loop_closures",
    "fallbacks", "graph_recoveries", "mean_inlier_weight", "kitti_reason",
}  # fmt: skip


def pose(R: np.ndarray | None = None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def straight_line(n: int, step_m: float = 1.0) -> np.ndarray:
    """(n, 4, 4) identity rotations moving along x."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = step_m * np.arange(n)
    return poses


def integrate(rel: np.ndarray) -> np.ndarray:
    """Chain relative motions (F-1, 4, 4) into poses (F, 4, 4) starting at identity."""
    out = [np.eye(4)]
    for T in rel:
        out.append(out[-1] @ T)
    return np.array(out)


def devkit_segments(gt: np.ndarray) -> list[tuple[int, int, float]]:
    """Literal devkit segment selection (first frame with dist > dist[first] + len), as a reference."""
    dist = cumulative_distance(gt)
    segs = []
    for first in range(0, len(gt), 10):
        for length in KITTI_LENGTHS_M:
            after = np.nonzero(dist > dist[first] + length)[0]
            if len(after):
                segs.append((first, int(after[0]), length))
    return segs


@pytest.fixture(scope="module")
def gt08(kitti_gt_poses_dir: Path) -> np.ndarray:
    return read_kitti_poses(kitti_gt_poses_dir / "08.txt")


# --- hand-computed devkit cases -------------------------------------------------------------


def test_scale_drift_on_straight_km_gives_one_percent() -> None:
    gt = straight_line(1001)  # 1 km, 1 m per frame: distances are exact integers
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    res = kitti_devkit_errors(gt, est)
    # Devkit ends a segment at the first frame strictly beyond start + L, i.e. L + 1 m later
    # here; the error over that stretch is 1 % of it, divided by the nominal L.
    expected = np.mean([(last - first) / length for first, last, length in devkit_segments(gt)])
    assert res.t_rel_pct == pytest.approx(expected, rel=1e-12)
    assert res.t_rel_pct == pytest.approx(1.0, abs=0.01)
    assert res.r_rel_deg_per_100m == 0.0
    assert [s.length_m for s in res.segments] == list(KITTI_LENGTHS_M)
    # starts 0, 10, ... with start + L + 1 <= 1000
    assert [s.count for s in res.segments] == [len(range(0, 1000 - int(L), 10)) for L in KITTI_LENGTHS_M]
    for s in res.segments:
        assert s.t_rel_pct == pytest.approx((s.length_m + 1) / s.length_m, rel=1e-12)


def test_yaw_drift_on_straight_path_gives_known_r_rel() -> None:
    n = 1001
    yaw_deg = 0.01  # extra yaw per 1 m frame => 1 deg/100 m
    gt = straight_line(n)
    step = pose(Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix(), (1.0, 0.0, 0.0))
    est = integrate(np.repeat(step[None], n - 1, axis=0))
    res = kitti_devkit_errors(gt, est)
    per_length = {L: yaw_deg * (L + 1) / L * 100.0 for L in KITTI_LENGTHS_M}
    counts = {L: len(range(0, 1000 - int(L), 10)) for L in KITTI_LENGTHS_M}
    expected = sum(per_length[L] * counts[L] for L in KITTI_LENGTHS_M) / sum(counts.values())
    assert res.r_rel_deg_per_100m == pytest.approx(expected, rel=1e-9)
    assert res.r_rel_deg_per_100m == pytest.approx(1.0, abs=0.01)
    for s in res.segments:
        assert s.r_rel_deg_per_100m == pytest.approx(per_length[s.length_m], rel=1e-9)
    assert res.t_rel_pct > 0.0  # the estimate curls away from the line


def test_identical_and_rigidly_moved_trajectories_give_zero() -> None:
    rel = pose(Rotation.from_euler("zyx", [0.3, 0.05, -0.02], degrees=True).as_matrix(), (1.2, 0.1, 0.0))
    gt = integrate(np.repeat(rel[None], 400, axis=0))
    m = evaluate_trajectory(gt, gt)
    assert m.kitti_t_rel_pct == pytest.approx(0.0, abs=1e-9)
    assert m.kitti_r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    assert m.ate_rmse_m == pytest.approx(0.0, abs=1e-9)
    assert m.rpe_rot_deg == pytest.approx(0.0, abs=1e-9)
    assert m.rpe_trans_m == pytest.approx(0.0, abs=1e-9)
    # Same trajectory expressed in another world frame: nothing changes after alignment.
    A = pose(Rotation.from_euler("zyx", [40.0, -10.0, 5.0], degrees=True).as_matrix(), (5.0, -3.0, 2.0))
    m2 = evaluate_trajectory(gt, A @ gt)
    assert m2.kitti_t_rel_pct == pytest.approx(0.0, abs=1e-7)
    assert m2.kitti_r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-7)
    assert m2.ate_rmse_m == pytest.approx(0.0, abs=1e-6)
    assert m2.rpe_trans_m == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(m2.alignment @ A, np.eye(4), atol=1e-8)


# --- ATE and RPE ----------------------------------------------------------------------------


def test_ate_of_known_offset_survives_alignment() -> None:
    gt = straight_line(100)
    est = gt.copy()
    d = 0.25
    est[:, 2, 3] = d * np.array([1.0, -1.0, -1.0, 1.0] * 25)  # zero mean, uncorrelated with x
    A = pose(Rotation.from_euler("z", 30.0, degrees=True).as_matrix(), (3.0, 4.0, 0.0))
    ate, per_frame, _ = absolute_trajectory_error(gt, A @ est)
    assert ate == pytest.approx(d, rel=1e-9)
    np.testing.assert_allclose(per_frame, d, rtol=1e-9)


def test_end_error_is_the_drift_with_first_poses_coincident() -> None:
    n = 101  # 100 m along x, 1 m per frame
    yaw_deg = 0.01
    gt = straight_line(n)
    step = pose(Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix(), (1.0, 0.0, 0.0))
    est = integrate(np.repeat(step[None], n - 1, axis=0))
    # Chord of an arc of 100 m with total turn 1 deg (heading after step k is k * yaw).
    heading = np.radians(yaw_deg) * np.arange(n - 1)
    end = np.array([np.cos(heading).sum(), np.sin(heading).sum()])
    expected = np.hypot(end[0] - 100.0, end[1])
    assert expected == pytest.approx(0.864, abs=1e-3)
    # Expressed in any other world frame the anchored end error is the same.
    A = pose(Rotation.from_euler("zyx", [70.0, 3.0, -2.0], degrees=True).as_matrix(), (9.0, -4.0, 1.0))
    assert end_position_error(gt, est) == pytest.approx(expected, rel=1e-9)
    assert end_position_error(gt, A @ est) == pytest.approx(expected, rel=1e-9)
    assert evaluate_trajectory(gt, A @ est).end_error_m == pytest.approx(expected, rel=1e-9)
    # ATE's alignment spreads the same drift out: well below the end error.
    assert absolute_trajectory_error(gt, est)[0] < 0.5 * expected


def test_rpe_per_frame_known_values() -> None:
    gt = straight_line(5)
    est = gt.copy()
    est[3:, 0, 3] += 0.1  # frame 2 -> 3 overshoots by 10 cm
    est[4, :3, :3] = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()  # frame 3 -> 4 turns 2 deg
    rot, trans = relative_pose_errors(gt, est)
    assert rot.shape == trans.shape == (4,)
    np.testing.assert_allclose(rot, [0.0, 0.0, 0.0, 2.0], atol=1e-9)
    assert trans[:3] == pytest.approx([0.0, 0.0, 0.1], abs=1e-12)
    # E = inv(dT_est) @ dT_gt: t_E = R_est^T (t_gt - t_est), t_gt = t_est = 1 m forward -> 0
    assert trans[3] == pytest.approx(0.0, abs=1e-12)
    m = evaluate_trajectory(gt, est)
    assert m.rpe_rot_deg == pytest.approx(0.5, abs=1e-9)
    assert m.rpe_trans_m == pytest.approx(0.025, abs=1e-12)
    assert m.ate_per_frame_m.shape == (5,)
    assert m.path_lengths_m == pytest.approx([0, 1, 2, 3, 4])


def test_paired_difference_known_values() -> None:
    """b moves pose 6 of 11 by 3 cm: the motions 5 -> 6 and 6 -> 7 each err by 3 cm, and a (the
    ground truth itself) errs nowhere. Mean over 10 pairs 0.006 m, standard error from the
    sample spread of [0, ..., 0.03, 0.03, ..., 0]."""
    gt = straight_line(11)
    b = gt.copy()
    b[6, 1, 3] += 0.03
    rpe_a, rpe_b = relative_pose_errors(gt, gt), relative_pose_errors(gt, b)
    d = paired_difference(*rpe_a, *rpe_b)
    assert d.pairs == 10
    assert d.trans_m == pytest.approx(0.006, abs=1e-12)
    diffs = np.array([0.0] * 5 + [0.03, 0.03] + [0.0] * 3)
    assert d.trans_se_m == pytest.approx(diffs.std(ddof=1) / np.sqrt(10), rel=1e-9)
    assert d.rot_deg == pytest.approx(0.0, abs=1e-9) and d.rot_se_deg == pytest.approx(0.0, abs=1e-9)
    # swapped: the same difference with the opposite sign
    back = paired_difference(*rpe_b, *rpe_a)
    assert back.trans_m == pytest.approx(-0.006, abs=1e-12) and back.trans_se_m == pytest.approx(d.trans_se_m)


def test_paired_difference_rejects_short_or_unequal_input() -> None:
    with pytest.raises(DatasetError, match="at least 2 frame pairs"):
        paired_difference(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    with pytest.raises(DatasetError, match="different lengths"):
        paired_difference(np.zeros(4), np.zeros(4), np.zeros(3), np.zeros(4))


def test_rpe_per_frame_csv_round_trip_and_bad_files(tmp_path: Path) -> None:
    gt = straight_line(6)
    est = gt.copy()
    est[3:, 0, 3] += 0.1
    traj = evaluate_trajectory(gt, est)
    path = tmp_path / "rpe_per_frame.csv"
    write_rpe_per_frame(path, traj)
    rot, trans = read_rpe_per_frame(path)
    np.testing.assert_allclose(trans, [0.0, 0.0, 0.1, 0.0, 0.0], atol=1e-9)
    assert rot.shape == (5,) and trans.mean() == pytest.approx(traj.rpe_trans_m, abs=1e-9)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:3] + ["7,0.1,0.2"] + lines[4:]) + "\n")
    with pytest.raises(DatasetError, match=r"rpe_per_frame.csv: line 4: expected '2,<deg>,<m>'"):
        read_rpe_per_frame(path)
    path.write_text("a,b\n")
    with pytest.raises(DatasetError, match="not a per-frame RPE file"):
        read_rpe_per_frame(path)
    with pytest.raises(DatasetError, match="cannot read"):
        read_rpe_per_frame(tmp_path / "missing.csv")


# --- short paths and bad input --------------------------------------------------------------


def test_short_path_gives_none_with_reason() -> None:
    gt = straight_line(40)  # 39 m
    est = gt.copy()
    est[:, 1, 3] = 0.01 * np.arange(40)
    m = evaluate_trajectory(gt, est)
    assert m.kitti_t_rel_pct is None and m.kitti_r_rel_deg_per_100m is None
    assert m.segments == []
    assert "39.0 m" in m.kitti_reason and "100 m" in m.kitti_reason
    assert m.path_m == pytest.approx(39.0)
    assert m.rpe_trans_m == pytest.approx(0.01, rel=1e-6)
    assert m.ate_rmse_m > 0.0


def test_mismatched_or_malformed_input_raises_dataset_error() -> None:
    with pytest.raises(DatasetError, match="40 poses but the estimate has 39"):
        evaluate_trajectory(straight_line(40), straight_line(39))
    with pytest.raises(DatasetError, match="at least 2 poses"):
        evaluate_trajectory(straight_line(1), straight_line(1))
    with pytest.raises(DatasetError, match=r"\(F, 4, 4\)"):
        evaluate_trajectory(np.zeros((10, 3, 4)), np.zeros((10, 3, 4)))
    bad = straight_line(10)
    bad[3, 0, 3] = np.nan
    with pytest.raises(DatasetError, match="NaN"):
        evaluate_trajectory(straight_line(10), bad)


# --- real KITTI trajectory ------------------------------------------------------------------


def drifting(gt: np.ndarray, scale: float, yaw_rad_per_frame: float) -> np.ndarray:
    """Chain GT relative motions with scaled translation and extra yaw about the camera y (vertical)."""
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    rel[:, :3, 3] *= scale
    D = pose(Rotation.from_rotvec([0.0, yaw_rad_per_frame, 0.0]).as_matrix())
    return integrate(rel @ D)


def test_devkit_matches_kiss_icp_on_kitti_08(gt08: np.ndarray) -> None:
    from kiss_icp.metrics import absolute_trajectory_error as kiss_ate
    from kiss_icp.metrics import sequence_error

    est = drifting(gt08, scale=1.01, yaw_rad_per_frame=1e-4)
    m = evaluate_trajectory(gt08, est)
    kiss_t, kiss_r = sequence_error(list(gt08), list(est))
    assert m.kitti_t_rel_pct == pytest.approx(kiss_t, rel=1e-6)
    # kiss-icp converts rad -> deg with 180 / 3.14 (not pi) and reports per metre
    assert m.kitti_r_rel_deg_per_100m == pytest.approx(kiss_r * 3.14 / math.pi * 100.0, rel=1e-6)
    _, kiss_ate_trans = kiss_ate(list(gt08), list(est))
    assert m.ate_rmse_m == pytest.approx(kiss_ate_trans, rel=1e-5)
    assert m.frames == 4071 and m.path_m == pytest.approx(3222.8, abs=0.1)


def test_scale_drift_on_kitti_08_gives_expected_t_rel(gt08: np.ndarray) -> None:
    est = gt08.copy()
    est[:, :3, 3] *= 1.02  # rotations untouched: E = (I, -0.02 R^T t_gt)
    res = kitti_devkit_errors(gt08, est)
    segs = devkit_segments(gt08)
    pos = gt08[:, :3, 3]
    expected = np.mean([2.0 * np.linalg.norm(pos[b] - pos[a]) / L for a, b, L in segs])
    # 1e-6: the file's rotations are orthonormal only to ~1e-7 and invert() uses R^T
    assert res.t_rel_pct == pytest.approx(expected, rel=1e-6)
    assert res.r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-6)
    assert sum(s.count for s in res.segments) == len(segs)
    for s in res.segments:
        assert s.count == sum(1 for *_, L in segs if L == s.length_m)


def test_yaw_drift_on_kitti_08_gives_expected_r_rel(gt08: np.ndarray) -> None:
    w = np.radians(0.01)  # per frame
    res = kitti_devkit_errors(gt08, drifting(gt08, scale=1.0, yaw_rad_per_frame=w))
    # Rotations about the (nearly) vertical axis add up: angle over a segment ~ frames * w.
    expected = np.degrees(w) * 100.0 * np.mean([(b - a) / L for a, b, L in devkit_segments(gt08)])
    assert res.r_rel_deg_per_100m == pytest.approx(expected, rel=5e-3)


def test_devkit_errors_by_driving_speed() -> None:
    # 1000 m at 1 m per frame with 1 % scale drift. A segment of L metres spans L + 2 frames (it ends
    # on the first frame beyond start + L), so its devkit speed is L / (0.1 s x (L + 2)): 9.80 m/s at
    # 100 m to 9.975 m/s at 800 m. The +-2 m/s bins at 8 and 10 m/s both hold every segment.
    gt, est = straight_line(1001), straight_line(1001, step_m=1.01)
    m = evaluate_trajectory(gt, est)
    total = sum(s.count for s in m.segments)
    assert [b.speed_mps for b in m.speed_bins] == [8.0, 10.0]
    for b in m.speed_bins:
        assert b.count == total and b.plotted
        assert b.t_rel_pct == pytest.approx(m.kitti_t_rel_pct, rel=1e-12)
        assert b.r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    # The frames' times set the speeds: at 5 Hz they halve, at 20 Hz they double.
    assert [b.speed_mps for b in evaluate_trajectory(gt, est, 0.2 * np.arange(1001)).speed_bins] == [4.0, 6.0]
    assert [b.speed_mps for b in evaluate_trajectory(gt, est, 0.05 * np.arange(1001)).speed_bins] == [18.0, 20.0]
    # A gap in the times (a dropped frame) lowers the speed of the segments spanning it.
    stamps = 0.1 * np.arange(1001)
    stamps[500:] += 10.0  # 10 s stopped between frames 499 and 500 (e.g. 100 dropped frames)
    slow = {b.speed_mps: b.count for b in evaluate_trajectory(gt, est, stamps).speed_bins}
    assert slow[10.0] < total and min(slow) <= 4.0
    with pytest.raises(DatasetError, match="increasing"):
        evaluate_trajectory(gt, est, np.zeros(1001))
    with pytest.raises(DatasetError, match="1001 finite"):
        evaluate_trajectory(gt, est, 0.1 * np.arange(1000))
    assert evaluate_trajectory(straight_line(50), straight_line(50)).speed_bins == []  # no segment


def test_speed_bins_of_a_set_combine_every_segment() -> None:
    runs = {
        "00": evaluate_trajectory(straight_line(1001), straight_line(1001, step_m=1.01)),
        "01": evaluate_trajectory(straight_line(451), straight_line(451, step_m=1.03)),  # the same speeds
        "02": evaluate_trajectory(straight_line(601), straight_line(601, step_m=1.02), 0.05 * np.arange(601)),
    }
    overall = combine_sequences(list(runs), [RunMetrics.from_trajectory_metrics(m, method="x") for m in runs.values()])
    assert [b.speed_mps for b in overall.speed_bins] == [8.0, 10.0, 18.0, 20.0]
    n00, n01, n02 = (sum(s.count for s in m.segments) for m in runs.values())
    b10 = overall.speed_bins[1]
    assert b10.count == n00 + n01
    assert b10.t_rel_pct == pytest.approx((n00 * runs["00"].kitti_t_rel_pct + n01 * runs["01"].kitti_t_rel_pct)
                                          / (n00 + n01), rel=1e-12)
    assert overall.speed_bins[3].count == n02
    assert overall.speed_bins[3].t_rel_pct == pytest.approx(runs["02"].kitti_t_rel_pct, rel=1e-12)


# --- RunMetrics and the evaluate tool -------------------------------------------------------


def test_run_metrics_json_round_trip(tmp_path: Path) -> None:
    gt = straight_line(300)
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    reasons = FallbackCounts(no_better_fit=30, icp_moved_estimate=1, bad_scan=2)
    summary = FrontendSummary(keyframes=7, fallbacks=reasons.total, fallback_reasons=reasons, loop_closures=3,
                              stage_ms=StageTimes(rienet_ms=12.5))
    run = RunMetrics.from_trajectory_metrics(
        evaluate_trajectory(gt, est), method="test", frontend=summary, seconds_per_frame=0.05, peak_rss_mb=peak_rss_mb(),
        loop_closure_errors=LoopClosureErrors.from_errors([0.1, 0.3, 0.2], [0.02, 0.01, 0.05], [4.0, 8.0, 9.0]),
        odometry_factor_errors=OdometryFactorErrors.from_errors([0.001, 0.002], [0.02, 0.04], [5.0, 7.0], [1e-6, 4e-6],
                                                                [1e-3, 4e-3], [True, False]),
    )
    path = tmp_path / "metrics.json"
    run.to_json(path)
    data = json.loads(path.read_text())
    assert RUN_METRICS_KEYS <= data.keys()
    assert data["loop_closures"] == 3 and data["keyframes"] == 7
    assert data["loop_closure_errors"] == dict(count=3, median_rot_deg=0.2, max_rot_deg=0.3, median_trans_m=0.02,
                                               max_trans_m=0.05, mean_mahalanobis2=7.0)
    assert data["fallbacks"] == 33 and data["fallback_reasons"]["no_better_fit"] == 30
    assert data["odometry_factor_errors"] == dict(count=2, mean_mahalanobis2=6.0, rotation_nees=1.0, translation_nees=0.4,
                                                  startup_count=1, startup_translation_nees=0.4)
    assert data["fallback_reasons"]["bad_scan"] == 2 and data["fallback_reasons"]["high_residual"] == 0
    assert data["kitti_t_rel_pct"] == pytest.approx(run.kitti_t_rel_pct)
    assert [b["speed_mps"] for b in data["speed_bins"]] == [8.0, 10.0]  # 300 m at 10 m/s
    assert RunMetrics.from_json(path) == run
    legacy = {k: v for k, v in data.items() if k != "speed_bins"}  # metrics.json written before the bins
    path.write_text(json.dumps(legacy))
    assert RunMetrics.from_json(path).speed_bins == []
    legacy = {k: v for k, v in data.items() if k != "loop_closure_errors"}  # written before the closures' errors
    path.write_text(json.dumps(legacy))
    assert RunMetrics.from_json(path).loop_closure_errors is None
    path.write_text(json.dumps(data))
    assert run.peak_rss_mb > 10.0  # this process holds numpy and scipy
    with pytest.raises(DatasetError, match="not found"):
        RunMetrics.from_json(tmp_path / "missing.json")
    data["fallback_reasons"]["no_such_reason"] = 1
    path.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="metrics.json: not a metrics file"):
        RunMetrics.from_json(path)


def test_run_metrics_without_a_front_end_writes_its_counts_null(tmp_path: Path) -> None:
    run = RunMetrics.from_trajectory_metrics(None, method="scored", frames=12)
    path = tmp_path / "metrics.json"
    run.to_json(path)
    data = json.loads(path.read_text())
    assert all(data[key] is None for key in SUMMARY_KEYS) and "frontend" not in data
    assert data["kitti_reason"] == "no ground truth" and data["frames"] == 12
    back = RunMetrics.from_json(path)
    assert back == run and back.frontend is None


def test_fallback_counts_by_reason() -> None:
    counts = FallbackCounts()
    assert counts.total == 0 and counts.summary() == "none"
    for reason in [FallbackReason.NO_BETTER_FIT] * 3 + [FallbackReason.HIGH_RESIDUAL, FallbackReason.BAD_SCAN] * 2:
        counts.add(reason)
    assert (counts.no_better_fit, counts.high_residual, counts.bad_scan) == (3, 2, 2)
    assert counts.total == 7
    assert counts.summary() == "no_better_fit 3, high_residual 2, bad_scan 2"  # largest first, ties in field order
    # every reason has its own counter
    assert {r.value for r in FallbackReason} == {f.name for f in dataclasses.fields(FallbackCounts)}


def run_tool(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EVALUATE), *args], cwd=cwd, capture_output=True, text=True, timeout=60)


def test_evaluate_tool_writes_metrics_json(tmp_path: Path) -> None:
    rel = pose(Rotation.from_euler("y", 0.2, degrees=True).as_matrix(), (0.0, 0.0, 1.0))  # camera: z forward
    gt = integrate(np.repeat(rel[None], 250, axis=0))
    est = drifting(gt, scale=1.01, yaw_rad_per_frame=2e-4)
    write_kitti_poses(tmp_path / "gt.txt", gt)
    write_kitti_poses(tmp_path / "est.txt", est)
    out = tmp_path / "metrics.json"
    proc = run_tool("gt.txt", "est.txt", "--json", str(out), "--method", "drift", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "ATE RMSE" in proc.stdout
    data = json.loads(out.read_text())
    assert RUN_METRICS_KEYS <= data.keys()
    expected = evaluate_trajectory(read_kitti_poses(tmp_path / "gt.txt"), read_kitti_poses(tmp_path / "est.txt"))
    assert data["method"] == "drift" and data["frames"] == 251
    assert data["kitti_t_rel_pct"] == pytest.approx(expected.kitti_t_rel_pct, rel=1e-9)
    assert data["kitti_r_rel_deg_per_100m"] == pytest.approx(expected.kitti_r_rel_deg_per_100m, rel=1e-9)
    assert data["ate_rmse_m"] == pytest.approx(expected.ate_rmse_m, rel=1e-9)
    assert data["seconds_per_frame"] is None

    # --calib: rotation errors unchanged, translation-based ones move a little.
    Tr = pose(Rotation.from_euler("zyx", [-90.0, 0.0, -90.0], degrees=True).as_matrix(), (0.0, -0.08, -0.27))
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(f"{v:.12e}" for v in Tr[:3].ravel()) + "\n")
    out2 = tmp_path / "lidar.json"
    proc = run_tool("gt.txt", "est.txt", "--json", str(out2), "--calib", str(calib), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lidar = json.loads(out2.read_text())
    assert lidar["rpe_rot_deg"] == pytest.approx(data["rpe_rot_deg"], rel=1e-6)
    assert lidar["ate_rmse_m"] != pytest.approx(data["ate_rmse_m"], rel=1e-9)


def test_evaluate_tool_bad_input_exits_1_with_path(tmp_path: Path) -> None:
    write_kitti_poses(tmp_path / "gt.txt", straight_line(20))
    bad = tmp_path / "bad.txt"
    bad.write_text(" ".join(["1"] * 12) + "\n" + " ".join(["1"] * 11) + "\n")
    proc = run_tool(str(tmp_path / "gt.txt"), str(bad), cwd=REPO.parent)
    assert proc.returncode == 1
    assert f"{bad}:2" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    missing = tmp_path / "nope.txt"
    proc = run_tool(str(missing), str(tmp_path / "gt.txt"), cwd=tmp_path)
    assert proc.returncode == 1
    assert str(missing) in proc.stderr and "Traceback" not in proc.stderr


def test_evaluate_tool_takes_the_kept_frames(tmp_path: Path) -> None:
    from odom.trajectory import write_frame_indices

    rel = pose(Rotation.from_euler("y", 0.2, degrees=True).as_matrix(), (0.0, 0.0, 1.0))
    gt = integrate(np.repeat(rel[None], 60, axis=0))  # 61 poses
    kept = [3, 4, 6, 9, 10, 11, 15, 20, 40, 41]
    est = np.linalg.inv(gt[kept[0]]) @ gt[kept]  # a perfect run over the kept frames
    run = tmp_path / "run"
    run.mkdir()
    write_kitti_poses(tmp_path / "gt.txt", gt)
    write_kitti_poses(run / "poses_kitti.txt", est)
    proc = run_tool("gt.txt", "run/poses_kitti.txt", "--json", "m.json", cwd=tmp_path)
    assert proc.returncode == 1 and "61" in proc.stderr and "10" in proc.stderr  # lengths differ, no frame list
    write_frame_indices(run / "frames.txt", kept)
    proc = run_tool("gt.txt", "run/poses_kitti.txt", "--json", "m.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "frames.txt" in proc.stdout
    data = json.loads((tmp_path / "m.json").read_text())
    assert data["frames"] == 10
    assert data["ate_rmse_m"] < 1e-6 and data["rpe_trans_m"] < 1e-6 and data["end_error_m"] < 1e-6
    # the wrong frames give the error they should: motions of 1-20 m against 1-2 m
    write_frame_indices(tmp_path / "other.txt", list(range(10)))
    proc = run_tool("gt.txt", "run/poses_kitti.txt", "--json", "m2.json", "--frames", "other.txt", cwd=tmp_path)
    assert proc.returncode == 0 and json.loads((tmp_path / "m2.json").read_text())["rpe_trans_m"] > 1.0
    (tmp_path / "bad.txt").write_text("0\n5\nx\n")
    proc = run_tool("gt.txt", "run/poses_kitti.txt", "--frames", "bad.txt", cwd=tmp_path)
    assert proc.returncode == 1 and "bad.txt:3" in proc.stderr
    (tmp_path / "late.txt").write_text("0\n61\n")
    proc = run_tool("gt.txt", "run/poses_kitti.txt", "--frames", "late.txt", cwd=tmp_path)
    assert proc.returncode == 1 and "late.txt:2" in proc.stderr


def test_evaluate_tool_on_a_set_of_sequences(tmp_path: Path) -> None:
    """Folder mode: every GT sequence with an estimate, and the devkit's overall errors, in which every
    segment of every sequence weighs alike (not the mean of the per-sequence figures)."""
    gt_dir, est_dir = tmp_path / "poses", tmp_path / "est"
    gt_dir.mkdir()
    est_dir.mkdir()
    # 00: 1200 m with 1 % scale drift; 01: 450 m with 3 %; 02: ground truth without an estimate
    for name, n, scale in (("00", 1201, 1.01), ("01", 451, 1.03)):
        write_kitti_poses(gt_dir / f"{name}.txt", straight_line(n))
        write_kitti_poses(est_dir / f"{name}.txt", straight_line(n, step_m=scale))
    write_kitti_poses(gt_dir / "02.txt", straight_line(300))
    out = tmp_path / "set.json"
    proc = run_tool(str(gt_dir), str(est_dir), "--json", str(out), "--method", "drift", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert sorted(data["sequences"]) == ["00", "01"]
    seq = {name: evaluate_trajectory(straight_line(n), straight_line(n, step_m=scale))
           for name, n, scale in (("00", 1201, 1.01), ("01", 451, 1.03))}
    for name, m in seq.items():
        assert data["sequences"][name]["kitti_t_rel_pct"] == pytest.approx(m.kitti_t_rel_pct, rel=1e-12)
    # a segment ends on the first frame beyond start + length, so it is a metre longer: 1.0041 % and 3.0202 %
    assert seq["00"].kitti_t_rel_pct == pytest.approx(1.0041, abs=1e-4)
    assert seq["01"].kitti_t_rel_pct == pytest.approx(3.0202, abs=1e-4)
    o = data["overall"]
    # segments start every 10 frames and need the path beyond start + length: 00 has 110 of 100 m,
    # 100 of 200 m, ... 40 of 800 m (600); 01 has 35, 25, 15 and 5 (80)
    assert [s.count for s in seq["00"].segments] == [110, 100, 90, 80, 70, 60, 50, 40]
    assert [s.count for s in seq["01"].segments] == [35, 25, 15, 5]
    assert o["segments"] == 680 and o["frames"] == 1652 and o["path_m"] == pytest.approx(1650.0)
    every_segment = [s.count * s.t_rel_pct for m in seq.values() for s in m.segments]
    assert o["t_rel_pct"] == pytest.approx(sum(every_segment) / 680, rel=1e-12)
    assert o["t_rel_pct"] == pytest.approx(1.2413, abs=1e-4)  # 00's segments outnumber 01's 600 to 80
    assert o["mean_t_rel_pct"] == pytest.approx((seq["00"].kitti_t_rel_pct + seq["01"].kitti_t_rel_pct) / 2, rel=1e-12)
    assert o["r_rel_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)
    assert o["rpe_trans_m"] == pytest.approx((1200 * 0.01 + 450 * 0.03) / 1650, rel=1e-6)
    assert f"| all (2) | 1652 | 1650.0 | {o['t_rel_pct']:.4f} |" in proc.stdout

    # run_sequence's results layout is found too: kitti_NN/latest/poses_kitti.txt
    runs = tmp_path / "results"
    (runs / "kitti_01" / "20261215").mkdir(parents=True)
    write_kitti_poses(runs / "kitti_01" / "20261215" / "poses_kitti.txt", straight_line(451, step_m=1.03))
    (runs / "kitti_01" / "latest").symlink_to("20261215")
    proc = run_tool(str(gt_dir), str(runs), "--json", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert list(json.loads(out.read_text())["sequences"]) == ["01"]

    # bad input: one error line naming the folder or file
    proc = run_tool(str(gt_dir), str(tmp_path / "poses" / "00.txt"), cwd=tmp_path)
    assert proc.returncode == 1 and "00.txt: not a folder" in proc.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = run_tool(str(gt_dir), str(empty), cwd=tmp_path)
    assert proc.returncode == 1 and f"{empty}: no estimate" in proc.stderr
    write_kitti_poses(est_dir / "01.txt", straight_line(400))
    proc = run_tool(str(gt_dir), str(est_dir), cwd=tmp_path)
    assert proc.returncode == 1 and "01.txt: 400 poses, but" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    proc = run_tool(str(gt_dir), str(est_dir), "--frames", "x.txt", cwd=tmp_path)
    assert proc.returncode == 1 and "is a folder" in proc.stderr
