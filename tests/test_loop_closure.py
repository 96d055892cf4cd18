"""Loop closure candidates: radius + time gap on a circular path, scan-context revisits
under yaw rotation and drift, acceptance gates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapping.config import LoopClosureConfig
from mapping.loop_closure import (
    ClosureConsistency,
    LoopCandidateCheck,
    LoopClosureDetector,
    OdometryLeg,
    cycle_discrepancy,
    write_pair_checks,
    scan_context,
    scan_context_distance,
)
from odom.errors import MappingError

LIDAR_HEIGHT_M = 1.73


def motion(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [x, y]
    return T


def pose_xy_yaw(x: float, y: float, yaw: float) -> np.ndarray:
    """Sensor pose at (x, y), LIDAR_HEIGHT_M above the ground, heading yaw."""
    T = motion(x, y, yaw)
    T[2, 3] = LIDAR_HEIGHT_M
    return T


def circle_detector(config: LoopClosureConfig, n: int = 64) -> LoopClosureDetector:
    """n keyframes 2 s apart on a circle of radius 50 m (0.2 rad, 10 m apart); 64 = two laps."""
    det = LoopClosureDetector(config)
    empty = np.zeros((0, 3))
    for k in range(n):
        a = 0.2 * k
        det.add_keyframe(k, 20 * k, 2.0 * k, pose_xy_yaw(50 * np.cos(a), 50 * np.sin(a), a + np.pi / 2), empty)
    return det


def test_radius_and_time_gap_on_circle() -> None:
    cfg = LoopClosureConfig(radius_m=12.0, min_time_gap_s=30.0, min_frame_gap=0, use_descriptor=False)
    det = circle_detector(cfg)
    # kf 40 sits at angle 8.0 rad = 1.717 rad: kf 9 (1.8 rad) is 4.2 m away, kf 8 (1.6) 5.8 m,
    # kf 10 and 7 are beyond 12 m; kf 39/41 are 10 m away but only 2 s apart.
    assert det.candidates(40) == [9, 8]
    assert circle_detector(cfg, n=30).candidates(29) == []  # first lap: nothing old enough nearby
    assert det.candidates(9) == [40, 41]  # symmetric: later keyframes qualify too

    # the current estimate decides, not the insertion pose: move kf 20 onto kf 40
    poses = {k: det._keyframes[k].pose for k in range(64)}
    poses[20] = poses[40] @ motion(1.0, 0.0, 0.0)
    assert det.candidates(40, poses) == [20, 9, 8]
    assert det.candidates(40, lambda k: poses[k]) == [20, 9, 8]
    det_capped = circle_detector(cfg.model_copy(update={"max_candidates": 2}))
    assert det_capped.candidates(40, poses) == [20, 9]
    del poses[3]
    with pytest.raises(MappingError):
        det.candidates(40, poses)


def test_frame_gap_and_disabled() -> None:
    cfg = LoopClosureConfig(radius_m=12.0, min_time_gap_s=0.0, min_frame_gap=300, use_descriptor=False)
    assert circle_detector(cfg).candidates(40) == [9, 8]
    cfg = LoopClosureConfig(radius_m=12.0, min_time_gap_s=0.0, min_frame_gap=0, use_descriptor=False)
    found = circle_detector(cfg).candidates(40)  # without gaps the neighbours (10 m) qualify
    assert found[:2] == [9, 8] and found[2] in (39, 41) and len(found) == 3
    assert circle_detector(cfg.model_copy(update={"enabled": False})).candidates(40) == []
    with pytest.raises(MappingError):
        circle_detector(cfg).candidates(999)


def make_town(rng: np.random.Generator) -> np.ndarray:
    """(N, 3) world points: ground at z=0 and 400 pillars of random size and height."""
    ground = np.column_stack([rng.uniform(-300, 300, (200_000, 2)), np.zeros(200_000)])
    pillars = []
    for _ in range(400):
        c = rng.uniform(-300, 300, 2)
        r, h = rng.uniform(0.5, 3.0), rng.uniform(1.0, 12.0)
        ang = rng.uniform(0, 2 * np.pi, 300)
        z = rng.uniform(0, h, 300)
        pillars.append(np.column_stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang), z]))
    return np.concatenate([ground, *pillars])


def scan_at(world: np.ndarray, T: np.ndarray, max_range: float = 80.0) -> np.ndarray:
    """Points within max_range of the sensor, in the sensor frame (no occlusion)."""
    near = world[np.linalg.norm(world[:, :2] - T[:2, 3], axis=1) < max_range]
    return (near - T[:3, 3]) @ T[:3, :3]


def test_scan_context_yaw_invariant() -> None:
    rng = np.random.default_rng(1)
    world = make_town(rng)
    T = pose_xy_yaw(10.0, -20.0, 0.3)
    rot = np.radians(42.0)  # 7 sectors of 6 deg
    a = scan_context(scan_at(world, T @ motion(0.0, 0.0, rot)), 20, 60, 80.0, 2.0)
    b = scan_context(scan_at(world, T), 20, 60, 80.0, 2.0)
    other = scan_context(scan_at(world, pose_xy_yaw(-150.0, 120.0, 0.3)), 20, 60, 80.0, 2.0)
    d_same, shift = scan_context_distance(a, b)
    d_other, _ = scan_context_distance(a, other)
    assert d_same < 0.05
    assert shift == 7  # yaw of a relative to b = shift * 6 deg
    assert d_other > 0.15
    assert d_other > 4 * d_same


def test_descriptor_finds_revisit_after_drift() -> None:
    rng = np.random.default_rng(2)
    world = make_town(rng)
    cfg = LoopClosureConfig(radius_m=10.0, min_time_gap_s=30.0, min_frame_gap=0, use_descriptor=True)
    det = LoopClosureDetector(cfg)
    for k in range(11):  # straight drive along y=0, 40 m between keyframes
        T = pose_xy_yaw(-200.0 + 40.0 * k, 0.0, 0.0)
        det.add_keyframe(k, 40 * k, 4.0 * k, T, scan_at(world, T))
    # revisit near kf 3 facing 40 deg away, but the drifted estimate is 60 m off the road
    true_T = pose_xy_yaw(-80.0 + 0.5, 0.3, np.radians(40.0))
    drifted = true_T.copy()
    drifted[1, 3] += 60.0
    det.add_keyframe(100, 5000, 500.0, drifted, scan_at(world, true_T))

    assert det.radius_candidates(100) == []  # drift hides the revisit from the radius search
    matches = det.descriptor_candidates(100)
    assert matches and matches[0].kf_id == 3
    assert abs(np.degrees(matches[0].yaw_rad) - 40.0) <= 6.0  # within one sector
    others = [m.distance for m in matches[1:]]
    assert all(d > matches[0].distance + 0.05 for d in others)
    assert det.candidates(100) == [3]


def test_registration_gates() -> None:
    det = LoopClosureDetector(LoopClosureConfig(min_inlier_ratio=0.3, min_mean_weight=0.4, max_rmse_m=0.5))
    assert det.reject_reason(LoopCandidateCheck(inlier_ratio=0.6, mean_weight=0.7, rmse_m=0.1)) is None
    assert "inlier ratio" in det.reject_reason(LoopCandidateCheck(inlier_ratio=0.2, mean_weight=0.7, rmse_m=0.1))
    assert "mean weight" in det.reject_reason(LoopCandidateCheck(inlier_ratio=0.6, mean_weight=0.3, rmse_m=0.1))
    assert "non-finite" in det.reject_reason(LoopCandidateCheck(inlier_ratio=float("nan"), mean_weight=0.7,
                                                                rmse_m=0.1))
    assert "rmse" in det.reject_reason(LoopCandidateCheck(0.6, 0.7, 0.8))
    assert det.reject_reason(LoopCandidateCheck(0.3, 0.4, 0.5)) is None  # gates are inclusive


def test_radius_candidates_on_kitti00_ground_truth_path(kitti_gt_poses_dir) -> None:
    """Online queries (newest keyframe against the older ones) along the real KITTI 00 path,
    one keyframe every 10 frames, default gates."""
    from odom.trajectory import read_kitti_poses

    poses = read_kitti_poses(kitti_gt_poses_dir / "00.txt")
    det = LoopClosureDetector(LoopClosureConfig(use_descriptor=False))
    hits: dict[int, list[int]] = {}
    for kf, frame in enumerate(range(0, len(poses), 10)):
        det.add_keyframe(kf, frame, 0.1 * frame, poses[frame], np.zeros((0, 3)))
        if found := det.candidates(kf):
            hits[frame] = [10 * c for c in found]  # candidate frames
    for frame, cands in hits.items():
        for c in cands:
            assert np.linalg.norm(poses[frame][:3, 3] - poses[c][:3, 3]) <= 10.0
            assert frame - c >= 300
    # revisit stretches (query frames, gaps of <= 20 frames merged); measured:
    # 1390-1420, 1550-1640, 2430-2470, 3270-3850, 4420-4540
    frames = sorted(hits)
    starts = [frames[0]] + [b for a, b in zip(frames, frames[1:]) if b - a > 20]
    assert starts == [1390, 1550, 2430, 3270, 4420]
    assert min(hits[4500]) <= 50  # the drive ends where it started


def test_scan_context_on_real_scan(kitti_raw_dir) -> None:
    from odom.datasets.scan_io import read_scan

    points = read_scan(sorted(kitti_raw_dir.glob("*.bin"))[0]).points
    yaw = np.radians(33.0)  # 5.5 sectors: the worst case for the quantised shift
    R = motion(0.0, 0.0, yaw)[:3, :3]
    rotated = points @ R  # the same scene seen by a sensor turned by +yaw
    a = scan_context(rotated, 20, 60, 80.0, 2.0)
    b = scan_context(points, 20, 60, 80.0, 2.0)
    d, shift = scan_context_distance(a, b)
    assert d < 0.15
    assert abs(shift * 6.0 - 33.0) <= 3.0


def test_guess_consensus_gate() -> None:
    """ICP that left RIENet's estimate passes only when it ended at the odometry guess, and only
    with loop_closure.guess_consensus."""
    on = LoopClosureDetector(LoopClosureConfig(max_consensus_m=1.0, max_consensus_deg=3.0))
    off = LoopClosureDetector(LoopClosureConfig(max_consensus_m=1.0, max_consensus_deg=3.0, guess_consensus=False))

    def check(consensus_m, consensus_deg, correction_m, correction_deg):
        return LoopCandidateCheck(0.6, 0.7, 0.1, consensus_m=consensus_m, consensus_deg=consensus_deg,
                                  correction_m=correction_m, correction_deg=correction_deg, travelled_m=500.0)

    rienet_off_icp_at_guess = check(2.5, 8.0, 0.05, 0.2)
    assert on.reject_reason(rienet_off_icp_at_guess) is None
    assert "odometry guess" not in off.reject_reason(rienet_off_icp_at_guess)
    assert not on.learned_consensus(rienet_off_icp_at_guess) and on.guess_consensus(rienet_off_icp_at_guess)
    # ICP agreeing with neither start, by translation or by rotation alone
    assert "odometry guess 1.50 m / 0.20 deg" in on.reject_reason(check(2.5, 8.0, 1.5, 0.2))
    assert "icp moved" in on.reject_reason(check(2.5, 8.0, 0.05, 3.5))
    assert "icp moved" in on.reject_reason(check(0.5, 3.5, 0.5, 3.5))
    # agreeing with RIENet passes either way (and the bounds are inclusive)
    for det in (on, off):
        assert det.reject_reason(check(1.0, 3.0, 4.0, 20.0)) is None
        assert det.learned_consensus(check(1.0, 3.0, 4.0, 20.0))
    # the drift bound still applies to a closure at the guess: 0.5 m + 3 % of 10 m < 0.9 m
    strict = LoopClosureDetector(LoopClosureConfig(min_correction_bound_m=0.5, max_drift_frac=0.03))
    at_guess = LoopCandidateCheck(0.6, 0.7, 0.1, consensus_m=2.5, consensus_deg=8.0, correction_m=0.9,
                                  correction_deg=0.2, travelled_m=10.0)
    assert on.reject_reason(at_guess) is None
    assert "drift bound 0.80 m" in strict.reject_reason(at_guess)


def test_loop_closures_csv_scores_each_measurement_against_the_ground_truth(tmp_path: Path) -> None:
    from scipy.spatial.transform import Rotation

    from mapping.loop_closure import LOOP_CSV_HEADER, write_loop_closures
    from mapping.loop_factors import LoopClosure

    gt = np.tile(np.eye(4), (30, 1, 1))
    gt[:, 0, 3] = np.arange(30) * 1.0  # a straight drive, 1 m per frame
    cov = np.diag([0.001**2] * 3 + [0.01**2] * 3)
    closures = []
    for (i, j), dx in (((0, 20), 0.02), ((3, 25), 0.04), ((5, 29), 0.10)):
        T = np.linalg.inv(gt[i]) @ gt[j]
        T[1, 3] += dx  # sideways error of dx metres
        closures.append(LoopClosure(i, j, T, cov))
    turned = closures[1].T_i_j.copy()
    turned[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()  # the second closure also turned 0.5 rad
    closures[1] = LoopClosure(3, 25, turned, cov)
    path = tmp_path / "loop_closures.csv"
    errors = write_loop_closures(path, closures, gt)
    lines = path.read_text().splitlines()
    assert lines[0] == LOOP_CSV_HEADER and len(lines) == 4
    row = dict(zip(LOOP_CSV_HEADER.split(","), lines[2].split(",")))
    assert (int(row["frame_a"]), int(row["frame_b"])) == (3, 25)
    assert float(row["dx_m"]) == pytest.approx(22.0) and float(row["dy_m"]) == pytest.approx(0.04)
    assert [float(row[k]) for k in ("rx_rad", "ry_rad", "rz_rad")] == pytest.approx([0.0, 0.0, 0.5])
    assert float(row["rot_deg"]) == pytest.approx(np.degrees(0.5)) and float(row["err_rot_deg"]) == pytest.approx(np.degrees(0.5), rel=1e-6)
    assert float(row["err_trans_m"]) == pytest.approx(0.04, rel=1e-5)
    assert float(row["sigma_trans_m"]) == pytest.approx(0.01) and float(row["sigma_rot_deg"]) == pytest.approx(np.degrees(0.001))
    assert errors.count == 3
    assert errors.median_trans_m == pytest.approx(0.04, rel=1e-5) and errors.max_trans_m == pytest.approx(0.10, rel=1e-5)
    assert errors.max_rot_deg == pytest.approx(np.degrees(0.5), rel=1e-6) and errors.median_rot_deg == pytest.approx(0.0, abs=1e-9)
    m2 = [float(dict(zip(LOOP_CSV_HEADER.split(","), line.split(",")))["mahalanobis2"]) for line in lines[1:]]
    assert m2[0] == pytest.approx(2**2, rel=1e-4) and m2[2] == pytest.approx(10**2, rel=1e-4)  # (error / sigma)^2
    assert m2[1] > (0.5 / 0.001) ** 2  # the turn, against a 0.001 rad sigma
    assert errors.mean_mahalanobis2 == pytest.approx(np.mean(m2), rel=1e-5)  # the file holds 6 digits
    # without ground truth: the measurements only, and no summary
    assert write_loop_closures(path, closures, None) is None
    assert path.read_text().splitlines()[1].endswith(",,,,1")  # no errors; active
    assert write_loop_closures(path, [], gt) is None and path.read_text().splitlines() == [LOOP_CSV_HEADER]


# ---- pairwise consistency of the accepted closures ------------------------------------------

LAP = 300  # frames per lap of the consistency tests' circle


def circle_path(n: int = 2 * LAP + 60) -> np.ndarray:
    """(n, 4, 4) poses 1 frame apart on a circle of one lap per LAP frames (radius ~47.7 m)."""
    r = LAP / (2 * np.pi)
    return np.stack([pose_xy_yaw(r * np.cos(2 * np.pi * k / LAP), r * np.sin(2 * np.pi * k / LAP),
                                 2 * np.pi * k / LAP + np.pi / 2) for k in range(n)])


def exact_odometry(path: np.ndarray, sigma_rot_rad: float = 0.0, sigma_trans_m: float = 0.0):
    """Odometry legs along the path, exact, with factors of these per-axis sigmas per frame."""
    def leg(a: int, b: int) -> OdometryLeg:
        step = np.linalg.norm(path[1, :3, 3] - path[0, :3, 3])
        n = abs(b - a)
        return OdometryLeg(np.linalg.inv(path[a]) @ path[b], n * step, n * 3 * sigma_rot_rad**2, n * 3 * sigma_trans_m**2)
    return leg


def closure(path: np.ndarray, a: int, b: int, off_m: float = 0.0, off_deg: float = 0.0, seed: int = 0) -> np.ndarray:
    """The true T_a_b with a small random error (3 mm, 0.01 deg) and a deliberate one (lateral, yaw)."""
    rng = np.random.default_rng(seed + 1000 * a + b)
    err = motion(0.0, off_m, np.radians(off_deg))
    err[:3, 3] += rng.normal(0.0, 0.003, 3)
    return np.linalg.inv(path[a]) @ path[b] @ err @ motion(0.0, 0.0, np.radians(rng.normal(0.0, 0.01)))


def test_cycle_discrepancy_is_zero_for_exact_closures_and_measures_an_offset() -> None:
    path = circle_path()
    T_i_c, T_d_j = np.linalg.inv(path[10]) @ path[14], np.linalg.inv(path[318]) @ path[310]
    exact = [np.linalg.inv(path[a]) @ path[b] for a, b in ((10, 310), (14, 318))]
    m, deg = cycle_discrepancy(exact[0], exact[1], T_i_c, T_d_j)
    assert m < 1e-9 and deg < 1e-6
    m, deg = cycle_discrepancy(exact[0] @ motion(0.0, 0.4, np.radians(0.7)), exact[1], T_i_c, T_d_j)
    assert m == pytest.approx(0.4, abs=1e-6) and deg == pytest.approx(0.7, abs=1e-6)


def test_consistent_closures_all_stay_and_support_each_other() -> None:
    path, cons = circle_path(), ClosureConsistency(LoopClosureConfig())
    odo = exact_odometry(path)
    for n in range(6):  # six closures of one revisit, 8 frames apart
        a = 10 + 8 * n
        active = cons.add(a, a + LAP, closure(path, a, a + LAP), odo)
        assert active == set(range(n + 1))
    assert cons.withdrawn() == []
    window = LoopClosureConfig().consistency_window_frames
    compared = {(c.k, c.l) for c in cons.checks}
    assert compared == {(k, l) for k in range(6) for l in range(k) if 8 * (k - l) <= window}
    assert max(c.trans_m for c in cons.checks) < 0.02 and max(c.rot_deg for c in cons.checks) < 0.05


def test_a_wrong_closure_among_right_ones_is_withdrawn() -> None:
    path, cons = circle_path(), ClosureConsistency(LoopClosureConfig())
    odo = exact_odometry(path)
    for a in (10, 18, 26):
        cons.add(a, a + LAP, closure(path, a, a + LAP), odo)
    active = cons.add(30, 30 + LAP, closure(path, 30, 30 + LAP, off_m=0.45), odo)  # 45 cm off, as on synthetic/08
    assert active == {0, 1, 2} and cons.withdrawn() == [3]
    assert cons.conflicts(3) == {0, 1, 2}
    active = cons.add(40, 40 + LAP, closure(path, 40, 40 + LAP, off_deg=0.84), odo)  # 0.84 deg off
    assert active == {0, 1, 2} and cons.withdrawn() == [3, 4]


def test_a_wrong_first_closure_is_withdrawn_once_right_ones_outnumber_it() -> None:
    path, cons = circle_path(), ClosureConsistency(LoopClosureConfig())
    odo = exact_odometry(path)
    assert cons.add(10, 10 + LAP, closure(path, 10, 10 + LAP, off_m=0.5), odo) == {0}  # nothing to check against
    assert cons.add(17, 17 + LAP, closure(path, 17, 17 + LAP), odo) == set()  # one against one: neither
    assert cons.add(25, 25 + LAP, closure(path, 25, 25 + LAP), odo) == {1, 2}  # two agree
    assert cons.withdrawn() == [0]


def test_support_breaks_a_tie_between_conflicting_closures() -> None:
    """Closure 1 conflicts with 0 only; 2 is outside 0's window but agrees with 1: 1 stays."""
    cfg = LoopClosureConfig(consistency_window_frames=30)
    path, cons = circle_path(), ClosureConsistency(cfg)
    odo = exact_odometry(path)
    cons.add(10, 10 + LAP, closure(path, 10, 10 + LAP, off_m=0.6), odo)
    cons.add(35, 35 + LAP, closure(path, 35, 35 + LAP), odo)
    assert cons.add(62, 62 + LAP, closure(path, 62, 62 + LAP), odo) == {1, 2}  # 62 - 10 > 30: 0 and 2 not compared
    assert {(c.k, c.l) for c in cons.checks} == {(1, 0), (2, 1)}


def test_closures_of_different_revisits_are_not_compared_and_the_check_can_be_off() -> None:
    path = circle_path(3 * LAP + 20)
    odo = exact_odometry(path)
    cons = ClosureConsistency(LoopClosureConfig())
    cons.add(10, 10 + LAP, closure(path, 10, 10 + LAP), odo)
    cons.add(10, 10 + 2 * LAP, closure(path, 10, 10 + 2 * LAP, off_m=1.0), odo)  # another revisit
    assert cons.checks == [] and cons.withdrawn() == []
    off = ClosureConsistency(LoopClosureConfig(consistency_check=False))
    for a, o in ((10, 0.0), (14, 0.8), (18, 0.0)):
        active = off.add(a, a + LAP, closure(path, a, a + LAP, off_m=o), odo)
    assert off.checks == [] and active == {0, 1, 2} and off.withdrawn() == []


def test_the_bound_grows_with_the_odometry_between_the_closures() -> None:
    cfg = LoopClosureConfig(consistency_max_m=0.2, consistency_max_deg=0.3, consistency_drift_frac=0.003,
                            consistency_odometry_sigmas=2.0)
    path = circle_path()
    step = np.linalg.norm(path[1, :3, 3] - path[0, :3, 3])
    # exact odometry whose factors claim 0.001 rad and 0.01 m per axis and frame
    odo = exact_odometry(path, sigma_rot_rad=0.001, sigma_trans_m=0.01)
    cons = ClosureConsistency(cfg)
    cons.add(10, 10 + LAP, closure(path, 10, 10 + LAP), odo)
    cons.add(40, 40 + LAP, closure(path, 40, 40 + LAP, off_m=0.45, off_deg=0.6), odo)  # legs of 2 x 30 frames
    check, = cons.checks
    L = 30 * step
    var_rot = 2 * 30 * 3 * 0.001**2
    var_trans = 2 * 30 * 3 * 0.01**2 + 2 * L**2 * (30 * 3 * 0.001**2) / 3
    assert check.bound_m == pytest.approx(0.2 + 0.003 * 2 * L + 2.0 * np.sqrt(var_trans))
    assert check.bound_deg == pytest.approx(0.3 + 2.0 * np.degrees(np.sqrt(var_rot)))
    assert check.trans_m == pytest.approx(0.45, abs=0.03) and check.rot_deg == pytest.approx(0.6, abs=0.03)
    assert check.consistent  # 0.45 m and 0.6 deg are within 2 sigma of this odometry
    tight = ClosureConsistency(cfg)  # the same closures with exact, certain odometry
    tight.add(10, 10 + LAP, closure(path, 10, 10 + LAP), exact_odometry(path))
    tight.add(40, 40 + LAP, closure(path, 40, 40 + LAP, off_m=0.45, off_deg=0.6), exact_odometry(path))
    assert not tight.checks[0].consistent and tight.withdrawn() == [0, 1]  # one against one: neither


def test_a_large_conflict_component_is_resolved_greedily() -> None:
    """Twelve right and six wrong closures of one revisit: 18 in conflict, above the exact search."""
    cfg = LoopClosureConfig(consistency_window_frames=200)
    path, cons = circle_path(), ClosureConsistency(cfg)
    odo = exact_odometry(path)
    wrong = [2, 5, 8, 11, 14, 17]
    for k in range(18):
        a = 10 + 5 * k
        off = 0.8 * (1 + wrong.index(k)) if k in wrong else 0.0  # wrong ones disagree with each other too
        cons.add(a, a + LAP, closure(path, a, a + LAP, off_m=off), odo)
    assert cons.withdrawn() == wrong


def test_a_malformed_closure_is_refused() -> None:
    cons = ClosureConsistency(LoopClosureConfig())
    with pytest.raises(MappingError, match="10 -> 310"):
        cons.add(10, 310, np.full((4, 4), np.nan), exact_odometry(circle_path()))


def test_loop_consistency_csv_lists_every_comparison(tmp_path: Path) -> None:
    path, cons = circle_path(), ClosureConsistency(LoopClosureConfig())
    odo = exact_odometry(path)
    for a, off in ((10, 0.0), (18, 0.0), (26, 0.45)):
        cons.add(a, a + LAP, closure(path, a, a + LAP, off_m=off), odo)
    out = tmp_path / "loop_consistency.csv"
    write_pair_checks(out, cons.checks)
    header, *rows = out.read_text().splitlines()
    assert header.split(",")[:4] == ["frame_a", "frame_b", "other_a", "other_b"]
    cells = [r.split(",") for r in rows]
    assert [tuple(map(int, c[:4])) for c in cells] == [(18, 318, 10, 310), (26, 326, 10, 310), (26, 326, 18, 318)]
    assert [c[-1] for c in cells] == ["1", "0", "0"]
    assert float(cells[2][4]) == pytest.approx(0.45, abs=0.02)  # the discrepancy, metres
    assert float(cells[2][8]) == pytest.approx(16.0, rel=0.01)  # 8 + 8 frames of 1 m odometry
